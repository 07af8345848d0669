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

mod args;
mod autopilot;
mod bridge;
mod error;
mod flight;
mod link;
mod metrics;
mod pilot;
mod report;
mod run;
mod signals;
mod stack;
mod vehicle;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

use args::RunArgs;
use error::HarnessError;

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
