//! The two baselines the harness compares iceoryx2 against, running the
//! very same stage code ([`flight_stages`]) on the same samples:
//! - (c) the four-stage pipeline as four processes connected by UNIX
//!   domain datagram sockets (what a user would otherwise write);
//! - (d) the four stages as plain function calls in one process (the lower
//!   bound: compute alone).
//!
//! Both read MAVLink from the same pseudo-terminal as the real ingest and
//! send the motor command back over it, and report every `ActuatorSample`
//! (with its `Trace`) to the harness's collector socket after the command
//! has been sent.

use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::time::Duration;

use flight_link::frame::{FrameEncoder, FrameParser};
use flight_link::messages::{self, MavMessage};
use flight_link::{Link, LinkUrl};
use flight_settings::config::Config;
use flight_stages::actuator::{ActuatorStage, MotorCommand};
use flight_stages::controller::ControllerStage;
use flight_stages::estimator::EstimatorStage;
use flight_stages::ingest::IngestStage;
use ipc_types::monotonic_ns;
use ipc_types::{hop, ActuatorSample, AttitudeSample, ControlSample, ImuSample, RcSample};

/// The samples are plain numbers (`#[repr(C)]`, no padding-sensitive
/// invariants, every bit pattern valid), so they travel as their bytes.
pub fn as_bytes<T: Copy>(v: &T) -> &[u8] {
    // SAFETY: T is one of the ipc_types samples: Copy, repr(C), plain data.
    unsafe { core::slice::from_raw_parts((v as *const T).cast::<u8>(), core::mem::size_of::<T>()) }
}

/// The inverse of [`as_bytes`]; `None` if the size does not match.
pub fn from_bytes<T: Copy>(b: &[u8]) -> Option<T> {
    (b.len() == core::mem::size_of::<T>()).then(|| {
        // SAFETY: the length matches and every bit pattern of the sample
        // types (integers and floats) is a valid value.
        unsafe { core::ptr::read_unaligned(b.as_ptr().cast::<T>()) }
    })
}

fn bind(path: &Path) -> UnixDatagram {
    let _ = std::fs::remove_file(path);
    UnixDatagram::bind(path).unwrap_or_else(|e| panic!("bind {}: {e}", path.display()))
}

pub struct Sockets {
    pub dir: PathBuf,
}

impl Sockets {
    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.sock"))
    }
}

pub(crate) fn send_to(sock: &UnixDatagram, path: &Path, bytes: &[u8]) {
    // A receiver that is not up yet (or a full queue) loses the sample,
    // as a datagram socket does; the harness counts what arrives.
    let _ = sock.send_to(bytes, path);
}

/// A non-blocking socket for the report to the collector: the harness
/// drains it every 10 ms and a full queue (net.unix.max_dgram_qlen, 10 by
/// default) must not stall the stage.
pub(crate) fn reporter() -> UnixDatagram {
    let s = UnixDatagram::unbound().expect("socket");
    s.set_nonblocking(true).expect("nonblocking");
    s
}

pub(crate) fn link(pty: &str) -> Link {
    let url: LinkUrl = format!("serial:{pty}:921600").parse().expect("pty url");
    Link::open(&url).expect("open pty")
}

fn command_frame(enc: &mut FrameEncoder, c: &Config, cmd: &MotorCommand) -> MavMessage {
    let _ = enc;
    messages::set_actuator_control_target(
        cmd.sensor_time_us,
        &cmd.pwm_us,
        c.pwm.min_us,
        c.pwm.max_us,
        0,
        0,
    )
}

/// Ingest over UDS: pty → IngestStage → estimator/controller sockets.
pub fn uds_ingest(c: &Config, pty: &str, s: &Sockets) {
    let mut stage = IngestStage::new(c).expect("ingest");
    let mut l = link(pty);
    let out = bind(&s.path("ingest"));
    let mut parser = FrameParser::new();
    let mut buf = [0u8; 4096];
    while !flight_runtime::signals::stop_requested() {
        let n = l.recv(&mut buf, Duration::from_millis(100)).unwrap_or(0);
        if n == 0 {
            continue;
        }
        let rx = monotonic_ns();
        parser.push(&buf[..n], |_, m| match m {
            MavMessage::HIGHRES_IMU(d) => {
                if let Some(mut imu) =
                    stage.imu(&messages::read_highres_imu(&d), rx, monotonic_ns())
                {
                    imu.trace.hop_ns[hop::INGEST] = monotonic_ns();
                    send_to(&out, &s.path("estimator"), as_bytes(&imu));
                }
            }
            MavMessage::RC_CHANNELS(d) => {
                let ch = messages::read_rc_channels(&d);
                let r = stage.rc(&ch, d.chancount, d.rssi, d.time_boot_ms, rx, monotonic_ns());
                send_to(&out, &s.path("controller"), as_bytes(&r));
            }
            _ => {}
        });
    }
}

/// Estimator over UDS.
pub fn uds_estimator(c: &Config, s: &Sockets) {
    let mut stage = EstimatorStage::new(c).expect("estimator");
    let sock = bind(&s.path("estimator"));
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .expect("timeout");
    let mut buf = [0u8; 512];
    while !flight_runtime::signals::stop_requested() {
        let Ok(n) = sock.recv(&mut buf) else { continue };
        let Some(imu) = from_bytes::<ImuSample>(&buf[..n]) else {
            continue;
        };
        if let Some(mut a) = stage.process(&imu) {
            a.trace.hop_ns[hop::ESTIMATOR] = monotonic_ns();
            send_to(&sock, &s.path("controller"), as_bytes(&a));
        }
    }
}

/// Controller over UDS: attitude and RC arrive on one socket (told apart by size).
pub fn uds_controller(c: &Config, s: &Sockets) {
    let mut stage = ControllerStage::new(c);
    let sock = bind(&s.path("controller"));
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .expect("timeout");
    let mut buf = [0u8; 512];
    while !flight_runtime::signals::stop_requested() {
        let Ok(n) = sock.recv(&mut buf) else { continue };
        if let Some(rc) = from_bytes::<RcSample>(&buf[..n]) {
            stage.on_rc(&rc);
        } else if let Some(a) = from_bytes::<AttitudeSample>(&buf[..n]) {
            let mut out = stage.process(&a, monotonic_ns());
            out.trace.hop_ns[hop::CONTROLLER] = monotonic_ns();
            send_to(&sock, &s.path("actuator"), as_bytes(&out));
        }
    }
}

/// Actuator over UDS: the command goes to the pty; the sample to the collector.
pub fn uds_actuator(c: &Config, pty: &str, s: &Sockets) {
    let mut stage = ActuatorStage::new(c);
    let sock = bind(&s.path("actuator"));
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .expect("timeout");
    let mut l = link(pty);
    let report = reporter();
    let mut enc = FrameEncoder::new(1, 191);
    let mut buf = [0u8; 512];
    while !flight_runtime::signals::stop_requested() {
        let Ok(n) = sock.recv(&mut buf) else { continue };
        let Some(ctl) = from_bytes::<ControlSample>(&buf[..n]) else {
            continue;
        };
        let cmd = stage.process(&ctl, monotonic_ns());
        let msg = command_frame(&mut enc, c, &cmd);
        let before = monotonic_ns();
        let _ = l.send(enc.encode(&msg));
        let mut a: ActuatorSample = cmd.sample;
        a.trace.hop_ns[hop::ACTUATOR] = monotonic_ns();
        a.write_ns = (a.trace.hop_ns[hop::ACTUATOR] - before) as u32;
        send_to(&report, &s.path("collector"), as_bytes(&a));
    }
}

/// All four stages as function calls in one process.
pub fn inproc(c: &Config, pty: &str, s: &Sockets) {
    let mut ingest = IngestStage::new(c).expect("ingest");
    let mut est = EstimatorStage::new(c).expect("estimator");
    let mut ctl = ControllerStage::new(c);
    let mut act = ActuatorStage::new(c);
    let mut l = link(pty);
    let report = reporter();
    let mut enc = FrameEncoder::new(1, 191);
    let mut parser = FrameParser::new();
    let mut buf = [0u8; 4096];
    let mut results: Vec<ActuatorSample> = Vec::with_capacity(16);
    let mut commands: Vec<MotorCommand> = Vec::with_capacity(16);
    while !flight_runtime::signals::stop_requested() {
        let n = l.recv(&mut buf, Duration::from_millis(100)).unwrap_or(0);
        if n == 0 {
            continue;
        }
        let rx = monotonic_ns();
        parser.push(&buf[..n], |_, m| match m {
            MavMessage::HIGHRES_IMU(d) => {
                let Some(mut imu) = ingest.imu(&messages::read_highres_imu(&d), rx, monotonic_ns())
                else {
                    return;
                };
                imu.trace.hop_ns[hop::INGEST] = monotonic_ns();
                let Some(mut a) = est.process(&imu) else {
                    return;
                };
                a.trace.hop_ns[hop::ESTIMATOR] = monotonic_ns();
                let mut cs = ctl.process(&a, monotonic_ns());
                cs.trace.hop_ns[hop::CONTROLLER] = monotonic_ns();
                // the airborne flag back, as the estimator process polls it
                est.on_control(&cs);
                commands.push(act.process(&cs, monotonic_ns()));
            }
            MavMessage::RC_CHANNELS(d) => {
                let ch = messages::read_rc_channels(&d);
                ctl.on_rc(&ingest.rc(&ch, d.chancount, d.rssi, d.time_boot_ms, rx, monotonic_ns()));
            }
            _ => {}
        });
        for cmd in commands.drain(..) {
            let msg = command_frame(&mut enc, c, &cmd);
            let before = monotonic_ns();
            let _ = l.send(enc.encode(&msg));
            let mut a = cmd.sample;
            a.trace.hop_ns[hop::ACTUATOR] = monotonic_ns();
            a.write_ns = (a.trace.hop_ns[hop::ACTUATOR] - before) as u32;
            results.push(a);
        }
        for a in results.drain(..) {
            send_to(&report, &s.path("collector"), as_bytes(&a));
        }
    }
}
