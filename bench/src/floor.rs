//! The machine's own timing floor, measured in the same run as the
//! pipeline: `cyclictest` (rt-tests) where installed, and always a
//! built-in stall detector — an absolute-deadline timer thread that records
//! its wake-up lateness and the time windows of machine stalls, so each
//! missed deadline of the pipeline can be attributed to a stall of the
//! machine (the host pausing this VM) or to the pipeline itself.

use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

use flight_runtime::ticker::sleep_until;
use hdrhistogram::Histogram;
use ipc_types::monotonic_ns;

/// A wake-up later than this is a machine stall: a FIFO thread alone on
/// its core is woken within 60 µs at p99 here, so 0.4 ms late is the core
/// not running it.
pub const STALL_NS: u64 = 400_000;

/// The sampling period of the detectors that watch a measured window: a
/// stall of `SAMPLE_NS + STALL_NS` = 0.9 ms or more delays at least one
/// wake-up by `STALL_NS` whatever its phase, so every stall long enough to
/// cost a 1 kHz deadline is recorded (at 1 ms sampling, a 1.2 ms stall could
/// show as 0.2 ms late).
pub const SAMPLE_NS: u64 = 500_000;

#[derive(Debug, Clone)]
pub struct Floor {
    /// Wake-up lateness of a 1 kHz timer, ns.
    pub latency: Histogram<u64>,
    /// Stall windows (the late wake-up's deadline, its wake-up), ns of
    /// CLOCK_MONOTONIC; the stall itself may have begun up to one
    /// `period_ns` earlier (the detector's previous wake-up was on time).
    pub stalls: Vec<(u64, u64)>,
    /// The detector's period (0: not a sampling detector, e.g. cyclictest's
    /// histogram, which records no windows).
    pub period_ns: u64,
    pub source: &'static str,
    pub cycles: u64,
}

impl Floor {
    /// The source and, for the built-in detector, its period.
    pub fn describe(&self) -> String {
        if self.period_ns == 0 {
            self.source.to_string()
        } else {
            format!(
                "{} (a wake-up every {} µs)",
                self.source,
                self.period_ns / 1000
            )
        }
    }

    /// Whether [a, b] overlaps a recorded stall, each widened by one
    /// detector period before its late deadline (where it may have begun).
    pub fn stalled_during(&self, a: u64, b: u64) -> bool {
        self.stalls
            .iter()
            .any(|&(s, e)| a <= e && b + self.period_ns >= s)
    }
}

/// The built-in detector, running until stopped.
pub struct StallDetector {
    stop: Arc<AtomicBool>,
    handle: JoinHandle<Floor>,
}

impl StallDetector {
    /// A 1 kHz detector (cyclictest's `-i 1000`); `priority` > 0 asks for
    /// SCHED_FIFO (as cyclictest -p does).
    pub fn start(core: Option<usize>, priority: u8) -> StallDetector {
        Self::start_at(core, priority, monotonic_ns() + 1_000_000, 1_000_000)
    }

    /// Its first wake-up at `first_ns`, then one per `period_ns` on that grid.
    pub fn start_at(
        core: Option<usize>,
        priority: u8,
        first_ns: u64,
        period_ns: u64,
    ) -> StallDetector {
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let handle = std::thread::spawn(move || {
            let _ = flight_runtime::rt::apply(&flight_settings::config::ProcessPlacement {
                core: core.map_or(-1, |c| c as i32),
                priority,
            });
            let mut h = crate::source::histogram();
            let mut stalls = vec![];
            let mut cycles = 0u64;
            let period = period_ns.max(1);
            let mut next = first_ns;
            while !s.load(Ordering::Relaxed) {
                sleep_until(next);
                let now = monotonic_ns();
                let late = now.saturating_sub(next);
                let _ = h.record(late.max(1));
                cycles += 1;
                if late > STALL_NS {
                    stalls.push((next, now));
                }
                next += period;
                if now >= next {
                    next = now + period;
                }
            }
            Floor {
                latency: h,
                stalls,
                period_ns: period,
                source: "built-in stall detector",
                cycles,
            }
        });
        StallDetector { stop, handle }
    }

    pub fn stop(self) -> Floor {
        self.stop.store(true, Ordering::Relaxed);
        self.handle.join().expect("stall detector")
    }
}

/// `cyclictest -S -m -p 80 -i 1000 -D <s> -q -h 100000` if installed.
pub fn cyclictest(seconds: u64) -> Option<Floor> {
    let out = Command::new("cyclictest")
        .args(["-S", "-m", "-p", "80", "-i", "1000", "-q", "-h", "100000"])
        .args(["-D", &seconds.to_string()])
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    let text = String::from_utf8_lossy(&out.stdout);
    let mut h = crate::source::histogram();
    let mut max_us = 0u64;
    let mut cycles = 0u64;
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("# Max Latencies:") {
            max_us = rest
                .split_whitespace()
                .filter_map(|v| v.parse::<u64>().ok())
                .max()
                .unwrap_or(0);
        }
        if line.starts_with('#') {
            continue;
        }
        let mut it = line.split_whitespace();
        let Some(us) = it.next().and_then(|v| v.parse::<u64>().ok()) else {
            continue;
        };
        let count: u64 = it.filter_map(|v| v.parse::<u64>().ok()).sum();
        if count > 0 {
            let _ = h.record_n((us * 1000).max(1), count);
            cycles += count;
        }
    }
    if max_us * 1000 > h.max() {
        let _ = h.record(max_us * 1000);
    }
    Some(Floor {
        latency: h,
        stalls: vec![],
        period_ns: 0,
        source: "cyclictest -S -m -p 80 -i 1000",
        cycles,
    })
}

/// Loads every core with a busy loop at normal priority (the "CPU hog").
pub struct Hog {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl Hog {
    pub fn start(cores: usize) -> Hog {
        let stop = Arc::new(AtomicBool::new(false));
        let threads = (0..cores)
            .map(|c| {
                let s = stop.clone();
                std::thread::spawn(move || {
                    core_affinity::set_for_current(core_affinity::CoreId { id: c });
                    let mut x = 0u64;
                    while !s.load(Ordering::Relaxed) {
                        x = std::hint::black_box(
                            x.wrapping_mul(6364136223846793005).wrapping_add(1),
                        );
                    }
                })
            })
            .collect();
        Hog { stop, threads }
    }

    pub fn stop(self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads {
            let _ = t.join();
        }
    }
}

/// Keeps one core busy at SCHED_IDLE (it yields to anything else at once):
/// a halted vCPU costs a VM exit and cold caches on its next wake-up.
pub struct KeepAlive {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl KeepAlive {
    pub fn start(core: usize) -> KeepAlive {
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let thread = std::thread::spawn(move || {
            core_affinity::set_for_current(core_affinity::CoreId { id: core });
            // SAFETY: sched_setscheduler on this thread with a valid param.
            unsafe {
                let p = libc::sched_param { sched_priority: 0 };
                libc::sched_setscheduler(0, libc::SCHED_IDLE, &p);
            }
            while !s.load(Ordering::Relaxed) {
                std::hint::spin_loop();
            }
        });
        KeepAlive {
            stop,
            thread: Some(thread),
        }
    }
}

impl Drop for KeepAlive {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stall_may_have_begun_one_period_before_its_late_deadline() {
        let ms = 1_000_000;
        let f = Floor {
            latency: crate::source::histogram(),
            // the wake-up due at 10 ms came at 10.5 ms
            stalls: vec![(10 * ms, 10 * ms + ms / 2)],
            period_ns: SAMPLE_NS,
            source: "test",
            cycles: 0,
        };
        assert!(f.stalled_during(9 * ms + 600_000, 9 * ms + 700_000));
        assert!(f.stalled_during(10 * ms + 100_000, 12 * ms));
        assert!(!f.stalled_during(9 * ms, 9 * ms + 400_000), "before");
        assert!(!f.stalled_during(10 * ms + 600_000, 11 * ms), "after");
    }
}
