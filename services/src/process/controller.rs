//! The controller process: woken by each attitude sample, it takes the
//! newest RC frame, runs the [`ControllerStage`] and publishes the command.
//! Started while the actuator reports the vehicle armed (a restart in
//! flight), it resumes armed ([`ControllerStage::resume_from_actuator`]).

use clap::Args;
use iceoryx2::prelude::{ipc, Node};
use ipc_types::{
    hop, ActuatorSample, AttitudeSample, ControlSample, ParamSample, RcSample, TopicSubscriber,
};
use serde::Serialize;

use super::common::{log, ProcessArgs};
use super::runner::{self, RunCounters, Stage, Take};
use crate::cli::CliError;
use crate::config::{Config, ProcessPlacement};
use crate::runtime::monotonic_ns;
use crate::stages::controller::{ControllerCounters, ControllerStage};

#[derive(Debug, Clone, Args)]
pub struct ControllerArgs {
    #[command(flatten)]
    pub common: ProcessArgs,
}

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

/// A standing arm notice is logged again this often.
const NOTICE_REPEAT_NS: u64 = 5_000_000_000;

/// The texts of [`ipc_types::arm_notice`] bits.
pub fn arm_notice_texts(bits: u32) -> impl Iterator<Item = &'static str> {
    ipc_types::arm_notice::ALL
        .into_iter()
        .filter(move |(b, _)| bits & b != 0)
        .map(|(_, t)| t)
}

/// How long a starting controller waits for the actuator's word on the arm
/// state (an actuator publishes at least every `input_deadline_ms`).
const RESUME_WAIT_NS: u64 = 100_000_000;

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
    /// A restart in flight resumes the arm state the actuator reports: its
    /// history sample arrives with its next command (≤ input_deadline_ms).
    /// Until then each command is flagged INPUT_INVALID, so the actuator
    /// keeps its failsafe hold instead of being told "disarmed".
    actuator: TopicSubscriber<ActuatorSample>,
    resume_until_ns: u64,
    resume_pending: bool,
    notices: u32,
    notices_logged_ns: u64,
    status: ControllerStatus,
}

impl ControllerProcess {
    /// Whether the actuator's last word says the vehicle is armed (a
    /// restart in flight): then the stage resumes armed.
    fn resume(&mut self, att: &AttitudeSample) {
        match self.actuator.latest() {
            Ok(Some((a, _))) => {
                self.resume_pending = false;
                let age_ns = monotonic_ns().saturating_sub(a.trace.hop_ns[hop::ACTUATOR]);
                if age_ns < RESUME_WAIT_NS && self.stage.resume_from_actuator(&a, att) {
                    log(
                        Self::ROLE,
                        "resumed armed: the actuator reports the vehicle armed (restart in flight)",
                    );
                }
            }
            _ if monotonic_ns() >= self.resume_until_ns => self.resume_pending = false,
            _ => {}
        }
    }

    /// Rare: only when the arm notices change, or every 5 s while one
    /// stands.
    fn log_notices(&mut self, bits: u32, now: u64) {
        if bits != self.notices
            || (self.notices != 0 && now.saturating_sub(self.notices_logged_ns) >= NOTICE_REPEAT_NS)
        {
            self.notices = bits;
            self.notices_logged_ns = now;
            self.status.arm_notices = arm_notice_texts(bits).collect();
            for t in &self.status.arm_notices {
                log(Self::ROLE, t);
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

    fn input_buffer() -> usize {
        4
    }

    fn placement(config: &Config) -> &ProcessPlacement {
        &config.processes.controller
    }

    fn open(config: &Config, node: &Node<ipc::Service>) -> Result<Self, CliError> {
        let rt = |e: ipc_types::TopicError| CliError::Runtime(e.to_string());
        let instance = config.instance();
        Ok(Self {
            rc: TopicSubscriber::open_with_buffer(node, &instance, 4).map_err(rt)?,
            params: TopicSubscriber::open_with_buffer(node, &instance, 4).map_err(rt)?,
            actuator: TopicSubscriber::open_with_buffer(node, &instance, 1).map_err(rt)?,
            resume_until_ns: monotonic_ns() + RESUME_WAIT_NS,
            resume_pending: true,
            stage: ControllerStage::new(config),
            notices: 0,
            notices_logged_ns: 0,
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
        if self.resume_pending {
            self.resume(att);
        }
        let mut out = self.stage.process(att, monotonic_ns());
        if self.resume_pending {
            out.flags |= ipc_types::control_flags::INPUT_INVALID;
            out.torque_nm = [0.0; 3];
        }
        out.trace.hop_ns[hop::CONTROLLER] = monotonic_ns();
        self.log_notices(out.arm_notices, out.trace.hop_ns[hop::CONTROLLER]);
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

pub fn run(args: &ControllerArgs) -> Result<(), CliError> {
    runner::run_stage::<ControllerProcess>(&args.common)
}
