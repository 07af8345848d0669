//! The telemetry process: the link to a ground station (QGroundControl,
//! MAVProxy, pymavlink; docs/ground-station.md).
//!
//! It only *reads* the pipeline: the attitude, control, actuator and IMU
//! topics are polled (shared-memory reads, never a wait on their events, so
//! a publisher in the 1 kHz loop pays nothing for this reader) at
//! [`POLL_PERIOD_NS`] and streamed as MAVLink 2 at the rates of
//! `[telemetry]`: HEARTBEAT, ATTITUDE, ATTITUDE_QUATERNION,
//! ATTITUDE_TARGET, SERVO_OUTPUT_RAW, decimated HIGHRES_IMU, and
//! STATUSTEXT for events ([`FlightEvents`]). It serves the parameter
//! protocol ([`ParamServer`]): an accepted PARAM_SET is published as a new
//! [`ParamSample`](ipc_types::ParamSample), which the controller and the
//! estimator apply on their next cycle. Optionally it also sends the
//! thesis's Simulink serial framing ([`simulink_frame`]).
//!
//! The parts: [`events`] (shared with the logger), [`param_server`],
//! [`simulink`], [`status`]; the loop itself is `main_loop`, over the
//! ground-station link (`gcs_link`), the topics (`topics`) and the
//! deadlines (`streams`).

use std::path::PathBuf;

use clap::Args;

use super::common::ProcessArgs;
use crate::error::CliError;

pub mod events;
mod gcs_link;
mod main_loop;
pub mod param_server;
pub mod simulink;
pub mod status;
mod streams;
#[cfg(test)]
mod tests;
mod topics;

pub use events::{
    controller_name, FlightEvent, FlightEvents, Severity, ARM_NOTICE_REPEAT_US,
    DEGRADED_REPORT_GAP_US,
};
pub use param_server::{Outbox, ParamServer, ParamStats, SaveTarget};
pub use simulink::{simulink_frame, simulink_values};
pub use status::{cpu_time_s, TelemetryStatus};

/// The topics are drained this often (the queues hold ≥ 256 ms at 1 kHz).
pub const POLL_PERIOD_NS: u64 = 10_000_000;

#[derive(Debug, Clone, Args)]
pub struct TelemetryArgs {
    #[command(flatten)]
    pub common: ProcessArgs,
    /// Where PARAM_SET CFG_SAVE=1 and MAV_CMD_PREFLIGHT_STORAGE write the
    /// current values as a configuration overlay (`base = "<--config>"`)
    #[arg(long)]
    pub save_config: Option<PathBuf>,
    /// The logger's status file: data it loses are reported as STATUSTEXT
    #[arg(long)]
    pub logger_status: Option<PathBuf>,
}

/// Runs the process until SIGINT/SIGTERM, then writes the status file a
/// last time.
pub fn run(args: &TelemetryArgs) -> Result<(), CliError> {
    let mut telemetry = main_loop::Telemetry::open(args)?;
    while !flight_runtime::signals::stop_requested() {
        telemetry.cycle();
    }
    telemetry.shutdown();
    Ok(())
}
