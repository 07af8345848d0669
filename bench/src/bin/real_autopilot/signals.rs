//! Ctrl-C and SIGTERM end the run cleanly: the handler only sets a flag;
//! every wait of the harness checks it and returns
//! [`HarnessError::Interrupted`], and the guards (the autopilot instance,
//! the launched stack) stop what they started as they drop. One run at a
//! time: the autopilot's ports are fixed, so a lock file serialises runs.

use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::error::HarnessError;

static INTERRUPTED: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    INTERRUPTED.store(true, Ordering::SeqCst);
}

pub fn install() {
    for s in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
        // SAFETY: the handler only stores to an atomic (async-signal-safe).
        unsafe {
            libc::signal(
                s,
                on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t,
            );
        }
    }
}

pub fn check() -> Result<(), HarnessError> {
    if INTERRUPTED.load(Ordering::SeqCst) {
        Err(HarnessError::Interrupted)
    } else {
        Ok(())
    }
}

/// Sleeps `d`, waking every 50 ms to check for a signal.
pub fn nap(d: Duration) -> Result<(), HarnessError> {
    let end = Instant::now() + d;
    loop {
        check()?;
        let now = Instant::now();
        if now >= end {
            return Ok(());
        }
        std::thread::sleep((end - now).min(Duration::from_millis(50)));
    }
}

/// Polls `f` every 50 ms until it gives Some or `timeout` passes.
pub fn wait_for<T>(
    timeout: Duration,
    mut f: impl FnMut() -> Option<T>,
) -> Result<Option<T>, HarnessError> {
    let end = Instant::now() + timeout;
    loop {
        check()?;
        if let Some(v) = f() {
            return Ok(Some(v));
        }
        if Instant::now() >= end {
            return Ok(None);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The exclusive lock of one run (released when the file closes).
pub struct RunLock(#[allow(dead_code)] std::fs::File);

pub fn lock() -> Result<RunLock, HarnessError> {
    let path = std::env::temp_dir().join("real_autopilot.lock");
    let f = std::fs::File::create(&path)
        .map_err(|e| HarnessError::Harness(format!("{}: {e}", path.display())))?;
    // SAFETY: flock on a descriptor this function owns.
    if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
        eprintln!(
            "waiting for another real_autopilot run to finish (lock {})",
            path.display()
        );
        loop {
            check()?;
            // SAFETY: as above.
            if unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } == 0 {
                break;
            }
            std::thread::sleep(Duration::from_millis(200));
        }
    }
    Ok(RunLock(f))
}
