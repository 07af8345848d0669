//! The mixer: the inverse of the allocation (3.4)–(3.7), from the body
//! torque τ and the collective thrust 𝒯 to the motor speeds ϖ_i, with a
//! documented saturation policy.
//!
//! In squared speeds `u_i = ϖ_i²` the allocation is linear and its rows are
//! orthogonal, so the inverse is exact:
//! `u_i = 𝒯/(4b) + (r_i τ_φ + p_i τ_θ)·√2/(4db) + y_i τ_ψ/(4κ)` with
//! r = (−1, 1, 1, −1), p = (1, −1, 1, −1), y = (1, 1, −1, −1) (motor order of
//! [`crate::model`]: PX4 Quad X).
//!
//! Armed, every `u_i` must lie in `[ϖ_idle², ϖ_max²]`. With
//! `mixer.prioritize_attitude` (the default) the command is realised in this
//! order of sacrifice:
//! 1. the collective moves (up or down) as far as needed to fit the roll/pitch
//!    part: roll/pitch authority is kept at the cost of thrust;
//! 2. yaw is scaled down (not the collective) until it fits: yaw is given up
//!    first (`YAW_REDUCED`);
//! 3. only if roll/pitch alone spans more than the speed range, roll/pitch are
//!    scaled to fit it exactly and yaw is dropped.
//!
//! Without it, each `u_i` is simply clamped. Any limit that acted sets
//! `SATURATED`. Non-finite input gives idle (armed) or stopped (disarmed)
//! motors and `FAILSAFE`. Disarmed, the motors are 0.

use crate::flags::actuator_flags;

use crate::config::MixerConfig;
use crate::math::Vec3;
use crate::model::Vehicle;

const ROLL: [f64; 4] = [-1.0, 1.0, 1.0, -1.0];
const PITCH: [f64; 4] = [1.0, -1.0, 1.0, -1.0];
const YAW: [f64; 4] = [1.0, 1.0, -1.0, -1.0];

/// Finite input beyond this (N·m or N) is clamped before mixing, so that the
/// arithmetic stays finite; it saturates the motors anyway.
const INPUT_ENVELOPE: f64 = 1e6;

/// What the mixer commands and which limits it hit.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MixerOutput {
    /// ϖ_i, rad/s, in [ϖ_idle, ϖ_max] armed, 0 disarmed.
    pub motor_rad_s: [f64; 4],
    /// `ipc_types::actuator_flags` bits: ARMED, SATURATED, YAW_REDUCED, FAILSAFE.
    pub flags: u32,
    /// Some limit acted: the command is not realised exactly.
    pub saturated: bool,
    /// Yaw torque was scaled down (or dropped).
    pub yaw_reduced: bool,
    /// Roll/pitch torque was scaled down.
    pub roll_pitch_reduced: bool,
    /// The collective differs from the commanded thrust.
    pub collective_shifted: bool,
    /// The input was not finite: safe motor command.
    pub input_invalid: bool,
    /// τ and 𝒯 that the motor speeds produce, (3.4)–(3.7).
    pub torque_nm: Vec3,
    pub thrust_n: f64,
}

/// Inverse allocation with limits (see the module doc).
#[derive(Debug, Clone, PartialEq)]
pub struct Mixer {
    vehicle: Vehicle,
    /// ϖ_idle², ϖ_max²
    u_min: f64,
    u_max: f64,
    prioritize_attitude: bool,
}

impl Mixer {
    pub fn new(vehicle: &Vehicle, c: &MixerConfig) -> Self {
        let idle = vehicle.motor_idle_rad_s.max(0.0);
        let max = vehicle.motor_max_rad_s.max(idle);
        Self {
            vehicle: *vehicle,
            u_min: idle * idle,
            u_max: max * max,
            prioritize_attitude: c.prioritize_attitude,
        }
    }

    /// The unconstrained inverse of (3.4)–(3.7): ϖ_i² (may be negative or
    /// beyond ϖ_max²).
    #[inline]
    pub fn inverse_allocation(&self, torque_nm: &Vec3, thrust_n: f64) -> [f64; 4] {
        let (rp, yw, c) = self.parts(torque_nm, thrust_n);
        [0, 1, 2, 3].map(|i| c + rp[i] + yw[i])
    }

    /// Roll/pitch part, yaw part and collective of the inverse, in ϖ².
    #[inline]
    fn parts(&self, torque_nm: &Vec3, thrust_n: f64) -> ([f64; 4], [f64; 4], f64) {
        let v = &self.vehicle;
        let l = v.d * v.b / core::f64::consts::SQRT_2;
        let (r, p, y) = (
            torque_nm.x / (4.0 * l),
            torque_nm.y / (4.0 * l),
            torque_nm.z / (4.0 * v.kappa),
        );
        let rp = [0, 1, 2, 3].map(|i| ROLL[i] * r + PITCH[i] * p);
        let yw = YAW.map(|s| s * y);
        (rp, yw, thrust_n / (4.0 * v.b))
    }

    /// Motor speeds for τ and 𝒯 (see the module doc for the policy).
    #[inline]
    pub fn mix(&self, torque_nm: &Vec3, thrust_n: f64, armed: bool) -> MixerOutput {
        let finite = torque_nm.iter().all(|v| v.is_finite()) && thrust_n.is_finite();
        if !armed || !finite {
            let w = if armed { self.u_min.sqrt() } else { 0.0 };
            let mut out = self.finish([w * w; 4], armed);
            out.input_invalid = !finite;
            if !finite {
                out.flags |= actuator_flags::FAILSAFE;
            }
            return out;
        }
        let env = INPUT_ENVELOPE;
        let tau = torque_nm.map(|v| v.clamp(-env, env));
        let thrust = thrust_n.clamp(0.0, env);
        let (mut rp, mut yw, c) = self.parts(&tau, thrust);
        let (lo, hi) = (self.u_min, self.u_max);
        let range = hi - lo;
        let mut rp_reduced = false;
        let mut yaw_reduced = false;

        let u = if self.prioritize_attitude {
            let span = max4(&rp) - min4(&rp);
            if span > range {
                // 3. roll/pitch alone do not fit: scale them, drop yaw
                let s = range / span;
                rp = rp.map(|v| v * s);
                rp_reduced = true;
                if yw.iter().any(|v| *v != 0.0) {
                    yaw_reduced = true;
                }
                yw = [0.0; 4];
            }
            // 1. the collective moves to fit roll/pitch
            let c_lo = lo - min4(&rp);
            let c_hi = hi - max4(&rp);
            let c_fit = c.clamp(c_lo, c_hi.max(c_lo));
            // 2. yaw scaled by the largest k ∈ [0, 1] that fits
            let base = [0, 1, 2, 3].map(|i| c_fit + rp[i]);
            let mut k: f64 = 1.0;
            for i in 0..4 {
                if yw[i] > 0.0 {
                    k = k.min((hi - base[i]) / yw[i]);
                } else if yw[i] < 0.0 {
                    k = k.min((lo - base[i]) / yw[i]);
                }
            }
            let k = k.clamp(0.0, 1.0);
            if k < 1.0 {
                yaw_reduced = true;
            }
            [0, 1, 2, 3].map(|i| (base[i] + k * yw[i]).clamp(lo, hi))
        } else {
            [0, 1, 2, 3].map(|i| (c + rp[i] + yw[i]).clamp(lo, hi))
        };
        let mut out = self.finish(u, true);
        let wanted = [0, 1, 2, 3].map(|i| c + rp[i] + yw[i]);
        let tol = 1e-9 * hi;
        out.collective_shifted = ((u.iter().sum::<f64>() - 4.0 * c) / 4.0).abs() > tol;
        out.roll_pitch_reduced = rp_reduced;
        out.yaw_reduced = yaw_reduced;
        out.saturated = rp_reduced
            || yaw_reduced
            || out.collective_shifted
            || (0..4).any(|i| (u[i] - wanted[i]).abs() > tol);
        if out.saturated {
            out.flags |= actuator_flags::SATURATED;
        }
        if out.yaw_reduced {
            out.flags |= actuator_flags::YAW_REDUCED;
        }
        out
    }

    fn finish(&self, u: [f64; 4], armed: bool) -> MixerOutput {
        let (torque_nm, thrust_n) = self.vehicle.allocation(&u);
        MixerOutput {
            motor_rad_s: u.map(|v| v.max(0.0).sqrt()),
            flags: if armed { actuator_flags::ARMED } else { 0 },
            torque_nm,
            thrust_n,
            ..MixerOutput::default()
        }
    }
}

#[inline]
fn max4(a: &[f64; 4]) -> f64 {
    a[0].max(a[1]).max(a[2].max(a[3]))
}

#[inline]
fn min4(a: &[f64; 4]) -> f64 {
    a[0].min(a[1]).min(a[2].min(a[3]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_config::Config;
    use proptest::prelude::*;

    fn setup(prioritize: bool) -> (Vehicle, Mixer) {
        let c = Config::default_config();
        let v = Vehicle::from_config(&c.vehicle);
        let m = Mixer::new(
            &v,
            &MixerConfig {
                prioritize_attitude: prioritize,
            },
        );
        (v, m)
    }

    #[test]
    fn round_trip_is_exact_when_unsaturated() {
        let (v, m) = setup(true);
        let w = v.weight_n();
        for (tau, t) in [
            (Vec3::new(0.0, 0.0, 0.0), w),
            (Vec3::new(0.3, -0.2, 0.05), w),
            (Vec3::new(-0.8, 0.6, -0.1), 1.3 * w),
            (Vec3::new(0.01, 0.02, 0.003), 0.7 * w),
        ] {
            let out = m.mix(&tau, t, true);
            assert!(!out.saturated, "{tau:?} {t}: {out:?}");
            let u = out.motor_rad_s.map(|x| x * x);
            let (tau2, t2) = v.allocation(&u);
            for i in 0..3 {
                assert!(
                    (tau2[i] - tau[i]).abs() <= 1e-9 * tau.norm().max(1e-3),
                    "{tau2:?}"
                );
            }
            assert!((t2 - t).abs() <= 1e-9 * t);
            assert_eq!(out.flags, actuator_flags::ARMED);
        }
    }

    #[test]
    fn inverse_allocation_inverts_3_4_to_3_7() {
        let (v, m) = setup(true);
        let u = m.inverse_allocation(&Vec3::new(1.0, -2.0, 0.5), 30.0);
        let (tau, t) = v.allocation(&u);
        assert!((tau - Vec3::new(1.0, -2.0, 0.5)).norm() < 1e-12 && (t - 30.0).abs() < 1e-12);
    }

    #[test]
    fn yaw_is_given_up_first_and_roll_pitch_kept() {
        let (v, m) = setup(true);
        let w = v.weight_n();
        // roll/pitch feasible, yaw far beyond what the motors can do
        let tau = Vec3::new(0.5, -0.3, 2.0);
        let out = m.mix(&tau, w, true);
        assert!(
            out.saturated && out.yaw_reduced && !out.roll_pitch_reduced,
            "{out:?}"
        );
        assert!((out.torque_nm.x - 0.5).abs() < 1e-9 && (out.torque_nm.y + 0.3).abs() < 1e-9);
        assert!(out.torque_nm.z > 0.0 && out.torque_nm.z < 2.0);
        assert!(
            (out.thrust_n - w).abs() < 1e-9,
            "collective kept: {}",
            out.thrust_n
        );
        assert_eq!(
            out.flags,
            actuator_flags::ARMED | actuator_flags::SATURATED | actuator_flags::YAW_REDUCED
        );
        // without the policy, plain clamping loses roll/pitch accuracy
        let (_, plain) = setup(false);
        let p = plain.mix(&tau, w, true);
        assert!(p.saturated && (p.torque_nm.x - 0.5).abs() > 1e-3);
    }

    #[test]
    fn collective_moves_to_keep_roll_pitch() {
        let (_, m) = setup(true);
        // zero thrust armed with a roll command: the collective rises
        let out = m.mix(&Vec3::new(0.4, 0.0, 0.0), 0.0, true);
        assert!(out.collective_shifted && out.saturated && !out.roll_pitch_reduced);
        assert!((out.torque_nm.x - 0.4).abs() < 1e-9);
        // full thrust with a pitch command: the collective drops
        let out = m.mix(&Vec3::new(0.0, 0.8, 0.0), 1e3, true);
        assert!((out.torque_nm.y - 0.8).abs() < 1e-9 && out.collective_shifted);
    }

    #[test]
    fn roll_pitch_scaled_when_they_cannot_fit() {
        let (v, m) = setup(true);
        let out = m.mix(&Vec3::new(20.0, 10.0, 0.1), v.weight_n(), true);
        assert!(out.roll_pitch_reduced && out.yaw_reduced && out.saturated);
        // direction kept
        let ratio = out.torque_nm.x / out.torque_nm.y;
        assert!((ratio - 2.0).abs() < 1e-9, "{out:?}");
    }

    #[test]
    fn disarmed_and_invalid() {
        let (v, m) = setup(true);
        let out = m.mix(&Vec3::new(0.1, 0.0, 0.0), v.weight_n(), false);
        assert_eq!(out.motor_rad_s, [0.0; 4]);
        assert_eq!(out.flags, 0);
        let out = m.mix(&Vec3::new(f64::NAN, 0.0, 0.0), v.weight_n(), true);
        assert_eq!(out.motor_rad_s, [v.motor_idle_rad_s; 4]);
        assert!(out.input_invalid);
        assert_eq!(out.flags, actuator_flags::ARMED | actuator_flags::FAILSAFE);
    }

    proptest! {
        #[test]
        fn motors_always_in_range(
            tx in prop_oneof![any::<f64>(), -10.0..10.0f64],
            ty in prop_oneof![any::<f64>(), -10.0..10.0f64],
            tz in prop_oneof![any::<f64>(), -1.0..1.0f64],
            t in prop_oneof![any::<f64>(), -10.0..100.0f64],
            armed in any::<bool>(),
            prioritize in any::<bool>(),
        ) {
            let (v, m) = setup(prioritize);
            let out = m.mix(&Vec3::new(tx, ty, tz), t, armed);
            for w in out.motor_rad_s {
                prop_assert!(w.is_finite());
                if armed {
                    prop_assert!(w >= v.motor_idle_rad_s * (1.0 - 1e-12) && w <= v.motor_max_rad_s * (1.0 + 1e-12));
                } else {
                    prop_assert!(w == 0.0);
                }
            }
            prop_assert!(out.torque_nm.iter().all(|x| x.is_finite()) && out.thrust_n.is_finite());
        }
    }
}
