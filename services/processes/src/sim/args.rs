//! What the simulated Pixhawk is started with ([`SimArgs`]) and what its
//! status file says ([`SimStatus`]).

use std::path::PathBuf;

use clap::Args;
use serde::Serialize;

use crate::common::ProcessArgs;

#[derive(Debug, Clone, Args)]
pub struct SimArgs {
    #[command(flatten)]
    pub common: ProcessArgs,
    /// Step only when the command for the previous step has arrived
    #[arg(long)]
    pub lockstep: bool,
    /// Write the link URLs for the pipeline here (line 1: link.url, line 2: link.command_url)
    #[arg(long)]
    pub link_file: Option<PathBuf>,
    /// Ground truth log (CSV, one row per IMU sample)
    #[arg(long)]
    pub truth_log: Option<PathBuf>,
    /// Run-time control socket (UNIX datagram, JSON commands)
    #[arg(long)]
    pub control_socket: Option<PathBuf>,
    /// Wait for SIGUSR1 before the first step (the launcher sends it once the pipeline is up)
    #[arg(long)]
    pub start_on_signal: bool,
    /// Stop after this much simulated time, s [default: the end of the script]
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Use this serial device (e.g. one end of a `socat` pair or a UART to
    /// another machine) instead of creating a pseudo-terminal
    #[arg(long)]
    pub device: Option<PathBuf>,
    /// Keep a symlink to the pty here (a stable device path, like
    /// /dev/serial/by-id/…, that survives an `unplug`); the link file then names it
    #[arg(long)]
    pub device_link: Option<PathBuf>,
}

/// What the sim counted; written to its status file.
#[derive(Debug, Clone, Default, Serialize)]
pub struct SimStatus {
    pub role: &'static str,
    pub lockstep: bool,
    pub link: String,
    pub steps: u64,
    pub sim_time_s: f64,
    /// The simulated time at which the transmitter's script's time 0 lies.
    pub script_start_s: f64,
    pub armed: bool,
    pub offboard_lost: bool,
    pub offboard_loss_events: u64,
    pub commands_received: u64,
    pub commands_ignored: u64,
    pub lockstep_waits_timed_out: u64,
    pub lockstep_wait_us_max: u64,
    pub frames_sent: u64,
    pub frames_dropped_uart: u64,
    pub send_errors: u64,
    pub deadline_misses: u64,
    /// The longest wall-clock gap between two steps, ms, and the simulated
    /// time it ended at: in real time a descheduled sim (a stalled link is
    /// told from a lost one); in lockstep it includes the wait for commands.
    pub longest_step_gap_ms: f64,
    pub longest_step_gap_at_s: f64,
    pub link_faults_injected: u64,
    pub truth_log_lost_rows: u64,
    pub parser: flight_link::frame::ParserStats,
    pub imu_interval_us: u64,
    /// HIGHRES_IMU's stream interval now (the sensor's times the decimation
    /// SET_MESSAGE_INTERVAL set; the default after boot or a replug; 0: off).
    pub imu_stream_interval_us: u64,
    /// Autopilot time (µs) of simulation time 0.
    pub clock_base_us: u64,
    /// Time from an IMU sample's send to the arrival of its command (link-inclusive), µs.
    pub command_latency_us_max: u64,
    /// RC_CHANNELS_OVERRIDE refused for a system id other than SYSID_MYGCS.
    pub overrides_refused_sysid: u64,
    pub unplugs: u64,
    pub statustext: Vec<String>,
    /// PX4 main mode (custom_mode bits 16–23) and mode changes refused.
    pub px4_main_mode: u8,
    pub mode_changes_refused: u64,
    /// SET_ACTUATOR_CONTROL_TARGET dropped by a `px4_v1_14` autopilot.
    pub actuator_targets_dropped: u64,
    pub arm_commands: u64,
    /// UDP: the stream's peer changed this often (a learning policy).
    pub udp_peer_changes: u64,
}
