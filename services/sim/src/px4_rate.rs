//! The simulated Pixhawk's own rate controller, PX4-like (`mc_rate_control`
//! with control allocation), for `actuator.backend = "px4_rates"`: the
//! companion sends body-rate setpoints and a normalised thrust
//! (SET_ATTITUDE_TARGET) and this closes the inner loop on the autopilot's
//! gyro.
//!
//! As PX4 v1.14 does it:
//! - `torque = P·e + I − D·dω/dt` per axis, e = ω_sp − ω; the derivative is
//!   taken on the measured rate (no kick from a setpoint step), low-passed
//!   at IMU_DGYRO_CUTOFF; the integral grows by `i_factor·I·e·dt` with
//!   `i_factor = max(0, 1 − (e/400°/s)²)`, is clamped to MC_xR_INT_LIM and
//!   frozen on the ground (PX4's "landed");
//! - the torque is normalised: with the Quad X allocation one unit of roll
//!   or pitch changes every motor's normalised thrust by ±1/√2, one unit of
//!   yaw by ±1 (PX4's pseudo-inverse normalisation), thrust 1 = all motors
//!   at full thrust;
//! - each motor's normalised thrust t becomes the output by the thrust model
//!   THR_MDL_FAC = f: `u = (−(1−f) + √((1−f)² + 4 f t)) / (2f)` (u = t for
//!   f = 0), and the output maps linearly onto [PWM_MIN, PWM_MAX].
//!
//! The allocation itself is the project's mixer (inverse of (3.4)–(3.7),
//! saturation handling included) on the physical torque and thrust that the
//! normalised values stand for.

use crate::SimParams;
use flight_core::control::{Mixer, PwmMap};
use flight_core::math::Vec3;
use flight_core::model::Vehicle;

/// PX4's i_factor scale: the integral slows for rate errors near 400 °/s.
const I_FACTOR_RATE_RAD_S: f64 = 400.0 * core::f64::consts::PI / 180.0;

/// What the normalised units of PX4's allocation mean for a vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormalisedUnits {
    /// N·m per unit of normalised roll, pitch, yaw torque.
    pub torque_nm: Vec3,
    /// N at normalised thrust 1 (every motor at full thrust).
    pub thrust_n: f64,
}

impl NormalisedUnits {
    /// Quad X with arm `d`: a unit of roll moves each motor's thrust by
    /// ±T_max/√2 at lever d/√2 → 4·(1/√2)·(d/√2)·T_max = 2 d T_max; yaw
    /// ±T_max per motor with torque κ/b per newton → 4 (κ/b) T_max.
    pub fn of(v: &Vehicle) -> Self {
        let t_max = v.b * v.motor_max_rad_s * v.motor_max_rad_s;
        let roll = 2.0 * v.d * t_max;
        Self {
            torque_nm: Vec3::new(roll, roll, 4.0 * v.kappa / v.b * t_max),
            thrust_n: 4.0 * t_max,
        }
    }
}

/// The setpoint of SET_ATTITUDE_TARGET with the attitude ignored.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RateSetpoint {
    pub rate_rad_s: [f64; 3],
    /// Collective thrust in [0, 1].
    pub thrust: f64,
}

/// PX4's multicopter rate controller parameters (MC_ROLLRATE_P … and
/// THR_MDL_FAC), the `[autopilot]` keys of the same names.
#[derive(Debug, Clone, Copy, PartialEq, serde::Deserialize)]
pub struct Px4RateGains {
    pub rate_p: [f64; 3],
    pub rate_i: [f64; 3],
    pub rate_d: [f64; 3],
    pub rate_int_lim: [f64; 3],
    pub rate_d_cutoff_hz: f64,
    pub thr_mdl_fac: f64,
}

pub struct Px4RateController {
    p: Vec3,
    i: Vec3,
    d: Vec3,
    int_lim: Vec3,
    d_time_constant_s: f64,
    thr_mdl_fac: f64,
    units: NormalisedUnits,
    mixer: Mixer,
    pwm: PwmMap,
    integral: Vec3,
    previous_rate: Option<Vec3>,
    angular_accel: Vec3,
}

impl Px4RateController {
    pub fn new<C: SimParams + ?Sized>(c: &C) -> Self {
        let v = Vehicle::from_config(c.vehicle());
        let a = c.px4_rate_gains();
        Self {
            p: Vec3::from(a.rate_p),
            i: Vec3::from(a.rate_i),
            d: Vec3::from(a.rate_d),
            int_lim: Vec3::from(a.rate_int_lim),
            d_time_constant_s: 1.0 / (core::f64::consts::TAU * a.rate_d_cutoff_hz),
            thr_mdl_fac: a.thr_mdl_fac,
            units: NormalisedUnits::of(&v),
            mixer: Mixer::new(&v, c.mixer()),
            pwm: PwmMap::new(c.pwm(), &v),
            integral: Vec3::zeros(),
            previous_rate: None,
            angular_accel: Vec3::zeros(),
        }
    }

    /// On arming and on entering OFFBOARD, as PX4 resets its integrators.
    pub fn reset(&mut self) {
        self.integral = Vec3::zeros();
        self.previous_rate = None;
        self.angular_accel = Vec3::zeros();
    }

    /// The normalised torque for a setpoint and the measured rate.
    pub fn torque(&mut self, sp: &RateSetpoint, rate: &Vec3, dt_s: f64, landed: bool) -> Vec3 {
        let sp_rate = Vec3::from(sp.rate_rad_s.map(|x| if x.is_finite() { x } else { 0.0 }));
        let e = sp_rate - rate;
        if let Some(prev) = self.previous_rate {
            if dt_s > 0.0 {
                let raw = (rate - prev) / dt_s;
                let a = 1.0 - (-dt_s / self.d_time_constant_s).exp();
                self.angular_accel += (raw - self.angular_accel) * a;
            }
        }
        self.previous_rate = Some(*rate);
        let torque =
            self.p.component_mul(&e) + self.integral - self.d.component_mul(&self.angular_accel);
        if !landed {
            for k in 0..3 {
                let f = (1.0 - (e[k] / I_FACTOR_RATE_RAD_S).powi(2)).max(0.0);
                let next = self.integral[k] + f * self.i[k] * e[k] * dt_s;
                if next.is_finite() {
                    self.integral[k] = next.clamp(-self.int_lim[k], self.int_lim[k]);
                }
            }
        }
        torque
    }

    /// One control cycle → the four outputs (µs), always in [PWM_MIN, PWM_MAX].
    pub fn step(&mut self, sp: &RateSetpoint, rate: &Vec3, dt_s: f64, landed: bool) -> [u16; 4] {
        let tn = self.torque(sp, rate, dt_s, landed);
        let torque_nm = tn.component_mul(&self.units.torque_nm);
        let thrust = if sp.thrust.is_finite() {
            sp.thrust.clamp(0.0, 1.0)
        } else {
            0.0
        };
        let mix = self
            .mixer
            .mix(&torque_nm, thrust * self.units.thrust_n, true);
        let w_max = self.pwm.motor_max_rad_s;
        mix.motor_rad_s.map(|w| {
            // The normalised thrust the allocation asks of this motor (b ϖ²
            // over b ϖ_max²)…
            let t = (w / w_max).powi(2);
            // …through PX4's thrust model to the output.
            let u = thrust_model(t, self.thr_mdl_fac);
            self.pwm.pulse_us(u * w_max)
        })
    }

    pub fn integral(&self) -> Vec3 {
        self.integral
    }
}

/// PX4's THR_MDL_FAC: normalised thrust `t` in [0, 1] → output in [0, 1].
pub fn thrust_model(t: f64, f: f64) -> f64 {
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    if f < 1e-6 {
        return t;
    }
    ((-(1.0 - f) + ((1.0 - f) * (1.0 - f) + 4.0 * f * t).sqrt()) / (2.0 * f)).clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_config::Config;

    #[test]
    fn units_of_this_vehicle() {
        let v = Vehicle::from_config(&Config::default_config().vehicle);
        let u = NormalisedUnits::of(&v);
        // T_max = b ϖ_max² ≈ 12.9 N per motor
        assert!((u.thrust_n / 4.0 - 12.92).abs() < 0.05, "{u:?}");
        assert!((u.torque_nm.x - 5.17).abs() < 0.02, "{u:?}");
        assert!((u.torque_nm.z - 0.80).abs() < 0.01, "{u:?}");
    }

    #[test]
    fn thrust_model_ends_and_the_quadratic_case() {
        for f in [0.0, 0.3, 1.0] {
            assert!(thrust_model(0.0, f).abs() < 1e-12);
            assert!((thrust_model(1.0, f) - 1.0).abs() < 1e-12);
        }
        assert!((thrust_model(0.25, 1.0) - 0.5).abs() < 1e-12);
        assert_eq!(thrust_model(f64::NAN, 1.0), 0.0);
    }

    #[test]
    fn hover_thrust_gives_the_hover_pulse_and_a_rate_error_the_right_torque() {
        let c = Config::default_config();
        let v = Vehicle::from_config(&c.vehicle);
        let mut rc = Px4RateController::new(&c);
        let hover = v.weight_n() / NormalisedUnits::of(&v).thrust_n;
        let sp = RateSetpoint {
            rate_rad_s: [0.0; 3],
            thrust: hover,
        };
        let pwm = rc.step(&sp, &Vec3::zeros(), 0.001, true);
        let expect = PwmMap::new(&c.pwm, &v).pulse_us(v.hover_speed_rad_s());
        for p in pwm {
            assert!((p as i32 - expect as i32).abs() <= 1, "{pwm:?} vs {expect}");
        }
        // roll right wanted: the left motors (2, 3) speed up, the right (1, 4) slow down
        let sp = RateSetpoint {
            rate_rad_s: [1.0, 0.0, 0.0],
            thrust: hover,
        };
        let pwm = rc.step(&sp, &Vec3::zeros(), 0.001, true);
        assert!(pwm[1] > pwm[0] && pwm[2] > pwm[3], "{pwm:?}");
        let w = PwmMap::new(&c.pwm, &v).from_pwm(&pwm).map(|w| w * w);
        let (tau, _) = v.allocation(&w);
        let want = c.autopilot.rate_p[0] * NormalisedUnits::of(&v).torque_nm.x;
        assert!((tau.x - want).abs() < 0.05 * want, "{tau:?} vs {want}");
    }

    #[test]
    fn the_integral_is_limited_and_frozen_on_the_ground() {
        let c = Config::default_config();
        let mut rc = Px4RateController::new(&c);
        let sp = RateSetpoint {
            rate_rad_s: [0.5, 0.0, 0.0],
            thrust: 0.3,
        };
        for _ in 0..1000 {
            rc.torque(&sp, &Vec3::zeros(), 0.01, true);
        }
        assert_eq!(rc.integral(), Vec3::zeros());
        for _ in 0..100_000 {
            rc.torque(&sp, &Vec3::zeros(), 0.01, false);
        }
        assert!((rc.integral().x - c.autopilot.rate_int_lim[0]).abs() < 1e-12);
    }
}
