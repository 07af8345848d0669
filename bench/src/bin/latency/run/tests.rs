//! The tests of `run`.

use super::*;

const MS: u64 = 1_000_000;

/// IMU sample `seq` written at `written` ms, read by ingest `link` ms
/// later, each stage 10 µs after the last.
fn command(seq: u64, written_ms: f64, link_ms: f64) -> ActuatorSample {
    let w = (written_ms * MS as f64) as u64;
    let rx = w + (link_ms * MS as f64) as u64;
    let mut a = ActuatorSample::default();
    a.trace.imu_seq = seq;
    a.trace.sensor_time_us = w / 1000;
    a.trace.rx_ns = rx;
    a.trace.hop_ns = [rx + 10_000, rx + 20_000, rx + 30_000, rx + 40_000];
    a
}

/// The estimator's prediction after `a`: `a`'s trace, newer stamps.
fn prediction(a: &ActuatorSample, after_ms: f64) -> ActuatorSample {
    let mut p = *a;
    let d = (after_ms * MS as f64) as u64;
    for h in &mut p.trace.hop_ns {
        *h += d;
    }
    p
}

#[test]
fn a_late_command_in_a_stall_of_the_pipeline_core_is_explained() {
    let watchdog = Watchdog::new(&Config::default_config());
    // 2 ms from ingest to the link: over the 1 ms deadline
    let mut late = command(100, 100.0, 0.01);
    late.trace.hop_ns[hop::ACTUATOR] = late.trace.rx_ns + 2 * MS;
    let mut samples = vec![late];
    let core = Floor {
        stalls: vec![(late.trace.rx_ns + MS / 2, late.trace.rx_ns + MS)],
        ..floor()
    };
    let l = Latencies::of(&mut samples, &mut [], 0, &floor(), None, &watchdog);
    assert_eq!((l.over, l.over_stall), (1, 0), "core 0 saw nothing");
    // unexplained: its hops are kept, the actuator's holding the time
    assert_eq!(l.late_unexplained.len(), 1);
    let h = l.late_unexplained[0];
    assert_eq!(
        h[hop::ACTUATOR],
        late.trace.rx_ns + 2 * MS - late.trace.hop_ns[hop::CONTROLLER]
    );
    assert!(h[hop::ACTUATOR] > MS && h[..hop::ACTUATOR].iter().all(|&v| v < MS));
    let l = Latencies::of(&mut samples, &mut [], 0, &floor(), Some(&core), &watchdog);
    assert_eq!((l.over, l.over_stall), (1, 1));
    assert!(l.late_unexplained.is_empty(), "explained");
}

fn floor() -> Floor {
    Floor {
        latency: histogram(),
        stalls: vec![],
        period_ns: floor::SAMPLE_NS,
        source: "test",
        cycles: 0,
    }
}

#[test]
fn predictions_are_not_latencies_and_each_is_put_where_its_sample_was() {
    let watchdog = Watchdog::new(&Config::default_config());
    // 100 → 101 on time; 102 written 3 ms late (source); 103 on time but
    // read 2.5 ms late (link); 104 read on time, the estimator's step
    // late (pipeline).
    let s100 = command(100, 100.0, 0.02);
    let s101 = command(101, 101.0, 0.02);
    let s102 = command(102, 105.0, 0.02);
    let s103 = command(103, 106.0, 2.5);
    let mut s104 = command(104, 109.0, 0.02);
    for h in &mut s104.trace.hop_ns[hop::ESTIMATOR..] {
        *h += 3 * MS;
    }
    let s105 = command(105, 110.0, 0.02);
    // 107 never came: the prediction after 106 cannot be placed
    let s106 = command(106, 111.0, 0.02);
    let s108 = command(108, 113.0, 0.02);
    // 109's prediction: 110 was read 2.5 ms late (link) and has no
    // command (the controller took 111, the newer one): the estimator's
    // output places it
    let s109 = command(109, 114.0, 0.02);
    let s110 = command(110, 115.0, 2.5);
    let s111 = command(111, 116.0, 1.6);
    // 112's prediction has no command either (113, written 2 ms late by
    // the source, came right after it): only the estimator's outputs
    // count it
    let s112 = command(112, 117.0, 0.02);
    let s113 = command(113, 120.0, 0.02);
    let mut samples = vec![
        s100,
        s101,
        prediction(&s101, 2.0),
        prediction(&s101, 3.0),
        s102,
        prediction(&s102, 2.0),
        s103,
        // 104 reached ingest in time; its estimator step came 3 ms late
        prediction(&s103, 2.0),
        s104,
        s105,
        s106,
        prediction(&s106, 2.0),
        s108,
        s109,
        prediction(&s109, 2.0),
        s111,
        s112,
        s113,
    ];
    samples.reverse();
    // the commands alone: 109's prediction cannot be placed, 112's is unseen
    let l = Latencies::of(&mut samples, &mut [], 0, &floor(), None, &watchdog);
    assert_eq!(l.e2e.len(), 12, "one latency per IMU sample");
    let by_commands = Gaps {
        source_late: 2,
        source_late_in_stall: 0,
        link_late: 1,
        pipeline: 1,
        unknown: 2,
    };
    assert_eq!(l.gaps, by_commands);
    // the estimator's outputs: every command's, 110 and 112's prediction
    let mut attitudes: Vec<Trace> = samples.iter().map(|a| a.trace).collect();
    attitudes.extend([s110.trace, prediction(&s112, 2.0).trace]);
    let l = Latencies::of(&mut samples, &mut attitudes, 0, &floor(), None, &watchdog);
    assert_eq!(l.e2e.len(), 12);
    assert_eq!(
        l.gaps,
        Gaps {
            source_late: 3,
            link_late: 2,
            unknown: 1,
            ..by_commands
        }
    );
    // 104 (3 ms in the estimator) is a command over 1 ms; 103's 2.5 ms
    // were before ingest read it, and no prediction is counted
    assert_eq!(l.over, 1);
}
