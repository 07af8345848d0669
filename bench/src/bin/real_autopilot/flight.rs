//! One flight: arm (the stack by the pilot's switch, the baseline by the
//! ground station's command in the autopilot's own mode), climb to the
//! hover height, settle, then the stick script — each hold from a centred
//! stick, held, released, a release window — while the truth is recorded.

use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::autopilot::AutopilotUnderTest;
use crate::error::HarnessError;
use crate::link::{GcsState, Link, Shared, TruthState};
use crate::metrics::{Axis, HoldTimes, KillRole, TruthSample};
use crate::pilot::Pilot;
use crate::signals::{check, nap, wait_for};
use flight_link::messages::MavMessage;

/// The stick script.
#[derive(Debug, Clone, Serialize)]
pub struct Script {
    pub altitude_m: f64,
    pub settle_s: f64,
    pub hold_s: f64,
    pub release_s: f64,
    pub holds: Vec<(Axis, f64)>,
}

impl Script {
    pub fn new(quick: bool) -> Script {
        if quick {
            Script {
                altitude_m: 5.0,
                settle_s: 3.0,
                hold_s: 2.0,
                release_s: 5.0,
                holds: vec![(Axis::Roll, 15.0)],
            }
        } else {
            Script {
                altitude_m: 5.0,
                settle_s: 5.0,
                hold_s: 5.0,
                release_s: 5.0,
                holds: vec![
                    (Axis::Roll, 15.0),
                    (Axis::Pitch, 15.0),
                    (Axis::Roll, 20.0),
                    (Axis::Pitch, 20.0),
                ],
            }
        }
    }
}

/// What happened in one flight (times on the harness's clock).
#[derive(Debug, Clone, Default, Serialize)]
pub struct FlightRecord {
    pub armed: bool,
    /// Arm attempts (switch cycles or commands).
    pub arm_attempts: u32,
    /// The autopilot reached the companion's mode (stack) or its own (baseline).
    pub mode_reached: bool,
    /// The script ran to its end without a disarm.
    pub completed: bool,
    pub note: Option<String>,
    /// The settle window before the first hold (hover).
    pub hover_s: Option<(f64, f64)>,
    pub holds: Vec<HoldTimes>,
    #[serde(skip)]
    pub truth: Vec<TruthSample>,
    pub truth_samples: usize,
    /// Every STATUSTEXT the autopilot sent.
    pub texts: Vec<(f64, String)>,
}

pub struct FlightLinks {
    pub gcs: Arc<Link<GcsState>>,
    pub truth: Shared<TruthState>,
    /// The truth's own link where it has one (PX4's HIL_STATE_QUATERNION).
    pub _truth_link: Option<Link<()>>,
    pub epoch: Instant,
}

impl FlightLinks {
    fn now(&self) -> f64 {
        self.epoch.elapsed().as_secs_f64()
    }
    fn armed(&self) -> bool {
        self.gcs.with(|s| s.armed)
    }
}

/// Waits for the autopilot's HEARTBEAT and the simulator's truth (asking
/// for it every second with `requests`).
pub fn wait_alive(l: &FlightLinks, requests: &[MavMessage]) -> Result<(), HarnessError> {
    let hb = wait_for(Duration::from_secs(10), || {
        (l.gcs.with(|s| s.heartbeats) > 0).then_some(())
    })?;
    if hb.is_none() {
        return Err(HarnessError::Harness(
            "no HEARTBEAT from the autopilot on the ground-station port within 10 s".into(),
        ));
    }
    for _ in 0..10 {
        for m in requests {
            l.gcs.send(m);
        }
        if wait_for(Duration::from_secs(1), || {
            l.truth.with(|t| t.latest()).map(|_| ())
        })?
        .is_some()
        {
            return Ok(());
        }
    }
    Err(HarnessError::Harness(
        "no truth (HIL_STATE_QUATERNION / SIM_STATE) within 10 s".into(),
    ))
}

fn last_refusal(l: &FlightLinks) -> String {
    l.gcs.with(|s| {
        s.texts
            .iter()
            .rev()
            .find(|(_, t)| {
                // PX4: "… Fail…", "denied", "rejected"; ArduPilot: "PreArm: …", "Arm: …"
                ["Fail", "denied", "rejected", "PreArm", "Arm:"]
                    .iter()
                    .any(|w| t.contains(w))
            })
            .map_or("no refusal reported".into(), |(_, t)| t.clone())
    })
}

/// The stack arms from the pilot's switch (it then arms the autopilot by
/// command): switch on, wait 5 s for the autopilot to report armed, else
/// switch off and try again, for 90 s. PX4 refuses until EKF2's heading
/// has settled, 10–15 s after it booted (its SYS_STATUS pre-arm bit does
/// not say so: it is healthy from the start), so the first tries fail.
pub fn arm_by_switch(
    l: &FlightLinks,
    pilot: &Pilot,
    rec: &mut FlightRecord,
) -> Result<(), HarnessError> {
    let end = Instant::now() + Duration::from_secs(90);
    while Instant::now() < end {
        rec.arm_attempts += 1;
        pilot.set(|s| s.arm = true);
        if wait_for(Duration::from_secs(5), || l.armed().then_some(()))?.is_some() {
            rec.armed = true;
            return Ok(());
        }
        pilot.set(|s| s.arm = false);
        nap(Duration::from_millis(2000))?;
    }
    Err(HarnessError::Harness(format!(
        "the stack never armed the autopilot ({} switch cycles in 90 s; the autopilot: {})",
        rec.arm_attempts,
        last_refusal(l)
    )))
}

/// The baseline: the autopilot's own mode, then the arm command from the
/// ground station, each retried every second for 60 s (PX4 refuses both
/// until EKF2's heading has settled).
pub fn arm_by_command(
    l: &FlightLinks,
    ap: &dyn AutopilotUnderTest,
    rec: &mut FlightRecord,
) -> Result<(), HarnessError> {
    let in_mode = |l: &FlightLinks| ap.in_baseline_mode(l.gcs.with(|s| s.custom_mode));
    for _ in 0..60 {
        l.gcs.send(&ap.baseline_mode_command());
        if wait_for(Duration::from_secs(1), || in_mode(l).then_some(()))?.is_some() {
            break;
        }
    }
    if !in_mode(l) {
        return Err(HarnessError::Harness(format!(
            "{} refused {} mode: {}",
            ap.name(),
            ap.baseline_mode_name(),
            last_refusal(l)
        )));
    }
    rec.mode_reached = true;
    let end = Instant::now() + Duration::from_secs(60);
    while Instant::now() < end {
        rec.arm_attempts += 1;
        l.gcs.send(&ap.arm_command(true));
        if wait_for(Duration::from_secs(1), || l.armed().then_some(()))?.is_some() {
            rec.armed = true;
            return Ok(());
        }
    }
    Err(HarnessError::Harness(format!(
        "{} never armed ({} arm commands in 60 s): {}",
        ap.name(),
        rec.arm_attempts,
        last_refusal(l)
    )))
}

/// Sleeps `d`; Err(note) if the autopilot disarmed meanwhile.
fn fly_for(l: &FlightLinks, d: Duration) -> Result<Result<(), String>, HarnessError> {
    let end = Instant::now() + d;
    while Instant::now() < end {
        check()?;
        if !l.armed() {
            return Ok(Err(format!("the autopilot disarmed at {:.1} s", l.now())));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(Ok(()))
}

/// After arming: take off, settle, fly the holds. A disarm ends the
/// script (recorded in the note); only an interrupt is an error.
/// `kill(i)` is called in the middle of hold `i` and names the process it
/// killed, if any.
pub fn fly_script(
    l: &FlightLinks,
    pilot: &Pilot,
    script: &Script,
    ap: &dyn AutopilotUnderTest,
    companion: bool,
    kill: &mut dyn FnMut(usize) -> Option<KillRole>,
    rec: &mut FlightRecord,
) -> Result<(), HarnessError> {
    pilot.set(|s| s.altitude_m = Some(script.altitude_m));
    let outcome = (|| -> Result<Result<(), String>, HarnessError> {
        let climb_end = Instant::now() + Duration::from_secs(25);
        loop {
            if let Err(e) = fly_for(l, Duration::from_millis(100))? {
                return Ok(Err(e));
            }
            if companion && !rec.mode_reached {
                rec.mode_reached = ap.in_companion_mode(l.gcs.with(|s| s.custom_mode));
            }
            let alt = l.truth.with(|t| t.latest()).map_or(0.0, |s| s.alt_m);
            if alt >= 0.8 * script.altitude_m {
                break;
            }
            if Instant::now() > climb_end {
                return Ok(Err(format!(
                    "did not climb to {:.1} m within 25 s (at {alt:.1} m)",
                    0.8 * script.altitude_m
                )));
            }
        }
        let t0 = l.now();
        if let Err(e) = fly_for(l, Duration::from_secs_f64(script.settle_s))? {
            return Ok(Err(e));
        }
        rec.hover_s = Some((t0, l.now()));
        for (i, &(axis, deg)) in script.holds.iter().enumerate() {
            let onset_s = l.now();
            pilot.set(|s| match axis {
                Axis::Roll => s.roll_deg = deg,
                Axis::Pitch => s.pitch_deg = deg,
            });
            let half = Duration::from_secs_f64(script.hold_s / 2.0);
            let mut killed = None;
            let mut held = fly_for(l, half)?;
            if held.is_ok() {
                killed = kill(i).map(|r| (r, l.now()));
                held = fly_for(l, half)?;
            }
            let release_s = l.now();
            pilot.set(|s| {
                s.roll_deg = 0.0;
                s.pitch_deg = 0.0;
            });
            if let Err(e) = held {
                return Ok(Err(e));
            }
            let released = fly_for(l, Duration::from_secs_f64(script.release_s))?;
            rec.holds.push(HoldTimes {
                axis,
                command_deg: deg,
                onset_s,
                release_s,
                end_s: l.now(),
                kill: killed,
            });
            if let Err(e) = released {
                return Ok(Err(e));
            }
        }
        Ok(Ok(()))
    })();
    pilot.set(|s| {
        s.roll_deg = 0.0;
        s.pitch_deg = 0.0;
    });
    match outcome? {
        Ok(()) => rec.completed = true,
        Err(note) => rec.note = Some(note),
    }
    Ok(())
}

/// Copies what the links recorded into the flight record.
pub fn collect(l: &FlightLinks, rec: &mut FlightRecord) {
    rec.truth = l.truth.with(|t| t.samples.clone());
    rec.truth_samples = rec.truth.len();
    rec.texts = l.gcs.with(|s| s.texts.clone());
}
