//! What the log holds: the message ids, the ULog formats of every logged
//! topic (ours, the autopilot's state as ingest sees it, and optionally
//! PX4's names) and the encoder that turns samples into their rows.

use ipc_types::{
    control_flags, hop, ActuatorSample, AttitudeSample, AutopilotSample, ControlSample, ImuSample,
    ParamSample, RcSample, TruthSample, AUTOPILOT_TEXT_LEN,
};

use crate::telemetry::FlightEvent;
use flight_report::ulog::{Encoder, FieldType as T, Format};
use flight_settings::config::Config;
use flight_settings::params::PARAMS;

/// Message ids of the logged formats.
pub mod ids {
    pub const IMU: u16 = 0;
    pub const RC: u16 = 1;
    pub const ATTITUDE: u16 = 2;
    pub const CONTROL: u16 = 3;
    pub const ACTUATOR: u16 = 4;
    pub const TRUTH: u16 = 5;
    pub const PARAMS: u16 = 6;
    pub const VEHICLE_ATTITUDE: u16 = 7;
    pub const VEHICLE_ATTITUDE_SETPOINT: u16 = 8;
    pub const ACTUATOR_OUTPUTS: u16 = 9;
    pub const VEHICLE_ANGULAR_VELOCITY: u16 = 10;
    pub const VEHICLE_STATUS: u16 = 11;
    pub const AUTOPILOT: u16 = 12;
}

/// The formats, with their ids. Ours carry every field of the sample
/// (doubles as published); with `px4` also PX4-named topics (floats, PX4's
/// field names) that Flight Review and PlotJuggler's PX4 layouts know.
pub fn formats(px4: bool) -> Vec<(u16, Format)> {
    let mut f = stack_formats();
    f.push(autopilot_format());
    if px4 {
        f.extend(px4_formats());
    }
    f
}

/// The stack's own topics: every field of each sample.
fn stack_formats() -> Vec<(u16, Format)> {
    vec![
        (
            ids::IMU,
            Format::new(
                "imu",
                &[
                    (T::U64, 0, "imu_seq"),
                    (T::U64, 0, "rx_ns"),
                    (T::U32, 0, "valid"),
                    (T::F64, 3, "gyro_rad_s"),
                    (T::F64, 3, "accel_m_s2"),
                    (T::F64, 3, "mag_gauss"),
                    (T::F64, 3, "velocity_ned_m_s"),
                ],
            ),
        ),
        (
            ids::RC,
            Format::new(
                "rc",
                &[
                    (T::U64, 0, "seq"),
                    (T::U64, 0, "rx_ns"),
                    (T::U32, 0, "flags"),
                    (T::U16, 18, "channels_us"),
                    (T::U8, 0, "channel_count"),
                    (T::U8, 0, "rssi"),
                    (T::U8, 0, "arm_switch"),
                    (T::U8, 0, "mode_switch"),
                ],
            ),
        ),
        (
            ids::ATTITUDE,
            Format::new(
                "attitude",
                &[
                    (T::U64, 0, "imu_seq"),
                    (T::U32, 0, "status"),
                    (T::F64, 4, "q"),
                    (T::F64, 3, "gyro_bias_rad_s"),
                    (T::F64, 3, "rate_rad_s"),
                    (T::F64, 3, "euler_rad"),
                    (T::F64, 0, "dt_s"),
                    (T::F64, 0, "imu_rate_hz"),
                    (T::U64, 0, "missed_deadlines"),
                    (T::U64, 0, "rejected_samples"),
                    (T::F32, 0, "latency_us"),
                    (T::U64, 0, "publish_ns"),
                ],
            ),
        ),
        (
            ids::CONTROL,
            Format::new(
                "control",
                &[
                    (T::U64, 0, "imu_seq"),
                    (T::U32, 0, "flags"),
                    (T::U32, 0, "controller_id"),
                    (T::F64, 3, "torque_nm"),
                    (T::F64, 0, "thrust_n"),
                    (T::F64, 4, "q_desired"),
                    (T::F64, 3, "euler_desired_rad"),
                    (T::F64, 3, "integral"),
                    (T::F32, 0, "latency_us"),
                    (T::U64, 0, "rc_rx_ns"),
                    (T::U64, 0, "attitude_publish_ns"),
                    (T::U64, 0, "params_revision"),
                ],
            ),
        ),
        (
            ids::ACTUATOR,
            Format::new(
                "actuator",
                &[
                    (T::U64, 0, "imu_seq"),
                    (T::U32, 0, "flags"),
                    (T::U32, 0, "safe_state"),
                    (T::F64, 4, "motor_rad_s"),
                    (T::U16, 4, "pwm_us"),
                    (T::U64, 0, "commands_sent"),
                    (T::U64, 0, "send_failures"),
                    (T::F32, 4, "hop_latency_us"),
                ],
            ),
        ),
        (
            ids::TRUTH,
            Format::new(
                "truth",
                &[
                    (T::U64, 0, "imu_seq"),
                    (T::U32, 0, "flags"),
                    (T::F64, 4, "q"),
                    (T::F64, 3, "rate_rad_s"),
                    (T::F64, 3, "euler_rad"),
                    (T::F64, 3, "position_m"),
                    (T::F64, 3, "velocity_m_s"),
                    (T::F64, 4, "motor_rad_s"),
                    (T::F64, 3, "gyro_bias_rad_s"),
                ],
            ),
        ),
        (
            ids::PARAMS,
            Format::new(
                "params",
                &[
                    (T::U64, 0, "revision"),
                    (T::U32, 0, "controller_kind"),
                    (T::F64, 3, "torque_limit_nm"),
                    (T::F64, 0, "pd_alpha"),
                    (T::F64, 3, "pd_gamma1"),
                    (T::F64, 0, "pid_alpha"),
                    (T::F64, 3, "pid_gamma1"),
                    (T::F64, 0, "pid_k1"),
                    (T::F64, 0, "pid_k2"),
                    (T::F64, 0, "pid_integral_limit_nm"),
                    (T::F64, 0, "nested_k"),
                    (T::F64, 0, "nested_gamma"),
                    (T::F64, 0, "nested_kp"),
                    (T::F64, 0, "nested_kd"),
                    (T::F64, 0, "nested_derivative_cutoff_hz"),
                    (T::F64, 0, "nested_integral_limit_rad_s"),
                    (T::F64, 0, "nested_rate_limit_rad_s"),
                    (T::F64, 4, "observer_k"),
                    (T::F64, 0, "observer_kb"),
                    (T::F64, 0, "observer_delta"),
                    (T::F64, 0, "observer_accel_cutoff_hz"),
                    (T::F64, 0, "observer_mag_cutoff_hz"),
                ],
            ),
        ),
    ]
}

/// The autopilot's state as ingest saw it ([`AutopilotSample`]).
fn autopilot_format() -> (u16, Format) {
    (
        ids::AUTOPILOT,
        Format::new(
            "autopilot",
            &[
                (T::U64, 0, "seq"),
                (T::U64, 0, "rx_ns"),
                (T::U32, 0, "event"),
                (T::U32, 0, "autopilot"),
                (T::U32, 0, "vehicle_type"),
                (T::U32, 0, "base_mode"),
                (T::U32, 0, "custom_mode"),
                (T::U32, 0, "system_status"),
                (T::U32, 0, "armed"),
                (T::U32, 0, "command"),
                (T::U32, 0, "command_result"),
                (T::U32, 0, "severity"),
                (T::Char, AUTOPILOT_TEXT_LEN, "text"),
            ],
        ),
    )
}

/// PX4-named topics (floats, PX4's field names) for Flight Review and
/// PlotJuggler's PX4 layouts.
fn px4_formats() -> Vec<(u16, Format)> {
    vec![
        (
            ids::VEHICLE_ATTITUDE,
            Format::new(
                "vehicle_attitude",
                &[
                    (T::U64, 0, "timestamp_sample"),
                    (T::F32, 4, "q"),
                    (T::F32, 4, "delta_q_reset"),
                    (T::U8, 0, "quat_reset_counter"),
                ],
            ),
        ),
        (
            ids::VEHICLE_ATTITUDE_SETPOINT,
            Format::new(
                "vehicle_attitude_setpoint",
                &[
                    (T::F32, 0, "roll_body"),
                    (T::F32, 0, "pitch_body"),
                    (T::F32, 0, "yaw_body"),
                    (T::F32, 4, "q_d"),
                    (T::F32, 3, "thrust_body"),
                ],
            ),
        ),
        (
            ids::ACTUATOR_OUTPUTS,
            Format::new(
                "actuator_outputs",
                &[(T::U32, 0, "noutputs"), (T::F32, 16, "output")],
            ),
        ),
        (
            ids::VEHICLE_ANGULAR_VELOCITY,
            Format::new(
                "vehicle_angular_velocity",
                &[(T::U64, 0, "timestamp_sample"), (T::F32, 3, "xyz")],
            ),
        ),
        (
            ids::VEHICLE_STATUS,
            Format::new(
                "vehicle_status",
                &[
                    (T::U8, 0, "arming_state"),
                    (T::U8, 0, "nav_state"),
                    (T::U8, 0, "failsafe"),
                ],
            ),
        ),
    ]
}

/// Latency from reception at ingest to a stage's publish, µs (NaN: not reached).
fn hop_us(t: &ipc_types::Trace, stage: usize) -> f32 {
    t.latency_ns(stage).map_or(f32::NAN, |ns| ns as f32 / 1e3)
}

fn f32s<const N: usize>(v: &[f64; N]) -> [f32; N] {
    v.map(|x| x as f32)
}

/// 4 b ϖ_max²: the collective at full throttle, (3.4) with every motor at
/// ϖ_max (PX4's setpoint thrust is a fraction of it).
pub fn max_thrust_n(c: &Config) -> f64 {
    4.0 * c.vehicle.thrust_coeff * c.vehicle.motor_max_rad_s.powi(2)
}

/// Encodes samples as rows of [`formats`].
pub struct RowEncoder {
    pub enc: Encoder,
    px4: bool,
    max_thrust_n: f64,
    vehicle_status: Option<(u8, u8)>,
}

impl RowEncoder {
    pub fn new(px4: bool, max_thrust_n: f64, capacity: usize) -> Self {
        Self {
            enc: Encoder::with_capacity(capacity),
            px4,
            max_thrust_n,
            vehicle_status: None,
        }
    }

    /// Header, flag bits, formats, information, the initial parameters and
    /// the subscriptions.
    pub fn definitions(&mut self, start_us: u64, c: &Config, ver_hw: &str) {
        let e = &mut self.enc;
        e.header(start_us);
        e.flag_bits();
        let formats = formats(self.px4);
        for (_, f) in &formats {
            e.format(f);
        }
        e.info_str("sys_name", "quadctl");
        e.info_str("ver_hw", ver_hw);
        e.info_str("ver_sw", env!("CARGO_PKG_VERSION"));
        e.info_str("sys_os_name", std::env::consts::OS);
        e.info_str("sys_toolchain", "rustc");
        e.info_str(
            "sys_mcu",
            &format!(
                "companion computer, {} controller",
                crate::telemetry::controller_name(flight_settings::params::kind_id(
                    c.controller.kind
                ))
            ),
        );
        // UTC offset of the local time, s: the stack keeps UTC.
        e.info_i32("time_ref_utc", 0);
        for p in PARAMS.iter() {
            e.param_f32(p.name, p.get(c) as f32);
        }
        for (id, f) in &formats {
            e.add_logged(*id, 0, &f.name);
        }
    }

    pub fn imu(&mut self, s: &ImuSample) {
        let e = &mut self.enc;
        e.begin_row(ids::IMU);
        e.u64(s.trace.sensor_time_us)
            .u64(s.trace.imu_seq)
            .u64(s.trace.rx_ns)
            .u32(s.valid)
            .f64s(&s.gyro_rad_s)
            .f64s(&s.accel_m_s2)
            .f64s(&s.mag_gauss)
            .f64s(&s.velocity_ned_m_s);
        e.end_row();
    }

    pub fn rc(&mut self, s: &RcSample) {
        let e = &mut self.enc;
        e.begin_row(ids::RC);
        e.u64(s.sensor_time_us)
            .u64(s.seq)
            .u64(s.rx_ns)
            .u32(s.flags)
            .u16s(&s.channels_us)
            .u8(s.channel_count)
            .u8(s.rssi)
            .u8(s.arm_switch)
            .u8(s.mode_switch);
        e.end_row();
    }

    pub fn attitude(&mut self, s: &AttitudeSample) {
        let t = s.trace.sensor_time_us;
        let e = &mut self.enc;
        e.begin_row(ids::ATTITUDE);
        e.u64(t)
            .u64(s.trace.imu_seq)
            .u32(s.status)
            .f64s(&s.q)
            .f64s(&s.gyro_bias_rad_s)
            .f64s(&s.rate_rad_s)
            .f64s(&s.euler_rad)
            .f64s(&[s.dt_s, s.imu_rate_hz])
            .u64(s.missed_deadlines)
            .u64(s.rejected_samples)
            .f32s(&[hop_us(&s.trace, hop::ESTIMATOR)])
            .u64(s.trace.hop_ns[hop::ESTIMATOR]);
        e.end_row();
        if self.px4 {
            e.begin_row(ids::VEHICLE_ATTITUDE);
            e.u64(t).u64(t).f32s(&f32s(&s.q)).f32s(&[0.0; 4]).u8(0);
            e.end_row();
            e.begin_row(ids::VEHICLE_ANGULAR_VELOCITY);
            e.u64(t).u64(t).f32s(&f32s(&s.rate_rad_s));
            e.end_row();
        }
    }

    pub fn control(&mut self, s: &ControlSample) {
        let t = s.trace.sensor_time_us;
        let e = &mut self.enc;
        e.begin_row(ids::CONTROL);
        e.u64(t)
            .u64(s.trace.imu_seq)
            .u32(s.flags)
            .u32(s.controller_id)
            .f64s(&s.torque_nm)
            .f64s(&[s.thrust_n])
            .f64s(&s.q_desired)
            .f64s(&s.euler_desired_rad)
            .f64s(&s.integral)
            .f32s(&[hop_us(&s.trace, hop::CONTROLLER)])
            .u64(s.rc_rx_ns)
            .u64(s.trace.hop_ns[hop::ESTIMATOR])
            .u64(s.params_revision);
        e.end_row();
        if self.px4 {
            let d = f32s(&s.euler_desired_rad);
            let thrust = (s.thrust_n / self.max_thrust_n) as f32;
            e.begin_row(ids::VEHICLE_ATTITUDE_SETPOINT);
            e.u64(t)
                .f32s(&d)
                .f32s(&f32s(&s.q_desired))
                .f32s(&[0.0, 0.0, -thrust]);
            e.end_row();
            // PX4: arming_state 2 = armed, 1 = standby; nav_state 15 = stabilized
            let armed = s.flags & control_flags::ARMED != 0;
            let st = (
                if armed { 2 } else { 1 },
                (s.flags & (control_flags::RC_LOST | control_flags::INPUT_INVALID) != 0) as u8,
            );
            if self.vehicle_status != Some(st) {
                self.vehicle_status = Some(st);
                e.begin_row(ids::VEHICLE_STATUS);
                e.u64(t).u8(st.0).u8(15).u8(st.1);
                e.end_row();
            }
        }
    }

    pub fn actuator(&mut self, s: &ActuatorSample) {
        let t = s.trace.sensor_time_us;
        let e = &mut self.enc;
        e.begin_row(ids::ACTUATOR);
        e.u64(t)
            .u64(s.trace.imu_seq)
            .u32(s.flags)
            .u32(s.safe_state)
            .f64s(&s.motor_rad_s)
            .u16s(&s.pwm_us)
            .u64(s.commands_sent)
            .u64(s.send_failures)
            .f32s(&[0, 1, 2, 3].map(|i| hop_us(&s.trace, i)));
        e.end_row();
        if self.px4 {
            // PX4's actuator_outputs carry the PWM in µs
            let mut out = [0f32; 16];
            for (o, p) in out.iter_mut().zip(s.pwm_us) {
                *o = p as f32;
            }
            e.begin_row(ids::ACTUATOR_OUTPUTS);
            e.u64(t).u32(4).f32s(&out);
            e.end_row();
        }
    }

    pub fn truth(&mut self, s: &TruthSample) {
        let e = &mut self.enc;
        e.begin_row(ids::TRUTH);
        e.u64(s.sim_time_us)
            .u64(s.imu_seq)
            .u32(s.flags)
            .f64s(&s.q)
            .f64s(&s.rate_rad_s)
            .f64s(&s.euler_rad)
            .f64s(&s.position_m)
            .f64s(&s.velocity_m_s)
            .f64s(&s.motor_rad_s)
            .f64s(&s.gyro_bias_rad_s);
        e.end_row();
    }

    pub fn params(&mut self, t_us: u64, p: &ParamSample) {
        let e = &mut self.enc;
        e.begin_row(ids::PARAMS);
        e.u64(t_us)
            .u64(p.revision)
            .u32(p.controller_kind)
            .f64s(&p.torque_limit_nm)
            .f64s(&[p.pd_alpha])
            .f64s(&p.pd_gamma1)
            .f64s(&[p.pid_alpha])
            .f64s(&p.pid_gamma1)
            .f64s(&[
                p.pid_k1,
                p.pid_k2,
                p.pid_integral_limit_nm,
                p.nested_k,
                p.nested_gamma,
                p.nested_kp,
                p.nested_kd,
                p.nested_derivative_cutoff_hz,
                p.nested_integral_limit_rad_s,
                p.nested_rate_limit_rad_s,
            ])
            .f64s(&p.observer_k)
            .f64s(&[
                p.observer_kb,
                p.observer_delta,
                p.observer_accel_cutoff_hz,
                p.observer_mag_cutoff_hz,
            ]);
        e.end_row();
    }

    /// The autopilot's state; its STATUSTEXT also as a ULog message at its
    /// own severity (MAV_SEVERITY and ULog's levels are both syslog's), and
    /// a command it did not accept as a warning.
    pub fn autopilot(&mut self, s: &AutopilotSample) {
        let t = s.sensor_time_us;
        let e = &mut self.enc;
        e.begin_row(ids::AUTOPILOT);
        e.u64(t).u64(s.seq).u64(s.rx_ns).u32(s.event);
        for v in [
            s.autopilot,
            s.vehicle_type,
            s.base_mode,
            s.custom_mode,
            s.system_status,
            s.armed,
            s.command,
            s.command_result,
            s.severity,
        ] {
            e.u32(v);
        }
        for b in s.text {
            e.u8(b);
        }
        e.end_row();
        for ev in crate::telemetry::events::autopilot_texts(s) {
            e.logging(ev.severity.ulog_level(), ev.time_us, &ev.text);
        }
    }

    pub fn event(&mut self, ev: &FlightEvent) {
        self.enc
            .logging(ev.severity.ulog_level(), ev.time_us, &ev.text);
    }
}
