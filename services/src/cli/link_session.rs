//! A direct MAVLink session with the autopilot for the tools that run while
//! the pipeline does not: `quadctl launch`'s preflight and `quadctl
//! calibrate`. It sends the companion HEARTBEAT at 1 Hz, asks for the
//! streams (SET_MESSAGE_INTERVAL) and hands every decoded message to the
//! caller. Two readers on one tty would split its bytes between them, so a
//! session needs the pipeline stopped ([`instance_in_use`] tells).

use std::ops::ControlFlow;
use std::time::Duration;

use mavlink::dialects::common::{MavAutopilot, MavCmd, MavMessage, MavResult};

use flight_link::frame::{FrameEncoder, FrameHeader, FrameParser};
use flight_link::messages::{self, ids};
use flight_link::{Link, LinkUrl};
use flight_processes::error::CliError;
use flight_settings::config::Config;
use ipc_types::monotonic_ns;

/// The link URL of a configuration, refusing the launcher-only `sim`.
pub fn link_url(config: &Config) -> Result<LinkUrl, CliError> {
    if config.link.url == "sim" {
        return Err(CliError::Usage(
            "link.url = \"sim\" names the simulated Pixhawk that `quadctl fly` starts; set the \
             autopilot's device, e.g. link.url = \"serial:/dev/ttyS2:921600\""
                .into(),
        ));
    }
    config
        .link
        .url
        .parse()
        .map_err(|e: flight_link::LinkError| CliError::Usage(format!("link.url: {e}")))
}

/// The autopilot as its first HEARTBEAT describes it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AutopilotInfo {
    pub system_id: u8,
    pub component_id: u8,
    pub autopilot: MavAutopilot,
    pub armed: bool,
}

impl AutopilotInfo {
    pub fn name(&self) -> &'static str {
        match self.autopilot {
            MavAutopilot::MAV_AUTOPILOT_PX4 => "PX4",
            MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => "ArduPilot",
            _ => "an unknown autopilot",
        }
    }
}

pub struct Session {
    link: Link,
    parser: FrameParser,
    encoder: FrameEncoder,
    target: (u8, u8),
    next_heartbeat_ns: u64,
    pub autopilot: Option<AutopilotInfo>,
    /// COMMAND_ACKs received, in order.
    pub acks: Vec<(MavCmd, MavResult)>,
}

impl Session {
    pub fn open(url: &LinkUrl, config: &Config) -> Result<Session, flight_link::LinkError> {
        let link = Link::open(url)?;
        if matches!(url, LinkUrl::Serial { .. }) {
            // Bytes the device buffered before we came are stale (old
            // timestamps would spoil the rate measurement): drop them.
            // SAFETY: tcflush on a descriptor the link owns.
            unsafe { libc::tcflush(link.fd(), libc::TCIFLUSH) };
        }
        Ok(Session {
            link,
            parser: FrameParser::new(),
            encoder: FrameEncoder::new(config.link.system_id, config.link.component_id),
            target: (config.link.target_system, config.link.target_component),
            next_heartbeat_ns: 0,
            autopilot: None,
            acks: vec![],
        })
    }

    pub fn send(&mut self, msg: &MavMessage) -> std::io::Result<()> {
        if !self.link.can_send() {
            return Ok(());
        }
        let frame = self.encoder.encode(msg);
        self.link.send(frame)
    }

    /// SET_MESSAGE_INTERVAL for HIGHRES_IMU, RC_CHANNELS and SERVO_OUTPUT_RAW.
    pub fn request_streams(
        &mut self,
        imu_hz: f64,
        rc_hz: f64,
        servo_hz: f64,
    ) -> std::io::Result<()> {
        let (ts, tc) = self.target;
        for (id, hz) in [
            (ids::HIGHRES_IMU, imu_hz),
            (ids::RC_CHANNELS, rc_hz),
            (ids::SERVO_OUTPUT_RAW, servo_hz),
        ] {
            self.send(&messages::set_message_interval(id, hz, ts, tc))?;
        }
        Ok(())
    }

    /// Receives for up to `duration`, handing each message with its
    /// reception time to `f` until it breaks. Returns whether `f` broke.
    pub fn run_for(
        &mut self,
        duration: Duration,
        mut f: impl FnMut(&FrameHeader, &MavMessage, u64) -> ControlFlow<()>,
    ) -> Result<bool, CliError> {
        let until = monotonic_ns() + duration.as_nanos() as u64;
        let mut buf = [0u8; 4096];
        loop {
            let now = monotonic_ns();
            if now >= self.next_heartbeat_ns {
                self.next_heartbeat_ns = now + 1_000_000_000;
                self.send(&messages::heartbeat_companion())
                    .map_err(|e| CliError::context("link", e))?;
            }
            if now >= until || flight_runtime::signals::stop_requested() {
                return Ok(false);
            }
            let wait = Duration::from_nanos(
                (until - now)
                    .min(self.next_heartbeat_ns - now)
                    .min(50_000_000),
            );
            let n = self.link.recv(&mut buf, wait).map_err(|e| {
                CliError::runtime(format!("link {}: {e} (device unplugged?)", self.link.url()))
            })?;
            if n == 0 {
                continue;
            }
            let rx_ns = monotonic_ns();
            let mut broke = false;
            let (autopilot, acks) = (&mut self.autopilot, &mut self.acks);
            self.parser.push(&buf[..n], |h, msg| {
                match &msg {
                    MavMessage::HEARTBEAT(hb)
                        if hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID =>
                    {
                        *autopilot = Some(AutopilotInfo {
                            system_id: h.system_id,
                            component_id: h.component_id,
                            autopilot: hb.autopilot,
                            armed: messages::heartbeat_armed(hb),
                        });
                    }
                    MavMessage::COMMAND_ACK(a) => acks.push((a.command, a.result)),
                    _ => {}
                }
                if !broke && f(&h, &msg, rx_ns).is_break() {
                    broke = true;
                }
            });
            if broke {
                return Ok(true);
            }
        }
    }

    /// Waits up to `timeout` for the autopilot's HEARTBEAT.
    pub fn wait_heartbeat(&mut self, timeout: Duration) -> Result<Option<AutopilotInfo>, CliError> {
        if self.autopilot.is_none() {
            self.run_for(timeout, |_, m, _| match m {
                MavMessage::HEARTBEAT(hb)
                    if hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID =>
                {
                    ControlFlow::Break(())
                }
                _ => ControlFlow::Continue(()),
            })?;
        }
        Ok(self.autopilot)
    }
}

/// Live and dead iceoryx2 nodes attached to the services of `instance`.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct InstanceUse {
    pub services: usize,
    pub live_nodes: Vec<String>,
    pub dead_nodes: usize,
}

/// Who uses the services `<instance>/…` now (the pipeline of this instance
/// running, or the stale remains of a crashed one).
pub fn instance_in_use(instance: &str) -> InstanceUse {
    use iceoryx2::prelude::*;
    flight_runtime::node::quiet_iceoryx_log();
    let prefix = format!("{instance}/");
    let mut u = InstanceUse::default();
    let _ = ipc::Service::list(Config::global_config(), |details| {
        if !details.static_details.name().as_str().starts_with(&prefix) {
            return CallbackProgression::Continue;
        }
        u.services += 1;
        if let Some(d) = &details.dynamic_details {
            for n in &d.nodes {
                match n {
                    NodeState::Alive(v) => {
                        let name = iceoryx2::node::NodeView::details(v).as_ref().map_or_else(
                            || format!("{}", iceoryx2::node::NodeView::id(v)),
                            |d| d.name().to_string(),
                        );
                        if !u.live_nodes.contains(&name) {
                            u.live_nodes.push(name);
                        }
                    }
                    NodeState::Dead(_) => u.dead_nodes += 1,
                    _ => {}
                }
            }
        }
        CallbackProgression::Continue
    });
    u.live_nodes.sort();
    u
}

/// Refuses to talk to the autopilot while the pipeline of `instance` runs.
pub fn require_pipeline_stopped(instance: &str) -> Result<(), CliError> {
    let u = instance_in_use(instance);
    if u.live_nodes.is_empty() {
        Ok(())
    } else {
        Err(CliError::Usage(format!(
            "the pipeline of instance {instance:?} is running ({}): stop it first (systemctl stop quadrotor), \
             two readers on one serial device would split its bytes",
            u.live_nodes.join(", ")
        )))
    }
}
