//! Start-up refusals and leftovers: a pipeline process given an
//! out-of-range gain or an unknown key, or started against a topic created
//! with another sample layout, must refuse to run with a message naming
//! what is wrong; a sample of another layout version is refused and
//! counted; the shared memory and dead nodes of a killed run must not stop
//! the next start on the same instance.

use std::any::Any;
use std::os::unix::process::CommandExt;
use std::process::{Command, Stdio};
use std::time::Duration;

use iceoryx2::prelude::*;
use ipc_types::{
    imu_valid, AttitudeSample, ImuSample, Topic, TopicPublisher, TopicSample, TopicSubscriber,
    LAYOUT_VERSION, QUEUE_DEEPEST,
};

use super::analysis::{Report, Trial};
use super::campaign::{flight_config, Options};
use super::flight::{Flight, FlightError, FlightSpec};
use flight_processes::common::read_status;
use flight_processes::supervisor::Role;
use flight_settings::config::Config;
use ipc_types::monotonic_ns;

/// A process run to completion: exit code and stderr.
#[derive(Debug, Clone)]
pub struct Refusal {
    pub what: String,
    pub code: Option<i32>,
    pub stderr: String,
}

fn err(what: &str) -> impl FnOnce(std::io::Error) -> FlightError + '_ {
    move |source| FlightError::Io {
        what: what.to_string(),
        source,
    }
}

/// Runs `exe process <role> <args>` with a 20 s limit.
pub fn run_process(
    exe: &std::path::Path,
    role: Role,
    args: &[String],
) -> Result<Refusal, FlightError> {
    let mut child = Command::new(exe)
        .arg("process")
        .arg(role.name())
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(err("spawn"))?;
    let until = monotonic_ns() + 20_000_000_000;
    loop {
        if child.try_wait().map_err(err("wait"))?.is_some() {
            break;
        }
        if monotonic_ns() > until {
            let _ = child.kill();
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let out = child.wait_with_output().map_err(err("wait"))?;
    Ok(Refusal {
        what: format!("{} {}", role.name(), args.join(" ")),
        code: out.status.code(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    })
}

/// The gentle placement for short-lived checks (no SCHED_FIFO, any core).
fn gentle(role: Role) -> Vec<String> {
    vec![
        "--set".into(),
        format!("processes.{}.priority=0", role.name()),
        "--set".into(),
        format!("processes.{}.core=-1", role.name()),
    ]
}

/// A configuration file with one key changed (or added), as TOML text.
fn config_with(c: &Config, table: &str, key: &str, value: toml::Value) -> String {
    let mut v = toml::Value::try_from(c).expect("config serialises");
    if let Some(t) = v.get_mut(table).and_then(|t| t.as_table_mut()) {
        t.insert(key.to_string(), value);
    }
    toml::to_string(&v).expect("TOML")
}

macro_rules! foreign_sample {
    ($name:ident, $type_name:literal, $topic:expr) => {
        /// A stand-in for a sample of another build: the same type name, other fields.
        #[repr(C)]
        #[derive(Debug, Clone, Copy, Default, ZeroCopySend)]
        #[type_name($type_name)]
        pub struct $name {
            pub layout_version: u32,
            pub flags: u32,
            pub values: [f32; 3],
        }

        impl TopicSample for $name {
            const TOPIC: Topic = $topic;
            fn layout_fingerprint() -> u64 {
                0x0bad_1a70
            }
            fn layout_version(&self) -> u32 {
                self.layout_version
            }
        }
    };
}

foreign_sample!(ForeignImu, "quad.ImuSample.v1", Topic::Imu);
foreign_sample!(ForeignAttitude, "quad.AttitudeSample.v1", Topic::Attitude);
foreign_sample!(ForeignControl, "quad.ControlSample.v1", Topic::Control);

/// Config refusals, foreign layouts and a foreign layout version.
pub fn refusals(o: &Options) -> Result<Report, FlightError> {
    let dir = o.dir.join("refusals");
    std::fs::create_dir_all(&dir).map_err(err("refusals dir"))?;
    let mut report = Report::default();
    let base = Config::default_config();
    // (what, the key the message must name, the arguments)
    let bad_file = dir.join("unknown-key.toml");
    std::fs::write(
        &bad_file,
        config_with(
            &base,
            "actuator",
            "input_deadline_mss",
            toml::Value::Float(20.0),
        ),
    )
    .map_err(err("write config"))?;
    let range_file = dir.join("out-of-range.toml");
    std::fs::write(
        &range_file,
        config_with(&base, "actuator", "hold_ms", toml::Value::Float(-5.0)),
    )
    .map_err(err("write config"))?;
    let cases: Vec<(&str, &str, Vec<String>)> = vec![
        (
            "--set out-of-range gain",
            "controller.pd.alpha",
            vec!["--set".into(), "controller.pd.alpha=-1".into()],
        ),
        (
            "--set unknown key",
            "controller.pd.alpha_typo",
            vec!["--set".into(), "controller.pd.alpha_typo=1".into()],
        ),
        (
            "config file, unknown key",
            "input_deadline_mss",
            vec!["--config".into(), bad_file.display().to_string()],
        ),
        (
            "config file, out of range",
            "actuator.hold_ms",
            vec!["--config".into(), range_file.display().to_string()],
        ),
    ];
    for role in Role::PIPELINE {
        for (what, key, args) in &cases {
            let r = run_process(&o.exe, role, args)?;
            let mut t = Trial::new("config: out-of-range gain, unknown key", 0);
            t.detected = r.code == Some(2) && r.stderr.contains(key);
            t.recovered = t.detected;
            t.detail = format!(
                "{} ({what}): exit {:?}, {}",
                role.name(),
                r.code,
                r.stderr
                    .lines()
                    .find(|l| l.contains(key))
                    .or(r.stderr.lines().last())
                    .unwrap_or("")
                    .trim()
            );
            report.trials.push(t);
        }
    }
    // Foreign layouts: each process refuses its input topic (the ingest its
    // output), each in an instance of its own where only that topic is foreign.
    let base_inst = flight_config(&base, "layout", false, 10.0)
        .pipeline
        .instance;
    let (node, _) = flight_runtime::node::create(&format!("faults-layout-{}", std::process::id()))
        .map_err(|e| FlightError::Start(e.to_string()))?;
    let ts = |e: ipc_types::TopicError| FlightError::Start(e.to_string());
    type Open = fn(&Node<ipc::Service>, &str) -> Result<Box<dyn Any>, ipc_types::TopicError>;
    let cases: [(Role, &str, Open); 4] = [
        (Role::Ingest, "imu", foreign::<ForeignImu>),
        (Role::Estimator, "imu", foreign::<ForeignImu>),
        (Role::Controller, "attitude", foreign::<ForeignAttitude>),
        (Role::Actuator, "control", foreign::<ForeignControl>),
    ];
    for (role, topic, open_foreign) in cases {
        let inst = format!("{base_inst}-{}", role.name());
        // Dropped last: these trials' stages never remove their doorbells.
        let _bells = ipc_types::doorbell::BellsGuard::new(&inst);
        let _foreign = open_foreign(&node, &inst).map_err(ts)?;
        let mut args = vec![
            "--set".to_string(),
            format!("pipeline.instance={inst:?}"),
            "--set".into(),
            "link.url=\"serial:/dev/null:921600\"".into(),
        ];
        args.extend(gentle(role));
        let r = run_process(&o.exe, role, &args)?;
        let mut t = Trial::new("topic: foreign sample layout", 0);
        let service = format!("{inst}/{topic}");
        t.detected = r.code == Some(1)
            && r.stderr.contains("layout mismatch")
            && r.stderr.contains(&service);
        t.recovered = t.detected;
        t.detail = format!(
            "{}: exit {:?}, {}",
            role.name(),
            r.code,
            r.stderr.lines().last().unwrap_or("").trim()
        );
        report.trials.push(t);
    }
    report.trials.push(version_check(o, &dir)?);
    Ok(report)
}

/// A publisher of a foreign layout on `T`'s topic, kept open while it lives.
fn foreign<T: ipc_types::TopicSample>(
    node: &Node<ipc::Service>,
    instance: &str,
) -> Result<Box<dyn Any>, ipc_types::TopicError> {
    Ok(Box::new(TopicPublisher::<T>::open(node, instance)?))
}

/// Samples of another layout version into a running estimator: refused,
/// counted, never estimated from.
fn version_check(o: &Options, dir: &std::path::Path) -> Result<Trial, FlightError> {
    let inst = flight_config(&Config::default_config(), "version", false, 10.0)
        .pipeline
        .instance;
    // Dropped last: these trials' stages never remove their doorbells.
    let _bells = ipc_types::doorbell::BellsGuard::new(&inst);
    let (node, _) = flight_runtime::node::create(&format!("faults-version-{}", std::process::id()))
        .map_err(|e| FlightError::Start(e.to_string()))?;
    let ts = |e: ipc_types::TopicError| FlightError::Start(e.to_string());
    let publ = TopicPublisher::<ImuSample>::open(&node, &inst).map_err(ts)?;
    let att =
        TopicSubscriber::<AttitudeSample>::open_polled(&node, &inst, QUEUE_DEEPEST).map_err(ts)?;
    let status = dir.join("estimator.status.json");
    let mut args = vec![
        "process".to_string(),
        "estimator".into(),
        "--set".into(),
        format!("pipeline.instance={inst:?}"),
        "--set".into(),
        "estimator.watchdog=false".into(),
        "--status-file".into(),
        status.display().to_string(),
    ];
    args.extend(gentle(Role::Estimator));
    let mut child = Command::new(&o.exe)
        .args(&args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.join("estimator.log")).map_err(err("log"))?)
        .spawn()
        .map_err(err("spawn estimator"))?;
    let until = monotonic_ns() + 20_000_000_000;
    while !ipc_types::connections::<ImuSample>(&node, &inst).is_ok_and(|(_, s)| s >= 1) {
        if monotonic_ns() > until {
            let _ = child.kill();
            return Err(FlightError::Start("the estimator did not come up".into()));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    // Let it reach its loop, then pace the samples well within its queue:
    // 2 ms apart, and never more than 8 good ones ahead of its outputs (an
    // estimator at normal priority held off for 64 ms by the real-time
    // flights beside it would otherwise lose the oldest of its 32).
    std::thread::sleep(Duration::from_millis(300));
    let (mut good, mut bad, mut outputs) = (0u64, 0u64, 0u64);
    for k in 0..200u64 {
        let give_up = monotonic_ns() + 2_000_000_000;
        while good > outputs + 8 && monotonic_ns() < give_up {
            while let Ok(Some(_)) = att.receive() {
                outputs += 1;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
        let foreign = k % 4 == 3;
        let s = ImuSample {
            layout_version: if foreign {
                LAYOUT_VERSION + 1
            } else {
                LAYOUT_VERSION
            },
            valid: imu_valid::GYRO | imu_valid::ACCEL,
            accel_m_s2: [0.0, 0.0, -9.81],
            trace: ipc_types::Trace {
                imu_seq: k,
                sensor_time_us: 1_000_000 + 1000 * k,
                ..ipc_types::Trace::default()
            },
            ..ImuSample::default()
        };
        let _ = publ.publish(&s);
        if foreign {
            bad += 1;
        } else {
            good += 1;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    std::thread::sleep(Duration::from_millis(300));
    while let Ok(Some(_)) = att.receive() {
        outputs += 1;
    }
    // SIGTERM: it writes its status at exit.
    // SAFETY: kill takes no pointers; the pid is our child's.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
    let _ = child.wait();
    let st = read_status(&status).unwrap_or_default();
    let errors = st["receive_errors"].as_u64().unwrap_or(0);
    let samples = st["counters"]["samples"].as_u64().unwrap_or(0);
    let log = std::fs::read_to_string(dir.join("estimator.log")).unwrap_or_default();
    let mut t = Trial::new("topic: foreign layout version", 0);
    t.lost = bad;
    t.reported = errors == bad;
    t.detected = errors == bad && log.contains("layout version");
    t.recovered = samples == good && outputs == good;
    t.detail = format!(
        "{bad} samples of version {} refused ({errors} receive errors), {samples} of {good} good ones estimated, {outputs} attitudes",
        LAYOUT_VERSION + 1
    );
    Ok(t)
}

/// Dead nodes whose name ends in one of `pids`.
fn dead_nodes_of(pids: &[u32]) -> Vec<String> {
    let (_, dead) = flight_runtime::node::list_nodes();
    dead.into_iter()
        .filter(|n| {
            n.rsplit('-')
                .next()
                .and_then(|p| p.parse::<u32>().ok())
                .is_some_and(|p| pids.contains(&p))
        })
        .collect()
}

fn children_of(pid: u32) -> Vec<u32> {
    std::fs::read_to_string(format!("/proc/{pid}/task/{pid}/children"))
        .unwrap_or_default()
        .split_whitespace()
        .filter_map(|p| p.parse().ok())
        .collect()
}

/// A `quadctl fly` killed with SIGKILL (its whole process group) leaves
/// shared memory and dead nodes; the next start on the same instance
/// cleans them and flies.
pub fn stale_shared_memory(o: &Options) -> Result<Report, FlightError> {
    let dir = o.dir.join("stale");
    let runs = dir.join("runs");
    std::fs::create_dir_all(&runs).map_err(err("stale dir"))?;
    let log = std::fs::File::create(dir.join("fly.log")).map_err(err("fly log"))?;
    let mut fly = Command::new(&o.exe)
        .args([
            "fly",
            "--quiet",
            "--no-plots",
            "--duration-s",
            "60",
            "--runs-dir",
        ])
        .arg(&runs)
        .stdin(Stdio::null())
        .stdout(log.try_clone().map_err(err("fly log"))?)
        .stderr(log)
        .process_group(0)
        .spawn()
        .map_err(err("spawn fly"))?;
    let pgid = fly.id() as i32;
    let kill_group = || {
        // SAFETY: kill takes no pointers; the group is our child's.
        unsafe { libc::kill(-pgid, libc::SIGKILL) };
    };
    let until = monotonic_ns() + 40_000_000_000;
    let run = loop {
        let run = std::fs::read_dir(&runs)
            .ok()
            .and_then(|mut d| d.next())
            .and_then(|e| e.ok())
            .map(|e| e.path());
        let flying = run.as_ref().is_some_and(|r| {
            read_status(&r.join("actuator.status.json"))
                .and_then(|s| s["commands_sent"].as_u64())
                .is_some_and(|n| n > 500)
        });
        if flying {
            break run;
        }
        if monotonic_ns() > until || fly.try_wait().ok().flatten().is_some() {
            kill_group();
            let _ = fly.wait();
            return Err(FlightError::Start(format!(
                "quadctl fly did not come up (see {})",
                dir.display()
            )));
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let run = run.expect("a run folder");
    let mut pids = children_of(fly.id());
    pids.push(fly.id());
    let t_kill = monotonic_ns();
    kill_group();
    let _ = fly.wait();
    // the group's children are reaped by init; wait until they are gone
    std::thread::sleep(Duration::from_millis(300));
    let stale = dead_nodes_of(&pids);
    let mut c =
        Config::load(&run.join("config.toml")).map_err(|e| FlightError::Start(e.to_string()))?;
    let instance = c.pipeline.instance.clone();
    c = flight_config(&c, "stale", false, 3600.0);
    c.pipeline.instance = instance.clone();
    let mut f = Flight::start(&FlightSpec {
        exe: o.exe.clone(),
        dir: dir.join("restart"),
        config: c.clone(),
        lockstep: false,
        truth_log: None,
        record_imu: false,
        readers: false,
    })?;
    let flew = f.pump_until(Duration::from_secs(20), |f| {
        f.data.actuator.len() > 1000
            && f.data
                .attitude
                .last()
                .is_some_and(|a| a.status & ipc_types::attitude_status::VALID != 0)
    });
    let left = dead_nodes_of(&pids);
    let rec = f.finish();
    let mut report = super::campaign::flight_checks(&rec, &c);
    let mut t = Trial::new("stale shared memory of a killed run", t_kill);
    t.detected = !stale.is_empty();
    t.recovered = flew && left.is_empty();
    t.detail = format!(
        "instance {instance}: {} dead nodes after SIGKILL of the run, {} left after the next start, which {}",
        stale.len(),
        left.len(),
        if flew { "flew" } else { "did NOT fly" }
    );
    report.trials.push(t);
    Ok(report)
}
