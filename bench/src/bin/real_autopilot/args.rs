//! What one harness run is given ([`RunArgs`]) and where it runs from
//! ([`workspace`]).

use std::path::PathBuf;

use clap::Args;

use crate::metrics;
use crate::vehicle::{self, Param};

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
