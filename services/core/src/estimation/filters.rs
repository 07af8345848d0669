//! The discrete low-pass prefilters of Section 4.3 (40 Hz on the
//! accelerometer, 10 Hz on the magnetometer).
//!
//! The thesis does not say which filter; this is a first-order low-pass
//! `τ ẏ = x − y`, `τ = 1/(2π f_c)`, discretised exactly for an input held
//! over the step (zero-order hold): `y ← y + α (x − y)`, `α = 1 − e^{−dt/τ}`.
//! That makes it correct for any and for varying dt: two steps of dt with
//! the same input equal one step of 2 dt, and the cutoff does not move with
//! the sample rate. α is cached per dt (replays jitter only in the last
//! bits), so the exponential is evaluated only when dt really changes.
//!
//! [`BodyTurn`] lets a filter's state turn with the body between samples
//! (the gyro-frame prefilter of `Robustness::prefilter_in_gyro_frame`).

use crate::math::Vec3;

/// The change of body-frame coordinates of a fixed vector when the body
/// turns by the rotation vector φ (rad, body frame) over one step:
/// `v ← exp(−φ×) v = v − (sin φ/φ) φ×v + ((1 − cos φ)/φ²) φ×(φ×v)`.
/// The two coefficients are series in φ² to the φ⁴ term (error below 10⁻⁹
/// for φ < 0.1 rad per step), so a step needs no trigonometry; beyond
/// 1 rad per step the exact functions are used.
#[derive(Debug, Clone, Copy)]
pub struct BodyTurn {
    phi: Vec3,
    sin_c: f64,
    cos_c: f64,
}

impl BodyTurn {
    #[inline]
    pub fn new(phi: &Vec3) -> Self {
        let t = phi.norm_squared();
        let (sin_c, cos_c) = if t < 1.0 {
            (
                1.0 - t / 6.0 * (1.0 - t / 20.0),
                0.5 - t / 24.0 * (1.0 - t / 30.0),
            )
        } else {
            let a = t.sqrt();
            (a.sin() / a, (1.0 - a.cos()) / t)
        };
        Self {
            phi: *phi,
            sin_c,
            cos_c,
        }
    }

    /// `v` in the turned body frame.
    #[inline]
    pub fn apply(&self, v: &Vec3) -> Vec3 {
        let c = self.phi.cross(v);
        v - c * self.sin_c + self.phi.cross(&c) * self.cos_c
    }
}

/// First-order low-pass on a 3-vector, stepped with the sample's own dt.
#[derive(Debug, Clone, Copy)]
pub struct LowPass3 {
    tau_s: f64,
    y: Vec3,
    started: bool,
    cached_dt_s: f64,
    cached_alpha: f64,
}

impl LowPass3 {
    /// A filter with cutoff `cutoff_hz` (> 0, finite; a non-positive or
    /// non-finite cutoff gives a pass-through filter).
    pub fn new(cutoff_hz: f64) -> Self {
        let tau_s = if cutoff_hz.is_finite() && cutoff_hz > 0.0 {
            1.0 / (core::f64::consts::TAU * cutoff_hz)
        } else {
            0.0
        };
        Self {
            tau_s,
            y: Vec3::zeros(),
            started: false,
            cached_dt_s: f64::NAN,
            cached_alpha: 1.0,
        }
    }

    /// Forgets the state: the next sample is taken as is.
    pub fn reset(&mut self) {
        self.started = false;
        self.y = Vec3::zeros();
    }

    /// True once a sample went in since construction or [`reset`](Self::reset).
    pub fn started(&self) -> bool {
        self.started
    }

    /// The filtered value (zero before the first sample).
    pub fn value(&self) -> Vec3 {
        self.y
    }

    /// Re-expresses the state in the body frame after the turn `t` (the
    /// state then stands still in the frame the gyro integrates, so rotation
    /// causes no filter lag).
    #[inline]
    pub fn turn(&mut self, t: &BodyTurn) {
        if self.started {
            self.y = t.apply(&self.y);
        }
    }

    /// `α = 1 − e^{−dt/τ}` (ZOH discretisation), cached while dt stays put.
    #[inline]
    fn alpha(&mut self, dt_s: f64) -> f64 {
        if self.tau_s == 0.0 {
            return 1.0;
        }
        if (dt_s - self.cached_dt_s).abs() > 1e-9 * self.cached_dt_s.abs() + 1e-15
            || self.cached_dt_s.is_nan()
        {
            self.cached_dt_s = dt_s;
            self.cached_alpha = -(-dt_s / self.tau_s).exp_m1();
        }
        self.cached_alpha
    }

    /// Feeds `x`, held over the past `dt_s` seconds. The first sample
    /// initialises the state (no start-up transient from zero). A
    /// non-finite `x` or dt is ignored (the state stays as it was).
    #[inline]
    pub fn update(&mut self, x: &Vec3, dt_s: f64) -> Vec3 {
        if !(x.iter().all(|v| v.is_finite()) && dt_s.is_finite() && dt_s >= 0.0) {
            return self.y;
        }
        if !self.started {
            self.y = *x;
            self.started = true;
        } else {
            let a = self.alpha(dt_s);
            self.y += (x - self.y) * a;
        }
        self.y
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_response_follows_the_continuous_filter_at_any_rate() {
        // τ ẏ = x − y with a unit step: y(t) = 1 − e^{−t/τ}, whatever dt.
        for dt in [1e-3, 3.5e-3, 5e-3, 0.02] {
            let mut f = LowPass3::new(10.0);
            f.update(&Vec3::zeros(), dt);
            let mut t = 0.0;
            let tau = 1.0 / (core::f64::consts::TAU * 10.0);
            while t < 0.1 - 1e-12 {
                let y = f.update(&Vec3::new(1.0, 2.0, -1.0), dt);
                t += dt;
                let expect = 1.0 - (-t / tau).exp();
                assert!((y.x - expect).abs() < 1e-12, "dt {dt} t {t}");
                assert!((y.y - 2.0 * expect).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn varying_dt_equals_one_long_step() {
        let mut a = LowPass3::new(40.0);
        let mut b = LowPass3::new(40.0);
        a.update(&Vec3::zeros(), 0.001);
        b.update(&Vec3::zeros(), 0.001);
        let x = Vec3::new(1.0, -1.0, 0.5);
        for dt in [0.001, 0.0007, 0.0023, 0.001] {
            a.update(&x, dt);
        }
        b.update(&x, 0.005);
        assert!((a.value() - b.value()).norm() < 1e-12);
    }

    #[test]
    fn cutoff_is_the_minus_3_db_point() {
        // Sine at f_c through the filter at 1 kHz: amplitude 1/√2.
        let fc = 40.0;
        let dt = 1e-3;
        let mut f = LowPass3::new(fc);
        let mut peak: f64 = 0.0;
        for k in 0..4000 {
            let t = k as f64 * dt;
            let x = (core::f64::consts::TAU * fc * t).sin();
            let y = f.update(&Vec3::new(x, 0.0, 0.0), dt);
            if t > 2.0 {
                peak = peak.max(y.x.abs());
            }
        }
        // ZOH adds a little phase but the gain at f_c is ≈ 1/√2 for dt ≪ τ.
        assert!((peak - 0.5f64.sqrt()).abs() < 0.03, "{peak}");
    }

    #[test]
    fn body_turn_matches_the_quaternion_rotation() {
        use crate::math::Quat;
        let v = Vec3::new(0.3, -1.2, 0.8);
        for phi in [
            Vec3::new(1e-4, -2e-4, 3e-4),
            Vec3::new(0.05, -0.02, 0.01),
            Vec3::new(0.3, 0.5, -0.4),
            Vec3::new(1.5, 0.0, -1.0),
        ] {
            let q = Quat::from_axis_angle(phi, phi.norm());
            let exact = q.rotate_inverse(&v);
            let got = BodyTurn::new(&phi).apply(&v);
            // series: φ⁶/5040 of ‖v‖ is left; exact functions beyond 1 rad
            let tol = match phi.norm() {
                n if n < 0.1 => 1e-10,
                n if n < 1.0 => 3e-5,
                _ => 1e-12,
            };
            assert!(
                (got - exact).norm() < tol,
                "{phi:?}: {}",
                (got - exact).norm()
            );
        }
        // a filter turned with the body keeps a fixed vector fixed
        let mut f = LowPass3::new(0.1);
        let w = Vec3::new(0.0, 0.0, 3.0);
        let mut q = Quat::IDENTITY;
        let g = Vec3::new(1.0, 0.0, 0.0);
        f.update(&g, 1e-3);
        for _ in 0..2000 {
            q = q.integrate_body_rate(&w, 1e-3);
            f.turn(&BodyTurn::new(&(w * 1e-3)));
            f.update(&q.rotate_inverse(&g), 1e-3);
        }
        assert!((f.value() - q.rotate_inverse(&g)).norm() < 1e-9);
    }

    #[test]
    fn non_finite_input_is_ignored() {
        let mut f = LowPass3::new(10.0);
        f.update(&Vec3::new(1.0, 1.0, 1.0), 0.001);
        let y = f.update(&Vec3::new(f64::NAN, 0.0, 0.0), 0.001);
        assert_eq!(y, Vec3::new(1.0, 1.0, 1.0));
        let y = f.update(&Vec3::new(0.0, 0.0, 0.0), f64::NAN);
        assert_eq!(y, Vec3::new(1.0, 1.0, 1.0));
        assert!(f.started());
        f.reset();
        assert!(!f.started());
    }
}
