//! The launched pipeline: the four processes and the configured topic
//! readers (flight log, ground-station link) under the [`Supervisor`] until
//! SIGINT/SIGTERM, their restarts and a status line from their status
//! files.

use std::path::{Path, PathBuf};
use std::time::Duration;

use super::{CliError, LaunchArgs};
use flight_processes::common::read_status;
use flight_processes::supervisor::{ChildSpec, EventKind, Role, Supervisor, WarmStartTracker};
use flight_settings::config::Config;
use ipc_types::monotonic_ns;

/// Starts the pipeline set and keeps it running until SIGINT/SIGTERM.
pub(super) fn supervise(args: &LaunchArgs, config: &Config) -> Result<(), CliError> {
    let (node, _) = flight_runtime::node::create(&format!("launch-{}", std::process::id()))
        .map_err(CliError::runtime)?;
    let (run_dir, mut sup) = start(args, config, &node)?;
    // a restarted estimator resumes from the last estimate (one more reader)
    let mut warm = WarmStartTracker::open(&node, &config.instance())?;
    let started = monotonic_ns();
    let interval_ns = (args.status_interval_s * 1e9) as u64;
    let mut next_status = started + interval_ns;
    let mut events_seen = 0;
    // Under systemd (Type=notify, WatchdogSec=): ready once the children
    // run, then a watchdog ping from every turn of this loop that is due.
    let notifier = flight_runtime::sdnotify::Notifier::from_env();
    if let Some(n) = &notifier {
        let _ = n.notify("READY=1");
    }
    let mut next_ping = started;
    let mut notices = PilotNotices::default();
    let mut next_notice = started;
    while !flight_runtime::signals::stop_requested() {
        warm.update(&mut sup);
        sup.poll();
        if let Some((n, every)) = notifier
            .as_ref()
            .and_then(|n| n.watchdog_interval.map(|i| (n, i)))
        {
            let now = monotonic_ns();
            if now >= next_ping {
                next_ping = now + every.as_nanos() as u64;
                let _ = n.notify("WATCHDOG=1");
            }
        }
        for e in &sup.events[events_seen..] {
            if let Some(text) = event_text(e.role, &e.what) {
                println!(
                    "[{:7.1} s] {text}",
                    (e.t_ns.saturating_sub(started)) as f64 / 1e9
                );
            }
        }
        events_seen = sup.events.len();
        let now = monotonic_ns();
        if now >= next_notice {
            next_notice = now + NOTICE_POLL_NS;
            let c = read_status(&status_path(&run_dir, Role::Controller));
            let a = read_status(&status_path(&run_dir, Role::Actuator));
            let i = read_status(&status_path(&run_dir, Role::Ingest));
            let mut lines = notices.update(c.as_ref(), a.as_ref());
            lines.extend(notices.autopilot_texts(i.as_ref()));
            for line in lines {
                println!("[{:7.1} s] {line}", (now - started) as f64 / 1e9);
            }
        }
        if now >= next_status {
            next_status = now + interval_ns;
            println!(
                "[{:7.1} s] {}",
                (now - started) as f64 / 1e9,
                status_line(&run_dir, &sup)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    println!("stopping the pipeline");
    if let Some(n) = &notifier {
        let _ = n.notify("STOPPING=1");
    }
    sup.stop_all(Duration::from_secs(2));
    ipc_types::doorbell::remove_bells(&config.instance());
    let restarts: u32 = Role::PIPELINE.iter().map(|r| sup.restarts(*r)).sum();
    println!(
        "stopped after {:.1} s, {restarts} restart(s)",
        (monotonic_ns() - started) as f64 / 1e9
    );
    Ok(())
}

/// Writes the effective configuration into the run folder and spawns, under
/// a new supervisor, the enabled readers, the stages from the actuator up
/// and, once they are all subscribed, ingest.
fn start(
    args: &LaunchArgs,
    config: &Config,
    node: &iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
) -> Result<(PathBuf, Supervisor), CliError> {
    let run_dir = args.run_dir.clone().unwrap_or_else(|| {
        PathBuf::from("runs").join(format!("launch-{}", flight_runtime::run_stamp()))
    });
    std::fs::create_dir_all(&run_dir)
        .map_err(|e| CliError::context(run_dir.display().to_string(), e))?;
    let cfg_path = run_dir.join("config.toml");
    let mut effective = config.clone();
    // The children must share this instance even if QUAD_INSTANCE changes.
    effective.pipeline.instance = config.instance();
    std::fs::write(
        &cfg_path,
        toml::to_string(&effective).map_err(CliError::runtime)?,
    )
    .map_err(CliError::runtime)?;

    let mut sup = Supervisor::new().map_err(CliError::runtime)?;
    // The flight log and the ground-station link as `quadctl fly` starts
    // them (normal priority off the pipeline's core, [processes.logger],
    // [processes.telemetry], restarted with the same backoff), then the
    // stages from the actuator up, and ingest (the data) last, once every
    // reader and stage is subscribed: the log then holds every sample the
    // stages saw, and its replay reproduces the flight bit for bit.
    let readers = flight_processes::launch::readers(&effective, &run_dir);
    let n_readers = readers.len();
    let spawn = |sup: &mut Supervisor, role: Role, extra: Vec<String>| {
        let mut args = vec![
            "--config".to_string(),
            cfg_path.display().to_string(),
            "--status-file".into(),
            status_path(&run_dir, role).display().to_string(),
        ];
        args.extend(extra);
        sup.spawn(ChildSpec {
            role,
            args,
            log: run_dir.join(format!("{}.log", role.name())),
            restart: true,
            program: None,
        })
        .map(drop)
        .map_err(CliError::runtime)
    };
    for (role, extra) in readers {
        spawn(&mut sup, role, extra)?;
    }
    for role in Role::PIPELINE.iter().rev().filter(|r| **r != Role::Ingest) {
        spawn(&mut sup, *role, vec![])?;
    }
    if !wait_for_subscribers(node, &effective.instance(), n_readers, &mut sup) {
        println!(
            "warning: the stages and readers were not all subscribed after {} s; starting ingest anyway (the log may miss the first samples)",
            WIRING_TIMEOUT.as_secs()
        );
    }
    spawn(&mut sup, Role::Ingest, vec![])?;
    println!(
        "launched instance {:?} on {} ({:?}); logs and status in {}",
        effective.pipeline.instance,
        config.link.url,
        config.actuator.backend,
        run_dir.display()
    );
    Ok((run_dir, sup))
}

/// How long the launcher waits for the stages and readers to subscribe
/// before it starts ingest anyway (the vehicle flies without a full log).
const WIRING_TIMEOUT: Duration = Duration::from_secs(10);

/// Waits until the IMU, attitude and control topics each have their stage
/// (estimator, controller, actuator: each opens its input last, so its
/// input means the whole stage is up) and `readers` more subscribers;
/// false after [`WIRING_TIMEOUT`].
fn wait_for_subscribers(
    node: &iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
    instance: &str,
    readers: usize,
    sup: &mut Supervisor,
) -> bool {
    use ipc_types::{connections, AttitudeSample, ControlSample, ImuSample};
    let until = monotonic_ns() + WIRING_TIMEOUT.as_nanos() as u64;
    let enough = |r: Result<(usize, usize), ipc_types::TopicError>| {
        r.is_ok_and(|(_, subscribers)| subscribers > readers)
    };
    while monotonic_ns() < until && !flight_runtime::signals::stop_requested() {
        if enough(connections::<ImuSample>(node, instance))
            && enough(connections::<AttitudeSample>(node, instance))
            && enough(connections::<ControlSample>(node, instance))
        {
            return true;
        }
        sup.poll();
        std::thread::sleep(Duration::from_millis(10));
    }
    false
}

/// How often the console looks for new pilot notices (the stages write
/// their status files once a second).
const NOTICE_POLL_NS: u64 = 200_000_000;

/// What the pilot is told, from the controller's and the actuator's status
/// files: arming and disarming, each arm notice or refusal as it appears
/// (the controller's own words), and each change of the actuator's safe
/// state (a failsafe and its end).
#[derive(Debug, Default)]
pub(super) struct PilotNotices {
    armed: Option<bool>,
    arm_notices: Vec<String>,
    safe_state: Option<u32>,
    /// The autopilot's STATUSTEXTs (ingest's `autopilot_messages`) told so far.
    autopilot_texts_seen: usize,
}

impl PilotNotices {
    /// The autopilot's own words about arming (ArduPilot's "Arm: …",
    /// "PreArm: …", PX4's "Arming denied …"), as ingest recorded them.
    pub(super) fn autopilot_texts(&mut self, ingest: Option<&serde_json::Value>) -> Vec<String> {
        let Some(all) = ingest
            .and_then(|i| i.get("autopilot_messages"))
            .and_then(|v| v.as_array())
        else {
            return vec![];
        };
        if all.len() < self.autopilot_texts_seen {
            // a restarted ingest starts its list again
            self.autopilot_texts_seen = 0;
        }
        let new = all[self.autopilot_texts_seen..]
            .iter()
            .filter_map(|t| t.as_str())
            .filter(|t| {
                ["Arm", "PreArm", "arming", "Disarm"]
                    .iter()
                    .any(|w| t.contains(w))
            })
            .map(|t| format!("autopilot: {t}"))
            .collect();
        self.autopilot_texts_seen = all.len();
        new
    }

    /// The console lines for what changed since the last status files.
    pub(super) fn update(
        &mut self,
        controller: Option<&serde_json::Value>,
        actuator: Option<&serde_json::Value>,
    ) -> Vec<String> {
        let mut out = vec![];
        if let Some(c) = controller {
            if let Some(armed) = c.get("armed").and_then(|v| v.as_bool()) {
                // the first file sets the baseline; an armed one is news
                if self.armed.unwrap_or(false) != armed {
                    out.push(if armed { "ARMED" } else { "disarmed" }.to_string());
                }
                self.armed = Some(armed);
            }
            let now: Vec<String> = c
                .get("arm_notices")
                .and_then(|v| v.as_array())
                .map(|v| {
                    v.iter()
                        .filter_map(|x| x.as_str().map(str::to_string))
                        .collect()
                })
                .unwrap_or_default();
            for n in now.iter().filter(|n| !self.arm_notices.contains(n)) {
                out.push(format!("arming: {n}"));
            }
            self.arm_notices = now;
        }
        if let Some(state) = actuator
            .and_then(|a| a.get("safe_state"))
            .and_then(|v| v.as_u64())
        {
            let state = state as u32;
            if self.safe_state.is_some_and(|s| s != state) {
                out.push(format!("actuator {}", safe_state_name(state)));
            }
            self.safe_state = Some(state);
        }
        out
    }
}

fn safe_state_name(s: u32) -> &'static str {
    match s {
        ipc_types::safe_state::NOMINAL => "nominal",
        ipc_types::safe_state::HOLD => "HOLD",
        ipc_types::safe_state::RAMP_DOWN => "RAMP_DOWN",
        ipc_types::safe_state::DISARMED => "disarmed",
        _ => "?",
    }
}

fn status_path(run_dir: &Path, role: Role) -> PathBuf {
    run_dir.join(format!("{}.status.json", role.name()))
}

fn event_text(role: Role, e: &EventKind) -> Option<String> {
    let r = role.name();
    match e {
        EventKind::Started { pid } => Some(format!("{r} started (pid {pid})")),
        EventKind::Exited { code, signal } => Some(match (code, signal) {
            (Some(c), _) => format!("{r} exited with status {c}"),
            (_, Some(s)) => format!("{r} killed by signal {s}"),
            _ => format!("{r} exited"),
        }),
        EventKind::Restarted { pid, attempt } => {
            Some(format!("{r} restarted (pid {pid}, attempt {attempt})"))
        }
        EventKind::StaleNodesRemoved { count } => {
            Some(format!("removed {count} stale node(s) of {r}"))
        }
        EventKind::RestartFailed { error } => Some(format!("{r} could not be restarted: {error}")),
    }
}

/// One line from the status files the processes write.
fn status_line(run_dir: &Path, sup: &Supervisor) -> String {
    let get = |role: Role| read_status(&status_path(run_dir, role));
    let ingest = get(Role::Ingest);
    let actuator = get(Role::Actuator);
    let num = |v: &Option<serde_json::Value>, k: &str| {
        v.as_ref().and_then(|s| s.get(k)).and_then(|x| x.as_f64())
    };
    let link = match ingest
        .as_ref()
        .and_then(|s| s.get("connected"))
        .and_then(|x| x.as_bool())
    {
        Some(true) => "connected",
        Some(false) => "DISCONNECTED",
        None => "starting",
    };
    let readback = num(&ingest, "readback_flags").map_or("?", |f| {
        let f = f as u32;
        use ipc_types::readback_flags as rb;
        if f & rb::FAILSAFE != 0 {
            "FAILSAFE"
        } else if f & rb::WARNING != 0 {
            "WARNING"
        } else if f & rb::MISMATCH != 0 {
            "mismatch"
        } else if f & rb::MATCH != 0 {
            "ok"
        } else {
            "no commands"
        }
    });
    let state = num(&actuator, "safe_state").map_or("?", |s| safe_state_name(s as u32));
    let restarts: u32 = Role::PIPELINE.iter().map(|r| sup.restarts(*r)).sum();
    format!(
        "link {link}, IMU {:.0} Hz, reconnects {:.0} | actuator {state}, {:.0} commands, read-back {readback} | restarts {restarts}",
        num(&ingest, "imu_rate_hz").unwrap_or(0.0),
        num(&ingest, "reconnects").unwrap_or(0.0),
        num(&actuator, "commands_sent").unwrap_or(0.0),
    )
}
