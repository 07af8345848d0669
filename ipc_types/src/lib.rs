//! The contract between the flight processes: fixed-layout samples
//! ([`samples`]) and the topics they travel on ([`topics`]).
//!
//! Nothing here allocates per sample; a sample is written straight into
//! iceoryx2's shared memory and read in place by every subscriber.

pub mod doorbell;
pub mod graph;
pub mod samples;
pub mod subscriber;
pub mod topics;

pub use samples::*;
pub use subscriber::{TopicSubscriber, Wake, QUIET_POLLS};
pub use topics::{
    connections, service_name, validate_instance, Topic, TopicError, TopicPublisher, TopicSample,
    TopicSettings, WakeMode, QUEUE_DEEPEST,
};

/// Nanoseconds of `CLOCK_MONOTONIC`: the clock every trace field uses. All
/// processes of one machine share it, so stamps compare across processes.
/// A vDSO call, not a syscall.
#[inline]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime only writes the timespec it is given.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}
