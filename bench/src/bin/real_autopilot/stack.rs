//! The stack under test, through `quadctl` as a user runs it: `calibrate
//! gyro|accel` against the autopilot, then `launch` (preflight, then
//! ingest, estimator, controller, actuator, logger, telemetry under the
//! supervisor) in a process group of its own, stopped with the group
//! (SIGTERM, then SIGKILL) when the [`Stack`] drops.

use std::fs::File;
use std::os::unix::process::CommandExt;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::error::HarnessError;
use crate::signals;

fn tail(path: &Path, lines: usize) -> String {
    let s = std::fs::read_to_string(path).unwrap_or_default();
    let v: Vec<&str> = s.lines().collect();
    v[v.len().saturating_sub(lines)..].join("\n")
}

fn log_file(path: &Path) -> Result<(File, File), HarnessError> {
    let f = File::options()
        .create(true)
        .append(true)
        .open(path)
        .map_err(|e| HarnessError::Harness(format!("{}: {e}", path.display())))?;
    let g = f
        .try_clone()
        .map_err(|e| HarnessError::Harness(format!("{}: {e}", path.display())))?;
    Ok((f, g))
}

/// Runs `quadctl calibrate <what>` into `vehicle` (an overlay: the keys
/// are written into it), its output appended to `log`.
pub fn calibrate(
    quadctl: &Path,
    what: &str,
    vehicle: &Path,
    overrides: &[String],
    duration_s: f64,
    log: &Path,
) -> Result<(), HarnessError> {
    let (out, err) = log_file(log)?;
    let mut child = Command::new(quadctl)
        .args(["calibrate", what, "--config"])
        .arg(vehicle)
        .args(["--duration-s", &format!("{duration_s}")])
        .args(overrides.iter().flat_map(|o| ["--set", o.as_str()]))
        .stdin(Stdio::null())
        .stdout(out)
        .stderr(err)
        .spawn()
        .map_err(|e| HarnessError::Harness(format!("{}: {e}", quadctl.display())))?;
    let status = wait_child(&mut child, Duration::from_secs_f64(duration_s + 30.0))?;
    match status {
        Some(s) if s.success() => Ok(()),
        other => Err(HarnessError::Harness(format!(
            "quadctl calibrate {what} failed ({}):\n{}",
            other.map_or("timed out".to_string(), |s| s.to_string()),
            tail(log, 8)
        ))),
    }
}

fn wait_child(
    child: &mut Child,
    timeout: Duration,
) -> Result<Option<std::process::ExitStatus>, HarnessError> {
    let end = Instant::now() + timeout;
    loop {
        if let Some(s) = child.try_wait().ok().flatten() {
            return Ok(Some(s));
        }
        if signals::check().is_err() || Instant::now() >= end {
            let _ = child.kill();
            let _ = child.wait();
            signals::check()?;
            return Ok(None);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// `quadctl launch`, running.
pub struct Stack {
    child: Option<Child>,
}

impl Stack {
    /// Starts `quadctl launch` and waits until its preflight passed and the
    /// pipeline started (the launcher's "launched instance" line).
    pub fn launch(
        quadctl: &Path,
        vehicle: &Path,
        overrides: &[String],
        run_dir: &Path,
        log: &Path,
    ) -> Result<Stack, HarnessError> {
        let (out, err) = log_file(log)?;
        let mut cmd = Command::new(quadctl);
        // SAFETY: prctl in the child before exec, async-signal-safe: the
        // launcher gets SIGTERM if the harness dies without its guards
        // (SIGKILL), and stops the pipeline.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                Ok(())
            });
        }
        let child = cmd
            .args(["launch", "--config"])
            .arg(vehicle)
            .arg("--run-dir")
            .arg(run_dir)
            .args(overrides.iter().flat_map(|o| ["--set", o.as_str()]))
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            // its own group: the terminal's Ctrl-C reaches the harness only,
            // which stops the whole group
            .process_group(0)
            .spawn()
            .map_err(|e| HarnessError::Harness(format!("{}: {e}", quadctl.display())))?;
        let mut stack = Stack { child: Some(child) };
        let started = signals::wait_for(Duration::from_secs(30), || {
            if let Some(s) = stack.exited() {
                return Some(Err(s));
            }
            std::fs::read_to_string(log)
                .ok()
                .filter(|s| s.contains("launched instance"))
                .map(|_| Ok(()))
        })?;
        match started {
            Some(Ok(())) => Ok(stack),
            Some(Err(status)) => Err(HarnessError::Harness(format!(
                "quadctl launch exited ({status}):\n{}",
                tail(log, 16)
            ))),
            None => Err(HarnessError::Harness(format!(
                "quadctl launch did not start the pipeline within 30 s:\n{}",
                tail(log, 16)
            ))),
        }
    }

    /// kill -9 of the pipeline process `role` (`quadctl process <role>`,
    /// in the launcher's process group): its pid, or why not.
    pub fn kill(&self, role: &str) -> Result<u32, String> {
        let group = self.child.as_ref().ok_or("the stack is not running")?.id();
        let pid = pipeline_pid(group, role).ok_or_else(|| format!("no running {role} process"))?;
        // SAFETY: a signal to a child of this harness's launcher.
        if unsafe { libc::kill(pid as libc::pid_t, libc::SIGKILL) } != 0 {
            return Err(format!("kill {pid}: {}", std::io::Error::last_os_error()));
        }
        Ok(pid)
    }

    /// The launcher's exit status, if it has ended.
    pub fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.child.as_mut()?.try_wait().ok().flatten()
    }

    /// SIGTERM to the group (the launcher stops its children), SIGKILL to
    /// whatever is left after 5 s.
    pub fn stop(&mut self) {
        let Some(mut child) = self.child.take() else {
            return;
        };
        let pg = child.id() as libc::pid_t;
        // SAFETY: signals to the process group this harness created.
        unsafe {
            libc::killpg(pg, libc::SIGTERM);
        }
        let end = Instant::now() + Duration::from_secs(5);
        while Instant::now() < end {
            if child.try_wait().ok().flatten().is_some() {
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        // SAFETY: as above; the children may outlive the launcher briefly.
        unsafe {
            libc::killpg(pg, libc::SIGKILL);
        }
        let _ = child.wait();
    }
}

impl Drop for Stack {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The process in group `group` whose command line is `… process <role> …`
/// (read from /proc: the launcher does not publish its children's pids).
fn pipeline_pid(group: u32, role: &str) -> Option<u32> {
    std::fs::read_dir("/proc").ok()?.flatten().find_map(|e| {
        let pid: u32 = e.file_name().to_str()?.parse().ok()?;
        let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
        // "pid (comm) state ppid pgrp …": comm may hold spaces, so after ')'
        let pgrp: u32 = stat
            .rsplit_once(')')?
            .1
            .split_whitespace()
            .nth(2)?
            .parse()
            .ok()?;
        let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
        let args: Vec<&[u8]> = cmdline.split(|b| *b == 0).collect();
        let is_role = args
            .windows(2)
            .any(|w| w[0] == b"process" && w[1] == role.as_bytes());
        (pgrp == group && is_role).then_some(pid)
    })
}
