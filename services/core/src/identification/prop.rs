//! Propeller aerodynamics, Section 3.2.2: the momentum-theory models
//! `𝒯 = b ϖ²` (3.14) and `Q = κ ϖ²` (3.15) solved for b and κ from one
//! test-stand point (Table 3.1, Fig. 3.2).

use super::error::{positive, IdentificationError};

/// rpm → rad/s.
pub fn rpm_to_rad_s(rpm: f64) -> f64 {
    rpm * core::f64::consts::TAU / 60.0
}

/// The identified coefficients and the values they came from, in SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PropCoefficients {
    /// ϖ, rad/s.
    pub omega_rad_s: f64,
    /// 𝒯 in newtons (the stand reports kilogram-force).
    pub thrust_n: f64,
    pub torque_nm: f64,
    /// b = 𝒯/ϖ² (3.16), N·s²/rad².
    pub b: f64,
    /// κ = Q/ϖ² (3.17), N·m·s²/rad².
    pub kappa: f64,
}

/// (3.16)/(3.17): `b = 𝒯/ϖ²`, `κ = Q/ϖ²` from thrust in kgf (×g), torque in
/// N·m and speed in rpm. Every argument must be finite and > 0.
pub fn prop_coefficients(
    thrust_kgf: f64,
    torque_nm: f64,
    rpm: f64,
    gravity_m_s2: f64,
) -> Result<PropCoefficients, IdentificationError> {
    let thrust_kgf = positive("thrust_kg", thrust_kgf)?;
    let torque_nm = positive("torque_nm", torque_nm)?;
    let rpm = positive("rpm", rpm)?;
    let g = positive("g", gravity_m_s2)?;
    let omega = rpm_to_rad_s(rpm);
    let thrust_n = thrust_kgf * g;
    let w2 = omega * omega;
    Ok(PropCoefficients {
        omega_rad_s: omega,
        thrust_n,
        torque_nm,
        b: thrust_n / w2,
        kappa: torque_nm / w2,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rounds to `digits` significant digits (the thesis prints 5).
    fn sig(x: f64, digits: i32) -> f64 {
        let e = x.abs().log10().floor() as i32;
        let s = 10f64.powi(digits - 1 - e);
        (x * s).round() / s
    }

    #[test]
    fn table_3_1_gives_3_16_and_3_17() {
        let p = prop_coefficients(0.527, 0.08, 6620.0, 9.81).unwrap();
        // Table 3.1: 6620 rpm = 693.2448 rad/s
        assert!((p.omega_rad_s - 693.2448).abs() < 5e-5, "{}", p.omega_rad_s);
        assert_eq!(sig(p.b, 5), 1.0757e-5, "b = {}", p.b);
        assert_eq!(sig(p.kappa, 5), 1.6646e-7, "κ = {}", p.kappa);
        // and back: (3.14)/(3.15) at that speed reproduce the stand's numbers
        assert!((p.b * p.omega_rad_s.powi(2) - 0.527 * 9.81).abs() < 1e-12);
        assert!((p.kappa * p.omega_rad_s.powi(2) - 0.08).abs() < 1e-14);
    }

    #[test]
    fn bad_values_are_named() {
        for (args, name) in [
            ((-0.5, 0.08, 6620.0, 9.81), "thrust_kg"),
            ((0.527, 0.0, 6620.0, 9.81), "torque_nm"),
            ((0.527, 0.08, f64::NAN, 9.81), "rpm"),
            ((0.527, 0.08, 6620.0, f64::INFINITY), "g"),
        ] {
            let e = prop_coefficients(args.0, args.1, args.2, args.3).unwrap_err();
            assert!(e.to_string().starts_with(name), "{e}");
        }
    }
}
