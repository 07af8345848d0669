//! `quadctl` as a tool: `--version` (version, git commit, sample layout),
//! shell completions, an example in every subcommand's `--help`, and the
//! progress of a long command in both forms (bar on a terminal, plain
//! lines otherwise).

mod common;

use std::process::Command;
use std::time::Duration;

use clap::CommandFactory;
use common::*;

fn stdout(args: &[&str]) -> String {
    let out = run_quadctl(args, &std::env::temp_dir(), Duration::from_secs(30));
    assert!(
        out.status.success(),
        "quadctl {args:?}: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8")
}

#[test]
fn version_names_the_commit_and_the_sample_layout() {
    let v = stdout(&["--version"]);
    assert!(
        v.starts_with(&format!("quadctl {}\n", env!("CARGO_PKG_VERSION"))),
        "{v}"
    );
    let commit = v
        .lines()
        .find_map(|l| l.strip_prefix("commit "))
        .unwrap_or_else(|| panic!("no commit line: {v}"));
    // a hex hash where git was there at build time, else the fallback
    // text; debug builds (this test's) say they do not track it
    assert!(
        (commit.chars().all(|c| c.is_ascii_hexdigit()) && commit.len() >= 7)
            || commit.starts_with("unknown")
            || commit.starts_with("none (debug build"),
        "{commit}"
    );
    assert!(
        v.contains(&format!(
            "sample layout version {}",
            ipc_types::LAYOUT_VERSION
        )),
        "{v}"
    );
    // -V stays the short form
    assert_eq!(
        stdout(&["-V"]).trim(),
        format!("quadctl {}", env!("CARGO_PKG_VERSION"))
    );
}

#[test]
fn completions_for_bash_zsh_and_fish_know_the_subcommands() {
    for (shell, marker) in [
        ("bash", "complete -F"),
        ("zsh", "#compdef quadctl"),
        ("fish", "complete -c quadctl"),
    ] {
        let s = stdout(&["completions", shell]);
        assert!(s.contains(marker), "{shell}: no {marker:?}");
        for sub in ["fly", "compare", "calibrate-mag", "faults"] {
            assert!(s.contains(sub), "{shell}: no {sub}");
        }
    }
    let out = run_quadctl(
        &["completions", "tcsh"],
        &std::env::temp_dir(),
        Duration::from_secs(30),
    );
    assert_eq!(
        out.status.code(),
        Some(2),
        "an unknown shell is a usage error"
    );
}

#[test]
fn every_subcommand_help_has_an_example() {
    let cli = services::cli::Cli::command();
    let mut n = 0;
    for sub in cli.get_subcommands().filter(|s| !s.is_hide_set()) {
        let name = sub.get_name();
        let help = stdout(&[name, "--help"]);
        let example = help
            .split_once("Example")
            .map(|(_, rest)| rest)
            .unwrap_or_else(|| panic!("quadctl {name} --help has no example:\n{help}"));
        assert!(
            example.contains(&format!("quadctl {name}")),
            "quadctl {name}: the example does not run {name}:\n{help}"
        );
        n += 1;
    }
    assert!(n >= 12, "only {n} subcommands");
}

/// `quadctl faults --only refusals,stale` (a few seconds) with stderr on a
/// pseudo-terminal (`script`) and on a pipe.
#[test]
fn a_long_command_draws_a_bar_on_a_terminal_and_plain_lines_otherwise() {
    let dir = scratch("progress");
    let runs = dir.join("runs");
    let args = [
        "faults",
        "--only",
        "refusals,stale",
        "--runs-dir",
        runs.to_str().unwrap(),
    ];

    let plain = run_quadctl(&args, &dir, Duration::from_secs(120));
    let err = String::from_utf8_lossy(&plain.stderr);
    assert!(plain.status.success(), "{err}");
    assert!(err.contains("[faults] 1/2 refusals (elapsed"), "{err}");
    assert!(err.contains("[faults] 2/2 stale (elapsed"), "{err}");
    assert!(err.contains(", ETA "), "{err}");
    assert!(err.contains("[faults] 2/2 done in"), "{err}");
    assert!(!err.contains('\r') && !err.contains('\x1b'), "{err:?}");

    if Command::new("script").arg("--version").output().is_err() {
        eprintln!("SKIPPED the terminal half: no `script` (util-linux) to make a pty");
        return;
    }
    // script -q: no banner; -e: its exit status; -c: the command. The
    // terminal's output is what `script` prints on its stdout.
    let cmd = format!(
        "TERM=xterm COLUMNS=120 {} {} 2>&1 >/dev/null",
        quadctl().display(),
        args.join(" ")
    );
    let out = Command::new("script")
        .args(["-qec", &cmd, "/dev/null"])
        .current_dir(&dir)
        .output()
        .expect("script");
    let tty = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{tty}");
    assert!(tty.contains("faults ["), "no bar drawn: {tty:?}");
    assert!(tty.contains("ETA"), "{tty:?}");
    assert!(tty.contains('\x1b'), "the bar redraws in place: {tty:?}");
    assert!(
        !tty.contains("[faults] 1/2"),
        "plain lines on a terminal: {tty:?}"
    );
}

/// The runnable examples (`services/examples/`, `services/core/examples/`)
/// run and print what their doc comments promise. `cargo test --workspace`
/// builds them beside the binaries.
#[test]
fn the_examples_run() {
    let examples = std::path::Path::new(env!("CARGO_BIN_EXE_quadctl"))
        .parent()
        .unwrap()
        .join("examples");
    let run = |name: &str, args: &[&str]| -> String {
        let exe = examples.join(name);
        assert!(
            exe.exists(),
            "{} is missing: the examples are built by `cargo test --workspace` \
             (or `cargo build --workspace --examples`)",
            exe.display()
        );
        let out = std::process::Command::new(&exe)
            .args(args)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout).to_string();
        assert!(
            out.status.success(),
            "{name}: {text}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        text
    };
    // Section 4.3 from −30°: tilt under 1° and yaw 7–8° after 5 s (README).
    let trace = run("observer_from_minus_30", &["5"]);
    let last: Vec<f64> = trace
        .lines()
        .last()
        .unwrap()
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect();
    assert_eq!(last[0], 5.0, "{trace}");
    assert!(last[1].abs() < 1.0 && last[2].abs() < 1.0, "{trace}");
    assert!((6.5..8.5).contains(&last[3].abs()), "{trace}");

    let pubsub = run("one_topic_pubsub", &["200"]);
    assert!(pubsub.contains("received 200 of 200"), "{pubsub}");
    assert!(!pubsub.contains("gap"), "{pubsub}");

    // The cut trial 15 with config/observer-broad.toml: the figure
    // services/tests/broad.rs bounds (< 4.5°).
    let csv = run("estimate_csv", &[]);
    let total: f64 = csv
        .split("RMSE total ")
        .nth(1)
        .and_then(|r| r.split('°').next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{csv}"));
    assert!(total < 4.5, "{csv}");
}

#[test]
fn a_soak_of_a_bad_length_or_pyulog_without_a_soak_is_a_usage_error() {
    for (args, says) in [
        (&["faults", "--soak", "5"][..], "a soak lasts 10 s to 24 h"),
        (
            &["faults", "--soak", "inf"][..],
            "a soak lasts 10 s to 24 h",
        ),
        (&["faults", "--soak", "half an hour"][..], "invalid float"),
        (&["faults", "--pyulog", "python3"][..], "--soak"),
        (
            &["faults", "--soak", "60", "--only", "kill"][..],
            "cannot be used with",
        ),
    ] {
        let out = run_quadctl(args, &std::env::temp_dir(), Duration::from_secs(30));
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
    }
}

#[test]
fn replay_of_a_missing_or_foreign_log_is_a_usage_error_naming_it() {
    let dir = scratch("replay-bad");
    std::fs::write(dir.join("not.ulg"), b"garbage, not a flight log").unwrap();
    std::fs::write(dir.join("config.toml"), b"base = \"default\"\n").unwrap();
    let empty_dir = dir.join("empty");
    std::fs::create_dir_all(&empty_dir).unwrap();
    let default = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/default.toml");
    for (args, says) in [
        (
            &["replay", "missing.ulg"][..],
            "missing.ulg: no such flight log",
        ),
        (&["replay", "empty"][..], "empty: no flight.ulg in it"),
        (&["replay", "not.ulg"][..], "not.ulg: not a ULog file"),
        (
            &[
                "replay",
                "not.ulg",
                "--config",
                default,
                "--set",
                "observer.k1=-1",
            ][..],
            "observer.k1",
        ),
    ] {
        let out = run_quadctl(args, &dir, Duration::from_secs(30));
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
    }
}
