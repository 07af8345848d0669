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
#[type_name("quad.ImuSample.v1")]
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
