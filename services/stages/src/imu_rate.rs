//! IMU stream supervision: no flight on a starved link. The estimator counts
//! the real samples per window of autopilot time (the watchdog's steps move
//! that clock when samples stop); a window with too few marks the stream
//! starved. It recovers after one window back at rate the first time (a
//! restarted process or a short outage comes back at once), but a stream
//! that starves again within `FLAP_US` of its recovery must stay at rate
//! for `estimator.rate_recover_s` (hysteresis): stray samples and bursts of
//! a collapsed link never make the estimate usable again. Arming needs the
//! last window at rate. Pure: no allocation, no I/O.

/// A starvation this soon after a recovery is a flapping link.
pub const FLAP_US: u64 = 2_000_000;

use flight_settings::config::Config;

#[derive(Debug, Clone, PartialEq)]
pub struct ImuRateMonitor {
    window_us: u64,
    /// Fewer samples in a window: starved.
    min_count: u32,
    /// Fewer samples in a window: rate low (no arming, no recovery).
    arm_count: u32,
    recover_windows: u32,
    window_start_us: Option<u64>,
    count: u32,
    good_in_row: u32,
    /// Good windows this starvation needs (1, or `recover_windows` when flapping).
    needed: u32,
    /// Autopilot time of the last recovery.
    recovered_us: Option<u64>,
    clock_us: u64,
    starved: bool,
    rate_low: bool,
    last_rate_hz: f64,
    /// Windows that marked the stream starved.
    pub starvations: u64,
}

impl ImuRateMonitor {
    pub fn new(c: &Config) -> Self {
        let e = &c.estimator;
        let window_s = e.rate_window_ms * 1e-3;
        let expected = window_s * c.pipeline.imu_rate_hz;
        Self {
            window_us: (window_s * 1e6).round() as u64,
            min_count: (e.min_rate_fraction * expected).ceil() as u32,
            arm_count: (e.arm_rate_fraction * expected).ceil() as u32,
            recover_windows: ((e.rate_recover_s / window_s).ceil() as u32).max(1),
            window_start_us: None,
            count: 0,
            good_in_row: 0,
            needed: 1,
            recovered_us: None,
            clock_us: 0,
            starved: false,
            // A stream proves its rate before arming.
            rate_low: true,
            last_rate_hz: 0.0,
            starvations: 0,
        }
    }

    /// A real sample with autopilot time `t_us`.
    pub fn sample(&mut self, t_us: u64) {
        self.advance(t_us);
        self.count = self.count.saturating_add(1);
    }

    /// The estimator's clock reached `t_us` (a watchdog step, or a sample
    /// just before [`sample`](Self::sample)).
    pub fn advance(&mut self, t_us: u64) {
        let start = *self.window_start_us.get_or_insert(t_us);
        self.clock_us = self.clock_us.max(t_us);
        if t_us < start.saturating_add(self.window_us) {
            return;
        }
        let windows = (t_us - start) / self.window_us;
        self.close(self.count);
        if windows > 1 {
            // A jump over whole windows without a sample (no watchdog, or a
            // gap): they were empty.
            self.close(0);
        }
        self.window_start_us = Some(start + windows * self.window_us);
        self.count = 0;
    }

    fn close(&mut self, n: u32) {
        self.last_rate_hz = f64::from(n) * 1e6 / self.window_us as f64;
        self.rate_low = n < self.arm_count;
        if n < self.min_count {
            if !self.starved {
                self.starvations += 1;
                let flapping = self
                    .recovered_us
                    .is_some_and(|r| self.clock_us.saturating_sub(r) < FLAP_US);
                self.needed = if flapping { self.recover_windows } else { 1 };
            }
            self.starved = true;
            self.good_in_row = 0;
        } else if self.rate_low {
            // Between the thresholds: no progress towards recovery.
            self.good_in_row = 0;
        } else {
            self.good_in_row = self.good_in_row.saturating_add(1);
            if self.starved && self.good_in_row >= self.needed {
                self.starved = false;
                self.recovered_us = Some(self.clock_us);
            }
        }
    }

    /// The stream fell below `estimator.min_rate_fraction` and has not yet
    /// come back (one window at rate; `estimator.rate_recover_s` of them
    /// when it starved again within [`FLAP_US`] of its last recovery).
    pub fn starved(&self) -> bool {
        self.starved
    }

    /// The last window was below `estimator.arm_rate_fraction` (or the
    /// stream is starved).
    pub fn rate_low(&self) -> bool {
        self.rate_low || self.starved
    }

    /// Samples per second over the last closed window (0 before the first).
    pub fn rate_hz(&self) -> f64 {
        self.last_rate_hz
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn monitor() -> ImuRateMonitor {
        ImuRateMonitor::new(&Config::default_config())
    }

    /// Feeds samples every `period_us` from `*t` for `span_us`.
    fn feed(m: &mut ImuRateMonitor, t: &mut u64, period_us: u64, span_us: u64) {
        let end = *t + span_us;
        while *t < end {
            m.sample(*t);
            *t += period_us;
        }
    }

    #[test]
    fn arming_waits_for_a_window_at_rate_and_a_flapping_stream_needs_the_recovery_time() {
        let c = Config::default_config();
        let mut m = monitor();
        assert!(
            !m.starved() && m.rate_low(),
            "no arming before a window at rate"
        );
        let mut t = 1_000;
        let window_us = (c.estimator.rate_window_ms * 1e3) as u64;
        feed(&mut m, &mut t, 1_000, 2 * window_us);
        assert!(!m.starved() && !m.rate_low());
        assert!((m.rate_hz() - 1000.0).abs() < 1.0, "{}", m.rate_hz());
        // an outage (a restarted ingest): back after one window at rate
        for _ in 0..200 {
            m.advance(t);
            t += 1_000;
        }
        assert!(m.starved());
        feed(&mut m, &mut t, 1_000, 2 * window_us + 1_000);
        assert!(!m.starved(), "the first recovery is fast");
        // starved again within FLAP_US: rate_recover_s of windows needed
        for _ in 0..200 {
            m.advance(t);
            t += 1_000;
        }
        assert!(m.starved());
        let recover_us = (c.estimator.rate_recover_s * 1e6) as u64;
        feed(&mut m, &mut t, 1_000, recover_us - window_us);
        assert!(m.starved(), "flapping: not before rate_recover_s");
        feed(&mut m, &mut t, 1_000, 3 * window_us);
        assert!(!m.starved());
        assert_eq!(m.starvations, 2);
    }

    #[test]
    fn a_collapsed_stream_stays_starved_through_stray_bursts() {
        let mut m = monitor();
        let mut t = 1_000;
        feed(&mut m, &mut t, 1_000, 2_000_000);
        assert!(!m.starved());
        // 1 Hz with bursts of 25 samples at 1 kHz; the watchdog moves the
        // clock each period between them.
        for _ in 0..5 {
            feed(&mut m, &mut t, 1_000, 25_000);
            assert!(m.starved() || t < 2_100_000, "starved within a window");
            for _ in 0..975 {
                m.advance(t);
                t += 1_000;
            }
            assert!(m.starved() && m.rate_low());
        }
        assert_eq!(m.starvations, 1);
    }

    #[test]
    fn a_partial_collapse_is_caught_and_half_rate_does_not_recover() {
        let mut m = monitor();
        let mut t = 1_000;
        feed(&mut m, &mut t, 1_000, 2_000_000);
        // 100 Hz: the watchdog would only mark it DEGRADED (10 ms gaps < 20 missed)
        let collapse = t;
        while t < collapse + 200_000 {
            m.sample(t);
            for k in 1..10 {
                m.advance(t + k * 1_000);
            }
            t += 10_000;
        }
        assert!(m.starved());
        // back at 700 Hz: above min, below arm → still starved, rate low
        feed(&mut m, &mut t, 1_428, 3_000_000);
        assert!(m.starved() && m.rate_low());
        feed(&mut m, &mut t, 1_000, 1_000_000);
        assert!(!m.starved());
    }

    #[test]
    fn a_time_jump_over_empty_windows_starves() {
        let mut m = monitor();
        let mut t = 1_000;
        feed(&mut m, &mut t, 1_000, 2_000_000);
        assert!(!m.starved());
        // no watchdog: the next sample comes 1 s later
        t += 1_000_000;
        m.sample(t);
        assert!(m.starved());
    }

    #[test]
    fn a_short_gap_inside_a_window_is_not_a_starvation() {
        let mut m = monitor();
        let mut t = 1_000;
        feed(&mut m, &mut t, 1_000, 2_000_000);
        // a 20 ms machine stall (the VM's host pauses it), then at rate
        for _ in 0..20 {
            m.advance(t);
            t += 1_000;
        }
        feed(&mut m, &mut t, 1_000, 500_000);
        assert!(!m.starved());
        assert_eq!(m.starvations, 0);
    }
}
