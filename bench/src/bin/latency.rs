//! The latency harness: the real pipeline processes fed by a 1 kHz IMU
//! source over a pseudo-terminal, against a UNIX-socket baseline and the
//! same stages as plain function calls, each with and without pinning and
//! SCHED_FIFO, idle and under a CPU hog, next to the machine's own timing
//! floor measured in the same run.
//!
//! Writes `report.md`, one `.hgrm` percentile file per configuration and a
//! PNG of the latency distributions into `--out` (default
//! `bench/reports/<timestamp>/`), and prints the report.
//!
//! ```text
//! cargo build --release --workspace
//! target/release/latency --quick          # ≤ 60 s smoke run (CI)
//! target/release/latency --long           # 10 min (600 k cycles) of the default, then the matrix
//! ```

use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use bench::floor::{self, Floor, Hog, StallDetector};
use bench::procstat::ProcSample;
use bench::relay;
use bench::source::{self, histogram};
use bench::variants::{self, from_bytes, Sockets};
use clap::{Parser, Subcommand, ValueEnum};
use hdrhistogram::Histogram;
use ipc_types::{hop, ActuatorSample, TopicSubscriber};
use services::config::Config;
use services::link::pty::Pty;
use services::runtime::{self, monotonic_ns};

#[derive(Parser)]
#[command(about = "Pipeline latency against a socket baseline and the machine's own floor")]
struct Args {
    #[command(subcommand)]
    role: Option<Role>,
    /// ≤ 60 s smoke run: short measurements, no hog/unpinned variants of the baselines
    #[arg(long)]
    quick: bool,
    /// 10 minutes (600 k cycles) of the default configuration first
    #[arg(long)]
    long: bool,
    /// Seconds measured per configuration [default: 3, quick: 2]
    #[arg(long)]
    seconds: Option<f64>,
    /// Report folder [default: bench/reports/<timestamp>]
    #[arg(long)]
    out: Option<PathBuf>,
    /// Configuration file for the pipeline [default: built-in]
    #[arg(long)]
    config: Option<PathBuf>,
}

/// Internal: the baseline processes (started by the harness itself).
#[derive(Subcommand)]
enum Role {
    #[command(hide = true)]
    Run {
        #[arg(value_enum)]
        stage: Stage,
        #[arg(long)]
        config: PathBuf,
        #[arg(long)]
        pty: String,
        #[arg(long)]
        sock_dir: PathBuf,
        /// The bare relay's run tag (its slot files in /dev/shm).
        #[arg(long, default_value = "")]
        tag: String,
    },
}

#[derive(Clone, Copy, ValueEnum, PartialEq, Eq, Debug)]
enum Stage {
    UdsIngest,
    UdsEstimator,
    UdsController,
    UdsActuator,
    Inproc,
    RelayIngest,
    RelayEstimator,
    RelayController,
    RelayActuator,
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Transport {
    /// (a) iceoryx2, event wake-ups: the real processes, default config.
    IoxEvent,
    /// (b) the real processes with `pipeline.wake = "futex"`.
    IoxFutex,
    /// (b) the real processes, event wake-ups, the pipeline core kept busy
    /// by a SCHED_IDLE spinner.
    IoxKeepAlive,
    /// (c) UNIX domain sockets.
    Uds,
    /// (d) plain function calls in one process.
    InProcess,
    /// (f) the machine's IPC floor: four processes, one shared-memory slot
    /// and a futex per hop, no iceoryx2, no stage math.
    BareRelay,
}

impl Transport {
    fn label(self) -> &'static str {
        match self {
            Transport::IoxEvent => "(a) iceoryx2, event wake-ups",
            Transport::IoxFutex => "(b) iceoryx2, futex doorbell wake-ups",
            Transport::IoxKeepAlive => "(b) iceoryx2, events, core kept busy (SCHED_IDLE spinner)",
            Transport::Uds => "(c) UNIX domain sockets",
            Transport::InProcess => "(d) function calls, one process",
            Transport::BareRelay => "(f) bare relay: shared-memory slot + futex",
        }
    }
    fn key(self) -> &'static str {
        match self {
            Transport::IoxEvent => "iox-event",
            Transport::IoxFutex => "iox-futex",
            Transport::IoxKeepAlive => "iox-keepalive",
            Transport::Uds => "uds",
            Transport::InProcess => "inproc",
            Transport::BareRelay => "relay",
        }
    }
}

/// Priorities falling along the chain on the pipeline's core: a woken
/// consumer runs when its producer blocks, and a spinning consumer never
/// holds off its producer.
const CHAIN_BLOCK: &[&str] = &[
    "processes.ingest.priority=84",
    "processes.estimator.priority=83",
    "processes.controller.priority=82",
    "processes.actuator.priority=81",
];
const CHAIN_SPIN_THEN_BLOCK: &[&str] = &[
    "processes.ingest.priority=84",
    "processes.estimator.priority=83",
    "processes.controller.priority=82",
    "processes.actuator.priority=81",
    "pipeline.wait=\"spin_then_block\"",
];
const SPIN_OWN_CORES: &[&str] = &[
    "processes.ingest.core=1",
    "processes.estimator.core=2",
    "processes.controller.core=3",
    "processes.actuator.core=4",
    "pipeline.wait=\"spin\"",
];

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
struct Variant {
    transport: Transport,
    /// Pinned cores + SCHED_FIFO from [processes.*] (else: OS placement, normal priority).
    realtime: bool,
    hog: bool,
    /// Extra config overrides defining a variant of the pipeline (e.g. (b)).
    tweak: &'static [&'static str],
    name: &'static str,
}

impl Variant {
    fn key(&self) -> String {
        format!(
            "{}{}{}{}",
            self.transport.key(),
            if self.name.is_empty() {
                String::new()
            } else {
                // the key names files and iceoryx2 services: [A-Za-z0-9_-] only
                // ("600 s" was refused as an instance name)
                let name: String = self
                    .name
                    .chars()
                    .map(|c| {
                        if c.is_ascii_alphanumeric() || c == '_' {
                            c
                        } else {
                            '-'
                        }
                    })
                    .collect();
                format!("-{name}")
            },
            if self.realtime { "-rt" } else { "-os" },
            if self.hog { "-hog" } else { "-idle" }
        )
    }
    fn label(&self) -> String {
        format!(
            "{}{}, {}, {}",
            self.transport.label(),
            if self.name.is_empty() {
                String::new()
            } else {
                format!(" [{}]", self.name)
            },
            if self.realtime {
                "pinned + FIFO"
            } else {
                "OS scheduling"
            },
            if self.hog { "CPU hog" } else { "idle" }
        )
    }
}

struct RunResult {
    variant: Variant,
    e2e: Histogram<u64>,
    /// Ingest reception → the command ready for the link (the write excluded).
    ready: Histogram<u64>,
    /// The link write of the command (pty here; a UART driver on a vehicle).
    write: Histogram<u64>,
    hops: [Histogram<u64>; hop::COUNT],
    round_trip: Histogram<u64>,
    jitter: Histogram<u64>,
    samples: u64,
    sent: u64,
    over_deadline: u64,
    over_deadline_in_stall: u64,
    estimator_missed: Option<u64>,
    cpu_pct: f64,
    switches_per_s: f64,
    floor: Floor,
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
    if v.transport == Transport::IoxFutex {
        c.pipeline.wake = services::config::WakeConfig::Futex;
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
    runtime::node::keep_descriptors_private(cmd);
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

fn run_variant(base: &Config, v: Variant, seconds: f64, dir: &Path) -> RunResult {
    let tag = format!("lat-{}-{}", v.key(), std::process::id());
    let work = dir.join("work").join(v.key());
    let _ = std::fs::create_dir_all(&work);
    let pty = Pty::open().expect("pty");
    let cfg = config_for(base, &v, pty.path(), &tag.replace('.', "_"));
    let cfg_path = work.join("config.toml");
    std::fs::write(&cfg_path, toml::to_string(&cfg).expect("toml")).expect("write config");
    let socks = Sockets { dir: work.clone() };
    let relay_tag = format!("{}_{}", v.key(), std::process::id());

    // The source runs where the simulated Pixhawk would: its core, FIFO 70.
    let stop = Arc::new(AtomicBool::new(false));
    let src_placement = if v.realtime {
        base.processes.sim.clone()
    } else {
        services::config::ProcessPlacement {
            core: -1,
            priority: 0,
        }
    };

    let mut children = Children(vec![]);
    let collector = UnixDatagram::bind(socks.path("collector")).expect("collector");
    collector.set_nonblocking(true).expect("nonblocking");
    let mut iox_sub = None;
    let mut node_keep = None;
    match v.transport {
        Transport::IoxEvent | Transport::IoxFutex | Transport::IoxKeepAlive => {
            let (node, _) =
                runtime::node::create(&format!("latency-{}", std::process::id())).expect("node");
            iox_sub = Some(
                TopicSubscriber::<ActuatorSample>::open_with(
                    &node,
                    &cfg.pipeline.instance,
                    512,
                    cfg.pipeline.wake.into(),
                )
                .expect("sub"),
            );
            node_keep = Some(node);
            for role in ["ingest", "estimator", "controller", "actuator"] {
                let mut cmd = Command::new(quadctl());
                cmd.args(["process", role, "--config"])
                    .arg(&cfg_path)
                    .arg("--status-file")
                    .arg(work.join(format!("{role}.status.json")));
                spawn(&mut cmd, role, &mut children);
            }
        }
        // Consumers first: each stage's input is up before its producer.
        Transport::Uds | Transport::BareRelay => {
            let me = std::env::current_exe().expect("exe");
            let prefix = if v.transport == Transport::Uds {
                "uds"
            } else {
                "relay"
            };
            for name in ["actuator", "controller", "estimator", "ingest"] {
                let mut cmd = Command::new(&me);
                cmd.args(["run", &format!("{prefix}-{name}"), "--config"])
                    .arg(&cfg_path)
                    .args(["--pty", &pty.path().display().to_string(), "--sock-dir"])
                    .arg(&work)
                    .args(["--tag", &relay_tag]);
                spawn(&mut cmd, name, &mut children);
            }
        }
        Transport::InProcess => {
            let me = std::env::current_exe().expect("exe");
            let mut cmd = Command::new(&me);
            cmd.args(["run", "inproc", "--config"])
                .arg(&cfg_path)
                .args(["--pty", &pty.path().display().to_string(), "--sock-dir"])
                .arg(&work);
            spawn(&mut cmd, "inproc", &mut children);
        }
    }
    // Let the processes come up and wire themselves.
    std::thread::sleep(Duration::from_millis(700));

    let hog = v.hog.then(|| Hog::start(runtime::rt::num_cpus_online()));
    let _keep = (v.transport == Transport::IoxKeepAlive)
        .then(|| floor::KeepAlive::start(cfg.processes.estimator.core.max(0) as usize));
    let s2 = stop.clone();
    let pty = Arc::new(pty);
    let p2 = pty.clone();
    let src = std::thread::spawn(move || {
        let _ = runtime::rt::apply(&src_placement);
        source::run(&p2, 1000.0, s2)
    });
    // Warm-up: the first second (initialisation, page faults) is not measured.
    std::thread::sleep(Duration::from_millis(1000));
    let drain = |res: &mut Vec<ActuatorSample>| {
        if let Some(sub) = &iox_sub {
            let _ = sub.drain_events();
            while let Ok(Some(a)) = sub.receive() {
                res.push(a);
            }
        }
        let mut buf = [0u8; 512];
        while let Ok(n) = collector.recv(&mut buf) {
            if let Some(a) = from_bytes::<ActuatorSample>(&buf[..n]) {
                res.push(a);
            }
        }
    };
    let mut samples: Vec<ActuatorSample> = Vec::with_capacity((seconds * 1100.0) as usize);
    drain(&mut samples);
    samples.clear();
    let missed0 = read_estimator_missed(&work.join("estimator.status.json"));
    let pids: Vec<u32> = children.0.iter().map(|(_, c)| c.id()).collect();
    let before: Vec<Option<ProcSample>> = pids.iter().map(|p| ProcSample::read(*p)).collect();
    let detector = StallDetector::start(Some(0), if v.realtime { 90 } else { 0 });
    let t0 = monotonic_ns();
    let until = t0 + (seconds * 1e9) as u64;
    while monotonic_ns() < until {
        std::thread::sleep(Duration::from_millis(10));
        drain(&mut samples);
    }
    let wall = (monotonic_ns() - t0) as f64 / 1e9;
    let after: Vec<Option<ProcSample>> = pids.iter().map(|p| ProcSample::read(*p)).collect();
    let floor = detector.stop();
    std::thread::sleep(Duration::from_millis(50));
    drain(&mut samples);
    let missed1 = read_estimator_missed(&work.join("estimator.status.json"));
    stop.store(true, Ordering::Relaxed);
    let src_res = src.join().expect("source");
    if let Some(h) = hog {
        h.stop();
    }
    drop(children);
    drop(node_keep);
    ipc_types::doorbell::remove_bells(&cfg.pipeline.instance);
    bench::relay::remove_slots(&relay_tag);

    let (mut cpu, mut switches) = (0.0, 0.0);
    for (b, a) in before.iter().zip(&after) {
        if let (Some(b), Some(a)) = (b, a) {
            let d = b.delta(a);
            cpu += d.cpu_s;
            switches += (d.voluntary_switches + d.involuntary_switches) as f64;
        }
    }

    let mut e2e = histogram();
    let mut ready = histogram();
    let mut write = histogram();
    let mut hops = [histogram(), histogram(), histogram(), histogram()];
    let mut jitter = histogram();
    let (mut over, mut over_stall) = (0u64, 0u64);
    let period = 1_000_000u64;
    let mut prev: Option<&ActuatorSample> = None;
    samples.sort_by_key(|a| a.trace.imu_seq);
    for a in &samples {
        let t = &a.trace;
        if t.rx_ns < t0 || t.hop_ns.contains(&0) {
            continue;
        }
        let mut p = t.rx_ns;
        for (i, &h) in t.hop_ns.iter().enumerate() {
            let _ = hops[i].record(h.saturating_sub(p).max(1));
            p = h;
        }
        let l = t.hop_ns[hop::ACTUATOR].saturating_sub(t.rx_ns).max(1);
        let _ = e2e.record(l);
        let _ = write.record((a.write_ns as u64).max(1));
        let _ = ready.record(l.saturating_sub(a.write_ns as u64).max(1));
        if l > period {
            over += 1;
            if floor.stalled_during(t.rx_ns, t.hop_ns[hop::ACTUATOR], period) {
                over_stall += 1;
            }
        }
        if let Some(q) = prev {
            if a.trace.imu_seq == q.trace.imu_seq + 1 {
                let d = t.hop_ns[hop::ESTIMATOR] as i64 - q.trace.hop_ns[hop::ESTIMATOR] as i64;
                let _ = jitter.record((d - period as i64).unsigned_abs().max(1));
            }
        }
        prev = Some(a);
    }
    RunResult {
        variant: v,
        e2e,
        ready,
        write,
        hops,
        round_trip: src_res.round_trip,
        jitter,
        samples: samples.len() as u64,
        sent: src_res.imu_sent,
        over_deadline: over,
        over_deadline_in_stall: over_stall,
        estimator_missed: match (missed0, missed1) {
            (Some(a), Some(b)) => Some(b.saturating_sub(a)),
            _ => None,
        },
        cpu_pct: 100.0 * cpu / wall,
        switches_per_s: switches / wall,
        floor,
    }
}

fn us(h: &Histogram<u64>, q: f64) -> f64 {
    if h.is_empty() {
        return f64::NAN;
    }
    h.value_at_quantile(q) as f64 / 1e3
}

/// HdrHistogram's classic `.hgrm` percentile distribution, in µs.
fn write_hgrm(h: &Histogram<u64>, path: &Path) {
    use std::fmt::Write;
    let mut s = String::from("       Value     Percentile TotalCount 1/(1-Percentile)\n\n");
    for v in h.iter_quantiles(5) {
        let p = v.quantile_iterated_to();
        let inv = if p < 1.0 {
            1.0 / (1.0 - p)
        } else {
            f64::INFINITY
        };
        let _ = writeln!(
            s,
            "{:12.3} {:2.12} {:10} {:14.2}",
            v.value_iterated_to() as f64 / 1e3,
            p,
            v.count_since_last_iteration(),
            inv
        );
    }
    let _ = writeln!(
        s,
        "#[Mean    = {:12.3}, StdDeviation   = {:12.3}]\n#[Max     = {:12.3}, Total count    = {:12}]\n#[Buckets = {:12}, SubBuckets     = {:12}]",
        h.mean() / 1e3,
        h.stdev() / 1e3,
        h.max() as f64 / 1e3,
        h.len(),
        h.buckets(),
        h.distinct_values()
    );
    let _ = std::fs::write(path, s);
}

fn plot(results: &[RunResult], floor: &Floor, path: &Path) -> Result<(), String> {
    use plotters::prelude::*;
    services::report::plots::register_fonts();
    let root = BitMapBackend::new(path, (1200, 700)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| e.to_string())?;
    let max_us = results
        .iter()
        .map(|r| r.e2e.max() as f64 / 1e3)
        .chain(std::iter::once(floor.latency.max() as f64 / 1e3))
        .fold(10.0, f64::max);
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "IMU received → motor command sent: latency by percentile",
            ("sans-serif", 22),
        )
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(
            (1.0f64..1e5).log_scale(),
            (0.5f64..max_us * 2.0).log_scale(),
        )
        .map_err(|e| e.to_string())?;
    chart
        .configure_mesh()
        .x_desc("1/(1 − percentile)  (10 = p90, 100 = p99, 1000 = p99.9)")
        .y_desc("latency (µs)")
        .draw()
        .map_err(|e| e.to_string())?;
    let mut series: Vec<(String, &hdrhistogram::Histogram<u64>)> =
        results.iter().map(|r| (r.variant.key(), &r.e2e)).collect();
    series.push(("machine floor (timer wake-up)".into(), &floor.latency));
    for (i, (name, h)) in series.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let pts: Vec<(f64, f64)> = h
            .iter_quantiles(4)
            .filter(|v| v.quantile_iterated_to() < 0.99999)
            .map(|v| {
                (
                    1.0 / (1.0 - v.quantile_iterated_to()),
                    (v.value_iterated_to() as f64 / 1e3).max(0.5),
                )
            })
            .collect();
        chart
            .draw_series(LineSeries::new(pts, color.stroke_width(2)))
            .map_err(|e| e.to_string())?
            .label(name.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(|e| e.to_string())?;
    root.present().map_err(|e| e.to_string())
}

fn report(
    results: &[RunResult],
    floor: &Floor,
    dir: &Path,
    seconds: f64,
    long: Option<&RunResult>,
) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(s, "# Pipeline latency report\n");
    let _ = writeln!(
        s,
        "{} — {} vCPU, {} s per configuration after 1 s of warm-up, 1 kHz IMU source on a pseudo-terminal.\n",
        humantime::format_rfc3339_seconds(std::time::SystemTime::now()),
        runtime::rt::num_cpus_online(),
        seconds
    );
    let _ = writeln!(s, "## The machine's own floor (same run)\n");
    let fl = &floor.latency;
    let _ = writeln!(
        s,
        "{}: wake-up latency p50 {:.1} µs, p90 {:.1}, p99 {:.1}, p99.9 {:.1}, max {:.1} µs over {} cycles.\n",
        floor.source,
        us(fl, 0.5),
        us(fl, 0.9),
        us(fl, 0.99),
        us(fl, 0.999),
        fl.max() as f64 / 1e3,
        fl.len()
    );
    // (f) under the same placement and load, else the pinned idle one.
    let relay_for = |r: &RunResult| {
        let same = |b: &&RunResult| {
            b.variant.transport == Transport::BareRelay
                && b.variant.realtime == r.variant.realtime
                && b.variant.hog == r.variant.hog
        };
        results.iter().find(same).or_else(|| {
            results.iter().find(|b| {
                b.variant.transport == Transport::BareRelay && b.variant.realtime && !b.variant.hog
            })
        })
    };
    for f in results
        .iter()
        .filter(|r| r.variant.transport == Transport::BareRelay)
    {
        let _ = writeln!(
            s,
            "{}: per hop p50 → estimator {:.1} µs, → controller {:.1}, → actuator sent {:.1}; ready p50 {:.1} µs, p99 {:.1}, over {} samples.\n",
            f.variant.label(),
            us(&f.hops[hop::ESTIMATOR], 0.5),
            us(&f.hops[hop::CONTROLLER], 0.5),
            us(&f.hops[hop::ACTUATOR], 0.5),
            us(&f.ready, 0.5),
            us(&f.ready, 0.99),
            f.samples
        );
    }
    let _ = writeln!(
        s,
        "## End to end: ingest receives the IMU sample → actuator has written the motor command\n"
    );
    let _ = writeln!(
        s,
        "| configuration | p50 µs | p90 | p99 | p99.9 | p99.99 | max | serial round trip p50 / p99 µs | 1 kHz jitter p99 µs | > 1 ms (during a machine stall) | machine stalls | estimator missed | CPU % | ctx sw/s | p50 ÷ (c) | p99 ÷ (c) |"
    );
    let _ = writeln!(
        s,
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"
    );
    let baseline = |r: &RunResult| {
        results.iter().find(|b| {
            b.variant.transport == Transport::Uds
                && b.variant.realtime == r.variant.realtime
                && b.variant.hog == r.variant.hog
        })
    };
    for r in results.iter().chain(long) {
        let h = &r.e2e;
        let (rp50, rp99) = match baseline(r) {
            Some(b) => (
                format!("{:.2}", us(h, 0.5) / us(&b.e2e, 0.5)),
                format!("{:.2}", us(h, 0.99) / us(&b.e2e, 0.99)),
            ),
            // the quick run has no socket baseline under this placement/load
            None => ("—".to_string(), "—".to_string()),
        };
        let _ = writeln!(
            s,
            "| {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.0} / {:.0} | {:.1} | {} ({}) | {} | {} | {:.1} | {:.0} | {} | {} |",
            r.variant.label(),
            us(h, 0.5),
            us(h, 0.9),
            us(h, 0.99),
            us(h, 0.999),
            us(h, 0.9999),
            h.max() as f64 / 1e3,
            us(&r.round_trip, 0.5),
            us(&r.round_trip, 0.99),
            us(&r.jitter, 0.99),
            r.over_deadline,
            r.over_deadline_in_stall,
            r.floor.stalls.len(),
            r.estimator_missed.map_or("—".into(), |m| m.to_string()),
            r.cpu_pct,
            r.switches_per_s,
            rp50,
            rp99
        );
    }
    let _ = writeln!(
        s,
        "\n## Without the link write: ingest receives → command ready for the link\n"
    );
    let _ = writeln!(s, "The pty write of the command (the tty layer wakes the reader on the other core) is a cost of the pseudo-terminal; a UART driver on the vehicle queues 55 bytes in a few µs.\n");
    let _ = writeln!(
        s,
        "| configuration | ready p50 µs | p90 | p99 | p99.9 | max | link write p50 / p99 µs |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|");
    for r in results.iter().chain(long) {
        let h = &r.ready;
        let _ = writeln!(
            s,
            "| {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} / {:.1} |",
            r.variant.label(),
            us(h, 0.5),
            us(h, 0.9),
            us(h, 0.99),
            us(h, 0.999),
            h.max() as f64 / 1e3,
            us(&r.write, 0.5),
            us(&r.write, 0.99)
        );
    }
    let _ = writeln!(s, "\n## Per hop, p50 / p99 µs\n");
    let _ = writeln!(s, "| configuration | link → ingest published | → estimator | → controller | → actuator sent | samples / sent |");
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    for r in results.iter().chain(long) {
        let f = |h: &Histogram<u64>| format!("{:.1} / {:.1}", us(h, 0.5), us(h, 0.99));
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} / {} |",
            r.variant.label(),
            f(&r.hops[0]),
            f(&r.hops[1]),
            f(&r.hops[2]),
            f(&r.hops[3]),
            r.samples,
            r.sent
        );
    }
    let _ = writeln!(
        s,
        "\n## Per hop ÷ the bare relay (f), p50 (same placement and load; else the pinned idle relay)\n"
    );
    let _ = writeln!(
        s,
        "| configuration | → estimator | → controller | → actuator sent | ready p50 | ready p99 |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|");
    for r in results.iter().chain(long) {
        let Some(f) = relay_for(r) else { continue };
        let q =
            |a: &Histogram<u64>, b: &Histogram<u64>, p: f64| format!("{:.2}", us(a, p) / us(b, p));
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} |",
            r.variant.label(),
            q(&r.hops[hop::ESTIMATOR], &f.hops[hop::ESTIMATOR], 0.5),
            q(&r.hops[hop::CONTROLLER], &f.hops[hop::CONTROLLER], 0.5),
            q(&r.hops[hop::ACTUATOR], &f.hops[hop::ACTUATOR], 0.5),
            q(&r.ready, &f.ready, 0.5),
            q(&r.ready, &f.ready, 0.99)
        );
    }
    // Targets
    let a = results.iter().find(|r| {
        r.variant.transport == Transport::IoxEvent
            && r.variant.realtime
            && !r.variant.hog
            && r.variant.name.is_empty()
    });
    let c = results
        .iter()
        .find(|r| r.variant.transport == Transport::Uds && r.variant.realtime && !r.variant.hog);
    let _ = writeln!(s, "\n## Targets (2-vCPU machine)\n");
    if let Some(a) = long.or(a) {
        let pass = |b: bool| if b { "met" } else { "NOT met" };
        let p50 = us(&a.e2e, 0.5);
        let _ = writeln!(
            s,
            "- end-to-end p50 ≤ 10 µs: {:.1} µs — {}",
            p50,
            pass(p50 <= 10.0)
        );
        let (p99, f99) = (us(&a.e2e, 0.99), us(fl, 0.99));
        let (p999, f999) = (us(&a.e2e, 0.999), us(fl, 0.999));
        let _ = writeln!(
            s,
            "- p99 within 1.2× the floor's: {p99:.1} vs {f99:.1} µs — {}; p99.9: {p999:.1} vs {f999:.1} µs — {}",
            pass(p99 <= 1.2 * f99),
            pass(p999 <= 1.2 * f999)
        );
        let unexplained = a.over_deadline - a.over_deadline_in_stall;
        let _ = writeln!(
            s,
            "- no missed 1 kHz deadline not explained by a machine stall: {} over 1 ms, {} of them during a measured stall — {}",
            a.over_deadline,
            a.over_deadline_in_stall,
            pass(unexplained == 0)
        );
        let _ = writeln!(
            s,
            "- pipeline CPU ≤ 10 % of one core: {:.1} % — {}",
            a.cpu_pct,
            pass(a.cpu_pct <= 10.0)
        );
        if let Some(c) = c {
            let r = us(&c.e2e, 0.99) / us(&a.e2e, 0.99);
            let _ = writeln!(
                s,
                "- end-to-end p99 ≥ 2× lower than the socket baseline: {r:.2}× — {}",
                pass(r >= 2.0)
            );
            let (r50, r99) = (
                us(&a.ready, 0.5) / us(&c.ready, 0.5),
                us(&a.ready, 0.99) / us(&c.ready, 0.99),
            );
            let _ = writeln!(
                s,
                "- ready p50 ≤ 0.6× the socket variant's: {r50:.2}× — {}; ready p99 ≤ the socket variant's: {r99:.2}× — {}",
                pass(r50 <= 0.6),
                pass(r99 <= 1.0)
            );
        }
        if let Some(f) = relay_for(a) {
            for (name, k) in [
                ("→ estimator", hop::ESTIMATOR),
                ("→ controller", hop::CONTROLLER),
                ("→ actuator sent", hop::ACTUATOR),
            ] {
                let (p, b) = (us(&a.hops[k], 0.5), us(&f.hops[k], 0.5));
                let _ = writeln!(
                    s,
                    "- per hop p50 ≤ 1.5× the bare relay's, {name}: {p:.1} vs {b:.1} µs = {:.2}× — {}",
                    p / b,
                    pass(p <= 1.5 * b)
                );
            }
        }
    }
    let _ = writeln!(
        s,
        "\n## Wait strategies (`pipeline.wait`), pinned, idle\n\n| strategy | e2e p50 µs | p99 | per hop p50 (→ estimator / → controller / → actuator sent) | ready p50 | pipeline CPU % of a core |\n|---|---|---|---|---|---|"
    );
    for r in results.iter().filter(|r| {
        r.variant.transport == Transport::IoxEvent && r.variant.realtime && !r.variant.hog
    }) {
        let strategy = match r.variant.name {
            "" => "block (default: equal priorities)",
            "chain-block" => "block, priorities falling along the chain",
            "chain-spin_then_block" => "spin_then_block, priorities falling along the chain",
            "spin-own-cores" => "spin, a core per stage",
            other => other,
        };
        let _ = writeln!(
            s,
            "| {strategy} | {:.1} | {:.1} | {:.1} / {:.1} / {:.1} | {:.1} | {:.1} |",
            us(&r.e2e, 0.5),
            us(&r.e2e, 0.99),
            us(&r.hops[hop::ESTIMATOR], 0.5),
            us(&r.hops[hop::CONTROLLER], 0.5),
            us(&r.hops[hop::ACTUATOR], 0.5),
            us(&r.ready, 0.5),
            r.cpu_pct
        );
    }
    if runtime::rt::num_cpus_online() < 5 {
        let _ = writeln!(
            s,
            "\n`spin` was not run: it needs a core per stage and one for the stand-in autopilot (5), this machine has {}.",
            runtime::rt::num_cpus_online()
        );
    }
    let _ = writeln!(
        s,
        "\n## The link\n\nThe serial round trip above (IMU frame written by the stand-in autopilot → its motor command read back, over the pseudo-terminal) has no byte time: a pty moves 200–400 k frames/s. A real 921600-baud UART carries 92 160 B/s: a 74-byte HIGHRES_IMU takes 0.80 ms and a 55-byte SET_ACTUATOR_CONTROL_TARGET 0.60 ms on the wire, so at most ~1245 IMU frames per second fit, and the round trip gains ≥ 1.4 ms.\n"
    );
    let _ = writeln!(
        s,
        "Files: `<configuration>.hgrm` (HdrHistogram percentile distributions, µs), `latency.png`. Configurations: (a) the real processes with iceoryx2 and event wake-ups, (b) the same with a futex doorbell in shared memory instead of iceoryx2's event (`pipeline.wake = \"futex\"`), (c) the same stages as four processes over UNIX datagram sockets, (d) the same stages as function calls in one process, (f) the bare relay: four processes with the pipeline's pinning and priorities passing samples of the pipeline's types (their traces only) through one shared-memory slot and a futex per hop, the machine's IPC floor."
    );
    let _ = std::fs::write(dir.join("report.md"), &s);
    s
}

fn run_role(stage: Stage, config: &Path, pty: &str, sock_dir: &Path, tag: &str) {
    let c = Config::load(config).expect("config");
    runtime::signals::install();
    let placement = match stage {
        Stage::UdsIngest | Stage::RelayIngest => &c.processes.ingest,
        Stage::UdsEstimator | Stage::Inproc | Stage::RelayEstimator => &c.processes.estimator,
        Stage::UdsController | Stage::RelayController => &c.processes.controller,
        Stage::UdsActuator | Stage::RelayActuator => &c.processes.actuator,
    };
    let _ = runtime::rt::apply(placement);
    let s = Sockets {
        dir: sock_dir.to_path_buf(),
    };
    match stage {
        Stage::UdsIngest => variants::uds_ingest(&c, pty, &s),
        Stage::UdsEstimator => variants::uds_estimator(&c, &s),
        Stage::UdsController => variants::uds_controller(&c, &s),
        Stage::UdsActuator => variants::uds_actuator(&c, pty, &s),
        Stage::Inproc => variants::inproc(&c, pty, &s),
        Stage::RelayIngest => relay::relay_ingest(pty, tag),
        Stage::RelayEstimator => relay::relay_estimator(tag),
        Stage::RelayController => relay::relay_controller(tag),
        Stage::RelayActuator => relay::relay_actuator(&c, pty, tag, &s),
    }
}

fn main() {
    let args = Args::parse();
    if let Some(Role::Run {
        stage,
        config,
        pty,
        sock_dir,
        tag,
    }) = &args.role
    {
        run_role(*stage, config, pty, sock_dir, tag);
        return;
    }
    services::runtime::node::quiet_iceoryx_log();
    let base = match &args.config {
        Some(p) => Config::load(p).expect("config"),
        None => Config::default_config(),
    };
    let seconds = args.seconds.unwrap_or(if args.quick { 2.0 } else { 3.0 });
    let dir = args
        .out
        .clone()
        .unwrap_or_else(|| PathBuf::from("bench/reports").join(services::runtime::run_stamp()));
    std::fs::create_dir_all(&dir).expect("report dir");

    eprintln!("machine floor…");
    let floor = floor::cyclictest(if args.quick { 4 } else { 15 }).unwrap_or_else(|| {
        let d = StallDetector::start(Some(0), 80);
        std::thread::sleep(Duration::from_secs(if args.quick { 4 } else { 15 }));
        d.stop()
    });

    let mut variants = vec![];
    for realtime in [true, false] {
        for hog in [false, true] {
            for transport in [
                Transport::IoxEvent,
                Transport::IoxFutex,
                Transport::IoxKeepAlive,
                Transport::Uds,
                Transport::InProcess,
                Transport::BareRelay,
            ] {
                // The quick run keeps the baselines to the headline cases.
                if args.quick && transport != Transport::IoxEvent && (hog || !realtime) {
                    continue;
                }
                variants.push(Variant {
                    transport,
                    realtime,
                    hog,
                    tweak: &[],
                    name: "",
                });
            }
        }
    }
    // pipeline.wait: the strategies need priorities that fall along the
    // chain on the shared core (the config refuses spin_then_block without);
    // "block" under the same priorities separates their effect from the
    // strategy's. "spin" needs a core per stage (five here with the
    // stand-in autopilot): it runs only where the machine has them.
    let spin_cores = runtime::rt::num_cpus_online() >= 5;
    for (tweak, name) in [
        (CHAIN_BLOCK, "chain-block"),
        (CHAIN_SPIN_THEN_BLOCK, "chain-spin_then_block"),
    ]
    .into_iter()
    .chain(spin_cores.then_some((SPIN_OWN_CORES, "spin-own-cores")))
    {
        variants.push(Variant {
            transport: Transport::IoxEvent,
            realtime: true,
            hog: false,
            tweak,
            name,
        });
    }
    let long = args.long.then(|| {
        eprintln!("long run: 600 s of (a), pinned + FIFO, idle…");
        run_variant(
            &base,
            Variant {
                transport: Transport::IoxEvent,
                realtime: true,
                hog: false,
                tweak: &[],
                name: "600 s",
            },
            600.0,
            &dir,
        )
    });
    let mut results = vec![];
    let mut progress = services::progress::Progress::new("latency", variants.len());
    for v in variants {
        progress.start(&v.label());
        let r = run_variant(&base, v, seconds, &dir);
        if r.samples == 0 {
            // Seen when quadctl next to this binary was built from other
            // sources: its topics' settings differ and every process exits.
            eprintln!(
                "warning: {} delivered no samples: its processes did not run (a quadctl built from other sources than this binary? run `cargo build --release --workspace`)",
                v.label()
            );
        }
        write_hgrm(&r.e2e, &dir.join(format!("{}.hgrm", v.key())));
        results.push(r);
        progress.finish_step();
    }
    progress.finish();
    if let Some(l) = &long {
        write_hgrm(&l.e2e, &dir.join(format!("{}.hgrm", l.variant.key())));
    }
    write_hgrm(&floor.latency, &dir.join("machine-floor.hgrm"));
    if let Err(e) = plot(&results, &floor, &dir.join("latency.png")) {
        eprintln!("latency.png: {e}");
    }
    let text = report(&results, &floor, &dir, seconds, long.as_ref());
    let _ = std::fs::remove_dir_all(dir.join("work"));
    println!("{text}");
    println!("report: {}", dir.join("report.md").display());
}
