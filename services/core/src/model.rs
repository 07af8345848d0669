//! The quadrotor model of Chapter 3: Table 3.3 parameters and the rotor
//! allocation (3.3)–(3.7).
//!
//! Motor layout (PX4 Quad X, which (3.4)–(3.6) match; see THESIS-NOTES):
//! motor 1 front-right, 2 rear-left, 3 front-left, 4 rear-right; motors 1 and
//! 2 spin counter-clockwise seen from above, 3 and 4 clockwise. Body frame
//! FRD: x forward, y right, z down; positive roll lowers the right side,
//! positive pitch raises the nose, positive yaw turns clockwise from above.

use crate::config::VehicleConfig;
use crate::math::{Mat3, Vec3};

/// Table 3.3 in SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vehicle {
    pub mass_kg: f64,
    pub gravity_m_s2: f64,
    pub inertia: Mat3,
    /// b, N·s²/rad²
    pub b: f64,
    /// κ, N·m·s²/rad²
    pub kappa: f64,
    /// d, m
    pub d: f64,
    pub motor_max_rad_s: f64,
    pub motor_idle_rad_s: f64,
}

impl Vehicle {
    pub fn from_config(c: &VehicleConfig) -> Self {
        let i = c.inertia_kg_m2;
        Self {
            mass_kg: c.mass_kg,
            gravity_m_s2: c.gravity_m_s2,
            inertia: Mat3::from_diagonal(&Vec3::new(i[0], i[1], i[2])),
            b: c.thrust_coeff,
            kappa: c.torque_coeff,
            d: c.arm_length_m,
            motor_max_rad_s: c.motor_max_rad_s,
            motor_idle_rad_s: c.motor_idle_rad_s,
        }
    }

    /// m·g, N.
    pub fn weight_n(&self) -> f64 {
        self.mass_kg * self.gravity_m_s2
    }

    /// Motor speed at which the four rotors carry the weight: 4 b ϖ² = m g.
    pub fn hover_speed_rad_s(&self) -> f64 {
        (self.weight_n() / (4.0 * self.b)).sqrt()
    }

    /// (3.4)–(3.7): body torque τ and thrust 𝒯 from the squared motor speeds.
    pub fn allocation(&self, w_sq: &[f64; 4]) -> (Vec3, f64) {
        let [w1, w2, w3, w4] = *w_sq;
        let l = self.d * self.b / core::f64::consts::SQRT_2;
        let tau = Vec3::new(
            l * (-w1 + w2 + w3 - w4),
            l * (w1 - w2 + w3 - w4),
            self.kappa * (w1 + w2 - w3 - w4),
        );
        (tau, self.b * (w1 + w2 + w3 + w4))
    }

    /// (3.11): `I_f ω̇ = −ω × I_f ω + τ`, solved for ω̇.
    pub fn angular_acceleration(&self, omega: &Vec3, torque: &Vec3) -> Vec3 {
        let i_omega = self.inertia * omega;
        // I_f is diagonal (Table 3.3); the division is exact for it.
        let rhs = torque - omega.cross(&i_omega);
        Vec3::new(
            rhs.x / self.inertia[(0, 0)],
            rhs.y / self.inertia[(1, 1)],
            rhs.z / self.inertia[(2, 2)],
        )
    }
}

/// (3.2)/(3.10) in quaternion form: `Q̇ = ½ Q ⊙ [0, ω]` (ω in the body frame).
pub fn attitude_rate(q: &crate::math::Quat, omega: &Vec3) -> crate::math::Quat {
    let w = crate::math::Quat {
        eta: 0.0,
        q: *omega,
    };
    let d = q.mul(&w);
    crate::math::Quat {
        eta: 0.5 * d.eta,
        q: d.q * 0.5,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_config::Config;

    #[test]
    fn hover_speed_balances_weight() {
        let v = Vehicle::from_config(&Config::default_config().vehicle);
        let w = v.hover_speed_rad_s();
        let (tau, t) = v.allocation(&[w * w; 4]);
        assert!((t - v.weight_n()).abs() < 1e-9);
        assert!(tau.norm() < 1e-12);
        // about 563 rad/s: ≈ 51 % of ϖ_max
        assert!((w - 563.2).abs() < 0.5, "{w}");
    }

    #[test]
    fn allocation_signs_follow_the_quad_x_layout() {
        let v = Vehicle::from_config(&Config::default_config().vehicle);
        // left motors (2 rear-left, 3 front-left) faster: roll right (+)
        let (tau, _) = v.allocation(&[0.0, 1.0, 1.0, 0.0]);
        assert!(tau.x > 0.0 && tau.y.abs() < 1e-15 && tau.z.abs() < 1e-15);
        // front motors (1, 3) faster: nose up (+)
        let (tau, _) = v.allocation(&[1.0, 0.0, 1.0, 0.0]);
        assert!(tau.y > 0.0 && tau.x.abs() < 1e-15);
        // counter-clockwise motors (1, 2) faster: body yaws clockwise (+)
        let (tau, _) = v.allocation(&[1.0, 1.0, 0.0, 0.0]);
        assert!(tau.z > 0.0 && tau.x.abs() < 1e-15 && tau.y.abs() < 1e-15);
    }
}
