//! Pins the byte layout of every sample: a change here is a change of the
//! inter-process contract and must bump `LAYOUT_VERSION`.

use core::mem::{align_of, offset_of, size_of};
use ipc_types::*;

macro_rules! pin {
    ($t:ty, size $size:expr, fp $fp:expr, [$($f:ident @ $off:expr),* $(,)?]) => {{
        assert_eq!(size_of::<$t>(), $size, "size of {}", stringify!($t));
        assert_eq!(align_of::<$t>(), 8, "alignment of {}", stringify!($t));
        $( assert_eq!(offset_of!($t, $f), $off, "offset of {}::{}", stringify!($t), stringify!($f)); )*
        assert_eq!(<$t as TopicSample>::layout_fingerprint(), $fp, "fingerprint of {}", stringify!($t));
    }};
}

#[test]
fn layout_version_is_pinned() {
    // Bump together with the offsets below.
    assert_eq!(LAYOUT_VERSION, 4);
}

#[test]
fn trace_layout() {
    assert_eq!(size_of::<Trace>(), 56);
    assert_eq!(offset_of!(Trace, imu_seq), 0);
    assert_eq!(offset_of!(Trace, sensor_time_us), 8);
    assert_eq!(offset_of!(Trace, rx_ns), 16);
    assert_eq!(offset_of!(Trace, hop_ns), 24);
}

#[test]
fn imu_sample_layout() {
    pin!(ImuSample, size 160, fp 0xee90e9718d03a27d, [
        layout_version @ 0, valid @ 4, trace @ 8, gyro_rad_s @ 64, accel_m_s2 @ 88, mag_gauss @ 112,
        velocity_ned_m_s @ 136,
    ]);
}

#[test]
fn rc_sample_layout() {
    pin!(RcSample, size 80, fp 0x4c74aaf4d3b22071, [
        layout_version @ 0, flags @ 4, seq @ 8, sensor_time_us @ 16, rx_ns @ 24, publish_ns @ 32,
        channels_us @ 40, channel_count @ 76, rssi @ 77, arm_switch @ 78, mode_switch @ 79,
    ]);
}

#[test]
fn attitude_sample_layout() {
    pin!(AttitudeSample, size 200, fp 0x68916d4ff7ee8fa5, [
        layout_version @ 0, status @ 4, trace @ 8, q @ 64, gyro_bias_rad_s @ 96, rate_rad_s @ 120,
        euler_rad @ 144, dt_s @ 168, imu_rate_hz @ 176, missed_deadlines @ 184, rejected_samples @ 192,
    ]);
}

#[test]
fn control_sample_layout() {
    pin!(ControlSample, size 224, fp 0x78a373dc1a7ff599, [
        layout_version @ 0, flags @ 4, trace @ 8, torque_nm @ 64, thrust_n @ 88, q_desired @ 96,
        euler_desired_rad @ 128, integral @ 152, controller_id @ 176, arm_notices @ 180,
        rate_setpoint_rad_s @ 184, rc_rx_ns @ 208, params_revision @ 216,
    ]);
}

#[test]
fn actuator_sample_layout() {
    pin!(ActuatorSample, size 128, fp 0x0ca213a64d304b79, [
        layout_version @ 0, flags @ 4, trace @ 8, motor_rad_s @ 64, pwm_us @ 96, safe_state @ 104,
        write_ns @ 108, commands_sent @ 112, send_failures @ 120,
    ]);
}

#[test]
fn truth_sample_layout() {
    pin!(TruthSample, size 216, fp 0xfc35b090262a5be5, [
        layout_version @ 0, flags @ 4, imu_seq @ 8, sim_time_us @ 16, publish_ns @ 24, q @ 32,
        rate_rad_s @ 64, euler_rad @ 88, position_m @ 112, velocity_m_s @ 136, motor_rad_s @ 160,
        gyro_bias_rad_s @ 192,
    ]);
}

#[test]
fn readback_sample_layout() {
    pin!(ReadbackSample, size 80, fp 0x884fb3d39cf0ab79, [
        layout_version @ 0, flags @ 4, seq @ 8, servo_time_us @ 16, rx_ns @ 24, mismatch_us @ 32,
        outputs_us @ 40, commanded_min_us @ 56, commanded_max_us @ 64, max_error_us @ 72,
        mismatched_motors @ 76,
    ]);
}

#[test]
fn airborne_sample_layout() {
    pin!(AirborneSample, size 64, fp 0x6f93cd3be4bba7fd, [layout_version @ 0, airborne @ 4, trace @ 8]);
}

#[test]
fn param_sample_layout() {
    pin!(ParamSample, size 256, fp 0x43a53345195f6dba, [
        layout_version @ 0, controller_kind @ 4, revision @ 8, publish_ns @ 16,
        torque_limit_nm @ 24, pd_alpha @ 48, pd_gamma1 @ 56, pid_alpha @ 80, pid_gamma1 @ 88,
        pid_k1 @ 112, pid_k2 @ 120, pid_integral_limit_nm @ 128, nested_k @ 136,
        nested_gamma @ 144, nested_kp @ 152, nested_kd @ 160, nested_derivative_cutoff_hz @ 168,
        nested_integral_limit_rad_s @ 176, nested_rate_limit_rad_s @ 184, observer_k @ 192,
        observer_kb @ 224, observer_delta @ 232, observer_accel_cutoff_hz @ 240,
        observer_mag_cutoff_hz @ 248,
    ]);
}

#[test]
fn trace_latency_uses_reception_as_origin() {
    let mut t = Trace {
        rx_ns: 1_000,
        ..Trace::default()
    };
    assert_eq!(t.latency_ns(hop::ACTUATOR), None);
    t.hop_ns[hop::ACTUATOR] = 21_000;
    assert_eq!(t.latency_ns(hop::ACTUATOR), Some(20_000));
    assert_eq!(t.latency_ns(99), None);
}

#[test]
fn autopilot_sample_layout() {
    pin!(AutopilotSample, size 128, fp 0xb6a80e1e937d2259, [
        layout_version @ 0, event @ 4, seq @ 8, sensor_time_us @ 16, rx_ns @ 24, publish_ns @ 32,
        autopilot @ 40, vehicle_type @ 44, base_mode @ 48, custom_mode @ 52, system_status @ 56,
        armed @ 60, command @ 64, command_result @ 68, severity @ 72, text @ 76,
    ]);
}
