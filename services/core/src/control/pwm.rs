//! The PWM map (5.5): `P_i = P_min + ϖ_i/ϖ_max (P_max − P_min)`, linear in
//! the motor speed over the ESC range calibrated from the throttle channel
//! (`pwm.min_us`, `pwm.max_us`), and its inverse (what the simulated
//! Pixhawk's ESCs do with a pulse). With `pwm.thrust_expo` e < 1 the pulse
//! fraction s follows the ESC's thrust curve instead: (ϖ/ϖ_max)² =
//! (1 − e)·s + e·s² (e = 1 is (5.5)).

use crate::config::PwmConfig;
use crate::model::Vehicle;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PwmMap {
    pub min_us: u16,
    pub max_us: u16,
    pub disarmed_us: u16,
    pub motor_max_rad_s: f64,
    /// e of the thrust curve, in [0, 1].
    pub thrust_expo: f64,
}

impl PwmMap {
    pub fn new(c: &PwmConfig, vehicle: &Vehicle) -> Self {
        Self {
            min_us: c.min_us,
            max_us: c.max_us.max(c.min_us),
            disarmed_us: c.disarmed_us,
            motor_max_rad_s: vehicle.motor_max_rad_s,
            thrust_expo: if c.thrust_expo.is_finite() {
                c.thrust_expo.clamp(0.0, 1.0)
            } else {
                1.0
            },
        }
    }

    /// The pulse fraction s for a thrust fraction f = (ϖ/ϖ_max)²:
    /// the root in [0, 1] of (1 − e)·s + e·s² = f.
    #[inline]
    fn pulse_fraction(&self, speed_fraction: f64) -> f64 {
        let e = self.thrust_expo;
        if e >= 1.0 {
            return speed_fraction;
        }
        let f = speed_fraction * speed_fraction;
        if e <= 1e-9 {
            return f;
        }
        let a = 1.0 - e;
        (-a + (a * a + 4.0 * e * f).sqrt()) / (2.0 * e)
    }

    /// (5.5) for one motor, rounded and clamped to [min_us, max_us]. A
    /// non-finite speed maps to `min_us`.
    #[inline]
    pub fn pulse_us(&self, motor_rad_s: f64) -> u16 {
        let span = f64::from(self.max_us.saturating_sub(self.min_us));
        let s = motor_rad_s / self.motor_max_rad_s;
        let s = if s.is_finite() {
            self.pulse_fraction(s.clamp(0.0, 1.0))
        } else {
            0.0
        };
        // in range by construction; `as` saturates anyway
        (f64::from(self.min_us) + (s * span).round()) as u16
    }

    /// The four pulses; `disarmed_us` on every output while disarmed.
    #[inline]
    pub fn to_pwm(&self, motor_rad_s: &[f64; 4], armed: bool) -> [u16; 4] {
        if armed {
            motor_rad_s.map(|w| self.pulse_us(w))
        } else {
            [self.disarmed_us; 4]
        }
    }

    /// Inverse of (5.5): the speed a pulse asks for, in [0, ϖ_max] (pulses
    /// below `min_us`, e.g. the disarmed pulse, stop the motor).
    #[inline]
    pub fn motor_speed_rad_s(&self, pulse_us: u16) -> f64 {
        let span = f64::from(self.max_us.saturating_sub(self.min_us));
        if span <= 0.0 {
            return 0.0;
        }
        let s = ((f64::from(pulse_us) - f64::from(self.min_us)) / span).clamp(0.0, 1.0);
        let e = self.thrust_expo;
        let speed = if e >= 1.0 {
            s
        } else {
            ((1.0 - e) * s + e * s * s).sqrt()
        };
        speed * self.motor_max_rad_s
    }

    pub fn from_pwm(&self, pulses_us: &[u16; 4]) -> [f64; 4] {
        pulses_us.map(|p| self.motor_speed_rad_s(p))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_config::Config;
    use proptest::prelude::*;

    fn map() -> (Vehicle, PwmMap) {
        let c = Config::default_config();
        let v = Vehicle::from_config(&c.vehicle);
        (v, PwmMap::new(&c.pwm, &v))
    }

    #[test]
    fn equation_5_5_at_its_ends_and_at_hover() {
        let (v, m) = map();
        assert_eq!(m.pulse_us(0.0), 971);
        assert_eq!(m.pulse_us(v.motor_max_rad_s), 2062);
        // hover ϖ = 563.2 rad/s → 971 + 563.2/1095.8 · 1091 ≈ 1531.7
        let h = v.hover_speed_rad_s();
        let expect = 971.0 + h / 1095.8 * 1091.0;
        assert_eq!(m.pulse_us(h), expect.round() as u16);
        assert_eq!(m.to_pwm(&[h; 4], false), [m.disarmed_us; 4]);
    }

    #[test]
    fn inverse_within_half_a_microsecond() {
        let (v, m) = map();
        for k in 0..=100 {
            let w = v.motor_max_rad_s * k as f64 / 100.0;
            let back = m.motor_speed_rad_s(m.pulse_us(w));
            let step = v.motor_max_rad_s / 1091.0;
            assert!((back - w).abs() <= 0.5 * step + 1e-9, "{w} → {back}");
        }
        assert_eq!(m.motor_speed_rad_s(900), 0.0);
        assert_eq!(m.motor_speed_rad_s(m.disarmed_us), 0.0);
        assert_eq!(m.motor_speed_rad_s(2200), v.motor_max_rad_s);
    }

    #[test]
    fn a_thrust_curve_below_one_follows_the_escs_thrust() {
        let (v, m) = map();
        // ArduPilot SITL's x model: e = 0.65; hover thrust 0.39 of the
        // maximum is a pulse fraction of 0.551 (its README: 1591 µs over
        // 1150–1950)
        let m = PwmMap {
            min_us: 1150,
            max_us: 1950,
            thrust_expo: 0.65,
            ..m
        };
        let w = 0.39f64.sqrt() * v.motor_max_rad_s;
        let p = m.pulse_us(w);
        assert!((i32::from(p) - 1591).abs() <= 1, "{p}");
        for k in 0..=50 {
            let w = v.motor_max_rad_s * k as f64 / 50.0;
            let back = m.motor_speed_rad_s(m.pulse_us(w));
            assert!((back - w).abs() < 0.01 * v.motor_max_rad_s, "{w} → {back}");
        }
        assert_eq!(m.pulse_us(0.0), 1150);
        assert_eq!(m.pulse_us(v.motor_max_rad_s), 1950);
    }

    proptest! {
        #[test]
        fn pulses_always_in_range(w in any::<[f64; 4]>(), armed in any::<bool>()) {
            let (_, m) = map();
            for p in m.to_pwm(&w, armed) {
                if armed {
                    prop_assert!((971..=2062).contains(&p));
                } else {
                    prop_assert_eq!(p, m.disarmed_us);
                }
            }
        }
    }
}
