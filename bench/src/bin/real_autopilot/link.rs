//! The harness's two UDP links to the autopilot under test, on std
//! sockets with the project's MAVLink framing: the ground station (the
//! pilot's port: HEARTBEAT, STATUSTEXT, COMMAND_ACK in; sticks
//! and commands out) and the truth port (HIL_STATE_QUATERNION of the
//! simulator's rigid body). Each has a receiver thread that keeps what the
//! flight needs in shared state, stamped on the harness's clock.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use mavlink::dialects::common::MavModeFlag;
use services::link::frame::{FrameEncoder, FrameParser};
use services::link::messages::{self, MavMessage};

use crate::metrics::{euler_deg, TruthSample};
use crate::HarnessError;

/// The system / component ids the harness speaks as (a ground station).
pub const GCS_SYSTEM: u8 = 255;
pub const GCS_COMPONENT: u8 = 190;

/// What the ground-station port has heard from the autopilot (system 1,
/// component 1).
#[derive(Debug, Clone, Default)]
pub struct GcsState {
    pub heartbeats: u64,
    pub armed: bool,
    /// HEARTBEAT custom_mode.
    pub custom_mode: u32,
    /// (harness time, text) of every STATUSTEXT.
    pub texts: Vec<(f64, String)>,
    /// (command id, result) of every COMMAND_ACK.
    pub acks: Vec<(u32, u32)>,
    /// The first time the autopilot reported itself armed.
    pub first_armed_s: Option<f64>,
}

/// One link: a bound socket, its receiver thread, the shared state.
pub struct Link<S> {
    sock: UdpSocket,
    peer: Option<SocketAddr>,
    encoder: Mutex<FrameEncoder>,
    pub state: Arc<Mutex<S>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl<S> Drop for Link<S> {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn bind(addr: SocketAddr, what: &str) -> Result<UdpSocket, HarnessError> {
    let sock = UdpSocket::bind(addr).map_err(|e| {
        HarnessError::Harness(format!(
            "cannot bind the {what} port {addr}: {e} (another ground station, or another real_autopilot run?)"
        ))
    })?;
    sock.set_read_timeout(Some(Duration::from_millis(100)))
        .map_err(|e| HarnessError::Harness(format!("{what} socket: {e}")))?;
    Ok(sock)
}

impl<S: Send + 'static> Link<S> {
    fn start(
        sock: UdpSocket,
        peer: Option<SocketAddr>,
        state: S,
        epoch: Instant,
        mut on_message: impl FnMut(&mut S, f64, u8, u8, MavMessage) + Send + 'static,
    ) -> Result<Self, HarnessError> {
        let state = Arc::new(Mutex::new(state));
        let stop = Arc::new(AtomicBool::new(false));
        let rx = sock
            .try_clone()
            .map_err(|e| HarnessError::Harness(format!("socket clone: {e}")))?;
        let (st, sp) = (state.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let mut parser = FrameParser::new();
            let mut buf = [0u8; 2048];
            while !sp.load(Ordering::Relaxed) {
                let Ok(n) = rx.recv(&mut buf) else { continue };
                let t = epoch.elapsed().as_secs_f64();
                let mut s = st.lock().unwrap_or_else(|p| p.into_inner());
                parser.push(&buf[..n], |h, m| {
                    on_message(&mut s, t, h.system_id, h.component_id, m)
                });
            }
        });
        Ok(Self {
            sock,
            peer,
            encoder: Mutex::new(FrameEncoder::new(GCS_SYSTEM, GCS_COMPONENT)),
            state,
            stop,
            thread: Some(thread),
        })
    }

    /// Sends one message to the autopilot's port (errors are counted by
    /// the autopilot's silence, not here: UDP to localhost only fails when
    /// nobody listens yet).
    pub fn send(&self, msg: &MavMessage) {
        if let Some(peer) = self.peer {
            let mut e = self.encoder.lock().unwrap_or_else(|p| p.into_inner());
            let _ = self.sock.send_to(e.encode(msg), peer);
        }
    }

    pub fn with<R>(&self, f: impl FnOnce(&mut S) -> R) -> R {
        f(&mut self.state.lock().unwrap_or_else(|p| p.into_inner()))
    }
}

/// The ground-station link: binds `bind`, sends to `peer`.
pub fn ground_station(
    bind_addr: SocketAddr,
    peer: SocketAddr,
    epoch: Instant,
) -> Result<Link<GcsState>, HarnessError> {
    let sock = bind(bind_addr, "ground-station")?;
    Link::start(
        sock,
        Some(peer),
        GcsState::default(),
        epoch,
        |s, t, sys, comp, m| {
            if sys != 1 || comp != 1 {
                return;
            }
            match m {
                MavMessage::HEARTBEAT(h) => {
                    s.heartbeats += 1;
                    s.armed = h
                        .base_mode
                        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                    s.custom_mode = h.custom_mode;
                    if s.armed && s.first_armed_s.is_none() {
                        s.first_armed_s = Some(t);
                    }
                }
                MavMessage::STATUSTEXT(d) => {
                    s.texts.push((t, messages::statustext_str(&d)));
                }
                MavMessage::COMMAND_ACK(a) => {
                    s.acks.push((a.command as u32, a.result as u32));
                }
                _ => {}
            }
        },
    )
}

/// Truth received so far.
#[derive(Debug, Clone, Default)]
pub struct TruthState {
    pub samples: Vec<TruthSample>,
    /// Altitude of the first sample (the ground), m AMSL.
    pub ground_alt_m: Option<f64>,
}

impl TruthState {
    pub fn latest(&self) -> Option<TruthSample> {
        self.samples.last().copied()
    }
}

/// The truth link: HIL_STATE_QUATERNION on `bind`.
pub fn truth(bind_addr: SocketAddr, epoch: Instant) -> Result<Link<TruthState>, HarnessError> {
    let sock = bind(bind_addr, "truth")?;
    Link::start(sock, None, TruthState::default(), epoch, |s, t, _, _, m| {
        if let MavMessage::HIL_STATE_QUATERNION(d) = m {
            let q = d.attitude_quaternion.map(f64::from);
            let alt = f64::from(d.alt) / 1000.0;
            let ground = *s.ground_alt_m.get_or_insert(alt);
            let [roll_deg, pitch_deg, yaw_deg] = euler_deg(q);
            s.samples.push(TruthSample {
                t,
                roll_deg,
                pitch_deg,
                yaw_deg,
                alt_m: alt - ground,
                climb_m_s: -f64::from(d.vz) / 100.0,
            });
        }
    })
}
