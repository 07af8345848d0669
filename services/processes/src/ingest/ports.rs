//! The ingest session's effects ([`IngestPorts`]): frames out on the open
//! link, samples out on the topics, log lines, the clock.

use iceoryx2::prelude::{ipc, Node};
use ipc_types::{AutopilotSample, ImuSample, RcSample, ReadbackSample, TopicPublisher};
use mavlink::dialects::common::MavMessage;

use crate::common::log;
use crate::error::CliError;
use flight_link::frame::FrameEncoder;
use flight_link::{Link, LinkUrl};
use flight_settings::config::Config;
use flight_stages::ingest_session::IngestPorts;
use ipc_types::monotonic_ns;

/// The topics ingest publishes.
pub struct Outputs {
    pub imu: TopicPublisher<ImuSample>,
    pub rc: TopicPublisher<RcSample>,
    pub readback: TopicPublisher<ReadbackSample>,
    pub autopilot: TopicPublisher<AutopilotSample>,
}

impl Outputs {
    /// The IMU topic wakes the estimator; RC, the read-back and the
    /// autopilot's state are polled.
    pub fn open(config: &Config, node: &Node<ipc::Service>) -> Result<Self, CliError> {
        let (instance, wake) = (config.instance(), config.pipeline.wake.into());
        Ok(Self {
            imu: TopicPublisher::open_with(node, &instance, wake).map_err(CliError::runtime)?,
            rc: TopicPublisher::open(node, &instance).map_err(CliError::runtime)?,
            readback: TopicPublisher::open(node, &instance).map_err(CliError::runtime)?,
            autopilot: TopicPublisher::open(node, &instance).map_err(CliError::runtime)?,
        })
    }
}

/// `link.url`, parsed.
pub fn link_url(config: &Config) -> Result<LinkUrl, CliError> {
    config.link.url.parse().map_err(|e| {
        let hint = match config.link.url.as_str() {
            "sim" => " — \"sim\" is resolved by the launcher (quadctl fly)",
            _ => "",
        };
        CliError::Usage(format!("link.url: {e}{hint}"))
    })
}

/// The open link and the topics, for one call into the session.
pub struct Ports<'a> {
    pub link: &'a mut Link,
    pub encoder: &'a mut FrameEncoder,
    pub out: &'a Outputs,
}

impl IngestPorts for Ports<'_> {
    fn can_send(&self) -> bool {
        self.link.can_send()
    }
    fn send(&mut self, msg: &MavMessage) {
        let _ = self.link.send(self.encoder.encode(msg));
    }
    fn imu(&mut self, s: &ImuSample) -> bool {
        self.out.imu.publish(s).is_ok()
    }
    // Silent: nobody waits on RC (the controller reads it when the attitude
    // wakes it), the read-back (the actuator polls it) or the autopilot's
    // state (the logger polls it), and an unread notification costs each of
    // its readers a drain.
    fn rc(&mut self, s: &RcSample) -> bool {
        self.out.rc.publish_silent(s).is_ok()
    }
    fn readback(&mut self, s: &ReadbackSample) -> bool {
        self.out.readback.publish_silent(s).is_ok()
    }
    fn autopilot(&mut self, s: &AutopilotSample) -> bool {
        self.out.autopilot.publish_silent(s).is_ok()
    }
    fn log(&mut self, role: &str, text: &str) {
        log(role, text);
    }
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }
}
