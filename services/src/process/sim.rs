//! The simulated Pixhawk process: the Chapter 3 vehicle ([`crate::sim`])
//! behind a MAVLink 2 endpoint that behaves like PX4 towards a companion
//! computer, over a pseudo-terminal (the real serial code path) or UDP.
//!
//! Streams HIGHRES_IMU at the IMU rate, RC_CHANNELS and SERVO_OUTPUT_RAW at
//! 50 Hz, HEARTBEAT at 1 Hz, STATUSTEXT for events; accepts motor commands as
//! SET_ACTUATOR_CONTROL_TARGET or RC_CHANNELS_OVERRIDE (`actuator.backend`),
//! COMMAND_LONG (SET_MESSAGE_INTERVAL, COMPONENT_ARM_DISARM) and TIMESYNC;
//! runs PX4's offboard-loss failsafe (COM_OF_LOSS_T → land or terminate).
//!
//! Real time (default): steps on absolute 1 kHz deadlines. Lockstep: after
//! sending IMU sample k it waits for the motor command that carries sample
//! k's `time_usec` before stepping, so a run is deterministic.
//!
//! Faults: the `[sim]` sensor/motor faults, plus link faults and run-time
//! injection through a UNIX datagram control socket (JSON, see [`SimControl`]):
//! among them a USB unplug (the pty disappears, and reappears behind the
//! stable `--device-link` symlink, like /dev/serial/by-id/…), outputs that
//! differ from the commands (for the read-back), and a calibration turntable.
//!
//! Like PX4, HIGHRES_IMU starts at `autopilot.imu_default_rate_hz` until the
//! companion asks for more; like ArduPilot, RC_CHANNELS_OVERRIDE counts only
//! from the system id `autopilot.gcs_system_id` (SYSID_MYGCS).
//!
//! `autopilot.firmware = "px4_v1_14"` plays PX4 v1.14+: SET_ACTUATOR_CONTROL_TARGET
//! is dropped without an answer (PX4 has no handler for it any more), the
//! vehicle starts in MANUAL and flies the companion's setpoints only in
//! OFFBOARD (MAV_CMD_DO_SET_MODE, accepted only while setpoints
//! stream, as PX4 requires), and SET_ATTITUDE_TARGET body rates go through a
//! PX4-like rate controller ([`crate::sim::px4_rate`]); armed in another mode
//! the outputs stay at PWM_MIN (this simulator has no manual flight mode).
//! Arming: the transmitter's switch (edges, as RC_MAP_ARM_SW;
//! `autopilot.rc_arm_switch`) and MAV_CMD_COMPONENT_ARM_DISARM, each ACKed.

use std::io::Write;
use std::os::unix::net::UnixDatagram;
use std::path::PathBuf;
use std::time::Duration;

use clap::Args;
use ipc_types::{truth_flags, TopicPublisher, TruthSample, LAYOUT_VERSION};
use mavlink::dialects::common::{MavCmd, MavMessage, MavResult, MavSeverity};
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use super::common::{log, ProcessArgs, StatusFile};
use crate::config::{
    AutopilotFirmware, Config, OffboardLossAction, OutputBackend, SimTransport, UdpPeer,
};
use crate::error::CliError;
use crate::link::frame::{FrameEncoder, FrameParser};
use crate::link::messages::{self, fields, ids, ImuFields};
use crate::link::pacing::UartPacer;
use crate::link::pty::Pty;
use crate::link::{read_fd, wait_readable};
use crate::runtime::{self, monotonic_ns};
use crate::sim::px4_rate::{Px4RateController, RateSetpoint};
use crate::sim::{FaultKind, Simulator};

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

/// Run-time commands on the control socket, one JSON object per datagram,
/// e.g. `{"cmd":"link_outage","duration_ms":200}`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "cmd", rename_all = "snake_case", deny_unknown_fields)]
pub enum SimControl {
    /// A sensor or motor fault from now on.
    Fault {
        effect: FaultKind,
        duration_s: f64,
    },
    ClearFaults,
    /// Nothing sent, everything received ignored, for this long.
    LinkOutage {
        duration_ms: f64,
    },
    /// Each outgoing frame has one random byte changed with this probability.
    Corrupt {
        probability: f64,
        duration_ms: f64,
    },
    /// Each outgoing frame is cut short with this probability.
    Truncate {
        probability: f64,
        duration_ms: f64,
    },
    /// Random bytes on the link now.
    Garbage {
        bytes: usize,
    },
    /// The IMU stream collapses (a starved link): for `duration_ms`,
    /// HIGHRES_IMU goes out only `burst` samples in a row at the end of
    /// every `period_ms`; RC and everything else as usual.
    ImuStarve {
        duration_ms: f64,
        period_ms: f64,
        burst: u32,
    },
    /// No HEARTBEAT goes out for `duration_ms`; every other stream as usual
    /// (a lossy link that happens to drop the 1 Hz frames).
    HeartbeatLoss {
        duration_ms: f64,
    },
    /// The USB cable pulled: the pty closes (the companion's device reads
    /// hang-up, its path disappears) and a new one appears after
    /// `duration_ms` behind `--device-link`, with the streams at their defaults.
    Unplug {
        duration_ms: f64,
    },
    /// The autopilot's output `motor` (1–4, 0: all) is off the command by
    /// `offset_us` while armed (a wrong mixer or output mapping).
    OutputFault {
        motor: u8,
        offset_us: i32,
        duration_ms: f64,
    },
    /// A calibration turntable turns the grounded, disarmed vehicle
    /// (`crate::sim::Turntable`).
    Turntable {
        pitch_rate_deg_s: f64,
        roll_rate_deg_s: f64,
        duration_s: f64,
    },
    /// End the simulation (as if the script had ended).
    Stop,
}

/// What the sim counted; written to its status file.
#[derive(Debug, Clone, Default, Serialize)]
pub struct SimStatus {
    pub role: &'static str,
    pub lockstep: bool,
    pub link: String,
    pub steps: u64,
    pub sim_time_s: f64,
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
    pub parser: crate::link::frame::ParserStats,
    pub imu_interval_us: u64,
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

enum Port {
    Pty(Pty),
    /// A device opened by path (`--device`).
    Device(crate::link::Link),
    /// The pty is gone (an `unplug` in progress).
    Unplugged,
    Udp {
        socket: std::net::UdpSocket,
        /// Where the streams go (None: no peer heard yet).
        remote: Option<std::net::SocketAddr>,
        policy: UdpPeer,
        /// Peer changes (a learning policy following a new sender).
        peer_changes: u64,
    },
}

impl Port {
    fn fd(&self) -> i32 {
        use std::os::fd::AsRawFd;
        match self {
            Port::Pty(p) => p.master_fd(),
            Port::Device(l) => l.fd(),
            // poll ignores a negative descriptor: waits just time out.
            Port::Unplugged => -1,
            Port::Udp { socket, .. } => socket.as_raw_fd(),
        }
    }
    fn write(&self, frame: &[u8]) -> std::io::Result<()> {
        match self {
            Port::Pty(p) => p.write(frame).map(|_| ()),
            Port::Device(l) => crate::link::write_fd(l.fd(), frame).map(|_| ()),
            Port::Unplugged => Err(std::io::Error::from(std::io::ErrorKind::NotConnected)),
            Port::Udp {
                socket,
                remote: Some(remote),
                ..
            } => socket.send_to(frame, remote).map(|_| ()),
            Port::Udp { remote: None, .. } => {
                Err(std::io::Error::from(std::io::ErrorKind::NotConnected))
            }
        }
    }
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        match self {
            Port::Unplugged => Ok(0),
            Port::Pty(_) | Port::Device(_) => match read_fd(self.fd(), buf) {
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => Ok(0),
                // A pty whose every slave closed reads EIO: nobody is connected.
                Err(e) if e.raw_os_error() == Some(libc::EIO) => Ok(0),
                r => r,
            },
            Port::Udp {
                socket,
                remote,
                policy,
                peer_changes,
            } => match socket.recv_from(buf) {
                Ok((n, from)) => {
                    let follow = match policy {
                        UdpPeer::Fixed => false,
                        UdpPeer::LastSender => true,
                        UdpPeer::FirstSender => remote.is_none(),
                    };
                    if follow && *remote != Some(from) {
                        *remote = Some(from);
                        *peer_changes += 1;
                    }
                    Ok(n)
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => Ok(0),
                Err(e) => Err(e),
            },
        }
    }
}

/// A link fault active until `until_ns`.
#[derive(Default)]
struct LinkFaults {
    outage_until_ns: u64,
    corrupt: (f64, u64),
    truncate: (f64, u64),
    /// `ImuStarve`: (from, until, period, burst) ns.
    imu_starve: Option<(u64, u64, u64, u64)>,
    heartbeat_loss_until_ns: u64,
}

impl LinkFaults {
    /// Whether an IMU sample due now is starved away.
    fn imu_starved(&self, now_ns: u64) -> bool {
        match self.imu_starve {
            // the burst ends each period: starved from the first instant
            Some((from, until, period, burst)) if (from..until).contains(&now_ns) => {
                (now_ns - from) % period.max(1) < period.saturating_sub(burst)
            }
            _ => false,
        }
    }
}

/// The endpoint: everything but the physics.
struct Endpoint {
    port: Port,
    pacer: Option<UartPacer>,
    encoder: FrameEncoder,
    parser: FrameParser,
    faults: LinkFaults,
    rng: rand::rngs::StdRng,
    status: SimStatus,
    backend: OutputBackend,
    pwm_min: u16,
    pwm_max: u16,
    /// Latest motor command and when it arrived.
    pwm_cmd: [u16; 4],
    last_cmd_ns: Option<u64>,
    last_cmd_sim_us: Option<u64>,
    /// `time_usec` of the most recent SET_ACTUATOR_CONTROL_TARGET.
    last_cmd_time_usec: u64,
    /// Any command since the last lockstep step (RC override carries no time).
    cmd_since_step: bool,
    /// The autopilot's arm state (switch edges and commands set it).
    ap_armed: bool,
    /// Last position of the transmitter's arm switch (edges arm/disarm).
    arm_switch_prev: Option<bool>,
    firmware: AutopilotFirmware,
    /// PX4 main mode.
    mode: u8,
    /// The latest SET_ATTITUDE_TARGET (rates, thrust).
    rate_sp: RateSetpoint,
    imu_decimation: u32,
    rc_period_us: u64,
    servo_period_us: u64,
    companion_seen: bool,
    lockstep: bool,
    /// Simulation time, ns (the lockstep UART budget runs on it).
    sim_now_ns: u64,
    /// The sensor rate's period and the default stream's decimation.
    imu_default_decimation: u32,
    /// A SET_MESSAGE_INTERVAL for HIGHRES_IMU arrived.
    imu_interval_requested: bool,
    /// SYSID_MYGCS (RC override only from this system id).
    gcs_system_id: u8,
    /// `OutputFault`: (motor, offset, until ns).
    output_fault: Option<(u8, i32, u64)>,
    /// `Unplug`: replug at this time, behind this symlink.
    replug_at_ns: Option<u64>,
    device_link: Option<PathBuf>,
    rc_default_period_us: u64,
    servo_default_period_us: u64,
}

impl Endpoint {
    fn send(&mut self, msg: &MavMessage, now_ns: u64) {
        if now_ns < self.faults.outage_until_ns {
            return;
        }
        let frame = self.encoder.encode(msg);
        let mut buf = [0u8; crate::link::frame::MAX_FRAME_LEN];
        let mut len = frame.len();
        buf[..len].copy_from_slice(frame);
        if now_ns < self.faults.corrupt.1 && self.rng.random_bool(self.faults.corrupt.0) {
            let i = self.rng.random_range(0..len);
            buf[i] ^= self.rng.random_range(1..=255u8);
        }
        if now_ns < self.faults.truncate.1 && self.rng.random_bool(self.faults.truncate.0) {
            len = self.rng.random_range(1..len);
        }
        match &mut self.pacer {
            // Lockstep: the UART's byte budget is kept on simulated time, but
            // frames leave at once (the sim is waiting for the answer).
            Some(p) if self.lockstep => {
                if p.push(&buf[..len], self.sim_now_ns) {
                    p.release(u64::MAX, |_| {});
                    self.write_now(&buf[..len]);
                } else {
                    self.status.frames_dropped_uart += 1;
                }
            }
            Some(p) => {
                if !p.push(&buf[..len], now_ns) {
                    self.status.frames_dropped_uart += 1;
                }
            }
            None => self.write_now(&buf[..len]),
        }
    }

    fn write_now(&mut self, frame: &[u8]) {
        match self.port.write(frame) {
            Ok(()) => self.status.frames_sent += 1,
            // Nobody reading (buffer full) is what a UART does too: dropped.
            Err(_) => self.status.send_errors += 1,
        }
    }

    fn release(&mut self, now_ns: u64) {
        if let Some(mut p) = self.pacer.take() {
            p.release(now_ns, |f| self.write_now(f));
            self.pacer = Some(p);
        }
    }

    fn statustext(&mut self, severity: MavSeverity, text: &str, now_ns: u64) {
        log("sim", text);
        self.status.statustext.push(text.to_string());
        self.send(&messages::statustext(severity, text), now_ns);
    }

    /// Reads and handles everything pending on the link (one read unless
    /// it filled the buffer).
    fn receive(&mut self, now_ns: u64, sim_time_us: u64) {
        let mut buf = [0u8; 4096];
        loop {
            let n = match self.port.read(&mut buf) {
                Ok(0) | Err(_) => return,
                Ok(n) => n,
            };
            let more = n == buf.len();
            if now_ns < self.faults.outage_until_ns {
                continue;
            }
            let mut parser = core::mem::take(&mut self.parser);
            let mut replies: [Option<MavMessage>; 4] = Default::default();
            let mut nreplies = 0;
            parser.push(&buf[..n], |h, msg| {
                if let Some(r) = self.handle(h.system_id, msg, now_ns, sim_time_us) {
                    if nreplies < replies.len() {
                        replies[nreplies] = Some(r);
                        nreplies += 1;
                    }
                }
            });
            self.parser = parser;
            self.status.parser = self.parser.stats();
            for r in replies.iter().take(nreplies).flatten() {
                self.send(r, now_ns);
            }
            if !more {
                return;
            }
        }
    }

    fn handle(
        &mut self,
        sender_system_id: u8,
        msg: MavMessage,
        now_ns: u64,
        sim_time_us: u64,
    ) -> Option<MavMessage> {
        match msg {
            MavMessage::SET_ACTUATOR_CONTROL_TARGET(_)
                if self.firmware == AutopilotFirmware::Px4V1_14 =>
            {
                // PX4 v1.14 removed the handler: the message is dropped, no ACK, no text.
                if self.status.actuator_targets_dropped == 0 {
                    log(
                        "sim",
                        "SET_ACTUATOR_CONTROL_TARGET dropped: PX4 v1.14 has no handler for it",
                    );
                }
                self.status.actuator_targets_dropped += 1;
                self.status.commands_ignored += 1;
                None
            }
            MavMessage::SET_ATTITUDE_TARGET(d) => {
                let rates_only = d
                    .type_mask
                    .contains(mavlink::dialects::common::AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE);
                if self.backend != OutputBackend::Px4Rates || !rates_only {
                    self.status.commands_ignored += 1;
                    return None;
                }
                self.rate_sp = RateSetpoint {
                    rate_rad_s: [d.body_roll_rate, d.body_pitch_rate, d.body_yaw_rate]
                        .map(f64::from),
                    thrust: f64::from(d.thrust),
                };
                self.note_command(now_ns, sim_time_us);
                None
            }
            MavMessage::SET_ACTUATOR_CONTROL_TARGET(d) => {
                if self.backend != OutputBackend::Px4ActuatorTarget
                    || d.group_mlx != messages::ACTUATOR_GROUP
                {
                    self.status.commands_ignored += 1;
                    return None;
                }
                for (p, c) in self.pwm_cmd.iter_mut().zip(d.controls) {
                    *p = messages::control_to_pwm(c, self.pwm_min, self.pwm_max);
                }
                self.last_cmd_time_usec = d.time_usec;
                self.note_command(now_ns, sim_time_us);
                None
            }
            MavMessage::RC_CHANNELS_OVERRIDE(d) => {
                if self.backend != OutputBackend::ArdupilotRcOverride {
                    self.status.commands_ignored += 1;
                    return None;
                }
                if sender_system_id != self.gcs_system_id {
                    // ArduPilot ignores overrides from anyone but its GCS, silently.
                    if self.status.overrides_refused_sysid == 0 {
                        log(
                            "sim",
                            &format!(
                                "RC_CHANNELS_OVERRIDE from system {sender_system_id} ignored: SYSID_MYGCS is {}",
                                self.gcs_system_id
                            ),
                        );
                    }
                    self.status.overrides_refused_sysid += 1;
                    self.status.commands_ignored += 1;
                    return None;
                }
                // SERVO1..4_FUNCTION = RCIN9..RCIN12 (messages::rc_channels_override).
                for (p, v) in self.pwm_cmd.iter_mut().zip([
                    d.chan9_raw,
                    d.chan10_raw,
                    d.chan11_raw,
                    d.chan12_raw,
                ]) {
                    // 0 = release, 65535 = ignore (ArduPilot): keep the previous value.
                    if v != 0 && v != u16::MAX {
                        *p = v;
                    }
                }
                self.note_command(now_ns, sim_time_us);
                None
            }
            MavMessage::COMMAND_LONG(c) => {
                let result = match c.command {
                    MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                        self.set_interval(c.param1 as u32, c.param2)
                    }
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                        self.status.arm_commands += 1;
                        self.ap_armed = c.param1 >= 0.5;
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    MavCmd::MAV_CMD_DO_SET_MODE => {
                        // param2: PX4 main mode (custom mode enabled in param1)
                        self.set_mode(
                            c.param2.round().clamp(0.0, 255.0) as u8,
                            sim_time_us,
                            now_ns,
                        )
                    }
                    _ => MavResult::MAV_RESULT_UNSUPPORTED,
                };
                Some(messages::command_ack(c.command, result, 0, 0))
            }
            MavMessage::TIMESYNC(t) => {
                // A request (tc1 = 0) is answered with our clock, PX4-style (ns).
                // On the clock of HIGHRES_IMU.time_usec (boot time + simulation time).
                let now_us = self.status.clock_base_us + sim_time_us;
                (t.tc1 == 0).then(|| messages::timesync(now_us as i64 * 1000, t.ts1))
            }
            MavMessage::HEARTBEAT(_) => {
                self.companion_seen = true;
                None
            }
            _ => None,
        }
    }

    /// A mode change (PX4 main mode). OFFBOARD needs setpoints that arrived
    /// within the last 0.5 s, as PX4 requires.
    fn set_mode(&mut self, main: u8, sim_time_us: u64, now_ns: u64) -> MavResult {
        use messages::px4_mode;
        if !(1..=8).contains(&main) {
            return MavResult::MAV_RESULT_DENIED;
        }
        if main == px4_mode::OFFBOARD {
            let fresh = self
                .last_cmd_sim_us
                .is_some_and(|t| sim_time_us.saturating_sub(t) <= 500_000);
            if !fresh {
                self.status.mode_changes_refused += 1;
                self.statustext(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Switching to Offboard rejected: no offboard signal",
                    now_ns,
                );
                return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
            }
        }
        if main != self.mode {
            self.mode = main;
            self.status.px4_main_mode = main;
            let text = if main == px4_mode::OFFBOARD {
                "Mode: Offboard"
            } else {
                "Mode changed"
            };
            self.statustext(MavSeverity::MAV_SEVERITY_INFO, text, now_ns);
        }
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// HEARTBEAT as the configured autopilot sends it (PX4, or ArduPilot for
    /// the RC-override backend).
    fn heartbeat(&self, armed: bool) -> MavMessage {
        let mut hb = messages::heartbeat_px4(armed, self.mode);
        if let (MavMessage::HEARTBEAT(d), OutputBackend::ArdupilotRcOverride) =
            (&mut hb, self.backend)
        {
            d.autopilot = mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA;
            d.custom_mode = 0;
        }
        hb
    }

    /// The outputs for the latest command, with an `OutputFault` applied.
    fn faulty_outputs(&mut self, now_ns: u64) -> [u16; 4] {
        let mut out = self.pwm_cmd;
        match self.output_fault {
            Some((motor, offset, until)) if now_ns < until => {
                for (i, p) in out.iter_mut().enumerate() {
                    if motor == 0 || usize::from(motor) == i + 1 {
                        *p = (*p as i32 + offset).clamp(800, 2200) as u16;
                    }
                }
            }
            Some(_) => self.output_fault = None,
            None => {}
        }
        out
    }

    /// `Unplug`: the pty goes away (every slave reads hang-up) and the
    /// stable symlink with it.
    fn unplug(&mut self, duration_ms: f64, now_ns: u64) {
        if !matches!(self.port, Port::Pty(_)) {
            log("sim", "control socket: unplug needs the pty transport");
            return;
        }
        self.port = Port::Unplugged;
        if let Some(link) = &self.device_link {
            let _ = std::fs::remove_file(link);
        }
        self.status.unplugs += 1;
        self.replug_at_ns = Some(now_ns + (duration_ms.max(0.0) * 1e6) as u64);
        log("sim", &format!("unplugged for {duration_ms} ms"));
    }

    /// Plugs back in when due: a new pty behind the symlink, streams at
    /// their defaults (a USB MAVLink instance restarts).
    fn replug_if_due(&mut self, now_ns: u64) {
        if self.replug_at_ns.is_none_or(|t| now_ns < t) {
            return;
        }
        self.replug_at_ns = None;
        match Pty::open() {
            Ok(pty) => {
                if let Some(link) = &self.device_link {
                    if let Err(e) = point_device_link(link, pty.path()) {
                        log("sim", &format!("replug: {}: {e}", link.display()));
                    }
                }
                log(
                    "sim",
                    &format!("plugged in again as {}", pty.path().display()),
                );
                self.port = Port::Pty(pty);
                self.parser.reset();
                self.imu_decimation = self.imu_default_decimation;
                self.rc_period_us = self.rc_default_period_us;
                self.servo_period_us = self.servo_default_period_us;
                self.companion_seen = false;
            }
            Err(e) => {
                log(
                    "sim",
                    &format!("replug: cannot open a pseudo-terminal: {e}"),
                );
                self.replug_at_ns = Some(now_ns + 100_000_000);
            }
        }
    }

    fn note_command(&mut self, now_ns: u64, sim_time_us: u64) {
        self.status.commands_received += 1;
        self.last_cmd_ns = Some(now_ns);
        self.last_cmd_sim_us = Some(sim_time_us);
        self.cmd_since_step = true;
    }

    fn set_interval(&mut self, id: u32, interval_us: f32) -> MavResult {
        // interval 0 = default rate, −1 = off (MAVLink).
        let period_us = |default_us: u64| -> Option<u64> {
            if interval_us < -0.5 {
                Some(u64::MAX)
            } else if interval_us.abs() < 0.5 {
                Some(default_us)
            } else if interval_us.is_finite() && interval_us >= 100.0 {
                Some(interval_us as u64)
            } else {
                None
            }
        };
        match id {
            ids::HIGHRES_IMU => {
                match period_us(self.status.imu_interval_us * self.imu_default_decimation as u64) {
                    Some(u64::MAX) => {
                        self.imu_interval_requested = true;
                        self.imu_decimation = 0;
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    Some(p) => {
                        // Like PX4, the stream runs at the sensor rate at most.
                        self.imu_interval_requested = true;
                        self.imu_decimation =
                            ((p as f64 / self.status.imu_interval_us as f64).round() as u32).max(1);
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    None => MavResult::MAV_RESULT_DENIED,
                }
            }
            ids::RC_CHANNELS => match period_us(self.rc_default_period_us) {
                Some(p) => {
                    self.rc_period_us = p;
                    MavResult::MAV_RESULT_ACCEPTED
                }
                None => MavResult::MAV_RESULT_DENIED,
            },
            ids::SERVO_OUTPUT_RAW => match period_us(self.servo_default_period_us) {
                Some(p) => {
                    self.servo_period_us = p;
                    MavResult::MAV_RESULT_ACCEPTED
                }
                None => MavResult::MAV_RESULT_DENIED,
            },
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }
}

fn truth_sample(
    sim: &Simulator,
    time_usec: u64,
    imu_seq: u64,
    armed: bool,
    lost: bool,
) -> TruthSample {
    let t = sim.truth();
    let mut flags = 0;
    if t.on_ground {
        flags |= truth_flags::ON_GROUND;
    }
    if armed {
        flags |= truth_flags::ARMED;
    }
    if lost {
        flags |= truth_flags::OFFBOARD_LOST;
    }
    TruthSample {
        layout_version: LAYOUT_VERSION,
        flags,
        imu_seq,
        sim_time_us: time_usec,
        publish_ns: monotonic_ns(),
        q: t.attitude.to_array(),
        rate_rad_s: t.omega_rad_s.into(),
        euler_rad: t.euler_rad,
        position_m: t.position_ned_m.into(),
        velocity_m_s: t.velocity_ned_m_s.into(),
        motor_rad_s: t.motor_rad_s,
        gyro_bias_rad_s: t.gyro_bias_rad_s.into(),
    }
}

/// The ground-truth CSV. A write error (disk full) stops logging, is counted
/// and reported; the simulation goes on.
struct TruthLog {
    out: Option<std::io::BufWriter<std::fs::File>>,
    /// The row being formatted (reused: no allocation per step).
    line: String,
    /// Rows in the writer's buffer, not on the file yet: lost as well when
    /// the flush that would write them fails.
    pending: u64,
    lost: u64,
}

impl TruthLog {
    fn open(path: Option<&PathBuf>) -> Result<Self, CliError> {
        let out = match path {
            None => None,
            Some(p) => {
                let f = std::fs::File::create(p)
                    .map_err(|e| CliError::context(format!("truth log {}", p.display()), e))?;
                let mut w = std::io::BufWriter::with_capacity(1 << 16, f);
                let _ = writeln!(
                    w,
                    "t_s,sensor_time_us,qw,qx,qy,qz,roll_deg,pitch_deg,yaw_deg,p_n,p_e,p_d,v_n,v_e,v_d,\
                     wx,wy,wz,motor1,motor2,motor3,motor4,pwm1,pwm2,pwm3,pwm4,on_ground,armed,offboard_lost"
                );
                Some(w)
            }
        };
        Ok(Self {
            out,
            line: String::with_capacity(512),
            pending: 0,
            lost: 0,
        })
    }

    fn row(&mut self, sim: &Simulator, time_usec: u64, pwm: &[u16; 4], armed: bool, lost: bool) {
        let Some(w) = &mut self.out else {
            if self.lost > 0 {
                self.lost += 1;
            }
            return;
        };
        let t = sim.truth();
        let q = t.attitude;
        let e = t.euler_rad.map(f64::to_degrees);
        self.line.clear();
        let _ = std::fmt::Write::write_fmt(&mut self.line, format_args!(
            "{:.6},{},{:.7},{:.7},{:.7},{:.7},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.5},{:.5},{:.5},{:.2},{:.2},{:.2},{:.2},{},{},{},{},{},{},{}",
            sim.time_s(),
            time_usec,
            q.eta,
            q.q.x,
            q.q.y,
            q.q.z,
            e[0],
            e[1],
            e[2],
            t.position_ned_m.x,
            t.position_ned_m.y,
            t.position_ned_m.z,
            t.velocity_ned_m_s.x,
            t.velocity_ned_m_s.y,
            t.velocity_ned_m_s.z,
            t.omega_rad_s.x,
            t.omega_rad_s.y,
            t.omega_rad_s.z,
            t.motor_rad_s[0],
            t.motor_rad_s[1],
            t.motor_rad_s[2],
            t.motor_rad_s[3],
            pwm[0],
            pwm[1],
            pwm[2],
            pwm[3],
            t.on_ground as u8,
            armed as u8,
            lost as u8
        ));
        self.line.push('\n');
        // One write per row: a row is either whole in the buffer or lost.
        let flushes = w.buffer().len() + self.line.len() > w.capacity();
        match w.write_all(self.line.as_bytes()) {
            Ok(()) => self.pending = if flushes { 1 } else { self.pending + 1 },
            Err(_) => {
                log(
                    "sim",
                    "truth log write failed (disk full?): logging stopped, flight goes on",
                );
                self.out = None;
                // this row and every buffered one the failed flush did not write
                self.lost = self.pending + 1;
                self.pending = 0;
            }
        }
    }

    fn finish(&mut self) {
        if let Some(w) = &mut self.out {
            if w.flush().is_err() {
                log("sim", "truth log: the last rows could not be written");
                self.lost += self.pending;
            }
            self.pending = 0;
        }
    }
}

static GO: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

extern "C" fn on_go(_: libc::c_int) {
    GO.store(true, std::sync::atomic::Ordering::SeqCst);
}

/// The autopilot's own land failsafe: level attitude on the true state (as
/// PX4's own estimator would provide), descending at a fixed rate.
struct LandFailsafe {
    controller: crate::control::AttitudeController,
    mixer: crate::control::Mixer,
    pwm: crate::control::PwmMap,
    weight_n: f64,
    descent_m_s: f64,
}

impl LandFailsafe {
    fn new(c: &Config) -> Self {
        let vehicle = crate::model::Vehicle::from_config(&c.vehicle);
        Self {
            controller: crate::control::AttitudeController::new(
                crate::config::ControllerKind::Pd,
                &c.controller,
            ),
            mixer: crate::control::Mixer::new(&vehicle, &c.mixer),
            pwm: crate::control::PwmMap::new(&c.pwm, &vehicle),
            weight_n: vehicle.weight_n(),
            descent_m_s: c.autopilot.land_descent_m_s,
        }
    }

    fn command(&mut self, sim: &Simulator, dt: f64) -> [u16; 4] {
        let t = sim.truth();
        let q_d = crate::math::Quat::from_euler(0.0, 0.0, t.euler_rad[2]);
        let out = self.controller.step(&crate::control::ControlInput {
            q_hat: t.attitude,
            rate_rad_s: t.omega_rad_s,
            q_desired: q_d,
            dt_s: dt,
            integrate: false,
            output_saturated_last_cycle: false,
        });
        // NED: descending is +v_d; the collective trims the vertical speed.
        let err = self.descent_m_s - t.velocity_ned_m_s.z;
        let tilt = t.attitude.to_rotation()[(2, 2)].max(0.5);
        let thrust = (self.weight_n * (1.0 - 0.5 * err) / tilt)
            .clamp(0.3 * self.weight_n, 1.3 * self.weight_n);
        let mix = self.mixer.mix(&out.torque_nm, thrust, true);
        self.pwm.to_pwm(&mix.motor_rad_s, true)
    }
}

pub fn run(args: &SimArgs) -> Result<(), CliError> {
    let config = args.common.load_config()?;
    runtime::signals::install();
    // SAFETY: installs a handler that only stores to an atomic.
    unsafe {
        let mut sa: libc::sigaction = core::mem::zeroed();
        sa.sa_sigaction = on_go as *const () as usize;
        libc::sigemptyset(&mut sa.sa_mask);
        libc::sigaction(libc::SIGUSR1, &sa, core::ptr::null_mut());
    }
    let applied = runtime::rt::apply(&config.processes.sim);
    for w in &applied.warnings {
        log("sim", w);
    }
    let instance = config.instance();
    let (node, _) = runtime::node::create(&format!("sim-{}", std::process::id()))
        .map_err(|e| CliError::runtime(e))?;
    let truth_pub =
        TopicPublisher::<TruthSample>::open(&node, &instance).map_err(|e| CliError::runtime(e))?;
    let mut sim = Simulator::new(&config).map_err(|e| CliError::runtime(e))?;
    let mut land = LandFailsafe::new(&config);

    let ap = &config.autopilot;
    let (port, url, command_url) = match (&args.device, ap.transport) {
        (Some(dev), _) => {
            let baud = if ap.uart_baud == 0 {
                921_600
            } else {
                ap.uart_baud
            };
            let url = crate::link::LinkUrl::Serial {
                device: dev.clone(),
                baud,
            };
            let link = crate::link::Link::open(&url)
                .map_err(|e| CliError::Usage(format!("--device: {e}")))?;
            (
                Port::Device(link),
                format!("serial:<the other end of {}>:{baud}", dev.display()),
                String::new(),
            )
        }
        (None, SimTransport::Pty) => {
            let pty =
                Pty::open().map_err(|e| CliError::context("cannot open a pseudo-terminal", e))?;
            let baud = if ap.uart_baud == 0 {
                921_600
            } else {
                ap.uart_baud
            };
            let path = match &args.device_link {
                Some(link) => {
                    point_device_link(link, pty.path()).map_err(|e| {
                        CliError::context(format!("--device-link {}", link.display()), e)
                    })?;
                    link.clone()
                }
                None => pty.path().to_path_buf(),
            };
            let url = format!("serial:{}:{baud}", path.display());
            (Port::Pty(pty), url, String::new())
        }
        (None, SimTransport::Udp) => {
            let socket = std::net::UdpSocket::bind(&ap.udp_bind)
                .map_err(|e| CliError::context(format!("autopilot.udp_bind {}", ap.udp_bind), e))?;
            socket
                .set_nonblocking(true)
                .map_err(|e| CliError::runtime(e))?;
            let remote = ap
                .udp_remote
                .parse()
                .map_err(|_| CliError::Usage("autopilot.udp_remote: not an address".into()))?;
            let bound = socket.local_addr().map_err(|e| CliError::runtime(e))?;
            match ap.udp_peer {
                UdpPeer::Fixed => (
                    Port::Udp {
                        socket,
                        remote: Some(remote),
                        policy: UdpPeer::Fixed,
                        peer_changes: 0,
                    },
                    format!("udpin:{}", ap.udp_remote),
                    format!("udpout:{bound}"),
                ),
                // The sim learns its peer: the companion uses one shared
                // address (udp_remote) for every process.
                policy => (
                    Port::Udp {
                        socket,
                        remote: None,
                        policy,
                        peer_changes: 0,
                    },
                    format!("udp:{}:{bound}", ap.udp_remote),
                    String::new(),
                ),
            }
        }
    };
    log(
        "sim",
        &format!("simulated Pixhawk on {url} (lockstep: {})", args.lockstep),
    );
    if let Some(path) = &args.link_file {
        std::fs::write(path, format!("{url}\n{command_url}\n"))
            .map_err(|e| CliError::context(path.display().to_string(), e))?;
    }
    let control = match &args.control_socket {
        None => None,
        Some(p) => {
            let _ = std::fs::remove_file(p);
            let s =
                UnixDatagram::bind(p).map_err(|e| CliError::context(p.display().to_string(), e))?;
            s.set_nonblocking(true).map_err(|e| CliError::runtime(e))?;
            Some(s)
        }
    };

    let imu_period_us = (1e6 / sim.imu_rate_hz()).round() as u64;
    // PX4-like: HIGHRES_IMU starts slow; the companion asks for the rate it needs.
    let imu_default_decimation =
        ((sim.imu_rate_hz() / ap.imu_default_rate_hz).round() as u32).max(1);
    let mut ep = Endpoint {
        port,
        pacer: (ap.uart_baud > 0)
            .then(|| UartPacer::new(ap.uart_baud, ap.tx_buffer_bytes as usize)),
        encoder: FrameEncoder::new(ap.system_id, ap.component_id),
        parser: FrameParser::new(),
        faults: LinkFaults::default(),
        rng: rand::rngs::StdRng::seed_from_u64(config.sim.seed ^ 0x6c696e6b),
        status: SimStatus {
            role: "sim",
            lockstep: args.lockstep,
            link: url.clone(),
            imu_interval_us: imu_period_us,
            ..SimStatus::default()
        },
        backend: config.actuator.backend,
        pwm_min: config.pwm.min_us,
        pwm_max: config.pwm.max_us,
        pwm_cmd: [config.pwm.disarmed_us; 4],
        last_cmd_ns: None,
        last_cmd_sim_us: None,
        last_cmd_time_usec: 0,
        cmd_since_step: false,
        ap_armed: false,
        arm_switch_prev: None,
        firmware: ap.firmware,
        mode: match ap.firmware {
            AutopilotFirmware::Px4V1_13 => messages::px4_mode::OFFBOARD,
            AutopilotFirmware::Px4V1_14 => messages::px4_mode::MANUAL,
        },
        rate_sp: RateSetpoint::default(),
        imu_decimation: imu_default_decimation,
        rc_period_us: (1e6 / ap.rc_rate_hz) as u64,
        servo_period_us: (1e6 / ap.servo_output_rate_hz) as u64,
        companion_seen: false,
        lockstep: args.lockstep,
        sim_now_ns: 0,
        imu_default_decimation,
        imu_interval_requested: false,
        gcs_system_id: ap.gcs_system_id,
        output_fault: None,
        replug_at_ns: None,
        device_link: args.device_link.clone(),
        rc_default_period_us: (1e6 / ap.rc_rate_hz) as u64,
        servo_default_period_us: (1e6 / ap.servo_output_rate_hz) as u64,
    };
    let mut status_file = StatusFile::new(args.common.status_file.as_deref());
    let mut truth_log = TruthLog::open(args.truth_log.as_ref())?;

    if args.start_on_signal {
        // Heartbeats only until the launcher says the pipeline is up.
        let mut next_hb = 0;
        while !GO.load(std::sync::atomic::Ordering::SeqCst) && !runtime::signals::stop_requested() {
            let now = monotonic_ns();
            if now >= next_hb {
                ep.send(&ep.heartbeat(false), now);
                next_hb = now + 1_000_000_000;
            }
            ep.release(now);
            ep.receive(now, 0);
            let _ = wait_readable(ep.port.fd(), Duration::from_millis(5));
        }
    }
    if args.lockstep {
        // The companion asks for the IMU rate right after connecting: wait
        // for it (bounded), so a lockstep run never starts with a few
        // default-rate samples and stays deterministic.
        let until = monotonic_ns() + 2_000_000_000;
        let mut next_hb = 0;
        while !ep.imu_interval_requested
            && monotonic_ns() < until
            && !runtime::signals::stop_requested()
        {
            let now = monotonic_ns();
            if now >= next_hb {
                ep.send(&ep.heartbeat(false), now);
                next_hb = now + 1_000_000_000;
            }
            ep.release(now);
            ep.receive(now, 0);
            let _ = wait_readable(ep.port.fd(), Duration::from_millis(5));
        }
    }

    let end_s = args.duration_s.unwrap_or(sim.script().end_s());
    // Autopilot clock: real time = CLOCK_MONOTONIC (the companion can read
    // link latency off time_usec); lockstep = a virtual boot clock.
    let clock_base_us = if args.lockstep {
        1_000_000
    } else {
        monotonic_ns() / 1000
    };
    ep.status.clock_base_us = clock_base_us;
    let period_ns = imu_period_us * 1000;
    let mut ticker = runtime::ticker::Ticker::new(period_ns);
    let mut seq: u64 = 0;
    let mut offboard_lost = false;
    let mut next_rc_us = 0u64;
    let mut next_servo_us = 0u64;
    let mut next_hb_us = 0u64;
    let mut last_step_ns = monotonic_ns();
    let dt = 1.0 / sim.imu_rate_hz();
    let mut was_armed = false;
    let mut rate_ctl = Px4RateController::new(&config);
    ep.status.px4_main_mode = ep.mode;

    while !runtime::signals::stop_requested() && sim.time_s() < end_s {
        // ---- one step ----
        let now = monotonic_ns();
        let sim_us = sim.time_us();
        ep.sim_now_ns = sim_us * 1000;
        let gap_ms = now.saturating_sub(last_step_ns) as f64 / 1e6;
        if gap_ms > ep.status.longest_step_gap_ms {
            ep.status.longest_step_gap_ms = gap_ms;
            ep.status.longest_step_gap_at_s = sim.time_s();
        }
        // RC_MAP_ARM_SW: the switch's edges arm and disarm (a command can
        // change the state in between).
        let switch = sim.sticks().armed;
        if ap.rc_arm_switch && ep.arm_switch_prev != Some(switch) {
            if ep.arm_switch_prev.is_some() || switch {
                ep.ap_armed = switch;
            }
            ep.arm_switch_prev = Some(switch);
        }
        let armed = ep.ap_armed;
        if armed != was_armed {
            rate_ctl.reset();
            let text = if armed { "Armed" } else { "Disarmed" };
            ep.statustext(MavSeverity::MAV_SEVERITY_INFO, text, now);
            was_armed = armed;
            if armed {
                // A fresh arm clears a previous failsafe, as on PX4.
                offboard_lost = false;
                ep.last_cmd_sim_us = Some(sim_us);
                ep.last_cmd_ns = Some(now);
            }
        }
        // COM_OF_LOSS_T on the autopilot's own clock (simulated time). On
        // CLOCK_MONOTONIC instead, the kill -9 actuator trials landed the
        // vehicle after a 0.2 s outage once in one campaign run (open in
        // issue 16; steps skipped under load make simulated time lag).
        let since_cmd_s = ep
            .last_cmd_sim_us
            .map_or(f64::INFINITY, |t| (sim_us.saturating_sub(t)) as f64 / 1e6);
        if armed && !offboard_lost && since_cmd_s > ap.offboard_loss_timeout_s {
            offboard_lost = true;
            ep.status.offboard_loss_events += 1;
            let what = match ap.offboard_loss_action {
                OffboardLossAction::Land => "Offboard lost: landing",
                OffboardLossAction::Terminate => "Offboard lost: motors terminated",
            };
            ep.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, what, now);
        }
        if offboard_lost && since_cmd_s < ap.offboard_loss_timeout_s && sim.truth().on_ground {
            // Commands back and on the ground: offboard control resumes.
            offboard_lost = false;
            ep.statustext(
                MavSeverity::MAV_SEVERITY_INFO,
                "Offboard control regained",
                now,
            );
        }
        let applied_pwm = if !armed {
            [config.pwm.disarmed_us; 4]
        } else if offboard_lost {
            match ap.offboard_loss_action {
                OffboardLossAction::Terminate => [config.pwm.disarmed_us; 4],
                OffboardLossAction::Land if sim.truth().on_ground => [config.pwm.disarmed_us; 4],
                OffboardLossAction::Land => land.command(&sim, dt),
            }
        } else if ep.firmware == AutopilotFirmware::Px4V1_14
            && ep.mode != messages::px4_mode::OFFBOARD
        {
            // Armed outside OFFBOARD: this simulator has no manual mode.
            [config.pwm.min_us; 4]
        } else if ep.backend == OutputBackend::Px4Rates {
            // The autopilot's own rate loop on its gyro (the true rate: PX4's
            // estimator removes the bias).
            let t = sim.truth();
            let pwm = rate_ctl.step(&ep.rate_sp, &t.omega_rad_s, dt, t.on_ground);
            ep.pwm_cmd = pwm;
            ep.faulty_outputs(now)
        } else {
            ep.faulty_outputs(now)
        };
        sim.set_pwm(applied_pwm, armed);

        let reading = sim.step_to_next_imu();
        let time_usec = clock_base_us + reading.time_us;
        let mut upd = 0u16;
        if reading.accel_fresh {
            upd |= fields::ACCEL;
        }
        if reading.gyro_fresh {
            upd |= fields::GYRO;
        }
        if reading.mag_fresh {
            upd |= fields::MAG;
        }
        upd |= fields::TEMPERATURE;
        let f32x3 = |v: [f64; 3]| v.map(|x| x as f32);
        let imu = ImuFields {
            time_usec,
            accel_m_s2: f32x3(reading.accel_m_s2),
            gyro_rad_s: f32x3(reading.gyro_rad_s),
            mag_gauss: f32x3(reading.mag_gauss),
            temperature_c: reading.temperature_c as f32,
            fields_updated: upd,
        };
        let sent_imu = ep.imu_decimation > 0
            && seq % ep.imu_decimation as u64 == 0
            && !ep.faults.imu_starved(now);
        // HEARTBEAT at 1 Hz of the autopilot's clock: simulated time in
        // lockstep, the wall clock in real time (simulated time lags it when
        // the host skips steps, and a real autopilot's heartbeat does not).
        let hb_clock_us = if args.lockstep { sim_us } else { now / 1000 };
        if hb_clock_us >= next_hb_us {
            if now >= ep.faults.heartbeat_loss_until_ns {
                ep.send(&ep.heartbeat(armed), now);
            }
            next_hb_us = hb_clock_us + 1_000_000;
        }
        if ep.rc_period_us != u64::MAX && sim_us >= next_rc_us {
            let ch = sim.rc_channels();
            let count = config.sim.transmitter.channel_count;
            ep.send(
                &messages::rc_channels((time_usec / 1000) as u32, &ch, count, 200),
                now,
            );
            next_rc_us = sim_us + ep.rc_period_us;
        }
        if sent_imu {
            ep.cmd_since_step = false;
            ep.send(&messages::highres_imu(&imu), now);
        }
        if ep.servo_period_us != u64::MAX && sim_us >= next_servo_us {
            let mut out = [0u16; 8];
            out[..4].copy_from_slice(&applied_pwm);
            ep.send(&messages::servo_output_raw(time_usec as u32, &out), now);
            next_servo_us = sim_us + ep.servo_period_us;
        }
        let _ = truth_pub.publish(&truth_sample(&sim, time_usec, seq, armed, offboard_lost));
        truth_log.row(&sim, time_usec, &applied_pwm, armed, offboard_lost);
        seq += 1;
        ep.status.steps = seq;
        ep.status.sim_time_s = sim.time_s();
        ep.status.armed = armed;
        ep.status.offboard_lost = offboard_lost;
        ep.status.truth_log_lost_rows = truth_log.lost;
        if let Port::Udp { peer_changes, .. } = &ep.port {
            ep.status.udp_peer_changes = *peer_changes;
        }
        status_file.maybe_write(now, &ep.status);
        last_step_ns = now.max(last_step_ns);

        // ---- wait for the next step ----
        if args.lockstep {
            if !sent_imu {
                continue;
            }
            let wait_start = monotonic_ns();
            let limit = wait_start + (ap.lockstep_timeout_ms * 1e6) as u64;
            handle_control(&control, &mut sim, &mut ep, monotonic_ns());
            let mut readable = true;
            loop {
                let now = monotonic_ns();
                ep.release(now);
                if readable {
                    ep.receive(now, sim.time_us());
                }
                let done = match ep.backend {
                    OutputBackend::Px4ActuatorTarget => ep.last_cmd_time_usec >= time_usec,
                    // SET_ATTITUDE_TARGET's time_boot_ms is too coarse to match
                    OutputBackend::ArdupilotRcOverride | OutputBackend::Px4Rates => {
                        ep.cmd_since_step
                    }
                };
                if done {
                    let waited = (now - wait_start) / 1000;
                    ep.status.lockstep_wait_us_max = ep.status.lockstep_wait_us_max.max(waited);
                    ep.status.command_latency_us_max = ep.status.command_latency_us_max.max(waited);
                    break;
                }
                if now >= limit || runtime::signals::stop_requested() {
                    ep.status.lockstep_waits_timed_out += 1;
                    break;
                }
                let next = ep
                    .pacer
                    .as_ref()
                    .and_then(UartPacer::next_release_ns)
                    .unwrap_or(limit)
                    .min(limit);
                readable = wait_readable(
                    ep.port.fd(),
                    Duration::from_nanos(next.saturating_sub(now).max(1)),
                )
                .unwrap_or(true);
            }
        } else {
            // Run-time faults are read once per step: the control socket is
            // not worth a syscall per wake-up.
            handle_control(&control, &mut sim, &mut ep, monotonic_ns());
            let mut readable = true;
            loop {
                let now = monotonic_ns();
                ep.release(now);
                if readable {
                    ep.receive(now, sim.time_us());
                }
                if now >= ticker.next_ns() {
                    break;
                }
                let next = ep
                    .pacer
                    .as_ref()
                    .and_then(UartPacer::next_release_ns)
                    .map_or(ticker.next_ns(), |r| r.min(ticker.next_ns()));
                readable = wait_readable(
                    ep.port.fd(),
                    Duration::from_nanos(next.saturating_sub(now).max(1)),
                )
                .unwrap_or(true);
            }
            let before = ticker.missed;
            ticker.advance(monotonic_ns());
            ep.status.deadline_misses += ticker.missed - before;
        }
    }
    let now = monotonic_ns();
    ep.statustext(MavSeverity::MAV_SEVERITY_INFO, "Simulation finished", now);
    // Let the last frames leave the simulated UART.
    let until = now + 50_000_000;
    while ep
        .pacer
        .as_ref()
        .and_then(UartPacer::next_release_ns)
        .is_some()
        && monotonic_ns() < until
    {
        ep.release(monotonic_ns());
        std::thread::sleep(Duration::from_micros(200));
    }
    truth_log.finish();
    ep.status.truth_log_lost_rows = truth_log.lost;
    status_file.write(monotonic_ns(), &ep.status);
    Ok(())
}

fn handle_control(
    control: &Option<UnixDatagram>,
    sim: &mut Simulator,
    ep: &mut Endpoint,
    now_ns: u64,
) {
    ep.replug_if_due(now_ns);
    let Some(sock) = control else { return };
    let mut buf = [0u8; 2048];
    while let Ok(n) = sock.recv(&mut buf) {
        let cmd: SimControl = match serde_json::from_slice(&buf[..n]) {
            Ok(c) => c,
            Err(e) => {
                log("sim", &format!("control socket: bad command: {e}"));
                continue;
            }
        };
        ep.status.link_faults_injected += 1;
        let ms = |d: f64| now_ns + (d.max(0.0) * 1e6) as u64;
        match cmd {
            SimControl::Fault { effect, duration_s } => {
                if let Err(e) = sim.inject_now(effect, duration_s) {
                    log("sim", &format!("control socket: {e}"));
                }
            }
            SimControl::ClearFaults => sim.clear_faults(),
            SimControl::LinkOutage { duration_ms } => ep.faults.outage_until_ns = ms(duration_ms),
            SimControl::Corrupt {
                probability,
                duration_ms,
            } => ep.faults.corrupt = (probability.clamp(0.0, 1.0), ms(duration_ms)),
            SimControl::Truncate {
                probability,
                duration_ms,
            } => ep.faults.truncate = (probability.clamp(0.0, 1.0), ms(duration_ms)),
            SimControl::HeartbeatLoss { duration_ms } => {
                ep.faults.heartbeat_loss_until_ns = ms(duration_ms)
            }
            SimControl::ImuStarve {
                duration_ms,
                period_ms,
                burst,
            } => {
                let period_ns = (period_ms.max(1.0) * 1e6) as u64;
                let sample_ns = (1e9 / sim.imu_rate_hz()) as u64;
                ep.faults.imu_starve = Some((
                    now_ns,
                    ms(duration_ms),
                    period_ns,
                    u64::from(burst) * sample_ns,
                ));
            }
            SimControl::Garbage { bytes } => {
                let mut g = vec![0u8; bytes.min(65_536)];
                ep.rng.fill(&mut g[..]);
                for chunk in g.chunks(64) {
                    let _ = ep.port.write(chunk);
                }
            }
            SimControl::Unplug { duration_ms } => ep.unplug(duration_ms, now_ns),
            SimControl::OutputFault {
                motor,
                offset_us,
                duration_ms,
            } => {
                if motor > 4 {
                    log(
                        "sim",
                        "control socket: output_fault motor must be 0 (all) or 1–4",
                    );
                } else {
                    ep.output_fault = Some((motor, offset_us, ms(duration_ms)));
                }
            }
            SimControl::Turntable {
                pitch_rate_deg_s,
                roll_rate_deg_s,
                duration_s,
            } => {
                if let Err(e) = sim.start_turntable(
                    pitch_rate_deg_s.to_radians(),
                    roll_rate_deg_s.to_radians(),
                    duration_s,
                ) {
                    log("sim", &format!("control socket: {e}"));
                }
            }
            SimControl::Stop => runtime::signals::request_stop(),
        }
    }
}

/// Points the symlink `link` at `target` atomically (a new symlink renamed over it).
fn point_device_link(link: &std::path::Path, target: &std::path::Path) -> std::io::Result<()> {
    let tmp = link.with_extension("new-link");
    let _ = std::fs::remove_file(&tmp);
    std::os::unix::fs::symlink(target, &tmp)?;
    std::fs::rename(&tmp, link)
}
