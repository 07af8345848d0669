//! The controller process: woken by each attitude sample, it takes the newest
//! RC frame, runs the [`ControllerStage`] and publishes the command. Started
//! while the actuator reports the vehicle armed (a restart in flight), it
//! resumes armed ([`ResumeGate`]). Its airborne flag goes back to the
//! estimator on a topic of its own ([`AirborneOut`]).

use iceoryx2::prelude::{ipc, Node};
use ipc_types::{
    control_flags, hop, ActuatorSample, AirborneSample, AttitudeSample, ControlSample, ParamSample,
    RcSample, TopicPublisher, TopicSubscriber, AIRBORNE_REPEAT, LAYOUT_VERSION,
};

use super::common::{log, ProcessArgs};
use super::runner::{self, RunCounters, Stage, Take};
use crate::config::Config;
use crate::error::CliError;
use crate::runtime::monotonic_ns;
use crate::stages::controller::{
    arm_notice_texts, ControllerStage, ControllerStatus, NoticeRepeat, ResumeGate,
};

pub struct ControllerProcess {
    stage: ControllerStage,
    /// RC frames are not a wake-up source: ingest publishes them without
    /// the iceoryx2 event, and a cycle without a new frame reads only the
    /// topic's doorbell (0.6 µs cold instead of 1.9, `ipc_cost`).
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

/// The airborne flag for the estimator: sent when it changes and every
/// [`AIRBORNE_REPEAT`] commands, without the iceoryx2 event (the estimator
/// polls it; only the doorbell moves).
struct AirborneOut {
    publisher: TopicPublisher<AirborneSample>,
    sent: Option<bool>,
    since_sent: u64,
    failures: u64,
}

impl AirborneOut {
    /// Before the command of `c` is published: in lockstep the estimator's
    /// next sample then sees the flag this command set.
    fn update(&mut self, c: &ControlSample) {
        let airborne = c.flags & control_flags::INTEGRATING != 0;
        self.since_sent += 1;
        if self.sent == Some(airborne) && self.since_sent < AIRBORNE_REPEAT {
            return;
        }
        let s = AirborneSample {
            layout_version: LAYOUT_VERSION,
            airborne: airborne as u32,
            trace: c.trace,
        };
        match self.publisher.publish_silent(&s) {
            Ok(_) => {
                self.sent = Some(airborne);
                self.since_sent = 0;
            }
            Err(e) => {
                self.failures += 1;
                if self.failures < 10 {
                    log("controller", &e.to_string());
                }
            }
        }
    }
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
        Ok(Self {
            rc: runner::open_polled(config, node, 4)?,
            params: runner::open_polled(config, node, 4)?,
            actuator: runner::open_polled(config, node, 1)?,
            resume: ResumeGate::new(monotonic_ns()),
            stage: ControllerStage::new(config),
            notices: NoticeRepeat::default(),
            status: ControllerStatus::new(config),
            airborne: AirborneOut {
                publisher: TopicPublisher::open(node, &config.instance())
                    .map_err(CliError::runtime)?,
                sent: None,
                since_sent: 0,
                failures: 0,
            },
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
            let (stage, now) = (&mut self.stage, monotonic_ns());
            if self.resume.check(stage, a.as_ref(), att, now) {
                log(
                    Self::ROLE,
                    "resumed armed: the actuator reports the vehicle armed (restart in flight)",
                );
            }
        }
        let mut out = self.stage.process(att, monotonic_ns());
        self.resume.apply(&mut out);
        self.airborne.update(&out);
        let now = monotonic_ns();
        out.trace.hop_ns[hop::CONTROLLER] = now;
        // Rare: only when the notices change, or every 5 s while one stands.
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
