//! The ingest process, a [`Source`] stage on the runner: the MAVLink link
//! to the autopilot (serial or UDP; the runner reopens it when it fails,
//! the session when the autopilot falls silent) and the [`IngestSession`]
//! on it: HIGHRES_IMU and RC_CHANNELS in as samples, SERVO_OUTPUT_RAW's
//! read-back verdict out (polled), HEARTBEAT, TIMESYNC, commands out.

mod ports;

use clap::Args;
use iceoryx2::prelude::{ipc, Node};
use ipc_types::{ActuatorSample, TopicSubscriber};

use super::common::ProcessArgs;
use super::runner::{self, Source, SourceDue};
use crate::error::CliError;
use flight_link::frame::{FrameEncoder, FrameParser};
use flight_link::{Link, LinkUrl};
use flight_settings::config::Config;
use flight_stages::ingest_session::{IngestSession, IngestStatus};
use ports::{Outputs, Ports};

#[derive(Debug, Clone, Args)]
pub struct IngestArgs {
    #[command(flatten)]
    pub common: ProcessArgs,
}

pub struct IngestProcess {
    url: LinkUrl,
    session: IngestSession,
    encoder: FrameEncoder,
    parser: FrameParser,
    out: Outputs,
    /// The actuator's commands, for the read-back comparison.
    commands: TopicSubscriber<ActuatorSample>,
}

impl Source for IngestProcess {
    const ROLE: &'static str = "ingest";
    type Link = Link;
    type Status = IngestStatus;

    fn open(config: &Config, node: &Node<ipc::Service>) -> Result<Self, CliError> {
        let url = ports::link_url(config)?;
        let out = Outputs::open(config, node)?;
        Ok(Self {
            session: IngestSession::new(config, url.to_string())
                .map_err(|e| CliError::Usage(format!("calibration: {e}")))?,
            url,
            encoder: FrameEncoder::new(config.link.system_id, config.link.component_id),
            parser: FrameParser::new(),
            out,
            commands: TopicSubscriber::open_polled(node, &config.instance(), 128)
                .map_err(CliError::runtime)?,
        })
    }

    fn connect(&mut self, now_ns: u64) -> Result<Link, String> {
        let (link, stale) = Link::open_discarding(&self.url).map_err(|e| e.to_string())?;
        self.parser.reset();
        self.session.connected(now_ns, stale);
        Ok(link)
    }

    fn before_read(&mut self, link: &mut Link, now_ns: u64) -> SourceDue {
        let (encoder, out) = (&mut self.encoder, &self.out);
        let mut ports = Ports { link, encoder, out };
        let due = self.session.before_receive(&mut ports, now_ns);
        SourceDue {
            write_status: due.write_status,
            reconnect: due.reconnect,
            wait_ns: due.wait_ns,
        }
    }

    fn on_bytes(&mut self, link: &mut Link, bytes: &[u8], rx_ns: u64) {
        self.session.bytes(rx_ns);
        // The commands sent so far, before the outputs that answer them.
        while let Ok(Some(a)) = self.commands.receive() {
            self.session.actuator(&a, rx_ns);
        }
        let (session, encoder, out) = (&mut self.session, &mut self.encoder, &self.out);
        let mut ports = Ports { link, encoder, out };
        self.parser
            .push(bytes, |h, msg| session.message(&mut ports, h, msg, rx_ns));
    }

    fn disconnected(&mut self, why: Option<String>) {
        self.session.disconnected(why);
    }

    fn status(&mut self) -> &IngestStatus {
        self.session.status(self.parser.stats())
    }
}

pub fn run(args: &IngestArgs) -> Result<(), CliError> {
    runner::run_source::<IngestProcess>(&args.common)
}
