//! One configuration's run: its work folder and configuration, the
//! processes under test, the 1 kHz source and the load around them, the
//! measured window, and the histograms made of what the actuator delivered.

use std::any::Any;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use bench::floor::{self, Floor, Hog, KeepAlive, StallDetector};
use bench::procstat::ProcSample;
use bench::relay;
use bench::source::{self, histogram, SourceResult};
use bench::variants::{from_bytes, Sockets};
use flight_link::pty::Pty;
use flight_settings::config::Config;
use flight_stages::estimator::Watchdog;
use hdrhistogram::Histogram;
use ipc_types::monotonic_ns;
use ipc_types::{hop, ActuatorSample, AttitudeSample, TopicSubscriber, Trace};

use crate::variant::{Transport, Variant};

pub struct RunResult {
    pub variant: Variant,
    pub e2e: Histogram<u64>,
    /// Ingest reception → the command ready for the link (the write excluded).
    pub ready: Histogram<u64>,
    /// The link write of the command (pty here; a UART driver on a vehicle).
    pub write: Histogram<u64>,
    pub hops: [Histogram<u64>; hop::COUNT],
    pub round_trip: Histogram<u64>,
    pub jitter: Histogram<u64>,
    pub samples: u64,
    pub sent: u64,
    pub over_deadline: u64,
    pub over_deadline_in_stall: u64,
    /// The hops of the first late commands no measured stall explains, ns
    /// (which stage held them).
    pub late_unexplained: Vec<[u64; hop::COUNT]>,
    pub estimator_missed: Option<u64>,
    /// The estimator's deadlines that passed without an IMU sample, by where
    /// the late sample was ([`Gaps`]).
    pub gaps: Gaps,
    pub cpu_pct: f64,
    /// The logger's and telemetry's CPU, % of a core (with `readers` only).
    pub readers_cpu_pct: Option<f64>,
    pub switches_per_s: f64,
    pub floor: Floor,
    /// The stall detector on the pipeline's core (pinned real-time runs).
    pub core_floor: Option<Floor>,
}

fn exe_dir() -> PathBuf {
    std::env::current_exe()
        .expect("exe")
        .parent()
        .expect("dir")
        .to_path_buf()
}

fn quadctl() -> PathBuf {
    let q = exe_dir().join("quadctl");
    assert!(
        q.exists(),
        "{} not found: run `cargo build --release --workspace` first",
        q.display()
    );
    q
}

fn config_for(base: &Config, v: &Variant, pty: &Path, instance: &str) -> Config {
    let mut c = base
        .with_overrides(&v.tweak.iter().map(|s| s.to_string()).collect::<Vec<_>>())
        .expect("variant overrides");
    if v.transport == Transport::IoxEvent {
        c.pipeline.wake = flight_settings::config::WakeConfig::Event;
    }
    c.link.url = format!("serial:{}:921600", pty.display());
    c.link.command_url = String::new();
    c.pipeline.instance = instance.to_string();
    if !v.realtime {
        for p in [
            &mut c.processes.ingest,
            &mut c.processes.estimator,
            &mut c.processes.controller,
            &mut c.processes.actuator,
        ] {
            p.core = -1;
            p.priority = 0;
        }
    }
    c
}

struct Children(Vec<(String, Child)>);

impl Drop for Children {
    fn drop(&mut self) {
        for (_, c) in &mut self.0 {
            // SAFETY: kill takes no pointers; the pid is our child.
            unsafe { libc::kill(c.id() as libc::pid_t, libc::SIGTERM) };
        }
        std::thread::sleep(Duration::from_millis(200));
        for (_, c) in &mut self.0 {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

fn spawn(cmd: &mut Command, name: &str, out: &mut Children) {
    flight_runtime::node::keep_descriptors_private(cmd);
    let child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap_or_else(|e| panic!("spawn {name}: {e}"));
    out.0.push((name.to_string(), child));
}

fn read_estimator_missed(status: &Path) -> Option<u64> {
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(status).ok()?).ok()?;
    v["counters"]["missed_deadlines"].as_u64()
}

/// Runs one configuration for `seconds` (after a second of warm-up) and
/// measures what its actuator delivered.
pub fn run_variant(base: &Config, v: Variant, seconds: f64, dir: &Path) -> RunResult {
    let setup = Setup::prepare(base, &v, dir);
    let (pipeline, collector) = Pipeline::start(&v, &setup);
    // Let the processes come up and wire themselves.
    std::thread::sleep(Duration::from_millis(700));
    let load = Load::start(base, &v, &setup);
    let window = measure(&v, &setup, &pipeline, &collector, seconds, load.grid_ns);
    let source = load.stop();
    pipeline.stop(&setup);
    let watchdog = Watchdog::new(&setup.cfg);
    collect(v, window, source, watchdog)
}

/// A configuration's work folder, its pseudo-terminal and the pipeline
/// configuration written there for its processes.
struct Setup {
    work: PathBuf,
    pty: Arc<Pty>,
    cfg: Config,
    cfg_path: PathBuf,
    socks: Sockets,
    /// The bare relay's run tag (its slot files in /dev/shm).
    relay_tag: String,
}

impl Setup {
    fn prepare(base: &Config, v: &Variant, dir: &Path) -> Setup {
        let tag = format!("lat-{}-{}", v.key(), std::process::id());
        let work = dir.join("work").join(v.key());
        let _ = std::fs::create_dir_all(&work);
        let pty = Pty::open().expect("pty");
        let cfg = config_for(base, v, pty.path(), &tag.replace('.', "_"));
        let cfg_path = work.join("config.toml");
        std::fs::write(&cfg_path, toml::to_string(&cfg).expect("toml")).expect("write config");
        Setup {
            socks: Sockets { dir: work.clone() },
            relay_tag: format!("{}_{}", v.key(), std::process::id()),
            work,
            pty: Arc::new(pty),
            cfg,
            cfg_path,
        }
    }

    fn estimator_status(&self) -> PathBuf {
        self.work.join("estimator.status.json")
    }
}

/// Where the actuator's samples arrive: the collector socket (the
/// baselines) and the actuator topic (the real processes); with the real
/// processes also the attitude topic, where every IMU sample the estimator
/// integrated shows up (the controller takes only the newest of a burst).
struct Collector {
    socket: UnixDatagram,
    iox: Option<TopicSubscriber<ActuatorSample>>,
    attitude: Option<TopicSubscriber<AttitudeSample>>,
}

/// What a window collected: the actuator's samples, and the traces of the
/// estimator's outputs (real processes only).
#[derive(Default)]
struct Collected {
    commands: Vec<ActuatorSample>,
    attitudes: Vec<Trace>,
}

impl Collector {
    fn drain(&self, into: &mut Collected) {
        let res = &mut into.commands;
        if let Some(sub) = &self.iox {
            while let Ok(Some(a)) = sub.receive() {
                res.push(a);
            }
        }
        if let Some(sub) = &self.attitude {
            while let Ok(Some(a)) = sub.receive() {
                into.attitudes.push(a.trace);
            }
        }
        let mut buf = [0u8; 512];
        while let Ok(n) = self.socket.recv(&mut buf) {
            if let Some(a) = from_bytes::<ActuatorSample>(&buf[..n]) {
                res.push(a);
            }
        }
    }
}

/// The processes under test and the iceoryx2 node the harness reads the
/// actuator topic on.
struct Pipeline {
    children: Children,
    /// The node (its type is iceoryx2's, not named here): kept until the
    /// processes have stopped.
    node: Option<Box<dyn Any>>,
}

impl Pipeline {
    fn start(v: &Variant, setup: &Setup) -> (Pipeline, Collector) {
        let mut children = Children(vec![]);
        let socket = UnixDatagram::bind(setup.socks.path("collector")).expect("collector");
        socket.set_nonblocking(true).expect("nonblocking");
        let mut collector = Collector {
            socket,
            iox: None,
            attitude: None,
        };
        let mut node: Option<Box<dyn Any>> = None;
        match v.transport {
            Transport::Iox | Transport::IoxEvent | Transport::IoxKeepAlive => {
                let (n, _) =
                    flight_runtime::node::create(&format!("latency-{}", std::process::id()))
                        .expect("node");
                // Polled (every 10 ms): a woken collector would cost the
                // publisher a notification per sample.
                let instance = &setup.cfg.pipeline.instance;
                collector.iox = Some(TopicSubscriber::open_polled(&n, instance, 512).expect("sub"));
                collector.attitude =
                    Some(TopicSubscriber::open_polled(&n, instance, 512).expect("sub"));
                node = Some(Box::new(n));
                spawn_processes(setup, &mut children);
                if v.readers {
                    spawn_readers(setup, &mut children);
                }
            }
            // Consumers first: each stage's input is up before its producer.
            Transport::Uds | Transport::BareRelay => {
                spawn_baseline(v.transport, setup, &mut children)
            }
            Transport::InProcess => spawn_inproc(setup, &mut children),
        }
        (Pipeline { children, node }, collector)
    }

    /// The pipeline's processes (the readers are counted apart).
    fn pids(&self) -> Vec<u32> {
        self.pids_where(|name| !READERS.contains(&name))
    }

    fn reader_pids(&self) -> Vec<u32> {
        self.pids_where(|name| READERS.contains(&name))
    }

    fn pids_where(&self, keep: impl Fn(&str) -> bool) -> Vec<u32> {
        self.children
            .0
            .iter()
            .filter(|(n, _)| keep(n))
            .map(|(_, c)| c.id())
            .collect()
    }

    /// Stops the processes, then removes what they leave in shared memory.
    fn stop(self, setup: &Setup) {
        drop(self.children);
        drop(self.node);
        ipc_types::doorbell::remove_bells(&setup.cfg.pipeline.instance);
        relay::remove_slots(&setup.relay_tag);
    }
}

/// The real pipeline: `quadctl process <role>` for the four stages.
fn spawn_processes(setup: &Setup, children: &mut Children) {
    for role in ["ingest", "estimator", "controller", "actuator"] {
        let mut cmd = Command::new(quadctl());
        cmd.args(["process", role, "--config"])
            .arg(&setup.cfg_path)
            .arg("--status-file")
            .arg(setup.work.join(format!("{role}.status.json")));
        spawn(&mut cmd, role, children);
    }
}

/// The readers `quadctl launch` starts beside the pipeline.
const READERS: [&str; 2] = ["logger", "telemetry"];

/// The flight log and the ground-station link, with the configuration's
/// placement and priority (`[processes.logger]`, `[processes.telemetry]`).
fn spawn_readers(setup: &Setup, children: &mut Children) {
    for role in READERS {
        let mut cmd = Command::new(quadctl());
        cmd.args(["process", role, "--config"])
            .arg(&setup.cfg_path)
            .arg("--status-file")
            .arg(setup.work.join(format!("{role}.status.json")));
        if role == "logger" {
            cmd.arg("--output").arg(setup.work.join("flight.ulg"));
        }
        spawn(&mut cmd, role, children);
    }
}

/// The socket baseline or the bare relay: this binary's `run` role, one
/// process a stage, consumers first.
fn spawn_baseline(transport: Transport, setup: &Setup, children: &mut Children) {
    let me = std::env::current_exe().expect("exe");
    let prefix = if transport == Transport::Uds {
        "uds"
    } else {
        "relay"
    };
    let pty = setup.pty.path().display().to_string();
    for name in ["actuator", "controller", "estimator", "ingest"] {
        let mut cmd = Command::new(&me);
        cmd.args(["run", &format!("{prefix}-{name}"), "--config"])
            .arg(&setup.cfg_path)
            .args(["--pty", &pty, "--sock-dir"])
            .arg(&setup.work)
            .args(["--tag", &setup.relay_tag]);
        spawn(&mut cmd, name, children);
    }
}

/// The stages as function calls: one process.
fn spawn_inproc(setup: &Setup, children: &mut Children) {
    let me = std::env::current_exe().expect("exe");
    let pty = setup.pty.path().display().to_string();
    let mut cmd = Command::new(&me);
    cmd.args(["run", "inproc", "--config"])
        .arg(&setup.cfg_path)
        .args(["--pty", &pty, "--sock-dir"])
        .arg(&setup.work);
    spawn(&mut cmd, "inproc", children);
}

/// What runs next to the pipeline while it is measured: the 1 kHz source,
/// the CPU hog and the keep-alive spinner.
struct Load {
    /// When the source's first frame was due: its frames follow on a 1 ms grid.
    grid_ns: u64,
    stop: Arc<AtomicBool>,
    source: JoinHandle<SourceResult>,
    hog: Option<Hog>,
    _keep: Option<KeepAlive>,
}

impl Load {
    fn start(base: &Config, v: &Variant, setup: &Setup) -> Load {
        // The source runs where the simulated Pixhawk would: its core, FIFO 70.
        let stop = Arc::new(AtomicBool::new(false));
        let src_placement = if v.realtime {
            base.processes.sim.clone()
        } else {
            flight_settings::config::ProcessPlacement {
                core: -1,
                priority: 0,
            }
        };
        let hog = v
            .hog
            .then(|| Hog::start(flight_runtime::rt::num_cpus_online()));
        let keep = (v.transport == Transport::IoxKeepAlive)
            .then(|| KeepAlive::start(setup.cfg.processes.estimator.core.max(0) as usize));
        let s2 = stop.clone();
        let p2 = setup.pty.clone();
        let grid_ns = monotonic_ns() + 5_000_000;
        let source = std::thread::spawn(move || {
            let _ = flight_runtime::rt::apply(&src_placement);
            source::run(&p2, 1000.0, grid_ns, s2)
        });
        Load {
            grid_ns,
            stop,
            source,
            hog,
            _keep: keep,
        }
    }

    fn stop(self) -> SourceResult {
        self.stop.store(true, Ordering::Relaxed);
        let src_res = self.source.join().expect("source");
        if let Some(h) = self.hog {
            h.stop();
        }
        src_res
    }
}

/// What the measured window saw.
struct Window {
    samples: Collected,
    /// The window's start (monotonic ns): samples received before are not counted.
    t0: u64,
    wall: f64,
    before: Vec<Option<ProcSample>>,
    after: Vec<Option<ProcSample>>,
    readers_before: Vec<Option<ProcSample>>,
    readers_after: Vec<Option<ProcSample>>,
    floor: Floor,
    core_floor: Option<Floor>,
    estimator_missed: Option<u64>,
}

/// Skips the warm-up, then collects the actuator's samples for `seconds`
/// with the machine's stalls, the processes' CPU and the estimator's
/// missed deadlines over the same window.
fn measure(
    v: &Variant,
    setup: &Setup,
    pipeline: &Pipeline,
    collector: &Collector,
    seconds: f64,
    grid_ns: u64,
) -> Window {
    // Warm-up: the first second (initialisation, page faults) is not measured.
    std::thread::sleep(Duration::from_millis(1000));
    let n = (seconds * 1100.0) as usize;
    let mut samples = Collected {
        commands: Vec::with_capacity(n),
        attitudes: Vec::with_capacity(if collector.attitude.is_some() { n } else { 0 }),
    };
    collector.drain(&mut samples);
    samples.commands.clear();
    samples.attitudes.clear();
    let missed0 = read_estimator_missed(&setup.estimator_status());
    let pids = pipeline.pids();
    let reader_pids = pipeline.reader_pids();
    let read = |pids: &[u32]| -> Vec<Option<ProcSample>> {
        pids.iter().map(|p| ProcSample::read(*p)).collect()
    };
    let before = read(&pids);
    let readers_before = read(&reader_pids);
    // Both detectors sample every 0.5 ms (every stall that can cost a 1 kHz
    // deadline is seen, `floor::SAMPLE_NS`), a quarter of the IMU period off
    // its grid, where the source and the pipeline are idle: they neither
    // delay a cycle nor are delayed by one.
    let first = {
        let period = 1_000_000;
        let k = monotonic_ns().saturating_sub(grid_ns) / period + 2;
        grid_ns + k * period + period / 4
    };
    let detector = StallDetector::start_at(
        Some(0),
        if v.realtime { 90 } else { 0 },
        first,
        floor::SAMPLE_NS,
    );
    // A stall of the pipeline's own core (its vCPU not running) is invisible
    // from core 0: a detector there too, above the stages (FIFO 99).
    let core = setup.cfg.processes.estimator.core;
    let core_detector = (v.realtime && core >= 0)
        .then(|| StallDetector::start_at(Some(core as usize), 99, first, floor::SAMPLE_NS));
    let t0 = monotonic_ns();
    let until = t0 + (seconds * 1e9) as u64;
    while monotonic_ns() < until {
        std::thread::sleep(Duration::from_millis(10));
        collector.drain(&mut samples);
    }
    let wall = (monotonic_ns() - t0) as f64 / 1e9;
    let after = read(&pids);
    let readers_after = read(&reader_pids);
    let floor = detector.stop();
    let core_floor = core_detector.map(StallDetector::stop);
    std::thread::sleep(Duration::from_millis(50));
    collector.drain(&mut samples);
    let missed1 = read_estimator_missed(&setup.estimator_status());
    Window {
        samples,
        t0,
        wall,
        before,
        after,
        readers_before,
        readers_after,
        floor,
        core_floor,
        estimator_missed: match (missed0, missed1) {
            (Some(a), Some(b)) => Some(b.saturating_sub(a)),
            _ => None,
        },
    }
}

/// The processes' CPU seconds and context switches between two readings.
fn cpu_and_switches(before: &[Option<ProcSample>], after: &[Option<ProcSample>]) -> (f64, f64) {
    let (mut cpu, mut switches) = (0.0, 0.0);
    for (b, a) in before.iter().zip(after) {
        if let (Some(b), Some(a)) = (b, a) {
            let d = b.delta(a);
            cpu += d.cpu_s;
            switches += (d.voluntary_switches + d.involuntary_switches) as f64;
        }
    }
    (cpu, switches)
}

/// The estimator's missed deadlines of a window, each put where its IMU
/// sample was when the deadline passed. A missed deadline makes the
/// estimator publish a prediction that carries the last sample's trace
/// (the data it descends from), so its age is not a pipeline latency: such
/// outputs are counted here, not in the latency histograms.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Gaps {
    /// The stand-in autopilot had not written the next IMU frame yet (its
    /// own tick was late: a stall of its core).
    pub source_late: u64,
    /// Of those, during a stall the detector on that core measured.
    pub source_late_in_stall: u64,
    /// Written in time, not yet read by ingest: the pseudo-terminal's
    /// transit or ingest's wake-up.
    pub link_late: u64,
    /// Ingest had it before the deadline: the pipeline's own delay.
    pub pipeline: u64,
    /// The next sample is not in the window (lost, or the window ended).
    pub unknown: u64,
}

/// The latency histograms and deadline counts of one window's samples.
struct Latencies {
    e2e: Histogram<u64>,
    ready: Histogram<u64>,
    write: Histogram<u64>,
    hops: [Histogram<u64>; hop::COUNT],
    jitter: Histogram<u64>,
    over: u64,
    over_stall: u64,
    /// The hops (link → ingest published, → estimator, → controller,
    /// → actuator sent) of the first late commands no stall explains, ns.
    late_unexplained: Vec<[u64; hop::COUNT]>,
    gaps: Gaps,
}

/// How many unexplained late commands a run keeps the hops of.
const LATE_KEPT: usize = 16;

impl Latencies {
    /// Sorts `samples` by IMU sequence and records those received from `t0`
    /// on: per IMU sample the first command (by the estimator's stamp);
    /// later outputs of the same sequence are the estimator's predictions,
    /// attributed by `watchdog`'s deadline rule. Where the harness read the
    /// estimator's outputs (`attitudes`, the real processes) they are
    /// counted there: the controller answers only the newest of a burst,
    /// so a prediction or the late sample itself may have no command.
    fn of(
        samples: &mut [ActuatorSample],
        attitudes: &mut [Trace],
        t0: u64,
        floor: &Floor,
        core_floor: Option<&Floor>,
        watchdog: &Watchdog,
    ) -> Latencies {
        let mut l = Latencies {
            e2e: histogram(),
            ready: histogram(),
            write: histogram(),
            hops: [histogram(), histogram(), histogram(), histogram()],
            jitter: histogram(),
            over: 0,
            over_stall: 0,
            late_unexplained: Vec::new(),
            gaps: Gaps::default(),
        };
        let period = 1_000_000u64;
        samples.sort_by_key(|a| (a.trace.imu_seq, a.trace.hop_ns[hop::ESTIMATOR]));
        // (the IMU sample's first command, the predictions after it)
        let mut firsts: Vec<(&ActuatorSample, u64)> = Vec::with_capacity(samples.len());
        let counted = samples
            .iter()
            .filter(|a| a.trace.rx_ns >= t0 && !a.trace.hop_ns.contains(&0));
        for a in counted {
            match firsts.last_mut() {
                Some((f, n)) if f.trace.imu_seq == a.trace.imu_seq => *n += 1,
                _ => firsts.push((a, 0)),
            }
        }
        for (k, &(a, _)) in firsts.iter().enumerate() {
            let t = &a.trace;
            let mut p = t.rx_ns;
            let mut hops = [0u64; hop::COUNT];
            for (i, &h) in t.hop_ns.iter().enumerate() {
                hops[i] = h.saturating_sub(p);
                let _ = l.hops[i].record(hops[i].max(1));
                p = h;
            }
            let e = t.hop_ns[hop::ACTUATOR].saturating_sub(t.rx_ns).max(1);
            let _ = l.e2e.record(e);
            let _ = l.write.record((a.write_ns as u64).max(1));
            let _ = l.ready.record(e.saturating_sub(a.write_ns as u64).max(1));
            if e > period {
                l.over += 1;
                let (from, to) = (t.rx_ns, t.hop_ns[hop::ACTUATOR]);
                if floor.stalled_during(from, to)
                    || core_floor.is_some_and(|c| c.stalled_during(from, to))
                {
                    l.over_stall += 1;
                } else if l.late_unexplained.len() < LATE_KEPT {
                    l.late_unexplained.push(hops);
                }
            }
            let next = firsts.get(k + 1).map(|&(n, _)| n);
            if let Some(n) = next {
                if n.trace.imu_seq == t.imu_seq + 1 {
                    let d = n.trace.hop_ns[hop::ESTIMATOR] as i64 - t.hop_ns[hop::ESTIMATOR] as i64;
                    let _ = l.jitter.record((d - period as i64).unsigned_abs().max(1));
                }
            }
        }
        // (an IMU sample's first output, the predictions after it)
        let outputs: Vec<(Trace, u64)> = if attitudes.is_empty() {
            firsts.iter().map(|&(a, n)| (a.trace, n)).collect()
        } else {
            attitudes.sort_by_key(|t| (t.imu_seq, t.hop_ns[hop::ESTIMATOR]));
            let mut g: Vec<(Trace, u64)> = Vec::with_capacity(attitudes.len());
            for t in attitudes.iter().filter(|t| t.rx_ns >= t0) {
                match g.last_mut() {
                    Some((f, n)) if f.imu_seq == t.imu_seq => *n += 1,
                    _ => g.push((*t, 0)),
                }
            }
            g
        };
        for (k, (t, predictions)) in outputs.iter().enumerate() {
            if *predictions > 0 {
                // Only the very next sample tells (one lost on the way is unknown).
                let next = outputs
                    .get(k + 1)
                    .map(|(n, _)| n)
                    .filter(|n| n.imu_seq == t.imu_seq + 1);
                l.gaps.add(t, next, *predictions, floor, watchdog);
            }
        }
        l
    }
}

impl Gaps {
    pub fn total(&self) -> u64 {
        self.source_late + self.link_late + self.pipeline + self.unknown
    }

    /// `n` predictions after sample `a`, `next` the sample after it: where
    /// was `next` when the first deadline passed (the estimator's grid
    /// restarts at its arrival, [`Watchdog::arrived`])?
    fn add(&mut self, a: &Trace, next: Option<&Trace>, n: u64, floor: &Floor, watchdog: &Watchdog) {
        let mut w = *watchdog;
        w.arrived(a.hop_ns[hop::ESTIMATOR]);
        let Some((deadline, next)) = w.deadline_ns().zip(next) else {
            self.unknown += n;
            return;
        };
        let written_ns = next.sensor_time_us * 1000;
        if written_ns >= deadline {
            self.source_late += n;
            if floor.stalled_during(a.sensor_time_us * 1000, written_ns) {
                self.source_late_in_stall += n;
            }
        } else if next.rx_ns >= deadline {
            self.link_late += n;
        } else {
            self.pipeline += n;
        }
    }
}

fn collect(v: Variant, mut w: Window, src_res: SourceResult, watchdog: Watchdog) -> RunResult {
    let (cpu, switches) = cpu_and_switches(&w.before, &w.after);
    let l = Latencies::of(
        &mut w.samples.commands,
        &mut w.samples.attitudes,
        w.t0,
        &w.floor,
        w.core_floor.as_ref(),
        &watchdog,
    );
    RunResult {
        variant: v,
        e2e: l.e2e,
        ready: l.ready,
        write: l.write,
        hops: l.hops,
        round_trip: src_res.round_trip,
        jitter: l.jitter,
        samples: w.samples.commands.len() as u64,
        sent: src_res.imu_sent,
        over_deadline: l.over,
        over_deadline_in_stall: l.over_stall,
        late_unexplained: l.late_unexplained,
        estimator_missed: w.estimator_missed,
        gaps: l.gaps,
        cpu_pct: 100.0 * cpu / w.wall,
        readers_cpu_pct: (!w.readers_before.is_empty())
            .then(|| 100.0 * cpu_and_switches(&w.readers_before, &w.readers_after).0 / w.wall),
        switches_per_s: switches / w.wall,
        floor: w.floor,
        core_floor: w.core_floor,
    }
}

#[cfg(test)]
mod tests;
