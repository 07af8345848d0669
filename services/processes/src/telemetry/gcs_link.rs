//! The link to the ground station: opening (and reopening) it, reading its
//! frames through the signature and system-id filters within the per-cycle
//! budget, and sending ours encoded (and signed).

use std::path::Path;
use std::time::Duration;

use mavlink::dialects::common::MavMessage;
use mavlink::Message as _;

use super::status::TelemetryStatus;
use crate::common::log;
use crate::error::CliError;
use flight_link::frame::{FrameEncoder, FrameParser, ParserStats};
use flight_link::signing::{self, LinkSigning, SigningMode, SigningStats, Verdict};
use flight_link::{Link, LinkUrl};
use flight_settings::config::TelemetryConfig;

/// A received message: (system id, component id, message).
pub(super) type Received = (u8, u8, MavMessage);

pub(super) struct GcsLink {
    /// None until it opens (retried by the loop every second).
    link: Option<Link>,
    url: LinkUrl,
    lock_peer: bool,
    encoder: FrameEncoder,
    parser: FrameParser,
    signing: Option<LinkSigning>,
    /// `telemetry.gcs_system_ids`; empty = any.
    gcs_system_ids: Vec<u8>,
    max_frames: usize,
    buf: [u8; 4096],
}

impl GcsLink {
    /// The encoder, parser and signing of `[telemetry]`; the link itself is
    /// opened by [`Self::reopen`].
    pub(super) fn new(url: LinkUrl, t: &TelemetryConfig) -> Result<Self, CliError> {
        let signing = match t.signing {
            SigningMode::Off => None,
            SigningMode::Required => {
                let key = signing::read_key_file(Path::new(&t.signing_key_file))
                    .map_err(|e| CliError::Usage(format!("telemetry.signing_key_file: {e}")))?;
                Some(LinkSigning::new(key, 0))
            }
        };
        Ok(Self {
            link: None,
            url,
            lock_peer: t.udpin_lock_peer,
            encoder: FrameEncoder::new(t.system_id, t.component_id),
            parser: FrameParser::new(),
            signing,
            gcs_system_ids: t.gcs_system_ids.clone(),
            max_frames: t.max_frames_per_cycle as usize,
            buf: [0u8; 4096],
        })
    }

    pub(super) fn is_open(&self) -> bool {
        self.link.is_some()
    }

    /// Opens the link if it is not open.
    pub(super) fn reopen(&mut self) {
        if self.link.is_none() {
            self.link = open_link(&self.url, "telemetry.url", self.lock_peer);
        }
    }

    pub(super) fn parser_stats(&self) -> ParserStats {
        self.parser.stats()
    }

    pub(super) fn signature_stats(&self) -> Option<SigningStats> {
        self.signing.as_ref().map(|s| s.stats)
    }

    /// Waits up to `wait` for the ground station (sleeps without a link),
    /// then reads what has arrived into `received`, at most
    /// `telemetry.max_frames_per_cycle` frames' worth.
    pub(super) fn receive(
        &mut self,
        wait: Duration,
        received: &mut Vec<Received>,
        status: &mut TelemetryStatus,
    ) {
        let Some(l) = self.link.as_mut() else {
            std::thread::sleep(wait);
            return;
        };
        let mut n = l.recv(&mut self.buf, wait).unwrap_or_else(|e| {
            status.receive_errors += 1;
            if status.receive_errors < 10 {
                log("telemetry", &format!("receive: {e}"));
            }
            0
        });
        while n > 0 {
            self.parser.push_frames(&self.buf[..n], |h, raw, m| {
                if let Some(s) = self.signing.as_mut() {
                    if s.check(raw) != Verdict::Accept {
                        return;
                    }
                }
                if !self.gcs_system_ids.is_empty() && !self.gcs_system_ids.contains(&h.system_id) {
                    status.foreign_system_refused += 1;
                    return;
                }
                received.push((h.system_id, h.component_id, m))
            });
            if received.len() >= self.max_frames {
                // the rest waits in the socket: the streams go first
                status.frame_budget_hits += 1;
                break;
            }
            n = l.recv_now(&mut self.buf).unwrap_or(0);
        }
    }

    /// Encodes, signs and sends one message (nothing without a link).
    pub(super) fn send(&mut self, m: &MavMessage, status: &mut TelemetryStatus) {
        let Some(l) = self.link.as_mut() else {
            return;
        };
        let frame = self.encoder.encode(m);
        let frame = match self.signing.as_mut() {
            Some(s) => s.sign(frame, MavMessage::extra_crc(m.message_id())),
            None => frame,
        };
        match l.send(frame) {
            Ok(()) => status.frames_sent += 1,
            Err(_) => status.send_errors += 1,
        }
    }
}

/// Opens a link (None, logged, when it cannot be opened yet); `lock_peer`
/// false lets a `udpin:` link follow whoever spoke last.
pub(super) fn open_link(url: &LinkUrl, what: &str, lock_peer: bool) -> Option<Link> {
    match Link::open(url) {
        Ok(mut l) => {
            if !lock_peer {
                l.follow_any_peer();
            }
            Some(l)
        }
        Err(e) => {
            log("telemetry", &format!("{what}: {e}; retrying in 1 s"));
            None
        }
    }
}
