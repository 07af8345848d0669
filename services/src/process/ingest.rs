//! The ingest process: the link side of the pipeline. It keeps a MAVLink
//! link to the autopilot (serial or UDP) open, reopening it when the device
//! goes away or the autopilot falls silent, and runs the
//! [`IngestSession`] on it: HIGHRES_IMU and RC_CHANNELS become samples, the
//! read-back verdict of SERVO_OUTPUT_RAW against the actuator's commands is
//! published (without a wake-up: the actuator polls it), and the session's
//! messages (HEARTBEAT, TIMESYNC, stream requests, mode and arm commands) go
//! out. Woken by the link's bytes, so it has its own loop, not the stage
//! runner's (whose set-up it shares, [`runner::start`]).

use std::time::Duration;

use clap::Args;
use ipc_types::{
    ActuatorSample, ImuSample, RcSample, ReadbackSample, TopicPublisher, TopicSubscriber,
};
use mavlink::dialects::common::MavMessage;

use super::common::{log, ProcessArgs, StatusFile};
use super::runner;
use crate::error::CliError;
use crate::link::frame::{FrameEncoder, FrameParser};
use crate::link::{Link, LinkUrl};
use crate::runtime::{self, monotonic_ns};
use crate::stages::ingest_session::{IngestPorts, IngestSession};

#[derive(Debug, Clone, Args)]
pub struct IngestArgs {
    #[command(flatten)]
    pub common: ProcessArgs,
}

/// The session's effects: the open link and the topics.
struct Ports<'a> {
    link: &'a mut Link,
    encoder: &'a mut FrameEncoder,
    imu: &'a TopicPublisher<ImuSample>,
    rc: &'a TopicPublisher<RcSample>,
    readback: &'a TopicPublisher<ReadbackSample>,
}

impl IngestPorts for Ports<'_> {
    fn can_send(&self) -> bool {
        self.link.can_send()
    }
    fn send(&mut self, msg: &MavMessage) {
        let _ = self.link.send(self.encoder.encode(msg));
    }
    fn imu(&mut self, s: &ImuSample) -> bool {
        self.imu.publish(s).is_ok()
    }
    // Silent: nobody waits on RC (the controller reads it when the attitude
    // wakes it) or the read-back (the actuator polls it), and an unread
    // notification costs each of its readers a drain.
    fn rc(&mut self, s: &RcSample) -> bool {
        self.rc.publish_silent(s).is_ok()
    }
    fn readback(&mut self, s: &ReadbackSample) -> bool {
        self.readback.publish_silent(s).is_ok()
    }
    fn log(&mut self, role: &str, text: &str) {
        log(role, text);
    }
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }
}

pub fn run(args: &IngestArgs) -> Result<(), CliError> {
    let (config, node) = runner::start("ingest", &args.common)?;
    let url: LinkUrl = config.link.url.parse().map_err(|e| {
        let hint = if config.link.url == "sim" {
            " — \"sim\" is resolved by the launcher (quadctl fly)"
        } else {
            ""
        };
        CliError::Usage(format!("link.url: {e}{hint}"))
    })?;
    let (instance, wake) = (config.instance(), config.pipeline.wake.into());
    let imu = TopicPublisher::open_with(&node, &instance, wake).map_err(CliError::runtime)?;
    let rc = TopicPublisher::open(&node, &instance).map_err(CliError::runtime)?;
    let readback = TopicPublisher::open(&node, &instance).map_err(CliError::runtime)?;
    let commands = TopicSubscriber::<ActuatorSample>::open_with_buffer(&node, &instance, 128)
        .map_err(CliError::runtime)?;
    let mut session = IngestSession::new(&config, url.to_string())
        .map_err(|e| CliError::Usage(format!("calibration: {e}")))?;
    let mut encoder = FrameEncoder::new(config.link.system_id, config.link.component_id);
    let mut status_file = StatusFile::new(args.common.status_file.as_deref());
    let (mut parser, mut buf) = (FrameParser::new(), [0u8; 4096]);
    while !runtime::signals::stop_requested() {
        let mut link = match Link::open(&url) {
            Ok(l) => l,
            Err(e) => {
                session.disconnected(None);
                log("ingest", &format!("{e}; retrying in 1 s"));
                status_file.write(monotonic_ns(), session.status(parser.stats()));
                runtime::ticker::sleep_until(monotonic_ns() + 1_000_000_000);
                continue;
            }
        };
        parser.reset();
        session.connected(monotonic_ns());
        let mut ports = Ports {
            link: &mut link,
            encoder: &mut encoder,
            imu: &imu,
            rc: &rc,
            readback: &readback,
        };
        let why = loop {
            if runtime::signals::stop_requested() {
                break None;
            }
            let now = monotonic_ns();
            let due = session.before_receive(&mut ports, now);
            if due.write_status {
                status_file.write(now, session.status(parser.stats()));
            }
            if due.reconnect.is_some() {
                break due.reconnect;
            }
            let n = match ports.link.recv(&mut buf, Duration::from_nanos(due.wait_ns)) {
                Ok(0) => continue,
                Ok(n) => n,
                Err(e) => {
                    log("ingest", &format!("link error: {e}; reconnecting"));
                    break Some(format!("link error: {e}"));
                }
            };
            let rx_ns = monotonic_ns();
            session.bytes(rx_ns);
            // The commands sent so far, before the outputs that answer them.
            let _ = commands.drain_events();
            while let Ok(Some(a)) = commands.receive() {
                session.actuator(&a, rx_ns);
            }
            parser.push(&buf[..n], |h, msg| {
                session.message(&mut ports, h, msg, rx_ns)
            });
        };
        if why.is_some() {
            session.disconnected(why);
        }
    }
    status_file.write(monotonic_ns(), session.status(parser.stats()));
    Ok(())
}
