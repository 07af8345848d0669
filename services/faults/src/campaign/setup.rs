//! What the flights share before and during the faults: the campaign's
//! flight configuration and spec, take-off, the steady-hover condition the
//! real-time flights wait for between faults, and precise injection times.

use std::time::Duration;

use ipc_types::{arm_notice, control_flags, truth_flags};

use super::options::Options;
use crate::analysis;
use crate::flight::{Flight, FlightData, FlightError, FlightSpec};
use flight_processes::supervisor::Role;
use flight_settings::config::Config;
use ipc_types::monotonic_ns;

/// The campaign's flight configuration: the default scenario cut after its
/// take-off (hover until `end_s`), no ground-station link or flight log, a
/// unique instance. Lockstep as `quadctl fly --lockstep` sets it.
pub fn flight_config(base: &Config, tag: &str, lockstep: bool, end_s: f64) -> Config {
    static N: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
    let mut c = base.clone();
    c.telemetry.enabled = false;
    c.logger.enabled = false;
    // disarmed, armed, spool_up, takeoff, hover
    c.sim.script.keyframes.truncate(5);
    c.sim.script.end_s = end_s;
    if lockstep {
        c.estimator.watchdog = false;
        c.actuator.input_deadline_ms = 1000.0;
        c.processes.sim.core = c.processes.estimator.core;
    }
    let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    c.pipeline.instance = format!("faults-{tag}-{}-{n}", std::process::id());
    c
}

pub(super) fn spec(
    o: &Options,
    name: &str,
    config: Config,
    lockstep: bool,
    record_imu: bool,
) -> FlightSpec {
    FlightSpec {
        exe: o.exe.clone(),
        dir: o.dir.join(name),
        config,
        lockstep,
        truth_log: None,
        record_imu,
        readers: false,
    }
}

fn hovering(f: &Flight) -> bool {
    f.truth().is_some_and(|t| {
        -t.position_m[2] > 1.0
            && analysis::tilt_deg(&t.q) < 5.0
            && t.flags & truth_flags::OFFBOARD_LOST == 0
    })
}

/// The last `steps` simulator steps level (< 5°) and calm: body rates
/// under 0.2 rad/s. A vehicle still swinging from the last fault is not
/// steady although NOMINAL and level for an instant (seen: a kill 0.3 s
/// into a recovery, the held pulses 400 µs apart, 23° of tilt after it).
fn calm_for(f: &Flight, steps: usize) -> bool {
    let t = &f.data.truth;
    t.len() >= steps
        && t[t.len() - steps..].iter().all(|s| {
            analysis::tilt_deg(&s.q) < 5.0
                && s.rate_rad_s.iter().map(|w| w * w).sum::<f64>() < 0.2 * 0.2
        })
}

/// Every pipeline process up, NOMINAL commands for 300 ms, hovering level
/// and calm for the last 200 steps.
pub(super) fn steady(f: &Flight) -> bool {
    Role::PIPELINE.iter().all(|r| f.running(*r))
        && f.nominal_for(300_000_000)
        && hovering(f)
        && calm_for(f, 200)
}

/// Refused arms after which the trial's pilot gives up.
const ARM_TRIES: usize = 4;

/// The controller's refusal of the arm request in progress, in its words
/// (the `arm_notice` REFUSED bits of the control samples from `from` on).
fn arm_refusal(f: &Flight, from: usize) -> Option<String> {
    let bits = f.data.control.get(from..)?.iter().find_map(|c| {
        let b = c.arm_notices & REFUSED;
        (b != 0).then_some(b)
    })?;
    Some(notice_text(bits))
}

/// The notices that answer an arm request with a no.
const REFUSED: u32 = !(arm_notice::SWITCH_ON_NO_EDGE | arm_notice::AUTOPILOT_ARMED_STACK_DISARMED);

fn notice_text(bits: u32) -> String {
    arm_notice::ALL
        .iter()
        .filter(|(b, _)| bits & b != 0)
        .map(|(_, t)| *t)
        .collect::<Vec<_>>()
        .join(", ")
}

/// Arm, take off and hover steady, as a pilot does it: an arm the
/// controller refuses (an IMU stream below its rate on a loaded machine,
/// an estimator still converging) is answered by starting over, switch
/// off and throttle low, and arming again; each refusal is kept with its
/// reason in [`Flight::arm_refusals`]. A take-off that still fails names
/// the gate that stopped it.
pub(super) fn takeoff(f: &mut Flight) -> Result<(), FlightError> {
    for _ in 0..ARM_TRIES {
        let from = f.data.control.len();
        let mut refused = None;
        let lifted = f.pump_until(Duration::from_secs(45), |f| {
            refused = arm_refusal(f, from);
            refused.is_some()
                || hovering(f) && f.truth().is_some_and(|t| t.velocity_m_s[2].abs() < 0.2)
        });
        match refused {
            Some(why) => {
                f.arm_refusals.push(why);
                f.sim_control(&flight_processes::sim::SimControl::RestartScript)?;
                // The refusal is said until the switch is off.
                f.pump_until(Duration::from_secs(2), |f| {
                    f.data
                        .control
                        .last()
                        .is_some_and(|c| c.arm_notices & REFUSED == 0)
                });
            }
            None if lifted && f.pump_until(Duration::from_secs(10), steady) => return Ok(()),
            None => break,
        }
    }
    let gate = match f.data.control.last() {
        Some(c) if c.arm_notices != 0 => notice_text(c.arm_notices),
        Some(c) if c.flags & control_flags::ARMED == 0 => "the controller never armed".into(),
        Some(_) => "armed, but no steady hover".into(),
        None => "no command from the controller".into(),
    };
    Err(FlightError::Start(format!(
        "the vehicle did not take off and hover: {gate}; {} refused arm(s){} (see {})",
        f.arm_refusals.len(),
        if f.arm_refusals.is_empty() {
            String::new()
        } else {
            format!(": {}", f.arm_refusals.join("; "))
        },
        f.dir().display()
    )))
}

/// Busy-waits the last half millisecond for a precise injection time.
pub(super) fn spin_until(t_ns: u64) {
    loop {
        let now = monotonic_ns();
        if now >= t_ns {
            return;
        }
        if t_ns - now > 600_000 {
            std::thread::sleep(Duration::from_nanos(t_ns - now - 500_000));
        } else {
            std::hint::spin_loop();
        }
    }
}

/// The next time at `phase_ns` after an IMU reception (the cycle's start as
/// the newest command saw it), at least 0.3 ms ahead.
pub(super) fn next_at_phase(f: &Flight, phase_ns: u64, period_ns: u64) -> u64 {
    let now = monotonic_ns();
    let rx = f
        .data
        .actuator
        .last()
        .map(|a| a.trace.rx_ns)
        .filter(|&r| r != 0 && r <= now)
        .unwrap_or(now);
    let mut t = rx + phase_ns;
    while t < now + 300_000 {
        t += period_ns;
    }
    t
}

/// The publish time of the flight's last truth sample (u64::MAX: none).
pub(super) fn end_of(data: &FlightData) -> u64 {
    data.truth.last().map_or(u64::MAX, |t| t.publish_ns)
}
