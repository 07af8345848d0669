//! The pipeline topics: the attitude, control, actuator and IMU samples
//! this process polls (never waiting on their events, so the 1 kHz loop
//! pays nothing for this reader), the autopilot's state (its texts and
//! refusals go on to the ground station), and the parameters it publishes.

use iceoryx2::prelude::{ipc, Node};
use ipc_types::{
    control_flags, monotonic_ns, ActuatorSample, AttitudeSample, AutopilotSample, ControlSample,
    ImuSample, ParamSample, TopicPublisher, TopicSample, TopicSubscriber,
};

use super::events::{autopilot_texts, FlightEvent, FlightEvents};
use super::status::TelemetryStatus;
use crate::common::log;
use crate::error::CliError;
use flight_settings::config::Config;

/// The newest sample of each topic: everything the streams need.
#[derive(Default)]
pub(super) struct Latest {
    pub(super) att: Option<AttitudeSample>,
    pub(super) ctl: Option<ControlSample>,
    pub(super) act: Option<ActuatorSample>,
    pub(super) imu: Option<ImuSample>,
}

impl Latest {
    /// The controller's ARMED flag (false before its first sample).
    pub(super) fn armed(&self) -> bool {
        self.ctl
            .is_some_and(|c| c.flags & control_flags::ARMED != 0)
    }
}

/// The subscriptions and the parameter publisher, on this process's node.
/// (Fields drop in order: the ports before the node.)
pub(super) struct Topics {
    params_pub: TopicPublisher<ParamSample>,
    imu_sub: TopicSubscriber<ImuSample>,
    act_sub: TopicSubscriber<ActuatorSample>,
    ctl_sub: TopicSubscriber<ControlSample>,
    att_sub: TopicSubscriber<AttitudeSample>,
    autopilot_sub: TopicSubscriber<AutopilotSample>,
    /// The topic keeps its last sample for a late reader: what the
    /// autopilot said before this process started is not said again.
    opened_ns: u64,
    _node: Node<ipc::Service>,
}

impl Topics {
    pub(super) fn open(config: &Config) -> Result<Self, CliError> {
        let instance = config.instance();
        let (node, _) = flight_runtime::node::create(&format!("telemetry-{}", std::process::id()))
            .map_err(CliError::runtime)?;
        let rt = |e: ipc_types::TopicError| CliError::runtime(e);
        let att_sub =
            TopicSubscriber::<AttitudeSample>::open_polled(&node, &instance, 256).map_err(rt)?;
        let ctl_sub =
            TopicSubscriber::<ControlSample>::open_polled(&node, &instance, 256).map_err(rt)?;
        let act_sub =
            TopicSubscriber::<ActuatorSample>::open_polled(&node, &instance, 256).map_err(rt)?;
        let imu_sub = TopicSubscriber::<ImuSample>::open_polled(&node, &instance, 4).map_err(rt)?;
        let autopilot_sub =
            TopicSubscriber::<AutopilotSample>::open_polled(&node, &instance, 64).map_err(rt)?;
        let params_pub = TopicPublisher::<ParamSample>::open(&node, &instance).map_err(rt)?;
        Ok(Self {
            params_pub,
            imu_sub,
            act_sub,
            ctl_sub,
            att_sub,
            autopilot_sub,
            opened_ns: monotonic_ns(),
            _node: node,
        })
    }

    /// Publishes a parameter set (a failure is logged; the loop goes on).
    pub(super) fn publish_params(&self, p: &ParamSample) {
        if self.params_pub.publish(p).is_err() {
            log("telemetry", "cannot publish the parameters");
        }
    }

    /// Drains the attitude, control and actuator queues (every sample feeds
    /// the events) and takes the newest IMU sample (the rest are counted).
    pub(super) fn poll(
        &self,
        latest: &mut Latest,
        events: &mut FlightEvents,
        pending: &mut Vec<FlightEvent>,
        status: &mut TelemetryStatus,
    ) {
        // A controller, estimator or logger that (re)started gets the
        // current parameters (the topic's history) within one poll.
        let _ = self.params_pub.update_connections();
        drain(&self.att_sub, &mut status.receive_errors, |a| {
            status.attitude_samples += 1;
            events.attitude(&a, pending);
            latest.att = Some(a);
        });
        drain(&self.ctl_sub, &mut status.receive_errors, |c| {
            status.control_samples += 1;
            events.control(&c, pending);
            latest.ctl = Some(c);
        });
        drain(&self.act_sub, &mut status.receive_errors, |a| {
            status.actuator_samples += 1;
            events.actuator(&a, pending);
            latest.act = Some(a);
        });
        drain(&self.autopilot_sub, &mut status.receive_errors, |s| {
            status.autopilot_samples += 1;
            if s.rx_ns >= self.opened_ns {
                pending.extend(autopilot_texts(&s));
            }
        });
        if let Ok(Some((s, skipped))) = self.imu_sub.latest() {
            status.imu_samples += 1 + skipped as u64;
            latest.imu = Some(s);
        }
    }
}

/// Every queued sample of `sub` to `each`, until the queue is empty;
/// read errors are counted.
fn drain<T: TopicSample>(sub: &TopicSubscriber<T>, errors: &mut u64, mut each: impl FnMut(T)) {
    loop {
        match sub.receive() {
            Ok(Some(s)) => each(s),
            Ok(None) => break,
            Err(_) => *errors += 1,
        }
    }
}
