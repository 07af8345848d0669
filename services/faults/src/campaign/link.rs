//! The link flight (real time): 200 ms link outages, corrupted, truncated
//! and random bytes, then a 2 s outage (the autopilot lands). Owns the
//! injections in their order, the parser's counters around each, and the
//! outage and corruption trials.

use std::time::Duration;

use ipc_types::{safe_state, truth_flags, ImuSample};

use super::integrity::{bogus_imu, flight_checks, imu_lost, non_finite_attitude};
use super::options::Options;
use super::setup::{end_of, flight_config, spec, steady, takeoff};
use crate::analysis::{self, failsafe, first_sent_after, motion, Report, Trial};
use crate::flight::{Flight, FlightData, FlightError};
use crate::stall::{overlapping, stream_gaps, Stall, StallDetector};
use flight_processes::sim::SimControl;
use flight_processes::supervisor::Role;
use flight_settings::config::Config;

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
    let recovery = Recovery::judge(d, c, e.t_ns, end_ns, nominal_ns);
    t.recovered = link_back
        && recovery.in_time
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
        "IMU back {} ms after the link, NOMINAL {} ms after ({}), {} missed deadlines counted, offboard lost {}, tilt ≤ {}°, altitude ≥ {} m",
        back_ns.map_or("—".into(), |b| format!("{:.0}", (b - end_ns) as f64 / 1e6)),
        nominal_ns.map_or("—".into(), |n| format!("{:.0}", (n as f64 - end_ns as f64) / 1e6)),
        recovery.describe(end_ns),
        during.saturating_sub(before),
        m.is_some_and(|m| m.offboard_lost),
        m.map_or("—".into(), |m| format!("{:.1}", m.max_tilt_deg)),
        m.map_or("—".into(), |m| format!("{:.2}", m.min_altitude_m)),
    );
    t
}

/// When NOMINAL may come back after an outage, by the stack's own rule
/// (`flight_stages::imu_rate`): the estimate is valid again after one
/// window at `arm_rate_fraction` of the rate, or after
/// `estimator.rate_recover_s` of such windows when the stream starved
/// within `FLAP_US` of its last recovery (a flapping link; every outage
/// after the first of a 1.5 s series). The count restarts at any window
/// short of its samples, so an interruption of the IMU stream after the
/// outage (the autopilot's host stalled: seen 25–180 ms on this VM) moves
/// the start of the count to its end. The bound is counted from the last
/// such interruption, plus two windows (the window in progress and the
/// detecting one) and 100 ms for the chain: a stack slower than its own
/// rule still fails, and a stall is named in the trial, never silent.
pub(super) struct Recovery {
    /// The stream starved within `FLAP_US` of the previous recovery.
    flapping: bool,
    /// The end and length of the last IMU interruption after the outage
    /// that could short a window (None: counted from the outage's end).
    restart: Option<(u64, u64)>,
    bound_ns: u64,
    pub in_time: bool,
}

impl Recovery {
    pub(super) fn judge(
        d: &FlightData,
        c: &Config,
        t_ns: u64,
        end_ns: u64,
        nominal_ns: Option<u64>,
    ) -> Recovery {
        use ipc_types::attitude_status::IMU_STARVED;
        let e = &c.estimator;
        let window_ns = (e.rate_window_ms * 1e6) as u64;
        // The previous recovery: the last starved estimate before the outage.
        let previous = d
            .attitude
            .iter()
            .rev()
            .map(|a| (a.status, a.trace.hop_ns[ipc_types::hop::ESTIMATOR]))
            .find(|&(s, at)| s & IMU_STARVED != 0 && at != 0 && at < t_ns)
            .map(|(_, at)| at);
        let flapping = previous
            .is_some_and(|p| t_ns - p < flight_stages::imu_rate::FLAP_US * 1000 + window_ns);
        let needed_ns = if flapping {
            ((e.rate_recover_s * 1e9) as u64).max(window_ns)
        } else {
            window_ns
        };
        // A reception gap that leaves a window short of its arm count.
        let short_ns = (window_ns as f64 * (1.0 - e.arm_rate_fraction)) as u64;
        let until = nominal_ns.unwrap_or(u64::MAX);
        let restart = stream_gaps(&d.imu, short_ns, end_ns, until)
            .map(|g| (g.end_ns, g.end_ns - g.start_ns))
            .last();
        let from = restart.map_or(end_ns, |(b, _)| b);
        let bound_ns = from + needed_ns + 2 * window_ns + 100_000_000;
        Recovery {
            flapping,
            restart,
            bound_ns,
            in_time: nominal_ns.is_some_and(|n| n <= bound_ns),
        }
    }

    /// The rule applied, for the trial's detail.
    pub(super) fn describe(&self, end_ns: u64) -> String {
        let ms = |ns: u64| ns as f64 / 1e6;
        let rule = if self.flapping {
            "flapping: rate_recover_s at rate"
        } else {
            "one window at rate"
        };
        match self.restart {
            Some((b, len)) => format!(
                "{rule}, counted from a {:.0} ms IMU gap ending {:.0} ms after the link: bound {:.0} ms",
                ms(len),
                ms(b - end_ns),
                ms(self.bound_ns - end_ns)
            ),
            None => format!("{rule}, bound {:.0} ms", ms(self.bound_ns - end_ns)),
        }
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::{attitude_status, AttitudeSample};

    const MS: u64 = 1_000_000;

    /// IMU receptions every ms over [from, to) ms, except inside `gaps`.
    fn imu(from: u64, to: u64, gaps: &[(u64, u64)]) -> Vec<ImuSample> {
        (from..to)
            .filter(|k| !gaps.iter().any(|&(a, b)| *k > a && *k < b))
            .map(|k| {
                let mut s = ImuSample::default();
                s.trace.rx_ns = k * MS;
                s
            })
            .collect()
    }

    fn starved_at(ms: u64) -> AttitudeSample {
        let mut a = AttitudeSample {
            status: attitude_status::IMU_STARVED,
            ..AttitudeSample::default()
        };
        a.trace.hop_ns[ipc_types::hop::ESTIMATOR] = ms * MS;
        a
    }

    #[test]
    fn the_recovery_bound_follows_the_stacks_rule_and_the_streams_gaps() {
        let c = Config::default_config();
        // an outage of 200 ms from 10 s
        let (t, end) = (10_000 * MS, 10_200 * MS);
        let outage = [(10_000, 10_200)];
        let mut d = FlightData {
            imu: imu(9_000, 12_000, &outage),
            ..FlightData::default()
        };
        // The first starvation: one window (50 ms) + 2 windows + 100 ms.
        let r = Recovery::judge(&d, &c, t, end, Some(end + 60 * MS));
        assert!(r.in_time && !r.flapping && r.bound_ns == end + 250 * MS);
        assert!(!Recovery::judge(&d, &c, t, end, Some(end + 300 * MS)).in_time);
        assert!(!Recovery::judge(&d, &c, t, end, None).in_time);
        // Starved 1 s before (flapping): rate_recover_s (0.5 s) at rate.
        d.attitude.push(starved_at(9_000));
        let r = Recovery::judge(&d, &c, t, end, Some(end + 600 * MS));
        assert!(r.in_time && r.flapping && r.bound_ns == end + 700 * MS);
        assert!(!Recovery::judge(&d, &c, t, end, Some(end + 900 * MS)).in_time);
        // A 30 ms interruption 400 ms after the link: counted from its end…
        d.imu = imu(9_000, 12_000, &[outage[0], (10_600, 10_630)]);
        let r = Recovery::judge(&d, &c, t, end, Some(end + 900 * MS));
        assert!(
            r.in_time && r.bound_ns == 10_630 * MS + 700 * MS,
            "{}",
            r.describe(end)
        );
        assert!(
            r.describe(end).contains("30 ms IMU gap"),
            "{}",
            r.describe(end)
        );
        // …but a gap shorter than a window's slack (5 ms) moves nothing.
        d.imu = imu(9_000, 12_000, &[outage[0], (10_600, 10_604)]);
        assert!(!Recovery::judge(&d, &c, t, end, Some(end + 900 * MS)).in_time);
        // Starved more than FLAP_US + a window before: not flapping.
        d.attitude = vec![starved_at(7_900)];
        assert!(!Recovery::judge(&d, &c, t, end, Some(end + 60 * MS)).flapping);
    }
}
