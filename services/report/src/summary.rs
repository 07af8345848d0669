//! The flight summary: per phase and axis, the attitude error against the
//! reference (what the vehicle really did: truth − reference; and what the
//! thesis plots show: estimate − reference) and the estimator's error
//! against truth; per step, rise time and overshoot; end-to-end and per-hop
//! latency from the trace fields; missed deadlines. Pure: computed from the
//! recorded samples.

use std::collections::HashMap;

use hdrhistogram::Histogram;
use ipc_types::{hop, ActuatorSample, AttitudeSample, ControlSample, TruthSample};
use serde::Serialize;

use flight_core::math::{wrap_pi, Quat};
use flight_sim::{Axis, Phase, PhaseKind};

/// Everything the collector received during a flight.
#[derive(Debug, Default, Clone)]
pub struct FlightRecord {
    pub truth: Vec<TruthSample>,
    pub attitude: Vec<AttitudeSample>,
    pub control: Vec<ControlSample>,
    pub actuator: Vec<ActuatorSample>,
}

/// One joined row: everything known about one IMU sample.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Row {
    /// Script time, s.
    pub t_s: f64,
    pub reference_deg: [f64; 3],
    pub estimate_deg: [f64; 3],
    pub truth_deg: [f64; 3],
    /// Angle between estimate and truth (all axes), deg.
    pub estimator_angle_deg: f64,
    pub pwm_us: [u16; 4],
    pub armed: bool,
    pub latency_ns: Option<u64>,
}

/// Joins the topics on the IMU sample time (`Trace::sensor_time_us` =
/// `TruthSample::sim_time_us`). `clock_base_us` is the autopilot time of
/// script time 0.
pub fn join(rec: &FlightRecord, clock_base_us: u64) -> Vec<Row> {
    let truth: HashMap<u64, &TruthSample> = rec.truth.iter().map(|t| (t.sim_time_us, t)).collect();
    let att: HashMap<u64, &AttitudeSample> = rec
        .attitude
        .iter()
        .map(|a| (a.trace.sensor_time_us, a))
        .collect();
    let act: HashMap<u64, &ActuatorSample> = rec
        .actuator
        .iter()
        .map(|a| (a.trace.sensor_time_us, a))
        .collect();
    let mut rows: Vec<Row> = rec
        .control
        .iter()
        .filter_map(|c| {
            let key = c.trace.sensor_time_us;
            let t = truth.get(&key)?;
            let a = att.get(&key)?;
            let q_est = Quat::from_array(a.q);
            let q_true = Quat::from_array(t.q);
            let actuator = act.get(&key);
            Some(Row {
                t_s: key.saturating_sub(clock_base_us) as f64 * 1e-6,
                reference_deg: c.euler_desired_rad.map(f64::to_degrees),
                estimate_deg: a.euler_rad.map(f64::to_degrees),
                truth_deg: t.euler_rad.map(f64::to_degrees),
                estimator_angle_deg: q_est.inverse().mul(&q_true).angle().to_degrees(),
                pwm_us: actuator.map_or([0; 4], |x| x.pwm_us),
                armed: c.flags & ipc_types::control_flags::ARMED != 0,
                latency_ns: actuator.and_then(|x| x.trace.latency_ns(hop::ACTUATOR)),
            })
        })
        .collect();
    rows.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    rows.dedup_by(|a, b| a.t_s == b.t_s);
    rows
}

#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct AxisStats {
    /// Truth − reference.
    pub max_err_deg: f64,
    pub rms_err_deg: f64,
    /// Estimate − reference (what Figs. 6.2/6.3 plot).
    pub estimated_max_err_deg: f64,
    pub estimated_rms_err_deg: f64,
    /// Estimate − truth.
    pub estimator_max_err_deg: f64,
    pub estimator_rms_err_deg: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct PhaseStats {
    pub name: String,
    pub kind: String,
    pub start_s: f64,
    pub end_s: f64,
    pub samples: usize,
    pub roll: AxisStats,
    pub pitch: AxisStats,
    pub yaw: AxisStats,
}

#[derive(Debug, Clone, Serialize)]
pub struct StepStats {
    pub name: String,
    pub axis: String,
    pub target_deg: f64,
    /// 10–90 % rise time of the estimated angle (what the controller
    /// tracks and Fig. 6.3 plots), s; None: never reached 90 %.
    pub rise_s: Option<f64>,
    pub overshoot_pct: f64,
    /// Mean |estimate − reference| over the last second of the step, deg.
    pub steady_err_deg: f64,
    /// The same for the true attitude (estimator error included).
    pub true_rise_s: Option<f64>,
    pub true_overshoot_pct: f64,
    pub true_steady_err_deg: f64,
}

/// Rise (10–90 %), overshoot (%) and mean final-second error of `y` against
/// a step of the reference from `y0` to `target`.
fn response(
    rows: &[&Row],
    y: impl Fn(&Row) -> f64,
    y0: f64,
    target: f64,
    i: usize,
) -> (Option<f64>, f64, f64) {
    let size = target - y0;
    let frac = |r: &Row| (y(r) - y0) / size;
    let t10 = rows.iter().find(|r| frac(r) >= 0.1).map(|r| r.t_s);
    let t90 = rows.iter().find(|r| frac(r) >= 0.9).map(|r| r.t_s);
    let peak = rows.iter().map(|r| frac(r)).fold(f64::MIN, f64::max);
    let t_end = rows.last().map_or(0.0, |r| r.t_s);
    let tail: Vec<f64> = rows
        .iter()
        .filter(|r| r.t_s >= t_end - 1.0)
        .map(|r| (y(r) - r.reference_deg[i]).abs())
        .collect();
    let rise = match (t10, t90) {
        (Some(a), Some(b)) => Some(b - a),
        _ => None,
    };
    (
        rise,
        ((peak - 1.0) * 100.0).max(0.0),
        tail.iter().sum::<f64>() / tail.len().max(1) as f64,
    )
}

#[derive(Debug, Clone, Default, Serialize)]
pub struct Percentiles {
    pub count: u64,
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

impl Percentiles {
    pub fn from_histogram_us(h: &Histogram<u64>) -> Self {
        let us = |v: u64| v as f64 / 1e3;
        Self {
            count: h.len(),
            p50: us(h.value_at_quantile(0.5)),
            p90: us(h.value_at_quantile(0.9)),
            p99: us(h.value_at_quantile(0.99)),
            p999: us(h.value_at_quantile(0.999)),
            max: us(h.max()),
        }
    }
}

/// Histograms of the trace latencies, ns.
pub struct LatencyHistograms {
    pub end_to_end: Histogram<u64>,
    pub hops: [Histogram<u64>; hop::COUNT],
    /// The IMU sequence recorded last: a command after it with the same
    /// sequence descends from an estimator prediction (a missed deadline,
    /// counted in `missed_deadlines`), whose age is not a latency.
    last_imu_seq: Option<u64>,
}

impl Default for LatencyHistograms {
    fn default() -> Self {
        let h = || Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).expect("valid bounds");
        Self {
            end_to_end: h(),
            hops: [h(), h(), h(), h()],
            last_imu_seq: None,
        }
    }
}

impl LatencyHistograms {
    /// Adds one actuator sample's trace: rx → ingest publish, ingest →
    /// estimator, estimator → controller, controller → actuator, and rx → actuator.
    /// Predictions (the estimator's outputs at a missed deadline, carrying
    /// the last sample's trace) are skipped.
    pub fn record(&mut self, a: &ActuatorSample) {
        let t = &a.trace;
        if t.rx_ns == 0 || t.hop_ns.contains(&0) || self.last_imu_seq == Some(t.imu_seq) {
            return;
        }
        self.last_imu_seq = Some(t.imu_seq);
        let mut prev = t.rx_ns;
        for (i, &h) in t.hop_ns.iter().enumerate() {
            let _ = self.hops[i].record(h.saturating_sub(prev).max(1));
            prev = h;
        }
        if let Some(l) = t.latency_ns(hop::ACTUATOR) {
            let _ = self.end_to_end.record(l.max(1));
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct LatencySummary {
    /// Ingest reception → motor command written, µs.
    #[serde(flatten)]
    pub end_to_end: Percentiles,
    pub ingest: Percentiles,
    pub estimator: Percentiles,
    pub controller: Percentiles,
    pub actuator: Percentiles,
}

#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub controller: String,
    pub lockstep: bool,
    pub flight_s: f64,
    pub phases: Vec<PhaseStats>,
    pub steps: Vec<StepStats>,
    pub latency_us: LatencySummary,
    /// Estimator watchdog deadlines that fired without a sample.
    pub missed_deadlines: u64,
    pub samples: usize,
    /// Anything else the launcher wants on record (restarts, sim counters).
    pub notes: Vec<String>,
}

fn phase_kind_name(k: &PhaseKind) -> String {
    match k {
        PhaseKind::Disarmed => "disarmed".into(),
        PhaseKind::Idle => "idle".into(),
        PhaseKind::Climb { .. } => "climb".into(),
        PhaseKind::Hover { .. } => "hover".into(),
        PhaseKind::Descend { .. } => "descend".into(),
        PhaseKind::Land => "land".into(),
        PhaseKind::Step { axis, .. } => format!("{}_step", axis_name(*axis)),
        PhaseKind::YawTurn { .. } => "yaw_turn".into(),
        PhaseKind::Manual => "manual".into(),
    }
}

fn axis_name(a: Axis) -> &'static str {
    match a {
        Axis::Roll => "roll",
        Axis::Pitch => "pitch",
    }
}

fn diff_deg(a: f64, b: f64) -> f64 {
    wrap_pi((a - b).to_radians()).to_degrees()
}

fn axis_stats(rows: &[&Row], axis: usize) -> AxisStats {
    let n = rows.len().max(1) as f64;
    let mut s = AxisStats::default();
    let (mut se, mut see, mut sest) = (0.0, 0.0, 0.0);
    for r in rows {
        let e = diff_deg(r.truth_deg[axis], r.reference_deg[axis]);
        let ee = diff_deg(r.estimate_deg[axis], r.reference_deg[axis]);
        let est = diff_deg(r.estimate_deg[axis], r.truth_deg[axis]);
        s.max_err_deg = s.max_err_deg.max(e.abs());
        s.estimated_max_err_deg = s.estimated_max_err_deg.max(ee.abs());
        s.estimator_max_err_deg = s.estimator_max_err_deg.max(est.abs());
        se += e * e;
        see += ee * ee;
        sest += est * est;
    }
    s.rms_err_deg = (se / n).sqrt();
    s.estimated_rms_err_deg = (see / n).sqrt();
    s.estimator_rms_err_deg = (sest / n).sqrt();
    s
}

fn step_stats(p: &Phase, rows: &[&Row], axis: Axis, target_deg: f64) -> Option<StepStats> {
    let i = match axis {
        Axis::Roll => 0,
        Axis::Pitch => 1,
    };
    let first = rows.first()?;
    let r0 = first.reference_deg[i];
    // The reference steps with the stick; measure from where it moved.
    let start = rows
        .iter()
        .position(|r| (r.reference_deg[i] - r0).abs() > 0.5)?;
    let y0_est = rows[start.saturating_sub(1)].estimate_deg[i];
    let y0_true = rows[start.saturating_sub(1)].truth_deg[i];
    let rows = &rows[start..];
    let target = rows.last()?.reference_deg[i];
    if (target - y0_est).abs() < 1.0 {
        return None;
    }
    let (rise_s, overshoot_pct, steady_err_deg) =
        response(rows, |r| r.estimate_deg[i], y0_est, target, i);
    let (true_rise_s, true_overshoot_pct, true_steady_err_deg) =
        response(rows, |r| r.truth_deg[i], y0_true, target, i);
    Some(StepStats {
        name: p.name.clone(),
        axis: axis_name(axis).into(),
        target_deg,
        rise_s,
        overshoot_pct,
        steady_err_deg,
        true_rise_s,
        true_overshoot_pct,
        true_steady_err_deg,
    })
}

/// Builds the summary from the joined rows, the script's phases and the
/// latency histograms.
pub fn summarize(
    rows: &[Row],
    phases: &[Phase],
    latency: &LatencyHistograms,
    missed_deadlines: u64,
    controller: &str,
    lockstep: bool,
) -> Summary {
    let mut out_phases = vec![];
    let mut steps = vec![];
    for p in phases {
        let sel: Vec<&Row> = rows
            .iter()
            .filter(|r| r.t_s >= p.start_s && r.t_s < p.end_s)
            .collect();
        if sel.is_empty() {
            continue;
        }
        out_phases.push(PhaseStats {
            name: p.name.clone(),
            kind: phase_kind_name(&p.kind),
            start_s: p.start_s,
            end_s: p.end_s,
            samples: sel.len(),
            roll: axis_stats(&sel, 0),
            pitch: axis_stats(&sel, 1),
            yaw: axis_stats(&sel, 2),
        });
        if let PhaseKind::Step { axis, target_deg } = p.kind {
            if let Some(s) = step_stats(p, &sel, axis, target_deg) {
                steps.push(s);
            }
        }
    }
    let h = &latency.hops;
    Summary {
        controller: controller.into(),
        lockstep,
        flight_s: rows.last().map_or(0.0, |r| r.t_s),
        phases: out_phases,
        steps,
        latency_us: LatencySummary {
            end_to_end: Percentiles::from_histogram_us(&latency.end_to_end),
            ingest: Percentiles::from_histogram_us(&h[hop::INGEST]),
            estimator: Percentiles::from_histogram_us(&h[hop::ESTIMATOR]),
            controller: Percentiles::from_histogram_us(&h[hop::CONTROLLER]),
            actuator: Percentiles::from_histogram_us(&h[hop::ACTUATOR]),
        },
        missed_deadlines,
        samples: rows.len(),
        notes: vec![],
    }
}

impl Summary {
    /// The phase named `name` (e.g. "hover").
    pub fn phase(&self, name: &str) -> Option<&PhaseStats> {
        self.phases.iter().find(|p| p.name == name)
    }

    /// The human-readable report.
    pub fn to_text(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "Flight summary — controller {} ({}), {:.1} s, {} samples",
            self.controller,
            if self.lockstep {
                "lockstep"
            } else {
                "real time"
            },
            self.flight_s,
            self.samples
        );
        let _ = writeln!(
            s,
            "\n{:<16} {:>7}  {:>19}  {:>19}  {:>19}",
            "phase", "", "roll max/rms °", "pitch max/rms °", "yaw max/rms °"
        );
        for p in &self.phases {
            let f = |a: &AxisStats, est: bool| {
                if est {
                    format!(
                        "{:>8.2} / {:<8.2}",
                        a.estimator_max_err_deg, a.estimator_rms_err_deg
                    )
                } else {
                    format!("{:>8.2} / {:<8.2}", a.max_err_deg, a.rms_err_deg)
                }
            };
            let _ = writeln!(
                s,
                "{:<16} {:>7}  {}  {}  {}",
                p.name,
                "track",
                f(&p.roll, false),
                f(&p.pitch, false),
                f(&p.yaw, false)
            );
            let _ = writeln!(
                s,
                "{:<16} {:>7}  {}  {}  {}",
                "",
                "estim.",
                f(&p.roll, true),
                f(&p.pitch, true),
                f(&p.yaw, true)
            );
        }
        if !self.steps.is_empty() {
            let _ = writeln!(
                s,
                "\nsteps (estimated attitude, as Fig. 6.3 plots it | true attitude):"
            );
            let rise = |r: Option<f64>| r.map_or("   —   ".into(), |r| format!("{r:.3} s"));
            for st in &self.steps {
                let _ = writeln!(
                    s,
                    "  {:<12} {:>5} {:+6.1}°  rise {}  overshoot {:5.1} %  error {:5.2}°  | rise {}  overshoot {:5.1} %  error {:5.2}°",
                    st.name,
                    st.axis,
                    st.target_deg,
                    rise(st.rise_s),
                    st.overshoot_pct,
                    st.steady_err_deg,
                    rise(st.true_rise_s),
                    st.true_overshoot_pct,
                    st.true_steady_err_deg
                );
            }
        }
        let l = &self.latency_us;
        let _ = writeln!(
            s,
            "\nlatency IMU received → motor command sent (µs): p50 {:.1}  p90 {:.1}  p99 {:.1}  p99.9 {:.1}  max {:.1}  ({} samples)",
            l.end_to_end.p50, l.end_to_end.p90, l.end_to_end.p99, l.end_to_end.p999, l.end_to_end.max, l.end_to_end.count
        );
        for (name, p) in [
            ("ingest", &l.ingest),
            ("estimator", &l.estimator),
            ("controller", &l.controller),
            ("actuator", &l.actuator),
        ] {
            let _ = writeln!(
                s,
                "  {name:<10} p50 {:7.1}  p99 {:8.1}  max {:9.1}",
                p.p50, p.p99, p.max
            );
        }
        let _ = writeln!(s, "missed estimator deadlines: {}", self.missed_deadlines);
        for n in &self.notes {
            let _ = writeln!(s, "note: {n}");
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(t: f64, reference: f64, truth: f64) -> Row {
        Row {
            t_s: t,
            reference_deg: [reference, 0.0, 0.0],
            estimate_deg: [truth, 0.0, 0.0],
            truth_deg: [truth, 0.0, 0.0],
            estimator_angle_deg: 0.0,
            pwm_us: [0; 4],
            armed: true,
            latency_ns: None,
        }
    }

    #[test]
    fn a_prediction_is_not_a_latency() {
        let command = |seq: u64, rx_ns: u64| {
            let mut a = ActuatorSample::default();
            a.trace.imu_seq = seq;
            a.trace.rx_ns = rx_ns;
            a.trace.hop_ns = [rx_ns + 10, rx_ns + 20, rx_ns + 30, rx_ns + 40];
            a
        };
        let mut h = LatencyHistograms::default();
        h.record(&command(7, 1_000));
        // the estimator's prediction 2 ms later carries sample 7's trace
        let mut p = command(7, 1_000);
        p.trace.hop_ns = p.trace.hop_ns.map(|t| t + 2_000_000);
        h.record(&p);
        h.record(&command(8, 3_000_000));
        assert_eq!(h.end_to_end.len(), 2);
        assert_eq!(h.end_to_end.max(), 40);
    }

    #[test]
    fn step_metrics_of_a_first_order_response() {
        // τ = 0.1 s first-order response to a 20° step at t = 1 s:
        // rise 10–90 % = τ ln 9 = 0.2197 s, no overshoot.
        let rows: Vec<Row> = (0..3000)
            .map(|k| {
                let t = k as f64 * 1e-3;
                let (r, y) = if t < 1.0 {
                    (0.0, 0.0)
                } else {
                    (20.0, 20.0 * (1.0 - (-(t - 1.0) / 0.1).exp()))
                };
                row(t, r, y)
            })
            .collect();
        let refs: Vec<&Row> = rows.iter().collect();
        let p = Phase {
            name: "roll_step".into(),
            start_s: 0.0,
            end_s: 3.0,
            kind: PhaseKind::Step {
                axis: Axis::Roll,
                target_deg: 20.0,
            },
        };
        let s = step_stats(&p, &refs, Axis::Roll, 20.0).unwrap();
        assert!(
            (s.rise_s.unwrap() - 0.1 * 9f64.ln()).abs() < 2e-3,
            "{:?}",
            s.rise_s
        );
        assert!(s.overshoot_pct < 1e-9);
        assert!(s.steady_err_deg < 1e-3);
        assert_eq!(s.true_rise_s, s.rise_s);
    }

    #[test]
    fn overshoot_and_axis_errors() {
        let rows: Vec<Row> = (0..2000)
            .map(|k| {
                let t = k as f64 * 1e-3;
                let y = if t < 0.5 {
                    0.0
                } else if t < 1.0 {
                    23.0
                } else {
                    20.0
                };
                row(t, if t < 0.5 { 0.0 } else { 20.0 }, y)
            })
            .collect();
        let refs: Vec<&Row> = rows.iter().collect();
        let p = Phase {
            name: "s".into(),
            start_s: 0.0,
            end_s: 2.0,
            kind: PhaseKind::Step {
                axis: Axis::Roll,
                target_deg: 20.0,
            },
        };
        let s = step_stats(&p, &refs, Axis::Roll, 20.0).unwrap();
        assert!((s.overshoot_pct - 15.0).abs() < 1e-9);
        let a = axis_stats(&refs, 0);
        assert!((a.max_err_deg - 3.0).abs() < 1e-12);
        assert_eq!(a.estimator_max_err_deg, 0.0);
    }

    #[test]
    fn yaw_errors_wrap() {
        let mut r = row(0.0, 0.0, 0.0);
        r.reference_deg[2] = 179.0;
        r.truth_deg[2] = -179.0;
        r.estimate_deg[2] = -179.0;
        let a = axis_stats(&[&r], 2);
        assert!((a.max_err_deg - 2.0).abs() < 1e-9);
    }
}
