//! Velocity aiding: the autopilot's own velocity estimate (EKF2's or EKF3's
//! LOCAL_POSITION_NED, from GPS, optical flow or vision) takes the linear
//! acceleration out of the accelerometer, so the gravity direction handed to
//! (4.5)/(4.6) holds while the vehicle accelerates for seconds (a held bank).
//!
//! The same loop as the rotor-drag model of
//! [`AttitudeEstimator`](super::AttitudeEstimator), with a measured velocity
//! instead of the drag's `−Π f/μ̂`, in the earth frame (Hua 2010, "Attitude
//! estimation for accelerated vehicles using GPS/INS measurements"; PX4's
//! `attitude_estimator_q` ATT_ACC_COMP and ArduPilot's DCM with GPS do the
//! same with a differentiated velocity). [`VelocityAiding`] also owns the
//! stream's health: a measurement that is stale, jumps or is not finite
//! turns the aiding off (the estimator falls back to the drag model or to
//! −a_B/g of (4.1)), and a stream that has been consistent again for
//! `recover_s` turns it back on.

use crate::estimation::observer::{sat, E3};
use crate::flags::attitude_status;
use crate::math::{Quat, Vec3};

/// Largest tilt innovation ‖κ e‖ handed to (4.5) (sin 30°, as the drag model).
const MAX_INNOVATION: f64 = 0.5;

/// The `[observer] velocity_*` keys.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VelocityAidingSettings {
    /// Natural frequency of the velocity–tilt loop, rad/s (damping 1/√2).
    /// 0: off (no velocity is used even when the stream is there).
    pub observer_rad_s: f64,
    /// A measurement older than this is stale, s.
    pub max_age_s: f64,
    /// Two consecutive measurements further apart than this are a jump (an
    /// EKF reset or a corrupted value, not a vehicle), m/s.
    pub max_jump_m_s: f64,
    /// After a fault the stream must be fresh and free of jumps this long
    /// before it is used again (also the first engagement), s.
    pub recover_s: f64,
}

impl VelocityAidingSettings {
    pub fn enabled(&self) -> bool {
        self.observer_rad_s > 0.0
    }
}

/// What the velocity stream gives in one IMU step (as [`super::MagInput`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VelocityInput<'a> {
    /// A new measurement, v_N in m/s (NED).
    Fresh(&'a Vec3),
    /// No new measurement this step; the last one is still held.
    Held,
    /// No velocity stream (or none yet, after an ingest restart): the last
    /// measurement counts as held until it is `max_age_s` old.
    Unavailable,
    /// A measurement came and was rejected (not finite, out of range).
    Rejected,
}

/// Why the aiding stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum VelocityFault {
    /// No fresh measurement for longer than `max_age_s`.
    Stale,
    /// A step larger than `max_jump_m_s` between two measurements.
    Jump,
    /// A NaN or infinite component, or one ingest rejected as out of range.
    Invalid,
}

impl AidingEvent {
    /// The estimator's log line.
    pub fn describe(self) -> String {
        match self {
            AidingEvent::Engaged => "velocity aiding on: the autopilot's velocity takes the acceleration out of the accelerometer".into(),
            AidingEvent::Lost(f) => format!(
                "velocity aiding off ({}): IMU-only, the drag model where observer.drag_per_s is set, until the stream is good again",
                f.describe()
            ),
        }
    }
}

impl VelocityFault {
    pub fn describe(self) -> &'static str {
        match self {
            VelocityFault::Stale => "velocity stale",
            VelocityFault::Jump => "velocity jumped",
            VelocityFault::Invalid => "velocity invalid (NaN, ±inf or out of range)",
        }
    }
}

/// A change of the aiding's state, reported once
/// ([`VelocityAiding::take_event`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AidingEvent {
    Engaged,
    Lost(VelocityFault),
}

/// The velocity estimate v̂_N and the stream's health.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocityAiding {
    s: VelocityAidingSettings,
    v_hat: Vec3,
    /// The last finite measurement (the jump reference and the held value).
    last: Option<Vec3>,
    /// Since the last fresh measurement, s.
    age_s: f64,
    /// Fresh and free of faults this long, s.
    good_s: f64,
    active: bool,
    event: Option<AidingEvent>,
    /// Why it is out of use (None while active or before any fault).
    last_fault: Option<VelocityFault>,
    faults: u64,
}

impl VelocityAiding {
    pub fn new(s: VelocityAidingSettings) -> Self {
        Self {
            s,
            v_hat: Vec3::zeros(),
            last: None,
            age_s: f64::INFINITY,
            good_s: 0.0,
            active: false,
            event: None,
            last_fault: None,
            faults: 0,
        }
    }

    /// Forgets the stream (an estimator reset): it must prove itself again.
    pub fn reset(&mut self) {
        *self = Self {
            faults: self.faults,
            ..Self::new(self.s)
        };
    }

    /// A warm restart of an estimator that was aided: the stream was good a
    /// moment ago, so its first fresh measurement engages the aiding
    /// without waiting `recover_s` again.
    pub fn resume(&mut self) {
        if self.s.enabled() {
            self.good_s = self.s.recover_s;
        }
    }

    /// Whether the velocity is used this step.
    pub fn active(&self) -> bool {
        self.active
    }

    /// v̂_N, m/s (zero while inactive).
    pub fn velocity(&self) -> Vec3 {
        self.v_hat
    }

    /// The fault that keeps it out of use (None while active).
    pub fn last_fault(&self) -> Option<VelocityFault> {
        self.last_fault
    }

    /// The [`attitude_status`] bits of a step that `used` the aiding or not.
    pub fn status(&self, used: bool) -> u32 {
        match (used, self.last_fault) {
            (true, _) => attitude_status::VELOCITY_AIDED,
            (false, Some(VelocityFault::Stale)) => attitude_status::VELOCITY_STALE,
            (false, Some(VelocityFault::Jump)) => attitude_status::VELOCITY_JUMPED,
            (false, Some(VelocityFault::Invalid)) => attitude_status::VELOCITY_INVALID,
            (false, None) => 0,
        }
    }

    /// Faults since start.
    pub fn faults(&self) -> u64 {
        self.faults
    }

    /// The last state change not yet reported.
    pub fn take_event(&mut self) -> Option<AidingEvent> {
        self.event.take()
    }

    fn lose(&mut self, fault: VelocityFault) {
        if self.active {
            self.event = Some(AidingEvent::Lost(fault));
        }
        self.faults += 1;
        self.last_fault = Some(fault);
        self.active = false;
        self.good_s = 0.0;
    }

    /// One IMU step of the stream's health: takes `input` and decides
    /// whether the aiding is used this step.
    pub fn feed(&mut self, input: VelocityInput<'_>, dt: f64) {
        if !self.s.enabled() {
            return;
        }
        self.age_s += dt;
        match input {
            VelocityInput::Rejected => {
                self.last = None;
                self.lose(VelocityFault::Invalid);
            }
            VelocityInput::Fresh(v) if !v.iter().all(|x| x.is_finite()) => {
                self.last = None;
                self.lose(VelocityFault::Invalid);
            }
            VelocityInput::Fresh(v) => {
                let jumped = self
                    .last
                    .is_some_and(|l| (v - l).norm() > self.s.max_jump_m_s);
                // a jump becomes the new reference: a stream that goes on
                // from there (an EKF reset) is used again after recover_s
                self.last = Some(*v);
                self.age_s = 0.0;
                if jumped {
                    self.lose(VelocityFault::Jump);
                    return;
                }
            }
            VelocityInput::Held | VelocityInput::Unavailable => {}
        }
        if self.age_s > self.s.max_age_s || self.last.is_none() {
            // before the first measurement (a resumed aiding waits for it)
            // nothing went stale
            if self.active || (self.good_s > 0.0 && self.last.is_some()) {
                self.lose(VelocityFault::Stale);
            }
            return;
        }
        self.good_s += dt;
        if !self.active && self.good_s >= self.s.recover_s {
            self.active = true;
            self.last_fault = None;
            self.v_hat = self.last.unwrap_or_else(Vec3::zeros);
            self.event = Some(AidingEvent::Engaged);
        }
    }

    /// The gravity direction for (4.5)/(4.6) while active, and one step of
    /// v̂_N.
    ///
    /// Earth-frame kinematics with the specific force f = a_B (the raw
    /// sample: the velocity integrates it, no prefilter lag wanted):
    /// `v̇_N = g e₃ + R f` ((3.9)). The innovation `e = v_N − v̂_N` corrects
    /// v̂_N (gain √2 ω_n, every axis) and its horizontal part the tilt:
    /// `u = û_B + κ R̂ᵀ Π e` enters (4.5) in place of −a_B/g, so
    /// σ_R = k1 κ (R̂ᵀ Π e) × û_B. Linearised per horizontal axis the
    /// velocity and tilt errors obey `s² + √2 ω_n s + g k1 κ = 0`, κ =
    /// ω_n²/(g k1). The fixed point is `R̂ᵀe₃ = Rᵀe₃` under any sustained
    /// acceleration: v̂ can follow v only with the true tilt.
    #[inline]
    pub fn gravity(&mut self, q: &Quat, f: &Vec3, k1: f64, g: f64, dt: f64) -> Option<Vec3> {
        let v_meas = self.last.filter(|_| self.active)?;
        let wn = self.s.observer_rad_s;
        let k_v = core::f64::consts::SQRT_2 * wn;
        let kappa = wn * wn / (g * k1.max(1e-6));
        let e = v_meas - self.v_hat;
        let v_dot = E3 * g + q.rotate(f) + e * k_v;
        self.v_hat += v_dot * dt;
        let u_hat = q.rotate_inverse(&E3);
        let e_h = Vec3::new(e.x, e.y, 0.0);
        Some(u_hat + sat(&(q.rotate_inverse(&e_h) * kappa), MAX_INNOVATION))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn aiding() -> VelocityAiding {
        VelocityAiding::new(VelocityAidingSettings {
            observer_rad_s: 2.0,
            max_age_s: 0.2,
            max_jump_m_s: 2.0,
            recover_s: 0.5,
        })
    }

    /// Feeds `n` steps of 1 ms with a fresh `v` every 20 ms (50 Hz).
    fn run(a: &mut VelocityAiding, v: Vec3, n: usize) {
        for k in 0..n {
            let input = if k % 20 == 0 {
                VelocityInput::Fresh(&v)
            } else {
                VelocityInput::Held
            };
            a.feed(input, 1e-3);
        }
    }

    #[test]
    fn engages_after_recover_s_and_reports_each_change_once() {
        let mut a = aiding();
        run(&mut a, Vec3::new(1.0, 0.0, 0.0), 499);
        assert!(!a.active());
        run(&mut a, Vec3::new(1.0, 0.0, 0.0), 2);
        assert!(a.active());
        assert_eq!(a.velocity(), Vec3::new(1.0, 0.0, 0.0), "starts on v_N");
        assert_eq!(a.take_event(), Some(AidingEvent::Engaged));
        assert_eq!(a.take_event(), None, "once");
        // the stream stops: stale after max_age_s
        for _ in 0..198 {
            a.feed(VelocityInput::Held, 1e-3);
        }
        assert!(a.active(), "0.199 s old is not stale yet");
        for _ in 0..2 {
            a.feed(VelocityInput::Held, 1e-3);
        }
        assert!(!a.active());
        assert_eq!(
            a.take_event(),
            Some(AidingEvent::Lost(VelocityFault::Stale))
        );
        for _ in 0..100 {
            a.feed(VelocityInput::Held, 1e-3);
        }
        assert_eq!(a.take_event(), None, "said once");
    }

    #[test]
    fn a_jump_or_a_nan_turns_it_off_and_a_consistent_stream_brings_it_back() {
        let mut a = aiding();
        run(&mut a, Vec3::new(1.0, 0.0, 0.0), 600);
        a.take_event();
        assert!(a.active());
        run(&mut a, Vec3::new(6.0, 0.0, 0.0), 1);
        assert_eq!(a.take_event(), Some(AidingEvent::Lost(VelocityFault::Jump)));
        // the stream goes on from its new value: used again after recover_s
        run(&mut a, Vec3::new(6.0, 0.0, 0.0), 480);
        assert!(!a.active());
        run(&mut a, Vec3::new(6.0, 0.0, 0.0), 40);
        assert!(a.active());
        assert_eq!(a.take_event(), Some(AidingEvent::Engaged));
        let nan = Vec3::new(f64::NAN, 0.0, 0.0);
        a.feed(VelocityInput::Fresh(&nan), 1e-3);
        assert!(!a.active());
        assert_eq!(
            a.take_event(),
            Some(AidingEvent::Lost(VelocityFault::Invalid))
        );
        // held NaN is never used
        for _ in 0..1000 {
            a.feed(VelocityInput::Held, 1e-3);
        }
        assert!(!a.active());
        assert!(a
            .gravity(
                &Quat::IDENTITY,
                &Vec3::new(0.0, 0.0, -9.81),
                1.0,
                9.81,
                1e-3
            )
            .is_none());
    }

    #[test]
    fn a_short_gap_without_the_stream_an_ingest_restart_keeps_it_on() {
        let mut a = aiding();
        run(&mut a, Vec3::new(1.0, 0.0, 0.0), 600);
        a.take_event();
        for _ in 0..100 {
            a.feed(VelocityInput::Unavailable, 1e-3);
        }
        assert!(a.active(), "0.1 s without the stream");
        run(&mut a, Vec3::new(1.0, 0.0, 0.0), 100);
        assert!(a.active());
        assert_eq!(a.take_event(), None);
        for _ in 0..250 {
            a.feed(VelocityInput::Unavailable, 1e-3);
        }
        assert_eq!(
            a.take_event(),
            Some(AidingEvent::Lost(VelocityFault::Stale))
        );
    }

    #[test]
    fn a_resumed_aiding_engages_at_the_first_fresh_sample() {
        let mut a = aiding();
        a.resume();
        // the restarted estimator's first samples come before the stream's
        for _ in 0..30 {
            a.feed(VelocityInput::Held, 1e-3);
        }
        a.feed(VelocityInput::Fresh(&Vec3::new(2.0, 0.0, 0.0)), 1e-3);
        assert!(a.active());
        let mut cold = aiding();
        cold.feed(VelocityInput::Fresh(&Vec3::new(2.0, 0.0, 0.0)), 1e-3);
        assert!(!cold.active(), "a cold start waits recover_s");
    }

    #[test]
    fn off_at_zero_and_without_a_stream() {
        let mut a = VelocityAiding::new(VelocityAidingSettings::default());
        run(&mut a, Vec3::zeros(), 2000);
        assert!(!a.active());
        let mut a = aiding();
        for _ in 0..2000 {
            a.feed(VelocityInput::Unavailable, 1e-3);
        }
        assert!(!a.active());
        assert_eq!(a.take_event(), None, "never engaged: nothing to say");
    }
}
