//! The estimator process: woken by every IMU sample (the IMU stream is the
//! 1 kHz clock, as the thesis's model ran at the sensor rate), runs the
//! [`EstimatorStage`] and publishes one [`AttitudeSample`] per sample.
//!
//! A sample that does not come by the [`Watchdog`]'s deadline (on the
//! nominal grid of the last arrival) is counted and a DEGRADED estimate,
//! propagated on the last gyro, is published in its place.

use iceoryx2::prelude::{ipc, Node};
use ipc_types::{hop, AirborneSample, AttitudeSample, ImuSample, ParamSample, TopicSubscriber};
use serde::Serialize;

use super::common::ProcessArgs;
use super::runner::{self, RunCounters, Stage, Take};
use crate::config::Config;
use crate::error::CliError;
use crate::estimation::aiding::AidingEvent;
use crate::runtime::monotonic_ns;
use crate::stages::estimator::{EstimatorCounters, EstimatorStage, WarmStart, Watchdog};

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
    watchdog: Watchdog,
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
            watchdog: Watchdog::new(config),
            status: EstimatorStatus::default(),
        })
    }

    fn start_args(&mut self, args: &ProcessArgs) -> Result<(), CliError> {
        if let Some(text) = &args.warm_start {
            let w = WarmStart::parse(text).map_err(CliError::Usage)?;
            self.stage.warm_start(w);
            super::common::log(
                Self::ROLE,
                &format!("warm start from the estimate at {} µs", w.sensor_time_us),
            );
        }
        Ok(())
    }

    fn wake_by_ns(&self, now_ns: u64) -> u64 {
        self.watchdog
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
        let out = self.stage.process(imu);
        if let Some(e) = self.stage.take_aiding_event() {
            // rare (a change of the velocity stream's health): said once
            super::common::log(Self::ROLE, &aiding_text(e));
        }
        let mut out = out?;
        out.trace.hop_ns[hop::ESTIMATOR] = monotonic_ns();
        Some(out)
    }

    fn after_inputs(&mut self, got: bool, deadline_ns: u64) -> Option<AttitudeSample> {
        let now = monotonic_ns();
        if got {
            self.watchdog.arrived(now);
            return None;
        }
        if !self.watchdog.missed(deadline_ns, now) {
            return None;
        }
        let mut out = self.stage.on_missed_deadline()?;
        out.trace.hop_ns[hop::ESTIMATOR] = monotonic_ns();
        Some(out)
    }

    fn status(&mut self) -> &EstimatorStatus {
        self.status.counters = self.stage.counters;
        &self.status
    }
}

fn aiding_text(e: AidingEvent) -> String {
    match e {
        AidingEvent::Engaged => "velocity aiding on: the autopilot's velocity takes the acceleration out of the accelerometer".into(),
        AidingEvent::Lost(f) => format!(
            "velocity aiding off ({}): IMU-only, the drag model where observer.drag_per_s is set, until the stream is good again",
            f.describe()
        ),
    }
}

pub fn run(args: &ProcessArgs) -> Result<(), CliError> {
    runner::run_stage::<EstimatorProcess>(args)
}
