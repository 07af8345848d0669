//! A machine-stall detector. This VM is paused by its host for 50–180 ms
//! every few seconds (docs/failsafe.md, PLATFORM-NOTES): a fault trial that
//! overlaps such a pause cannot meet a 25 ms bound, whatever the software
//! does, so it is reported as *stalled* — next to its measured time, never
//! hidden and never counted as a pass.
//!
//! A thread sleeps 1 ms at a time on CLOCK_MONOTONIC (at SCHED_FIFO 90 when
//! permitted, so a busy pipeline cannot delay it) and records every wake-up
//! that came later than the threshold.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use serde::Serialize;

use crate::runtime::monotonic_ns;

/// One gap in the detector's 1 ms sleeps: from the last on-time wake-up to
/// the late one, CLOCK_MONOTONIC ns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Stall {
    pub start_ns: u64,
    pub end_ns: u64,
}

impl Stall {
    pub fn duration_ms(&self) -> f64 {
        (self.end_ns - self.start_ns) as f64 / 1e6
    }
}

/// Gaps longer than this count as a stall: the margin of the time-to-safe
/// target (deadline + 5 ms).
pub const DEFAULT_THRESHOLD_NS: u64 = 5_000_000;

/// The detector's sleep.
const PERIOD_NS: u64 = 1_000_000;

/// A wake-up at `now_ns` after a sleep of `period_ns` begun at `last_ns` is
/// a stall when it overran by more than `threshold_ns`.
fn gap(last_ns: u64, now_ns: u64, period_ns: u64, threshold_ns: u64) -> Option<Stall> {
    (now_ns.saturating_sub(last_ns) > period_ns + threshold_ns).then_some(Stall {
        start_ns: last_ns,
        end_ns: now_ns,
    })
}

pub struct StallDetector {
    stop: Arc<AtomicBool>,
    stalls: Arc<Mutex<Vec<Stall>>>,
    handle: Option<JoinHandle<()>>,
    started_ns: u64,
}

impl StallDetector {
    /// Starts the detector thread; gaps over `threshold_ns` are recorded.
    pub fn start(threshold_ns: u64) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let stalls = Arc::new(Mutex::new(Vec::new()));
        let (s, st) = (stop.clone(), stalls.clone());
        let handle = std::thread::Builder::new()
            .name("stall-detector".into())
            .spawn(move || {
                raise_priority();
                let mut last = monotonic_ns();
                while !s.load(Ordering::Relaxed) {
                    std::thread::sleep(Duration::from_millis(1));
                    let now = monotonic_ns();
                    if let Some(g) = gap(last, now, PERIOD_NS, threshold_ns) {
                        if let Ok(mut v) = st.lock() {
                            v.push(g);
                        }
                    }
                    last = now;
                }
            })
            .ok();
        Self {
            stop,
            stalls,
            handle,
            started_ns: monotonic_ns(),
        }
    }

    /// Whether the detector thread is running (a failed spawn leaves it off,
    /// and then no trial can be excused by a stall).
    pub fn running(&self) -> bool {
        self.handle.is_some()
    }

    pub fn started_ns(&self) -> u64 {
        self.started_ns
    }

    /// The stalls seen so far.
    pub fn stalls(&self) -> Vec<Stall> {
        self.stalls.lock().map(|v| v.clone()).unwrap_or_default()
    }
}

impl Drop for StallDetector {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

/// SCHED_FIFO 90 for the calling thread, when permitted (root); otherwise
/// the detector runs at normal priority and may also report load as stalls.
fn raise_priority() {
    // SAFETY: plain libc calls on the calling thread with a valid param.
    unsafe {
        let param = libc::sched_param { sched_priority: 90 };
        let _ = libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param);
    }
}

/// The longest stall overlapping `[from_ns, to_ns]`.
pub fn overlapping(stalls: &[Stall], from_ns: u64, to_ns: u64) -> Option<Stall> {
    stalls
        .iter()
        .filter(|s| s.start_ns <= to_ns && s.end_ns >= from_ns)
        .max_by_key(|s| s.end_ns - s.start_ns)
        .copied()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overlap_picks_the_longest_stall_touching_the_window() {
        let s = [
            Stall {
                start_ns: 10,
                end_ns: 20,
            },
            Stall {
                start_ns: 30,
                end_ns: 90,
            },
            Stall {
                start_ns: 100,
                end_ns: 105,
            },
        ];
        assert_eq!(overlapping(&s, 21, 29), None);
        assert_eq!(overlapping(&s, 15, 35), Some(s[1]));
        assert_eq!(overlapping(&s, 95, 200), Some(s[2]));
        assert!((s[1].duration_ms() - 60e-6).abs() < 1e-12);
    }

    #[test]
    fn only_an_overrun_beyond_the_threshold_is_a_stall() {
        let ms = 1_000_000;
        assert_eq!(gap(0, ms + 200_000, ms, 5 * ms), None, "normal jitter");
        assert_eq!(gap(0, 6 * ms, ms, 5 * ms), None, "exactly at the threshold");
        assert_eq!(
            gap(3, 80 * ms, ms, 5 * ms),
            Some(Stall {
                start_ns: 3,
                end_ns: 80 * ms
            })
        );
        // a clock read out of order never panics
        assert_eq!(gap(10, 5, ms, 5 * ms), None);
    }

    #[test]
    fn the_detector_runs_and_records_only_real_overruns() {
        let d = StallDetector::start(DEFAULT_THRESHOLD_NS);
        assert!(d.running());
        std::thread::sleep(Duration::from_millis(30));
        for s in d.stalls() {
            assert!(s.end_ns - s.start_ns > PERIOD_NS + DEFAULT_THRESHOLD_NS);
            assert!(s.start_ns >= d.started_ns());
        }
    }
}
