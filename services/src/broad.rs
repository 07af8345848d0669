//! Offline evaluation of the observer on recordings with optical ground
//! truth in the BROAD benchmark's form (`services/tests/data/broad/README.md`):
//! header `t_s,gx,gy,gz,ax,ay,az,mx,my,mz,qw,qx,qy,qz,movement`, truth
//! rotating sensor vectors into ENU, errors of `q_err = q_est ⊗ q_gt⁻¹`
//! (total `2 acos|w|`, heading `2 atan(|z|/|w|)`, inclination
//! `2 acos √(w² + z²)`), RMSE over `movement == 1` with NaN truth skipped.
//!
//! Loading reads files; [`run`] and the error measures are pure.

use std::path::Path;

use flight_core::estimation::estimator::{AttitudeEstimator, Estimate, MagInput, ObserverSettings};
use flight_core::estimation::initial::initial_attitude;
use flight_core::estimation::observer::ObserverError;
use flight_core::math::{Quat, Vec3};
use flight_report::recording::{read_columns, InputError};

/// What to do when no folder of BROAD trials is given.
pub const DATASET_MISSING: &str =
    "no BROAD recordings: pass --dir DIR or set BROAD_DIR to a folder \
of the trials as gzipped CSV (the columns are in services/tests/data/broad/README.md). \
The dataset: D. Laidig, M. Caruso, A. Cereatti, T. Seel, \"BROAD — A Benchmark for Robust \
Inertial Orientation Estimation\", Data 6(7):72, 2021, https://github.com/dlaidig/broad \
(CC BY 4.0). Two cut trials ship in services/tests/data/broad/.";

/// The folder of the full evaluation: `dir` if given, else `$BROAD_DIR`;
/// Err([`DATASET_MISSING`]) when neither is set.
pub fn dataset_dir(dir: Option<&Path>) -> Result<std::path::PathBuf, String> {
    match dir {
        Some(d) => Ok(d.to_path_buf()),
        None => std::env::var_os("BROAD_DIR")
            .filter(|d| !d.is_empty())
            .map(std::path::PathBuf::from)
            .ok_or_else(|| DATASET_MISSING.to_string()),
    }
}

/// q_EN: NED → ENU, `[0, 1/√2, 1/√2, 0]`.
pub fn q_enu_from_ned() -> Quat {
    let h = core::f64::consts::FRAC_1_SQRT_2;
    Quat::new(0.0, h, h, 0.0)
}

/// One recording.
#[derive(Debug, Clone, Default)]
pub struct Recording {
    pub t_s: Vec<f64>,
    pub gyro_rad_s: Vec<Vec3>,
    pub accel_m_s2: Vec<Vec3>,
    /// In the file's unit (µT for BROAD).
    pub mag: Vec<Vec3>,
    /// Sensor → ENU; None where the markers were hidden.
    pub truth_enu: Vec<Option<Quat>>,
    pub movement: Vec<bool>,
}

impl Recording {
    pub fn len(&self) -> usize {
        self.t_s.len()
    }

    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }

    /// The field in a gravity-aligned frame (north-horizontal, 0, down),
    /// from the mean accelerometer and magnetometer over the first
    /// `seconds` (the sensor resting before the trial): BROAD's frame is
    /// magnetic north, so only the norm and dip are needed. None if the
    /// recording is too short or degenerate.
    pub fn field_from_start(&self, seconds: f64) -> Option<Vec3> {
        let t0 = *self.t_s.first()?;
        let mut a = Vec3::zeros();
        let mut m = Vec3::zeros();
        let mut n = 0usize;
        for i in 0..self.len() {
            if self.t_s[i] - t0 > seconds {
                break;
            }
            a += self.accel_m_s2[i];
            m += self.mag[i];
            n += 1;
        }
        if n == 0 || a.norm() < 1e-6 {
            return None;
        }
        let down = -a / a.norm();
        let m_down = m.dot(&down) / n as f64;
        let m_h2 = (m / n as f64).norm_squared() - m_down * m_down;
        (m_h2 > 0.0).then(|| Vec3::new(m_h2.sqrt(), 0.0, m_down))
    }
}

/// Reads a BROAD-form CSV (.csv or .csv.gz), at most its first
/// `max_seconds` if given.
pub fn load(path: &Path, max_seconds: Option<f64>) -> Result<Recording, InputError> {
    let cols = [
        "t_s", "gx", "gy", "gz", "ax", "ay", "az", "mx", "my", "mz", "qw", "qx", "qy", "qz",
        "movement",
    ];
    let table = read_columns(path, &cols, &[], &["qw", "qx", "qy", "qz"])?;
    let mut r = Recording::default();
    let t0 = table.rows[0][0];
    for (row, line) in table.rows.iter().zip(&table.lines) {
        if max_seconds.is_some_and(|s| row[0] - t0 > s) {
            break;
        }
        if let Some(&prev) = r.t_s.last() {
            if row[0] <= prev {
                return Err(InputError::Line {
                    path: path.to_path_buf(),
                    line: *line,
                    message: format!("t_s {} does not increase (previous {prev})", row[0]),
                });
            }
        }
        r.t_s.push(row[0]);
        r.gyro_rad_s.push(Vec3::new(row[1], row[2], row[3]));
        r.accel_m_s2.push(Vec3::new(row[4], row[5], row[6]));
        r.mag.push(Vec3::new(row[7], row[8], row[9]));
        let q = Quat::new(row[10], row[11], row[12], row[13]);
        r.truth_enu.push(q.is_finite().then(|| q.normalized()));
        r.movement.push(row[14] == 1.0);
    }
    Ok(r)
}

/// The three error angles of `q_err = q_est ⊗ q_gt⁻¹`, rad:
/// (total, heading, inclination).
pub fn errors(q_est: &Quat, q_gt: &Quat) -> (f64, f64, f64) {
    let e = q_est.mul(&q_gt.inverse());
    let (w, z) = (e.eta.abs(), e.q.z.abs());
    let total = 2.0 * w.min(1.0).acos();
    let heading = 2.0 * z.atan2(w);
    let inclination = 2.0 * (w * w + z * z).sqrt().min(1.0).acos();
    (total, heading, inclination)
}

/// RMS errors of one run, degrees.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Scores {
    pub total_deg: f64,
    pub heading_deg: f64,
    pub inclination_deg: f64,
    /// Samples scored (movement == 1, truth present).
    pub samples: usize,
    /// Samples with ‖b̂‖ at Δ.
    pub bias_saturated: usize,
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Observer(#[from] ObserverError),
    #[error("no usable first sample for the initial attitude: {0}")]
    Initial(String),
    #[error("no samples to score (movement == 1 with ground truth)")]
    NothingScored,
}

/// Runs the observer over `rec` from the accelerometer + magnetometer
/// attitude of the first sample (the dataset's published initialisation)
/// and scores it. A magnetometer sample equal to the previous one is a
/// repeat (the magnetometer is slower than the IMU) and is passed as
/// [`MagInput::Held`].
pub fn run(rec: &Recording, settings: &ObserverSettings) -> Result<Scores, EvalError> {
    run_with(rec, settings, |_, _, _| {})
}

/// [`run`], calling `each(i, estimate, errors)` after every sample (errors
/// in rad: total, heading, inclination; None without ground truth).
pub fn run_with(
    rec: &Recording,
    settings: &ObserverSettings,
    mut each: impl FnMut(usize, &Estimate, Option<(f64, f64, f64)>),
) -> Result<Scores, EvalError> {
    let mut est = AttitudeEstimator::from_settings(*settings)?;
    let q0 = initial_attitude(&rec.accel_m_s2[0], &rec.mag[0], &settings.mag_ref)
        .map_err(|e| EvalError::Initial(e.to_string()))?;
    est.reset(&q0, &settings.initial_bias_rad_s);
    let q_en = q_enu_from_ned();
    let (mut st, mut sh, mut si) = (0.0, 0.0, 0.0);
    let mut s = Scores::default();
    let dt0 = if rec.len() > 1 {
        rec.t_s[1] - rec.t_s[0]
    } else {
        1e-3
    };
    for i in 0..rec.len() {
        let dt = if i == 0 {
            dt0
        } else {
            rec.t_s[i] - rec.t_s[i - 1]
        };
        let mag = if i > 0 && rec.mag[i] == rec.mag[i - 1] {
            MagInput::Held
        } else {
            MagInput::Fresh(&rec.mag[i])
        };
        let e = est.update_with_mag(&rec.gyro_rad_s[i], Some(&rec.accel_m_s2[i]), mag, dt);
        let err = rec.truth_enu[i].map(|gt| errors(&q_en.mul(&e.q), &gt));
        each(i, &e, err);
        if !rec.movement[i] {
            continue;
        }
        let Some((t, h, inc)) = err else { continue };
        st += t * t;
        sh += h * h;
        si += inc * inc;
        s.samples += 1;
        if e.status & ipc_types::attitude_status::BIAS_SATURATED != 0 {
            s.bias_saturated += 1;
        }
    }
    if s.samples == 0 {
        return Err(EvalError::NothingScored);
    }
    let n = s.samples as f64;
    s.total_deg = (st / n).sqrt().to_degrees();
    s.heading_deg = (sh / n).sqrt().to_degrees();
    s.inclination_deg = (si / n).sqrt().to_degrees();
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_measures_split_heading_and_inclination() {
        let gt = Quat::from_euler(0.2, -0.1, 1.0);
        // pure heading error (about the earth's vertical)
        let dz = Quat::from_axis_angle(Vec3::z(), 0.1);
        let (t, h, i) = errors(&dz.mul(&gt), &gt);
        assert!((t - 0.1).abs() < 1e-12 && (h - 0.1).abs() < 1e-12 && i < 1e-7);
        // pure inclination error
        let dx = Quat::from_axis_angle(Vec3::x(), 0.05);
        let (t, h, i) = errors(&dx.mul(&gt), &gt);
        assert!((t - 0.05).abs() < 1e-12 && h < 1e-12 && (i - 0.05).abs() < 1e-9);
        // the sign of the quaternion does not matter
        let neg = Quat {
            eta: -gt.eta,
            q: -gt.q,
        };
        assert!(errors(&neg, &gt).0 < 1e-7);
    }

    #[test]
    fn ned_to_enu_swaps_north_east_and_flips_down() {
        let q = q_enu_from_ned();
        let north = q.rotate(&Vec3::x());
        let down = q.rotate(&Vec3::z());
        assert!((north - Vec3::y()).norm() < 1e-15);
        assert!((down + Vec3::z()).norm() < 1e-15);
    }
}
