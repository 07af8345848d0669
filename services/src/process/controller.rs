//! The controller process: woken by each attitude sample, it takes the
//! newest RC frame, runs the [`ControllerStage`] and publishes the command.
//! Started while the actuator reports the vehicle armed (a restart in
//! flight), it resumes armed ([`ControllerStage::resume_from_actuator`]).

use std::time::Duration;

use clap::Args;
use ipc_types::{
    hop, AttitudeSample, ControlSample, ParamSample, RcSample, TopicPublisher, TopicSubscriber,
};
use serde::Serialize;

use super::common::{log, ProcessArgs, StatusFile};
use crate::cli::CliError;
use crate::runtime::{self, monotonic_ns};
use crate::stages::controller::{ControllerCounters, ControllerStage};

#[derive(Debug, Clone, Args)]
pub struct ControllerArgs {
    #[command(flatten)]
    pub common: ProcessArgs,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct ControllerStatus {
    pub role: &'static str,
    pub controller: String,
    pub armed: bool,
    pub counters: ControllerCounters,
    /// Attitude samples skipped because a newer one was already queued.
    pub skipped_samples: u64,
    pub receive_errors: u64,
    pub publish_errors: u64,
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

pub fn run(args: &ControllerArgs) -> Result<(), CliError> {
    let config = args.common.load_config()?;
    runtime::signals::install();
    for w in runtime::rt::apply(&config.processes.controller).warnings {
        log("controller", &w);
    }
    let instance = config.instance();
    let (node, _) = runtime::node::create(&format!("controller-{}", std::process::id()))
        .map_err(|e| CliError::Runtime(e.to_string()))?;
    let rt = |e: ipc_types::TopicError| CliError::Runtime(e.to_string());
    let att_sub = TopicSubscriber::<AttitudeSample>::open_with(
        &node,
        &instance,
        4,
        config.pipeline.wake.into(),
    )
    .map_err(rt)?;
    let rc_sub = TopicSubscriber::<RcSample>::open_with_buffer(&node, &instance, 4).map_err(rt)?;
    let ctl_pub =
        TopicPublisher::<ControlSample>::open_with(&node, &instance, config.pipeline.wake.into())
            .map_err(rt)?;
    // Live parameters: polled (a shared-memory read), never waited on.
    let params_sub =
        TopicSubscriber::<ParamSample>::open_with_buffer(&node, &instance, 4).map_err(rt)?;
    // A restart in flight resumes the arm state the actuator reports: its
    // history sample arrives with its next command (≤ input_deadline_ms).
    // Until then each command is flagged INPUT_INVALID, so the actuator
    // keeps its failsafe hold instead of being told "disarmed".
    let act_sub =
        TopicSubscriber::<ipc_types::ActuatorSample>::open_with_buffer(&node, &instance, 1)
            .map_err(rt)?;
    let resume_until_ns = monotonic_ns() + RESUME_WAIT_NS;
    let mut resume_pending = true;
    let mut stage = ControllerStage::new(&config);
    let mut notices = 0u32;
    let mut notices_logged_ns = 0u64;
    let mut status_file = StatusFile::new(args.common.status_file.as_deref());
    let mut status = ControllerStatus {
        role: "controller",
        controller: format!("{:?}", config.controller.kind).to_lowercase(),
        ..ControllerStatus::default()
    };

    while !runtime::signals::stop_requested() {
        att_sub.wait(Duration::from_millis(100)).map_err(rt)?;
        // RC frames are not a wake-up source: ingest publishes them without
        // a notification, so reading them is a shared-memory read (no
        // listener drain: 1.3 µs warm, 2.3 µs cold per cycle, `ipc_cost`).
        loop {
            match rc_sub.receive() {
                Ok(Some(rc)) => stage.on_rc(&rc),
                Ok(None) => break,
                Err(e) => {
                    status.receive_errors += 1;
                    if status.receive_errors < 10 {
                        log("controller", &e.to_string());
                    }
                }
            }
        }
        // A new parameter set applies from this cycle on.
        match params_sub.latest() {
            Ok(Some((p, _))) => match stage.apply_params(&p) {
                Ok(true) => log(
                    "controller",
                    &format!("parameters revision {} applied", p.revision),
                ),
                Ok(false) => {}
                Err(e) => log(
                    "controller",
                    &format!("parameters revision {} refused: {e}", p.revision),
                ),
            },
            Ok(None) => {}
            Err(e) => {
                status.receive_errors += 1;
                if status.receive_errors < 10 {
                    log("controller", &e.to_string());
                }
            }
        }
        // Only the newest attitude matters for control; older queued ones
        // (after a stall) are skipped, their dt folds into the next step.
        match att_sub.latest() {
            Ok(Some((att, skipped))) => {
                status.skipped_samples += skipped as u64;
                if resume_pending {
                    match act_sub.latest() {
                        Ok(Some((a, _))) => {
                            resume_pending = false;
                            let age_ns =
                                monotonic_ns().saturating_sub(a.trace.hop_ns[hop::ACTUATOR]);
                            if age_ns < RESUME_WAIT_NS && stage.resume_from_actuator(&a, &att) {
                                log(
                                    "controller",
                                    "resumed armed: the actuator reports the vehicle armed (restart in flight)",
                                );
                            }
                        }
                        _ if monotonic_ns() >= resume_until_ns => resume_pending = false,
                        _ => {}
                    }
                }
                let mut out = stage.process(&att, monotonic_ns());
                if resume_pending {
                    out.flags |= ipc_types::control_flags::INPUT_INVALID;
                    out.torque_nm = [0.0; 3];
                }
                out.trace.hop_ns[hop::CONTROLLER] = monotonic_ns();
                if ctl_pub.publish(&out).is_err() {
                    status.publish_errors += 1;
                }
                // Rare: only when the arm notices change, or every 5 s
                // while one stands.
                let now = out.trace.hop_ns[hop::CONTROLLER];
                if out.arm_notices != notices
                    || (notices != 0 && now.saturating_sub(notices_logged_ns) >= NOTICE_REPEAT_NS)
                {
                    notices = out.arm_notices;
                    notices_logged_ns = now;
                    status.arm_notices = arm_notice_texts(notices).collect();
                    for t in &status.arm_notices {
                        log("controller", t);
                    }
                }
            }
            Ok(None) => {}
            Err(e) => {
                status.receive_errors += 1;
                if status.receive_errors < 10 {
                    log("controller", &e.to_string());
                }
            }
        }
        status.armed = stage.armed();
        status.counters = stage.counters;
        status.params_revision = stage.params_revision();
        status_file.maybe_write(monotonic_ns(), &status);
    }
    status.counters = stage.counters;
    status_file.write(monotonic_ns(), &status);
    Ok(())
}
