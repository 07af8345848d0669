//! The kill -9 flight (real time): each pipeline process killed
//! `o.kill_trials` times in a shuffled order, each at a random phase of the
//! cycle, the flight steady again between kills; then the actuator killed
//! and not restarted, so the autopilot's offboard-loss failsafe lands. Owns
//! the kills, their timing and the offboard-loss trial.

use std::time::Duration;

use ipc_types::truth_flags;
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};

use super::integrity::flight_checks;
use super::options::Options;
use super::setup::{end_of, flight_config, next_at_phase, spec, spin_until, steady, takeoff};
use crate::analysis::{
    self, first_sent_after, kill_trial, motion, KillInput, RecoveryLimits, Report, Trial,
};
use crate::flight::{Flight, FlightData, FlightError, FlightRecord};
use crate::stall::{overlapping, Stall, StallDetector};
use flight_processes::supervisor::{EventKind, Role};
use flight_settings::config::Config;
use flight_stages::imu_rate::FLAP_US;
use ipc_types::monotonic_ns;

/// kill -9 of each pipeline process `o.kill_trials` times, then one
/// actuator kill without restart (the autopilot's failsafe).
pub fn kill_flight(o: &Options, det: &StallDetector) -> Result<Report, FlightError> {
    let c = flight_config(&o.base, "kill", false, 3600.0);
    let period_ns = (1e9 / c.pipeline.imu_rate_hz) as u64;
    let mut f = Flight::start(&spec(o, "kill", c.clone(), false, false))?;
    takeoff(&mut f)?;
    let mut kills = kill_each(o, &mut f, &c, period_ns)?;
    mark_ready(&mut f, &mut kills);
    let loss_kill = kill_actuator_for_good(o, &mut f, &c);
    let rec = f.finish();
    let stalls = det.stalls();
    let end = end_of(&rec.data);
    let next_start: Vec<u64> = kills
        .iter()
        .skip(1)
        .map(|k| k.kill_ns)
        .chain(std::iter::once(loss_kill.unwrap_or(end)))
        .collect();
    let limits = RecoveryLimits::default();
    let mut report = flight_checks(&rec, &c);
    for (k, next) in kills.iter_mut().zip(next_start) {
        k.window_end_ns = next.min(end);
        report
            .trials
            .push(kill_trial(k, &rec.data, &rec.events, &stalls, &limits));
    }
    if let Some(t) = loss_kill {
        report
            .trials
            .push(actuator_loss_trial(t, &rec, &c, &stalls, period_ns));
    }
    report.stalls = stalls;
    report.stall_detector = det.running();
    Ok(report)
}

/// The shuffled kills, each once the flight is steady (the previous kill's
/// `ready_again_ns` set then) and the supervisor's backoff has started over,
/// at a random phase of the cycle. Stops early when the sim has finished.
fn kill_each(
    o: &Options,
    f: &mut Flight,
    c: &Config,
    period_ns: u64,
) -> Result<Vec<KillInput>, FlightError> {
    let mut rng = StdRng::seed_from_u64(o.seed);
    let mut plan: Vec<Role> = (0..o.kill_trials).flat_map(|_| Role::PIPELINE).collect();
    plan.shuffle(&mut rng);
    o.say(&format!(
        "kill -9: {} trials, flying from {}",
        plan.len(),
        f.dir().display()
    ));
    let lo = c.pwm.disarmed_us.min(c.pwm.min_us);
    let mut kills: Vec<KillInput> = vec![];
    for (i, role) in plan.iter().copied().enumerate() {
        mark_ready(f, &mut kills);
        if f.sim_finished() {
            break;
        }
        if kills.last().is_some_and(|k| k.ready_again_ns.is_none()) && on_ground(f) {
            o.say("  on the ground after the last kill: taking off again");
            f.sim_control(&flight_processes::sim::SimControl::RestartScript)?;
            takeoff(f)?;
            if let Some(k) = kills.last_mut() {
                k.took_off_again = true;
                k.ready_again_ns = Some(monotonic_ns());
            }
        }
        wait_out_backoff(f, role);
        let phase = rng.random_range(0..period_ns);
        spin_until(next_at_phase(f, phase, period_ns));
        let Some(kill_ns) = f.kill(role) else {
            continue;
        };
        let deadline_ms = if role == Role::Actuator {
            c.autopilot.offboard_loss_timeout_s * 1e3
        } else {
            c.actuator.input_deadline_ms
        };
        kills.push(KillInput {
            role,
            kill_ns,
            window_end_ns: u64::MAX,
            ready_again_ns: None,
            deadline_ms,
            pwm_lo: lo,
            pwm_hi: c.pwm.max_us,
            period_ns,
            took_off_again: false,
        });
        if o.progress && (i + 1) % 10 == 0 {
            o.say(&format!("  {} / {} kills", i + 1, plan.len()));
        }
        f.pump(Duration::from_millis(100));
    }
    Ok(kills)
}

/// Landed by the autopilot's failsafe (a kill it could not ride out):
/// waits up to 10 s for the touchdown.
fn on_ground(f: &mut Flight) -> bool {
    let landed = |f: &Flight| {
        f.truth().is_some_and(|t| {
            t.flags & truth_flags::ON_GROUND != 0 || t.flags & truth_flags::OFFBOARD_LOST != 0
        })
    };
    landed(f)
        && f.pump_until(Duration::from_secs(10), |f| {
            f.truth()
                .is_some_and(|t| t.flags & truth_flags::ON_GROUND != 0)
        })
}

/// Waits (up to 6 s) for the flight to be steady; the last kill's
/// `ready_again_ns` is then (None: it was not).
fn mark_ready(f: &mut Flight, kills: &mut [KillInput]) {
    let ready = f.pump_until(Duration::from_secs(6), steady);
    if let Some(k) = kills.last_mut() {
        k.ready_again_ns = ready.then(monotonic_ns);
    }
}

/// Independent failures: waits until `role` has been up for 1.1 s, so the
/// supervisor's backoff has started over (a process killed again within a
/// second is a crash loop), then for the flight to be steady. Ingest waits
/// [`FLAP_US`] + 0.6 s: its stream starving again within `FLAP_US` of its
/// recovery (≈ 0.25 s after the restart) is a flapping link, which the
/// estimator trusts only after `estimator.rate_recover_s` at rate (the
/// starve flight's case, not an independent kill).
pub(super) fn wait_out_backoff(f: &mut Flight, role: Role) {
    let up_for_ns = match role {
        Role::Ingest => FLAP_US * 1000 + 600_000_000,
        _ => 1_100_000_000,
    };
    let up_since = f
        .events()
        .iter()
        .rev()
        .find(|e| {
            e.role == role
                && matches!(
                    e.what,
                    EventKind::Started { .. } | EventKind::Restarted { .. }
                )
        })
        .map_or(0, |e| e.t_ns);
    let up_at = up_since + up_for_ns;
    if monotonic_ns() < up_at {
        f.pump(Duration::from_nanos(up_at - monotonic_ns()));
        f.pump_until(Duration::from_secs(6), steady);
    }
}

/// The actuator dies and stays down: the autopilot must take over. Waits
/// for offboard lost and the landing, then lets the actuator restart and
/// waits for the autopilot to take it back. The kill's time, if it was.
fn kill_actuator_for_good(o: &Options, f: &mut Flight, c: &Config) -> Option<u64> {
    o.say("kill -9 actuator without restart: the autopilot's offboard-loss failsafe");
    f.set_restart(Role::Actuator, false);
    let loss_kill = f.kill(Role::Actuator);
    let col_ms = c.autopilot.offboard_loss_timeout_s * 1e3;
    if loss_kill.is_some() {
        let lost = |f: &Flight| {
            f.truth()
                .is_some_and(|t| t.flags & truth_flags::OFFBOARD_LOST != 0)
        };
        f.pump_until(Duration::from_millis(col_ms as u64 + 1500), lost);
        f.pump_until(Duration::from_secs(10), |f| {
            f.truth()
                .is_some_and(|t| t.flags & truth_flags::ON_GROUND != 0)
        });
        f.pump(Duration::from_millis(300));
        f.set_restart(Role::Actuator, true);
        f.pump_until(Duration::from_secs(5), |f| {
            f.running(Role::Actuator) && !lost(f)
        });
        f.pump(Duration::from_millis(200));
    }
    loss_kill
}

/// The actuator killed and not restarted: the autopilot's offboard-loss
/// failsafe (COM_OF_LOSS_T, then COM_OBL_RC_ACT = land) must take over.
fn actuator_loss_trial(
    kill_ns: u64,
    rec: &FlightRecord,
    c: &Config,
    stalls: &[Stall],
    period_ns: u64,
) -> Trial {
    let col_ms = c.autopilot.offboard_loss_timeout_s * 1e3;
    let mut t = Trial::new("kill -9 actuator, no restart", kill_ns);
    t.deadline_ms = Some(col_ms);
    t.lost_unit = "cycles";
    let truth = &rec.data.truth;
    let safe = truth
        .iter()
        .find(|s| s.publish_ns > kill_ns && s.flags & truth_flags::OFFBOARD_LOST != 0);
    let safe_ns = safe.map(|s| s.publish_ns);
    let wall_ms = safe_ns.map(|s| (s - kill_ns) as f64 / 1e6);
    // COM_OF_LOSS_T runs on the autopilot's clock, the simulated time: when
    // the simulator lags the wall clock (steps skipped under load) the
    // failsafe comes that much later on CLOCK_MONOTONIC, while a real
    // autopilot's clock does not lag. So the time to safe is the simulated
    // time from the last step before the kill; the wall time is reported.
    let kill_sim_us = truth
        .iter()
        .take_while(|s| s.publish_ns <= kill_ns)
        .last()
        .map(|s| s.sim_time_us);
    let sim_ms = safe
        .zip(kill_sim_us)
        .map(|(s, k)| s.sim_time_us.saturating_sub(k) as f64 / 1e3);
    t.time_to_safe_ms = sim_ms.or(wall_ms);
    let said = rec
        .status(Role::Sim)
        .and_then(|s| s["statustext"].as_array().cloned())
        .is_some_and(|v| {
            v.iter()
                .any(|x| x.as_str().is_some_and(|s| s.starts_with("Offboard lost")))
        });
    let exited = analysis::event_after(&rec.events, Role::Actuator, kill_ns, u64::MAX, |w| {
        matches!(w, EventKind::Exited { .. })
    });
    let restarted = analysis::event_after(&rec.events, Role::Actuator, kill_ns, u64::MAX, |w| {
        matches!(w, EventKind::Restarted { .. })
    });
    t.detected = safe_ns.is_some() && said && exited.is_some();
    let regained = safe_ns.and_then(|s| {
        truth
            .iter()
            .find(|x| x.publish_ns > s && x.flags & truth_flags::OFFBOARD_LOST == 0)
            .map(|x| x.publish_ns)
    });
    let m = motion(truth, kill_ns, regained.unwrap_or(end_of(&rec.data)));
    t.recovered = restarted.is_some()
        && regained.is_some()
        && m.is_some_and(|m| {
            m.touched_ground
                && m.max_tilt_deg <= analysis::LANDING_MAX_TILT_DEG
                && m.touchdown_speed_m_s
                    .is_some_and(|v| v.abs() <= analysis::LANDING_MAX_SPEED_M_S)
        });
    let bound = kill_ns + ((col_ms + analysis::TARGET_MARGIN_MS) * 1e6) as u64;
    t.stall_ms = overlapping(
        stalls,
        kill_ns.saturating_sub(2_000_000),
        safe_ns.unwrap_or(bound),
    )
    .map(|s| s.duration_ms());
    let back = restarted.and_then(|r| {
        first_sent_after(&rec.data.actuator, r, |_| true)
            .map(|i| FlightData::sent_ns(&rec.data.actuator[i]))
    });
    t.lost = back.unwrap_or(end_of(&rec.data)).saturating_sub(kill_ns) / period_ns.max(1);
    t.reported = exited.is_some() && safe_ns.is_some() && said;
    t.detail = format!(
        "offboard lost after {} ms of autopilot time ({} ms wall clock) (STATUSTEXT {}), touchdown {} m/s, max tilt {} °, regained on the ground {}",
        t.time_to_safe_ms.map_or("—".into(), |x| format!("{x:.1}")),
        wall_ms.map_or("—".into(), |x| format!("{x:.1}")),
        if said { "sent" } else { "missing" },
        m.and_then(|m| m.touchdown_speed_m_s)
            .map_or("—".into(), |v| format!("{v:.2}")),
        m.map_or("?".into(), |m| format!("{:.1}", m.max_tilt_deg)),
        regained.is_some()
    );
    t
}
