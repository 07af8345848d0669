//! `quadctl replay <log>`: a flight log's recorded IMU and RC samples
//! through the estimator and controller stages again
//! ([`flight_report::replay`]), with the configuration flown (the run
//! folder's `config.toml`) or another one, and what changed: a new log
//! (`replay.ulg`: the recorded IMU, RC and truth, the replayed attitude and
//! commands) and a plot of the recorded against the replayed estimate.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use clap::Args;
use ipc_types::{AttitudeSample, TruthSample};

use flight_core::math::Quat;
use flight_processes::error::CliError;
use flight_processes::logger::{max_thrust_n, RowEncoder};
use flight_report::plots::{self, ReplayPoint};
use flight_report::replay::{self, Agreement, Recording, Replay};
use flight_settings::config::Config;

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// flight.ulg, or a run folder (runs/<ts>/)
    pub log: PathBuf,
    /// Configuration to replay with [default: config.toml beside the log,
    /// the one flown]
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// `key=value` on top of it, e.g. `--set observer.k1=1.2` (any key)
    #[arg(long = "set")]
    pub overrides: Vec<String>,
    /// Folder for replay.ulg and replay.png [default: replay/ beside the log]
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Skip replay.png
    #[arg(long)]
    pub no_plots: bool,
}

fn usage(e: impl std::fmt::Display) -> CliError {
    CliError::Usage(e.to_string())
}

pub fn run(args: &ReplayArgs) -> Result<(), CliError> {
    let path = super::plot::ulog_path(&args.log)
        .ok_or_else(|| usage(format!("{}: no flight.ulg in it", args.log.display())))?;
    if !path.is_file() {
        return Err(usage(format!("{}: no such flight log", path.display())));
    }
    let dir = path.parent().unwrap_or(Path::new(".")).to_path_buf();
    let config_path = match &args.config {
        Some(p) => p.clone(),
        None => {
            let p = dir.join("config.toml");
            if !p.is_file() {
                return Err(usage(format!(
                    "{}: no config.toml beside the log; name the configuration with --config",
                    p.display()
                )));
            }
            p
        }
    };
    let config = Config::load(&config_path)?.with_overrides(&args.overrides)?;
    let log = super::plot::read_ulog(&path)?;
    let rec = Recording::from_log(&log).map_err(|e| usage(format!("{}: {e}", path.display())))?;
    // a recorded change carries every gain: it would undo the caller's
    let own_settings = args.config.is_some() || !args.overrides.is_empty();
    let r = replay::replay(&rec, &config, !own_settings)
        .map_err(|e| usage(format!("{}: {e}", path.display())))?;

    let out_dir = args.out.clone().unwrap_or_else(|| dir.join("replay"));
    std::fs::create_dir_all(&out_dir)
        .map_err(|e| CliError::context(out_dir.display().to_string(), e))?;
    let ulg = out_dir.join("replay.ulg");
    std::fs::write(&ulg, encode(&rec, &r, &config, log.start_timestamp_us))
        .map_err(|e| CliError::context(ulg.display().to_string(), e))?;

    let points = points(&rec, &r, log.start_timestamp_us);
    println!(
        "replay of {} with {}{}",
        path.display(),
        config_path.display(),
        if args.overrides.is_empty() {
            String::new()
        } else {
            format!(" and {}", args.overrides.join(" "))
        }
    );
    print_report(&rec, &r, &points, own_settings);
    println!("wrote {}", ulg.display());
    if !args.no_plots {
        let png = out_dir.join("replay.png");
        plots::replay_figure(&points, "recorded vs replayed estimate", &png)
            .map_err(|e| CliError::context(png.display().to_string(), e))?;
        println!("wrote {}", png.display());
    }
    Ok(())
}

fn agreement(what: &str, a: &Agreement) -> String {
    let first = match a.first_difference {
        Some(i) => format!("; the first difference at sample {i}"),
        None => String::new(),
    };
    format!(
        "{} of {} {what} bit-identical to the recording{first}",
        a.identical, a.compared
    )
}

fn print_report(rec: &Recording, r: &Replay, points: &[ReplayPoint], own_settings: bool) {
    println!(
        "estimator: {} ({} watchdog extrapolations, {} parameter changes applied{})",
        agreement("attitude samples", &r.estimate),
        r.watchdog_cycles,
        r.params_applied,
        if own_settings && !rec.params.is_empty() {
            format!(", {} recorded ones skipped: own settings", rec.params.len())
        } else {
            String::new()
        }
    );
    let missing = imu_missing(rec);
    if missing > 0 {
        println!(
            "  the log misses {missing} IMU samples (the logger fell behind: `imu_gaps` in its status); the estimate after the first gap cannot match"
        );
    }
    let max_diff = points
        .iter()
        .map(|p| p.difference_deg)
        .filter(|d| d.is_finite())
        .fold(0.0, f64::max);
    println!("  largest angle between the recorded and the replayed estimate: {max_diff:.4}°");
    if !rec.truth.is_empty() {
        let err = |f: fn(&ReplayPoint) -> f64| {
            let v: Vec<f64> = points.iter().map(f).filter(|x| x.is_finite()).collect();
            let rms = (v.iter().map(|x| x * x).sum::<f64>() / v.len().max(1) as f64).sqrt();
            (rms, v.iter().cloned().fold(0.0, f64::max))
        };
        let (rec_rms, rec_max) = err(|p| p.recorded_error_deg);
        let (rep_rms, rep_max) = err(|p| p.replayed_error_deg);
        println!(
            "  angle to the simulator's truth: recorded RMS {rec_rms:.3}° max {rec_max:.3}°, replayed RMS {rep_rms:.3}° max {rep_max:.3}°"
        );
    }
    println!(
        "controller (open loop on the replayed estimate): {}",
        agreement("commands", &r.commands)
    );
}

/// IMU samples the log skips between its first and last (by sequence).
fn imu_missing(rec: &Recording) -> u64 {
    rec.imu
        .windows(2)
        .map(|w| w[1].trace.imu_seq.saturating_sub(w[0].trace.imu_seq + 1))
        .sum()
}

fn quat_angle_deg(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    Quat::from_array(*a)
        .inverse()
        .mul(&Quat::from_array(*b))
        .angle()
        .to_degrees()
}

/// One point per recorded attitude sample the replay also produced.
fn points(rec: &Recording, r: &Replay, start_us: u64) -> Vec<ReplayPoint> {
    let truth: HashMap<u64, &TruthSample> = rec.truth.iter().map(|t| (t.imu_seq, t)).collect();
    let deg = |e: &[f64; 3]| e.map(f64::to_degrees);
    rec.attitude
        .iter()
        .zip(&r.attitude)
        .filter_map(|(a, b)| {
            let b: &AttitudeSample = b.as_ref()?;
            let t = truth.get(&a.trace.imu_seq);
            let to_truth = |q: &[f64; 4]| t.map_or(f64::NAN, |t| quat_angle_deg(q, &t.q));
            Some(ReplayPoint {
                t_s: a.trace.sensor_time_us.saturating_sub(start_us) as f64 * 1e-6,
                recorded_deg: deg(&a.euler_rad),
                replayed_deg: deg(&b.euler_rad),
                truth_deg: t.map_or([f64::NAN; 3], |t| deg(&t.euler_rad)),
                difference_deg: quat_angle_deg(&a.q, &b.q),
                recorded_error_deg: to_truth(&a.q),
                replayed_error_deg: to_truth(&b.q),
            })
        })
        .collect()
}

/// The replay as a ULog of the logger's own formats: the recorded IMU, RC
/// and truth, the replayed attitude and commands, the replay's parameters.
fn encode(rec: &Recording, r: &Replay, config: &Config, start_us: u64) -> Vec<u8> {
    let mut e = RowEncoder::new(false, max_thrust_n(config), 1 << 20);
    e.definitions(start_us, config, "replay");
    for s in &rec.imu {
        e.imu(s);
    }
    for s in &rec.rc {
        e.rc(s);
    }
    for s in r.attitude.iter().flatten() {
        e.attitude(s);
    }
    for s in &r.control {
        e.control(s);
    }
    for s in &rec.truth {
        e.truth(s);
    }
    e.enc.take()
}
