//! The logger process: every sample of a flight into a ULog file
//! ([`crate::report::ulog`]), off the hot path.
//!
//! The topics (IMU, RC, attitude, control, actuator, truth when a simulator
//! publishes it, parameters) are polled at `logger.poll_hz` — shared-memory
//! reads, never a wait on a publisher's event, so the 1 kHz loop pays
//! nothing for this reader — and encoded into chunks that a writer thread
//! appends to the file. A slow or full disk never blocks the polling: a
//! chunk that does not fit the writer's queue, or that the disk refuses, is
//! dropped, counted (`bytes_lost` in the status file, which the telemetry
//! process reports as a STATUSTEXT) and marked in the file with a ULog
//! dropout. Timestamps are the autopilot's time of the IMU sample each row
//! descends from (µs), so every topic shares one clock.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, SyncSender, TrySendError};
use std::sync::{Arc, Mutex};

use clap::Args;
use ipc_types::{
    control_flags, hop, ActuatorSample, AttitudeSample, ControlSample, ImuSample, ParamSample,
    RcSample, TopicSubscriber, TruthSample,
};
use serde::Serialize;

use super::common::{log, ProcessArgs, StatusFile};
use super::telemetry::{cpu_time_s, FlightEvent, FlightEvents};
use crate::config::Config;
use crate::error::CliError;
use crate::params::PARAMS;
use crate::report::ulog::{Chunk, ChunkWriter, Encoder, FieldType as T, Format, WriterStats};
use crate::runtime::{self, monotonic_ns};

#[derive(Debug, Clone, Args)]
pub struct LoggerArgs {
    #[command(flatten)]
    pub common: ProcessArgs,
    /// The ULog file to write; an existing file is never overwritten
    /// (`-1`, `-2`, … are appended to the name)
    #[arg(long, default_value = "flight.ulg")]
    pub output: PathBuf,
}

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
}

/// The formats, with their ids. Ours carry every field of the sample
/// (doubles as published); with `px4` also PX4-named topics (floats, PX4's
/// field names) that Flight Review and PlotJuggler's PX4 layouts know.
pub fn formats(px4: bool) -> Vec<(u16, Format)> {
    let mut f = vec![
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
    ];
    if px4 {
        f.extend([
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
        ]);
    }
    f
}

/// Latency from reception at ingest to a stage's publish, µs (NaN: not reached).
fn hop_us(t: &ipc_types::Trace, stage: usize) -> f32 {
    t.latency_ns(stage).map_or(f32::NAN, |ns| ns as f32 / 1e3)
}

fn f32s<const N: usize>(v: &[f64; N]) -> [f32; N] {
    v.map(|x| x as f32)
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
                super::telemetry::controller_name(crate::params::kind_id(c.controller.kind))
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
            .f64s(&s.mag_gauss);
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
            .f32s(&[hop_us(&s.trace, hop::ESTIMATOR)]);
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
            .f32s(&[hop_us(&s.trace, hop::CONTROLLER)]);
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

    pub fn event(&mut self, ev: &FlightEvent) {
        self.enc
            .logging(ev.severity.ulog_level(), ev.time_us, &ev.text);
    }
}

/// Counts per topic.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct TopicCounts {
    pub imu: u64,
    pub rc: u64,
    pub attitude: u64,
    pub control: u64,
    pub actuator: u64,
    pub truth: u64,
    pub params: u64,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct LoggerStatus {
    pub role: &'static str,
    pub file: String,
    pub rows: TopicCounts,
    /// IMU samples missing from the sequence (the 32-deep queue overflowed).
    pub imu_gaps: u64,
    pub events: u64,
    /// Everything lost: chunks the disk refused plus chunks the writer's
    /// queue had no room for, bytes.
    pub bytes_lost: u64,
    pub chunks_dropped_queue_full: u64,
    pub writer: WriterStats,
    pub last_write_error: Option<String>,
    pub receive_errors: u64,
    pub cpu_s: f64,
    pub wall_s: f64,
}

/// A path that does not exist yet: `flight.ulg`, `flight-1.ulg`, …
/// (devices such as /dev/full are used as they are).
pub fn fresh_path(p: &Path) -> PathBuf {
    if !p.is_file() {
        return p.to_path_buf();
    }
    let stem = p
        .file_stem()
        .map_or("flight".into(), |s| s.to_string_lossy().into_owned());
    let ext = p.extension().map(|e| e.to_string_lossy().into_owned());
    for i in 1.. {
        let name = match &ext {
            Some(e) => format!("{stem}-{i}.{e}"),
            None => format!("{stem}-{i}"),
        };
        let c = p.with_file_name(name);
        if !c.exists() {
            return c;
        }
    }
    unreachable!("an unbounded range ends only by returning")
}

type Shared = Arc<Mutex<(WriterStats, Option<String>)>>;

fn spawn_writer(
    file: std::fs::File,
    queue: usize,
    shared: Shared,
) -> (SyncSender<Chunk>, std::thread::JoinHandle<()>) {
    let (tx, rx) = sync_channel::<Chunk>(queue);
    let handle = std::thread::spawn(move || {
        let mut w = ChunkWriter::new(file);
        for chunk in rx {
            w.write(&chunk);
            if let Ok(mut s) = shared.lock() {
                *s = (w.stats, w.last_error.clone());
            }
        }
        if let Err(e) = w.finish() {
            w.last_error = Some(e.to_string());
        }
        if let Ok(mut s) = shared.lock() {
            *s = (w.stats, w.last_error.clone());
        }
    });
    (tx, handle)
}

fn drain<T: ipc_types::TopicSample>(sub: &TopicSubscriber<T>, out: &mut Vec<T>, errors: &mut u64) {
    loop {
        match sub.receive() {
            Ok(Some(s)) => out.push(s),
            Ok(None) => return,
            Err(e) => {
                *errors += 1;
                if *errors < 10 {
                    log("logger", &e.to_string());
                }
            }
        }
    }
}

pub fn run(args: &LoggerArgs) -> Result<(), CliError> {
    let config = args.common.load_config()?;
    let lc = config.logger.clone();
    runtime::signals::install();
    for w in runtime::rt::apply(&config.processes.logger).warnings {
        log("logger", &w);
    }
    let path = fresh_path(&args.output);
    // owner-only (0600), like the status files: a flight log of the vehicle
    let file = super::common::owner_only_file(&path)
        .map_err(|e| CliError::context(format!("cannot open {}", path.display()), e))?;
    let instance = config.instance();
    let (node, _) = runtime::node::create(&format!("logger-{}", std::process::id()))
        .map_err(|e| CliError::runtime(e))?;
    let rt = |e: ipc_types::TopicError| CliError::runtime(e);
    let rc_sub = TopicSubscriber::<RcSample>::open(&node, &instance).map_err(rt)?;
    let att_sub = TopicSubscriber::<AttitudeSample>::open(&node, &instance).map_err(rt)?;
    let ctl_sub = TopicSubscriber::<ControlSample>::open(&node, &instance).map_err(rt)?;
    let act_sub = TopicSubscriber::<ActuatorSample>::open(&node, &instance).map_err(rt)?;
    let truth_sub = TopicSubscriber::<TruthSample>::open(&node, &instance).map_err(rt)?;
    let params_sub = TopicSubscriber::<ParamSample>::open(&node, &instance).map_err(rt)?;
    // Last: the launcher takes a second IMU subscriber as "the logger is wired".
    let imu_sub = TopicSubscriber::<ImuSample>::open(&node, &instance).map_err(rt)?;

    let chunk_bytes = lc.chunk_kib as usize * 1024;
    let shared: Shared = Arc::default();
    let (tx, writer) = spawn_writer(file, lc.queue_chunks as usize, shared.clone());
    // 4 b ϖ_max²: the collective at full throttle, (3.4) with every motor at ϖ_max.
    let max_thrust_n = 4.0 * config.vehicle.thrust_coeff * config.vehicle.motor_max_rad_s.powi(2);
    let mut rows = RowEncoder::new(lc.px4_topics, max_thrust_n, chunk_bytes + 4096);
    // The thesis's vehicle flies a Pixhawk 4 (PX4's board name FMU v5).
    let ver_hw = if config.link.url == "sim" {
        "SITL"
    } else {
        "PX4_FMU_V5"
    };
    let mut status_file = StatusFile::new(args.common.status_file.as_deref());
    let mut status = LoggerStatus {
        role: "logger",
        file: path.display().to_string(),
        ..LoggerStatus::default()
    };
    status_file.write(monotonic_ns(), &status);
    log("logger", &format!("writing {}", path.display()));

    let started_ns = monotonic_ns();
    let cpu0 = cpu_time_s();
    let period_ns = (1e9 / lc.poll_hz) as u64;
    let mut ticker = runtime::ticker::Ticker::new(period_ns);
    let mut events = FlightEvents::default();
    let mut pending: Vec<FlightEvent> = vec![];
    let (mut imu, mut rc, mut att, mut ctl, mut act, mut truth, mut prm) =
        (vec![], vec![], vec![], vec![], vec![], vec![], vec![]);
    let mut started = false;
    let mut now_us = 0u64;
    let mut chunk_span: Option<(u64, u64)> = None;
    let mut dropped_span: Option<(u64, u64)> = None;
    let mut queue_lost_bytes = 0u64;
    let mut last_imu_seq: Option<u64> = None;
    let mut last_params: Option<ParamSample> = None;
    let mut next_flush_ns = started_ns + 1_000_000_000;

    let send = |rows: &mut RowEncoder,
                span: &mut Option<(u64, u64)>,
                dropped: &mut Option<(u64, u64)>,
                lost: &mut u64,
                status: &mut LoggerStatus,
                definitions: bool,
                block: bool| {
        if rows.enc.is_empty() {
            return;
        }
        let (first_us, last_us) = span.take().unwrap_or((0, 0));
        let chunk = Chunk {
            bytes: rows.enc.take(),
            first_us,
            last_us,
            definitions,
        };
        let result = if block || definitions {
            tx.send(chunk).map_err(|e| TrySendError::Disconnected(e.0))
        } else {
            tx.try_send(chunk)
        };
        match result {
            Ok(()) => {}
            Err(TrySendError::Full(c)) | Err(TrySendError::Disconnected(c)) => {
                status.chunks_dropped_queue_full += 1;
                *lost += c.bytes.len() as u64;
                let (a, b) = dropped.unwrap_or((c.first_us, c.last_us));
                *dropped = Some((a.min(c.first_us), b.max(c.last_us)));
            }
        }
    };

    loop {
        let stopping = runtime::signals::stop_requested();
        if !stopping {
            ticker.wait();
        }
        let mut errors = 0;
        drain(&imu_sub, &mut imu, &mut errors);
        drain(&rc_sub, &mut rc, &mut errors);
        drain(&att_sub, &mut att, &mut errors);
        drain(&ctl_sub, &mut ctl, &mut errors);
        drain(&act_sub, &mut act, &mut errors);
        drain(&truth_sub, &mut truth, &mut errors);
        drain(&params_sub, &mut prm, &mut errors);
        status.receive_errors += errors;

        let times = imu
            .iter()
            .map(|s| s.trace.sensor_time_us)
            .chain(rc.iter().map(|s| s.sensor_time_us))
            .chain(att.iter().map(|s| s.trace.sensor_time_us))
            .chain(ctl.iter().map(|s| s.trace.sensor_time_us))
            .chain(act.iter().map(|s| s.trace.sensor_time_us))
            .chain(truth.iter().map(|s| s.sim_time_us));
        let (lo, hi) = times.fold((u64::MAX, 0), |(a, b), t| (a.min(t), b.max(t)));
        // Parameters alone (published before the flight) wait for the first
        // timestamped sample, which sets the log's start time.
        let any = lo <= hi || (stopping && !prm.is_empty());
        if any && !started {
            rows.definitions(if lo <= hi { lo } else { now_us }, &config, ver_hw);
            send(
                &mut rows,
                &mut chunk_span,
                &mut dropped_span,
                &mut queue_lost_bytes,
                &mut status,
                true,
                true,
            );
            started = true;
        }
        if any {
            if rows.enc.is_empty() {
                if let Some((a, b)) = dropped_span.take() {
                    rows.enc
                        .dropout(((b.saturating_sub(a)) / 1000).min(u16::MAX as u64) as u16);
                }
                rows.enc.sync();
            }
            if lo <= hi {
                now_us = now_us.max(hi);
                let (a, b) = chunk_span.unwrap_or((lo, hi));
                chunk_span = Some((a.min(lo), b.max(hi)));
            }
            for s in imu.drain(..) {
                if let Some(prev) = last_imu_seq {
                    if s.trace.imu_seq > prev + 1 {
                        status.imu_gaps += s.trace.imu_seq - prev - 1;
                    }
                }
                last_imu_seq = Some(s.trace.imu_seq);
                status.rows.imu += 1;
                rows.imu(&s);
            }
            for s in rc.drain(..) {
                status.rows.rc += 1;
                rows.rc(&s);
            }
            for s in att.drain(..) {
                status.rows.attitude += 1;
                events.attitude(&s, &mut pending);
                rows.attitude(&s);
            }
            for s in ctl.drain(..) {
                status.rows.control += 1;
                events.control(&s, &mut pending);
                rows.control(&s);
            }
            for s in act.drain(..) {
                status.rows.actuator += 1;
                events.actuator(&s, &mut pending);
                rows.actuator(&s);
            }
            for s in truth.drain(..) {
                status.rows.truth += 1;
                rows.truth(&s);
            }
            for p in prm.drain(..) {
                status.rows.params += 1;
                rows.params(now_us, &p);
                // Parameter changes as ULog `P` messages (pyulog's
                // changed_parameters) and a log line each.
                if let Some(old) = &last_params {
                    if let (Ok(a), Ok(b)) = (
                        crate::params::apply_sample(&config, old),
                        crate::params::apply_sample(&config, &p),
                    ) {
                        for d in PARAMS.iter() {
                            let (x, y) = (d.get(&a), d.get(&b));
                            if x != y {
                                rows.enc.param_f32(d.name, y as f32);
                                pending.push(FlightEvent {
                                    time_us: now_us,
                                    severity: super::telemetry::Severity::Info,
                                    text: format!(
                                        "{}: {x} -> {y} (revision {})",
                                        d.name, p.revision
                                    ),
                                });
                            }
                        }
                    }
                }
                last_params = Some(p);
            }
            for ev in pending.drain(..) {
                status.events += 1;
                rows.event(&ev);
            }
        }
        let now = monotonic_ns();
        if rows.enc.len() >= chunk_bytes
            || (now >= next_flush_ns && !rows.enc.is_empty())
            || stopping
        {
            send(
                &mut rows,
                &mut chunk_span,
                &mut dropped_span,
                &mut queue_lost_bytes,
                &mut status,
                false,
                stopping,
            );
        }
        if now >= next_flush_ns || stopping {
            next_flush_ns = now + 1_000_000_000;
            if let Ok(s) = shared.lock() {
                status.writer = s.0;
                status.last_write_error = s.1.clone();
            }
            status.bytes_lost = status.writer.bytes_lost + queue_lost_bytes;
            status.cpu_s = cpu_time_s() - cpu0;
            status.wall_s = (now - started_ns) as f64 / 1e9;
            status_file.write(now, &status);
        }
        if stopping {
            break;
        }
    }
    drop(tx);
    let _ = writer.join();
    if let Ok(s) = shared.lock() {
        status.writer = s.0;
        status.last_write_error = s.1.clone();
    }
    status.bytes_lost = status.writer.bytes_lost + queue_lost_bytes;
    status.cpu_s = cpu_time_s() - cpu0;
    status.wall_s = (monotonic_ns() - started_ns) as f64 / 1e9;
    status_file.write(monotonic_ns(), &status);
    if status.bytes_lost > 0 {
        log(
            "logger",
            &format!(
                "{} bytes of flight data lost ({})",
                status.bytes_lost,
                status
                    .last_write_error
                    .as_deref()
                    .unwrap_or("writer queue full")
            ),
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::ulog::parse;
    use ipc_types::{Trace, LAYOUT_VERSION};

    #[test]
    fn every_format_matches_its_rows() {
        let c = Config::thesis_config();
        let mut r = RowEncoder::new(true, 50.0, 1 << 16);
        r.definitions(1000, &c, "SIM");
        let trace = Trace {
            imu_seq: 7,
            sensor_time_us: 1000,
            rx_ns: 5_000,
            hop_ns: [6_000, 8_000, 9_000, 0],
        };
        r.imu(&ImuSample {
            layout_version: LAYOUT_VERSION,
            trace,
            gyro_rad_s: [0.1, 0.2, 0.3],
            ..ImuSample::default()
        });
        r.rc(&RcSample::default());
        r.attitude(&AttitudeSample {
            trace,
            q: [1.0, 0.0, 0.0, 0.0],
            ..AttitudeSample::default()
        });
        r.control(&ControlSample {
            trace,
            thrust_n: 25.0,
            flags: control_flags::ARMED,
            ..ControlSample::default()
        });
        r.actuator(&ActuatorSample {
            trace,
            pwm_us: [1000, 1100, 1200, 1300],
            ..ActuatorSample::default()
        });
        r.truth(&TruthSample::default());
        r.params(1000, &crate::params::to_sample(&c, 0, 0));
        let log = parse(r.enc.bytes()).unwrap();
        for (_, f) in formats(true) {
            assert!(
                log.topic(&f.name).is_some_and(|t| t.len() == 1),
                "{}",
                f.name
            );
        }
        assert_eq!(log.info["sys_name"], "quadctl");
        assert_eq!(log.initial_params["ATT_PD_ALPHA"], 4.5);
        assert_eq!(
            log.topic("imu").unwrap().column("gyro_rad_s[2]").unwrap(),
            &[0.3]
        );
        let lat = log.topic("actuator").unwrap();
        assert_eq!(lat.column("hop_latency_us[2]").unwrap(), &[4.0]);
        assert!(lat.column("hop_latency_us[3]").unwrap()[0].is_nan());
        let sp = log.topic("vehicle_attitude_setpoint").unwrap();
        assert_eq!(sp.column("thrust_body[2]").unwrap(), &[-0.5]);
        let out = log.topic("actuator_outputs").unwrap();
        assert_eq!(out.column("output[3]").unwrap(), &[1300.0]);
        assert_eq!(
            log.topic("vehicle_status")
                .unwrap()
                .column("arming_state")
                .unwrap(),
            &[2.0]
        );
    }

    #[test]
    fn an_existing_log_is_never_overwritten() {
        let dir = std::env::temp_dir().join(format!("logger-fresh-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("flight.ulg");
        assert_eq!(fresh_path(&p), p);
        std::fs::write(&p, b"x").unwrap();
        assert_eq!(fresh_path(&p), dir.join("flight-1.ulg"));
        assert_eq!(fresh_path(Path::new("/dev/full")), Path::new("/dev/full"));
        let _ = std::fs::remove_dir_all(dir);
    }
}
