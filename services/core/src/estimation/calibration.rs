//! Sensor calibration of Section 4.2: gyro and accelerometer biases from a
//! rest period, the magnetometer model (4.11) fitted by least squares
//! (4.13)–(4.15), and its correction (4.17) as ingest applies it.
//!
//! ## Magnetometer fit
//! (4.12) says `‖D⁻¹(m_B − b_m)‖ = ‖m_I‖`, i.e. `(m − b)ᵀ A (m − b) = F²`
//! with `A = D⁻ᵀD⁻¹`, `F = ‖m_I‖`. Expanded, that is the conic (4.13)
//! `mᵀ M m + lᵀ m = 1` with nine unknowns C₁…C₉ (C₁₀ = 1), solved in the
//! least-squares sense (4.15) with W = 1. The samples are first centred on
//! their mean and scaled to unit size, so the normal equations stay well
//! conditioned whatever the unit. Back from the conic:
//! - centre `b_m = −½ M⁻¹ l`;
//! - `A = M F² / (1 + b_mᵀ M b_m)`;
//! - `D⁻¹ = L` from `A = Lᵀ L` with L lower triangular (a Cholesky
//!   factorisation of A with the axis order reversed), so `D = L⁻¹` is
//!   lower triangular like the matrix under (4.11), with a positive diagonal;
//! - ε, δ from D's rows: row 1 is `ε_x [1, 0, 0]`, row 2 `ε_y [sin δ_x,
//!   cos δ_x, 0]`, row 3 `ε_z [sin δ_y cos δ_z, sin δ_z, cos δ_y cos δ_z]`:
//!   each ε is its row's norm.

use nalgebra::{SMatrix, SVector};

use crate::config::CalibrationConfig;
use crate::math::{Mat3, Vec3};

/// At least this many magnetometer samples (Section 4.2: "at least 1000").
pub const MIN_MAG_SAMPLES: usize = 1000;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibrationError {
    #[error("{got} samples: at least {need} are needed")]
    TooFewSamples { got: usize, need: usize },
    #[error("sample {index} is not finite")]
    NotFinite { index: usize },
    #[error("the field norm ‖m_I‖ must be finite and > 0, got {0}")]
    BadFieldNorm(f64),
    #[error(
        "the samples span too little of the sphere (spread ratio {ratio:.2e}): \
         rotate the vehicle about all three axes, not in one plane"
    )]
    Planar { ratio: f64 },
    #[error("the least-squares problem (4.15) is singular (condition {0:.2e}): the samples do not determine an ellipsoid")]
    Singular(f64),
    #[error("the fitted quadric is not an ellipsoid: the samples do not fit the model (4.11)")]
    NotEllipsoid,
    #[error("calibration.{key}: {message}")]
    Parameter { key: &'static str, message: String },
}

/// D of (4.11) from the scale errors ε and misalignment angles δ (rad).
pub fn distortion_matrix(scale: &[f64; 3], misalignment_rad: &[f64; 3]) -> Mat3 {
    let [ex, ey, ez] = *scale;
    let [dx, dy, dz] = *misalignment_rad;
    Mat3::new(
        ex,
        0.0,
        0.0,
        ey * dx.sin(),
        ey * dx.cos(),
        0.0,
        ez * dy.sin() * dz.cos(),
        ez * dz.sin(),
        ez * dy.cos() * dz.cos(),
    )
}

/// ε and δ of a lower-triangular D shaped like (4.11) (inverse of
/// [`distortion_matrix`] for |δ| < π/2).
pub fn distortion_parameters(d: &Mat3) -> ([f64; 3], [f64; 3]) {
    let ex = d[(0, 0)];
    let ey = d[(1, 0)].hypot(d[(1, 1)]);
    let ez = d.row(2).norm();
    let dx = d[(1, 0)].atan2(d[(1, 1)]);
    let dz = (d[(2, 1)] / ez).clamp(-1.0, 1.0).asin();
    let dy = d[(2, 0)].atan2(d[(2, 2)]);
    ([ex, ey, ez], [dx, dy, dz])
}

/// The fitted magnetometer model (4.11), in the (4.16) form.
#[derive(Debug, Clone, PartialEq)]
pub struct MagCalibration {
    /// D of (4.11).
    pub distortion: Mat3,
    /// b_m = ϱ of (4.11).
    pub offset: Vec3,
    /// ε of (4.16).
    pub scale: [f64; 3],
    /// δ of (4.16), rad.
    pub misalignment_rad: [f64; 3],
    /// RMS of `‖D⁻¹(m_B − b_m)‖/‖m_I‖ − 1` over the samples.
    pub residual_rms: f64,
    pub samples: usize,
}

impl MagCalibration {
    /// The correction (4.17) for this model.
    pub fn correction(&self) -> Result<MagCorrection, CalibrationError> {
        MagCorrection::new(&self.scale, &self.misalignment_rad, &self.offset.into())
    }

    /// The `[calibration]` keys ingest reads.
    pub fn toml_snippet(&self) -> String {
        let f = |a: &[f64; 3]| format!("[{:.6}, {:.6}, {:.6}]", a[0], a[1], a[2]);
        format!(
            "[calibration]\nmag_scale = {}\nmag_misalignment_rad = {}\nmag_offset = {}\n",
            f(&self.scale),
            f(&self.misalignment_rad),
            f(&self.offset.into())
        )
    }
}

/// Fits (4.11) to `samples` (m_B, any unit) for a field of norm
/// `field_norm` = ‖m_I‖ in the same unit: (4.13)–(4.15), then D, b_m, ε, δ
/// as the module doc describes.
pub fn fit_magnetometer(
    samples: &[Vec3],
    field_norm: f64,
) -> Result<MagCalibration, CalibrationError> {
    if samples.len() < MIN_MAG_SAMPLES {
        return Err(CalibrationError::TooFewSamples {
            got: samples.len(),
            need: MIN_MAG_SAMPLES,
        });
    }
    if let Some(index) = samples
        .iter()
        .position(|m| !m.iter().all(|x| x.is_finite()))
    {
        return Err(CalibrationError::NotFinite { index });
    }
    if !(field_norm.is_finite() && field_norm > 0.0) {
        return Err(CalibrationError::BadFieldNorm(field_norm));
    }
    let n = samples.len() as f64;
    let mean = samples.iter().sum::<Vec3>() / n;
    let cov = samples
        .iter()
        .map(|m| (m - mean) * (m - mean).transpose())
        .sum::<Mat3>()
        / n;
    let eig = cov.symmetric_eigenvalues();
    let (lo, hi) = (eig.min(), eig.max());
    let ratio = if hi > 0.0 { lo / hi } else { 0.0 };
    // a sphere's points have equal spread on every axis (ratio 1; with the
    // (4.16) distortion ≈ 0.6); a single-axis rotation gives ≈ 0
    if ratio < 0.01 {
        return Err(CalibrationError::Planar { ratio });
    }
    let scale = hi.sqrt();

    // (4.14): rows [x², xy, xz, y², yz, z², x, y, z] of the scaled samples
    let mut xtx = SMatrix::<f64, 9, 9>::zeros();
    let mut xtw = SVector::<f64, 9>::zeros();
    for m in samples {
        let p = (m - mean) / scale;
        let row = SVector::<f64, 9>::from([
            p.x * p.x,
            p.x * p.y,
            p.x * p.z,
            p.y * p.y,
            p.y * p.z,
            p.z * p.z,
            p.x,
            p.y,
            p.z,
        ]);
        xtx += row * row.transpose();
        xtw += row;
    }
    let e = xtx.symmetric_eigenvalues();
    let cond = e.min() / e.max();
    if cond.is_nan() || cond <= 1e-12 {
        return Err(CalibrationError::Singular(cond));
    }
    // (4.15)
    let c = xtx
        .cholesky()
        .ok_or(CalibrationError::Singular(cond))?
        .solve(&xtw);
    let m_conic = Mat3::new(
        c[0],
        c[1] / 2.0,
        c[2] / 2.0,
        c[1] / 2.0,
        c[3],
        c[4] / 2.0,
        c[2] / 2.0,
        c[4] / 2.0,
        c[5],
    );
    let l = Vec3::new(c[6], c[7], c[8]);
    let m_inv = m_conic
        .try_inverse()
        .ok_or(CalibrationError::NotEllipsoid)?;
    let centre = m_inv * l * -0.5;
    let k = 1.0 + centre.dot(&(m_conic * centre));
    if k.is_nan() || k <= 0.0 {
        return Err(CalibrationError::NotEllipsoid);
    }
    // back to the samples' unit: m − b_m = scale (p − centre)
    let a = m_conic * (field_norm * field_norm / (k * scale * scale));
    let offset = mean + centre * scale;
    let d_inv = lower_factor(&a).ok_or(CalibrationError::NotEllipsoid)?;
    let distortion = d_inv.try_inverse().ok_or(CalibrationError::NotEllipsoid)?;
    let (eps, delta) = distortion_parameters(&distortion);
    let residual_rms = (samples
        .iter()
        .map(|m| ((d_inv * (m - offset)).norm() / field_norm - 1.0).powi(2))
        .sum::<f64>()
        / n)
        .sqrt();
    Ok(MagCalibration {
        distortion,
        offset,
        scale: eps,
        misalignment_rad: delta,
        residual_rms,
        samples: samples.len(),
    })
}

/// L lower triangular with a positive diagonal and `A = Lᵀ L` (A symmetric
/// positive definite): the Cholesky factor of A with the axes reversed.
fn lower_factor(a: &Mat3) -> Option<Mat3> {
    let p = Mat3::new(0.0, 0.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0);
    let g = (p * a * p).cholesky()?.l();
    // P A P = G Gᵀ ⇒ A = (P G P)(P G P)ᵀ, P G P upper: L = (P G P)ᵀ
    Some((p * g * p).transpose())
}

/// The correction (4.17) `m̂_B = D⁻¹(m_B − b_m)`, with D⁻¹ precomputed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MagCorrection {
    d_inv: Mat3,
    offset: Vec3,
}

impl MagCorrection {
    /// No correction (D = I, b_m = 0).
    pub const IDENTITY: MagCorrection = MagCorrection {
        d_inv: Mat3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0),
        offset: Vec3::new(0.0, 0.0, 0.0),
    };

    /// From ε, δ (rad) and ϱ of (4.16).
    pub fn new(
        scale: &[f64; 3],
        misalignment_rad: &[f64; 3],
        offset: &[f64; 3],
    ) -> Result<Self, CalibrationError> {
        let bad = |key, message: &str| CalibrationError::Parameter {
            key,
            message: message.into(),
        };
        if !scale.iter().all(|x| x.is_finite() && *x > 0.0) {
            return Err(bad("mag_scale", "every ε must be finite and > 0"));
        }
        if !misalignment_rad
            .iter()
            .all(|x| x.is_finite() && x.abs() < core::f64::consts::FRAC_PI_2)
        {
            return Err(bad(
                "mag_misalignment_rad",
                "every δ must be finite and within ±π/2",
            ));
        }
        if !offset.iter().all(|x| x.is_finite()) {
            return Err(bad("mag_offset", "every ϱ must be finite"));
        }
        let d = distortion_matrix(scale, misalignment_rad);
        let d_inv = d
            .try_inverse()
            .ok_or_else(|| bad("mag_scale", "D of (4.11) is singular"))?;
        Ok(Self {
            d_inv,
            offset: Vec3::from(*offset),
        })
    }

    /// From the `[calibration]` section.
    pub fn from_config(c: &CalibrationConfig) -> Result<Self, CalibrationError> {
        Self::new(&c.mag_scale, &c.mag_misalignment_rad, &c.mag_offset)
    }

    /// (4.17)
    #[inline]
    pub fn apply(&self, m_b: &Vec3) -> Vec3 {
        self.d_inv * (m_b - self.offset)
    }

    pub fn d_inv(&self) -> &Mat3 {
        &self.d_inv
    }
}

/// Running mean of 3-vectors.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MeanAccumulator {
    sum: Vec3,
    count: u64,
}

impl MeanAccumulator {
    /// Adds a sample; a non-finite one is refused (returns false).
    pub fn push(&mut self, v: &Vec3) -> bool {
        if v.iter().all(|x| x.is_finite()) {
            self.sum += v;
            self.count += 1;
            true
        } else {
            false
        }
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    pub fn mean(&self) -> Option<Vec3> {
        (self.count > 0).then(|| self.sum / self.count as f64)
    }
}

/// Gyro bias of Section 4.2: `b̂_g = (1/N) Σ ω_B(k)` at rest.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct GyroBiasCalibration(pub MeanAccumulator);

impl GyroBiasCalibration {
    pub fn push(&mut self, gyro_rad_s: &Vec3) -> bool {
        self.0.push(gyro_rad_s)
    }

    /// b̂_g, rad/s (None before the first sample).
    pub fn bias(&self) -> Option<Vec3> {
        self.0.mean()
    }
}

/// Accelerometer bias of Section 4.2 at rest and level (R = I):
/// `b̂_a = (1/N) Σ a_B(k) + g e3` (the text's "+ g" in vector form, since
/// a level accelerometer reads −g e3 by (4.10)).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AccelBiasCalibration(pub MeanAccumulator);

impl AccelBiasCalibration {
    pub fn push(&mut self, accel_m_s2: &Vec3) -> bool {
        self.0.push(accel_m_s2)
    }

    /// b̂_a, m/s² (None before the first sample).
    pub fn bias(&self, gravity_m_s2: f64) -> Option<Vec3> {
        self.0.mean().map(|m| m + Vec3::z() * gravity_m_s2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Quat;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};
    use rand_distr::{Distribution, Normal};

    const EPS: [f64; 3] = [0.7215, 0.6998, 0.8479];
    const DELTA: [f64; 3] = [-0.0438, -0.0106, 0.0065];
    const RHO: [f64; 3] = [-0.0033, -0.0350, 0.0393];
    const M_I: [f64; 3] = [0.158177, -0.010346, 0.537342];

    fn random_attitude(rng: &mut StdRng) -> Quat {
        // uniform on SO(3): a normalised 4-D Gaussian
        let n = Normal::new(0.0, 1.0).unwrap();
        Quat::new(n.sample(rng), n.sample(rng), n.sample(rng), n.sample(rng)).normalized()
    }

    /// (4.11) with the (4.16) values over `count` random attitudes.
    fn synthetic(count: usize, noise: f64, seed: u64) -> Vec<Vec3> {
        let mut rng = StdRng::seed_from_u64(seed);
        let d = distortion_matrix(&EPS, &DELTA);
        let noise = Normal::new(0.0, noise).unwrap();
        (0..count)
            .map(|_| {
                let q = random_attitude(&mut rng);
                let n = Vec3::new(
                    noise.sample(&mut rng),
                    noise.sample(&mut rng),
                    noise.sample(&mut rng),
                );
                d * q.rotate_inverse(&Vec3::from(M_I)) + Vec3::from(RHO) + n
            })
            .collect()
    }

    #[test]
    fn distortion_matrix_is_the_matrix_under_4_11_and_inverts() {
        let d = distortion_matrix(&EPS, &DELTA);
        assert_eq!(d[(0, 1)], 0.0);
        assert_eq!(d[(0, 2)], 0.0);
        assert_eq!(d[(1, 2)], 0.0);
        assert!((d[(1, 0)] - 0.6998 * (-0.0438f64).sin()).abs() < 1e-15);
        assert!((d[(2, 1)] - 0.8479 * 0.0065f64.sin()).abs() < 1e-15);
        let (e, dl) = distortion_parameters(&d);
        for i in 0..3 {
            assert!((e[i] - EPS[i]).abs() < 1e-14 && (dl[i] - DELTA[i]).abs() < 1e-14);
        }
    }

    #[test]
    fn mag_fit_round_trip_recovers_4_16() {
        let m_i = Vec3::from(M_I);
        // 2000 attitudes, noise 1 mgauss (≈ 0.2 % of the field)
        let samples = synthetic(2000, 1e-3, 7);
        let cal = fit_magnetometer(&samples, m_i.norm()).unwrap();
        for i in 0..3 {
            assert!((cal.scale[i] - EPS[i]).abs() < 1e-3, "ε {:?}", cal.scale);
            assert!(
                (cal.misalignment_rad[i] - DELTA[i]).abs() < 1e-3,
                "δ {:?}",
                cal.misalignment_rad
            );
            assert!((cal.offset[i] - RHO[i]).abs() < 1e-3, "ϱ {:?}", cal.offset);
        }
        assert!(cal.residual_rms < 5e-3, "{}", cal.residual_rms);
        // (4.17) puts the samples back on the sphere of radius ‖m_I‖
        let corr = cal.correction().unwrap();
        let worst = samples
            .iter()
            .map(|m| (corr.apply(m).norm() / m_i.norm() - 1.0).abs())
            .fold(0.0, f64::max);
        assert!(worst < 0.02, "{worst}");
    }

    #[test]
    fn mag_fit_is_unit_independent() {
        // µT instead of gauss: same ε, δ; ϱ scales with the unit
        let m_i = Vec3::from(M_I);
        let samples: Vec<Vec3> = synthetic(1500, 1e-4, 3)
            .into_iter()
            .map(|m| m * 100.0)
            .collect();
        let cal = fit_magnetometer(&samples, m_i.norm() * 100.0).unwrap();
        for i in 0..3 {
            assert!((cal.scale[i] - EPS[i]).abs() < 1e-4);
            assert!((cal.misalignment_rad[i] - DELTA[i]).abs() < 1e-4);
            assert!((cal.offset[i] - 100.0 * RHO[i]).abs() < 1e-2);
        }
    }

    #[test]
    fn correction_from_config_undoes_the_model() {
        let c = crate::test_config::Config::default_config().calibration;
        let corr = MagCorrection::from_config(&c).unwrap();
        let d = distortion_matrix(&c.mag_scale, &c.mag_misalignment_rad);
        let h = Vec3::new(0.1, -0.3, 0.45);
        let m_b = d * h + Vec3::from(c.mag_offset);
        assert!((corr.apply(&m_b) - h).norm() < 1e-14);
        assert_eq!(MagCorrection::IDENTITY.apply(&h), h);
        let err = MagCorrection::new(&[0.0, 1.0, 1.0], &[0.0; 3], &[0.0; 3]).unwrap_err();
        assert!(err.to_string().contains("mag_scale"), "{err}");
        let err = MagCorrection::new(&[1.0; 3], &[0.0, 2.0, 0.0], &[0.0; 3]).unwrap_err();
        assert!(err.to_string().contains("mag_misalignment_rad"), "{err}");
        assert!(MagCorrection::new(&[1.0; 3], &[0.0; 3], &[f64::NAN, 0.0, 0.0]).is_err());
    }

    #[test]
    fn degenerate_mag_data_are_clear_errors() {
        let m_i = Vec3::from(M_I);
        // too few
        let few = synthetic(999, 1e-3, 1);
        assert_eq!(
            fit_magnetometer(&few, m_i.norm()),
            Err(CalibrationError::TooFewSamples {
                got: 999,
                need: 1000
            })
        );
        // NaN in the middle
        let mut bad = synthetic(1200, 1e-3, 2);
        bad[517].y = f64::NAN;
        assert_eq!(
            fit_magnetometer(&bad, m_i.norm()),
            Err(CalibrationError::NotFinite { index: 517 })
        );
        // rotation about the vertical axis only: a circle, not an ellipsoid
        let mut rng = StdRng::seed_from_u64(5);
        let d = distortion_matrix(&EPS, &DELTA);
        let planar: Vec<Vec3> = (0..2000)
            .map(|_| {
                let q = Quat::from_euler(
                    0.0,
                    0.0,
                    rng.random_range(-core::f64::consts::PI..core::f64::consts::PI),
                );
                d * q.rotate_inverse(&m_i) + Vec3::from(RHO)
            })
            .collect();
        let e = fit_magnetometer(&planar, m_i.norm()).unwrap_err();
        assert!(matches!(e, CalibrationError::Planar { .. }), "{e}");
        assert!(e.to_string().contains("all three axes"));
        // bad field norm
        let ok = synthetic(1000, 1e-3, 4);
        assert!(matches!(
            fit_magnetometer(&ok, 0.0),
            Err(CalibrationError::BadFieldNorm(_))
        ));
    }

    #[test]
    fn gyro_and_accel_bias_at_rest() {
        let mut rng = StdRng::seed_from_u64(11);
        let noise = Normal::new(0.0, 0.01).unwrap();
        let bg = Vec3::new(0.01, -0.02, 0.005);
        let ba = Vec3::new(0.1, -0.05, 0.2);
        let mut gc = GyroBiasCalibration::default();
        let mut ac = AccelBiasCalibration::default();
        assert_eq!(gc.bias(), None);
        // 6 s at 1 kHz (Section 4.2)
        for _ in 0..6000 {
            let n = Vec3::new(noise.sample(&mut rng), noise.sample(&mut rng), 0.0);
            gc.push(&(bg + n));
            // (4.10) at rest, R = I: a_B = −g e3 + b_a + n_a
            ac.push(&(Vec3::new(0.0, 0.0, -9.81) + ba + n));
        }
        assert!(!gc.push(&Vec3::new(f64::NAN, 0.0, 0.0)));
        assert_eq!(gc.0.count(), 6000);
        assert!((gc.bias().unwrap() - bg).norm() < 1e-3);
        assert!((ac.bias(9.81).unwrap() - ba).norm() < 1e-3);
    }
}
