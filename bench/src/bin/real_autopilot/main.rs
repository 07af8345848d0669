//! `real_autopilot px4|ardupilot`: the real-autopilot flight as a project
//! check (issues 28, 29). Boots the autopilot's SITL (PX4 with SIH,
//! ../shared/px4-sitl; ArduPilot Copter, ../shared/ardupilot-sitl),
//! calibrates the stack against it and flies it through `quadctl launch`
//! with a pilot on the transmitter; then boots a fresh one and flies the
//! autopilot alone in its own attitude mode (Stabilized, STABILIZE) with
//! the same sticks; prints both side by side from the simulator's truth,
//! with the issues' bounds (reported, never the exit status).
//!
//! Exit status: 0 both flights flew (whatever the bounds say), 1 a harness
//! error (the SITL did not boot, never armed, no truth, the stack did not
//! start), 2 bad arguments, 130 interrupted. The SITL and the launched
//! stack are stopped on every path (guards; Ctrl-C sets a flag every wait
//! checks).

mod autopilot;
mod bridge;
mod flight;
mod link;
mod metrics;
mod pilot;
mod report;
mod run;
mod signals;
mod stack;
mod vehicle;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

use vehicle::Param;

#[derive(Debug)]
pub enum HarnessError {
    /// Bad arguments or files: exit 2.
    Usage(String),
    /// The flight could not be flown: exit 1.
    Harness(String),
    /// Ctrl-C / SIGTERM: exit 130.
    Interrupted,
}

impl std::fmt::Display for HarnessError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            HarnessError::Usage(s) | HarnessError::Harness(s) => f.write_str(s),
            HarnessError::Interrupted => f.write_str("interrupted"),
        }
    }
}

#[derive(Debug, Parser)]
#[command(
    name = "real_autopilot",
    version,
    about = "Fly the stack on a real autopilot's SITL and the autopilot alone with the same sticks; \
             print both side by side from the simulator's truth (issue 28)"
)]
struct Cli {
    #[command(subcommand)]
    autopilot: AutopilotCmd,
}

#[derive(Debug, Subcommand)]
enum AutopilotCmd {
    /// PX4 SITL with SIH physics (../shared/px4-sitl)
    #[command(after_help = "Examples:\n  real_autopilot px4 --quick\n  \
                            real_autopilot px4 --sih SIH_MASS=1.3 --sih SIH_T_MAX=6.5 --json --out runs/px4-heavy")]
    Px4(RunArgs),
    /// ArduPilot Copter SITL, x frame, motors through RC 9–12 (../shared/ardupilot-sitl)
    #[command(after_help = "Examples:\n  real_autopilot ardupilot --quick\n  \
                            real_autopilot ardupilot --model heavy.json --json --out runs/ap-heavy")]
    Ardupilot(RunArgs),
}

#[derive(Debug, Clone, Args)]
pub struct RunArgs {
    /// Short version: one 15° roll hold of 2 s (the cargo test)
    #[arg(long)]
    pub quick: bool,
    /// An autopilot parameter for both flights, e.g. --sih SIH_MASS=1.3 or
    /// --param ANGLE_MAX=3000 (repeatable); SIH_MASS, SIH_IXX/IYY/IZZ,
    /// SIH_T_MAX, SIH_Q_MAX, SIH_L_ROLL and SIH_KDV also change the stack's
    /// vehicle file
    #[arg(long = "sih", visible_alias = "param", value_name = "NAME=VALUE", value_parser = vehicle::parse_param)]
    pub sih: Vec<Param>,
    /// ArduPilot: a JSON airframe for SITL's x model (mass, diagonal_size,
    /// hoverThrOut, moment_inertia, …; ArduPilot's SIM_Frame), also
    /// translated into the stack's vehicle file
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// The stack's vehicle file for this simulator [default:
    /// config/px4-sitl.toml, config/ardupilot-sitl.toml]
    #[arg(long)]
    pub vehicle: Option<PathBuf>,
    /// Override one key of the stack's configuration, e.g. --set observer.drag_per_s=0.5 (repeatable)
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Output folder (logs, the SITL's work folders, the vehicle file
    /// flown, summary.txt) [default: runs/real-<autopilot>-<timestamp>]
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Also write summary.json (machine-readable) to the output folder
    #[arg(long)]
    pub json: bool,
    /// The quadctl binary [default: next to this binary]
    #[arg(long)]
    pub quadctl: Option<PathBuf>,
    /// The SITL folder (start, stop) [default: $QUAD_PX4_SITL /
    /// $QUAD_ARDUPILOT_SITL, else ../shared/px4-sitl / ardupilot-sitl
    /// beside the workspace]
    #[arg(long)]
    pub sitl: Option<PathBuf>,
    /// kill -9 this pipeline process in the middle of a hold of the stack's
    /// flight (repeatable: the holds take them in turn); the supervisor
    /// restarts it
    #[arg(long = "kill", value_enum, value_name = "PROCESS")]
    pub kill: Vec<metrics::KillRole>,
}

/// The workspace root (bench's parent).
pub fn workspace() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("."))
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    signals::install();
    let result = match cli.autopilot {
        AutopilotCmd::Px4(args) => run::px4(&args),
        AutopilotCmd::Ardupilot(args) => run::ardupilot(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(HarnessError::Usage(e)) => {
            eprintln!("real_autopilot: {e}");
            ExitCode::from(2)
        }
        Err(HarnessError::Harness(e)) => {
            eprintln!("real_autopilot: harness error: {e}");
            ExitCode::from(1)
        }
        Err(HarnessError::Interrupted) => {
            eprintln!("real_autopilot: interrupted; the SITL and the stack stopped");
            ExitCode::from(130)
        }
    }
}
