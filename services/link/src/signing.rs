//! MAVLink 2 message signing on the ground-station link
//! (<https://mavlink.io/en/guide/message_signing.html>), as PX4 and
//! ArduPilot offer it, through the mavlink crate's `SigningData`: the key
//! file, the check of every received frame and the signing of every sent one.
//!
//! The key is 32 bytes in a file of mode 0600. Ground stations derive it
//! from a passphrase as SHA-256(passphrase) (MAVProxy `signing setup`,
//! Mission Planner, QGroundControl), so `quadctl gcs-key new` makes a random
//! passphrase, writes its SHA-256 and prints the passphrase once;
//! `quadctl gcs-key show` prints the key (hex for pymavlink's
//! `setup_signing(bytes.fromhex(..))`, base64).

use std::io::Write as _;
use std::os::unix::fs::{MetadataExt as _, OpenOptionsExt as _, PermissionsExt as _};
use std::path::Path;

use mavlink::{MAVLinkV2MessageRaw, SigningConfig, SigningData};
use serde::{Deserialize, Serialize};
use sha2::{Digest as _, Sha256};

pub const KEY_LEN: usize = 32;
const IFLAG_SIGNED: u8 = 0x01;

/// `telemetry.signing`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SigningMode {
    /// Every frame accepted, nothing signed (the link is as open as its socket).
    #[default]
    Off,
    /// Only MAVLink 2 frames signed with the key and a newer timestamp than
    /// the last of their stream; every sent frame signed.
    Required,
}

#[derive(Debug, thiserror::Error)]
pub enum KeyError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Bad { path: String, message: String },
}

/// SHA-256 of a passphrase: the key the ground stations derive from it.
pub fn key_from_passphrase(passphrase: &str) -> [u8; KEY_LEN] {
    Sha256::digest(passphrase.as_bytes()).into()
}

/// Writes a new key file (mode 0600, never over an existing file or
/// through a symbolic link); returns the passphrase whose SHA-256 it holds.
pub fn create_key_file(path: &Path) -> Result<String, KeyError> {
    use base64::Engine as _;
    use rand::RngCore as _;
    let io = |source| KeyError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut secret = [0u8; 24];
    rand::rng().fill_bytes(&mut secret);
    // 32 URL-safe characters: typed into a ground station without quoting.
    let passphrase = base64::engine::general_purpose::URL_SAFE_NO_PAD.encode(secret);
    let key = key_from_passphrase(&passphrase);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .custom_flags(libc::O_NOFOLLOW)
        .open(path)
        .map_err(|e| match e.kind() {
            std::io::ErrorKind::AlreadyExists => KeyError::Bad {
                path: path.display().to_string(),
                message: "exists: not overwritten (a ground station may hold its key)".into(),
            },
            _ => io(e),
        })?;
    f.write_all(&key).and_then(|_| f.sync_all()).map_err(io)?;
    Ok(passphrase)
}

/// Reads a key file: exactly 32 bytes, owned by us, readable by nobody else.
pub fn read_key_file(path: &Path) -> Result<[u8; KEY_LEN], KeyError> {
    use std::io::Read as _;
    let name = path.display().to_string();
    let bad = |message: String| KeyError::Bad {
        path: name.clone(),
        message,
    };
    let mut f = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NOFOLLOW)
        .open(path)
        .map_err(|source| KeyError::Io {
            path: name.clone(),
            source,
        })?;
    let meta = f.metadata().map_err(|source| KeyError::Io {
        path: name.clone(),
        source,
    })?;
    // SAFETY: geteuid has no preconditions.
    let euid = unsafe { libc::geteuid() };
    if meta.uid() != euid {
        return Err(bad(format!(
            "owned by uid {}, not by us (uid {euid}): refused",
            meta.uid()
        )));
    }
    let mode = meta.permissions().mode() & 0o777;
    if mode & 0o077 != 0 {
        return Err(bad(format!(
            "mode {mode:o}: others can read the key; `chmod 600` it"
        )));
    }
    let mut key = [0u8; KEY_LEN];
    let mut extra = [0u8; 1];
    f.read_exact(&mut key)
        .map_err(|_| bad(format!("shorter than the {KEY_LEN} bytes of a key")))?;
    if f.read(&mut extra).map_err(|source| KeyError::Io {
        path: name.clone(),
        source,
    })? != 0
    {
        return Err(bad(format!(
            "longer than the {KEY_LEN} bytes of a key (not a key file?)"
        )));
    }
    Ok(key)
}

/// The key as the ground stations and scripts take it.
pub fn describe_key(key: &[u8; KEY_LEN]) -> String {
    use base64::Engine as _;
    let hex: String = key.iter().map(|b| format!("{b:02x}")).collect();
    format!(
        "key (hex, pymavlink setup_signing(bytes.fromhex(...)), MAVLink SETUP_SIGNING): {hex}\n\
         key (base64): {}",
        base64::engine::general_purpose::STANDARD.encode(key)
    )
}

/// Frames refused by the signature check, by reason.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct SigningStats {
    pub accepted: u64,
    pub unsigned_refused: u64,
    pub mavlink1_refused: u64,
    pub bad_signature: u64,
    /// Correctly signed but not newer than the last of its stream.
    pub replayed: u64,
}

impl SigningStats {
    pub fn refused(&self) -> u64 {
        self.unsigned_refused + self.mavlink1_refused + self.bad_signature + self.replayed
    }
}

/// What the check says of one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Accept,
    Unsigned,
    Mavlink1,
    BadSignature,
    Replayed,
}

/// The check of received frames and the signing of sent ones for one link.
pub struct LinkSigning {
    key: [u8; KEY_LEN],
    data: SigningData,
    raw: Box<MAVLinkV2MessageRaw>,
    pub stats: SigningStats,
}

impl LinkSigning {
    /// `link_id` goes into our signatures (one per link of this system).
    pub fn new(key: [u8; KEY_LEN], link_id: u8) -> Self {
        Self {
            key,
            data: SigningData::from_config(SigningConfig::new(key, link_id, true, false)),
            raw: Box::new(MAVLinkV2MessageRaw::new()),
            stats: SigningStats::default(),
        }
    }

    /// Checks one whole frame as received (`frame[0]` the start marker).
    pub fn check(&mut self, frame: &[u8]) -> Verdict {
        let verdict = self.verdict(frame);
        match verdict {
            Verdict::Accept => self.stats.accepted += 1,
            Verdict::Unsigned => self.stats.unsigned_refused += 1,
            Verdict::Mavlink1 => self.stats.mavlink1_refused += 1,
            Verdict::BadSignature => self.stats.bad_signature += 1,
            Verdict::Replayed => self.stats.replayed += 1,
        }
        verdict
    }

    fn verdict(&mut self, frame: &[u8]) -> Verdict {
        if frame.first() != Some(&0xFD) {
            return Verdict::Mavlink1;
        }
        if frame.len() < 3 || frame[2] & IFLAG_SIGNED == 0 {
            return Verdict::Unsigned;
        }
        let buf = self.raw.as_mut_slice();
        if frame.len() > buf.len() {
            return Verdict::BadSignature;
        }
        buf[..frame.len()].copy_from_slice(frame);
        buf[frame.len()..].fill(0);
        if self.data.verify_signature(&self.raw) {
            return Verdict::Accept;
        }
        // Refused: a signature that is right for the key means the
        // timestamp was not newer than its stream's (a replay).
        let mut sig = [0u8; 6];
        self.raw.calculate_signature(&self.key, &mut sig);
        if sig == self.raw.signature_value() {
            Verdict::Replayed
        } else {
            Verdict::BadSignature
        }
    }

    /// Signs an encoded MAVLink 2 frame in place: sets the signed flag,
    /// recomputes the CRC over the flagged header and appends the 13-byte
    /// signature. Returns the signed frame (valid until the next call).
    pub fn sign(&mut self, frame: &[u8], extra_crc: u8) -> &[u8] {
        let buf = self.raw.as_mut_slice();
        let n = frame.len().min(buf.len());
        buf[..n].copy_from_slice(&frame[..n]);
        buf[2] |= IFLAG_SIGNED;
        let payload_len = buf[1] as usize;
        let crc_at = 10 + payload_len;
        let crc = mavlink::calculate_crc(&buf[1..crc_at], extra_crc);
        buf[crc_at..crc_at + 2].copy_from_slice(&crc.to_le_bytes());
        self.data.sign_message(&mut self.raw);
        self.raw.raw_bytes()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{FrameEncoder, FrameParser};
    use mavlink::dialects::common::MavMessage;
    use mavlink::Message as _;

    fn param_set(v: f32) -> MavMessage {
        crate::messages::param_set("ATT_PD_ALPHA", v, 1, 1)
    }

    fn signed(sender: &mut LinkSigning, enc: &mut FrameEncoder, m: &MavMessage) -> Vec<u8> {
        let frame = enc.encode(m).to_vec();
        sender
            .sign(&frame, MavMessage::extra_crc(m.message_id()))
            .to_vec()
    }

    #[test]
    fn signed_frames_pass_and_everything_else_is_counted_and_refused() {
        let key = key_from_passphrase("correct horse");
        let mut gcs = LinkSigning::new(key, 0);
        let mut enc = FrameEncoder::new(255, 190);
        let mut vehicle = LinkSigning::new(key, 1);
        let f = signed(&mut gcs, &mut enc, &param_set(9.0));
        // our parser still frames and decodes it
        let mut n = 0;
        FrameParser::new().push(&f, |_, m| {
            assert_eq!(m, param_set(9.0));
            n += 1
        });
        assert_eq!(n, 1);
        assert_eq!(vehicle.check(&f), Verdict::Accept);
        assert_eq!(vehicle.check(&f), Verdict::Replayed, "same timestamp again");
        let g = signed(&mut gcs, &mut enc, &param_set(8.0));
        assert_eq!(vehicle.check(&g), Verdict::Accept);
        // the wrong key
        let mut thief = LinkSigning::new(key_from_passphrase("guess"), 0);
        let h = signed(&mut thief, &mut enc, &param_set(0.0));
        assert_eq!(vehicle.check(&h), Verdict::BadSignature);
        // a signed frame with a changed payload byte (CRC fixed up)
        let mut t = signed(&mut gcs, &mut enc, &param_set(7.0));
        t[10] ^= 1;
        assert_eq!(vehicle.check(&t), Verdict::BadSignature);
        assert_eq!(
            vehicle.check(enc.encode(&param_set(1.0))),
            Verdict::Unsigned
        );
        let v1 = [0xFEu8, 0, 0, 255, 190, 0, 0, 0];
        assert_eq!(vehicle.check(&v1), Verdict::Mavlink1);
        let s = vehicle.stats;
        assert_eq!(
            (
                s.accepted,
                s.replayed,
                s.bad_signature,
                s.unsigned_refused,
                s.mavlink1_refused
            ),
            (2, 1, 2, 1, 1)
        );
    }

    #[test]
    fn key_files_are_private_new_and_exactly_32_bytes() {
        let dir = std::env::temp_dir().join(format!("quad-key-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("gcs.key");
        let pass = create_key_file(&p).unwrap();
        assert_eq!(pass.len(), 32);
        let meta = std::fs::metadata(&p).unwrap();
        assert_eq!(meta.permissions().mode() & 0o777, 0o600);
        assert_eq!(read_key_file(&p).unwrap(), key_from_passphrase(&pass));
        let e = create_key_file(&p).unwrap_err().to_string();
        assert!(e.contains("not overwritten"), "{e}");
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o644)).unwrap();
        let e = read_key_file(&p).unwrap_err().to_string();
        assert!(e.contains("mode 644"), "{e}");
        std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
        let link = dir.join("link.key");
        std::os::unix::fs::symlink(&p, &link).unwrap();
        assert!(read_key_file(&link).is_err(), "O_NOFOLLOW");
        let short = dir.join("short.key");
        std::fs::write(&short, [0u8; 31]).unwrap();
        std::fs::set_permissions(&short, std::fs::Permissions::from_mode(0o600)).unwrap();
        assert!(read_key_file(&short)
            .unwrap_err()
            .to_string()
            .contains("shorter"));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_passphrase_key_is_sha256_like_mavproxy() {
        // hashlib.sha256(b"abc").hexdigest()
        let k = key_from_passphrase("abc");
        assert_eq!(
            describe_key(&k)
                .lines()
                .next()
                .unwrap()
                .rsplit(' ')
                .next()
                .unwrap(),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
