//! `quadctl calibrate gyro|accel|mag|rc|esc`: the calibrations of Section
//! 4.2 and Table 5.1 over the live link (the pipeline stopped), each
//! written into the configuration and reported.
//!
//! - gyro: `b̂_g` = mean of ω_B at rest (6 s);
//! - accel: `b̂_a` = mean of a_B + g e3 at rest and level (6 s);
//! - mag: at least 1000 fresh magnetometer samples while the vehicle is
//!   turned about every axis, fitted with (4.13)–(4.15) to (4.11);
//! - rc: the stick channels' min / max while the pilot moves every stick to
//!   its extremes, and the trims where the sticks rest at the end (throttle
//!   low: its trim is its minimum, as in Table 5.1);
//! - esc: the throttle channel's endpoints become the ESC range P_𝒯,min /
//!   P_𝒯,max of (5.5) (`pwm.min_us`, `pwm.max_us`); the ESCs then learn the
//!   same endpoints through the autopilot's ESC calibration
//!   (docs/deployment.md).
//!
//! The result goes into the `--output` file, by default the `--config` file
//! itself when it is an overlay (`base = …`), otherwise a new overlay
//! `calibration.toml` next to it. Only the calibrated keys change; comments
//! and layout stay (toml_edit); the previous file is kept as `<file>.bak`;
//! the result must load, or the file is restored.

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::Args;
use mavlink::dialects::common::MavMessage;

use super::link_session::{self, Session};
use flight_core::estimation::calibration::{
    AccelBiasCalibration, GyroBiasCalibration, MIN_MAG_SAMPLES,
};
use flight_core::estimation::fit_magnetometer;
use flight_core::math::Vec3;
use flight_link::messages::{self, fields};
use flight_processes::error::CliError;
use flight_settings::config::Config;
use ipc_types::monotonic_ns;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Sensor {
    Gyro,
    Accel,
    Mag,
    Rc,
    Esc,
}

#[derive(Debug, Clone, Args)]
pub struct CalibrateArgs {
    /// What to calibrate
    #[arg(value_enum)]
    pub what: Sensor,
    /// Configuration file (link, ids, the keys to update) [default: the built-in config/default.toml]
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override one key for this run, e.g. --set link.url="serial:/dev/ttyACM0:921600" (repeatable)
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Write the result into this TOML file [default: the --config file if
    /// it is an overlay (base = …), else calibration.toml next to it]
    #[arg(long)]
    pub output: Option<PathBuf>,
    /// Recording time, s [default: gyro and accel 6 (Section 4.2), rc and esc 20]
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Magnetometer samples to collect (Section 4.2: at least 1000)
    #[arg(long, default_value_t = MIN_MAG_SAMPLES)]
    pub samples: usize,
    /// Give up on the magnetometer after this long, s
    #[arg(long, default_value_t = 180.0)]
    pub timeout_s: f64,
    /// Print the result without writing it
    #[arg(long)]
    pub dry_run: bool,
}

/// Largest per-sample spread of a gyro axis at rest, rad/s (the BMI055's
/// noise is ~0.006 rad/s at 1 kHz; a hand-held vehicle moves far more).
pub const REST_GYRO_STD_RAD_S: f64 = 0.05;
/// Largest mean rate that still counts as rest, rad/s.
pub const REST_GYRO_MEAN_RAD_S: f64 = 0.1;
/// Largest per-sample spread of an accelerometer axis at rest, m/s².
pub const REST_ACCEL_STD_M_S2: f64 = 0.5;
/// Level: the horizontal axes read at most this (≈ 5° of tilt), m/s².
pub const LEVEL_ACCEL_M_S2: f64 = 0.85;
/// A stick that moved less than this was not moved to its extremes, µs.
pub const MIN_STICK_TRAVEL_US: u16 = 400;
/// Trims are read from this last part of the recording, s.
pub const TRIM_WINDOW_S: f64 = 1.5;

/// Standard error of the mean of correlated samples (the sensor's low-pass
/// filter correlates neighbours), from the spread of 10 batch means.
pub fn batch_standard_error(v: &[Vec3]) -> Vec3 {
    const BATCHES: usize = 10;
    let n = v.len() / BATCHES;
    if n == 0 {
        return Vec3::repeat(f64::NAN);
    }
    let means: Vec<Vec3> = v
        .chunks_exact(n)
        .take(BATCHES)
        .map(|c| mean_std(c).0)
        .collect();
    mean_std(&means).1 * (BATCHES as f64 / (BATCHES - 1) as f64).sqrt() / (BATCHES as f64).sqrt()
}

/// Mean and per-sample standard deviation of 3-vectors.
fn mean_std(v: &[Vec3]) -> (Vec3, Vec3) {
    let n = v.len().max(1) as f64;
    let mean = v.iter().fold(Vec3::zeros(), |a, x| a + x) / n;
    let var = v.iter().fold(Vec3::zeros(), |a, x| {
        a + (x - mean).component_mul(&(x - mean))
    }) / n;
    (mean, var.map(f64::sqrt))
}

/// Section 4.2 gyro bias from samples at rest; refuses a moving vehicle.
pub fn gyro_bias(samples: &[Vec3]) -> Result<(Vec3, Vec3), String> {
    if samples.len() < 100 {
        return Err(format!(
            "only {} gyro samples arrived (is HIGHRES_IMU streaming?)",
            samples.len()
        ));
    }
    let mut cal = GyroBiasCalibration::default();
    for s in samples {
        if !cal.push(s) {
            return Err("a gyro sample is not finite".into());
        }
    }
    let (mean, std) = mean_std(samples);
    if std.max() > REST_GYRO_STD_RAD_S || mean.norm() > REST_GYRO_MEAN_RAD_S {
        return Err(format!(
            "the vehicle moved (gyro σ {:.3} rad/s, mean {:.3} rad/s): let it rest untouched and repeat",
            std.max(),
            mean.norm()
        ));
    }
    Ok((cal.bias().unwrap_or(mean), std))
}

/// Section 4.2 accelerometer bias from samples at rest and level.
pub fn accel_bias(samples: &[Vec3], gravity_m_s2: f64) -> Result<(Vec3, Vec3), String> {
    if samples.len() < 100 {
        return Err(format!(
            "only {} accelerometer samples arrived (is HIGHRES_IMU streaming?)",
            samples.len()
        ));
    }
    let mut cal = AccelBiasCalibration::default();
    for s in samples {
        if !cal.push(s) {
            return Err("an accelerometer sample is not finite".into());
        }
    }
    let (mean, std) = mean_std(samples);
    if std.max() > REST_ACCEL_STD_M_S2 {
        return Err(format!(
            "the vehicle moved (accelerometer σ {:.2} m/s²): let it rest and repeat",
            std.max()
        ));
    }
    if mean.x.abs() > LEVEL_ACCEL_M_S2
        || mean.y.abs() > LEVEL_ACCEL_M_S2
        || mean.z > -0.8 * gravity_m_s2
    {
        return Err(format!(
            "the vehicle is not level and upright (mean a_B = [{:.2}, {:.2}, {:.2}] m/s²; level reads [0, 0, −g]): \
             put it on a level surface",
            mean.x, mean.y, mean.z
        ));
    }
    Ok((cal.bias(gravity_m_s2).unwrap_or(mean), std))
}

/// The narrowest spread of the samples, as a fraction of their mean norm,
/// below which they cannot determine the ellipsoid (4.12): a vehicle left at
/// rest, or turned about one axis only.
pub const MIN_MAG_SPREAD: f64 = 0.1;

/// Refuses magnetometer samples that do not surround the field.
pub fn mag_coverage(samples: &[Vec3]) -> Result<(), String> {
    let n = samples.len().max(1) as f64;
    let mean = samples.iter().fold(Vec3::zeros(), |a, m| a + m) / n;
    let radius = samples.iter().map(|m| m.norm()).sum::<f64>() / n;
    let cov = samples
        .iter()
        .map(|m| (m - mean) * (m - mean).transpose())
        .fold(flight_core::math::Mat3::zeros(), |a, c| a + c)
        / n;
    let narrowest = cov.symmetric_eigenvalues().min().max(0.0).sqrt();
    // NaN (no samples) fails too
    if narrowest.is_nan() || narrowest < MIN_MAG_SPREAD * radius {
        return Err(format!(
            "the samples span only {:.1} % of the field along their narrowest direction (need {:.0} %): \
             rotate the vehicle about all three axes, upside down too (Section 4.2)",
            100.0 * narrowest / radius.max(1e-12),
            100.0 * MIN_MAG_SPREAD
        ));
    }
    Ok(())
}

/// One stick channel's result.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StickRange {
    pub name: &'static str,
    pub channel: u8,
    pub min_us: u16,
    pub trim_us: u16,
    pub max_us: u16,
}

/// Extremes and trim of one channel from `(t_s, µs)` samples.
pub fn stick_range(
    name: &'static str,
    channel: u8,
    samples: &[(f64, u16)],
    throttle: bool,
) -> Result<StickRange, String> {
    let valid: Vec<(f64, u16)> = samples
        .iter()
        .copied()
        .filter(|(_, v)| (800..=2200).contains(v))
        .collect();
    let Some(&(t_end, _)) = valid.last() else {
        return Err(format!("channel {channel} ({name}) was not received"));
    };
    let min = valid.iter().map(|s| s.1).min().unwrap_or(0);
    let max = valid.iter().map(|s| s.1).max().unwrap_or(0);
    if max - min < MIN_STICK_TRAVEL_US {
        return Err(format!(
            "channel {channel} ({name}) moved only {} µs: move every stick to all its extremes during the recording",
            max - min
        ));
    }
    let mut last: Vec<u16> = valid
        .iter()
        .filter(|(t, _)| *t >= t_end - TRIM_WINDOW_S)
        .map(|s| s.1)
        .collect();
    last.sort_unstable();
    let spread = last[last.len() - 1] - last[0];
    if spread > 20 {
        return Err(format!(
            "channel {channel} ({name}) moved by {spread} µs in the last {TRIM_WINDOW_S} s: \
             leave the sticks at rest at the end"
        ));
    }
    let rest = last[last.len() / 2];
    let trim = if throttle {
        if rest > min + 50 {
            return Err(format!(
                "the throttle (channel {channel}) must be low at the end, it rests at {rest} µs"
            ));
        }
        min
    } else {
        let mid = (min + max) / 2;
        if rest.abs_diff(mid) > 150 {
            return Err(format!(
                "channel {channel} ({name}) rests at {rest} µs, far from its centre {mid} µs: centre it at the end"
            ));
        }
        rest
    };
    Ok(StickRange {
        name,
        channel,
        min_us: min,
        trim_us: trim,
        max_us: max,
    })
}

/// The file the result goes to and, when it must be created, its `base`.
pub fn output_target(
    args_output: Option<&Path>,
    config: Option<&Path>,
) -> Result<(PathBuf, String), CliError> {
    let base_for = |target: &Path, config: Option<&Path>| -> String {
        match config {
            None => "default".to_string(),
            Some(c) => {
                let same_dir = target.parent().map(Path::to_path_buf).unwrap_or_default()
                    == c.parent().map(Path::to_path_buf).unwrap_or_default();
                match (same_dir, c.file_name()) {
                    (true, Some(f)) => f.to_string_lossy().into_owned(),
                    _ => std::fs::canonicalize(c)
                        .unwrap_or_else(|_| c.to_path_buf())
                        .display()
                        .to_string(),
                }
            }
        }
    };
    if let Some(o) = args_output {
        return Ok((o.to_path_buf(), base_for(o, config)));
    }
    match config {
        None => Ok((PathBuf::from("calibration.toml"), "default".into())),
        Some(c) => {
            let text = std::fs::read_to_string(c)
                .map_err(|e| CliError::Usage(format!("{}: {e}", c.display())))?;
            let is_overlay = text
                .parse::<toml_edit::DocumentMut>()
                .map(|d| d.contains_key("base"))
                .unwrap_or(false);
            if is_overlay {
                Ok((c.to_path_buf(), String::new()))
            } else {
                let t = c.with_file_name("calibration.toml");
                let b = base_for(&t, Some(c));
                Ok((t, b))
            }
        }
    }
}

/// Sets `path` (e.g. `["rc", "roll", "min_us"]`) in a TOML document,
/// keeping the comments around it; a missing table is created (inline below
/// the top level, so the overlay reads `roll = { min_us = … }`).
pub fn set_key(
    doc: &mut toml_edit::DocumentMut,
    path: &[&str],
    value: toml_edit::Value,
) -> Result<(), String> {
    let (last, parents) = path.split_last().ok_or("empty key")?;
    let mut cur: &mut dyn toml_edit::TableLike = doc.as_table_mut();
    for (depth, key) in parents.iter().enumerate() {
        if !cur.contains_key(key) {
            let item = if depth == 0 {
                toml_edit::Item::Table(toml_edit::Table::new())
            } else {
                toml_edit::Item::Value(toml_edit::Value::InlineTable(toml_edit::InlineTable::new()))
            };
            cur.insert(key, item);
        }
        cur = cur
            .get_mut(key)
            .and_then(|i| i.as_table_like_mut())
            .ok_or_else(|| format!("{} is not a table", path[..=depth].join(".")))?;
    }
    match cur.get_mut(last) {
        Some(toml_edit::Item::Value(old)) => {
            // A trailing comment stays with the key; whitespace is renewed.
            let comment = old
                .decor()
                .suffix()
                .and_then(|s| s.as_str())
                .filter(|s| s.contains('#'))
                .map(str::to_string);
            *old = value;
            if let Some(c) = comment {
                old.decor_mut().set_suffix(c);
            }
        }
        _ => {
            cur.insert(last, toml_edit::Item::Value(value));
        }
    }
    Ok(())
}

/// Writes `edits` into `target` (created with `base` if missing), keeps the
/// old file as `.bak`, and checks that the result loads; if it does not, the
/// old content is restored.
pub fn write_edits(
    target: &Path,
    base: &str,
    edits: &[(Vec<&str>, toml_edit::Value)],
) -> Result<(), CliError> {
    let old = std::fs::read_to_string(target).ok();
    let mut doc: toml_edit::DocumentMut = match &old {
        Some(t) => t
            .parse()
            .map_err(|e| CliError::Usage(format!("{}: not valid TOML: {e}", target.display())))?,
        None => format!(
            "# Calibration written by `quadctl calibrate`; laid over its base.\nbase = {}\n",
            toml_edit::Value::from(base)
        )
        .parse()
        .map_err(CliError::runtime)?,
    };
    for (path, v) in edits {
        set_key(&mut doc, path, v.clone())
            .map_err(|e| CliError::Usage(format!("{}: {e}", target.display())))?;
    }
    let io = |e: std::io::Error| CliError::context(target.display().to_string(), e);
    if let Some(o) = &old {
        std::fs::write(bak_path(target), o).map_err(io)?;
    }
    let tmp = target.with_extension("toml.tmp");
    std::fs::write(&tmp, doc.to_string()).map_err(io)?;
    std::fs::rename(&tmp, target).map_err(io)?;
    if let Err(e) = Config::load(target) {
        match &old {
            Some(o) => std::fs::write(target, o).map_err(io)?,
            None => std::fs::remove_file(target).map_err(io)?,
        }
        return Err(CliError::Usage(format!(
            "the result does not load, {} left as it was: {e}",
            target.display()
        )));
    }
    Ok(())
}

fn bak_path(p: &Path) -> PathBuf {
    let mut s = p.as_os_str().to_owned();
    s.push(".bak");
    PathBuf::from(s)
}

fn array3(v: &Vec3, decimals: usize) -> toml_edit::Value {
    let mut a = toml_edit::Array::new();
    for x in v.iter() {
        let r = format!("{x:.decimals$}").parse::<f64>().unwrap_or(*x);
        a.push(r + 0.0);
    }
    toml_edit::Value::Array(a)
}

fn int(v: u16) -> toml_edit::Value {
    toml_edit::Value::from(v as i64)
}

pub fn run(args: &CalibrateArgs) -> Result<(), CliError> {
    let mut config = match &args.config {
        Some(p) => Config::load(p)?,
        None => Config::default_config(),
    };
    if !args.overrides.is_empty() {
        config = config.with_overrides(&args.overrides)?;
    }
    let duration_s = args.duration_s.unwrap_or(match args.what {
        Sensor::Gyro | Sensor::Accel => 6.0,
        _ => 20.0,
    });
    if !(duration_s.is_finite() && (0.5..=600.0).contains(&duration_s)) {
        return Err(CliError::Usage("--duration-s must be 0.5–600".into()));
    }
    if args.samples < MIN_MAG_SAMPLES {
        return Err(CliError::Usage(format!(
            "--samples must be at least {MIN_MAG_SAMPLES} (Section 4.2)"
        )));
    }
    if !(args.timeout_s.is_finite() && args.timeout_s > 0.0) {
        return Err(CliError::Usage("--timeout-s must be > 0".into()));
    }
    let (target, base) = output_target(args.output.as_deref(), args.config.as_deref())?;
    let url = link_session::link_url(&config)?;
    link_session::require_pipeline_stopped(&config.instance())?;
    flight_runtime::signals::install();
    let mut session = Session::open(&url, &config).map_err(|e| CliError::Usage(e.to_string()))?;
    let hb = Duration::from_millis(config.link.heartbeat_timeout_ms as u64);
    let ap = session.wait_heartbeat(hb)?.ok_or_else(|| {
        CliError::Usage(format!(
            "no autopilot HEARTBEAT on {url} within {:.1} s",
            hb.as_secs_f64()
        ))
    })?;
    eprintln!(
        "connected to {} (system {}) on {url}",
        ap.name(),
        ap.system_id
    );
    let l = &config.link;
    session
        .request_streams(l.imu_stream_hz, l.rc_stream_hz, l.servo_stream_hz)
        .map_err(|e| CliError::context("link", e))?;
    // The stream's new rate and the sensor filters settle.
    session.run_for(Duration::from_millis(300), |_, _, _| {
        ControlFlow::Continue(())
    })?;

    let edits = match args.what {
        Sensor::Gyro | Sensor::Accel => rest(args.what, &mut session, &config, duration_s)?,
        Sensor::Mag => mag(&mut session, &config, args.samples, args.timeout_s)?,
        Sensor::Rc | Sensor::Esc => sticks(args.what, &mut session, &config, duration_s)?,
    };
    if args.dry_run {
        println!("dry run: nothing written");
        return Ok(());
    }
    write_edits(&target, &base, &edits)?;
    let keys: Vec<String> = edits.iter().map(|(p, _)| p.join(".")).collect();
    println!("wrote {} to {}", keys.join(", "), target.display());
    Ok(())
}

type Edits = Vec<(Vec<&'static str>, toml_edit::Value)>;

fn rest(
    what: Sensor,
    session: &mut Session,
    config: &Config,
    duration_s: f64,
) -> Result<Edits, CliError> {
    eprintln!("recording {duration_s} s at rest: do not touch the vehicle");
    let (mut gyro, mut accel) = (vec![], vec![]);
    session.run_for(Duration::from_secs_f64(duration_s), |_, m, _| {
        if let MavMessage::HIGHRES_IMU(d) = m {
            let f = messages::read_highres_imu(d);
            let v = |a: [f32; 3]| Vec3::new(a[0] as f64, a[1] as f64, a[2] as f64);
            if f.fields_updated & fields::GYRO == fields::GYRO {
                gyro.push(v(f.gyro_rad_s));
            }
            if f.fields_updated & fields::ACCEL == fields::ACCEL {
                accel.push(v(f.accel_m_s2));
            }
        }
        ControlFlow::Continue(())
    })?;
    let f = |v: &Vec3, d: usize| format!("[{:.d$}, {:.d$}, {:.d$}]", v.x, v.y, v.z);
    if what == Sensor::Gyro {
        let (b, std) = gyro_bias(&gyro).map_err(CliError::Usage)?;
        println!(
            "gyro bias at rest (Section 4.2) from {} samples over {duration_s} s: b̂_g = {} rad/s \
             (σ per sample {} rad/s, standard error of b̂_g {} rad/s)",
            gyro.len(),
            f(&b, 6),
            f(&std, 4),
            f(&batch_standard_error(&gyro), 6)
        );
        Ok(vec![(
            vec!["calibration", "gyro_bias_rad_s"],
            array3(&b, 6),
        )])
    } else {
        let g = config.vehicle.gravity_m_s2;
        let (b, std) = accel_bias(&accel, g).map_err(CliError::Usage)?;
        println!(
            "accelerometer bias at rest, level (Section 4.2) from {} samples over {duration_s} s: \
             b̂_a = mean + g e3 = {} m/s² (g = {g}, σ per sample {} m/s², standard error of b̂_a {} m/s²)",
            accel.len(),
            f(&b, 4),
            f(&std, 3),
            f(&batch_standard_error(&accel), 4)
        );
        Ok(vec![(
            vec!["calibration", "accel_bias_m_s2"],
            array3(&b, 4),
        )])
    }
}

fn mag(
    session: &mut Session,
    config: &Config,
    want: usize,
    timeout_s: f64,
) -> Result<Edits, CliError> {
    if config.calibration.mag_by_autopilot {
        return Err(CliError::Usage(
            "calibration.mag_by_autopilot = true: the autopilot calibrates the magnetometer \
             before it sends the field; set it to false to calibrate it here instead"
                .into(),
        ));
    }
    eprintln!("turn the vehicle slowly about every axis (all orientations, upside down too) until {want} samples");
    let mut samples: Vec<Vec3> = Vec::with_capacity(want);
    let started = monotonic_ns();
    let mut next_progress = started + 2_000_000_000;
    let mut progress = flight_report::progress::Progress::new("magnetometer samples", want);
    progress.start("turn the vehicle");
    session.run_for(Duration::from_secs_f64(timeout_s), |_, m, rx| {
        if let MavMessage::HIGHRES_IMU(d) = m {
            let f = messages::read_highres_imu(d);
            if f.fields_updated & fields::MAG == fields::MAG {
                samples.push(Vec3::new(
                    f.mag_gauss[0] as f64,
                    f.mag_gauss[1] as f64,
                    f.mag_gauss[2] as f64,
                ));
            }
        }
        progress.set_position(samples.len());
        if rx >= next_progress && !progress.is_bar() {
            next_progress = rx + 2_000_000_000;
            eprintln!("  {}/{want} magnetometer samples", samples.len());
        }
        if samples.len() >= want {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    })?;
    progress.finish();
    if samples.len() < want {
        return Err(CliError::Usage(format!(
            "only {} fresh magnetometer samples in {timeout_s} s (need {want}): is the magnetometer streaming?",
            samples.len()
        )));
    }
    mag_coverage(&samples).map_err(CliError::Usage)?;
    let field_norm = Vec3::from(config.observer.mag_ref).norm();
    let cal = fit_magnetometer(&samples, field_norm)
        .map_err(|e| CliError::Usage(format!("magnetometer fit: {e}")))?;
    print!("{}", super::calibrate_mag::report(&cal, field_norm));
    Ok(vec![
        (
            vec!["calibration", "mag_scale"],
            array3(&Vec3::from(cal.scale), 6),
        ),
        (
            vec!["calibration", "mag_misalignment_rad"],
            array3(&Vec3::from(cal.misalignment_rad), 6),
        ),
        (vec!["calibration", "mag_offset"], array3(&cal.offset, 6)),
    ])
}

fn sticks(
    what: Sensor,
    session: &mut Session,
    config: &Config,
    duration_s: f64,
) -> Result<Edits, CliError> {
    let rc = &config.rc;
    let channels: Vec<(&'static str, u8, bool)> = match what {
        Sensor::Esc => vec![("throttle", rc.throttle.channel, true)],
        _ => vec![
            ("roll", rc.roll.channel, false),
            ("pitch", rc.pitch.channel, false),
            ("throttle", rc.throttle.channel, true),
            ("yaw", rc.yaw.channel, false),
        ],
    };
    if what == Sensor::Esc {
        eprintln!("recording {duration_s} s: move the throttle stick fully up and fully down, leave it low at the end (propellers off!)");
    } else {
        eprintln!("recording {duration_s} s: move every stick to all its extremes, then centre roll, pitch and yaw and leave the throttle low");
    }
    let mut rec: Vec<Vec<(f64, u16)>> = vec![vec![]; channels.len()];
    let t0 = monotonic_ns();
    session.run_for(Duration::from_secs_f64(duration_s), |_, m, rx| {
        if let MavMessage::RC_CHANNELS(d) = m {
            let ch = messages::read_rc_channels(d);
            let t = (rx - t0) as f64 / 1e9;
            for (r, (_, c, _)) in rec.iter_mut().zip(&channels) {
                if let Some(v) = ch.get(usize::from(*c).wrapping_sub(1)) {
                    r.push((t, *v));
                }
            }
        }
        ControlFlow::Continue(())
    })?;
    let mut ranges = vec![];
    for (r, (name, c, throttle)) in rec.iter().zip(&channels) {
        ranges.push(stick_range(name, *c, r, *throttle).map_err(CliError::Usage)?);
    }
    let mut edits: Edits = vec![];
    if what == Sensor::Esc {
        let t = ranges[0];
        println!(
            "throttle channel {} spans {}–{} µs: ESC range P_T,min = {} µs, P_T,max = {} µs of (5.5), disarmed {} µs",
            t.channel, t.min_us, t.max_us, t.min_us, t.max_us, t.min_us
        );
        println!(
            "now teach the ESCs the same endpoints (propellers off): PX4: PWM_MAIN_MIN{{1..4}} = {}, PWM_MAIN_MAX{{1..4}} = {} \
             (PWM_AUX_* on FMU outputs), then QGroundControl › Power › ESC calibration; ArduPilot: \
             MOT_PWM_MIN = {}, MOT_PWM_MAX = {}, ESC_CALIBRATION = 3, power-cycle (docs/deployment.md)",
            t.min_us, t.max_us, t.min_us, t.max_us
        );
        edits.push((vec!["pwm", "min_us"], int(t.min_us)));
        edits.push((vec!["pwm", "max_us"], int(t.max_us)));
        edits.push((vec!["pwm", "disarmed_us"], int(t.min_us)));
        return Ok(edits);
    }
    println!(
        "{:<9} {:>7} {:>7} {:>7} {:>7}   (Table 5.1)",
        "stick", "channel", "min µs", "trim µs", "max µs"
    );
    for r in &ranges {
        println!(
            "{:<9} {:>7} {:>7} {:>7} {:>7}",
            r.name, r.channel, r.min_us, r.trim_us, r.max_us
        );
        for (key, v) in [
            ("min_us", r.min_us),
            ("trim_us", r.trim_us),
            ("max_us", r.max_us),
        ] {
            edits.push((vec!["rc", r.name, key], int(v)));
        }
    }
    Ok(edits)
}

#[cfg(test)]
mod tests;
