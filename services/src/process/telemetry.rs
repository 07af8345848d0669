//! The telemetry process: the link to a ground station (QGroundControl,
//! MAVProxy, pymavlink; docs/ground-station.md).
//!
//! It only *reads* the pipeline: the attitude, control, actuator and IMU
//! topics are polled (shared-memory reads, never a wait on their events, so
//! a publisher in the 1 kHz loop pays nothing for this reader) at
//! [`POLL_PERIOD_NS`] and streamed as MAVLink 2 at the rates of
//! `[telemetry]`: HEARTBEAT, ATTITUDE, ATTITUDE_QUATERNION,
//! ATTITUDE_TARGET, SERVO_OUTPUT_RAW, decimated HIGHRES_IMU, and
//! STATUSTEXT for events ([`FlightEvents`]). It serves the parameter
//! protocol ([`ParamServer`]): an accepted PARAM_SET is published as a new
//! [`ParamSample`], which the controller and the estimator apply on their
//! next cycle. Optionally it also sends the thesis's Simulink serial
//! framing ([`simulink_frame`]).

use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::Args;
use ipc_types::{
    attitude_status, control_flags, controller_id, imu_valid, safe_state, ActuatorSample,
    AttitudeSample, ControlSample, ImuSample, ParamSample, TopicPublisher, TopicSubscriber,
};
use mavlink::dialects::common::{MavCmd, MavMessage, MavParamType, MavResult, MavSeverity};
use mavlink::Message as _;
use serde::Serialize;

use super::common::{log, read_status, ProcessArgs, StatusFile};
use crate::config::Config;
use crate::error::CliError;
use crate::link::frame::{FrameEncoder, FrameParser, ParserStats};
use crate::link::messages::{self, fields, ImuFields};
use crate::link::signing::{self, LinkSigning, SigningMode, SigningStats, Verdict};
use crate::link::{Link, LinkUrl};
use crate::params::{self, PARAMS, SAVE_PARAM};
use crate::runtime::{self, monotonic_ns};

/// The topics are drained this often (the queues hold ≥ 256 ms at 1 kHz).
pub const POLL_PERIOD_NS: u64 = 10_000_000;

#[derive(Debug, Clone, Args)]
pub struct TelemetryArgs {
    #[command(flatten)]
    pub common: ProcessArgs,
    /// Where PARAM_SET CFG_SAVE=1 and MAV_CMD_PREFLIGHT_STORAGE write the
    /// current values as a configuration overlay (`base = "<--config>"`)
    #[arg(long)]
    pub save_config: Option<PathBuf>,
    /// The logger's status file: data it loses are reported as STATUSTEXT
    #[arg(long)]
    pub logger_status: Option<PathBuf>,
}

// ---- Events ----

/// MAVLink severities (equal to the ULog log levels '0'–'7').
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Severity {
    Critical = 2,
    Warning = 4,
    Notice = 5,
    Info = 6,
}

impl Severity {
    pub fn mav(self) -> MavSeverity {
        match self {
            Self::Critical => MavSeverity::MAV_SEVERITY_CRITICAL,
            Self::Warning => MavSeverity::MAV_SEVERITY_WARNING,
            Self::Notice => MavSeverity::MAV_SEVERITY_NOTICE,
            Self::Info => MavSeverity::MAV_SEVERITY_INFO,
        }
    }

    /// The ULog `L` level character.
    pub fn ulog_level(self) -> u8 {
        b'0' + self as u8
    }
}

/// Something a pilot should be told, at autopilot time `time_us`.
#[derive(Debug, Clone, PartialEq)]
pub struct FlightEvent {
    pub time_us: u64,
    pub severity: Severity,
    pub text: String,
}

/// Turns the sample streams into events: arm/disarm, controller changes,
/// RC loss, the actuator's failsafe stages, the estimator becoming invalid
/// or degraded. Pure: fed every sample, returns only the transitions (the
/// first sample sets the baseline; a degraded estimate is reported at most
/// once per [`DEGRADED_REPORT_GAP_US`]). Shared with the logger.
#[derive(Debug, Default, Clone)]
pub struct FlightEvents {
    armed: Option<bool>,
    controller: Option<u32>,
    rc_lost: Option<bool>,
    safe_state: Option<u32>,
    valid: Option<bool>,
    degraded: bool,
    degraded_reported_us: Option<u64>,
    arm_notices: u32,
    arm_notices_reported_us: u64,
}

pub const DEGRADED_REPORT_GAP_US: u64 = 2_000_000;
/// A standing arm notice is said again this often (PX4 repeats its
/// preflight failures too), until it is resolved.
pub const ARM_NOTICE_REPEAT_US: u64 = 5_000_000;

pub fn controller_name(id: u32) -> &'static str {
    match id {
        controller_id::PD_LIKE => "PD-like (6.10)",
        controller_id::PID_LIKE => "PID-like (6.13)",
        controller_id::NESTED => "nested (6.19)/(6.20)",
        _ => "unknown",
    }
}

impl FlightEvents {
    fn push(out: &mut Vec<FlightEvent>, time_us: u64, severity: Severity, text: impl Into<String>) {
        out.push(FlightEvent {
            time_us,
            severity,
            text: text.into(),
        });
    }

    pub fn control(&mut self, c: &ControlSample, out: &mut Vec<FlightEvent>) {
        let t = c.trace.sensor_time_us;
        let armed = c.flags & control_flags::ARMED != 0;
        if self.armed.is_some_and(|a| a != armed) || (self.armed.is_none() && armed) {
            let text = if armed { "Armed" } else { "Disarmed" };
            Self::push(out, t, Severity::Notice, text);
        }
        self.armed = Some(armed);
        match self.controller {
            None => Self::push(
                out,
                t,
                Severity::Info,
                format!("Controller: {}", controller_name(c.controller_id)),
            ),
            Some(id) if id != c.controller_id => Self::push(
                out,
                t,
                Severity::Notice,
                format!(
                    "Controller switched to {}",
                    controller_name(c.controller_id)
                ),
            ),
            _ => {}
        }
        self.controller = Some(c.controller_id);
        let lost = c.flags & control_flags::RC_LOST != 0;
        match (self.rc_lost, lost) {
            (Some(false), true) => Self::push(
                out,
                t,
                Severity::Warning,
                "RC lost: levelling, thrust ramps down",
            ),
            (Some(true), false) => Self::push(out, t, Severity::Notice, "RC regained"),
            _ => {}
        }
        self.rc_lost = Some(lost);
        let n = c.arm_notices;
        let fresh = n & !self.arm_notices;
        let repeat = n != 0 && t >= self.arm_notices_reported_us + ARM_NOTICE_REPEAT_US;
        if fresh != 0 || repeat {
            let say = if repeat { n } else { fresh };
            for (bit, text) in ipc_types::arm_notice::ALL {
                if say & bit != 0 {
                    let sev = if bit == ipc_types::arm_notice::AUTOPILOT_ARMED_STACK_DISARMED {
                        Severity::Critical
                    } else {
                        Severity::Warning
                    };
                    Self::push(out, t, sev, text);
                }
            }
            self.arm_notices_reported_us = t;
        }
        self.arm_notices = n;
    }

    pub fn actuator(&mut self, a: &ActuatorSample, out: &mut Vec<FlightEvent>) {
        let t = a.trace.sensor_time_us;
        let s = a.safe_state;
        if self.safe_state != Some(s) && !(self.safe_state.is_none() && s == safe_state::NOMINAL) {
            let (sev, text) = match s {
                safe_state::NOMINAL => (Severity::Notice, "Failsafe cleared"),
                safe_state::HOLD => (
                    Severity::Warning,
                    "Failsafe: input stale, holding the last command",
                ),
                safe_state::RAMP_DOWN => (Severity::Critical, "Failsafe: ramping the motors down"),
                safe_state::DISARMED => (Severity::Critical, "Failsafe: motors disarmed"),
                _ => (Severity::Warning, "Failsafe: unknown state"),
            };
            Self::push(out, t, sev, text);
        }
        self.safe_state = Some(s);
    }

    pub fn attitude(&mut self, a: &AttitudeSample, out: &mut Vec<FlightEvent>) {
        let t = a.trace.sensor_time_us;
        let valid = a.status & attitude_status::VALID != 0;
        match (self.valid, valid) {
            (Some(true), false) | (None, false) => {
                let text = if a.status & attitude_status::IMU_STARVED != 0 && a.imu_rate_hz <= 0.0 {
                    "Estimator invalid: IMU stream not yet proven at its rate".to_string()
                } else if a.status & attitude_status::IMU_STARVED != 0 {
                    format!(
                        "Estimator invalid: IMU stream at {:.0} Hz, below its rate",
                        a.imu_rate_hz
                    )
                } else {
                    "Estimator invalid".to_string()
                };
                Self::push(out, t, Severity::Critical, text)
            }
            (Some(false), true) => Self::push(out, t, Severity::Notice, "Estimator valid again"),
            _ => {}
        }
        self.valid = Some(valid);
        let degraded = a.status & attitude_status::DEGRADED != 0;
        if degraded
            && !self.degraded
            && self
                .degraded_reported_us
                .is_none_or(|r| t >= r + DEGRADED_REPORT_GAP_US)
        {
            self.degraded_reported_us = Some(t);
            Self::push(
                out,
                t,
                Severity::Warning,
                format!(
                    "Estimator degraded ({} missed deadlines, {} rejected samples)",
                    a.missed_deadlines, a.rejected_samples
                ),
            );
        }
        self.degraded = degraded;
    }
}

// ---- Parameters ----

/// Where the current values are saved.
#[derive(Debug, Clone)]
pub struct SaveTarget {
    pub path: PathBuf,
    /// The overlay's `base`: the configuration file the process started
    /// from (absolute), or "default".
    pub base: String,
}

#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct ParamStats {
    pub list_requests: u64,
    pub read_requests: u64,
    pub sets_accepted: u64,
    pub sets_refused: u64,
    /// Of the refused: by the in-flight rules (state reset, envelope, step).
    pub refused_armed: u64,
    pub saves: u64,
    pub commands: u64,
}

/// What handling one message produced.
#[derive(Debug, Default)]
pub struct Outbox {
    pub send: Vec<MavMessage>,
    /// A new parameter set for the controller and the estimator.
    pub publish: Option<ParamSample>,
    pub texts: Vec<(Severity, String)>,
}

/// The MAVLink parameter protocol over [`params::PARAMS`] (plus
/// [`SAVE_PARAM`] last), every value a MAV_PARAM_TYPE_REAL32. Changes are
/// checked by [`params::set`] (the configuration's own ranges); a refusal
/// answers the old value and says why in a STATUSTEXT.
pub struct ParamServer {
    config: Config,
    startup: Config,
    revision: u64,
    system_id: u8,
    component_id: u8,
    save: Option<SaveTarget>,
    /// Set from the controller's samples: the in-flight rules apply.
    armed: bool,
    pub stats: ParamStats,
}

impl ParamServer {
    pub fn new(config: &Config, save: Option<SaveTarget>) -> Self {
        Self {
            config: config.clone(),
            startup: config.clone(),
            revision: 0,
            system_id: config.telemetry.system_id,
            component_id: config.telemetry.component_id,
            save,
            armed: false,
            stats: ParamStats::default(),
        }
    }

    /// Whether the vehicle is armed (the controller's ARMED flag).
    pub fn set_armed(&mut self, armed: bool) {
        self.armed = armed;
    }

    /// `param_count`: the tunables and the save trigger.
    pub fn count() -> u16 {
        PARAMS.len() as u16 + 1
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    pub fn revision(&self) -> u64 {
        self.revision
    }

    pub fn sample(&self, now_ns: u64) -> ParamSample {
        params::to_sample(&self.config, self.revision, now_ns)
    }

    fn value_msg(&self, index: usize) -> Option<MavMessage> {
        let (name, value) = match PARAMS.get(index) {
            Some(p) => (p.name, p.get(&self.config) as f32),
            None if index == PARAMS.len() => (SAVE_PARAM, 0.0),
            None => return None,
        };
        Some(messages::param_value(
            name,
            value,
            Self::count(),
            index as u16,
        ))
    }

    fn index_of(name: &str) -> Option<usize> {
        params::find(name)
            .map(|(i, _)| i)
            .or((name == SAVE_PARAM).then_some(PARAMS.len()))
    }

    fn for_us(&self, target_system: u8, target_component: u8) -> bool {
        (target_system == 0 || target_system == self.system_id)
            && (target_component == 0 || target_component == self.component_id)
    }

    fn adopt(&mut self, next: Config, now_ns: u64, out: &mut Outbox) {
        if next != self.config {
            self.config = next;
            self.revision += 1;
            out.publish = Some(self.sample(now_ns));
        }
    }

    /// Writes the overlay (via a temporary file and rename).
    fn save_now(&mut self, out: &mut Outbox) -> bool {
        let Some(t) = &self.save else {
            out.texts.push((
                Severity::Warning,
                "Save refused: the telemetry process has no --save-config path".into(),
            ));
            return false;
        };
        let header = format!(
            "# Live parameters (revision {}) saved by the telemetry process.\n\
             # Fly with: quadctl fly --config {}\n",
            self.revision,
            t.path.display()
        );
        let result = params::overlay_toml(&self.config, &t.base, &header).and_then(|text| {
            let tmp = t.path.with_extension("toml.tmp");
            std::fs::write(&tmp, text)
                .and_then(|_| std::fs::rename(&tmp, &t.path))
                .map_err(|e| e.to_string())
        });
        match result {
            Ok(()) => {
                self.stats.saves += 1;
                out.texts.push((
                    Severity::Info,
                    format!("Parameters saved to {}", t.path.display()),
                ));
                true
            }
            Err(e) => {
                out.texts.push((
                    Severity::Warning,
                    format!("Save to {} failed: {e}", t.path.display()),
                ));
                false
            }
        }
    }

    fn load_saved(&mut self, now_ns: u64, out: &mut Outbox) -> bool {
        let Some(path) = self.save.as_ref().map(|t| t.path.clone()) else {
            return false;
        };
        let loaded = Config::load(&path)
            .map_err(|e| e.to_string())
            .and_then(|c| params::apply_sample(&self.config, &params::to_sample(&c, 0, 0)));
        match loaded {
            Ok(next) => {
                self.adopt(next, now_ns, out);
                out.texts.push((
                    Severity::Info,
                    format!("Parameters loaded from {}", path.display()),
                ));
                true
            }
            Err(e) => {
                out.texts
                    .push((Severity::Warning, format!("Load failed: {e}")));
                false
            }
        }
    }

    /// A PARAM_SET value: the float itself, or for an integer type the
    /// bytes of the float field (the "bytewise" convention of PX4 and QGC).
    fn set_value(value: f32, ty: MavParamType) -> f64 {
        use MavParamType as T;
        match ty {
            T::MAV_PARAM_TYPE_INT32 | T::MAV_PARAM_TYPE_INT16 | T::MAV_PARAM_TYPE_INT8 => {
                i32::from_le_bytes(value.to_le_bytes()) as f64
            }
            T::MAV_PARAM_TYPE_UINT32 | T::MAV_PARAM_TYPE_UINT16 | T::MAV_PARAM_TYPE_UINT8 => {
                u32::from_le_bytes(value.to_le_bytes()) as f64
            }
            _ => params::from_f32(value),
        }
    }

    /// Handles one message from the ground station (system/component `from`).
    pub fn handle(&mut self, from: (u8, u8), msg: &MavMessage, now_ns: u64, out: &mut Outbox) {
        match msg {
            MavMessage::PARAM_REQUEST_LIST(d)
                if self.for_us(d.target_system, d.target_component) =>
            {
                self.stats.list_requests += 1;
                out.send
                    .extend((0..Self::count() as usize).filter_map(|i| self.value_msg(i)));
            }
            MavMessage::PARAM_REQUEST_READ(d)
                if self.for_us(d.target_system, d.target_component) =>
            {
                self.stats.read_requests += 1;
                let index = if d.param_index >= 0 {
                    Some(d.param_index as usize)
                } else {
                    Self::index_of(&messages::param_id_str(&d.param_id[..]))
                };
                if let Some(m) = index.and_then(|i| self.value_msg(i)) {
                    out.send.push(m);
                }
            }
            MavMessage::PARAM_SET(d) if self.for_us(d.target_system, d.target_component) => {
                let name = messages::param_id_str(&d.param_id[..]);
                let value = Self::set_value(d.param_value, d.param_type);
                if name == SAVE_PARAM {
                    if value == 1.0 {
                        self.save_now(out);
                    }
                    out.send.extend(self.value_msg(PARAMS.len()));
                    return;
                }
                let Some(index) = Self::index_of(&name) else {
                    self.stats.sets_refused += 1;
                    out.texts
                        .push((Severity::Warning, format!("PARAM_SET: no parameter {name}")));
                    return;
                };
                let old = PARAMS[index].get(&self.config);
                if self.armed {
                    let step = self.config.telemetry.armed_max_step_ratio;
                    if let Err(e) = params::check_in_flight(index, old, value, step) {
                        self.stats.sets_refused += 1;
                        self.stats.refused_armed += 1;
                        out.texts.push((
                            Severity::Warning,
                            format!(
                                "PARAM_SET refused while armed (from {}/{}): {e}",
                                from.0, from.1
                            ),
                        ));
                        out.send.extend(self.value_msg(index));
                        return;
                    }
                }
                match params::set(&self.config, &name, value) {
                    Ok(next) => {
                        self.stats.sets_accepted += 1;
                        if next != self.config {
                            // the source goes with every change (journal and STATUSTEXT)
                            out.texts.push((
                                Severity::Info,
                                format!(
                                    "{name}: {old} -> {value} (revision {}, from {}/{}{})",
                                    self.revision + 1,
                                    from.0,
                                    from.1,
                                    if self.armed { ", armed" } else { "" }
                                ),
                            ));
                        }
                        self.adopt(next, now_ns, out);
                    }
                    Err(e) => {
                        self.stats.sets_refused += 1;
                        out.texts
                            .push((Severity::Warning, format!("PARAM_SET refused: {e}")));
                    }
                }
                out.send.extend(self.value_msg(index));
            }
            MavMessage::COMMAND_LONG(c) if self.for_us(c.target_system, c.target_component) => {
                self.stats.commands += 1;
                let result = if c.command == MavCmd::MAV_CMD_PREFLIGHT_STORAGE
                    && self.armed
                    && c.param1 as i32 != 1
                {
                    // loading or resetting changes every value at once
                    self.stats.refused_armed += 1;
                    out.texts.push((
                        Severity::Warning,
                        format!(
                            "Parameter load/reset refused while armed (from {}/{})",
                            from.0, from.1
                        ),
                    ));
                    MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                } else if c.command == MavCmd::MAV_CMD_PREFLIGHT_STORAGE {
                    // param1: 0 read from storage, 1 write, 2 reset to the start values
                    let ok = match c.param1 as i32 {
                        0 => self.load_saved(now_ns, out),
                        1 => self.save_now(out),
                        2 => {
                            let start = self.startup.clone();
                            let next = params::apply_sample(
                                &self.config,
                                &params::to_sample(&start, 0, 0),
                            );
                            next.map(|n| self.adopt(n, now_ns, out)).is_ok()
                        }
                        _ => false,
                    };
                    if ok {
                        MavResult::MAV_RESULT_ACCEPTED
                    } else {
                        MavResult::MAV_RESULT_FAILED
                    }
                } else {
                    MavResult::MAV_RESULT_UNSUPPORTED
                };
                out.send
                    .push(messages::command_ack(c.command, result, from.0, from.1));
            }
            MavMessage::MISSION_REQUEST_LIST(d)
                if self.for_us(d.target_system, d.target_component) =>
            {
                // No missions: an empty list ends QGroundControl's download at once.
                out.send
                    .push(messages::mission_count(0, d.mission_type, from.0, from.1));
            }
            _ => {}
        }
    }
}

// ---- Streams ----

/// A periodic stream on absolute deadlines (0 Hz = off).
#[derive(Debug, Clone, Copy)]
struct Stream {
    period_ns: u64,
    next_ns: u64,
}

impl Stream {
    fn new(rate_hz: f64, now_ns: u64) -> Self {
        let period_ns = if rate_hz > 0.0 {
            (1e9 / rate_hz) as u64
        } else {
            0
        };
        Self {
            period_ns,
            next_ns: now_ns,
        }
    }

    fn due(&mut self, now_ns: u64) -> bool {
        if self.period_ns == 0 || now_ns < self.next_ns {
            return false;
        }
        self.next_ns += self.period_ns;
        if self.next_ns <= now_ns {
            self.next_ns = now_ns + self.period_ns;
        }
        true
    }

    fn next(&self) -> u64 {
        if self.period_ns == 0 {
            u64::MAX
        } else {
            self.next_ns
        }
    }
}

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

// ---- The process ----

#[derive(Debug, Clone, Default, Serialize)]
pub struct TelemetryStatus {
    pub role: &'static str,
    pub link: String,
    pub connected: bool,
    pub system_id: u8,
    pub component_id: u8,
    pub frames_sent: u64,
    pub send_errors: u64,
    pub gcs_heartbeats: u64,
    pub gcs_system_id: Option<u8>,
    pub params_revision: u64,
    pub params: ParamStats,
    pub events: u64,
    pub last_event: String,
    pub attitude_samples: u64,
    pub control_samples: u64,
    pub actuator_samples: u64,
    pub imu_samples: u64,
    pub simulink_frames: u64,
    pub logger_bytes_lost: u64,
    pub receive_errors: u64,
    pub parser: ParserStats,
    /// `telemetry.signing`; refusals by reason.
    pub signing: SigningMode,
    pub signature: SigningStats,
    /// Frames from a system id outside `telemetry.gcs_system_ids`.
    pub foreign_system_refused: u64,
    /// Loops that stopped reading at `telemetry.max_frames_per_cycle`.
    pub frame_budget_hits: u64,
    /// CPU time this process used (user + system), s, and over how long.
    pub cpu_s: f64,
    pub wall_s: f64,
}

/// CPU time of this process so far (user + system), s.
pub fn cpu_time_s() -> f64 {
    // SAFETY: getrusage writes only the struct it is given.
    let mut ru: libc::rusage = unsafe { core::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

fn save_target(args: &TelemetryArgs) -> Option<SaveTarget> {
    let path = args.save_config.clone()?;
    let base = match &args.common.config {
        Some(c) => std::fs::canonicalize(c)
            .unwrap_or_else(|_| c.clone())
            .display()
            .to_string(),
        None => "default".into(),
    };
    Some(SaveTarget { path, base })
}

fn open_link(url: &LinkUrl, what: &str, lock_peer: bool) -> Option<Link> {
    match Link::open(url) {
        Ok(mut l) => {
            if !lock_peer {
                l.follow_any_peer();
            }
            Some(l)
        }
        Err(e) => {
            log("telemetry", &format!("{what}: {e}; retrying in 1 s"));
            None
        }
    }
}

/// Everything the streams need from the topics.
#[derive(Default)]
struct Latest {
    att: Option<AttitudeSample>,
    ctl: Option<ControlSample>,
    act: Option<ActuatorSample>,
    imu: Option<ImuSample>,
}

pub fn run(args: &TelemetryArgs) -> Result<(), CliError> {
    let config = args.common.load_config()?;
    let t = config.telemetry.clone();
    let url: LinkUrl = t
        .url
        .parse()
        .map_err(|e: crate::link::LinkError| CliError::Usage(format!("telemetry.url: {e}")))?;
    let simulink_url: Option<LinkUrl> = if t.simulink_url.is_empty() {
        None
    } else {
        Some(
            t.simulink_url
                .parse()
                .map_err(|e: crate::link::LinkError| {
                    CliError::Usage(format!("telemetry.simulink_url: {e}"))
                })?,
        )
    };
    runtime::signals::install();
    for w in runtime::rt::apply(&config.processes.telemetry).warnings {
        log("telemetry", &w);
    }
    let instance = config.instance();
    let (node, _) = runtime::node::create(&format!("telemetry-{}", std::process::id()))
        .map_err(|e| CliError::runtime(e))?;
    let rt = |e: ipc_types::TopicError| CliError::runtime(e);
    let att_sub =
        TopicSubscriber::<AttitudeSample>::open_with_buffer(&node, &instance, 256).map_err(rt)?;
    let ctl_sub =
        TopicSubscriber::<ControlSample>::open_with_buffer(&node, &instance, 256).map_err(rt)?;
    let act_sub =
        TopicSubscriber::<ActuatorSample>::open_with_buffer(&node, &instance, 256).map_err(rt)?;
    let imu_sub =
        TopicSubscriber::<ImuSample>::open_with_buffer(&node, &instance, 4).map_err(rt)?;
    let params_pub = TopicPublisher::<ParamSample>::open(&node, &instance).map_err(rt)?;

    let mut server = ParamServer::new(&config, save_target(args));
    if params_pub.publish(&server.sample(monotonic_ns())).is_err() {
        log("telemetry", "cannot publish the parameters");
    }
    let mut status_file = StatusFile::new(args.common.status_file.as_deref());
    let mut status = TelemetryStatus {
        role: "telemetry",
        link: url.to_string(),
        system_id: t.system_id,
        component_id: t.component_id,
        ..TelemetryStatus::default()
    };
    let mut encoder = FrameEncoder::new(t.system_id, t.component_id);
    let mut parser = FrameParser::new();
    let mut signing = match t.signing {
        SigningMode::Off => None,
        SigningMode::Required => {
            let key = signing::read_key_file(Path::new(&t.signing_key_file))
                .map_err(|e| CliError::Usage(format!("telemetry.signing_key_file: {e}")))?;
            Some(LinkSigning::new(key, 0))
        }
    };
    status.signing = t.signing;
    let max_frames = t.max_frames_per_cycle as usize;
    // 4 b ϖ_max²: the collective at full throttle, (3.4) with every motor at ϖ_max.
    let max_thrust_n = 4.0 * config.vehicle.thrust_coeff * config.vehicle.motor_max_rad_s.powi(2);

    let started_ns = monotonic_ns();
    let cpu0 = cpu_time_s();
    let mut link = open_link(&url, "telemetry.url", t.udpin_lock_peer);
    let mut simulink = simulink_url
        .as_ref()
        .and_then(|u| open_link(u, "telemetry.simulink_url", true));
    let mut next_reopen = started_ns + 1_000_000_000;
    let now = monotonic_ns();
    let mut heartbeat = Stream::new(t.heartbeat_hz, now);
    let mut attitude = Stream::new(t.attitude_hz, now);
    let mut target = Stream::new(t.attitude_target_hz, now);
    let mut servo = Stream::new(t.servo_output_hz, now);
    let mut imu = Stream::new(t.highres_imu_hz, now);
    let mut sim_stream = Stream::new(
        if simulink_url.is_some() {
            t.simulink_hz
        } else {
            0.0
        },
        now,
    );
    let mut poll = Stream::new(1e9 / POLL_PERIOD_NS as f64, now);
    let mut housekeeping = Stream::new(1.0, now);
    let mut latest = Latest::default();
    let mut events = FlightEvents::default();
    let mut pending: Vec<FlightEvent> = vec![];
    let mut texts: Vec<(Severity, String)> = vec![];
    let mut text_id: u16 = 0;
    let mut received: Vec<(u8, u8, MavMessage)> = vec![];
    let mut buf = [0u8; 4096];

    while !runtime::signals::stop_requested() {
        let now = monotonic_ns();
        let missing = link.is_none() || (simulink.is_none() && simulink_url.is_some());
        if missing && now >= next_reopen {
            next_reopen = now + 1_000_000_000;
            if link.is_none() {
                link = open_link(&url, "telemetry.url", t.udpin_lock_peer);
            }
            if simulink.is_none() {
                simulink = simulink_url
                    .as_ref()
                    .and_then(|u| open_link(u, "telemetry.simulink_url", true));
            }
        }
        status.connected = link.is_some();

        // Sleep in the socket until the next stream is due or the ground
        // station says something.
        let next_due = [
            heartbeat.next(),
            attitude.next(),
            target.next(),
            servo.next(),
            imu.next(),
            sim_stream.next(),
            poll.next(),
            housekeeping.next(),
        ]
        .into_iter()
        .min()
        .unwrap_or(now);
        let wait = Duration::from_nanos(next_due.saturating_sub(now).min(100_000_000));
        match &mut link {
            Some(l) => {
                let mut n = l.recv(&mut buf, wait).unwrap_or_else(|e| {
                    status.receive_errors += 1;
                    if status.receive_errors < 10 {
                        log("telemetry", &format!("receive: {e}"));
                    }
                    0
                });
                while n > 0 {
                    parser.push_frames(&buf[..n], |h, raw, m| {
                        if let Some(s) = signing.as_mut() {
                            if s.check(raw) != Verdict::Accept {
                                return;
                            }
                        }
                        if !t.gcs_system_ids.is_empty() && !t.gcs_system_ids.contains(&h.system_id)
                        {
                            status.foreign_system_refused += 1;
                            return;
                        }
                        received.push((h.system_id, h.component_id, m))
                    });
                    if received.len() >= max_frames {
                        // the rest waits in the socket: the streams go first
                        status.frame_budget_hits += 1;
                        break;
                    }
                    n = l.recv_now(&mut buf).unwrap_or(0);
                }
            }
            None => std::thread::sleep(wait),
        }
        let now = monotonic_ns();
        let mut out = Outbox::default();
        server.set_armed(
            latest
                .ctl
                .is_some_and(|c| c.flags & control_flags::ARMED != 0),
        );
        for (sys, comp, msg) in received.drain(..) {
            if let MavMessage::HEARTBEAT(_) = &msg {
                status.gcs_heartbeats += 1;
                if status.gcs_system_id != Some(sys) {
                    // A ground station that just connected missed the
                    // events so far: tell it the state.
                    if let Some(c) = &latest.ctl {
                        texts.push((
                            Severity::Info,
                            format!("Controller: {}", controller_name(c.controller_id)),
                        ));
                    }
                    if status.logger_bytes_lost > 0 {
                        texts.push((
                            Severity::Warning,
                            logger_loss_text(status.logger_bytes_lost),
                        ));
                    }
                }
                status.gcs_system_id = Some(sys);
            }
            server.handle((sys, comp), &msg, now, &mut out);
        }
        if let Some(p) = out.publish.take() {
            if params_pub.publish(&p).is_err() {
                log("telemetry", "cannot publish the parameters");
            }
        }
        texts.append(&mut out.texts);

        if poll.due(now) {
            // A controller, estimator or logger that (re)started gets the
            // current parameters (the topic's history) within one poll.
            let _ = params_pub.update_connections();
            loop {
                match att_sub.receive() {
                    Ok(Some(a)) => {
                        status.attitude_samples += 1;
                        events.attitude(&a, &mut pending);
                        latest.att = Some(a);
                    }
                    Ok(None) => break,
                    Err(_) => status.receive_errors += 1,
                }
            }
            loop {
                match ctl_sub.receive() {
                    Ok(Some(c)) => {
                        status.control_samples += 1;
                        events.control(&c, &mut pending);
                        latest.ctl = Some(c);
                    }
                    Ok(None) => break,
                    Err(_) => status.receive_errors += 1,
                }
            }
            loop {
                match act_sub.receive() {
                    Ok(Some(a)) => {
                        status.actuator_samples += 1;
                        events.actuator(&a, &mut pending);
                        latest.act = Some(a);
                    }
                    Ok(None) => break,
                    Err(_) => status.receive_errors += 1,
                }
            }
            if let Ok(Some((s, skipped))) = imu_sub.latest() {
                status.imu_samples += 1 + skipped as u64;
                latest.imu = Some(s);
            }
            for e in pending.drain(..) {
                status.events += 1;
                status.last_event = e.text.clone();
                texts.push((e.severity, e.text));
            }
        }

        if housekeeping.due(now) {
            if let Some(p) = &args.logger_status {
                let lost = logger_bytes_lost(p);
                if lost > status.logger_bytes_lost {
                    texts.push((Severity::Warning, logger_loss_text(lost)));
                    status.logger_bytes_lost = lost;
                }
            }
            status.params_revision = server.revision();
            status.params = server.stats;
            status.parser = parser.stats();
            if let Some(s) = &signing {
                status.signature = s.stats;
            }
            status.cpu_s = cpu_time_s() - cpu0;
            status.wall_s = (now - started_ns) as f64 / 1e9;
            status_file.write(now, &status);
        }

        let Some(l) = link.as_mut() else {
            continue;
        };
        let mut send = |l: &mut Link, m: &MavMessage, status: &mut TelemetryStatus| {
            let frame = encoder.encode(m);
            let frame = match signing.as_mut() {
                Some(s) => s.sign(frame, MavMessage::extra_crc(m.message_id())),
                None => frame,
            };
            match l.send(frame) {
                Ok(()) => status.frames_sent += 1,
                Err(_) => status.send_errors += 1,
            }
        };
        for m in &out.send {
            send(l, m, &mut status);
        }
        for (sev, text) in texts.drain(..) {
            log("telemetry", &text);
            text_id = text_id.wrapping_add(1).max(1);
            for m in messages::statustext_chunks(sev.mav(), &text, text_id) {
                send(l, &m, &mut status);
            }
        }
        if heartbeat.due(now) {
            let armed = latest
                .ctl
                .is_some_and(|c| c.flags & control_flags::ARMED != 0);
            let failsafe = latest
                .act
                .is_some_and(|a| a.safe_state != safe_state::NOMINAL);
            send(
                l,
                &messages::heartbeat_vehicle(armed, failsafe),
                &mut status,
            );
        }
        if attitude.due(now) {
            if let Some(a) = &latest.att {
                let ms = (a.trace.sensor_time_us / 1000) as u32;
                send(
                    l,
                    &messages::attitude(ms, &a.euler_rad, &a.rate_rad_s),
                    &mut status,
                );
                send(
                    l,
                    &messages::attitude_quaternion(ms, &a.q, &a.rate_rad_s),
                    &mut status,
                );
            }
        }
        if target.due(now) {
            if let Some(c) = &latest.ctl {
                let ms = (c.trace.sensor_time_us / 1000) as u32;
                let m = messages::attitude_target(ms, &c.q_desired, c.thrust_n / max_thrust_n);
                send(l, &m, &mut status);
            }
        }
        if servo.due(now) {
            if let Some(a) = &latest.act {
                let mut pwm = [0u16; 8];
                pwm[..4].copy_from_slice(&a.pwm_us);
                let m = messages::servo_output_raw(a.trace.sensor_time_us as u32, &pwm);
                send(l, &m, &mut status);
            }
        }
        if imu.due(now) {
            if let Some(s) = &latest.imu {
                let mut updated = 0;
                if s.valid & imu_valid::ACCEL != 0 {
                    updated |= fields::ACCEL;
                }
                if s.valid & imu_valid::GYRO != 0 {
                    updated |= fields::GYRO;
                }
                if s.valid & imu_valid::MAG_FRESH != 0 {
                    updated |= fields::MAG;
                }
                let f = ImuFields {
                    time_usec: s.trace.sensor_time_us,
                    accel_m_s2: s.accel_m_s2.map(|v| v as f32),
                    gyro_rad_s: s.gyro_rad_s.map(|v| v as f32),
                    mag_gauss: s.mag_gauss.map(|v| v as f32),
                    temperature_c: 0.0,
                    fields_updated: updated,
                };
                send(l, &messages::highres_imu(&f), &mut status);
            }
        }
        if sim_stream.due(now) {
            if let (Some(s), Some(a)) = (simulink.as_mut(), &latest.att) {
                let frame = simulink_frame(&simulink_values(
                    a,
                    latest.ctl.as_ref(),
                    latest.act.as_ref(),
                ));
                match s.send(&frame) {
                    Ok(()) => status.simulink_frames += 1,
                    Err(_) => status.send_errors += 1,
                }
            }
        }
    }
    status.params_revision = server.revision();
    status.params = server.stats;
    status.parser = parser.stats();
    if let Some(s) = &signing {
        status.signature = s.stats;
    }
    status.cpu_s = cpu_time_s() - cpu0;
    status.wall_s = (monotonic_ns() - started_ns) as f64 / 1e9;
    status_file.write(monotonic_ns(), &status);
    Ok(())
}

fn logger_loss_text(bytes: u64) -> String {
    format!(
        "Logger lost {} KiB of flight data (disk full or too slow)",
        bytes.div_ceil(1024)
    )
}

/// `bytes_lost` of a logger status file (0 when absent).
fn logger_bytes_lost(path: &Path) -> u64 {
    read_status(path)
        .and_then(|v| v.get("bytes_lost").and_then(|x| x.as_u64()))
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::{Trace, LAYOUT_VERSION};

    fn ctl(t_us: u64, flags: u32, id: u32) -> ControlSample {
        ControlSample {
            layout_version: LAYOUT_VERSION,
            flags,
            trace: Trace {
                sensor_time_us: t_us,
                ..Trace::default()
            },
            controller_id: id,
            ..ControlSample::default()
        }
    }

    fn att(t_us: u64, status: u32) -> AttitudeSample {
        AttitudeSample {
            layout_version: LAYOUT_VERSION,
            status,
            trace: Trace {
                sensor_time_us: t_us,
                ..Trace::default()
            },
            ..AttitudeSample::default()
        }
    }

    #[test]
    fn events_are_the_transitions() {
        let mut e = FlightEvents::default();
        let mut out = vec![];
        e.control(&ctl(1, 0, 0), &mut out);
        e.control(&ctl(2, 0, 0), &mut out);
        e.control(&ctl(3, control_flags::ARMED, 0), &mut out);
        e.control(&ctl(4, control_flags::ARMED, 1), &mut out);
        e.control(
            &ctl(5, control_flags::ARMED | control_flags::RC_LOST, 1),
            &mut out,
        );
        e.control(&ctl(6, 0, 1), &mut out);
        let texts: Vec<&str> = out.iter().map(|e| e.text.as_str()).collect();
        assert_eq!(
            texts,
            [
                "Controller: PD-like (6.10)",
                "Armed",
                "Controller switched to PID-like (6.13)",
                "RC lost: levelling, thrust ramps down",
                "Disarmed",
                "RC regained"
            ]
        );
        assert_eq!(out[1].time_us, 3);

        let mut out = vec![];
        let ok = attitude_status::VALID;
        let deg = ok | attitude_status::DEGRADED;
        for (t, s) in [
            (0, ok),
            (1, deg),
            (2, ok),
            (3, deg),
            (2_000_002, ok),
            (2_000_003, deg),
            (2_000_004, 0),
        ] {
            e.attitude(&att(t, s), &mut out);
        }
        let texts: Vec<&str> = out.iter().map(|e| &e.text[..17]).collect();
        // the second degradation within 2 s is not repeated
        assert_eq!(
            texts,
            [
                "Estimator degrade",
                "Estimator degrade",
                "Estimator invalid"
            ]
        );
        assert_eq!(out[2].severity, Severity::Critical);

        let mut out = vec![];
        for s in [
            safe_state::NOMINAL,
            safe_state::HOLD,
            safe_state::HOLD,
            safe_state::RAMP_DOWN,
            safe_state::NOMINAL,
        ] {
            e.actuator(
                &ActuatorSample {
                    safe_state: s,
                    ..ActuatorSample::default()
                },
                &mut out,
            );
        }
        assert_eq!(out.len(), 3);
        assert_eq!(out[2].text, "Failsafe cleared");
    }

    fn set(name: &str, value: f32) -> MavMessage {
        messages::param_set(name, value, 1, 1)
    }

    fn values(out: &Outbox) -> Vec<(String, f32, u16, u16)> {
        out.send
            .iter()
            .filter_map(|m| match m {
                MavMessage::PARAM_VALUE(d) => Some((
                    messages::param_id_str(&d.param_id[..]),
                    d.param_value,
                    d.param_count,
                    d.param_index,
                )),
                _ => None,
            })
            .collect()
    }

    #[test]
    fn in_flight_changes_keep_the_law_and_stay_in_the_envelope_in_small_steps() {
        let c = Config::default_config();
        let mut s = ParamServer::new(&c, None);
        let alpha = |s: &ParamServer| s.config().controller.pd.alpha;
        s.set_armed(true);
        // the attack: α -> 0 and a new law while armed
        for (name, v) in [
            ("ATT_PD_ALPHA", 0.0),
            ("ATT_CTRL_KIND", 2.0),
            ("OBS_ACC_CUT", 30.0),
        ] {
            let mut out = Outbox::default();
            s.handle((77, 1), &set(name, v), 0, &mut out);
            assert!(out.publish.is_none(), "{name} = {v} accepted while armed");
            let said = out.texts.iter().map(|t| t.1.clone()).collect::<String>();
            assert!(
                said.contains("refused while armed") && said.contains("77/1"),
                "{said}"
            );
            assert_ne!(values(&out)[0].1, v, "answers the old value");
        }
        // outside the envelope (4 × 5.5 = 22), a step over 50 %, then a small step
        let mut out = Outbox::default();
        s.handle((255, 190), &set("ATT_PD_ALPHA", 25.0), 0, &mut out);
        assert!(
            out.texts[0].1.contains("flight envelope"),
            "{:?}",
            out.texts
        );
        s.handle((255, 190), &set("ATT_PD_ALPHA", 9.0), 0, &mut out);
        assert_eq!(alpha(&s), 5.5);
        let mut out = Outbox::default();
        s.handle((255, 190), &set("ATT_PD_ALPHA", 7.0), 0, &mut out);
        assert_eq!(alpha(&s), 7.0);
        assert!(
            out.texts[0].1.contains("5.5 -> 7") && out.texts[0].1.contains("from 255/190, armed"),
            "{:?}",
            out.texts
        );
        assert_eq!(s.stats.refused_armed, 5);
        // a reset of every value is refused too; disarmed, all of it goes
        let mut out = Outbox::default();
        let reset = MavMessage::COMMAND_LONG(mavlink::dialects::common::COMMAND_LONG_DATA {
            target_system: 1,
            target_component: 1,
            command: MavCmd::MAV_CMD_PREFLIGHT_STORAGE,
            param1: 2.0,
            ..Default::default()
        });
        s.handle((255, 190), &reset, 0, &mut out);
        assert_eq!(alpha(&s), 7.0);
        s.set_armed(false);
        s.handle((255, 190), &set("ATT_CTRL_KIND", 2.0), 0, &mut out);
        s.handle((255, 190), &set("ATT_PD_ALPHA", 0.5), 0, &mut out);
        assert_eq!(
            s.config().controller.kind,
            crate::config::ControllerKind::Nested
        );
        assert_eq!(alpha(&s), 0.5);
    }

    #[test]
    fn the_parameter_protocol_lists_sets_refuses_and_saves() {
        let c = Config::default_config();
        let dir = std::env::temp_dir().join(format!("telemetry-params-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("saved.toml");
        let mut s = ParamServer::new(
            &c,
            Some(SaveTarget {
                path: path.clone(),
                base: "default".into(),
            }),
        );
        let mut out = Outbox::default();
        let list =
            MavMessage::PARAM_REQUEST_LIST(mavlink::dialects::common::PARAM_REQUEST_LIST_DATA {
                target_system: 1,
                target_component: 0,
            });
        s.handle((255, 190), &list, 0, &mut out);
        let v = values(&out);
        assert_eq!(v.len(), PARAMS.len() + 1);
        for (i, (_, _, count, index)) in v.iter().enumerate() {
            assert_eq!((*count as usize, *index as usize), (PARAMS.len() + 1, i));
        }
        assert_eq!(v[4].0, "ATT_PD_ALPHA");
        assert_eq!(v[4].1, 5.5);

        // accepted: published with the next revision, the new value answered
        let mut out = Outbox::default();
        s.handle((255, 190), &set("ATT_PD_ALPHA", 6.5), 7, &mut out);
        assert_eq!(values(&out), [("ATT_PD_ALPHA".into(), 6.5, 31, 4)]);
        let p = out.publish.unwrap();
        assert_eq!((p.revision, p.pd_alpha, p.publish_ns), (1, 6.5, 7));

        // refused: the old value answered, the reason in a STATUSTEXT
        let mut out = Outbox::default();
        s.handle((255, 190), &set("ATT_PD_ALPHA", -3.0), 8, &mut out);
        assert_eq!(values(&out), [("ATT_PD_ALPHA".into(), 6.5, 31, 4)]);
        assert!(out.publish.is_none());
        assert!(
            out.texts[0].1.contains("controller.pd.alpha"),
            "{:?}",
            out.texts
        );

        // another vehicle's message is not ours
        let mut out = Outbox::default();
        s.handle(
            (255, 190),
            &messages::param_set("ATT_PD_ALPHA", 1.0, 2, 1),
            9,
            &mut out,
        );
        assert!(out.send.is_empty());

        // save: CFG_SAVE answers 0 and the overlay loads as the tuned config
        let mut out = Outbox::default();
        s.handle((255, 190), &set(SAVE_PARAM, 1.0), 10, &mut out);
        assert_eq!(values(&out), [(SAVE_PARAM.into(), 0.0, 31, 30)]);
        let saved = Config::load(&path).unwrap();
        assert_eq!(saved.controller.pd.alpha, 6.5);
        assert_eq!(&saved, s.config());

        // MAV_CMD_PREFLIGHT_STORAGE 2: back to the start values, acknowledged
        let mut out = Outbox::default();
        let cmd = messages::command_long(
            MavCmd::MAV_CMD_PREFLIGHT_STORAGE,
            [2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            1,
            1,
        );
        s.handle((255, 190), &cmd, 11, &mut out);
        assert_eq!(out.publish.unwrap().pd_alpha, 5.5);
        assert!(
            matches!(&out.send[0], MavMessage::COMMAND_ACK(a) if a.result == MavResult::MAV_RESULT_ACCEPTED && a.target_system == 255)
        );
        // … and 0 reads the saved file back
        let mut out = Outbox::default();
        let cmd = messages::command_long(MavCmd::MAV_CMD_PREFLIGHT_STORAGE, [0.0; 7], 1, 1);
        s.handle((255, 190), &cmd, 12, &mut out);
        assert_eq!(out.publish.unwrap().pd_alpha, 6.5);
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn reads_by_name_and_index() {
        let mut s = ParamServer::new(&Config::default_config(), None);
        let read = |name: &str, index: i16| {
            MavMessage::PARAM_REQUEST_READ(mavlink::dialects::common::PARAM_REQUEST_READ_DATA {
                param_index: index,
                target_system: 1,
                target_component: 1,
                param_id: messages::param_id(name).into(),
            })
        };
        let mut out = Outbox::default();
        s.handle((255, 190), &read("OBS_K3", -1), 0, &mut out);
        s.handle((255, 190), &read("", 0), 0, &mut out);
        s.handle((255, 190), &read("NOPE", -1), 0, &mut out);
        let v = values(&out);
        assert_eq!(v[0], ("OBS_K3".into(), 0.025, 31, 24));
        assert_eq!(v[1].0, "ATT_CTRL_KIND");
        assert_eq!(v.len(), 2);
        // saving without a path is refused with a reason
        let mut out = Outbox::default();
        s.handle((255, 190), &set(SAVE_PARAM, 1.0), 0, &mut out);
        assert!(out.texts[0].1.contains("--save-config"));
    }

    #[test]
    fn simulink_frames_have_the_thesis_header_and_terminator() {
        let f = simulink_frame(&[1.0, -2.5]);
        assert_eq!(&f[..4], &[13, 11, 11, 11]);
        assert_eq!(&f[f.len() - 4..], &[13, 10, 10, 10]);
        assert_eq!(f.len(), 16);
        assert_eq!(f32::from_le_bytes(f[8..12].try_into().unwrap()), -2.5);
        let a = AttitudeSample {
            euler_rad: [0.1, 0.2, 0.3],
            ..att(2_500_000, 0)
        };
        let v = simulink_values(&a, None, None);
        assert_eq!(v[0], 2.5);
        assert_eq!(v[3], 0.3);
    }
}
