//! The controller process: woken by each attitude sample, it takes the
//! newest RC frame, runs the [`ControllerStage`] and publishes the command.
//! Started while the actuator reports the vehicle armed (a restart in
//! flight), it resumes armed ([`ControllerStage::resume_from_actuator`]).

use iceoryx2::prelude::{ipc, Node};
use ipc_types::{
    hop, ActuatorSample, AttitudeSample, ControlSample, ParamSample, RcSample, TopicSubscriber,
};
use serde::Serialize;

use super::common::{log, ProcessArgs};
use super::runner::{self, RunCounters, Stage, Take};
use crate::config::Config;
use crate::error::CliError;
use crate::runtime::monotonic_ns;
use crate::stages::controller::{
    arm_notice_texts, ControllerCounters, ControllerStage, NoticeRepeat, ResumeGate,
};

#[derive(Debug, Clone, Default, Serialize)]
pub struct ControllerStatus {
    pub controller: String,
    pub armed: bool,
    pub counters: ControllerCounters,
    /// Revision of the live parameters in use (None: the configuration's).
    pub params_revision: Option<u64>,
    /// What the pilot is told about arming now (empty: nothing).
    pub arm_notices: Vec<&'static str>,
}

/// Longest sleep without an attitude sample (shutdown latency).
const IDLE_WAIT_NS: u64 = 100_000_000;

pub struct ControllerProcess {
    stage: ControllerStage,
    /// RC frames are not a wake-up source: ingest publishes them without a
    /// notification, so reading them is a shared-memory read (no listener
    /// drain: 1.3 µs warm, 2.3 µs cold per cycle, `ipc_cost`).
    rc: TopicSubscriber<RcSample>,
    /// Live parameters: polled (a shared-memory read), never waited on.
    params: TopicSubscriber<ParamSample>,
    /// The actuator's last word on the arm state ([`ResumeGate`]).
    actuator: TopicSubscriber<ActuatorSample>,
    resume: ResumeGate,
    notices: NoticeRepeat,
    status: ControllerStatus,
}

impl Stage for ControllerProcess {
    const ROLE: &'static str = "controller";
    type Input = AttitudeSample;
    type Output = ControlSample;
    type Status = ControllerStatus;
    /// Only the newest attitude matters for control; older queued ones
    /// (after a stall) are skipped, their dt folds into the next step.
    const TAKE: Take = Take::Newest;

    fn open(config: &Config, node: &Node<ipc::Service>) -> Result<Self, CliError> {
        let instance = config.instance();
        Ok(Self {
            rc: TopicSubscriber::open_with_buffer(node, &instance, 4).map_err(CliError::runtime)?,
            params: TopicSubscriber::open_with_buffer(node, &instance, 4)
                .map_err(CliError::runtime)?,
            actuator: TopicSubscriber::open_with_buffer(node, &instance, 1)
                .map_err(CliError::runtime)?,
            resume: ResumeGate::new(monotonic_ns()),
            stage: ControllerStage::new(config),
            notices: NoticeRepeat::default(),
            status: ControllerStatus {
                controller: format!("{:?}", config.controller.kind).to_lowercase(),
                ..ControllerStatus::default()
            },
        })
    }

    fn wake_by_ns(&self, now_ns: u64) -> u64 {
        now_ns + IDLE_WAIT_NS
    }

    fn poll(&mut self, counters: &mut RunCounters) {
        loop {
            match self.rc.receive() {
                Ok(Some(rc)) => self.stage.on_rc(&rc),
                Ok(None) => break,
                Err(e) => counters.receive_error(Self::ROLE, &e),
            }
        }
        // A new parameter set applies from this cycle on.
        match self.params.latest() {
            Ok(Some((p, _))) => {
                runner::log_params(Self::ROLE, p.revision, self.stage.apply_params(&p))
            }
            Ok(None) => {}
            Err(e) => counters.receive_error(Self::ROLE, &e),
        }
    }

    fn on_input(&mut self, att: &AttitudeSample, _: usize) -> Option<ControlSample> {
        if self.resume.pending() {
            let a = self.actuator.latest().ok().flatten().map(|(a, _)| a);
            if self
                .resume
                .check(&mut self.stage, a.as_ref(), att, monotonic_ns())
            {
                log(
                    Self::ROLE,
                    "resumed armed: the actuator reports the vehicle armed (restart in flight)",
                );
            }
        }
        let mut out = self.stage.process(att, monotonic_ns());
        self.resume.apply(&mut out);
        out.trace.hop_ns[hop::CONTROLLER] = monotonic_ns();
        // Rare: only when the notices change, or every 5 s while one stands.
        if self
            .notices
            .due(out.arm_notices, out.trace.hop_ns[hop::CONTROLLER])
        {
            self.status.arm_notices = arm_notice_texts(out.arm_notices).collect();
            for t in &self.status.arm_notices {
                log(Self::ROLE, t);
            }
        }
        Some(out)
    }

    fn after_inputs(&mut self, _: bool, _: u64) -> Option<ControlSample> {
        None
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
