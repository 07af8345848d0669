//! The telemetry process's status file ([`TelemetryStatus`]), its CPU time,
//! and what it reads from the logger's status file.

use std::path::Path;

use serde::Serialize;

use super::param_server::ParamStats;
use crate::common::read_status;
use flight_link::frame::ParserStats;
use flight_link::signing::{SigningMode, SigningStats};

#[derive(Debug, Clone, Default, Serialize)]
pub struct TelemetryStatus {
    pub role: &'static str,
    pub link: String,
    pub connected: bool,
    pub system_id: u8,
    pub component_id: u8,
    pub frames_sent: u64,
    pub send_errors: u64,
    pub gcs_heartbeats: u64,
    pub gcs_system_id: Option<u8>,
    pub params_revision: u64,
    pub params: ParamStats,
    pub events: u64,
    pub last_event: String,
    pub attitude_samples: u64,
    pub control_samples: u64,
    pub actuator_samples: u64,
    pub imu_samples: u64,
    /// The autopilot's state samples from ingest (its texts, ACKs).
    pub autopilot_samples: u64,
    pub simulink_frames: u64,
    pub logger_bytes_lost: u64,
    pub receive_errors: u64,
    pub parser: ParserStats,
    /// `telemetry.signing`; refusals by reason.
    pub signing: SigningMode,
    pub signature: SigningStats,
    /// Frames from a system id outside `telemetry.gcs_system_ids`.
    pub foreign_system_refused: u64,
    /// Loops that stopped reading at `telemetry.max_frames_per_cycle`.
    pub frame_budget_hits: u64,
    /// CPU time this process used (user + system), s, and over how long.
    pub cpu_s: f64,
    pub wall_s: f64,
}

/// CPU time of this process so far (user + system), s.
pub fn cpu_time_s() -> f64 {
    // SAFETY: getrusage writes only the struct it is given.
    let mut ru: libc::rusage = unsafe { core::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut ru) };
    let tv = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    tv(ru.ru_utime) + tv(ru.ru_stime)
}

pub(super) fn logger_loss_text(bytes: u64) -> String {
    format!(
        "Logger lost {} KiB of flight data (disk full or too slow)",
        bytes.div_ceil(1024)
    )
}

/// `bytes_lost` of a logger status file (0 when absent).
pub(super) fn logger_bytes_lost(path: &Path) -> u64 {
    read_status(path)
        .and_then(|v| v.get("bytes_lost").and_then(|x| x.as_u64()))
        .unwrap_or(0)
}
