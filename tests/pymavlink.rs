//! The simulated Pixhawk speaks MAVLink that pymavlink — an independent
//! implementation — decodes: HEARTBEAT, HIGHRES_IMU (rate, `time_usec`,
//! `fields_updated`), RC_CHANNELS at 50 Hz, SERVO_OUTPUT_RAW with what it
//! applied, STATUSTEXT events, and it answers SET_MESSAGE_INTERVAL,
//! TIMESYNC, arm/disarm and SET_ACTUATOR_CONTROL_TARGET, over the
//! pseudo-terminal and over UDP.

mod common;

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::*;
use serde_json::Value;

fn python_check(py: &Path, args: &[String]) -> Option<Value> {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/pymavlink_check.py");
    let out = Command::new(py)
        .arg(script)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .output();
    let out = match out {
        Ok(o) => o,
        Err(e) => {
            return skip_or_fail(&format!("cannot run {}: {e}", py.display()));
        }
    };
    let stdout = String::from_utf8_lossy(&out.stdout);
    let v: Value = serde_json::from_str(stdout.trim()).unwrap_or_else(|e| {
        panic!(
            "pymavlink_check.py printed no JSON ({e}):\n{stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    if let Some(err) = v.get("error") {
        return skip_or_fail(&err.to_string());
    }
    Some(v)
}

fn skip_or_fail(why: &str) -> Option<Value> {
    if std::env::var("QUAD_SKIP_PYTHON").as_deref() == Ok("1") {
        eprintln!("SKIPPED (QUAD_SKIP_PYTHON=1): {why}");
        None
    } else {
        panic!("{why} (set QUAD_SKIP_PYTHON=1 to skip)");
    }
}

fn assert_all_checks(v: &Value) {
    let checks = v["checks"].as_object().expect("checks");
    let failed: Vec<&String> = checks
        .iter()
        .filter(|(_, ok)| *ok != true)
        .map(|(k, _)| k)
        .collect();
    assert!(
        failed.is_empty(),
        "pymavlink checks failed: {failed:?}\n{v:#}"
    );
    assert!(checks.len() >= 15, "{v:#}");
}

/// The sim's process, then (dropped after it) its doorbells.
struct Sim {
    _process: Guard,
    _bells: ipc_types::doorbell::BellsGuard,
}

fn start_sim(name: &str, extra: &[String]) -> (Sim, String) {
    let dir = scratch(name);
    let link = dir.join("link.url");
    let mut cmd = Command::new(quadctl());
    cmd.args(["process", "sim", "--duration-s", "10", "--link-file"])
        .arg(&link)
        .args([
            "--set",
            &format!("pipeline.instance=\"{}\"", instance(name)),
        ])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::inherit());
    let guard = Sim {
        _process: Guard::spawn(&mut cmd),
        _bells: ipc_types::doorbell::BellsGuard::new(&instance(name)),
    };
    let url = wait_file(&link, Duration::from_secs(10))
        .lines()
        .next()
        .unwrap()
        .to_string();
    (guard, url)
}

#[test]
fn pymavlink_decodes_the_simulated_pixhawk_over_a_pseudo_terminal() {
    let Some(py) = python_or_skip() else { return };
    let (_sim, url) = start_sim("pymav-pty", &[]);
    // serial:/dev/pts/N:921600
    let rest = url.strip_prefix("serial:").expect("a serial URL");
    let (dev, baud) = rest.rsplit_once(':').unwrap();
    if let Some(v) = python_check(&py, &[dev.to_string(), baud.to_string()]) {
        assert_all_checks(&v);
    }
}

#[test]
fn pymavlink_decodes_the_simulated_pixhawk_over_udp() {
    let Some(py) = python_or_skip() else { return };
    // Ports from the pid so parallel runs do not collide.
    let base = 20_000 + (std::process::id() % 20_000) as u16;
    let (sim_port, gcs_port) = (base, base + 1);
    let (_sim, url) = start_sim(
        "pymav-udp",
        &[
            "--set".into(),
            "autopilot.transport=\"udp\"".into(),
            "--set".into(),
            format!("autopilot.udp_bind=\"127.0.0.1:{sim_port}\""),
            "--set".into(),
            format!("autopilot.udp_remote=\"127.0.0.1:{gcs_port}\""),
        ],
    );
    assert_eq!(url, format!("udpin:127.0.0.1:{gcs_port}"));
    if let Some(v) = python_check(&py, &[format!("udpin:127.0.0.1:{gcs_port}")]) {
        assert_all_checks(&v);
    }
}
