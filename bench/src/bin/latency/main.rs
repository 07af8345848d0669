//! The latency harness: the real pipeline processes fed by a 1 kHz IMU
//! source over a pseudo-terminal, against a UNIX-socket baseline and the
//! same stages as plain function calls, each with and without pinning and
//! SCHED_FIFO, idle and under a CPU hog, next to the machine's own timing
//! floor measured in the same run.
//!
//! Writes `report.md`, one `.hgrm` percentile file per configuration and a
//! PNG of the latency distributions into `--out` (default
//! `bench/reports/<timestamp>/`), and prints the report.
//!
//! ```text
//! cargo build --release --workspace
//! target/release/latency --quick          # ≤ 60 s smoke run (CI)
//! target/release/latency --long           # 10 min (600 k cycles) of the default, then the matrix
//! ```
//!
//! The configurations are in [`variant`], one configuration's run in
//! [`run`], the baseline processes in [`role`], the report in [`report`]
//! and its `.hgrm` files and PNG in [`files`].

mod figures;
mod files;
mod paired;
mod report;
mod role;
mod run;
mod variant;

use std::path::{Path, PathBuf};
use std::time::Duration;

use bench::floor::{self, Floor, StallDetector};
use clap::Parser;
use flight_settings::config::Config;

use files::{plot, write_hgrm};
use report::report;
use role::{run_role, Role};
use run::{run_variant, RunResult};
use variant::Variant;

#[derive(Parser)]
#[command(about = "Pipeline latency against a socket baseline and the machine's own floor")]
struct Args {
    #[command(subcommand)]
    role: Option<Role>,
    /// ≤ 60 s smoke run: short measurements, no hog/unpinned variants of the baselines
    #[arg(long)]
    quick: bool,
    /// 10 minutes (600 k cycles) of the default configuration first
    #[arg(long)]
    long: bool,
    /// Length of the `--long` run, s
    #[arg(long, default_value_t = 600.0, value_parser = positive_seconds)]
    long_s: f64,
    /// Seconds measured per configuration [default: 3, quick: 2]
    #[arg(long)]
    seconds: Option<f64>,
    /// Report folder [default: bench/reports/<timestamp>]
    #[arg(long)]
    out: Option<PathBuf>,
    /// Configuration file for the pipeline [default: built-in]
    #[arg(long)]
    config: Option<PathBuf>,
}

fn main() {
    let args = Args::parse();
    flight_processes::logging::init();
    match &args.role {
        Some(Role::Run {
            stage,
            config,
            pty,
            sock_dir,
            tag,
        }) => run_role(*stage, config, pty, sock_dir, tag),
        None => harness(&args),
    }
}

/// The whole run: the floor, the long run if asked for, the matrix, then
/// the files and the report.
fn harness(args: &Args) {
    flight_runtime::node::quiet_iceoryx_log();
    let base = match &args.config {
        Some(p) => Config::load(p).expect("config"),
        None => Config::default_config(),
    };
    let seconds = args.seconds.unwrap_or(if args.quick { 2.0 } else { 3.0 });
    let dir = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("bench/reports").join(flight_runtime::run_stamp()));
    std::fs::create_dir_all(&dir).expect("report dir");

    eprintln!("machine floor…");
    let floor = machine_floor(args.quick);
    let variants = variant::matrix(args.quick);
    let long = args.long.then(|| {
        eprintln!("long run: {} s of (a), pinned + FIFO, idle…", args.long_s);
        run_variant(&base, Variant::long_run(), args.long_s, &dir)
    });
    let results = run_matrix(&base, variants, seconds, &dir);
    let rounds = paired::run(&base, if args.quick { 3 } else { 8 }, seconds, &dir);
    if let Some(l) = &long {
        write_hgrm(&l.e2e, &dir.join(format!("{}.hgrm", l.variant.key())));
    }
    write_hgrm(&floor.latency, &dir.join("machine-floor.hgrm"));
    if let Err(e) = plot(&results, &floor, &dir.join("latency.png")) {
        eprintln!("latency.png: {e}");
    }
    let text = report(
        &results,
        &floor,
        &dir,
        seconds,
        long.as_ref(),
        &base,
        &rounds,
    );
    let _ = std::fs::remove_dir_all(dir.join("work"));
    println!("{text}");
    println!("report: {}", dir.join("report.md").display());
}

/// `--long-s`: a finite number of seconds > 0.
fn positive_seconds(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("{s:?} is not a positive number of seconds")),
    }
}

/// cyclictest where it is installed, else the harness's own stall detector.
fn machine_floor(quick: bool) -> Floor {
    let seconds = if quick { 4 } else { 15 };
    floor::cyclictest(seconds).unwrap_or_else(|| {
        let d = StallDetector::start(Some(0), 80);
        std::thread::sleep(Duration::from_secs(seconds));
        d.stop()
    })
}

/// Runs every configuration in turn, writing each one's `.hgrm` as it ends.
fn run_matrix(base: &Config, variants: Vec<Variant>, seconds: f64, dir: &Path) -> Vec<RunResult> {
    let mut results = vec![];
    let mut progress = flight_report::progress::Progress::new("latency", variants.len());
    for v in variants {
        progress.start(&v.label());
        let r = run_variant(base, v, seconds, dir);
        if r.samples == 0 {
            // Seen when quadctl next to this binary was built from other
            // sources: its topics' settings differ and every process exits.
            eprintln!(
                "warning: {} delivered no samples: its processes did not run (a quadctl built from other sources than this binary? run `cargo build --release --workspace`)",
                v.label()
            );
        }
        write_hgrm(&r.e2e, &dir.join(format!("{}.hgrm", v.key())));
        results.push(r);
        progress.finish_step();
    }
    progress.finish();
    results
}
