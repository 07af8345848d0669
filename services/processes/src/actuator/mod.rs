//! The actuator process: woken by each control sample, it mixes, maps to PWM,
//! sends the motor command over the configured backend ([`sender`]) and
//! publishes what it sent. With no input for `actuator.input_deadline_ms` it
//! wakes anyway and drives the [`ActuatorStage`]'s failsafe, so the autopilot
//! keeps receiving a bounded, safe command (and PX4's offboard proof of life).
//! A read-back FAILSAFE from ingest (outputs persistently off the commands) is
//! latched: the failsafe runs until it has disarmed, the pilot has disarmed
//! too and the outputs no longer call for it.

mod sender;

use iceoryx2::prelude::{ipc, Node};
use ipc_types::{ActuatorSample, ControlSample, ReadbackSample, TopicSubscriber};

use super::common::{log, ProcessArgs};
use super::runner::{self, RunCounters, Stage, Take};
use crate::error::CliError;
use flight_settings::config::Config;
use flight_stages::actuator::{ActuatorStage, ReadbackLatch};
use ipc_types::monotonic_ns;
pub use sender::ActuatorStatus;
use sender::Sender;

pub struct ActuatorProcess {
    stage: ActuatorStage,
    sender: Sender,
    readback: TopicSubscriber<ReadbackSample>,
    latch: ReadbackLatch,
    /// Reception (at ingest) of the newest input applied.
    input_rx_ns: u64,
    status: ActuatorStatus,
}

impl Stage for ActuatorProcess {
    const ROLE: &'static str = "actuator";
    type Input = ControlSample;
    type Output = ActuatorSample;
    type Status = ActuatorStatus;
    const TAKE: Take = Take::Newest;

    fn open(config: &Config, node: &Node<ipc::Service>) -> Result<Self, CliError> {
        let sender = Sender::open(config)?;
        Ok(Self {
            stage: ActuatorStage::new(config),
            readback: runner::open_polled(config, node, 4)?,
            latch: ReadbackLatch::default(),
            input_rx_ns: 0,
            status: ActuatorStatus {
                link: sender.url.to_string(),
                backend: format!("{:?}", config.actuator.backend),
                ..ActuatorStatus::default()
            },
            sender,
        })
    }

    fn wake_by_ns(&self, _: u64) -> u64 {
        self.stage
            .wake_by_ns(self.sender.last_sent_ns, self.input_rx_ns)
    }

    fn poll(&mut self, _: &mut RunCounters) {
        if let Ok(Some((r, _))) = self.readback.latest() {
            if self.latch.on_readback(r.flags) {
                log(Self::ROLE, "read-back failsafe: the autopilot's outputs do not follow the commands; ramping down");
            }
        }
    }

    fn on_input(&mut self, c: &ControlSample, _: usize) -> Option<ActuatorSample> {
        let (cmd, released) = self.latch.command(&mut self.stage, c, monotonic_ns());
        if released {
            log(Self::ROLE, "read-back failsafe released: disarmed");
        }
        self.input_rx_ns = cmd.sample.trace.rx_ns;
        Some(self.sender.command(cmd, Some(c), &mut self.status.sent))
    }

    /// No input until the deadline: the stage's failsafe decides the command.
    fn after_inputs(&mut self, got: bool, wake_by_ns: u64) -> Option<ActuatorSample> {
        let now = monotonic_ns();
        if got || now < wake_by_ns {
            return None;
        }
        let cmd = self.stage.on_timeout(now);
        Some(self.sender.command(cmd, None, &mut self.status.sent))
    }

    fn status(&mut self) -> &ActuatorStatus {
        self.status.readback_failsafes = self.latch.latched;
        self.status.readback_failsafe_active = self.latch.active();
        self.status.safe_state = self.stage.state();
        self.status.counters = self.stage.counters;
        &self.status
    }
}

pub fn run(args: &ProcessArgs) -> Result<(), CliError> {
    runner::run_stage::<ActuatorProcess>(args)
}
