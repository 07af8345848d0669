//! (f) The bare relay: the machine's IPC floor, measured in the same run as
//! the pipeline it judges. Four processes with the pipeline's pinning and
//! priorities pass samples of the pipeline's types (their sizes, their
//! [`Trace`](ipc_types::Trace), no stage math) through one shared-memory
//! slot per hop, woken by a futex on the slot's sequence word.
//!
//! Written here, not taken from a crate: the floor must be the bare
//! mechanism (a seqlock word that is also the futex word, no allocation, no
//! timer, one `FUTEX_WAKE` per publish and one `FUTEX_WAIT` per receive),
//! and no crate offers a cross-process futex on a named shared page.

use std::cell::UnsafeCell;
use std::path::PathBuf;
use std::sync::atomic::{fence, AtomicU32, Ordering};
use std::time::Duration;

use flight_link::frame::{FrameEncoder, FrameParser};
use flight_link::messages::{self, MavMessage};
use flight_settings::config::Config;
use ipc_types::monotonic_ns;
use ipc_types::{hop, ActuatorSample, AttitudeSample, ControlSample, ImuSample, Trace};

use crate::variants::{as_bytes, link, reporter, send_to, Sockets};

/// One cache-line-aligned slot: the sequence word (odd while written) and
/// the latest sample.
#[repr(C, align(64))]
struct SlotMem<T> {
    seq: AtomicU32,
    sample: UnsafeCell<T>,
}

/// One hop's slot in /dev/shm, opened by both its ends.
pub struct Slot<T: Copy> {
    mem: *mut SlotMem<T>,
    last: u32,
}

// SAFETY: the mapping is shared memory, reached only through the sequence
// atomic and the seqlock copy; moving the handle to another thread is
// what the other process does anyway.
unsafe impl<T: Copy + Send> Send for Slot<T> {}

/// The slot files of a run: `/dev/shm/quad_relay_<tag>_<hop>`.
pub fn slot_path(tag: &str, name: &str) -> PathBuf {
    PathBuf::from(format!("/dev/shm/quad_relay_{tag}_{name}"))
}

/// Removes a run's slot files.
pub fn remove_slots(tag: &str) {
    for name in ["imu", "attitude", "control"] {
        let _ = std::fs::remove_file(slot_path(tag, name));
    }
}

impl<T: Copy> Slot<T> {
    /// Opens (creating if needed) the slot `name` of run `tag`.
    pub fn open(tag: &str, name: &str) -> std::io::Result<Slot<T>> {
        // A new file is zero-filled: a valid SlotMem (sequence 0, every
        // sample type is plain numbers), only accessed through `Slot`.
        let p = ipc_types::doorbell::map_private_shm(
            &slot_path(tag, name),
            core::mem::size_of::<SlotMem<T>>(),
        )?;
        let mem = p.cast::<SlotMem<T>>();
        // SAFETY: mapped above, aligned (mmap returns page-aligned memory).
        let last = unsafe { (*mem).seq.load(Ordering::Acquire) };
        Ok(Slot { mem, last })
    }

    fn seq(&self) -> &AtomicU32 {
        // SAFETY: the mapping lives as long as self.
        unsafe { &(*self.mem).seq }
    }

    /// Writes the sample (seqlock: odd while writing) and wakes the reader.
    pub fn publish(&self, v: &T) {
        let seq = self.seq();
        let s = seq.load(Ordering::Relaxed);
        seq.store(s.wrapping_add(1), Ordering::Relaxed);
        fence(Ordering::Release);
        // SAFETY: one writer per slot; a reader racing this copy sees the
        // odd or changed sequence and retries (the seqlock pattern).
        unsafe { core::ptr::write_volatile((*self.mem).sample.get(), *v) };
        seq.store(s.wrapping_add(2), Ordering::Release);
        futex(seq, libc::FUTEX_WAKE, i32::MAX as u32);
    }

    /// The next sample after the last one read; sleeps on the futex until
    /// it is there. `None` when a signal asked the process to stop.
    pub fn receive(&mut self) -> Option<T> {
        let seq = self.seq();
        loop {
            let s = seq.load(Ordering::Acquire);
            if s & 1 == 0 && s != self.last {
                // SAFETY: see `publish`; the copy is checked against the
                // sequence afterwards and discarded if it raced a write.
                let v = unsafe { core::ptr::read_volatile((*self.mem).sample.get()) };
                fence(Ordering::Acquire);
                if seq.load(Ordering::Relaxed) == s {
                    self.last = s;
                    return Some(v);
                }
                continue;
            }
            futex(seq, libc::FUTEX_WAIT, s);
            if flight_runtime::signals::stop_requested() {
                return None;
            }
        }
    }
}

impl<T: Copy> Drop for Slot<T> {
    fn drop(&mut self) {
        // SAFETY: the mapping made in `open`, of that length.
        unsafe { libc::munmap(self.mem.cast(), core::mem::size_of::<SlotMem<T>>()) };
    }
}

/// A shared (not private) futex: the word lives in a file mapped by two
/// processes. WAIT has no timeout (no timer set-up); a signal ends it.
fn futex(word: &AtomicU32, op: libc::c_int, val: u32) {
    // SAFETY: `word` is a valid, aligned u32 in shared memory; the timeout
    // and second address are unused by FUTEX_WAIT (null) and FUTEX_WAKE.
    unsafe {
        libc::syscall(
            libc::SYS_futex,
            word.as_ptr(),
            op,
            val,
            core::ptr::null::<libc::timespec>(),
            core::ptr::null::<u32>(),
            0u32,
        );
    }
}

fn open<T: Copy>(tag: &str, name: &str) -> Slot<T> {
    Slot::open(tag, name).unwrap_or_else(|e| panic!("relay slot {name}: {e}"))
}

/// Ingest's end: pty → HIGHRES_IMU parsed → an `ImuSample` carrying only
/// its trace → the `imu` slot.
pub fn relay_ingest(pty: &str, tag: &str) {
    let out = open::<ImuSample>(tag, "imu");
    let mut l = link(pty);
    let mut parser = FrameParser::new();
    let mut buf = [0u8; 4096];
    let mut seq = 0u64;
    while !flight_runtime::signals::stop_requested() {
        let n = l.recv(&mut buf, Duration::from_millis(100)).unwrap_or(0);
        if n == 0 {
            continue;
        }
        let rx = monotonic_ns();
        parser.push(&buf[..n], |_, m| {
            if let MavMessage::HIGHRES_IMU(d) = m {
                let mut s = ImuSample::default();
                s.trace.imu_seq = seq;
                s.trace.sensor_time_us = d.time_usec;
                s.trace.rx_ns = rx;
                seq += 1;
                s.trace.hop_ns[hop::INGEST] = monotonic_ns();
                out.publish(&s);
            }
        });
    }
}

/// One middle hop: the trace copied on into the next sample type, the own
/// hop stamped.
fn relay_hop<I: Copy, O: Copy>(
    tag: &str,
    (from, to): (&str, &str),
    stage: usize,
    trace_of: fn(&I) -> Trace,
    make: fn(Trace) -> O,
) {
    let mut input = open::<I>(tag, from);
    let out = open::<O>(tag, to);
    while let Some(s) = input.receive() {
        let mut trace = trace_of(&s);
        trace.hop_ns[stage] = monotonic_ns();
        out.publish(&make(trace));
    }
}

/// The estimator's end: `ImuSample` → `AttitudeSample`.
pub fn relay_estimator(tag: &str) {
    relay_hop(
        tag,
        ("imu", "attitude"),
        hop::ESTIMATOR,
        |s: &ImuSample| s.trace,
        |trace| AttitudeSample {
            trace,
            ..AttitudeSample::default()
        },
    );
}

/// The controller's end: `AttitudeSample` → `ControlSample`.
pub fn relay_controller(tag: &str) {
    relay_hop(
        tag,
        ("attitude", "control"),
        hop::CONTROLLER,
        |s: &AttitudeSample| s.trace,
        |trace| ControlSample {
            trace,
            ..ControlSample::default()
        },
    );
}

/// The actuator's end: the same command frame the pipeline writes (disarmed
/// PWM), written to the pty, then the sample to the harness's collector.
pub fn relay_actuator(c: &Config, pty: &str, tag: &str, s: &Sockets) {
    let mut input = open::<ControlSample>(tag, "control");
    let mut l = link(pty);
    let report = reporter();
    let mut enc = FrameEncoder::new(1, 191);
    while let Some(ctl) = input.receive() {
        let mut a = ActuatorSample {
            trace: ctl.trace,
            ..ActuatorSample::default()
        };
        let msg = messages::set_actuator_control_target(
            ctl.trace.sensor_time_us,
            &[c.pwm.disarmed_us; 4],
            c.pwm.min_us,
            c.pwm.max_us,
            0,
            0,
        );
        let before = monotonic_ns();
        let _ = l.send(enc.encode(&msg));
        a.trace.hop_ns[hop::ACTUATOR] = monotonic_ns();
        a.write_ns = (a.trace.hop_ns[hop::ACTUATOR] - before) as u32;
        send_to(&report, &s.path("collector"), as_bytes(&a));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_cross_the_slots_between_threads_in_order_and_back() {
        // Ping-pong over two slots: each sample is answered before the
        // next is sent, so none can be overwritten unread.
        let tag = format!("test{}", std::process::id());
        let ping = open::<ImuSample>(&tag, "imu");
        let mut pong = open::<AttitudeSample>(&tag, "attitude");
        let mut ping_rx = open::<ImuSample>(&tag, "imu");
        let pong_tx = open::<AttitudeSample>(&tag, "attitude");
        let echo = std::thread::spawn(move || {
            for _ in 0..200 {
                let s = ping_rx.receive().expect("sample");
                pong_tx.publish(&AttitudeSample {
                    trace: s.trace,
                    ..AttitudeSample::default()
                });
            }
        });
        let mut got = vec![];
        for k in 0..200u64 {
            let mut s = ImuSample::default();
            s.trace.imu_seq = k;
            s.trace.hop_ns = [k, 2 * k, 3 * k, 4 * k];
            ping.publish(&s);
            let back = pong.receive().expect("answer");
            assert_eq!(back.trace, s.trace);
            got.push(back.trace.imu_seq);
        }
        echo.join().expect("echo");
        remove_slots(&tag);
        assert_eq!(got, (0..200).collect::<Vec<_>>());
    }
}
