//! The logger process: every sample of a flight into a ULog file
//! ([`flight_report::ulog`]), off the hot path.
//!
//! The topics (IMU, RC, attitude, control, actuator, truth when a simulator
//! publishes it, parameters, the autopilot's state) are polled at
//! `logger.poll_hz` — shared-memory reads, never a wait on a publisher's
//! event, so the 1 kHz loop pays nothing for this reader — and encoded into chunks that a writer thread
//! appends to the file. A slow or full disk never blocks the polling: a
//! chunk that does not fit the writer's queue, or that the disk refuses, is
//! dropped, counted (`bytes_lost` in the status file, which the telemetry
//! process reports as a STATUSTEXT) and marked in the file with a ULog
//! dropout. Timestamps are the autopilot's time of the IMU sample each row
//! descends from (µs), so every topic shares one clock.

mod schema;
mod writer;

pub use schema::{formats, ids, max_thrust_n, RowEncoder};

use std::path::{Path, PathBuf};

use clap::Args;
use ipc_types::{
    ActuatorSample, AttitudeSample, AutopilotSample, ControlSample, ImuSample, ParamSample,
    RcSample, TopicSubscriber, TruthSample, QUEUE_DEEPEST,
};
use serde::Serialize;

use super::common::{log, ProcessArgs, StatusFile};
use super::telemetry::{cpu_time_s, FlightEvent, FlightEvents};
use crate::error::CliError;
use flight_report::ulog::WriterStats;
use flight_settings::config::Config;
use flight_settings::params::PARAMS;
use ipc_types::monotonic_ns;
use writer::Outlet;

#[derive(Debug, Clone, Args)]
pub struct LoggerArgs {
    #[command(flatten)]
    pub common: ProcessArgs,
    /// The ULog file to write; an existing file is never overwritten
    /// (`-1`, `-2`, … are appended to the name)
    #[arg(long, default_value = "flight.ulg")]
    pub output: PathBuf,
}

/// Counts per topic.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct TopicCounts {
    pub imu: u64,
    pub rc: u64,
    pub attitude: u64,
    pub control: u64,
    pub actuator: u64,
    pub truth: u64,
    pub params: u64,
    pub autopilot: u64,
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct LoggerStatus {
    pub role: &'static str,
    pub file: String,
    pub rows: TopicCounts,
    /// IMU samples missing from the sequence (the 32-deep queue overflowed).
    pub imu_gaps: u64,
    pub events: u64,
    /// Everything lost: chunks the disk refused plus chunks the writer's
    /// queue had no room for, bytes.
    pub bytes_lost: u64,
    pub chunks_dropped_queue_full: u64,
    pub writer: WriterStats,
    pub last_write_error: Option<String>,
    pub receive_errors: u64,
    pub cpu_s: f64,
    pub wall_s: f64,
}

/// A path that does not exist yet: `flight.ulg`, `flight-1.ulg`, …
/// (devices such as /dev/full are used as they are).
pub fn fresh_path(p: &Path) -> PathBuf {
    if !p.is_file() {
        return p.to_path_buf();
    }
    let stem = p
        .file_stem()
        .map_or("flight".into(), |s| s.to_string_lossy().into_owned());
    let ext = p.extension().map(|e| e.to_string_lossy().into_owned());
    for i in 1.. {
        let name = match &ext {
            Some(e) => format!("{stem}-{i}.{e}"),
            None => format!("{stem}-{i}"),
        };
        let c = p.with_file_name(name);
        if !c.exists() {
            return c;
        }
    }
    unreachable!("an unbounded range ends only by returning")
}

pub fn run(args: &LoggerArgs) -> Result<(), CliError> {
    let config = args.common.load_config()?;
    flight_runtime::signals::install();
    for w in flight_runtime::rt::apply(&config.processes.logger).warnings {
        log("logger", &w);
    }
    let path = fresh_path(&args.output);
    // owner-only (0600), like the status files: a flight log of the vehicle
    let file = super::common::owner_only_file(&path)
        .map_err(|e| CliError::context(format!("cannot open {}", path.display()), e))?;
    let (node, _) = flight_runtime::node::create(&format!("logger-{}", std::process::id()))
        .map_err(CliError::runtime)?;
    let mut inputs = Inputs::open(&node, &config.instance()).map_err(CliError::runtime)?;
    let period_ns = (1e9 / config.logger.poll_hz) as u64;
    let mut logger = Logger::new(config, args, &path, file);
    logger.status_file.write(monotonic_ns(), &logger.status);
    log("logger", &format!("writing {}", path.display()));
    let mut ticker = flight_runtime::ticker::Ticker::new(period_ns);
    loop {
        let stopping = flight_runtime::signals::stop_requested();
        if !stopping {
            ticker.wait();
        }
        logger.cycle(&mut inputs, stopping);
        if stopping {
            break;
        }
    }
    logger.finish();
    Ok(())
}

/// The logged topics and the samples read from them this cycle.
struct Inputs {
    imu_sub: TopicSubscriber<ImuSample>,
    rc_sub: TopicSubscriber<RcSample>,
    att_sub: TopicSubscriber<AttitudeSample>,
    ctl_sub: TopicSubscriber<ControlSample>,
    act_sub: TopicSubscriber<ActuatorSample>,
    truth_sub: TopicSubscriber<TruthSample>,
    params_sub: TopicSubscriber<ParamSample>,
    autopilot_sub: TopicSubscriber<AutopilotSample>,
    imu: Vec<ImuSample>,
    rc: Vec<RcSample>,
    att: Vec<AttitudeSample>,
    ctl: Vec<ControlSample>,
    act: Vec<ActuatorSample>,
    truth: Vec<TruthSample>,
    prm: Vec<ParamSample>,
    autopilot: Vec<AutopilotSample>,
}

impl Inputs {
    fn open(
        node: &iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
        instance: &str,
    ) -> Result<Self, ipc_types::TopicError> {
        let rc_sub = TopicSubscriber::open_polled(node, instance, QUEUE_DEEPEST)?;
        let att_sub = TopicSubscriber::open_polled(node, instance, QUEUE_DEEPEST)?;
        let ctl_sub = TopicSubscriber::open_polled(node, instance, QUEUE_DEEPEST)?;
        let act_sub = TopicSubscriber::open_polled(node, instance, QUEUE_DEEPEST)?;
        let truth_sub = TopicSubscriber::open_polled(node, instance, QUEUE_DEEPEST)?;
        let params_sub = TopicSubscriber::open_polled(node, instance, QUEUE_DEEPEST)?;
        let autopilot_sub = TopicSubscriber::open_polled(node, instance, QUEUE_DEEPEST)?;
        // Last: the launcher takes a second IMU subscriber as "the logger is wired".
        let imu_sub = TopicSubscriber::open_polled(node, instance, QUEUE_DEEPEST)?;
        Ok(Self {
            imu_sub,
            rc_sub,
            att_sub,
            ctl_sub,
            act_sub,
            truth_sub,
            params_sub,
            autopilot_sub,
            imu: vec![],
            rc: vec![],
            att: vec![],
            ctl: vec![],
            act: vec![],
            truth: vec![],
            prm: vec![],
            autopilot: vec![],
        })
    }

    /// Reads everything published since the last cycle; returns the
    /// receive errors.
    fn drain(&mut self) -> u64 {
        let mut errors = 0;
        drain(&self.imu_sub, &mut self.imu, &mut errors);
        drain(&self.rc_sub, &mut self.rc, &mut errors);
        drain(&self.att_sub, &mut self.att, &mut errors);
        drain(&self.ctl_sub, &mut self.ctl, &mut errors);
        drain(&self.act_sub, &mut self.act, &mut errors);
        drain(&self.truth_sub, &mut self.truth, &mut errors);
        drain(&self.params_sub, &mut self.prm, &mut errors);
        drain(&self.autopilot_sub, &mut self.autopilot, &mut errors);
        errors
    }

    /// The earliest and latest sample time read, µs (`lo > hi`: none).
    fn time_span(&self) -> (u64, u64) {
        let times = self
            .imu
            .iter()
            .map(|s| s.trace.sensor_time_us)
            .chain(self.rc.iter().map(|s| s.sensor_time_us))
            .chain(self.att.iter().map(|s| s.trace.sensor_time_us))
            .chain(self.ctl.iter().map(|s| s.trace.sensor_time_us))
            .chain(self.act.iter().map(|s| s.trace.sensor_time_us))
            .chain(self.truth.iter().map(|s| s.sim_time_us));
        times.fold((u64::MAX, 0), |(a, b), t| (a.min(t), b.max(t)))
    }
}

fn drain<T: ipc_types::TopicSample>(sub: &TopicSubscriber<T>, out: &mut Vec<T>, errors: &mut u64) {
    loop {
        match sub.receive() {
            Ok(Some(s)) => out.push(s),
            Ok(None) => return,
            Err(e) => {
                *errors += 1;
                if *errors < 10 {
                    log("logger", &e.to_string());
                }
            }
        }
    }
}

/// The encoder, the writer and what the log has seen so far.
struct Logger {
    config: Config,
    rows: RowEncoder,
    outlet: Outlet,
    chunk_bytes: usize,
    ver_hw: &'static str,
    events: FlightEvents,
    pending: Vec<FlightEvent>,
    /// The definitions are written (the first timestamped sample came).
    started: bool,
    /// The log's start time, µs (the first sample's).
    started_us: u64,
    now_us: u64,
    last_imu_seq: Option<u64>,
    last_params: Option<ParamSample>,
    next_flush_ns: u64,
    started_ns: u64,
    cpu0: f64,
    status: LoggerStatus,
    status_file: StatusFile,
}

impl Logger {
    fn new(config: Config, args: &LoggerArgs, path: &Path, file: std::fs::File) -> Self {
        let lc = &config.logger;
        let chunk_bytes = lc.chunk_kib as usize * 1024;
        let outlet = Outlet::spawn(file, lc.queue_chunks as usize);
        let rows = RowEncoder::new(lc.px4_topics, max_thrust_n(&config), chunk_bytes + 4096);
        // The thesis's vehicle flies a Pixhawk 4 (PX4's board name FMU v5).
        let ver_hw = if config.link.url == "sim" {
            "SITL"
        } else {
            "PX4_FMU_V5"
        };
        let started_ns = monotonic_ns();
        Self {
            config,
            rows,
            outlet,
            chunk_bytes,
            ver_hw,
            events: FlightEvents::default(),
            pending: vec![],
            started: false,
            started_us: 0,
            now_us: 0,
            last_imu_seq: None,
            last_params: None,
            next_flush_ns: started_ns + 1_000_000_000,
            started_ns,
            cpu0: cpu_time_s(),
            status: LoggerStatus {
                role: "logger",
                file: path.display().to_string(),
                ..LoggerStatus::default()
            },
            status_file: StatusFile::new(args.common.status_file.as_deref()),
        }
    }

    /// One poll: read, encode, hand full chunks to the writer, and once a
    /// second flush and write the status.
    fn cycle(&mut self, inputs: &mut Inputs, stopping: bool) {
        self.status.receive_errors += inputs.drain();
        let (lo, hi) = inputs.time_span();
        // Parameters alone (published before the flight) wait for the first
        // timestamped sample, which sets the log's start time.
        let any = lo <= hi || (stopping && !inputs.prm.is_empty());
        if any && !self.started {
            let start_us = if lo <= hi { lo } else { self.now_us };
            self.rows.definitions(start_us, &self.config, self.ver_hw);
            self.started_us = start_us;
            self.outlet.send(&mut self.rows, true, true);
            self.started = true;
        }
        if any {
            if self.rows.enc.is_empty() {
                self.outlet.open_chunk(&mut self.rows);
            }
            if lo <= hi {
                self.now_us = self.now_us.max(hi);
                self.outlet.extend_span(lo, hi);
            }
            self.encode(inputs);
        }
        let now = monotonic_ns();
        if self.rows.enc.len() >= self.chunk_bytes
            || (now >= self.next_flush_ns && !self.rows.enc.is_empty())
            || stopping
        {
            self.outlet.send(&mut self.rows, false, stopping);
        }
        if now >= self.next_flush_ns || stopping {
            self.next_flush_ns = now + 1_000_000_000;
            self.write_status(now);
        }
    }

    /// The rows of this cycle's samples, with the flight events they show.
    fn encode(&mut self, inputs: &mut Inputs) {
        let rows = &mut self.status.rows;
        for s in inputs.imu.drain(..) {
            if let Some(prev) = self.last_imu_seq {
                if s.trace.imu_seq > prev + 1 {
                    self.status.imu_gaps += s.trace.imu_seq - prev - 1;
                }
            }
            self.last_imu_seq = Some(s.trace.imu_seq);
            rows.imu += 1;
            self.rows.imu(&s);
        }
        for s in inputs.rc.drain(..) {
            rows.rc += 1;
            self.rows.rc(&s);
        }
        for s in inputs.att.drain(..) {
            rows.attitude += 1;
            self.events.attitude(&s, &mut self.pending);
            self.rows.attitude(&s);
        }
        for s in inputs.ctl.drain(..) {
            rows.control += 1;
            self.events.control(&s, &mut self.pending);
            self.rows.control(&s);
        }
        for s in inputs.act.drain(..) {
            rows.actuator += 1;
            self.events.actuator(&s, &mut self.pending);
            self.rows.actuator(&s);
        }
        for s in inputs.truth.drain(..) {
            rows.truth += 1;
            self.rows.truth(&s);
        }
        for p in inputs.prm.drain(..) {
            self.status.rows.params += 1;
            self.rows.params(self.now_us, &p);
            self.param_changes(&p);
            self.last_params = Some(p);
        }
        // Before the first IMU sample its time is 0: the log's start then.
        for s in inputs.autopilot.drain(..) {
            self.status.rows.autopilot += 1;
            let t = s.sensor_time_us.max(self.started_us);
            self.rows.autopilot(&AutopilotSample {
                sensor_time_us: t,
                ..s
            });
        }
        for ev in self.pending.drain(..) {
            self.status.events += 1;
            self.rows.event(&ev);
        }
    }

    /// Parameter changes as ULog `P` messages (pyulog's
    /// changed_parameters) and a log line each.
    fn param_changes(&mut self, p: &ParamSample) {
        let Some(old) = &self.last_params else {
            return;
        };
        let (Ok(a), Ok(b)) = (
            flight_settings::params::apply_sample(&self.config, old),
            flight_settings::params::apply_sample(&self.config, p),
        ) else {
            return;
        };
        for d in PARAMS.iter() {
            let (x, y) = (d.get(&a), d.get(&b));
            if x != y {
                self.rows.enc.param_f32(d.name, y as f32);
                self.pending.push(FlightEvent {
                    time_us: self.now_us,
                    severity: super::telemetry::Severity::Info,
                    text: format!("{}: {x} -> {y} (revision {})", d.name, p.revision),
                });
            }
        }
    }

    fn write_status(&mut self, now: u64) {
        if let Some((stats, error)) = self.outlet.writer_stats() {
            self.status.writer = stats;
            self.status.last_write_error = error;
        }
        self.status.chunks_dropped_queue_full = self.outlet.chunks_dropped_queue_full;
        self.status.bytes_lost = self.status.writer.bytes_lost + self.outlet.queue_lost_bytes;
        self.status.cpu_s = cpu_time_s() - self.cpu0;
        self.status.wall_s = (now - self.started_ns) as f64 / 1e9;
        self.status_file.write(now, &self.status);
    }

    /// Waits for the writer, writes the last status, logs what was lost.
    fn finish(mut self) {
        self.outlet.finish();
        self.write_status(monotonic_ns());
        if self.status.bytes_lost > 0 {
            log(
                "logger",
                &format!(
                    "{} bytes of flight data lost ({})",
                    self.status.bytes_lost,
                    self.status
                        .last_write_error
                        .as_deref()
                        .unwrap_or("writer queue full")
                ),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flight_report::ulog::parse;
    use ipc_types::control_flags;
    use ipc_types::{Trace, LAYOUT_VERSION};

    #[test]
    fn every_format_matches_its_rows() {
        let c = Config::thesis_config();
        let mut r = RowEncoder::new(true, 50.0, 1 << 16);
        r.definitions(1000, &c, "SIM");
        let trace = Trace {
            imu_seq: 7,
            sensor_time_us: 1000,
            rx_ns: 5_000,
            hop_ns: [6_000, 8_000, 9_000, 0],
        };
        r.imu(&ImuSample {
            layout_version: LAYOUT_VERSION,
            trace,
            gyro_rad_s: [0.1, 0.2, 0.3],
            ..ImuSample::default()
        });
        r.rc(&RcSample::default());
        r.attitude(&AttitudeSample {
            trace,
            q: [1.0, 0.0, 0.0, 0.0],
            ..AttitudeSample::default()
        });
        r.control(&ControlSample {
            trace,
            thrust_n: 25.0,
            flags: control_flags::ARMED,
            ..ControlSample::default()
        });
        r.actuator(&ActuatorSample {
            trace,
            pwm_us: [1000, 1100, 1200, 1300],
            ..ActuatorSample::default()
        });
        r.truth(&TruthSample::default());
        r.params(1000, &flight_settings::params::to_sample(&c, 0, 0));
        let mut said = AutopilotSample {
            event: ipc_types::autopilot_events::STATUSTEXT
                | ipc_types::autopilot_events::COMMAND_ACK,
            sensor_time_us: 1000,
            armed: 1,
            severity: 2,
            command: 400,
            command_result: 4,
            ..AutopilotSample::default()
        };
        said.text[..13].copy_from_slice(b"PreArm: Gyros");
        r.autopilot(&said);
        let log = parse(r.enc.bytes()).unwrap();
        assert!(
            log.messages
                .contains(&(b'2', 1000, "autopilot: PreArm: Gyros".into())),
            "{:?}",
            log.messages
        );
        assert!(
            log.messages.iter().any(|m| m.0 == b'4'
                && m.2 == "autopilot refused MAV_CMD_COMPONENT_ARM_DISARM: MAV_RESULT_FAILED"),
            "{:?}",
            log.messages
        );
        assert_eq!(
            log.topic("autopilot").unwrap().column("armed").unwrap(),
            &[1.0]
        );
        for (_, f) in formats(true) {
            assert!(
                log.topic(&f.name).is_some_and(|t| t.len() == 1),
                "{}",
                f.name
            );
        }
        assert_eq!(log.info["sys_name"], "quadctl");
        assert_eq!(log.initial_params["ATT_PD_ALPHA"], 4.5);
        assert_eq!(
            log.topic("imu").unwrap().column("gyro_rad_s[2]").unwrap(),
            &[0.3]
        );
        let lat = log.topic("actuator").unwrap();
        assert_eq!(lat.column("hop_latency_us[2]").unwrap(), &[4.0]);
        assert!(lat.column("hop_latency_us[3]").unwrap()[0].is_nan());
        let sp = log.topic("vehicle_attitude_setpoint").unwrap();
        assert_eq!(sp.column("thrust_body[2]").unwrap(), &[-0.5]);
        let out = log.topic("actuator_outputs").unwrap();
        assert_eq!(out.column("output[3]").unwrap(), &[1300.0]);
        assert_eq!(
            log.topic("vehicle_status")
                .unwrap()
                .column("arming_state")
                .unwrap(),
            &[2.0]
        );
    }

    #[test]
    fn an_existing_log_is_never_overwritten() {
        let dir = std::env::temp_dir().join(format!("logger-fresh-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("flight.ulg");
        assert_eq!(fresh_path(&p), p);
        std::fs::write(&p, b"x").unwrap();
        assert_eq!(fresh_path(&p), dir.join("flight-1.ulg"));
        assert_eq!(fresh_path(Path::new("/dev/full")), Path::new("/dev/full"));
        let _ = std::fs::remove_dir_all(dir);
    }
}
