//! Actuator stage: [`ControlSample`] in, motor command and
//! [`ActuatorSample`] out — the mixer (inverse of (3.4)–(3.7)) and the PWM
//! map (5.5) — and the last line of defence: the failsafe state machine.
//!
//! Failsafe policy (docs/failsafe.md):
//! - NOMINAL: a fresh, valid input is mixed and sent.
//! - An input older than `actuator.input_deadline_ms` (measured from the
//!   IMU sample's reception at ingest, so a stall anywhere upstream counts),
//!   flagged invalid, or not finite → HOLD: the last good motor command is
//!   repeated for `actuator.hold_ms` (a restarted controller is back within it).
//! - Still no good input → RAMP_DOWN: zero torque, the collective ramps from
//!   its last good value to zero over `actuator.ramp_down_s`.
//! - Then DISARMED: every output at `pwm.disarmed_us`; leaving it needs the
//!   controller to report disarmed and arm again.
//! - A fresh valid input in HOLD or RAMP_DOWN returns to NOMINAL.
//!
//! Every pulse it ever returns is inside [min(pwm.disarmed_us, pwm.min_us), pwm.max_us].

use ipc_types::{
    actuator_flags, control_flags, readback_flags, safe_state, ActuatorSample, ControlSample,
    Trace, LAYOUT_VERSION,
};
use serde::Serialize;

use flight_core::control::{Mixer, PwmMap};
use flight_core::math::Vec3;
use flight_core::model::Vehicle;
use flight_settings::config::Config;

#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq, Eq)]
pub struct ActuatorCounters {
    pub inputs: u64,
    pub stale_inputs: u64,
    pub invalid_inputs: u64,
    pub timeouts: u64,
    pub failsafe_entries: u64,
    pub holds: u64,
    pub ramp_downs: u64,
    pub failsafe_disarms: u64,
    pub recoveries: u64,
    pub saturated: u64,
    /// Inputs overridden by an external failsafe (the read-back's).
    pub forced_failsafe_inputs: u64,
}

/// A motor command ready for the link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorCommand {
    pub pwm_us: [u16; 4],
    /// The IMU time the command descends from (SET_ACTUATOR_CONTROL_TARGET.time_usec).
    pub sensor_time_us: u64,
    pub sample: ActuatorSample,
}

pub struct ActuatorStage {
    mixer: Mixer,
    pwm: PwmMap,
    deadline_ns: u64,
    hold_ns: u64,
    ramp_ns: u64,
    state: u32,
    state_since_ns: u64,
    /// Last good command: pulses, collective, its trace.
    last_good: Option<([u16; 4], f64, Trace)>,
    /// While DISARMED: the controller has reported disarmed since (re-arm allowed).
    saw_disarmed: bool,
    pub counters: ActuatorCounters,
}

impl ActuatorStage {
    pub fn new(c: &Config) -> Self {
        let vehicle = Vehicle::from_config(&c.vehicle);
        Self {
            mixer: Mixer::new(&vehicle, &c.mixer),
            pwm: PwmMap::new(&c.pwm, &vehicle),
            deadline_ns: (c.actuator.input_deadline_ms * 1e6) as u64,
            hold_ns: (c.actuator.hold_ms * 1e6) as u64,
            ramp_ns: (c.actuator.ramp_down_s * 1e9) as u64,
            // Nothing received yet: motors stopped until the controller arms.
            state: safe_state::DISARMED,
            state_since_ns: 0,
            last_good: None,
            saw_disarmed: true,
            counters: ActuatorCounters::default(),
        }
    }

    pub fn state(&self) -> u32 {
        self.state
    }

    /// How long the stage may wait for an input before [`on_timeout`](Self::on_timeout).
    pub fn deadline_ns(&self) -> u64 {
        self.deadline_ns
    }

    /// When the stage must run without input, given the last send and the
    /// newest input's reception (at ingest): the deadline also runs from
    /// that reception, so an input that arrived 19 ms old (its controller
    /// died between send and notify) does not buy another 20 ms.
    pub fn wake_by_ns(&self, last_sent_ns: u64, input_rx_ns: u64) -> u64 {
        let stale_at = input_rx_ns + self.deadline_ns;
        if stale_at > last_sent_ns {
            (last_sent_ns + self.deadline_ns).min(stale_at)
        } else {
            last_sent_ns + self.deadline_ns
        }
    }

    fn enter(&mut self, state: u32, now_ns: u64) {
        if state != self.state {
            match state {
                safe_state::HOLD => self.counters.holds += 1,
                safe_state::RAMP_DOWN => self.counters.ramp_downs += 1,
                safe_state::DISARMED => self.counters.failsafe_disarms += 1,
                _ => {}
            }
            if self.state == safe_state::NOMINAL {
                self.counters.failsafe_entries += 1;
            }
            self.state = state;
            self.state_since_ns = now_ns;
        }
    }

    /// One control sample.
    pub fn process(&mut self, c: &ControlSample, now_ns: u64) -> MotorCommand {
        self.counters.inputs += 1;
        let armed = c.flags & control_flags::ARMED != 0;
        let finite = c.torque_nm.iter().all(|v| v.is_finite()) && c.thrust_n.is_finite();
        let stale = c.trace.rx_ns != 0 && now_ns.saturating_sub(c.trace.rx_ns) > self.deadline_ns;
        let invalid = c.flags & control_flags::INPUT_INVALID != 0 || !finite;
        if stale {
            self.counters.stale_inputs += 1;
        }
        if invalid {
            self.counters.invalid_inputs += 1;
        }
        if !armed {
            self.saw_disarmed = true;
        }
        if stale || invalid {
            return self.failsafe(now_ns, c.trace);
        }
        if self.state == safe_state::DISARMED && !self.saw_disarmed {
            // The controller still thinks it is flying after a failsafe
            // disarm: stay down until it is disarmed and armed again.
            return self.failsafe(now_ns, c.trace);
        }
        if self.state != safe_state::NOMINAL && self.state != safe_state::DISARMED {
            self.counters.recoveries += 1;
        }
        self.state = safe_state::NOMINAL;
        self.state_since_ns = now_ns;
        let mix = self.mixer.mix(&Vec3::from(c.torque_nm), c.thrust_n, armed);
        // Armed but the autopilot is not yet: the disarmed pulse.
        let motors_on = armed && c.flags & control_flags::AWAITING_AUTOPILOT == 0;
        let pwm = self.pwm.to_pwm(&mix.motor_rad_s, motors_on);
        if mix.saturated {
            self.counters.saturated += 1;
        }
        if armed {
            self.last_good = Some((pwm, c.thrust_n, c.trace));
            self.saw_disarmed = false;
        } else {
            self.last_good = None;
        }
        self.command(pwm, mix.motor_rad_s, mix.flags, c.trace)
    }

    /// An input while an external failsafe holds (ingest's read-back found
    /// the autopilot's outputs persistently off the commands): the input is
    /// not applied, the failsafe runs (HOLD → RAMP_DOWN → DISARMED) as for a
    /// stale input; a disarmed input still allows re-arming afterwards.
    pub fn forced_failsafe(&mut self, c: &ControlSample, now_ns: u64) -> MotorCommand {
        self.counters.inputs += 1;
        self.counters.forced_failsafe_inputs += 1;
        if c.flags & control_flags::ARMED == 0 {
            self.saw_disarmed = true;
        }
        // The command answers this input (lockstep matches its time), even
        // while it repeats the last good pulses.
        let mut cmd = self.failsafe(now_ns, c.trace);
        cmd.sensor_time_us = c.trace.sensor_time_us;
        cmd.sample.trace = c.trace;
        cmd
    }

    /// No input arrived within the deadline.
    pub fn on_timeout(&mut self, now_ns: u64) -> MotorCommand {
        self.counters.timeouts += 1;
        let trace = self.last_good.map_or(Trace::default(), |g| g.2);
        self.failsafe(now_ns, trace)
    }

    fn failsafe(&mut self, now_ns: u64, trace: Trace) -> MotorCommand {
        if self.state == safe_state::NOMINAL {
            self.enter(safe_state::HOLD, now_ns);
        }
        let Some((pwm, thrust, good_trace)) = self.last_good else {
            self.enter(safe_state::DISARMED, now_ns);
            return self.disarmed(trace);
        };
        let since = now_ns.saturating_sub(self.state_since_ns);
        if self.state == safe_state::HOLD && since >= self.hold_ns {
            self.enter(safe_state::RAMP_DOWN, now_ns);
        }
        match self.state {
            safe_state::HOLD => {
                let speeds = self.pwm.from_pwm(&pwm);
                self.command(
                    pwm,
                    speeds,
                    actuator_flags::ARMED | actuator_flags::FAILSAFE,
                    good_trace,
                )
            }
            safe_state::RAMP_DOWN => {
                let since = now_ns.saturating_sub(self.state_since_ns);
                let left = 1.0 - since as f64 / self.ramp_ns.max(1) as f64;
                if left <= 0.0 {
                    self.enter(safe_state::DISARMED, now_ns);
                    self.last_good = None;
                    return self.disarmed(good_trace);
                }
                let mix = self.mixer.mix(&Vec3::zeros(), thrust * left, true);
                let p = self.pwm.to_pwm(&mix.motor_rad_s, true);
                self.command(
                    p,
                    mix.motor_rad_s,
                    mix.flags | actuator_flags::FAILSAFE,
                    good_trace,
                )
            }
            _ => {
                self.enter(safe_state::DISARMED, now_ns);
                self.disarmed(good_trace)
            }
        }
    }

    fn disarmed(&self, trace: Trace) -> MotorCommand {
        let pwm = self.pwm.to_pwm(&[0.0; 4], false);
        let flags = if self.counters.failsafe_entries > 0 {
            actuator_flags::FAILSAFE
        } else {
            0
        };
        self.command(pwm, [0.0; 4], flags, trace)
    }

    fn command(
        &self,
        pwm: [u16; 4],
        motor_rad_s: [f64; 4],
        flags: u32,
        trace: Trace,
    ) -> MotorCommand {
        MotorCommand {
            pwm_us: pwm,
            sensor_time_us: trace.sensor_time_us,
            sample: ActuatorSample {
                layout_version: LAYOUT_VERSION,
                flags,
                trace,
                motor_rad_s,
                pwm_us: pwm,
                safe_state: self.state,
                write_ns: 0,
                commands_sent: 0,
                send_failures: 0,
            },
        }
    }
}

/// Ingest's read-back FAILSAFE (the autopilot's outputs persistently off
/// the commands), latched: from it on, every input runs the stage's
/// failsafe ([`ActuatorStage::forced_failsafe`]) until the stage has
/// disarmed, the pilot has disarmed too and the read-back no longer calls
/// for it.
#[derive(Debug, Clone, Copy, Default)]
pub struct ReadbackLatch {
    active: bool,
    /// The newest read-back flags.
    flags: u32,
    /// Times it latched.
    pub latched: u64,
}

impl ReadbackLatch {
    /// The newest read-back flags; true when they latch the failsafe now.
    pub fn on_readback(&mut self, flags: u32) -> bool {
        self.flags = flags;
        let latch = flags & readback_flags::FAILSAFE != 0 && !self.active;
        if latch {
            self.active = true;
            self.latched += 1;
        }
        latch
    }

    pub fn active(&self) -> bool {
        self.active
    }

    /// The command for input `c`, and whether the latch released with it.
    pub fn command(
        &mut self,
        stage: &mut ActuatorStage,
        c: &ControlSample,
        now_ns: u64,
    ) -> (MotorCommand, bool) {
        if !self.active {
            return (stage.process(c, now_ns), false);
        }
        let cmd = stage.forced_failsafe(c, now_ns);
        let release = stage.state() == safe_state::DISARMED
            && c.flags & control_flags::ARMED == 0
            && self.flags & readback_flags::FAILSAFE == 0;
        if release {
            self.active = false;
        }
        (cmd, release)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_old_input_does_not_extend_the_deadline() {
        let stage = ActuatorStage::new(&flight_settings::config::Config::thesis_config());
        let d = stage.deadline_ns();
        // fresh input just sent: a full deadline from the send
        assert_eq!(
            stage.wake_by_ns(1_000_000_000, 1_000_000_000),
            1_000_000_000 + d
        );
        // the input was received d - 1 ms before the send: stale 1 ms later
        let rx = 1_000_000_000 - d + 1_000_000;
        assert_eq!(stage.wake_by_ns(1_000_000_000, rx), 1_001_000_000);
        // older than the deadline already: from the send
        assert_eq!(stage.wake_by_ns(1_000_000_000, 0), 1_000_000_000 + d);
    }

    fn control(rx_ns: u64, armed: bool, thrust: f64) -> ControlSample {
        ControlSample {
            layout_version: LAYOUT_VERSION,
            flags: if armed { control_flags::ARMED } else { 0 },
            trace: Trace {
                rx_ns,
                sensor_time_us: rx_ns / 1000,
                ..Trace::default()
            },
            thrust_n: thrust,
            ..ControlSample::default()
        }
    }

    fn in_range(c: &Config, p: &[u16; 4]) -> bool {
        p.iter()
            .all(|&x| x >= c.pwm.disarmed_us.min(c.pwm.min_us) && x <= c.pwm.max_us)
    }

    #[test]
    fn awaiting_the_autopilot_sends_the_disarmed_pulse_while_armed() {
        let c = Config::default_config();
        let mut s = ActuatorStage::new(&c);
        let hover = Vehicle::from_config(&c.vehicle).weight_n();
        let mut wait = control(0, true, hover);
        wait.flags |= control_flags::AWAITING_AUTOPILOT;
        let out = s.process(&wait, 0);
        assert_eq!(out.pwm_us, [c.pwm.disarmed_us; 4]);
        let out = s.process(&control(1_000_000, true, hover), 1_000_000);
        assert!(out.pwm_us.iter().all(|&p| p > c.pwm.min_us), "{out:?}");
    }

    #[test]
    fn forced_failsafe_ramps_down_and_needs_a_disarm_to_rearm() {
        let c = Config::default_config();
        let mut s = ActuatorStage::new(&c);
        let ms = 1_000_000u64;
        let hover = Vehicle::from_config(&c.vehicle).weight_n();
        let good = s.process(&control(0, true, hover), 0);
        // fresh, valid, armed inputs: still the failsafe runs
        let h = s.forced_failsafe(&control(ms, true, hover), ms);
        assert_eq!((s.state(), h.pwm_us), (safe_state::HOLD, good.pwm_us));
        assert_eq!(
            h.sensor_time_us,
            ms / 1000,
            "the command answers the input it overrides"
        );
        s.forced_failsafe(
            &control(ms + (c.actuator.hold_ms as u64 + 1) * ms, true, hover),
            ms + (c.actuator.hold_ms as u64 + 1) * ms,
        );
        assert_eq!(s.state(), safe_state::RAMP_DOWN);
        let d = s.forced_failsafe(&control(10_000 * ms, true, hover), 10_000 * ms);
        assert_eq!(
            (s.state(), d.pwm_us),
            (safe_state::DISARMED, [c.pwm.disarmed_us; 4])
        );
        assert_eq!(s.counters.forced_failsafe_inputs, 3);
        // the pilot disarms (still forced), then re-arms normally
        s.forced_failsafe(&control(10_001 * ms, false, 0.0), 10_001 * ms);
        let back = s.process(&control(10_002 * ms, true, hover), 10_002 * ms);
        assert_eq!(s.state(), safe_state::NOMINAL);
        assert!(back.pwm_us.iter().all(|&p| p > c.pwm.min_us));
    }

    #[test]
    fn nominal_then_hold_ramp_and_disarm() {
        let c = Config::default_config();
        let mut s = ActuatorStage::new(&c);
        let ms = 1_000_000u64;
        let hover = Vehicle::from_config(&c.vehicle).weight_n();
        let first = s.process(&control(0, true, hover), ms);
        assert_eq!(s.state(), safe_state::NOMINAL);
        assert!(first.pwm_us.iter().all(|&p| p > c.pwm.min_us));
        // the controller stops: hold the last command…
        let h = s.on_timeout(25 * ms);
        assert_eq!(s.state(), safe_state::HOLD);
        assert_eq!(h.pwm_us, first.pwm_us);
        // …then ramp down…
        let r1 = s.on_timeout(25 * ms + (c.actuator.hold_ms as u64 + 1) * ms);
        assert_eq!(s.state(), safe_state::RAMP_DOWN);
        let r2 = s.on_timeout(25 * ms + (c.actuator.hold_ms as u64 + 1) * ms + 1000 * ms);
        assert!(
            r2.pwm_us[0] < r1.pwm_us[0],
            "{:?} {:?}",
            r1.pwm_us,
            r2.pwm_us
        );
        // …then disarm.
        let d = s.on_timeout(10_000 * ms);
        assert_eq!(s.state(), safe_state::DISARMED);
        assert_eq!(d.pwm_us, [c.pwm.disarmed_us; 4]);
        for x in [first, h, r1, r2, d] {
            assert!(in_range(&c, &x.pwm_us));
        }
        // re-arming needs the controller to disarm first
        let still = s.process(&control(10_000 * ms, true, hover), 10_000 * ms);
        assert_eq!(still.pwm_us, [c.pwm.disarmed_us; 4]);
        s.process(&control(10_001 * ms, false, 0.0), 10_001 * ms);
        let back = s.process(&control(10_002 * ms, true, hover), 10_002 * ms);
        assert_eq!(s.state(), safe_state::NOMINAL);
        assert!(back.pwm_us[0] > c.pwm.min_us);
    }

    #[test]
    fn a_stale_or_invalid_input_is_not_applied_and_recovery_works() {
        let c = Config::default_config();
        let mut s = ActuatorStage::new(&c);
        let ms = 1_000_000u64;
        let hover = Vehicle::from_config(&c.vehicle).weight_n();
        let good = s.process(&control(0, true, hover), ms);
        let mut big = control(2 * ms, true, 3.0 * hover);
        big.trace.rx_ns = 2 * ms;
        // 50 ms old when it arrives: stale
        let out = s.process(&big, 52 * ms);
        assert_eq!(out.pwm_us, good.pwm_us);
        assert_eq!(s.state(), safe_state::HOLD);
        let mut nan = control(60 * ms, true, f64::NAN);
        nan.torque_nm = [f64::NAN; 3];
        let out = s.process(&nan, 60 * ms);
        assert_eq!(out.pwm_us, good.pwm_us);
        assert!(in_range(&c, &out.pwm_us));
        let back = s.process(&control(70 * ms, true, hover), 70 * ms);
        assert_eq!(s.state(), safe_state::NOMINAL);
        assert_eq!(back.pwm_us, good.pwm_us);
        assert_eq!(s.counters.recoveries, 1);
    }
}
