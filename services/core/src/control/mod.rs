//! Attitude control, Chapters 5–6: the RC mapping (5.1)–(5.4) and arming
//! ([`rc`]), the three attitude controllers of Chapter 6 ([`pd_like`] (6.10),
//! [`pid_like`] (6.13), [`nested`] (6.19)/(6.20)) behind one interface
//! ([`AttitudeController`]), the mixer that inverts (3.4)–(3.7) ([`mixer`])
//! and the PWM map (5.5) ([`pwm`]).
//!
//! All of it is pure: a `step` takes plain values, allocates nothing and
//! returns plain values. Non-finite input never produces non-finite output.
//!
//! The sign of `Q_e` (Section 2.3: `Q_e` and `−Q_e` are one attitude):
//! - PD-like and PID-like use the representative with `η_e ≥ 0`, i.e. they
//!   always turn the short way (at most 180°). The thesis uses `q_e` as it
//!   comes and accepts the unwinding; here that would bite for a reason the
//!   thesis does not meet: (5.4) wraps ψ_d to (−π, π], and at the wrap
//!   [`Quat::from_euler`] flips the sign of `Q_d`, so the raw `q_e` would
//!   suddenly ask for a full turn the other way. The price is a switch of
//!   the torque direction at exactly 180° of error, where both choices are
//!   equally good.
//! - Nested uses `η_e q_e`, which is the same for `Q_e` and `−Q_e`: no
//!   choice is needed.

pub mod mixer;
pub mod nested;
pub mod pd_like;
pub mod pid_like;
pub mod pwm;
pub mod rc;

#[cfg(test)]
mod closed_loop_tests;

pub use mixer::{Mixer, MixerOutput};
pub use nested::Nested;
pub use pd_like::PdLike;
pub use pid_like::PidLike;
pub use pwm::PwmMap;
pub use rc::{ArmEvent, RcInput, RcMapper, RcReference};

use crate::config::{ControllerConfig, ControllerKind};
use crate::math::{Quat, Vec3};

/// A step longer than this (a stalled process) is integrated as this long,
/// and the nested controller's derivative restarts.
pub const MAX_DT_S: f64 = 0.1;

/// (6.2): `Q̂_e = Q_d⁻¹ ⊙ Q̂`.
#[inline]
pub fn attitude_error(q_desired: &Quat, q_hat: &Quat) -> Quat {
    q_desired.inverse().mul(q_hat)
}

/// Whether the integrators may run: armed and airborne, i.e. the thrust
/// command above `airborne_thrust_ratio · m g` (a vehicle standing on the
/// ground cannot follow its reference and would wind up).
#[inline]
pub fn integrators_enabled(
    armed: bool,
    thrust_n: f64,
    weight_n: f64,
    airborne_thrust_ratio: f64,
) -> bool {
    armed && thrust_n.is_finite() && thrust_n > airborne_thrust_ratio * weight_n
}

/// What a controller gets per attitude sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlInput {
    /// Q̂ from the observer, body → NED.
    pub q_hat: Quat,
    /// ω_B − b̂, rad/s.
    pub rate_rad_s: Vec3,
    /// Q_d from the RC mapping.
    pub q_desired: Quat,
    /// Time since the previous sample, s.
    pub dt_s: f64,
    /// Run the integrators this cycle ([`integrators_enabled`]).
    pub integrate: bool,
    /// The mixer could not realise the previous command: hold the integrators.
    pub output_saturated_last_cycle: bool,
}

/// What a controller returns. `Default` is the safe command: zero torque,
/// not valid.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ControlOutput {
    /// τ, clamped to `controller.torque_limit_nm`, N·m.
    pub torque_nm: Vec3,
    /// The integral terms' torque contribution, N·m (PID-like: both
    /// integrals; nested: `K_p` times the integral of (6.19)).
    pub integral_nm: Vec3,
    /// An integral sits at its limit, or was held this cycle because the
    /// output saturated.
    pub integrator_limited: bool,
    /// Some axis of τ was clamped to the torque limit.
    pub torque_limited: bool,
    /// False when the input was not finite/usable: the torque is then zero.
    pub valid: bool,
    /// Q̂_e of (6.2) as used (η_e ≥ 0 representative).
    pub attitude_error: Quat,
    /// ω_d of the outer loop (6.19), rad/s (nested law; zero for the others).
    pub rate_setpoint_rad_s: Vec3,
}

/// A usable input: unit quaternions, finite rate, dt in (0, MAX_DT_S].
#[derive(Debug, Clone, Copy)]
pub(crate) struct Checked {
    pub q_hat: Quat,
    pub q_desired: Quat,
    pub rate: Vec3,
    pub dt: f64,
    /// dt was capped at MAX_DT_S.
    pub long_gap: bool,
}

/// Quaternions must be finite with a norm within 10 % of one (they are then
/// normalized); the rate finite; dt finite and > 0.
pub(crate) fn check_input(i: &ControlInput) -> Option<Checked> {
    let unit = |q: &Quat| {
        let n = q.norm();
        (q.is_finite() && (0.9..=1.1).contains(&n)).then(|| q.normalized())
    };
    let q_hat = unit(&i.q_hat)?;
    let q_desired = unit(&i.q_desired)?;
    if !(i.rate_rad_s.iter().all(|v| v.is_finite()) && i.dt_s.is_finite() && i.dt_s > 0.0) {
        return None;
    }
    Some(Checked {
        q_hat,
        q_desired,
        rate: i.rate_rad_s,
        dt: i.dt_s.min(MAX_DT_S),
        long_gap: i.dt_s > MAX_DT_S,
    })
}

/// Clamps each axis of `u` to `±limit`; which axes were clamped.
#[inline]
pub(crate) fn clamp_axes(u: &Vec3, limit: &Vec3) -> (Vec3, [bool; 3]) {
    let mut out = *u;
    let mut hit = [false; 3];
    for i in 0..3 {
        if out[i] > limit[i] {
            out[i] = limit[i];
            hit[i] = true;
        } else if out[i] < -limit[i] {
            out[i] = -limit[i];
            hit[i] = true;
        }
    }
    (out, hit)
}

/// One anti-windup integration step of one axis of an integral's output
/// contribution `c`: add `dc` unless that pushes further into a saturated
/// output (`saturated` with `dc` of the sign of `u`, the output before
/// clamping), then clamp `c` to `±limit`. Returns whether the integral was
/// held or clamped.
#[inline]
pub(crate) fn integrate_axis(c: &mut f64, dc: f64, saturated: bool, u: f64, limit: f64) -> bool {
    if saturated && dc * u > 0.0 {
        return true;
    }
    let limit = if limit.is_nan() { 0.0 } else { limit.abs() };
    let next = *c + dc;
    *c = next.clamp(-limit, limit);
    next.abs() > limit
}

/// The three control laws of Chapter 6 behind one interface, built from the
/// configuration and stepped once per attitude sample.
#[derive(Debug, Clone)]
pub enum AttitudeController {
    PdLike(PdLike),
    PidLike(PidLike),
    Nested(Nested),
}

impl AttitudeController {
    /// The law `kind` with the gains and limits of `c`.
    pub fn new(kind: ControllerKind, c: &ControllerConfig) -> Self {
        match kind {
            ControllerKind::Pd => Self::PdLike(PdLike::new(&c.pd, c.torque_limit_nm)),
            ControllerKind::Pid => Self::PidLike(PidLike::new(&c.pid, c.torque_limit_nm)),
            ControllerKind::Nested => Self::Nested(Nested::new(&c.nested, c.torque_limit_nm)),
        }
    }

    /// The law named by `controller.kind`.
    pub fn from_config(c: &ControllerConfig) -> Self {
        Self::new(c.kind, c)
    }

    /// One control cycle.
    #[inline]
    pub fn step(&mut self, input: &ControlInput) -> ControlOutput {
        match self {
            Self::PdLike(c) => c.step(input),
            Self::PidLike(c) => c.step(input),
            Self::Nested(c) => c.step(input),
        }
    }

    /// Clears integrators and derivative memory (on disarm and on arm).
    pub fn reset(&mut self) {
        match self {
            Self::PdLike(_) => {}
            Self::PidLike(c) => c.reset(),
            Self::Nested(c) => c.reset(),
        }
    }

    pub fn kind(&self) -> ControllerKind {
        match self {
            Self::PdLike(_) => ControllerKind::Pd,
            Self::PidLike(_) => ControllerKind::Pid,
            Self::Nested(_) => ControllerKind::Nested,
        }
    }

    /// The id of `ipc_types::controller_id` for `ControlSample::controller_id`.
    pub fn controller_id(&self) -> u32 {
        match self {
            Self::PdLike(_) => crate::flags::controller_id::PD_LIKE,
            Self::PidLike(_) => crate::flags::controller_id::PID_LIKE,
            Self::Nested(_) => crate::flags::controller_id::NESTED,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_config::Config;

    fn input(q_hat: Quat, rate: Vec3) -> ControlInput {
        ControlInput {
            q_hat,
            rate_rad_s: rate,
            q_desired: Quat::IDENTITY,
            dt_s: 0.001,
            integrate: true,
            output_saturated_last_cycle: false,
        }
    }

    fn all() -> [AttitudeController; 3] {
        let c = Config::default_config().controller;
        [
            AttitudeController::new(ControllerKind::Pd, &c),
            AttitudeController::new(ControllerKind::Pid, &c),
            AttitudeController::new(ControllerKind::Nested, &c),
        ]
    }

    #[test]
    fn error_6_2_matches_the_printed_components() {
        let qd = Quat::from_euler(0.2, -0.1, 1.0);
        let q = Quat::from_euler(-0.3, 0.4, 0.5);
        let e = attitude_error(&qd, &q);
        // (6.2): η_e = η_d η + qᵀ q_d, q_e = η_d q − η q_d − q_d × q
        let eta = qd.eta * q.eta + q.q.dot(&qd.q);
        let v = q.q * qd.eta - qd.q * q.eta - qd.q.cross(&q.q);
        assert!((e.eta - eta).abs() < 1e-15 && (e.q - v).norm() < 1e-15);
        // R_e = R_dᵀ R
        let re = qd.to_rotation().transpose() * q.to_rotation();
        assert!((e.to_rotation() - re).norm() < 1e-14);
    }

    #[test]
    fn kinds_and_ids() {
        let [a, b, c] = all();
        assert_eq!(
            (a.kind(), b.kind(), c.kind()),
            (
                ControllerKind::Pd,
                ControllerKind::Pid,
                ControllerKind::Nested
            )
        );
        assert_eq!(
            [a.controller_id(), b.controller_id(), c.controller_id()],
            [0, 1, 2]
        );
        let d = Config::default_config().controller;
        assert_eq!(AttitudeController::from_config(&d).kind(), d.kind);
    }

    #[test]
    fn every_law_opposes_an_error_and_a_rate() {
        for mut c in all() {
            // rolled right (+x) by 10°: torque must roll left
            let q = Quat::from_axis_angle(Vec3::x(), 10f64.to_radians());
            let out = c.step(&input(q, Vec3::zeros()));
            assert!(out.valid && out.torque_nm.x < 0.0, "{:?} {out:?}", c.kind());
            assert!(out.torque_nm.y.abs() < 1e-12 && out.torque_nm.z.abs() < 1e-12);
            c.reset();
            // yawing right at 1 rad/s, at the reference: torque must yaw left
            let out = c.step(&input(Quat::IDENTITY, Vec3::new(0.0, 0.0, 1.0)));
            assert!(out.torque_nm.z < 0.0, "{:?} {out:?}", c.kind());
        }
    }

    #[test]
    fn non_finite_input_gives_zero_torque_flagged_invalid() {
        let bad = [
            input(Quat::new(f64::NAN, 0.0, 0.0, 0.0), Vec3::zeros()),
            input(Quat::IDENTITY, Vec3::new(f64::INFINITY, 0.0, 0.0)),
            ControlInput {
                dt_s: f64::NAN,
                ..input(Quat::IDENTITY, Vec3::zeros())
            },
            ControlInput {
                dt_s: 0.0,
                ..input(Quat::IDENTITY, Vec3::zeros())
            },
            ControlInput {
                q_desired: Quat::new(0.0, 0.0, 0.0, 0.0),
                ..input(Quat::IDENTITY, Vec3::zeros())
            },
        ];
        for mut c in all() {
            let q = Quat::from_axis_angle(Vec3::y(), 0.3);
            for _ in 0..100 {
                c.step(&input(q, Vec3::new(0.1, 0.2, 0.3)));
            }
            let good = c.clone().step(&input(q, Vec3::zeros()));
            for b in &bad {
                let out = c.step(b);
                assert!(!out.valid && out.torque_nm == Vec3::zeros(), "{out:?}");
                assert!(out.integral_nm.iter().all(|v| v.is_finite()));
            }
            // the state survived the bad samples
            let after = c.step(&input(q, Vec3::zeros()));
            assert!(after.valid && after.torque_nm.iter().all(|v| v.is_finite()));
            assert!((after.integral_nm - good.integral_nm).norm() < 1e-6);
        }
    }

    #[test]
    fn torque_is_clamped_to_the_limit() {
        let lim = Config::default_config().controller.torque_limit_nm;
        for mut c in all() {
            let q = Quat::from_axis_angle(Vec3::new(1.0, 1.0, 1.0), 3.0);
            let out = c.step(&input(q, Vec3::new(50.0, -50.0, 50.0)));
            assert!(out.torque_limited, "{:?}", c.kind());
            for (t, l) in out.torque_nm.iter().zip(lim) {
                assert!(t.abs() <= l + 1e-15);
            }
        }
    }

    #[test]
    fn short_way_round_at_the_yaw_wrap() {
        // Q_d at ψ_d = 179.9° and −179.9° (opposite quaternion signs) while
        // the vehicle sits at 180°: PD/PID both turn by 0.1° the short way.
        let q = Quat::from_euler(0.0, 0.0, core::f64::consts::PI);
        for kind in [ControllerKind::Pd, ControllerKind::Pid] {
            for (yd, sign) in [(179.9f64, 1.0), (-179.9, -1.0)] {
                let mut c = AttitudeController::new(kind, &Config::default_config().controller);
                let mut i = input(q, Vec3::zeros());
                i.q_desired = Quat::from_euler(0.0, 0.0, yd.to_radians());
                let out = c.step(&i);
                // vehicle is 0.1° past ψ_d in the + direction for 179.9 → yaw back (−)
                assert!(out.attitude_error.eta > 0.99, "{out:?}");
                assert!(out.torque_nm.z * sign < 0.0, "{kind:?} {yd}: {out:?}");
                assert!(out.torque_nm.z.abs() < 0.01);
            }
        }
    }

    #[test]
    fn integrators_only_when_armed_and_airborne() {
        let w = 13.65;
        assert!(!integrators_enabled(false, 20.0, w, 0.5));
        assert!(!integrators_enabled(true, 0.4 * w, w, 0.5));
        assert!(integrators_enabled(true, 0.6 * w, w, 0.5));
        assert!(!integrators_enabled(true, f64::NAN, w, 0.5));
    }
}
