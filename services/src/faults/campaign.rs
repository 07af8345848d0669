//! The campaign's flights. Each returns a [`Report`] of its trials plus the
//! flight-wide checks (every command sent and every pulse applied inside
//! [PWM_min, PWM_max], no panic in any log):
//!
//! - [`kill_flight`] (real time): kill -9 of ingest, estimator, controller
//!   and actuator in a shuffled order, each at a random phase of the 1 kHz
//!   cycle, the flight steady again between kills; then the actuator killed
//!   and not restarted, so the autopilot's offboard-loss failsafe lands.
//! - [`link_flight`] (real time): 200 ms link outages, corrupted, truncated
//!   and random bytes, then a 2 s outage (the autopilot lands).
//! - [`starve_flight`] (real time): the IMU stream collapses to a burst a
//!   second while RC keeps coming; the actuator fails safe, stays there
//!   through the stray bursts, disarms and waits for a new arm.
//! - [`sensor_flight`] (lockstep, deterministic): NaN, spikes, a frozen gyro
//!   and dropouts of each sensor from the simulated Pixhawk.
//! - [`mag_flights`] (lockstep): a magnetometer disturbance against the
//!   same flight without it: roll and pitch do not move ((4.5)).
//! - [`disk_full_flight`] (lockstep): the truth log on /dev/full.
//!
//! Real-time flights keep the configured placement (SCHED_FIFO, pinned), as
//! a deployment would; a [`StallDetector`] runs beside them.

use std::path::PathBuf;
use std::time::Duration;

use ipc_types::{attitude_status, imu_valid, safe_state, truth_flags, AttitudeSample, ImuSample};
use rand::rngs::StdRng;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};

use super::analysis::{
    self, failsafe, first_sent_after, kill_trial, motion, out_of_range, KillInput, RecoveryLimits,
    Report, Trial,
};
use super::flight::{Flight, FlightData, FlightError, FlightRecord, FlightSpec};
use super::stall::{overlapping, StallDetector};
use crate::config::Config;
use crate::math::Quat;
use crate::process::sim::SimControl;
use crate::process::supervisor::{EventKind, Role};
use crate::runtime::monotonic_ns;
use crate::sim::{Fault, FaultKind, SensorKind};

/// What to run.
#[derive(Debug, Clone)]
pub struct Options {
    /// The quadctl executable (children run `quadctl process <role>`).
    pub exe: PathBuf,
    /// Run folders go below this.
    pub dir: PathBuf,
    /// The configuration the flights start from.
    pub base: Config,
    pub seed: u64,
    /// kill -9 trials per pipeline process.
    pub kill_trials: usize,
    /// 200 ms link outages.
    pub outage_trials: usize,
    /// Progress lines on stderr.
    pub progress: bool,
}

impl Options {
    /// The integration tests' size: 20 kills per process (the issue's
    /// minimum), 3 short outages.
    pub fn ci(exe: PathBuf, dir: PathBuf) -> Self {
        Self {
            exe,
            dir,
            base: Config::default_config(),
            seed: 6,
            kill_trials: 20,
            outage_trials: 3,
            progress: false,
        }
    }

    fn say(&self, msg: &str) {
        if self.progress {
            crate::progress::line(&format!("[faults] {msg}"));
        }
    }
}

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

fn spec(o: &Options, name: &str, config: Config, lockstep: bool, record_imu: bool) -> FlightSpec {
    FlightSpec {
        exe: o.exe.clone(),
        dir: o.dir.join(name),
        config,
        lockstep,
        truth_log: None,
        record_imu,
    }
}

fn hovering(f: &Flight) -> bool {
    f.truth().is_some_and(|t| {
        -t.position_m[2] > 1.0
            && analysis::tilt_deg(&t.q) < 5.0
            && t.flags & truth_flags::OFFBOARD_LOST == 0
    })
}

/// Every pipeline process up, NOMINAL commands for 300 ms, hovering level.
fn steady(f: &Flight) -> bool {
    Role::PIPELINE.iter().all(|r| f.running(*r)) && f.nominal_for(300_000_000) && hovering(f)
}

fn takeoff(f: &mut Flight) -> Result<(), FlightError> {
    if f.pump_until(Duration::from_secs(45), |f| {
        hovering(f) && f.truth().is_some_and(|t| t.velocity_m_s[2].abs() < 0.2)
    }) && f.pump_until(Duration::from_secs(10), steady)
    {
        Ok(())
    } else {
        Err(FlightError::Start(format!(
            "the vehicle did not take off and hover (see {})",
            f.dir().display()
        )))
    }
}

/// Busy-waits the last half millisecond for a precise injection time.
fn spin_until(t_ns: u64) {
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
fn next_at_phase(f: &Flight, phase_ns: u64, period_ns: u64) -> u64 {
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

/// The flight-wide checks: commands sent and pulses applied in range, panics.
pub fn flight_checks(rec: &FlightRecord, c: &Config) -> Report {
    let lo = c.pwm.disarmed_us.min(c.pwm.min_us);
    let hi = c.pwm.max_us;
    let mut r = Report {
        commands_checked: rec.data.actuator.len() as u64,
        commands_out_of_range: out_of_range(&rec.data.actuator, 0, u64::MAX, lo, hi),
        panics: rec.panics.clone(),
        ..Report::default()
    };
    match &rec.applied {
        Some(a) => {
            r.applied_rows_checked = a.rows as u64;
            r.applied_out_of_range = a.out_of_range as u64;
        }
        None => r
            .notes
            .push(format!("{}: no readable truth.csv", rec.dir.display())),
    }
    for e in &rec.events {
        if let EventKind::Exited {
            code: Some(101), ..
        } = e.what
        {
            r.panics
                .push(format!("{} exited with code 101 (panic)", e.role.name()));
        }
    }
    r
}

fn end_of(data: &FlightData) -> u64 {
    data.truth.last().map_or(u64::MAX, |t| t.publish_ns)
}

// ------------------------------------------------------------------ kills

/// kill -9 of each pipeline process `o.kill_trials` times, then one
/// actuator kill without restart (the autopilot's failsafe).
pub fn kill_flight(o: &Options, det: &StallDetector) -> Result<Report, FlightError> {
    let c = flight_config(&o.base, "kill", false, 3600.0);
    let period_ns = (1e9 / c.pipeline.imu_rate_hz) as u64;
    let mut f = Flight::start(&spec(o, "kill", c.clone(), false, false))?;
    takeoff(&mut f)?;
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
        let ready = f.pump_until(Duration::from_secs(6), steady);
        if let Some(k) = kills.last_mut() {
            k.ready_again_ns = ready.then(monotonic_ns);
        }
        if f.sim_finished() {
            break;
        }
        // Independent failures: the supervisor's backoff has started over
        // (a process killed again within a second is a crash loop).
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
        let up_at = up_since + 1_100_000_000;
        if monotonic_ns() < up_at {
            f.pump(Duration::from_nanos(up_at - monotonic_ns()));
            f.pump_until(Duration::from_secs(6), steady);
        }
        let phase = rng.random_range(0..period_ns);
        spin_until(next_at_phase(&f, phase, period_ns));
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
        });
        if o.progress && (i + 1) % 10 == 0 {
            o.say(&format!("  {} / {} kills", i + 1, plan.len()));
        }
        f.pump(Duration::from_millis(100));
    }
    let ready = f.pump_until(Duration::from_secs(6), steady);
    if let Some(k) = kills.last_mut() {
        k.ready_again_ns = ready.then(monotonic_ns);
    }
    // The actuator dies and stays down: the autopilot must take over.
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

/// The actuator killed and not restarted: the autopilot's offboard-loss
/// failsafe (COM_OF_LOSS_T, then COM_OBL_RC_ACT = land) must take over.
fn actuator_loss_trial(
    kill_ns: u64,
    rec: &FlightRecord,
    c: &Config,
    stalls: &[super::stall::Stall],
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
    t.time_to_safe_ms = safe_ns.map(|s| (s - kill_ns) as f64 / 1e6);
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
                && m.max_tilt_deg <= 20.0
                && m.touchdown_speed_m_s.is_some_and(|v| v.abs() <= 1.5)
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
        "offboard lost after {} ms (STATUSTEXT {}), touchdown {} m/s, max tilt {} °, regained on the ground {}",
        t.time_to_safe_ms.map_or("—".into(), |x| format!("{x:.1}")),
        if said { "sent" } else { "missing" },
        m.and_then(|m| m.touchdown_speed_m_s)
            .map_or("—".into(), |v| format!("{v:.2}")),
        m.map_or("?".into(), |m| format!("{:.1}", m.max_tilt_deg)),
        regained.is_some()
    );
    t
}

// ------------------------------------------------------------------- link

fn parser_counts(f: &Flight) -> [u64; 3] {
    let s = f.status(Role::Ingest).unwrap_or_default();
    let g = |k: &str| s["parser"][k].as_u64().unwrap_or(0);
    [
        g("crc_errors") + g("discarded_bytes") + g("unknown_ids") + g("decode_errors"),
        g("sequence_gaps"),
        g("frames"),
    ]
}

/// Samples in `imu` whose valid fields are not finite or out of the
/// estimator's limits, or whose time does not advance: must be none.
pub fn bogus_imu(imu: &[ImuSample], c: &Config) -> u64 {
    let e = &c.estimator;
    let ok = |v: &[f64; 3], limit: f64| v.iter().all(|x| x.is_finite() && x.abs() <= limit);
    let mut bad = 0;
    let mut last_t: Option<u64> = None;
    for s in imu {
        let mut good = last_t.is_none_or(|l| s.trace.sensor_time_us > l);
        good &= s.valid & imu_valid::GYRO == 0 || ok(&s.gyro_rad_s, e.gyro_limit_rad_s);
        good &= s.valid & imu_valid::ACCEL == 0 || ok(&s.accel_m_s2, e.accel_limit_m_s2);
        good &= s.valid & imu_valid::MAG == 0 || ok(&s.mag_gauss, e.mag_limit_gauss);
        // Fields marked invalid must not carry NaN either (a reader that
        // ignores the bits must not be poisoned).
        good &= s
            .gyro_rad_s
            .iter()
            .chain(&s.accel_m_s2)
            .chain(&s.mag_gauss)
            .all(|x| x.is_finite());
        bad += (!good) as u64;
        last_t = Some(last_t.map_or(s.trace.sensor_time_us, |l| l.max(s.trace.sensor_time_us)));
    }
    bad
}

/// Attitude samples with a non-finite quaternion, rate or bias.
pub fn non_finite_attitude(att: &[AttitudeSample]) -> u64 {
    att.iter()
        .filter(|a| {
            !a.q.iter()
                .chain(&a.rate_rad_s)
                .chain(&a.gyro_bias_rad_s)
                .chain(&a.euler_rad)
                .all(|x| x.is_finite())
        })
        .count() as u64
}

/// Truth steps sent in [from, to] (by publish time) whose IMU sample never
/// reached the pipeline.
fn imu_lost(data: &FlightData, from_ns: u64, to_ns: u64) -> u64 {
    let got: std::collections::HashSet<u64> =
        data.imu.iter().map(|s| s.trace.sensor_time_us).collect();
    data.truth
        .iter()
        .filter(|t| t.publish_ns >= from_ns && t.publish_ns <= to_ns)
        .filter(|t| !got.contains(&t.sim_time_us))
        .count() as u64
}

struct LinkEvent {
    kind: LinkKind,
    t_ns: u64,
    before: [u64; 3],
    after: [u64; 3],
}

enum LinkKind {
    Outage { ms: f64 },
    Corrupt { name: &'static str, ms: f64 },
}

/// 200 ms outages, corruption, truncation, random bytes, then a 2 s outage.
pub fn link_flight(o: &Options, det: &StallDetector) -> Result<Report, FlightError> {
    let c = flight_config(&o.base, "link", false, 3600.0);
    let mut f = Flight::start(&spec(o, "link", c.clone(), false, true))?;
    takeoff(&mut f)?;
    o.say(&format!("link faults, flying from {}", f.dir().display()));
    let mut events: Vec<LinkEvent> = vec![];
    let mut inject = |f: &mut Flight, kind: LinkKind, cmd: SimControl, wait: Duration| {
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
        Ok::<(), FlightError>(())
    };
    for _ in 0..o.outage_trials {
        inject(
            &mut f,
            LinkKind::Outage { ms: 200.0 },
            SimControl::LinkOutage { duration_ms: 200.0 },
            Duration::from_millis(1500),
        )?;
    }
    // The status file is rewritten once a second: wait it out after each.
    let status_wait = Duration::from_millis(2400);
    inject(
        &mut f,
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
        &mut f,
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
        &mut f,
        LinkKind::Corrupt {
            name: "link: 4 KiB random bytes",
            ms: 10.0,
        },
        SimControl::Garbage { bytes: 4096 },
        status_wait,
    )?;
    // 2 s: longer than COM_OF_LOSS_T, the autopilot lands; the link comes back.
    inject(
        &mut f,
        LinkKind::Outage { ms: 2000.0 },
        SimControl::LinkOutage {
            duration_ms: 2000.0,
        },
        Duration::from_millis(2100),
    )?;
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
            LinkKind::Outage { ms } => outage_trial(e, ms, window_end, &rec, &c, &stalls),
            LinkKind::Corrupt { name, ms } => corrupt_trial(e, name, ms, window_end, &rec, &c),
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

/// The IMU stream starved to 25-sample bursts once a second, RC fine
/// (seen on a UDP link whose stream followed another socket: the stack
/// armed on stray samples and flipped). The actuator must enter its
/// failsafe within `input_deadline_ms` and ramp down within
/// `input_deadline_ms + hold_ms`, never return to NOMINAL during the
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
    t.stall_ms = overlapping(stalls.as_slice(), t_ns.saturating_sub(2_000_000), end_ns)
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
    let ramp_in_time =
        ramp_ms.is_some_and(|m| m <= a.input_deadline_ms + a.hold_ms + analysis::TARGET_MARGIN_MS);
    t.detected = safe_ns.is_some();
    t.recovered =
        ramp_in_time && nominal_after_safe == 0 && disarmed_ns.is_some_and(|x| x <= end_ns);
    t.reported = d.attitude.iter().any(|x| {
        x.status & attitude_status::IMU_STARVED != 0
            && (t_ns..=end_ns).contains(&x.trace.hop_ns[ipc_types::hop::ESTIMATOR])
    });
    t.lost = imu_lost(d, t_ns, end_ns);
    t.detail = format!(
        "HOLD after {}, RAMP_DOWN after {} ms (bound {:.0}), DISARMED after {} ms, {nominal_after_safe} armed NOMINAL commands after the failsafe",
        t.time_to_safe_ms.map_or("—".into(), |m| format!("{m:.1} ms")),
        ramp_ms.map_or("—".into(), |m| format!("{m:.0}")),
        a.input_deadline_ms + a.hold_ms,
        disarmed_ns.map_or("—".into(), |x| format!("{:.0}", (x - t_ns) as f64 / 1e6)),
    );
    report.trials.push(t);
    report.stalls = stalls;
    report.stall_detector = det.running();
    Ok(report)
}

fn outage_trial(
    e: &LinkEvent,
    ms: f64,
    window_end: u64,
    rec: &FlightRecord,
    c: &Config,
    stalls: &[super::stall::Stall],
) -> Trial {
    let d = &rec.data;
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

fn corrupt_trial(
    e: &LinkEvent,
    name: &str,
    ms: f64,
    window_end: u64,
    rec: &FlightRecord,
    c: &Config,
) -> Trial {
    let d = &rec.data;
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

// ---------------------------------------------------------------- sensors

/// What a sensor fault should do to the samples in its window.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Expect {
    /// Every sample of the window rejected.
    All,
    /// Some samples rejected (random spikes), none let through (the
    /// estimate stays within bounds).
    Some,
    /// The first `STUCK_SAMPLES` accepted, then every one rejected.
    AfterStuck,
}

struct SensorCase {
    name: &'static str,
    start_s: f64,
    duration_s: f64,
    effect: FaultKind,
    sensor: SensorKind,
    expect: Expect,
}

fn sensor_cases() -> Vec<SensorCase> {
    use FaultKind::*;
    use SensorKind::*;
    let mut v = vec![];
    let mut t = 8.0;
    let mut add = |name, dur: f64, effect, sensor, expect| {
        v.push(SensorCase {
            name,
            start_s: t,
            duration_s: dur,
            effect,
            sensor,
            expect,
        });
        t += dur + 0.6;
    };
    add(
        "IMU: gyro NaN",
        0.2,
        Nan { sensor: Gyro },
        Gyro,
        Expect::All,
    );
    add(
        "IMU: accel NaN",
        0.3,
        Nan { sensor: Accel },
        Accel,
        Expect::All,
    );
    add("IMU: mag NaN", 0.3, Nan { sensor: Mag }, Mag, Expect::All);
    let spikes = |sensor, magnitude| Spikes {
        sensor,
        magnitude,
        probability: 0.05,
    };
    add(
        "IMU: gyro spikes 100 rad/s",
        0.5,
        spikes(Gyro, 100.0),
        Gyro,
        Expect::Some,
    );
    add(
        "IMU: accel spikes 500 m/s²",
        0.5,
        spikes(Accel, 500.0),
        Accel,
        Expect::Some,
    );
    add(
        "IMU: mag spikes 50 G",
        0.5,
        Spikes {
            sensor: Mag,
            magnitude: 50.0,
            // 100 Hz: enough spikes in half a second
            probability: 0.3,
        },
        Mag,
        Expect::Some,
    );
    add(
        "IMU: gyro frozen",
        0.3,
        Frozen { sensor: Gyro },
        Gyro,
        Expect::AfterStuck,
    );
    add(
        "IMU: gyro dropout",
        0.05,
        Dropout { sensor: Gyro },
        Gyro,
        Expect::All,
    );
    add(
        "IMU: accel dropout",
        0.3,
        Dropout { sensor: Accel },
        Accel,
        Expect::All,
    );
    add(
        "IMU: mag dropout",
        0.5,
        Dropout { sensor: Mag },
        Mag,
        Expect::All,
    );
    v
}

/// The bit a valid new reading of the sensor sets (the magnetometer's held
/// value between its 100 Hz readings carries MAG without MAG_FRESH).
fn valid_bit(s: SensorKind) -> u32 {
    match s {
        SensorKind::Gyro => imu_valid::GYRO,
        SensorKind::Accel => imu_valid::ACCEL,
        SensorKind::Mag => imu_valid::MAG_FRESH,
    }
}

/// The estimator's flag for a sample without this sensor.
fn unused_flag(s: SensorKind) -> u32 {
    match s {
        SensorKind::Gyro => attitude_status::INPUT_REJECTED,
        SensorKind::Accel => attitude_status::ACCEL_UNUSED,
        SensorKind::Mag => attitude_status::MAG_UNUSED,
    }
}

/// Estimation error against the truth per sensor time, degrees.
fn estimator_errors_deg(d: &FlightData) -> std::collections::HashMap<u64, f64> {
    let truth: std::collections::HashMap<u64, [f64; 4]> =
        d.truth.iter().map(|t| (t.sim_time_us, t.q)).collect();
    d.attitude
        .iter()
        .filter_map(|a| {
            let q = truth.get(&a.trace.sensor_time_us)?;
            let e = Quat::from_array(a.q)
                .inverse()
                .mul(&Quat::from_array(*q))
                .angle()
                .to_degrees();
            Some((a.trace.sensor_time_us, e))
        })
        .collect()
}

/// NaN, spikes, a frozen gyro and dropouts from the simulated Pixhawk, in
/// lockstep: each rejected by ingest (the sensor's valid bit cleared) or
/// the estimator, flagged in its output, counted, and the estimate stays
/// finite and within 5° of the truth.
pub fn sensor_flight(o: &Options) -> Result<Report, FlightError> {
    let cases = sensor_cases();
    let last = cases.last().map_or(10.0, |c| c.start_s + c.duration_s);
    let mut c = flight_config(&o.base, "sensors", true, last + 1.0);
    c.sim.faults = cases
        .iter()
        .map(|k| Fault {
            start_s: k.start_s,
            duration_s: k.duration_s,
            effect: k.effect,
        })
        .collect();
    let mut f = Flight::start(&spec(o, "sensors", c.clone(), true, true))?;
    o.say(&format!(
        "sensor faults (lockstep) in {}",
        f.dir().display()
    ));
    f.pump_until(Duration::from_secs(120), |_| false);
    let rec = f.finish();
    let mut report = flight_checks(&rec, &c);
    let d = &rec.data;
    let base_us = rec
        .status(Role::Sim)
        .and_then(|s| s["clock_base_us"].as_u64())
        .unwrap_or(1_000_000);
    let errors = estimator_errors_deg(d);
    let nonfinite = non_finite_attitude(&d.attitude);
    let bogus = bogus_imu(&d.imu, &c);
    let ingest = rec.status(Role::Ingest).unwrap_or_default();
    let estimator = rec.status(Role::Estimator).unwrap_or_default();
    let count = |s: &serde_json::Value, k: &str| s["counters"][k].as_u64().unwrap_or(0);
    // What the counters must cover, summed over the windows of each kind.
    let mut need = std::collections::HashMap::<&str, u64>::new();
    let period_ms = 1e3 / c.pipeline.imu_rate_hz;
    let mag_period_ms = 1e3 / c.sim.mag.rate_hz;
    let held_ms = c.observer.mag_max_age_s * 1e3;
    let stuck = crate::stages::ingest::STUCK_SAMPLES as usize;
    for k in &cases {
        let from = base_us + (k.start_s * 1e6).round() as u64;
        let to = base_us + ((k.start_s + k.duration_s) * 1e6).round() as u64;
        let mut t = Trial::new(k.name, 0);
        let in_window = |a: u64, b: u64| -> Vec<&ImuSample> {
            d.imu
                .iter()
                .filter(|s| (a..b).contains(&s.trace.sensor_time_us))
                .collect()
        };
        let samples = in_window(from, to);
        let bit = valid_bit(k.sensor);
        let n = samples.len();
        let with_bit = samples.iter().filter(|s| s.valid & bit != 0).count();
        let rejected: Vec<u64> = samples
            .iter()
            .filter(|s| s.valid & bit == 0)
            .map(|s| s.trace.sensor_time_us)
            .collect();
        let flag = unused_flag(k.sensor);
        let att_in: Vec<&AttitudeSample> = d
            .attitude
            .iter()
            .filter(|a| (from..to).contains(&a.trace.sensor_time_us))
            .collect();
        let is_mag = k.sensor == SensorKind::Mag;
        // Mag samples are fresh at 100 Hz only (the others carry the held
        // value without MAG_FRESH): the check is that none in the window is
        // fresh, where the same span before it had some.
        let baseline = in_window(from.saturating_sub(to - from), from)
            .iter()
            .filter(|s| s.valid & bit != 0)
            .count();
        match (k.expect, is_mag) {
            (Expect::All, false) => {
                t.detected = n > 0 && with_bit == 0;
                t.lost = rejected.len() as u64;
                t.time_to_safe_ms = rejected.first().map(|r| (r - from) as f64 / 1e3);
                t.deadline_ms = Some(period_ms);
            }
            (Expect::All, true) => {
                t.detected = with_bit == 0 && baseline > 0;
                t.lost = (k.duration_s * c.sim.mag.rate_hz).round() as u64;
            }
            (Expect::Some, _) => {
                t.detected = !is_mag && !rejected.is_empty();
                t.lost = if is_mag { 0 } else { rejected.len() as u64 };
            }
            (Expect::AfterStuck, _) => {
                t.detected = n > stuck && rejected.len() + stuck + 1 >= n;
                t.lost = rejected.len() as u64;
                t.time_to_safe_ms = rejected.first().map(|r| (r - from) as f64 / 1e3);
                t.deadline_ms = Some(stuck as f64 * period_ms);
            }
        }
        // Reported in the estimator's output: every affected sample flagged
        // (mag: after the held field's age).
        let rejected_set: std::collections::HashSet<u64> = rejected.iter().copied().collect();
        let flagged = if is_mag {
            att_in.iter().filter(|a| a.status & flag != 0).count() as u64
        } else {
            att_in
                .iter()
                .filter(|a| rejected_set.contains(&a.trace.sensor_time_us))
                .filter(|a| a.status & flag != 0)
                .count() as u64
        };
        t.reported = match (k.expect, is_mag) {
            (Expect::Some, true) => true,
            (_, true) => {
                flagged as f64 + (held_ms + mag_period_ms) / period_ms + 1.0 >= att_in.len() as f64
            }
            _ => flagged == t.lost,
        };
        let err_in = |a: u64, b: u64| {
            errors
                .iter()
                .filter(|(s, _)| (a..b).contains(*s))
                .map(|(_, e)| *e)
                .fold(0.0, f64::max)
        };
        let during = err_in(from, to + 500_000);
        let after = err_in(to + 500_000, to + 600_000);
        let back = in_window(to + 20_000, to + 150_000)
            .iter()
            .any(|s| s.valid & bit != 0);
        t.recovered = during <= 5.0 && after <= 2.0 && back && nonfinite == 0 && bogus == 0;
        t.detail = format!(
            "{} of {n} samples without the sensor ({with_bit} valid), {flagged} flagged by the estimator, max error {during:.2}° (then {after:.2}°)",
            rejected.len()
        );
        let key = match (
            k.sensor,
            k.expect,
            matches!(k.effect, FaultKind::Dropout { .. }),
        ) {
            (_, _, true) => "dropout",
            (SensorKind::Gyro, Expect::AfterStuck, _) => "gyro_stuck",
            (SensorKind::Gyro, _, _) => "gyro_invalid",
            (SensorKind::Accel, _, _) => "accel_invalid",
            (SensorKind::Mag, Expect::Some, _) => "mag_spikes",
            (SensorKind::Mag, _, _) => "mag_invalid",
        };
        *need.entry(key).or_default() += t.lost;
        report.trials.push(t);
    }
    // Mag spikes: the counter has more than the NaN window can explain.
    let mag_nan = need.get("mag_invalid").copied().unwrap_or(0);
    if let Some(t) = report
        .trials
        .iter_mut()
        .find(|t| t.fault.starts_with("IMU: mag spikes"))
    {
        let spikes = count(&ingest, "mag_invalid").saturating_sub(mag_nan + 1);
        t.detected = spikes > 0;
        t.lost = spikes;
        t.detail = format!("{spikes} spikes rejected by ingest; {}", t.detail);
    }
    need.remove("mag_spikes");
    // The counters of ingest and the estimator cover every rejection.
    let mut short = vec![];
    for (key, n) in &need {
        let have = match *key {
            "dropout" => continue,
            k => count(&ingest, k),
        };
        if have < *n {
            short.push(format!("ingest {key} = {have} < {n} rejected"));
        }
    }
    let gyro_rejected =
        need.get("gyro_invalid").unwrap_or(&0) + need.get("gyro_stuck").unwrap_or(&0);
    if count(&estimator, "rejected") < gyro_rejected {
        short.push(format!(
            "estimator rejected = {} < {gyro_rejected}",
            count(&estimator, "rejected")
        ));
    }
    if !short.is_empty() {
        for t in &mut report.trials {
            t.reported = false;
        }
        report
            .notes
            .push(format!("counters short: {}", short.join(", ")));
    }
    report.notes.push(format!(
        "sensor flight: ingest gyro_invalid {}, accel_invalid {}, mag_invalid {}, gyro_stuck {}; estimator rejected {}; {nonfinite} non-finite attitudes, {bogus} bogus IMU samples",
        count(&ingest, "gyro_invalid"),
        count(&ingest, "accel_invalid"),
        count(&ingest, "mag_invalid"),
        count(&ingest, "gyro_stuck"),
        count(&estimator, "rejected"),
    ));
    Ok(report)
}

// -------------------------------------------------------------------- mag

/// The estimator's roll/pitch and yaw errors of two lockstep flights, one
/// with a magnetometer disturbance: by (4.5) the magnetometer's correction
/// acts only about û_B, so the disturbance moves yaw but not roll or pitch.
pub fn mag_flights(o: &Options) -> Result<Report, FlightError> {
    let (start_s, dur_s) = (8.0, 3.0);
    let field = [0.0, 0.1, 0.0];
    let fly = |name: &str, disturbed: bool| -> Result<FlightRecord, FlightError> {
        let mut c = flight_config(&o.base, name, true, start_s + dur_s + 0.5);
        if disturbed {
            c.sim.faults = vec![Fault {
                start_s,
                duration_s: dur_s,
                effect: FaultKind::MagDisturbance { field_gauss: field },
            }];
        }
        let mut f = Flight::start(&spec(o, name, c, true, false))?;
        f.pump_until(Duration::from_secs(120), |_| false);
        Ok(f.finish())
    };
    o.say("magnetometer disturbance: two lockstep flights");
    let clean = fly("mag-clean", false)?;
    let dist = fly("mag-disturbed", true)?;
    let c = flight_config(&o.base, "mag", true, 1.0);
    let mut report = flight_checks(&clean, &c);
    report.merge(flight_checks(&dist, &c));
    let base_us = dist
        .status(Role::Sim)
        .and_then(|s| s["clock_base_us"].as_u64())
        .unwrap_or(1_000_000);
    let from = base_us + (start_s * 1e6) as u64;
    let to = base_us + ((start_s + dur_s) * 1e6) as u64;
    // est − truth per axis at each sensor time
    let errs = |r: &FlightRecord| -> std::collections::HashMap<u64, [f64; 3]> {
        let truth: std::collections::HashMap<u64, [f64; 3]> = r
            .data
            .truth
            .iter()
            .map(|t| (t.sim_time_us, t.euler_rad))
            .collect();
        r.data
            .attitude
            .iter()
            .filter(|a| (from..to).contains(&a.trace.sensor_time_us))
            .filter_map(|a| {
                let t = truth.get(&a.trace.sensor_time_us)?;
                Some((
                    a.trace.sensor_time_us,
                    [0, 1, 2].map(|i| crate::math::wrap_pi(a.euler_rad[i] - t[i]).to_degrees()),
                ))
            })
            .collect()
    };
    let (ec, ed) = (errs(&clean), errs(&dist));
    let mut max_d = [0.0f64; 3];
    let mut n = 0;
    for (t, e) in &ed {
        if let Some(c0) = ec.get(t) {
            n += 1;
            for i in 0..3 {
                max_d[i] = max_d[i].max((e[i] - c0[i]).abs());
            }
        }
    }
    let mut t = Trial::new(
        format!("mag disturbance {:.1} G (roll/pitch decoupled)", field[1]),
        0,
    );
    // Detected: the disturbance reached the estimator (yaw moved).
    t.detected = n > 1000 && max_d[2] > 2.0;
    t.recovered = n > 1000 && max_d[0] <= 0.5 && max_d[1] <= 0.5;
    t.detail = format!(
        "{n} samples compared: estimation error changed by roll {:.3}°, pitch {:.3}°, yaw {:.2}°",
        max_d[0], max_d[1], max_d[2]
    );
    report.trials.push(t);
    Ok(report)
}

// -------------------------------------------------------------- disk full

/// The truth log on a full disk (/dev/full): the flight goes on and the sim
/// reports every row it could not write.
pub fn disk_full_flight(o: &Options, full: &std::path::Path) -> Result<Report, FlightError> {
    let c = flight_config(&o.base, "disk", true, 9.0);
    let mut s = spec(o, "disk-full", c.clone(), true, false);
    s.truth_log = Some(full.to_path_buf());
    let mut f = Flight::start(&s)?;
    o.say(&format!("truth log on {}", full.display()));
    let t0 = monotonic_ns();
    f.pump_until(Duration::from_secs(120), |_| false);
    let rec = f.finish();
    let mut report = flight_checks(&rec, &c);
    report.notes.retain(|n| !n.contains("truth.csv"));
    let sim = rec.status(Role::Sim).unwrap_or_default();
    let steps = sim["steps"].as_u64().unwrap_or(0);
    let lost = sim["truth_log_lost_rows"].as_u64().unwrap_or(0);
    let commands = sim["commands_received"].as_u64().unwrap_or(0);
    let said = std::fs::read_to_string(rec.dir.join("sim.log"))
        .is_ok_and(|l| l.contains("truth log write failed"));
    let mut t = Trial::new(format!("log disk full ({})", full.display()), t0);
    t.lost_unit = "rows";
    t.detected = said && lost > 0;
    // Every row was lost (nothing can be written): all must be counted.
    t.lost = steps;
    t.reported = lost >= steps;
    let expected_steps = (c.sim.script.end_s * c.pipeline.imu_rate_hz) as u64;
    t.recovered = steps + 2 >= expected_steps && commands + 10 >= steps;
    t.detail = format!(
        "{steps} steps flown, {commands} commands received, {lost} truth rows reported lost, log message {}",
        if said { "written" } else { "missing" }
    );
    report.trials.push(t);
    Ok(report)
}

/// The parts of the campaign.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Part {
    /// kill -9 of each pipeline process; the actuator down for good
    Kill,
    /// link outages, corrupted, truncated and random bytes
    Link,
    /// the IMU stream starved to bursts, RC fine
    Starve,
    /// NaN, spikes, frozen, dropout from the simulated IMU
    Sensors,
    /// crafted HIGHRES_IMU frames on a pty
    Crafted,
    /// magnetometer disturbance against a clean flight
    Mag,
    /// truth log on /dev/full
    Disk,
    /// config, layout and version refusals
    Refusals,
    /// stale shared memory of a killed run
    Stale,
}

impl Part {
    pub const ALL: [Part; 9] = [
        Part::Kill,
        Part::Link,
        Part::Starve,
        Part::Sensors,
        Part::Crafted,
        Part::Mag,
        Part::Disk,
        Part::Refusals,
        Part::Stale,
    ];
}

/// The campaign, or the given parts of it.
pub fn run(o: &Options, parts: &[Part]) -> Result<Report, FlightError> {
    let det = StallDetector::start(super::stall::DEFAULT_THRESHOLD_NS);
    let mut r = Report {
        stall_detector: det.running(),
        ..Report::default()
    };
    let mut bar = o
        .progress
        .then(|| crate::progress::Progress::new("faults", parts.len()));
    for p in parts {
        if let Some(b) = &mut bar {
            b.start(&format!("{p:?}").to_lowercase());
        }
        let part = match p {
            Part::Kill => kill_flight(o, &det)?,
            Part::Link => link_flight(o, &det)?,
            Part::Starve => starve_flight(o, &det)?,
            Part::Sensors => sensor_flight(o)?,
            Part::Crafted => super::crafted::run(o)?.report,
            Part::Mag => mag_flights(o)?,
            Part::Disk => disk_full_flight(o, std::path::Path::new("/dev/full"))?,
            Part::Refusals => super::checks::refusals(o)?,
            Part::Stale => super::checks::stale_shared_memory(o)?,
        };
        r.merge(part);
        if let Some(b) = &mut bar {
            b.finish_step();
        }
    }
    if let Some(b) = bar {
        b.finish();
    }
    r.stalls = det.stalls();
    if let Ok(j) = serde_json::to_string_pretty(&r) {
        let _ = std::fs::write(o.dir.join("report.json"), j);
    }
    Ok(r)
}
