//! Ingest's session with the autopilot as plain code: each MAVLink message
//! from the link → samples, read-back verdicts and status ([`IngestStage`],
//! [`ReadbackMonitor`], [`AutopilotCommands`]); what the link must be sent
//! (the companion HEARTBEAT and TIMESYNC at 1 Hz, SET_MESSAGE_INTERVAL until
//! the IMU arrives at its rate, mode and arm commands); and when the autopilot
//! counts as gone ([`LinkWatch`]). Every effect goes through [`IngestPorts`]
//! (the process implements it with the link and the topics, the tests with
//! vectors), and time is injected.
//!
//! TIMESYNC gives the autopilot's clock offset; a lossy link that drops
//! HEARTBEATs while the IMU flows is counted, not reconnected.

use ipc_types::{
    readback_flags, ActuatorSample, AutopilotSample, ImuSample, RcSample, ReadbackSample,
};
use mavlink::dialects::common::{MavAutopilot, MavMessage, MavResult};
use serde::Serialize;

use crate::autopilot_cmd::{AutopilotCommandStatus, AutopilotCommands};
use crate::autopilot_state::{AutopilotState, Stamp};
use crate::ingest::{IngestCounters, IngestStage};
use crate::link_watch::{LinkVerdict, LinkWatch};
use crate::readback::{widen_time_us, ReadbackCounters, ReadbackMonitor};
use flight_link::frame::{FrameHeader, ParserStats};
use flight_link::messages::{self, ids};
use flight_settings::config::{Config, OutputBackend};

/// Where the session's effects go.
pub trait IngestPorts {
    /// Whether the link can take a frame now.
    fn can_send(&self) -> bool;
    fn send(&mut self, msg: &MavMessage);
    /// Publishes; false when the publish failed.
    fn imu(&mut self, s: &ImuSample) -> bool;
    fn rc(&mut self, s: &RcSample) -> bool;
    fn readback(&mut self, s: &ReadbackSample) -> bool;
    /// The autopilot's state changed, or it acknowledged or said something.
    fn autopilot(&mut self, s: &AutopilotSample) -> bool;
    /// A log line of `role` (ingest, or autopilot for its STATUSTEXT).
    fn log(&mut self, role: &str, text: &str);
    /// CLOCK_MONOTONIC now (a published sample's stamp).
    fn now_ns(&self) -> u64;
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct IngestStatus {
    pub role: &'static str,
    pub link: String,
    pub connected: bool,
    pub reconnects: u64,
    /// Bytes the link held ready from before a (re)connect, dropped unread
    /// (old frames, not news; at least this many).
    pub stale_bytes_dropped: u64,
    /// Why the last reconnect happened (None before the first).
    pub last_reconnect: Option<String>,
    /// Times no HEARTBEAT came for `link.heartbeat_timeout_ms` while the
    /// autopilot's IMU or RC kept arriving (a lossy link, not a lost one).
    pub heartbeat_gaps: u64,
    /// The longest time without a byte from the link while connected, ms.
    pub longest_rx_gap_ms: f64,
    pub autopilot_heartbeats: u64,
    pub autopilot_armed: bool,
    pub imu_rate_hz: f64,
    pub stream_requests: u64,
    /// Autopilot clock minus ours, from TIMESYNC, µs (None until measured).
    pub clock_offset_us: Option<f64>,
    pub timesync_rtt_us: Option<f64>,
    /// Reception minus the sample's autopilot time (clock offset removed), µs.
    pub link_latency_us_last: Option<f64>,
    pub publish_errors: u64,
    pub counters: IngestCounters,
    pub parser: ParserStats,
    pub last_servo_output_us: [u16; 8],
    pub readback: ReadbackCounters,
    /// The last verdict's [`readback_flags`].
    pub readback_flags: u32,
    pub autopilot_messages: Vec<String>,
    /// Mode requests, arm/disarm commands and their ACKs.
    pub autopilot_commands: AutopilotCommandStatus,
}

/// What is due before the next receive.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Due {
    /// The 1 Hz housekeeping ran: write the status file.
    pub write_status: bool,
    /// The autopilot is silent: reopen the link (why).
    pub reconnect: Option<String>,
    /// How long the receive may wait, ns.
    pub wait_ns: u64,
}

/// One connection's timers.
struct Connection {
    watch: LinkWatch,
    next_housekeeping: u64,
    next_stream_request: u64,
    /// (window start, IMU samples in it) for the measured IMU rate.
    rate_window: (u64, u64),
    timesync_sent_ns: u64,
}

pub struct IngestSession {
    stage: IngestStage,
    readback: ReadbackMonitor,
    commands: AutopilotCommands,
    autopilot: AutopilotState,
    /// px4_rates: the outputs are the autopilot's own rate controller's,
    /// not ours to compare (no history: no verdict).
    rates_backend: bool,
    last_actuator_ns: u64,
    stack_armed: bool,
    latest_imu_time_us: u64,
    target: (u8, u8),
    heartbeat_timeout_ns: u64,
    imu_stream_hz: f64,
    rc_stream_hz: f64,
    servo_stream_hz: f64,
    /// LOCAL_POSITION_NED for the velocity aiding (0: not asked for).
    velocity_stream_hz: f64,
    conn: Connection,
    pub status: IngestStatus,
}

impl IngestSession {
    /// `link`: the link's name for the status. Fails on a bad calibration.
    pub fn new(config: &Config, link: String) -> Result<Self, String> {
        Ok(Self {
            stage: IngestStage::new(config)?,
            readback: ReadbackMonitor::new(config),
            commands: AutopilotCommands::new(config),
            autopilot: AutopilotState::default(),
            rates_backend: config.actuator.backend == OutputBackend::Px4Rates,
            last_actuator_ns: 0,
            stack_armed: false,
            latest_imu_time_us: 0,
            target: (config.link.target_system, config.link.target_component),
            heartbeat_timeout_ns: config.link.heartbeat_timeout_ms as u64 * 1_000_000,
            imu_stream_hz: config.link.imu_stream_hz,
            rc_stream_hz: config.link.rc_stream_hz,
            servo_stream_hz: config.link.servo_stream_hz,
            velocity_stream_hz: config.link.velocity_stream_hz,
            conn: Connection::new(0, 0),
            status: IngestStatus {
                role: "ingest",
                link,
                ..IngestStatus::default()
            },
        })
    }

    /// A new connection: the link is open at `now_ns`; `stale_bytes` it held were dropped.
    pub fn connected(&mut self, now_ns: u64, stale_bytes: usize) {
        self.status.stale_bytes_dropped += stale_bytes as u64;
        self.readback.reset();
        self.stage.reset_link();
        self.autopilot.reset_link();
        self.status.connected = true;
        self.status.imu_rate_hz = 0.0;
        self.conn = Connection::new(self.heartbeat_timeout_ns, now_ns);
    }

    /// The link is down; `why` it was dropped (None: it did not open).
    pub fn disconnected(&mut self, why: Option<String>) {
        self.status.connected = false;
        if let Some(why) = why {
            self.status.last_reconnect = Some(why);
            self.status.reconnects += 1;
        }
    }

    /// The counters and parser statistics brought into the status.
    pub fn status(&mut self, parser: ParserStats) -> &IngestStatus {
        self.status.counters = self.stage.counters;
        self.status.parser = parser;
        &self.status
    }

    /// Everything due before the next receive, at `now`.
    pub fn before_receive(&mut self, ports: &mut impl IngestPorts, now: u64) -> Due {
        let write_status = now >= self.conn.next_housekeeping;
        if write_status {
            self.housekeeping(ports, now);
        }
        let mut due = Due {
            write_status,
            reconnect: None,
            wait_ns: self
                .conn
                .next_housekeeping
                .saturating_sub(now)
                .min(100_000_000),
        };
        match self.conn.watch.check(now) {
            LinkVerdict::Alive => {}
            LinkVerdict::HeartbeatGap {
                silent_ms,
                imu_frames,
            } => {
                self.status.heartbeat_gaps += 1;
                ports.log(
                    "ingest",
                    &format!(
                        "no autopilot HEARTBEAT for {silent_ms} ms while {imu_frames} IMU frames arrived: a lossy link, staying connected"
                    ),
                );
            }
            LinkVerdict::Silent(why) => {
                ports.log("ingest", &format!("{why}: reconnecting"));
                due.reconnect = Some(why);
                return due;
            }
        }
        self.request_streams(ports, now);
        self.autopilot_commands(ports, now);
        due
    }

    /// 1 Hz: companion HEARTBEAT and TIMESYNC, the measured IMU rate.
    fn housekeeping(&mut self, ports: &mut impl IngestPorts, now: u64) {
        self.conn.next_housekeeping = now + 1_000_000_000;
        if ports.can_send() {
            ports.send(&messages::heartbeat_companion());
            self.conn.timesync_sent_ns = now;
            ports.send(&messages::timesync(0, now as i64));
        }
        let elapsed = (now - self.conn.rate_window.0) as f64 / 1e9;
        if elapsed > 0.5 {
            self.status.imu_rate_hz = self.conn.rate_window.1 as f64 / elapsed;
        }
        self.conn.rate_window = (now, 0);
        self.status.autopilot_commands = self.commands.status.clone();
    }

    /// Asks for the streams until they arrive at the configured rate.
    fn request_streams(&mut self, ports: &mut impl IngestPorts, now: u64) {
        if now < self.conn.next_stream_request
            || !ports.can_send()
            || (self.status.imu_rate_hz >= 0.9 * self.imu_stream_hz
                && (self.velocity_stream_hz <= 0.0 || self.stage.counters.velocity_received > 0))
        {
            return;
        }
        self.conn.next_stream_request = now + 2_000_000_000;
        self.status.stream_requests += 1;
        let (ts, tc) = self.target;
        for (id, hz) in [
            (ids::HIGHRES_IMU, self.imu_stream_hz),
            (ids::RC_CHANNELS, self.rc_stream_hz),
            (ids::SERVO_OUTPUT_RAW, self.servo_stream_hz),
            (ids::LOCAL_POSITION_NED, self.velocity_stream_hz),
        ] {
            if hz > 0.0 {
                ports.send(&messages::set_message_interval(id, hz, ts, tc));
            }
        }
    }

    /// Mode requests and arm/disarm commands to the autopilot.
    fn autopilot_commands(&mut self, ports: &mut impl IngestPorts, now: u64) {
        // Setpoints stopped (the actuator is down): no mode request on them.
        if now.saturating_sub(self.last_actuator_ns) > 200_000_000 {
            self.commands
                .actuator(self.stack_armed, false, now, self.latest_imu_time_us);
        }
        if ports.can_send() {
            if let Some(m) = self.commands.poll(now, self.latest_imu_time_us) {
                ports.send(&m);
            }
        }
        // Copied (it holds a String) only when something happened or at the
        // 1 Hz housekeeping, not per frame.
        if self.commands.status.last_event != self.status.autopilot_commands.last_event {
            ports.log("ingest", &self.commands.status.last_event);
            self.status.autopilot_commands = self.commands.status.clone();
        }
    }

    /// Bytes arrived from the link at `rx_ns`.
    pub fn bytes(&mut self, rx_ns: u64) {
        let gap_ms = self.conn.watch.bytes(rx_ns);
        self.status.longest_rx_gap_ms = self.status.longest_rx_gap_ms.max(gap_ms);
    }

    /// A command the actuator published (read before the outputs that
    /// answer it).
    pub fn actuator(&mut self, a: &ActuatorSample, rx_ns: u64) {
        if !self.rates_backend {
            self.readback
                .command(a.trace.sensor_time_us, self.latest_imu_time_us, a.pwm_us);
        }
        self.stack_armed = a.flags & ipc_types::actuator_flags::ARMED != 0;
        self.last_actuator_ns = rx_ns;
        self.commands
            .actuator(self.stack_armed, true, rx_ns, self.latest_imu_time_us);
    }

    /// One MAVLink message from the link, received at `rx_ns`.
    pub fn message(
        &mut self,
        ports: &mut impl IngestPorts,
        h: FrameHeader,
        msg: MavMessage,
        rx_ns: u64,
    ) {
        match msg {
            MavMessage::HIGHRES_IMU(_)
            | MavMessage::RC_CHANNELS(_)
            | MavMessage::LOCAL_POSITION_NED(_)
                if !self.stage.from_target(h.system_id, h.component_id, None) => {}
            MavMessage::HEARTBEAT(hb)
                if !self.stage.from_target(
                    h.system_id,
                    h.component_id,
                    Some(hb.autopilot != MavAutopilot::MAV_AUTOPILOT_INVALID),
                ) => {}
            MavMessage::HIGHRES_IMU(d) => self.imu(ports, &d, rx_ns),
            MavMessage::LOCAL_POSITION_NED(d) => self.stage.velocity([d.vx, d.vy, d.vz]),
            MavMessage::RC_CHANNELS(d) => {
                self.conn.watch.data(rx_ns);
                let ch = messages::read_rc_channels(&d);
                let now = ports.now_ns();
                let mut s = self
                    .stage
                    .rc(&ch, d.chancount, d.rssi, d.time_boot_ms, rx_ns, now);
                if self.commands.wants_stack_disarmed() {
                    s.flags |= ipc_types::rc_flags::AUTOPILOT_DISARMED;
                }
                if !ports.rc(&s) {
                    self.status.publish_errors += 1;
                }
            }
            MavMessage::HEARTBEAT(hb) => {
                self.conn.watch.heartbeat(rx_ns);
                self.status.autopilot_heartbeats += 1;
                self.status.autopilot_armed = messages::heartbeat_armed(&hb);
                self.stage.heartbeat(self.status.autopilot_armed);
                self.stage.autopilot(hb.autopilot);
                self.commands
                    .heartbeat(hb.autopilot, hb.custom_mode, self.status.autopilot_armed);
                let at = self.stamp(ports, rx_ns);
                if let Some(s) = self.autopilot.heartbeat(&hb, at) {
                    self.publish_autopilot(ports, &s);
                }
            }
            MavMessage::TIMESYNC(t) if t.tc1 != 0 && t.ts1 as u64 == self.conn.timesync_sent_ns => {
                // NTP-style: the autopilot's clock read at the midpoint.
                let sent = self.conn.timesync_sent_ns;
                let rtt_ns = rx_ns.saturating_sub(sent) as f64;
                let mid_ns = sent as f64 + rtt_ns / 2.0;
                self.status.timesync_rtt_us = Some(rtt_ns / 1e3);
                self.status.clock_offset_us = Some((t.tc1 as f64 - mid_ns) / 1e3);
            }
            MavMessage::SERVO_OUTPUT_RAW(d) => {
                let outputs = messages::read_servo_output_raw(&d);
                self.status.last_servo_output_us = outputs;
                let t = widen_time_us(d.time_usec, self.latest_imu_time_us);
                let v = self.readback.check(t, &outputs, rx_ns);
                note_readback(ports, self.status.readback_flags, &v);
                self.status.readback_flags = v.flags;
                self.status.readback = self.readback.counters;
                if !ports.readback(&v) {
                    self.status.publish_errors += 1;
                }
            }
            MavMessage::STATUSTEXT(d) => {
                let at = self.stamp(ports, rx_ns);
                let s = self.autopilot.text(&d, at);
                self.publish_autopilot(ports, &s);
                let text = messages::statustext_str(&d);
                ports.log("autopilot", &text);
                if self.status.autopilot_messages.len() < 200 {
                    self.status.autopilot_messages.push(text);
                }
            }
            MavMessage::COMMAND_ACK(a) => {
                let at = self.stamp(ports, rx_ns);
                let s = self.autopilot.ack(&a, at);
                self.publish_autopilot(ports, &s);
                self.commands.ack(a.command, a.result);
                if a.result != MavResult::MAV_RESULT_ACCEPTED {
                    ports.log(
                        "ingest",
                        &format!("autopilot refused {:?}: {:?}", a.command, a.result),
                    );
                }
            }
            _ => {}
        }
    }

    fn stamp(&self, ports: &impl IngestPorts, rx_ns: u64) -> Stamp {
        Stamp {
            sensor_time_us: self.latest_imu_time_us,
            rx_ns,
            now_ns: ports.now_ns(),
        }
    }

    fn publish_autopilot(&mut self, ports: &mut impl IngestPorts, s: &AutopilotSample) {
        if !ports.autopilot(s) {
            self.status.publish_errors += 1;
        }
    }

    fn imu(
        &mut self,
        ports: &mut impl IngestPorts,
        d: &mavlink::dialects::common::HIGHRES_IMU_DATA,
        rx_ns: u64,
    ) {
        let f = messages::read_highres_imu(d);
        self.latest_imu_time_us = self.latest_imu_time_us.max(f.time_usec);
        self.conn.watch.data(rx_ns);
        let now = ports.now_ns();
        if let Some(s) = self.stage.imu(&f, rx_ns, now) {
            self.conn.rate_window.1 += 1;
            self.conn.watch.imu_accepted();
            if !ports.imu(&s) {
                self.status.publish_errors += 1;
            }
            if let Some(off) = self.status.clock_offset_us {
                self.status.link_latency_us_last =
                    Some(rx_ns as f64 / 1e3 - (f.time_usec as f64 - off));
            }
        }
    }
}

impl Connection {
    fn new(heartbeat_timeout_ns: u64, opened_ns: u64) -> Self {
        Self {
            watch: LinkWatch::new(heartbeat_timeout_ns, opened_ns),
            next_housekeeping: opened_ns,
            next_stream_request: opened_ns,
            rate_window: (opened_ns, 0),
            timesync_sent_ns: 0,
        }
    }
}

/// Logs the read-back's transitions (at most a few lines per episode).
fn note_readback(ports: &mut impl IngestPorts, previous_flags: u32, v: &ReadbackSample) {
    let rose = |f: u32| v.flags & f != 0 && previous_flags & f == 0;
    let detail = || {
        format!(
            "outputs {:?} µs, commanded {:?}…{:?} µs, off by {} µs for {} ms",
            &v.outputs_us[..4],
            v.commanded_min_us,
            v.commanded_max_us,
            v.max_error_us,
            v.mismatch_us / 1000
        )
    };
    if rose(readback_flags::FAILSAFE) {
        ports.log("ingest", &format!("read-back FAILSAFE: the autopilot's outputs do not follow the commands ({}); the actuator ramps down", detail()));
    } else if rose(readback_flags::WARNING) {
        ports.log(
            "ingest",
            &format!(
                "read-back warning: SERVO_OUTPUT_RAW differs from the commands ({})",
                detail()
            ),
        );
    } else if v.flags & readback_flags::MATCH != 0 && previous_flags & readback_flags::WARNING != 0
    {
        ports.log("ingest", "read-back: the outputs match the commands again");
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::HEARTBEAT_DATA;
    use mavlink::Message as _;

    const MS: u64 = 1_000_000;

    #[derive(Default)]
    struct Fake {
        sent: Vec<MavMessage>,
        imu: Vec<ImuSample>,
        autopilot: Vec<AutopilotSample>,
        logs: Vec<String>,
    }

    impl IngestPorts for Fake {
        fn can_send(&self) -> bool {
            true
        }
        fn send(&mut self, msg: &MavMessage) {
            self.sent.push(msg.clone());
        }
        fn imu(&mut self, s: &ImuSample) -> bool {
            self.imu.push(*s);
            true
        }
        fn rc(&mut self, _: &RcSample) -> bool {
            true
        }
        fn readback(&mut self, _: &ReadbackSample) -> bool {
            true
        }
        fn autopilot(&mut self, s: &AutopilotSample) -> bool {
            self.autopilot.push(*s);
            true
        }
        fn log(&mut self, role: &str, text: &str) {
            self.logs.push(format!("[{role}] {text}"));
        }
        fn now_ns(&self) -> u64 {
            0
        }
    }

    fn header() -> FrameHeader {
        FrameHeader {
            version: mavlink::MavlinkVersion::V2,
            sequence: 0,
            system_id: 1,
            component_id: 1,
            message_id: 0,
        }
    }

    #[test]
    fn a_new_link_is_greeted_asked_for_its_streams_and_dropped_when_silent() {
        let c = Config::thesis_config();
        let mut s = IngestSession::new(&c, "test".into()).unwrap();
        let mut p = Fake::default();
        s.connected(0, 0);
        let due = s.before_receive(&mut p, 0);
        assert!(due.write_status && due.reconnect.is_none());
        let names: Vec<&str> = p.sent.iter().map(|m| m.message_name()).collect();
        assert_eq!(
            &names[..5],
            [
                "HEARTBEAT",
                "TIMESYNC",
                "COMMAND_LONG",
                "COMMAND_LONG",
                "COMMAND_LONG"
            ]
        );
        assert_eq!(s.status.stream_requests, 1);
        // the autopilot's HEARTBEAT keeps it alive, then nothing comes
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        s.message(&mut p, header(), hb.clone(), 500 * MS);
        s.message(&mut p, header(), hb, 600 * MS);
        assert_eq!(s.status.autopilot_heartbeats, 2);
        assert_eq!(
            p.autopilot.len(),
            1,
            "an unchanged HEARTBEAT is logged once"
        );
        let timeout = c.link.heartbeat_timeout_ms as u64 * MS;
        let due = s.before_receive(&mut p, 600 * MS + timeout + MS);
        assert!(due.reconnect.is_some(), "{due:?}");
        assert!(p.logs.iter().any(|l| l.contains("autopilot silent")));
        s.disconnected(due.reconnect);
        assert_eq!((s.status.reconnects, s.status.connected), (1, false));
    }
}
