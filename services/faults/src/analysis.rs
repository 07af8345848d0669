//! What a fault trial did, read off the recorded topics and the
//! supervisor's events (pure: no I/O). Each trial becomes a [`Trial`]:
//! detected, time to the safe state, recovered, motor commands out of
//! range, data lost and whether the loss was reported; the [`Report`]
//! folds them into the campaign table.

use ipc_types::{actuator_flags, safe_state, ActuatorSample, TruthSample};
use serde::Serialize;

use super::flight::FlightData;
use super::stall::{overlapping, Stall};
use flight_processes::supervisor::{EventKind, Role, SupervisorEvent};

/// Margin of the time-to-safe target over each fault's deadline.
pub const TARGET_MARGIN_MS: f64 = 5.0;

/// One injected fault and what it caused.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Trial {
    /// The table row, e.g. "kill -9 ingest".
    pub fault: String,
    /// Injection time, CLOCK_MONOTONIC ns (0 for checks without a flight).
    pub t_ns: u64,
    pub detected: bool,
    pub time_to_safe_ms: Option<f64>,
    /// The fault's own deadline; None: no timing bound applies.
    pub deadline_ms: Option<f64>,
    /// A measured machine stall overlapping the time to safe, ms.
    pub stall_ms: Option<f64>,
    pub recovered: bool,
    /// Motor commands outside [PWM_min, PWM_max] during the trial.
    pub out_of_range: u64,
    /// Samples, cycles or rows lost (unit in `lost_unit`).
    pub lost: u64,
    pub lost_unit: &'static str,
    /// The loss shows in a counter, flag or event (not silent).
    pub reported: bool,
    /// What was measured, one line.
    pub detail: String,
}

impl Trial {
    pub fn new(fault: impl Into<String>, t_ns: u64) -> Self {
        Self {
            fault: fault.into(),
            t_ns,
            detected: false,
            time_to_safe_ms: None,
            deadline_ms: None,
            stall_ms: None,
            recovered: false,
            out_of_range: 0,
            lost: 0,
            lost_unit: "samples",
            reported: true,
            detail: String::new(),
        }
    }

    /// Lost data that nothing reported.
    pub fn silent(&self) -> bool {
        self.lost > 0 && !self.reported
    }

    /// Slower than deadline + margin (or never safe while a deadline applies).
    pub fn late(&self) -> bool {
        match (self.deadline_ms, self.time_to_safe_ms) {
            (Some(d), Some(t)) => t > d + TARGET_MARGIN_MS,
            (Some(_), None) => true,
            _ => false,
        }
    }

    /// Late, but a measured machine stall overlapped it and is long enough
    /// to explain the lateness (within the margin): reported as such.
    pub fn excused_by_stall(&self) -> bool {
        match (self.deadline_ms, self.time_to_safe_ms, self.stall_ms) {
            (Some(d), Some(t), Some(s)) => {
                self.late() && t - (d + TARGET_MARGIN_MS) <= s + TARGET_MARGIN_MS
            }
            _ => false,
        }
    }

    /// Meets every target.
    pub fn passed(&self) -> bool {
        self.detected
            && self.recovered
            && self.out_of_range == 0
            && !self.silent()
            && (!self.late() || self.excused_by_stall())
    }
}

/// The vehicle's motion over a window (true state).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Motion {
    pub max_tilt_deg: f64,
    pub final_tilt_deg: f64,
    pub min_altitude_m: f64,
    pub offboard_lost: bool,
    pub touched_ground: bool,
    /// Vertical speed (down +) at the first ground contact, m/s.
    pub touchdown_speed_m_s: Option<f64>,
}

/// Tilt of the body z axis from the vertical: acos(R₃₃) of (2.11) with
/// R₃₃ = 1 − 2(q_x² + q_y²), degrees.
pub fn tilt_deg(q: &[f64; 4]) -> f64 {
    let r33 = 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2]);
    r33.clamp(-1.0, 1.0).acos().to_degrees()
}

/// The true motion between two publish times of the truth topic.
pub fn motion(truth: &[TruthSample], from_ns: u64, to_ns: u64) -> Option<Motion> {
    use ipc_types::truth_flags;
    let mut m: Option<Motion> = None;
    let mut prev_on_ground: Option<bool> = None;
    let mut last_v_d = 0.0;
    for t in truth
        .iter()
        .filter(|t| t.publish_ns >= from_ns && t.publish_ns <= to_ns)
    {
        let tilt = tilt_deg(&t.q);
        let alt = -t.position_m[2];
        let on_ground = t.flags & truth_flags::ON_GROUND != 0;
        let x = m.get_or_insert(Motion {
            max_tilt_deg: tilt,
            final_tilt_deg: tilt,
            min_altitude_m: alt,
            offboard_lost: false,
            touched_ground: false,
            touchdown_speed_m_s: None,
        });
        x.max_tilt_deg = x.max_tilt_deg.max(tilt);
        x.final_tilt_deg = tilt;
        x.min_altitude_m = x.min_altitude_m.min(alt);
        x.offboard_lost |= t.flags & truth_flags::OFFBOARD_LOST != 0;
        if on_ground && prev_on_ground == Some(false) && x.touchdown_speed_m_s.is_none() {
            // the ground contact zeroes the velocity: take the last one in the air
            x.touchdown_speed_m_s = Some(last_v_d);
        }
        // (the plant zeroes the velocity a step before it flags the contact)
        if alt > 1e-3 {
            last_v_d = t.velocity_m_s[2];
        }
        x.touched_ground |= on_ground;
        prev_on_ground = Some(on_ground);
    }
    m
}

/// Index of the first actuator sample sent after `t_ns` that satisfies `pred`.
pub fn first_sent_after(
    actuator: &[ActuatorSample],
    t_ns: u64,
    mut pred: impl FnMut(&ActuatorSample) -> bool,
) -> Option<usize> {
    actuator
        .iter()
        .position(|a| FlightData::sent_ns(a) > t_ns && pred(a))
}

/// The last actuator sample sent at or before `t_ns`.
pub fn last_sent_before(actuator: &[ActuatorSample], t_ns: u64) -> Option<&ActuatorSample> {
    actuator
        .iter()
        .rev()
        .find(|a| FlightData::sent_ns(a) <= t_ns && FlightData::sent_ns(a) != 0)
}

pub fn failsafe(a: &ActuatorSample) -> bool {
    a.flags & actuator_flags::FAILSAFE != 0 && a.safe_state != safe_state::NOMINAL
}

/// Pulses outside [lo, hi] in the actuator samples sent in [from, to].
pub fn out_of_range(
    actuator: &[ActuatorSample],
    from_ns: u64,
    to_ns: u64,
    lo: u16,
    hi: u16,
) -> u64 {
    actuator
        .iter()
        .filter(|a| (from_ns..=to_ns).contains(&FlightData::sent_ns(a)))
        .filter(|a| a.pwm_us.iter().any(|&p| p < lo || p > hi))
        .count() as u64
}

/// The supervisor's first `what` event for `role` in [from, to].
pub fn event_after(
    events: &[SupervisorEvent],
    role: Role,
    from_ns: u64,
    to_ns: u64,
    what: impl Fn(&EventKind) -> bool,
) -> Option<u64> {
    events
        .iter()
        .find(|e| e.role == role && e.t_ns >= from_ns && e.t_ns <= to_ns && what(&e.what))
        .map(|e| e.t_ns)
}

/// Limits a recovered flight stays within after a fault.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RecoveryLimits {
    /// The actuator is NOMINAL again within this.
    pub nominal_within_ms: f64,
    pub max_tilt_deg: f64,
    pub min_altitude_m: f64,
}

impl Default for RecoveryLimits {
    fn default() -> Self {
        Self {
            nominal_within_ms: 2000.0,
            max_tilt_deg: 20.0,
            min_altitude_m: 0.5,
        }
    }
}

/// One kill -9 of a pipeline process.
#[derive(Debug, Clone, Copy)]
pub struct KillInput {
    pub role: Role,
    pub kill_ns: u64,
    /// End of this trial's window (the next trial's start or the flight's end).
    pub window_end_ns: u64,
    /// When the campaign saw the flight steady again (None: never).
    pub ready_again_ns: Option<u64>,
    /// The actuator's input deadline, or for the actuator itself the
    /// autopilot's offboard-loss timeout (COM_OF_LOSS_T).
    pub deadline_ms: f64,
    pub pwm_lo: u16,
    pub pwm_hi: u16,
    /// IMU period, ns (phase of the kill in the cycle, lost cycles).
    pub period_ns: u64,
    /// The vehicle was on the ground after this trial (the autopilot's
    /// failsafe had landed it) and the campaign's pilot took off again.
    pub took_off_again: bool,
}

/// The phase of `t_ns` in the 1 kHz cycle: time since the newest IMU
/// reception the actuator had answered, modulo the period, µs.
pub fn cycle_phase_us(actuator: &[ActuatorSample], t_ns: u64, period_ns: u64) -> Option<f64> {
    let a = last_sent_before(actuator, t_ns)?;
    let rx = a.trace.rx_ns;
    (rx != 0 && rx <= t_ns).then(|| ((t_ns - rx) % period_ns.max(1)) as f64 / 1e3)
}

/// A safe landing by the autopilot's failsafe: tilt and touchdown speed.
pub const LANDING_MAX_TILT_DEG: f64 = 20.0;
pub const LANDING_MAX_SPEED_M_S: f64 = 1.5;

/// A kill trial, measured.
///
/// - detected: the supervisor saw the exit, and (for an upstream process)
///   the actuator went to its failsafe;
/// - time to safe: to the first FAILSAFE-flagged command (ingest,
///   estimator, controller); for the actuator, to the first command of its
///   replacement — until then the autopilot holds the last command, and its
///   own offboard-loss failsafe would take over at COM_OF_LOSS_T (the
///   deadline of that row);
/// - recovered: restarted, NOMINAL again within the limit, the vehicle
///   airborne and within the tilt limit throughout, steady again afterwards;
/// - lost: control cycles without a command from fresh data, reported by the
///   failsafe flags (upstream) and the supervisor's exit event.
pub fn kill_trial(
    k: &KillInput,
    data: &FlightData,
    events: &[SupervisorEvent],
    stalls: &[Stall],
    limits: &RecoveryLimits,
) -> Trial {
    let mut t = Trial::new(format!("kill -9 {}", k.role.name()), k.kill_ns);
    t.deadline_ms = Some(k.deadline_ms);
    t.lost_unit = "cycles";
    let end = k.window_end_ns.max(k.kill_ns);
    let exited = event_after(events, k.role, k.kill_ns, end, |w| {
        matches!(w, EventKind::Exited { .. })
    });
    let restarted = event_after(events, k.role, k.kill_ns, end, |w| {
        matches!(w, EventKind::Restarted { .. })
    });
    let act = &data.actuator;
    let safe_idx = if k.role == Role::Actuator {
        // The replacement's first command (sent after the restart).
        restarted.and_then(|r| first_sent_after(act, r, |_| true))
    } else {
        first_sent_after(act, k.kill_ns, failsafe)
    };
    let safe_ns = safe_idx.map(|i| FlightData::sent_ns(&act[i]));
    t.time_to_safe_ms = safe_ns.map(|s| (s - k.kill_ns) as f64 / 1e6);
    let nominal_ns = safe_idx
        .and_then(|i| {
            act[i..]
                .iter()
                .find(|a| a.safe_state == safe_state::NOMINAL)
                .map(FlightData::sent_ns)
        })
        .filter(|&n| n <= end);
    t.detected = exited.is_some() && safe_ns.is_some();
    let bound_ns = k.kill_ns + ((k.deadline_ms + TARGET_MARGIN_MS) * 1e6) as u64;
    // A stall between the kill and the safe state (or the bound) explains a late one.
    t.stall_ms = overlapping(
        stalls,
        k.kill_ns.saturating_sub(2_000_000),
        safe_ns.unwrap_or(bound_ns),
    )
    .map(|s| s.duration_ms());
    let motion_end = nominal_ns.map_or(end, |n| (n + 500_000_000).min(end));
    let m = motion(&data.truth, k.kill_ns, motion_end);
    let back_ms = nominal_ns.map(|n| (n - k.kill_ns) as f64 / 1e6);
    t.recovered = restarted.is_some()
        && back_ms.is_some_and(|b| b <= limits.nominal_within_ms)
        && m.is_some_and(|m| {
            m.max_tilt_deg <= limits.max_tilt_deg && m.min_altitude_m >= limits.min_altitude_m
        })
        && k.ready_again_ns.is_some();
    // A replacement actuator later than COM_OF_LOSS_T because the machine
    // stalled (reported, not failed: `excused_by_stall`): the autopilot's
    // offboard-loss failsafe lands, as it must. Recovered then means that
    // landing was safe and the flight could go on after it.
    let mut landed = String::new();
    if !t.recovered && k.role == Role::Actuator && t.excused_by_stall() {
        if let Some(l) =
            motion(&data.truth, k.kill_ns, end).filter(|l| l.offboard_lost && l.touched_ground)
        {
            t.recovered = restarted.is_some()
                && l.max_tilt_deg <= LANDING_MAX_TILT_DEG
                && l.touchdown_speed_m_s
                    .is_some_and(|v| v.abs() <= LANDING_MAX_SPEED_M_S)
                && k.ready_again_ns.is_some();
            landed = format!(
                ", the autopilot's offboard-loss failsafe landed it (touchdown {} m/s, max tilt {:.1} °)",
                l.touchdown_speed_m_s
                    .map_or("—".into(), |v| format!("{v:.2}")),
                l.max_tilt_deg
            );
        }
    }
    if k.took_off_again {
        landed.push_str(", on the ground after it: took off again");
    }
    t.out_of_range = out_of_range(act, k.kill_ns, end, k.pwm_lo, k.pwm_hi);
    // Cycles from the kill until fresh commands again.
    let gap_end = nominal_ns.unwrap_or(end);
    t.lost = (gap_end - k.kill_ns) / k.period_ns.max(1);
    let flagged = match k.role {
        // The autopilot keeps the last command; the gap is the supervisor's event.
        Role::Actuator => true,
        _ => safe_ns.is_some(),
    };
    t.reported = exited.is_some() && flagged;
    let phase = cycle_phase_us(act, k.kill_ns, k.period_ns);
    // Where a late safe command's time went: its own write to the link, and
    // the silence before it (the actuator's deadline runs from the newest
    // input's reception, so a gap over the deadline means it woke late).
    let late_detail = safe_idx.filter(|_| t.late()).map_or(String::new(), |i| {
        let before = i.checked_sub(1).map(|j| FlightData::sent_ns(&act[j]));
        format!(
            ", the safe command's write {:.1} ms, {} ms after the command before it (input received {:.1} ms before the kill)",
            act[i].write_ns as f64 / 1e6,
            before.map_or("—".into(), |b| format!("{:.1}", (FlightData::sent_ns(&act[i]) - b) as f64 / 1e6)),
            (k.kill_ns as f64 - act[i].trace.rx_ns as f64) / 1e6,
        )
    });
    t.detail = format!(
        "phase {} µs, restart {} ms, NOMINAL again {} ms, max tilt {} °, min alt {} m{late_detail}{landed}",
        phase.map_or("?".into(), |p| format!("{p:.0}")),
        restarted.map_or("—".into(), |r| format!(
            "{:.0}",
            (r - k.kill_ns) as f64 / 1e6
        )),
        back_ms.map_or("—".into(), |b| format!("{b:.0}")),
        m.map_or("?".into(), |m| format!("{:.1}", m.max_tilt_deg)),
        m.map_or("?".into(), |m| format!("{:.2}", m.min_altitude_m)),
    );
    t
}

/// One fault row of the table.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    pub fault: String,
    pub trials: usize,
    pub detected: usize,
    pub safe_p50_ms: Option<f64>,
    pub safe_max_ms: Option<f64>,
    pub deadline_ms: Option<f64>,
    /// Late trials that overlapped a measured stall.
    pub stalled: usize,
    /// Late trials without a stall: failures.
    pub late: usize,
    pub recovered: usize,
    pub out_of_range: u64,
    pub lost: u64,
    pub lost_unit: &'static str,
    pub silent: usize,
}

/// The p-quantile (nearest rank) of `v`.
pub fn quantile(v: &[f64], p: f64) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let i = ((p * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1;
    Some(s[i])
}

/// Rows in the order their faults first appear.
pub fn rows(trials: &[Trial]) -> Vec<Row> {
    let mut order: Vec<&str> = vec![];
    for t in trials {
        if !order.contains(&t.fault.as_str()) {
            order.push(&t.fault);
        }
    }
    order
        .into_iter()
        .map(|f| {
            let ts: Vec<&Trial> = trials.iter().filter(|t| t.fault == f).collect();
            let safe: Vec<f64> = ts.iter().filter_map(|t| t.time_to_safe_ms).collect();
            Row {
                fault: f.to_string(),
                trials: ts.len(),
                detected: ts.iter().filter(|t| t.detected).count(),
                safe_p50_ms: quantile(&safe, 0.5),
                safe_max_ms: quantile(&safe, 1.0),
                deadline_ms: ts.iter().find_map(|t| t.deadline_ms),
                stalled: ts.iter().filter(|t| t.excused_by_stall()).count(),
                late: ts
                    .iter()
                    .filter(|t| t.late() && !t.excused_by_stall())
                    .count(),
                recovered: ts.iter().filter(|t| t.recovered).count(),
                out_of_range: ts.iter().map(|t| t.out_of_range).sum(),
                lost: ts.iter().map(|t| t.lost).sum(),
                lost_unit: ts.first().map_or("samples", |t| t.lost_unit),
                silent: ts.iter().filter(|t| t.silent()).count(),
            }
        })
        .collect()
}

/// The whole campaign.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Report {
    pub trials: Vec<Trial>,
    /// Motor commands the actuator published, and those out of range.
    pub commands_checked: u64,
    pub commands_out_of_range: u64,
    /// Pulses the autopilot applied (truth.csv rows), and those out of range.
    pub applied_rows_checked: u64,
    pub applied_out_of_range: u64,
    /// Panic lines in the children's logs, and exits with code 101.
    pub panics: Vec<String>,
    pub stalls: Vec<Stall>,
    /// Whether the stall detector ran (otherwise nothing can be excused).
    pub stall_detector: bool,
    pub notes: Vec<String>,
}

impl Report {
    pub fn rows(&self) -> Vec<Row> {
        rows(&self.trials)
    }

    pub fn merge(&mut self, other: Report) {
        self.trials.extend(other.trials);
        self.commands_checked += other.commands_checked;
        self.commands_out_of_range += other.commands_out_of_range;
        self.applied_rows_checked += other.applied_rows_checked;
        self.applied_out_of_range += other.applied_out_of_range;
        self.panics.extend(other.panics);
        self.notes.extend(other.notes);
        self.stall_detector |= other.stall_detector;
        for s in other.stalls {
            if !self.stalls.contains(&s) {
                self.stalls.push(s);
            }
        }
    }

    /// Every target met.
    pub fn passed(&self) -> bool {
        self.trials.iter().all(Trial::passed)
            && self.commands_out_of_range == 0
            && self.applied_out_of_range == 0
            && self.panics.is_empty()
    }

    /// The trials that miss a target, one line each.
    pub fn failures(&self) -> Vec<String> {
        let mut v: Vec<String> = self
            .trials
            .iter()
            .filter(|t| !t.passed())
            .map(|t| {
                format!(
                    "{}: detected {}, time to safe {:?} ms (deadline {:?}), recovered {}, out of range {}, lost {} {} ({}), {}",
                    t.fault,
                    t.detected,
                    t.time_to_safe_ms,
                    t.deadline_ms,
                    t.recovered,
                    t.out_of_range,
                    t.lost,
                    t.lost_unit,
                    if t.silent() { "SILENT" } else { "reported" },
                    t.detail
                )
            })
            .collect();
        if self.commands_out_of_range + self.applied_out_of_range > 0 {
            v.push(format!(
                "out-of-range motor commands: {} published, {} applied",
                self.commands_out_of_range, self.applied_out_of_range
            ));
        }
        v.extend(self.panics.iter().cloned());
        v
    }

    /// The campaign table with its targets.
    pub fn to_table(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let ms = |v: Option<f64>| v.map_or("—".to_string(), |x| format!("{x:.1}"));
        let _ = writeln!(
            s,
            "{:<46} {:>6} {:>9} {:>21} {:>9} {:>8} {:>10} {:>22}",
            "fault",
            "trials",
            "detected",
            "time-to-safe p50/max",
            "≤ target",
            "stalled",
            "recovered",
            "data lost (silent)"
        );
        for r in self.rows() {
            let safe = match (r.safe_p50_ms, r.safe_max_ms) {
                (None, None) => "—".to_string(),
                (a, b) => format!("{} / {} ms", ms(a), ms(b)),
            };
            let target = r.deadline_ms.map_or("—".to_string(), |d| {
                format!("{:.0} ms", d + TARGET_MARGIN_MS)
            });
            let lost = if r.lost == 0 {
                format!("0 ({})", r.silent)
            } else {
                format!("{} {} ({})", r.lost, r.lost_unit, r.silent)
            };
            let _ = writeln!(
                s,
                "{:<46} {:>6} {:>9} {:>21} {:>9} {:>8} {:>10} {:>22}",
                r.fault,
                r.trials,
                format!("{}/{}", r.detected, r.trials),
                safe,
                target,
                if r.late > 0 {
                    format!("{}+{}late", r.stalled, r.late)
                } else {
                    r.stalled.to_string()
                },
                format!("{}/{}", r.recovered, r.trials),
                lost
            );
        }
        let n = self.trials.len();
        let detected = self.trials.iter().filter(|t| t.detected).count();
        let late: usize = self.rows().iter().map(|r| r.late).sum();
        let stalled: usize = self.rows().iter().map(|r| r.stalled).sum();
        let silent = self.trials.iter().filter(|t| t.silent()).count();
        let _ = writeln!(s);
        let _ = writeln!(
            s,
            "targets:  100 % detected · time-to-safe ≤ deadline + {TARGET_MARGIN_MS:.0} ms · 0 out-of-range motor commands · 0 panics · 0 silent drops"
        );
        let _ = writeln!(
            s,
            "measured: {:.1} % detected ({detected}/{n}) · {late} late ({stalled} more late in a measured machine stall) · {} out-of-range of {} commands sent and {} of {} applied · {} panics · {silent} silent drops",
            if n == 0 { 100.0 } else { 100.0 * detected as f64 / n as f64 },
            self.commands_out_of_range,
            self.commands_checked,
            self.applied_out_of_range,
            self.applied_rows_checked,
            self.panics.len(),
        );
        let longest = self
            .stalls
            .iter()
            .map(Stall::duration_ms)
            .fold(0.0, f64::max);
        let _ = writeln!(
            s,
            "machine stalls (> 5 ms, detector {}): {} seen, longest {longest:.0} ms",
            if self.stall_detector { "on" } else { "OFF" },
            self.stalls.len()
        );
        for t in self.trials.iter().filter(|t| t.excused_by_stall()) {
            let _ = writeln!(
                s,
                "  stalled trial: {} at +{:.1} ms (stall {:.0} ms)",
                t.fault,
                t.time_to_safe_ms.unwrap_or(f64::NAN),
                t.stall_ms.unwrap_or(0.0)
            );
        }
        for note in &self.notes {
            let _ = writeln!(s, "note: {note}");
        }
        let _ = writeln!(
            s,
            "verdict: {}",
            if self.passed() {
                "every target met"
            } else {
                "TARGETS MISSED"
            }
        );
        s
    }
}

#[cfg(test)]
mod tests;
