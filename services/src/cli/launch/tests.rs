//! The preflight's pure checks and the launch configuration.

use std::path::Path;
use std::time::Duration;

use super::link_checks::RateMeter;
use super::*;

#[test]
fn cores_that_do_not_exist_or_are_not_allowed_are_named() {
    let mut c = Config::default_config();
    c.processes.ingest.core = 7;
    c.processes.actuator.core = 1;
    let p = core_problems(&c, 4, |core| core != 1);
    assert_eq!(p.len(), 4, "{p:?}");
    assert!(
        p[0].contains("processes.ingest.core = 7") && p[0].contains("4 online"),
        "{p:?}"
    );
    assert!(
        p.iter()
            .any(|s| s.contains("processes.actuator.core = 1") && s.contains("refused")),
        "{p:?}"
    );
    c.processes.ingest.core = -1;
    for r in [
        &mut c.processes.estimator,
        &mut c.processes.controller,
        &mut c.processes.actuator,
    ] {
        r.core = 3;
    }
    assert!(core_problems(&c, 4, |_| true).is_empty());
    assert!(can_pin(0), "core 0 exists everywhere");
}

#[test]
fn shipped_and_identity_calibrations_are_not_this_vehicles() {
    let d = Config::default_config();
    assert_eq!(
        calibration_problems(&d).len(),
        5,
        "{:?}",
        calibration_problems(&d)
    );
    let mut c = d.clone();
    c.calibration.gyro_bias_rad_s = [0.0; 3];
    c.calibration.mag_scale = [1.0; 3];
    c.calibration.mag_misalignment_rad = [0.0; 3];
    c.calibration.mag_offset = [0.0; 3];
    assert_eq!(calibration_problems(&c).len(), 5);
    c.calibration.gyro_bias_rad_s = [0.0031, -0.0019, 0.0012];
    c.calibration.accel_bias_m_s2 = [0.02, 0.01, -0.05];
    c.calibration.mag_scale = [0.72, 0.70, 0.85];
    c.rc.roll.min_us = 990;
    c.pwm.max_us = 2000;
    assert!(
        calibration_problems(&c).is_empty(),
        "{:?}",
        calibration_problems(&c)
    );
    // an autopilot that calibrates the magnetometer itself (PX4, ArduPilot):
    // the identity is then right, declared so, and nothing asks for more
    c.calibration.mag_scale = [1.0; 3];
    assert_eq!(calibration_problems(&c).len(), 1);
    c.calibration.mag_by_autopilot = true;
    assert!(calibration_problems(&c).is_empty());
    assert!(c.validate().is_empty(), "{:?}", c.validate());
    // ... but not with a calibration of ours on top of the autopilot's
    c.calibration.mag_offset = [0.01, 0.0, 0.0];
    let p = c.validate();
    assert!(
        p.len() == 1 && p[0].starts_with("calibration.mag_by_autopilot = true"),
        "{p:?}"
    );
}

#[test]
fn rate_is_measured_on_the_autopilot_clock_and_a_stall_does_not_decide() {
    let mut m = RateMeter::new(Duration::from_millis(500), 0);
    // 1 kHz for 2 s; the receiver stalls 200 ms in the second window
    // (frames lost), the others are complete.
    for k in 0..2000u64 {
        let t_us = 5_000_000 + k * 1000;
        let rx = k * 1_000_000;
        if (600..800).contains(&k) {
            continue;
        }
        m.push(rx, t_us);
    }
    let r = m.rates_hz();
    assert_eq!(r.len(), 4);
    assert!((r[0] - 1000.0).abs() < 1e-6 && r[1] < 700.0, "{r:?}");
    assert!((m.median_hz() - 1000.0).abs() < 1e-6);
    assert_eq!(
        RateMeter::new(Duration::from_millis(500), 0).median_hz(),
        0.0
    );
}

/// Issue 14 item 2: a vehicle file with a standard transmitter (every
/// channel 1000–2000 µs, trims 1500, throttle from 1000) loads for
/// `launch` although the simulator's script (throttle 971 µs) lies
/// outside it; only the simulator refuses it, naming the key.
#[test]
fn a_standard_transmitter_loads_for_launch_and_only_the_simulator_checks_its_script() {
    let dir = std::env::temp_dir().join(format!("quad-rc-std-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let config_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
    for f in ["default.toml", "companion.toml"] {
        std::fs::copy(config_dir.join(f), dir.join(f)).unwrap();
    }
    let vehicle = dir.join("vehicle.toml");
    let mut text = String::from("base = \"companion.toml\"\n[rc]\n");
    for (name, ch, trim) in [
        ("roll", 1, 1500),
        ("pitch", 2, 1500),
        ("throttle", 3, 1000),
        ("yaw", 4, 1500),
    ] {
        text += &format!(
            "{name} = {{ channel = {ch}, min_us = 1000, trim_us = {trim}, max_us = 2000, reversed = false }}\n"
        );
    }
    std::fs::write(&vehicle, text).unwrap();
    let args = LaunchArgs {
        config: Some(vehicle.clone()),
        overrides: vec![],
        preflight_only: true,
        run_dir: None,
        status_interval_s: 2.0,
    };
    let (c, _) = launch_config(&args).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((c.rc.throttle.min_us, c.rc.roll.trim_us), (1000, 1500));
    assert!(c.validate().is_empty());
    let sim = c.validate_sim().join("\n");
    assert!(
        sim.contains("sim.script.keyframes[0].throttle_us: 971 µs"),
        "{sim}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_console_tells_each_arm_notice_arming_and_failsafe_once() {
    use serde_json::json;
    let mut n = supervision::PilotNotices::default();
    let ctl = |armed: bool, notices: &[&str]| json!({"armed": armed, "arm_notices": notices});
    let act = |s: u32| json!({ "safe_state": s });
    use ipc_types::safe_state::*;
    assert!(n
        .update(Some(&ctl(false, &[])), Some(&act(DISARMED)))
        .is_empty());
    let refusal = "Arming refused: IMU stream below its rate";
    assert_eq!(
        n.update(Some(&ctl(false, &[refusal])), Some(&act(DISARMED))),
        vec![format!("arming: {refusal}")]
    );
    // said once while it stands
    assert!(n.update(Some(&ctl(false, &[refusal])), None).is_empty());
    assert_eq!(
        n.update(Some(&ctl(true, &[])), Some(&act(NOMINAL))),
        vec!["ARMED".to_string(), "actuator nominal".to_string()]
    );
    assert_eq!(
        n.update(None, Some(&act(HOLD))),
        vec!["actuator HOLD".to_string()]
    );
    assert_eq!(
        n.update(Some(&ctl(false, &[])), Some(&act(DISARMED))),
        vec!["disarmed".to_string(), "actuator disarmed".to_string()]
    );
}

/// Issue 29: ArduPilot's own words about a refused arm reach the console.
#[test]
fn the_autopilots_arm_refusals_reach_the_console() {
    let mut n = supervision::PilotNotices::default();
    let ingest = |texts: &[&str]| serde_json::json!({ "autopilot_messages": texts });
    assert_eq!(
        n.autopilot_texts(Some(&ingest(&[
            "EKF3 IMU0 origin set",
            "Arm: Gyros inconsistent"
        ]))),
        vec!["autopilot: Arm: Gyros inconsistent".to_string()]
    );
    // told once
    assert!(n
        .autopilot_texts(Some(&ingest(&[
            "EKF3 IMU0 origin set",
            "Arm: Gyros inconsistent"
        ])))
        .is_empty());
    assert_eq!(
        n.autopilot_texts(Some(&ingest(&[
            "EKF3 IMU0 origin set",
            "Arm: Gyros inconsistent",
            "Arming motors"
        ]))),
        vec!["autopilot: Arming motors".to_string()]
    );
    assert!(n.autopilot_texts(None).is_empty());
}
