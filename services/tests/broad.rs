//! The observer on real IMU data with optical ground truth (BROAD, CC BY
//! 4.0): the thesis equations, then the robustness extensions of
//! config/observer-broad.toml. The default test reads the two cut trials in
//! `tests/data/broad/` (README.md there says what was cut); the ignored one
//! needs the ten full trials in `$BROAD_DIR`. The bounds are what was
//! measured (`broad_eval` on the same files) with margin.

use std::path::PathBuf;

use flight_core::estimation::ObserverSettings;
use flight_settings::config::Config;
use services::broad::{self, Scores};

/// A cut trial kept in the repository.
fn data(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/broad")
        .join(format!("{name}.csv.gz"))
}

/// A full trial of the dataset in `$BROAD_DIR`.
fn full(name: &str) -> PathBuf {
    let Some(dir) = std::env::var_os("BROAD_DIR") else {
        panic!("{}", broad::DATASET_MISSING)
    };
    PathBuf::from(dir).join(format!("{name}.csv.gz"))
}

fn settings(file: Option<&str>) -> ObserverSettings {
    let c = match file {
        Some(f) => Config::load(
            &PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                .join("../config")
                .join(f),
        )
        .unwrap(),
        None => Config::default_config(),
    };
    ObserverSettings::from_config(&c.observer, c.vehicle.gravity_m_s2)
}

/// The thesis observer (config/thesis.toml) in the BROAD site's field
/// (only its direction matters).
fn thesis() -> ObserverSettings {
    let mut s = settings(Some("thesis.toml"));
    s.mag_ref = nalgebra::Vector3::new(15.0, 0.0, 41.0);
    s
}

fn score(name: &str, s: &ObserverSettings) -> Scores {
    let rec = broad::load(&data(name), None).unwrap();
    broad::run(&rec, s).unwrap()
}

const ALL: [&str; 10] = [
    "01_undisturbed_slow_rotation_A",
    "04_undisturbed_slow_rotation_with_breaks_A",
    "06_undisturbed_fast_rotation_A",
    "08_undisturbed_fast_rotation_with_breaks_A",
    "10_undisturbed_slow_translation_A",
    "15_undisturbed_fast_translation_A",
    "24_disturbed_tapping_A",
    "26_disturbed_phone_vibration_A",
    "28_disturbed_stationary_magnet_A",
    "32_disturbed_attached_magnet_1cm",
];

#[test]
fn robustness_extensions_fix_fast_translation_and_an_attached_magnet() {
    // The two trials where the thesis observer fails most, cut (README in
    // tests/data/broad): measured on the cuts, robust 2.72° and 2.53°
    // total RMSE, never saturated; the thesis observer 21.0° on trial 15
    // with b̂ in sat_Δ for 16.3 % of the scored samples (full trials:
    // robust 2.97° and 1.57°, thesis 35.9° and 40 %).
    let robust = settings(Some("observer-broad.toml"));
    let (t15, t32) = (
        "15_undisturbed_fast_translation_A",
        "32_disturbed_attached_magnet_1cm",
    );
    let (r15, r32) = (score(t15, &robust), score(t32, &robust));
    assert!(r15.total_deg < 3.0, "{t15}: {r15:?}");
    assert!(r32.total_deg < 2.9, "{t32}: {r32:?}");
    assert_eq!(r15.bias_saturated + r32.bias_saturated, 0);
    let p15 = score(t15, &thesis());
    assert!(p15.total_deg > 15.0, "{t15} thesis: {p15:?}");
    assert!(p15.bias_saturated * 10 > p15.samples, "{p15:?}");
}

#[test]
fn bias_learning_gated_by_acceleration_keeps_the_heading_in_fast_translation() {
    // bias_accel_reject_m_s2: without it b̂ integrates the translation's
    // gravity error and the heading drifts (cut trial 15: 3.33° total RMSE,
    // heading 3.31°; with it 2.72° / 2.70°). The magnet trial is unaffected.
    let on = settings(Some("observer-broad.toml"));
    assert!(on.robust.bias_accel_reject_m_s2 > 0.0);
    let mut off = on;
    off.robust.bias_accel_reject_m_s2 = 0.0;
    let t15 = "15_undisturbed_fast_translation_A";
    let (a, b) = (score(t15, &on), score(t15, &off));
    assert!(
        a.heading_deg + 0.4 < b.heading_deg,
        "{t15}: gated {a:?}, not gated {b:?}"
    );
    let t32 = "32_disturbed_attached_magnet_1cm";
    let (a, b) = (score(t32, &on), score(t32, &off));
    assert!(
        (a.total_deg - b.total_deg).abs() < 0.2,
        "{t32}: gated {a:?}, not gated {b:?}"
    );
}

/// VQF's total RMSE per trial on these ten (the dataset's README in
/// `$BROAD_DIR`: VQF 2.1.2 online, default parameters), in `ALL`'s order.
const VQF_DEG: [f64; 10] = [1.99, 1.07, 4.03, 3.34, 1.80, 2.31, 1.55, 1.75, 4.04, 7.67];

#[test]
#[ignore = "all ten full trials (≈ 4 s in the dev profile): BROAD_DIR=<folder> cargo test -p services --test broad -- --ignored"]
fn all_ten_trials_beat_vqf_on_the_mean_and_none_is_1_deg_worse() {
    let robust = settings(Some("observer-broad.toml"));
    let thesis = thesis();
    let (mut sr, mut sp) = (0.0, 0.0);
    let mut worse = Vec::new();
    for (name, vqf) in ALL.iter().zip(VQF_DEG) {
        let rec = broad::load(&full(name), None).unwrap();
        let r = broad::run(&rec, &robust).unwrap();
        let p = broad::run(&rec, &thesis).unwrap();
        println!(
            "{name:<44} thesis {:6.2}  robust {:6.2}  VQF {vqf:5.2}",
            p.total_deg, r.total_deg
        );
        if r.total_deg > vqf + 1.0 {
            worse.push(format!("{name}: {:.2}° (VQF {vqf:.2}°)", r.total_deg));
        }
        sr += r.total_deg;
        sp += p.total_deg;
    }
    let (mr, mp) = (sr / 10.0, sp / 10.0);
    let vqf_mean = VQF_DEG.iter().sum::<f64>() / 10.0;
    // measured 9.30 (thesis) and 2.40 (extended, one set for all ten);
    // Madgwick 5.47 here, 4.96 on the full dataset; VQF 2.96
    assert!((8.5..10.5).contains(&mp), "thesis mean {mp}");
    assert!(
        mr < vqf_mean,
        "extended mean {mr:.2}° ≥ VQF's {vqf_mean:.2}°"
    );
    assert!(worse.is_empty(), "more than 1° worse than VQF: {worse:?}");
}
