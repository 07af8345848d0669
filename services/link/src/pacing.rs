//! A UART's byte budget for the simulated Pixhawk: frames leave at the
//! configured baud (10 bits per byte, 8N1), wait in a bounded transmit
//! queue, and are dropped (counted) when it is full — what a real 921600-baud
//! TELEM port does, so users see what their link can carry.

/// Bytes per second of an 8N1 UART.
pub fn uart_bytes_per_s(baud: u32) -> f64 {
    baud as f64 / 10.0
}

/// Transmit queue with serialization delay: fixed slots, no allocation.
pub struct UartPacer {
    ns_per_byte: f64,
    capacity_bytes: usize,
    slots: Box<[([u8; super::frame::MAX_FRAME_LEN], usize, u64); SLOTS]>,
    head: usize,
    count: usize,
    bytes_queued: usize,
    /// When the line is free again.
    line_free_ns: u64,
    pub dropped_frames: u64,
    pub dropped_bytes: u64,
}

const SLOTS: usize = 64;

impl UartPacer {
    /// `capacity_bytes` of transmit buffer (NuttX serial buffers are ~1–4 KB).
    pub fn new(baud: u32, capacity_bytes: usize) -> Self {
        Self {
            ns_per_byte: 1e9 / uart_bytes_per_s(baud),
            capacity_bytes,
            slots: Box::new([([0; super::frame::MAX_FRAME_LEN], 0, 0); SLOTS]),
            head: 0,
            count: 0,
            bytes_queued: 0,
            line_free_ns: 0,
            dropped_frames: 0,
            dropped_bytes: 0,
        }
    }

    /// Queues a frame at time `now_ns`; false (and counted) when it does not fit.
    pub fn push(&mut self, frame: &[u8], now_ns: u64) -> bool {
        // Bytes still "on the line" at now_ns: what the transmit buffer holds.
        let backlog_ns = self.line_free_ns.saturating_sub(now_ns) as f64;
        let backlog_bytes = (backlog_ns / self.ns_per_byte) as usize;
        if frame.len() > super::frame::MAX_FRAME_LEN
            || backlog_bytes + frame.len() > self.capacity_bytes
            || self.bytes_queued + frame.len() > self.capacity_bytes
            || self.count == SLOTS
        {
            self.dropped_frames += 1;
            self.dropped_bytes += frame.len() as u64;
            return false;
        }
        let begin = self.line_free_ns.max(now_ns);
        let done = begin + (frame.len() as f64 * self.ns_per_byte) as u64;
        self.line_free_ns = done;
        let slot = &mut self.slots[(self.head + self.count) % SLOTS];
        slot.0[..frame.len()].copy_from_slice(frame);
        slot.1 = frame.len();
        slot.2 = done;
        self.count += 1;
        self.bytes_queued += frame.len();
        true
    }

    /// When the next frame has finished "transmitting", if any is queued.
    pub fn next_release_ns(&self) -> Option<u64> {
        (self.count > 0).then(|| self.slots[self.head].2)
    }

    /// Hands every frame whose transmission has finished by `now_ns` to `out`.
    pub fn release(&mut self, now_ns: u64, mut out: impl FnMut(&[u8])) {
        while self.count > 0 {
            let (bytes, len, done) = &self.slots[self.head];
            if *done > now_ns {
                break;
            }
            out(&bytes[..*len]);
            self.bytes_queued -= *len;
            self.head = (self.head + 1) % SLOTS;
            self.count -= 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_budget_holds_when_frames_are_released_at_once() {
        // Lockstep: frames leave immediately but the byte budget is kept on
        // simulated time, so the same frames are dropped as in real time.
        let mut p = UartPacer::new(921_600, 2048);
        let frame = [0u8; 74];
        let mut sent = 0u64;
        let mut t = 0u64;
        for _ in 0..2000 {
            p.push(&frame, t);
            p.release(u64::MAX, |_| sent += 1);
            t += 500_000;
        }
        let budget = 1e9 / (74.0 * 1e9 / 92_160.0);
        assert!((sent as f64 - budget).abs() < 2048.0 / 74.0 + 2.0, "{sent}");
    }

    #[test]
    fn a_921600_baud_uart_carries_about_1245_highres_imu_frames_per_second() {
        // PLATFORM-NOTES: 92 160 B/s, 74-byte HIGHRES_IMU → ~1245 frames/s.
        let mut p = UartPacer::new(921_600, 2048);
        let frame = [0u8; 74];
        let mut sent = 0u64;
        let mut t = 0u64;
        // offer 2000 frames per second for one second
        for _ in 0..2000 {
            p.push(&frame, t);
            p.release(t, |_| sent += 1);
            t += 500_000;
        }
        p.release(1_000_000_000, |_| sent += 1);
        let in_one_second: f64 = 1e9 / (74.0 * 1e9 / 92_160.0);
        assert!((in_one_second - 1245.4).abs() < 0.5);
        // everything offered beyond the budget and the buffer was dropped
        assert!(p.dropped_frames > 0);
        let carried = sent as f64;
        assert!(
            (carried - in_one_second).abs() < 2048.0 / 74.0 + 2.0,
            "{carried}"
        );
    }

    #[test]
    fn a_frame_waits_for_its_serialization_time() {
        let mut p = UartPacer::new(921_600, 2048);
        assert!(p.push(&[1u8; 92], 0));
        // 92 bytes at 92 160 B/s ≈ 998 µs
        let r = p.next_release_ns().unwrap();
        assert!((r as f64 - 998_264.0).abs() < 1000.0, "{r}");
        let mut n = 0;
        p.release(r - 1, |_| n += 1);
        assert_eq!(n, 0);
        p.release(r, |_| n += 1);
        assert_eq!(n, 1);
    }
}
