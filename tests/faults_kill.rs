//! Real-time fault injection (docs/failsafe.md): kill -9 of each pipeline
//! process at random phases of the 1 kHz cycle, 20 trials each, then the
//! actuator killed for good (the autopilot's offboard-loss failsafe lands);
//! link outages of 200 ms and 2 s, corrupted, truncated and random bytes;
//! the IMU stream starved to stray bursts with RC fine; the shared memory
//! of a killed run. Each flight checks the campaign's
//! targets: every trial detected, the safe command within the deadline +
//! 5 ms (a trial overlapping a measured machine stall is reported as such),
//! every motor command inside [PWM_min, PWM_max], recovered, no panic, no
//! silent loss. A short soak (`quadctl faults --soak`) runs the random
//! faults with the flight log and the ground-station link on. The flights
//! run one at a time (they share the pipeline core).

mod common;

use std::sync::Mutex;

use common::{check, python_or_skip, quadctl, scratch};
use flight_faults::stall::{StallDetector, DEFAULT_THRESHOLD_NS};
use flight_faults::{campaign, checks, Options, Report};

static REAL_TIME: Mutex<()> = Mutex::new(());

fn trials(r: &Report, fault: &str) -> usize {
    r.trials.iter().filter(|t| t.fault == fault).count()
}

#[test]
fn kill_9_of_every_process_keeps_the_motors_bounded_and_the_flight_recovers() {
    let _one = REAL_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let o = Options::ci(quadctl(), scratch("faults-kill"));
    let det = StallDetector::start(DEFAULT_THRESHOLD_NS);
    let r = campaign::kill_flight(&o, &det).expect("kill flight");
    check(&r, "kill -9");
    for role in ["ingest", "estimator", "controller", "actuator"] {
        assert!(trials(&r, &format!("kill -9 {role}")) >= 20, "{role}");
    }
    assert_eq!(trials(&r, "kill -9 actuator, no restart"), 1);
    assert!(r.commands_checked > 10_000 && r.applied_rows_checked > 10_000);
    // every restarted estimator resumed from its predecessor's estimate
    let log = std::fs::read_to_string(o.dir.join("kill").join("estimator.log")).unwrap();
    let warm = log.matches("warm start from the estimate").count();
    assert!(
        warm >= 20,
        "{warm} warm starts in {} restarts",
        trials(&r, "kill -9 estimator")
    );
}

#[test]
fn link_outages_and_corrupted_bytes_fail_safe_and_the_link_comes_back() {
    let _one = REAL_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let o = Options::ci(quadctl(), scratch("faults-link"));
    let det = StallDetector::start(DEFAULT_THRESHOLD_NS);
    let r = campaign::link_flight(&o, &det).expect("link flight");
    check(&r, "link faults");
    assert_eq!(trials(&r, "link outage 200 ms"), o.outage_trials);
    assert_eq!(trials(&r, "link outage 2000 ms"), 1);
    let corrupt = r
        .trials
        .iter()
        .find(|t| t.fault == "link: corrupted bytes 5 %")
        .expect("corruption trial");
    assert!(
        corrupt.lost > 0,
        "frames were lost and counted: {corrupt:?}"
    );
}

/// Also the trials' pilot: it arms 0.5 s after the start, while the
/// estimator is still converging (`CONVERGING_S` 1.5 s), so the first arm
/// is refused; the pilot starts over (switch off, throttle low, arm again)
/// and the refusal is in the report with the controller's reason.
#[test]
fn a_starved_imu_stream_fails_safe_stays_safe_and_needs_a_new_arm() {
    let _one = REAL_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let mut o = Options::ci(quadctl(), scratch("faults-starve"));
    o.base.sim.script.keyframes[1].t_s = 0.5;
    let det = StallDetector::start(DEFAULT_THRESHOLD_NS);
    let r = campaign::starve_flight(&o, &det).expect("starve flight");
    check(&r, "IMU stream starved");
    let t = &r.trials[0];
    assert!(t.detected && t.recovered && t.reported, "{t:?}");
    assert!(
        r.notes
            .iter()
            .any(|n| n.contains("refused arm") && n.contains("estimator still converging")),
        "the early arm was refused and the pilot armed again: {:?}",
        r.notes
    );
}

#[test]
fn the_shared_memory_of_a_killed_run_is_cleaned_by_the_next_start() {
    let _one = REAL_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let o = Options::ci(quadctl(), scratch("faults-stale"));
    let r = checks::stale_shared_memory(&o).expect("stale shared memory");
    check(&r, "stale shared memory");
}

/// The soak, short: random faults every 10–30 s (a logger kill among
/// them) with the logger and telemetry on (memory and descriptors are
/// reported, but judged only for processes that lived 3 minutes, so not
/// here); the log read back to its end by our reader and by pyulog, row
/// for row what the logger wrote.
#[test]
fn a_short_soak_recovers_from_every_fault_and_its_log_reads_back_whole() {
    let _one = REAL_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let py = python_or_skip();
    let mut o = Options::ci(quadctl(), scratch("faults-soak"));
    // Seed 3 draws a kill of the logger at ~11 s, then of the controller.
    o.seed = 3;
    let det = StallDetector::start(DEFAULT_THRESHOLD_NS);
    let r = campaign::soak_flight(&o, 40.0, &det, py.as_deref()).expect("soak");
    eprintln!("{}", r.to_table());
    check(&r.report, "soak");
    assert_eq!(
        trials(&r.report, "kill -9 logger"),
        1,
        "pick a seed that kills the logger"
    );
    assert!(r.ulog.complete(), "{:?}", r.ulog);
    assert_eq!(r.ulog.killed.len(), 1, "{:?}", r.ulog);
    assert!(py.is_none() || r.ulog.pyulog_rows.is_some(), "{:?}", r.ulog);
    for role in [
        "sim",
        "ingest",
        "estimator",
        "controller",
        "actuator",
        "telemetry",
        "logger",
    ] {
        assert!(
            r.resources
                .iter()
                .any(|g| g.role == role && g.rss_kb_last > 0),
            "{role} was not sampled: {:?}",
            r.resources
        );
    }
}
