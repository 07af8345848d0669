//! The RC mapping of Section 5.1.2 and the arming logic of Section 5.3:
//! raw transmitter channels (µs, Table 5.1) in, the attitude reference Q_d,
//! the thrust 𝒯_d and the arm state out.
//!
//! - (5.1) `𝒯_d = 4 b ((P − P_min)/(P_max − P_min) ϖ_max)²`, P clamped to
//!   the calibrated range (0 while disarmed).
//! - (5.2)/(5.3) `φ_d, θ_d = (P − P_trim) · rc.angle_deg_per_us` (the notes:
//!   S_f = 1/20 only works as (P − P_trim)/20 degrees, ≈ 27° at full stick);
//!   zero within `rc.deadband_us` of trim, the thesis value outside.
//! - (5.4) `ψ_d(k) = ψ_d(k−1) + …`: the thesis's S_y = 1000 and the rate of k
//!   are not given, so the yaw stick is a yaw *rate*, full stick (either side
//!   of trim, normalised by that side's travel) = `rc.yaw_rate_max_deg_s`,
//!   integrated with the real dt, zero within the deadband, ψ_d wrapped to
//!   (−π, π]. While disarmed or with the throttle low (on the ground, where
//!   the vehicle cannot turn) ψ_d follows the yaw estimate; on arming it is
//!   reset to it (the orientation reset of Section 5.3).
//! - Q_d from (φ_d, θ_d, ψ_d) by (2.9).
//!
//! Arming (Section 5.3: safety switch, arming gesture):
//! - with `rc.arm_channel` set, the switch (> 1500 µs = on) arms on its
//!   off → on edge if the throttle is low (otherwise the arm is refused and
//!   the switch must be cycled; a switch already on at start-up or after an
//!   RC loss does not arm); off disarms at once, whatever the throttle;
//! - the gesture (PX4 style): throttle low + yaw full right held
//!   `rc.gesture_hold_s` arms (with an arm switch, only while it is on);
//!   throttle low + yaw full left held as long disarms.
//!
//! RC-loss policy (no valid frame: the caller's `valid` flag, a stick or the
//! arm switch channel missing or outside 800–2200 µs):
//! - disarmed: stays disarmed, nothing can arm;
//! - armed with the throttle low (on the ground): disarm at once;
//! - armed in flight: level the reference (φ_d = θ_d = 0), hold ψ_d, ramp the
//!   thrust linearly from its last value to zero over `rc.loss_ramp_s`, then
//!   disarm. A valid frame before that gives the pilot control back (an arm
//!   switch that is off disarms, as always).

use crate::config::{RcChannel, RcConfig};
use crate::math::{wrap_pi, Quat};
use crate::model::Vehicle;

/// Throttle below this fraction of its travel is "low" (arming, on-ground).
pub const THROTTLE_LOW: f64 = 0.05;
/// Yaw stick beyond this fraction of its travel counts as "full" for the gestures.
pub const GESTURE_STICK: f64 = 0.9;
/// An arm switch above this pulse is on.
pub const SWITCH_ON_US: u16 = 1500;
/// Pulses outside this range are not a received channel.
pub const VALID_PULSE_US: core::ops::RangeInclusive<u16> = 800..=2200;
/// Longest dt integrated in one step (a stall is not a yaw command).
const MAX_DT_S: f64 = 0.1;

/// The pulse limited to the channel's calibrated range (no panic for an
/// unvalidated channel with min > max).
#[inline]
fn clamp_pulse(c: &RcChannel, pulse_us: u16) -> f64 {
    f64::from(pulse_us.max(c.min_us).min(c.max_us))
}

/// One RC frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RcInput<'a> {
    /// Channel 1 at index 0, µs; 0 = not received.
    pub channels_us: &'a [u16],
    /// The source considers the frame valid (not in failsafe, not timed out).
    pub valid: bool,
    /// Time since the previous frame, s.
    pub dt_s: f64,
    /// ψ̂ of the estimator, for the orientation reset (NaN: not available).
    pub yaw_estimate_rad: f64,
}

/// What changed the arm state this step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ArmEvent {
    #[default]
    None,
    ArmedBySwitch,
    ArmedByGesture,
    DisarmedBySwitch,
    DisarmedByGesture,
    /// RC lost on the ground, or the in-flight ramp reached zero thrust.
    DisarmedRcLost,
    /// [`RcMapper::disarm`] (e.g. the actuator's failsafe).
    DisarmedExternal,
    /// The arm switch went on with the throttle not low.
    ArmRefusedThrottleHigh,
}

/// The reference for the controller and the arm state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RcReference {
    /// Q_d by (2.9) from `euler_desired_rad`.
    pub q_desired: Quat,
    /// φ_d, θ_d, ψ_d of (5.2)–(5.4), rad.
    pub euler_desired_rad: [f64; 3],
    /// 𝒯_d of (5.1), N (0 while disarmed).
    pub thrust_n: f64,
    /// Throttle stick position in [0, 1].
    pub throttle: f64,
    pub armed: bool,
    pub just_armed: bool,
    pub just_disarmed: bool,
    /// This frame was not valid: the RC-loss policy is acting.
    pub rc_lost: bool,
    pub event: ArmEvent,
}

/// The stick positions of one valid frame.
#[derive(Debug, Clone, Copy)]
struct Sticks {
    roll_us: u16,
    pitch_us: u16,
    throttle_us: u16,
    yaw_us: u16,
    /// `None` when no arm channel is configured.
    switch_on: Option<bool>,
}

/// RC frames → [`RcReference`]. Pure: no allocation, no I/O.
#[derive(Debug, Clone, PartialEq)]
pub struct RcMapper {
    roll: RcChannel,
    pitch: RcChannel,
    throttle: RcChannel,
    yaw: RcChannel,
    angle_rad_per_us: f64,
    yaw_rate_max_rad_s: f64,
    deadband_us: u16,
    arm_channel: u8,
    gesture_hold_s: f64,
    loss_ramp_s: f64,
    /// 4 b ϖ_max²: (5.1) at full throttle.
    thrust_max_n: f64,

    armed: bool,
    yaw_desired_rad: f64,
    arm_gesture_s: f64,
    disarm_gesture_s: f64,
    /// Last switch position seen (None: none yet, or after an RC loss).
    switch_prev: Option<bool>,
    /// The switch's position in the last valid frame, kept through an
    /// external disarm (which clears `switch_prev` to demand an edge).
    switch_now: Option<bool>,
    /// Last valid frame: thrust and whether the throttle was low.
    last_thrust_n: f64,
    last_throttle_low: bool,
    /// Time since the RC was lost (in flight).
    lost_s: f64,
    lost_thrust_n: f64,
    lost: bool,
}

impl RcMapper {
    pub fn new(c: &RcConfig, vehicle: &Vehicle) -> Self {
        Self {
            roll: c.roll,
            pitch: c.pitch,
            throttle: c.throttle,
            yaw: c.yaw,
            angle_rad_per_us: c.angle_deg_per_us.to_radians(),
            yaw_rate_max_rad_s: c.yaw_rate_max_deg_s.to_radians(),
            deadband_us: c.deadband_us,
            arm_channel: c.arm_channel,
            gesture_hold_s: c.gesture_hold_s,
            loss_ramp_s: c.loss_ramp_s,
            thrust_max_n: 4.0 * vehicle.b * vehicle.motor_max_rad_s * vehicle.motor_max_rad_s,
            armed: false,
            yaw_desired_rad: 0.0,
            arm_gesture_s: 0.0,
            disarm_gesture_s: 0.0,
            switch_prev: None,
            switch_now: None,
            last_thrust_n: 0.0,
            last_throttle_low: true,
            lost_s: 0.0,
            lost_thrust_n: 0.0,
            lost: false,
        }
    }

    pub fn armed(&self) -> bool {
        self.armed
    }

    /// The arm switch's position in the last valid frame (None: no switch
    /// configured, no frame yet, or RC lost).
    pub fn switch_on(&self) -> Option<bool> {
        self.switch_now
    }

    /// The pilot asks to arm now: the switch is on or the arm gesture is
    /// being held.
    pub fn arm_requested(&self) -> bool {
        self.switch_now == Some(true) || self.arm_gesture_s > 0.0
    }

    /// ψ_d, rad.
    pub fn yaw_desired_rad(&self) -> f64 {
        self.yaw_desired_rad
    }

    /// Resume armed after a restart of the controller while the vehicle is
    /// armed (the caller has the actuator's word for it): as if the arm
    /// switch had been seen on, ψ_d from the yaw estimate (kept when not
    /// finite). The following frames rule as usual: a switch that is off
    /// disarms, an RC loss runs the loss policy.
    pub fn resume_armed(&mut self, yaw_estimate_rad: f64) {
        self.armed = true;
        if self.arm_channel != 0 {
            self.switch_prev = Some(true);
        }
        if yaw_estimate_rad.is_finite() {
            self.yaw_desired_rad = wrap_pi(yaw_estimate_rad);
        }
        // Resumed in flight: an RC loss now ramps down instead of cutting.
        self.last_throttle_low = false;
        self.arm_gesture_s = 0.0;
        self.disarm_gesture_s = 0.0;
    }

    /// Disarm from outside (actuator failsafe, supervisor). Re-arming then
    /// needs a new switch edge or gesture.
    pub fn disarm(&mut self) -> bool {
        let was = self.armed;
        self.armed = false;
        self.arm_gesture_s = 0.0;
        self.disarm_gesture_s = 0.0;
        if self.switch_prev == Some(true) {
            // the switch is still on: make the pilot cycle it
            self.switch_prev = None;
        }
        was
    }

    /// (5.1) thrust at throttle fraction `s` ∈ [0, 1].
    #[inline]
    pub fn thrust_at(&self, s: f64) -> f64 {
        self.thrust_max_n * s * s
    }

    /// Throttle stick → [0, 1] along its calibrated travel.
    #[inline]
    pub fn throttle_fraction(&self, pulse_us: u16) -> f64 {
        let c = &self.throttle;
        let (lo, hi) = (f64::from(c.min_us), f64::from(c.max_us));
        let s = ((f64::from(pulse_us) - lo) / (hi - lo).max(1.0)).clamp(0.0, 1.0);
        if c.reversed {
            1.0 - s
        } else {
            s
        }
    }

    /// (5.2)/(5.3): stick → angle, rad (zero within the deadband).
    #[inline]
    pub fn stick_angle_rad(&self, c: &RcChannel, pulse_us: u16) -> f64 {
        let d = clamp_pulse(c, pulse_us) - f64::from(c.trim_us);
        if d.abs() <= f64::from(self.deadband_us) {
            return 0.0;
        }
        let a = d * self.angle_rad_per_us;
        if c.reversed {
            -a
        } else {
            a
        }
    }

    /// Stick → [−1, 1], each side of trim normalised by its own travel.
    #[inline]
    fn stick_fraction(c: &RcChannel, pulse_us: u16) -> f64 {
        let p = clamp_pulse(c, pulse_us);
        let trim = f64::from(c.trim_us);
        let s = if p >= trim {
            (p - trim) / (f64::from(c.max_us) - trim).max(1.0)
        } else {
            (p - trim) / (trim - f64::from(c.min_us)).max(1.0)
        };
        if c.reversed {
            -s
        } else {
            s
        }
    }

    fn read(&self, input: &RcInput) -> Option<Sticks> {
        if !input.valid {
            return None;
        }
        let get = |ch: u8| -> Option<u16> {
            let v = *input.channels_us.get(usize::from(ch).checked_sub(1)?)?;
            VALID_PULSE_US.contains(&v).then_some(v)
        };
        Some(Sticks {
            roll_us: get(self.roll.channel)?,
            pitch_us: get(self.pitch.channel)?,
            throttle_us: get(self.throttle.channel)?,
            yaw_us: get(self.yaw.channel)?,
            switch_on: if self.arm_channel == 0 {
                None
            } else {
                Some(get(self.arm_channel)? > SWITCH_ON_US)
            },
        })
    }

    /// One RC frame.
    pub fn step(&mut self, input: &RcInput) -> RcReference {
        let dt = if input.dt_s.is_finite() && input.dt_s > 0.0 {
            input.dt_s.min(MAX_DT_S)
        } else {
            0.0
        };
        let yaw_est = input
            .yaw_estimate_rad
            .is_finite()
            .then(|| wrap_pi(input.yaw_estimate_rad));
        let was_armed = self.armed;
        let mut event = ArmEvent::None;

        let reference = match self.read(input) {
            Some(s) => {
                self.lost = false;
                self.lost_s = 0.0;
                let throttle = self.throttle_fraction(s.throttle_us);
                let low = throttle < THROTTLE_LOW;
                let yaw_stick = Self::stick_fraction(&self.yaw, s.yaw_us);

                if let Some(on) = s.switch_on {
                    let rising = self.switch_prev == Some(false) && on;
                    if !on && self.armed {
                        self.armed = false;
                        event = ArmEvent::DisarmedBySwitch;
                    } else if rising && !self.armed {
                        if low {
                            self.armed = true;
                            event = ArmEvent::ArmedBySwitch;
                        } else {
                            event = ArmEvent::ArmRefusedThrottleHigh;
                        }
                    }
                    self.switch_prev = Some(on);
                }
                self.switch_now = s.switch_on;
                let gesture_may_arm = s.switch_on.unwrap_or(true);
                if low && yaw_stick > GESTURE_STICK && !self.armed && gesture_may_arm {
                    self.arm_gesture_s += dt;
                    if self.arm_gesture_s >= self.gesture_hold_s {
                        self.armed = true;
                        event = ArmEvent::ArmedByGesture;
                    }
                } else {
                    self.arm_gesture_s = 0.0;
                }
                if low && yaw_stick < -GESTURE_STICK && self.armed && was_armed {
                    self.disarm_gesture_s += dt;
                    if self.disarm_gesture_s >= self.gesture_hold_s {
                        self.armed = false;
                        event = ArmEvent::DisarmedByGesture;
                    }
                } else {
                    self.disarm_gesture_s = 0.0;
                }

                let roll = self.stick_angle_rad(&self.roll, s.roll_us);
                let pitch = self.stick_angle_rad(&self.pitch, s.pitch_us);
                if !self.armed || low || !was_armed {
                    if let Some(y) = yaw_est {
                        self.yaw_desired_rad = y;
                    }
                } else {
                    let rate = if (f64::from(s.yaw_us) - f64::from(self.yaw.trim_us)).abs()
                        <= f64::from(self.deadband_us)
                    {
                        0.0
                    } else {
                        yaw_stick * self.yaw_rate_max_rad_s
                    };
                    self.yaw_desired_rad = wrap_pi(self.yaw_desired_rad + rate * dt);
                }
                let thrust = if self.armed {
                    self.thrust_at(throttle)
                } else {
                    0.0
                };
                self.last_thrust_n = thrust;
                self.last_throttle_low = low;
                (roll, pitch, thrust, throttle)
            }
            None => {
                self.switch_prev = None;
                self.switch_now = None;
                self.arm_gesture_s = 0.0;
                self.disarm_gesture_s = 0.0;
                if !self.lost {
                    self.lost = true;
                    self.lost_s = 0.0;
                    self.lost_thrust_n = self.last_thrust_n;
                }
                let mut thrust = 0.0;
                if self.armed {
                    if self.last_throttle_low {
                        self.armed = false;
                        event = ArmEvent::DisarmedRcLost;
                    } else {
                        self.lost_s += dt;
                        let left = if self.loss_ramp_s > 0.0 {
                            (1.0 - self.lost_s / self.loss_ramp_s).max(0.0)
                        } else {
                            0.0
                        };
                        thrust = self.lost_thrust_n * left;
                        if left <= 0.0 {
                            self.armed = false;
                            event = ArmEvent::DisarmedRcLost;
                        }
                    }
                }
                if !self.armed {
                    if let Some(y) = yaw_est {
                        self.yaw_desired_rad = y;
                    }
                }
                (0.0, 0.0, thrust, 0.0)
            }
        };
        let (roll, pitch, thrust_n, throttle) = reference;
        let yaw = self.yaw_desired_rad;
        RcReference {
            q_desired: Quat::from_euler(roll, pitch, yaw),
            euler_desired_rad: [roll, pitch, yaw],
            thrust_n,
            throttle,
            armed: self.armed,
            just_armed: self.armed && !was_armed,
            just_disarmed: !self.armed && was_armed,
            rc_lost: self.lost,
            event,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_config::Config;

    const TRIM: [u16; 8] = [1500, 1513, 971, 1516, 1000, 1000, 1500, 1500];

    fn mapper() -> RcMapper {
        let c = Config::default_config();
        RcMapper::new(&c.rc, &Vehicle::from_config(&c.vehicle))
    }

    fn frame(ch: &[u16; 8]) -> RcInput<'_> {
        RcInput {
            channels_us: ch,
            valid: true,
            dt_s: 0.02,
            yaw_estimate_rad: 0.3,
        }
    }

    fn with(mut ch: [u16; 8], idx_us: &[(usize, u16)]) -> [u16; 8] {
        for &(i, v) in idx_us {
            ch[i - 1] = v;
        }
        ch
    }

    /// Arms by the switch (channel 5) with the sticks at trim.
    fn armed_mapper() -> RcMapper {
        let mut m = mapper();
        m.step(&frame(&TRIM));
        let r = m.step(&frame(&with(TRIM, &[(5, 2000)])));
        assert!(r.armed && r.just_armed && r.event == ArmEvent::ArmedBySwitch);
        m
    }

    #[test]
    fn thrust_5_1_over_the_throttle_travel() {
        let mut m = armed_mapper();
        let c = Config::default_config();
        let (b, wmax) = (c.vehicle.thrust_coeff, c.vehicle.motor_max_rad_s);
        for p in [971u16, 1200, 1532, 2062] {
            let r = m.step(&frame(&with(TRIM, &[(3, p), (5, 2000)])));
            let s = (f64::from(p) - 971.0) / (2062.0 - 971.0);
            let expect = 4.0 * b * (s * wmax).powi(2);
            assert!((r.thrust_n - expect).abs() < 1e-12, "{p}: {}", r.thrust_n);
        }
        // beyond the calibrated range: clamped
        let r = m.step(&frame(&with(TRIM, &[(3, 2150), (5, 2000)])));
        assert!((r.thrust_n - 4.0 * b * wmax * wmax).abs() < 1e-9);
        // hover stick (1532 µs) carries about the weight
        let r = m.step(&frame(&with(TRIM, &[(3, 1532), (5, 2000)])));
        assert!(
            (r.thrust_n / (1.3913 * 9.81) - 1.0).abs() < 0.01,
            "{}",
            r.thrust_n
        );
    }

    #[test]
    fn angles_5_2_5_3_with_deadband_and_reversal() {
        let m = mapper();
        let c = Config::default_config().rc;
        // full pitch stick: (2045 − 1500)/20 = 27.25°
        let a = m.stick_angle_rad(&c.pitch, 2045).to_degrees();
        assert!((a - 27.25).abs() < 1e-12, "{a}");
        // 400 µs = 20°; roll trim is 1513
        assert!((m.stick_angle_rad(&c.roll, 1913).to_degrees() - 20.0).abs() < 1e-12);
        assert!((m.stick_angle_rad(&c.roll, 968).to_degrees() + 27.25).abs() < 1e-12);
        // deadband (10 µs)
        assert_eq!(m.stick_angle_rad(&c.roll, 1523), 0.0);
        assert!(m.stick_angle_rad(&c.roll, 1524) > 0.0);
        let mut rev = c.roll;
        rev.reversed = true;
        assert!((m.stick_angle_rad(&rev, 1913).to_degrees() + 20.0).abs() < 1e-12);
    }

    #[test]
    fn reference_quaternion_is_2_9_of_the_angles() {
        let mut m = armed_mapper();
        let r = m.step(&frame(&with(
            TRIM,
            &[(1, 1700), (2, 1313), (3, 1500), (5, 2000)],
        )));
        let [ro, pi, ya] = r.euler_desired_rad;
        assert!((ro.to_degrees() + 10.0).abs() < 1e-12 && (pi.to_degrees() - 10.0).abs() < 1e-12);
        assert_eq!(r.q_desired, Quat::from_euler(ro, pi, ya));
    }

    #[test]
    fn yaw_5_4_integrates_the_rate_wraps_and_resets_on_arm() {
        let mut m = armed_mapper();
        let r0 = m.step(&frame(&with(TRIM, &[(3, 1500), (5, 2000)])));
        // reset to the estimate on arm
        assert!((r0.euler_desired_rad[2] - 0.3).abs() < 1e-15);
        // full right yaw (2062) = 90 °/s; 1 s in 50 frames of 20 ms
        let mut r = r0;
        for _ in 0..50 {
            r = m.step(&frame(&with(TRIM, &[(3, 1500), (4, 2062), (5, 2000)])));
        }
        let turned = (r.euler_desired_rad[2] - 0.3).to_degrees();
        assert!((turned - 90.0).abs() < 1e-9, "{turned}");
        // in the deadband: no drift
        let before = m.yaw_desired_rad();
        for _ in 0..50 {
            m.step(&frame(&with(TRIM, &[(3, 1500), (4, 1522), (5, 2000)])));
        }
        assert_eq!(m.yaw_desired_rad(), before);
        // keeps turning across ±180°, wrapped
        for _ in 0..200 {
            r = m.step(&frame(&with(TRIM, &[(3, 1500), (4, 2062), (5, 2000)])));
            assert!(r.euler_desired_rad[2] > -core::f64::consts::PI);
            assert!(r.euler_desired_rad[2] <= core::f64::consts::PI);
        }
        let expect = crate::math::wrap_pi(0.3 + 5.0 * core::f64::consts::FRAC_PI_2);
        assert!((r.euler_desired_rad[2] - expect).abs() < 1e-9);
    }

    #[test]
    fn switch_arms_only_on_an_edge_with_throttle_low() {
        let mut m = mapper();
        // switch already on at the first frame: not armed
        let r = m.step(&frame(&with(TRIM, &[(5, 2000)])));
        assert!(!r.armed);
        m.step(&frame(&TRIM));
        // edge with throttle up: refused
        let r = m.step(&frame(&with(TRIM, &[(3, 1500), (5, 2000)])));
        assert!(!r.armed && r.event == ArmEvent::ArmRefusedThrottleHigh);
        // throttle down with the switch still on: still not armed (needs a new edge)
        let r = m.step(&frame(&with(TRIM, &[(5, 2000)])));
        assert!(!r.armed);
        m.step(&frame(&TRIM));
        let r = m.step(&frame(&with(TRIM, &[(5, 2000)])));
        assert!(r.armed && r.just_armed);
        // switch off in flight disarms at once
        m.step(&frame(&with(TRIM, &[(3, 1600), (5, 2000)])));
        let r = m.step(&frame(&with(TRIM, &[(3, 1600)])));
        assert!(!r.armed && r.just_disarmed && r.event == ArmEvent::DisarmedBySwitch);
        assert_eq!(r.thrust_n, 0.0);
    }

    #[test]
    fn gestures_arm_and_disarm_after_the_hold_time() {
        let c = Config::default_config();
        let mut rc = c.rc.clone();
        rc.arm_channel = 0;
        let mut m = RcMapper::new(&rc, &Vehicle::from_config(&c.vehicle));
        // dt = 1/64 s is exact in binary: the 1 s hold is exactly 64 frames
        fn f(ch: &[u16; 8]) -> RcInput<'_> {
            RcInput {
                dt_s: 1.0 / 64.0,
                ..frame(ch)
            }
        }
        let right = with(TRIM, &[(4, 2062)]);
        let left = with(TRIM, &[(4, 968)]);
        let mut r = RcReference::default();
        for k in 0..64 {
            r = m.step(&f(&right));
            assert_eq!(r.armed, k == 63, "frame {k}");
        }
        assert_eq!(r.event, ArmEvent::ArmedByGesture);
        // releasing the stick early resets the timer
        for _ in 0..40 {
            m.step(&f(&left));
        }
        m.step(&f(&TRIM));
        for k in 0..64 {
            r = m.step(&f(&left));
            assert_eq!(r.armed, k < 63, "frame {k}");
        }
        assert_eq!(r.event, ArmEvent::DisarmedByGesture);
        // the gesture with the throttle up does nothing
        let up_right = with(TRIM, &[(3, 1500), (4, 2062)]);
        for _ in 0..200 {
            r = m.step(&f(&up_right));
        }
        assert!(!r.armed);
    }

    #[test]
    fn rc_loss_on_the_ground_disarms_at_once() {
        let mut m = armed_mapper();
        let mut f = frame(&TRIM);
        f.valid = false;
        let r = m.step(&f);
        assert!(r.rc_lost && !r.armed && r.event == ArmEvent::DisarmedRcLost);
    }

    #[test]
    fn rc_loss_in_flight_levels_holds_yaw_and_ramps_thrust_down() {
        let mut m = armed_mapper();
        let flying = with(TRIM, &[(1, 1800), (3, 1600), (4, 1700), (5, 2000)]);
        let mut r = RcReference::default();
        for _ in 0..10 {
            r = m.step(&frame(&flying));
        }
        let (t0, yaw0) = (r.thrust_n, r.euler_desired_rad[2]);
        // a missing stick channel makes the frame invalid
        let short = [1500u16, 1513, 1600];
        let lost = RcInput {
            channels_us: &short,
            valid: true,
            dt_s: 0.02,
            yaw_estimate_rad: 1.0,
        };
        r = m.step(&lost);
        assert!(r.rc_lost && r.armed);
        assert_eq!(r.euler_desired_rad[..2], [0.0, 0.0]);
        assert_eq!(r.euler_desired_rad[2], yaw0);
        assert!((r.thrust_n - t0 * (1.0 - 0.02 / 4.0)).abs() < 1e-9);
        // 4 s later (loss_ramp_s): disarmed
        let mut steps = 1;
        while r.armed {
            r = m.step(&lost);
            steps += 1;
            assert!(steps <= 201);
        }
        assert!((200..=201).contains(&steps), "{steps}");
        assert_eq!(r.event, ArmEvent::DisarmedRcLost);
        // back: the switch must be cycled before it arms again
        r = m.step(&frame(&with(TRIM, &[(5, 2000)])));
        assert!(!r.armed && !r.rc_lost);
    }

    #[test]
    fn out_of_range_pulses_and_nan_dt_are_safe() {
        let mut m = armed_mapper();
        let r = m.step(&frame(&with(TRIM, &[(2, 3000), (5, 2000)])));
        assert!(r.rc_lost);
        let ch = with(TRIM, &[(3, 1500), (4, 2062), (5, 2000)]);
        let mut f = frame(&ch);
        f.dt_s = f64::NAN;
        f.yaw_estimate_rad = f64::NAN;
        let r = m.step(&f);
        assert!(r.euler_desired_rad.iter().all(|v| v.is_finite()) && r.q_desired.is_finite());
    }

    #[test]
    fn external_disarm_needs_a_new_edge() {
        let mut m = armed_mapper();
        assert!(m.disarm());
        let r = m.step(&frame(&with(TRIM, &[(5, 2000)])));
        assert!(!r.armed);
    }
}
