//! `quadctl faults --soak <s>`: the real-time hover with the flight log and
//! the ground-station link on, for `s` seconds, with a fault every 10–30 s
//! drawn at random ([`SoakFault`]): kill -9 of a pipeline process or of the
//! logger (the supervisor restarts it), a 200 ms link outage, corrupted
//! link bytes, a bad IMU value, a PARAM_SET flood. Each fault is judged from the topics
//! recorded around it once the flight is steady again, and older samples
//! are dropped (counted first: every command sent is checked against
//! [PWM_min, PWM_max]); the processes' memory and descriptors are sampled
//! every 5 s ([`resources`]); at the end the flight log is read back to its
//! last message and its rows compared with what the logger wrote, and the
//! files of killed loggers are read to their ends.

mod inject;
pub mod resources;

use std::collections::BTreeMap;
use std::time::Duration;

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde::Serialize;

use super::integrity::flight_checks;
use super::options::Options;
use super::setup::{flight_config, spec, takeoff};
use crate::analysis::{out_of_range, Report};
use crate::flight::{Flight, FlightData, FlightError};
use crate::stall::StallDetector;
use flight_processes::common::read_status;
use flight_report::ulog::{count_rows, RowCounts};
use flight_settings::config::Config;
pub use inject::SoakFault;
use inject::{Gcs, Injector};
use ipc_types::monotonic_ns;
use resources::{Growth, ResourceMonitor};

/// What the soak found.
#[derive(Debug, Clone, Serialize)]
pub struct SoakReport {
    /// The trials and the flight-wide checks (every command of the soak).
    pub report: Report,
    /// Flown with faults, s (from take-off to the last fault's end).
    pub flown_s: f64,
    /// Every process incarnation's memory and descriptors.
    pub resources: Vec<Growth>,
    pub ulog: UlogCheck,
}

/// The flight log read back.
#[derive(Debug, Clone, Serialize)]
pub struct UlogCheck {
    pub path: String,
    pub bytes: u64,
    /// Read to the end (None: it could not be; the error is in `error`).
    pub counts: Option<RowCounts>,
    pub error: Option<String>,
    /// Rows the logger says it wrote, per topic (its final status).
    pub logged: BTreeMap<String, u64>,
    /// The logger's own loss counters.
    pub bytes_lost: u64,
    /// Rows per topic as pyulog read them (when a Python with pyulog was
    /// given), or why it could not.
    pub pyulog_rows: Option<BTreeMap<String, u64>>,
    pub pyulog_error: Option<String>,
    /// The files of killed loggers, each read to its end.
    pub killed: Vec<KilledLog>,
}

/// The file of a killed logger, read back.
#[derive(Debug, Clone, Serialize)]
pub struct KilledLog {
    pub path: String,
    pub rows: u64,
    pub truncated_bytes: u64,
    /// Ours or pyulog's, when one could not read it.
    pub error: Option<String>,
    /// pyulog's rows (when run): the same as ours.
    pub pyulog_rows: Option<u64>,
}

impl UlogCheck {
    /// Every row the last logger wrote is in its file (it is stopped
    /// cleanly), and every killed logger's file reads to its end (what it
    /// lost is its trial's).
    pub fn complete(&self) -> bool {
        let Some(c) = &self.counts else { return false };
        !self.logged.is_empty()
            && self
                .logged
                .iter()
                .all(|(k, n)| c.rows.get(k).copied().unwrap_or(0) == *n)
            && c.truncated_bytes == 0
            && self.pyulog_error.is_none()
            && self
                .pyulog_rows
                .as_ref()
                .is_none_or(|p| *p == with_rows(&c.rows))
            && self
                .killed
                .iter()
                .all(|k| k.error.is_none() && k.pyulog_rows.is_none_or(|p| p == k.rows))
    }
}

impl SoakReport {
    /// The processes whose growth is judged and is not flat.
    pub fn growing(&self) -> Vec<&Growth> {
        self.resources
            .iter()
            .filter(|g| g.role != "faults" && g.judged() && !g.flat())
            .collect()
    }

    pub fn passed(&self) -> bool {
        self.report.passed() && self.growing().is_empty() && self.ulog.complete()
    }

    /// The resource table and the log check, to print under the trials'.
    pub fn to_table(&self) -> String {
        use std::fmt::Write;
        let mut s = format!(
            "soak: {:.0} s flown with {} faults\n\n{:<11} {:>7} {:>8} {:>12} {:>10} {:>9} {:>8} {:>8}\n",
            self.flown_s,
            self.report.trials.len(),
            "process",
            "pid",
            "lived s",
            "RSS@1min kB",
            "RSS end",
            "growth",
            "fds@1min",
            "fds end"
        );
        for g in &self.resources {
            let _ = writeln!(
                s,
                "{:<11} {:>7} {:>8.0} {:>12} {:>10} {:>9} {:>8} {:>8}{}",
                g.role,
                g.pid,
                g.lived_s,
                g.rss_kb_settled.map_or("—".into(), |v| v.to_string()),
                g.rss_kb_last,
                g.rss_growth()
                    .map_or("—".into(), |v| format!("{:+.2} %", v * 100.0)),
                g.fds_settled.map_or("—".into(), |v| v.to_string()),
                g.fds_last,
                if !g.judged() || g.role == "faults" {
                    "  (not judged)"
                } else if g.flat() {
                    ""
                } else {
                    "  GROWS"
                }
            );
        }
        let u = &self.ulog;
        let _ = writeln!(
            s,
            "\nflight log {} ({:.1} MB): {}",
            u.path,
            u.bytes as f64 / 1e6,
            match (&u.counts, &u.error) {
                (Some(c), _) => format!(
                    "{} messages read to the end ({} bytes cut); rows of the logger's topics {} read of {} logged; logger lost {} bytes; pyulog: {}",
                    c.messages,
                    c.truncated_bytes,
                    u.logged.keys().map(|k| c.rows.get(k).copied().unwrap_or(0)).sum::<u64>(),
                    u.logged.values().sum::<u64>(),
                    u.bytes_lost,
                    match (&u.pyulog_rows, &u.pyulog_error) {
                        (_, Some(e)) => format!("FAILED: {e}"),
                        (Some(p), _) if *p == with_rows(&c.rows) => format!("the same {} rows", p.values().sum::<u64>()),
                        (Some(p), _) => format!("DIFFERENT: {p:?}"),
                        _ => "not run (--pyulog PYTHON)".into(),
                    }
                ),
                (None, e) => format!("NOT READ: {}", e.clone().unwrap_or_default()),
            }
        );
        for k in &u.killed {
            let _ = writeln!(
                s,
                "killed logger's {}: {} rows read to the end ({} bytes cut); pyulog: {}{}",
                k.path,
                k.rows,
                k.truncated_bytes,
                k.pyulog_rows
                    .map_or("not run".into(), |p| format!("{p} rows")),
                k.error
                    .as_ref()
                    .map_or(String::new(), |e| format!("; FAILED: {e}"))
            );
        }
        s
    }
}

/// The soak's configuration: the campaign's hover with the logger and the
/// ground-station link (`udpin` on `port`, only system 255 handled).
fn soak_config(base: &Config, seconds: f64, port: u16) -> Config {
    let mut c = flight_config(base, "soak", false, seconds + 300.0);
    c.logger.enabled = true;
    c.telemetry.enabled = true;
    c.telemetry.url = format!("udpin:127.0.0.1:{port}");
    c.telemetry.gcs_system_ids = vec![255];
    c
}

/// A free UDP port on loopback (bound and released).
fn free_port() -> Result<u16, FlightError> {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .map(|a| a.port())
        .map_err(|source| FlightError::Io {
            what: "free port".into(),
            source,
        })
}

/// Commands seen so far, and those outside [lo, hi].
#[derive(Default)]
struct CommandTally {
    checked: u64,
    out_of_range: u64,
}

impl CommandTally {
    fn add(&mut self, d: &FlightData, c: &Config) {
        let lo = c.pwm.disarmed_us.min(c.pwm.min_us);
        self.checked += d.actuator.len() as u64;
        self.out_of_range += out_of_range(&d.actuator, 0, u64::MAX, lo, c.pwm.max_us);
    }
}

/// Flies the soak for `seconds` of faults after take-off; `pyulog`: a
/// Python that imports pyulog, to read the log back with it too.
pub fn soak_flight(
    o: &Options,
    seconds: f64,
    det: &StallDetector,
    pyulog: Option<&std::path::Path>,
) -> Result<SoakReport, FlightError> {
    let port = free_port()?;
    let c = soak_config(&o.base, seconds, port);
    let mut s = spec(o, "soak", c.clone(), false, true);
    s.readers = true;
    let mut f = Flight::start(&s)?;
    let gcs = Gcs::open(port, &c)?;
    gcs.heartbeat();
    takeoff(&mut f)?;
    o.say(&format!(
        "soak: {seconds:.0} s of faults, flying from {}",
        f.dir().display()
    ));
    let inj = Injector {
        c: &c,
        det,
        gcs: &gcs,
        period_ns: (1e9 / c.pipeline.imu_rate_hz) as u64,
    };
    let mut rng = StdRng::seed_from_u64(o.seed);
    let (mut res, mut tally, mut trials) =
        (ResourceMonitor::default(), CommandTally::default(), vec![]);
    let t0 = monotonic_ns();
    let end_ns = t0 + (seconds * 1e9) as u64;
    loop {
        let gap_ns = (rng.random_range(10.0..30.0) * 1e9) as u64;
        let until = (monotonic_ns() + gap_ns).min(end_ns);
        while monotonic_ns() < until && !f.sim_finished() {
            res.sample(&f, monotonic_ns());
            let left = until.saturating_sub(monotonic_ns());
            f.pump(Duration::from_nanos(left.min(5_000_000_000)));
            // Keep 2 s of samples (the next fault looks back at most that far).
            tally.add(&f.take_before(monotonic_ns() - 2_000_000_000), &c);
        }
        if monotonic_ns() >= end_ns || f.sim_finished() {
            break;
        }
        let fault = SoakFault::draw(&mut rng);
        if let Some(t) = inj.run(&mut f, fault, &mut rng)? {
            if o.progress {
                o.say(&format!(
                    "  {:>5.0} s  {:<36} {}",
                    (t.t_ns - t0) as f64 / 1e9,
                    t.fault,
                    if t.passed() { "ok" } else { "MISSED" }
                ));
            }
            trials.push(t);
        } else {
            o.say(&format!("  {}: not injected (down)", fault.name()));
        }
    }
    let flown_s = (monotonic_ns() - t0) as f64 / 1e9;
    res.sample(&f, monotonic_ns());
    let rec = f.finish();
    tally.add(&rec.data, &c);
    let mut report = flight_checks(&rec, &c);
    report.commands_checked = tally.checked;
    report.commands_out_of_range = tally.out_of_range;
    report.trials = trials;
    report.stalls = det.stalls();
    report.stall_detector = det.running();
    if res.failed_reads > 0 {
        report.notes.push(format!(
            "{} /proc reads failed (a process between exit and restart)",
            res.failed_reads
        ));
    }
    let ulog = check_ulog(&rec.dir, pyulog);
    Ok(SoakReport {
        report,
        flown_s,
        resources: res.growth(),
        ulog,
    })
}

/// The flight log read to its end, against the logger's final row counts;
/// the files of killed loggers read to their ends.
fn check_ulog(dir: &std::path::Path, pyulog: Option<&std::path::Path>) -> UlogCheck {
    let status = read_status(&dir.join("logger.status.json")).unwrap_or_default();
    let path = status["file"]
        .as_str()
        .map_or_else(|| dir.join("flight.ulg"), std::path::PathBuf::from);
    let killed = std::fs::read_dir(dir)
        .map(|d| {
            let mut v: Vec<_> = d
                .filter_map(|e| Some(e.ok()?.path()))
                .filter(|p| p.extension().is_some_and(|e| e == "ulg") && *p != path)
                .collect();
            v.sort();
            v
        })
        .unwrap_or_default()
        .into_iter()
        .map(|p| killed_log(&p, pyulog))
        .collect();
    let logged = status["rows"]
        .as_object()
        .map(|m| {
            m.iter()
                .filter_map(|(k, v)| Some((k.clone(), v.as_u64()?)))
                .filter(|(_, n)| *n > 0)
                .collect()
        })
        .unwrap_or_default();
    let (counts, error) = match count_rows(&path) {
        Ok(c) => (Some(c), None),
        Err(e) => (None, Some(format!("{}: {e}", path.display()))),
    };
    let (pyulog_rows, pyulog_error) = match pyulog.map(|py| pyulog_rows(py, &path)) {
        None => (None, None),
        Some(Ok(r)) => (Some(r), None),
        Some(Err(e)) => (None, Some(e)),
    };
    UlogCheck {
        pyulog_rows,
        pyulog_error,
        bytes: std::fs::metadata(&path).map_or(0, |m| m.len()),
        path: path.display().to_string(),
        counts,
        error,
        logged,
        bytes_lost: status["bytes_lost"].as_u64().unwrap_or(0),
        killed,
    }
}

/// The topics that have rows: pyulog lists no topic without data (the
/// autopilot's state is often empty in a replacement logger's file: its
/// history sample comes with the next change).
fn with_rows(rows: &BTreeMap<String, u64>) -> BTreeMap<String, u64> {
    rows.iter()
        .filter(|(_, n)| **n > 0)
        .map(|(k, n)| (k.clone(), *n))
        .collect()
}

fn killed_log(path: &std::path::Path, pyulog: Option<&std::path::Path>) -> KilledLog {
    let ours = count_rows(path);
    let py = pyulog.map(|py| pyulog_rows(py, path).map(|r| r.values().sum::<u64>()));
    let (rows, truncated_bytes) = ours
        .as_ref()
        .map_or((0, 0), |c| (c.rows.values().sum(), c.truncated_bytes));
    KilledLog {
        path: path.display().to_string(),
        rows,
        truncated_bytes,
        error: match (&ours, &py) {
            (Err(e), _) => Some(e.to_string()),
            (_, Some(Err(e))) => Some(e.clone()),
            _ => None,
        },
        pyulog_rows: py.and_then(Result::ok),
    }
}

/// Rows per topic as pyulog (an independent reader) reads the log.
fn pyulog_rows(
    python: &std::path::Path,
    log: &std::path::Path,
) -> Result<BTreeMap<String, u64>, String> {
    const SCRIPT: &str = "import json, sys\n\
from pyulog import ULog\n\
u = ULog(sys.argv[1])\n\
rows = {}\n\
for d in u.data_list:\n    rows[d.name] = rows.get(d.name, 0) + len(d.data['timestamp'])\n\
print(json.dumps(rows))\n";
    let out = std::process::Command::new(python)
        .arg("-c")
        .arg(SCRIPT)
        .arg(log)
        .output()
        .map_err(|e| format!("{}: {e}", python.display()))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        return Err(format!(
            "pyulog: {}",
            err.lines().last().unwrap_or("failed")
        ));
    }
    serde_json::from_slice(&out.stdout).map_err(|e| format!("pyulog's output: {e}"))
}
