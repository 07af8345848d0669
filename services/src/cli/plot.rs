//! `quadctl plot <log>`: the thesis's figures from a flight log — the
//! estimation plot of Fig. 4.2 (estimated and true roll, pitch, yaw, and
//! the estimator's error), the tracking plots of Figs. 6.2, 6.3 and
//! 6.9–6.13 (estimated vs reference attitude, motor PWM) and a latency
//! histogram — and `quadctl export <log> --csv <dir>` (one CSV per topic).
//!
//! A log is a ULog file written by the logger, or a run folder
//! `runs/<ts>/` (its `flight.ulg`, else the launcher's `flight.csv`).

use std::path::{Path, PathBuf};

use clap::Args;

use flight_processes::error::CliError;
use flight_report::plots;
use flight_report::rows::rows_from_ulog;
use flight_report::summary::Row;
use flight_report::ulog;

#[derive(Debug, Args)]
pub struct PlotArgs {
    /// flight.ulg, or a run folder (runs/<ts>/)
    pub log: PathBuf,
    /// Folder for the PNGs [default: the log's folder]
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Plot from this time on, s since the log's start (e.g. one step of Fig. 6.3)
    #[arg(long)]
    pub from_s: Option<f64>,
    /// Plot up to this time, s since the log's start
    #[arg(long)]
    pub to_s: Option<f64>,
}

#[derive(Debug, Args)]
pub struct ExportArgs {
    /// A ULog file (flight.ulg) or a run folder holding one
    pub log: PathBuf,
    /// Write `<stem>_<topic>_<instance>.csv` for every topic here
    #[arg(long)]
    pub csv: PathBuf,
}

fn usage(e: impl std::fmt::Display) -> CliError {
    CliError::Usage(e.to_string())
}

/// The ULog file a log argument names.
pub(crate) fn ulog_path(log: &Path) -> Option<PathBuf> {
    if log.is_dir() {
        let p = log.join("flight.ulg");
        p.is_file().then_some(p)
    } else {
        Some(log.to_path_buf())
    }
}

/// Reads a ULog file for `export`, `plot` and `replay`. A log cut short (a
/// power loss, a full disk) is read up to its last whole message, with a
/// warning on stderr naming the byte it was cut at; the command goes on
/// with what is there and exits 0 (docs/ground-station.md). A file that is
/// not a ULog at all is an error naming it.
pub(crate) fn read_ulog(p: &Path) -> Result<ulog::UlogFile, CliError> {
    let file = ulog::read(p).map_err(|e| usage(format!("{}: {e}", p.display())))?;
    if file.truncated_bytes > 0 {
        let len = std::fs::metadata(p).map_or(0, |m| m.len());
        eprintln!(
            "warning: {}: truncated at byte {} (the last {} bytes are not a whole message); reading what is before it",
            p.display(),
            len.saturating_sub(file.truncated_bytes as u64),
            file.truncated_bytes
        );
    }
    Ok(file)
}

/// Rows from the launcher's `flight.csv` (no latencies: the column may be empty).
fn rows_from_flight_csv(path: &Path) -> Result<Vec<Row>, CliError> {
    let names = [
        "t_s",
        "roll_ref_deg",
        "pitch_ref_deg",
        "yaw_ref_deg",
        "roll_est_deg",
        "pitch_est_deg",
        "yaw_est_deg",
        "roll_true_deg",
        "pitch_true_deg",
        "yaw_true_deg",
        "estimator_err_deg",
        "pwm1",
        "pwm2",
        "pwm3",
        "pwm4",
        "armed",
    ];
    let t = flight_report::recording::read_columns(path, &names, &[], &[])?;
    Ok(t.rows
        .iter()
        .map(|r| Row {
            t_s: r[0],
            reference_deg: [r[1], r[2], r[3]],
            estimate_deg: [r[4], r[5], r[6]],
            truth_deg: [r[7], r[8], r[9]],
            estimator_angle_deg: r[10],
            pwm_us: [r[11] as u16, r[12] as u16, r[13] as u16, r[14] as u16],
            armed: r[15] != 0.0,
            latency_ns: None,
        })
        .collect())
}

/// Loads the rows a log argument names, and a label for the titles.
pub fn load_rows(log: &Path) -> Result<(Vec<Row>, String), CliError> {
    if let Some(p) = ulog_path(log) {
        let file = read_ulog(&p)?;
        let rows = rows_from_ulog(&file).map_err(|e| usage(format!("{}: {e}", p.display())))?;
        let label = file.info.get("sys_mcu").map_or("flight".to_string(), |s| {
            s.replace("companion computer, ", "")
        });
        return Ok((rows, label));
    }
    let csv = log.join("flight.csv");
    if csv.is_file() {
        return Ok((rows_from_flight_csv(&csv)?, "flight".into()));
    }
    Err(usage(format!(
        "{}: no flight.ulg or flight.csv in this folder",
        log.display()
    )))
}

pub fn plot(args: &PlotArgs) -> Result<(), CliError> {
    let (mut rows, label) = load_rows(&args.log)?;
    let from = args.from_s.unwrap_or(f64::NEG_INFINITY);
    let to = args.to_s.unwrap_or(f64::INFINITY);
    if from.is_nan() || to.is_nan() || from >= to {
        return Err(usage(format!("--from-s {from} must be before --to-s {to}")));
    }
    rows.retain(|r| r.t_s >= from && r.t_s <= to);
    if rows.is_empty() {
        return Err(usage(
            "no samples in the log (or in the --from-s/--to-s window)",
        ));
    }
    let out = match &args.out {
        Some(o) => o.clone(),
        None if args.log.is_dir() => args.log.clone(),
        None => args
            .log
            .parent()
            .map_or(PathBuf::from("."), Path::to_path_buf),
    };
    std::fs::create_dir_all(&out).map_err(|e| CliError::context(out.display().to_string(), e))?;
    let figures = [
        (
            "estimation.png",
            plots::estimation_figure(
                &rows,
                &format!("Estimated vs true attitude (Fig. 4.2), {label}"),
                &out.join("estimation.png"),
            ),
        ),
        (
            "attitude.png",
            plots::attitude_figure(
                &rows,
                &format!("{label}: estimated vs reference attitude, motor PWM (Figs. 6.2, 6.3, 6.9-6.13)"),
                &out.join("attitude.png"),
            ),
        ),
    ];
    for (name, r) in figures {
        match r {
            Ok(()) => println!("{}", out.join(name).display()),
            Err(e) => return Err(CliError::context(name.to_string(), e)),
        }
    }
    let lat: Vec<f64> = rows
        .iter()
        .filter_map(|r| r.latency_ns)
        .map(|l| l as f64 / 1e3)
        .collect();
    if lat.is_empty() {
        eprintln!("quadctl plot: no latencies in this log: latency.png skipped");
    } else {
        plots::latency_figure(
            &lat,
            "IMU received → motor command sent",
            &out.join("latency.png"),
        )
        .map_err(|e| CliError::context("latency.png", e))?;
        println!("{}", out.join("latency.png").display());
    }
    Ok(())
}

pub fn export(args: &ExportArgs) -> Result<(), CliError> {
    let p = ulog_path(&args.log).ok_or_else(|| {
        usage(format!(
            "{}: no flight.ulg in this folder",
            args.log.display()
        ))
    })?;
    let file = read_ulog(&p)?;
    let stem = p
        .file_stem()
        .map_or("flight".into(), |s| s.to_string_lossy().into_owned());
    let files = ulog::export_csv(&file, &args.csv, &stem)
        .map_err(|e| CliError::context(args.csv.display().to_string(), e))?;
    // Never an empty output without a word.
    for t in file.topics.iter().filter(|t| t.is_empty()) {
        eprintln!("warning: {}: topic {} has no rows", p.display(), t.name);
    }
    if file.messages.is_empty() {
        eprintln!("warning: {}: the log holds no messages", p.display());
    }
    for f in files {
        println!("{}", f.display());
    }
    Ok(())
}
