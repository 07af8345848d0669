//! Machine stalls, as a run measures them. This VM is paused by its host
//! for 50–180 ms every few seconds (docs/failsafe.md, PLATFORM-NOTES): a
//! fault trial that overlaps such a pause cannot meet a 25 ms bound,
//! whatever the software does, so it is reported as *stalled*: next to its
//! measured time, counted apart in the verdict, never hidden.
//!
//! Two witnesses: the detector's threads, one pinned to each core, which
//! sleep 1 ms at a time on CLOCK_MONOTONIC (at SCHED_FIFO 90 when
//! permitted, so a busy pipeline cannot delay them) and record every
//! wake-up that came later than the threshold; and the IMU stream's own
//! reception gaps ([`stream_gaps`]), which show the autopilot's stream
//! interrupted whatever held it (a stall the detectors saw, or the
//! simulator's process held off on its own core).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use serde::Serialize;

use ipc_types::monotonic_ns;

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
    handles: Vec<JoinHandle<()>>,
    started_ns: u64,
}

impl StallDetector {
    /// Starts one detector thread on each core this process may run on (a
    /// host can pause one vCPU alone, which a single unpinned detector on
    /// the other core would miss; a whole-machine pause shows on each);
    /// gaps over `threshold_ns` are recorded.
    pub fn start(threshold_ns: u64) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let stalls = Arc::new(Mutex::new(Vec::new()));
        // Before the threads' first clock read, which may record a stall.
        let started_ns = monotonic_ns();
        let cores: Vec<Option<core_affinity::CoreId>> = match core_affinity::get_core_ids() {
            Some(ids) if !ids.is_empty() => ids.into_iter().map(Some).collect(),
            _ => vec![None],
        };
        let handles = cores
            .into_iter()
            .filter_map(|core| {
                let (s, st) = (stop.clone(), stalls.clone());
                std::thread::Builder::new()
                    .name("stall-detector".into())
                    .spawn(move || {
                        if let Some(c) = core {
                            core_affinity::set_for_current(c);
                        }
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
                    .ok()
            })
            .collect();
        Self {
            stop,
            stalls,
            handles,
            started_ns,
        }
    }

    /// Whether the detector threads are running (a failed spawn leaves them
    /// off, and then no trial can be excused by a stall).
    pub fn running(&self) -> bool {
        !self.handles.is_empty()
    }

    pub fn started_ns(&self) -> u64 {
        self.started_ns
    }

    /// The stalls seen so far, on any core.
    pub fn stalls(&self) -> Vec<Stall> {
        self.stalls.lock().map(|v| v.clone()).unwrap_or_default()
    }
}

impl Drop for StallDetector {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for h in self.handles.drain(..) {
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

/// The gaps longer than `longer_than_ns` between consecutive receptions of
/// the recorded IMU samples that start at or after `from_ns` and end by
/// `to_ns`: interruptions of the stream (the autopilot's host stalled, or
/// an injected fault), as stalls.
pub fn stream_gaps(
    imu: &[ipc_types::ImuSample],
    longer_than_ns: u64,
    from_ns: u64,
    to_ns: u64,
) -> impl Iterator<Item = Stall> + '_ {
    imu.windows(2)
        .map(|w| (w[0].trace.rx_ns, w[1].trace.rx_ns))
        .filter(move |&(a, b)| a >= from_ns && b <= to_ns && b > a + longer_than_ns)
        .map(|(start_ns, end_ns)| Stall { start_ns, end_ns })
}

/// Of the commands sent at `sent_ns`, those not explained by a stall: a
/// command is explained when a measured stall or an IMU stream gap longer
/// than `deadline_ns` (either is a pause the actuator's input deadline
/// cannot ride out) ended within `deadline_ns` + 5 ms before it, or
/// overlaps it. Returns (explained, unexplained).
pub fn explained_by_stalls(
    sent_ns: impl Iterator<Item = u64>,
    stalls: &[Stall],
    imu: &[ipc_types::ImuSample],
    deadline_ns: u64,
) -> (usize, usize) {
    let gaps: Vec<Stall> = stream_gaps(imu, deadline_ns, 0, u64::MAX).collect();
    let reach = deadline_ns + DEFAULT_THRESHOLD_NS;
    let (mut yes, mut no) = (0, 0);
    for s in sent_ns {
        let from = s.saturating_sub(reach);
        let near = |v: &[Stall]| overlapping(v, from, s).is_some();
        if near(stalls) || near(&gaps) {
            yes += 1;
        } else {
            no += 1;
        }
    }
    (yes, no)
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
