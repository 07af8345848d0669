//! The launcher's supervisor: starts the process set, notices a dead
//! process (child exit), cleans the stale iceoryx2 resources it left,
//! restarts it with backoff, and records every event with its time.
//!
//! Children are this same executable run as `<exe> process <role> …`, so a
//! flight always runs one consistent build; the dedicated binaries
//! (`estimator`, `controller`, …) run the same code for deployments that
//! prefer one unit per process.

use std::fs::File;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use serde::Serialize;

use crate::error::CliError;
use ipc_types::monotonic_ns;

/// The processes of the stack.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    Sim,
    Ingest,
    Estimator,
    Controller,
    Actuator,
    /// The ground-station link (optional, `[telemetry] enabled`).
    Telemetry,
    /// The ULog flight log (optional, `[logger] enabled`).
    Logger,
}

impl Role {
    pub const PIPELINE: [Role; 4] = [
        Role::Ingest,
        Role::Estimator,
        Role::Controller,
        Role::Actuator,
    ];

    /// The dedicated binary of this role (services/src/bin/).
    pub fn binary(self) -> &'static str {
        match self {
            Role::Sim => "pixhawk_sim",
            other => other.name(),
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Role::Sim => "sim",
            Role::Ingest => "ingest",
            Role::Estimator => "estimator",
            Role::Controller => "controller",
            Role::Actuator => "actuator",
            Role::Telemetry => "telemetry",
            Role::Logger => "logger",
        }
    }
}

/// How to start one child.
#[derive(Debug, Clone)]
pub struct ChildSpec {
    pub role: Role,
    pub args: Vec<String>,
    /// stdout and stderr of the child go here (appended across restarts).
    pub log: PathBuf,
    /// Restart on exit (the pipeline); the sim's exit ends the flight instead.
    pub restart: bool,
    /// Run this executable (a dedicated process binary) instead of
    /// `<this executable> process <role>`.
    pub program: Option<PathBuf>,
}

#[derive(Debug, Clone, Serialize)]
pub struct SupervisorEvent {
    pub t_ns: u64,
    pub role: Role,
    pub what: EventKind,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum EventKind {
    Started {
        pid: u32,
    },
    Exited {
        code: Option<i32>,
        signal: Option<i32>,
    },
    Restarted {
        pid: u32,
        attempt: u32,
    },
    StaleNodesRemoved {
        count: u64,
    },
    RestartFailed {
        error: String,
    },
}

struct Slot {
    spec: ChildSpec,
    child: Option<Child>,
    restarts: u32,
    /// When a dead child may be started again.
    restart_at_ns: Option<u64>,
    backoff_ns: u64,
    exited: bool,
    /// When the running child started (its uptime resets the backoff).
    started_ns: u64,
    /// Appended to the arguments of a restart (not the first start).
    restart_args: Vec<String>,
}

pub struct Supervisor {
    exe: PathBuf,
    /// Used to remove the stale resources of dead children.
    node: Option<iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>>,
    slots: Vec<Slot>,
    pub events: Vec<SupervisorEvent>,
    stopping: bool,
}

const BACKOFF_FIRST_NS: u64 = 50_000_000;
const BACKOFF_MAX_NS: u64 = 2_000_000_000;
/// A child that ran this long before it died was healthy: its restart
/// backoff starts over (otherwise every later crash of a long flight waits
/// the maximum, while the actuator ramps the motors down).
const BACKOFF_RESET_AFTER_NS: u64 = 1_000_000_000;

impl Supervisor {
    pub fn new() -> std::io::Result<Self> {
        let node = flight_runtime::node::create(&format!("supervisor-{}", std::process::id()))
            .ok()
            .map(|(n, _)| n);
        Ok(Self {
            exe: std::env::current_exe()?,
            node,
            slots: vec![],
            events: vec![],
            stopping: false,
        })
    }

    /// A supervisor whose children are `<quadctl> process <role>`, for a
    /// caller that is not quadctl itself (the tests, the benchmark).
    pub fn with_quadctl(quadctl: &Path) -> std::io::Result<Self> {
        let mut sup = Self::new()?;
        sup.exe = quadctl.to_path_buf();
        Ok(sup)
    }

    fn command(&self, spec: &ChildSpec) -> std::io::Result<Command> {
        let log = File::options().create(true).append(true).open(&spec.log)?;
        let mut cmd = match &spec.program {
            Some(p) => Command::new(p),
            None => {
                let mut c = Command::new(&self.exe);
                c.arg("process").arg(spec.role.name());
                c
            }
        };
        // A child must not outlive the launcher (even a SIGKILLed one):
        // the kernel sends it SIGTERM when its parent dies.
        // SAFETY: prctl is async-signal-safe; nothing else runs in the child.
        unsafe {
            use std::os::unix::process::CommandExt;
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                Ok(())
            });
        }
        flight_runtime::node::keep_descriptors_private(&mut cmd);
        cmd.args(&spec.args)
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log);
        Ok(cmd)
    }

    /// Starts a child and keeps watching it.
    pub fn spawn(&mut self, spec: ChildSpec) -> std::io::Result<u32> {
        let child = self.command(&spec)?.spawn()?;
        let pid = child.id();
        self.events.push(SupervisorEvent {
            t_ns: monotonic_ns(),
            role: spec.role,
            what: EventKind::Started { pid },
        });
        self.slots.push(Slot {
            spec,
            child: Some(child),
            restarts: 0,
            restart_at_ns: None,
            backoff_ns: BACKOFF_FIRST_NS,
            exited: false,
            restart_args: Vec::new(),
            started_ns: monotonic_ns(),
        });
        Ok(pid)
    }

    pub fn pid(&self, role: Role) -> Option<u32> {
        self.slots
            .iter()
            .find(|s| s.spec.role == role)
            .and_then(|s| s.child.as_ref().map(Child::id))
    }

    /// Whether the child of `role` has exited and will not be restarted.
    pub fn finished(&self, role: Role) -> bool {
        self.slots
            .iter()
            .any(|s| s.spec.role == role && s.exited && !s.spec.restart)
    }

    pub fn restarts(&self, role: Role) -> u32 {
        self.slots
            .iter()
            .filter(|s| s.spec.role == role)
            .map(|s| s.restarts)
            .sum()
    }

    /// Arguments added when `role` is restarted (the estimator's warm
    /// start, kept current by [`WarmStartTracker`]).
    pub fn set_restart_args(&mut self, role: Role, args: Vec<String>) {
        for s in self.slots.iter_mut().filter(|s| s.spec.role == role) {
            s.restart_args = args.clone();
        }
    }

    /// Turns the restart of `role` off (it stays down after an exit, e.g. to
    /// let the autopilot's own failsafe act) or back on (a child that is
    /// down now starts at the next `poll`).
    pub fn set_restart(&mut self, role: Role, restart: bool) {
        let now = monotonic_ns();
        for s in self.slots.iter_mut().filter(|s| s.spec.role == role) {
            s.spec.restart = restart;
            if !restart {
                s.restart_at_ns = None;
            } else if s.child.is_none() && s.restart_at_ns.is_none() {
                s.restart_at_ns = Some(now);
            }
        }
    }

    /// Reaps exited children and restarts those due. Call often (each
    /// supervisor tick); never blocks.
    pub fn poll(&mut self) {
        let now = monotonic_ns();
        let mut removed_nodes = false;
        for i in 0..self.slots.len() {
            let exited = match self.slots[i].child.as_mut().map(|c| c.try_wait()) {
                Some(Ok(Some(status))) => Some(status),
                _ => None,
            };
            if let Some(status) = exited {
                use std::os::unix::process::ExitStatusExt;
                let slot = &mut self.slots[i];
                slot.child = None;
                slot.exited = true;
                self.events.push(SupervisorEvent {
                    t_ns: now,
                    role: slot.spec.role,
                    what: EventKind::Exited {
                        code: status.code(),
                        signal: status.signal(),
                    },
                });
                if now.saturating_sub(slot.started_ns) >= BACKOFF_RESET_AFTER_NS {
                    slot.backoff_ns = BACKOFF_FIRST_NS;
                }
                if slot.spec.restart && !self.stopping {
                    slot.restart_at_ns = Some(now + slot.backoff_ns);
                    slot.backoff_ns = (slot.backoff_ns * 2).min(BACKOFF_MAX_NS);
                }
            }
            let due = self.slots[i].restart_at_ns.is_some_and(|t| now >= t) && !self.stopping;
            if due {
                if !removed_nodes {
                    // The dead child's node and ports must go before its
                    // replacement opens the same services.
                    if let Some(node) = &self.node {
                        let n = flight_runtime::node::remove_dead_nodes(node);
                        if n > 0 {
                            self.events.push(SupervisorEvent {
                                t_ns: now,
                                role: self.slots[i].spec.role,
                                what: EventKind::StaleNodesRemoved { count: n },
                            });
                        }
                    }
                    removed_nodes = true;
                }
                let spec = self.slots[i].spec.clone();
                let restart_args = &self.slots[i].restart_args;
                let spawned = self
                    .command(&spec)
                    .and_then(|mut c| c.args(restart_args).spawn());
                match spawned {
                    Ok(child) => {
                        let slot = &mut self.slots[i];
                        slot.restarts += 1;
                        slot.restart_at_ns = None;
                        slot.exited = false;
                        self.events.push(SupervisorEvent {
                            t_ns: now,
                            role: spec.role,
                            what: EventKind::Restarted {
                                pid: child.id(),
                                attempt: slot.restarts,
                            },
                        });
                        slot.child = Some(child);
                        slot.started_ns = now;
                    }
                    Err(e) => {
                        let slot = &mut self.slots[i];
                        slot.restart_at_ns = Some(now + slot.backoff_ns);
                        self.events.push(SupervisorEvent {
                            t_ns: now,
                            role: spec.role,
                            what: EventKind::RestartFailed {
                                error: e.to_string(),
                            },
                        });
                    }
                }
            }
        }
    }

    /// Sends SIGKILL to one child (fault injection); the next `poll` sees it die.
    pub fn kill(&mut self, role: Role) -> bool {
        self.signal(role, libc::SIGKILL)
    }

    pub fn signal(&mut self, role: Role, sig: libc::c_int) -> bool {
        match self.pid(role) {
            // SAFETY: kill takes no pointers; the pid is our own child.
            Some(pid) => unsafe { libc::kill(pid as libc::pid_t, sig) == 0 },
            None => false,
        }
    }

    /// SIGTERM to every child, wait up to `grace`, then SIGKILL the rest.
    pub fn stop_all(&mut self, grace: Duration) {
        self.stopping = true;
        for s in &self.slots {
            if let Some(c) = &s.child {
                // SAFETY: as in `signal`.
                unsafe { libc::kill(c.id() as libc::pid_t, libc::SIGTERM) };
            }
        }
        let until = monotonic_ns() + grace.as_nanos() as u64;
        loop {
            self.poll();
            if self.slots.iter().all(|s| s.child.is_none()) || monotonic_ns() >= until {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        for s in &mut self.slots {
            if let Some(mut c) = s.child.take() {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        if self.slots.iter().any(|s| s.child.is_some()) {
            self.stop_all(Duration::from_millis(500));
        }
    }
}

/// Waits (up to `timeout`) for a file a child writes at start-up, e.g. the
/// simulated Pixhawk's link URL. Start-up only: not a loop of the pipeline.
pub fn wait_for_file(path: &Path, timeout: Duration) -> Option<String> {
    let until = monotonic_ns() + timeout.as_nanos() as u64;
    while monotonic_ns() < until {
        if let Ok(s) = std::fs::read_to_string(path) {
            if s.ends_with('\n') {
                return Some(s.trim().to_string());
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    None
}

/// The simulated Pixhawk's `--link-file`: the link URL the pipeline opens
/// and the command URL (empty where commands share the link), one a line.
pub fn wait_for_sim_urls(path: &Path, timeout: Duration) -> Option<(String, String)> {
    let text = wait_for_file(path, timeout)?;
    let mut lines = text.lines();
    let url = lines.next().unwrap_or_default().to_string();
    let command_url = lines.next().unwrap_or_default().to_string();
    Some((url, command_url))
}
/// Who must be subscribed before a simulated flight starts, besides the
/// pipeline stage that consumes each topic (estimator ← IMU, controller ←
/// attitude, actuator ← control).
#[derive(Debug, Clone, Copy)]
pub struct Wiring {
    /// Topic readers started with the flight (logger, telemetry): each
    /// reads the IMU, attitude and control topics.
    pub readers: usize,
    /// The launcher's own collector reads attitude and control, and the
    /// IMU where it records it.
    pub collector_reads_imu: bool,
}

impl Wiring {
    /// Subscribers each of the IMU, attitude and control topics must have.
    fn subscribers(self) -> [usize; 3] {
        let common = 1 + self.readers;
        [
            common + usize::from(self.collector_reads_imu),
            common + 1,
            common + 1,
        ]
    }
}

/// Waits until the IMU, attitude and control topics have their publisher and
/// every subscriber [`Wiring`] names, each counted: a reader that came
/// up first must not stand in for a stage that has not (a control sample sent
/// before the actuator subscribed is lost, since the topic keeps no history,
/// and a lockstep flight then waits out its first step).
pub fn wait_until_wired(
    node: &iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
    instance: &str,
    sup: &mut Supervisor,
    wiring: Wiring,
    timeout: Duration,
) -> Result<(), CliError> {
    use ipc_types::connections;
    let until = monotonic_ns() + timeout.as_nanos() as u64;
    let [imu, attitude, control] = wiring.subscribers();
    loop {
        let ok = |r: Result<(usize, usize), ipc_types::TopicError>, subs: usize| {
            r.is_ok_and(|(p, s)| p >= 1 && s >= subs)
        };
        let wired = ok(connections::<ipc_types::ImuSample>(node, instance), imu)
            && ok(
                connections::<ipc_types::AttitudeSample>(node, instance),
                attitude,
            )
            && ok(
                connections::<ipc_types::ControlSample>(node, instance),
                control,
            );
        if wired {
            return Ok(());
        }
        sup.poll();
        if monotonic_ns() > until || sup.finished(Role::Sim) {
            return Err(CliError::runtime(
                "the pipeline did not come up in time (see the *.log files in the run folder)",
            ));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Keeps the estimator's restart arguments on its latest valid estimate, so
/// a restarted estimator resumes from it (`--warm-start`,
/// [`flight_stages::estimator::WarmStart`]) instead of starting cold from an
/// accelerometer that reads the manoeuvre. Opened after the pipeline is
/// wired (it is one more attitude reader).
pub struct WarmStartTracker {
    attitude: ipc_types::TopicSubscriber<ipc_types::AttitudeSample>,
    latest: Option<flight_stages::estimator::WarmStart>,
}

impl WarmStartTracker {
    pub fn open(
        node: &iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
        instance: &str,
    ) -> Result<Self, CliError> {
        Ok(Self {
            attitude: ipc_types::TopicSubscriber::open_polled(node, instance, 256)
                .map_err(CliError::runtime)?,
            latest: None,
        })
    }

    /// Reads what the estimator published since the last call (call at least
    /// every 0.2 s) and hands the newest valid estimate to `sup`.
    pub fn update(&mut self, sup: &mut Supervisor) {
        let before = self.latest;
        while let Ok(Some(a)) = self.attitude.receive() {
            if let Some(w) = flight_stages::estimator::WarmStart::from_sample(&a) {
                self.latest = Some(w);
            }
        }
        if let Some(w) = self.latest.filter(|w| Some(*w) != before) {
            sup.set_restart_args(Role::Estimator, vec!["--warm-start".into(), w.to_arg()]);
        }
    }
}
