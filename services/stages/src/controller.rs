//! Controller stage: [`AttitudeSample`] (+ the latest [`RcSample`]) in,
//! [`ControlSample`] out. RC → Q_d and 𝒯_d by (5.1)–(5.4) with arming and
//! the RC-loss policy ([`RcMapper`]), then the configured law of Chapter 6
//! ([`AttitudeController`]). Integrators reset on arm and disarm; they run
//! only armed, airborne and on a valid, non-degraded estimate.

use ipc_types::{
    actuator_flags, arm_notice, attitude_status, control_flags, rc_flags, safe_state,
    ActuatorSample, AttitudeSample, ControlSample, ParamSample, RcSample, LAYOUT_VERSION,
};
use serde::Serialize;

use flight_core::control::{
    integrators_enabled, ArmEvent, AttitudeController, ControlInput, Mixer, RcInput, RcMapper,
};
use flight_core::math::{Quat, Vec3};
use flight_core::model::Vehicle;
use flight_settings::config::Config;

/// RC is also lost when no frame has arrived for this many RC timeouts of
/// wall-clock time (the autopilot clock cannot tell if ingest itself died).
const WALL_TIMEOUT_FACTOR: u64 = 5;

/// The autopilot may report itself armed this long before the stack
/// follows (its HEARTBEAT comes at 1 Hz) before the pilot is told.
pub const AUTOPILOT_ARMED_GRACE_US: u64 = 2_500_000;

/// The [`arm_notice`] bits an arm request refused on this estimate earns
/// (0: the estimate allows arming).
pub fn arm_refusal(status: u32) -> u32 {
    let mut r = 0;
    if status & (attitude_status::IMU_RATE_LOW | attitude_status::IMU_STARVED) != 0 {
        r |= arm_notice::REFUSED_IMU_RATE_LOW;
    }
    if status & attitude_status::VALID == 0 {
        r |= arm_notice::REFUSED_ATTITUDE_INVALID;
    }
    if status & attitude_status::CONVERGING != 0 {
        r |= arm_notice::REFUSED_CONVERGING;
    }
    if status & attitude_status::UNCALIBRATED != 0 {
        r |= arm_notice::REFUSED_NOT_CALIBRATED;
    }
    r
}

#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq, Eq)]
pub struct ControllerCounters {
    pub cycles: u64,
    pub invalid_inputs: u64,
    pub degraded_inputs: u64,
    pub rc_frames: u64,
    pub rc_lost_cycles: u64,
    pub arms: u64,
    pub disarms: u64,
    pub arm_refused: u64,
    pub saturated_cycles: u64,
    /// Live parameter samples that changed the law, and those refused.
    pub param_updates: u64,
    pub param_refused: u64,
    /// Restarts that resumed the arm state the actuator reported.
    pub resumed_armed: u64,
    /// Disarms because the autopilot disarmed or refused to arm
    /// (`rc_flags::AUTOPILOT_DISARMED`).
    pub autopilot_disarms: u64,
}

pub struct ControllerStage {
    rc: RcMapper,
    law: AttitudeController,
    mixer: Mixer,
    weight_n: f64,
    airborne_thrust_ratio: f64,
    rc_timeout_us: u64,
    last_rc: Option<RcSample>,
    last_sensor_us: Option<u64>,
    saturated: bool,
    /// The configuration the live parameters are applied to.
    config: Config,
    params_revision: Option<u64>,
    /// Refusals of the current arm request ([`arm_notice`] bits).
    refused: u32,
    /// Since when (RC time) the autopilot reports armed and the stack is not.
    autopilot_armed_alone_since_us: Option<u64>,
    /// The motors spin only while the autopilot reports armed: ArduPilot's
    /// RC passthrough ignores its own arming, so the stack gates it.
    motors_need_autopilot_armed: bool,
    pub counters: ControllerCounters,
}

impl ControllerStage {
    pub fn new(c: &Config) -> Self {
        let vehicle = Vehicle::from_config(&c.vehicle);
        Self {
            rc: RcMapper::new(&c.rc, &vehicle),
            law: law_for(c, &c.controller),
            mixer: Mixer::new(&vehicle, &c.mixer),
            weight_n: vehicle.weight_n(),
            airborne_thrust_ratio: c.controller.airborne_thrust_ratio,
            rc_timeout_us: c.rc.timeout_ms as u64 * 1000,
            last_rc: None,
            last_sensor_us: None,
            saturated: false,
            config: c.clone(),
            params_revision: None,
            refused: 0,
            autopilot_armed_alone_since_us: None,
            motors_need_autopilot_armed: c.link.arm_autopilot
                && c.actuator.backend
                    == flight_settings::config::OutputBackend::ArdupilotRcOverride,
            counters: ControllerCounters::default(),
        }
    }

    /// Applies live parameters (from the telemetry process), validated like
    /// the configuration. A new kind builds the new law (its integrators
    /// start at zero); new gains of the running law are set in place, so its
    /// integrators and derivative memory carry on (bumpless). Not a
    /// per-sample step: called only when a sample arrives. Returns whether
    /// the law changed.
    pub fn apply_params(&mut self, p: &ParamSample) -> Result<bool, String> {
        let next = match flight_settings::params::apply_sample(&self.config, p) {
            Ok(n) => n,
            Err(e) => {
                self.counters.param_refused += 1;
                return Err(e);
            }
        };
        self.params_revision = Some(p.revision);
        let changed = next.controller != self.config.controller;
        let c = &next.controller;
        if c.kind != self.config.controller.kind {
            self.law = law_for(&next, c);
        } else if changed {
            let limit = Vec3::from(c.torque_limit_nm);
            match &mut self.law {
                AttitudeController::PdLike(l) => {
                    l.alpha = c.pd.alpha;
                    l.gamma1 = Vec3::from(c.pd.gamma1);
                    l.torque_limit_nm = limit;
                }
                AttitudeController::PidLike(l) => {
                    l.alpha = c.pid.alpha;
                    l.gamma1 = Vec3::from(c.pid.gamma1);
                    l.k1 = c.pid.k1;
                    l.k2 = c.pid.k2;
                    l.integral_limit_nm = c.pid.integral_limit_nm;
                    l.torque_limit_nm = limit;
                }
                AttitudeController::Nested(l) => {
                    let n = &c.nested;
                    l.k = n.k;
                    l.gamma = n.gamma;
                    l.kp = n.kp;
                    l.kd = n.kd;
                    l.derivative_time_constant_s =
                        1.0 / (core::f64::consts::TAU * n.derivative_cutoff_hz);
                    l.integral_limit_rad_s = n.integral_limit_rad_s;
                    l.rate_limit_rad_s = n.rate_limit_rad_s;
                    l.torque_limit_nm = limit;
                }
            }
        }
        if changed {
            self.counters.param_updates += 1;
        }
        self.config = next;
        Ok(changed)
    }

    /// Revision of the last live-parameter sample applied (None: the
    /// configuration's values).
    pub fn params_revision(&self) -> Option<u64> {
        self.params_revision
    }

    /// A controller (re)started while the actuator reports the vehicle
    /// armed resumes armed: in flight, one that came up disarmed would
    /// command the motors off, since arming needs the switch's off → on edge
    /// and the switch is already on. The evidence is the actuator's last
    /// output (ARMED and not failsafe-DISARMED); the RC still rules from the
    /// next frame on (a switch that is off disarms). Returns whether it resumed.
    pub fn resume_from_actuator(&mut self, a: &ActuatorSample, att: &AttitudeSample) -> bool {
        if self.rc.armed()
            || a.flags & actuator_flags::ARMED == 0
            || a.safe_state == safe_state::DISARMED
        {
            return false;
        }
        let yaw = if att.status & attitude_status::VALID != 0 {
            att.euler_rad[2]
        } else {
            f64::NAN
        };
        self.rc.resume_armed(yaw);
        self.law.reset();
        self.counters.resumed_armed += 1;
        true
    }

    /// Keeps the newest RC frame (frames arrive at ~50 Hz; the attitude at 1 kHz).
    pub fn on_rc(&mut self, rc: &RcSample) {
        self.counters.rc_frames += 1;
        self.last_rc = Some(*rc);
    }

    pub fn armed(&self) -> bool {
        self.rc.armed()
    }

    /// What the pilot is told about arming this cycle ([`arm_notice`]): the
    /// refusals of the arm request in progress (cleared once it ends), a
    /// switch that is on without an edge, an autopilot armed on its own.
    fn arm_notices(&mut self, armed: bool, t_us: u64) -> u32 {
        if armed || !self.rc.arm_requested() {
            self.refused = 0;
        }
        let mut n = self.refused;
        if !armed && n == 0 && self.rc.switch_on() == Some(true) {
            n |= arm_notice::SWITCH_ON_NO_EDGE;
        }
        let autopilot_armed = self
            .last_rc
            .as_ref()
            .is_some_and(|r| r.flags & rc_flags::AUTOPILOT_ARMED != 0);
        if autopilot_armed && !armed {
            let since = *self.autopilot_armed_alone_since_us.get_or_insert(t_us);
            if t_us.saturating_sub(since) >= AUTOPILOT_ARMED_GRACE_US {
                n |= arm_notice::AUTOPILOT_ARMED_STACK_DISARMED;
            }
        } else {
            self.autopilot_armed_alone_since_us = None;
        }
        n
    }

    /// One attitude sample → one command. `now_ns` is only used for the
    /// wall-clock RC guard.
    pub fn process(&mut self, att: &AttitudeSample, now_ns: u64) -> ControlSample {
        self.counters.cycles += 1;
        let t_us = att.trace.sensor_time_us;
        let dt = match self.last_sensor_us {
            Some(prev) if t_us > prev => (t_us - prev) as f64 * 1e-6,
            // first sample, or a watchdog repeat of the same IMU time
            _ => att.dt_s.max(1e-4),
        };
        self.last_sensor_us = Some(t_us.max(self.last_sensor_us.unwrap_or(0)));

        let att_valid = att.status & attitude_status::VALID != 0;
        let degraded = att.status & attitude_status::DEGRADED != 0;
        let q_hat = Quat::from_array(att.q);
        let rate = Vec3::from(att.rate_rad_s);
        let yaw = if att_valid {
            att.euler_rad[2]
        } else {
            f64::NAN
        };

        let (channels, rc_valid) = match &self.last_rc {
            Some(r) => {
                let age_us = t_us.saturating_sub(r.sensor_time_us);
                let wall_age_ns = now_ns.saturating_sub(r.rx_ns);
                let fresh = age_us <= self.rc_timeout_us
                    && wall_age_ns <= WALL_TIMEOUT_FACTOR * self.rc_timeout_us * 1000;
                (&r.channels_us[..], fresh && r.flags & rc_flags::VALID != 0)
            }
            None => (&[][..], false),
        };
        let was_armed = self.rc.armed();
        let reference = self.rc.step(&RcInput {
            channels_us: channels,
            valid: rc_valid,
            dt_s: dt,
            yaw_estimate_rad: yaw,
        });
        let mut flags = 0;
        if reference.rc_lost {
            flags |= control_flags::RC_LOST;
            self.counters.rc_lost_cycles += 1;
        }
        // No arming on an estimate that is not ready, an IMU stream below
        // its rate or an uncalibrated IMU (PX4's preflight checks).
        let refusal = arm_refusal(att.status);
        if reference.just_armed && refusal != 0 {
            self.rc.disarm();
            self.counters.arm_refused += 1;
            self.refused |= refusal;
        }
        if matches!(reference.event, ArmEvent::ArmRefusedThrottleHigh) {
            self.counters.arm_refused += 1;
            self.refused |= arm_notice::REFUSED_THROTTLE_HIGH;
        }
        self.follow_autopilot_disarm();
        let armed = self.rc.armed();
        let arm_notices = self.arm_notices(armed, t_us);
        if armed != was_armed {
            // Integrators and derivative memory start clean on every arm
            // and disarm.
            self.law.reset();
            if armed {
                self.counters.arms += 1;
            } else {
                self.counters.disarms += 1;
            }
        }
        let awaiting = armed && self.autopilot_known_disarmed();
        let thrust = if armed && !awaiting {
            reference.thrust_n
        } else {
            0.0
        };

        let mut sample = ControlSample {
            layout_version: LAYOUT_VERSION,
            flags: 0,
            trace: att.trace,
            torque_nm: [0.0; 3],
            thrust_n: thrust,
            q_desired: reference.q_desired.to_array(),
            euler_desired_rad: reference.euler_desired_rad,
            integral: [0.0; 3],
            controller_id: self.law.controller_id(),
            arm_notices,
            rate_setpoint_rad_s: [0.0; 3],
            rc_rx_ns: self.last_rc.map_or(0, |r| r.rx_ns),
            params_revision: self.params_revision.unwrap_or(0),
        };
        if armed {
            flags |= control_flags::ARMED;
        }
        if awaiting {
            // No torque and no integrator until the autopilot is armed.
            self.law.reset();
            sample.flags = flags | control_flags::AWAITING_AUTOPILOT;
            return sample;
        }
        if degraded {
            flags |= control_flags::INPUT_DEGRADED;
            self.counters.degraded_inputs += 1;
        }
        if !att_valid {
            // Safe command: zero torque, integrators frozen; the actuator
            // sees INPUT_INVALID and applies its failsafe.
            self.counters.invalid_inputs += 1;
            sample.flags = flags | control_flags::INPUT_INVALID;
            return sample;
        }
        let integrate = !degraded
            && integrators_enabled(armed, thrust, self.weight_n, self.airborne_thrust_ratio);
        let out = self.law.step(&ControlInput {
            q_hat,
            rate_rad_s: rate,
            q_desired: reference.q_desired,
            dt_s: dt,
            integrate,
            output_saturated_last_cycle: self.saturated,
        });
        if !out.valid {
            self.counters.invalid_inputs += 1;
            sample.flags = flags | control_flags::INPUT_INVALID;
            return sample;
        }
        // Predict what the actuator's mixer will do, for anti-windup.
        let mix = self.mixer.mix(&out.torque_nm, thrust, armed);
        self.saturated = armed && (mix.saturated || out.torque_limited);
        if self.saturated {
            flags |= control_flags::OUTPUT_SATURATED;
            self.counters.saturated_cycles += 1;
        }
        if integrate {
            flags |= control_flags::INTEGRATING;
        }
        if out.integrator_limited {
            flags |= control_flags::INTEGRATOR_LIMITED;
        }
        sample.flags = flags;
        sample.torque_nm = out.torque_nm.into();
        sample.integral = out.integral_nm.into();
        sample.rate_setpoint_rad_s = out.rate_setpoint_rad_s.into();
        sample
    }
}

impl ControllerStage {
    /// The motors wait for an autopilot known to be disarmed. Only a known
    /// one holds them: a restarted ingest does not know until ArduPilot's
    /// next 1 Hz HEARTBEAT, and holding them that long dropped the vehicle
    /// 5 m in a hold.
    fn autopilot_known_disarmed(&self) -> bool {
        let known = rc_flags::AUTOPILOT_STATE_KNOWN | rc_flags::AUTOPILOT_ARMED;
        self.motors_need_autopilot_armed
            && self
                .last_rc
                .is_some_and(|r| r.flags & known == rc_flags::AUTOPILOT_STATE_KNOWN)
    }

    /// The autopilot disarmed on its own (or refused to arm): follow at once;
    /// re-arming needs the pilot's switch cycled or the gesture again.
    fn follow_autopilot_disarm(&mut self) {
        let told = self
            .last_rc
            .is_some_and(|r| r.flags & rc_flags::AUTOPILOT_DISARMED != 0);
        if told && self.rc.armed() {
            self.rc.disarm();
            self.counters.autopilot_disarms += 1;
        }
    }
}

/// The law that flies: `controller.kind`, except with `actuator.backend =
/// "px4_rates"`, where the autopilot closes the rate loop and the companion
/// runs only the outer loop (6.19) of the nested law, whatever the kind.
fn law_for(
    c: &Config,
    controller: &flight_settings::config::ControllerConfig,
) -> AttitudeController {
    if c.actuator.backend == flight_settings::config::OutputBackend::Px4Rates {
        AttitudeController::new(flight_settings::config::ControllerKind::Nested, controller)
    } else {
        AttitudeController::from_config(controller)
    }
}

/// How long a starting controller waits for the actuator's word on the arm
/// state (an actuator publishes at least every `input_deadline_ms`).
pub const RESUME_WAIT_NS: u64 = 100_000_000;

/// A restart in flight resumes the arm state the actuator reports: its
/// sample arrives with its next command (≤ `actuator.input_deadline_ms`).
/// Until the actuator has spoken, or [`RESUME_WAIT_NS`] has passed, the
/// controller's commands are flagged INPUT_INVALID with zero torque, so the
/// actuator keeps its failsafe hold instead of being told "disarmed".
#[derive(Debug, Clone, Copy)]
pub struct ResumeGate {
    until_ns: u64,
    pending: bool,
}

impl ResumeGate {
    /// What the controller logs when the gate resumed it armed.
    pub const RESUMED: &'static str =
        "resumed armed: the actuator reports the vehicle armed (restart in flight)";

    pub fn new(now_ns: u64) -> Self {
        Self {
            until_ns: now_ns + RESUME_WAIT_NS,
            pending: true,
        }
    }

    pub fn pending(&self) -> bool {
        self.pending
    }

    /// The actuator's newest sample (`None`: none yet) at `now_ns`; true
    /// when `stage` resumed armed on it.
    pub fn check(
        &mut self,
        stage: &mut ControllerStage,
        actuator: Option<&ActuatorSample>,
        att: &AttitudeSample,
        now_ns: u64,
    ) -> bool {
        match actuator {
            Some(a) => {
                self.pending = false;
                let age_ns = now_ns.saturating_sub(a.trace.hop_ns[ipc_types::hop::ACTUATOR]);
                age_ns < RESUME_WAIT_NS && stage.resume_from_actuator(a, att)
            }
            None => {
                if now_ns >= self.until_ns {
                    self.pending = false;
                }
                false
            }
        }
    }

    /// The command as the gate lets it out.
    pub fn apply(&self, out: &mut ControlSample) {
        if self.pending {
            Self::hold(out);
        }
    }

    /// A command the gate holds: zero torque, marked invalid and
    /// `RESUME_PENDING` (the replay of a log holds the same commands).
    pub fn hold(out: &mut ControlSample) {
        out.flags |= control_flags::INPUT_INVALID | control_flags::RESUME_PENDING;
        out.torque_nm = [0.0; 3];
    }
}

/// A standing arm notice is told again this often.
pub const NOTICE_REPEAT_NS: u64 = 5_000_000_000;

/// When the pilot is told the arm notices (`ipc_types::arm_notice`): when
/// they change, and every [`NOTICE_REPEAT_NS`] while one stands.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoticeRepeat {
    bits: u32,
    told_ns: u64,
}

impl NoticeRepeat {
    /// Whether `bits` are to be told now.
    pub fn due(&mut self, bits: u32, now_ns: u64) -> bool {
        let due = bits != self.bits
            || (self.bits != 0 && now_ns.saturating_sub(self.told_ns) >= NOTICE_REPEAT_NS);
        if due {
            self.bits = bits;
            self.told_ns = now_ns;
        }
        due
    }
}

/// The texts of [`ipc_types::arm_notice`] bits.
pub fn arm_notice_texts(bits: u32) -> impl Iterator<Item = &'static str> {
    ipc_types::arm_notice::ALL
        .into_iter()
        .filter(move |(b, _)| bits & b != 0)
        .map(|(_, t)| t)
}

/// The controller process's status-file fields.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ControllerStatus {
    pub controller: String,
    pub armed: bool,
    pub counters: ControllerCounters,
    /// Revision of the live parameters in use (None: the configuration's).
    pub params_revision: Option<u64>,
    /// What the pilot is told about arming now (empty: nothing).
    pub arm_notices: Vec<&'static str>,
}

impl ControllerStatus {
    pub fn new(config: &Config) -> Self {
        Self {
            controller: format!("{:?}", config.controller.kind).to_lowercase(),
            ..Self::default()
        }
    }
}

#[cfg(test)]
mod tests;
