//! Topic names and the one place that builds each iceoryx2 service.
//!
//! Every process opens a topic through [`TopicPublisher::open`] or
//! [`TopicSubscriber::open`], so all of them request exactly the same service
//! settings (iceoryx2 treats the settings passed on open as minimum
//! requirements). A topic is a publish-subscribe service plus an event service
//! of the same name: the publisher notifies after each send, so subscribers
//! sleep in the kernel until data arrives instead of polling.
//!
//! Service names are `<instance>/<topic>`: two pipelines with different
//! instance names never share a topic (tests run many in parallel).

use core::fmt::Debug;

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};

use crate::doorbell::Doorbell;
use crate::samples::*;

/// How a subscriber is woken when a sample is published.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum WakeMode {
    /// iceoryx2's event service (a UNIX datagram per listener).
    #[default]
    Event,
    /// A futex doorbell in shared memory ([`crate::doorbell`]): fewer
    /// syscalls per hop. Publishers then skip the iceoryx2 notification.
    Futex,
}

/// The estimator's IMU queue: 32 samples, a 32 ms stall at 1 kHz.
pub const ESTIMATOR_IMU_QUEUE: usize = 32;

/// A queue length asking for the topic's deepest (lengths are clamped to
/// [`TopicSettings::max_subscriber_buffer`]).
pub const QUEUE_DEEPEST: usize = usize::MAX;

/// Event id a publisher sends after each sample.
pub const EVENT_SAMPLE: EventId = EventId::new(0);
/// Event id iceoryx2 emits when it finds a notifier (publisher) of the topic dead.
pub const EVENT_PUBLISHER_DEAD: EventId = EventId::new(1);
/// Largest event id in use (the event service is sized by it).
const EVENT_ID_MAX: usize = 1;

/// The topics of the pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Topic {
    Imu,
    Rc,
    Attitude,
    Control,
    Actuator,
    Truth,
    Readback,
    Params,
    Airborne,
    Autopilot,
}

impl Topic {
    pub const ALL: [Topic; 10] = [
        Topic::Imu,
        Topic::Rc,
        Topic::Attitude,
        Topic::Control,
        Topic::Actuator,
        Topic::Truth,
        Topic::Readback,
        Topic::Params,
        Topic::Airborne,
        Topic::Autopilot,
    ];

    /// The last segment of the service name.
    pub const fn name(self) -> &'static str {
        match self {
            Topic::Imu => "imu",
            Topic::Rc => "rc",
            Topic::Attitude => "attitude",
            Topic::Control => "control",
            Topic::Actuator => "actuator",
            Topic::Truth => "truth",
            Topic::Readback => "readback",
            Topic::Params => "params",
            Topic::Airborne => "airborne",
            Topic::Autopilot => "autopilot",
        }
    }

    /// The shared settings of this topic's services.
    pub const fn settings(self) -> TopicSettings {
        match self {
            // The estimator must see every IMU sample (each contributes its dt):
            // it asks for ESTIMATOR_IMU_QUEUE, room for a stall of 32 ms before
            // the oldest is overwritten; the logger polls with the deepest queue,
            // as deep as the attitude's: at 512 it lost 568 of 50 000 in a
            // lockstep flight on 2 busy cores, and the replay lost bit-identity.
            Topic::Imu => TopicSettings::new(0, 4096),
            // A late controller gets the current sticks.
            Topic::Rc => TopicSettings::new(1, 64),
            // Deep enough for a logger or `quadctl fly`'s collector to fall
            // 0.4 s behind a lockstep run (~10× real time) without losing a
            // sample: at 512 the collector lost 333 of 50 000 in one of three
            // lockstep flights on 2 busy cores, and the summary changed.
            Topic::Attitude => TopicSettings::new(1, 4096),
            // Never history: an old command must not be applied late.
            Topic::Control => TopicSettings::new(0, 4096),
            Topic::Actuator => TopicSettings::new(1, 4096),
            // Test and bench readers may fall behind a lockstep run.
            Topic::Truth => TopicSettings::new(0, 4096),
            // The actuator reads the latest verdict; a late reader gets the current one.
            Topic::Readback => TopicSettings::new(1, 16),
            // Rare; history 1: a restarted controller or estimator gets the
            // current values at once.
            Topic::Params => TopicSettings::new(1, 16),
            // A late estimator gets the current flag.
            Topic::Airborne => TopicSettings::new(1, 4),
            // Rare (state changes, ACKs, texts); a restarted logger gets the
            // current state, and a burst of texts at boot fits the queue.
            Topic::Autopilot => TopicSettings::new(1, 256),
        }
    }
}

/// The settings every process passes when it opens a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TopicSettings {
    /// Samples a late subscriber receives on connecting.
    pub history: usize,
    /// Largest queue a subscriber may ask for.
    pub max_subscriber_buffer: usize,
    /// A restarted process connects while its dead predecessor is being removed.
    pub max_publishers: usize,
    /// Pipeline stage, telemetry, logger, bench and test readers.
    pub max_subscribers: usize,
    pub max_nodes: usize,
}

impl TopicSettings {
    const fn new(history: usize, max_subscriber_buffer: usize) -> Self {
        Self {
            history,
            max_subscriber_buffer,
            max_publishers: 2,
            max_subscribers: 8,
            max_nodes: 32,
        }
    }
}

/// A sample type bound to its topic.
pub trait TopicSample: Copy + Debug + ZeroCopySend + 'static {
    const TOPIC: Topic;
    /// Field offsets and sizes, hashed: stored as a service attribute so a
    /// binary built from a different layout is refused even if the size and
    /// type name happen to match.
    fn layout_fingerprint() -> u64;
    fn layout_version(&self) -> u32;
}

/// FNV-1a over (offset, size) pairs: a stable, dependency-free hash.
#[doc(hidden)]
pub const fn fnv1a(words: &[u64]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut i = 0;
    while i < words.len() {
        let mut b = 0;
        while b < 8 {
            h ^= (words[i] >> (8 * b)) & 0xff;
            h = h.wrapping_mul(0x0100_0000_01b3);
            b += 1;
        }
        i += 1;
    }
    h
}

macro_rules! topic_sample {
    ($ty:ty, $topic:expr, [$($field:ident),+ $(,)?]) => {
        impl TopicSample for $ty {
            const TOPIC: Topic = $topic;
            fn layout_fingerprint() -> u64 {
                fn size_of_field<T, F>(_: fn(&T) -> &F) -> usize {
                    core::mem::size_of::<F>()
                }
                fnv1a(&[
                    LAYOUT_VERSION as u64,
                    core::mem::size_of::<$ty>() as u64,
                    core::mem::align_of::<$ty>() as u64,
                    $(
                        core::mem::offset_of!($ty, $field) as u64,
                        size_of_field::<$ty, _>(|s| &s.$field) as u64,
                    )+
                ])
            }
            fn layout_version(&self) -> u32 {
                self.layout_version
            }
        }
    };
}

topic_sample!(
    ImuSample,
    Topic::Imu,
    [
        layout_version,
        valid,
        trace,
        gyro_rad_s,
        accel_m_s2,
        mag_gauss,
        velocity_ned_m_s
    ]
);
topic_sample!(
    RcSample,
    Topic::Rc,
    [
        layout_version,
        flags,
        seq,
        sensor_time_us,
        rx_ns,
        publish_ns,
        channels_us,
        channel_count,
        rssi,
        arm_switch,
        mode_switch
    ]
);
topic_sample!(
    AttitudeSample,
    Topic::Attitude,
    [
        layout_version,
        status,
        trace,
        q,
        gyro_bias_rad_s,
        rate_rad_s,
        euler_rad,
        dt_s,
        imu_rate_hz,
        missed_deadlines,
        rejected_samples
    ]
);
topic_sample!(
    ControlSample,
    Topic::Control,
    [
        layout_version,
        flags,
        trace,
        torque_nm,
        thrust_n,
        q_desired,
        euler_desired_rad,
        integral,
        controller_id,
        rate_setpoint_rad_s
    ]
);
topic_sample!(
    ActuatorSample,
    Topic::Actuator,
    [
        layout_version,
        flags,
        trace,
        motor_rad_s,
        pwm_us,
        safe_state,
        write_ns,
        commands_sent,
        send_failures
    ]
);
topic_sample!(
    TruthSample,
    Topic::Truth,
    [
        layout_version,
        flags,
        imu_seq,
        sim_time_us,
        publish_ns,
        q,
        rate_rad_s,
        euler_rad,
        position_m,
        velocity_m_s,
        motor_rad_s,
        gyro_bias_rad_s
    ]
);

topic_sample!(
    ReadbackSample,
    Topic::Readback,
    [
        layout_version,
        flags,
        seq,
        servo_time_us,
        rx_ns,
        mismatch_us,
        outputs_us,
        commanded_min_us,
        commanded_max_us,
        max_error_us,
        mismatched_motors
    ]
);

topic_sample!(
    AirborneSample,
    Topic::Airborne,
    [layout_version, airborne, trace]
);

topic_sample!(
    AutopilotSample,
    Topic::Autopilot,
    [
        layout_version,
        event,
        seq,
        sensor_time_us,
        rx_ns,
        publish_ns,
        autopilot,
        vehicle_type,
        base_mode,
        custom_mode,
        system_status,
        armed,
        command,
        command_result,
        severity,
        text
    ]
);

topic_sample!(
    ParamSample,
    Topic::Params,
    [
        layout_version,
        controller_kind,
        revision,
        publish_ns,
        torque_limit_nm,
        pd_alpha,
        pd_gamma1,
        pid_alpha,
        pid_gamma1,
        pid_k1,
        pid_k2,
        pid_integral_limit_nm,
        nested_k,
        nested_gamma,
        nested_kp,
        nested_kd,
        nested_derivative_cutoff_hz,
        nested_integral_limit_rad_s,
        nested_rate_limit_rad_s,
        observer_k,
        observer_kb,
        observer_delta,
        observer_accel_cutoff_hz,
        observer_mag_cutoff_hz
    ]
);

/// What went wrong on a topic, naming the topic.
#[derive(Debug, thiserror::Error)]
pub enum TopicError {
    #[error("instance name {0:?} is not usable: use 1–64 characters of [A-Za-z0-9_-]")]
    BadInstance(String),
    #[error(
        "topic {service}: sample layout mismatch: this build has {type_name} \
         (layout v{version}, {size} bytes, fingerprint {fingerprint:016x}) but the running \
         service was created with another layout; rebuild every process from the same source"
    )]
    LayoutMismatch {
        service: String,
        type_name: &'static str,
        version: u32,
        size: usize,
        fingerprint: u64,
    },
    #[error("topic {service}: a sample carries layout version {got}, expected {expected}")]
    SampleVersion {
        service: String,
        got: u32,
        expected: u32,
    },
    #[error("topic {service}: {what}: {detail}")]
    Ipc {
        service: String,
        what: &'static str,
        detail: String,
    },
}

pub(crate) fn ipc_err(service: &str, what: &'static str, e: impl Debug) -> TopicError {
    TopicError::Ipc {
        service: service.to_string(),
        what,
        detail: format!("{e:?}"),
    }
}

/// Checks an instance name (the service-name prefix).
pub fn validate_instance(instance: &str) -> Result<(), TopicError> {
    let ok = !instance.is_empty()
        && instance.len() <= 64
        && instance
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
    if ok {
        Ok(())
    } else {
        Err(TopicError::BadInstance(instance.to_string()))
    }
}

/// `<instance>/<topic>`.
pub fn service_name(instance: &str, topic: Topic) -> String {
    format!("{instance}/{}", topic.name())
}

type PubSubFactory<T> =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>;
type EventFactory = iceoryx2::service::port_factory::event::PortFactory<ipc::Service>;

/// Opens (or creates) both services of `T`'s topic with the shared settings.
pub(crate) fn open_services<T: TopicSample>(
    node: &Node<ipc::Service>,
    instance: &str,
) -> Result<(String, PubSubFactory<T>, EventFactory), TopicError> {
    validate_instance(instance)?;
    let service = service_name(instance, T::TOPIC);
    let name: ServiceName = service
        .as_str()
        .try_into()
        .map_err(|e| ipc_err(&service, "invalid service name", e))?;
    let s = T::TOPIC.settings();

    let key = AttributeKey::try_from("layout").map_err(|e| ipc_err(&service, "attribute", e))?;
    let fingerprint = T::layout_fingerprint();
    let value = AttributeValue::try_from(format!("{fingerprint:016x}").as_str())
        .map_err(|e| ipc_err(&service, "attribute", e))?;
    let verifier = AttributeVerifier::new()
        .require(&key, &value)
        .map_err(|e| ipc_err(&service, "attribute", e))?;

    let mismatch = || TopicError::LayoutMismatch {
        service: service.clone(),
        type_name: unsafe { <T as ZeroCopySend>::type_name() },
        version: LAYOUT_VERSION,
        size: core::mem::size_of::<T>(),
        fingerprint,
    };

    let pubsub = node
        .service_builder(&name)
        .publish_subscribe::<T>()
        .history_size(s.history)
        .subscriber_max_buffer_size(s.max_subscriber_buffer)
        .max_publishers(s.max_publishers)
        .max_subscribers(s.max_subscribers)
        .max_nodes(s.max_nodes)
        .enable_safe_overflow(true)
        .open_or_create_with_attributes(&verifier)
        .map_err(|e| {
            use iceoryx2::service::builder::publish_subscribe::{
                PublishSubscribeOpenError as O, PublishSubscribeOpenOrCreateError as E,
            };
            match e {
                E::PublishSubscribeOpenError(O::IncompatibleTypes)
                | E::PublishSubscribeOpenError(O::IncompatibleAttributes) => mismatch(),
                other => ipc_err(&service, "cannot open the publish-subscribe service", other),
            }
        })?;

    let event = node
        .service_builder(&name)
        .event()
        .max_notifiers(2 * s.max_publishers)
        .max_listeners(s.max_subscribers)
        .max_nodes(s.max_nodes)
        .event_id_max_value(EVENT_ID_MAX)
        .notifier_dead_event(EVENT_PUBLISHER_DEAD)
        .disable_notifier_created_event()
        .disable_notifier_dropped_event()
        .open_or_create()
        .map_err(|e| ipc_err(&service, "cannot open the event service", e))?;

    Ok((service, pubsub, event))
}

/// Publishes `T` on its topic and wakes the subscribers.
pub struct TopicPublisher<T: TopicSample> {
    service: String,
    publisher: Publisher<ipc::Service, T, ()>,
    notifier: Notifier<ipc::Service>,
    bell: Option<Doorbell>,
    mode: WakeMode,
}

impl<T: TopicSample> TopicPublisher<T> {
    pub fn open(node: &Node<ipc::Service>, instance: &str) -> Result<Self, TopicError> {
        Self::open_with(node, instance, WakeMode::Event)
    }

    /// Opens with the given wake-up mechanism. The doorbell is rung in both
    /// modes (one atomic add; a syscall only when a futex subscriber waits),
    /// the iceoryx2 event only in [`WakeMode::Event`].
    pub fn open_with(
        node: &Node<ipc::Service>,
        instance: &str,
        mode: WakeMode,
    ) -> Result<Self, TopicError> {
        let (service, pubsub, event) = open_services::<T>(node, instance)?;
        let publisher = pubsub
            .publisher_builder()
            .create()
            .map_err(|e| ipc_err(&service, "cannot create the publisher", e))?;
        let notifier = event
            .notifier_builder()
            .default_event_id(EVENT_SAMPLE)
            .create()
            .map_err(|e| ipc_err(&service, "cannot create the notifier", e))?;
        let bell = match Doorbell::open(&service) {
            Ok(b) => Some(b),
            Err(e) if mode == WakeMode::Futex => {
                return Err(ipc_err(&service, "cannot open the doorbell", e))
            }
            Err(_) => None,
        };
        Ok(Self {
            service,
            publisher,
            notifier,
            bell,
            mode,
        })
    }

    /// Writes `value` straight into a loaned shared-memory slot, sends it and
    /// wakes the subscribers. Returns the number of subscribers reached.
    pub fn publish(&self, value: &T) -> Result<usize, TopicError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| ipc_err(&self.service, "loan failed", e))?;
        let sample = sample.write_payload(*value);
        let delivered = sample
            .send()
            .map_err(|e| ipc_err(&self.service, "send failed", e))?;
        if let Some(b) = &self.bell {
            b.ring();
        }
        if self.mode == WakeMode::Event {
            self.notifier
                .notify()
                .map_err(|e| ipc_err(&self.service, "notify failed", e))?;
        }
        Ok(delivered)
    }

    /// Sends without the iceoryx2 event (for polled readers): only the
    /// doorbell's sequence moves, which tells a polled reader to look.
    pub fn publish_silent(&self, value: &T) -> Result<usize, TopicError> {
        let sample = self
            .publisher
            .loan_uninit()
            .map_err(|e| ipc_err(&self.service, "loan failed", e))?;
        let delivered = sample
            .write_payload(*value)
            .send()
            .map_err(|e| ipc_err(&self.service, "send failed", e))?;
        if let Some(b) = &self.bell {
            b.ring();
        }
        Ok(delivered)
    }

    pub fn service(&self) -> &str {
        &self.service
    }

    /// Connects subscribers that appeared since the last send and hands them
    /// the history: iceoryx2 does that only on a send or here, so a publisher
    /// that sends rarely (the live parameters) calls this periodically.
    pub fn update_connections(&self) -> Result<(), TopicError> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.publisher
            .update_connections()
            .map_err(|e| ipc_err(&self.service, "update connections failed", e))
    }
}

/// Publishers and subscribers connected to `T`'s topic right now (the
/// launcher waits for the pipeline to be wired before the flight starts).
pub fn connections<T: TopicSample>(
    node: &Node<ipc::Service>,
    instance: &str,
) -> Result<(usize, usize), TopicError> {
    use iceoryx2::service::port_factory::PortFactory as _;
    let (_, pubsub, _) = open_services::<T>(node, instance)?;
    let d = pubsub.dynamic_config();
    Ok((d.number_of_publishers(), d.number_of_subscribers()))
}
