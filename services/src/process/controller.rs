//! The controller process: woken by each attitude sample, it takes the
//! newest RC frame, runs the [`ControllerStage`] and publishes the command.

use std::time::Duration;

use clap::Args;
use ipc_types::{hop, AttitudeSample, ControlSample, RcSample, TopicPublisher, TopicSubscriber};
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
}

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
    let att_sub =
        TopicSubscriber::<AttitudeSample>::open_with_buffer(&node, &instance, 4).map_err(rt)?;
    let rc_sub = TopicSubscriber::<RcSample>::open_with_buffer(&node, &instance, 4).map_err(rt)?;
    let ctl_pub = TopicPublisher::<ControlSample>::open(&node, &instance).map_err(rt)?;
    let mut stage = ControllerStage::new(&config);
    let mut status_file = StatusFile::new(args.common.status_file.as_deref());
    let mut status = ControllerStatus {
        role: "controller",
        controller: format!("{:?}", config.controller.kind).to_lowercase(),
        ..ControllerStatus::default()
    };

    while !runtime::signals::stop_requested() {
        att_sub.wait(Duration::from_millis(100)).map_err(rt)?;
        // RC frames are not a wake-up source: drain them (no syscall: the
        // subscriber reads shared memory) and let the attitude drive the loop.
        let _ = rc_sub.drain_events();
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
        // Only the newest attitude matters for control; older queued ones
        // (after a stall) are skipped, their dt folds into the next step.
        match att_sub.latest() {
            Ok(Some((att, skipped))) => {
                status.skipped_samples += skipped as u64;
                let mut out = stage.process(&att, monotonic_ns());
                out.trace.hop_ns[hop::CONTROLLER] = monotonic_ns();
                if ctl_pub.publish(&out).is_err() {
                    status.publish_errors += 1;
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
        status_file.maybe_write(monotonic_ns(), &status);
    }
    status.counters = stage.counters;
    status_file.write(monotonic_ns(), &status);
    Ok(())
}
