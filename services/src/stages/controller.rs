//! Controller stage: [`AttitudeSample`] (+ the latest [`RcSample`]) in,
//! [`ControlSample`] out. RC → Q_d and 𝒯_d by (5.1)–(5.4) with arming and
//! the RC-loss policy ([`RcMapper`]), then the configured law of Chapter 6
//! ([`AttitudeController`]). Integrators reset on arm and disarm; they run
//! only armed, airborne and on a valid, non-degraded estimate.

use ipc_types::{
    attitude_status, control_flags, rc_flags, AttitudeSample, ControlSample, RcSample,
    LAYOUT_VERSION,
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
    pub counters: ControllerCounters,
}

impl ControllerStage {
    pub fn new(c: &Config) -> Self {
        let vehicle = Vehicle::from_config(&c.vehicle);
        Self {
            rc: RcMapper::new(&c.rc, &vehicle),
            law: AttitudeController::from_config(&c.controller),
            mixer: Mixer::new(&vehicle, &c.mixer),
            weight_n: vehicle.weight_n(),
            airborne_thrust_ratio: c.controller.airborne_thrust_ratio,
            rc_timeout_us: c.rc.timeout_ms as u64 * 1000,
            last_rc: None,
            last_sensor_us: None,
            saturated: false,
            counters: ControllerCounters::default(),
        }
    }

    /// Keeps the newest RC frame (frames arrive at ~50 Hz; the attitude at 1 kHz).
    pub fn on_rc(&mut self, rc: &RcSample) {
        self.counters.rc_frames += 1;
        self.last_rc = Some(*rc);
    }

    pub fn armed(&self) -> bool {
        self.rc.armed()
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
        // No arming on an estimate that is not ready (PX4's preflight check).
        if reference.just_armed && (!att_valid || att.status & attitude_status::CONVERGING != 0) {
            self.rc.disarm();
            self.counters.arm_refused += 1;
        }
        if matches!(reference.event, ArmEvent::ArmRefusedThrottleHigh) {
            self.counters.arm_refused += 1;
        }
        let armed = self.rc.armed();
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
            _reserved: 0,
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
        sample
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
    fn stale_rc_by_autopilot_time_is_lost() {
        let c = Config::default_config();
        let mut s = ControllerStage::new(&c);
        s.on_rc(&rc(1000, false, 971));
        let t = 1000 + (c.rc.timeout_ms as u64 + 1) * 1000;
        let out = s.process(&att(t, Quat::IDENTITY, attitude_status::VALID), 0);
        assert_ne!(out.flags & control_flags::RC_LOST, 0);
    }
}
