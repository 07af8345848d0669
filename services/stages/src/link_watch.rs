//! Whether the autopilot is still there, judged from what arrives on the
//! current connection: alive; a lossy link (no HEARTBEAT for the timeout while
//! its IMU or RC keep flowing: counted, not reconnected, since a reconnect
//! would throw away a second of a live stream in flight); or silent (no
//! HEARTBEAT, IMU or RC for the timeout: reconnect). Time is injected.

/// What [`LinkWatch::check`] found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkVerdict {
    Alive,
    /// The HEARTBEATs stopped while the data flows (reported once a gap).
    HeartbeatGap {
        silent_ms: u64,
        imu_frames: u64,
    },
    /// Nothing from the autopilot for the timeout: why, for the log.
    Silent(String),
}

/// The times of the last bytes, HEARTBEAT and data on one connection.
#[derive(Debug, Clone)]
pub struct LinkWatch {
    timeout_ns: u64,
    last_heartbeat_ns: u64,
    last_rx_ns: u64,
    /// The autopilot's last sign of life: a HEARTBEAT, IMU or RC from it.
    last_alive_ns: u64,
    imu_since_heartbeat: u64,
    in_heartbeat_gap: bool,
}

impl LinkWatch {
    /// A connection opened at `opened_ns` counts as alive until the timeout.
    pub fn new(timeout_ns: u64, opened_ns: u64) -> Self {
        Self {
            timeout_ns,
            last_heartbeat_ns: opened_ns,
            last_rx_ns: opened_ns,
            last_alive_ns: opened_ns,
            imu_since_heartbeat: 0,
            in_heartbeat_gap: false,
        }
    }

    /// Bytes arrived; returns the gap since the previous bytes, ms.
    pub fn bytes(&mut self, rx_ns: u64) -> f64 {
        let gap_ms = rx_ns.saturating_sub(self.last_rx_ns) as f64 / 1e6;
        self.last_rx_ns = rx_ns;
        gap_ms
    }

    /// An IMU or RC message of the autopilot arrived.
    pub fn data(&mut self, rx_ns: u64) {
        self.last_alive_ns = rx_ns;
    }

    /// An IMU sample of the autopilot was accepted.
    pub fn imu_accepted(&mut self) {
        self.imu_since_heartbeat += 1;
    }

    /// The autopilot's HEARTBEAT arrived.
    pub fn heartbeat(&mut self, rx_ns: u64) {
        self.last_heartbeat_ns = rx_ns;
        self.last_alive_ns = rx_ns;
        self.imu_since_heartbeat = 0;
        self.in_heartbeat_gap = false;
    }

    /// Checked every wake-up (at least every 100 ms), so a sub-second
    /// timeout means what it says.
    pub fn check(&mut self, now_ns: u64) -> LinkVerdict {
        let ms = |t: u64| now_ns.saturating_sub(t) / 1_000_000;
        if now_ns.saturating_sub(self.last_alive_ns) > self.timeout_ns {
            return LinkVerdict::Silent(format!(
                "autopilot silent: no HEARTBEAT for {} ms, no IMU or RC for {} ms, last byte {} ms ago",
                ms(self.last_heartbeat_ns),
                ms(self.last_alive_ns),
                ms(self.last_rx_ns),
            ));
        }
        if now_ns.saturating_sub(self.last_heartbeat_ns) > self.timeout_ns && !self.in_heartbeat_gap
        {
            self.in_heartbeat_gap = true;
            return LinkVerdict::HeartbeatGap {
                silent_ms: ms(self.last_heartbeat_ns),
                imu_frames: self.imu_since_heartbeat,
            };
        }
        LinkVerdict::Alive
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_lossy_link_is_counted_once_and_a_silent_one_reconnects() {
        let mut w = LinkWatch::new(1_000 * MS, 0);
        assert_eq!(w.check(500 * MS), LinkVerdict::Alive);
        // HEARTBEATs lost, the IMU flows
        for t in (1..=1_500).step_by(10) {
            w.bytes(t * MS);
            w.data(t * MS);
            w.imu_accepted();
        }
        assert_eq!(
            w.check(1_500 * MS),
            LinkVerdict::HeartbeatGap {
                silent_ms: 1_500,
                imu_frames: 150
            }
        );
        assert_eq!(w.check(1_510 * MS), LinkVerdict::Alive, "reported once");
        // the heartbeat comes back, then everything stops
        w.heartbeat(1_600 * MS);
        assert_eq!(w.check(2_500 * MS), LinkVerdict::Alive);
        match w.check(2_700 * MS) {
            LinkVerdict::Silent(why) => {
                assert!(why.contains("no HEARTBEAT for 1100 ms"), "{why}");
                assert!(why.contains("last byte 1209 ms ago"), "{why}");
            }
            v => panic!("expected silent, got {v:?}"),
        }
    }

    #[test]
    fn the_byte_gap_is_measured_between_arrivals() {
        let mut w = LinkWatch::new(1_000 * MS, 10 * MS);
        assert_eq!(w.bytes(13 * MS), 3.0);
        assert_eq!(w.bytes(13 * MS + 500_000), 0.5);
    }
}
