//! The starvation flight (real time): the IMU stream collapses to a burst a
//! second while RC keeps coming; the actuator fails safe, stays there
//! through the stray bursts, disarms and waits for a new arm. Owns that
//! flight and its one trial.

use std::time::Duration;

use ipc_types::{attitude_status, safe_state};

use super::integrity::{flight_checks, imu_lost};
use super::options::Options;
use super::setup::{end_of, flight_config, spec, steady, takeoff};
use crate::analysis::{self, failsafe, first_sent_after, Report, Trial};
use crate::flight::{Flight, FlightData, FlightError};
use crate::stall::{overlapping, StallDetector};
use flight_processes::sim::SimControl;

/// The IMU stream starved to 25-sample bursts once a second, RC fine
/// (seen on a UDP link whose stream followed another socket: the stack
/// armed on stray samples and flipped). The actuator must enter its
/// failsafe within `input_deadline_ms` and ramp down `hold_ms` after it
/// (+ the margin), never return to NOMINAL during the
/// starvation, end DISARMED, and stay disarmed afterwards until the pilot
/// arms again (the scripted switch stays on).
pub fn starve_flight(o: &Options, det: &StallDetector) -> Result<Report, FlightError> {
    let c = flight_config(&o.base, "starve", false, 3600.0);
    let mut f = Flight::start(&spec(o, "starve", c.clone(), false, false))?;
    takeoff(&mut f)?;
    o.say(&format!(
        "IMU stream starved, flying from {}",
        f.dir().display()
    ));
    f.pump_until(Duration::from_secs(6), steady);
    let a = &c.actuator;
    // Longer than hold + ramp: the failsafe must end in DISARMED.
    let starve_ms = a.hold_ms + a.ramp_down_s * 1e3 + 1500.0;
    let t_ns = f.sim_control(&SimControl::ImuStarve {
        duration_ms: starve_ms,
        period_ms: 1000.0,
        burst: 25,
    })?;
    f.pump(Duration::from_millis(starve_ms as u64 + 2500));
    let rec = f.finish();
    let stalls = det.stalls();
    let mut report = flight_checks(&rec, &c);
    let d = &rec.data;
    let end_ns = t_ns + (starve_ms * 1e6) as u64;
    let last_ns = end_of(d);
    let mut t = Trial::new("IMU stream starved (1 Hz bursts, RC fine)", t_ns);
    t.deadline_ms = Some(a.input_deadline_ms);
    let sent = |i: usize| FlightData::sent_ns(&d.actuator[i]);
    let safe_ns = first_sent_after(&d.actuator, t_ns, failsafe).map(sent);
    let ramp_ns = first_sent_after(&d.actuator, t_ns, |x| {
        x.safe_state == safe_state::RAMP_DOWN || x.safe_state == safe_state::DISARMED
    })
    .map(sent);
    let disarmed_ns =
        first_sent_after(&d.actuator, t_ns, |x| x.safe_state == safe_state::DISARMED).map(sent);
    t.time_to_safe_ms = safe_ns.map(|s| (s - t_ns) as f64 / 1e6);
    // Only a stall between the starvation and its failsafe can delay it.
    let bound_ns = t_ns + ((a.input_deadline_ms + analysis::TARGET_MARGIN_MS) * 1e6) as u64;
    t.stall_ms = overlapping(
        stalls.as_slice(),
        t_ns.saturating_sub(2_000_000),
        safe_ns.unwrap_or(bound_ns),
    )
    .map(|s| s.duration_ms());
    let nominal_after_safe = safe_ns.map_or(0, |s| {
        d.actuator
            .iter()
            .filter(|x| (s..=last_ns).contains(&FlightData::sent_ns(x)))
            .filter(|x| {
                x.safe_state == safe_state::NOMINAL
                    && x.flags & ipc_types::actuator_flags::ARMED != 0
            })
            .count()
    });
    let ramp_ms = ramp_ns.map(|r| (r - t_ns) as f64 / 1e6);
    // The ramp follows the HOLD by hold_ms; the HOLD's own time is the time
    // to safe (judged with the stall that may have delayed it).
    let ramp_after_hold_ms = ramp_ns
        .zip(safe_ns)
        .map(|(r, s)| r.saturating_sub(s) as f64 / 1e6);
    // The actuator times its HOLD on the wall clock: a measured stall inside
    // the HOLD is named in the detail and lengthens the bound by its length.
    let ramp_stall = safe_ns
        .zip(ramp_ns)
        .and_then(|(s, r)| overlapping(stalls.as_slice(), s, r));
    let ramp_bound_ms =
        a.hold_ms + analysis::TARGET_MARGIN_MS + ramp_stall.map_or(0.0, |s| s.duration_ms());
    let ramp_in_time = ramp_after_hold_ms.is_some_and(|m| m <= ramp_bound_ms);
    t.detected = safe_ns.is_some();
    t.recovered =
        ramp_in_time && nominal_after_safe == 0 && disarmed_ns.is_some_and(|x| x <= end_ns);
    t.reported = d.attitude.iter().any(|x| {
        x.status & attitude_status::IMU_STARVED != 0
            && (t_ns..=end_ns).contains(&x.trace.hop_ns[ipc_types::hop::ESTIMATOR])
    });
    t.lost = imu_lost(d, t_ns, end_ns);
    t.detail = format!(
        "HOLD after {}, RAMP_DOWN after {} ms ({} ms after the HOLD, bound {:.0}{}), DISARMED after {} ms, {nominal_after_safe} armed NOMINAL commands after the failsafe",
        t.time_to_safe_ms.map_or("—".into(), |m| format!("{m:.1} ms")),
        ramp_ms.map_or("—".into(), |m| format!("{m:.0}")),
        ramp_after_hold_ms.map_or("—".into(), |m| format!("{m:.0}")),
        ramp_bound_ms,
        ramp_stall.map_or(String::new(), |s| format!(
            " with a {:.0} ms machine stall in the HOLD",
            s.duration_ms()
        )),
        disarmed_ns.map_or("—".into(), |x| format!("{:.0}", (x - t_ns) as f64 / 1e6)),
    );
    report.trials.push(t);
    report.stalls = stalls;
    report.stall_detector = det.running();
    Ok(report)
}
