//! The 1 kHz IMU source of the latency harness: a stand-in autopilot on a
//! pseudo-terminal that writes HIGHRES_IMU on absolute 1 ms deadlines (plus
//! RC_CHANNELS at 50 Hz and a 1 Hz HEARTBEAT) and reads the motor commands
//! coming back, timing the serial-inclusive round trip from the
//! `time_usec` each command echoes.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use flight_link::frame::{FrameEncoder, FrameParser};
use flight_link::messages::{self, fields, ImuFields, MavMessage};
use flight_link::pty::Pty;
use flight_link::wait_readable;
use flight_runtime::ticker::Ticker;
use hdrhistogram::Histogram;
use ipc_types::monotonic_ns;

/// What the source measured.
pub struct SourceResult {
    /// IMU frame written → its motor command read back, ns.
    pub round_trip: Histogram<u64>,
    pub imu_sent: u64,
    pub imu_write_failures: u64,
    pub commands: u64,
    /// Commands echoing a time older than 100 ms (failsafe repeats).
    pub stale_echoes: u64,
    /// Ticks the source itself was late for by a whole period.
    pub source_missed: u64,
}

pub fn histogram() -> Histogram<u64> {
    Histogram::new_with_bounds(1, 60_000_000_000, 3).expect("bounds")
}

/// Runs until `stop`, its first frame due at `first_ns` (monotonic); returns
/// the measurements.
pub fn run(pty: &Pty, rate_hz: f64, first_ns: u64, stop: Arc<AtomicBool>) -> SourceResult {
    let period_ns = (1e9 / rate_hz) as u64;
    let mut ticker = Ticker::starting_at(period_ns, first_ns);
    let mut enc = FrameEncoder::new(1, 1);
    let mut parser = FrameParser::new();
    let mut res = SourceResult {
        round_trip: histogram(),
        imu_sent: 0,
        imu_write_failures: 0,
        commands: 0,
        stale_echoes: 0,
        source_missed: 0,
    };
    let mut buf = [0u8; 4096];
    let mut k: u64 = 0;
    let mut rc = [1500u16; 18];
    rc[2] = 971;
    rc[4] = 1000;
    while !stop.load(Ordering::Relaxed) {
        // Send on the deadline…
        let now = monotonic_ns();
        if now >= ticker.next_ns() {
            let t_us = now / 1000;
            if k % 1000 == 0 {
                let _ = pty.write(enc.encode(&messages::heartbeat_autopilot(false)));
            }
            if k % 20 == 0 {
                let _ = pty.write(enc.encode(&messages::rc_channels(
                    (t_us / 1000) as u32,
                    &rc,
                    8,
                    200,
                )));
            }
            // A level vehicle at rest, with a little deterministic "noise".
            let w = ((k % 7) as f32 - 3.0) * 1e-4;
            let imu = ImuFields {
                time_usec: t_us,
                accel_m_s2: [w, -w, -9.81],
                gyro_rad_s: [w, w, -w],
                mag_gauss: [0.158, -0.010, 0.537],
                temperature_c: 35.0,
                fields_updated: fields::ACCEL
                    | fields::GYRO
                    | if k % 10 == 0 { fields::MAG } else { 0 },
            };
            match pty.write(enc.encode(&messages::highres_imu(&imu))) {
                Ok(_) => res.imu_sent += 1,
                Err(_) => res.imu_write_failures += 1,
            }
            k += 1;
            let before = ticker.missed;
            ticker.advance(monotonic_ns());
            res.source_missed += ticker.missed - before;
        }
        // …and read the commands in between.
        let wait = ticker.next_ns().saturating_sub(monotonic_ns());
        if wait_readable(pty.master_fd(), Duration::from_nanos(wait.max(1))).unwrap_or(false) {
            let n = pty.read(&mut buf).unwrap_or(0);
            let rx = monotonic_ns();
            parser.push(&buf[..n], |_, m| {
                if let MavMessage::SET_ACTUATOR_CONTROL_TARGET(d) = m {
                    res.commands += 1;
                    let sent_ns = d.time_usec * 1000;
                    // A failsafe command repeats an old sample's time: it is
                    // not a round trip (counted apart).
                    if sent_ns > 0 && rx > sent_ns && rx - sent_ns < 100_000_000 {
                        let _ = res.round_trip.record(rx - sent_ns);
                    } else {
                        res.stale_echoes += 1;
                    }
                }
            });
        }
    }
    res
}
