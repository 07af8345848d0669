//! The harness's UDP links to the autopilot under test, on std sockets
//! with the project's MAVLink framing: the ground station (the pilot's
//! port: HEARTBEAT, STATUSTEXT, COMMAND_ACK in, and ArduPilot's SIM_STATE;
//! sticks and commands out) and PX4's truth port (HIL_STATE_QUATERNION of
//! the simulator's rigid body). Each has a receiver thread that keeps what
//! the flight needs in shared state, stamped on the harness's clock.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use flight_link::frame::{FrameEncoder, FrameParser};
use flight_link::messages::{self, MavMessage};
use mavlink::dialects::common::MavModeFlag;

use crate::error::HarnessError;
use crate::metrics::{euler_deg, TruthSample};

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
    /// LOCAL_POSITION_NED has arrived (the autopilot's EKF has a position:
    /// its velocity, the stack's aiding, flows).
    pub position_seen: bool,
}

/// State a receiver thread keeps and the flight reads.
pub struct Shared<S>(Arc<Mutex<S>>);

impl<S> Clone for Shared<S> {
    fn clone(&self) -> Self {
        Self(self.0.clone())
    }
}

impl<S: Default> Default for Shared<S> {
    fn default() -> Self {
        Self(Arc::new(Mutex::new(S::default())))
    }
}

impl<S> Shared<S> {
    pub fn with<R>(&self, f: impl FnOnce(&mut S) -> R) -> R {
        f(&mut self.0.lock().unwrap_or_else(|p| p.into_inner()))
    }
}

/// Where a link sends.
#[derive(Debug, Clone, Copy)]
pub enum Peer {
    /// Nowhere (a receive-only link).
    None,
    To(SocketAddr),
    /// Whoever sent the last datagram.
    LastSender,
}

/// One link: a bound socket, its receiver thread, the shared state.
pub struct Link<S> {
    sock: UdpSocket,
    peer: Arc<Mutex<Option<SocketAddr>>>,
    encoder: Mutex<FrameEncoder>,
    pub state: Shared<S>,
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
        peer: Peer,
        state: Shared<S>,
        epoch: Instant,
        mut on_message: impl FnMut(&mut S, f64, u8, u8, MavMessage) + Send + 'static,
    ) -> Result<Self, HarnessError> {
        let stop = Arc::new(AtomicBool::new(false));
        let rx = sock
            .try_clone()
            .map_err(|e| HarnessError::Harness(format!("socket clone: {e}")))?;
        let learn = matches!(peer, Peer::LastSender);
        let peer = Arc::new(Mutex::new(match peer {
            Peer::To(a) => Some(a),
            _ => None,
        }));
        let (st, sp, pr) = (state.clone(), stop.clone(), peer.clone());
        let thread = std::thread::spawn(move || {
            let mut parser = FrameParser::new();
            let mut buf = [0u8; 2048];
            while !sp.load(Ordering::Relaxed) {
                let Ok((n, from)) = rx.recv_from(&mut buf) else {
                    continue;
                };
                if learn {
                    *pr.lock().unwrap_or_else(|p| p.into_inner()) = Some(from);
                }
                let t = epoch.elapsed().as_secs_f64();
                st.with(|s| {
                    parser.push(&buf[..n], |h, m| {
                        on_message(s, t, h.system_id, h.component_id, m)
                    })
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
        let peer = *self.peer.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(peer) = peer {
            let mut e = self.encoder.lock().unwrap_or_else(|p| p.into_inner());
            let _ = self.sock.send_to(e.encode(msg), peer);
        }
    }

    pub fn with<R>(&self, f: impl FnOnce(&mut S) -> R) -> R {
        self.state.with(f)
    }
}

/// The ground-station link: binds `bind`, sends to `peer` (None: to
/// whoever sent last); SIM_STATE goes into `truth` where given.
pub fn ground_station(
    bind_addr: SocketAddr,
    peer: Option<SocketAddr>,
    epoch: Instant,
    truth: Option<Shared<TruthState>>,
) -> Result<Link<GcsState>, HarnessError> {
    let sock = bind(bind_addr, "ground-station")?;
    Link::start(
        sock,
        peer.map_or(Peer::LastSender, Peer::To),
        Shared::default(),
        epoch,
        move |s, t, sys, comp, m| {
            if sys != 1 || comp != 1 {
                return;
            }
            match m {
                MavMessage::SIM_STATE(d) => {
                    if let Some(truth) = &truth {
                        // q1..q4 = w, x, y, z; alt m AMSL; vd m/s down
                        let q = [d.q1, d.q2, d.q3, d.q4].map(f64::from);
                        truth.with(|ts| ts.push(t, q, f64::from(d.alt), -f64::from(d.vd)));
                    }
                }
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
                MavMessage::LOCAL_POSITION_NED(_) => s.position_seen = true,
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

    /// One sample: attitude quaternion (w, x, y, z), altitude m AMSL (the
    /// first sample's is the ground), climb rate m/s.
    fn push(&mut self, t: f64, q: [f64; 4], alt_m: f64, climb_m_s: f64) {
        let ground = *self.ground_alt_m.get_or_insert(alt_m);
        let [roll_deg, pitch_deg, yaw_deg] = euler_deg(q);
        self.samples.push(TruthSample {
            t,
            roll_deg,
            pitch_deg,
            yaw_deg,
            alt_m: alt_m - ground,
            climb_m_s,
        });
    }
}

/// The truth link: HIL_STATE_QUATERNION on `bind`, into `truth`.
pub fn truth(
    bind_addr: SocketAddr,
    epoch: Instant,
    truth: Shared<TruthState>,
) -> Result<Link<()>, HarnessError> {
    let sock = bind(bind_addr, "truth")?;
    Link::start(
        sock,
        Peer::None,
        Shared::default(),
        epoch,
        move |_, t, _, _, m| {
            if let MavMessage::HIL_STATE_QUATERNION(d) = m {
                let q = d.attitude_quaternion.map(f64::from);
                let alt = f64::from(d.alt) / 1000.0;
                truth.with(|s| s.push(t, q, alt, -f64::from(d.vz) / 100.0));
            }
        },
    )
}
