//! The estimator process: woken by every IMU sample (the IMU stream is the
//! 1 kHz clock, as the thesis's model ran at the sensor rate), runs the
//! [`EstimatorStage`] and publishes one [`AttitudeSample`] per sample.
//!
//! A watchdog on absolute deadlines catches a sample that does not come:
//! the k-th deadline after the last arrival is `arrival + k·T + slack`, so
//! missed deadlines tick on the nominal grid without drift; each is counted
//! and a DEGRADED estimate propagated on the last gyro is published.

use std::time::Duration;

use clap::Args;
use ipc_types::{
    hop, AttitudeSample, ControlSample, ImuSample, ParamSample, TopicPublisher, TopicSubscriber,
};
use serde::Serialize;

use super::common::{log, ProcessArgs, StatusFile};
use crate::cli::CliError;
use crate::runtime::{self, monotonic_ns};
use crate::stages::estimator::{EstimatorCounters, EstimatorStage};

#[derive(Debug, Clone, Args)]
pub struct EstimatorArgs {
    #[command(flatten)]
    pub common: ProcessArgs,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct EstimatorStatus {
    pub role: &'static str,
    pub imu_rate_hz: f64,
    pub counters: EstimatorCounters,
    pub receive_errors: u64,
    pub publish_errors: u64,
    pub publisher_dead_events: u64,
}

/// Longest sleep when no sample has arrived yet (shutdown latency).
const IDLE_WAIT_NS: u64 = 100_000_000;

pub fn run(args: &EstimatorArgs) -> Result<(), CliError> {
    let config = args.common.load_config()?;
    runtime::signals::install();
    for w in runtime::rt::apply(&config.processes.estimator).warnings {
        log("estimator", &w);
    }
    let instance = config.instance();
    let (node, _) = runtime::node::create(&format!("estimator-{}", std::process::id()))
        .map_err(|e| CliError::Runtime(e.to_string()))?;
    let rt = |e: ipc_types::TopicError| CliError::Runtime(e.to_string());
    let imu_sub = TopicSubscriber::<ImuSample>::open_with(
        &node,
        &instance,
        ipc_types::topics::ESTIMATOR_IMU_QUEUE,
        config.pipeline.wake.into(),
    )
    .map_err(rt)?;
    let att_pub =
        TopicPublisher::<AttitudeSample>::open_with(&node, &instance, config.pipeline.wake.into())
            .map_err(rt)?;
    // Live observer gains: polled (a shared-memory read), never waited on.
    let params_sub =
        TopicSubscriber::<ParamSample>::open_with_buffer(&node, &instance, 4).map_err(rt)?;
    // The controller's airborne flag (the rotor-drag model holds only in
    // flight): polled like the parameters, never waited on. In lockstep the
    // command of sample k is out before sample k+1 exists.
    let control_sub =
        TopicSubscriber::<ControlSample>::open_with_buffer(&node, &instance, 4).map_err(rt)?;
    let mut stage = EstimatorStage::new(&config).map_err(|e| CliError::Usage(e.to_string()))?;
    let mut status_file = StatusFile::new(args.common.status_file.as_deref());
    let mut status = EstimatorStatus {
        role: "estimator",
        ..EstimatorStatus::default()
    };

    let period_ns = (1e9 / config.pipeline.imu_rate_hz) as u64;
    let slack_ns = (config.estimator.deadline_slack * period_ns as f64) as u64;
    let watchdog = config.estimator.watchdog;
    let mut last_arrival_ns: Option<u64> = None;
    let mut missed_since_arrival: u64 = 0;

    while !runtime::signals::stop_requested() {
        let now = monotonic_ns();
        let deadline = match last_arrival_ns {
            Some(t) if watchdog => t + (missed_since_arrival + 1) * period_ns + slack_ns,
            _ => now + IDLE_WAIT_NS,
        };
        let wake = imu_sub
            .wait(Duration::from_nanos(deadline.saturating_sub(now)))
            .map_err(rt)?;
        if wake.publisher_dead {
            status.publisher_dead_events += 1;
            log("estimator", "the IMU publisher (ingest) died");
        }
        if let Ok(Some((p, _))) = params_sub.latest() {
            match stage.apply_params(&p) {
                Ok(true) => log(
                    "estimator",
                    &format!("parameters revision {} applied", p.revision),
                ),
                Ok(false) => {}
                Err(e) => log(
                    "estimator",
                    &format!("parameters revision {} refused: {e}", p.revision),
                ),
            }
        }
        if let Ok(Some((c, _))) = control_sub.latest() {
            stage.on_control(&c);
        }
        let mut got = false;
        loop {
            let imu = match imu_sub.receive() {
                Ok(Some(s)) => s,
                Ok(None) => break,
                Err(e) => {
                    status.receive_errors += 1;
                    if status.receive_errors < 10 {
                        log("estimator", &e.to_string());
                    }
                    continue;
                }
            };
            got = true;
            if let Some(mut out) = stage.process(&imu) {
                out.trace.hop_ns[hop::ESTIMATOR] = monotonic_ns();
                if att_pub.publish(&out).is_err() {
                    status.publish_errors += 1;
                }
            }
        }
        let now = monotonic_ns();
        if got {
            last_arrival_ns = Some(now);
            missed_since_arrival = 0;
        } else if watchdog && last_arrival_ns.is_some() && now >= deadline {
            missed_since_arrival += 1;
            if let Some(mut out) = stage.on_missed_deadline() {
                out.trace.hop_ns[hop::ESTIMATOR] = monotonic_ns();
                if att_pub.publish(&out).is_err() {
                    status.publish_errors += 1;
                }
            }
        }
        status.counters = stage.counters;
        status_file.maybe_write(now, &status);
    }
    status.counters = stage.counters;
    status_file.write(monotonic_ns(), &status);
    Ok(())
}
