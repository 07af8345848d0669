//! Flight events: what a pilot should be told (arming, controller changes,
//! RC loss, failsafe stages, estimator health), derived from the sample
//! streams, and the autopilot's own words ([`autopilot_texts`]). Shared
//! with the logger, which writes them as ULog messages.

use ipc_types::{
    attitude_status, autopilot_events, control_flags, controller_id, safe_state, ActuatorSample,
    AttitudeSample, AutopilotSample, ControlSample,
};
use mavlink::dialects::common::{MavResult, MavSeverity};

/// MAVLink severities (equal to the ULog log levels '0'–'7').
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Severity {
    Emergency = 0,
    Alert = 1,
    Critical = 2,
    Error = 3,
    Warning = 4,
    Notice = 5,
    Info = 6,
    Debug = 7,
}

impl Severity {
    pub fn mav(self) -> MavSeverity {
        match self {
            Self::Emergency => MavSeverity::MAV_SEVERITY_EMERGENCY,
            Self::Alert => MavSeverity::MAV_SEVERITY_ALERT,
            Self::Critical => MavSeverity::MAV_SEVERITY_CRITICAL,
            Self::Error => MavSeverity::MAV_SEVERITY_ERROR,
            Self::Warning => MavSeverity::MAV_SEVERITY_WARNING,
            Self::Notice => MavSeverity::MAV_SEVERITY_NOTICE,
            Self::Info => MavSeverity::MAV_SEVERITY_INFO,
            Self::Debug => MavSeverity::MAV_SEVERITY_DEBUG,
        }
    }

    /// A MAVLink severity number (what an autopilot's STATUSTEXT carries);
    /// one out of range is a debug text.
    pub fn from_mav(n: u32) -> Self {
        [
            Self::Emergency,
            Self::Alert,
            Self::Critical,
            Self::Error,
            Self::Warning,
            Self::Notice,
            Self::Info,
        ]
        .get(n as usize)
        .copied()
        .unwrap_or(Self::Debug)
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
    /// The velocity-aiding bits of the last attitude sample.
    velocity: Option<u32>,
}

/// What the autopilot said, as ingest saw it: its STATUSTEXT at its own
/// severity (`autopilot: <its words>`), and a command it did not take
/// (`autopilot refused MAV_CMD_…: MAV_RESULT_…`). The logger writes them
/// as ULog messages, the telemetry sends them on to the ground station.
pub fn autopilot_texts(s: &AutopilotSample) -> Vec<FlightEvent> {
    let mut out = vec![];
    let t = s.sensor_time_us;
    if s.event & autopilot_events::STATUSTEXT != 0 {
        let text = format!("autopilot: {}", s.text_str());
        FlightEvents::push(&mut out, t, Severity::from_mav(s.severity), text);
    }
    let taken = [
        MavResult::MAV_RESULT_ACCEPTED,
        MavResult::MAV_RESULT_IN_PROGRESS,
    ];
    if s.event & autopilot_events::COMMAND_ACK != 0
        && !taken.iter().any(|r| *r as u32 == s.command_result)
    {
        let text = format!(
            "autopilot refused {}: {}",
            flight_link::messages::command_name(s.command),
            flight_link::messages::result_name(s.command_result)
        );
        FlightEvents::push(&mut out, t, Severity::Warning, text);
    }
    out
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
        self.arm_notices(t, c.arm_notices, out);
    }

    /// The controller's reasons not to arm (`ipc_types::arm_notice` bits):
    /// new ones at once, standing ones again every [`ARM_NOTICE_REPEAT_US`].
    fn arm_notices(&mut self, t: u64, n: u32, out: &mut Vec<FlightEvent>) {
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
        self.velocity_aiding(a, out);
    }

    /// The velocity aiding engaged, or lost and why (once per change).
    fn velocity_aiding(&mut self, a: &AttitudeSample, out: &mut Vec<FlightEvent>) {
        use attitude_status::{VELOCITY_AIDED, VELOCITY_INVALID, VELOCITY_JUMPED, VELOCITY_STALE};
        let bits =
            a.status & (VELOCITY_AIDED | VELOCITY_STALE | VELOCITY_JUMPED | VELOCITY_INVALID);
        let before = self.velocity.replace(bits);
        if before.is_none_or(|b| b == bits) {
            return;
        }
        let t = a.trace.sensor_time_us;
        let why = match bits {
            VELOCITY_AIDED => {
                return Self::push(out, t, Severity::Notice, "Velocity aiding on");
            }
            VELOCITY_STALE => "velocity stale",
            VELOCITY_JUMPED => "velocity jumped",
            VELOCITY_INVALID => "velocity invalid",
            _ => return,
        };
        if before == Some(VELOCITY_AIDED) {
            Self::push(
                out,
                t,
                Severity::Warning,
                format!("Velocity aiding off: {why}; IMU-only"),
            );
        }
    }
}
