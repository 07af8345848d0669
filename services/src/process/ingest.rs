//! The ingest process: reads MAVLink from the autopilot (serial or UDP),
//! turns HIGHRES_IMU and RC_CHANNELS into samples through the
//! [`IngestStage`], and publishes them. It also keeps the link alive: a
//! companion HEARTBEAT at 1 Hz, stream requests (SET_MESSAGE_INTERVAL) until
//! the IMU arrives at the configured rate, TIMESYNC for the autopilot's clock
//! offset, and a reconnect when the autopilot falls silent (no HEARTBEAT
//! and no IMU or RC from it) or the device goes away. A lossy link that
//! drops HEARTBEATs while the IMU flows is counted, not reconnected: a
//! reconnect would throw away a second of a live stream in flight.
//! Read-back: it compares SERVO_OUTPUT_RAW with the commands the actuator
//! published ([`ReadbackMonitor`]) and publishes the verdict as a
//! [`ReadbackSample`] (without a wake-up: the actuator polls it each cycle).

use std::time::Duration;

use clap::Args;
use ipc_types::{
    readback_flags, ActuatorSample, ImuSample, RcSample, ReadbackSample, TopicPublisher,
    TopicSubscriber,
};
use mavlink::dialects::common::MavMessage;
use serde::Serialize;

use super::common::{log, ProcessArgs, StatusFile};
use crate::config::Config;
use crate::error::CliError;
use crate::link::frame::{FrameEncoder, FrameHeader, FrameParser, ParserStats};
use crate::link::messages::{self, ids};
use crate::link::{Link, LinkUrl};
use crate::runtime::{self, monotonic_ns};
use crate::stages::autopilot_cmd::{AutopilotCommandStatus, AutopilotCommands};
use crate::stages::ingest::{IngestCounters, IngestStage};
use crate::stages::link_watch::{LinkVerdict, LinkWatch};
use crate::stages::readback::{widen_time_us, ReadbackCounters, ReadbackMonitor};

#[derive(Debug, Clone, Args)]
pub struct IngestArgs {
    #[command(flatten)]
    pub common: ProcessArgs,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct IngestStatus {
    pub role: &'static str,
    pub link: String,
    pub connected: bool,
    pub reconnects: u64,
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

pub fn run(args: &IngestArgs) -> Result<(), CliError> {
    let config = args.common.load_config()?;
    let url = link_url(&config)?;
    runtime::signals::install();
    for w in runtime::rt::apply(&config.processes.ingest).warnings {
        log("ingest", &w);
    }
    let mut ingest = Ingest::open(&config, args, &url)?;
    let mut parser = FrameParser::new();
    let mut buf = [0u8; 4096];
    while !runtime::signals::stop_requested() {
        let mut link = match Link::open(&url) {
            Ok(l) => l,
            Err(e) => {
                ingest.status.connected = false;
                log("ingest", &format!("{e}; retrying in 1 s"));
                ingest.status_file.write(monotonic_ns(), &ingest.status);
                runtime::ticker::sleep_until(monotonic_ns() + 1_000_000_000);
                continue;
            }
        };
        parser.reset();
        if let Some(why) = ingest.serve(&mut link, &mut parser, &mut buf) {
            ingest.status.last_reconnect = Some(why);
            ingest.status.reconnects += 1;
        }
    }
    ingest.status.counters = ingest.stage.counters;
    ingest.status.parser = parser.stats();
    ingest.status_file.write(monotonic_ns(), &ingest.status);
    Ok(())
}

fn link_url(config: &Config) -> Result<LinkUrl, CliError> {
    config
        .link
        .url
        .parse()
        .map_err(|e: crate::link::LinkError| {
            CliError::Usage(format!(
                "link.url: {e}{}",
                if config.link.url == "sim" {
                    " — \"sim\" is resolved by the launcher (quadctl fly)"
                } else {
                    ""
                }
            ))
        })
}

/// The process's state across reconnects: topics, stages, status.
struct Ingest {
    _node: iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
    imu_pub: TopicPublisher<ImuSample>,
    rc_pub: TopicPublisher<RcSample>,
    readback_pub: TopicPublisher<ReadbackSample>,
    act_sub: TopicSubscriber<ActuatorSample>,
    stage: IngestStage,
    readback: ReadbackMonitor,
    commands: AutopilotCommands,
    /// px4_rates: the outputs are the autopilot's own rate controller's,
    /// not ours to compare (no history: no verdict).
    rates_backend: bool,
    last_actuator_ns: u64,
    stack_armed: bool,
    latest_imu_time_us: u64,
    encoder: FrameEncoder,
    target: (u8, u8),
    heartbeat_timeout_ns: u64,
    imu_stream_hz: f64,
    rc_stream_hz: f64,
    servo_stream_hz: f64,
    status: IngestStatus,
    status_file: StatusFile,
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

impl Ingest {
    fn open(config: &Config, args: &IngestArgs, url: &LinkUrl) -> Result<Self, CliError> {
        let instance = config.instance();
        let (node, removed) = runtime::node::create(&format!("ingest-{}", std::process::id()))
            .map_err(CliError::runtime)?;
        if removed > 0 {
            log("ingest", &format!("removed {removed} dead node(s)"));
        }
        let wake = config.pipeline.wake.into();
        let imu_pub = TopicPublisher::<ImuSample>::open_with(&node, &instance, wake)
            .map_err(CliError::runtime)?;
        let rc_pub =
            TopicPublisher::<RcSample>::open(&node, &instance).map_err(CliError::runtime)?;
        let readback_pub =
            TopicPublisher::<ReadbackSample>::open(&node, &instance).map_err(CliError::runtime)?;
        let act_sub = TopicSubscriber::<ActuatorSample>::open_with_buffer(&node, &instance, 128)
            .map_err(CliError::runtime)?;
        let stage =
            IngestStage::new(config).map_err(|e| CliError::Usage(format!("calibration: {e}")))?;
        Ok(Self {
            _node: node,
            imu_pub,
            rc_pub,
            readback_pub,
            act_sub,
            stage,
            readback: ReadbackMonitor::new(config),
            commands: AutopilotCommands::new(config),
            rates_backend: config.actuator.backend == crate::config::OutputBackend::Px4Rates,
            last_actuator_ns: 0,
            stack_armed: false,
            latest_imu_time_us: 0,
            encoder: FrameEncoder::new(config.link.system_id, config.link.component_id),
            target: (config.link.target_system, config.link.target_component),
            heartbeat_timeout_ns: config.link.heartbeat_timeout_ms as u64 * 1_000_000,
            imu_stream_hz: config.link.imu_stream_hz,
            rc_stream_hz: config.link.rc_stream_hz,
            servo_stream_hz: config.link.servo_stream_hz,
            status: IngestStatus {
                role: "ingest",
                link: url.to_string(),
                ..IngestStatus::default()
            },
            status_file: StatusFile::new(args.common.status_file.as_deref()),
        })
    }

    /// Serves one connection until a stop is requested (None) or the link
    /// must be reopened (why).
    fn serve(
        &mut self,
        link: &mut Link,
        parser: &mut FrameParser,
        buf: &mut [u8],
    ) -> Option<String> {
        self.readback.reset();
        self.stage.reset_link();
        self.status.connected = true;
        self.status.imu_rate_hz = 0.0;
        let opened_ns = monotonic_ns();
        let mut conn = Connection {
            watch: LinkWatch::new(self.heartbeat_timeout_ns, opened_ns),
            next_housekeeping: opened_ns,
            next_stream_request: opened_ns,
            rate_window: (opened_ns, 0),
            timesync_sent_ns: 0,
        };
        while !runtime::signals::stop_requested() {
            let now = monotonic_ns();
            if now >= conn.next_housekeeping {
                self.housekeeping(link, &mut conn, parser, now);
            }
            match conn.watch.check(now) {
                LinkVerdict::Alive => {}
                LinkVerdict::HeartbeatGap {
                    silent_ms,
                    imu_frames,
                } => {
                    self.status.heartbeat_gaps += 1;
                    log(
                        "ingest",
                        &format!(
                            "no autopilot HEARTBEAT for {silent_ms} ms while {imu_frames} IMU frames arrived: a lossy link, staying connected"
                        ),
                    );
                }
                LinkVerdict::Silent(why) => {
                    log("ingest", &format!("{why}: reconnecting"));
                    return Some(why);
                }
            }
            self.request_streams(link, &mut conn, now);
            self.autopilot_commands(link, now);

            let wait =
                Duration::from_nanos(conn.next_housekeeping.saturating_sub(now).min(100_000_000));
            let n = match link.recv(buf, wait) {
                Ok(n) => n,
                Err(e) => {
                    log("ingest", &format!("link error: {e}; reconnecting"));
                    return Some(format!("link error: {e}"));
                }
            };
            if n == 0 {
                continue;
            }
            let rx_ns = monotonic_ns();
            let rx_gap_ms = conn.watch.bytes(rx_ns);
            self.status.longest_rx_gap_ms = self.status.longest_rx_gap_ms.max(rx_gap_ms);
            self.take_commands(rx_ns);
            parser.push(&buf[..n], |h, msg| self.message(h, msg, rx_ns, &mut conn));
        }
        None
    }

    /// 1 Hz: companion HEARTBEAT and TIMESYNC, the IMU rate, the status file.
    fn housekeeping(
        &mut self,
        link: &mut Link,
        conn: &mut Connection,
        parser: &FrameParser,
        now: u64,
    ) {
        conn.next_housekeeping = now + 1_000_000_000;
        if link.can_send() {
            let _ = link.send(self.encoder.encode(&messages::heartbeat_companion()));
            conn.timesync_sent_ns = now;
            let _ = link.send(self.encoder.encode(&messages::timesync(0, now as i64)));
        }
        let elapsed = (now - conn.rate_window.0) as f64 / 1e9;
        if elapsed > 0.5 {
            self.status.imu_rate_hz = conn.rate_window.1 as f64 / elapsed;
        }
        conn.rate_window = (now, 0);
        self.status.counters = self.stage.counters;
        self.status.parser = parser.stats();
        self.status.autopilot_commands = self.commands.status.clone();
        self.status_file.write(now, &self.status);
    }

    /// Asks for the streams until they arrive at the configured rate.
    fn request_streams(&mut self, link: &mut Link, conn: &mut Connection, now: u64) {
        if now < conn.next_stream_request
            || !link.can_send()
            || self.status.imu_rate_hz >= 0.9 * self.imu_stream_hz
        {
            return;
        }
        conn.next_stream_request = now + 2_000_000_000;
        self.status.stream_requests += 1;
        let (ts, tc) = self.target;
        for (id, hz) in [
            (ids::HIGHRES_IMU, self.imu_stream_hz),
            (ids::RC_CHANNELS, self.rc_stream_hz),
            (ids::SERVO_OUTPUT_RAW, self.servo_stream_hz),
        ] {
            let _ = link.send(
                self.encoder
                    .encode(&messages::set_message_interval(id, hz, ts, tc)),
            );
        }
    }

    /// Mode requests and arm/disarm commands to the autopilot.
    fn autopilot_commands(&mut self, link: &mut Link, now: u64) {
        // Setpoints stopped (the actuator is down): no mode request on them.
        if now.saturating_sub(self.last_actuator_ns) > 200_000_000 {
            self.commands
                .actuator(self.stack_armed, false, now, self.latest_imu_time_us);
        }
        if link.can_send() {
            if let Some(m) = self.commands.poll(now, self.latest_imu_time_us) {
                let _ = link.send(self.encoder.encode(&m));
            }
        }
        // Copied (it holds a String) only when something happened or
        // at the 1 Hz housekeeping, not per frame.
        if self.commands.status.last_event != self.status.autopilot_commands.last_event {
            log("ingest", &self.commands.status.last_event);
            self.status.autopilot_commands = self.commands.status.clone();
        }
    }

    /// The commands sent so far, before the outputs that answer them.
    fn take_commands(&mut self, rx_ns: u64) {
        let _ = self.act_sub.drain_events();
        while let Ok(Some(a)) = self.act_sub.receive() {
            if !self.rates_backend {
                self.readback
                    .command(a.trace.sensor_time_us, self.latest_imu_time_us, a.pwm_us);
            }
            self.stack_armed = a.flags & ipc_types::actuator_flags::ARMED != 0;
            self.last_actuator_ns = rx_ns;
            self.commands
                .actuator(self.stack_armed, true, rx_ns, self.latest_imu_time_us);
        }
    }

    /// One MAVLink message from the link.
    fn message(&mut self, h: FrameHeader, msg: MavMessage, rx_ns: u64, conn: &mut Connection) {
        match msg {
            MavMessage::HIGHRES_IMU(_) | MavMessage::RC_CHANNELS(_)
                if !self.stage.from_target(h.system_id, h.component_id, None) => {}
            MavMessage::HEARTBEAT(hb)
                if !self.stage.from_target(
                    h.system_id,
                    h.component_id,
                    Some(
                        hb.autopilot
                            != mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_INVALID,
                    ),
                ) => {}
            MavMessage::HIGHRES_IMU(d) => {
                let f = messages::read_highres_imu(&d);
                self.latest_imu_time_us = self.latest_imu_time_us.max(f.time_usec);
                conn.watch.data(rx_ns);
                if let Some(s) = self.stage.imu(&f, rx_ns, monotonic_ns()) {
                    conn.rate_window.1 += 1;
                    conn.watch.imu_accepted();
                    if self.imu_pub.publish(&s).is_err() {
                        self.status.publish_errors += 1;
                    }
                    if let Some(off) = self.status.clock_offset_us {
                        self.status.link_latency_us_last =
                            Some(rx_ns as f64 / 1e3 - (f.time_usec as f64 - off));
                    }
                }
            }
            MavMessage::RC_CHANNELS(d) => {
                conn.watch.data(rx_ns);
                let ch = messages::read_rc_channels(&d);
                let mut s = self.stage.rc(
                    &ch,
                    d.chancount,
                    d.rssi,
                    d.time_boot_ms,
                    rx_ns,
                    monotonic_ns(),
                );
                if self.commands.wants_stack_disarmed() {
                    s.flags |= ipc_types::rc_flags::AUTOPILOT_DISARMED;
                }
                // Silent: nobody waits on RC (the controller reads it when
                // the attitude wakes it), and an unread notification costs
                // each of its readers a drain.
                if self.rc_pub.publish_silent(&s).is_err() {
                    self.status.publish_errors += 1;
                }
            }
            MavMessage::HEARTBEAT(hb) => {
                conn.watch.heartbeat(rx_ns);
                self.status.autopilot_heartbeats += 1;
                self.status.autopilot_armed = messages::heartbeat_armed(&hb);
                self.stage.heartbeat(self.status.autopilot_armed);
                self.commands
                    .heartbeat(hb.autopilot, hb.custom_mode, self.status.autopilot_armed);
            }
            MavMessage::TIMESYNC(t) if t.tc1 != 0 && t.ts1 as u64 == conn.timesync_sent_ns => {
                // NTP-style: the autopilot's clock read at the midpoint.
                let rtt_ns = rx_ns.saturating_sub(conn.timesync_sent_ns) as f64;
                let mid_ns = conn.timesync_sent_ns as f64 + rtt_ns / 2.0;
                self.status.timesync_rtt_us = Some(rtt_ns / 1e3);
                self.status.clock_offset_us = Some((t.tc1 as f64 - mid_ns) / 1e3);
            }
            MavMessage::SERVO_OUTPUT_RAW(d) => {
                let outputs = messages::read_servo_output_raw(&d);
                self.status.last_servo_output_us = outputs;
                let t = widen_time_us(d.time_usec, self.latest_imu_time_us);
                let v = self.readback.check(t, &outputs, rx_ns);
                note_readback(self.status.readback_flags, &v);
                self.status.readback_flags = v.flags;
                self.status.readback = self.readback.counters;
                if self.readback_pub.publish_silent(&v).is_err() {
                    self.status.publish_errors += 1;
                }
            }
            MavMessage::STATUSTEXT(d) => {
                let text = messages::statustext_str(&d);
                log("autopilot", &text);
                if self.status.autopilot_messages.len() < 200 {
                    self.status.autopilot_messages.push(text);
                }
            }
            MavMessage::COMMAND_ACK(a) => {
                self.commands.ack(a.command, a.result);
                if a.result != mavlink::dialects::common::MavResult::MAV_RESULT_ACCEPTED {
                    log(
                        "ingest",
                        &format!("autopilot refused {:?}: {:?}", a.command, a.result),
                    );
                }
            }
            _ => {}
        }
    }
}

/// Logs the read-back's transitions (at most a few lines per episode).
fn note_readback(previous_flags: u32, v: &ReadbackSample) {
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
        log("ingest", &format!("read-back FAILSAFE: the autopilot's outputs do not follow the commands ({}); the actuator ramps down", detail()));
    } else if rose(readback_flags::WARNING) {
        log(
            "ingest",
            &format!(
                "read-back warning: SERVO_OUTPUT_RAW differs from the commands ({})",
                detail()
            ),
        );
    } else if v.flags & readback_flags::MATCH != 0 && previous_flags & readback_flags::WARNING != 0
    {
        log("ingest", "read-back: the outputs match the commands again");
    }
}
