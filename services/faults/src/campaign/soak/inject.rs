//! The soak's faults: what can be drawn, how each is injected into the
//! running flight, and its judgement from the samples recorded around it
//! (the same trials as the campaign's kill and link flights; the sensor
//! and PARAM_SET-flood trials here).

use std::net::UdpSocket;
use std::path::PathBuf;
use std::time::Duration;

use ipc_types::{imu_valid, safe_state};
use rand::rngs::StdRng;
use rand::Rng;

use super::super::integrity::{bogus_imu, non_finite_attitude};
use super::super::kill::wait_out_backoff;
use super::super::link::{corrupt_trial, inject, outage_trial, LinkKind};
use super::super::sensors::{unused_flag, valid_bit};
use super::super::setup::{next_at_phase, spin_until, steady};
use crate::analysis::{event_after, kill_trial, motion, KillInput, RecoveryLimits, Trial};
use crate::flight::{Flight, FlightData, FlightError};
use crate::stall::{explained_by_stalls, overlapping, StallDetector};
use flight_link::frame::FrameEncoder;
use flight_link::messages;
use flight_processes::sim::SimControl;
use flight_processes::supervisor::{EventKind, Role};
use flight_report::ulog::count_rows;
use flight_settings::config::Config;
use flight_sim::{FaultKind, SensorKind};
use ipc_types::monotonic_ns;

/// One drawn fault.
#[derive(Debug, Clone, Copy)]
pub enum SoakFault {
    Kill(Role),
    Outage,
    /// 0: corrupted bytes, 1: truncated frames, 2: random bytes.
    Corrupt(u8),
    Sensor(usize),
    ParamFlood,
    /// kill -9 of the flight logger (restarted on a new file).
    KillLogger,
}

/// (name, effect, sensor, duration s) of the sensor faults drawn.
const SENSOR_FAULTS: [(&str, FaultKind, SensorKind, f64); 5] = [
    (
        "IMU: gyro NaN",
        FaultKind::Nan {
            sensor: SensorKind::Gyro,
        },
        SensorKind::Gyro,
        0.2,
    ),
    (
        "IMU: accel NaN",
        FaultKind::Nan {
            sensor: SensorKind::Accel,
        },
        SensorKind::Accel,
        0.3,
    ),
    (
        "IMU: gyro spikes 100 rad/s",
        FaultKind::Spikes {
            sensor: SensorKind::Gyro,
            magnitude: 100.0,
            probability: 0.05,
        },
        SensorKind::Gyro,
        0.5,
    ),
    (
        "IMU: accel dropout",
        FaultKind::Dropout {
            sensor: SensorKind::Accel,
        },
        SensorKind::Accel,
        0.3,
    ),
    (
        "IMU: mag spikes 50 G",
        FaultKind::Spikes {
            sensor: SensorKind::Mag,
            magnitude: 50.0,
            probability: 0.3,
        },
        SensorKind::Mag,
        0.5,
    ),
];

impl SoakFault {
    /// Half the faults are kills of a random pipeline process, one in ten a
    /// kill of the logger, the rest link, sensor and ground-station faults.
    pub fn draw(rng: &mut StdRng) -> Self {
        match rng.random_range(0..10) {
            0..5 => Self::Kill(Role::PIPELINE[rng.random_range(0..Role::PIPELINE.len())]),
            5 => Self::Outage,
            6 => Self::Corrupt(rng.random_range(0..3)),
            7 => Self::Sensor(rng.random_range(0..SENSOR_FAULTS.len())),
            8 => Self::ParamFlood,
            _ => Self::KillLogger,
        }
    }

    pub fn name(self) -> String {
        match self {
            Self::Kill(r) => format!("kill -9 {}", r.name()),
            Self::Outage => "link outage 200 ms".into(),
            Self::Corrupt(k) => CORRUPT[k as usize % 3].0.into(),
            Self::Sensor(i) => SENSOR_FAULTS[i % SENSOR_FAULTS.len()].0.into(),
            Self::ParamFlood => FLOOD_NAME.into(),
            Self::KillLogger => "kill -9 logger".into(),
        }
    }
}

const CORRUPT: [(&str, f64); 3] = [
    ("link: corrupted bytes 5 %", 1000.0),
    ("link: truncated frames 5 %", 1000.0),
    ("link: 4 KiB random bytes", 10.0),
];

const FLOOD_NAME: &str = "PARAM_SET flood (foreign + armed)";

/// What a fault needs beside the flight.
pub struct Injector<'a> {
    pub c: &'a Config,
    pub det: &'a StallDetector,
    pub gcs: &'a Gcs,
    pub period_ns: u64,
}

impl Injector<'_> {
    /// Injects `fault` once the flight is steady and judges it when the
    /// flight is steady again (or 6 s later). None: nothing was injected
    /// (the process to kill was down).
    pub fn run(
        &self,
        f: &mut Flight,
        fault: SoakFault,
        rng: &mut StdRng,
    ) -> Result<Option<Trial>, FlightError> {
        f.pump_until(Duration::from_secs(6), steady);
        Ok(match fault {
            SoakFault::Kill(role) => self.kill(f, role, rng),
            SoakFault::Outage => {
                let mut ev = vec![];
                let cmd = SimControl::LinkOutage { duration_ms: 200.0 };
                inject(f, &mut ev, LinkKind::Outage { ms: 200.0 }, cmd, ms(1500))?;
                settle(f);
                let stalls = self.det.stalls();
                Some(outage_trial(
                    &ev[0],
                    200.0,
                    monotonic_ns(),
                    &f.data,
                    self.c,
                    &stalls,
                ))
            }
            SoakFault::Corrupt(k) => {
                let (name, ms_) = CORRUPT[k as usize % 3];
                let cmd = match k {
                    0 => SimControl::Corrupt {
                        probability: 0.05,
                        duration_ms: ms_,
                    },
                    1 => SimControl::Truncate {
                        probability: 0.05,
                        duration_ms: ms_,
                    },
                    _ => SimControl::Garbage { bytes: 4096 },
                };
                let mut ev = vec![];
                // The parser's counters are in the 1 Hz status file.
                inject(
                    f,
                    &mut ev,
                    LinkKind::Corrupt { name, ms: ms_ },
                    cmd,
                    ms(2400),
                )?;
                settle(f);
                Some(corrupt_trial(
                    &ev[0],
                    name,
                    ms_,
                    monotonic_ns(),
                    &f.data,
                    self.c,
                ))
            }
            SoakFault::Sensor(i) => Some(self.sensor(f, i)?),
            SoakFault::ParamFlood => Some(self.flood(f)?),
            SoakFault::KillLogger => self.kill_logger(f),
        })
    }

    /// kill -9 at a random phase of the cycle; the supervisor restarts it.
    fn kill(&self, f: &mut Flight, role: Role, rng: &mut StdRng) -> Option<Trial> {
        wait_out_backoff(f, role);
        let phase = rng.random_range(0..self.period_ns);
        spin_until(next_at_phase(f, phase, self.period_ns));
        let kill_ns = f.kill(role)?;
        f.pump(ms(100));
        let ready = f.pump_until(Duration::from_secs(6), steady);
        let k = KillInput {
            role,
            kill_ns,
            window_end_ns: monotonic_ns(),
            ready_again_ns: ready.then(monotonic_ns),
            deadline_ms: if role == Role::Actuator {
                self.c.autopilot.offboard_loss_timeout_s * 1e3
            } else {
                self.c.actuator.input_deadline_ms
            },
            pwm_lo: self.c.pwm.disarmed_us.min(self.c.pwm.min_us),
            pwm_hi: self.c.pwm.max_us,
            period_ns: self.period_ns,
            took_off_again: false,
        };
        let stalls = self.det.stalls();
        let limits = RecoveryLimits::default();
        Some(kill_trial(&k, &f.data, f.events(), &stalls, &limits))
    }

    /// kill -9 of the logger: the flight does not notice (no failsafe
    /// command), the killed file reads to its end and lacks at most its
    /// last buffer — the chunk being filled (`logger.chunk_kib`, sent at
    /// the latest after 1 s) and the poll in progress; the replacement
    /// writes a new file. The rows between are the restart's, reported.
    fn kill_logger(&self, f: &mut Flight) -> Option<Trial> {
        let file_of = |f: &Flight| {
            f.status(Role::Logger)
                .and_then(|s| s["file"].as_str().map(PathBuf::from))
        };
        wait_out_backoff(f, Role::Logger);
        let killed = file_of(f)?;
        let kill_ns = f.kill(Role::Logger)?;
        // The replacement's file and its first row time, once it has one.
        let replaced = |f: &Flight| {
            file_of(f)
                .filter(|p| *p != killed)
                .and_then(|p| count_rows(&p).ok()?.first_timestamp_us)
        };
        let written = f.pump_until(Duration::from_secs(4), |f| replaced(f).is_some());
        let ready = settle(f);
        let new_first_us = replaced(f);
        let mut t = Trial::new("kill -9 logger", kill_ns);
        t.lost_unit = "ms of log";
        let exited = event_after(f.events(), Role::Logger, kill_ns, u64::MAX, |w| {
            matches!(w, EventKind::Exited { .. })
        });
        let restarted = event_after(f.events(), Role::Logger, kill_ns, u64::MAX, |w| {
            matches!(w, EventKind::Restarted { .. })
        });
        let kill_us = f
            .data
            .imu
            .iter()
            .rev()
            .find(|s| s.trace.rx_ns <= kill_ns)
            .map(|s| s.trace.sensor_time_us);
        let read = count_rows(&killed);
        let bytes = std::fs::metadata(&killed).map_or(0, |m| m.len());
        // The logger is off the pipeline: a failsafe command after its kill
        // is its fault unless a measured stall (the machine's, or the IMU
        // stream's) explains it; those are counted and named, not failed.
        let (stalled, failsafe) = explained_by_stalls(
            f.data
                .actuator
                .iter()
                .filter(|a| FlightData::sent_ns(a) >= kill_ns)
                .filter(|a| a.safe_state != safe_state::NOMINAL)
                .map(FlightData::sent_ns),
            &self.det.stalls(),
            &f.data.imu,
            (self.c.actuator.input_deadline_ms * 1e6) as u64,
        );
        let lg = &self.c.logger;
        let poll_us = 1e6 / lg.poll_hz;
        let (lost_us, bound_us) = match (&read, kill_us) {
            (Ok(c), Some(k)) => {
                let (a, b) = (
                    c.first_timestamp_us.unwrap_or(k),
                    c.last_timestamp_us.unwrap_or(0),
                );
                // The chunk's span at this file's data rate, or the 1 s flush.
                let rate_b_per_us = bytes as f64 / (b.saturating_sub(a)).max(1) as f64;
                let chunk_us = (lg.chunk_kib as f64 * 1024.0 / rate_b_per_us).min(1e6);
                // A machine stall just before the kill held the logger's
                // poll loop: its length is added (measured, named below).
                let stall_us = overlapping(
                    &self.det.stalls(),
                    kill_ns.saturating_sub(((chunk_us + 2.0 * poll_us) * 1e3) as u64),
                    kill_ns,
                )
                .map_or(0.0, |s| s.duration_ms() * 1e3);
                (
                    Some(k.saturating_sub(b)),
                    chunk_us + 2.0 * poll_us + stall_us,
                )
            }
            _ => (None, 0.0),
        };
        let gap_us = new_first_us.zip(kill_us).map(|(n, k)| n.saturating_sub(k));
        t.detected = exited.is_some();
        t.reported = exited.is_some() && restarted.is_some();
        t.recovered = restarted.is_some()
            && written
            && ready
            && failsafe == 0
            && read
                .as_ref()
                .is_ok_and(|c| c.truncated_bytes < 3 + u16::MAX as u64)
            && lost_us.is_some_and(|l| l as f64 <= bound_us);
        t.lost = (lost_us.unwrap_or(0) + gap_us.unwrap_or(0)) / 1000;
        t.detail = match &read {
            Ok(c) => format!(
                "{}: {} rows read to the end ({} bytes cut), its last row {} ms before the kill (last buffer ≤ {:.0} ms); the replacement's first row {} ms after it; {failsafe} failsafe commands ({stalled} more in a measured stall)",
                killed.display(),
                c.rows.values().sum::<u64>(),
                c.truncated_bytes,
                lost_us.map_or("?".into(), |l| format!("{:.0}", l as f64 / 1e3)),
                bound_us / 1e3,
                gap_us.map_or("—".into(), |g| format!("{:.0}", g as f64 / 1e3)),
            ),
            Err(e) => format!("{}: NOT READ: {e}", killed.display()),
        };
        Some(t)
    }

    /// A bad IMU value from the simulated Pixhawk: rejected (the valid bit
    /// cleared by ingest, or the estimator's flag), nothing bogus published,
    /// the vehicle steady after it.
    fn sensor(&self, f: &mut Flight, i: usize) -> Result<Trial, FlightError> {
        let (name, effect, sensor, duration_s) = SENSOR_FAULTS[i % SENSOR_FAULTS.len()];
        let t_ns = f.sim_control(&SimControl::Fault { effect, duration_s })?;
        let to = t_ns + ((duration_s + 0.1) * 1e9) as u64;
        f.pump(Duration::from_nanos(to.saturating_sub(monotonic_ns())));
        let ready = settle(f);
        let d = &f.data;
        let mut t = Trial::new(name, t_ns);
        let imu: Vec<_> = d
            .imu
            .iter()
            .filter(|s| (t_ns..=to).contains(&s.trace.rx_ns))
            .copied()
            .collect();
        // The magnetometer's held value between readings carries no
        // MAG_FRESH: a rejected one has MAG cleared.
        let bit = match sensor {
            SensorKind::Mag => imu_valid::MAG,
            s => valid_bit(s),
        };
        let rejected = imu.iter().filter(|s| s.valid & bit == 0).count();
        let flagged = d
            .attitude
            .iter()
            .filter(|a| (t_ns..=to).contains(&a.trace.hop_ns[ipc_types::hop::ESTIMATOR]))
            .filter(|a| a.status & unused_flag(sensor) != 0)
            .count();
        let after: Vec<_> = d
            .attitude
            .iter()
            .filter(|a| a.trace.hop_ns[ipc_types::hop::ESTIMATOR] >= t_ns)
            .copied()
            .collect();
        let bogus = bogus_imu(&imu, self.c) + non_finite_attitude(&after);
        let m = motion(&d.truth, t_ns, monotonic_ns());
        t.detected = rejected + flagged > 0;
        t.recovered = bogus == 0
            && ready
            && m.is_some_and(|m| m.max_tilt_deg <= 20.0 && m.min_altitude_m >= 0.5);
        t.detail = format!(
            "{} IMU samples in the window, {rejected} rejected by ingest, {flagged} flagged by the estimator, {bogus} bogus published, max tilt {} °",
            imu.len(),
            m.map_or("?".into(), |m| format!("{:.1}", m.max_tilt_deg))
        );
        Ok(t)
    }

    /// 1000 PARAM_SET from a system id outside `telemetry.gcs_system_ids`
    /// (zeroing a gain) and 1000 from the allowed ground station switching
    /// the controller while armed, in 1 s: every one refused and counted,
    /// the parameters unchanged, the flight steady.
    fn flood(&self, f: &mut Flight) -> Result<Trial, FlightError> {
        let status = |f: &Flight| f.status(Role::Telemetry).unwrap_or_default();
        let n = |s: &serde_json::Value, path: &[&str]| {
            path.iter().fold(s, |v, k| &v[*k]).as_u64().unwrap_or(0)
        };
        let before = status(f);
        let t_ns = monotonic_ns();
        let sent = self.gcs.flood(f, 1000)?;
        f.pump(ms(2400));
        let ready = settle(f);
        let after = status(f);
        let d = |path: &[&str]| n(&after, path).saturating_sub(n(&before, path));
        let foreign = d(&["foreign_system_refused"]);
        let armed = d(&["params", "refused_armed"]) + d(&["params", "sets_refused"]);
        let accepted = d(&["params", "sets_accepted"]);
        let revision_same = n(&after, &["params_revision"]) == n(&before, &["params_revision"]);
        let m = motion(&f.data.truth, t_ns, monotonic_ns());
        let mut t = Trial::new(FLOOD_NAME, t_ns);
        t.detected = foreign > 0 && armed > 0;
        t.recovered = revision_same
            && accepted == 0
            && ready
            && f.restarts(Role::Telemetry) == 0
            && m.is_some_and(|m| m.max_tilt_deg <= 20.0 && m.min_altitude_m >= 0.5);
        // Frames the socket dropped (over its buffer) are lost, not refused.
        t.lost = (sent as u64).saturating_sub(foreign + armed);
        t.lost_unit = "frames (socket)";
        t.detail = format!(
            "{sent} sent: {foreign} refused as foreign, {armed} refused while armed, {accepted} accepted, {} frame-budget hits, parameters revision {}",
            d(&["frame_budget_hits"]),
            if revision_same { "unchanged" } else { "CHANGED" }
        );
        Ok(t)
    }
}

/// Pumps until the flight is steady again (6 s at most); whether it was.
fn settle(f: &mut Flight) -> bool {
    f.pump(ms(100));
    f.pump_until(Duration::from_secs(6), steady)
}

fn ms(n: u64) -> Duration {
    Duration::from_millis(n)
}

/// The flooding ground station: a UDP socket aimed at telemetry's `udpin`.
pub struct Gcs {
    socket: UdpSocket,
    target: (u8, u8),
}

impl Gcs {
    pub fn open(port: u16, c: &Config) -> Result<Self, FlightError> {
        let io = |what: &str| {
            let what = what.to_string();
            move |source| FlightError::Io { what, source }
        };
        let socket = UdpSocket::bind("127.0.0.1:0").map_err(io("flood socket"))?;
        socket
            .connect(("127.0.0.1", port))
            .map_err(io("flood socket connect"))?;
        Ok(Self {
            socket,
            target: (c.telemetry.system_id, c.telemetry.component_id),
        })
    }

    /// `n` frames from system 77 and `n` from 255, over about a second,
    /// pumping the flight between bursts; how many went out.
    fn flood(&self, f: &mut Flight, n: usize) -> Result<usize, FlightError> {
        let (ts, tc) = self.target;
        let mut foreign = FrameEncoder::new(77, 190);
        let mut allowed = FrameEncoder::new(255, 190);
        let zero_gain = messages::param_set("ATT_PD_ALPHA", 0.0, ts, tc);
        let switch = messages::param_set("ATT_CTRL_KIND", 2.0, ts, tc);
        let mut sent = 0;
        for burst in 0..n.div_ceil(20) {
            for _ in 0..20.min(n - burst * 20) {
                sent += usize::from(self.socket.send(foreign.encode(&zero_gain)).is_ok());
                sent += usize::from(self.socket.send(allowed.encode(&switch)).is_ok());
            }
            f.pump(ms(20));
        }
        Ok(sent)
    }

    /// Says hello first, so telemetry's `udpin` locks onto this peer.
    pub fn heartbeat(&self) {
        let mut e = FrameEncoder::new(255, 190);
        let _ = self.socket.send(e.encode(&messages::heartbeat_companion()));
    }
}
