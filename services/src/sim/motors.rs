//! The motors as the plant sees them: the ESC input (PWM, inverse of (5.5)),
//! the speed dynamics (3.12) reduced to a first-order lag, and the battery
//! current they draw (Fig. 3.2), which disturbs the magnetometer.
//!
//! Why a first-order lag: (3.12) `I_r ϖ̇ = τ_i − κ ϖ²` with the ESC driving
//! the motor voltage is, linearized about hover, `ϖ̇ = (ϖ_cmd − ϖ)/T_m` with
//! `T_m = I_r / (2 κ ϖ + k_t²/R)`. For the T1045 prop (≈ 13 g, 0.254 m:
//! I_prop ≈ m D²/12 ≈ 7·10⁻⁵ kg·m²) on the 880 KV AIR2216 (k_t ≈ 0.011 N·m/A,
//! R ≈ 0.1–0.15 Ω, rotor bell ≈ 2·10⁻⁵ kg·m²) this gives roughly 40–90 ms
//! open-loop; ESCs with active braking are faster. The default 40 ms sits at
//! the fast end of that estimate and in the 30–50 ms range usual for 10"
//! propellers.

use crate::config::PwmConfig;

/// ESC map: the inverse of (5.5), `ϖ = (P − P_min)/(P_max − P_min) ϖ_max`,
/// 0 below `P_min`, at most `ϖ_max`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Esc {
    pub min_us: f64,
    pub max_us: f64,
    pub motor_max_rad_s: f64,
}

impl Esc {
    pub fn new(pwm: &PwmConfig, motor_max_rad_s: f64) -> Self {
        Self {
            min_us: pwm.min_us as f64,
            max_us: pwm.max_us as f64,
            motor_max_rad_s,
        }
    }

    /// Commanded speed for one PWM pulse, rad/s.
    #[inline]
    pub fn speed_rad_s(&self, pwm_us: u16) -> f64 {
        let p = pwm_us as f64;
        if p <= self.min_us {
            return 0.0;
        }
        ((p - self.min_us) / (self.max_us - self.min_us) * self.motor_max_rad_s)
            .min(self.motor_max_rad_s)
    }

    /// (5.5) forward: the pulse that commands `speed_rad_s`.
    pub fn pwm_us(&self, speed_rad_s: f64) -> u16 {
        let s = (speed_rad_s / self.motor_max_rad_s).clamp(0.0, 1.0);
        (self.min_us + s * (self.max_us - self.min_us)).round() as u16
    }
}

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
    use crate::config::Config;

    #[test]
    fn esc_inverts_5_5() {
        let c = Config::default_config();
        let esc = Esc::new(&c.pwm, c.vehicle.motor_max_rad_s);
        assert_eq!(esc.speed_rad_s(900), 0.0);
        assert_eq!(esc.speed_rad_s(c.pwm.min_us), 0.0);
        assert_eq!(esc.speed_rad_s(c.pwm.max_us), c.vehicle.motor_max_rad_s);
        assert_eq!(esc.speed_rad_s(2200), c.vehicle.motor_max_rad_s);
        let w = 563.2;
        let p = esc.pwm_us(w);
        // one µs is ϖ_max / 1091 ≈ 1 rad/s
        assert!((esc.speed_rad_s(p) - w).abs() < 1.0);
    }

    #[test]
    fn current_at_the_table_point() {
        let four = total_current_a(&[CURRENT_REF_RAD_S; 4]);
        assert!((four - 4.0 * 4.6).abs() < 1e-12);
        // 100 % point of Fig. 3.2: 16.2 A measured
        let full = total_current_a(&[1095.8, 0.0, 0.0, 0.0]);
        assert!((full / 16.2 - 1.0).abs() < 0.15, "{full}");
    }
}
