//! Fault injection without real-time timing (docs/failsafe.md): bad IMU
//! data from the simulated Pixhawk (lockstep, deterministic) and crafted
//! frames on a pty (NaN, ±Inf, huge, stuck, time backwards, sequence gaps),
//! a magnetometer disturbance against a clean flight, the truth log on a
//! full disk, refusals at start (out-of-range gain, unknown key, a topic of
//! another layout or version), a zero-length deadline wait, and the
//! supervisor's backoff. Each runs the same library code as `quadctl faults`.

mod common;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use common::{check, quadctl, scratch};
use flight_faults::{campaign, checks, crafted, Options, Report};
use flight_processes::supervisor::Role;

fn options(name: &str) -> Options {
    Options::ci(quadctl(), scratch(name))
}

fn row(r: &Report, fault: &str) -> flight_faults::Row {
    r.rows()
        .into_iter()
        .find(|x| x.fault == fault)
        .unwrap_or_else(|| panic!("no row {fault:?} in\n{}", r.to_table()))
}

#[test]
fn imu_faults_of_the_simulated_pixhawk_are_rejected_counted_and_the_attitude_stays_sane() {
    let r = campaign::sensor_flight(&options("faults-sensors")).expect("sensor flight");
    check(&r, "sensor faults (lockstep)");
    // Each window's samples lost their valid bit at ingest and the
    // estimator flagged running without that sensor.
    for (fault, min_lost) in [
        ("IMU: gyro NaN", 200),
        ("IMU: accel NaN", 300),
        ("IMU: gyro dropout", 50),
        ("IMU: accel dropout", 300),
        // 300 ms frozen: all but the first STUCK_SAMPLES refused
        ("IMU: gyro frozen", 300 - 50),
    ] {
        let x = row(&r, fault);
        assert!(x.lost >= min_lost, "{fault}: {x:?}");
    }
    assert!(row(&r, "IMU: gyro spikes 100 rad/s").lost > 5);
    assert!(row(&r, "IMU: mag spikes 50 G").lost > 0);
    // The frozen gyro is refused after STUCK_SAMPLES equal readings.
    let frozen = row(&r, "IMU: gyro frozen");
    assert!(frozen.safe_max_ms.unwrap() <= 50.0, "{frozen:?}");
}

#[test]
fn crafted_frames_are_rejected_and_counted_exactly() {
    let o = options("faults-crafted");
    let out = crafted::run(&o).expect("crafted frames");
    assert!(
        out.mismatches.is_empty(),
        "{}\ningest: {}\nestimator: {}",
        out.mismatches.join("\n"),
        out.ingest,
        out.estimator
    );
    check(&out.report, "crafted HIGHRES_IMU frames");
    let e = out.expected;
    // The script really has every kind of bad input.
    assert!(e.gyro_invalid >= 20 && e.accel_invalid >= 20 && e.mag_invalid >= 20);
    assert!(e.imu_time_rejected >= 10 && e.imu_time_gaps >= 3 && e.sequence_gaps >= 10);
    assert!(e.gyro_stuck >= 5 && e.corrupted >= 5 && e.garbage_bytes >= 100);
    assert_eq!(out.imu.len() as u64, e.imu_published());
}

#[test]
fn a_magnetometer_disturbance_moves_yaw_but_not_roll_or_pitch() {
    // (4.5): the magnetometer's correction acts only about û_B.
    let r = campaign::mag_flights(&options("faults-mag")).expect("mag flights");
    check(&r, "magnetometer disturbance");
}

#[test]
fn a_full_log_disk_costs_rows_not_the_flight_and_every_row_is_counted() {
    let r = campaign::disk_full_flight(&options("faults-disk"), std::path::Path::new("/dev/full"))
        .expect("disk-full flight");
    check(&r, "truth log on /dev/full");
    let t = &r.trials[0];
    assert!(t.lost >= 8000, "{t:?}");
}

#[test]
fn processes_refuse_a_bad_config_or_a_foreign_layout_with_a_clear_message() {
    // The issue's own example, verbatim.
    let dir = scratch("faults-refuse-cmd");
    let out = common::run_quadctl(
        &["process", "controller", "--set", "controller.pd.alpha=-1"],
        &dir,
        Duration::from_secs(30),
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("controller.pd.alpha"), "{stderr}");
    // Every pipeline process, each bad input; foreign layouts and versions.
    let r = checks::refusals(&options("faults-refusals")).expect("refusals");
    check(&r, "refusals");
    assert_eq!(row(&r, "config: out-of-range gain, unknown key").trials, 16);
    assert_eq!(row(&r, "topic: foreign sample layout").trials, 4);
    assert!(row(&r, "topic: foreign layout version").lost > 0);
}

#[test]
fn a_wait_on_a_deadline_already_due_returns_at_once() {
    // iceoryx2's own timed_wait maps a zero timeout to SO_RCVTIMEO 0, which
    // blocks until the next sample: the estimator's watchdog and the
    // actuator's failsafe wait on deadlines that can be due.
    use ipc_types::{ControlSample, TopicSubscriber};
    let (node, _) = flight_runtime::node::create(&format!("it-zero-wait-{}", std::process::id()))
        .expect("node");
    let inst = common::instance("zero-wait");
    let _bells = ipc_types::doorbell::BellsGuard::new(&inst);
    let sub = TopicSubscriber::<ControlSample>::open(&node, &inst).expect("subscriber");
    let _publ = ipc_types::TopicPublisher::<ControlSample>::open(&node, &inst).expect("publisher");
    for timeout in [
        Duration::ZERO,
        Duration::from_nanos(300),
        Duration::from_micros(1500),
    ] {
        // The quickest of five: a host stall or the FIFO flights beside this
        // test can hold one wait off, a wait that blocks holds off all.
        let took = (0..5)
            .map(|_| {
                let t = Instant::now();
                sub.wait(timeout).expect("wait");
                t.elapsed()
            })
            .min()
            .unwrap_or_default();
        assert!(
            took < timeout + Duration::from_millis(50),
            "wait({timeout:?}) took {took:?} at the quickest of 5"
        );
    }
    // And the timeout is precise (poll's high-resolution timer, not the
    // 4 ms tick of a socket timeout): the quickest of 15 waits of 1.5 ms is
    // under 3 ms. (The quickest: a tick-based wait is never under 4 ms, but
    // a median fails whenever the parallel flights' FIFO processes keep this
    // SCHED_OTHER thread from running on time — seen in CI at 1.6–9.2 ms.)
    let mut v: Vec<Duration> = (0..15)
        .map(|_| {
            let t = Instant::now();
            sub.wait(Duration::from_micros(1500)).expect("wait");
            t.elapsed()
        })
        .collect();
    v.sort();
    assert!(v[0] < Duration::from_millis(3), "{v:?}");
}

#[test]
fn the_supervisor_backs_off_a_crash_loop_and_starts_over_after_a_healthy_run() {
    use flight_processes::supervisor::{ChildSpec, EventKind, Supervisor};
    let dir = scratch("faults-backoff");
    let mut sup = Supervisor::new().expect("supervisor");
    let spec = |role, script: &str| ChildSpec {
        role,
        args: vec!["-c".into(), script.into()],
        log: dir.join("child.log"),
        restart: true,
        program: Some(PathBuf::from("/bin/sh")),
    };
    // Dies at once, over and over: 50, 100, 200 ms between restarts.
    sup.spawn(spec(Role::Ingest, "exit 3")).unwrap();
    // Runs 1.2 s (healthy), then dies: each restart comes after 50 ms.
    sup.spawn(spec(Role::Controller, "sleep 1.2; exit 4"))
        .unwrap();
    // When the supervisor was polled: it can restart a child only then, so
    // a poller held off (a machine stall, the flights beside this test)
    // lengthens a gap by the time it went unpolled, and that is allowed.
    let mut polls = vec![];
    let start = Instant::now();
    while start.elapsed() < Duration::from_millis(4000) {
        sup.poll();
        polls.push(ipc_types::monotonic_ns());
        std::thread::sleep(Duration::from_millis(2));
    }
    sup.stop_all(Duration::from_millis(500));
    let unpolled_ms = |from: u64, to: u64| -> f64 {
        polls
            .windows(2)
            .filter(|w| w[1] >= from && w[0] <= to)
            .map(|w| (w[1] - w[0]) as f64 / 1e6)
            .fold(0.0, f64::max)
    };
    // (gap, longest unpolled time inside it) per restart, ms.
    let gaps = |role: Role| -> Vec<(f64, f64)> {
        let mut exit = None;
        let mut v = vec![];
        for e in sup.events.iter().filter(|e| e.role == role) {
            match e.what {
                EventKind::Exited { .. } => exit = Some(e.t_ns),
                EventKind::Restarted { .. } => {
                    if let Some(x) = exit.take() {
                        v.push(((e.t_ns - x) as f64 / 1e6, unpolled_ms(x, e.t_ns)));
                    }
                }
                _ => {}
            }
        }
        v
    };
    let crash = gaps(Role::Ingest);
    assert!(crash.len() >= 4, "{crash:?}");
    for (k, &(g, unpolled)) in crash.iter().take(4).enumerate() {
        let want = 50.0 * 2f64.powi(k as i32);
        assert!(
            g >= want && g < want + 40.0 + unpolled,
            "restart {k}: {g:.0} ms (unpolled for {unpolled:.0} ms inside it), {crash:?}"
        );
    }
    let healthy = gaps(Role::Controller);
    assert!(healthy.len() >= 2, "{healthy:?}");
    for &(g, unpolled) in &healthy {
        assert!(
            g >= 50.0 && g < 90.0 + unpolled,
            "a healthy child restarts after 50 ms: {healthy:?}"
        );
    }
}

#[test]
fn a_velocity_stream_that_stops_jumps_or_carries_nan_falls_back_and_says_so_once() {
    let r = campaign::velocity_flight(&options("faults-velocity")).expect("velocity flight");
    check(&r, "velocity aiding");
    for fault in [
        "velocity: stream stops 0.5 s",
        "velocity: jumps 5 m/s",
        "velocity: NaN",
    ] {
        let x = row(&r, fault);
        assert!(x.detected > 0 && x.recovered > 0, "{fault}: {x:?}");
    }
}
