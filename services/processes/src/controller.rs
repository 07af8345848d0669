//! The controller process: woken by each attitude sample, it takes the newest
//! RC frame, runs the [`ControllerStage`] and publishes the command. Started
//! while the actuator reports the vehicle armed (a restart in flight), it
//! resumes armed ([`ResumeGate`]). Its airborne flag: [`AirborneOut`].

use iceoryx2::prelude::{ipc, Node};
use ipc_types::{
    hop, ActuatorSample, AttitudeSample, ControlSample, ParamSample, RcSample, TopicSubscriber,
};

use super::airborne::AirborneOut;
use super::common::{log, ProcessArgs};
use super::runner::{self, RunCounters, Stage, Take};
use crate::error::CliError;
use flight_settings::config::Config;
use flight_stages::controller::{
    arm_notice_texts, ControllerStage, ControllerStatus, NoticeRepeat, ResumeGate,
};
use ipc_types::monotonic_ns;

pub struct ControllerProcess {
    stage: ControllerStage,
    /// RC frames are not a wake-up source (published without the event): a cycle
    /// without a new one reads only the doorbell (0.6 µs cold, not 1.9: `ipc_cost`).
    rc: TopicSubscriber<RcSample>,
    /// Live parameters: polled (a shared-memory read), never waited on.
    params: TopicSubscriber<ParamSample>,
    /// The actuator's last word on the arm state.
    actuator: TopicSubscriber<ActuatorSample>,
    resume: ResumeGate,
    notices: NoticeRepeat,
    status: ControllerStatus,
    airborne: AirborneOut,
}

impl Stage for ControllerProcess {
    const ROLE: &'static str = "controller";
    type Input = AttitudeSample;
    type Output = ControlSample;
    type Status = ControllerStatus;
    /// Only the newest attitude: older queued ones are skipped, their dt folds into the next.
    const TAKE: Take = Take::Newest;

    fn open(config: &Config, node: &Node<ipc::Service>) -> Result<Self, CliError> {
        Ok(Self {
            rc: runner::open_polled(config, node, 4)?,
            params: runner::open_polled(config, node, 4)?,
            actuator: runner::open_polled(config, node, 1)?,
            resume: ResumeGate::new(monotonic_ns()),
            stage: ControllerStage::new(config),
            notices: NoticeRepeat::default(),
            status: ControllerStatus::new(config),
            airborne: AirborneOut::open(node, &config.instance())?,
        })
    }

    fn poll(&mut self, counters: &mut RunCounters) {
        let stage = &mut self.stage;
        runner::each(&self.rc, Self::ROLE, counters, |rc| stage.on_rc(rc));
        runner::newest_params(&self.params, Self::ROLE, counters, |p| {
            stage.apply_params(p)
        });
    }

    fn on_input(&mut self, att: &AttitudeSample, _: usize) -> Option<ControlSample> {
        if self.resume.pending() {
            let a = self.actuator.latest().ok().flatten().map(|(a, _)| a);
            let now = monotonic_ns();
            if self.resume.check(&mut self.stage, a.as_ref(), att, now) {
                log(Self::ROLE, ResumeGate::RESUMED);
            }
        }
        let mut out = self.stage.process(att, monotonic_ns());
        self.resume.apply(&mut out);
        self.airborne.update(&out);
        let now = monotonic_ns();
        out.trace.hop_ns[hop::CONTROLLER] = now;
        // Notices: on a change, or every 5 s while one stands.
        if self.notices.due(out.arm_notices, now) {
            self.status.arm_notices = arm_notice_texts(out.arm_notices).collect();
            for t in &self.status.arm_notices {
                log(Self::ROLE, t);
            }
        }
        Some(out)
    }

    fn status(&mut self) -> &ControllerStatus {
        self.status.armed = self.stage.armed();
        self.status.counters = self.stage.counters;
        self.status.params_revision = self.stage.params_revision();
        &self.status
    }
}

pub fn run(args: &ProcessArgs) -> Result<(), CliError> {
    runner::run_stage::<ControllerProcess>(args)
}
