//! The process's loop: set-up, then one cycle at a time (wait for the
//! ground station or the next deadline, answer it, poll the topics, send
//! what is due), and the last status write at shutdown.

use std::path::PathBuf;
use std::time::Duration;

use ipc_types::{imu_valid, safe_state, ImuSample};
use mavlink::dialects::common::MavMessage;

use super::events::{controller_name, FlightEvent, FlightEvents, Severity};
use super::gcs_link::{open_link, GcsLink, Received};
use super::param_server::{Outbox, ParamServer, SaveTarget};
use super::simulink::{simulink_frame, simulink_values};
use super::status::{cpu_time_s, logger_bytes_lost, logger_loss_text, TelemetryStatus};
use super::streams::Streams;
use super::topics::{Latest, Topics};
use super::TelemetryArgs;
use crate::common::{log, StatusFile};
use crate::error::CliError;
use flight_link::messages::{self, fields, ImuFields};
use flight_link::{Link, LinkUrl};
use ipc_types::monotonic_ns;

/// The loop's state. (Fields drop in order: the links first, the topics
/// and their node last.)
pub(super) struct Telemetry {
    simulink: Option<Link>,
    simulink_url: Option<LinkUrl>,
    gcs: GcsLink,
    /// When a missing link is tried again.
    next_reopen_ns: u64,
    streams: Streams,
    server: ParamServer,
    status: TelemetryStatus,
    status_file: StatusFile,
    latest: Latest,
    events: FlightEvents,
    /// Events of this poll, on their way to `texts`.
    pending: Vec<FlightEvent>,
    /// STATUSTEXTs to send (kept while there is no link).
    texts: Vec<(Severity, String)>,
    text_id: u16,
    received: Vec<Received>,
    logger_status: Option<PathBuf>,
    /// 4 b ϖ_max²: the collective at full throttle, (3.4) with every motor at ϖ_max.
    max_thrust_n: f64,
    started_ns: u64,
    cpu0: f64,
    topics: Topics,
}

fn parse_url(key: &str, text: &str) -> Result<LinkUrl, CliError> {
    text.parse()
        .map_err(|e: flight_link::LinkError| CliError::Usage(format!("{key}: {e}")))
}

fn save_target(args: &TelemetryArgs) -> Option<SaveTarget> {
    let path = args.save_config.clone()?;
    let base = match &args.common.config {
        Some(c) => std::fs::canonicalize(c)
            .unwrap_or_else(|_| c.clone())
            .display()
            .to_string(),
        None => "default".into(),
    };
    Some(SaveTarget { path, base })
}

impl Telemetry {
    /// Loads the configuration, opens the topics (publishing the start
    /// parameters) and the links, and starts every stream now.
    pub(super) fn open(args: &TelemetryArgs) -> Result<Self, CliError> {
        let config = args.common.load_config()?;
        let t = &config.telemetry;
        let url = parse_url("telemetry.url", &t.url)?;
        let simulink_url = if t.simulink_url.is_empty() {
            None
        } else {
            Some(parse_url("telemetry.simulink_url", &t.simulink_url)?)
        };
        flight_runtime::signals::install();
        for w in flight_runtime::rt::apply(&config.processes.telemetry).warnings {
            log("telemetry", &w);
        }
        let topics = Topics::open(&config)?;
        let server = ParamServer::new(&config, save_target(args));
        topics.publish_params(&server.sample(monotonic_ns()));
        let status_file = StatusFile::new(args.common.status_file.as_deref());
        let status = TelemetryStatus {
            role: "telemetry",
            link: url.to_string(),
            system_id: t.system_id,
            component_id: t.component_id,
            signing: t.signing,
            ..TelemetryStatus::default()
        };
        let mut gcs = GcsLink::new(url, t)?;
        let max_thrust_n =
            4.0 * config.vehicle.thrust_coeff * config.vehicle.motor_max_rad_s.powi(2);

        let started_ns = monotonic_ns();
        let cpu0 = cpu_time_s();
        gcs.reopen();
        let simulink = simulink_url
            .as_ref()
            .and_then(|u| open_link(u, "telemetry.simulink_url", true));
        let streams = Streams::new(t, simulink_url.is_some(), monotonic_ns());
        Ok(Self {
            simulink,
            simulink_url,
            gcs,
            next_reopen_ns: started_ns + 1_000_000_000,
            streams,
            server,
            status,
            status_file,
            latest: Latest::default(),
            events: FlightEvents::default(),
            pending: vec![],
            texts: vec![],
            text_id: 0,
            received: vec![],
            logger_status: args.logger_status.clone(),
            max_thrust_n,
            started_ns,
            cpu0,
            topics,
        })
    }

    /// One pass of the loop. Without a link nothing is sent and the
    /// streams wait (texts are kept for when it opens).
    pub(super) fn cycle(&mut self) {
        let now = monotonic_ns();
        self.reopen_links(now);
        self.status.connected = self.gcs.is_open();

        // Sleep in the socket until the next stream is due or the ground
        // station says something.
        let next_due = self.streams.next_due(now);
        let wait = Duration::from_nanos(next_due.saturating_sub(now).min(100_000_000));
        self.gcs.receive(wait, &mut self.received, &mut self.status);
        let now = monotonic_ns();
        let mut out = Outbox::default();
        self.handle_received(now, &mut out);
        if let Some(p) = out.publish.take() {
            self.topics.publish_params(&p);
        }
        self.texts.append(&mut out.texts);

        if self.streams.poll.due(now) {
            self.poll_topics();
        }
        if self.streams.housekeeping.due(now) {
            self.housekeeping(now);
        }

        if !self.gcs.is_open() {
            return;
        }
        for m in &out.send {
            self.gcs.send(m, &mut self.status);
        }
        self.send_texts();
        self.send_streams(now);
    }

    /// Tries the missing links again, once a second.
    fn reopen_links(&mut self, now: u64) {
        let missing =
            !self.gcs.is_open() || (self.simulink.is_none() && self.simulink_url.is_some());
        if missing && now >= self.next_reopen_ns {
            self.next_reopen_ns = now + 1_000_000_000;
            self.gcs.reopen();
            if self.simulink.is_none() {
                self.simulink = self
                    .simulink_url
                    .as_ref()
                    .and_then(|u| open_link(u, "telemetry.simulink_url", true));
            }
        }
    }

    /// The ground station's messages of this cycle, to the parameter server.
    fn handle_received(&mut self, now: u64, out: &mut Outbox) {
        self.server.set_armed(self.latest.armed());
        // Taken for the loop and put back: no allocation, the capacity stays.
        let mut received = std::mem::take(&mut self.received);
        for (sys, comp, msg) in received.drain(..) {
            if let MavMessage::HEARTBEAT(_) = &msg {
                self.gcs_heartbeat(sys);
            }
            self.server.handle((sys, comp), &msg, now, out);
        }
        self.received = received;
    }

    fn gcs_heartbeat(&mut self, sys: u8) {
        self.status.gcs_heartbeats += 1;
        if self.status.gcs_system_id != Some(sys) {
            // A ground station that just connected missed the
            // events so far: tell it the state.
            if let Some(c) = &self.latest.ctl {
                self.texts.push((
                    Severity::Info,
                    format!("Controller: {}", controller_name(c.controller_id)),
                ));
            }
            if self.status.logger_bytes_lost > 0 {
                self.texts.push((
                    Severity::Warning,
                    logger_loss_text(self.status.logger_bytes_lost),
                ));
            }
        }
        self.status.gcs_system_id = Some(sys);
    }

    /// The topics' new samples; their events become STATUSTEXTs.
    fn poll_topics(&mut self) {
        self.topics.poll(
            &mut self.latest,
            &mut self.events,
            &mut self.pending,
            &mut self.status,
        );
        for e in self.pending.drain(..) {
            self.status.events += 1;
            self.status.last_event = e.text.clone();
            self.texts.push((e.severity, e.text));
        }
    }

    /// 1 Hz: the logger's losses, and the status file.
    fn housekeeping(&mut self, now: u64) {
        if let Some(p) = &self.logger_status {
            let lost = logger_bytes_lost(p);
            if lost > self.status.logger_bytes_lost {
                self.texts.push((Severity::Warning, logger_loss_text(lost)));
                self.status.logger_bytes_lost = lost;
            }
        }
        self.collect_status();
        self.status.wall_s = self.wall_s(now);
        self.status_file.write(now, &self.status);
    }

    /// The status counters kept elsewhere (server, parser, signing, CPU).
    fn collect_status(&mut self) {
        self.status.params_revision = self.server.revision();
        self.status.params = self.server.stats;
        self.status.parser = self.gcs.parser_stats();
        if let Some(s) = self.gcs.signature_stats() {
            self.status.signature = s;
        }
        self.status.cpu_s = cpu_time_s() - self.cpu0;
    }

    fn wall_s(&self, now: u64) -> f64 {
        (now - self.started_ns) as f64 / 1e9
    }

    /// The queued texts as STATUSTEXT (long ones in chunks), also logged.
    fn send_texts(&mut self) {
        for (sev, text) in self.texts.drain(..) {
            log("telemetry", &text);
            self.text_id = self.text_id.wrapping_add(1).max(1);
            for m in messages::statustext_chunks(sev.mav(), &text, self.text_id) {
                self.gcs.send(&m, &mut self.status);
            }
        }
    }

    /// The streams that are due, from the newest samples.
    fn send_streams(&mut self, now: u64) {
        let (latest, gcs, status) = (&self.latest, &mut self.gcs, &mut self.status);
        if self.streams.heartbeat.due(now) {
            let failsafe = latest
                .act
                .is_some_and(|a| a.safe_state != safe_state::NOMINAL);
            gcs.send(
                &messages::heartbeat_gcs_link(status.component_id, latest.armed(), failsafe),
                status,
            );
        }
        if self.streams.attitude.due(now) {
            if let Some(a) = &latest.att {
                let ms = (a.trace.sensor_time_us / 1000) as u32;
                gcs.send(&messages::attitude(ms, &a.euler_rad, &a.rate_rad_s), status);
                gcs.send(
                    &messages::attitude_quaternion(ms, &a.q, &a.rate_rad_s),
                    status,
                );
            }
        }
        if self.streams.target.due(now) {
            if let Some(c) = &latest.ctl {
                let ms = (c.trace.sensor_time_us / 1000) as u32;
                let m = messages::attitude_target(ms, &c.q_desired, c.thrust_n / self.max_thrust_n);
                gcs.send(&m, status);
            }
        }
        if self.streams.servo.due(now) {
            if let Some(a) = &latest.act {
                let mut pwm = [0u16; 8];
                pwm[..4].copy_from_slice(&a.pwm_us);
                let m = messages::servo_output_raw(a.trace.sensor_time_us as u32, &pwm);
                gcs.send(&m, status);
            }
        }
        if self.streams.imu.due(now) {
            if let Some(s) = &latest.imu {
                gcs.send(&messages::highres_imu(&imu_fields(s)), status);
            }
        }
        if self.streams.simulink.due(now) {
            self.send_simulink();
        }
    }

    /// One Simulink frame, once there is an attitude.
    fn send_simulink(&mut self) {
        let latest = &self.latest;
        if let (Some(s), Some(a)) = (self.simulink.as_mut(), &latest.att) {
            let frame = simulink_frame(&simulink_values(
                a,
                latest.ctl.as_ref(),
                latest.act.as_ref(),
            ));
            match s.send(&frame) {
                Ok(()) => self.status.simulink_frames += 1,
                Err(_) => self.status.send_errors += 1,
            }
        }
    }

    /// The last status write.
    pub(super) fn shutdown(&mut self) {
        self.collect_status();
        self.status.wall_s = self.wall_s(monotonic_ns());
        self.status_file.write(monotonic_ns(), &self.status);
    }
}

/// HIGHRES_IMU's fields from an IMU sample (only the valid ones flagged).
fn imu_fields(s: &ImuSample) -> ImuFields {
    let mut updated = 0;
    if s.valid & imu_valid::ACCEL != 0 {
        updated |= fields::ACCEL;
    }
    if s.valid & imu_valid::GYRO != 0 {
        updated |= fields::GYRO;
    }
    if s.valid & imu_valid::MAG_FRESH != 0 {
        updated |= fields::MAG;
    }
    ImuFields {
        time_usec: s.trace.sensor_time_us,
        accel_m_s2: s.accel_m_s2.map(|v| v as f32),
        gyro_rad_s: s.gyro_rad_s.map(|v| v as f32),
        mag_gauss: s.mag_gauss.map(|v| v as f32),
        temperature_c: 0.0,
        fields_updated: updated,
    }
}
