//! The PID-like controller of Section 6.2: (6.13)
//! `τ = −α q̂_e − Γ1 ω − k1 ∫ω dt − k2 ∫q̂_e dt`, ω = ω_B − b̂, gains (6.14)
//! α = 4.5, Γ1 = 0.375 I, k1 = 0.6, k2 = 1.5.
//!
//! The thesis gives no anti-windup; here each integral is kept as its torque
//! contribution (`−k1 ∫ω`, `−k2 ∫q̂_e`), each axis clamped to
//! `controller.pid.integral_limit_nm`, and an axis stops integrating while
//! the torque on it is clamped and the new increment would push further
//! (all axes stop while the mixer saturated last cycle). Integration runs
//! only when the caller says so (armed and airborne) and is forward Euler:
//! the increment of this sample acts from the next one.
//!
//! Note on `−k1 ∫ω dt`: it integrates the rate, not a rate error, so it is a
//! spring towards the attitude at which the integrator started; the
//! `−k2 ∫q̂_e` term has to cancel it after a reference change, which makes
//! the last part of a step slow (time constant ≈ (α/2 + k1)/(k2/2) ≈ 3.8 s
//! for small angles). That is the law as printed.

use super::{attitude_error, check_input, clamp_axes, integrate_axis, ControlInput, ControlOutput};
use crate::config::PidConfig;
use crate::math::Vec3;

#[derive(Debug, Clone, PartialEq)]
pub struct PidLike {
    pub alpha: f64,
    pub gamma1: Vec3,
    pub k1: f64,
    pub k2: f64,
    pub integral_limit_nm: f64,
    pub torque_limit_nm: Vec3,
    /// `−k1 ∫ω dt`, N·m.
    rate_integral_nm: Vec3,
    /// `−k2 ∫q̂_e dt`, N·m.
    attitude_integral_nm: Vec3,
}

impl PidLike {
    pub fn new(c: &PidConfig, torque_limit_nm: [f64; 3]) -> Self {
        Self {
            alpha: c.alpha,
            gamma1: Vec3::from(c.gamma1),
            k1: c.k1,
            k2: c.k2,
            integral_limit_nm: c.integral_limit_nm,
            torque_limit_nm: Vec3::from(torque_limit_nm),
            rate_integral_nm: Vec3::zeros(),
            attitude_integral_nm: Vec3::zeros(),
        }
    }

    pub fn reset(&mut self) {
        self.rate_integral_nm = Vec3::zeros();
        self.attitude_integral_nm = Vec3::zeros();
    }

    /// Both integral contributions, N·m.
    pub fn integral_nm(&self) -> Vec3 {
        self.rate_integral_nm + self.attitude_integral_nm
    }

    #[inline]
    pub fn step(&mut self, input: &ControlInput) -> ControlOutput {
        let Some(i) = check_input(input) else {
            return ControlOutput::default();
        };
        let e = attitude_error(&i.q_desired, &i.q_hat).positive();
        let pd = -e.q * self.alpha - self.gamma1.component_mul(&i.rate);
        let u = pd + self.integral_nm();
        let (torque_nm, hit) = clamp_axes(&u, &self.torque_limit_nm);
        let integral_nm = self.integral_nm();

        let lim = self.integral_limit_nm;
        let mut limited = false;
        if input.integrate {
            if input.output_saturated_last_cycle {
                limited = true;
            } else {
                let d_rate = -i.rate * (self.k1 * i.dt);
                let d_att = -e.q * (self.k2 * i.dt);
                for a in 0..3 {
                    limited |=
                        integrate_axis(&mut self.rate_integral_nm[a], d_rate[a], hit[a], u[a], lim);
                    limited |= integrate_axis(
                        &mut self.attitude_integral_nm[a],
                        d_att[a],
                        hit[a],
                        u[a],
                        lim,
                    );
                }
            }
        }
        ControlOutput {
            torque_nm,
            integral_nm,
            integrator_limited: limited,
            torque_limited: hit.iter().any(|h| *h),
            valid: true,
            attitude_error: e,
            rate_setpoint_rad_s: Vec3::zeros(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Quat;
    use crate::test_config::Config;

    fn input(q_hat: Quat, rate: Vec3, integrate: bool) -> ControlInput {
        ControlInput {
            q_hat,
            rate_rad_s: rate,
            q_desired: Quat::IDENTITY,
            dt_s: 0.001,
            integrate,
            output_saturated_last_cycle: false,
        }
    }

    #[test]
    fn gains_6_14_and_the_integrals_of_6_13() {
        let c = Config::default_config().controller;
        let mut pid = PidLike::new(&c.pid, [10.0; 3]);
        assert_eq!((pid.alpha, pid.k1, pid.k2), (4.5, 0.6, 1.5));
        assert_eq!(pid.gamma1, Vec3::new(0.375, 0.375, 0.375));
        // constant small error and rate for 0.1 s: the integrals are exact sums
        let q = Quat::from_axis_angle(Vec3::new(0.0, 1.0, 0.0), 0.1);
        let w = Vec3::new(0.02, 0.0, -0.01);
        let mut out = ControlOutput::default();
        for _ in 0..100 {
            out = pid.step(&input(q, w, true));
        }
        let qe = q.q;
        // 99 increments are in the output of the 100th step (forward Euler)
        let expect_int = (-w * 0.6 - qe * 1.5) * (0.099);
        assert!((out.integral_nm - expect_int).norm() < 1e-12, "{out:?}");
        let expect = -qe * 4.5 - w * 0.375 + expect_int;
        assert!((out.torque_nm - expect).norm() < 1e-12);
    }

    #[test]
    fn integrators_hold_when_told_and_reset() {
        let c = Config::default_config().controller;
        let mut pid = PidLike::new(&c.pid, c.torque_limit_nm);
        let q = Quat::from_axis_angle(Vec3::x(), 0.1);
        for _ in 0..10 {
            pid.step(&input(q, Vec3::zeros(), false));
        }
        assert_eq!(pid.integral_nm(), Vec3::zeros());
        for _ in 0..10 {
            pid.step(&input(q, Vec3::zeros(), true));
        }
        let held = pid.integral_nm();
        assert!(held.x < 0.0);
        let mut i = input(q, Vec3::zeros(), true);
        i.output_saturated_last_cycle = true;
        let out = pid.step(&i);
        assert!(out.integrator_limited && pid.integral_nm() == held);
        pid.reset();
        assert_eq!(pid.integral_nm(), Vec3::zeros());
    }

    #[test]
    fn each_integral_is_clamped_to_its_limit() {
        let c = Config::default_config().controller;
        let mut pid = PidLike::new(&c.pid, [100.0; 3]);
        let q = Quat::from_axis_angle(Vec3::x(), 0.5);
        let mut out = ControlOutput::default();
        for _ in 0..20_000 {
            out = pid.step(&input(q, Vec3::new(1.0, 0.0, 0.0), true));
        }
        // both contributions at −limit on x
        assert!((out.integral_nm.x + 2.0 * c.pid.integral_limit_nm).abs() < 1e-12);
        assert!(out.integrator_limited);
    }
}
