//! One flight of the fault campaign: the simulated Pixhawk and the four
//! pipeline processes under the [`Supervisor`] (as `quadctl fly` starts
//! them), every topic recorded in memory, the sim's control socket for
//! run-time faults, and kill/stop/continue of any process.
//!
//! The campaign drives it step by step ([`Flight::pump`] between actions),
//! so each injected fault has an exact CLOCK_MONOTONIC time to measure from.

use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::time::Duration;

use ipc_types::{
    safe_state, ActuatorSample, AttitudeSample, ControlSample, ImuSample, TopicSample,
    TopicSubscriber, TruthSample, QUEUE_DEEPEST,
};

use flight_processes::common::read_status;
use flight_processes::launch::FlightStart;
use flight_processes::sim::SimControl;
use flight_processes::supervisor::{EventKind, Role, Supervisor, SupervisorEvent};
use flight_settings::config::Config;
use ipc_types::monotonic_ns;

/// What went wrong starting or running a flight.
#[derive(Debug, thiserror::Error)]
pub enum FlightError {
    #[error("{0}")]
    Start(String),
    #[error("{what}: {source}")]
    Io {
        what: String,
        source: std::io::Error,
    },
}

fn io(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> FlightError {
    let what = what.into();
    move |source| FlightError::Io { what, source }
}

/// How to fly.
#[derive(Debug, Clone)]
pub struct FlightSpec {
    /// The quadctl executable whose `process <role>` runs each child.
    pub exe: PathBuf,
    /// The run folder (created): config, logs, status files, truth.csv.
    pub dir: PathBuf,
    pub config: Config,
    pub lockstep: bool,
    /// The sim's truth log [default: `<dir>/truth.csv`].
    pub truth_log: Option<PathBuf>,
    /// Also record every ImuSample (the sensor-fault checks read it).
    pub record_imu: bool,
    /// Also start the topic readers the configuration enables (`[logger]`
    /// to `<dir>/flight.ulg`, `[telemetry]`), as `quadctl fly` does.
    pub readers: bool,
}

/// Everything the topics carried, in arrival order.
#[derive(Debug, Default, Clone)]
pub struct FlightData {
    pub truth: Vec<TruthSample>,
    pub imu: Vec<ImuSample>,
    pub attitude: Vec<AttitudeSample>,
    pub control: Vec<ControlSample>,
    pub actuator: Vec<ActuatorSample>,
}

impl FlightData {
    /// When the actuator sent its `i`-th recorded command (its publish hop).
    pub fn sent_ns(a: &ActuatorSample) -> u64 {
        a.trace.hop_ns[ipc_types::hop::ACTUATOR]
    }
}

/// The pulses the autopilot applied, one row per simulator step (truth.csv).
#[derive(Debug, Default, Clone)]
pub struct AppliedPwm {
    pub rows: usize,
    pub out_of_range: usize,
    pub min_us: u16,
    pub max_us: u16,
    /// Rows flagged offboard-lost by the autopilot.
    pub offboard_lost_rows: usize,
}

/// A finished flight.
#[derive(Debug, Clone)]
pub struct FlightRecord {
    pub data: FlightData,
    pub events: Vec<SupervisorEvent>,
    pub dir: PathBuf,
    /// Lines with "panicked" in any child's log.
    pub panics: Vec<String>,
    /// None: truth.csv missing or unreadable (e.g. on /dev/full).
    pub applied: Option<AppliedPwm>,
    /// The take-off's refused arms, each with the controller's reason.
    pub arm_refusals: Vec<String>,
}

impl FlightRecord {
    pub fn status(&self, role: Role) -> Option<serde_json::Value> {
        read_status(&self.dir.join(format!("{}.status.json", role.name())))
    }

    /// Exits of children that were not a kill of ours: code 101 is a Rust panic.
    pub fn panicked_exits(&self) -> usize {
        self.events
            .iter()
            .filter(|e| {
                matches!(
                    e.what,
                    EventKind::Exited {
                        code: Some(101),
                        ..
                    }
                )
            })
            .count()
    }
}

pub struct Flight {
    sup: Supervisor,
    // Declared before `node` so they drop first.
    truth_sub: TopicSubscriber<TruthSample>,
    imu_sub: Option<TopicSubscriber<ImuSample>>,
    att_sub: TopicSubscriber<AttitudeSample>,
    ctl_sub: TopicSubscriber<ControlSample>,
    act_sub: TopicSubscriber<ActuatorSample>,
    _node: iceoryx2::node::Node<iceoryx2::prelude::ipc::Service>,
    pub data: FlightData,
    pub config: Config,
    dir: PathBuf,
    truth_log: PathBuf,
    started_ns: u64,
    /// The take-off's refused arms, each with the controller's reason.
    pub arm_refusals: Vec<String>,
    /// The estimate the estimator's restart arguments hold.
    warm: Option<flight_stages::estimator::WarmStart>,
}

impl Flight {
    /// Starts the sim, waits for its link, starts the pipeline, waits until
    /// every topic is wired and starts the simulation.
    pub fn start(spec: &FlightSpec) -> Result<Flight, FlightError> {
        std::fs::create_dir_all(&spec.dir).map_err(io(spec.dir.display().to_string()))?;
        let cfg_path = spec.dir.join("config.toml");
        let text = toml::to_string(&spec.config).map_err(|e| FlightError::Start(e.to_string()))?;
        std::fs::write(&cfg_path, text).map_err(io(cfg_path.display().to_string()))?;
        let instance = spec.config.pipeline.instance.clone();
        let dir = spec.dir.clone();
        let truth_log = spec
            .truth_log
            .clone()
            .unwrap_or_else(|| dir.join("truth.csv"));
        let start = FlightStart {
            dir: dir.clone(),
            config_path: cfg_path,
            truth_log: truth_log.clone(),
            lockstep: spec.lockstep,
            duration_s: None,
            dedicated_binaries: false,
        };
        let mut sup = Supervisor::with_quadctl(&spec.exe).map_err(io("supervisor"))?;
        let (url, command_url) = start
            .start_sim(&mut sup, Duration::from_secs(20))
            .map_err(|e| FlightError::Start(e.to_string()))?;

        static FLIGHTS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let k = FLIGHTS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let (node, _) = flight_runtime::node::create(&format!("faults-{}-{k}", std::process::id()))
            .map_err(|e| FlightError::Start(e.to_string()))?;
        let rt = |e: ipc_types::TopicError| FlightError::Start(e.to_string());
        let truth_sub =
            TopicSubscriber::<TruthSample>::open_polled(&node, &instance, QUEUE_DEEPEST)
                .map_err(rt)?;
        let imu_sub = if spec.record_imu {
            Some(
                TopicSubscriber::<ImuSample>::open_polled(&node, &instance, QUEUE_DEEPEST)
                    .map_err(rt)?,
            )
        } else {
            None
        };
        let att_sub =
            TopicSubscriber::<AttitudeSample>::open_polled(&node, &instance, QUEUE_DEEPEST)
                .map_err(rt)?;
        let ctl_sub =
            TopicSubscriber::<ControlSample>::open_polled(&node, &instance, QUEUE_DEEPEST)
                .map_err(rt)?;
        let act_sub =
            TopicSubscriber::<ActuatorSample>::open_polled(&node, &instance, QUEUE_DEEPEST)
                .map_err(rt)?;

        start
            .start_pipeline(&mut sup, &Role::PIPELINE, &url, &command_url)
            .map_err(|e| FlightError::Start(e.to_string()))?;
        let readers = if spec.readers {
            start_readers(&start, &mut sup, &spec.config)?
        } else {
            0
        };
        flight_processes::supervisor::wait_until_wired(
            &node,
            &instance,
            &mut sup,
            flight_processes::supervisor::Wiring {
                readers,
                collector_reads_imu: spec.record_imu,
            },
            Duration::from_secs(30),
        )
        .map_err(|e| FlightError::Start(format!("{e} ({})", dir.display())))?;
        sup.signal(Role::Sim, libc::SIGUSR1);
        Ok(Flight {
            sup,
            truth_sub,
            imu_sub,
            att_sub,
            ctl_sub,
            act_sub,
            _node: node,
            data: FlightData::default(),
            config: spec.config.clone(),
            dir,
            truth_log,
            started_ns: monotonic_ns(),
            arm_refusals: vec![],
            warm: None,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The running child's pid.
    pub fn pid(&self, role: Role) -> Option<u32> {
        self.sup.pid(role)
    }

    /// Takes every recorded sample from before `t_ns` out of [`Self::data`]
    /// (a long flight judges as it goes and keeps only a window).
    pub fn take_before(&mut self, t_ns: u64) -> FlightData {
        fn split<T>(v: &mut Vec<T>, t_ns: u64, time: impl Fn(&T) -> u64) -> Vec<T> {
            let n = v.iter().position(|x| time(x) >= t_ns).unwrap_or(v.len());
            v.drain(..n).collect()
        }
        let d = &mut self.data;
        FlightData {
            truth: split(&mut d.truth, t_ns, |t| t.publish_ns),
            imu: split(&mut d.imu, t_ns, |s| s.trace.rx_ns),
            attitude: split(&mut d.attitude, t_ns, |a| {
                a.trace.hop_ns[ipc_types::hop::ESTIMATOR]
            }),
            control: split(&mut d.control, t_ns, |c| {
                c.trace.hop_ns[ipc_types::hop::CONTROLLER]
            }),
            actuator: split(&mut d.actuator, t_ns, FlightData::sent_ns),
        }
    }

    pub fn started_ns(&self) -> u64 {
        self.started_ns
    }

    fn drain_all(&mut self) {
        drain(&self.truth_sub, &mut self.data.truth);
        if let Some(s) = &self.imu_sub {
            drain(s, &mut self.data.imu);
        }
        drain(&self.att_sub, &mut self.data.attitude);
        drain(&self.ctl_sub, &mut self.data.control);
        drain(&self.act_sub, &mut self.data.actuator);
    }

    /// Records the topics and lets the supervisor reap and restart, for `wall`.
    pub fn pump(&mut self, wall: Duration) {
        let until = monotonic_ns() + wall.as_nanos() as u64;
        loop {
            let now = monotonic_ns();
            if now >= until {
                break;
            }
            // Polled (a woken reader would cost the actuator a notification
            // per sample); the queues hold seconds of flight.
            std::thread::sleep(Duration::from_nanos((until - now).min(5_000_000)));
            self.drain_all();
            self.warm_start_args();
            self.sup.poll();
        }
        self.drain_all();
        self.warm_start_args();
        self.sup.poll();
    }

    /// A restarted estimator resumes from the newest valid estimate
    /// (as the launcher's [`WarmStartTracker`](flight_processes::supervisor::WarmStartTracker)).
    fn warm_start_args(&mut self) {
        use flight_stages::estimator::WarmStart;
        let newest = self
            .data
            .attitude
            .iter()
            .rev()
            .find_map(WarmStart::from_sample);
        if let Some(w) = newest.filter(|w| Some(*w) != self.warm) {
            self.warm = Some(w);
            self.sup
                .set_restart_args(Role::Estimator, vec!["--warm-start".into(), w.to_arg()]);
        }
    }

    /// Pumps until `done` holds (checked every few ms) or `timeout`; returns
    /// whether it held. Also stops when the simulation has ended.
    pub fn pump_until(&mut self, timeout: Duration, mut done: impl FnMut(&Flight) -> bool) -> bool {
        let until = monotonic_ns() + timeout.as_nanos() as u64;
        while monotonic_ns() < until {
            self.pump(Duration::from_millis(5));
            if done(self) {
                return true;
            }
            if self.sim_finished() {
                return false;
            }
        }
        false
    }

    pub fn sim_finished(&self) -> bool {
        self.sup.finished(Role::Sim)
    }

    /// SIGKILL to `role`; returns the CLOCK_MONOTONIC time just before the
    /// signal, or None when it is not running (between exit and restart).
    pub fn kill(&mut self, role: Role) -> Option<u64> {
        self.sup.pid(role)?;
        let t = monotonic_ns();
        self.sup.kill(role).then_some(t)
    }

    /// Any signal (SIGSTOP/SIGCONT for a hung process); time as in [`Self::kill`].
    pub fn signal(&mut self, role: Role, sig: libc::c_int) -> Option<u64> {
        self.sup.pid(role)?;
        let t = monotonic_ns();
        self.sup.signal(role, sig).then_some(t)
    }

    /// Turns the supervisor's restart of `role` off or back on.
    pub fn set_restart(&mut self, role: Role, restart: bool) {
        self.sup.set_restart(role, restart);
    }

    pub fn running(&self, role: Role) -> bool {
        self.sup.pid(role).is_some()
    }

    pub fn restarts(&self, role: Role) -> u32 {
        self.sup.restarts(role)
    }

    pub fn events(&self) -> &[SupervisorEvent] {
        &self.sup.events
    }

    /// Sends a run-time command to the sim's control socket; returns the
    /// time it was sent (the sim reads it at its next step).
    pub fn sim_control(&self, cmd: &SimControl) -> Result<u64, FlightError> {
        let json = serde_json::to_string(cmd).map_err(|e| FlightError::Start(e.to_string()))?;
        let s = UnixDatagram::unbound().map_err(io("control socket"))?;
        let t = monotonic_ns();
        s.send_to(json.as_bytes(), self.dir.join("sim.sock"))
            .map_err(io("sim control socket"))?;
        Ok(t)
    }

    pub fn status(&self, role: Role) -> Option<serde_json::Value> {
        read_status(&self.dir.join(format!("{}.status.json", role.name())))
    }

    /// The newest truth sample.
    pub fn truth(&self) -> Option<&TruthSample> {
        self.data.truth.last()
    }

    /// Whether the actuator has sent only NOMINAL commands, without a gap
    /// of more than 10 ms, over the last `window_ns` up to now.
    pub fn nominal_for(&self, window_ns: u64) -> bool {
        const GAP_NS: u64 = 10_000_000;
        let now = monotonic_ns();
        let mut next = now;
        for a in self.data.actuator.iter().rev() {
            let t = FlightData::sent_ns(a);
            if a.safe_state != safe_state::NOMINAL || next.saturating_sub(t) > GAP_NS {
                return false;
            }
            if t + window_ns <= now {
                return true;
            }
            next = t;
        }
        false
    }

    /// SIGKILL every child at once, without any cleanup (a crashed run
    /// leaves its shared memory and dead nodes behind).
    pub fn kill_all_now(mut self) -> Vec<u32> {
        let mut pids = vec![];
        for role in [Role::Sim].into_iter().chain(Role::PIPELINE) {
            if let Some(p) = self.sup.pid(role) {
                pids.push(p);
                self.sup.kill(role);
            }
        }
        // The supervisor reaps them as it drops (stop_all): nothing restarts.
        self.sup.stop_all(Duration::from_millis(500));
        pids
    }

    /// Stops every child (SIGTERM, then SIGKILL), collects the rest of the
    /// topics and the files.
    pub fn finish(mut self) -> FlightRecord {
        self.pump(Duration::from_millis(20));
        self.sup.stop_all(Duration::from_secs(3));
        // The flight's doorbell files (iceoryx2 removes its own resources).
        ipc_types::doorbell::remove_bells(&self.config.pipeline.instance);
        std::thread::sleep(Duration::from_millis(20));
        self.drain_all();
        self.write_records();
        let panics = find_panics(&self.dir);
        // Only a regular file (reading /dev/full never ends).
        let applied = std::fs::metadata(&self.truth_log)
            .is_ok_and(|m| m.is_file())
            .then(|| read_applied_pwm(&self.truth_log, &self.config))
            .flatten();
        FlightRecord {
            data: std::mem::take(&mut self.data),
            events: self.sup.events.clone(),
            dir: self.dir.clone(),
            panics,
            applied,
            arm_refusals: std::mem::take(&mut self.arm_refusals),
        }
    }
}

impl Flight {
    /// actuator.csv (every command as published) and events.json (the
    /// supervisor's), for the post-mortem of a trial.
    fn write_records(&self) {
        use std::fmt::Write;
        let mut csv = String::from(
            "sent_ns,write_ns,rx_ns,sensor_time_us,safe_state,flags,pwm1,pwm2,pwm3,pwm4\n",
        );
        for a in &self.data.actuator {
            let _ = writeln!(
                csv,
                "{},{},{},{},{},{},{},{},{},{}",
                FlightData::sent_ns(a),
                a.write_ns,
                a.trace.rx_ns,
                a.trace.sensor_time_us,
                a.safe_state,
                a.flags,
                a.pwm_us[0],
                a.pwm_us[1],
                a.pwm_us[2],
                a.pwm_us[3]
            );
        }
        let _ = std::fs::write(self.dir.join("actuator.csv"), csv);
        if let Ok(j) = serde_json::to_string_pretty(&self.sup.events) {
            let _ = std::fs::write(self.dir.join("events.json"), j);
        }
    }
}

fn drain<T: TopicSample>(sub: &TopicSubscriber<T>, out: &mut Vec<T>) {
    while let Ok(Some(s)) = sub.receive() {
        out.push(s);
    }
}

/// Starts the readers `config` enables, as `quadctl fly` does; how many.
fn start_readers(
    start: &FlightStart,
    sup: &mut Supervisor,
    config: &Config,
) -> Result<usize, FlightError> {
    let err = |e: flight_processes::launch::LaunchError| FlightError::Start(e.to_string());
    let mut readers = 0;
    if config.logger.enabled {
        let out = start.dir.join("flight.ulg").display().to_string();
        start
            .start_reader(sup, Role::Logger, vec!["--output".into(), out])
            .map_err(err)?;
        readers += 1;
    }
    if config.telemetry.enabled {
        let extra = vec![
            "--logger-status".into(),
            start.status_path(Role::Logger).display().to_string(),
        ];
        start
            .start_reader(sup, Role::Telemetry, extra)
            .map_err(err)?;
        readers += 1;
    }
    Ok(readers)
}

/// Lines of the children's logs that report a panic.
pub fn find_panics(dir: &Path) -> Vec<String> {
    let mut out = vec![];
    let Ok(entries) = std::fs::read_dir(dir) else {
        return out;
    };
    for e in entries.flatten() {
        let p = e.path();
        if p.extension().is_some_and(|x| x == "log") {
            if let Ok(text) = std::fs::read_to_string(&p) {
                for l in text.lines().filter(|l| l.contains("panicked")) {
                    out.push(format!("{}: {l}", p.display()));
                }
            }
        }
    }
    out
}

/// The applied pulses of truth.csv against [min(pwm.disarmed_us, pwm.min_us), pwm.max_us].
pub fn read_applied_pwm(path: &Path, c: &Config) -> Option<AppliedPwm> {
    let t = flight_report::recording::read_columns(
        path,
        &["pwm1", "pwm2", "pwm3", "pwm4", "offboard_lost"],
        &[],
        &[],
    )
    .ok()?;
    let cols: Vec<usize> = ["pwm1", "pwm2", "pwm3", "pwm4"]
        .iter()
        .filter_map(|n| t.col(n))
        .collect();
    let lost = t.col("offboard_lost")?;
    let lo = c.pwm.disarmed_us.min(c.pwm.min_us);
    let hi = c.pwm.max_us;
    let mut a = AppliedPwm {
        rows: t.rows.len(),
        min_us: u16::MAX,
        max_us: 0,
        ..AppliedPwm::default()
    };
    for r in &t.rows {
        let mut bad = false;
        for &c in &cols {
            let p = r[c];
            bad |= !(p >= lo as f64 && p <= hi as f64);
            a.min_us = a.min_us.min(p as u16);
            a.max_us = a.max_us.max(p as u16);
        }
        a.out_of_range += bad as usize;
        a.offboard_lost_rows += (r[lost] != 0.0) as usize;
    }
    Some(a)
}
