//! Runs the thesis observer over the BROAD recordings (real IMU data with
//! optical ground truth; a folder from `--dir` or `BROAD_DIR`) and prints per-trial
//! total / heading / inclination RMSE with the dataset README's reference
//! figures, plus a rough cost per `update`.
//!
//! `cargo run --release -p bench --bin broad_eval -- [--config FILE] [FILES…]`

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use clap::Parser;
use flight_core::estimation::{AttitudeEstimator, MagInput, ObserverSettings};
use flight_core::math::Vec3;
use flight_settings::config::Config;
use services::broad::{self, Recording, Scores};

/// Reference total RMSE (deg) from the dataset README: VQF, Madgwick, Mahony.
const REFERENCE: [(&str, f64, f64, f64); 10] = [
    ("01_undisturbed_slow_rotation_A", 1.99, 2.31, 3.42),
    (
        "04_undisturbed_slow_rotation_with_breaks_A",
        1.07,
        1.53,
        5.37,
    ),
    ("06_undisturbed_fast_rotation_A", 4.03, 2.31, 4.29),
    (
        "08_undisturbed_fast_rotation_with_breaks_A",
        3.34,
        3.90,
        6.85,
    ),
    ("10_undisturbed_slow_translation_A", 1.80, 3.57, 2.76),
    ("15_undisturbed_fast_translation_A", 2.31, 12.30, 9.20),
    ("24_disturbed_tapping_A", 1.55, 1.77, 2.15),
    ("26_disturbed_phone_vibration_A", 1.75, 2.90, 2.27),
    ("28_disturbed_stationary_magnet_A", 4.04, 8.33, 6.33),
    ("32_disturbed_attached_magnet_1cm", 7.67, 15.76, 41.01),
];

#[derive(Debug, Parser)]
#[command(about = "Thesis observer on the BROAD recordings: RMSE per trial and mean")]
struct Args {
    /// Recordings (BROAD-form CSV/.csv.gz) [default: every file in --dir]
    files: Vec<PathBuf>,
    /// Directory of the recordings [default: $BROAD_DIR]
    #[arg(long)]
    dir: Option<PathBuf>,
    /// Configuration whose [observer] section is used [default: the built-in
    /// default.toml, i.e. the thesis gains (4.18) with every extension off]
    #[arg(long)]
    config: Option<PathBuf>,
    /// Extra `key=value` overrides, e.g. `--set observer.k1=1.0`
    #[arg(long = "set")]
    overrides: Vec<String>,
    /// m_I from the first N seconds of each recording (norm and dip of the
    /// resting sensor) instead of the configured `mag_ref`
    #[arg(long)]
    mag_ref_from_start_s: Option<f64>,
    /// Score only the first N seconds of each recording
    #[arg(long)]
    max_seconds: Option<f64>,
    /// Skip the timing loop
    #[arg(long)]
    no_timing: bool,
    /// Only the timing loop (on the first recording)
    #[arg(long)]
    timing_only: bool,
    /// Print sensor statistics of each recording instead
    #[arg(long)]
    stats: bool,
    /// Write the per-sample errors of each trial to DIR/<trial>.csv
    #[arg(long)]
    trace_dir: Option<PathBuf>,
}

fn main() -> ExitCode {
    let args = Args::parse();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("broad_eval: error: {e}");
            ExitCode::from(2)
        }
    }
}

fn run(args: &Args) -> Result<(), String> {
    let config = match &args.config {
        Some(p) => Config::load(p).map_err(|e| e.to_string())?,
        None => Config::default_config(),
    };
    let config = config
        .with_overrides(&args.overrides)
        .map_err(|e| e.to_string())?;
    let settings = ObserverSettings::from_config(&config.observer, config.vehicle.gravity_m_s2);
    let files = if args.files.is_empty() {
        let dir = broad::dataset_dir(args.dir.as_deref())?;
        let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
            .map_err(|e| format!("{}: {e}\n{}", dir.display(), broad::DATASET_MISSING))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.to_string_lossy().ends_with(".csv.gz"))
            .collect();
        v.sort();
        v
    } else {
        args.files.clone()
    };
    if files.is_empty() {
        return Err(format!(
            "no *.csv.gz recordings\n{}",
            broad::DATASET_MISSING
        ));
    }
    if args.timing_only {
        let rec = broad::load(&files[0], None).map_err(|e| e.to_string())?;
        return timing(&rec, &settings);
    }
    let g = &settings.gains;
    println!(
        "observer: k1 {} k2 {} k3 {} k4 {} kb {} Δ {} | accel {} Hz, mag {} Hz | {:?}",
        g.k1,
        g.k2,
        g.k3,
        g.k4,
        g.kb,
        g.delta,
        settings.accel_cutoff_hz,
        settings.mag_cutoff_hz,
        settings.robust
    );
    match args.mag_ref_from_start_s {
        Some(s) => println!("m_I: from the first {s} s of each recording"),
        None => println!("m_I: {:?} (NED)", settings.mag_ref.as_slice()),
    }
    println!(
        "{:<44} {:>7} {:>7} {:>7} {:>6} | {:>5} {:>5} {:>5}",
        "trial (RMSE, deg)", "total", "heading", "incl", "sat%", "VQF", "Madg", "Mah"
    );
    let mut sum = Scores::default();
    let mut refs = [0.0; 3];
    let mut n_ref = 0;
    let mut first: Option<Recording> = None;
    for f in &files {
        let rec = broad::load(f, args.max_seconds).map_err(|e| e.to_string())?;
        if args.stats {
            stats(&trial_name(f), &rec);
            continue;
        }
        let mut s = settings;
        if let Some(sec) = args.mag_ref_from_start_s {
            s.mag_ref = rec
                .field_from_start(sec)
                .ok_or_else(|| format!("{}: no field at the start", f.display()))?;
        }
        let name = trial_name(f);
        let sc = match &args.trace_dir {
            None => broad::run(&rec, &s),
            Some(dir) => trace(&rec, &s, &dir.join(format!("{name}.csv"))),
        }
        .map_err(|e| format!("{}: {e}", f.display()))?;
        let r = REFERENCE.iter().find(|r| r.0 == name);
        let refs_txt = match r {
            Some(r) => {
                refs[0] += r.1;
                refs[1] += r.2;
                refs[2] += r.3;
                n_ref += 1;
                format!("{:>5.2} {:>5.2} {:>5.2}", r.1, r.2, r.3)
            }
            None => String::new(),
        };
        println!(
            "{:<44} {:>7.2} {:>7.2} {:>7.2} {:>6.1} | {refs_txt}",
            name,
            sc.total_deg,
            sc.heading_deg,
            sc.inclination_deg,
            100.0 * sc.bias_saturated as f64 / sc.samples as f64
        );
        sum.total_deg += sc.total_deg;
        sum.heading_deg += sc.heading_deg;
        sum.inclination_deg += sc.inclination_deg;
        if first.is_none() {
            first = Some(rec);
        }
    }
    let n = files.len() as f64;
    let refs_txt = if n_ref == files.len() {
        let k = n_ref as f64;
        format!(
            "{:>5.2} {:>5.2} {:>5.2}",
            refs[0] / k,
            refs[1] / k,
            refs[2] / k
        )
    } else {
        String::new()
    };
    println!(
        "{:<44} {:>7.2} {:>7.2} {:>7.2} {:>6} | {refs_txt}",
        "mean",
        sum.total_deg / n,
        sum.heading_deg / n,
        sum.inclination_deg / n,
        ""
    );
    println!("reference means (README): VQF 2.96 total / 2.81 heading / 0.77 inclination; Madgwick 5.47 / 4.79 / 2.41 (4.96 on the full dataset); Mahony 8.36 / 7.52 / 3.20");
    if !args.no_timing {
        if let Some(rec) = first {
            timing(&rec, &settings)?;
        }
    }
    Ok(())
}

fn trial_name(p: &Path) -> String {
    let s = p
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    s.trim_end_matches(".gz")
        .trim_end_matches(".csv")
        .to_string()
}

/// ns per `update_with_mag` over one recording, repeated.
fn timing(rec: &Recording, settings: &ObserverSettings) -> Result<(), String> {
    let mut est = AttitudeEstimator::from_settings(*settings).map_err(|e| e.to_string())?;
    let n = rec.len().min(50_000);
    let dt = 0.0035;
    let mut checksum = Vec3::zeros();
    let reps = 20;
    let t0 = Instant::now();
    for _ in 0..reps {
        for i in 0..n {
            let mag = if i % 4 == 0 {
                MagInput::Fresh(&rec.mag[i])
            } else {
                MagInput::Held
            };
            let e = est.update_with_mag(
                std::hint::black_box(&rec.gyro_rad_s[i]),
                Some(&rec.accel_m_s2[i]),
                mag,
                dt,
            );
            checksum += e.q.q;
        }
    }
    let ns = t0.elapsed().as_nanos() as f64 / (reps * n) as f64;
    println!(
        "cost: {ns:.0} ns per update ({} updates; checksum {:.3})",
        reps * n,
        checksum.norm()
    );
    Ok(())
}

fn stats(name: &str, rec: &Recording) {
    let n = rec.len();
    let dur = rec.t_s[n - 1] - rec.t_s[0];
    let fresh = (1..n).filter(|&i| rec.mag[i] != rec.mag[i - 1]).count();
    let gmax = rec.gyro_rad_s.iter().map(|g| g.norm()).fold(0.0, f64::max);
    let an: Vec<f64> = rec.accel_m_s2.iter().map(|a| a.norm()).collect();
    let amax = an.iter().cloned().fold(0.0, f64::max);
    let dev2 = an.iter().filter(|a| (*a - 9.81).abs() > 2.0).count();
    let mn: Vec<f64> = rec.mag.iter().map(|m| m.norm()).collect();
    let (mmin, mmax) = mn
        .iter()
        .fold((f64::MAX, 0.0f64), |(lo, hi), m| (lo.min(*m), hi.max(*m)));
    let mmean = mn.iter().sum::<f64>() / n as f64;
    let moving = rec.movement.iter().filter(|m| **m).count();
    let field = rec.field_from_start(2.0).unwrap_or_default();
    println!(
        "{name:<44} {dur:6.1}s mag fresh {:5.1}/s | |w|max {gmax:5.2} | |a|max {amax:5.1}, |dev|>2: {:4.1}% | |m| {mmin:5.1}..{mmax:6.1} mean {mmean:5.1} | start field [{:.1}, {:.1}] | moving {:.0}%",
        fresh as f64 / dur,
        100.0 * dev2 as f64 / n as f64,
        field.x,
        field.z,
        100.0 * moving as f64 / n as f64
    );
}

/// [`broad::run`] writing t, errors (deg), ‖m‖, sin(dip) against û, ‖a‖,
/// ‖b̂‖ and the status bits of every sample to `path`.
fn trace(rec: &Recording, s: &ObserverSettings, path: &Path) -> Result<Scores, broad::EvalError> {
    use std::io::Write;
    let mut out = String::from("t_s,total_deg,heading_deg,incl_deg,mag_norm,sin_dip,accel_norm,bias_norm,bx,by,bz,status,movement\n");
    let r = broad::run_with(rec, s, |i, e, err| {
        let (t, h, inc) = err.unwrap_or((f64::NAN, f64::NAN, f64::NAN));
        let m = rec.mag[i];
        let u = e.q.rotate_inverse(&Vec3::z());
        out.push_str(&format!(
            "{:.4},{:.3},{:.3},{:.3},{:.2},{:.4},{:.2},{:.5},{:.5},{:.5},{:.5},{},{}\n",
            rec.t_s[i],
            t.to_degrees(),
            h.to_degrees(),
            inc.to_degrees(),
            m.norm(),
            u.dot(&m) / m.norm(),
            rec.accel_m_s2[i].norm(),
            e.bias_rad_s.norm(),
            e.bias_rad_s.x,
            e.bias_rad_s.y,
            e.bias_rad_s.z,
            e.status,
            rec.movement[i] as u8
        ));
    });
    if let Ok(mut f) = std::fs::File::create(path) {
        let _ = f.write_all(out.as_bytes());
    }
    r
}
