//! Topics over real iceoryx2 shared memory, in one process.

use core::time::Duration;
use iceoryx2::prelude::*;
use ipc_types::*;

fn node() -> Node<ipc::Service> {
    set_log_level(LogLevel::Error);
    NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .expect("node")
}

fn instance(tag: &str) -> String {
    format!("iptest-{tag}-{}", std::process::id())
}

#[test]
fn publish_wakes_subscriber_and_preserves_the_sample() {
    let node = node();
    let inst = instance("roundtrip");
    let _bells = doorbell::BellsGuard::new(&inst);
    let sub = TopicSubscriber::<ImuSample>::open(&node, &inst).unwrap();
    let publ = TopicPublisher::<ImuSample>::open(&node, &inst).unwrap();
    assert_eq!(sub.service(), format!("{inst}/imu"));

    let mut s = ImuSample {
        layout_version: LAYOUT_VERSION,
        valid: imu_valid::GYRO | imu_valid::ACCEL,
        gyro_rad_s: [0.1, -0.2, 0.3],
        accel_m_s2: [0.0, 0.0, -9.81],
        ..ImuSample::default()
    };
    s.trace.imu_seq = 7;
    assert_eq!(publ.publish(&s).unwrap(), 1);

    assert_eq!(connections::<ImuSample>(&node, &inst).unwrap(), (1, 1));
    let wake = sub.wait(Duration::from_secs(1)).unwrap();
    assert!(wake.samples);
    assert_eq!(sub.receive().unwrap(), Some(s));
    assert_eq!(sub.receive().unwrap(), None);
    // Notifications were consumed: the next wait times out.
    let wake = sub.wait(Duration::from_millis(20)).unwrap();
    assert!(!wake.samples);
}

#[test]
fn latest_drains_and_counts_skipped() {
    let node = node();
    let inst = instance("latest");
    let _bells = doorbell::BellsGuard::new(&inst);
    let sub = TopicSubscriber::<ControlSample>::open(&node, &inst).unwrap();
    let publ = TopicPublisher::<ControlSample>::open(&node, &inst).unwrap();
    for i in 0..3 {
        let mut c = ControlSample {
            layout_version: LAYOUT_VERSION,
            ..ControlSample::default()
        };
        c.trace.imu_seq = i;
        publ.publish(&c).unwrap();
    }
    let (newest, skipped) = sub.latest().unwrap().unwrap();
    assert_eq!(newest.trace.imu_seq, 2);
    assert_eq!(skipped, 2);
}

#[test]
fn a_sample_with_another_version_is_refused() {
    let node = node();
    let inst = instance("version");
    let _bells = doorbell::BellsGuard::new(&inst);
    let sub = TopicSubscriber::<RcSample>::open(&node, &inst).unwrap();
    let publ = TopicPublisher::<RcSample>::open(&node, &inst).unwrap();
    publ.publish(&RcSample {
        layout_version: LAYOUT_VERSION + 1,
        ..RcSample::default()
    })
    .unwrap();
    let err = sub.receive().unwrap_err();
    assert!(matches!(err, TopicError::SampleVersion { .. }), "{err}");
    assert!(err.to_string().contains("/rc"), "{err}");
}

/// A stand-in for an `ImuSample` from a build with another layout: same type
/// name, different fields.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
#[type_name("quad.ImuSample.v2")]
struct ForeignImu {
    layout_version: u32,
    valid: u32,
    gyro: [f32; 3],
}

impl TopicSample for ForeignImu {
    const TOPIC: Topic = Topic::Imu;
    fn layout_fingerprint() -> u64 {
        0x1234
    }
    fn layout_version(&self) -> u32 {
        self.layout_version
    }
}

#[test]
fn a_topic_with_another_layout_is_refused_with_a_clear_error() {
    let node = node();
    let inst = instance("layout");
    let _bells = doorbell::BellsGuard::new(&inst);
    let _foreign = TopicPublisher::<ForeignImu>::open(&node, &inst).unwrap();
    let err = match TopicSubscriber::<ImuSample>::open(&node, &inst) {
        Ok(_) => panic!("a mismatched layout was accepted"),
        Err(e) => e,
    };
    assert!(matches!(err, TopicError::LayoutMismatch { .. }), "{err}");
    let msg = err.to_string();
    assert!(
        msg.contains("layout mismatch") && msg.contains("/imu"),
        "{msg}"
    );
}

#[test]
fn instance_names_are_checked() {
    let node = node();
    for bad in ["", "has space", "slash/inside"] {
        let err = match TopicPublisher::<ImuSample>::open(&node, bad) {
            Ok(_) => panic!("instance {bad:?} accepted"),
            Err(e) => e,
        };
        assert!(matches!(err, TopicError::BadInstance(_)), "{err}");
    }
}

#[test]
fn a_polled_subscriber_sees_every_sample_and_skips_iceoryx2_only_while_nothing_changed() {
    let node = node();
    let inst = instance("polled");
    let _bells = doorbell::BellsGuard::new(&inst);
    let sub = TopicSubscriber::<ParamSample>::open_polled(&node, &inst, 8).unwrap();
    let publ = TopicPublisher::<ParamSample>::open_with(&node, &inst, WakeMode::Futex).unwrap();
    let param = |revision| ParamSample {
        layout_version: LAYOUT_VERSION,
        revision,
        ..ParamSample::default()
    };
    assert!(
        sub.wait(Duration::from_millis(1)).is_err(),
        "never waited on"
    );
    assert_eq!(sub.receive().unwrap(), None);
    // a burst: every sample of it, though the bell moved once per sample
    for r in 1..=3 {
        publ.publish(&param(r)).unwrap();
    }
    let got: Vec<u64> = std::iter::from_fn(|| sub.receive().unwrap())
        .map(|p| p.revision)
        .collect();
    assert_eq!(got, [1, 2, 3]);
    // nothing new: answered from the doorbell, for as long as it stays quiet
    for _ in 0..3 * QUIET_POLLS {
        assert_eq!(sub.receive().unwrap(), None);
    }
    // a sample sent without the iceoryx2 event still moves the bell
    publ.publish_silent(&param(4)).unwrap();
    assert_eq!(
        sub.latest().unwrap().map(|(p, n)| (p.revision, n)),
        Some((4, 0))
    );
    // a sample queued without a ring (history handed over on a connection
    // update) is found within QUIET_POLLS polls
    let late = TopicSubscriber::<ParamSample>::open_polled(&node, &inst, 8).unwrap();
    assert_eq!(late.receive().unwrap(), None);
    publ.update_connections().unwrap();
    let polls = (0..=QUIET_POLLS).position(|_| late.receive().unwrap().is_some());
    assert_eq!(
        polls,
        Some(QUIET_POLLS as usize),
        "the history, at the first poll that asks iceoryx2"
    );
}

#[test]
fn a_woken_latest_after_one_ring_takes_one_and_leaves_nothing_behind() {
    let node = node();
    let inst = instance("onering");
    let _bells = doorbell::BellsGuard::new(&inst);
    let att = |seq: u64| {
        let mut a = AttitudeSample {
            layout_version: LAYOUT_VERSION,
            ..AttitudeSample::default()
        };
        a.trace.imu_seq = seq;
        a
    };
    let publ = TopicPublisher::<AttitudeSample>::open_with(&node, &inst, WakeMode::Futex).unwrap();
    // history 1: a subscriber connecting now is handed sample 0 at the
    // publisher's next send, without a ring of its own
    publ.publish(&att(0)).unwrap();
    let sub =
        TopicSubscriber::<AttitudeSample>::open_with(&node, &inst, 4, WakeMode::Futex).unwrap();
    let seq = |r: Option<(AttitudeSample, usize)>| r.map(|(a, skipped)| (a.trace.imu_seq, skipped));
    // The wait finds the queue empty (and times out); what is published
    // after it is what a woken stage would find.
    let after_an_empty_wait = |published: &[u64]| {
        let t = std::time::Instant::now();
        sub.wait_readable(Duration::from_millis(20)).unwrap();
        assert!(
            t.elapsed() >= Duration::from_millis(15),
            "the queue was empty"
        );
        for &k in published {
            publ.publish(&att(k)).unwrap();
        }
        seq(sub.latest().unwrap())
    };
    // sample 1 comes with the history and one ring: the shortcut takes the
    // older and leaves sample 1 ...
    assert_eq!(after_an_empty_wait(&[1]), Some((0, 0)));
    // ... for which the next wait returns at once (no lasting lag)
    let t = std::time::Instant::now();
    sub.wait_readable(Duration::from_millis(200)).unwrap();
    assert!(
        t.elapsed() < Duration::from_millis(100),
        "{:?}",
        t.elapsed()
    );
    assert_eq!(seq(sub.latest().unwrap()), Some((1, 0)));
    // the lockstep case: one ring, one sample
    assert_eq!(after_an_empty_wait(&[2]), Some((2, 0)));
    // a burst behind one wait: the newest, the others counted
    assert_eq!(after_an_empty_wait(&[3, 4, 5]), Some((5, 2)));
    // nothing published: nothing
    assert_eq!(after_an_empty_wait(&[]), None);
}
