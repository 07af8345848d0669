//! The side-by-side table (the stack vs the autopilot alone, from the
//! simulator's truth), issue 28's bounds, and the JSON summary.

use serde::Serialize;

use crate::flight::{FlightRecord, Script};
use crate::metrics::{self, Axis, HoldResult, KillResult};

/// Issue 28: a kill -9 in a hold moves the tilt and the heading at most this, degrees.
pub const KILL_TRANSIENT_MAX: f64 = 3.0;

/// Issue 28 "Done when": the stack's hold error, overshoot, centre and
/// heading, degrees.
pub const HOLD_ERROR_MAX: f64 = 1.5;
pub const HOLD_ERROR_OVER_BASELINE: f64 = 1.0;
pub const OVERSHOOT_MAX: f64 = 3.0;
pub const CENTRE_MAX: f64 = 1.5;
pub const HEADING_MAX: f64 = 3.0;
/// A tilt beyond this is a flip (never in a flight that flew).
pub const FLIP_DEG: f64 = 60.0;

#[derive(Debug, Clone, Serialize)]
pub struct FlightSummary {
    pub armed: bool,
    pub arm_attempts: u32,
    pub mode_reached: bool,
    pub completed: bool,
    pub note: Option<String>,
    pub truth_samples: usize,
    pub hover_max_tilt_deg: Option<f64>,
    /// Largest tilt from arming to the end of the script.
    pub max_tilt_deg: f64,
    pub flipped: bool,
    /// One per hold flown (None: no truth in its windows).
    pub holds: Vec<Option<HoldResult>>,
    /// The `--kill`s, one per hold that had one.
    pub kills: Vec<KillResult>,
}

pub fn summarise(rec: &FlightRecord) -> FlightSummary {
    let s = &rec.truth;
    let hover = rec.hover_s.map(|(a, b)| metrics::max_tilt(s, a, b));
    let max_tilt = metrics::max_tilt(s, f64::NEG_INFINITY, f64::INFINITY);
    FlightSummary {
        armed: rec.armed,
        arm_attempts: rec.arm_attempts,
        mode_reached: rec.mode_reached,
        completed: rec.completed,
        note: rec.note.clone(),
        truth_samples: rec.truth_samples,
        hover_max_tilt_deg: hover,
        max_tilt_deg: max_tilt,
        flipped: max_tilt > FLIP_DEG,
        holds: rec.holds.iter().map(|h| metrics::hold(s, h)).collect(),
        kills: rec
            .holds
            .iter()
            .filter_map(|h| metrics::kill_transient(s, h))
            .collect(),
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct BoundCheck {
    pub hold: String,
    pub passed: bool,
    /// What missed, e.g. "error 2.3° > 1.5°".
    pub misses: Vec<String>,
}

fn hold_name(axis: Axis, deg: f64) -> String {
    let a = match axis {
        Axis::Roll => "roll",
        Axis::Pitch => "pitch",
    };
    format!("{a} {deg:+.0}°")
}

/// Issue 28's bounds on the stack's holds (the baseline's error where it has one).
pub fn bounds(
    stack: &FlightSummary,
    baseline: Option<&FlightSummary>,
    script: &Script,
) -> Vec<BoundCheck> {
    script
        .holds
        .iter()
        .enumerate()
        .map(|(i, &(axis, deg))| {
            let name = hold_name(axis, deg);
            let Some(Some(h)) = stack.holds.get(i) else {
                return BoundCheck {
                    hold: name,
                    passed: false,
                    misses: vec!["not flown".into()],
                };
            };
            let mut misses = vec![];
            if h.error_deg > HOLD_ERROR_MAX {
                misses.push(format!("error {:.1}° > {HOLD_ERROR_MAX}°", h.error_deg));
            }
            if let Some(Some(b)) = baseline.and_then(|b| b.holds.get(i)) {
                let lim = b.error_deg + HOLD_ERROR_OVER_BASELINE;
                if h.error_deg > lim {
                    misses.push(format!(
                        "error {:.1}° > PX4's {:.1}° + 1°",
                        h.error_deg, b.error_deg
                    ));
                }
            }
            if h.overshoot_deg > OVERSHOOT_MAX {
                misses.push(format!(
                    "overshoot {:.1}° > {OVERSHOOT_MAX}°",
                    h.overshoot_deg
                ));
            }
            if h.centre_deg > CENTRE_MAX {
                misses.push(format!("centre {:.1}° > {CENTRE_MAX}°", h.centre_deg));
            }
            if h.heading_change_deg > HEADING_MAX {
                misses.push(format!(
                    "heading {:.1}° > {HEADING_MAX}°",
                    h.heading_change_deg
                ));
            }
            BoundCheck {
                hold: name,
                passed: misses.is_empty(),
                misses,
            }
        })
        .collect()
}

fn cell(h: Option<&HoldResult>) -> String {
    match h {
        Some(h) => format!(
            "{:6.1} {:5.1} {:5.1} {:5.1} {:5.1}",
            h.median_deg, h.error_deg, h.overshoot_deg, h.centre_deg, h.heading_change_deg
        ),
        None => format!("{:>29}", "—"),
    }
}

fn opt_deg(v: Option<f64>) -> String {
    v.map_or("—".into(), |v| format!("{v:.1}°"))
}

/// The table, both flights side by side.
/// How the table names the two flights.
pub struct Labels<'a> {
    /// "PX4", "ArduPilot"
    pub autopilot: &'a str,
    /// The stack's actuator backend.
    pub backend: &'a str,
    /// The autopilot's own mode of the baseline.
    pub baseline_mode: &'a str,
    /// The issue whose bounds these are.
    pub issue: u32,
}

pub fn table(
    stack: &FlightSummary,
    baseline: Option<&FlightSummary>,
    script: &Script,
    labels: &Labels,
    checks: &[BoundCheck],
) -> String {
    let mut out = String::new();
    let alone = format!("{} alone", labels.autopilot);
    out += &format!(
        "{:<10} | {:<29} | {:<29} | issue {} bounds\n",
        "",
        format!("the stack ({})", labels.backend),
        format!("{alone} ({})", labels.baseline_mode),
        labels.issue
    );
    let head = format!(
        "{:>6} {:>5} {:>5} {:>5} {:>5}",
        "median", "err", "over", "centr", "head"
    );
    out += &format!("{:<10} | {head} | {head} |\n", "hold (°)");
    for (i, &(axis, deg)) in script.holds.iter().enumerate() {
        let s = stack.holds.get(i).copied().flatten();
        let b = baseline.and_then(|b| b.holds.get(i).copied().flatten());
        let verdict = checks.get(i).map_or(String::new(), |c| {
            if c.passed {
                "pass".into()
            } else {
                format!("FAIL: {}", c.misses.join(", "))
            }
        });
        out += &format!(
            "{:<10} | {} | {} | {verdict}\n",
            hold_name(axis, deg),
            cell(s.as_ref()),
            cell(b.as_ref())
        );
    }
    let flight_line = |f: Option<&FlightSummary>| match f {
        Some(f) => format!(
            "hover max tilt {}, max tilt {:.1}°{}{}",
            opt_deg(f.hover_max_tilt_deg),
            f.max_tilt_deg,
            if f.flipped { " FLIPPED" } else { "" },
            f.note.as_ref().map_or(String::new(), |n| format!(" ({n})"))
        ),
        None => "not flown".into(),
    };
    out += &format!("stack: {}\n", flight_line(Some(stack)));
    out += &format!("{alone}: {}\n", flight_line(baseline));
    out += "(median: of the true angle from 1 s after the stick to its release; err: |median − command|; \
            over: past zero within 2 s of the release; centr: median |angle| over the last 1 s of the release \
            window; head: largest heading change from before the stick to the end of the release window)\n";
    for (i, k) in stack.kills.iter().enumerate() {
        let ok = k.tilt_transient_deg <= KILL_TRANSIENT_MAX
            && k.heading_transient_deg <= KILL_TRANSIENT_MAX;
        out += &format!(
            "kill -9 {:<10} in hold {}: tilt transient {:.1}°, heading transient {:.1}° (bound {KILL_TRANSIENT_MAX}°: {})\n",
            k.role.name(),
            i + 1,
            k.tilt_transient_deg,
            k.heading_transient_deg,
            if ok { "pass" } else { "FAIL" }
        );
    }
    let passed = checks.iter().filter(|c| c.passed).count();
    out += &format!(
        "issue {} bounds: {passed} of {} holds met (reported, not an error)\n",
        labels.issue,
        checks.len()
    );
    out
}
