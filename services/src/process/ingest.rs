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
use crate::error::CliError;
use crate::link::frame::{FrameEncoder, FrameParser, ParserStats};
use crate::link::messages::{self, ids};
use crate::link::{Link, LinkUrl};
use crate::runtime::{self, monotonic_ns};
use crate::stages::autopilot_cmd::{AutopilotCommandStatus, AutopilotCommands};
use crate::stages::ingest::{IngestCounters, IngestStage};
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
    let url: LinkUrl = config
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
        })?;
    runtime::signals::install();
    for w in runtime::rt::apply(&config.processes.ingest).warnings {
        log("ingest", &w);
    }
    let instance = config.instance();
    let (node, removed) = runtime::node::create(&format!("ingest-{}", std::process::id()))
        .map_err(|e| CliError::runtime(e))?;
    if removed > 0 {
        log("ingest", &format!("removed {removed} dead node(s)"));
    }
    let rt = |e: ipc_types::TopicError| CliError::runtime(e);
    let wake = config.pipeline.wake.into();
    let imu_pub = TopicPublisher::<ImuSample>::open_with(&node, &instance, wake).map_err(rt)?;
    let rc_pub = TopicPublisher::<RcSample>::open(&node, &instance).map_err(rt)?;
    let readback_pub = TopicPublisher::<ReadbackSample>::open(&node, &instance).map_err(rt)?;
    let act_sub =
        TopicSubscriber::<ActuatorSample>::open_with_buffer(&node, &instance, 128).map_err(rt)?;
    let mut readback = ReadbackMonitor::new(&config);
    let rates_backend = config.actuator.backend == crate::config::OutputBackend::Px4Rates;
    let mut commands = AutopilotCommands::new(&config);
    let mut last_actuator_ns = 0u64;
    let mut stack_armed = false;
    let mut latest_imu_time_us = 0u64;
    let mut stage =
        IngestStage::new(&config).map_err(|e| CliError::Usage(format!("calibration: {e}")))?;
    let mut status_file = StatusFile::new(args.common.status_file.as_deref());
    let mut status = IngestStatus {
        role: "ingest",
        link: url.to_string(),
        ..IngestStatus::default()
    };
    let mut encoder = FrameEncoder::new(config.link.system_id, config.link.component_id);
    let (ts, tc) = (config.link.target_system, config.link.target_component);
    let hb_timeout_ns = config.link.heartbeat_timeout_ms as u64 * 1_000_000;
    let mut parser = FrameParser::new();
    let mut buf = [0u8; 4096];

    'connect: while !runtime::signals::stop_requested() {
        let mut link = match Link::open(&url) {
            Ok(l) => l,
            Err(e) => {
                status.connected = false;
                log("ingest", &format!("{e}; retrying in 1 s"));
                status_file.write(monotonic_ns(), &status);
                runtime::ticker::sleep_until(monotonic_ns() + 1_000_000_000);
                continue;
            }
        };
        parser.reset();
        readback.reset();
        stage.reset_link();
        status.connected = true;
        status.imu_rate_hz = 0.0;
        let opened_ns = monotonic_ns();
        let mut last_hb_ns = opened_ns;
        let mut last_rx_ns = opened_ns;
        let mut imu_since_hb = 0u64;
        // The autopilot's last sign of life: a HEARTBEAT, IMU or RC from it.
        let mut last_alive_ns = opened_ns;
        let mut in_heartbeat_gap = false;
        let mut next_housekeeping = opened_ns;
        let mut next_stream_request = opened_ns;
        let mut rate_window = (opened_ns, 0u64);
        let mut timesync_sent_ns = 0u64;

        while !runtime::signals::stop_requested() {
            let now = monotonic_ns();
            if now >= next_housekeeping {
                next_housekeeping = now + 1_000_000_000;
                if link.can_send() {
                    let _ = link.send(encoder.encode(&messages::heartbeat_companion()));
                    timesync_sent_ns = now;
                    let _ = link.send(encoder.encode(&messages::timesync(0, now as i64)));
                }
                let elapsed = (now - rate_window.0) as f64 / 1e9;
                if elapsed > 0.5 {
                    status.imu_rate_hz = rate_window.1 as f64 / elapsed;
                }
                rate_window = (now, 0);
                status.counters = stage.counters;
                status.parser = parser.stats();
                status.autopilot_commands = commands.status.clone();
                status_file.write(now, &status);
            }
            // Checked every wake-up (at least every 100 ms), not only at the
            // 1 Hz housekeeping: a sub-second timeout must mean what it says.
            if now.saturating_sub(last_alive_ns) > hb_timeout_ns {
                let why = format!(
                    "autopilot silent: no HEARTBEAT for {} ms, no IMU or RC for {} ms, last byte {} ms ago",
                    now.saturating_sub(last_hb_ns) / 1_000_000,
                    now.saturating_sub(last_alive_ns) / 1_000_000,
                    now.saturating_sub(last_rx_ns) / 1_000_000,
                );
                log("ingest", &format!("{why}: reconnecting"));
                status.last_reconnect = Some(why);
                status.reconnects += 1;
                continue 'connect;
            }
            if now.saturating_sub(last_hb_ns) > hb_timeout_ns && !in_heartbeat_gap {
                in_heartbeat_gap = true;
                status.heartbeat_gaps += 1;
                log(
                    "ingest",
                    &format!(
                        "no autopilot HEARTBEAT for {} ms while {imu_since_hb} IMU frames arrived: a lossy link, staying connected",
                        now.saturating_sub(last_hb_ns) / 1_000_000
                    ),
                );
            }
            // Ask for the streams until they arrive at the configured rate.
            if now >= next_stream_request
                && link.can_send()
                && status.imu_rate_hz < 0.9 * config.link.imu_stream_hz
            {
                next_stream_request = now + 2_000_000_000;
                status.stream_requests += 1;
                let _ = link.send(encoder.encode(&messages::set_message_interval(
                    ids::HIGHRES_IMU,
                    config.link.imu_stream_hz,
                    ts,
                    tc,
                )));
                let _ = link.send(encoder.encode(&messages::set_message_interval(
                    ids::RC_CHANNELS,
                    config.link.rc_stream_hz,
                    ts,
                    tc,
                )));
                let _ = link.send(encoder.encode(&messages::set_message_interval(
                    ids::SERVO_OUTPUT_RAW,
                    config.link.servo_stream_hz,
                    ts,
                    tc,
                )));
            }

            // Setpoints stopped (the actuator is down): no mode request on them.
            if now.saturating_sub(last_actuator_ns) > 200_000_000 {
                commands.actuator(stack_armed, false, now, latest_imu_time_us);
            }
            if link.can_send() {
                if let Some(m) = commands.poll(now, latest_imu_time_us) {
                    let _ = link.send(encoder.encode(&m));
                }
            }
            // Copied (it holds a String) only when something happened or
            // at the 1 Hz housekeeping, not per frame.
            if commands.status.last_event != status.autopilot_commands.last_event {
                log("ingest", &commands.status.last_event);
                status.autopilot_commands = commands.status.clone();
            }

            let wait = Duration::from_nanos(next_housekeeping.saturating_sub(now).min(100_000_000));
            let n = match link.recv(&mut buf, wait) {
                Ok(n) => n,
                Err(e) => {
                    log("ingest", &format!("link error: {e}; reconnecting"));
                    status.last_reconnect = Some(format!("link error: {e}"));
                    status.reconnects += 1;
                    continue 'connect;
                }
            };
            if n == 0 {
                continue;
            }
            let rx_ns = monotonic_ns();
            let rx_gap_ms = rx_ns.saturating_sub(last_rx_ns) as f64 / 1e6;
            status.longest_rx_gap_ms = status.longest_rx_gap_ms.max(rx_gap_ms);
            last_rx_ns = rx_ns;
            // The commands sent so far, before the outputs that answer them.
            let _ = act_sub.drain_events();
            while let Ok(Some(a)) = act_sub.receive() {
                // px4_rates: the outputs are the autopilot's own rate
                // controller's, not ours to compare (no history: no verdict).
                if !rates_backend {
                    readback.command(a.trace.sensor_time_us, latest_imu_time_us, a.pwm_us);
                }
                stack_armed = a.flags & ipc_types::actuator_flags::ARMED != 0;
                last_actuator_ns = rx_ns;
                commands.actuator(stack_armed, true, rx_ns, latest_imu_time_us);
            }
            parser.push(&buf[..n], |h, msg| match msg {
                MavMessage::HIGHRES_IMU(_) | MavMessage::RC_CHANNELS(_)
                    if !stage.from_target(h.system_id, h.component_id, None) => {}
                MavMessage::HEARTBEAT(hb)
                    if !stage.from_target(
                        h.system_id,
                        h.component_id,
                        Some(
                            hb.autopilot
                                != mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_INVALID,
                        ),
                    ) => {}
                MavMessage::HIGHRES_IMU(d) => {
                    let f = messages::read_highres_imu(&d);
                    latest_imu_time_us = latest_imu_time_us.max(f.time_usec);
                    last_alive_ns = rx_ns;
                    if let Some(s) = stage.imu(&f, rx_ns, monotonic_ns()) {
                        rate_window.1 += 1;
                        imu_since_hb += 1;
                        if imu_pub.publish(&s).is_err() {
                            status.publish_errors += 1;
                        }
                        if let Some(off) = status.clock_offset_us {
                            status.link_latency_us_last =
                                Some(rx_ns as f64 / 1e3 - (f.time_usec as f64 - off));
                        }
                    }
                }
                MavMessage::RC_CHANNELS(d) => {
                    last_alive_ns = rx_ns;
                    let ch = messages::read_rc_channels(&d);
                    let mut s = stage.rc(
                        &ch,
                        d.chancount,
                        d.rssi,
                        d.time_boot_ms,
                        rx_ns,
                        monotonic_ns(),
                    );
                    if commands.wants_stack_disarmed() {
                        s.flags |= ipc_types::rc_flags::AUTOPILOT_DISARMED;
                    }
                    // Silent: nobody waits on RC (the controller reads it
                    // when the attitude wakes it), and an unread
                    // notification costs each of its readers a drain.
                    if rc_pub.publish_silent(&s).is_err() {
                        status.publish_errors += 1;
                    }
                }
                MavMessage::HEARTBEAT(hb) => {
                    last_hb_ns = rx_ns;
                    last_alive_ns = rx_ns;
                    imu_since_hb = 0;
                    in_heartbeat_gap = false;
                    status.autopilot_heartbeats += 1;
                    status.autopilot_armed = messages::heartbeat_armed(&hb);
                    stage.heartbeat(status.autopilot_armed);
                    commands.heartbeat(hb.autopilot, hb.custom_mode, status.autopilot_armed);
                }
                MavMessage::TIMESYNC(t) if t.tc1 != 0 && t.ts1 as u64 == timesync_sent_ns => {
                    // NTP-style: the autopilot's clock read at the midpoint.
                    let rtt_ns = rx_ns.saturating_sub(timesync_sent_ns) as f64;
                    let mid_ns = timesync_sent_ns as f64 + rtt_ns / 2.0;
                    status.timesync_rtt_us = Some(rtt_ns / 1e3);
                    status.clock_offset_us = Some((t.tc1 as f64 - mid_ns) / 1e3);
                }
                MavMessage::SERVO_OUTPUT_RAW(d) => {
                    let outputs = messages::read_servo_output_raw(&d);
                    status.last_servo_output_us = outputs;
                    let t = widen_time_us(d.time_usec, latest_imu_time_us);
                    let v = readback.check(t, &outputs, rx_ns);
                    note_readback(status.readback_flags, &v);
                    status.readback_flags = v.flags;
                    status.readback = readback.counters;
                    if readback_pub.publish_silent(&v).is_err() {
                        status.publish_errors += 1;
                    }
                }
                MavMessage::STATUSTEXT(d) => {
                    let text = messages::statustext_str(&d);
                    log("autopilot", &text);
                    if status.autopilot_messages.len() < 200 {
                        status.autopilot_messages.push(text);
                    }
                }
                MavMessage::COMMAND_ACK(a) => {
                    commands.ack(a.command, a.result);
                    if a.result != mavlink::dialects::common::MavResult::MAV_RESULT_ACCEPTED {
                        log(
                            "ingest",
                            &format!("autopilot refused {:?}: {:?}", a.command, a.result),
                        );
                    }
                }
                _ => {}
            });
        }
    }
    status.counters = stage.counters;
    status.parser = parser.stats();
    status_file.write(monotonic_ns(), &status);
    Ok(())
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
