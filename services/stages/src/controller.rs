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

use crate::config::Config;
use crate::control::{
    integrators_enabled, ArmEvent, AttitudeController, ControlInput, Mixer, RcInput, RcMapper,
};
use crate::math::{Quat, Vec3};
use crate::model::Vehicle;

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
        let next = match crate::params::apply_sample(&self.config, p) {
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
        let thrust = if armed { reference.thrust_n } else { 0.0 };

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
        };
        if armed {
            flags |= control_flags::ARMED;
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
fn law_for(c: &Config, controller: &crate::config::ControllerConfig) -> AttitudeController {
    if c.actuator.backend == crate::config::OutputBackend::Px4Rates {
        AttitudeController::new(crate::config::ControllerKind::Nested, controller)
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
            out.flags |= control_flags::INPUT_INVALID;
            out.torque_nm = [0.0; 3];
        }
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
mod tests {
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

    /// A standard transmitter: every channel 1000–2000 µs, trims 1500,
    /// throttle 1000, AETR order, arm switch on channel 5.
    fn standard_config() -> Config {
        use crate::config::RcChannel;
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
                armed =
                    step(&mut s, [1500, 1500, 1000, 2000], 1000).flags & control_flags::ARMED != 0;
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
        let tuned = crate::params::set(&c, "ATT_PD_ALPHA", 9.0).unwrap();
        let p = crate::params::to_sample(&tuned, 1, 0);
        assert_eq!(s.apply_params(&p), Ok(true));
        assert_eq!(s.params_revision(), Some(1));
        let after = s.process(&att(4000, tilt, ok), 0).torque_nm[0];
        assert!((after / before - 2.0).abs() < 1e-9, "{before} → {after}");
        // the same values again change nothing
        assert_eq!(s.apply_params(&p), Ok(false));
        // a new kind switches the law
        let pid = crate::params::set(&tuned, "ATT_CTRL_KIND", 1.0).unwrap();
        assert_eq!(
            s.apply_params(&crate::params::to_sample(&pid, 2, 0)),
            Ok(true)
        );
        let out = s.process(&att(5000, tilt, ok), 0);
        assert_eq!(out.controller_id, ipc_types::controller_id::PID_LIKE);
        // out of range: refused, the law stays
        let mut bad = crate::params::to_sample(&pid, 3, 0);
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
}
