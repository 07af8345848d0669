//! The initial attitude from one accelerometer + magnetometer sample
//! (TRIAD with the observer's own vectors of (4.1)), so the observer can
//! start close to the truth instead of from Q_I.

use crate::math::{proj_orthogonal, Mat3, Quat, Vec3};

/// Why no attitude can be built from a sample.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InitialAttitudeError {
    #[error("the {0} sample is not finite")]
    NotFinite(&'static str),
    #[error("the accelerometer reads almost nothing (‖a_B‖ = {0:.3e}): no gravity direction")]
    NoGravity(f64),
    #[error("the magnetic field is (almost) parallel to gravity or zero: no heading")]
    NoHeading,
}

/// Q̂(0) rotating sensor-frame vectors into NED from one sample.
///
/// Uses the vectors of (4.1): down `u = −a_B/‖a_B‖ ↔ u_I = e3` and the
/// horizontal field `v = π_u m_B/‖·‖ ↔ v_I = π_{e3} m_I/‖·‖`, with the third
/// axis `u × v` on both sides: `R = [u_I v_I w_I][u_B v_B w_B]ᵀ`. The heading
/// is therefore the one the observer converges to for the same `m_I` (also
/// when `m_I` has an east component). Only directions are used, so a_B, m_B
/// and m_I may be in any unit.
pub fn initial_attitude(
    accel_b: &Vec3,
    mag_b: &Vec3,
    mag_ref_i: &Vec3,
) -> Result<Quat, InitialAttitudeError> {
    if !accel_b.iter().all(|x| x.is_finite()) {
        return Err(InitialAttitudeError::NotFinite("accelerometer"));
    }
    if !mag_b.iter().all(|x| x.is_finite()) {
        return Err(InitialAttitudeError::NotFinite("magnetometer"));
    }
    if !mag_ref_i.iter().all(|x| x.is_finite()) {
        return Err(InitialAttitudeError::NotFinite("reference field"));
    }
    let na = accel_b.norm();
    if na < 1e-6 {
        return Err(InitialAttitudeError::NoGravity(na));
    }
    let e3 = Vec3::z();
    let u_b = -accel_b / na;
    let (Some(v_b), Some(v_i)) = (horizontal(&u_b, mag_b), horizontal(&e3, mag_ref_i)) else {
        return Err(InitialAttitudeError::NoHeading);
    };
    let body = Mat3::from_columns(&[u_b, v_b, u_b.cross(&v_b)]);
    let earth = Mat3::from_columns(&[e3, v_i, e3.cross(&v_i)]);
    Ok(Quat::from_rotation(&(earth * body.transpose())))
}

/// `π_u m/‖π_u m‖` for unit `u`, or None if m is (nearly) along u.
fn horizontal(u: &Vec3, m: &Vec3) -> Option<Vec3> {
    let p = proj_orthogonal(u, m);
    let n = p.norm();
    (n > 1e-6 * m.norm() && n > 0.0).then(|| p / n)
}

#[cfg(test)]
mod tests {
    use super::*;

    const M_I: [f64; 3] = [0.158177, -0.010346, 0.537342];

    #[test]
    fn recovers_the_attitude_of_a_noise_free_sample() {
        let m_i = Vec3::from(M_I);
        for (r, p, y) in [
            (0.0, 0.0, 0.0),
            (-0.5, -0.5, -0.5),
            (0.3, -1.2, 2.9),
            (2.5, 0.4, -1.0),
        ] {
            let q = Quat::from_euler(r, p, y);
            let a_b = q.rotate_inverse(&Vec3::new(0.0, 0.0, -9.81));
            let m_b = q.rotate_inverse(&m_i) * 37.0; // any unit
            let q0 = initial_attitude(&a_b, &m_b, &m_i).unwrap();
            let err = q0.mul(&q.inverse()).angle();
            assert!(err < 1e-9, "{r} {p} {y}: {err}");
        }
    }

    #[test]
    fn heading_is_that_of_the_horizontal_field() {
        // A field with an east component: "north" is its horizontal direction.
        let m_i = Vec3::new(1.0, 1.0, 1.0);
        let q0 = initial_attitude(&Vec3::new(0.0, 0.0, -9.81), &m_i, &m_i).unwrap();
        assert!(q0.angle() < 1e-12);
    }

    #[test]
    fn degenerate_samples_are_errors() {
        let m_i = Vec3::from(M_I);
        let a = Vec3::new(0.0, 0.0, -9.81);
        assert_eq!(
            initial_attitude(&Vec3::zeros(), &m_i, &m_i),
            Err(InitialAttitudeError::NoGravity(0.0))
        );
        assert_eq!(
            initial_attitude(&a, &Vec3::new(0.0, 0.0, 0.4), &m_i),
            Err(InitialAttitudeError::NoHeading)
        );
        assert!(matches!(
            initial_attitude(&Vec3::new(f64::NAN, 0.0, 1.0), &m_i, &m_i),
            Err(InitialAttitudeError::NotFinite(_))
        ));
        assert!(initial_attitude(&a, &Vec3::new(0.0, f64::INFINITY, 1.0), &m_i).is_err());
    }
}
