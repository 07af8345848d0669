//! Shared helpers of the integration tests: run `quadctl`, unique folders
//! and instance names, children that die with the test.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

pub fn quadctl() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_quadctl"))
}

/// A fresh folder for one test under the system temp dir.
pub fn scratch(name: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!("quad-it-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&p);
    std::fs::create_dir_all(&p).expect("scratch dir");
    p
}

/// The run folder a flight with `--runs-dir runs` made in `dir` (its only one).
pub fn only_run(dir: &Path) -> PathBuf {
    std::fs::read_dir(dir.join("runs"))
        .expect("runs folder")
        .next()
        .expect("a run folder")
        .expect("readable")
        .path()
}

/// An iceoryx2 instance name no other test uses.
pub fn instance(name: &str) -> String {
    format!("it-{name}-{}", std::process::id())
}

/// Runs quadctl to completion with a timeout; panics with its output on timeout.
pub fn run_quadctl(args: &[&str], cwd: &Path, timeout: Duration) -> Output {
    let mut child = Command::new(quadctl())
        .args(args)
        .current_dir(cwd)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn quadctl");
    let start = Instant::now();
    loop {
        if let Some(_status) = child.try_wait().expect("wait") {
            return child.wait_with_output().expect("output");
        }
        if start.elapsed() > timeout {
            let _ = child.kill();
            let out = child.wait_with_output().expect("output");
            panic!(
                "quadctl {args:?} timed out after {timeout:?}\nstdout:\n{}\nstderr:\n{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A child process killed when the guard drops (a failing test leaves nothing behind).
pub struct Guard(pub Option<Child>);

impl Guard {
    pub fn spawn(cmd: &mut Command) -> Guard {
        Guard(Some(cmd.spawn().expect("spawn")))
    }

    /// Waits for the child to exit on its own, up to `timeout`.
    pub fn wait(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let start = Instant::now();
        let child = self.0.as_mut()?;
        loop {
            if let Ok(Some(s)) = child.try_wait() {
                return Some(s);
            }
            if start.elapsed() > timeout {
                return None;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        if let Some(mut c) = self.0.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Waits until `path` holds a complete (newline-terminated) file.
pub fn wait_file(path: &Path, timeout: Duration) -> String {
    let start = Instant::now();
    loop {
        if let Ok(s) = std::fs::read_to_string(path) {
            if s.ends_with('\n') {
                return s;
            }
        }
        assert!(
            start.elapsed() < timeout,
            "{} did not appear",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Prints a fault campaign's table and fails, naming every missed target,
/// unless it ran trials and met them all.
pub fn check(r: &flight_faults::Report, what: &str) {
    let table = r.to_table();
    eprintln!("{what}\n{table}");
    assert!(
        r.passed(),
        "{what}: targets missed:\n{}\n\n{table}",
        r.failures().join("\n")
    );
    assert!(!r.trials.is_empty(), "{what}: no trials");
}

#[path = "pyenv.rs"]
mod pyenv;

/// The Python interpreter of `target/pyenv` ([`pyenv::python_in`]), the
/// target folder found above the quadctl binary.
pub fn python() -> Result<PathBuf, String> {
    // target/<profile>/quadctl → target/
    let target = quadctl()
        .parent()
        .and_then(Path::parent)
        .map(Path::to_path_buf)
        .ok_or("no target folder above the quadctl binary")?;
    pyenv::python_in(&target)
}

/// [`python`], or None after printing why when `QUAD_SKIP_PYTHON=1`;
/// panics otherwise (the interoperability checks are part of the suite).
pub fn python_or_skip() -> Option<PathBuf> {
    match python() {
        Ok(p) => Some(p),
        Err(why) if std::env::var("QUAD_SKIP_PYTHON").as_deref() == Ok("1") => {
            eprintln!("SKIPPED (QUAD_SKIP_PYTHON=1): {why}");
            None
        }
        Err(why) => panic!("{why}\n(set QUAD_SKIP_PYTHON=1 to skip the Python checks)"),
    }
}
