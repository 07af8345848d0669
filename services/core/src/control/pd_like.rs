//! The PD-like controller of Section 6.1: (6.10)
//! `τ = −α q̂_e − Γ1 (ω_B − b̂)` with the gains (6.11) α = 4.5,
//! Γ1 = diag(0.375, 0.375, 0.375). No state: Theorem 6.1's Lyapunov function
//! (6.8) decreases along the closed loop (tested in `closed_loop_tests`).

use super::{attitude_error, check_input, clamp_axes, ControlInput, ControlOutput};
use crate::config::PdConfig;
use crate::math::Vec3;

#[derive(Debug, Clone, PartialEq)]
pub struct PdLike {
    pub alpha: f64,
    /// diag(Γ1)
    pub gamma1: Vec3,
    pub torque_limit_nm: Vec3,
}

impl PdLike {
    pub fn new(c: &PdConfig, torque_limit_nm: [f64; 3]) -> Self {
        Self {
            alpha: c.alpha,
            gamma1: Vec3::from(c.gamma1),
            torque_limit_nm: Vec3::from(torque_limit_nm),
        }
    }

    /// (6.10) before the torque limit: `−α q̂_e − Γ1 ω`.
    #[inline]
    pub fn law(&self, q_e: &Vec3, rate_rad_s: &Vec3) -> Vec3 {
        -q_e * self.alpha - self.gamma1.component_mul(rate_rad_s)
    }

    #[inline]
    pub fn step(&mut self, input: &ControlInput) -> ControlOutput {
        let Some(i) = check_input(input) else {
            return ControlOutput::default();
        };
        let e = attitude_error(&i.q_desired, &i.q_hat).positive();
        let (torque_nm, hit) = clamp_axes(&self.law(&e.q, &i.rate), &self.torque_limit_nm);
        ControlOutput {
            torque_nm,
            integral_nm: Vec3::zeros(),
            integrator_limited: false,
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
    use crate::control::ControlInput;
    use crate::math::Quat;
    use crate::test_config::Config;

    #[test]
    fn gains_6_11_and_the_law_6_10() {
        let c = Config::thesis_config().controller;
        let mut pd = PdLike::new(&c.pd, [10.0; 3]);
        assert_eq!((pd.alpha, pd.gamma1), (4.5, Vec3::new(0.375, 0.375, 0.375)));
        let q_hat = Quat::from_euler(0.1, -0.2, 0.3);
        let q_d = Quat::from_euler(0.0, 0.05, -0.1);
        let w = Vec3::new(0.5, -1.0, 0.25);
        let out = pd.step(&ControlInput {
            q_hat,
            rate_rad_s: w,
            q_desired: q_d,
            dt_s: 0.001,
            integrate: true,
            output_saturated_last_cycle: false,
        });
        let qe = q_d.inverse().mul(&q_hat).positive().q;
        let expect = -qe * 4.5 - w * 0.375;
        assert!((out.torque_nm - expect).norm() < 1e-14, "{out:?}");
        assert!(out.valid && !out.torque_limited && out.integral_nm == Vec3::zeros());
    }
}
