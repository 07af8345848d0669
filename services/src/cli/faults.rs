//! `quadctl faults`: the fault-injection campaign of docs/failsafe.md —
//! kill -9 of every pipeline process, link outages and corruption, bad IMU
//! data, a magnetometer disturbance, a full log disk, refused
//! configurations and layouts, stale shared memory — and its table:
//! fault, trials, detected, time-to-safe (p50 / max), recovered, data lost,
//! with the targets beside it. Exit status 1 when a target is missed.

use std::path::PathBuf;

use clap::Args;

use flight_faults::campaign::{self, Part};
use flight_faults::Options;
use flight_processes::error::CliError;
use flight_settings::config::Config;

#[derive(Debug, Clone, Args)]
pub struct FaultsArgs {
    /// Configuration file the flights start from [default: the built-in config/default.toml]
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// kill -9 trials per pipeline process
    #[arg(long, default_value_t = 20)]
    pub kill_trials: usize,
    /// 200 ms link outages
    #[arg(long, default_value_t = 5)]
    pub outage_trials: usize,
    /// Seed of the kill order and phases (and of the crafted frames)
    #[arg(long, default_value_t = 6)]
    pub seed: u64,
    /// Where the run folders go
    #[arg(long, default_value = "runs/faults")]
    pub runs_dir: PathBuf,
    /// Also print every trial
    #[arg(long)]
    pub verbose: bool,
    /// Print the report as JSON on stdout (the table goes to stderr)
    #[arg(long)]
    pub json: bool,
    /// Run only these parts [default: all]
    #[arg(long, value_enum, value_delimiter = ',', conflicts_with = "soak")]
    pub only: Vec<Part>,
    /// Instead of the campaign: fly this many seconds in real time with a
    /// random fault every 10–30 s (kills, link, sensors, PARAM_SET floods),
    /// checking memory, descriptors and the flight log
    #[arg(long, value_name = "SECONDS", value_parser = soak_seconds)]
    pub soak: Option<f64>,
    /// With --soak: also read the flight log back with pyulog, using this
    /// Python (one that imports pyulog)
    #[arg(long, value_name = "PYTHON", requires = "soak")]
    pub pyulog: Option<PathBuf>,
}

fn soak_seconds(s: &str) -> Result<f64, String> {
    let v: f64 = s.parse().map_err(|e| format!("{s:?}: {e}"))?;
    if v.is_finite() && (10.0..=86_400.0).contains(&v) {
        Ok(v)
    } else {
        Err(format!("{s}: a soak lasts 10 s to 24 h"))
    }
}

pub fn run(args: &FaultsArgs) -> Result<(), CliError> {
    let base = match &args.config {
        Some(p) => Config::load(p)?,
        None => Config::default_config(),
    };
    let mut problems = base.validate();
    problems.extend(base.validate_sim());
    if !problems.is_empty() {
        return Err(CliError::Usage(problems.join("\n")));
    }
    let exe = std::env::current_exe().map_err(CliError::runtime)?;
    let dir = args.runs_dir.join(flight_runtime::run_stamp());
    let o = Options {
        exe,
        dir: dir.clone(),
        base,
        seed: args.seed,
        kill_trials: args.kill_trials,
        outage_trials: args.outage_trials,
        progress: true,
    };
    let start = std::time::Instant::now();
    if let Some(seconds) = args.soak {
        return soak(&o, seconds, args, start);
    }
    let parts = if args.only.is_empty() {
        Part::ALL.to_vec()
    } else {
        args.only.clone()
    };
    let report = flight_faults::run(&o, &parts).map_err(CliError::runtime)?;
    let table = report.to_table();
    if args.verbose {
        for t in &report.trials {
            eprintln!(
                "{:<36} {} {}",
                t.fault,
                if t.passed() { "ok  " } else { "FAIL" },
                t.detail
            );
        }
    }
    if args.json {
        eprintln!("{table}");
        println!(
            "{}",
            serde_json::to_string(&report).map_err(CliError::runtime)?
        );
    } else {
        println!("{table}");
        for f in report.failures() {
            println!("missed: {f}");
        }
    }
    eprintln!(
        "campaign: {:.0} s, run folders under {}",
        start.elapsed().as_secs_f64(),
        dir.display()
    );
    if report.passed() {
        Ok(())
    } else {
        Err(CliError::runtime("fault campaign: targets missed"))
    }
}

/// `--soak`: the soak's trials (the campaign's table), its processes'
/// memory and descriptors, the flight log read back; report.json beside.
fn soak(
    o: &Options,
    seconds: f64,
    args: &FaultsArgs,
    start: std::time::Instant,
) -> Result<(), CliError> {
    let det =
        flight_faults::stall::StallDetector::start(flight_faults::stall::DEFAULT_THRESHOLD_NS);
    let r = campaign::soak_flight(o, seconds, &det, args.pyulog.as_deref())
        .map_err(CliError::runtime)?;
    let json = serde_json::to_string_pretty(&r).map_err(CliError::runtime)?;
    let _ = std::fs::write(o.dir.join("soak.json"), &json);
    if args.verbose {
        for t in &r.report.trials {
            eprintln!(
                "{:<36} {} {}",
                t.fault,
                if t.passed() { "ok  " } else { "FAIL" },
                t.detail
            );
        }
    }
    let out = format!("{}\n{}", r.report.to_table(), r.to_table());
    if args.json {
        eprintln!("{out}");
        println!("{json}");
    } else {
        println!("{out}");
        for f in r.report.failures() {
            println!("missed: {f}");
        }
        for g in r.growing() {
            println!(
                "missed: {} (pid {}) grew {:+.2} % RSS, {:+} descriptors after its first minute",
                g.role,
                g.pid,
                g.rss_growth().unwrap_or(0.0) * 100.0,
                g.fd_growth().unwrap_or(0)
            );
        }
        if !r.ulog.complete() {
            println!("missed: the flight log is not complete ({})", r.ulog.path);
        }
    }
    eprintln!(
        "soak: {:.0} s, run folder {}",
        start.elapsed().as_secs_f64(),
        o.dir.display()
    );
    if r.passed() {
        Ok(())
    } else {
        Err(CliError::runtime("soak: targets missed"))
    }
}
