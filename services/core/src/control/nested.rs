//! The nested PID-like controller of Section 6.3.
//!
//! Outer loop (6.19): `ω_d = −η̂_e K q̂_e − Γ ∫ η̂_e q̂_e dt`; inner loop (6.20):
//! `τ = K_p (ω_d − ω) + K_d d/dt(ω_d − ω)`, ω = ω_B − b̂, gains (6.21)
//! K = 18, Γ = 2.5, K_p = 0.2, K_d = 0.001. `η̂_e q̂_e` is the same for `Q̂_e`
//! and `−Q̂_e`, so no sign choice is needed.
//!
//! Beyond the thesis:
//! - K and Γ are diagonal with the yaw entries `yaw_scale` × k, γ (an
//!   autopilot's yaw rate loop is far slower than roll and pitch);
//! - the integral's contribution to ω_d is clamped per axis to
//!   `integral_limit_rad_s` and held while the torque saturates (per axis,
//!   when the increment pushes further), while ω_d is rate-limited, or while
//!   the mixer saturated last cycle; it runs only when the caller says so;
//! - ω_d is limited in norm to `rate_limit_rad_s` (keeps the rotation axis);
//! - the derivative is filtered (first order, `derivative_cutoff_hz`) and
//!   taken with the reference held: `e(k−1)` is recomputed from the previous
//!   Q̂ and ω with the *current* Q_d, so a step of Q_d (and the first sample,
//!   which has no previous one) does not kick. With Q_d constant — the
//!   assumption of Section 6.1 — this is exactly d/dt(ω_d − ω).

use super::{attitude_error, check_input, clamp_axes, integrate_axis, ControlInput, ControlOutput};
use crate::config::NestedConfig;
use crate::math::{Quat, Vec3};

/// What the derivative needs of the previous sample.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Previous {
    q_hat: Quat,
    rate: Vec3,
    integral_rad_s: Vec3,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Nested {
    pub k: f64,
    pub gamma: f64,
    pub kp: f64,
    pub kd: f64,
    /// Time constant of the derivative filter, 1/(2π f_c), s.
    pub derivative_time_constant_s: f64,
    pub integral_limit_rad_s: f64,
    pub rate_limit_rad_s: f64,
    /// The yaw entries of K and Γ over `k` and `gamma`.
    pub yaw_scale: f64,
    pub torque_limit_nm: Vec3,
    /// `−Γ ∫ η̂_e q̂_e dt`, rad/s.
    integral_rad_s: Vec3,
    derivative: Vec3,
    previous: Option<Previous>,
}

impl Nested {
    pub fn new(c: &NestedConfig, torque_limit_nm: [f64; 3]) -> Self {
        Self {
            k: c.k,
            gamma: c.gamma,
            kp: c.kp,
            kd: c.kd,
            derivative_time_constant_s: 1.0 / (core::f64::consts::TAU * c.derivative_cutoff_hz),
            integral_limit_rad_s: c.integral_limit_rad_s,
            rate_limit_rad_s: c.rate_limit_rad_s,
            yaw_scale: c.yaw_scale,
            torque_limit_nm: Vec3::from(torque_limit_nm),
            integral_rad_s: Vec3::zeros(),
            derivative: Vec3::zeros(),
            previous: None,
        }
    }

    pub fn reset(&mut self) {
        self.integral_rad_s = Vec3::zeros();
        self.derivative = Vec3::zeros();
        self.previous = None;
    }

    /// The integral of (6.19), rad/s.
    pub fn integral_rad_s(&self) -> Vec3 {
        self.integral_rad_s
    }

    /// (6.19) with the rate limit: ω_d, and whether the limit acted.
    #[inline]
    pub fn desired_rate(&self, q_desired: &Quat, q_hat: &Quat, integral: &Vec3) -> (Vec3, bool) {
        let e = attitude_error(q_desired, q_hat);
        let mut p = -e.q * (e.eta * self.k);
        p.z *= self.yaw_scale;
        let w = p + integral;
        let n = w.norm();
        if n > self.rate_limit_rad_s {
            (w * (self.rate_limit_rad_s / n), true)
        } else {
            (w, false)
        }
    }

    #[inline]
    pub fn step(&mut self, input: &ControlInput) -> ControlOutput {
        let Some(i) = check_input(input) else {
            // the next good sample restarts the derivative
            self.previous = None;
            return ControlOutput::default();
        };
        let e = attitude_error(&i.q_desired, &i.q_hat);
        let (w_d, rate_limited) = self.desired_rate(&i.q_desired, &i.q_hat, &self.integral_rad_s);
        let err = w_d - i.rate;
        let derivative = match self.previous.filter(|_| !i.long_gap) {
            Some(p) => {
                let (w_d_prev, _) = self.desired_rate(&i.q_desired, &p.q_hat, &p.integral_rad_s);
                let raw = (err - (w_d_prev - p.rate)) / i.dt;
                let a = 1.0 - (-i.dt / self.derivative_time_constant_s).exp();
                self.derivative += (raw - self.derivative) * a;
                self.derivative
            }
            None => {
                self.derivative = Vec3::zeros();
                self.derivative
            }
        };
        let u = err * self.kp + derivative * self.kd;
        let (torque_nm, hit) = clamp_axes(&u, &self.torque_limit_nm);
        let integral_nm = self.integral_rad_s * self.kp;
        self.previous = Some(Previous {
            q_hat: i.q_hat,
            rate: i.rate,
            integral_rad_s: self.integral_rad_s,
        });

        let mut limited = false;
        if input.integrate {
            if input.output_saturated_last_cycle || rate_limited {
                limited = true;
            } else {
                let mut d = -e.q * (e.eta * self.gamma * i.dt);
                d.z *= self.yaw_scale;
                for a in 0..3 {
                    limited |= integrate_axis(
                        &mut self.integral_rad_s[a],
                        d[a],
                        hit[a],
                        u[a],
                        self.integral_limit_rad_s,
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
            attitude_error: e.positive(),
            rate_setpoint_rad_s: w_d,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_config::Config;

    fn nested() -> Nested {
        let c = Config::default_config().controller;
        Nested::new(&c.nested, [100.0; 3])
    }

    fn input(q_hat: Quat, q_desired: Quat, rate: Vec3) -> ControlInput {
        ControlInput {
            q_hat,
            rate_rad_s: rate,
            q_desired,
            dt_s: 0.001,
            integrate: false,
            output_saturated_last_cycle: false,
        }
    }

    #[test]
    fn gains_6_21_and_the_laws_6_19_6_20_on_the_first_sample() {
        let mut n = nested();
        assert_eq!((n.k, n.gamma, n.kp, n.kd), (18.0, 2.5, 0.2, 0.001));
        let q = Quat::from_euler(0.1, 0.05, -0.1);
        let w = Vec3::new(0.2, -0.1, 0.05);
        let out = n.step(&input(q, Quat::IDENTITY, w));
        // first sample: no derivative, τ = K_p (−η K q − ω)
        let expect = (-q.q * (q.eta * 18.0) - w) * 0.2;
        assert!((out.torque_nm - expect).norm() < 1e-14, "{out:?}");
    }

    #[test]
    fn yaw_scale_scales_the_yaw_entries_of_k_and_gamma_only() {
        let q = Quat::from_euler(0.1, -0.05, 0.2);
        let one = nested().step(&input(q, Quat::IDENTITY, Vec3::zeros()));
        let mut n = nested();
        n.yaw_scale = 0.3;
        let mut i = input(q, Quat::IDENTITY, Vec3::zeros());
        i.integrate = true;
        let s = n.step(&i);
        let (a, b) = (one.rate_setpoint_rad_s, s.rate_setpoint_rad_s);
        assert_eq!((a.x, a.y), (b.x, b.y));
        assert!((b.z - 0.3 * a.z).abs() < 1e-15, "{a:?} {b:?}");
        let g = n.integral_rad_s();
        let e = attitude_error(&Quat::IDENTITY, &q);
        let d = -e.q * (e.eta * n.gamma * 0.001);
        assert!(
            (g.x - d.x).abs() < 1e-15 && (g.z - 0.3 * d.z).abs() < 1e-15,
            "{g:?}"
        );
    }

    #[test]
    fn sign_of_q_e_does_not_matter() {
        let q = Quat::from_euler(0.3, -0.2, 0.1);
        let neg = Quat {
            eta: -q.eta,
            q: -q.q,
        };
        let a = nested().step(&input(q, Quat::IDENTITY, Vec3::zeros()));
        let b = nested().step(&input(neg, Quat::IDENTITY, Vec3::zeros()));
        assert!((a.torque_nm - b.torque_nm).norm() < 1e-15);
    }

    #[test]
    fn no_derivative_kick_on_a_reference_step() {
        let mut n = nested();
        let w = Vec3::zeros();
        for _ in 0..10 {
            n.step(&input(Quat::IDENTITY, Quat::IDENTITY, w));
        }
        // 20° roll step of Q_d: the torque is the proportional part only
        let qd = Quat::from_euler(20f64.to_radians(), 0.0, 0.0);
        let out = n.step(&input(Quat::IDENTITY, qd, w));
        let e = qd.inverse();
        let p = (-e.q * (e.eta * 18.0)) * 0.2;
        assert!((out.torque_nm - p).norm() < 1e-12, "{out:?} vs {p:?}");
    }

    #[test]
    fn filtered_derivative_of_a_rate_ramp() {
        // ω ramps at 10 rad/s² about x: d/dt(ω_d − ω) → −10 (the attitude is
        // held fixed here, so ω_d is constant); the first-order filter gets
        // there with its time constant.
        let mut n = nested();
        let kd_term = |out: &ControlOutput, w: f64| (out.torque_nm.x - 0.2 * (-w)) / 0.001;
        let mut last = 0.0;
        let mut hist = vec![];
        for k in 0..200 {
            let w = 10.0 * k as f64 * 0.001;
            let out = n.step(&input(
                Quat::IDENTITY,
                Quat::IDENTITY,
                Vec3::new(w, 0.0, 0.0),
            ));
            last = kd_term(&out, w);
            hist.push(last);
        }
        assert!(hist[0].abs() < 1e-9, "first sample kicked: {}", hist[0]);
        assert!((last + 10.0).abs() < 1e-6, "{last}");
        // after one time constant (≈ 4 ms at 40 Hz) about 63 %
        let tc = (n.derivative_time_constant_s / 0.001).round() as usize;
        assert!(
            (hist[tc + 1] / -10.0 - 0.63).abs() < 0.1,
            "{}",
            hist[tc + 1]
        );
    }

    #[test]
    fn rate_limit_keeps_the_axis() {
        let mut n = nested();
        let q = Quat::from_axis_angle(Vec3::new(1.0, 2.0, 0.0), 1.6);
        let (w, limited) = n.desired_rate(&Quat::IDENTITY, &q, &Vec3::zeros());
        assert!(limited && (w.norm() - n.rate_limit_rad_s).abs() < 1e-12);
        assert!(
            w.normalize()
                .cross(&Vec3::new(1.0, 2.0, 0.0).normalize())
                .norm()
                < 1e-12
        );
        // while the rate limit acts the integral holds
        let mut i = input(q, Quat::IDENTITY, Vec3::zeros());
        i.integrate = true;
        let out = n.step(&i);
        assert!(out.integrator_limited && n.integral_rad_s() == Vec3::zeros());
    }
}
