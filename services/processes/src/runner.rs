//! The one loop of every pipeline stage process: configuration, signals,
//! CPU placement and priority, the iceoryx2 node, the status file, and the
//! wait. A topic-woken stage (estimator, controller, actuator: [`Stage`],
//! [`run_stage`]) gets its wake-up and output topics and, per wake-up, its
//! side inputs, its inputs and its output; a stage woken by an outside
//! link's bytes (ingest: [`Source`], [`run_source`]) gets the link opened,
//! read and reopened when it fails or the stage says so.
//!
//! A stage declares what it reads and writes ([`Stage::Input`],
//! [`Stage::Output`]), how queued inputs are taken ([`Take`]), when it must
//! run without input (its watchdog or failsafe deadline, [`Stage::wake_by_ns`])
//! and its steps; the runner owns everything else, so the three processes
//! cannot drift apart in how they wait, count errors or report.

use std::time::Duration;

use iceoryx2::prelude::{ipc, Node};
use ipc_types::{TopicPublisher, TopicSample, TopicSubscriber};
use serde::Serialize;

use super::common::{log, ProcessArgs, StatusFile};
use crate::error::CliError;
use flight_settings::config::{Config, WaitConfig};
use ipc_types::monotonic_ns;

/// How the queued inputs of one wake-up are handed to the stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Take {
    /// Every sample in order (the estimator integrates each IMU sample).
    Each,
    /// Only the newest; older ones are counted in `skipped_samples` (a
    /// controller acts on the newest attitude, a stale one is worthless).
    Newest,
}

/// What the runner counts for every stage (in its status file beside the
/// stage's own counters).
#[derive(Debug, Clone, Default, Serialize)]
pub struct RunCounters {
    pub receive_errors: u64,
    pub publish_errors: u64,
    /// iceoryx2 reported the input's publisher dead.
    pub publisher_dead_events: u64,
    /// Inputs skipped because a newer one was queued ([`Take::Newest`]).
    pub skipped_samples: u64,
    /// `spin_then_block`: inputs found while spinning, and spin windows that
    /// passed without one (then the stage blocked).
    pub spin_hits: u64,
    pub spin_misses: u64,
}

impl RunCounters {
    /// Counts a failed read; the first few are logged (a corrupt peer must
    /// not flood the log at 1 kHz).
    pub fn receive_error(&mut self, role: &str, e: &dyn std::fmt::Display) {
        self.receive_errors += 1;
        if self.receive_errors < 10 {
            log(role, &e.to_string());
        }
    }
}

/// Longest sleep of a stage without a deadline of its own (shutdown latency).
pub const IDLE_WAIT_NS: u64 = 100_000_000;

/// Opens a side input: a topic the stage polls, never waits on, holding
/// the last `depth` samples.
pub fn open_polled<T: TopicSample>(
    config: &Config,
    node: &Node<ipc::Service>,
    depth: usize,
) -> Result<TopicSubscriber<T>, CliError> {
    TopicSubscriber::open_polled(node, &config.instance(), depth).map_err(CliError::runtime)
}

/// Hands every queued sample of a polled topic to `f`, counting failed reads.
pub fn each<T: TopicSample>(
    sub: &TopicSubscriber<T>,
    role: &str,
    counters: &mut RunCounters,
    mut f: impl FnMut(&T),
) {
    loop {
        match sub.receive() {
            Ok(Some(s)) => f(&s),
            Ok(None) => return,
            Err(e) => counters.receive_error(role, &e),
        }
    }
}

/// Hands the newest queued sample of a polled topic to `f`, if one came,
/// counting failed reads.
pub fn newest<T: TopicSample>(
    sub: &TopicSubscriber<T>,
    role: &str,
    counters: &mut RunCounters,
    f: impl FnOnce(&T),
) {
    match sub.latest() {
        Ok(Some((s, _))) => f(&s),
        Ok(None) => {}
        Err(e) => counters.receive_error(role, &e),
    }
}

/// Applies the newest live parameter set, if one is published: a new set
/// applies from this cycle on ([`log_params`] says what became of it).
pub fn newest_params<E: std::fmt::Display>(
    sub: &TopicSubscriber<ipc_types::ParamSample>,
    role: &str,
    counters: &mut RunCounters,
    apply: impl FnOnce(&ipc_types::ParamSample) -> Result<bool, E>,
) {
    newest(sub, role, counters, |p| {
        log_params(role, p.revision, apply(p))
    });
}

/// Logs what became of a live parameter set: applied or refused (nothing
/// when it was the set already in use).
pub fn log_params<E: std::fmt::Display>(role: &str, revision: u64, outcome: Result<bool, E>) {
    match outcome {
        Ok(true) => log(role, &format!("parameters revision {revision} applied")),
        Ok(false) => {}
        Err(e) => log(
            role,
            &format!("parameters revision {revision} refused: {e}"),
        ),
    }
}

/// One pipeline stage as a process. Methods other than [`Stage::open`] and
/// [`Stage::status`] run inside the 1 kHz cycle: no allocation, no logging
/// except on rare events.
pub trait Stage: Sized {
    /// The process's role (log prefix, node name, status `role`).
    const ROLE: &'static str;
    /// The topic that wakes the stage.
    type Input: TopicSample;
    /// The topic it publishes, one sample per step that returns one.
    type Output: TopicSample;
    /// The stage's own status-file fields.
    type Status: Serialize;
    const TAKE: Take;
    /// Queue length of the input subscription.
    const INPUT_BUFFER: usize = 4;

    /// Builds the stage and opens its side inputs (polled topics, links).
    fn open(config: &Config, node: &Node<ipc::Service>) -> Result<Self, CliError>;
    /// The process's own arguments beyond the configuration (the
    /// estimator's `--warm-start`); none by default.
    fn start_args(&mut self, _args: &ProcessArgs) -> Result<(), CliError> {
        Ok(())
    }
    /// A rare event of the step just run to log once (after its output is
    /// out; the estimator's velocity aiding engaged or lost).
    fn notice(&mut self) -> Option<String> {
        None
    }
    /// The latest time the stage must run even without input (watchdog,
    /// failsafe); `now_ns` + [`IDLE_WAIT_NS`] when it has none.
    fn wake_by_ns(&self, now_ns: u64) -> u64 {
        now_ns + IDLE_WAIT_NS
    }
    /// Side inputs, read at every wake-up, never waited on (parameters, RC,
    /// read-back).
    fn poll(&mut self, counters: &mut RunCounters);
    /// One input (`skipped` older ones dropped before it); the output to
    /// publish, stamped with the stage's hop time.
    fn on_input(&mut self, input: &Self::Input, skipped: usize) -> Option<Self::Output>;
    /// After the inputs of a wake-up (`got`: there was at least one;
    /// `wake_by_ns`: the deadline this wait had): the watchdog's or the
    /// failsafe's output when the deadline passed without input.
    fn after_inputs(&mut self, got: bool, wake_by_ns: u64) -> Option<Self::Output> {
        let _ = (got, wake_by_ns);
        None
    }
    /// The stage's status fields, brought up to date.
    fn status(&mut self) -> &Self::Status;
}

/// `pipeline.wait`: how the runner waits for the next input.
struct Waiter {
    wait: WaitConfig,
    period_ns: u64,
    window_ns: u64,
    /// When the last input was found (its successor is due a period later).
    last_input_ns: Option<u64>,
}

impl Waiter {
    fn new(config: &Config) -> Self {
        Self {
            wait: config.pipeline.wait,
            period_ns: (1e9 / config.pipeline.imu_rate_hz) as u64,
            window_ns: (config.pipeline.spin_window_us * 1e3) as u64,
            last_input_ns: None,
        }
    }

    /// Returns at once when an input is queued (one taken per pass, so the
    /// rest of a burst lands here), else when one is or `wake_by_ns` has
    /// come (`now_ns`: the time the deadline was computed at). The
    /// notifications are left for the runner to drain after the step.
    fn wait<T: TopicSample>(
        &self,
        input: &TopicSubscriber<T>,
        now_ns: u64,
        wake_by_ns: u64,
        counters: &mut RunCounters,
    ) -> Result<(), ipc_types::TopicError> {
        // The first sleep is timed from `now_ns` (a clock read fewer on the
        // path; it is taken just before).
        let mut now = Some(now_ns);
        let mut sleep = |until: u64| {
            let now = now.take().unwrap_or_else(monotonic_ns);
            input.wait_readable(Duration::from_nanos(until.saturating_sub(now)))
        };
        match self.wait {
            WaitConfig::Block => sleep(wake_by_ns),
            WaitConfig::Spin => {
                spin(input, wake_by_ns)?;
                Ok(())
            }
            WaitConfig::SpinThenBlock => {
                // Spin only around the input's expected arrival; when inputs
                // stop, the window passes and the stage blocks until its
                // deadline.
                if let Some(last) = self.last_input_ns {
                    let due = last + self.period_ns;
                    let (from, to) = (due.saturating_sub(self.window_ns), due + self.window_ns);
                    if monotonic_ns() < to {
                        sleep(from.min(wake_by_ns))?;
                        if input.has_samples()? {
                            return Ok(());
                        }
                        if spin(input, to.min(wake_by_ns))? {
                            counters.spin_hits += 1;
                            return Ok(());
                        }
                        counters.spin_misses += 1;
                    }
                }
                sleep(wake_by_ns)
            }
        }
    }
}

/// Busy-waits (a shared-memory read per turn, no syscall) until an input is
/// queued (true) or `until_ns` has come (false).
fn spin<T: TopicSample>(
    input: &TopicSubscriber<T>,
    until_ns: u64,
) -> Result<bool, ipc_types::TopicError> {
    loop {
        if input.has_samples()? {
            return Ok(true);
        }
        if monotonic_ns() >= until_ns {
            return Ok(false);
        }
        std::hint::spin_loop();
    }
}

/// The status file: role, the runner's counters, the stage's fields.
#[derive(Serialize)]
struct StatusDoc<'a, T: Serialize> {
    role: &'static str,
    #[serde(flatten)]
    run: &'a RunCounters,
    #[serde(flatten)]
    stage: &'a T,
}

impl<'a, T: Serialize> StatusDoc<'a, T> {
    fn of<S: Stage<Status = T>>(stage: &'a mut S, run: &'a RunCounters) -> Self {
        Self {
            role: S::ROLE,
            run,
            stage: stage.status(),
        }
    }
}

/// What every process does first: its configuration, the stop signals and
/// its iceoryx2 node (cleaning up the nodes of dead processes). All at
/// normal priority: see [`enter_real_time`].
pub fn start(
    role: &'static str,
    args: &ProcessArgs,
) -> Result<(Config, Node<ipc::Service>), CliError> {
    let config = args.load_config()?;
    flight_runtime::signals::install();
    if config.processes.of(role).is_none() {
        return Err(CliError::Usage(format!(
            "{role} has no [processes.{role}] section"
        )));
    }
    let (node, removed) = flight_runtime::node::create(&format!("{role}-{}", std::process::id()))
        .map_err(CliError::runtime)?;
    if removed > 0 {
        log(role, &format!("removed {removed} dead node(s)"));
    }
    Ok((config, node))
}

/// The CPU placement and priority of `[processes.<role>]`, taken once the
/// process has opened everything it uses: the set-up of a restarted stage
/// (its node, its services, locking the memory mapped so far) runs at
/// normal priority, so it cannot hold off the stages below it on the
/// pipeline's core. (Measured: the kill flight's actuator sends at the
/// same gaps either way on this machine, 20–31 ms around a restart; the
/// order is the one a real-time process should have, not a fix of that.)
pub fn enter_real_time(role: &'static str, config: &Config) {
    let Some(placement) = config.processes.of(role) else {
        return;
    };
    for w in flight_runtime::rt::apply(placement).warnings {
        log(role, &w);
    }
    if let Ok(us) = u32::try_from(config.pipeline.cpu_wakeup_latency_us) {
        if placement.priority > 0 {
            if let Err(w) = flight_runtime::rt::hold_cpu_wakeup_latency(us) {
                log(role, &w);
            }
        }
    }
}

/// Runs stage `S` as this process until SIGINT/SIGTERM.
pub fn run_stage<S: Stage>(args: &ProcessArgs) -> Result<(), CliError> {
    let (config, node) = start(S::ROLE, args)?;
    let instance = config.instance();
    let wake = config.pipeline.wake.into();
    // The input last: a launcher that sees this stage subscribed to it
    // (`wait_until_wired`) knows its side inputs and output are open too.
    let mut stage = S::open(&config, &node)?;
    stage.start_args(args)?;
    let output = TopicPublisher::<S::Output>::open_with(&node, &instance, wake)
        .map_err(CliError::runtime)?;
    let input = TopicSubscriber::<S::Input>::open_with(&node, &instance, S::INPUT_BUFFER, wake)
        .map_err(CliError::runtime)?;
    enter_real_time(S::ROLE, &config);
    let mut counters = RunCounters::default();
    let mut status_file = StatusFile::new(args.status_file.as_deref());
    let publish = |out: Option<S::Output>, counters: &mut RunCounters| {
        if let Some(out) = out {
            if output.publish(&out).is_err() {
                counters.publish_errors += 1;
            }
        }
    };

    let mut waiter = Waiter::new(&config);
    while !flight_runtime::signals::stop_requested() {
        // Between a step's publish and the next stage's wake-up only this
        // runs (the next stage has the lower priority on the shared core):
        // one clock read and one queue check before the sleep.
        let now_ns = monotonic_ns();
        let wake_by_ns = stage.wake_by_ns(now_ns);
        waiter
            .wait(&input, now_ns, wake_by_ns, &mut counters)
            .map_err(CliError::runtime)?;
        let found_ns = monotonic_ns();
        stage.poll(&mut counters);
        let mut got = false;
        match S::TAKE {
            // One sample per pass: the wait returns at once for the next of
            // a burst, so no empty receive follows each publish.
            Take::Each => match input.receive() {
                Ok(Some(s)) => {
                    got = true;
                    let out = stage.on_input(&s, 0);
                    publish(out, &mut counters);
                }
                Ok(None) => {}
                Err(e) => counters.receive_error(S::ROLE, &e),
            },
            Take::Newest => match input.latest() {
                Ok(Some((s, skipped))) => {
                    got = true;
                    counters.skipped_samples += skipped as u64;
                    let out = stage.on_input(&s, skipped);
                    publish(out, &mut counters);
                }
                Ok(None) => {}
                Err(e) => counters.receive_error(S::ROLE, &e),
            },
        }
        if got {
            waiter.last_input_ns = Some(found_ns);
        }
        let out = stage.after_inputs(got, wake_by_ns);
        publish(out, &mut counters);
        if let Some(n) = stage.notice() {
            log(S::ROLE, &n);
        }
        // The step's output is out: now the notifications (off the latency
        // path; `ipc_cost` measures 2.3 µs for an empty drain).
        if input
            .drain_events()
            .map_err(CliError::runtime)?
            .publisher_dead
        {
            counters.publisher_dead_events += 1;
            log(
                S::ROLE,
                &format!("the publisher of {} died", input.service()),
            );
        }
        if status_file.due(found_ns) {
            status_file.write_later(found_ns, &StatusDoc::of(&mut stage, &counters));
        }
    }
    status_file.write(monotonic_ns(), &StatusDoc::of(&mut stage, &counters));
    Ok(())
}

/// What a [`Source`] has due before its next read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SourceDue {
    /// Write the status file now (the stage's housekeeping ran).
    pub write_status: bool,
    /// Drop the link and reopen it (why: the peer fell silent, …).
    pub reconnect: Option<String>,
    /// How long the read may wait for bytes, ns.
    pub wait_ns: u64,
}

/// The outside link a [`Source`] reads: bytes, waiting at most `timeout`
/// for the first (0: nothing came).
pub trait ByteLink {
    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> std::io::Result<usize>;
}

impl ByteLink for flight_link::Link {
    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> std::io::Result<usize> {
        flight_link::Link::recv(self, buf, timeout)
    }
}

/// How long a source waits before it retries a link that did not open.
pub const RECONNECT_WAIT_NS: u64 = 1_000_000_000;

/// A stage woken by an outside link's bytes instead of a topic (ingest and
/// the autopilot link). Its steps run in the 1 kHz cycle except
/// [`Source::open`], [`Source::connect`] and [`Source::status`].
pub trait Source: Sized {
    const ROLE: &'static str;
    type Link: ByteLink;
    /// The status file's document (with its own `role`).
    type Status: Serialize;

    /// Builds the stage and opens its topics.
    fn open(config: &Config, node: &Node<ipc::Service>) -> Result<Self, CliError>;
    /// Opens the link (at `now_ns`) or says why not (retried after
    /// [`RECONNECT_WAIT_NS`]).
    fn connect(&mut self, now_ns: u64) -> Result<Self::Link, String>;
    /// Timers due before the next read (heartbeats, stream requests, the
    /// silence watch).
    fn before_read(&mut self, link: &mut Self::Link, now_ns: u64) -> SourceDue;
    /// Bytes read from the link at `rx_ns`.
    fn on_bytes(&mut self, link: &mut Self::Link, bytes: &[u8], rx_ns: u64);
    /// The link is down: `why` it was dropped (None: it did not open).
    fn disconnected(&mut self, why: Option<String>);
    /// The stage's status, brought up to date.
    fn status(&mut self) -> &Self::Status;
}

/// Runs source stage `S` as this process until SIGINT/SIGTERM: opens the
/// link, reads it, and reopens it when a read fails or the stage asks.
pub fn run_source<S: Source>(args: &ProcessArgs) -> Result<(), CliError> {
    let (config, node) = start(S::ROLE, args)?;
    let mut stage = S::open(&config, &node)?;
    enter_real_time(S::ROLE, &config);
    let mut status_file = StatusFile::new(args.status_file.as_deref());
    let mut buf = [0u8; 4096];
    while !flight_runtime::signals::stop_requested() {
        let mut link = match stage.connect(monotonic_ns()) {
            Ok(l) => l,
            Err(e) => {
                stage.disconnected(None);
                log(S::ROLE, &format!("{e}; retrying in 1 s"));
                status_file.write(monotonic_ns(), stage.status());
                flight_runtime::ticker::sleep_until(monotonic_ns() + RECONNECT_WAIT_NS);
                continue;
            }
        };
        let why = loop {
            if flight_runtime::signals::stop_requested() {
                break None;
            }
            let now = monotonic_ns();
            let due = stage.before_read(&mut link, now);
            if due.write_status {
                status_file.write_later(now, stage.status());
            }
            if due.reconnect.is_some() {
                break due.reconnect;
            }
            match link.recv(&mut buf, Duration::from_nanos(due.wait_ns)) {
                Ok(0) => {}
                Ok(n) => stage.on_bytes(&mut link, &buf[..n], monotonic_ns()),
                Err(e) => {
                    log(S::ROLE, &format!("link error: {e}; reconnecting"));
                    break Some(format!("link error: {e}"));
                }
            }
        };
        if why.is_some() {
            stage.disconnected(why);
        }
    }
    status_file.write(monotonic_ns(), stage.status());
    Ok(())
}
