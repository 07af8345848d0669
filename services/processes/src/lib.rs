//! The processes: thin loops around the stages ([`flight_stages`]) that do
//! the waiting, the I/O and the bookkeeping. Each is started as
//! `quadctl process <role>` (or its own binary) by the supervisor.

pub mod actuator;
pub mod airborne;
pub mod common;
pub mod controller;
pub mod error;
pub mod estimator;
pub mod ingest;
pub mod launch;
pub mod logger;
pub mod logging;
pub mod runner;
pub mod sim;
pub mod supervisor;
pub mod telemetry;

use clap::Subcommand;

use crate::error::CliError;

#[derive(Debug, Subcommand)]
pub enum ProcessCommand {
    /// The simulated Pixhawk (plant, sensors, PX4-like MAVLink endpoint)
    Sim(sim::SimArgs),
    /// MAVLink from the autopilot → ImuSample, RcSample
    Ingest(ingest::IngestArgs),
    /// ImuSample → AttitudeSample, the observer (4.7)/(4.8) at the IMU rate
    Estimator(common::ProcessArgs),
    /// AttitudeSample + RcSample → ControlSample (Chapter 6)
    Controller(common::ProcessArgs),
    /// ControlSample → mixer, PWM (5.5), motor command to the autopilot
    Actuator(common::ProcessArgs),
    /// MAVLink to a ground station: streams, events, live parameters
    Telemetry(telemetry::TelemetryArgs),
    /// Every sample of the flight into a ULog file
    Logger(logger::LoggerArgs),
}

pub fn run(cmd: &ProcessCommand) -> Result<(), CliError> {
    match cmd {
        ProcessCommand::Sim(a) => sim::run(a),
        ProcessCommand::Ingest(a) => ingest::run(a),
        ProcessCommand::Estimator(a) => estimator::run(a),
        ProcessCommand::Controller(a) => controller::run(a),
        ProcessCommand::Actuator(a) => actuator::run(a),
        ProcessCommand::Telemetry(a) => telemetry::run(a),
        ProcessCommand::Logger(a) => logger::run(a),
    }
}

/// Entry point of a dedicated process binary (`estimator`, `controller`, …):
/// parses `<binary> [args]` as `quadctl process <role> [args]`.
pub fn main_as(role: &str) -> std::process::ExitCode {
    use clap::Parser;
    crate::logging::init();
    #[derive(Parser)]
    struct One {
        #[command(subcommand)]
        cmd: ProcessCommand,
    }
    let argv = std::iter::once(role.to_string())
        .chain(std::iter::once(role.to_string()))
        .chain(std::env::args().skip(1));
    match One::try_parse_from(argv) {
        Ok(one) => match run(&one.cmd) {
            Ok(()) => std::process::ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("{role}: error: {}", e.report());
                e.exit_code()
            }
        },
        Err(e) => {
            let _ = e.print();
            std::process::ExitCode::from(if e.use_stderr() { 2 } else { 0 })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::runner::Stage;
    use ipc_types::graph::{node, WakeSource};
    use ipc_types::TopicSample;

    fn declared_as_in_the_graph<S: Stage>() {
        let n = node(S::ROLE).unwrap_or_else(|| panic!("{} is not in the graph", S::ROLE));
        assert_eq!(
            n.wakes_on,
            WakeSource::Topic(<S::Input as TopicSample>::TOPIC),
            "{}",
            S::ROLE
        );
        // the output first, side outputs after it
        assert_eq!(
            n.writes.first(),
            Some(&<S::Output as TopicSample>::TOPIC),
            "{}",
            S::ROLE
        );
    }

    #[test]
    fn the_stages_are_the_declared_graph() {
        declared_as_in_the_graph::<super::estimator::EstimatorProcess>();
        declared_as_in_the_graph::<super::controller::ControllerProcess>();
        declared_as_in_the_graph::<super::actuator::ActuatorProcess>();
    }
}
