//! The rotor-drag coefficient μ of the observer's drag model
//! (`observer.drag_per_s`, [`crate::estimation::AttitudeEstimator`]) from a
//! flight: the thrust acts along the body z axis, so the accelerometer's
//! body-horizontal reading is the drag alone, `f_B,xy = −μ v_B,xy` (a
//! blade-flapping / induced-drag model, linear in the airspeed; no wind).
//! μ is the least-squares slope through the origin over both axes.

use super::error::IdentificationError;
use crate::math::Vec3;

/// Fewer samples than this are no fit.
pub const MIN_SAMPLES: usize = 200;
/// The flight must have moved at least this fast (body-horizontal), m/s:
/// in a hover the drag is lost in the accelerometer's noise and bias.
pub const MIN_SPEED_M_S: f64 = 1.0;

/// One airborne instant: the specific force and the velocity, both in the
/// body frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DragSample {
    pub accel_b_m_s2: Vec3,
    pub velocity_b_m_s: Vec3,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DragFit {
    /// μ, 1/s (= drag force per speed per mass).
    pub drag_per_s: f64,
    pub samples: usize,
    pub max_speed_m_s: f64,
    /// RMS of `f_xy + μ v_xy`, m/s².
    pub residual_rms_m_s2: f64,
    /// Share of the accelerometer's horizontal variance the model explains.
    pub r_squared: f64,
}

pub fn drag_coefficient(samples: &[DragSample]) -> Result<DragFit, IdentificationError> {
    let bad = |message: String| IdentificationError::BadRecord {
        name: "drag",
        message,
    };
    let usable: Vec<&DragSample> = samples
        .iter()
        .filter(|s| {
            s.accel_b_m_s2.iter().all(|x| x.is_finite())
                && s.velocity_b_m_s.iter().all(|x| x.is_finite())
        })
        .collect();
    if usable.len() < MIN_SAMPLES {
        return Err(bad(format!(
            "{} airborne samples with a velocity; at least {MIN_SAMPLES} needed",
            usable.len()
        )));
    }
    let (mut fv, mut vv, mut ff) = (0.0, 0.0, 0.0);
    let mut max_speed: f64 = 0.0;
    for s in &usable {
        let (f, v) = (&s.accel_b_m_s2, &s.velocity_b_m_s);
        fv += f.x * v.x + f.y * v.y;
        vv += v.x * v.x + v.y * v.y;
        ff += f.x * f.x + f.y * f.y;
        max_speed = max_speed.max(v.x.hypot(v.y));
    }
    if max_speed < MIN_SPEED_M_S {
        return Err(bad(format!(
            "the vehicle moved at most {max_speed:.2} m/s; fly a manoeuvre of at least {MIN_SPEED_M_S} m/s (a held roll or pitch stick)"
        )));
    }
    let mu = -fv / vv;
    if !(mu.is_finite() && mu > 0.0) {
        return Err(bad(format!(
            "the fit gives μ = {mu:.3} 1/s: the accelerometer does not oppose the velocity (a wrong frame, or wind)"
        )));
    }
    let n = usable.len() as f64;
    // Σ(f + μv)² = ff + 2μ fv + μ² vv
    let sse = (ff + 2.0 * mu * fv + mu * mu * vv).max(0.0);
    Ok(DragFit {
        drag_per_s: mu,
        samples: usable.len(),
        max_speed_m_s: max_speed,
        residual_rms_m_s2: (sse / (2.0 * n)).sqrt(),
        r_squared: if ff > 0.0 { 1.0 - sse / ff } else { 0.0 },
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_mu_from_noisy_flight_data_and_refuses_a_hover() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let mu = 0.7;
        let samples: Vec<DragSample> = (0..5000)
            .map(|k| {
                let t = k as f64 * 4e-3;
                let v = Vec3::new(3.0 * (0.3 * t).sin(), 2.0 * (0.2 * t).cos(), 0.1);
                let noise = Vec3::new(
                    rng.random_range(-0.3..0.3),
                    rng.random_range(-0.3..0.3),
                    0.0,
                );
                DragSample {
                    accel_b_m_s2: Vec3::new(-mu * v.x, -mu * v.y, -9.81) + noise,
                    velocity_b_m_s: v,
                }
            })
            .collect();
        let fit = drag_coefficient(&samples).unwrap();
        assert!((fit.drag_per_s - mu).abs() < 0.01, "{fit:?}");
        assert!(
            fit.r_squared > 0.9 && fit.residual_rms_m_s2 < 0.2,
            "{fit:?}"
        );
        let hover: Vec<DragSample> = samples
            .iter()
            .map(|s| DragSample {
                velocity_b_m_s: s.velocity_b_m_s * 0.1,
                ..*s
            })
            .collect();
        let e = drag_coefficient(&hover).unwrap_err().to_string();
        assert!(e.contains("moved at most"), "{e}");
        let e = drag_coefficient(&samples[..10]).unwrap_err().to_string();
        assert!(e.contains("at least 200"), "{e}");
    }
}
