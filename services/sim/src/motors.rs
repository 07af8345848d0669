//! The motors as the plant sees them: the speed dynamics (3.12) reduced to
//! a first-order lag, and the battery current they draw (Fig. 3.2), which
//! disturbs the magnetometer. (The ESC input, the inverse of (5.5), is
//! `control::PwmMap`, the same map the actuator uses forward.)
//!
//! Why a first-order lag: (3.12) `I_r ϖ̇ = τ_i − κ ϖ²` with the ESC driving
//! the motor voltage is, linearized about hover, `ϖ̇ = (ϖ_cmd − ϖ)/T_m` with
//! `T_m = I_r / (2 κ ϖ + k_t²/R)`. For the T1045 prop (≈ 13 g, 0.254 m:
//! I_prop ≈ m D²/12 ≈ 7·10⁻⁵ kg·m²) on the 880 KV AIR2216 (k_t ≈ 0.011 N·m/A,
//! R ≈ 0.1–0.15 Ω, rotor bell ≈ 2·10⁻⁵ kg·m²) this gives roughly 40–90 ms
//! open-loop; ESCs with active braking are faster. The default 40 ms sits at
//! the fast end of that estimate and in the 30–50 ms range usual for 10"
//! propellers.

/// Fig. 3.2: 4.6 A per motor at 6620 rpm (the operating point of Table 3.1);
/// current follows the shaft power, ∝ ϖ³ (the table's 100 % point, 16.2 A at
/// 10464 rpm, is within 12 % of that law).
pub const CURRENT_REF_A: f64 = 4.6;
pub const CURRENT_REF_RAD_S: f64 = 693.2448;

/// Total battery current drawn by the four motors, A.
#[inline]
pub fn total_current_a(speeds_rad_s: &[f64; 4]) -> f64 {
    speeds_rad_s
        .iter()
        .map(|w| CURRENT_REF_A * (w / CURRENT_REF_RAD_S).powi(3))
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn current_at_the_table_point() {
        let four = total_current_a(&[CURRENT_REF_RAD_S; 4]);
        assert!((four - 4.0 * 4.6).abs() < 1e-12);
        // 100 % point of Fig. 3.2: 16.2 A measured
        let full = total_current_a(&[1095.8, 0.0, 0.0, 0.0]);
        assert!((full / 16.2 - 1.0).abs() < 0.15, "{full}");
    }
}
