//! Memory and file descriptors of every process of a long flight, sampled
//! from /proc: per incarnation (a restarted process is a new one), its
//! resident set and open descriptors one minute after it was first seen
//! and at its last sample.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::flight::Flight;
use flight_processes::supervisor::Role;

/// The roles sampled (the pipeline, the sim and the readers).
const ROLES: [Role; 7] = [
    Role::Sim,
    Role::Ingest,
    Role::Estimator,
    Role::Controller,
    Role::Actuator,
    Role::Telemetry,
    Role::Logger,
];

/// Growth is judged from this long after a process was first seen.
pub const SETTLE_S: f64 = 60.0;
/// …over at least this long after that.
pub const JUDGED_SPAN_S: f64 = 120.0;
/// Flat: resident set grew by less than this fraction.
pub const MAX_GROWTH: f64 = 0.01;

/// One process incarnation's figures.
#[derive(Debug, Clone, Serialize)]
pub struct Growth {
    pub role: String,
    pub pid: u32,
    /// First to last sample, s.
    pub lived_s: f64,
    /// At [`SETTLE_S`] (None: it did not live that long).
    pub rss_kb_settled: Option<u64>,
    pub fds_settled: Option<u64>,
    pub rss_kb_last: u64,
    pub fds_last: u64,
    pub rss_kb_max: u64,
    pub fds_max: u64,
}

impl Growth {
    /// Lived long enough after settling for its growth to mean something.
    pub fn judged(&self) -> bool {
        self.lived_s >= SETTLE_S + JUDGED_SPAN_S
    }

    /// Resident-set growth after settling, fraction.
    pub fn rss_growth(&self) -> Option<f64> {
        let s = self.rss_kb_settled? as f64;
        Some((self.rss_kb_last as f64 - s) / s.max(1.0))
    }

    /// Descriptors opened after settling and still open.
    pub fn fd_growth(&self) -> Option<i64> {
        Some(self.fds_last as i64 - self.fds_settled? as i64)
    }

    /// Memory and descriptors flat after settling.
    pub fn flat(&self) -> bool {
        self.rss_growth().is_some_and(|g| g < MAX_GROWTH)
            && self.fd_growth().is_some_and(|g| g <= 0)
    }
}

#[derive(Debug, Default)]
struct Incarnation {
    first_ns: u64,
    settled: Option<(u64, u64)>,
    last: (u64, u64, u64),
    max: (u64, u64),
}

/// The samples so far, by (role, pid).
#[derive(Debug, Default)]
pub struct ResourceMonitor {
    seen: BTreeMap<(String, u32), Incarnation>,
    /// Reads of /proc that failed (a process between exit and reaping).
    pub failed_reads: u64,
}

impl ResourceMonitor {
    /// Samples every running process of the flight, and this one as "faults".
    pub fn sample(&mut self, f: &Flight, now_ns: u64) {
        let pids = ROLES
            .iter()
            .filter_map(|r| Some((r.name(), f.pid(*r)?)))
            .chain(std::iter::once(("faults", std::process::id())));
        for (role, pid) in pids {
            let Some((rss, fds)) = read_proc(pid) else {
                self.failed_reads += 1;
                continue;
            };
            let inc = self
                .seen
                .entry((role.to_string(), pid))
                .or_insert(Incarnation {
                    first_ns: now_ns,
                    ..Incarnation::default()
                });
            if inc.settled.is_none() && now_ns - inc.first_ns >= (SETTLE_S * 1e9) as u64 {
                inc.settled = Some((rss, fds));
            }
            inc.last = (now_ns, rss, fds);
            inc.max = (inc.max.0.max(rss), inc.max.1.max(fds));
        }
    }

    /// Every incarnation seen, in role order.
    pub fn growth(&self) -> Vec<Growth> {
        self.seen
            .iter()
            .map(|((role, pid), i)| Growth {
                role: role.clone(),
                pid: *pid,
                lived_s: (i.last.0.saturating_sub(i.first_ns)) as f64 / 1e9,
                rss_kb_settled: i.settled.map(|s| s.0),
                fds_settled: i.settled.map(|s| s.1),
                rss_kb_last: i.last.1,
                fds_last: i.last.2,
                rss_kb_max: i.max.0,
                fds_max: i.max.1,
            })
            .collect()
    }
}

/// (VmRSS kB, open descriptors) of `pid`.
fn read_proc(pid: u32) -> Option<(u64, u64)> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()?;
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count() as u64;
    Some((rss, fds))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_has_a_resident_set_and_descriptors() {
        let (rss, fds) = read_proc(std::process::id()).unwrap();
        assert!(rss > 100 && fds >= 3, "{rss} kB, {fds} fds");
        assert!(read_proc(u32::MAX).is_none());
    }

    #[test]
    fn growth_is_judged_only_after_settling_and_long_enough() {
        let g = |settled: Option<u64>, last: u64, lived_s: f64| Growth {
            role: "x".into(),
            pid: 1,
            lived_s,
            rss_kb_settled: settled,
            fds_settled: settled.map(|_| 10),
            rss_kb_last: last,
            fds_last: 10,
            rss_kb_max: last,
            fds_max: 10,
        };
        assert!(g(Some(1000), 1009, 200.0).flat());
        assert!(!g(Some(1000), 1010, 200.0).flat());
        assert!(!g(Some(1000), 1009, 100.0).judged());
        assert!(!g(None, 1000, 50.0).flat());
    }
}
