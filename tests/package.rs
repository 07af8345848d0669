//! The Debian package of the companion computer (`cargo deb -p services`):
//! built from the binaries this test run already has, installed with
//! `dpkg --root` into an empty temporary root (maintainer scripts run
//! there, chrootless, with DPKG_ROOT), every file in place, the
//! `quadrotor` user in `dialout`; removal keeps the configuration, purge
//! deletes it. Skips, saying why, without `cargo deb` or `dpkg`
//! (`.ci/run` installs cargo-deb).

mod common;

use std::path::Path;
use std::process::Command;

use common::*;

fn ok(cmd: &mut Command, what: &str) -> String {
    let out = cmd.output().unwrap_or_else(|e| panic!("{what}: {e}"));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{what}: {}\n{text}", out.status);
    text
}

fn available(cmd: &str, args: &[&str]) -> bool {
    Command::new(cmd)
        .args(args)
        .output()
        .is_ok_and(|o| o.status.success())
}

/// A root with just what the maintainer scripts read: the account files
/// (root, and dialout as Debian numbers it) and an empty dpkg database.
fn empty_root(root: &Path) {
    for d in ["etc", "var/lib/dpkg/info", "var/lib/dpkg/updates"] {
        std::fs::create_dir_all(root.join(d)).unwrap();
    }
    let files = [
        ("etc/passwd", "root:x:0:0:root:/root:/bin/sh\n"),
        ("etc/group", "root:x:0:\ndialout:x:20:\n"),
        ("etc/shadow", "root:*:19000:0:99999:7:::\n"),
        ("etc/gshadow", "root:*::\ndialout:*::\n"),
        ("var/lib/dpkg/status", ""),
        ("var/lib/dpkg/available", ""),
    ];
    for (f, text) in files {
        std::fs::write(root.join(f), text).unwrap();
    }
}

fn dpkg(root: &Path, args: &[&str]) -> String {
    ok(
        Command::new("dpkg")
            .arg(format!("--root={}", root.display()))
            .args([
                "--force-script-chrootless",
                "--force-not-root",
                "--force-depends",
                "--log=/dev/null",
            ])
            .args(args),
        &format!("dpkg {args:?}"),
    )
}

#[test]
fn the_package_installs_every_file_and_removal_keeps_the_configuration() {
    if !available("cargo", &["deb", "--version"]) {
        eprintln!(
            "SKIPPED: no cargo-deb (`cargo install cargo-deb --locked`; .ci/run installs it)"
        );
        return;
    }
    if !available("dpkg", &["--version"]) || !available("useradd", &["--help"]) {
        eprintln!("SKIPPED: no dpkg or useradd (not a Debian-like system)");
        return;
    }
    let dir = scratch("package");
    let deb = dir.join("quadrotor.deb");
    // The binaries of this test run (their profile), not a release build.
    let bin_dir = quadctl().parent().unwrap().to_path_buf();
    let profile = match bin_dir.file_name().and_then(|s| s.to_str()) {
        Some("debug") => "dev",
        Some(p) => p,
        None => panic!("no profile folder above {}", bin_dir.display()),
    }
    .to_string();
    let manifest = concat!(env!("CARGO_MANIFEST_DIR"), "/Cargo.toml");
    ok(
        Command::new("cargo")
            .args([
                "deb",
                "-p",
                "services",
                "--no-build",
                "--no-strip",
                "--fast",
            ])
            .args(["--profile", &profile, "--manifest-path", manifest])
            .arg("--output")
            .arg(&deb),
        "cargo deb",
    );

    let root = dir.join("root");
    empty_root(&root);
    dpkg(&root, &["--install", deb.to_str().unwrap()]);
    let unit = ["lib", "usr/lib"]
        .iter()
        .map(|p| root.join(p).join("systemd/system/quadrotor.service"))
        .find(|p| p.exists())
        .expect("the systemd unit");
    let mut files: Vec<String> = vec!["usr/bin/quadctl".into()];
    for b in [
        "ingest",
        "estimator",
        "controller",
        "actuator",
        "telemetry",
        "logger",
        "pixhawk_sim",
    ] {
        files.push(format!("usr/lib/quadrotor/{b}"));
    }
    let configs = [
        "default.toml",
        "companion.toml",
        "flight-robust.toml",
        "observer-broad.toml",
        "px4-sitl.toml",
        "ardupilot-sitl.toml",
    ];
    for c in configs {
        files.push(format!("etc/quadrotor/{c}"));
    }
    files.push("usr/share/doc/quadrotor/deployment.md".into());
    for f in &files {
        assert!(root.join(f).is_file(), "{f} not installed");
    }
    let out = ok(
        Command::new(root.join("usr/bin/quadctl")).arg("--version"),
        "installed quadctl",
    );
    assert!(out.contains("sample layout version"), "{out}");
    for (f, want) in configs.iter().zip([
        "default",
        "companion",
        "flight-robust",
        "observer-broad",
        "px4-sitl",
        "ardupilot-sitl",
    ]) {
        let repo = std::fs::read_to_string(format!(
            "{}/../config/{want}.toml",
            env!("CARGO_MANIFEST_DIR")
        ))
        .unwrap();
        assert_eq!(
            std::fs::read_to_string(root.join("etc/quadrotor").join(f)).unwrap(),
            repo,
            "{f}"
        );
    }
    let unit_text = std::fs::read_to_string(&unit).unwrap();
    for line in [
        "ExecStart=/usr/bin/quadctl launch --config /etc/quadrotor/companion.toml",
        "User=quadrotor",
        "LimitRTPRIO=99",
        "LimitMEMLOCK=infinity",
    ] {
        assert!(unit_text.contains(line), "unit without {line:?}");
    }
    let conffiles =
        std::fs::read_to_string(root.join("var/lib/dpkg/info/quadrotor.conffiles")).unwrap();
    for c in configs {
        assert!(
            conffiles.contains(&format!("/etc/quadrotor/{c}")),
            "{conffiles}"
        );
    }
    // the postinst: a system user and group, in dialout, owning the state
    let passwd = std::fs::read_to_string(root.join("etc/passwd")).unwrap();
    let user = passwd
        .lines()
        .find(|l| l.starts_with("quadrotor:"))
        .unwrap_or_else(|| panic!("no quadrotor user:\n{passwd}"));
    let uid: u32 = user.split(':').nth(2).unwrap().parse().unwrap();
    assert!(uid < 1000, "not a system user: {user}");
    let group = std::fs::read_to_string(root.join("etc/group")).unwrap();
    let dialout = group.lines().find(|l| l.starts_with("dialout:")).unwrap();
    assert!(
        dialout
            .split(':')
            .nth(3)
            .unwrap()
            .split(',')
            .any(|m| m == "quadrotor"),
        "{group}"
    );
    assert!(root.join("var/lib/quadrotor").is_dir());

    // removal: programs gone, configuration kept
    dpkg(&root, &["--remove", "quadrotor"]);
    assert!(
        !root.join("usr/bin/quadctl").exists(),
        "quadctl left after removal"
    );
    assert!(!unit.exists(), "unit left after removal");
    for c in configs {
        assert!(
            root.join("etc/quadrotor").join(c).is_file(),
            "{c} removed with the package"
        );
    }
    let status = dpkg(&root, &["--status", "quadrotor"]);
    assert!(
        status.contains("Status: deinstall ok config-files"),
        "{status}"
    );

    // purge: the configuration goes too
    dpkg(&root, &["--purge", "quadrotor"]);
    for c in configs {
        assert!(
            !root.join("etc/quadrotor").join(c).exists(),
            "{c} left after purge"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
