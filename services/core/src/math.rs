//! Attitude representations of Chapter 2: the unit quaternion `Q = [η, q]`
//! (scalar first) with the product (2.5), inverse (2.6) and rotation (2.8),
//! the Euler angles of (2.9)/(2.10) (ZYX: yaw, then pitch, then roll) and
//! the Rodrigues map (2.12).
//!
//! Convention (THESIS-NOTES): `R(Q)` maps body vectors into the earth (NED)
//! frame, `v_I = R v_B`, `v_B = Rᵀ v_I`.

use nalgebra::{Matrix3, Vector3};

pub type Vec3 = Vector3<f64>;
pub type Mat3 = Matrix3<f64>;

/// Unit quaternion `Q = [η, q]` (2.2), scalar part first.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Quat {
    pub eta: f64,
    pub q: Vec3,
}

impl Default for Quat {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Quat {
    /// `Q_I` of (2.7).
    pub const IDENTITY: Quat = Quat {
        eta: 1.0,
        q: Vector3::new(0.0, 0.0, 0.0),
    };

    pub fn new(eta: f64, x: f64, y: f64, z: f64) -> Self {
        Self {
            eta,
            q: Vec3::new(x, y, z),
        }
    }

    pub fn from_array(a: [f64; 4]) -> Self {
        Self::new(a[0], a[1], a[2], a[3])
    }

    pub fn to_array(self) -> [f64; 4] {
        [self.eta, self.q.x, self.q.y, self.q.z]
    }

    /// Rotation by `angle` about the unit vector `axis`, (2.3).
    pub fn from_axis_angle(axis: Vec3, angle: f64) -> Self {
        let n = axis.norm();
        if n < 1e-15 {
            return Self::IDENTITY;
        }
        let (s, c) = (0.5 * angle).sin_cos();
        Self {
            eta: c,
            q: axis * (s / n),
        }
    }

    /// The product `Q1 ⊙ Q2`, (2.5).
    #[inline]
    pub fn mul(&self, rhs: &Quat) -> Quat {
        Quat {
            eta: self.eta * rhs.eta - self.q.dot(&rhs.q),
            q: rhs.q * self.eta + self.q * rhs.eta + self.q.cross(&rhs.q),
        }
    }

    /// `Q⁻¹ = [η, −q]`, (2.6) (the conjugate; equal to the inverse for unit Q).
    #[inline]
    pub fn inverse(&self) -> Quat {
        Quat {
            eta: self.eta,
            q: -self.q,
        }
    }

    pub fn norm(&self) -> f64 {
        (self.eta * self.eta + self.q.norm_squared()).sqrt()
    }

    /// Back onto the unit sphere (2.4); identity if degenerate or non-finite.
    #[inline]
    pub fn normalized(&self) -> Quat {
        let n = self.norm();
        if !(n.is_finite() && n > 1e-12) {
            return Self::IDENTITY;
        }
        Quat {
            eta: self.eta / n,
            q: self.q / n,
        }
    }

    /// The representative with η ≥ 0: `Q` and `−Q` are the same attitude
    /// (Section 2.3); this one is the rotation by at most π.
    #[inline]
    pub fn positive(&self) -> Quat {
        if self.eta < 0.0 {
            Quat {
                eta: -self.eta,
                q: -self.q,
            }
        } else {
            *self
        }
    }

    pub fn is_finite(&self) -> bool {
        self.eta.is_finite() && self.q.iter().all(|v| v.is_finite())
    }

    /// `R(Q)` of (2.12): `(η² − qᵀq) I + 2 q qᵀ + 2 η S(q)`.
    pub fn to_rotation(&self) -> Mat3 {
        let (e, q) = (self.eta, self.q);
        Mat3::identity() * (e * e - q.norm_squared())
            + q * q.transpose() * 2.0
            + skew(&q) * (2.0 * e)
    }

    /// `v_I = R(Q) v_B`, equal to (2.8) read the other way: `Q ⊙ [0, v] ⊙ Q⁻¹`.
    #[inline]
    pub fn rotate(&self, v: &Vec3) -> Vec3 {
        // v + 2η (q × v) + 2 q × (q × v): (2.12) applied without forming R.
        let t = self.q.cross(v) * 2.0;
        v + t * self.eta + self.q.cross(&t)
    }

    /// `v_B = R(Q)ᵀ v_I`, (2.8).
    #[inline]
    pub fn rotate_inverse(&self, v: &Vec3) -> Vec3 {
        self.inverse().rotate(v)
    }

    /// Quaternion of a rotation matrix (Shepperd's method; any R in SO(3)).
    pub fn from_rotation(r: &Mat3) -> Quat {
        let tr = r.trace();
        let q = if tr > 0.0 {
            let s = (tr + 1.0).sqrt() * 2.0;
            Quat::new(
                0.25 * s,
                (r[(2, 1)] - r[(1, 2)]) / s,
                (r[(0, 2)] - r[(2, 0)]) / s,
                (r[(1, 0)] - r[(0, 1)]) / s,
            )
        } else if r[(0, 0)] > r[(1, 1)] && r[(0, 0)] > r[(2, 2)] {
            let s = (1.0 + r[(0, 0)] - r[(1, 1)] - r[(2, 2)]).sqrt() * 2.0;
            Quat::new(
                (r[(2, 1)] - r[(1, 2)]) / s,
                0.25 * s,
                (r[(0, 1)] + r[(1, 0)]) / s,
                (r[(0, 2)] + r[(2, 0)]) / s,
            )
        } else if r[(1, 1)] > r[(2, 2)] {
            let s = (1.0 + r[(1, 1)] - r[(0, 0)] - r[(2, 2)]).sqrt() * 2.0;
            Quat::new(
                (r[(0, 2)] - r[(2, 0)]) / s,
                (r[(0, 1)] + r[(1, 0)]) / s,
                0.25 * s,
                (r[(1, 2)] + r[(2, 1)]) / s,
            )
        } else {
            let s = (1.0 + r[(2, 2)] - r[(0, 0)] - r[(1, 1)]).sqrt() * 2.0;
            Quat::new(
                (r[(1, 0)] - r[(0, 1)]) / s,
                (r[(0, 2)] + r[(2, 0)]) / s,
                (r[(1, 2)] + r[(2, 1)]) / s,
                0.25 * s,
            )
        };
        q.normalized().positive()
    }

    /// Euler angles (φ, θ, ψ) → Q, (2.9) (ZYX: `R = Rz(ψ) Ry(θ) Rx(φ)`).
    pub fn from_euler(roll: f64, pitch: f64, yaw: f64) -> Quat {
        let (sr, cr) = (0.5 * roll).sin_cos();
        let (sp, cp) = (0.5 * pitch).sin_cos();
        let (sy, cy) = (0.5 * yaw).sin_cos();
        Quat::new(
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        )
    }

    /// Q → Euler angles [φ, θ, ψ], (2.10). θ is clamped at ±π/2 (the
    /// singularity of Section 2.1) instead of returning NaN.
    pub fn to_euler(&self) -> [f64; 3] {
        let (e, x, y, z) = (self.eta, self.q.x, self.q.y, self.q.z);
        let roll = (2.0 * (e * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
        let pitch = (2.0 * (e * y - z * x)).clamp(-1.0, 1.0).asin();
        let yaw = (2.0 * (e * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
        [roll, pitch, yaw]
    }

    /// The rotation angle of this attitude, in [0, π].
    pub fn angle(&self) -> f64 {
        let p = self.positive();
        2.0 * p.q.norm().atan2(p.eta)
    }

    /// The attitude reached after turning at the body rate `omega` for `dt`:
    /// the exact solution of `Q̇ = ½ Q ⊙ [0, ω]` (4.7) for constant ω.
    #[inline]
    pub fn integrate_body_rate(&self, omega: &Vec3, dt: f64) -> Quat {
        let angle = omega.norm() * dt;
        let dq = if angle < 1e-9 {
            // second-order series of the exponential map near zero
            let h = omega * (0.5 * dt);
            Quat {
                eta: 1.0 - 0.5 * h.norm_squared(),
                q: h,
            }
        } else {
            Quat::from_axis_angle(*omega, angle)
        };
        self.mul(&dq).normalized()
    }
}

/// `S(x)` of Section 2.2: `S(x) y = x × y`.
#[inline]
pub fn skew(x: &Vec3) -> Mat3 {
    Mat3::new(0.0, -x.z, x.y, x.z, 0.0, -x.x, -x.y, x.x, 0.0)
}

/// `π_x = ‖x‖² I − x xᵀ` of (4.1): projection onto the plane orthogonal to x
/// (scaled by ‖x‖²).
#[inline]
pub fn proj_orthogonal(x: &Vec3, v: &Vec3) -> Vec3 {
    v * x.norm_squared() - x * x.dot(v)
}

/// Wraps an angle to (−π, π].
#[inline]
pub fn wrap_pi(a: f64) -> f64 {
    let mut a = a % core::f64::consts::TAU;
    if a > core::f64::consts::PI {
        a -= core::f64::consts::TAU;
    } else if a <= -core::f64::consts::PI {
        a += core::f64::consts::TAU;
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f64::consts::PI;

    fn rx(a: f64) -> Mat3 {
        Mat3::new(1.0, 0.0, 0.0, 0.0, a.cos(), -a.sin(), 0.0, a.sin(), a.cos())
    }
    fn ry(a: f64) -> Mat3 {
        Mat3::new(a.cos(), 0.0, a.sin(), 0.0, 1.0, 0.0, -a.sin(), 0.0, a.cos())
    }
    fn rz(a: f64) -> Mat3 {
        Mat3::new(a.cos(), -a.sin(), 0.0, a.sin(), a.cos(), 0.0, 0.0, 0.0, 1.0)
    }

    #[test]
    fn product_and_inverse_give_identity_2_7() {
        let q = Quat::from_euler(0.3, -0.4, 2.0);
        let i = q.mul(&q.inverse());
        assert!((i.eta - 1.0).abs() < 1e-15 && i.q.norm() < 1e-15);
        let i = q.inverse().mul(&q);
        assert!((i.eta - 1.0).abs() < 1e-15 && i.q.norm() < 1e-15);
    }

    #[test]
    fn product_composes_rotations() {
        let a = Quat::from_euler(0.1, 0.2, 0.3);
        let b = Quat::from_euler(-0.5, 0.4, 1.3);
        let m = (a.to_rotation() * b.to_rotation()) - a.mul(&b).to_rotation();
        assert!(m.norm() < 1e-14);
    }

    #[test]
    fn euler_2_9_is_zyx_and_2_10_inverts_it() {
        let (r, p, y) = (0.4, -0.7, 2.5);
        let q = Quat::from_euler(r, p, y);
        // (2.11) as the notes fix it: Rz(ψ) Ry(θ) Rx(φ).
        let expect = rz(y) * ry(p) * rx(r);
        assert!((q.to_rotation() - expect).norm() < 1e-14);
        let e = q.to_euler();
        assert!((e[0] - r).abs() < 1e-12 && (e[1] - p).abs() < 1e-12 && (e[2] - y).abs() < 1e-12);
        // Q_I for zero angles.
        assert_eq!(Quat::from_euler(0.0, 0.0, 0.0), Quat::IDENTITY);
    }

    #[test]
    fn rotation_2_12_matches_2_8_and_expanded_form() {
        let q = Quat::from_euler(-0.2, 0.9, -2.2);
        let v = Vec3::new(0.3, -1.0, 2.0);
        // (2.8): [0, v_B] = Q⁻¹ ⊙ [0, v_I] ⊙ Q
        let vi = Quat { eta: 0.0, q: v };
        let vb = q.inverse().mul(&vi).mul(&q);
        assert!(vb.eta.abs() < 1e-15);
        assert!((vb.q - q.to_rotation().transpose() * v).norm() < 1e-14);
        assert!((q.rotate_inverse(&v) - vb.q).norm() < 1e-14);
        assert!((q.rotate(&v) - q.to_rotation() * v).norm() < 1e-14);
        // The expanded matrix printed under (2.12).
        let (e, x, y, z) = (q.eta, q.q.x, q.q.y, q.q.z);
        let m = Mat3::new(
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - e * z),
            2.0 * (e * y + x * z),
            2.0 * (x * y + e * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - e * x),
            2.0 * (x * z - e * y),
            2.0 * (e * x + y * z),
            1.0 - 2.0 * (x * x + y * y),
        );
        assert!((q.to_rotation() - m).norm() < 1e-14);
        let r = q.to_rotation();
        assert!((r.transpose() * r - Mat3::identity()).norm() < 1e-14);
        assert!((r.determinant() - 1.0).abs() < 1e-14);
    }

    #[test]
    fn from_rotation_inverts_to_rotation_in_every_branch() {
        for (r, p, y) in [
            (0.1, 0.2, 0.3),
            (3.0, 0.1, 0.2),
            (0.1, 1.5, 3.0),
            (-3.1, -0.2, 3.1),
            (1.0, -1.0, -3.0),
        ] {
            let q = Quat::from_euler(r, p, y).positive();
            let back = Quat::from_rotation(&q.to_rotation());
            assert!((back.eta - q.eta).abs() < 1e-12 && (back.q - q.q).norm() < 1e-12);
        }
    }

    #[test]
    fn pitch_singularity_does_not_give_nan() {
        let q = Quat::from_euler(0.0, PI / 2.0, 0.0);
        let e = q.to_euler();
        assert!(e.iter().all(|v| v.is_finite()));
        assert!((e[1] - PI / 2.0).abs() < 1e-6);
    }

    #[test]
    fn integration_of_a_constant_rate_is_exact() {
        let omega = Vec3::new(0.0, 0.0, 1.0);
        let mut q = Quat::IDENTITY;
        for _ in 0..1000 {
            q = q.integrate_body_rate(&omega, 0.001);
        }
        assert!((q.to_euler()[2] - 1.0).abs() < 1e-12);
    }

    #[test]
    fn projection_4_1_is_orthogonal() {
        let x = Vec3::new(0.1, 0.2, 1.0);
        let v = Vec3::new(0.5, -0.3, 0.8);
        assert!(proj_orthogonal(&x, &v).dot(&x).abs() < 1e-14);
    }

    #[test]
    fn wrap_pi_range() {
        assert!((wrap_pi(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_pi(-3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap_pi(0.5) - 0.5).abs() < 1e-15);
    }
}
