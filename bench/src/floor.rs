//! The machine's own timing floor, measured in the same run as the
//! pipeline: `cyclictest` (rt-tests) where installed, and always a
//! built-in stall detector — a 1 kHz absolute-deadline timer thread that
//! records its wake-up lateness and the time windows of machine stalls, so
//! each missed deadline of the pipeline can be attributed to a stall of the
//! machine (the host pausing this VM) or to the pipeline itself.

use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;

use hdrhistogram::Histogram;
use services::runtime::monotonic_ns;
use services::runtime::ticker::sleep_until;

/// A wake-up later than this is a machine stall.
pub const STALL_NS: u64 = 1_000_000;

#[derive(Debug, Clone)]
pub struct Floor {
    /// Wake-up lateness of a 1 kHz timer, ns.
    pub latency: Histogram<u64>,
    /// Stall windows (start, end), ns of CLOCK_MONOTONIC.
    pub stalls: Vec<(u64, u64)>,
    pub source: &'static str,
    pub cycles: u64,
    /// Cycles lost inside stalls (each stall of d ms loses ~d cycles).
    pub lost_cycles: u64,
}

impl Floor {
    /// Whether [a, b] overlaps a recorded stall (with `margin_ns` around it).
    pub fn stalled_during(&self, a: u64, b: u64, margin_ns: u64) -> bool {
        self.stalls
            .iter()
            .any(|&(s, e)| a <= e + margin_ns && b + margin_ns >= s)
    }
}

/// The built-in detector, running until stopped.
pub struct StallDetector {
    stop: Arc<AtomicBool>,
    handle: JoinHandle<Floor>,
}

impl StallDetector {
    /// `priority` > 0 asks for SCHED_FIFO (as cyclictest -p does).
    pub fn start(core: Option<usize>, priority: u8) -> StallDetector {
        Self::start_at(core, priority, monotonic_ns() + 1_000_000)
    }

    /// As [`start`](Self::start), its first wake-up at `first_ns` (then one
    /// per ms on that grid).
    pub fn start_at(core: Option<usize>, priority: u8, first_ns: u64) -> StallDetector {
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let handle = std::thread::spawn(move || {
            let _ = services::runtime::rt::apply(&services::config::ProcessPlacement {
                core: core.map_or(-1, |c| c as i32),
                priority,
            });
            let mut h = crate::source::histogram();
            let mut stalls = vec![];
            let mut cycles = 0u64;
            let mut lost = 0u64;
            let period = 1_000_000u64;
            let mut next = first_ns;
            while !s.load(Ordering::Relaxed) {
                sleep_until(next);
                let now = monotonic_ns();
                let late = now.saturating_sub(next);
                let _ = h.record(late.max(1));
                cycles += 1;
                if late > STALL_NS {
                    stalls.push((next, now));
                    lost += late / period;
                }
                next += period;
                if now >= next {
                    next = now + period;
                }
            }
            Floor {
                latency: h,
                stalls,
                source: "built-in 1 kHz stall detector",
                cycles,
                lost_cycles: lost,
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
        source: "cyclictest -S -m -p 80 -i 1000",
        cycles,
        lost_cycles: 0,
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
