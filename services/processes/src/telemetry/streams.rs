//! The loop's deadlines: each MAVLink stream, the Simulink stream, the
//! topic poll and the 1 Hz housekeeping, on absolute periods.

use super::POLL_PERIOD_NS;
use flight_settings::config::TelemetryConfig;

/// A periodic stream on absolute deadlines (0 Hz = off).
#[derive(Debug, Clone, Copy)]
pub(super) struct Stream {
    period_ns: u64,
    next_ns: u64,
}

impl Stream {
    pub(super) fn new(rate_hz: f64, now_ns: u64) -> Self {
        let period_ns = if rate_hz > 0.0 {
            (1e9 / rate_hz) as u64
        } else {
            0
        };
        Self {
            period_ns,
            next_ns: now_ns,
        }
    }

    /// Whether the stream is due at `now_ns`; if so, its next deadline
    /// (skipping the missed ones rather than bursting).
    pub(super) fn due(&mut self, now_ns: u64) -> bool {
        if self.period_ns == 0 || now_ns < self.next_ns {
            return false;
        }
        self.next_ns += self.period_ns;
        if self.next_ns <= now_ns {
            self.next_ns = now_ns + self.period_ns;
        }
        true
    }

    fn next(&self) -> u64 {
        if self.period_ns == 0 {
            u64::MAX
        } else {
            self.next_ns
        }
    }
}

/// Every deadline of the loop, at the rates of `[telemetry]`.
pub(super) struct Streams {
    pub(super) heartbeat: Stream,
    /// ATTITUDE and ATTITUDE_QUATERNION.
    pub(super) attitude: Stream,
    pub(super) target: Stream,
    pub(super) servo: Stream,
    pub(super) imu: Stream,
    /// Off without a `telemetry.simulink_url`.
    pub(super) simulink: Stream,
    pub(super) poll: Stream,
    pub(super) housekeeping: Stream,
}

impl Streams {
    pub(super) fn new(t: &TelemetryConfig, simulink_on: bool, now: u64) -> Self {
        Self {
            heartbeat: Stream::new(t.heartbeat_hz, now),
            attitude: Stream::new(t.attitude_hz, now),
            target: Stream::new(t.attitude_target_hz, now),
            servo: Stream::new(t.servo_output_hz, now),
            imu: Stream::new(t.highres_imu_hz, now),
            simulink: Stream::new(if simulink_on { t.simulink_hz } else { 0.0 }, now),
            poll: Stream::new(1e9 / POLL_PERIOD_NS as f64, now),
            housekeeping: Stream::new(1.0, now),
        }
    }

    /// The earliest deadline.
    pub(super) fn next_due(&self, now: u64) -> u64 {
        [
            self.heartbeat.next(),
            self.attitude.next(),
            self.target.next(),
            self.servo.next(),
            self.imu.next(),
            self.simulink.next(),
            self.poll.next(),
            self.housekeeping.next(),
        ]
        .into_iter()
        .min()
        .unwrap_or(now)
    }
}
