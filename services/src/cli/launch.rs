//! `quadctl launch`: the companion computer's entry point (the systemd unit
//! runs it). A preflight proves the vehicle is ready — configured cores
//! exist, real-time scheduling is permitted, the calibration is this
//! vehicle's, no pipeline of this instance is alive (a crashed one's stale
//! shared memory is removed), the serial device opens, the autopilot's
//! HEARTBEAT arrives, HIGHRES_IMU reaches the configured rate after
//! SET_MESSAGE_INTERVAL — then the four pipeline processes start under the
//! [`Supervisor`] (the same as `quadctl fly`, without the simulated Pixhawk)
//! and run until SIGINT/SIGTERM, with a status line and every restart shown.
//!
//! Each failed check ends the preflight at once with exit status 2 and the
//! reason (later checks depend on earlier ones: no device, no heartbeat).

use std::ops::ControlFlow;
use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::Args;
use mavlink::dialects::common::{MavCmd, MavMessage, MavResult};

use super::link_session::{self, AutopilotInfo, Session};
use super::CliError;
use crate::config::{Config, OutputBackend, ProcessPlacement};
use crate::link::messages;
use crate::link::LinkUrl;
use crate::process::common::read_status;
use crate::process::supervisor::{ChildSpec, EventKind, Role, Supervisor};
use crate::runtime::{self, monotonic_ns};

#[derive(Debug, Clone, Args)]
pub struct LaunchArgs {
    /// Configuration file (e.g. config/companion.toml) [default: the built-in config/default.toml]
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override one key, e.g. --set link.url="serial:/dev/ttyACM0:921600" (repeatable)
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// Run the checks only, then exit (0: ready, 2: a check failed)
    #[arg(long)]
    pub preflight_only: bool,
    /// Where the logs, status files and the effective configuration go
    /// [default: runs/launch-<timestamp>]
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Seconds between status lines
    #[arg(long, default_value_t = 2.0)]
    pub status_interval_s: f64,
}

/// One preflight check's outcome.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Ok,
    Warn,
    Fail,
}

fn line(outcome: Outcome, name: &str, detail: &str) {
    let tag = match outcome {
        Outcome::Ok => "ok  ",
        Outcome::Warn => "warn",
        Outcome::Fail => "FAIL",
    };
    println!("  {tag}  {name:<14} {detail}");
}

/// Prints a check; a failure ends the preflight with exit status 2.
fn report(outcome: Outcome, name: &str, detail: String) -> Result<(), CliError> {
    line(outcome, name, &detail);
    if outcome == Outcome::Fail {
        println!("preflight failed: {name}");
        return Err(CliError::Usage(format!("preflight: {name}: {detail}")));
    }
    Ok(())
}

fn pipeline_placements(c: &Config) -> [(Role, &ProcessPlacement); 4] {
    let p = &c.processes;
    [
        (Role::Ingest, &p.ingest),
        (Role::Estimator, &p.estimator),
        (Role::Controller, &p.controller),
        (Role::Actuator, &p.actuator),
    ]
}

/// Whether a thread may be pinned to `core`, tried on a short-lived thread
/// (an isolated core or one outside systemd's CPUAffinity= can still be
/// chosen; a cgroup's cpuset cannot be left).
pub fn can_pin(core: usize) -> bool {
    std::thread::spawn(move || core_affinity::set_for_current(core_affinity::CoreId { id: core }))
        .join()
        .unwrap_or(false)
}

/// The configured cores that do not exist or that a process may not be
/// pinned to.
pub fn core_problems(c: &Config, online: usize, can_pin: impl Fn(usize) -> bool) -> Vec<String> {
    let mut out = vec![];
    for (role, pl) in pipeline_placements(c) {
        if pl.core < 0 {
            continue;
        }
        let core = pl.core as usize;
        if core >= online {
            out.push(format!(
                "processes.{}.core = {core}, but this machine has {online} online core(s) (0–{})",
                role.name(),
                online.saturating_sub(1)
            ));
        } else if !can_pin(core) {
            out.push(format!(
                "processes.{}.core = {core}: pinning there is refused (the cgroup's cpuset, systemd AllowedCPUs=?)",
                role.name()
            ));
        }
    }
    out
}

/// Tries SCHED_FIFO at `priority` on a short-lived thread: the definitive
/// answer (root without CAP_SYS_NICE, RLIMIT_RTPRIO, a cgroup without
/// real-time budget all refuse here exactly as they would in the pipeline).
pub fn probe_fifo(priority: u8) -> Result<(), String> {
    std::thread::spawn(move || {
        use thread_priority::*;
        let p = ThreadPriorityValue::try_from(priority.clamp(1, 99))
            .map(ThreadPriority::Crossplatform)
            .map_err(|e| format!("{e:?}"))?;
        set_thread_priority_and_policy(
            thread_native_id(),
            p,
            ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
        )
        .map_err(|e| format!("{e:?}"))
    })
    .join()
    .unwrap_or_else(|_| Err("the probe thread panicked".into()))
}

fn rlimit(resource: libc::__rlimit_resource_t) -> Option<u64> {
    // SAFETY: getrlimit writes the struct it is given.
    unsafe {
        let mut r: libc::rlimit = core::mem::zeroed();
        (libc::getrlimit(resource, &mut r) == 0).then_some(r.rlim_cur as u64)
    }
}

/// The calibration keys that still hold no value for this vehicle: all zero
/// / identity (never calibrated), or the shipped values of
/// config/default.toml (the simulated vehicle's biases, the thesis's (4.16)
/// and Table 5.1), each with the command that fixes it.
pub fn calibration_problems(c: &Config) -> Vec<String> {
    let d = Config::default_config();
    let (ca, da) = (&c.calibration, &d.calibration);
    let mut out = vec![];
    if ca.gyro_bias_rad_s == [0.0; 3] || ca.gyro_bias_rad_s == da.gyro_bias_rad_s {
        out.push("calibration.gyro_bias_rad_s (quadctl calibrate gyro)".to_string());
    }
    if ca.accel_bias_m_s2 == [0.0; 3] || ca.accel_bias_m_s2 == da.accel_bias_m_s2 {
        out.push("calibration.accel_bias_m_s2 (quadctl calibrate accel)".into());
    }
    let identity = ca.mag_scale == [1.0; 3]
        && ca.mag_misalignment_rad == [0.0; 3]
        && ca.mag_offset == [0.0; 3];
    let shipped = ca.mag_scale == da.mag_scale
        && ca.mag_misalignment_rad == da.mag_misalignment_rad
        && ca.mag_offset == da.mag_offset;
    if identity || shipped {
        out.push("calibration.mag_* (quadctl calibrate mag)".into());
    }
    let rc = &c.rc;
    let drc = &d.rc;
    let same = |a: &crate::config::RcChannel, b: &crate::config::RcChannel| {
        (a.min_us, a.trim_us, a.max_us) == (b.min_us, b.trim_us, b.max_us)
    };
    if same(&rc.roll, &drc.roll)
        && same(&rc.pitch, &drc.pitch)
        && same(&rc.yaw, &drc.yaw)
        && same(&rc.throttle, &drc.throttle)
    {
        out.push("rc.* still Table 5.1's transmitter (quadctl calibrate rc)".into());
    }
    if (c.pwm.min_us, c.pwm.max_us) == (d.pwm.min_us, d.pwm.max_us) {
        out.push("pwm.min_us/max_us still Table 5.1's (quadctl calibrate esc)".into());
    }
    out
}

/// HIGHRES_IMU rate from the autopilot's own timestamps, in windows of
/// wall time: the median window, so one stall of this machine (or of the
/// host of a VM) does not decide the check.
#[derive(Debug, Default)]
struct RateMeter {
    window_ns: u64,
    start_ns: u64,
    windows: Vec<(u64, u64, u64)>,
}

impl RateMeter {
    fn new(window: Duration, start_ns: u64) -> Self {
        Self {
            window_ns: window.as_nanos() as u64,
            start_ns,
            windows: vec![],
        }
    }

    fn push(&mut self, rx_ns: u64, time_usec: u64) {
        let w = (rx_ns.saturating_sub(self.start_ns) / self.window_ns) as usize;
        if self.windows.len() <= w {
            self.windows.resize(w + 1, (0, u64::MAX, 0));
        }
        let e = &mut self.windows[w];
        e.0 += 1;
        e.1 = e.1.min(time_usec);
        e.2 = e.2.max(time_usec);
    }

    fn rates_hz(&self) -> Vec<f64> {
        self.windows
            .iter()
            .map(|&(n, lo, hi)| {
                if n >= 2 && hi > lo {
                    (n - 1) as f64 * 1e6 / (hi - lo) as f64
                } else {
                    0.0
                }
            })
            .collect()
    }

    fn median_hz(&self) -> f64 {
        let mut r = self.rates_hz();
        if r.is_empty() {
            return 0.0;
        }
        r.sort_by(f64::total_cmp);
        r[r.len() / 2]
    }
}

/// MAVLink 2 frame sizes of the streams (PLATFORM-NOTES), bytes.
const HIGHRES_IMU_BYTES: f64 = 74.0;
const RC_CHANNELS_BYTES: f64 = 54.0;
const SERVO_OUTPUT_RAW_BYTES: f64 = 24.0;

/// What the link checks measured.
#[derive(Debug, Clone, Default)]
pub struct StreamReport {
    pub imu_before_hz: f64,
    pub imu_hz: f64,
    pub rc_hz: f64,
    pub servo_hz: f64,
    pub imu_interval_ack: Option<MavResult>,
}

/// The whole preflight. Returns the effective configuration when it passed.
pub fn preflight(config: &Config, config_name: &str) -> Result<(), CliError> {
    let instance = config.instance();
    println!("preflight of instance {instance:?} ({config_name})");

    let url = match link_session::link_url(config) {
        Ok(u) => u,
        Err(e) => return report(Outcome::Fail, "link URL", e.to_string()),
    };
    report(Outcome::Ok, "link URL", url.to_string())?;

    // ---- this machine ----
    let online = runtime::rt::num_cpus_online();
    let problems = core_problems(config, online, can_pin);
    if !problems.is_empty() {
        return report(Outcome::Fail, "CPU cores", problems.join("; "));
    }
    let placed: Vec<String> = pipeline_placements(config)
        .iter()
        .map(|(r, p)| {
            format!(
                "{}→{}",
                r.name(),
                if p.core < 0 {
                    "any".into()
                } else {
                    p.core.to_string()
                }
            )
        })
        .collect();
    report(
        Outcome::Ok,
        "CPU cores",
        format!("{} ({online} online, pinning permitted)", placed.join(" ")),
    )?;

    let prio = pipeline_placements(config)
        .iter()
        .map(|(_, p)| p.priority)
        .max()
        .unwrap_or(0);
    if prio == 0 {
        report(
            Outcome::Warn,
            "real time",
            "every processes.*.priority is 0: normal scheduling".into(),
        )?;
    } else {
        let rtprio = rlimit(libc::RLIMIT_RTPRIO).map_or("?".to_string(), |r| {
            if r == libc::RLIM_INFINITY {
                "unlimited".into()
            } else {
                r.to_string()
            }
        });
        match probe_fifo(prio) {
            Ok(()) => report(Outcome::Ok, "real time", format!("SCHED_FIFO {prio} permitted (RLIMIT_RTPRIO {rtprio})"))?,
            Err(e) => {
                return report(
                    Outcome::Fail,
                    "real time",
                    format!(
                        "SCHED_FIFO {prio} refused ({e}; RLIMIT_RTPRIO {rtprio}): run as the systemd unit \
                         (LimitRTPRIO=99) or with CAP_SYS_NICE, or set processes.*.priority = 0"
                    ),
                )
            }
        }
        let memlock = rlimit(libc::RLIMIT_MEMLOCK);
        // SAFETY: geteuid takes nothing.
        let root = unsafe { libc::geteuid() } == 0;
        if root || memlock == Some(libc::RLIM_INFINITY) {
            report(Outcome::Ok, "memory lock", "mlockall permitted".into())?;
        } else {
            report(
                Outcome::Warn,
                "memory lock",
                format!(
                    "RLIMIT_MEMLOCK {} kB: mlockall may fail, page faults add latency (LimitMEMLOCK=infinity)",
                    memlock.unwrap_or(0) / 1024
                ),
            )?;
        }
    }

    let cal = calibration_problems(config);
    if !cal.is_empty() {
        return report(
            Outcome::Fail,
            "calibration",
            format!("not this vehicle's: {}", cal.join(", ")),
        );
    }
    report(
        Outcome::Ok,
        "calibration",
        "gyro, accel, mag, rc and esc values present".into(),
    )?;

    let shm = link_session::instance_in_use(&instance);
    if !shm.live_nodes.is_empty() {
        return report(
            Outcome::Fail,
            "shared memory",
            format!(
                "instance {instance:?} is in use by live node(s) {}: another pipeline runs (systemctl stop quadrotor), \
                 or pick another pipeline.instance",
                shm.live_nodes.join(", ")
            ),
        );
    }
    let removed = match runtime::node::create(&format!("preflight-{}", std::process::id())) {
        Ok((_node, removed)) => removed,
        Err(e) => return report(Outcome::Fail, "shared memory", e.to_string()),
    };
    let after = link_session::instance_in_use(&instance);
    if after.dead_nodes > 0 {
        return report(
            Outcome::Fail,
            "shared memory",
            format!(
                "{} dead node(s) on {instance:?}/* could not be removed (permissions of /dev/shm/iox2_*, /tmp/iceoryx2?)",
                after.dead_nodes
            ),
        );
    }
    let detail = if shm.services == 0 {
        format!("nothing of {instance:?} left ({removed} stale node(s) of others removed)")
    } else {
        format!(
            "no live node on {instance:?}/*; the remains of a dead pipeline removed ({} service(s) before, {} after, \
             {removed} stale node(s))",
            shm.services, after.services
        )
    };
    report(Outcome::Ok, "shared memory", detail)?;

    // ---- the link ----
    if let LinkUrl::Serial { device, .. } = &url {
        if let Err(e) = check_device(device) {
            return report(Outcome::Fail, "device", e);
        }
    }
    let mut session = match Session::open(&url, config) {
        Ok(s) => s,
        Err(e) => {
            return report(
                Outcome::Fail,
                "device",
                format!("{e} (permissions: the dialout group?)"),
            )
        }
    };
    report(Outcome::Ok, "device", format!("{url} opens"))?;

    let timeout = Duration::from_millis(config.link.heartbeat_timeout_ms as u64);
    let started = monotonic_ns();
    let Some(ap) = session.wait_heartbeat(timeout)? else {
        return report(
            Outcome::Fail,
            "heartbeat",
            format!(
                "no autopilot HEARTBEAT within {:.1} s on {url}: check the wiring (TX↔RX, GND), the baud \
                 rate (SER_TEL2_BAUD), and that MAVLink runs on that port (MAV_1_CONFIG = TELEM 2)",
                timeout.as_secs_f64()
            ),
        );
    };
    check_autopilot(config, &ap, (monotonic_ns() - started) as f64 / 1e9)?;

    let streams = measure_streams(&mut session, config)?;
    check_streams(config, &url, &streams)?;
    check_timesync(&mut session)?;
    println!("preflight passed");
    Ok(())
}

fn check_device(device: &Path) -> Result<(), String> {
    use std::os::unix::fs::FileTypeExt;
    match std::fs::metadata(device) {
        Err(e) => Err(format!(
            "{}: {e} (is the cable plugged in? USB: /dev/ttyACM0 or /dev/serial/by-id/…; UART: enable it, e.g. \
             dtoverlay on a Raspberry Pi)",
            device.display()
        )),
        Ok(m) if !m.file_type().is_char_device() => Err(format!("{} is not a character device", device.display())),
        Ok(_) => Ok(()),
    }
}

fn check_autopilot(config: &Config, ap: &AutopilotInfo, after_s: f64) -> Result<(), CliError> {
    let what = format!(
        "{} (system {}, component {}), {}, after {after_s:.2} s",
        ap.name(),
        ap.system_id,
        ap.component_id,
        if ap.armed { "ARMED" } else { "disarmed" }
    );
    let t = config.link.target_system;
    if t != 0 && t != ap.system_id {
        return report(
            Outcome::Fail,
            "heartbeat",
            format!("{what}: link.target_system is {t} (MAV_SYS_ID / SYSID_THISMAV differ)"),
        );
    }
    use mavlink::dialects::common::MavAutopilot as A;
    let backend_ok = !matches!(
        (config.actuator.backend, ap.autopilot),
        (
            OutputBackend::Px4ActuatorTarget,
            A::MAV_AUTOPILOT_ARDUPILOTMEGA
        ) | (OutputBackend::ArdupilotRcOverride, A::MAV_AUTOPILOT_PX4)
    );
    if !backend_ok {
        return report(
            Outcome::Fail,
            "heartbeat",
            format!(
                "{what}: actuator.backend = {:?} does not drive {}",
                config.actuator.backend,
                ap.name()
            ),
        );
    }
    if ap.armed {
        return report(
            Outcome::Warn,
            "heartbeat",
            format!("{what}: the vehicle is armed"),
        );
    }
    report(Outcome::Ok, "heartbeat", what)
}

/// Measures the IMU stream before asking, asks (SET_MESSAGE_INTERVAL, as
/// ingest does), then measures HIGHRES_IMU, RC_CHANNELS and SERVO_OUTPUT_RAW.
pub fn measure_streams(session: &mut Session, config: &Config) -> Result<StreamReport, CliError> {
    let mut r = StreamReport::default();
    let t0 = monotonic_ns();
    let mut before = RateMeter::new(Duration::from_millis(500), t0);
    session.run_for(Duration::from_millis(600), |_, m, rx| {
        if let MavMessage::HIGHRES_IMU(d) = m {
            before.push(rx, d.time_usec);
        }
        ControlFlow::Continue(())
    })?;
    r.imu_before_hz = before.rates_hz().first().copied().unwrap_or(0.0);
    let l = &config.link;
    session
        .request_streams(l.imu_stream_hz, l.rc_stream_hz, l.servo_stream_hz)
        .map_err(|e| CliError::context("link", e))?;
    // Let the new rate settle, then four windows.
    session.run_for(Duration::from_millis(200), |_, _, _| {
        ControlFlow::Continue(())
    })?;
    let t1 = monotonic_ns();
    let mut after = RateMeter::new(Duration::from_millis(500), t1);
    let (mut rc, mut servo) = (0u64, 0u64);
    session.run_for(Duration::from_millis(2000), |_, m, rx| {
        match m {
            MavMessage::HIGHRES_IMU(d) => after.push(rx, d.time_usec),
            MavMessage::RC_CHANNELS(_) => rc += 1,
            MavMessage::SERVO_OUTPUT_RAW(_) => servo += 1,
            _ => {}
        }
        ControlFlow::Continue(())
    })?;
    let secs = (monotonic_ns() - t1) as f64 / 1e9;
    r.imu_hz = after.median_hz();
    r.rc_hz = rc as f64 / secs;
    r.servo_hz = servo as f64 / secs;
    r.imu_interval_ack = session
        .acks
        .iter()
        .find(|(c, _)| *c == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL)
        .map(|(_, res)| *res);
    Ok(r)
}

fn check_streams(config: &Config, url: &LinkUrl, s: &StreamReport) -> Result<(), CliError> {
    let need = 0.9 * config.pipeline.imu_rate_hz;
    let ack = match s.imu_interval_ack {
        Some(MavResult::MAV_RESULT_ACCEPTED) => "accepted".to_string(),
        Some(other) => format!("{other:?}"),
        None => "not acknowledged".into(),
    };
    let what = format!(
        "HIGHRES_IMU {:.0} Hz ({:.0} Hz before SET_MESSAGE_INTERVAL {:.0} Hz, {ack}), RC_CHANNELS {:.0} Hz, \
         SERVO_OUTPUT_RAW {:.0} Hz",
        s.imu_hz, s.imu_before_hz, config.link.imu_stream_hz, s.rc_hz, s.servo_hz
    );
    if s.imu_hz < need {
        return report(
            Outcome::Fail,
            "streams",
            format!(
                "{what}: the estimator needs {:.0} Hz (pipeline.imu_rate_hz; at least 90 %): PX4 streams HIGHRES_IMU \
                 at most at IMU_INTEG_RATE (set it to {:.0}), and a UART needs the baud for it (921600: ~1245 frames/s)",
                config.pipeline.imu_rate_hz, config.pipeline.imu_rate_hz
            ),
        );
    }
    if s.rc_hz < 1.0 {
        return report(
            Outcome::Fail,
            "streams",
            format!("{what}: no RC_CHANNELS: without the transmitter the controller cannot arm"),
        );
    }
    let outcome = if s.servo_hz < 1.0 {
        Outcome::Warn
    } else {
        Outcome::Ok
    };
    let what = if s.servo_hz < 1.0 {
        format!("{what}: no SERVO_OUTPUT_RAW, the read-back cannot check the outputs")
    } else {
        what
    };
    report(outcome, "streams", what)?;
    if let LinkUrl::Serial { baud, .. } = url {
        let down = s.imu_hz * HIGHRES_IMU_BYTES
            + s.rc_hz * RC_CHANNELS_BYTES
            + s.servo_hz * SERVO_OUTPUT_RAW_BYTES;
        let share = down / (*baud as f64 / 10.0);
        let outcome = if share > 0.9 {
            Outcome::Warn
        } else {
            Outcome::Ok
        };
        report(
            outcome,
            "link budget",
            format!(
                "downlink {:.1} kB/s = {:.0} % of {baud} baud (8N1)",
                down / 1e3,
                100.0 * share
            ),
        )?;
    }
    Ok(())
}

fn check_timesync(session: &mut Session) -> Result<(), CliError> {
    let sent = monotonic_ns();
    session
        .send(&messages::timesync(0, sent as i64))
        .map_err(|e| CliError::context("link", e))?;
    let mut answer = None;
    session.run_for(Duration::from_millis(1000), |_, m, rx| match m {
        MavMessage::TIMESYNC(t) if t.tc1 != 0 && t.ts1 as u64 == sent => {
            answer = Some((t.tc1, rx));
            ControlFlow::Break(())
        }
        _ => ControlFlow::Continue(()),
    })?;
    match answer {
        Some((tc1, rx)) => {
            let rtt_ns = (rx - sent) as f64;
            let offset_ms = (tc1 as f64 - (sent as f64 + rtt_ns / 2.0)) / 1e6;
            report(
                Outcome::Ok,
                "timesync",
                format!(
                    "autopilot clock offset {offset_ms:+.1} ms, round trip {:.2} ms",
                    rtt_ns / 1e6
                ),
            )
        }
        None => report(
            Outcome::Warn,
            "timesync",
            "no TIMESYNC answer: latency cannot include the link".into(),
        ),
    }
}

/// The effective configuration of a launch.
pub fn launch_config(args: &LaunchArgs) -> Result<(Config, String), CliError> {
    let (config, name) = match &args.config {
        Some(p) => (Config::load(p)?, p.display().to_string()),
        None => (
            Config::default_config(),
            "built-in config/default.toml".to_string(),
        ),
    };
    let config = if args.overrides.is_empty() {
        config
    } else {
        config.with_overrides(&args.overrides)?
    };
    Ok((config, name))
}

pub fn run(args: &LaunchArgs) -> Result<(), CliError> {
    let (config, name) = launch_config(args)?;
    if !(args.status_interval_s.is_finite() && args.status_interval_s >= 0.1) {
        return Err(CliError::Usage(
            "--status-interval-s must be at least 0.1".into(),
        ));
    }
    runtime::signals::install();
    preflight(&config, &name)?;
    if args.preflight_only {
        return Ok(());
    }
    supervise(args, &config)
}

/// Starts the pipeline set and keeps it running until SIGINT/SIGTERM.
fn supervise(args: &LaunchArgs, config: &Config) -> Result<(), CliError> {
    let run_dir = args.run_dir.clone().unwrap_or_else(|| {
        PathBuf::from("runs").join(format!("launch-{}", crate::runtime::run_stamp()))
    });
    std::fs::create_dir_all(&run_dir)
        .map_err(|e| CliError::context(run_dir.display().to_string(), e))?;
    let cfg_path = run_dir.join("config.toml");
    let mut effective = config.clone();
    // The children must share this instance even if QUAD_INSTANCE changes.
    effective.pipeline.instance = config.instance();
    std::fs::write(
        &cfg_path,
        toml::to_string(&effective).map_err(CliError::runtime)?,
    )
    .map_err(CliError::runtime)?;

    let mut sup = Supervisor::new().map_err(CliError::runtime)?;
    for role in Role::PIPELINE {
        sup.spawn(ChildSpec {
            role,
            args: vec![
                "--config".into(),
                cfg_path.display().to_string(),
                "--status-file".into(),
                status_path(&run_dir, role).display().to_string(),
            ],
            log: run_dir.join(format!("{}.log", role.name())),
            restart: true,
            program: None,
        })
        .map_err(CliError::runtime)?;
    }
    println!(
        "launched instance {:?} on {} ({:?}); logs and status in {}",
        effective.pipeline.instance,
        config.link.url,
        config.actuator.backend,
        run_dir.display()
    );
    let started = monotonic_ns();
    let interval_ns = (args.status_interval_s * 1e9) as u64;
    let mut next_status = started + interval_ns;
    let mut events_seen = 0;
    // Under systemd (Type=notify, WatchdogSec=): ready once the children
    // run, then a watchdog ping from every turn of this loop that is due.
    let notifier = runtime::sdnotify::Notifier::from_env();
    if let Some(n) = &notifier {
        let _ = n.notify("READY=1");
    }
    let mut next_ping = started;
    while !runtime::signals::stop_requested() {
        sup.poll();
        if let Some((n, every)) = notifier
            .as_ref()
            .and_then(|n| n.watchdog_interval.map(|i| (n, i)))
        {
            let now = monotonic_ns();
            if now >= next_ping {
                next_ping = now + every.as_nanos() as u64;
                let _ = n.notify("WATCHDOG=1");
            }
        }
        for e in &sup.events[events_seen..] {
            if let Some(text) = event_text(e.role, &e.what) {
                println!(
                    "[{:7.1} s] {text}",
                    (e.t_ns.saturating_sub(started)) as f64 / 1e9
                );
            }
        }
        events_seen = sup.events.len();
        let now = monotonic_ns();
        if now >= next_status {
            next_status = now + interval_ns;
            println!(
                "[{:7.1} s] {}",
                (now - started) as f64 / 1e9,
                status_line(&run_dir, &sup)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    println!("stopping the pipeline");
    if let Some(n) = &notifier {
        let _ = n.notify("STOPPING=1");
    }
    sup.stop_all(Duration::from_secs(2));
    let restarts: u32 = Role::PIPELINE.iter().map(|r| sup.restarts(*r)).sum();
    println!(
        "stopped after {:.1} s, {restarts} restart(s)",
        (monotonic_ns() - started) as f64 / 1e9
    );
    Ok(())
}

fn status_path(run_dir: &Path, role: Role) -> PathBuf {
    run_dir.join(format!("{}.status.json", role.name()))
}

fn event_text(role: Role, e: &EventKind) -> Option<String> {
    let r = role.name();
    match e {
        EventKind::Started { pid } => Some(format!("{r} started (pid {pid})")),
        EventKind::Exited { code, signal } => Some(match (code, signal) {
            (Some(c), _) => format!("{r} exited with status {c}"),
            (_, Some(s)) => format!("{r} killed by signal {s}"),
            _ => format!("{r} exited"),
        }),
        EventKind::Restarted { pid, attempt } => {
            Some(format!("{r} restarted (pid {pid}, attempt {attempt})"))
        }
        EventKind::StaleNodesRemoved { count } => {
            Some(format!("removed {count} stale node(s) of {r}"))
        }
        EventKind::RestartFailed { error } => Some(format!("{r} could not be restarted: {error}")),
    }
}

/// One line from the status files the processes write.
fn status_line(run_dir: &Path, sup: &Supervisor) -> String {
    let get = |role: Role| read_status(&status_path(run_dir, role));
    let ingest = get(Role::Ingest);
    let actuator = get(Role::Actuator);
    let num = |v: &Option<serde_json::Value>, k: &str| {
        v.as_ref().and_then(|s| s.get(k)).and_then(|x| x.as_f64())
    };
    let link = match ingest
        .as_ref()
        .and_then(|s| s.get("connected"))
        .and_then(|x| x.as_bool())
    {
        Some(true) => "connected",
        Some(false) => "DISCONNECTED",
        None => "starting",
    };
    let readback = num(&ingest, "readback_flags").map_or("?", |f| {
        let f = f as u32;
        use ipc_types::readback_flags as rb;
        if f & rb::FAILSAFE != 0 {
            "FAILSAFE"
        } else if f & rb::WARNING != 0 {
            "WARNING"
        } else if f & rb::MISMATCH != 0 {
            "mismatch"
        } else if f & rb::MATCH != 0 {
            "ok"
        } else {
            "no commands"
        }
    });
    let state = num(&actuator, "safe_state").map_or("?", |s| match s as u32 {
        ipc_types::safe_state::NOMINAL => "nominal",
        ipc_types::safe_state::HOLD => "HOLD",
        ipc_types::safe_state::RAMP_DOWN => "RAMP_DOWN",
        ipc_types::safe_state::DISARMED => "disarmed",
        _ => "?",
    });
    let restarts: u32 = Role::PIPELINE.iter().map(|r| sup.restarts(*r)).sum();
    format!(
        "link {link}, IMU {:.0} Hz, reconnects {:.0} | actuator {state}, {:.0} commands, read-back {readback} | restarts {restarts}",
        num(&ingest, "imu_rate_hz").unwrap_or(0.0),
        num(&ingest, "reconnects").unwrap_or(0.0),
        num(&actuator, "commands_sent").unwrap_or(0.0),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cores_that_do_not_exist_or_are_not_allowed_are_named() {
        let mut c = Config::default_config();
        c.processes.ingest.core = 7;
        c.processes.actuator.core = 1;
        let p = core_problems(&c, 4, |core| core != 1);
        assert_eq!(p.len(), 4, "{p:?}");
        assert!(
            p[0].contains("processes.ingest.core = 7") && p[0].contains("4 online"),
            "{p:?}"
        );
        assert!(
            p.iter()
                .any(|s| s.contains("processes.actuator.core = 1") && s.contains("refused")),
            "{p:?}"
        );
        c.processes.ingest.core = -1;
        for r in [
            &mut c.processes.estimator,
            &mut c.processes.controller,
            &mut c.processes.actuator,
        ] {
            r.core = 3;
        }
        assert!(core_problems(&c, 4, |_| true).is_empty());
        assert!(can_pin(0), "core 0 exists everywhere");
    }

    #[test]
    fn shipped_and_identity_calibrations_are_not_this_vehicles() {
        let d = Config::default_config();
        assert_eq!(
            calibration_problems(&d).len(),
            5,
            "{:?}",
            calibration_problems(&d)
        );
        let mut c = d.clone();
        c.calibration.gyro_bias_rad_s = [0.0; 3];
        c.calibration.mag_scale = [1.0; 3];
        c.calibration.mag_misalignment_rad = [0.0; 3];
        c.calibration.mag_offset = [0.0; 3];
        assert_eq!(calibration_problems(&c).len(), 5);
        c.calibration.gyro_bias_rad_s = [0.0031, -0.0019, 0.0012];
        c.calibration.accel_bias_m_s2 = [0.02, 0.01, -0.05];
        c.calibration.mag_scale = [0.72, 0.70, 0.85];
        c.rc.roll.min_us = 990;
        c.pwm.max_us = 2000;
        assert!(
            calibration_problems(&c).is_empty(),
            "{:?}",
            calibration_problems(&c)
        );
    }

    #[test]
    fn rate_is_measured_on_the_autopilot_clock_and_a_stall_does_not_decide() {
        let mut m = RateMeter::new(Duration::from_millis(500), 0);
        // 1 kHz for 2 s; the receiver stalls 200 ms in the second window
        // (frames lost), the others are complete.
        for k in 0..2000u64 {
            let t_us = 5_000_000 + k * 1000;
            let rx = k * 1_000_000;
            if (600..800).contains(&k) {
                continue;
            }
            m.push(rx, t_us);
        }
        let r = m.rates_hz();
        assert_eq!(r.len(), 4);
        assert!((r[0] - 1000.0).abs() < 1e-6 && r[1] < 700.0, "{r:?}");
        assert!((m.median_hz() - 1000.0).abs() < 1e-6);
        assert_eq!(
            RateMeter::new(Duration::from_millis(500), 0).median_hz(),
            0.0
        );
    }

    /// Issue 14 item 2: a vehicle file with a standard transmitter (every
    /// channel 1000–2000 µs, trims 1500, throttle from 1000) loads for
    /// `launch` although the simulator's script (throttle 971 µs) lies
    /// outside it; only the simulator refuses it, naming the key.
    #[test]
    fn a_standard_transmitter_loads_for_launch_and_only_the_simulator_checks_its_script() {
        let dir = std::env::temp_dir().join(format!("quad-rc-std-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let config_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config");
        for f in ["default.toml", "companion.toml"] {
            std::fs::copy(config_dir.join(f), dir.join(f)).unwrap();
        }
        let vehicle = dir.join("vehicle.toml");
        let mut text = String::from("base = \"companion.toml\"\n[rc]\n");
        for (name, ch, trim) in [
            ("roll", 1, 1500),
            ("pitch", 2, 1500),
            ("throttle", 3, 1000),
            ("yaw", 4, 1500),
        ] {
            text += &format!(
                "{name} = {{ channel = {ch}, min_us = 1000, trim_us = {trim}, max_us = 2000, reversed = false }}\n"
            );
        }
        std::fs::write(&vehicle, text).unwrap();
        let args = LaunchArgs {
            config: Some(vehicle.clone()),
            overrides: vec![],
            preflight_only: true,
            run_dir: None,
            status_interval_s: 2.0,
        };
        let (c, _) = launch_config(&args).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((c.rc.throttle.min_us, c.rc.roll.trim_us), (1000, 1500));
        assert!(c.validate().is_empty());
        let sim = c.validate_sim().join("\n");
        assert!(
            sim.contains("sim.script.keyframes[0].throttle_us: 971 µs"),
            "{sim}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }
}
