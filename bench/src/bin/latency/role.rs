//! The baseline processes: the harness starts itself again as
//! `latency run <stage>` for the socket, in-process and bare-relay variants.

use std::path::{Path, PathBuf};

use bench::relay;
use bench::variants::{self, Sockets};
use clap::{Subcommand, ValueEnum};
use flight_settings::config::Config;

/// Internal: the baseline processes (started by the harness itself).
#[derive(Subcommand)]
pub enum Role {
    #[command(hide = true)]
    Run {
        #[arg(value_enum)]
        stage: Stage,
        #[arg(long)]
        config: PathBuf,
        #[arg(long)]
        pty: String,
        #[arg(long)]
        sock_dir: PathBuf,
        /// The bare relay's run tag (its slot files in /dev/shm).
        #[arg(long, default_value = "")]
        tag: String,
    },
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq, Debug)]
pub enum Stage {
    UdsIngest,
    UdsEstimator,
    UdsController,
    UdsActuator,
    Inproc,
    RelayIngest,
    RelayEstimator,
    RelayController,
    RelayActuator,
}

pub fn run_role(stage: Stage, config: &Path, pty: &str, sock_dir: &Path, tag: &str) {
    let c = Config::load(config).expect("config");
    flight_runtime::signals::install();
    let placement = match stage {
        Stage::UdsIngest | Stage::RelayIngest => &c.processes.ingest,
        Stage::UdsEstimator | Stage::Inproc | Stage::RelayEstimator => &c.processes.estimator,
        Stage::UdsController | Stage::RelayController => &c.processes.controller,
        Stage::UdsActuator | Stage::RelayActuator => &c.processes.actuator,
    };
    let _ = flight_runtime::rt::apply(placement);
    let s = Sockets {
        dir: sock_dir.to_path_buf(),
    };
    match stage {
        Stage::UdsIngest => variants::uds_ingest(&c, pty, &s),
        Stage::UdsEstimator => variants::uds_estimator(&c, &s),
        Stage::UdsController => variants::uds_controller(&c, &s),
        Stage::UdsActuator => variants::uds_actuator(&c, pty, &s),
        Stage::Inproc => variants::inproc(&c, pty, &s),
        Stage::RelayIngest => relay::relay_ingest(pty, tag),
        Stage::RelayEstimator => relay::relay_estimator(tag),
        Stage::RelayController => relay::relay_controller(tag),
        Stage::RelayActuator => relay::relay_actuator(&c, pty, tag, &s),
    }
}
