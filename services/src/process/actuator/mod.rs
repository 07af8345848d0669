//! The actuator process: woken by each control sample, it mixes, maps to
//! PWM and sends the motor command to the autopilot over the configured
//! backend, then publishes what it sent. With no input for
//! `actuator.input_deadline_ms` it wakes anyway and drives the failsafe of
//! the [`ActuatorStage`], so the autopilot keeps receiving a bounded, safe
//! command (and PX4's offboard proof of life). A read-back FAILSAFE from
//! ingest (the autopilot's outputs persistently off the commands) is latched:
//! the stage's failsafe runs until it has disarmed, the pilot has disarmed
//! too and the outputs no longer call for the failsafe.

mod sender;

use iceoryx2::prelude::{ipc, Node};
use ipc_types::{hop, ActuatorSample, ControlSample, ReadbackSample, TopicSubscriber};
use serde::Serialize;

use super::common::{log, ProcessArgs};
use super::runner::{self, RunCounters, Stage, Take};
use crate::config::Config;
use crate::error::CliError;
use crate::runtime::monotonic_ns;
use crate::stages::actuator::{ActuatorCounters, ActuatorStage, MotorCommand, ReadbackLatch};
use sender::Sender;

#[derive(Debug, Clone, Default, Serialize)]
pub struct ActuatorStatus {
    pub link: String,
    pub backend: String,
    pub safe_state: u32,
    pub commands_sent: u64,
    pub send_failures: u64,
    pub link_reopens: u64,
    /// Lowest and highest pulse ever sent (the fault tests check the range).
    pub pwm_min_sent: u16,
    pub pwm_max_sent: u16,
    pub counters: ActuatorCounters,
    /// Read-back failsafes latched, and whether one holds now.
    pub readback_failsafes: u64,
    pub readback_failsafe_active: bool,
}

pub struct ActuatorProcess {
    stage: ActuatorStage,
    sender: Sender,
    readback: TopicSubscriber<ReadbackSample>,
    latch: ReadbackLatch,
    deadline_ns: u64,
    last_sent_ns: u64,
    /// Reception (at ingest) of the newest input applied.
    input_rx_ns: u64,
    status: ActuatorStatus,
}

impl ActuatorProcess {
    /// Sends `cmd` (answering `ctl`, if any) and returns what was commanded.
    fn send(&mut self, cmd: MotorCommand, ctl: Option<&ControlSample>) -> ActuatorSample {
        let status = &mut self.status;
        let before_send = monotonic_ns();
        let sent = self.sender.send(&cmd, ctl, &mut status.link_reopens);
        self.last_sent_ns = monotonic_ns();
        if sent {
            status.commands_sent += 1;
            status.pwm_min_sent = status
                .pwm_min_sent
                .min(*cmd.pwm_us.iter().min().unwrap_or(&0));
            status.pwm_max_sent = status
                .pwm_max_sent
                .max(*cmd.pwm_us.iter().max().unwrap_or(&0));
        } else {
            status.send_failures += 1;
        }
        let mut sample = cmd.sample;
        if !sent {
            sample.flags |= ipc_types::actuator_flags::SEND_FAILED;
        }
        sample.commands_sent = status.commands_sent;
        sample.send_failures = status.send_failures;
        sample.trace.hop_ns[hop::ACTUATOR] = self.last_sent_ns;
        sample.write_ns = (self.last_sent_ns - before_send).min(u32::MAX as u64) as u32;
        sample
    }
}

impl Stage for ActuatorProcess {
    const ROLE: &'static str = "actuator";
    type Input = ControlSample;
    type Output = ActuatorSample;
    type Status = ActuatorStatus;
    const TAKE: Take = Take::Newest;

    fn open(config: &Config, node: &Node<ipc::Service>) -> Result<Self, CliError> {
        let sender = Sender::open(config)?;
        let link = sender.url.to_string();
        let readback = TopicSubscriber::open_with_buffer(node, &config.instance(), 4)
            .map_err(CliError::runtime)?;
        let stage = ActuatorStage::new(config);
        Ok(Self {
            deadline_ns: stage.deadline_ns(),
            stage,
            sender,
            readback,
            last_sent_ns: monotonic_ns(),
            latch: ReadbackLatch::default(),
            input_rx_ns: 0,
            status: ActuatorStatus {
                link,
                backend: format!("{:?}", config.actuator.backend),
                pwm_min_sent: u16::MAX,
                ..ActuatorStatus::default()
            },
        })
    }

    /// The deadline also runs from the newest input's reception: one that
    /// arrived 19 ms old (its controller died between send and notify) must
    /// not buy another 20 ms.
    fn wake_by_ns(&self, _: u64) -> u64 {
        let stale_at = self.input_rx_ns + self.deadline_ns;
        if stale_at > self.last_sent_ns {
            (self.last_sent_ns + self.deadline_ns).min(stale_at)
        } else {
            self.last_sent_ns + self.deadline_ns
        }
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
        Some(self.send(cmd, Some(c)))
    }

    /// No input until the deadline: the stage's failsafe decides the command.
    fn after_inputs(&mut self, got: bool, wake_by_ns: u64) -> Option<ActuatorSample> {
        let now = monotonic_ns();
        if got || now < wake_by_ns {
            return None;
        }
        let cmd = self.stage.on_timeout(now);
        Some(self.send(cmd, None))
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
