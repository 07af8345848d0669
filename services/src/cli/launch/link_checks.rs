//! The preflight's link checks: the serial device, the autopilot's
//! HEARTBEAT, the streams (HIGHRES_IMU at the configured rate after
//! SET_MESSAGE_INTERVAL, RC_CHANNELS, SERVO_OUTPUT_RAW, the link budget)
//! and TIMESYNC.

use std::ops::ControlFlow;
use std::path::Path;
use std::time::Duration;

use mavlink::dialects::common::{MavCmd, MavMessage, MavResult};

use super::{fail, report, CliError, Outcome};
use crate::cli::link_session::{AutopilotInfo, Session};
use flight_link::messages;
use flight_link::LinkUrl;
use flight_settings::config::{Config, OutputBackend};
use ipc_types::monotonic_ns;

/// HIGHRES_IMU rate from the autopilot's own timestamps, in windows of
/// wall time: the median window, so one stall of this machine (or of the
/// host of a VM) does not decide the check.
#[derive(Debug, Default)]
pub(super) struct RateMeter {
    window_ns: u64,
    start_ns: u64,
    windows: Vec<(u64, u64, u64)>,
}

impl RateMeter {
    pub(super) fn new(window: Duration, start_ns: u64) -> Self {
        Self {
            window_ns: window.as_nanos() as u64,
            start_ns,
            windows: vec![],
        }
    }

    pub(super) fn push(&mut self, rx_ns: u64, time_usec: u64) {
        let w = (rx_ns.saturating_sub(self.start_ns) / self.window_ns) as usize;
        if self.windows.len() <= w {
            self.windows.resize(w + 1, (0, u64::MAX, 0));
        }
        let e = &mut self.windows[w];
        e.0 += 1;
        e.1 = e.1.min(time_usec);
        e.2 = e.2.max(time_usec);
    }

    pub(super) fn rates_hz(&self) -> Vec<f64> {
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

    pub(super) fn median_hz(&self) -> f64 {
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

/// `device`: the serial device exists, and the link opens.
pub(super) fn open_device(config: &Config, url: &LinkUrl) -> Result<Session, CliError> {
    if let LinkUrl::Serial { device, .. } = url {
        if let Err(e) = check_device(device) {
            return fail("device", e);
        }
    }
    let session = match Session::open(url, config) {
        Ok(s) => s,
        Err(e) => return fail("device", format!("{e} (permissions: the dialout group?)")),
    };
    report(Outcome::Ok, "device", format!("{url} opens"))?;
    Ok(session)
}

/// `heartbeat`: the autopilot's HEARTBEAT arrives in time, from the
/// configured system, of an autopilot the actuator backend drives.
pub(super) fn check_heartbeat(
    config: &Config,
    session: &mut Session,
    url: &LinkUrl,
) -> Result<AutopilotInfo, CliError> {
    let timeout = Duration::from_millis(config.link.heartbeat_timeout_ms as u64);
    let started = monotonic_ns();
    let Some(ap) = session.wait_heartbeat(timeout)? else {
        return fail(
            "heartbeat",
            format!(
                "no autopilot HEARTBEAT within {:.1} s on {url}: check the wiring (TX↔RX, GND), the baud \
                 rate (SER_TEL2_BAUD), and that MAVLink runs on that port (MAV_1_CONFIG = TELEM 2)",
                timeout.as_secs_f64()
            ),
        );
    };
    check_autopilot(config, &ap, (monotonic_ns() - started) as f64 / 1e9)?;
    Ok(ap)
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
    if config.actuator.backend == OutputBackend::Px4Rates
        && ap.autopilot == A::MAV_AUTOPILOT_ARDUPILOTMEGA
    {
        // Issue 29: over GUIDED_NOGPS the yaw oscillation grew to ±110° in
        // 10 s and ArduPilot refused the stack's disarm; refused until it flies.
        return report(
            Outcome::Fail,
            "heartbeat",
            format!(
                "{what}: actuator.backend = \"px4_rates\" does not drive ArduPilot yet (over GUIDED_NOGPS its \
                 yaw diverged and ArduPilot refused the disarm): use \"ardupilot_rc_override\" \
                 (config/ardupilot-sitl.toml, docs/deployment.md section 3)"
            ),
        );
    }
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
/// ingest does), then measures HIGHRES_IMU (its samples also into
/// `sensors`), RC_CHANNELS and SERVO_OUTPUT_RAW.
pub fn measure_streams(
    session: &mut Session,
    config: &Config,
    sensors: &mut super::sensor_checks::SensorReport,
) -> Result<StreamReport, CliError> {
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
            MavMessage::HIGHRES_IMU(d) => {
                after.push(rx, d.time_usec);
                sensors.push(d);
            }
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

/// How this autopilot's HIGHRES_IMU rate is raised.
fn imu_rate_hint(autopilot: &AutopilotInfo, rate_hz: f64) -> String {
    match autopilot.autopilot {
        mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA => format!(
            "ArduPilot streams HIGHRES_IMU at most at 0.8 of SCHED_LOOP_RATE in whole-millisecond intervals              (333 Hz at the default 400): set pipeline.imu_rate_hz and link.imu_stream_hz to at most that              (config/ardupilot-sitl.toml: 200), or raise SCHED_LOOP_RATE (a different vehicle: every loop              runs faster) for {rate_hz:.0} Hz"
        ),
        _ => format!(
            "PX4 streams HIGHRES_IMU at most at IMU_INTEG_RATE (set it to {rate_hz:.0})"
        ),
    }
}

pub(super) fn check_streams(
    config: &Config,
    url: &LinkUrl,
    s: &StreamReport,
    autopilot: &AutopilotInfo,
) -> Result<(), CliError> {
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
                "{what}: the estimator needs {:.0} Hz (pipeline.imu_rate_hz; at least 90 %): {}, and a UART \
                 needs the baud for it (921600: ~1245 frames/s)",
                config.pipeline.imu_rate_hz,
                imu_rate_hint(autopilot, config.pipeline.imu_rate_hz)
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

pub(super) fn check_timesync(session: &mut Session) -> Result<(), CliError> {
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
