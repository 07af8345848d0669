//! The estimator process: woken by every IMU sample (the IMU stream is the
//! 1 kHz clock, as the thesis's model ran at the sensor rate), runs the
//! [`EstimatorStage`] and publishes one [`AttitudeSample`] per sample.
//!
//! A watchdog on absolute deadlines catches a sample that does not come:
//! the k-th deadline after the last arrival is `arrival + k·T + slack`, so
//! missed deadlines tick on the nominal grid without drift; each is counted
//! and a DEGRADED estimate propagated on the last gyro is published.

use clap::Args;
use iceoryx2::prelude::{ipc, Node};
use ipc_types::{hop, AttitudeSample, ControlSample, ImuSample, ParamSample, TopicSubscriber};
use serde::Serialize;

use super::common::ProcessArgs;
use super::runner::{self, RunCounters, Stage, Take};
use crate::cli::CliError;
use crate::config::{Config, ProcessPlacement};
use crate::runtime::monotonic_ns;
use crate::stages::estimator::{EstimatorCounters, EstimatorStage};

#[derive(Debug, Clone, Args)]
pub struct EstimatorArgs {
    #[command(flatten)]
    pub common: ProcessArgs,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct EstimatorStatus {
    pub counters: EstimatorCounters,
}

/// Longest sleep when no sample has arrived yet (shutdown latency).
const IDLE_WAIT_NS: u64 = 100_000_000;

pub struct EstimatorProcess {
    stage: EstimatorStage,
    /// Live observer gains: polled (a shared-memory read), never waited on.
    params: TopicSubscriber<ParamSample>,
    /// The controller's airborne flag (the rotor-drag model holds only in
    /// flight): polled like the parameters. In lockstep the command of
    /// sample k is out before sample k+1 exists.
    control: TopicSubscriber<ControlSample>,
    period_ns: u64,
    slack_ns: u64,
    watchdog: bool,
    last_arrival_ns: Option<u64>,
    missed_since_arrival: u64,
    status: EstimatorStatus,
}

impl Stage for EstimatorProcess {
    const ROLE: &'static str = "estimator";
    type Input = ImuSample;
    type Output = AttitudeSample;
    type Status = EstimatorStatus;
    const TAKE: Take = Take::Each;

    fn input_buffer() -> usize {
        ipc_types::topics::ESTIMATOR_IMU_QUEUE
    }

    fn placement(config: &Config) -> &ProcessPlacement {
        &config.processes.estimator
    }

    fn open(config: &Config, node: &Node<ipc::Service>) -> Result<Self, CliError> {
        let rt = |e: ipc_types::TopicError| CliError::Runtime(e.to_string());
        let instance = config.instance();
        let period_ns = (1e9 / config.pipeline.imu_rate_hz) as u64;
        Ok(Self {
            stage: EstimatorStage::new(config).map_err(|e| CliError::Usage(e.to_string()))?,
            params: TopicSubscriber::open_with_buffer(node, &instance, 4).map_err(rt)?,
            control: TopicSubscriber::open_with_buffer(node, &instance, 4).map_err(rt)?,
            period_ns,
            slack_ns: (config.estimator.deadline_slack * period_ns as f64) as u64,
            watchdog: config.estimator.watchdog,
            last_arrival_ns: None,
            missed_since_arrival: 0,
            status: EstimatorStatus::default(),
        })
    }

    fn wake_by_ns(&self, now_ns: u64) -> u64 {
        match self.last_arrival_ns {
            Some(t) if self.watchdog => {
                t + (self.missed_since_arrival + 1) * self.period_ns + self.slack_ns
            }
            _ => now_ns + IDLE_WAIT_NS,
        }
    }

    fn poll(&mut self, _: &mut RunCounters) {
        if let Ok(Some((p, _))) = self.params.latest() {
            runner::log_params(Self::ROLE, p.revision, self.stage.apply_params(&p));
        }
        if let Ok(Some((c, _))) = self.control.latest() {
            self.stage.on_control(&c);
        }
    }

    fn on_input(&mut self, imu: &ImuSample, _: usize) -> Option<AttitudeSample> {
        let mut out = self.stage.process(imu)?;
        out.trace.hop_ns[hop::ESTIMATOR] = monotonic_ns();
        Some(out)
    }

    fn after_inputs(&mut self, got: bool, deadline_ns: u64) -> Option<AttitudeSample> {
        let now = monotonic_ns();
        if got {
            self.last_arrival_ns = Some(now);
            self.missed_since_arrival = 0;
        } else if self.watchdog && self.last_arrival_ns.is_some() && now >= deadline_ns {
            self.missed_since_arrival += 1;
            let mut out = self.stage.on_missed_deadline()?;
            out.trace.hop_ns[hop::ESTIMATOR] = monotonic_ns();
            return Some(out);
        }
        None
    }

    fn status(&mut self) -> &EstimatorStatus {
        self.status.counters = self.stage.counters;
        &self.status
    }
}

pub fn run(args: &EstimatorArgs) -> Result<(), CliError> {
    runner::run_stage::<EstimatorProcess>(&args.common)
}
