//! The Simulink stream: the thesis's serial telemetry framing for
//! Simulink's Serial Receive block, and the values it carries.

use ipc_types::{ActuatorSample, AttitudeSample, ControlSample};

/// The thesis's serial telemetry frame for Simulink's Serial Receive block
/// (Section 5.1.4): header [13 11 11 11], the values as little-endian
/// single-precision floats, terminator [13 10 10 10].
pub fn simulink_frame(values: &[f32]) -> Vec<u8> {
    let mut f = Vec::with_capacity(8 + 4 * values.len());
    f.extend_from_slice(&[13, 11, 11, 11]);
    for v in values {
        f.extend_from_slice(&v.to_le_bytes());
    }
    f.extend_from_slice(&[13, 10, 10, 10]);
    f
}

/// The 14 values of a Simulink frame, in order (docs/ground-station.md):
/// t_s, estimated roll/pitch/yaw (rad), desired roll/pitch/yaw (rad),
/// body rates p/q/r (rad/s), PWM 1–4 (µs).
pub fn simulink_values(
    att: &AttitudeSample,
    ctl: Option<&ControlSample>,
    act: Option<&ActuatorSample>,
) -> [f32; 14] {
    let d = ctl.map_or([0.0; 3], |c| c.euler_desired_rad);
    let pwm = act.map_or([0; 4], |a| a.pwm_us);
    [
        (att.trace.sensor_time_us as f64 * 1e-6) as f32,
        att.euler_rad[0] as f32,
        att.euler_rad[1] as f32,
        att.euler_rad[2] as f32,
        d[0] as f32,
        d[1] as f32,
        d[2] as f32,
        att.rate_rad_s[0] as f32,
        att.rate_rad_s[1] as f32,
        att.rate_rad_s[2] as f32,
        pwm[0] as f32,
        pwm[1] as f32,
        pwm[2] as f32,
        pwm[3] as f32,
    ]
}
