//! The tests of `controller`.

use super::*;
use ipc_types::Trace;

fn att(t_us: u64, q: Quat, status: u32) -> AttitudeSample {
    AttitudeSample {
        layout_version: LAYOUT_VERSION,
        status,
        trace: Trace {
            sensor_time_us: t_us,
            ..Trace::default()
        },
        q: q.to_array(),
        euler_rad: q.to_euler(),
        dt_s: 0.001,
        ..AttitudeSample::default()
    }
}

fn rc(t_us: u64, arm: bool, throttle: u16) -> RcSample {
    let mut ch = [1500u16; 18];
    ch[1] = 1513; // roll
    ch[2] = throttle;
    ch[3] = 1516; // yaw
    ch[4] = if arm { 1900 } else { 1000 };
    RcSample {
        layout_version: LAYOUT_VERSION,
        flags: rc_flags::VALID,
        sensor_time_us: t_us,
        channels_us: ch,
        channel_count: 8,
        ..RcSample::default()
    }
}

#[test]
fn arms_on_the_switch_and_corrects_a_tilt() {
    let c = Config::default_config();
    let mut s = ControllerStage::new(&c);
    let ok = attitude_status::VALID;
    s.on_rc(&rc(1000, false, 971));
    assert_eq!(
        s.process(&att(1000, Quat::IDENTITY, ok), 0).flags & control_flags::ARMED,
        0
    );
    s.on_rc(&rc(2000, true, 971));
    let out = s.process(&att(2000, Quat::IDENTITY, ok), 0);
    assert_ne!(out.flags & control_flags::ARMED, 0);
    // rolled right by 10°: the torque rolls back left
    s.on_rc(&rc(3000, true, 1532));
    let out = s.process(&att(3000, Quat::from_euler(0.17, 0.0, 0.0), ok), 0);
    assert!(out.torque_nm[0] < -0.1, "{:?}", out.torque_nm);
    assert!(out.thrust_n > 10.0);
}

#[test]
fn refuses_to_arm_on_a_converging_estimate() {
    let c = Config::default_config();
    let mut s = ControllerStage::new(&c);
    s.on_rc(&rc(1000, false, 971));
    s.process(&att(1000, Quat::IDENTITY, attitude_status::VALID), 0);
    s.on_rc(&rc(2000, true, 971));
    let status = attitude_status::VALID | attitude_status::CONVERGING;
    let out = s.process(&att(2000, Quat::IDENTITY, status), 0);
    assert_eq!(out.flags & control_flags::ARMED, 0);
    assert_eq!(s.counters.arm_refused, 1);
}

const OK: u32 = attitude_status::VALID;

#[test]
fn a_switch_already_on_at_start_does_not_arm_and_says_so() {
    let c = Config::default_config();
    let mut s = ControllerStage::new(&c);
    s.on_rc(&rc(1000, true, 971));
    let out = s.process(&att(1000, Quat::IDENTITY, OK), 0);
    assert_eq!(out.flags & control_flags::ARMED, 0);
    assert_eq!(out.arm_notices, arm_notice::SWITCH_ON_NO_EDGE);
    // the notice stands until the pilot cycles the switch
    s.on_rc(&rc(21_000, true, 971));
    assert_eq!(
        s.process(&att(21_000, Quat::IDENTITY, OK), 0).arm_notices,
        arm_notice::SWITCH_ON_NO_EDGE
    );
    s.on_rc(&rc(22_000, false, 971));
    assert_eq!(
        s.process(&att(22_000, Quat::IDENTITY, OK), 0).arm_notices,
        0
    );
    s.on_rc(&rc(23_000, true, 971));
    let out = s.process(&att(23_000, Quat::IDENTITY, OK), 0);
    assert_ne!(out.flags & control_flags::ARMED, 0);
    assert_eq!(out.arm_notices, 0);
}

#[test]
fn each_refused_arm_names_its_reason_until_the_switch_goes_off() {
    let c = Config::default_config();
    for (status, throttle, notice) in [
        (
            OK | attitude_status::IMU_RATE_LOW,
            971,
            arm_notice::REFUSED_IMU_RATE_LOW,
        ),
        (
            attitude_status::IMU_STARVED | attitude_status::IMU_RATE_LOW,
            971,
            arm_notice::REFUSED_IMU_RATE_LOW | arm_notice::REFUSED_ATTITUDE_INVALID,
        ),
        (0, 971, arm_notice::REFUSED_ATTITUDE_INVALID),
        (
            OK | attitude_status::CONVERGING,
            971,
            arm_notice::REFUSED_CONVERGING,
        ),
        (
            OK | attitude_status::UNCALIBRATED,
            971,
            arm_notice::REFUSED_NOT_CALIBRATED,
        ),
        (OK, 1600, arm_notice::REFUSED_THROTTLE_HIGH),
    ] {
        let mut s = ControllerStage::new(&c);
        s.on_rc(&rc(1000, false, throttle));
        s.process(&att(1000, Quat::IDENTITY, status), 0);
        s.on_rc(&rc(2000, true, throttle));
        let out = s.process(&att(2000, Quat::IDENTITY, status), 0);
        assert_eq!(out.flags & control_flags::ARMED, 0, "{status:#x}");
        assert_eq!(out.arm_notices, notice, "{status:#x}");
        assert_eq!(s.counters.arm_refused, 1);
        // still on, the cause gone: no arming without a new edge, the
        // refusal still said
        let out = s.process(&att(3000, Quat::IDENTITY, OK), 0);
        assert_eq!(out.flags & control_flags::ARMED, 0);
        assert_eq!(out.arm_notices, notice);
        s.on_rc(&rc(4000, false, 971));
        assert_eq!(s.process(&att(4000, Quat::IDENTITY, OK), 0).arm_notices, 0);
        s.on_rc(&rc(5000, true, 971));
        let out = s.process(&att(5000, Quat::IDENTITY, OK), 0);
        assert_ne!(out.flags & control_flags::ARMED, 0, "{status:#x}");
        assert_eq!(out.arm_notices, 0);
    }
}

#[test]
fn an_autopilot_armed_alone_is_reported_after_the_heartbeat_grace() {
    let c = Config::default_config();
    let mut s = ControllerStage::new(&c);
    let mut frame = rc(1000, false, 971);
    frame.flags |= rc_flags::AUTOPILOT_ARMED;
    s.on_rc(&frame);
    let t0 = 1000;
    assert_eq!(s.process(&att(t0, Quat::IDENTITY, OK), 0).arm_notices, 0);
    let late = t0 + AUTOPILOT_ARMED_GRACE_US;
    let mut fresh = rc(late, false, 971);
    fresh.flags |= rc_flags::AUTOPILOT_ARMED;
    s.on_rc(&fresh);
    assert_eq!(
        s.process(&att(late, Quat::IDENTITY, OK), 0).arm_notices,
        arm_notice::AUTOPILOT_ARMED_STACK_DISARMED
    );
    // the stack arms: resolved
    let mut on = rc(late + 1000, true, 971);
    on.flags |= rc_flags::AUTOPILOT_ARMED;
    s.on_rc(&on);
    let out = s.process(&att(late + 1000, Quat::IDENTITY, OK), 0);
    assert_ne!(out.flags & control_flags::ARMED, 0);
    assert_eq!(out.arm_notices, 0);
}

/// Issue 29: ArduPilot's RC passthrough spins the motors whether ArduPilot
/// is armed or not; the stack holds them until ArduPilot says armed.
#[test]
fn on_the_ardupilot_passthrough_the_motors_wait_for_the_autopilots_arm() {
    let mut c = Config::default_config();
    c.actuator.backend = flight_settings::config::OutputBackend::ArdupilotRcOverride;
    c.link.arm_autopilot = true;
    let mut s = ControllerStage::new(&c);
    let known = |mut r: RcSample| {
        r.flags |= rc_flags::AUTOPILOT_STATE_KNOWN;
        r
    };
    s.on_rc(&known(rc(1000, false, 971)));
    s.process(&att(1000, Quat::IDENTITY, OK), 0);
    s.on_rc(&known(rc(1500, true, 971)));
    s.process(&att(1500, Quat::IDENTITY, OK), 0);
    s.on_rc(&known(rc(2000, true, 1532)));
    let out = s.process(&att(2000, Quat::from_euler(0.17, 0.0, 0.0), OK), 0);
    assert_ne!(out.flags & control_flags::ARMED, 0, "the stack is armed");
    assert_ne!(out.flags & control_flags::AWAITING_AUTOPILOT, 0);
    assert_eq!((out.thrust_n, out.torque_nm), (0.0, [0.0; 3]));
    let mut on = known(rc(3000, true, 1532));
    on.flags |= rc_flags::AUTOPILOT_ARMED;
    s.on_rc(&on);
    let out = s.process(&att(3000, Quat::from_euler(0.17, 0.0, 0.0), OK), 0);
    assert_eq!(out.flags & control_flags::AWAITING_AUTOPILOT, 0);
    assert!(out.thrust_n > 10.0 && out.torque_nm[0] < -0.1, "{out:?}");
    // a restarted ingest does not know yet: the motors go on
    s.on_rc(&rc(4000, true, 1532));
    let out = s.process(&att(4000, Quat::from_euler(0.17, 0.0, 0.0), OK), 0);
    assert!(out.thrust_n > 10.0, "{out:?}");
    // without link.arm_autopilot the stack does not wait
    c.link.arm_autopilot = false;
    let mut s = ControllerStage::new(&c);
    s.on_rc(&known(rc(1000, false, 971)));
    s.process(&att(1000, Quat::IDENTITY, OK), 0);
    s.on_rc(&known(rc(1500, true, 971)));
    s.process(&att(1500, Quat::IDENTITY, OK), 0);
    s.on_rc(&known(rc(2000, true, 1532)));
    let out = s.process(&att(2000, Quat::IDENTITY, OK), 0);
    assert!(out.thrust_n > 10.0, "{out:?}");
}

/// A standard transmitter: every channel 1000–2000 µs, trims 1500,
/// throttle 1000, AETR order, arm switch on channel 5.
fn standard_config() -> Config {
    use flight_settings::config::RcChannel;
    let mut c = Config::default_config();
    let ch = |channel, trim_us| RcChannel {
        channel,
        min_us: 1000,
        trim_us,
        max_us: 2000,
        reversed: false,
    };
    c.rc.roll = ch(1, 1500);
    c.rc.pitch = ch(2, 1500);
    c.rc.throttle = ch(3, 1000);
    c.rc.yaw = ch(4, 1500);
    // the simulator's script, not the vehicle's business here
    for k in &mut c.sim.script.keyframes {
        k.throttle_us = k.throttle_us.max(1000);
    }
    c
}

fn standard_rc(t_us: u64, sticks: [u16; 4], arm_us: u16, count: u8, rssi: u8) -> RcSample {
    let mut ch = [0u16; 18];
    for (i, v) in ch.iter_mut().take(count as usize).enumerate() {
        *v = match i {
            0..=3 => sticks[i],
            4 => arm_us,
            _ => 1500,
        };
    }
    RcSample {
        layout_version: LAYOUT_VERSION,
        flags: rc_flags::VALID,
        sensor_time_us: t_us,
        rx_ns: 0,
        channels_us: ch,
        channel_count: count,
        rssi,
        ..RcSample::default()
    }
}

#[test]
fn a_standard_transmitter_arms_flies_loses_rc_and_disarms() {
    let c = standard_config();
    assert!(c.validate().is_empty(), "{:?}", c.validate());
    let centre = [1500, 1500, 1000, 1500];
    for (count, rssi) in [(8u8, 0u8), (16, 255), (8, 255), (16, 0)] {
        let mut s = ControllerStage::new(&c);
        let mut t = 1000;
        let mut step = |s: &mut ControllerStage, sticks: [u16; 4], arm: u16| {
            s.on_rc(&standard_rc(t, sticks, arm, count, rssi));
            let out = s.process(&att(t, Quat::IDENTITY, OK), 0);
            t += 1000;
            out
        };
        assert_eq!(step(&mut s, centre, 1000).flags & control_flags::ARMED, 0);
        let out = step(&mut s, centre, 2000);
        assert_ne!(
            out.flags & control_flags::ARMED,
            0,
            "{count} ch, rssi {rssi}"
        );
        assert!(out.thrust_n < 0.5, "throttle at 1000 µs: {}", out.thrust_n);
        let out = step(&mut s, [1500, 1500, 1500, 1500], 2000);
        assert!(out.thrust_n > 5.0, "{}", out.thrust_n);
        // full right roll stick: a positive φ_d
        let out = step(&mut s, [2000, 1500, 1500, 1500], 2000);
        assert!(
            out.euler_desired_rad[0] > 0.3,
            "{:?}",
            out.euler_desired_rad
        );
        let out = step(&mut s, centre, 1000);
        assert_eq!(out.flags & control_flags::ARMED, 0);
        // the gesture (throttle low, yaw right for gesture_hold_s) arms,
        // yaw left disarms
        let hold_ms = (c.rc.gesture_hold_s * 1e3) as usize + 50;
        let mut armed = false;
        for _ in 0..hold_ms {
            armed = step(&mut s, [1500, 1500, 1000, 2000], 1000).flags & control_flags::ARMED != 0;
        }
        // the switch off forbids the gesture on a switch vehicle
        assert!(!armed);
        // RC loss on the ground, throttle low: disarm at once
        step(&mut s, centre, 1000);
        step(&mut s, centre, 2000);
        let mut lost = standard_rc(t, centre, 2000, count, rssi);
        lost.flags = rc_flags::FAILSAFE;
        s.on_rc(&lost);
        let out = s.process(&att(t, Quat::IDENTITY, OK), 0);
        assert_ne!(out.flags & control_flags::RC_LOST, 0);
        assert_eq!(
            out.flags & control_flags::ARMED,
            0,
            "{count} ch, rssi {rssi}"
        );
    }
}

#[test]
fn a_standard_transmitter_without_a_switch_arms_by_gesture() {
    let mut c = standard_config();
    c.rc.arm_channel = 0;
    let mut s = ControllerStage::new(&c);
    let mut t = 1000;
    let mut armed_at = None;
    for k in 0..3000u64 {
        let yaw = if k < 1500 { 2000 } else { 1000 };
        s.on_rc(&standard_rc(t, [1500, 1500, 1000, yaw], 1000, 8, 255));
        let out = s.process(&att(t, Quat::IDENTITY, OK), 0);
        let armed = out.flags & control_flags::ARMED != 0;
        if armed && armed_at.is_none() {
            armed_at = Some(k);
        }
        if k == 2999 {
            assert!(!armed, "yaw left held disarms");
        }
        t += 1000;
    }
    let k = armed_at.expect("the gesture arms");
    assert!((990..=1010).contains(&k), "armed after {k} ms");
}

#[test]
fn an_invalid_estimate_gives_a_flagged_zero_torque() {
    let c = Config::default_config();
    let mut s = ControllerStage::new(&c);
    s.on_rc(&rc(1000, false, 971));
    let mut a = att(1000, Quat::IDENTITY, 0);
    a.q = [f64::NAN; 4];
    let out = s.process(&a, 0);
    assert_ne!(out.flags & control_flags::INPUT_INVALID, 0);
    assert_eq!(out.torque_nm, [0.0; 3]);
}

#[test]
fn live_gains_reach_the_law_and_bad_ones_are_refused() {
    let c = Config::thesis_config();
    let mut s = ControllerStage::new(&c);
    let ok = attitude_status::VALID;
    s.on_rc(&rc(1000, false, 971));
    s.process(&att(1000, Quat::IDENTITY, ok), 0);
    s.on_rc(&rc(2000, true, 971));
    s.process(&att(2000, Quat::IDENTITY, ok), 0);
    let tilt = Quat::from_euler(0.17, 0.0, 0.0);
    s.on_rc(&rc(3000, true, 1532));
    let before = s.process(&att(3000, tilt, ok), 0).torque_nm[0];
    // (6.10) at rest: τ = −α q_e, so doubling α doubles the torque
    let tuned = flight_settings::params::set(&c, "ATT_PD_ALPHA", 9.0).unwrap();
    let p = flight_settings::params::to_sample(&tuned, 1, 0);
    assert_eq!(s.apply_params(&p), Ok(true));
    assert_eq!(s.params_revision(), Some(1));
    let after = s.process(&att(4000, tilt, ok), 0).torque_nm[0];
    assert!((after / before - 2.0).abs() < 1e-9, "{before} → {after}");
    // the same values again change nothing
    assert_eq!(s.apply_params(&p), Ok(false));
    // a new kind switches the law
    let pid = flight_settings::params::set(&tuned, "ATT_CTRL_KIND", 1.0).unwrap();
    assert_eq!(
        s.apply_params(&flight_settings::params::to_sample(&pid, 2, 0)),
        Ok(true)
    );
    let out = s.process(&att(5000, tilt, ok), 0);
    assert_eq!(out.controller_id, ipc_types::controller_id::PID_LIKE);
    // out of range: refused, the law stays
    let mut bad = flight_settings::params::to_sample(&pid, 3, 0);
    bad.pid_alpha = -1.0;
    let e = s.apply_params(&bad).unwrap_err();
    assert!(e.contains("controller.pid.alpha"), "{e}");
    assert_eq!(s.counters.param_refused, 1);
    assert_eq!(s.params_revision(), Some(2));
}

#[test]
fn a_restart_in_flight_resumes_the_arm_state_the_actuator_reports() {
    let c = Config::default_config();
    let ok = attitude_status::VALID;
    let hover = rc(5000, true, 1532);
    let actuator = |flags: u32, state: u32| ActuatorSample {
        layout_version: LAYOUT_VERSION,
        flags,
        safe_state: state,
        ..ActuatorSample::default()
    };
    let level = att(5000, Quat::from_euler(0.0, 0.0, 0.4), ok);
    // Without the actuator's word the switch (already on) does not arm:
    // the motors would be commanded off in flight.
    let mut fresh = ControllerStage::new(&c);
    fresh.on_rc(&hover);
    assert_eq!(fresh.process(&level, 0).flags & control_flags::ARMED, 0);
    // The actuator holds (armed, failsafe HOLD): resume armed, ψ_d from the estimate.
    let mut s = ControllerStage::new(&c);
    s.on_rc(&hover);
    let holding = actuator(
        actuator_flags::ARMED | actuator_flags::FAILSAFE,
        safe_state::HOLD,
    );
    assert!(s.resume_from_actuator(&holding, &level));
    let out = s.process(&att(6000, Quat::from_euler(0.0, 0.0, 0.4), ok), 0);
    assert_ne!(out.flags & control_flags::ARMED, 0);
    assert!(out.thrust_n > 10.0, "hover thrust: {}", out.thrust_n);
    assert!((out.euler_desired_rad[2] - 0.4).abs() < 1e-6);
    assert_eq!((s.counters.resumed_armed, s.counters.arms), (1, 0));
    // The RC still rules: the switch off disarms at the next frame.
    s.on_rc(&rc(7000, false, 1532));
    assert_eq!(
        s.process(&att(7000, Quat::IDENTITY, ok), 0).flags & control_flags::ARMED,
        0
    );
    // A disarmed or failsafe-disarmed actuator is no reason to arm.
    for a in [
        actuator(0, safe_state::NOMINAL),
        actuator(actuator_flags::FAILSAFE, safe_state::DISARMED),
    ] {
        let mut s = ControllerStage::new(&c);
        s.on_rc(&hover);
        assert!(!s.resume_from_actuator(&a, &level));
    }
}

#[test]
fn stale_rc_by_autopilot_time_is_lost() {
    let c = Config::default_config();
    let mut s = ControllerStage::new(&c);
    s.on_rc(&rc(1000, false, 971));
    let t = 1000 + (c.rc.timeout_ms as u64 + 1) * 1000;
    let out = s.process(&att(t, Quat::IDENTITY, attitude_status::VALID), 0);
    assert_ne!(out.flags & control_flags::RC_LOST, 0);
}

#[test]
fn the_resume_gate_holds_commands_until_the_actuator_speaks_or_100_ms_pass() {
    let c = Config::default_config();
    let mut stage = ControllerStage::new(&c);
    let att = AttitudeSample::default();
    let mut gate = ResumeGate::new(1_000);
    assert!(!gate.check(&mut stage, None, &att, 50_000_000));
    let mut out = ControlSample {
        torque_nm: [0.1; 3],
        ..ControlSample::default()
    };
    gate.apply(&mut out);
    assert_ne!(out.flags & control_flags::INPUT_INVALID, 0);
    assert_eq!(out.torque_nm, [0.0; 3]);
    assert!(!gate.check(&mut stage, None, &att, 1_000 + RESUME_WAIT_NS));
    assert!(!gate.pending(), "no actuator within 100 ms: no resume");
    // an actuator that reports armed, fresh: the stage resumes armed
    let mut gate = ResumeGate::new(0);
    let mut a = ActuatorSample {
        flags: actuator_flags::ARMED,
        ..ActuatorSample::default()
    };
    a.trace.hop_ns[ipc_types::hop::ACTUATOR] = 10_000_000;
    assert!(gate.check(&mut stage, Some(&a), &att, 20_000_000));
    assert!(stage.armed() && !gate.pending());
}

#[test]
fn arm_notices_are_told_on_change_and_every_5_s() {
    let mut n = NoticeRepeat::default();
    assert!(!n.due(0, 0));
    assert!(n.due(1, 10));
    assert!(!n.due(1, 10 + NOTICE_REPEAT_NS - 1));
    assert!(n.due(1, 10 + NOTICE_REPEAT_NS));
    assert!(n.due(0, 11 + NOTICE_REPEAT_NS));
    assert!(!n.due(0, 100 * NOTICE_REPEAT_NS));
}
