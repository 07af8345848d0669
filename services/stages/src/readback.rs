//! Read-back stage: the autopilot's SERVO_OUTPUT_RAW against the motor
//! commands the actuator sent ([`ActuatorSample::pwm_us`]), on the
//! autopilot's clock, out as a [`ReadbackSample`].
//!
//! Time alignment: each command is keyed by the autopilot time it can act
//! from — the `sensor_time_us` of the IMU sample it descends from, or the
//! newest IMU time ingest has seen when that is later (a failsafe command
//! repeats an old trace but is sent now). An output reported at autopilot
//! time T must lie, motor by motor, inside the envelope [min, max] of the
//! commands keyed in [T − [`WINDOW_US`], T], widened by the tolerance: that
//! absorbs link latency, the autopilot's output rate and re-ordering without
//! a latency model. No command in the window (nothing sent, or the autopilot
//! flying its own failsafe) is "no history", not a mismatch.
//!
//! A mismatch that lasts `actuator.readback_warn_ms` (autopilot time) sets
//! WARNING, `actuator.readback_failsafe_ms` sets FAILSAFE; any matching
//! report clears both. Outputs 1–4 are motors 1–4 (PX4 main outputs of the
//! Quad X mixer; ArduPilot SERVO1–4 = RCIN9–12).

use ipc_types::{readback_flags, ReadbackSample, LAYOUT_VERSION};
use serde::Serialize;

use flight_settings::config::Config;

/// Commands older than this (autopilot time) before an output report do not
/// explain it, µs.
pub const WINDOW_US: u64 = 100_000;

/// Commands kept: 256 ms at 1 kHz, more than the window.
const HISTORY: usize = 256;

#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq, Eq)]
pub struct ReadbackCounters {
    pub commands: u64,
    pub compared: u64,
    pub matched: u64,
    pub mismatched: u64,
    pub no_history: u64,
    /// Mismatches that lasted long enough to warn / to call the failsafe.
    pub warnings: u64,
    pub failsafes: u64,
    /// Largest output error ever seen, µs.
    pub max_error_us: u32,
}

#[derive(Debug, Clone, Copy, Default)]
struct Command {
    time_us: u64,
    pwm_us: [u16; 4],
}

pub struct ReadbackMonitor {
    ring: [Command; HISTORY],
    next: usize,
    len: usize,
    tolerance_us: u16,
    warn_us: u64,
    failsafe_us: u64,
    mismatch_since_us: Option<u64>,
    warned: bool,
    failed: bool,
    seq: u64,
    pub counters: ReadbackCounters,
}

/// SERVO_OUTPUT_RAW's 32-bit `time_usec` (it wraps after 71 min) widened to
/// the 64-bit autopilot time closest to `reference_us`.
pub fn widen_time_us(time_usec: u32, reference_us: u64) -> u64 {
    let base = reference_us & !0xffff_ffff;
    let candidates = [
        base.wrapping_sub(1 << 32) | time_usec as u64,
        base | time_usec as u64,
        base.wrapping_add(1 << 32) | time_usec as u64,
    ];
    let mut best = candidates[1];
    for c in candidates {
        if c.abs_diff(reference_us) < best.abs_diff(reference_us) {
            best = c;
        }
    }
    best
}

impl ReadbackMonitor {
    pub fn new(c: &Config) -> Self {
        let a = &c.actuator;
        let us = |ms: f64| {
            if ms > 0.0 {
                (ms * 1e3) as u64
            } else {
                u64::MAX
            }
        };
        Self {
            ring: [Command::default(); HISTORY],
            next: 0,
            len: 0,
            tolerance_us: a.readback_tolerance_us,
            warn_us: us(a.readback_warn_ms),
            failsafe_us: us(a.readback_failsafe_ms),
            mismatch_since_us: None,
            warned: false,
            failed: false,
            seq: 0,
            counters: ReadbackCounters::default(),
        }
    }

    /// Forgets commands and mismatch (a reconnect: the autopilot may have restarted).
    pub fn reset(&mut self) {
        self.len = 0;
        self.next = 0;
        self.clear_episode();
    }

    /// A command the actuator sent: `sensor_time_us` from its trace,
    /// `latest_imu_time_us` the newest HIGHRES_IMU time ingest has seen.
    pub fn command(&mut self, sensor_time_us: u64, latest_imu_time_us: u64, pwm_us: [u16; 4]) {
        self.counters.commands += 1;
        self.ring[self.next] = Command {
            time_us: sensor_time_us.max(latest_imu_time_us),
            pwm_us,
        };
        self.next = (self.next + 1) % HISTORY;
        self.len = (self.len + 1).min(HISTORY);
    }

    /// One SERVO_OUTPUT_RAW report at autopilot time `servo_time_us`.
    pub fn check(
        &mut self,
        servo_time_us: u64,
        outputs_us: &[u16; 8],
        rx_ns: u64,
    ) -> ReadbackSample {
        self.counters.compared += 1;
        let mut s = ReadbackSample {
            layout_version: LAYOUT_VERSION,
            seq: self.seq,
            servo_time_us,
            rx_ns,
            outputs_us: *outputs_us,
            commanded_min_us: [u16::MAX; 4],
            commanded_max_us: [0; 4],
            ..ReadbackSample::default()
        };
        self.seq += 1;
        let from = servo_time_us.saturating_sub(WINDOW_US);
        let mut any = false;
        for c in &self.ring[..self.len] {
            if c.time_us < from || c.time_us > servo_time_us {
                continue;
            }
            any = true;
            for i in 0..4 {
                s.commanded_min_us[i] = s.commanded_min_us[i].min(c.pwm_us[i]);
                s.commanded_max_us[i] = s.commanded_max_us[i].max(c.pwm_us[i]);
            }
        }
        if !any {
            self.counters.no_history += 1;
            self.clear_episode();
            s.commanded_min_us = [0; 4];
            s.flags = readback_flags::NO_HISTORY;
            return s;
        }
        let tol = self.tolerance_us as u32;
        for (i, &out) in outputs_us.iter().take(4).enumerate() {
            let out = out as u32;
            let (lo, hi) = (s.commanded_min_us[i] as u32, s.commanded_max_us[i] as u32);
            let err = lo.saturating_sub(out).max(out.saturating_sub(hi));
            s.max_error_us = s.max_error_us.max(err);
            if err > tol {
                s.mismatched_motors |= 1 << i;
            }
        }
        self.counters.max_error_us = self.counters.max_error_us.max(s.max_error_us);
        if s.mismatched_motors == 0 {
            self.counters.matched += 1;
            self.clear_episode();
            s.flags = readback_flags::MATCH;
            return s;
        }
        self.counters.mismatched += 1;
        let since = *self.mismatch_since_us.get_or_insert(servo_time_us);
        let lasted = servo_time_us.saturating_sub(since);
        s.mismatch_us = lasted;
        s.flags = readback_flags::MISMATCH;
        // Warnings and failsafes are counted once per mismatch episode.
        if lasted >= self.warn_us {
            s.flags |= readback_flags::WARNING;
            if !self.warned {
                self.warned = true;
                self.counters.warnings += 1;
            }
        }
        if lasted >= self.failsafe_us {
            s.flags |= readback_flags::FAILSAFE;
            if !self.failed {
                self.failed = true;
                self.counters.failsafes += 1;
            }
        }
        s
    }

    fn clear_episode(&mut self) {
        self.mismatch_since_us = None;
        self.warned = false;
        self.failed = false;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn monitor(warn_ms: f64, failsafe_ms: f64) -> ReadbackMonitor {
        let mut c = Config::default_config();
        c.actuator.readback_tolerance_us = 10;
        c.actuator.readback_warn_ms = warn_ms;
        c.actuator.readback_failsafe_ms = failsafe_ms;
        ReadbackMonitor::new(&c)
    }

    fn outputs(p: [u16; 4]) -> [u16; 8] {
        [p[0], p[1], p[2], p[3], 0, 0, 0, 0]
    }

    /// Commands every ms; the autopilot reports every 20 ms what it got
    /// `lag_us` earlier, plus `offset` on motor 1 from `fault_from_us` on.
    fn run(
        m: &mut ReadbackMonitor,
        until_us: u64,
        lag_us: u64,
        offset: i32,
        fault_from_us: u64,
    ) -> Vec<ReadbackSample> {
        // ±20 µs at 2 Hz: a hovering vehicle's motor commands
        let pwm = |t: u64| {
            let x = (1500.0 + 20.0 * (t as f64 * 4e-6 * std::f64::consts::PI).sin()).round() as u16;
            [x, x + 1, x + 2, x + 3]
        };
        let mut out = vec![];
        for t in (1000..until_us).step_by(1000) {
            m.command(t, t, pwm(t));
            if t % 20_000 == 0 && t > lag_us {
                let mut o = pwm(t - lag_us);
                if t >= fault_from_us {
                    o[0] = (o[0] as i32 + offset) as u16;
                }
                out.push(m.check(t, &outputs(o), 0));
            }
        }
        out
    }

    #[test]
    fn outputs_that_follow_the_commands_match_despite_latency() {
        let mut m = monitor(300.0, 1000.0);
        let v = run(&mut m, 2_000_000, 7_000, 0, u64::MAX);
        assert!(
            v.iter().all(|s| s.flags == readback_flags::MATCH),
            "{:?}",
            v.iter().find(|s| s.flags != readback_flags::MATCH)
        );
        assert_eq!(m.counters.mismatched, 0);
        assert!(m.counters.matched > 90);
    }

    #[test]
    fn a_persistent_offset_warns_then_calls_the_failsafe_on_autopilot_time() {
        let mut m = monitor(300.0, 1000.0);
        let v = run(&mut m, 3_000_000, 2_000, 150, 1_000_000);
        let first = |flag: u32| {
            v.iter()
                .find(|s| s.flags & flag != 0)
                .map(|s| s.servo_time_us)
        };
        assert_eq!(first(readback_flags::MISMATCH), Some(1_000_000));
        let warn = first(readback_flags::WARNING).unwrap();
        let fail = first(readback_flags::FAILSAFE).unwrap();
        assert!((1_300_000..=1_320_000).contains(&warn), "{warn}");
        assert!((2_000_000..=2_020_000).contains(&fail), "{fail}");
        let last = v.last().unwrap();
        assert_eq!(last.mismatched_motors, 0b0001);
        assert!(last.max_error_us >= 140, "{last:?}");
        assert_eq!((m.counters.warnings, m.counters.failsafes), (1, 1));
    }

    #[test]
    fn an_offset_within_tolerance_is_no_mismatch_and_a_short_glitch_no_warning() {
        let mut m = monitor(300.0, 1000.0);
        run(&mut m, 1_000_000, 2_000, 8, 0);
        assert_eq!(m.counters.mismatched, 0);
        // one bad report, then good ones: the episode ends without a warning
        let s = m.check(1_000_000, &outputs([900, 900, 900, 900]), 0);
        assert_eq!(s.flags, readback_flags::MISMATCH);
        assert_eq!(s.mismatched_motors, 0b1111);
        m.command(1_001_000, 1_001_000, [1600; 4]);
        assert_eq!(
            m.check(1_020_000, &outputs([1600; 4]), 0).flags,
            readback_flags::MATCH
        );
        assert_eq!(m.counters.warnings, 0);
    }

    #[test]
    fn no_command_in_the_window_is_no_history() {
        let mut m = monitor(300.0, 1000.0);
        assert_eq!(
            m.check(5_000, &outputs([1000; 4]), 0).flags,
            readback_flags::NO_HISTORY
        );
        m.command(10_000, 10_000, [1500; 4]);
        // the command came after the report time: it cannot explain it
        assert_eq!(
            m.check(9_000, &outputs([1000; 4]), 0).flags,
            readback_flags::NO_HISTORY
        );
        // commands stopped long ago (the autopilot flies its own failsafe)
        assert_eq!(
            m.check(10_000 + WINDOW_US + 1, &outputs([1000; 4]), 0)
                .flags,
            readback_flags::NO_HISTORY
        );
        // a failsafe command with an old trace is keyed by the newest IMU time
        m.command(10_000, 500_000, [1200; 4]);
        assert_eq!(
            m.check(520_000, &outputs([1200; 4]), 0).flags,
            readback_flags::MATCH
        );
        m.reset();
        assert_eq!(
            m.check(520_000, &outputs([1200; 4]), 0).flags,
            readback_flags::NO_HISTORY
        );
    }

    #[test]
    fn zero_thresholds_switch_warning_and_failsafe_off() {
        let mut m = monitor(0.0, 0.0);
        let v = run(&mut m, 3_000_000, 2_000, 150, 0);
        assert!(v.iter().any(|s| s.flags & readback_flags::MISMATCH != 0));
        assert!(v
            .iter()
            .all(|s| s.flags & (readback_flags::WARNING | readback_flags::FAILSAFE) == 0));
    }

    #[test]
    fn time_usec_is_widened_across_the_32_bit_wrap() {
        let wrap = 1u64 << 32;
        assert_eq!(widen_time_us(5, 7), 5);
        assert_eq!(widen_time_us(u32::MAX - 10, wrap + 20), wrap - 11);
        assert_eq!(widen_time_us(30, wrap - 5), wrap + 30);
        assert_eq!(widen_time_us(1234, 3 * wrap + 2000), 3 * wrap + 1234);
    }
}
