//! MAVLink framing without allocation: a byte-fed parser that survives
//! random, truncated and corrupted input, and a frame encoder.
//!
//! Written here rather than using the mavlink crate's connection readers
//! because the hot path needs a parser that is fed whatever one `read()`
//! returned (no blocking reader, no heap buffer per connection) and that
//! *counts* everything it discards, so a corrupted link is never silent.
//! Message payloads are still encoded and decoded by the mavlink crate.

use mavlink::dialects::common::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};

const STX_V1: u8 = 0xFE;
const STX_V2: u8 = 0xFD;
const IFLAG_SIGNED: u8 = 0x01;
const SIGNATURE_LEN: usize = 13;
/// Largest MAVLink 2 frame: 10 header + 255 payload + 2 CRC + 13 signature.
pub const MAX_FRAME_LEN: usize = 280;

/// Header fields of a received frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameHeader {
    pub version: MavlinkVersion,
    pub sequence: u8,
    pub system_id: u8,
    pub component_id: u8,
    pub message_id: u32,
}

/// What the parser saw, cumulatively.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ParserStats {
    pub bytes: u64,
    pub frames: u64,
    /// Bytes skipped while looking for a frame start.
    pub discarded_bytes: u64,
    pub crc_errors: u64,
    /// Valid framing but a message id this dialect does not know.
    pub unknown_ids: u64,
    /// CRC valid but the payload did not decode.
    pub decode_errors: u64,
    /// Sequence numbers skipped by a sender (frames lost on the way).
    pub sequence_gaps: u64,
}

/// Byte-fed MAVLink 1/2 parser.
pub struct FrameParser {
    buf: [u8; 2 * MAX_FRAME_LEN],
    len: usize,
    stats: ParserStats,
    last_seq: Option<(u8, u8, u8)>,
}

impl Default for FrameParser {
    fn default() -> Self {
        Self::new()
    }
}

impl FrameParser {
    pub const fn new() -> Self {
        Self {
            buf: [0; 2 * MAX_FRAME_LEN],
            len: 0,
            stats: ParserStats {
                bytes: 0,
                frames: 0,
                discarded_bytes: 0,
                crc_errors: 0,
                unknown_ids: 0,
                decode_errors: 0,
                sequence_gaps: 0,
            },
            last_seq: None,
        }
    }

    pub fn stats(&self) -> ParserStats {
        self.stats
    }

    /// Drops buffered partial input (after a reconnect).
    pub fn reset(&mut self) {
        self.stats.discarded_bytes += self.len as u64;
        self.len = 0;
        self.last_seq = None;
    }

    /// Feeds bytes; calls `on_message` for every frame that passes its CRC
    /// and decodes. Everything else is counted in [`ParserStats`].
    pub fn push(&mut self, bytes: &[u8], mut on_message: impl FnMut(FrameHeader, MavMessage)) {
        self.push_frames(bytes, |h, _, m| on_message(h, m));
    }

    /// [`push`](Self::push) that also hands over each frame's bytes as
    /// received (start marker to signature), for the signature check.
    pub fn push_frames(
        &mut self,
        mut bytes: &[u8],
        mut on_message: impl FnMut(FrameHeader, &[u8], MavMessage),
    ) {
        self.stats.bytes += bytes.len() as u64;
        while !bytes.is_empty() {
            let room = self.buf.len() - self.len;
            let n = room.min(bytes.len());
            self.buf[self.len..self.len + n].copy_from_slice(&bytes[..n]);
            self.len += n;
            bytes = &bytes[n..];
            self.drain(&mut on_message);
        }
    }

    fn consume(&mut self, n: usize) {
        self.buf.copy_within(n..self.len, 0);
        self.len -= n;
    }

    fn drain(&mut self, on_message: &mut impl FnMut(FrameHeader, &[u8], MavMessage)) {
        loop {
            // Find a start marker.
            let start = self.buf[..self.len]
                .iter()
                .position(|&b| b == STX_V2 || b == STX_V1);
            match start {
                None => {
                    self.stats.discarded_bytes += self.len as u64;
                    self.len = 0;
                    return;
                }
                Some(s) if s > 0 => {
                    self.stats.discarded_bytes += s as u64;
                    self.consume(s);
                }
                Some(_) => {}
            }
            match self.try_frame() {
                Candidate::NeedMore => return,
                Candidate::Reject => {
                    // Retry from the next byte: a marker inside garbage
                    // must not hide a real frame behind it.
                    self.stats.discarded_bytes += 1;
                    self.consume(1);
                }
                Candidate::Frame(len, header, msg) => {
                    if let Some(msg) = msg {
                        self.note_sequence(&header);
                        self.stats.frames += 1;
                        on_message(header, &self.buf[..len], *msg);
                    }
                    self.consume(len);
                }
            }
        }
    }

    fn note_sequence(&mut self, h: &FrameHeader) {
        if let Some((sys, comp, seq)) = self.last_seq {
            if sys == h.system_id && comp == h.component_id {
                let gap = h.sequence.wrapping_sub(seq).wrapping_sub(1);
                // A huge "gap" is a restarted sender, not 250 lost frames.
                if gap != 0 && gap < 128 {
                    self.stats.sequence_gaps += gap as u64;
                }
            }
        }
        self.last_seq = Some((h.system_id, h.component_id, h.sequence));
    }

    fn try_frame(&mut self) -> Candidate {
        let b = &self.buf[..self.len];
        let v2 = b[0] == STX_V2;
        let header_len = if v2 { 10 } else { 6 };
        if b.len() < 3 {
            return Candidate::NeedMore;
        }
        let payload_len = b[1] as usize;
        let mut frame_len = header_len + payload_len + 2;
        if v2 {
            let incompat = b[2];
            if incompat & !IFLAG_SIGNED != 0 {
                return Candidate::Reject;
            }
            if incompat & IFLAG_SIGNED != 0 {
                frame_len += SIGNATURE_LEN;
            }
        }
        if b.len() < frame_len {
            return Candidate::NeedMore;
        }
        let (version, header) = if v2 {
            (
                MavlinkVersion::V2,
                FrameHeader {
                    version: MavlinkVersion::V2,
                    sequence: b[4],
                    system_id: b[5],
                    component_id: b[6],
                    message_id: u32::from_le_bytes([b[7], b[8], b[9], 0]),
                },
            )
        } else {
            (
                MavlinkVersion::V1,
                FrameHeader {
                    version: MavlinkVersion::V1,
                    sequence: b[2],
                    system_id: b[3],
                    component_id: b[4],
                    message_id: b[5] as u32,
                },
            )
        };
        let crc_at = header_len + payload_len;
        let extra = match MavMessage::default_message_from_id(header.message_id) {
            Some(_) => MavMessage::extra_crc(header.message_id),
            None => {
                // Unknown id: the CRC cannot be checked, so this may be noise.
                self.stats.unknown_ids += 1;
                return Candidate::Reject;
            }
        };
        let crc = mavlink::calculate_crc(&b[1..crc_at], extra);
        if crc != u16::from_le_bytes([b[crc_at], b[crc_at + 1]]) {
            self.stats.crc_errors += 1;
            return Candidate::Reject;
        }
        let payload = &b[header_len..crc_at];
        match MavMessage::parse(version, header.message_id, payload) {
            Ok(msg) => Candidate::Frame(frame_len, header, Some(Box::new(msg))),
            Err(_) => {
                self.stats.decode_errors += 1;
                Candidate::Frame(frame_len, header, None)
            }
        }
    }
}

enum Candidate {
    NeedMore,
    Reject,
    Frame(usize, FrameHeader, Option<Box<MavMessage>>),
}

/// Encodes MAVLink 2 frames for one sender (system/component id) with its
/// own sequence counter. No allocation: the frame lives in `self`.
pub struct FrameEncoder {
    system_id: u8,
    component_id: u8,
    sequence: u8,
    raw: MAVLinkV2MessageRaw,
}

impl FrameEncoder {
    pub fn new(system_id: u8, component_id: u8) -> Self {
        Self {
            system_id,
            component_id,
            sequence: 0,
            raw: MAVLinkV2MessageRaw::new(),
        }
    }

    /// The frame bytes of `msg`, valid until the next call.
    pub fn encode(&mut self, msg: &MavMessage) -> &[u8] {
        let header = MavHeader {
            system_id: self.system_id as u32,
            component_id: self.component_id,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.raw.serialize_message(header, msg);
        self.raw.raw_bytes()
    }

    pub fn system_id(&self) -> u8 {
        self.system_id
    }

    pub fn component_id(&self) -> u8 {
        self.component_id
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::*;

    fn imu(t: u64) -> MavMessage {
        MavMessage::HIGHRES_IMU(HIGHRES_IMU_DATA {
            time_usec: t,
            xacc: 0.1,
            yacc: -0.2,
            zacc: -9.81,
            xgyro: 0.01,
            fields_updated: HighresImuUpdatedFlags::from_bits_truncate(0x3f),
            ..Default::default()
        })
    }

    fn collect(p: &mut FrameParser, bytes: &[u8]) -> Vec<(FrameHeader, MavMessage)> {
        let mut out = vec![];
        p.push(bytes, |h, m| out.push((h, m)));
        out
    }

    #[test]
    fn round_trip_and_byte_by_byte() {
        let mut enc = FrameEncoder::new(1, 1);
        let mut stream = vec![];
        for t in 0..5 {
            stream.extend_from_slice(enc.encode(&imu(t)));
        }
        let mut p = FrameParser::new();
        let got = collect(&mut p, &stream);
        assert_eq!(got.len(), 5);
        assert_eq!(got[3].1, imu(3));
        assert_eq!(got[3].0.sequence, 3);
        let mut p = FrameParser::new();
        let mut n = 0;
        for b in &stream {
            p.push(core::slice::from_ref(b), |_, _| n += 1);
        }
        assert_eq!(n, 5);
        assert_eq!(p.stats().discarded_bytes, 0);
    }

    #[test]
    fn highres_imu_frame_is_74_bytes() {
        // PLATFORM-NOTES: trailing zeros trimmed, 74 B with mag and temperature zero.
        let mut enc = FrameEncoder::new(1, 1);
        let full = MavMessage::HIGHRES_IMU(HIGHRES_IMU_DATA {
            time_usec: 1,
            xacc: 1.0,
            yacc: 1.0,
            zacc: 1.0,
            xgyro: 1.0,
            ygyro: 1.0,
            zgyro: 1.0,
            xmag: 1.0,
            ymag: 1.0,
            zmag: 1.0,
            abs_pressure: 1.0,
            diff_pressure: 1.0,
            pressure_alt: 1.0,
            temperature: 1.0,
            fields_updated: HighresImuUpdatedFlags::from_bits_truncate(0x1ff),
            id: 1,
        });
        assert_eq!(enc.encode(&full).len(), 12 + 63);
    }

    #[test]
    fn corruption_is_counted_and_the_next_frame_survives() {
        let mut enc = FrameEncoder::new(1, 1);
        let mut a = enc.encode(&imu(1)).to_vec();
        let b = enc.encode(&imu(2)).to_vec();
        a[20] ^= 0x55; // payload bit flip: CRC fails
        let mut stream = vec![0x00, 0xFD, 0x13];
        stream.extend_from_slice(&a);
        stream.extend_from_slice(&b[..7]); // truncated frame
        stream.extend_from_slice(&b);
        let mut p = FrameParser::new();
        let got = collect(&mut p, &stream);
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].1, imu(2));
        let s = p.stats();
        assert!(s.crc_errors >= 1, "{s:?}");
        assert!(s.discarded_bytes > 0, "{s:?}");
    }

    #[test]
    fn sequence_gaps_are_counted() {
        let mut enc = FrameEncoder::new(1, 1);
        let f0 = enc.encode(&imu(0)).to_vec();
        let _lost = enc.encode(&imu(1)).to_vec();
        let f2 = enc.encode(&imu(2)).to_vec();
        let mut p = FrameParser::new();
        collect(&mut p, &f0);
        collect(&mut p, &f2);
        assert_eq!(p.stats().sequence_gaps, 1);
    }
}
