//! Section 4.3 and the properties of the observer, on simulated IMU data:
//! vehicle at rest at Q_I with BMI055-like white noise.

use rand::rngs::StdRng;
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

use crate::estimation::estimator::{AttitudeEstimator, Estimate, MagInput, ObserverSettings};
use crate::estimation::observer::Gains;
use crate::math::{Quat, Vec3};
use crate::test_config::Config;

const G: f64 = 9.81;
/// m_I of Section 4.3 (NED, gauss).
const M_I: [f64; 3] = [0.158177, -0.010346, 0.537342];
/// b̂(0) of Section 4.3, deg/s.
const B0_DEG_S: [f64; 3] = [-0.0015, 0.0007, -0.0002];

/// The thesis observer (config/thesis.toml: gains (4.18), extensions off).
fn thesis_settings() -> ObserverSettings {
    let c = Config::thesis_config();
    ObserverSettings::from_config(&c.observer, c.vehicle.gravity_m_s2)
}

/// White noise of the BMI055 (gyro 0.014 °/s/√Hz, accel 150 µg/√Hz) as
/// per-sample σ = density·√(fs/2), and 2 mgauss on the magnetometer.
struct Noise {
    rng: StdRng,
    gyro: Normal<f64>,
    accel: Normal<f64>,
    mag: Normal<f64>,
}

impl Noise {
    fn bmi055(fs_hz: f64, seed: u64) -> Self {
        let k = (fs_hz / 2.0).sqrt();
        Self {
            rng: StdRng::seed_from_u64(seed),
            gyro: Normal::new(0.0, 0.014f64.to_radians() * k).unwrap(),
            accel: Normal::new(0.0, 150e-6 * G * k).unwrap(),
            mag: Normal::new(0.0, 2e-3).unwrap(),
        }
    }

    fn v(&mut self, which: u8) -> Vec3 {
        let d = match which {
            0 => self.gyro,
            1 => self.accel,
            _ => self.mag,
        };
        Vec3::new(
            d.sample(&mut self.rng),
            d.sample(&mut self.rng),
            d.sample(&mut self.rng),
        )
    }
}

/// Runs `est` on a vehicle at rest at attitude Q_I for `seconds` at `fs_hz`,
/// true gyro bias `bias`, extra field `disturb(t)` (NED) added to m_I.
/// Calls `each(t, estimate)` after every sample.
fn at_rest(
    est: &mut AttitudeEstimator,
    fs_hz: f64,
    seconds: f64,
    bias: Vec3,
    seed: u64,
    disturb: impl Fn(f64) -> Vec3,
    mut each: impl FnMut(f64, &Estimate),
) {
    let mut noise = Noise::bmi055(fs_hz, seed);
    let dt = 1.0 / fs_hz;
    let n = (seconds * fs_hz).round() as usize;
    let a_true = Vec3::new(0.0, 0.0, -G);
    for k in 1..=n {
        let t = k as f64 * dt;
        let gyro = bias + noise.v(0);
        let accel = a_true + noise.v(1);
        let mag = Vec3::from(M_I) + disturb(t) + noise.v(2);
        let e = est.update(&gyro, Some(&accel), Some(&mag), dt);
        each(t, &e);
    }
}

fn start(settings: ObserverSettings, q0: Quat, b0: Vec3) -> AttitudeEstimator {
    let mut est = AttitudeEstimator::from_settings(settings).unwrap();
    est.reset(&q0, &b0);
    est
}

fn b0() -> Vec3 {
    Vec3::from(B0_DEG_S).map(f64::to_radians)
}

fn q_minus_30() -> Quat {
    let a = (-30.0f64).to_radians();
    Quat::from_euler(a, a, a)
}

/// A run from −30°/−30°/−30° (Section 4.3) at 1 kHz: the Euler angles
/// (deg) every 1 ms.
fn from_minus_30(settings: ObserverSettings, seconds: f64) -> Vec<[f64; 3]> {
    let mut est = start(settings, q_minus_30(), b0());
    let mut trace = Vec::with_capacity((seconds * 1000.0) as usize);
    at_rest(
        &mut est,
        1000.0,
        seconds,
        Vec3::zeros(),
        42,
        |_| Vec3::zeros(),
        |_, e| trace.push(e.q.to_euler().map(f64::to_degrees)),
    );
    trace
}

/// Largest |angle| over a stretch of a trace.
fn worst(tr: &[[f64; 3]]) -> f64 {
    tr.iter().flatten().fold(0.0, |m, a| m.max(a.abs()))
}

#[test]
fn section_4_3_thesis_gains_converge_as_the_linearisation_predicts() {
    // The "< 0.5° within 5 s, no overshoot beyond 2°" is out of reach
    // for (4.18). Near the truth, with θ the error rotation and b̃ the bias
    // error, (4.5)/(4.6) give per axis θ̇ = −k θ + b̃, b̃̇ = −c θ: about û
    // (yaw) k = k2, c = k4; about the horizontal field axis k = k1, c = k3;
    // about the third axis k = k1, c = k3 + k4. The roots of s² + k s + c
    // are −0.26 and −0.038 /s for yaw, −0.77 and −0.033 /s for tilt: after
    // 5 s the yaw error is still ≈ 1/4 of its start, and the slow integral
    // mode overshoots by ≈ 7.5 % of the start (yaw) and ≈ 3–5 % (tilt)
    // before decaying with a 26–30 s time constant. The bounds are what
    // (4.18) achieves here (7.5°, 0.65°; overshoot 3.1°, 1.13°), with margin.
    let tr = from_minus_30(thesis_settings(), 90.0);
    let e5 = tr[4999];
    assert!(
        e5[0].abs() < 1.0 && e5[1].abs() < 1.0,
        "roll/pitch at 5 s {e5:?}"
    );
    assert!(e5[2].abs() > 5.0 && e5[2].abs() < 8.5, "yaw at 5 s {e5:?}");
    // started negative: any positive angle is overshoot
    let over = |i: usize| tr.iter().map(|e| e[i]).fold(0.0, f64::max);
    assert!(over(0) < 1.5 && over(1) < 1.5, "{} {}", over(0), over(1));
    assert!(over(2) > 2.0 && over(2) < 3.5, "yaw overshoot {}", over(2));
    // 0.5° is reached only after ≈ 70 s
    assert!(worst(&tr[60_000..]) > 0.5);
    assert!(
        worst(&tr[80_000..]) < 0.5,
        "after 80 s {}",
        worst(&tr[80_000..])
    );
}

/// Yaw about û and tilt decay, near the truth, with the roots of
/// s² + k s + c (module doc of the test above): the slow root.
fn slow_root(k: f64, c: f64) -> f64 {
    (-k + (k * k - 4.0 * c).sqrt()) / 2.0
}

#[test]
fn section_4_3_slow_mode_matches_the_linearisation() {
    // Yaw error ψ(60 s)/ψ(30 s) against e^{30 s · s_slow}, s_slow of
    // s² + k2 s + k4 = −0.0382 /s for (4.18).
    let mut est = start(thesis_settings(), q_minus_30(), b0());
    let (mut y30, mut y60) = (0.0, 0.0);
    at_rest(
        &mut est,
        1000.0,
        60.0,
        Vec3::zeros(),
        42,
        |_| Vec3::zeros(),
        |t, e| {
            let y = e.q.to_euler()[2];
            if (t - 30.0).abs() < 0.5e-3 {
                y30 = y;
            }
            if (t - 60.0).abs() < 0.5e-3 {
                y60 = y;
            }
        },
    );
    let g = Gains::THESIS;
    let rate = (y60 / y30).ln() / 30.0;
    let expect = slow_root(g.k2, g.k4);
    assert!((expect + 0.0382).abs() < 1e-3);
    assert!(
        (rate - expect).abs() < 0.1 * expect.abs(),
        "{rate} vs {expect}"
    );
}

/// A faster gain set (not the thesis's): k1 = k2 = 2 /s, k3 = 0.02,
/// k4 = 0.01 keeps c/k² ≤ 0.005, so the integral mode's overshoot is
/// ≈ 0.5 % of the initial error, and e^{−2·5} leaves nothing of the fast one.
const FAST: Gains = Gains {
    k1: 2.0,
    k2: 2.0,
    k3: 0.02,
    k4: 0.01,
    kb: 30.0,
    delta: 0.1,
};

#[test]
fn a_faster_gain_set_meets_half_a_degree_within_5_s() {
    let mut s = thesis_settings();
    s.gains = FAST;
    let tr = from_minus_30(s, 30.0);
    assert!(worst(&tr[5000..]) < 0.5, "{}°", worst(&tr[5000..]));
    let overshoot = tr.iter().flatten().fold(0.0f64, |m, a| m.max(*a));
    assert!(overshoot < 2.0, "{overshoot}°");
}

#[test]
fn constant_gyro_bias_is_estimated_to_0_02_deg_s() {
    // 0.5 °/s on every axis (‖b‖ = 0.87 °/s < Δ). The slowest mode of (4.18),
    // −0.033 /s (tilt, k3), needs ≈ 100 s to bring 0.5 °/s under 0.02 °/s.
    let b = Vec3::new(0.5, 0.5, 0.5).map(f64::to_radians);
    let mut est = start(thesis_settings(), Quat::IDENTITY, Vec3::zeros());
    let mut worst: f64 = 0.0;
    let mut at_40s: f64 = 0.0;
    at_rest(
        &mut est,
        1000.0,
        150.0,
        b,
        7,
        |_| Vec3::zeros(),
        |t, e| {
            let err = (e.bias_rad_s - b).map(f64::to_degrees).amax();
            if (t - 40.0).abs() < 0.5e-3 {
                at_40s = err;
            }
            if t >= 120.0 {
                worst = worst.max(err);
            }
        },
    );
    // still converging at 40 s: the bound is not trivially met
    assert!(at_40s > 0.05, "{at_40s}");
    assert!(worst < 0.02, "bias error after 120 s: {worst} °/s");
}

#[test]
fn magnetic_disturbance_moves_yaw_only() {
    // 0.3 gauss east + 0.2 down (more than the horizontal field) for 10 s.
    let run = |disturbed: bool| {
        let mut est = start(thesis_settings(), Quat::IDENTITY, Vec3::zeros());
        let mut trace = Vec::new();
        at_rest(
            &mut est,
            1000.0,
            30.0,
            Vec3::zeros(),
            9,
            |t| {
                if disturbed && (5.0..15.0).contains(&t) {
                    Vec3::new(0.0, 0.3, 0.2)
                } else {
                    Vec3::zeros()
                }
            },
            |_, e| trace.push(e.q.to_euler()),
        );
        trace
    };
    let (clean, disturbed) = (run(false), run(true));
    let mut tilt_diff: f64 = 0.0;
    let mut yaw_diff: f64 = 0.0;
    for (a, b) in clean.iter().zip(&disturbed) {
        tilt_diff = tilt_diff.max((a[0] - b[0]).abs()).max((a[1] - b[1]).abs());
        yaw_diff = yaw_diff.max((a[2] - b[2]).abs());
    }
    assert!(
        yaw_diff.to_degrees() > 30.0,
        "yaw moved {}°",
        yaw_diff.to_degrees()
    );
    assert!(
        tilt_diff.to_degrees() < 0.005,
        "roll/pitch moved {}°",
        tilt_diff.to_degrees()
    );
}

#[test]
fn mag_correction_acts_about_u_hat_only() {
    // (4.5): the k2 term of σ_R is parallel to û_B whatever the attitude.
    let obs = crate::estimation::Observer::new(Gains::THESIS, &Vec3::from(M_I)).unwrap();
    let mut o = obs;
    for (r, p, y) in [(0.3, -0.2, 1.0), (-1.0, 0.7, -2.5), (2.0, 0.1, 0.3)] {
        o.reset(&Quat::from_euler(r, p, y), &Vec3::zeros());
        let u_hat = o.q().rotate_inverse(&Vec3::z());
        let c = o.corrections(None, Some(&Vec3::new(0.1, 0.4, -0.2)), 0.0, 1.0);
        assert!(c.used_v && !c.used_u);
        assert!(c.sigma_r.cross(&u_hat).norm() < 1e-12 * (1.0 + c.sigma_r.norm()));
        assert!(c.sigma_r.norm() > 1e-3);
    }
}

#[test]
fn sample_rate_does_not_change_the_convergence() {
    // Noise-free, 200 Hz against 1 kHz from −30°/−30°/−30°.
    let run = |fs: f64| {
        let mut est = start(thesis_settings(), q_minus_30(), b0());
        let dt = 1.0 / fs;
        let mut at = Vec::new();
        for k in 1..=(20.0 * fs).round() as usize {
            let e = est.update(
                &Vec3::zeros(),
                Some(&Vec3::new(0.0, 0.0, -G)),
                Some(&Vec3::from(M_I)),
                dt,
            );
            if k % (fs as usize) == 0 {
                at.push(e.q);
            }
        }
        at
    };
    let (slow, fast) = (run(200.0), run(1000.0));
    assert_eq!(slow.len(), 20);
    let worst = slow
        .iter()
        .zip(&fast)
        .map(|(a, b)| a.mul(&b.inverse()).angle().to_degrees())
        .fold(0.0, f64::max);
    assert!(worst < 0.05, "{worst}°");
    // and both have converged to within the slow mode's residue
    assert!(fast[19].angle().to_degrees() < 4.0);
}

#[test]
fn nan_inputs_never_give_a_nan_estimate() {
    let mut est = start(thesis_settings(), q_minus_30(), b0());
    let nan = Vec3::new(f64::NAN, 0.0, 0.0);
    let inf = Vec3::new(0.0, f64::INFINITY, 0.0);
    let good_a = Vec3::new(0.0, 0.0, -G);
    let good_m = Vec3::from(M_I);
    for k in 0..20_000 {
        let (g, a, m, dt) = match k % 7 {
            0 => (nan, Some(&good_a), Some(&good_m), 1e-3),
            1 => (Vec3::zeros(), Some(&nan), Some(&good_m), 1e-3),
            2 => (Vec3::zeros(), Some(&good_a), Some(&inf), 1e-3),
            3 => (Vec3::zeros(), Some(&good_a), Some(&good_m), f64::NAN),
            4 => (
                Vec3::zeros(),
                Some(&Vec3::zeros()),
                Some(&Vec3::zeros()),
                1e-3,
            ),
            5 => (Vec3::zeros(), None, None, -1.0),
            _ => (Vec3::zeros(), Some(&good_a), Some(&good_m), 1e-3),
        };
        let e = est.update(&g, a, m, dt);
        assert!(e.q.is_finite() && e.bias_rad_s.iter().all(|x| x.is_finite()));
        assert!(e.rate_rad_s.iter().all(|x| x.is_finite()));
        let e = est.propagate(&nan, 1e-3);
        assert!(e.q.is_finite());
    }
    // the good samples (2 in 7 at 1 kHz over 20 s) still pulled it in
    assert!(
        est.q().angle().to_degrees() < 15.0,
        "{}",
        est.q().angle().to_degrees()
    );
}

#[test]
fn status_flags_follow_the_inputs() {
    use crate::flags::attitude_status as st;
    let mut est = start(thesis_settings(), Quat::IDENTITY, Vec3::zeros());
    let a = Vec3::new(0.0, 0.0, -G);
    let m = Vec3::from(M_I);
    let e = est.update(&Vec3::zeros(), Some(&a), Some(&m), 1e-3);
    assert_eq!(e.status, 0);
    let e = est.update(&Vec3::zeros(), None, Some(&m), 1e-3);
    assert_eq!(e.status, st::ACCEL_UNUSED);
    let e = est.update(&Vec3::zeros(), Some(&a), None, 1e-3);
    assert_eq!(e.status, st::MAG_UNUSED);
    let e = est.propagate(&Vec3::zeros(), 1e-3);
    assert_eq!(e.status, st::MAG_UNUSED | st::ACCEL_UNUSED);
    // a field along gravity has no heading: the mag term is skipped (fresh
    // prefilters, which start at their first sample)
    est.reset(&Quat::IDENTITY, &Vec3::zeros());
    let e = est.update(
        &Vec3::zeros(),
        Some(&a),
        Some(&Vec3::new(0.0, 0.0, 0.5)),
        1e-3,
    );
    assert_eq!(e.status, st::MAG_UNUSED);
    let e = est.update(&Vec3::zeros(), None, None, 1e-3);
    assert_eq!(e.status, st::MAG_UNUSED | st::ACCEL_UNUSED);
    // a true bias beyond Δ (0.1 rad/s) drives b̂ into sat_Δ and stays there
    let mut est = start(thesis_settings(), Quat::IDENTITY, Vec3::zeros());
    let mut e = est.estimate();
    for _ in 0..60_000 {
        e = est.update(&Vec3::new(0.0, 0.0, 0.3), Some(&a), Some(&m), 1e-3);
    }
    assert!(e.status & st::BIAS_SATURATED != 0);
    assert!(e.bias_rad_s.norm() < 0.1 * 1.01, "{}", e.bias_rad_s.norm());
}

#[test]
fn a_slower_magnetometer_held_between_samples_converges_alike() {
    // 100 Hz magnetometer, 1 kHz IMU: Held between the fresh samples.
    let run = |every: usize| {
        let mut est = start(thesis_settings(), q_minus_30(), b0());
        let a = Vec3::new(0.0, 0.0, -G);
        let m = Vec3::from(M_I);
        for k in 0..20_000 {
            let mag = if k % every == 0 {
                MagInput::Fresh(&m)
            } else {
                MagInput::Held
            };
            est.update_with_mag(&Vec3::zeros(), Some(&a), mag, 1e-3);
        }
        est.q()
    };
    let diff = run(10).mul(&run(1).inverse()).angle().to_degrees();
    assert!(diff < 0.05, "{diff}°");
    // but a magnetometer that stopped (Held forever) is not used past
    // mag_max_age_s: yaw then stays where it was
    let mut est = start(thesis_settings(), q_minus_30(), b0());
    let a = Vec3::new(0.0, 0.0, -G);
    let m = Vec3::from(M_I);
    est.update_with_mag(&Vec3::zeros(), Some(&a), MagInput::Fresh(&m), 1e-3);
    let mut e = est.estimate();
    for _ in 0..1000 {
        e = est.update_with_mag(&Vec3::zeros(), Some(&a), MagInput::Held, 1e-3);
    }
    assert!(e.status & crate::flags::attitude_status::MAG_UNUSED != 0);
}

// ---- the robustness extensions (off in default.toml) ----

#[test]
fn the_shipped_thesis_config_is_the_pure_thesis_observer() {
    let s = thesis_settings();
    // the velocity stream's limits are kept, the aiding itself is off
    let pure = crate::estimation::Robustness {
        velocity: s.robust.velocity,
        ..Default::default()
    };
    assert_eq!(s.robust, pure);
    assert!(!s.robust.velocity.enabled());
    assert_eq!(s.gains, Gains::THESIS);
    assert_eq!((s.accel_cutoff_hz, s.mag_cutoff_hz), (40.0, 10.0));
    // the default keeps the gains (4.18) and adds the extensions
    let c = Config::default_config();
    let d = ObserverSettings::from_config(&c.observer, c.vehicle.gravity_m_s2);
    assert_eq!(d.gains, Gains::THESIS);
    assert!(d.robust.drag_per_s > 0.0);
}

/// Heading error (deg) after `seconds` of turning about the vertical at
/// `rate` rad/s, noise-free, from the true attitude.
fn turning_heading_error(s: ObserverSettings, rate: f64, seconds: f64) -> f64 {
    let mut est = start(s, Quat::IDENTITY, Vec3::zeros());
    let dt = 1e-3;
    let mut q = Quat::IDENTITY;
    let omega = Vec3::new(0.0, 0.0, rate);
    for _ in 0..(seconds / dt) as usize {
        q = q.integrate_body_rate(&omega, dt);
        let a = q.rotate_inverse(&Vec3::new(0.0, 0.0, -G));
        let m = q.rotate_inverse(&Vec3::from(M_I));
        est.update(&omega, Some(&a), Some(&m), dt);
    }
    est.q().mul(&q.inverse()).angle().to_degrees()
}

#[test]
fn gyro_frame_prefilter_removes_the_rotation_lag() {
    // 10 Hz on m_B in the body frame lags by τ = 16 ms: at 3 rad/s that is
    // 2.7° of heading the observer converges to; in the gyro frame, none.
    let body = turning_heading_error(thesis_settings(), 3.0, 20.0);
    let mut s = thesis_settings();
    s.robust.prefilter_in_gyro_frame = true;
    let gyro = turning_heading_error(s, 3.0, 20.0);
    assert!(body > 1.5, "body-frame prefilter {body}°");
    assert!(gyro < 0.2, "gyro-frame prefilter {gyro}°");
    // and with cutoffs low enough to average translation (observer-broad)
    s.accel_cutoff_hz = 0.05;
    s.mag_cutoff_hz = 1.0;
    let slow = turning_heading_error(s, 3.0, 20.0);
    assert!(slow < 0.2, "{slow}°");
}

#[test]
fn gyro_frame_prefilter_averages_out_translation() {
    // ±1 g horizontal shaking at 1 Hz, level and not rotating: the thesis
    // observer tilts with it, the 0.05 Hz gyro-frame prefilter hardly.
    let run = |s: ObserverSettings| {
        let mut est = start(s, Quat::IDENTITY, Vec3::zeros());
        let dt = 1e-3;
        let mut worst: f64 = 0.0;
        for k in 0..30_000 {
            let t = k as f64 * dt;
            let a = Vec3::new(G * (core::f64::consts::TAU * t).sin(), 0.0, -G);
            let e = est.update(&Vec3::zeros(), Some(&a), Some(&Vec3::from(M_I)), dt);
            if t > 10.0 {
                let [r, p, _] = e.q.to_euler();
                worst = worst.max(r.abs()).max(p.abs());
            }
        }
        worst.to_degrees()
    };
    let thesis = run(thesis_settings());
    let mut s = thesis_settings();
    s.robust.prefilter_in_gyro_frame = true;
    s.accel_cutoff_hz = 0.05;
    let filtered = run(s);
    assert!(thesis > 5.0, "thesis {thesis}°");
    // ≈ (0.05 Hz / 1 Hz) of the thesis's tilt swing, further halved by k1
    assert!(
        filtered < 1.0 && filtered < thesis / 10.0,
        "gyro-frame 0.05 Hz {filtered}°"
    );
}

/// Largest |yaw| (deg) at rest with `extra` added to m_I from 5 s to 15 s.
fn yaw_under_disturbance(s: ObserverSettings, extra: Vec3) -> f64 {
    let mut est = start(s, Quat::IDENTITY, Vec3::zeros());
    let mut worst: f64 = 0.0;
    at_rest(
        &mut est,
        1000.0,
        20.0,
        Vec3::zeros(),
        3,
        |t| {
            if (5.0..15.0).contains(&t) {
                extra
            } else {
                Vec3::zeros()
            }
        },
        |_, e| worst = worst.max(e.q.to_euler()[2].abs()),
    );
    worst.to_degrees()
}

#[test]
fn mag_norm_and_dip_rejection_keep_yaw_under_a_disturbance() {
    let m_i = Vec3::from(M_I);
    // +0.5 gauss east: ‖m‖ +34 %, dip 73.6° → 46°
    let east = Vec3::new(0.0, 0.5, 0.0);
    // m_I turned 40° about north: same norm, sine of the dip −0.24, the
    // horizontal part 45° east
    let turned = Quat::from_axis_angle(Vec3::x(), 40f64.to_radians()).rotate(&m_i) - m_i;
    let with = |norm: f64, dip: f64| {
        let mut s = thesis_settings();
        s.robust.mag_norm_reject = norm;
        s.robust.mag_dip_reject_rad = dip;
        s
    };
    assert!(yaw_under_disturbance(thesis_settings(), east) > 20.0);
    assert!(yaw_under_disturbance(thesis_settings(), turned) > 20.0);
    // what leaks is the ≈ 30 ms the 10 Hz prefilter takes to cross the ramp
    let by_norm = yaw_under_disturbance(with(0.1, 0.0), east);
    assert!(by_norm < 1.0, "norm rejection {by_norm}°");
    let by_dip = yaw_under_disturbance(with(0.0, 0.05), turned);
    assert!(by_dip < 1.0, "dip rejection {by_dip}°");
    // the norm test alone cannot see the turned field
    assert!(yaw_under_disturbance(with(0.1, 0.0), turned) > 20.0);
}

/// The thesis settings with the rest pull of `config/observer-broad.toml`.
fn rest_settings() -> ObserverSettings {
    let mut s = thesis_settings();
    s.robust.rest_bias_gain = 1.0;
    s.robust.rest_gyro_rad_s = 0.03;
    s.robust.rest_accel_m_s2 = 0.3;
    s.robust.rest_time_s = 1.0;
    s
}

#[test]
fn rest_detection_finds_the_gyro_bias_in_seconds() {
    // 0.5 °/s per axis, as above: (4.8) alone needs ≈ 100 s; at rest the
    // pull to the low-passed gyro (1/s) gets there within 10 s.
    let b = Vec3::new(0.5, 0.5, 0.5).map(f64::to_radians);
    let mut est = start(rest_settings(), Quat::IDENTITY, Vec3::zeros());
    let mut worst: f64 = 0.0;
    let mut rest_seen = false;
    at_rest(
        &mut est,
        1000.0,
        20.0,
        b,
        7,
        |_| Vec3::zeros(),
        |t, e| {
            if t >= 10.0 {
                worst = worst.max((e.bias_rad_s - b).map(f64::to_degrees).amax());
            }
        },
    );
    rest_seen |= est.at_rest();
    assert!(rest_seen);
    assert!(worst < 0.02, "{worst} °/s");
}

#[test]
fn rest_bias_stays_off_in_flight_once_the_pipeline_said_grounded() {
    // A steady hover looks like rest: b̂ must not be pulled to the gyro then.
    let b = Vec3::new(0.5, 0.5, 0.5).map(f64::to_radians);
    let s = rest_settings();
    let bias_after = |airborne: Option<bool>| {
        let mut est = start(s, Quat::IDENTITY, Vec3::zeros());
        if let Some(a) = airborne {
            est.set_airborne(false);
            est.set_airborne(a);
        }
        at_rest(&mut est, 1000.0, 5.0, b, 7, |_| Vec3::zeros(), |_, _| {});
        (
            est.at_rest(),
            (est.update(&b, None, None, 1e-3).bias_rad_s - b).norm(),
        )
    };
    let (rest, grounded) = bias_after(Some(false));
    assert!(rest && grounded < 0.2 * b.norm(), "grounded: {grounded}");
    let (rest, flying) = bias_after(Some(true));
    assert!(!rest && flying > 0.8 * b.norm(), "airborne: {flying}");
    // offline (no airborne flag ever set) the detector alone decides
    let (rest, offline) = bias_after(None);
    assert!(rest && offline < 0.2 * b.norm(), "offline: {offline}");
}

#[test]
fn accel_norm_gate_drops_the_gravity_terms_under_acceleration() {
    let mut s = thesis_settings();
    s.robust.accel_reject_m_s2 = 2.0;
    let mut est = start(s, Quat::IDENTITY, Vec3::zeros());
    let m = Vec3::from(M_I);
    let e = est.update(
        &Vec3::zeros(),
        Some(&Vec3::new(0.0, 0.0, -G)),
        Some(&m),
        1e-3,
    );
    assert_eq!(e.status & crate::flags::attitude_status::ACCEL_UNUSED, 0);
    est.reset(&Quat::IDENTITY, &Vec3::zeros());
    let e = est.update(
        &Vec3::zeros(),
        Some(&Vec3::new(3.0, 0.0, -G - 2.0)),
        Some(&m),
        1e-3,
    );
    assert_ne!(e.status & crate::flags::attitude_status::ACCEL_UNUSED, 0);
}

/// Largest tilt error (deg) of `s` on a vehicle with rotor drag `mu_per_s`
/// that rolls to 20° in 0.2 s at t = 1 s, holds, and rolls back at
/// t = `hold_end_s` (truth from v̇_I = g e₃ + R f, f_xy = −μ v_B,xy and the
/// thrust holding the height). Noise-free; the estimator starts on the
/// truth. Returns (worst over the whole run, error at the end).
fn drag_flight_tilt_error(s: ObserverSettings, mu_per_s: f64, hold_end_s: f64) -> (f64, f64) {
    flight_tilt_error(s, mu_per_s, hold_end_s, None)
}

/// The autopilot's velocity in [`flight_tilt_error`]: true v_N at `hz`,
/// `delay_s` old, until `stop_s`.
#[derive(Clone, Copy)]
struct VelocityStream {
    hz: f64,
    delay_s: f64,
    stop_s: f64,
}

/// [`drag_flight_tilt_error`], with a velocity stream when given.
fn flight_tilt_error(
    s: ObserverSettings,
    mu_per_s: f64,
    hold_end_s: f64,
    velocity: Option<VelocityStream>,
) -> (f64, f64) {
    use crate::estimation::aiding::VelocityInput;
    let mut est = start(s, Quat::IDENTITY, Vec3::zeros());
    let mut history: std::collections::VecDeque<Vec3> = Default::default();
    let dt = 1e-3;
    let roll_rate = 20f64.to_radians() / 0.2;
    let mut q = Quat::IDENTITY;
    let mut v_i = Vec3::zeros();
    let (mut worst, mut last): (f64, f64) = (0.0, 0.0);
    let end_s = hold_end_s + 6.0;
    for k in 0..(end_s / dt) as usize {
        let t = k as f64 * dt;
        let p = if (1.0..1.2).contains(&t) {
            roll_rate
        } else if (hold_end_s..hold_end_s + 0.2).contains(&t) {
            -roll_rate
        } else {
            0.0
        };
        let omega = Vec3::new(p, 0.0, 0.0);
        let v_b = q.rotate_inverse(&v_i);
        let r = q.to_rotation();
        let (fx, fy) = (-mu_per_s * v_b.x, -mu_per_s * v_b.y);
        let fz = (-G - r[(2, 0)] * fx - r[(2, 1)] * fy) / r[(2, 2)];
        let f = Vec3::new(fx, fy, fz);
        let m = q.rotate_inverse(&Vec3::from(M_I));
        history.push_back(v_i);
        let vel = match velocity {
            Some(vs) if t < vs.stop_s => {
                let lag = (vs.delay_s / dt) as usize;
                while history.len() > lag + 1 {
                    history.pop_front();
                }
                let every = (1.0 / (vs.hz * dt)).round() as usize;
                if k % every == 0 {
                    VelocityInput::Fresh(&history[0])
                } else {
                    VelocityInput::Held
                }
            }
            _ => VelocityInput::Unavailable,
        };
        let e = est.update_aided(&omega, Some(&f), MagInput::Fresh(&m), vel, dt);
        // truth one step on
        v_i += (Vec3::new(0.0, 0.0, G) + q.rotate(&f)) * dt;
        q = q.integrate_body_rate(&omega, dt);
        let up = |q: &Quat| q.rotate_inverse(&Vec3::new(0.0, 0.0, 1.0));
        last = up(&e.q).angle(&up(&q)).to_degrees();
        worst = worst.max(last);
    }
    (worst, last)
}

fn drag_settings(mu_hat: f64) -> ObserverSettings {
    let mut s = thesis_settings();
    s.robust.drag_per_s = mu_hat;
    s.robust.drag_observer_rad_s = 2.0;
    s.accel_cutoff_hz = 10.0;
    s
}

#[test]
fn drag_model_keeps_the_tilt_under_sustained_acceleration() {
    // a 20° bank held 10 s: the vehicle accelerates towards g tan 20°/μ ≈
    // 12 m/s; meanwhile the accelerometer reads the thrust axis, not gravity
    let (thesis, _) = drag_flight_tilt_error(thesis_settings(), 0.3, 11.0);
    let (drag, drag_end) = drag_flight_tilt_error(drag_settings(0.3), 0.3, 11.0);
    assert!(thesis > 10.0, "thesis observer {thesis}°");
    assert!(drag < 1.0, "drag model {drag}°");
    // 6 s after rolling back level the drag model is level again (the
    // thesis observer is still 5° off: measured 5.4°)
    assert!(drag_end < 0.1, "{drag_end}°");
}

fn aided_settings(drag_per_s: f64) -> ObserverSettings {
    let mut s = drag_settings(drag_per_s.max(1e-3));
    s.robust.drag_per_s = drag_per_s;
    s.robust.velocity.observer_rad_s = 2.0;
    s.robust.velocity.max_age_s = 0.2;
    s.robust.velocity.max_jump_m_s = 2.0;
    s.robust.velocity.recover_s = 0.5;
    s
}

#[test]
fn velocity_aiding_keeps_the_tilt_without_a_drag_model() {
    // the same 20° bank held 10 s, drag model off, EKF2-like velocity at
    // 30 Hz and 50 ms old: the acceleration is taken out of the
    // accelerometer by the measured velocity
    let stream = VelocityStream {
        hz: 30.0,
        delay_s: 0.05,
        stop_s: f64::INFINITY,
    };
    let (aided, aided_end) = flight_tilt_error(aided_settings(0.0), 0.3, 11.0, Some(stream));
    assert!(aided < 1.5, "aided {aided}°");
    assert!(aided_end < 0.1, "{aided_end}°");
    // without the stream the same settings are the thesis observer's error
    let (none, _) = flight_tilt_error(aided_settings(0.0), 0.3, 11.0, None);
    assert!(none > 10.0, "no stream {none}°");
}

#[test]
fn a_velocity_stream_that_stops_mid_hold_falls_back_to_the_drag_model_warm() {
    let stream = VelocityStream {
        hz: 30.0,
        delay_s: 0.05,
        stop_s: 6.0,
    };
    let (worst, end) = flight_tilt_error(aided_settings(0.3), 0.3, 11.0, Some(stream));
    assert!(worst < 1.5, "{worst}°");
    assert!(end < 0.1, "{end}°");
}
