//! The estimator process: woken by every IMU sample (the 1 kHz clock), runs
//! the [`EstimatorStage`] and publishes one [`AttitudeSample`] per sample, or
//! the stage's DEGRADED estimate when its watchdog's deadline passes.

use iceoryx2::prelude::{ipc, Node};
use ipc_types::{hop, AirborneSample, AttitudeSample, ImuSample, ParamSample, TopicSubscriber};
use serde::Serialize;

use super::common::{log, ProcessArgs};
use super::runner::{self, RunCounters, Stage, Take};
use crate::error::CliError;
use flight_settings::config::Config;
use flight_stages::estimator::{EstimatorCounters, EstimatorStage};
use ipc_types::monotonic_ns;

#[derive(Debug, Clone, Default, Serialize)]
pub struct EstimatorStatus {
    pub counters: EstimatorCounters,
}

pub struct EstimatorProcess {
    stage: EstimatorStage,
    /// Live observer gains: polled (a shared-memory read), never waited on.
    params: TopicSubscriber<ParamSample>,
    /// The controller's airborne flag (rotor drag holds only in flight): rare,
    /// a cycle reads its doorbell. In lockstep command k's is out before sample k+1.
    airborne: TopicSubscriber<AirborneSample>,
    status: EstimatorStatus,
}

impl Stage for EstimatorProcess {
    const ROLE: &'static str = "estimator";
    type Input = ImuSample;
    type Output = AttitudeSample;
    type Status = EstimatorStatus;
    const TAKE: Take = Take::Each;

    const INPUT_BUFFER: usize = ipc_types::topics::ESTIMATOR_IMU_QUEUE;

    fn open(config: &Config, node: &Node<ipc::Service>) -> Result<Self, CliError> {
        Ok(Self {
            stage: EstimatorStage::new(config).map_err(|e| CliError::Usage(e.to_string()))?,
            params: runner::open_polled(config, node, 4)?,
            airborne: runner::open_polled(config, node, 4)?,
            status: EstimatorStatus::default(),
        })
    }

    fn start_args(&mut self, args: &ProcessArgs) -> Result<(), CliError> {
        if let Some(text) = &args.warm_start {
            log(
                Self::ROLE,
                &self.stage.warm_start_from(text).map_err(CliError::Usage)?,
            );
        }
        Ok(())
    }

    fn notice(&mut self) -> Option<String> {
        self.stage.take_aiding_event().map(|e| e.describe())
    }

    fn wake_by_ns(&self, now_ns: u64) -> u64 {
        self.stage
            .deadline_ns()
            .unwrap_or(now_ns + runner::IDLE_WAIT_NS)
    }

    fn poll(&mut self, counters: &mut RunCounters) {
        let stage = &mut self.stage;
        runner::newest_params(&self.params, Self::ROLE, counters, |p| {
            stage.apply_params(p)
        });
        runner::newest(&self.airborne, Self::ROLE, counters, |a| {
            stage.set_airborne(a.airborne != 0)
        });
    }

    fn on_input(&mut self, imu: &ImuSample, _: usize) -> Option<AttitudeSample> {
        let mut out = self.stage.process(imu)?;
        out.trace.hop_ns[hop::ESTIMATOR] = monotonic_ns();
        Some(out)
    }

    fn after_inputs(&mut self, got: bool, deadline_ns: u64) -> Option<AttitudeSample> {
        let mut out = self.stage.after_wake(got, deadline_ns, monotonic_ns())?;
        out.trace.hop_ns[hop::ESTIMATOR] = monotonic_ns();
        Some(out)
    }

    fn status(&mut self) -> &EstimatorStatus {
        self.status.counters = self.stage.counters;
        &self.status
    }
}

pub fn run(args: &ProcessArgs) -> Result<(), CliError> {
    runner::run_stage::<EstimatorProcess>(args)
}
