//! The receiving end of a topic: a subscriber woken by the topic's event or
//! doorbell (a stage's wake-up input) or polled (every other reader).

use core::cell::Cell;
use core::time::Duration;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::doorbell::Doorbell;
use crate::samples::LAYOUT_VERSION;
use crate::topics::{
    ipc_err, open_services, TopicError, TopicSample, WakeMode, EVENT_PUBLISHER_DEAD,
};

/// What a wake-up of [`TopicSubscriber::wait`] brought.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Wake {
    /// At least one sample notification arrived.
    pub samples: bool,
    /// iceoryx2 reported a publisher of this topic dead.
    pub publisher_dead: bool,
}

/// Receives `T` from its topic: either woken by the topic's event (a stage's
/// wake-up input: [`open`](Self::open), [`open_with`](Self::open_with)) or
/// polled ([`open_polled`](Self::open_polled)).
///
/// A polled subscriber has no listener: iceoryx2's `notify` sends one UNIX
/// datagram to every listener of the event service, so a listener that
/// nobody waits on (a logger's, a side input's) would cost the publishing
/// stage a `sendto` per sample on the 1 kHz path.
///
/// A polled subscriber reads the topic's doorbell sequence (rung by every
/// publish) before it asks iceoryx2: a side input that has not changed since
/// its queue was last found empty costs one shared cache line instead of
/// iceoryx2's receive (its connection and queue structures, cold after the
/// 1 ms between cycles: ~6 µs a hop of the pipeline's latency here, measured
/// by the latency harness with the side-input polls removed).
pub struct TopicSubscriber<T: TopicSample> {
    service: String,
    subscriber: Subscriber<ipc::Service, T, ()>,
    /// `None` for a polled subscriber.
    listener: Option<Listener<ipc::Service>>,
    /// Set in [`WakeMode::Futex`], and for a polled subscriber where the
    /// doorbell opens.
    bell: Option<Doorbell>,
    /// Used by polled subscribers with a doorbell: what
    /// [`receive`](Self::receive) may skip.
    quiet: QuietGate,
    /// A woken subscriber with a doorbell: the sequence read before
    /// [`wait_readable`](Self::wait_readable) last found the queue empty
    /// (taken by [`latest`](Self::latest)).
    empty_at_seq: Cell<Option<u32>>,
}

/// When a polled receive can answer "nothing new" without iceoryx2: the
/// queue was found empty after the doorbell read `seq`, and the doorbell
/// still reads `seq`. A publisher sends before it rings, so a sample sent
/// after that read has changed the sequence. Every [`QUIET_POLLS`]-th poll
/// asks iceoryx2 anyway (history handed over by a publisher's connection
/// update rings no bell; a bell file replaced under a reader).
#[derive(Default)]
struct QuietGate {
    empty_at_seq: Cell<Option<u32>>,
    skipped: Cell<u32>,
}

/// Polls a [`QuietGate`] may answer before iceoryx2 is asked again.
pub const QUIET_POLLS: u32 = 100;

impl<T: TopicSample> TopicSubscriber<T> {
    /// Opens a woken subscriber with the topic's default queue length.
    pub fn open(node: &Node<ipc::Service>, instance: &str) -> Result<Self, TopicError> {
        Self::open_with_buffer(node, instance, T::TOPIC.settings().max_subscriber_buffer)
    }

    /// Opens a woken subscriber with a queue of `buffer` samples (at most the
    /// topic's maximum).
    pub fn open_with_buffer(
        node: &Node<ipc::Service>,
        instance: &str,
        buffer: usize,
    ) -> Result<Self, TopicError> {
        Self::open_with(node, instance, buffer, WakeMode::Event)
    }

    /// Opens a woken subscriber with a queue of `buffer` samples and the
    /// given wake-up mechanism.
    pub fn open_with(
        node: &Node<ipc::Service>,
        instance: &str,
        buffer: usize,
        mode: WakeMode,
    ) -> Result<Self, TopicError> {
        Self::open_inner(node, instance, buffer, Some(mode))
    }

    /// Opens a polled subscriber with a queue of `buffer` samples: read with
    /// [`receive`](Self::receive) on the reader's own schedule, never waited
    /// on ([`wait`](Self::wait) is an error). Its publishers send it no
    /// notification.
    pub fn open_polled(
        node: &Node<ipc::Service>,
        instance: &str,
        buffer: usize,
    ) -> Result<Self, TopicError> {
        Self::open_inner(node, instance, buffer, None)
    }

    fn open_inner(
        node: &Node<ipc::Service>,
        instance: &str,
        buffer: usize,
        wake: Option<WakeMode>,
    ) -> Result<Self, TopicError> {
        let (service, pubsub, event) = open_services::<T>(node, instance)?;
        let buffer = buffer.clamp(1, T::TOPIC.settings().max_subscriber_buffer);
        let subscriber = pubsub
            .subscriber_builder()
            .buffer_size(buffer)
            .create()
            .map_err(|e| ipc_err(&service, "cannot create the subscriber", e))?;
        // The iceoryx2 listener only where it is waited on (in futex mode
        // publishers never notify, so there it costs them nothing).
        let listener = match wake {
            None => None,
            Some(_) => Some(
                event
                    .listener_builder()
                    .create()
                    .map_err(|e| ipc_err(&service, "cannot create the listener", e))?,
            ),
        };
        let bell = match wake {
            // best effort: without it every poll asks iceoryx2
            None => Doorbell::open(&service).ok(),
            Some(WakeMode::Event) => None,
            Some(WakeMode::Futex) => Some(
                Doorbell::open(&service)
                    .map_err(|e| ipc_err(&service, "cannot open the doorbell", e))?,
            ),
        };
        Ok(Self {
            service,
            subscriber,
            listener,
            bell,
            quiet: QuietGate::default(),
            empty_at_seq: Cell::new(None),
        })
    }

    /// Returns at once when a sample is queued, else sleeps until a
    /// notification arrives or `timeout` passes; consumes all pending
    /// notifications (a listener left with pending events would make every
    /// later wait return at once).
    pub fn wait(&self, timeout: Duration) -> Result<Wake, TopicError> {
        self.wait_readable(timeout)?;
        if self.bell.is_some() {
            return Ok(Wake {
                samples: self.has_samples()?,
                publisher_dead: false,
            });
        }
        self.drain_events()
    }

    /// Returns at once when a sample is queued, else sleeps until one is
    /// queued or notified, or `timeout` passes, without consuming the
    /// notifications: the caller handles the samples first and calls
    /// [`drain_events`](Self::drain_events) after (off the latency path).
    pub fn wait_readable(&self, timeout: Duration) -> Result<(), TopicError> {
        let Some(listener) = &self.listener else {
            return Err(TopicError::Ipc {
                service: self.service.clone(),
                what: "wait on a polled subscriber",
                detail: "it was opened with open_polled, which has no listener".into(),
            });
        };
        if let Some(bell) = &self.bell {
            let seen = bell.seq();
            if self.has_samples()? {
                self.empty_at_seq.set(None);
            } else {
                self.empty_at_seq.set(Some(seen));
                bell.wait(seen, timeout);
            }
            return Ok(());
        }
        // a notification drained late may belong to a sample still queued
        if self.has_samples()? {
            return Ok(());
        }
        // Not the listener's own timed_wait: it hands the timeout to
        // SO_RCVTIMEO, which has the kernel tick's resolution (a 1.5 ms
        // watchdog deadline woke 4–8 ms late here) and where zero means
        // "wait forever" (a deadline already due blocked until the next
        // sample). ppoll on the listener's descriptor has a high-resolution
        // timer.
        if timeout >= Duration::from_micros(1) {
            use iceoryx2::prelude::FileDescriptorBased;
            // SAFETY: the descriptor stays open as long as the listener.
            let fd = unsafe { listener.file_descriptor().native_handle() };
            let mut p = libc::pollfd {
                fd,
                events: libc::POLLIN,
                revents: 0,
            };
            let ts = libc::timespec {
                tv_sec: timeout.as_secs().min(i64::MAX as u64) as libc::time_t,
                tv_nsec: timeout.subsec_nanos() as libc::c_long,
            };
            // SAFETY: one valid pollfd, a valid timespec, no signal mask.
            // EINTR (SIGTERM on shutdown) just ends the wait early.
            unsafe { libc::ppoll(&mut p, 1, &ts, core::ptr::null()) };
        }
        Ok(())
    }

    /// Consumes pending notifications without sleeping.
    pub fn drain_events(&self) -> Result<Wake, TopicError> {
        let mut wake = Wake::default();
        let Some(listener) = &self.listener else {
            return Ok(wake);
        };
        if self.bell.is_some() {
            return Ok(wake);
        }
        listener
            .try_wait(|e| Self::note(&mut wake, e.id))
            .map_err(|e| ipc_err(&self.service, "wait failed", e))?;
        Ok(wake)
    }

    fn note(wake: &mut Wake, id: EventId) {
        if id == EVENT_PUBLISHER_DEAD {
            wake.publisher_dead = true;
        } else {
            wake.samples = true;
        }
    }

    /// The oldest queued sample, copied out; `Ok(None)` when the queue is empty.
    /// A sample with another layout version is an error (and is consumed).
    pub fn receive(&self) -> Result<Option<T>, TopicError> {
        // a woken subscriber is asked directly
        let (None, Some(bell)) = (&self.listener, &self.bell) else {
            return self.receive_now();
        };
        let gate = &self.quiet;
        let seq = bell.seq();
        if gate.empty_at_seq.get() == Some(seq) && gate.skipped.get() < QUIET_POLLS {
            gate.skipped.set(gate.skipped.get() + 1);
            return Ok(None);
        }
        let got = self.receive_now();
        let empty = matches!(got, Ok(None));
        gate.empty_at_seq.set(empty.then_some(seq));
        gate.skipped.set(0);
        got
    }

    fn receive_now(&self) -> Result<Option<T>, TopicError> {
        match self
            .subscriber
            .receive()
            .map_err(|e| ipc_err(&self.service, "receive failed", e))?
        {
            None => Ok(None),
            Some(sample) => {
                let value = *sample.payload();
                if value.layout_version() != LAYOUT_VERSION {
                    return Err(TopicError::SampleVersion {
                        service: self.service.clone(),
                        got: value.layout_version(),
                        expected: LAYOUT_VERSION,
                    });
                }
                Ok(Some(value))
            }
        }
    }

    /// Drains the queue and returns the newest sample and how many older ones
    /// were skipped.
    ///
    /// After a [`wait_readable`](Self::wait_readable) that found the queue
    /// empty, a doorbell moved by one ring since means one sample: it is
    /// returned without asking iceoryx2 for a second (an empty receive on
    /// the controller's path). A sample queued without a ring (history
    /// handed over on connecting) stays queued, and the next
    /// `wait_readable` returns at once for it.
    pub fn latest(&self) -> Result<Option<(T, usize)>, TopicError> {
        // (recorded only by a woken subscriber's wait, which has the bell)
        let one_ring = match (self.empty_at_seq.take(), &self.bell) {
            (Some(seen), Some(bell)) => bell.seq() == seen.wrapping_add(1),
            _ => false,
        };
        if one_ring {
            return Ok(self.receive()?.map(|v| (v, 0)));
        }
        let mut newest = None;
        let mut skipped = 0;
        while let Some(v) = self.receive()? {
            if newest.is_some() {
                skipped += 1;
            }
            newest = Some(v);
        }
        Ok(newest.map(|v| (v, skipped)))
    }

    /// Whether a sample is queued (no syscall: a shared-memory read).
    pub fn has_samples(&self) -> Result<bool, TopicError> {
        self.subscriber
            .has_samples()
            .map_err(|e| ipc_err(&self.service, "has_samples failed", e))
    }

    /// The listener, to attach to a WaitSet together with other sources
    /// (`None` for a polled subscriber).
    pub fn listener(&self) -> Option<&Listener<ipc::Service>> {
        self.listener.as_ref()
    }

    pub fn service(&self) -> &str {
        &self.service
    }
}
