//! The pilot: a thread that sends the sticks at 50 Hz — to the
//! simulator's RC receiver where it has one (ArduPilot SITL, both
//! flights), else RC_CHANNELS_OVERRIDE on the ground-station port (the
//! transmitter the stack reads through the autopilot) or the autopilot's
//! own MANUAL_CONTROL (PX4's baseline) — with a slow altitude loop on the
//! simulator's true height for the throttle, and a ground-station
//! HEARTBEAT at 1 Hz.

use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use flight_link::messages::MavMessage;
use mavlink::dialects::common::{
    MavAutopilot, MavModeFlag, MavState, MavType, HEARTBEAT_DATA, RC_CHANNELS_OVERRIDE_DATA,
};

use crate::autopilot::{Airframe, AutopilotUnderTest, StickFrame};
use crate::link::{GcsState, Link, Shared, TruthState};
use crate::vehicle::RcMap;

/// What the pilot does now.
#[derive(Debug, Clone, Copy, Default)]
pub struct Sticks {
    pub arm: bool,
    pub roll_deg: f64,
    pub pitch_deg: f64,
    /// Hold this true height, m; None: throttle low.
    pub altitude_m: Option<f64>,
}

/// Which stick message the pilot sends.
pub enum StickLink {
    /// The stack's transmitter through the autopilot's RC input.
    Rc(RcMap),
    /// The autopilot's own attitude mode (MANUAL_CONTROL).
    Manual {
        full_stick_deg: f64,
        airframe: Airframe,
    },
}

/// The altitude loop: thrust as a fraction of the weight from the height
/// error (≈ 0.9 rad/s, ζ ≈ 0.8 on a point mass), its integral near the
/// target, and 1/(cos φ cos θ) for the tilt.
#[derive(Debug, Default)]
struct AltitudeLoop {
    integral: f64,
}

const KP_PER_M: f64 = 0.08;
const KD_PER_M_S: f64 = 0.15;
const KI_PER_M_S: f64 = 0.03;

impl AltitudeLoop {
    fn step(&mut self, target_m: f64, truth: Option<&crate::metrics::TruthSample>, dt: f64) -> f64 {
        let Some(s) = truth else { return 1.0 };
        let e = target_m - s.alt_m;
        if e.abs() < 1.5 {
            self.integral = (self.integral + KI_PER_M_S * e * dt).clamp(-0.15, 0.15);
        }
        let r = 1.0 + (KP_PER_M * e - KD_PER_M_S * s.climb_m_s).clamp(-0.4, 0.3) + self.integral;
        let tilt = s.roll_deg.to_radians().cos() * s.pitch_deg.to_radians().cos();
        (r / tilt.max(0.75)).clamp(0.5, 1.4)
    }
}

pub struct Pilot {
    pub sticks: Arc<Mutex<Sticks>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Pilot {
    pub fn start(
        gcs: Arc<Link<GcsState>>,
        truth: Shared<TruthState>,
        link: StickLink,
        autopilot: Arc<dyn AutopilotUnderTest + Send + Sync>,
    ) -> Pilot {
        let transmitter = autopilot.ports().transmitter.and_then(|to| {
            let sock = UdpSocket::bind(SocketAddr::from(([127, 0, 0, 1], 0))).ok()?;
            Some((sock, to))
        });
        let sticks = Arc::new(Mutex::new(Sticks::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let (st, sp) = (sticks.clone(), stop.clone());
        let thread = std::thread::spawn(move || {
            let period = Duration::from_millis(20);
            let mut next = Instant::now();
            let mut last_heartbeat: Option<Instant> = None;
            let mut alt = AltitudeLoop::default();
            while !sp.load(Ordering::Relaxed) {
                let now = Instant::now();
                if last_heartbeat.is_none_or(|t| now - t >= Duration::from_secs(1)) {
                    gcs.send(&gcs_heartbeat());
                    last_heartbeat = Some(now);
                }
                let s = *st.lock().unwrap_or_else(|p| p.into_inner());
                let latest = truth.with(|t| t.latest());
                let ratio = match s.altitude_m {
                    Some(h) => alt.step(h, latest.as_ref(), period.as_secs_f64()),
                    None => {
                        alt.integral = 0.0;
                        0.0
                    }
                };
                let frame = match &link {
                    StickLink::Rc(rc) => StickFrame::Channels(rc.channels(
                        autopilot.idle_channels(),
                        s.roll_deg,
                        s.pitch_deg,
                        ratio,
                        s.arm,
                    )),
                    StickLink::Manual {
                        full_stick_deg,
                        airframe,
                    } => autopilot.baseline_sticks(
                        s.roll_deg,
                        s.pitch_deg,
                        ratio,
                        *full_stick_deg,
                        airframe,
                    ),
                };
                match (frame, &transmitter) {
                    (StickFrame::Message(m), _) => gcs.send(&m),
                    (StickFrame::Channels(ch), Some((sock, to))) => {
                        let mut b = [0u8; 16];
                        for (i, c) in ch.iter().enumerate() {
                            b[2 * i..2 * i + 2].copy_from_slice(&c.to_le_bytes());
                        }
                        let _ = sock.send_to(&b, to);
                    }
                    (StickFrame::Channels(ch), None) => gcs.send(&rc_override(ch)),
                }
                next += period;
                let now = Instant::now();
                if next > now {
                    std::thread::sleep(next - now);
                } else {
                    next = now;
                }
            }
        });
        Pilot {
            sticks,
            stop,
            thread: Some(thread),
        }
    }

    pub fn set(&self, f: impl FnOnce(&mut Sticks)) {
        f(&mut self.sticks.lock().unwrap_or_else(|p| p.into_inner()));
    }
}

impl Drop for Pilot {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn gcs_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn rc_override(ch: [u16; 8]) -> MavMessage {
    MavMessage::RC_CHANNELS_OVERRIDE(RC_CHANNELS_OVERRIDE_DATA {
        chan1_raw: ch[0],
        chan2_raw: ch[1],
        chan3_raw: ch[2],
        chan4_raw: ch[3],
        chan5_raw: ch[4],
        chan6_raw: ch[5],
        chan7_raw: ch[6],
        chan8_raw: ch[7],
        target_system: 1,
        target_component: 1,
        ..Default::default()
    })
}
