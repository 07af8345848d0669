//! `quadctl launch`: the companion computer's entry point (the systemd unit
//! runs it). A preflight proves the vehicle is ready — configured cores
//! exist, real-time scheduling is permitted, the calibration is this
//! vehicle's, no pipeline of this instance is alive (a crashed one's stale
//! shared memory is removed), the serial device opens, the autopilot's
//! HEARTBEAT arrives, HIGHRES_IMU reaches the configured rate after
//! SET_MESSAGE_INTERVAL — then the four pipeline processes start under the
//! [`Supervisor`](flight_processes::supervisor::Supervisor) (the same as `quadctl fly`, without the simulated Pixhawk)
//! and run until SIGINT/SIGTERM, with a status line and every restart shown.
//!
//! Each failed check ends the preflight at once with exit status 2 and the
//! reason (later checks depend on earlier ones: no device, no heartbeat).
//!
//! The pieces: `preflight` (the order of the checks and those of this
//! machine), `link_checks` (those of the serial link and the autopilot),
//! `supervision` (the pipeline under the supervisor, the status line).

mod link_checks;
mod preflight;
mod sensor_checks;
mod supervision;
#[cfg(test)]
mod tests;

use std::path::PathBuf;

use clap::Args;

use flight_processes::error::CliError;
use flight_processes::supervisor::Role;
use flight_settings::config::{Config, ProcessPlacement};

pub use link_checks::{measure_streams, StreamReport};
pub use preflight::{calibration_problems, can_pin, core_problems, preflight, probe_fifo};
use supervision::supervise;

#[derive(Debug, Clone, Args)]
pub struct LaunchArgs {
    /// Configuration file (e.g. config/companion.toml) [default: the built-in config/default.toml]
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override one key, e.g. --set link.url="serial:/dev/ttyACM0:921600" (repeatable)
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Run the checks only, then exit (0: ready, 2: a check failed)
    #[arg(long)]
    pub preflight_only: bool,
    /// Where the logs, status files and the effective configuration go
    /// [default: runs/launch-<timestamp>]
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Seconds between status lines
    #[arg(long, default_value_t = 2.0)]
    pub status_interval_s: f64,
}

/// One preflight check's outcome.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Ok,
    Warn,
    Fail,
}

fn line(outcome: Outcome, name: &str, detail: &str) {
    let tag = match outcome {
        Outcome::Ok => "ok  ",
        Outcome::Warn => "warn",
        Outcome::Fail => "FAIL",
    };
    println!("  {tag}  {name:<14} {detail}");
}

/// Prints a check; a failure ends the preflight with exit status 2.
fn report(outcome: Outcome, name: &str, detail: String) -> Result<(), CliError> {
    if outcome == Outcome::Fail {
        return fail(name, detail);
    }
    line(outcome, name, &detail);
    Ok(())
}

/// Prints a failed check and ends the preflight with exit status 2.
fn fail<T>(name: &str, detail: String) -> Result<T, CliError> {
    line(Outcome::Fail, name, &detail);
    println!("preflight failed: {name}");
    Err(CliError::Usage(format!("preflight: {name}: {detail}")))
}

fn pipeline_placements(c: &Config) -> [(Role, &ProcessPlacement); 4] {
    let p = &c.processes;
    [
        (Role::Ingest, &p.ingest),
        (Role::Estimator, &p.estimator),
        (Role::Controller, &p.controller),
        (Role::Actuator, &p.actuator),
    ]
}

/// The effective configuration of a launch.
pub fn launch_config(args: &LaunchArgs) -> Result<(Config, String), CliError> {
    let (config, name) = match &args.config {
        Some(p) => (Config::load(p)?, p.display().to_string()),
        None => (
            Config::default_config(),
            "built-in config/default.toml".to_string(),
        ),
    };
    let config = if args.overrides.is_empty() {
        config
    } else {
        config.with_overrides(&args.overrides)?
    };
    Ok((config, name))
}

pub fn run(args: &LaunchArgs) -> Result<(), CliError> {
    let (config, name) = launch_config(args)?;
    if !(args.status_interval_s.is_finite() && args.status_interval_s >= 0.1) {
        return Err(CliError::Usage(
            "--status-interval-s must be at least 0.1".into(),
        ));
    }
    flight_runtime::signals::install();
    preflight(&config, &name)?;
    if args.preflight_only {
        return Ok(());
    }
    supervise(args, &config)
}
