//! The readers of outside bytes on crafted input: the committed seed corpora
//! of the fuzz targets (fuzz/seeds/<target>/) replayed through the same
//! checks on stable (the fuzzers themselves need nightly: fuzz/), and
//! `quadctl plot` on the crafted ULog under a 100 MB address-space
//! limit: a clear error naming the byte offset, quickly, no abort.

mod common;

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use flight_faults::readers::{check_config, check_csv, check_ulog};

fn seeds(target: &str) -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../fuzz/seeds")
        .join(target);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("dir entry").path())
        .collect();
    files.sort();
    assert!(files.len() >= 3, "{}: too few seeds", dir.display());
    files
}

fn replay(target: &str, check: fn(&[u8])) {
    for f in seeds(target) {
        let bytes = std::fs::read(&f).expect("seed");
        // every prefix too: truncation is the commonest damage
        for cut in [
            bytes.len(),
            bytes.len() / 2,
            bytes.len().saturating_sub(1),
            17,
        ] {
            check(&bytes[..cut.min(bytes.len())]);
        }
    }
}

#[test]
fn ulog_seeds_replay_through_the_reader() {
    replay("ulog", check_ulog);
}

#[test]
fn config_seeds_replay_through_the_reader() {
    replay("config", check_config);
}

#[test]
fn csv_seeds_replay_through_the_reader() {
    replay("csv", check_csv);
}

/// The log: a 16-byte header, flag bits, one format with a field
/// `float[4000000000] x`, its subscription and one row.
fn crafted_ulog() -> Vec<u8> {
    let msg = |kind: u8, p: &[u8]| {
        let mut m = (p.len() as u16).to_le_bytes().to_vec();
        m.push(kind);
        m.extend_from_slice(p);
        m
    };
    let mut b = vec![0x55, 0x4c, 0x6f, 0x67, 0x01, 0x12, 0x35, 0x01];
    b.extend_from_slice(&1000u64.to_le_bytes());
    b.extend(msg(b'B', &[0; 40]));
    b.extend(msg(
        b'F',
        b"attitude:uint64_t timestamp;float[4000000000] x;",
    ));
    b.extend(msg(b'A', b"\x00\x00\x00attitude"));
    b.extend(msg(b'D', &[0; 26]));
    b
}

/// Runs quadctl with its address space limited to `limit_bytes`.
fn quadctl_limited(args: &[&str], limit_bytes: u64) -> (std::process::Output, Duration) {
    let mut cmd = Command::new(common::quadctl());
    cmd.args(args).stdout(Stdio::piped()).stderr(Stdio::piped());
    // SAFETY: setrlimit is async-signal-safe; nothing else runs in the child.
    unsafe {
        cmd.pre_exec(move || {
            let lim = libc::rlimit {
                rlim_cur: limit_bytes,
                rlim_max: limit_bytes,
            };
            if libc::setrlimit(libc::RLIMIT_AS, &lim) != 0 {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let start = Instant::now();
    let out = cmd.output().expect("run quadctl");
    (out, start.elapsed())
}

#[test]
fn plot_of_a_huge_array_count_is_a_quick_error_under_100_mb() {
    let dir = common::scratch("crafted-ulog");
    let log = dir.join("crafted.ulg");
    let bytes = crafted_ulog();
    assert!(bytes.len() < 160, "{} bytes", bytes.len());
    std::fs::write(&log, &bytes).unwrap();
    let log_s = log.to_str().unwrap();
    for args in [
        vec!["plot", log_s, "--out", dir.to_str().unwrap()],
        vec!["export", log_s, "--csv", dir.to_str().unwrap()],
    ] {
        let (out, took) = quadctl_limited(&args, 100 << 20);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(
            out.status.code(),
            Some(2),
            "{args:?}: {:?} (a signal = an abort)\n{err}",
            out.status
        );
        // the F message starts after the header (16) and the flag bits (3 + 40)
        assert!(
            err.contains("crafted.ulg")
                && err.contains("byte 59")
                && err.contains("x (float[4000000000])"),
            "{args:?}: {err}"
        );
        // Quick: no walk over the 4e9 elements (minutes). The bound holds a
        // process start on a loaded machine and a host stall (up to 180 ms
        // here), so it is loose; the memory limit is the sharp check.
        assert!(took < Duration::from_secs(5), "{args:?} took {took:?}");
    }
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn a_config_file_with_a_bad_value_names_its_key() {
    let dir = common::scratch("crafted-config");
    let cfg = dir.join("bad.toml");
    std::fs::write(&cfg, "base = \"default\"\n[observer]\nk1 = \"fast\"\n").unwrap();
    let out = common::run_quadctl(
        &["fly", "--lockstep", "--config", cfg.to_str().unwrap()],
        &dir,
        Duration::from_secs(20),
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("bad.toml") && err.contains("observer.k1"),
        "{err}"
    );
    // a file that is not a configuration at all is refused before parsing
    std::fs::write(&cfg, vec![b'#'; 2 << 20]).unwrap();
    let out = common::run_quadctl(
        &["fly", "--lockstep", "--config", cfg.to_str().unwrap()],
        &dir,
        Duration::from_secs(20),
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("larger than 1048576 bytes"), "{err}");
    let _ = std::fs::remove_dir_all(dir);
}
