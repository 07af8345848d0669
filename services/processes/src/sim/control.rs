//! The run-time control socket: [`SimControl`] commands (JSON datagrams)
//! that inject sensor, motor and link faults into a running simulation.

use std::os::unix::net::UnixDatagram;

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::endpoint::Endpoint;
use crate::common::log;
use flight_sim::{FaultKind, Simulator};

/// Run-time commands on the control socket, one JSON object per datagram,
/// e.g. `{"cmd":"link_outage","duration_ms":200}`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "cmd", rename_all = "snake_case", deny_unknown_fields)]
pub enum SimControl {
    /// A sensor or motor fault from now on.
    Fault {
        effect: FaultKind,
        duration_s: f64,
    },
    ClearFaults,
    /// Nothing sent, everything received ignored, for this long.
    LinkOutage {
        duration_ms: f64,
    },
    /// Each outgoing frame has one random byte changed with this probability.
    Corrupt {
        probability: f64,
        duration_ms: f64,
    },
    /// Each outgoing frame is cut short with this probability.
    Truncate {
        probability: f64,
        duration_ms: f64,
    },
    /// Random bytes on the link now.
    Garbage {
        bytes: usize,
    },
    /// The IMU stream collapses (a starved link): for `duration_ms`,
    /// HIGHRES_IMU goes out only `burst` samples in a row at the end of
    /// every `period_ms`; RC and everything else as usual.
    ImuStarve {
        duration_ms: f64,
        period_ms: f64,
        burst: u32,
    },
    /// No HEARTBEAT goes out for `duration_ms`; every other stream as usual
    /// (a lossy link that happens to drop the 1 Hz frames).
    HeartbeatLoss {
        duration_ms: f64,
    },
    /// The USB cable pulled: the pty closes (the companion's device reads
    /// hang-up, its path disappears) and a new one appears after
    /// `duration_ms` behind `--device-link`, with the streams at their defaults.
    Unplug {
        duration_ms: f64,
    },
    /// The autopilot's output `motor` (1–4, 0: all) is off the command by
    /// `offset_us` while armed (a wrong mixer or output mapping).
    OutputFault {
        motor: u8,
        offset_us: i32,
        duration_ms: f64,
    },
    /// A calibration turntable turns the grounded, disarmed vehicle
    /// (`flight_sim::Turntable`).
    Turntable {
        pitch_rate_deg_s: f64,
        roll_rate_deg_s: f64,
        duration_s: f64,
    },
    /// The pilot starts the transmitter's script over: switch off, throttle
    /// low, then the arm and the take-off (a pilot's answer to a refused arm).
    RestartScript,
    /// The script jumps to its time `to_s` now (`Simulator::skip_script_to`).
    SkipScript {
        to_s: f64,
    },
    /// End the simulation (as if the script had ended).
    Stop,
}

/// Replugs a pulled cable when due, then applies every command waiting on
/// the control socket.
pub(super) fn handle_control(
    control: &Option<UnixDatagram>,
    sim: &mut Simulator,
    ep: &mut Endpoint,
    now_ns: u64,
) {
    ep.replug_if_due(now_ns);
    let Some(sock) = control else { return };
    let mut buf = [0u8; 2048];
    while let Ok(n) = sock.recv(&mut buf) {
        let cmd: SimControl = match serde_json::from_slice(&buf[..n]) {
            Ok(c) => c,
            Err(e) => {
                log("sim", &format!("control socket: bad command: {e}"));
                continue;
            }
        };
        ep.status.link_faults_injected += 1;
        apply(cmd, sim, ep, now_ns);
    }
}

/// One command, from `now_ns` on.
fn apply(cmd: SimControl, sim: &mut Simulator, ep: &mut Endpoint, now_ns: u64) {
    let ms = |d: f64| now_ns + (d.max(0.0) * 1e6) as u64;
    match cmd {
        SimControl::Fault { effect, duration_s } => {
            if let Err(e) = sim.inject_now(effect, duration_s) {
                log("sim", &format!("control socket: {e}"));
            }
        }
        SimControl::ClearFaults => sim.clear_faults(),
        SimControl::LinkOutage { duration_ms } => ep.faults.outage_until_ns = ms(duration_ms),
        SimControl::Corrupt {
            probability,
            duration_ms,
        } => ep.faults.corrupt = (probability.clamp(0.0, 1.0), ms(duration_ms)),
        SimControl::Truncate {
            probability,
            duration_ms,
        } => ep.faults.truncate = (probability.clamp(0.0, 1.0), ms(duration_ms)),
        SimControl::HeartbeatLoss { duration_ms } => {
            ep.faults.heartbeat_loss_until_ns = ms(duration_ms)
        }
        SimControl::ImuStarve {
            duration_ms,
            period_ms,
            burst,
        } => {
            let period_ns = (period_ms.max(1.0) * 1e6) as u64;
            let sample_ns = (1e9 / sim.imu_rate_hz()) as u64;
            ep.faults.imu_starve = Some((
                now_ns,
                ms(duration_ms),
                period_ns,
                u64::from(burst) * sample_ns,
            ));
        }
        SimControl::Garbage { bytes } => {
            let mut g = vec![0u8; bytes.min(65_536)];
            ep.rng.fill(&mut g[..]);
            for chunk in g.chunks(64) {
                let _ = ep.port.write(chunk);
            }
        }
        SimControl::Unplug { duration_ms } => ep.unplug(duration_ms, now_ns),
        SimControl::OutputFault {
            motor,
            offset_us,
            duration_ms,
        } => {
            if motor > 4 {
                log(
                    "sim",
                    "control socket: output_fault motor must be 0 (all) or 1–4",
                );
            } else {
                ep.output_fault = Some((motor, offset_us, ms(duration_ms)));
            }
        }
        SimControl::Turntable {
            pitch_rate_deg_s,
            roll_rate_deg_s,
            duration_s,
        } => {
            if let Err(e) = sim.start_turntable(
                pitch_rate_deg_s.to_radians(),
                roll_rate_deg_s.to_radians(),
                duration_s,
            ) {
                log("sim", &format!("control socket: {e}"));
            }
        }
        SimControl::RestartScript => sim.restart_script(),
        SimControl::SkipScript { to_s } if to_s.is_finite() => sim.skip_script_to(to_s),
        SimControl::SkipScript { to_s } => log(
            "sim",
            &format!("control socket: skip_script to_s {to_s} is not a time"),
        ),
        SimControl::Stop => flight_runtime::signals::request_stop(),
    }
}
