//! The nonlinear attitude observer (4.1)–(4.8) in quaternion form: the
//! thesis's equations, one step at a time. [`super::estimator`] feeds it
//! prefiltered samples with the robustness extensions around it.
//!
//! ## Discretisation (any dt)
//! Each step evaluates the innovations (4.5)/(4.6) at the state at the start
//! of the step, then
//! - `Q̂ ← Q̂ ⊙ exp(½ Ω̂ dt)` with [`Quat::integrate_body_rate`]: exact for
//!   Ω̂ constant over the step, renormalised;
//! - `b̂ ← b̂ + dt σ_b` (explicit Euler, like the quaternion: both use the
//!   same σ evaluated at the start of the step), then the desaturation
//!   `−k_b (b̂ − sat_Δ(b̂))` of (4.8) by backward Euler on ‖b̂‖:
//!   `‖b̂‖ ← (‖b̂‖ + k_b dt Δ)/(1 + k_b dt)` when ‖b̂‖ > Δ. That is stable and
//!   never overshoots below Δ whatever k_b·dt, and needs no exponential.
//!
//! All gains are continuous-time (1/s), so the behaviour does not depend on
//! the sample rate.
//!
//! ## ±Q
//! `Q̂` and `−Q̂` are the same attitude (Section 2.3). The observer works on
//! the rotation only (û_B, v̂_B are `R̂ᵀ u_I`, `R̂ᵀ v_I`), so the sign never
//! matters inside it and it carries whichever sign the integration gives;
//! [`Estimate::q`] is returned with η ≥ 0 ([`Quat::positive`]) so consumers
//! see one representative and outputs do not flip between samples.
//!

use crate::math::{proj_orthogonal, Quat, Vec3};

pub(crate) const E3: Vec3 = Vec3::new(0.0, 0.0, 1.0);

/// Why an observer cannot be built from its settings.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ObserverError {
    #[error("observer.{0}: {1}")]
    Setting(&'static str, String),
}

/// The gains of (4.3)–(4.8); the thesis values are (4.18).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    pub k1: f64,
    pub k2: f64,
    pub k3: f64,
    pub k4: f64,
    pub kb: f64,
    /// Δ of sat_Δ (4.4), rad/s.
    pub delta: f64,
}

impl Gains {
    /// (4.18)
    pub const THESIS: Gains = Gains {
        k1: 0.8,
        k2: 0.3,
        k3: 0.025,
        k4: 0.01,
        kb: 30.0,
        delta: 0.1,
    };

    pub(crate) fn check(&self) -> Result<(), ObserverError> {
        for (name, v) in [
            ("k1", self.k1),
            ("k2", self.k2),
            ("k3", self.k3),
            ("k4", self.k4),
            ("kb", self.kb),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ObserverError::Setting(name, format!("{v} must be ≥ 0")));
            }
        }
        if !(self.delta.is_finite() && self.delta > 0.0) {
            return Err(ObserverError::Setting(
                "delta",
                format!("{} must be > 0", self.delta),
            ));
        }
        Ok(())
    }
}

/// `sat_Δ(x) = x min(1, Δ/‖x‖)` of (4.4).
#[inline]
pub fn sat(x: &Vec3, delta: f64) -> Vec3 {
    let n = x.norm();
    if n > delta {
        x * (delta / n)
    } else {
        *x
    }
}

/// The correction terms of one step: σ_R (4.5) and σ_b (4.6).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Corrections {
    pub sigma_r: Vec3,
    pub sigma_b: Vec3,
    /// The u (gravity) terms were applied.
    pub used_u: bool,
    /// The v (magnetic) terms were applied.
    pub used_v: bool,
}

/// The observer of (4.3)–(4.8): state Q̂, b̂ and the reference vectors (4.1).
#[derive(Debug, Clone, Copy)]
pub struct Observer {
    pub(crate) gains: Gains,
    /// v_I = π_{u_I} m_I / ‖π_{u_I} m_I‖ of (4.1).
    pub(crate) v_i: Vec3,
    pub(crate) q: Quat,
    pub(crate) b: Vec3,
}

impl Observer {
    /// An observer at Q̂ = Q_I, b̂ = 0 for the earth field `m_i` (NED, any
    /// unit; it must not be vertical).
    pub fn new(gains: Gains, m_i: &Vec3) -> Result<Self, ObserverError> {
        gains.check()?;
        let p = proj_orthogonal(&E3, m_i);
        let n = p.norm();
        if !(m_i.iter().all(|x| x.is_finite()) && n > 1e-9 * m_i.norm() && n > 0.0) {
            return Err(ObserverError::Setting(
                "mag_ref",
                "needs a finite field with a horizontal component".into(),
            ));
        }
        Ok(Self {
            gains,
            v_i: p / n,
            q: Quat::IDENTITY,
            b: Vec3::zeros(),
        })
    }

    pub fn gains(&self) -> &Gains {
        &self.gains
    }

    /// v_I of (4.1).
    pub fn v_i(&self) -> &Vec3 {
        &self.v_i
    }

    pub fn q(&self) -> &Quat {
        &self.q
    }

    pub fn bias(&self) -> &Vec3 {
        &self.b
    }

    /// Restarts from `q0`, `b0` (b0 is saturated to Δ: (4.4) needs ‖b̂(0)‖ < Δ).
    pub fn reset(&mut self, q0: &Quat, b0: &Vec3) {
        self.q = if q0.is_finite() {
            q0.normalized()
        } else {
            Quat::IDENTITY
        };
        self.b = if b0.iter().all(|x| x.is_finite()) {
            sat(b0, self.gains.delta)
        } else {
            Vec3::zeros()
        };
    }

    /// σ_R (4.5) and σ_b (4.6) for the measured `u_b = −a_B/g` and the
    /// magnetometer `m_b` (either may be missing), with the gravity terms
    /// (k1, k3) scaled by `w_u` and the magnetic ones (k2, k4) by `w_v`
    /// (1, 1 = the thesis).
    ///
    /// `v_B = π_{u_B} m_B/‖·‖` (4.1); without an accelerometer the field is
    /// projected on the plane orthogonal to û_B instead.
    #[inline]
    pub fn corrections(
        &self,
        u_b: Option<&Vec3>,
        m_b: Option<&Vec3>,
        w_u: f64,
        w_v: f64,
    ) -> Corrections {
        self.corrections_with(u_b, m_b, w_u, w_v, false)
    }

    /// [`corrections`](Self::corrections); with `yaw_only` the field is
    /// projected on the estimated vertical û_B (4.2) instead of the measured
    /// u_B, and the k4 bias term acts about û_B only, so an accelerometer
    /// error (a manoeuvre) cannot turn into a heading error, and the
    /// magnetometer cannot move the tilt or the tilt-axis biases.
    #[inline]
    pub fn corrections_with(
        &self,
        u_b: Option<&Vec3>,
        m_b: Option<&Vec3>,
        w_u: f64,
        w_v: f64,
        yaw_only: bool,
    ) -> Corrections {
        let g = &self.gains;
        // (4.2)
        let u_hat = self.q.rotate_inverse(&E3);
        let mut c = Corrections {
            sigma_r: Vec3::zeros(),
            sigma_b: Vec3::zeros(),
            used_u: false,
            used_v: false,
        };
        if let Some(u) = u_b.filter(|_| w_u > 0.0) {
            let e = u.cross(&u_hat);
            c.sigma_r += e * (g.k1 * w_u);
            c.sigma_b -= e * (g.k3 * w_u);
            c.used_u = true;
        }
        if let Some(m) = m_b.filter(|_| w_v > 0.0) {
            let axis = if yaw_only {
                &u_hat
            } else {
                u_b.unwrap_or(&u_hat)
            };
            let p = proj_orthogonal(axis, m);
            let n = p.norm();
            // a field (nearly) along gravity has no heading information
            if n > 1e-6 * axis.norm_squared() * m.norm() && n > 0.0 {
                let v_b = p / n;
                let v_hat = self.q.rotate_inverse(&self.v_i);
                let e = v_b.cross(&v_hat);
                // û_B û_Bᵀ (v_B × v̂_B): the yaw correction acts about û_B only
                c.sigma_r += u_hat * (g.k2 * w_v * u_hat.dot(&e));
                if yaw_only {
                    c.sigma_b -= u_hat * (g.k4 * w_v * u_hat.dot(&e));
                } else {
                    c.sigma_b -= e * (g.k4 * w_v);
                }
                c.used_v = true;
            }
        }
        c
    }

    /// One step of (4.7)/(4.8) with the gyro `omega_b` and the corrections
    /// `c` over `dt` seconds (scheme in the module doc). Returns ω_B − b̂
    /// with the b̂ used in the step.
    #[inline]
    pub fn step(&mut self, omega_b: &Vec3, c: &Corrections, dt: f64) -> Vec3 {
        let rate = omega_b - self.b;
        // Ω̂ = ω_B − b̂ + σ_R, (4.7)
        let omega_hat = rate + c.sigma_r;
        self.q = self.q.integrate_body_rate(&omega_hat, dt);
        // (4.8): σ_b explicitly, the desaturation implicitly
        self.b += c.sigma_b * dt;
        self.desaturate(dt);
        rate
    }

    /// `ḃ = −k_b (b̂ − sat_Δ(b̂))` over dt, backward Euler on the norm.
    #[inline]
    fn desaturate(&mut self, dt: f64) {
        let (kb, delta) = (self.gains.kb, self.gains.delta);
        let n = self.b.norm();
        if n > delta {
            let kdt = kb * dt;
            let n_new = (n + kdt * delta) / (1.0 + kdt);
            self.b *= n_new / n;
        }
    }

    /// ‖b̂‖ has reached Δ (within a part in 10⁶).
    pub fn bias_saturated(&self) -> bool {
        self.b.norm() >= self.gains.delta * (1.0 - 1e-6)
    }

    /// Adds `db` to b̂ (then saturates like (4.8) would over `dt`).
    #[inline]
    pub(crate) fn nudge_bias(&mut self, db: &Vec3, dt: f64) {
        self.b += db;
        self.desaturate(dt);
    }
}
