//! Companion-computer deployment against the simulated Pixhawk over a
//! pseudo-terminal — the code path of a real serial port: `quadctl launch`'s
//! preflight (passing, with the IMU stream negotiated up from the sim's
//! PX4-like 50 Hz default, and each failure with exit status 2), the
//! supervised pipeline through a link outage and a USB unplug, both output
//! backends flying, ArduPilot's SYSID_MYGCS check, the read-back's warning
//! and failsafe, and `quadctl calibrate gyro|accel|mag|rc|esc`.
//!
//! Every test starts real processes under its own instance name and kills
//! their whole process group when it ends (also on failure).

mod common;

use std::os::unix::net::UnixDatagram;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use common::{instance, only_run, quadctl, run_quadctl, scratch, wait_file};
use flight_settings::config::Config;
use serde_json::Value;

/// A process started in its own process group; the group (the process and
/// whatever it spawned) gets SIGTERM, then SIGKILL, when the guard drops.
struct Group {
    child: Option<std::process::Child>,
}

impl Group {
    fn spawn(cmd: &mut Command) -> Group {
        cmd.process_group(0);
        Group {
            child: Some(cmd.spawn().expect("spawn")),
        }
    }

    fn pid(&self) -> i32 {
        self.child.as_ref().map_or(0, |c| c.id() as i32)
    }

    fn signal(&self, sig: i32) {
        // SAFETY: kill takes no pointers; the group is our child's.
        unsafe { libc::kill(-self.pid(), sig) };
    }

    fn signal_leader(&self, sig: i32) {
        // SAFETY: as in `signal`.
        unsafe { libc::kill(self.pid(), sig) };
    }

    /// Waits for the leader to exit, up to `timeout`.
    fn wait(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        let start = Instant::now();
        let c = self.child.as_mut()?;
        while start.elapsed() < timeout {
            if let Ok(Some(s)) = c.try_wait() {
                return Some(s);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        None
    }
}

impl Drop for Group {
    fn drop(&mut self) {
        if self.child.is_some() {
            self.signal(libc::SIGTERM);
            let _ = self.wait(Duration::from_secs(2));
            self.signal(libc::SIGKILL);
            if let Some(mut c) = self.child.take() {
                let _ = c.wait();
            }
        }
    }
}

fn workspace() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// One simulator at a time in this binary (the other test threads run the
/// tests without one meanwhile): a real-time sim steps 1 kHz physics on the
/// wall clock, and beside another sim with its pipeline, or a lockstep
/// flight that takes a whole core, it fell behind on 2 cores (a CI run, and
/// 5 of 7 whole-binary runs here on 2026-12-21: 6168 deadline misses in
/// 13 939 steps, IMU at 400–810 Hz, a stick recording 401 µs short of its
/// rest). Held by [`Sim`] until it is dropped, and by the lockstep flights.
static ONE_SIM: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_sim() -> std::sync::MutexGuard<'static, ()> {
    ONE_SIM.lock().unwrap_or_else(|e| e.into_inner())
}

/// The simulated Pixhawk alone, real time, behind a stable device symlink.
struct Sim {
    _group: Group,
    /// After `_group`: the sim's doorbells, once it is gone.
    _bells: ipc_types::doorbell::BellsGuard,
    dir: PathBuf,
    device: PathBuf,
    /// After `_group`: released once the process is gone.
    _one: std::sync::MutexGuard<'static, ()>,
}

impl Sim {
    fn start(dir: &Path, name: &str, sets: &[&str]) -> Sim {
        let one = one_sim();
        let device = dir.join("ttyPX4");
        let link_file = dir.join("sim.url");
        let _ = std::fs::remove_file(&link_file);
        let mut cmd = Command::new(quadctl());
        cmd.args(["process", "sim", "--duration-s", "120"])
            .arg("--set")
            // Its own instance: the sim's truth topic is not the pipeline's.
            .arg(format!("pipeline.instance=\"{}-sim\"", instance(name)))
            .args([
                "--set",
                "processes.sim.priority=0",
                "--set",
                "processes.sim.core=-1",
            ])
            .arg("--link-file")
            .arg(&link_file)
            .arg("--control-socket")
            .arg(dir.join("sim.sock"))
            .arg("--device-link")
            .arg(&device)
            .arg("--status-file")
            .arg(dir.join("sim.status.json"))
            .arg("--truth-log")
            .arg(dir.join("truth.csv"))
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(dir.join("sim.log")).unwrap());
        for s in sets {
            cmd.args(["--set", s]);
        }
        let group = Group::spawn(&mut cmd);
        wait_file(&link_file, Duration::from_secs(10));
        Sim {
            _group: group,
            _bells: ipc_types::doorbell::BellsGuard::new(&format!("{}-sim", instance(name))),
            dir: dir.to_path_buf(),
            device,
            _one: one,
        }
    }

    fn url(&self) -> String {
        format!("serial:{}:921600", self.device.display())
    }

    /// The link URL the sim wrote (UDP: `udp:<companion>:<sim>`).
    fn link_url(&self) -> String {
        wait_file(&self.dir.join("sim.url"), Duration::from_secs(5))
            .lines()
            .next()
            .unwrap()
            .to_string()
    }

    fn control(&self, json: &str) {
        let s = UnixDatagram::unbound().unwrap();
        s.send_to(json.as_bytes(), self.dir.join("sim.sock"))
            .expect("sim control socket");
    }

    fn status(&self) -> Value {
        status(&self.dir.join("sim.status.json"))
    }
}

fn status(path: &Path) -> Value {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null)
}

/// HIGHRES_IMU negotiated up to 1 kHz: the sim's own stream interval says it
/// was set (its default is 50 Hz), ingest's measured rate (over 10 times
/// the default) that it arrives. The exact rate is the real-time sim's pace
/// on a loaded machine (886 Hz seen alone here), judged by the flights' mean.
fn imu_at_1khz(sim: &Value, ingest: &Value) -> bool {
    num(sim, &["imu_stream_interval_us"]) == 1000.0 && num(ingest, &["imu_rate_hz"]) >= 500.0
}

fn num(v: &Value, path: &[&str]) -> f64 {
    let mut x = v;
    for p in path {
        x = &x[*p];
    }
    x.as_f64().unwrap_or(f64::NAN)
}

/// Polls `f` until it holds or `timeout` passes.
fn eventually(timeout: Duration, what: &str, f: impl FnMut() -> bool) {
    eventually_or(timeout, what, f, String::new)
}

/// [`eventually`], the failure showing `context()` (the states it read).
fn eventually_or(
    timeout: Duration,
    what: &str,
    mut f: impl FnMut() -> bool,
    context: impl Fn() -> String,
) {
    let start = Instant::now();
    while !f() {
        assert!(
            start.elapsed() < timeout,
            "timed out after {timeout:?} waiting for {what}\n{}",
            context()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// A vehicle overlay of config/companion.toml: this test's instance, the
/// sim's device, calibrated values, unpinned, normal scheduling.
fn vehicle_config(dir: &Path, name: &str, url: &str, extra: &str) -> PathBuf {
    let p = dir.join("vehicle.toml");
    let text = format!(
        r#"base = "{companion}"
[pipeline]
instance = "{inst}"
[link]
url = "{url}"
# companion.toml's: 1.2 s left a 1 Hz heartbeat 200 ms against a host stall
heartbeat_timeout_ms = 2000
[calibration]
gyro_bias_rad_s = [0.0031, -0.0019, 0.0011]
accel_bias_m_s2 = [0.051, -0.039, 0.081]
mag_scale = [0.7216, 0.6997, 0.8478]
mag_misalignment_rad = [-0.0437, -0.0106, 0.0066]
mag_offset = [-0.0032, -0.0351, 0.0392]
[rc]
roll = {{ min_us = 969 }}
[pwm]
max_us = 2061
[processes.ingest]
core = -1
priority = 0
[processes.estimator]
core = -1
priority = 0
[processes.controller]
core = -1
priority = 0
[processes.actuator]
core = -1
priority = 0
{extra}"#,
        companion = workspace().join("config/companion.toml").display(),
        inst = instance(name),
    );
    std::fs::write(&p, text).unwrap();
    p
}

fn preflight(dir: &Path, config: &Path, sets: &[&str]) -> Output {
    let mut args = vec!["launch", "--preflight-only", "--config"];
    let c = config.display().to_string();
    args.push(&c);
    for s in sets {
        args.push("--set");
        args.push(s);
    }
    run_quadctl(&args, dir, Duration::from_secs(30))
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// Asserts exit status 2 and a FAIL line for `check` mentioning `reason`.
fn assert_fails(o: &Output, check: &str, reason: &str) {
    let t = text(o);
    assert_eq!(o.status.code(), Some(2), "exit status 2 expected:\n{t}");
    let line = t
        .lines()
        .find(|l| l.contains("FAIL"))
        .unwrap_or_else(|| panic!("no FAIL line:\n{t}"));
    assert!(
        line.contains(check) && line.contains(reason),
        "FAIL {check} … {reason} expected:\n{t}"
    );
    assert!(t.contains(&format!("preflight failed: {check}")), "{t}");
    assert!(!t.contains("preflight passed"), "{t}");
}

/// The number after `key` in `line`, e.g. "HIGHRES_IMU 1000 Hz" → 1000.
fn number_after(line: &str, key: &str) -> f64 {
    let rest = &line[line
        .find(key)
        .unwrap_or_else(|| panic!("{key:?} not in {line:?}"))
        + key.len()..];
    rest.split_whitespace().next().unwrap().parse().unwrap()
}

// ---------------------------------------------------------------- preflight

#[test]
fn preflight_passes_and_negotiates_the_imu_rate_up_from_the_default() {
    let dir = scratch("dep-preflight-ok");
    // The sim streams HIGHRES_IMU at a PX4-like 50 Hz until asked.
    let sim = Sim::start(
        &dir,
        "dep-preflight-ok",
        &["autopilot.imu_default_rate_hz=50.0"],
    );
    // Root (or LimitRTPRIO) shows the real-time probe passing.
    let prio = if flight_runtime::rt::realtime_permitted(80) {
        "80"
    } else {
        "0"
    };
    let cfg = vehicle_config(&dir, "dep-preflight-ok", &sim.url(), "");
    let set = format!("processes.ingest.priority={prio}");
    let o = preflight(&dir, &cfg, &[&set]);
    let t = text(&o);
    println!("{t}");
    assert!(o.status.success(), "{t}");
    assert!(t.contains("preflight passed"), "{t}");
    for check in [
        "link URL",
        "CPU cores",
        "calibration",
        "shared memory",
        "device",
        "heartbeat",
        "streams",
        "link budget",
        "timesync",
    ] {
        assert!(
            t.lines().any(|l| l.contains(check) && !l.contains("FAIL")),
            "{check} missing:\n{t}"
        );
    }
    let streams = t.lines().find(|l| l.contains("HIGHRES_IMU")).unwrap();
    let after = number_after(streams, "HIGHRES_IMU");
    let before = number_after(streams, "(");
    assert!(
        (40.0..=60.0).contains(&before),
        "the default stream runs at ~50 Hz before the request: {streams}"
    );
    assert!(
        after >= 900.0,
        "SET_MESSAGE_INTERVAL brought it to the configured 1 kHz: {streams}"
    );
    assert!(streams.contains("accepted"), "{streams}");
    assert!(t.contains("PX4 (system 1, component 1), disarmed"), "{t}");
}

#[test]
fn preflight_fails_without_device_heartbeat_cores_calibration_or_link() {
    let dir = scratch("dep-preflight-fail");
    let name = "dep-preflight-fail";
    // No device at that path.
    let missing = format!("serial:{}/ttyNONE:921600", dir.display());
    let cfg = vehicle_config(&dir, name, &missing, "");
    assert_fails(&preflight(&dir, &cfg, &[]), "device", "No such file");

    // A device nobody answers on: a pseudo-terminal whose other side is silent.
    let silent = flight_link::pty::Pty::open().unwrap();
    let url = format!("serial:{}:921600", silent.path().display());
    let cfg = vehicle_config(&dir, name, &url, "");
    let start = Instant::now();
    assert_fails(
        &preflight(&dir, &cfg, &["link.heartbeat_timeout_ms=300"]),
        "heartbeat",
        "no autopilot HEARTBEAT within 0.3 s",
    );
    assert!(start.elapsed() < Duration::from_secs(10));

    // A core the machine does not have.
    assert_fails(
        &preflight(&dir, &cfg, &["processes.estimator.core=1000"]),
        "CPU cores",
        "processes.estimator.core = 1000",
    );

    // The shipped companion.toml: never calibrated.
    let uncalibrated = dir.join("uncalibrated.toml");
    std::fs::write(
        &uncalibrated,
        format!(
            "base = \"{}\"\n[pipeline]\ninstance = \"{}\"\n[link]\nurl = \"{url}\"\n[processes.ingest]\ncore = -1\npriority = 0\n\
             [processes.estimator]\ncore = -1\npriority = 0\n[processes.controller]\ncore = -1\npriority = 0\n\
             [processes.actuator]\ncore = -1\npriority = 0\n",
            workspace().join("config/companion.toml").display(),
            instance(name)
        ),
    )
    .unwrap();
    let o = preflight(&dir, &uncalibrated, &[]);
    assert_fails(
        &o,
        "calibration",
        "calibration.gyro_bias_rad_s (quadctl calibrate gyro)",
    );
    let t = text(&o);
    for what in ["accel", "mag", "rc", "esc"] {
        assert!(
            t.contains(&format!("quadctl calibrate {what}")),
            "{what}: {t}"
        );
    }

    // The launcher-only "sim" link.
    assert_fails(
        &preflight(&dir, &cfg, &["link.url=\"sim\""]),
        "link URL",
        "simulated Pixhawk",
    );
}

#[test]
fn preflight_fails_when_real_time_is_not_permitted() {
    let dir = scratch("dep-preflight-rt");
    let cfg = vehicle_config(&dir, "dep-preflight-rt", "serial:/dev/null:921600", "");
    // SAFETY: geteuid takes nothing.
    let root = unsafe { libc::geteuid() } == 0;
    // Drop to `nobody` (no CAP_SYS_NICE) with RLIMIT_RTPRIO 0: what a plain
    // user gets without the unit's LimitRTPRIO.
    let mut cmd = Command::new("prlimit");
    cmd.arg("--rtprio=0:0");
    if root {
        cmd.args([
            "setpriv",
            "--reuid=65534",
            "--regid=65534",
            "--clear-groups",
            "--inh-caps=-all",
        ]);
    }
    let o = cmd
        .arg(quadctl())
        .args(["launch", "--preflight-only", "--config"])
        .arg(&cfg)
        .args(["--set", "processes.controller.priority=90"])
        .current_dir(&dir)
        .output()
        .expect("prlimit/setpriv (util-linux) run quadctl");
    // the highest configured priority is the one probed
    assert_fails(&o, "real time", "SCHED_FIFO 90 refused");
    assert!(text(&o).contains("LimitRTPRIO"), "{}", text(&o));
}

#[test]
fn preflight_refuses_a_live_instance_and_cleans_a_dead_one() {
    let dir = scratch("dep-preflight-shm");
    let name = "dep-preflight-shm";
    let _bells = ipc_types::doorbell::BellsGuard::new(&instance(name));
    let cfg = vehicle_config(
        &dir,
        name,
        &format!("serial:{}/none:921600", dir.display()),
        "",
    );
    // One pipeline process of this instance, alive.
    let mut est = Group::spawn(
        Command::new(quadctl())
            .args(["process", "estimator", "--config"])
            .arg(&cfg)
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    let pid = est.pid();
    eventually(Duration::from_secs(10), "the estimator's services", || {
        !services::cli::link_session::instance_in_use(&instance(name))
            .live_nodes
            .is_empty()
    });
    let o = preflight(&dir, &cfg, &[]);
    assert_fails(&o, "shared memory", &format!("estimator-{pid}"));
    // Killed: its node is dead; the preflight removes it and goes on (to the
    // missing device).
    est.signal(libc::SIGKILL);
    est.wait(Duration::from_secs(5));
    let o = preflight(&dir, &cfg, &[]);
    let t = text(&o);
    let shm = t
        .lines()
        .find(|l| l.contains("shared memory"))
        .unwrap_or_else(|| panic!("{t}"));
    assert!(shm.contains("ok"), "{t}");
    // Its resources are gone (removed by the preflight, or by any other
    // iceoryx2 process that started meanwhile: each cleans dead nodes).
    let left = services::cli::link_session::instance_in_use(&instance(name));
    assert_eq!(
        (left.live_nodes.len(), left.dead_nodes, left.services),
        (0, 0, 0),
        "{shm}"
    );
    assert_fails(&o, "device", "No such file");
}

#[test]
fn preflight_fails_when_the_imu_stream_is_too_slow_or_the_autopilot_is_the_wrong_one() {
    let dir = scratch("dep-preflight-rate");
    let name = "dep-preflight-rate";
    // PX4 with IMU_INTEG_RATE 250: HIGHRES_IMU never exceeds the sensor rate.
    let sim = Sim::start(
        &dir,
        name,
        &["sim.imu.rate_hz=250.0", "sim.physics_substeps=4"],
    );
    let cfg = vehicle_config(&dir, name, &sim.url(), "");
    let o = preflight(&dir, &cfg, &[]);
    assert_fails(&o, "streams", "the estimator needs 1000 Hz");
    let t = text(&o);
    let line = t.lines().find(|l| l.contains("FAIL")).unwrap();
    let hz = number_after(line, "HIGHRES_IMU");
    assert!((200.0..=260.0).contains(&hz), "{line}");
    assert!(line.contains("IMU_INTEG_RATE"), "{line}");
    drop(sim);

    // An ArduPilot vehicle with the PX4 backend configured.
    let dir = scratch("dep-preflight-ap");
    let sim = Sim::start(
        &dir,
        "dep-preflight-ap",
        &["actuator.backend=\"ardupilot_rc_override\""],
    );
    let cfg = vehicle_config(&dir, "dep-preflight-ap", &sim.url(), "");
    assert_fails(
        &preflight(&dir, &cfg, &[]),
        "heartbeat",
        "does not drive ArduPilot",
    );
}

// ---------------------------------------------------------------- launch

#[test]
fn launch_supervises_the_pipeline_through_a_link_outage_and_an_unplug() {
    let dir = scratch("dep-launch");
    let name = "dep-launch";
    let sim = Sim::start(&dir, name, &[]);
    // The ground station: companion.toml's telemetry (component 191) sent here.
    let gcs = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    gcs.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let gcs_url = format!(
        "[telemetry]\nurl = \"udpout:127.0.0.1:{}\"\n",
        gcs.local_addr().unwrap().port()
    );
    let cfg = vehicle_config(&dir, name, &sim.url(), &gcs_url);
    let run = dir.join("run");
    let out = std::fs::File::create(dir.join("launch.out")).unwrap();
    let mut launch = Group::spawn(
        Command::new(quadctl())
            .args(["launch", "--status-interval-s", "0.5", "--config"])
            .arg(&cfg)
            .arg("--run-dir")
            .arg(&run)
            .current_dir(&dir)
            .stdout(out.try_clone().unwrap())
            .stderr(out),
    );
    let ingest = || status(&run.join("ingest.status.json"));
    let actuator = || status(&run.join("actuator.status.json"));
    // Up: ingest asked for 1 kHz (the sim starts at 50 Hz) and the motor
    // commands reach the sim.
    eventually(Duration::from_secs(20), "the pipeline at 1 kHz", || {
        imu_at_1khz(&sim.status(), &ingest()) && num(&actuator(), &["commands_sent"]) > 500.0
    });
    assert!(num(&ingest(), &["stream_requests"]) >= 1.0);
    ground_station_sees_the_companion(&gcs);
    let received = |s: &Sim| num(&s.status(), &["commands_received"]);
    let before = received(&sim);
    eventually(Duration::from_secs(5), "commands at the sim", || {
        received(&sim) > before
    });

    // HEARTBEATs lost longer than link.heartbeat_timeout_ms (2 s) while the
    // IMU flows: counted, and no reconnect throws the live stream away.
    let imu_before = num(&ingest(), &["counters", "imu_received"]);
    sim.control(r#"{"cmd":"heartbeat_loss","duration_ms":3500}"#);
    eventually(Duration::from_secs(10), "the heartbeat gap seen", || {
        num(&ingest(), &["heartbeat_gaps"]) >= 1.0
    });
    std::thread::sleep(Duration::from_millis(1500));
    let i = ingest();
    assert_eq!(num(&i, &["reconnects"]), 0.0, "{i}");
    // The stream went on (≥ 3 s at up to 1 kHz; the status is ≤ 1 s old and
    // a loaded simulator runs slow: a loose bound, not the rate).
    assert!(
        num(&i, &["counters", "imu_received"]) > imu_before + 1000.0,
        "IMU kept arriving through the heartbeat gap: {i}"
    );

    // The autopilot falls silent longer than link.heartbeat_timeout_ms.
    sim.control(r#"{"cmd":"link_outage","duration_ms":2500}"#);
    eventually(
        Duration::from_secs(10),
        "a reconnect after the outage",
        || num(&ingest(), &["reconnects"]) >= 1.0,
    );
    let imu = || num(&ingest(), &["counters", "imu_received"]);
    let n = imu();
    eventually(
        Duration::from_secs(10),
        "IMU samples after the outage",
        || imu() > n + 500.0,
    );

    // The USB cable: the device goes away (hang-up, path gone) and comes back
    // as a new pty behind the same path, its streams at their defaults.
    let reconnects = num(&ingest(), &["reconnects"]);
    let requests = num(&ingest(), &["stream_requests"]);
    sim.control(r#"{"cmd":"unplug","duration_ms":1500}"#);
    eventually(Duration::from_secs(5), "the unplug seen", || {
        num(&ingest(), &["reconnects"]) > reconnects
    });
    eventually(Duration::from_secs(5), "the sim unplugged", || {
        num(&sim.status(), &["unplugs"]) >= 1.0
    });
    // On a timeout: what ingest and the sim reported, and the launcher's log.
    let states = || {
        let log = std::fs::read_to_string(dir.join("launch.out")).unwrap_or_default();
        let tail: Vec<&str> = log.lines().rev().take(40).collect();
        format!(
            "ingest: {}\nsim: {}\nlaunch.out (last 40 lines, newest first):\n{}",
            ingest(),
            sim.status(),
            tail.join("\n")
        )
    };
    let before = received(&sim);
    eventually_or(
        Duration::from_secs(15),
        "commands after the replug",
        || received(&sim) > before + 200.0,
        states,
    );
    eventually_or(
        Duration::from_secs(10),
        "1 kHz negotiated again",
        || imu_at_1khz(&sim.status(), &ingest()) && num(&ingest(), &["stream_requests"]) > requests,
        states,
    );
    assert!(
        num(&actuator(), &["link_reopens"]) >= 1.0,
        "the actuator reopened the device: {}",
        actuator()
    );

    // SIGTERM: the launcher stops its children and exits 0.
    launch.signal_leader(libc::SIGTERM);
    let st = launch
        .wait(Duration::from_secs(10))
        .expect("launch stops on SIGTERM");
    let t = std::fs::read_to_string(dir.join("launch.out")).unwrap();
    assert!(st.success(), "{t}");
    for expect in [
        "preflight passed",
        "ingest started",
        "link DISCONNECTED",
        "link connected, IMU",
        "stopped after",
    ] {
        assert!(t.contains(expect), "{expect:?} missing:\n{t}");
    }
    assert!(!t.contains("restarted"), "no process crashed:\n{t}");
    // The flight log of the launch: every pipeline topic, read back whole.
    let log = flight_report::ulog::read(&run.join("flight.ulg")).expect("flight.ulg");
    for topic in ["imu", "attitude", "control", "actuator"] {
        let n = log.topic(topic).map_or(0, |v| v.len());
        assert!(n > 1000, "{topic}: {n} rows in the launch's flight log");
    }
}

/// Two seconds of what `quadctl launch`'s ground-station link sends: the
/// companion as component 191 of system 1 with an onboard-controller
/// HEARTBEAT (never a second autopilot, component 1), and the estimate's
/// ATTITUDE at its configured 50 Hz (≥ 25 Hz counted here: a loaded host).
fn ground_station_sees_the_companion(gcs: &std::net::UdpSocket) {
    use mavlink::dialects::common::{MavMessage, MavType};
    let mut parser = flight_link::frame::FrameParser::new();
    let mut senders = std::collections::BTreeSet::new();
    let (mut heartbeats, mut attitudes) = (vec![], 0);
    let mut buf = [0u8; 2048];
    let until = Instant::now() + Duration::from_secs(2);
    while Instant::now() < until {
        let Ok(n) = gcs.recv(&mut buf) else { continue };
        parser.push(&buf[..n], |h, m| {
            senders.insert((h.system_id, h.component_id));
            match m {
                MavMessage::HEARTBEAT(d) => heartbeats.push(d.mavtype),
                MavMessage::ATTITUDE(_) => attitudes += 1,
                _ => {}
            }
        });
    }
    assert_eq!(senders.into_iter().collect::<Vec<_>>(), vec![(1, 191)]);
    assert!(
        !heartbeats.is_empty()
            && heartbeats
                .iter()
                .all(|t| *t == MavType::MAV_TYPE_ONBOARD_CONTROLLER),
        "{heartbeats:?}"
    );
    assert!(attitudes >= 50, "{attitudes} ATTITUDE in 2 s");
}

/// Issue 30: pymavlink as the ground station of `quadctl launch` against the
/// simulated Pixhawk over a pseudo-terminal, signing on. It sees only the
/// companion (component 191 of system 1, an onboard-controller HEARTBEAT,
/// every frame signed), ATTITUDE at ≥ 50 Hz and the STATUSTEXT of the arm
/// refusal (the script's arm switch was on before the stack came up); once
/// the pilot cycles the switch it hears the autopilot's own "Armed" relayed
/// and reads and sets a gain in flight. pyulog reads every topic of the
/// launch's flight log, row for row as ours does; the log holds the change
/// and the autopilot's state, and replays bit for bit.
#[test]
fn a_ground_station_hears_the_arm_refusal_and_tunes_a_gain_in_flight() {
    let dir = scratch("dep-gcs");
    let name = "dep-gcs";
    let key = dir.join("gcs.key");
    let made = run_quadctl(
        &["gcs-key", "new", "--out", key.to_str().unwrap()],
        &dir,
        Duration::from_secs(10),
    );
    assert!(made.status.success(), "{made:?}");
    let shown = run_quadctl(
        &["gcs-key", "show", key.to_str().unwrap()],
        &dir,
        Duration::from_secs(10),
    );
    let hex = String::from_utf8_lossy(&shown.stdout)
        .lines()
        .find(|l| l.starts_with("key (hex"))
        .and_then(|l| l.rsplit(' ').next())
        .expect("the key in hex")
        .to_string();
    let Some(py) = common::python_or_skip() else {
        return;
    };
    let port = {
        let s = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        s.local_addr().unwrap().port()
    };
    let sim = Sim::start(&dir, name, &[]);
    let gcs = std::fs::File::create(dir.join("gcs.out")).unwrap();
    let mut check = Group::spawn(
        Command::new(&py)
            .arg(workspace().join("tests/gcs_check.py"))
            .args(["companion", &port.to_string(), &hex])
            .arg(dir.join("sim.sock"))
            .stdout(gcs.try_clone().unwrap())
            .stderr(gcs),
    );
    let extra = format!(
        "[telemetry]\nurl = \"udpout:127.0.0.1:{port}\"\nsigning = \"required\"\nsigning_key_file = \"{}\"\n",
        key.display()
    );
    let cfg = vehicle_config(&dir, name, &sim.url(), &extra);
    let run = dir.join("run");
    let out = std::fs::File::create(dir.join("launch.out")).unwrap();
    let mut launch = Group::spawn(
        Command::new(quadctl())
            .args(["launch", "--config"])
            .arg(&cfg)
            .arg("--run-dir")
            .arg(&run)
            .current_dir(&dir)
            .stdout(out.try_clone().unwrap())
            .stderr(out),
    );
    let done = check.wait(Duration::from_secs(90));
    launch.signal_leader(libc::SIGTERM);
    let stopped = launch.wait(Duration::from_secs(10));
    let said = std::fs::read_to_string(dir.join("gcs.out")).unwrap_or_default();
    let console = std::fs::read_to_string(dir.join("launch.out")).unwrap_or_default();
    assert!(
        done.is_some(),
        "gcs_check.py companion hung:\n{said}\n{console}"
    );
    assert!(stopped.is_some_and(|s| s.success()), "launch:\n{console}");
    let v: Value = serde_json::from_str(said.lines().last().unwrap_or(""))
        .unwrap_or_else(|e| panic!("gcs_check.py printed no JSON ({e}):\n{said}"));
    assert!(v.get("error").is_none(), "{v:#}");
    let failed: Vec<&String> = v["checks"]
        .as_object()
        .expect("checks")
        .iter()
        .filter(|(_, ok)| **ok != true)
        .map(|(k, _)| k)
        .collect();
    assert!(failed.is_empty(), "failed: {failed:?}\n{v:#}\n{console}");
    // The launch console told the pilot too.
    assert!(
        console.contains("Arming needs the arm switch off, then on") && console.contains("ARMED"),
        "{console}"
    );
    // pyulog, an independent reader, reads every topic of the launch log,
    // row for row what ours reads (it lists no topic without rows)
    let log = flight_report::ulog::read(&run.join("flight.ulg")).expect("flight.ulg");
    let read = Command::new(&py)
        .arg(workspace().join("tests/gcs_check.py"))
        .arg("ulog")
        .arg(run.join("flight.ulg"))
        .output()
        .expect("run gcs_check.py ulog");
    let by_pyulog: Value = serde_json::from_slice(&read.stdout).unwrap_or_else(|e| {
        panic!(
            "gcs_check.py ulog printed no JSON ({e}):\n{}",
            String::from_utf8_lossy(&read.stderr)
        )
    });
    for name in [
        "imu",
        "rc",
        "attitude",
        "control",
        "actuator",
        "params",
        "autopilot",
    ] {
        assert!(
            log.topic(name).is_some_and(|t| !t.is_empty()),
            "no {name} rows"
        );
    }
    for t in log.topics.iter().filter(|t| !t.is_empty()) {
        assert_eq!(
            by_pyulog["topics"][&t.name]["rows"].as_u64(),
            Some(t.len() as u64),
            "pyulog's rows of {}",
            t.name
        );
    }
    let new = v["new"].as_f64().unwrap();
    assert!(
        log.changed_params
            .iter()
            .any(|(_, n, x)| n == "ATT_PD_ALPHA" && (x - new).abs() < 1e-3),
        "the gain set in flight is in the log: {:?}",
        log.changed_params
    );
    let autopilot = log
        .topic("autopilot")
        .expect("the autopilot's state in the log");
    let armed = autopilot.column("armed").unwrap();
    assert!(
        armed.contains(&0.0) && armed.contains(&1.0),
        "the sim's disarmed and armed HEARTBEATs: {armed:?}"
    );
    // The launch log replays what flew, bit for bit: the estimator with the
    // gain change, the controller with the RC frames each command had
    // applied (tests/flight.rs); and it plots the Fig. 6.x figures.
    let replay = run_quadctl(
        &["replay", run.to_str().unwrap(), "--no-plots"],
        &dir,
        Duration::from_secs(120),
    );
    let said = String::from_utf8_lossy(&replay.stdout).to_string();
    assert!(replay.status.success(), "{said}{}", text(&replay));
    let counts = |what: &str| -> (u64, u64) {
        let line = said.lines().find(|l| l.starts_with(what)).unwrap_or("");
        let n: Vec<u64> = line
            .split_whitespace()
            .filter_map(|w| w.parse().ok())
            .take(2)
            .collect();
        (
            n.first().copied().unwrap_or(0),
            n.get(1).copied().unwrap_or(1),
        )
    };
    let (n, m) = counts("estimator:");
    assert!(n == m && m > 1000, "{said}");
    assert!(said.contains("1 parameter changes applied"), "{said}");
    let (n, m) = counts("controller");
    assert!(m > 1000 && n == m, "{said}");
    let plot = run_quadctl(
        &["plot", run.to_str().unwrap()],
        &dir,
        Duration::from_secs(120),
    );
    assert!(plot.status.success(), "{}", text(&plot));
    for png in ["attitude.png", "estimation.png", "latency.png"] {
        assert!(run.join(png).is_file(), "{png}: {}", text(&plot));
    }
}

// ---------------------------------------------------------------- backends

/// Flies `--lockstep` for `duration_s` with `sets`; returns the run folder.
fn fly(dir: &Path, duration_s: &str, sets: &[&str]) -> PathBuf {
    let _one = one_sim();
    let mut args = vec![
        "fly",
        "--lockstep",
        "--quiet",
        "--no-plots",
        "--json",
        "--runs-dir",
        "runs",
        "--duration-s",
        duration_s,
    ];
    for s in sets {
        args.push("--set");
        args.push(s);
    }
    let o = run_quadctl(&args, dir, Duration::from_secs(120));
    assert!(o.status.success(), "quadctl fly failed:\n{}", text(&o));
    only_run(dir)
}

/// Highest altitude in truth.csv, m.
fn max_altitude_m(run: &Path) -> f64 {
    let t = std::fs::read_to_string(run.join("truth.csv")).unwrap();
    let mut lines = t.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = header.iter().position(|h| *h == "p_d").unwrap();
    lines
        .filter_map(|l| l.split(',').nth(col)?.parse::<f64>().ok())
        .map(|d| -d)
        .fold(f64::MIN, f64::max)
}

fn check_flight(run: &Path, backend: &str) {
    let alt = max_altitude_m(run);
    assert!(alt > 1.0, "{backend}: took off (max altitude {alt:.2} m)");
    let sim = status(&run.join("sim.status.json"));
    assert_eq!(num(&sim, &["commands_ignored"]), 0.0, "{backend}: {sim}");
    assert!(
        num(&sim, &["commands_received"]) > 5000.0,
        "{backend}: {sim}"
    );
    assert_eq!(
        num(&sim, &["offboard_loss_events"]),
        0.0,
        "{backend}: {sim}"
    );
    // The read-back follows the flight without a false alarm.
    let ingest = status(&run.join("ingest.status.json"));
    assert!(
        num(&ingest, &["readback", "matched"]) > 300.0,
        "{backend}: {ingest}"
    );
    assert_eq!(
        num(&ingest, &["readback", "warnings"]),
        0.0,
        "{backend}: {ingest}"
    );
}

#[test]
fn both_output_backends_fly_against_the_sim() {
    let dir = scratch("dep-px4");
    check_flight(&fly(&dir, "9", &[]), "px4_actuator_target");
    // ArduPilot: RC override from the GCS id (SYSID_MYGCS = 255).
    let dir = scratch("dep-ardupilot");
    let run = fly(
        &dir,
        "9",
        &[
            "actuator.backend=\"ardupilot_rc_override\"",
            "link.system_id=255",
        ],
    );
    check_flight(&run, "ardupilot_rc_override");
    assert_eq!(
        num(
            &status(&run.join("sim.status.json")),
            &["overrides_refused_sysid"]
        ),
        0.0
    );
}

#[test]
fn ardupilot_takes_rc_override_only_from_sysid_mygcs() {
    use flight_link::frame::{FrameEncoder, FrameParser};
    use flight_link::{messages, Link};
    let dir = scratch("dep-mygcs");
    let sim = Sim::start(
        &dir,
        "dep-mygcs",
        &[
            "actuator.backend=\"ardupilot_rc_override\"",
            "autopilot.gcs_system_id=255",
        ],
    );
    let mut link = Link::open(&sim.url().parse().unwrap()).unwrap();
    // It introduces itself as ArduPilot.
    let mut parser = FrameParser::new();
    let mut buf = [0u8; 4096];
    let mut autopilot = None;
    let start = Instant::now();
    while autopilot.is_none() && start.elapsed() < Duration::from_secs(5) {
        let n = link.recv(&mut buf, Duration::from_millis(100)).unwrap();
        parser.push(&buf[..n], |_, m| {
            if let messages::MavMessage::HEARTBEAT(h) = m {
                autopilot = Some(h.autopilot);
            }
        });
    }
    assert_eq!(
        autopilot,
        Some(mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA)
    );
    let cmd = messages::rc_channels_override(&[1100, 1100, 1100, 1100], 1, 1);
    for (sysid, count) in [(1u8, 20), (255u8, 30)] {
        let mut enc = FrameEncoder::new(sysid, 191);
        for _ in 0..count {
            link.send(enc.encode(&cmd)).unwrap();
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    eventually(Duration::from_secs(5), "the sim's counters", || {
        num(&sim.status(), &["commands_received"]) >= 30.0
    });
    let s = sim.status();
    assert_eq!(num(&s, &["overrides_refused_sysid"]), 20.0, "{s}");
    assert_eq!(num(&s, &["commands_received"]), 30.0, "{s}");
}

// ---------------------------------------------------------------- read-back

#[test]
fn readback_warns_then_fails_safe_when_the_outputs_differ_from_the_commands() {
    let dir = scratch("dep-readback");
    let _one = one_sim();
    let mut child = Group::spawn(
        Command::new(quadctl())
            // The actuator's hold and ramp run on the wall clock, which a
            // lockstep flight outruns (10× real time and more: the 4 s of
            // flight after the failsafe took under 0.3 s once): a short hold
            // and ramp reach DISARMED in time.
            .args([
                "fly",
                "--lockstep",
                "--quiet",
                "--no-plots",
                "--json",
                "--runs-dir",
                "runs",
                "--duration-s",
                "7",
            ])
            .args(["--set", "actuator.ramp_down_s=0.05"])
            .args(["--set", "actuator.hold_ms=20"])
            .current_dir(&dir)
            .stdout(Stdio::null())
            .stderr(Stdio::null()),
    );
    let mut sock = None;
    eventually(Duration::from_secs(20), "the sim's control socket", || {
        sock = std::fs::read_dir(dir.join("runs"))
            .ok()
            .and_then(|mut d| d.next())
            .and_then(|e| e.ok())
            .map(|e| e.path().join("sim.sock"))
            .filter(|p| p.exists());
        sock.is_some()
    });
    let run = sock.as_ref().unwrap().parent().unwrap().to_path_buf();
    // Output 1 runs 150 µs above the command whenever armed (from 2 s).
    UnixDatagram::unbound()
        .unwrap()
        .send_to(
            br#"{"cmd":"output_fault","motor":1,"offset_us":150,"duration_ms":1e9}"#,
            sock.unwrap(),
        )
        .unwrap();
    assert!(child
        .wait(Duration::from_secs(120))
        .expect("the flight ends")
        .success());
    let ingest = status(&run.join("ingest.status.json"));
    assert!(num(&ingest, &["readback", "warnings"]) >= 1.0, "{ingest}");
    assert!(num(&ingest, &["readback", "failsafes"]) >= 1.0, "{ingest}");
    assert!(
        num(&ingest, &["readback", "max_error_us"]) >= 140.0,
        "{ingest}"
    );
    let log = std::fs::read_to_string(run.join("ingest.log")).unwrap();
    let warn = log
        .find("read-back warning")
        .unwrap_or_else(|| panic!("{log}"));
    let fail = log
        .find("read-back FAILSAFE")
        .unwrap_or_else(|| panic!("{log}"));
    assert!(warn < fail, "the warning comes first:\n{log}");
    // The actuator took the failsafe: ramped down and disarmed within the 7 s.
    let act = status(&run.join("actuator.status.json"));
    assert!(num(&act, &["readback_failsafes"]) >= 1.0, "{act}");
    assert!(
        num(&act, &["counters", "forced_failsafe_inputs"]) > 100.0,
        "{act}"
    );
    assert!(num(&act, &["counters", "ramp_downs"]) >= 1.0, "{act}");
    assert_eq!(
        num(&act, &["safe_state"]),
        ipc_types::safe_state::DISARMED as f64,
        "{act}"
    );
    // and what it commanded at the end is the disarmed pulse on every motor
    let flight = std::fs::read_to_string(run.join("flight.csv")).unwrap();
    let last: Vec<&str> = flight.lines().last().unwrap().split(',').collect();
    assert_eq!(
        &last[11..15],
        &["971"; 4],
        "{}",
        flight.lines().last().unwrap()
    );
}

// ---------------------------------------------------------------- calibrate

fn calibrate(dir: &Path, what: &str, cfg: &Path, extra: &[&str]) -> Output {
    let c = cfg.display().to_string();
    let mut args = vec!["calibrate", what, "--config", &c];
    args.extend_from_slice(extra);
    run_quadctl(&args, dir, Duration::from_secs(60))
}

/// A script that never arms: the vehicle rests level on the ground.
const REST: &str = r#"{t_s=0.0, name="rest", ramp_s=0.0, armed=false, mode_us=1000, roll_us=1513, pitch_us=1500, yaw_us=1516, throttle_us=971, pilot=false, altitude_m=0.0}"#;

#[test]
fn calibrate_gyro_and_accel_recover_the_sims_biases_at_rest() {
    let dir = scratch("dep-cal-rest");
    let name = "dep-cal-rest";
    let keyframes = format!("sim.script.keyframes=[{REST}]");
    // Constant biases (no random walk): the truth is the configured value.
    let sim = Sim::start(
        &dir,
        name,
        &[
            &keyframes,
            "sim.imu.gyro_bias_walk_rad_s_rt_s=0.0",
            "sim.imu.accel_bias_walk_m_s2_rt_s=0.0",
        ],
    );
    let cfg = vehicle_config(&dir, name, &sim.url(), "");
    for what in ["gyro", "accel"] {
        let o = calibrate(&dir, what, &cfg, &["--duration-s", "3"]);
        assert!(o.status.success(), "{}", text(&o));
        assert!(
            text(&o).contains(&format!("wrote calibration.{what}")),
            "{}",
            text(&o)
        );
    }
    let c = Config::load(&cfg).unwrap();
    let truth = Config::default_config().sim.imu;
    for i in 0..3 {
        // 3 s of BMI055 noise (0.014 °/s/√Hz, 150 µg/√Hz): σ of the mean
        // ≈ 1e-4 rad/s and 9e-4 m/s²; the bounds are 5 σ.
        let g = c.calibration.gyro_bias_rad_s[i] - truth.gyro_bias_rad_s[i];
        assert!(
            g.abs() < 5e-4,
            "gyro axis {i}: {:?} vs {:?}",
            c.calibration.gyro_bias_rad_s,
            truth.gyro_bias_rad_s
        );
        let a = c.calibration.accel_bias_m_s2[i] - truth.accel_bias_m_s2[i];
        assert!(
            a.abs() < 4.5e-3,
            "accel axis {i}: {:?} vs {:?}",
            c.calibration.accel_bias_m_s2,
            truth.accel_bias_m_s2
        );
    }
    // the overlay's other keys and comments survive
    let text_now = std::fs::read_to_string(&cfg).unwrap();
    assert!(
        text_now.contains("base = ") && text_now.contains("mag_scale = [0.7216"),
        "{text_now}"
    );

    // A vehicle that moves is refused (and nothing is written).
    sim.control(
        r#"{"cmd":"turntable","pitch_rate_deg_s":30.0,"roll_rate_deg_s":40.0,"duration_s":20.0}"#,
    );
    std::thread::sleep(Duration::from_millis(200));
    let o = calibrate(&dir, "gyro", &cfg, &["--duration-s", "1"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("the vehicle moved"), "{}", text(&o));
    assert_eq!(
        Config::load(&cfg).unwrap().calibration.gyro_bias_rad_s,
        c.calibration.gyro_bias_rad_s
    );
}

#[test]
fn calibrate_mag_on_the_turntable_recovers_4_16() {
    let dir = scratch("dep-cal-mag");
    let name = "dep-cal-mag";
    let keyframes = format!("sim.script.keyframes=[{REST}]");
    // 500 Hz magnetometer: 1000 samples in 2 s.
    let sim = Sim::start(&dir, name, &[&keyframes, "sim.mag.rate_hz=500.0"]);
    let cfg = vehicle_config(&dir, name, &sim.url(), "");
    // At rest the samples span nothing: the fit refuses.
    let o = calibrate(&dir, "mag", &cfg, &[]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
    assert!(text(&o).contains("rotate the vehicle"), "{}", text(&o));
    // On the turntable: pitch 270 °/s, roll 650 °/s about the turned x axis.
    sim.control(
        r#"{"cmd":"turntable","pitch_rate_deg_s":270.0,"roll_rate_deg_s":650.0,"duration_s":20.0}"#,
    );
    let o = calibrate(&dir, "mag", &cfg, &["--samples", "1500"]);
    assert!(o.status.success(), "{}", text(&o));
    let c = Config::load(&cfg).unwrap().calibration;
    let (eps, delta, rho) = (
        [0.7215, 0.6998, 0.8479],
        [-0.0438, -0.0106, 0.0065],
        [-0.0033, -0.0350, 0.0393],
    );
    for i in 0..3 {
        assert!(
            (c.mag_scale[i] - eps[i]).abs() < 3e-3,
            "ε: {:?}",
            c.mag_scale
        );
        assert!(
            (c.mag_misalignment_rad[i] - delta[i]).abs() < 4e-3,
            "δ: {:?}",
            c.mag_misalignment_rad
        );
        assert!(
            (c.mag_offset[i] - rho[i]).abs() < 2e-3,
            "ϱ: {:?}",
            c.mag_offset
        );
    }
}

/// Keyframe `name` at `t_s`: all sticks at (roll, pitch, yaw, throttle).
fn keyframe(t_s: f64, name: &str, s: [u16; 4]) -> String {
    format!(
        "{{t_s={t_s:.1}, name=\"{name}\", ramp_s=0.3, armed=false, mode_us=1000, roll_us={}, pitch_us={}, yaw_us={}, throttle_us={}, pilot=false, altitude_m=0.0}}",
        s[0], s[1], s[2], s[3]
    )
}

#[test]
fn calibrate_rc_and_esc_record_table_5_1_from_the_sticks() {
    let dir = scratch("dep-cal-rc");
    let name = "dep-cal-rc";
    // The transmitter of Table 5.1 (the sim's [rc]); the pilot sweeps every
    // stick at 1.2–3.5 s (for rc) and the throttle at 10.7–12 s (for esc).
    // The recordings run on the wall clock, the script on the sim's: a
    // loaded machine runs the real-time sim at down to 55–70 % pace (seen
    // here on 2026-12-21), so each recording is long enough at 60 % to end
    // after 1.5 s of sticks at rest.
    let centre = [1513, 1500, 1516, 971];
    let frames = [
        keyframe(0.0, "rest", centre),
        keyframe(1.5, "low", [968, 955, 968, 971]),
        keyframe(2.5, "high", [2062, 2045, 2062, 2062]),
        keyframe(3.5, "centre", centre),
        keyframe(11.0, "throttle_up", [1513, 1500, 1516, 2062]),
        keyframe(12.0, "throttle_down", centre),
    ];
    let keyframes = format!("sim.script.keyframes=[{}]", frames.join(", "));
    let sim = Sim::start(&dir, name, &[&keyframes, "sim.script.end_s=60.0"]);
    // This vehicle's file starts with another transmitter's values.
    let cfg = vehicle_config(
        &dir,
        name,
        &sim.url(),
        "[rc.pitch]\nmin_us = 1000\ntrim_us = 1500\nmax_us = 2000\n",
    );
    let o = calibrate(&dir, "rc", &cfg, &["--duration-s", "8"]);
    assert!(o.status.success(), "{}", text(&o));
    let c = Config::load(&cfg).unwrap();
    let r = &c.rc;
    let got = |ch: &flight_settings::config::RcChannel| (ch.min_us, ch.trim_us, ch.max_us);
    assert_eq!(got(&r.pitch), (955, 1500, 2045), "{}", text(&o));
    assert_eq!(got(&r.roll), (968, 1513, 2062));
    assert_eq!(got(&r.throttle), (971, 971, 2062));
    assert_eq!(got(&r.yaw), (968, 1516, 2062));
    // the channel assignment is untouched
    assert_eq!((r.pitch.channel, r.roll.channel), (1, 2));

    // ESC range from the throttle's endpoints (wait for the second sweep).
    eventually(Duration::from_secs(30), "the sim at 9.5 s", || {
        num(&sim.status(), &["sim_time_s"]) > 9.5
    });
    let o = calibrate(&dir, "esc", &cfg, &["--duration-s", "8"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("PWM_MAIN_MIN") && text(&o).contains("ESC_CALIBRATION"),
        "{}",
        text(&o)
    );
    let p = Config::load(&cfg).unwrap().pwm;
    assert_eq!((p.min_us, p.max_us, p.disarmed_us), (971, 2062, 971));
}

// ------------------------------------------ a standard PX4 vehicle, launched

/// A standard transmitter: every channel 1000–2000 µs, trims 1500, throttle
/// from 1000 (the sim's and the companion's `[rc]`).
const STANDARD_RC: [&str; 4] = [
    "rc.roll={channel=2, min_us=1000, trim_us=1500, max_us=2000, reversed=false}",
    "rc.pitch={channel=1, min_us=1000, trim_us=1500, max_us=2000, reversed=false}",
    "rc.throttle={channel=3, min_us=1000, trim_us=1000, max_us=2000, reversed=false}",
    "rc.yaw={channel=4, min_us=1000, trim_us=1500, max_us=2000, reversed=false}",
];

/// Disarmed until `t` s (the pipeline comes up meanwhile), arm, spool up,
/// take off to 1.5 m, hover, land, disarm — on the standard transmitter.
fn standard_script(t: f64) -> [String; 2] {
    let k = |dt: f64, name: &str, ramp: f64, armed: bool, thr: u16, pilot: bool, alt: f64| {
        format!(
            "{{t_s={:.1}, name=\"{name}\", ramp_s={ramp:.1}, armed={armed}, mode_us=1000, roll_us=1500, pitch_us=1500, yaw_us=1500, throttle_us={thr}, pilot={pilot}, altitude_m={alt:.1}}}",
            if name == "disarmed" { 0.0 } else { t + dt }
        )
    };
    let frames = [
        k(0.0, "disarmed", 0.0, false, 1000, false, 0.0),
        k(0.0, "armed", 0.0, true, 1000, false, 0.0),
        k(1.0, "spool_up", 1.0, true, 1480, false, 0.0),
        k(2.0, "takeoff", 2.5, true, 1515, true, 1.5),
        k(5.0, "hover", 0.0, true, 1515, true, 1.5),
        k(11.0, "land", 4.0, true, 1515, true, -0.3),
        k(16.0, "touchdown", 0.0, true, 1000, false, 0.0),
        k(17.0, "disarm", 0.0, false, 1000, false, 0.0),
    ];
    [
        format!("sim.script.keyframes=[{}]", frames.join(", ")),
        format!("sim.script.end_s={:.1}", t + 19.0),
    ]
}

/// Rows of truth.csv with time in [from, to): (roll°, pitch°, altitude m, armed).
fn truth_rows(dir: &Path, from: f64, to: f64) -> Vec<(f64, f64, f64, bool)> {
    let t = std::fs::read_to_string(dir.join("truth.csv")).unwrap_or_default();
    let mut lines = t.lines();
    let Some(header) = lines.next() else {
        return vec![];
    };
    let h: Vec<&str> = header.split(',').collect();
    let col = |n: &str| h.iter().position(|x| *x == n).unwrap();
    let (ct, cr, cp, cd, ca) = (
        col("t_s"),
        col("roll_deg"),
        col("pitch_deg"),
        col("p_d"),
        col("armed"),
    );
    lines
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let x = |i: usize| f.get(i)?.parse::<f64>().ok();
            let t = x(ct)?;
            (t >= from && t < to).then_some((x(cr)?, x(cp)?, -x(cd)?, x(ca)? > 0.5))
        })
        .collect()
}

/// Seconds from the pipeline being up (and the script skipped ahead) to
/// the arm switch: the estimator has converged (the controller refuses an
/// arm while it has not, ~0.5 s), the streams are at their rates.
const ARM_LEAD_S: f64 = 3.0;

/// `quadctl launch` against the simulated Pixhawk set up as a standard PX4
/// vehicle flies arm → take-off → hover (within 2°) → land → disarm.
/// Returns the run folder and the sim's and ingest's last status.
fn launch_standard_flight(
    name: &str,
    sim_sets: &[&str],
    launch_sets: &[&str],
) -> (PathBuf, Value, Value) {
    // A stall of this 2-core machine that starves the real-time simulator's
    // IMU stream (or slows it below its rate) during the arming gesture
    // makes the stack refuse to arm (no flight on a starved link: the
    // behaviour wanted). That flight says nothing about the launch path, so
    // it is flown once more; a refusal without a measured starvation or
    // slow stream, or a second one, fails.
    if let Some(r) = launch_standard_flight_once(name, sim_sets, launch_sets, false) {
        return r;
    }
    eprintln!("{name}: arming refused on an IMU stream the machine starved; flying again");
    launch_standard_flight_once(&format!("{name}-again"), sim_sets, launch_sets, true)
        .expect("the last try fails instead of returning None")
}

/// One standard flight; `None` when the arming was refused because the
/// estimator saw the IMU stream starve (and `last_try` is false).
fn launch_standard_flight_once(
    name: &str,
    sim_sets: &[&str],
    launch_sets: &[&str],
    last_try: bool,
) -> Option<(PathBuf, Value, Value)> {
    let dir = scratch(name);
    // The script arms at its 25 s: the sim starts first, then the preflight
    // and the pipeline's start-up (up at 4–5.3 s of sim time, printed
    // below); once up, the script skips to ARM_LEAD_S before the arm.
    let t_arm = 25.0;
    let script = standard_script(t_arm);
    let mut sets: Vec<&str> = STANDARD_RC.to_vec();
    sets.extend(script.iter().map(String::as_str));
    sets.extend_from_slice(sim_sets);
    let sim = Sim::start(&dir, name, &sets);
    let cfg = vehicle_config(&dir, name, &sim.link_url(), "");
    let run = dir.join("run");
    let out = std::fs::File::create(dir.join("launch.out")).unwrap();
    let mut cmd = Command::new(quadctl());
    cmd.args(["launch", "--status-interval-s", "0.5", "--config"])
        .arg(&cfg)
        .arg("--run-dir")
        .arg(&run);
    for s in STANDARD_RC.iter().chain(launch_sets) {
        cmd.args(["--set", s]);
    }
    let mut launch = Group::spawn(
        cmd.current_dir(&dir)
            .stdout(out.try_clone().unwrap())
            .stderr(out),
    );
    let ingest = || status(&run.join("ingest.status.json"));
    let launch_text = || std::fs::read_to_string(dir.join("launch.out")).unwrap_or_default();
    eventually(Duration::from_secs(25), "the pipeline at 1 kHz", || {
        imu_at_1khz(&sim.status(), &ingest())
            && num(
                &status(&run.join("controller.status.json")),
                &["counters", "cycles"],
            ) > 500.0
    });
    let up_at = num(&sim.status(), &["sim_time_s"]);
    assert!(
        up_at < t_arm - ARM_LEAD_S,
        "the pipeline came up at {up_at:.1} s, after the arm switch ({t_arm} s): the machine is too slow for this test\n{}",
        launch_text()
    );
    // The pilot skips the wait on the ground: the script jumps to
    // ARM_LEAD_S before its arm switch, instead of idling ~20 s of real time.
    sim.control(&format!(
        r#"{{"cmd":"skip_script","to_s":{}}}"#,
        t_arm - ARM_LEAD_S
    ));
    let mut script_start_s = 0.0;
    eventually(Duration::from_secs(5), "the script skipped ahead", || {
        script_start_s = num(&sim.status(), &["script_start_s"]);
        script_start_s < 0.0
    });
    // From here on in sim time, as truth.csv has it.
    let t_arm = script_start_s + t_arm;
    eprintln!("{name}: the pipeline was up at {up_at:.1} s of sim time (arming at {t_arm:.1} s)");
    // From here on the link loses nothing: no MAVLink sequence gap and no
    // jump in the IMU's own timestamps at ingest.
    let losses = |i: &Value| {
        (
            num(i, &["parser", "sequence_gaps"]),
            num(i, &["counters", "imu_time_gaps"]),
        )
    };
    let losses_up = losses(&ingest());
    // The IMU rate through the flight; sampled every 0.5 s.
    let mut rates = vec![];
    let mut reconnects = 0.0f64;
    // Sim time paces the script; the timeout only guards against a hang (a
    // sim at 50 % pace, seen here, needs ~80 s).
    eventually(Duration::from_secs(150), "the end of the script", || {
        let i = ingest();
        rates.push(num(&i, &["imu_rate_hz"]));
        reconnects = reconnects.max(num(&i, &["reconnects"]));
        std::thread::sleep(Duration::from_millis(450));
        // The landing window [t_arm + 18, t_arm + 19) is read from truth.csv
        // below: wait for a row past it (the sim writes the log through a
        // 64 KiB buffer, ~0.3 s of rows behind its status).
        num(&sim.status(), &["sim_time_s"]) >= t_arm + 18.0
            && !truth_rows(&dir, t_arm + 19.0, f64::INFINITY).is_empty()
    });
    launch.signal_leader(libc::SIGTERM);
    let _ = launch.wait(Duration::from_secs(10));
    let t = launch_text();
    // What tells a stalled simulator from a link that lost frames.
    let diag = || {
        let (i, s) = (ingest(), sim.status());
        let pick = |v: &Value, keys: &[&str]| {
            keys.iter()
                .map(|k| format!("{k} {}", v[*k]))
                .collect::<Vec<_>>()
                .join(", ")
        };
        format!(
            "ingest: {}\nsim: {}\ningest.log:\n{}",
            pick(
                &i,
                &[
                    "last_reconnect",
                    "longest_rx_gap_ms",
                    "autopilot_heartbeats",
                    "parser"
                ]
            ),
            pick(
                &s,
                &[
                    "sim_time_s",
                    "steps",
                    "deadline_misses",
                    "longest_step_gap_ms",
                    "longest_step_gap_at_s",
                    "frames_sent",
                    "frames_dropped_uart",
                    "send_errors",
                ]
            ),
            std::fs::read_to_string(run.join("ingest.log")).unwrap_or_default()
        )
    };
    assert_eq!(reconnects, 0.0, "no reconnects:\n{t}\n{}", diag());
    // Whatever the autopilot sent arrived: a stream that follows the wrong
    // socket (it delivered ~1 Hz) or a reconnect leaves gaps in both the
    // frames' sequence and the IMU's timestamps. ingest's rate is not the
    // test: under load a real-time simulator skips steps (its own pace,
    // down to ~450 Hz for one 1 s window with a CPU hog beside it).
    let losses_end = losses(&ingest());
    assert_eq!(
        losses_end,
        losses_up,
        "(sequence gaps, IMU time gaps) from the pipeline's start to the end:\n{t}\n{}",
        diag()
    );
    let mean_hz = rates.iter().sum::<f64>() / rates.len().max(1) as f64;
    assert!(
        mean_hz >= 700.0,
        "IMU at {mean_hz:.0} Hz on average (windows {rates:?}): the simulator could not keep pace\n{t}\n{}",
        diag()
    );

    let armed_rows = truth_rows(&dir, t_arm, t_arm + 17.5);
    let flew = armed_rows.iter().any(|r| r.3 && r.2 > 1.0);
    if !last_try && !flew {
        let c = status(&run.join("controller.status.json"));
        let e = status(&run.join("estimator.status.json"));
        // Starved (the stream stopped) or degraded (below its rate: the
        // real-time sim at 60 % pace, seen here with the autopilot armed
        // from its switch and the stack refusing, "IMU stream below its rate").
        if num(&c, &["counters", "arm_refused"]) >= 1.0
            && (num(&e, &["counters", "starvations"]) >= 1.0
                || num(&c, &["counters", "degraded_inputs"]) >= 1.0)
        {
            eprintln!("{name}: {c}\n{e}");
            return None;
        }
    }
    assert!(
        armed_rows.iter().any(|r| r.3),
        "the autopilot armed:\n{t}\nsim {}",
        sim.status()
    );
    let top = armed_rows.iter().map(|r| r.2).fold(f64::MIN, f64::max);
    assert!(top > 1.0, "took off: max altitude {top:.2} m\n{t}");
    // hover: the 6 s after the climb
    let hover = truth_rows(&dir, t_arm + 5.0, t_arm + 11.0);
    assert!(hover.len() > 5000, "{} hover rows", hover.len());
    let worst = hover
        .iter()
        .map(|r| r.0.abs().max(r.1.abs()))
        .fold(0.0f64, f64::max);
    assert!(worst < 2.0, "hover within 2°: worst roll/pitch {worst:.2}°");
    for r in &hover {
        assert!(
            r.3 && r.2 > 1.0,
            "airborne and armed through the hover: {r:?}"
        );
    }
    // landed and disarmed at the end
    let end = truth_rows(&dir, t_arm + 18.0, t_arm + 19.0);
    assert!(
        !end.is_empty() && end.iter().all(|r| !r.3 && r.2 < 0.1),
        "landed, disarmed: {:?}",
        end.last()
    );
    let c = status(&run.join("controller.status.json"));
    assert_eq!(num(&c, &["counters", "arms"]), 1.0, "{c}");
    assert!(num(&c, &["counters", "disarms"]) >= 1.0, "{c}");
    let last = ingest();
    Some((run, sim.status(), last))
}

#[test]
fn launch_flies_a_standard_px4_vehicle_arming_from_the_autopilots_switch() {
    let (_, sim, ingest) = launch_standard_flight("dep-std-switch", &[], &[]);
    assert_eq!(num(&sim, &["arm_commands"]), 0.0, "{sim}");
    assert_eq!(
        num(&ingest, &["autopilot_commands", "arm_commands_sent"]),
        0.0
    );
}

#[test]
fn launch_flies_px4_v1_14_arming_by_command_without_an_rc_arm_switch() {
    let (_, sim, ingest) = launch_standard_flight(
        "dep-std-command",
        &[
            "autopilot.rc_arm_switch=false",
            "autopilot.firmware=\"px4_v1_14\"",
            "actuator.backend=\"px4_rates\"",
        ],
        &["link.arm_autopilot=true", "actuator.backend=\"px4_rates\""],
    );
    // armed and disarmed by command, each accepted; OFFBOARD requested after the stream
    assert!(num(&sim, &["arm_commands"]) >= 2.0, "{sim}");
    let a = &ingest["autopilot_commands"];
    assert!(
        num(a, &["arm_commands_sent"]) >= 1.0 && num(a, &["disarm_commands_sent"]) >= 1.0,
        "{a}"
    );
    assert!(num(a, &["acks_accepted"]) >= 3.0, "arm, disarm, mode: {a}");
    assert!(num(a, &["mode_requests_sent"]) >= 1.0, "{a}");
    assert_eq!(num(&sim, &["px4_main_mode"]), 6.0, "OFFBOARD: {sim}");
    assert_eq!(num(&sim, &["offboard_loss_events"]), 0.0, "{sim}");
}

/// Over UDP the companion's processes share one address (SO_REUSEPORT), so
/// an autopilot that streams to the last sender and one that locks onto the
/// first both keep streaming to ingest: 1 kHz the whole flight, no reconnects.
fn launch_over_udp(policy: &str, port: u16) {
    let name = format!("dep-udp-{policy}");
    let bind = format!("autopilot.udp_bind=\"127.0.0.1:{port}\"");
    let remote = format!("autopilot.udp_remote=\"127.0.0.1:{}\"", port + 1);
    let peer = format!("autopilot.udp_peer=\"{policy}\"");
    let (_, sim, _) = launch_standard_flight(
        &name,
        &["autopilot.transport=\"udp\"", &bind, &remote, &peer],
        &[],
    );
    assert_eq!(
        num(&sim, &["udp_peer_changes"]),
        1.0,
        "one peer all flight: {sim}"
    );
}

#[test]
fn launch_over_udp_to_an_autopilot_answering_the_last_sender() {
    launch_over_udp(
        "last_sender",
        24000 + (std::process::id() % 1000) as u16 * 4,
    );
}

#[test]
fn launch_over_udp_to_an_autopilot_locking_onto_the_first_sender() {
    launch_over_udp(
        "first_sender",
        24002 + (std::process::id() % 1000) as u16 * 4,
    );
}
