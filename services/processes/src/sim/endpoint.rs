//! The MAVLink endpoint: everything of the simulated Pixhawk but the
//! physics — the streams out (through the UART pacer and the link faults),
//! the frames in, the arm state, the flight mode and the USB unplug.

use std::path::PathBuf;
use std::time::Duration;

use mavlink::dialects::common::{MavMessage, MavSeverity};
use rand::{Rng, SeedableRng};

use super::args::{SimArgs, SimStatus};
use super::port::{point_device_link, Port};
use crate::common::log;
use flight_link::frame::{FrameEncoder, FrameParser};
use flight_link::messages;
use flight_link::pacing::UartPacer;
use flight_link::pty::Pty;
use flight_link::wait_readable;
use flight_settings::config::{AutopilotFirmware, Config, OutputBackend};
use flight_sim::px4_rate::RateSetpoint;
use ipc_types::monotonic_ns;

/// A link fault active until `until_ns`.
#[derive(Default)]
pub(super) struct LinkFaults {
    pub(super) outage_until_ns: u64,
    pub(super) corrupt: (f64, u64),
    pub(super) truncate: (f64, u64),
    /// `ImuStarve`: (from, until, period, burst) ns.
    pub(super) imu_starve: Option<(u64, u64, u64, u64)>,
    pub(super) heartbeat_loss_until_ns: u64,
}

impl LinkFaults {
    /// Whether an IMU sample due now is starved away.
    pub(super) fn imu_starved(&self, now_ns: u64) -> bool {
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
pub(super) struct Endpoint {
    pub(super) port: Port,
    pub(super) pacer: Option<UartPacer>,
    pub(super) encoder: FrameEncoder,
    pub(super) parser: FrameParser,
    pub(super) faults: LinkFaults,
    pub(super) rng: rand::rngs::StdRng,
    pub(super) status: SimStatus,
    pub(super) backend: OutputBackend,
    pub(super) pwm_min: u16,
    pub(super) pwm_max: u16,
    /// Latest motor command and when it arrived.
    pub(super) pwm_cmd: [u16; 4],
    pub(super) last_cmd_ns: Option<u64>,
    pub(super) last_cmd_sim_us: Option<u64>,
    /// `time_usec` of the most recent SET_ACTUATOR_CONTROL_TARGET.
    pub(super) last_cmd_time_usec: u64,
    /// Any command since the last lockstep step (RC override carries no time).
    pub(super) cmd_since_step: bool,
    /// The autopilot's arm state (switch edges and commands set it).
    pub(super) ap_armed: bool,
    /// Last position of the transmitter's arm switch (edges arm/disarm).
    pub(super) arm_switch_prev: Option<bool>,
    pub(super) firmware: AutopilotFirmware,
    /// PX4 main mode.
    pub(super) mode: u8,
    /// The latest SET_ATTITUDE_TARGET (rates, thrust).
    pub(super) rate_sp: RateSetpoint,
    pub(super) imu_decimation: u32,
    pub(super) rc_period_us: u64,
    pub(super) servo_period_us: u64,
    /// LOCAL_POSITION_NED: off until asked for (u64::MAX).
    pub(super) velocity_period_us: u64,
    pub(super) companion_seen: bool,
    pub(super) lockstep: bool,
    /// Simulation time, ns (the lockstep UART budget runs on it).
    pub(super) sim_now_ns: u64,
    /// The sensor rate's period and the default stream's decimation.
    pub(super) imu_default_decimation: u32,
    /// A SET_MESSAGE_INTERVAL for HIGHRES_IMU arrived.
    pub(super) imu_interval_requested: bool,
    /// SYSID_MYGCS (RC override only from this system id).
    pub(super) gcs_system_id: u8,
    /// `OutputFault`: (motor, offset, until ns).
    pub(super) output_fault: Option<(u8, i32, u64)>,
    /// `Unplug`: replug at this time, behind this symlink.
    pub(super) replug_at_ns: Option<u64>,
    pub(super) device_link: Option<PathBuf>,
    pub(super) rc_default_period_us: u64,
    pub(super) servo_default_period_us: u64,
}

impl Endpoint {
    /// The endpoint as the autopilot boots: streams at their defaults
    /// (HIGHRES_IMU at `autopilot.imu_default_rate_hz`), disarmed.
    pub(super) fn new(
        port: Port,
        url: String,
        args: &SimArgs,
        config: &Config,
        imu_rate_hz: f64,
    ) -> Self {
        let ap = &config.autopilot;
        let imu_period_us = (1e6 / imu_rate_hz).round() as u64;
        // PX4-like: HIGHRES_IMU starts slow; the companion asks for the rate it needs.
        let imu_default_decimation = ((imu_rate_hz / ap.imu_default_rate_hz).round() as u32).max(1);
        Self {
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
                link: url,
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
            velocity_period_us: u64::MAX,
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
        }
    }

    /// One wake-up before the first step: HEARTBEAT at 1 Hz, the link read,
    /// at most 5 ms of waiting.
    pub(super) fn idle(&mut self, next_hb_ns: &mut u64) {
        let now = monotonic_ns();
        if now >= *next_hb_ns {
            self.send(&self.heartbeat(false), now);
            *next_hb_ns = now + 1_000_000_000;
        }
        self.release(now);
        self.receive(now, 0);
        let _ = wait_readable(self.port.fd(), Duration::from_millis(5));
    }

    pub(super) fn send(&mut self, msg: &MavMessage, now_ns: u64) {
        if now_ns < self.faults.outage_until_ns {
            return;
        }
        let frame = self.encoder.encode(msg);
        let mut buf = [0u8; flight_link::frame::MAX_FRAME_LEN];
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

    pub(super) fn write_now(&mut self, frame: &[u8]) {
        match self.port.write(frame) {
            Ok(()) => self.status.frames_sent += 1,
            // Nobody reading (buffer full) is what a UART does too: dropped.
            Err(_) => self.status.send_errors += 1,
        }
    }

    pub(super) fn release(&mut self, now_ns: u64) {
        if let Some(mut p) = self.pacer.take() {
            p.release(now_ns, |f| self.write_now(f));
            self.pacer = Some(p);
        }
    }

    /// Sends what the UART pacer releases now, then reads the link if the
    /// last wait found it readable.
    pub(super) fn serve_link(&mut self, now_ns: u64, readable: bool, sim_time_us: u64) {
        self.release(now_ns);
        if readable {
            self.receive(now_ns, sim_time_us);
        }
    }

    /// Waits for the link to become readable, until the pacer's next release
    /// or `deadline_ns` at the latest; whether it is readable (a failed poll
    /// counts as readable: the next read tells).
    pub(super) fn wait_link(&self, now_ns: u64, deadline_ns: u64) -> bool {
        let next = self
            .pacer
            .as_ref()
            .and_then(UartPacer::next_release_ns)
            .map_or(deadline_ns, |r| r.min(deadline_ns));
        wait_readable(
            self.port.fd(),
            Duration::from_nanos(next.saturating_sub(now_ns).max(1)),
        )
        .unwrap_or(true)
    }

    pub(super) fn statustext(&mut self, severity: MavSeverity, text: &str, now_ns: u64) {
        log("sim", text);
        self.status.statustext.push(text.to_string());
        self.send(&messages::statustext(severity, text), now_ns);
    }

    /// Reads and handles everything pending on the link (one read unless
    /// it filled the buffer).
    pub(super) fn receive(&mut self, now_ns: u64, sim_time_us: u64) {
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

    /// HEARTBEAT as the configured autopilot sends it (PX4, or ArduPilot for
    /// the RC-override backend).
    pub(super) fn heartbeat(&self, armed: bool) -> MavMessage {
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
    pub(super) fn faulty_outputs(&mut self, now_ns: u64) -> [u16; 4] {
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
    pub(super) fn unplug(&mut self, duration_ms: f64, now_ns: u64) {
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
    pub(super) fn replug_if_due(&mut self, now_ns: u64) {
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
                self.velocity_period_us = u64::MAX;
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

    pub(super) fn note_command(&mut self, now_ns: u64, sim_time_us: u64) {
        self.status.commands_received += 1;
        self.last_cmd_ns = Some(now_ns);
        self.last_cmd_sim_us = Some(sim_time_us);
        self.cmd_since_step = true;
    }
}
