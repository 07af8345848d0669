//! `quadctl fly`: the main job. Starts the simulated Pixhawk and the four
//! pipeline processes under the supervisor, flies the scripted scenario
//! (arm, take-off, hover, the steps of Fig. 6.3, land, disarm) while
//! showing a live status line, then prints the summary and writes the log,
//! the summary JSON and PNG plots under `runs/<timestamp>/`.
//!
//! `quadctl compare` flies all three controllers and prints Table 6.1 made
//! quantitative.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::Args;
use ipc_types::{
    ActuatorSample, AttitudeSample, ControlSample, TopicSubscriber, TruthSample, QUEUE_DEEPEST,
};

use flight_processes::common::read_status;
use flight_processes::error::CliError;
use flight_processes::launch::{FlightStart, LaunchError};
use flight_processes::supervisor::{wait_until_wired, Role, Supervisor, Wiring};
use flight_report::plots;
use flight_report::summary::{self, FlightRecord, LatencyHistograms, Summary};
use flight_settings::config::{Config, ControllerKind, SimTransport};
use flight_sim::Simulator;
use ipc_types::monotonic_ns;

#[derive(Debug, Clone, Args)]
pub struct FlyArgs {
    /// Configuration file [default: the built-in config/default.toml]
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Override one key, e.g. --set observer.k1=1.0 (repeatable)
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub overrides: Vec<String>,
    /// The control law [default: controller.kind of the configuration]
    #[arg(long, value_enum)]
    pub controller: Option<ControllerArg>,
    /// Run the simulated Pixhawk in lockstep: deterministic, faster than real time
    #[arg(long)]
    pub lockstep: bool,
    /// Link to the simulated Pixhawk [default: autopilot.transport]
    #[arg(long, value_enum)]
    pub transport: Option<TransportArg>,
    /// Print the summary as one JSON object on stdout (progress goes to stderr)
    #[arg(long)]
    pub json: bool,
    /// Where the run folders go
    #[arg(long, default_value = "runs")]
    pub runs_dir: PathBuf,
    /// Skip the PNG plots
    #[arg(long)]
    pub no_plots: bool,
    /// Stop after this much simulated time, s [default: the whole script]
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// No live status line
    #[arg(long)]
    pub quiet: bool,
    /// Start the pipeline processes in this order (any order works)
    #[arg(long, value_enum, value_delimiter = ',', hide = true)]
    pub start_order: Vec<Role>,
    /// Run the dedicated process binaries (`ingest`, `estimator`, … next to
    /// quadctl) instead of `quadctl process <role>`
    #[arg(long)]
    pub dedicated_binaries: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ControllerArg {
    Pd,
    Pid,
    Nested,
}

impl From<ControllerArg> for ControllerKind {
    fn from(c: ControllerArg) -> Self {
        match c {
            ControllerArg::Pd => ControllerKind::Pd,
            ControllerArg::Pid => ControllerKind::Pid,
            ControllerArg::Nested => ControllerKind::Nested,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TransportArg {
    Pty,
    Udp,
}

/// What a flight produced.
pub struct FlightResult {
    pub summary: Summary,
    pub run_dir: PathBuf,
    pub outcome: Outcome,
}

/// Whether the vehicle stayed upright and came back down (true state).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome {
    /// Largest true tilt (angle of the body z axis from the vertical), deg.
    pub max_tilt_deg: f64,
    /// The last true state is on the ground (within 0.1 m) and at rest
    /// (below 0.3 m/s).
    pub landed: bool,
}

impl Outcome {
    pub fn from_truth(truth: &[TruthSample]) -> Self {
        let max_tilt_deg = truth
            .iter()
            .map(|t| {
                let q = flight_core::math::Quat::from_array(t.q);
                let z = q.rotate(&flight_core::math::Vec3::z());
                z.z.clamp(-1.0, 1.0).acos().to_degrees()
            })
            .fold(0.0, f64::max);
        let landed = truth.last().is_some_and(|t| {
            let v = t.velocity_m_s;
            t.position_m[2] > -0.1 && (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt() < 0.3
        });
        Self {
            max_tilt_deg,
            landed,
        }
    }
}

/// The effective configuration of a flight.
pub fn flight_config(args: &FlyArgs) -> Result<Config, CliError> {
    let mut config = match &args.config {
        Some(p) => Config::load(p)?,
        None => Config::default_config(),
    };
    if !args.overrides.is_empty() {
        config = config.with_overrides(&args.overrides)?;
    }
    if let Some(c) = args.controller {
        config.controller.kind = c.into();
    }
    if config.actuator.backend == flight_settings::config::OutputBackend::Px4Rates {
        // Only the nested law's outer loop (6.19) runs here (the summary
        // names what flies).
        config.controller.kind = flight_settings::config::ControllerKind::Nested;
    }
    if let Some(t) = args.transport {
        config.autopilot.transport = match t {
            TransportArg::Pty => SimTransport::Pty,
            TransportArg::Udp => SimTransport::Udp,
        };
    }
    if args.lockstep {
        // The simulated Pixhawk waits for every command, so wall-clock
        // deadlines say nothing about the flight: the watchdog and the
        // actuator's staleness check would only add nondeterminism.
        config.estimator.watchdog = false;
        config.actuator.input_deadline_ms = 1000.0;
        // The sim and the pipeline strictly alternate in lockstep: sharing
        // the pipeline's core saves two cross-core wake-ups per step.
        config.processes.sim.core = config.processes.estimator.core;
    }
    // A unique instance: flights (and tests) never share a topic.
    config.pipeline.instance = format!(
        "{}-{}-{}",
        config.pipeline.instance,
        std::process::id(),
        monotonic_ns() % 1_000_000
    );
    Ok(config)
}

/// Flies one scenario and returns its summary.
pub fn fly(args: &FlyArgs, progress: bool) -> Result<FlightResult, CliError> {
    let config = flight_config(args)?;
    let problems = config.validate_sim();
    if !problems.is_empty() {
        return Err(CliError::Usage(problems.join("\n")));
    }
    // The script's phases (for the summary) come from the same pure code the sim runs.
    let script = Simulator::new(&config)
        .map_err(CliError::runtime)?
        .script()
        .clone();
    let run_dir = unique_dir(&args.runs_dir.join(flight_runtime::run_stamp()))?;
    let cfg_path = run_dir.join("config.toml");
    std::fs::write(
        &cfg_path,
        toml::to_string(&config).map_err(CliError::runtime)?,
    )
    .map_err(CliError::runtime)?;
    let order = start_order(args)?;
    let start = FlightStart {
        dir: run_dir.clone(),
        config_path: cfg_path,
        truth_log: run_dir.join("truth.csv"),
        lockstep: args.lockstep,
        duration_s: args.duration_s,
        dedicated_binaries: args.dedicated_binaries,
    };
    flight_runtime::signals::install();
    let mut flight = LiveFlight::start(&start, &config, &order)?;
    if progress {
        eprintln!(
            "flying: {} controller, {} over {} (run folder {})",
            format!("{:?}", config.controller.kind).to_lowercase(),
            if args.lockstep {
                "lockstep"
            } else {
                "real time"
            },
            flight.url,
            run_dir.display()
        );
    }
    flight.sup.signal(Role::Sim, libc::SIGUSR1);
    flight.collect(progress, &script);
    flight.sup.stop_all(Duration::from_secs(2));
    ipc_types::doorbell::remove_bells(&config.pipeline.instance);
    flight.drain();

    let rec = &flight.rec;
    let base = read_status(&start.status_path(Role::Sim))
        .and_then(|s| s.get("clock_base_us").and_then(|v| v.as_u64()))
        .unwrap_or_else(|| {
            rec.truth
                .first()
                .map_or(0, |t| t.sim_time_us.saturating_sub(1000))
        });
    let rows = summary::join(rec, base);
    let missed = rec.attitude.last().map_or(0, |a| a.missed_deadlines);
    let mut s = summary::summarize(
        &rows,
        script.phases(),
        &flight.lat,
        missed,
        &format!("{:?}", config.controller.kind).to_lowercase(),
        args.lockstep,
    );
    s.notes.extend(flight.notes(&start));
    write_outputs(&run_dir, &rows, &s, args.no_plots)?;
    Ok(FlightResult {
        summary: s,
        run_dir,
        outcome: Outcome::from_truth(&flight.rec.truth),
    })
}

/// `--start-order`, checked: each pipeline role once.
fn start_order(args: &FlyArgs) -> Result<Vec<Role>, CliError> {
    if args.start_order.is_empty() {
        return Ok(Role::PIPELINE.to_vec());
    }
    let o = args.start_order.clone();
    if o.len() != Role::PIPELINE.len() || !Role::PIPELINE.iter().all(|r| o.contains(r)) {
        return Err(CliError::Usage(
            "--start-order must name ingest, estimator, controller and actuator once each".into(),
        ));
    }
    Ok(o)
}

fn launch_err(e: LaunchError) -> CliError {
    match e {
        LaunchError::MissingBinary(_) => CliError::Usage(e.to_string()),
        e => CliError::runtime(e),
    }
}

/// A flight in progress: its processes and what the collector has read.
struct LiveFlight {
    sup: Supervisor,
    // Declared before `_node` so they drop first.
    truth_sub: TopicSubscriber<TruthSample>,
    att_sub: TopicSubscriber<AttitudeSample>,
    ctl_sub: TopicSubscriber<ControlSample>,
    act_sub: TopicSubscriber<ActuatorSample>,
    _node: iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
    url: String,
    rec: FlightRecord,
    lat: LatencyHistograms,
}

impl LiveFlight {
    /// Starts the sim, the pipeline and the readers the configuration
    /// enables, and waits until every topic is wired.
    fn start(start: &FlightStart, config: &Config, order: &[Role]) -> Result<Self, CliError> {
        let mut sup = Supervisor::new().map_err(CliError::runtime)?;
        let (url, command_url) = start
            .start_sim(&mut sup, Duration::from_secs(10))
            .map_err(launch_err)?;
        // Collect everything from the start.
        let instance = &config.pipeline.instance;
        let (node, _) = flight_runtime::node::create(&format!("fly-{}", std::process::id()))
            .map_err(CliError::runtime)?;
        let truth_sub = TopicSubscriber::open_polled(&node, instance, QUEUE_DEEPEST)
            .map_err(CliError::runtime)?;
        let att_sub = TopicSubscriber::open_polled(&node, instance, QUEUE_DEEPEST)
            .map_err(CliError::runtime)?;
        let ctl_sub = TopicSubscriber::open_polled(&node, instance, QUEUE_DEEPEST)
            .map_err(CliError::runtime)?;
        let act_sub = TopicSubscriber::open_polled(&node, instance, QUEUE_DEEPEST)
            .map_err(CliError::runtime)?;
        start
            .start_pipeline(&mut sup, order, &url, &command_url)
            .map_err(launch_err)?;
        // The flight log and the ground-station link read the topics; they
        // start with the pipeline so they see the flight from its first sample.
        let readers = flight_processes::launch::readers(config, &start.dir);
        for (role, extra) in &readers {
            start
                .start_reader(&mut sup, *role, extra.clone())
                .map_err(launch_err)?;
        }
        wait_until_wired(
            &node,
            instance,
            &mut sup,
            Wiring {
                readers: readers.len(),
                collector_reads_imu: false,
            },
            Duration::from_secs(15),
        )?;
        Ok(Self {
            sup,
            truth_sub,
            att_sub,
            ctl_sub,
            act_sub,
            _node: node,
            url,
            rec: FlightRecord::default(),
            lat: LatencyHistograms::default(),
        })
    }

    fn drain(&mut self) {
        drain(&self.truth_sub, &mut self.rec.truth);
        drain(&self.att_sub, &mut self.rec.attitude);
        drain(&self.ctl_sub, &mut self.rec.control);
    }

    /// Records every sample until the sim ends (or a stop is requested),
    /// with a live status line when `progress`.
    fn collect(&mut self, progress: bool, script: &flight_sim::Script) {
        let mut next_status = monotonic_ns();
        let tty = std::io::stderr().is_terminal();
        let started = monotonic_ns();
        // Polled on a 5 ms tick, not woken per sample: a woken collector
        // would cost the actuator a notification and the shared cores a
        // wake-up every cycle (the queues hold 4 s of real-time flight).
        let mut ticker = flight_runtime::ticker::Ticker::new(COLLECT_PERIOD_NS);
        loop {
            ticker.wait();
            self.drain();
            let before = self.rec.actuator.len();
            drain(&self.act_sub, &mut self.rec.actuator);
            for a in &self.rec.actuator[before..] {
                self.lat.record(a);
            }
            self.sup.poll();
            if self.sup.finished(Role::Sim) || flight_runtime::signals::stop_requested() {
                break;
            }
            let now = monotonic_ns();
            if progress && now >= next_status {
                next_status = now + if tty { 250_000_000 } else { 2_000_000_000 };
                let line = status_line(&self.rec, &self.lat, script, now - started);
                if tty {
                    eprint!("\r{line}\x1b[K");
                } else {
                    eprintln!("{line}");
                }
            }
        }
        if progress && tty {
            eprintln!();
        }
    }

    /// The summary's notes: restarts and exits, samples the collector
    /// lost, and the sim's and logger's counters that say something went wrong.
    fn notes(&self, start: &FlightStart) -> Vec<String> {
        let mut notes = vec![];
        for e in &self.sup.events {
            if !matches!(
                e.what,
                flight_processes::supervisor::EventKind::Started { .. }
            ) {
                notes.push(format!("{} {:?}", e.role.name(), e.what));
            }
        }
        // Every step publishes one truth sample and, once the pipeline answers,
        // one attitude; the controller answers each attitude it takes (after
        // a burst only the newest: its `skipped_samples`), the actuator each
        // command. Fewer means the collector fell behind its queues and the
        // summary lacks those samples.
        let truth_n = self.rec.truth.len();
        let skipped = read_status(&start.status_path(Role::Controller))
            .and_then(|st| st.get("skipped_samples")?.as_u64())
            .unwrap_or(0) as usize;
        if skipped > 0 {
            notes.push(format!(
                "controller skipped_samples: {skipped} (attitudes that came in a burst; it answered the newest)"
            ));
        }
        let answered = truth_n.saturating_sub(skipped);
        for (what, n, expected) in [
            ("attitude", self.rec.attitude.len(), truth_n),
            ("control", self.rec.control.len(), answered),
            ("actuator", self.rec.actuator.len(), answered),
        ] {
            if n + 2 < expected {
                notes.push(format!(
                    "collector lost {what} samples: {n} of {expected} published (summary incomplete)"
                ));
            }
        }
        let counters = [
            (
                Role::Sim,
                &[
                    "lockstep_waits_timed_out",
                    "deadline_misses",
                    "frames_dropped_uart",
                    "offboard_loss_events",
                ][..],
            ),
            (Role::Logger, &["bytes_lost", "imu_gaps"][..]),
        ];
        for (role, keys) in counters {
            if let Some(st) = read_status(&start.status_path(role)) {
                for key in keys {
                    if let Some(v) = st.get(key).and_then(|v| v.as_u64()).filter(|v| *v > 0) {
                        notes.push(format!("{} {key}: {v}", role.name()));
                    }
                }
            }
        }
        notes
    }
}

fn unique_dir(base: &Path) -> Result<PathBuf, CliError> {
    for i in 0..100 {
        let p = if i == 0 {
            base.to_path_buf()
        } else {
            PathBuf::from(format!("{}-{i}", base.display()))
        };
        if std::fs::create_dir_all(p.parent().unwrap_or(Path::new("."))).is_ok()
            && std::fs::create_dir(&p).is_ok()
        {
            return Ok(p);
        }
    }
    Err(CliError::runtime(format!(
        "cannot create a run folder under {}",
        base.display()
    )))
}

/// How often the collector reads the topics.
const COLLECT_PERIOD_NS: u64 = 5_000_000;

fn drain<T: ipc_types::TopicSample>(sub: &TopicSubscriber<T>, out: &mut Vec<T>) {
    while let Ok(Some(s)) = sub.receive() {
        out.push(s);
    }
}

fn status_line(
    rec: &FlightRecord,
    lat: &LatencyHistograms,
    script: &flight_sim::Script,
    wall_ns: u64,
) -> String {
    let t = rec.truth.last();
    let a = rec.attitude.last();
    let sim_t = t.map_or(0.0, |t| {
        let first = rec.truth.first().map_or(t.sim_time_us, |f| f.sim_time_us);
        (t.sim_time_us - first) as f64 / 1e6
    });
    let phase = &script.phase_at(sim_t).name;
    let deg = |v: f64| v.to_degrees();
    let (er, ep, ey) = a.map_or((0.0, 0.0, 0.0), |a| {
        (
            deg(a.euler_rad[0]),
            deg(a.euler_rad[1]),
            deg(a.euler_rad[2]),
        )
    });
    let rate = a.map_or(0.0, |a| a.imu_rate_hz);
    let alt = t.map_or(0.0, |t| -t.position_m[2]);
    format!(
        "t={sim_t:5.1}s ({:4.1}× real time) {phase:<14} imu {rate:6.0} Hz  att r={er:+6.1} p={ep:+6.1} y={ey:+6.1}°  alt {alt:4.2} m  e2e p50 {:5.1} µs p99 {:6.1} µs  missed {}",
        sim_t / (wall_ns as f64 / 1e9).max(1e-3),
        lat.end_to_end.value_at_quantile(0.5) as f64 / 1e3,
        lat.end_to_end.value_at_quantile(0.99) as f64 / 1e3,
        a.map_or(0, |a| a.missed_deadlines),
    )
}

fn write_outputs(
    dir: &Path,
    rows: &[summary::Row],
    s: &Summary,
    no_plots: bool,
) -> Result<(), CliError> {
    let mut csv = String::from(
        "t_s,roll_ref_deg,pitch_ref_deg,yaw_ref_deg,roll_est_deg,pitch_est_deg,yaw_est_deg,roll_true_deg,pitch_true_deg,yaw_true_deg,estimator_err_deg,pwm1,pwm2,pwm3,pwm4,armed,latency_us\n",
    );
    for r in rows {
        use std::fmt::Write;
        let _ = writeln!(
            csv,
            "{:.4},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.3},{:.4},{},{},{},{},{},{}",
            r.t_s,
            r.reference_deg[0],
            r.reference_deg[1],
            r.reference_deg[2],
            r.estimate_deg[0],
            r.estimate_deg[1],
            r.estimate_deg[2],
            r.truth_deg[0],
            r.truth_deg[1],
            r.truth_deg[2],
            r.estimator_angle_deg,
            r.pwm_us[0],
            r.pwm_us[1],
            r.pwm_us[2],
            r.pwm_us[3],
            r.armed as u8,
            r.latency_ns
                .map_or(String::new(), |l| format!("{:.2}", l as f64 / 1e3)),
        );
    }
    std::fs::write(dir.join("flight.csv"), csv).map_err(CliError::runtime)?;
    std::fs::write(
        dir.join("summary.json"),
        serde_json::to_string_pretty(s).map_err(CliError::runtime)?,
    )
    .map_err(CliError::runtime)?;
    std::fs::write(dir.join("summary.txt"), s.to_text()).map_err(CliError::runtime)?;
    if !no_plots {
        let title = format!(
            "{} controller: estimated vs reference attitude, motor PWM",
            s.controller
        );
        if let Err(e) = plots::attitude_figure(rows, &title, &dir.join("attitude.png")) {
            eprintln!("quadctl: plot attitude.png: {e}");
        }
        let lat: Vec<f64> = rows
            .iter()
            .filter_map(|r| r.latency_ns)
            .map(|l| l as f64 / 1e3)
            .collect();
        if let Err(e) = plots::latency_figure(
            &lat,
            "IMU received → motor command sent",
            &dir.join("latency.png"),
        ) {
            eprintln!("quadctl: plot latency.png: {e}");
        }
    }
    Ok(())
}

pub fn run(args: &FlyArgs) -> Result<(), CliError> {
    let r = fly(args, !args.quiet)?;
    if args.json {
        println!(
            "{}",
            serde_json::to_string(&r.summary).map_err(CliError::runtime)?
        );
    } else {
        println!("{}", r.summary.to_text());
        println!("log, summary and plots: {}", r.run_dir.display());
    }
    Ok(())
}

/// `quadctl compare`: the three controllers on the same scenario.
pub fn compare(args: &FlyArgs) -> Result<(), CliError> {
    let mut results = vec![];
    let controllers = [ControllerArg::Pd, ControllerArg::Pid, ControllerArg::Nested];
    // On a terminal the bar (controller, elapsed, ETA) replaces each
    // flight's live status line; elsewhere both print plain lines.
    let bar = flight_report::progress::interactive();
    let mut progress =
        (!args.quiet).then(|| flight_report::progress::Progress::new("compare", controllers.len()));
    for c in controllers {
        let mut a = args.clone();
        a.controller = Some(c);
        if let Some(p) = &mut progress {
            p.start(&format!("{c:?} controller").to_lowercase());
        }
        let r = fly(&a, !args.quiet && !bar)?;
        if let Some(p) = &mut progress {
            p.finish_step();
        }
        results.push(r);
    }
    if let Some(p) = progress {
        p.finish();
    }
    if args.json {
        let all: Vec<&Summary> = results.iter().map(|r| &r.summary).collect();
        println!(
            "{}",
            serde_json::to_string(&all).map_err(CliError::runtime)?
        );
        return Ok(());
    }
    println!(
        "Table 6.1, quantitative (hover: max |error| of the true attitude; steps: true attitude)\n"
    );
    println!(
        "{:<8} {:>22} {:>22} {:>26} {:>14}",
        "",
        "hover roll/pitch/yaw °",
        "hover rms r/p/y °",
        "steps rise s / overshoot %",
        "e2e p50/p99 µs"
    );
    for r in &results {
        let s = &r.summary;
        let hover = s.phase("hover");
        let h = |f: &dyn Fn(&summary::AxisStats) -> f64| {
            hover.map_or("—".to_string(), |p| {
                format!("{:.2}/{:.2}/{:.2}", f(&p.roll), f(&p.pitch), f(&p.yaw))
            })
        };
        let steps: Vec<String> = s
            .steps
            .iter()
            .map(|st| {
                format!(
                    "{}:{}/{:.0}",
                    st.axis,
                    st.rise_s.map_or("—".into(), |x| format!("{x:.2}")),
                    st.overshoot_pct
                )
            })
            .collect();
        println!(
            "{:<8} {:>22} {:>22} {:>26} {:>14}",
            s.controller,
            h(&|a| a.max_err_deg),
            h(&|a| a.rms_err_deg),
            steps.join(" "),
            format!(
                "{:.0}/{:.0}",
                s.latency_us.end_to_end.p50, s.latency_us.end_to_end.p99
            )
        );
    }
    for r in &results {
        println!("{}: {}", r.summary.controller, r.run_dir.display());
    }
    Ok(())
}
