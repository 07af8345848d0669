//! The tests' Python: a virtual environment in the target folder with the
//! pinned interoperability packages (pymavlink, pyulog), made once. Shared
//! by `common` and the tests outside the services package (real_autopilot).

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// The Python packages the interoperability tests talk to, pinned.
pub const PYTHON_PACKAGES: [&str; 3] = ["pymavlink==2.4.50", "pyserial==3.5", "pyulog==1.3.0"];

/// The Python interpreter of `target/pyenv`, a virtual environment with
/// [`PYTHON_PACKAGES`] that the first test to need it creates (PEP 668
/// refuses a system-wide pip install on current Debian and Ubuntu). Test
/// binaries run in parallel: an exclusive lock on `target/pyenv.lock`
/// makes one create it while the others wait, and the environment counts
/// as ready only once its marker names the pinned packages (a half-made
/// one from a killed run is made again). With `QUAD_SKIP_PYTHON=1` it is
/// not created: Err unless it already exists.
pub fn python_in(target: &Path) -> Result<PathBuf, String> {
    use std::os::fd::AsRawFd;
    let env = target.join("pyenv");
    let marker = env.join("quad-packages.txt");
    let wanted = PYTHON_PACKAGES.join("\n") + "\n";
    let py = env.join("bin").join("python3");
    let ready = || std::fs::read_to_string(&marker).is_ok_and(|s| s == wanted) && py.exists();
    if ready() {
        return Ok(py);
    }
    if std::env::var("QUAD_SKIP_PYTHON").as_deref() == Ok("1") {
        return Err(format!(
            "{} not created (QUAD_SKIP_PYTHON=1)",
            env.display()
        ));
    }
    let lock_path = target.join("pyenv.lock");
    let lock =
        std::fs::File::create(&lock_path).map_err(|e| format!("{}: {e}", lock_path.display()))?;
    // SAFETY: flock on a descriptor this function owns; released on close.
    if unsafe { libc::flock(lock.as_raw_fd(), libc::LOCK_EX) } != 0 {
        return Err(format!(
            "{}: flock: {}",
            lock_path.display(),
            std::io::Error::last_os_error()
        ));
    }
    if ready() {
        return Ok(py);
    }
    eprintln!(
        "python: creating {} with {} (first use; later runs reuse it)",
        env.display(),
        PYTHON_PACKAGES.join(" ")
    );
    let _ = std::fs::remove_dir_all(&env);
    let run = |cmd: &mut Command, what: &str| -> Result<(), String> {
        let out = cmd
            .stdin(Stdio::null())
            .output()
            .map_err(|e| format!("{what}: {e}"))?;
        if out.status.success() {
            Ok(())
        } else {
            Err(format!(
                "{what} failed ({}):\n{}{}",
                out.status,
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            ))
        }
    };
    run(
        Command::new("python3").args(["-m", "venv"]).arg(&env),
        "python3 -m venv",
    )?;
    run(
        Command::new(&py)
            .args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "--disable-pip-version-check",
            ])
            .args(PYTHON_PACKAGES),
        "pip install",
    )?;
    std::fs::write(&marker, wanted).map_err(|e| format!("{}: {e}", marker.display()))?;
    Ok(py)
}
