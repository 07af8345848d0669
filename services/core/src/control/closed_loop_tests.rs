//! The controllers of Chapter 6 against the rigid body (3.10)/(3.11) with
//! the Table 3.3 inertia: RK4 of `Q̇ = ½ Q ⊙ [0, ω]` ([`attitude_rate`]) and
//! `I ω̇ = −ω × I ω + τ` ([`Vehicle::angular_acceleration`]), the true
//! attitude and rate fed to the controller at 1 kHz, τ held between samples
//! (zero-order hold) and passed through the mixer at hover thrust (so the
//! yaw authority the motors really have, and the saturation feedback, are in
//! the loop).

use super::*;
use crate::config::{ControllerConfig, MixerConfig};
use crate::model::{attitude_rate, Vehicle};
use crate::test_config::Config;

const KINDS: [ControllerKind; 3] = [
    ControllerKind::Pd,
    ControllerKind::Pid,
    ControllerKind::Nested,
];

fn qaxpy(q: &Quat, dq: &Quat, h: f64) -> Quat {
    Quat {
        eta: q.eta + dq.eta * h,
        q: q.q + dq.q * h,
    }
}

/// One RK4 step of (3.10)/(3.11) with the torque `tau(Q, ω)` evaluated at
/// each stage (a constant closure is the zero-order hold).
fn rk4(
    v: &Vehicle,
    q: &Quat,
    w: &Vec3,
    h: f64,
    tau: impl Fn(&Quat, &Vec3) -> Vec3,
) -> (Quat, Vec3) {
    let f = |q: &Quat, w: &Vec3| (attitude_rate(q, w), v.angular_acceleration(w, &tau(q, w)));
    let (k1q, k1w) = f(q, w);
    let (k2q, k2w) = f(&qaxpy(q, &k1q, 0.5 * h), &(w + k1w * (0.5 * h)));
    let (k3q, k3w) = f(&qaxpy(q, &k2q, 0.5 * h), &(w + k2w * (0.5 * h)));
    let (k4q, k4w) = f(&qaxpy(q, &k3q, h), &(w + k3w * h));
    let dq = Quat {
        eta: k1q.eta + 2.0 * k2q.eta + 2.0 * k3q.eta + k4q.eta,
        q: k1q.q + k2q.q * 2.0 + k3q.q * 2.0 + k4q.q,
    };
    (
        qaxpy(q, &dq, h / 6.0).normalized(),
        w + (k1w + k2w * 2.0 + k3w * 2.0 + k4w) * (h / 6.0),
    )
}

fn config() -> Config {
    Config::thesis_config()
}

/// Controller + mixer + rigid body, stepped at the controller rate.
struct Loop {
    vehicle: Vehicle,
    controller: AttitudeController,
    mixer: Mixer,
    q: Quat,
    w: Vec3,
    saturated: bool,
}

impl Loop {
    fn new(kind: ControllerKind, c: &ControllerConfig, q0: Quat) -> Self {
        let cfg = config();
        let vehicle = Vehicle::from_config(&cfg.vehicle);
        Self {
            vehicle,
            controller: AttitudeController::new(kind, c),
            mixer: Mixer::new(&vehicle, &cfg.mixer),
            q: q0,
            w: Vec3::zeros(),
            saturated: false,
        }
    }

    /// One 1 kHz cycle with an external disturbance torque.
    fn step(&mut self, q_desired: &Quat, disturbance: &Vec3) -> ControlOutput {
        let dt = 1e-3;
        let out = self.controller.step(&ControlInput {
            q_hat: self.q,
            rate_rad_s: self.w,
            q_desired: *q_desired,
            dt_s: dt,
            integrate: true,
            output_saturated_last_cycle: self.saturated,
        });
        let m = self
            .mixer
            .mix(&out.torque_nm, self.vehicle.weight_n(), true);
        self.saturated = m.saturated;
        let tau = m.torque_nm + disturbance;
        (self.q, self.w) = rk4(&self.vehicle, &self.q, &self.w, dt, |_, _| tau);
        out
    }

    fn error_deg(&self, q_desired: &Quat) -> f64 {
        attitude_error(q_desired, &self.q).angle().to_degrees()
    }
}

/// Time (s) after which the error stays below `tol_deg` until `t_end_s`, or
/// None if it is above at the end.
fn settle_time(
    kind: ControllerKind,
    q0: Quat,
    q_d: Quat,
    t_end_s: f64,
    tol_deg: f64,
) -> Option<f64> {
    let mut l = Loop::new(kind, &config().controller, q0);
    let mut last_above = Some(0.0);
    let n = (t_end_s * 1000.0) as usize;
    for k in 0..n {
        l.step(&q_d, &Vec3::zeros());
        if l.error_deg(&q_d) >= tol_deg {
            last_above = Some((k + 1) as f64 * 1e-3);
        }
    }
    match last_above {
        Some(t) if t >= t_end_s - 1e-9 => None,
        t => t,
    }
}

#[test]
fn each_controller_removes_a_30_degree_error() {
    let a = 30f64.to_radians();
    let starts = [
        ("roll", Quat::from_axis_angle(Vec3::x(), a)),
        ("pitch", Quat::from_axis_angle(Vec3::y(), -a)),
        ("yaw", Quat::from_axis_angle(Vec3::z(), a)),
        (
            "combined",
            Quat::from_axis_angle(Vec3::new(1.0, -1.0, 1.0), a),
        ),
    ];
    for kind in KINDS {
        for (name, q0) in starts {
            // the PID's ∫ω term remembers the start attitude and its ∫q_e term
            // removes the resulting offset slowly (pid_like module doc)
            let (t_end, bound) = match kind {
                ControllerKind::Pid => (12.0, 8.0),
                _ => (6.0, 3.0),
            };
            let t = settle_time(kind, q0, Quat::IDENTITY, t_end, 1.0);
            println!("{kind:?} {name}: below 1° after {t:?} s");
            let t = t.unwrap_or_else(|| panic!("{kind:?} {name}: not settled"));
            assert!(t < bound, "{kind:?} {name}: {t} s");
        }
    }
}

#[test]
fn pd_lyapunov_function_6_8_never_increases() {
    // Theorem 6.1 is about the continuous closed loop (6.7) without a torque
    // limit: evaluate (6.10) at every RK4 stage (no zero-order hold, which
    // would inject O(h²) energy per step that the theorem does not cover),
    // h = 0.1 ms. What remains is RK4 truncation and rounding: allowed
    // 1e−12 relative per step.
    let cfg = config();
    let v = Vehicle::from_config(&cfg.vehicle);
    let pd = PdLike::new(&cfg.controller.pd, [1e9; 3]);
    let alpha = pd.alpha;
    let q_d = Quat::from_euler(0.1, -0.2, 0.5);
    let lyapunov = |q: &Quat, w: &Vec3| {
        let e = attitude_error(&q_d, q).positive();
        alpha * e.q.norm_squared() + alpha * (1.0 - e.eta).powi(2) + 0.5 * w.dot(&(v.inertia * w))
    };
    let law = |q: &Quat, w: &Vec3| pd.law(&attitude_error(&q_d, q).positive().q, w);
    let mut q = Quat::from_axis_angle(Vec3::new(1.0, -1.0, 1.0), 30f64.to_radians()).mul(&q_d);
    let mut w = Vec3::new(2.0, -1.0, 3.0);
    let v0 = lyapunov(&q, &w);
    let mut prev = v0;
    let mut worst: f64 = 0.0;
    for _ in 0..30_000 {
        (q, w) = rk4(&v, &q, &w, 1e-4, law);
        let now = lyapunov(&q, &w);
        worst = worst.max((now - prev) / prev.max(1e-300));
        assert!(
            now <= prev * (1.0 + 1e-12) + 1e-300,
            "V rose: {prev} → {now}"
        );
        prev = now;
    }
    println!("V: {v0:.6} → {prev:.3e} in 3 s; largest relative rise per step {worst:.2e}");
    assert!(prev < 1e-3 * v0);
}

/// 10–90 % rise time (s) and overshoot (%) of the roll angle for a `step_deg`
/// roll reference from rest at level.
fn step_response(kind: ControllerKind, step_deg: f64) -> (f64, f64, f64) {
    let mut l = Loop::new(kind, &config().controller, Quat::IDENTITY);
    let q_d = Quat::from_euler(step_deg.to_radians(), 0.0, 0.0);
    let (mut t10, mut t90) = (None, None);
    let mut peak: f64 = 0.0;
    let mut last = 0.0;
    for k in 0..8000 {
        l.step(&q_d, &Vec3::zeros());
        let roll = l.q.to_euler()[0].to_degrees();
        let t = (k + 1) as f64 * 1e-3;
        if t10.is_none() && roll >= 0.1 * step_deg {
            t10 = Some(t);
        }
        if t90.is_none() && roll >= 0.9 * step_deg {
            t90 = Some(t);
        }
        peak = peak.max(roll);
        last = roll;
    }
    let rise = t90.expect("never reached 90 %") - t10.expect("never reached 10 %");
    (rise, 100.0 * (peak - step_deg) / step_deg, last)
}

#[test]
fn step_tracking_of_a_20_degree_roll_reference() {
    for kind in KINDS {
        let (rise, overshoot, end) = step_response(kind, 20.0);
        println!(
            "{kind:?}: 20° roll step: rise (10–90 %) {:.0} ms, overshoot {overshoot:.1} %, roll after 8 s {end:.2}°",
            rise * 1e3
        );
        let (rise_max, over_max) = match kind {
            // overdamped: poles ≈ −7.9 and −25 rad/s
            ControllerKind::Pd => (0.5, 1.0),
            // the ∫ω spring holds it at ≈ 80 % until ∫q_e catches up
            ControllerKind::Pid => (6.0, 5.0),
            // inner/outer loops: ζ ≈ 0.7 for small angles
            ControllerKind::Nested => (0.4, 15.0),
        };
        assert!(rise > 0.02 && rise < rise_max, "{kind:?}: rise {rise}");
        assert!(overshoot < over_max, "{kind:?}: overshoot {overshoot} %");
        assert!((end - 20.0).abs() < 1.0, "{kind:?}: ends at {end}°");
    }
}

#[test]
fn integral_action_removes_a_constant_disturbance_pd_keeps_an_offset() {
    let dist = Vec3::new(0.1, 0.0, 0.0);
    for kind in KINDS {
        let mut l = Loop::new(kind, &config().controller, Quat::IDENTITY);
        for _ in 0..20_000 {
            l.step(&Quat::IDENTITY, &dist);
        }
        let e = l.error_deg(&Quat::IDENTITY);
        println!("{kind:?}: error after 20 s of 0.1 N·m roll disturbance {e:.3}°");
        match kind {
            // (6.10) at rest: α q_e = 0.1 → 2 asin(0.1/4.5) = 2.55°
            ControllerKind::Pd => assert!((e - 2.547).abs() < 0.01, "{e}"),
            _ => assert!(e < 0.3, "{kind:?}: {e}"),
        }
    }
}

#[test]
fn integrators_stay_bounded_under_a_saturating_disturbance_and_reset() {
    let c = config().controller;
    // 2 N·m on roll: more than the 1.5 N·m torque limit can oppose
    let dist = Vec3::new(2.0, 0.0, 0.3);
    for kind in [ControllerKind::Pid, ControllerKind::Nested] {
        let mut l = Loop::new(kind, &c, Quat::IDENTITY);
        let mut worst: f64 = 0.0;
        let mut limited = 0;
        for _ in 0..3000 {
            let out = l.step(&Quat::IDENTITY, &dist);
            assert!(out.valid && out.torque_nm.iter().all(|v| v.is_finite()));
            worst = worst.max(out.integral_nm.amax());
            limited += usize::from(out.integrator_limited);
        }
        let bound = match kind {
            ControllerKind::Pid => 2.0 * c.pid.integral_limit_nm,
            _ => c.nested.kp * c.nested.integral_limit_rad_s,
        };
        println!("{kind:?}: largest integral {worst:.3} N·m (bound {bound}), limited in {limited}/3000 cycles");
        assert!(worst <= bound + 1e-12, "{kind:?}: {worst}");
        assert!(limited > 2000, "{kind:?}: {limited}");
        // holding the integrators while saturated bounds them by itself:
        // with the clamps out of the way they still stay far below it
        let mut wide = c.clone();
        wide.pid.integral_limit_nm = 100.0;
        wide.nested.integral_limit_rad_s = 50.0;
        let mut w = Loop::new(kind, &wide, Quat::IDENTITY);
        let mut worst_wide: f64 = 0.0;
        for _ in 0..3000 {
            worst_wide = worst_wide.max(w.step(&Quat::IDENTITY, &dist).integral_nm.amax());
        }
        assert!(worst_wide < bound, "{kind:?}: {worst_wide}");
        // disarm: reset, and the next output has no integral left
        l.controller.reset();
        let out = l.controller.step(&ControlInput {
            q_hat: Quat::IDENTITY,
            rate_rad_s: Vec3::zeros(),
            q_desired: Quat::IDENTITY,
            dt_s: 1e-3,
            integrate: false,
            output_saturated_last_cycle: false,
        });
        assert_eq!(out.integral_nm, Vec3::zeros());
        assert_eq!(out.torque_nm, Vec3::zeros());
    }
}

#[test]
fn integrators_do_not_run_on_the_ground() {
    // armed on the ground tilted 5° (a slope): with integrate = false the
    // command stays the proportional one however long it sits there
    let c = config().controller;
    let q = Quat::from_axis_angle(Vec3::x(), 5f64.to_radians());
    for kind in [ControllerKind::Pid, ControllerKind::Nested] {
        let mut ctrl = AttitudeController::new(kind, &c);
        let input = ControlInput {
            q_hat: q,
            rate_rad_s: Vec3::zeros(),
            q_desired: Quat::IDENTITY,
            dt_s: 1e-3,
            integrate: false,
            output_saturated_last_cycle: false,
        };
        let first = ctrl.step(&input);
        let mut out = first;
        for _ in 0..10_000 {
            out = ctrl.step(&input);
        }
        assert_eq!(out.integral_nm, Vec3::zeros());
        assert!((out.torque_nm - first.torque_nm).norm() < 1e-12);
    }
}

#[test]
fn mixer_and_pwm_stay_in_range_for_any_controller_output() {
    use proptest::prelude::*;
    let cfg = config();
    let v = Vehicle::from_config(&cfg.vehicle);
    let pwm = PwmMap::new(&cfg.pwm, &v);
    let mut runner = proptest::test_runner::TestRunner::deterministic();
    let any_f = prop_oneof![
        any::<f64>(),
        -5.0..5.0f64,
        Just(f64::NAN),
        Just(f64::INFINITY)
    ];
    runner
        .run(
            &(
                any_f.clone(),
                any_f.clone(),
                any_f.clone(),
                any_f,
                any::<bool>(),
                any::<bool>(),
            ),
            |(x, y, z, t, armed, prio)| {
                let m = Mixer::new(
                    &v,
                    &MixerConfig {
                        prioritize_attitude: prio,
                    },
                );
                let out = m.mix(&Vec3::new(x, y, z), t, armed);
                for w in out.motor_rad_s {
                    prop_assert!((0.0..=v.motor_max_rad_s * (1.0 + 1e-12)).contains(&w));
                }
                for p in pwm.to_pwm(&out.motor_rad_s, armed) {
                    if armed {
                        prop_assert!((cfg.pwm.min_us..=cfg.pwm.max_us).contains(&p));
                    } else {
                        prop_assert_eq!(p, cfg.pwm.disarmed_us);
                    }
                }
                Ok(())
            },
        )
        .unwrap();
}

/// Release-mode cost of one cycle: controller step + mixer + PWM.
/// `cargo test --release -p services --lib control::closed_loop_tests::timing -- --ignored --nocapture`
#[test]
#[ignore = "timing: run in release with --ignored --nocapture"]
fn timing_controller_mixer_pwm() {
    use std::hint::black_box;
    let cfg = config();
    let v = Vehicle::from_config(&cfg.vehicle);
    let mixer = Mixer::new(&v, &cfg.mixer);
    let pwm = PwmMap::new(&cfg.pwm, &v);
    // inputs built beforehand: only the cycle is timed
    let inputs: Vec<ControlInput> = (0..1000)
        .map(|k| {
            let a = k as f64 * 1e-4;
            ControlInput {
                q_hat: Quat::from_axis_angle(Vec3::new(1.0, 0.5, 0.2), a),
                rate_rad_s: Vec3::new(a, -a, 0.5 * a),
                q_desired: Quat::IDENTITY,
                dt_s: 1e-3,
                integrate: true,
                output_saturated_last_cycle: false,
            }
        })
        .collect();
    for kind in KINDS {
        let mut ctrl = AttitudeController::new(kind, &cfg.controller);
        let n = 2_000_000;
        let mut acc = 0u64;
        let start = std::time::Instant::now();
        for k in 0..n {
            let out = ctrl.step(black_box(&inputs[k % 1000]));
            let m = mixer.mix(&out.torque_nm, black_box(13.65), true);
            let p = pwm.to_pwm(&m.motor_rad_s, true);
            acc += u64::from(black_box(p)[0]);
        }
        let ns = start.elapsed().as_nanos() as f64 / n as f64;
        println!("{kind:?}: controller + mixer + PWM {ns:.0} ns per cycle [{acc}]");
    }
}
