//! The link flight (real time): 200 ms link outages, corrupted, truncated
//! and random bytes, then a 2 s outage (the autopilot lands). Owns the
//! injections in their order, the parser's counters around each, and the
//! outage and corruption trials.

use std::time::Duration;

use ipc_types::{safe_state, truth_flags, ImuSample};

use super::integrity::{bogus_imu, flight_checks, imu_lost, non_finite_attitude};
use super::setup::{end_of, flight_config, spec, steady, takeoff};
use super::Options;
use crate::config::Config;
use crate::faults::analysis::{self, failsafe, first_sent_after, motion, Report, Trial};
use crate::faults::flight::{Flight, FlightData, FlightError};
use crate::faults::stall::{overlapping, Stall, StallDetector};
use crate::process::sim::SimControl;
use crate::process::supervisor::Role;

fn parser_counts(f: &Flight) -> [u64; 3] {
    let s = f.status(Role::Ingest).unwrap_or_default();
    let g = |k: &str| s["parser"][k].as_u64().unwrap_or(0);
    [
        g("crc_errors") + g("discarded_bytes") + g("unknown_ids") + g("decode_errors"),
        g("sequence_gaps"),
        g("frames"),
    ]
}

pub(super) struct LinkEvent {
    pub kind: LinkKind,
    pub t_ns: u64,
    before: [u64; 3],
    after: [u64; 3],
}

pub(super) enum LinkKind {
    Outage { ms: f64 },
    Corrupt { name: &'static str, ms: f64 },
}

/// 200 ms outages, corruption, truncation, random bytes, then a 2 s outage.
pub fn link_flight(o: &Options, det: &StallDetector) -> Result<Report, FlightError> {
    let c = flight_config(&o.base, "link", false, 3600.0);
    let mut f = Flight::start(&spec(o, "link", c.clone(), false, true))?;
    takeoff(&mut f)?;
    o.say(&format!("link faults, flying from {}", f.dir().display()));
    let events = inject_link_faults(o, &mut f)?;
    f.pump_until(Duration::from_secs(10), |f| {
        f.truth()
            .is_some_and(|t| t.flags & truth_flags::ON_GROUND != 0)
    });
    f.pump(Duration::from_millis(1500));
    let rec = f.finish();
    let stalls = det.stalls();
    let mut report = flight_checks(&rec, &c);
    let end = end_of(&rec.data);
    let bogus = bogus_imu(&rec.data.imu, &c);
    let nonfinite = non_finite_attitude(&rec.data.attitude);
    if bogus + nonfinite > 0 {
        report.notes.push(format!(
            "link flight: {bogus} bogus IMU samples, {nonfinite} non-finite attitudes published"
        ));
    }
    for (i, e) in events.iter().enumerate() {
        let window_end = events.get(i + 1).map_or(end, |n| n.t_ns).min(end);
        let mut t = match e.kind {
            LinkKind::Outage { ms } => outage_trial(e, ms, window_end, &rec.data, &c, &stalls),
            LinkKind::Corrupt { name, ms } => corrupt_trial(e, name, ms, window_end, &rec.data, &c),
        };
        if bogus + nonfinite > 0 {
            t.recovered = false;
        }
        report.trials.push(t);
    }
    report.stalls = stalls;
    report.stall_detector = det.running();
    Ok(report)
}

/// The link faults in their order, each once the flight is steady (or 6 s
/// have passed), with the parser's counters before and `wait` after it.
fn inject_link_faults(o: &Options, f: &mut Flight) -> Result<Vec<LinkEvent>, FlightError> {
    let mut events: Vec<LinkEvent> = vec![];
    for _ in 0..o.outage_trials {
        inject(
            f,
            &mut events,
            LinkKind::Outage { ms: 200.0 },
            SimControl::LinkOutage { duration_ms: 200.0 },
            Duration::from_millis(1500),
        )?;
    }
    // The status file is rewritten once a second: wait it out after each.
    let status_wait = Duration::from_millis(2400);
    inject(
        f,
        &mut events,
        LinkKind::Corrupt {
            name: "link: corrupted bytes 5 %",
            ms: 1000.0,
        },
        SimControl::Corrupt {
            probability: 0.05,
            duration_ms: 1000.0,
        },
        status_wait,
    )?;
    inject(
        f,
        &mut events,
        LinkKind::Corrupt {
            name: "link: truncated frames 5 %",
            ms: 1000.0,
        },
        SimControl::Truncate {
            probability: 0.05,
            duration_ms: 1000.0,
        },
        status_wait,
    )?;
    inject(
        f,
        &mut events,
        LinkKind::Corrupt {
            name: "link: 4 KiB random bytes",
            ms: 10.0,
        },
        SimControl::Garbage { bytes: 4096 },
        status_wait,
    )?;
    // 2 s: longer than COM_OF_LOSS_T, the autopilot lands; the link comes back.
    inject(
        f,
        &mut events,
        LinkKind::Outage { ms: 2000.0 },
        SimControl::LinkOutage {
            duration_ms: 2000.0,
        },
        Duration::from_millis(2100),
    )?;
    Ok(events)
}

/// One link fault: waits for a steady flight, sends `cmd`, pumps `wait`,
/// and records it with the parser's counters around it.
pub(super) fn inject(
    f: &mut Flight,
    events: &mut Vec<LinkEvent>,
    kind: LinkKind,
    cmd: SimControl,
    wait: Duration,
) -> Result<(), FlightError> {
    f.pump_until(Duration::from_secs(6), steady);
    let before = parser_counts(f);
    let t_ns = f.sim_control(&cmd)?;
    f.pump(wait);
    let after = parser_counts(f);
    events.push(LinkEvent {
        kind,
        t_ns,
        before,
        after,
    });
    Ok(())
}

pub(super) fn outage_trial(
    e: &LinkEvent,
    ms: f64,
    window_end: u64,
    d: &FlightData,
    c: &Config,
    stalls: &[Stall],
) -> Trial {
    let mut t = Trial::new(format!("link outage {ms:.0} ms"), e.t_ns);
    t.deadline_ms = Some(c.actuator.input_deadline_ms);
    let end_ns = e.t_ns + (ms * 1e6) as u64;
    let safe = first_sent_after(&d.actuator, e.t_ns, failsafe);
    let safe_ns = safe.map(|i| FlightData::sent_ns(&d.actuator[i]));
    t.time_to_safe_ms = safe_ns.map(|s| (s - e.t_ns) as f64 / 1e6);
    let back_ns = d
        .imu
        .iter()
        .map(|s| s.trace.rx_ns)
        .find(|&r| r > end_ns && r <= window_end);
    let nominal_ns = first_sent_after(&d.actuator, end_ns, |a| a.safe_state == safe_state::NOMINAL)
        .map(|i| FlightData::sent_ns(&d.actuator[i]))
        .filter(|&n| n <= window_end);
    let long = ms >= c.autopilot.offboard_loss_timeout_s * 1e3;
    let m = motion(
        &d.truth,
        e.t_ns,
        if long {
            window_end
        } else {
            nominal_ns.map_or(window_end, |n| (n + 500_000_000).min(window_end))
        },
    );
    t.detected = safe_ns.is_some() && (!long || m.is_some_and(|m| m.offboard_lost));
    let bound = e.t_ns + ((c.actuator.input_deadline_ms + analysis::TARGET_MARGIN_MS) * 1e6) as u64;
    t.stall_ms = overlapping(
        stalls,
        e.t_ns.saturating_sub(2_000_000),
        safe_ns.unwrap_or(bound),
    )
    .map(|s| s.duration_ms());
    let link_back = back_ns.is_some_and(|b| b - end_ns < 500_000_000);
    t.recovered = link_back
        && nominal_ns.is_some_and(|n| n - end_ns < 1_000_000_000)
        && m.is_some_and(|m| {
            m.max_tilt_deg <= 20.0
                && if long {
                    // the autopilot landed: softly
                    m.touchdown_speed_m_s.is_none_or(|v| v.abs() <= 1.5)
                } else {
                    m.min_altitude_m >= 0.5
                }
        });
    t.lost = imu_lost(d, e.t_ns, back_ns.unwrap_or(window_end));
    // Reported: the failsafe flags and the estimator's missed deadlines.
    let missed = |from: u64, to: u64| {
        d.attitude
            .iter()
            .filter(|a| (from..=to).contains(&a.trace.hop_ns[ipc_types::hop::ESTIMATOR]))
            .map(|a| a.missed_deadlines)
            .max()
    };
    let before = missed(e.t_ns.saturating_sub(100_000_000), e.t_ns).unwrap_or(0);
    let during = missed(e.t_ns, back_ns.unwrap_or(window_end)).unwrap_or(0);
    t.reported = safe_ns.is_some() && during > before;
    t.detail = format!(
        "IMU back {} ms after the link, NOMINAL {} ms after, {} missed deadlines counted, offboard lost {}",
        back_ns.map_or("—".into(), |b| format!("{:.0}", (b - end_ns) as f64 / 1e6)),
        nominal_ns.map_or("—".into(), |n| format!("{:.0}", (n as f64 - end_ns as f64) / 1e6)),
        during.saturating_sub(before),
        m.is_some_and(|m| m.offboard_lost)
    );
    t
}

pub(super) fn corrupt_trial(
    e: &LinkEvent,
    name: &str,
    ms: f64,
    window_end: u64,
    d: &FlightData,
    c: &Config,
) -> Trial {
    let mut t = Trial::new(name, e.t_ns);
    let to = (e.t_ns + ((ms + 20.0) * 1e6) as u64).min(window_end);
    let discarded = e.after[0].saturating_sub(e.before[0]);
    let gaps = e.after[1].saturating_sub(e.before[1]);
    t.detected = discarded > 0;
    t.lost = imu_lost(d, e.t_ns, to);
    // Every frame the parser never delivered is a sequence gap.
    t.reported = gaps >= t.lost;
    let m = motion(&d.truth, e.t_ns, window_end);
    let in_window: Vec<ImuSample> = d
        .imu
        .iter()
        .filter(|s| (e.t_ns..=to).contains(&s.trace.rx_ns))
        .copied()
        .collect();
    let bogus = bogus_imu(&in_window, c);
    t.recovered = bogus == 0
        && d.actuator.last().is_some()
        && m.is_some_and(|m| m.max_tilt_deg <= 20.0 && m.min_altitude_m >= 0.5);
    let failsafes = d
        .actuator
        .iter()
        .filter(|a| (e.t_ns..=to).contains(&FlightData::sent_ns(a)) && failsafe(a))
        .count();
    t.detail = format!(
        "{discarded} bytes/frames rejected by the parser, {gaps} sequence gaps counted, {} IMU samples lost, {bogus} bogus published, {failsafes} failsafe commands",
        t.lost
    );
    t
}
