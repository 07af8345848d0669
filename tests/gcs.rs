//! Ground-station integration with real processes and independent clients:
//! pymavlink as the ground station tunes a running controller and
//! estimator through the telemetry process (parameter list, set, refusal,
//! save, streams, events); pyulog reads back what the logger wrote and the
//! values are the ones published; a full disk costs data, not the logger;
//! `quadctl fly` starts both and `quadctl plot`/`export` read its log.

mod common;

use std::net::UdpSocket;
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::*;
use flight_report::ulog;
use flight_settings::config::Config;
use ipc_types::*;
use rand::{Rng, SeedableRng};
use serde_json::Value;

fn node(tag: &str) -> iceoryx2::node::Node<iceoryx2::prelude::ipc::Service> {
    flight_runtime::node::create(&format!("gcs-test-{tag}-{}", std::process::id()))
        .expect("node")
        .0
}

/// `--set` arguments: our instance, gentle scheduling for every role.
fn sets(inst: &str) -> Vec<String> {
    let mut v = vec!["--set".into(), format!("pipeline.instance=\"{inst}\"")];
    for role in ["estimator", "controller", "telemetry", "logger"] {
        v.push("--set".into());
        v.push(format!("processes.{role}.priority=0"));
        v.push("--set".into());
        v.push(format!("processes.{role}.core=-1"));
    }
    v
}

fn process(role: &str, inst: &str, extra: &[String]) -> Guard {
    let mut cmd = Command::new(quadctl());
    cmd.args(["process", role])
        .args(sets(inst))
        .args(extra)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit());
    Guard::spawn(&mut cmd)
}

fn free_udp_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("a free UDP port")
        .port()
}

fn skip_or_fail(why: &str) -> Option<Value> {
    if std::env::var("QUAD_SKIP_PYTHON").as_deref() == Ok("1") {
        eprintln!("SKIPPED (QUAD_SKIP_PYTHON=1): {why}");
        None
    } else {
        panic!("{why} (set QUAD_SKIP_PYTHON=1 to skip)");
    }
}

fn python(py: &Path, args: &[&str]) -> Command {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/gcs_check.py");
    let mut c = Command::new(py);
    c.arg(script)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    c
}

/// The JSON the helper printed, or None when python or a module is missing
/// (and QUAD_SKIP_PYTHON=1; otherwise that fails the test).
fn python_json(out: std::process::Output) -> Option<Value> {
    let stdout = String::from_utf8_lossy(&out.stdout);
    let v: Value = serde_json::from_str(stdout.trim()).unwrap_or_else(|e| {
        panic!(
            "gcs_check.py printed no JSON ({e}):\n{stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    match v.get("error") {
        Some(err) => skip_or_fail(&err.to_string()),
        None => Some(v),
    }
}

fn wait_until(what: &str, timeout: Duration, mut ok: impl FnMut() -> bool) {
    let start = Instant::now();
    while !ok() {
        assert!(start.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn status(path: &Path) -> Option<Value> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}

fn stop(g: &mut Guard) -> std::process::ExitStatus {
    let pid = g.0.as_ref().expect("running").id();
    // SAFETY: kill takes no pointers; the pid is our own child.
    unsafe { libc::kill(pid as libc::pid_t, libc::SIGTERM) };
    g.wait(Duration::from_secs(10)).expect("exits on SIGTERM")
}

/// A vehicle at rest rolled by 10°: what the IMU of (4.9)/(4.10) reads.
fn tilted_imu(seq: u64) -> ImuSample {
    let c = Config::default_config();
    let q = flight_core::math::Quat::from_euler(10f64.to_radians(), 0.0, 0.0);
    let g = nalgebra::Vector3::new(0.0, 0.0, c.vehicle.gravity_m_s2);
    let a = -q.rotate_inverse(&g);
    let m = q.rotate_inverse(&nalgebra::Vector3::from(c.observer.mag_ref));
    ImuSample {
        layout_version: LAYOUT_VERSION,
        valid: imu_valid::GYRO | imu_valid::ACCEL | imu_valid::MAG | imu_valid::MAG_FRESH,
        trace: Trace {
            imu_seq: seq,
            sensor_time_us: 1_000_000 + 1000 * seq,
            rx_ns: ipc_types::monotonic_ns(),
            ..Trace::default()
        },
        gyro_rad_s: [0.0; 3],
        accel_m_s2: [a.x, a.y, a.z],
        mag_gauss: [m.x, m.y, m.z],
        velocity_ned_m_s: [0.0; 3],
    }
}

#[test]
fn pymavlink_tunes_the_running_controller_and_estimator() {
    let Some(py) = python_or_skip() else { return };
    let dir = scratch("gcs-params");
    let inst = instance("gcsp");
    let _bells = ipc_types::doorbell::BellsGuard::new(&inst);
    let port = free_udp_port();
    // A logger status that reports a loss: the telemetry must say so.
    let fake_logger = dir.join("logger.status.json");
    std::fs::write(&fake_logger, r#"{"role":"logger","bytes_lost":8192}"#).unwrap();
    let st = |r: &str| dir.join(format!("{r}.status.json"));
    let s = |p: &Path| p.display().to_string();
    let _est = process(
        "estimator",
        &inst,
        &[
            "--set".into(),
            "estimator.watchdog=false".into(),
            "--status-file".into(),
            s(&st("estimator")),
        ],
    );
    let _ctl = process(
        "controller",
        &inst,
        &["--status-file".into(), s(&st("controller"))],
    );
    let mut tel = process(
        "telemetry",
        &inst,
        &[
            "--set".into(),
            format!("telemetry.url=\"udpout:127.0.0.1:{port}\""),
            "--set".into(),
            "telemetry.highres_imu_hz=50.0".into(),
            "--status-file".into(),
            s(&st("telemetry")),
            "--save-config".into(),
            s(&dir.join("params.toml")),
            "--logger-status".into(),
            s(&fake_logger),
        ],
    );

    let n = node("params");
    let ctl_sub = TopicSubscriber::<ControlSample>::open_polled(&n, &inst, QUEUE_DEEPEST).unwrap();
    let par_sub = TopicSubscriber::<ParamSample>::open_polled(&n, &inst, QUEUE_DEEPEST).unwrap();
    wait_until("the processes to connect", Duration::from_secs(20), || {
        connections::<ImuSample>(&n, &inst).is_ok_and(|(_, s)| s >= 2)
            && connections::<AttitudeSample>(&n, &inst).is_ok_and(|(p, s)| p >= 1 && s >= 2)
            && connections::<ParamSample>(&n, &inst).is_ok_and(|(p, s)| p >= 1 && s >= 3)
    });

    // The sensors: IMU at 1 kHz of autopilot time, an actuator sample per batch.
    let running = Arc::new(AtomicBool::new(true));
    let feeder = {
        let (running, inst) = (running.clone(), inst.clone());
        std::thread::spawn(move || {
            let n = node("feeder");
            let imu = TopicPublisher::<ImuSample>::open(&n, &inst).unwrap();
            let act = TopicPublisher::<ActuatorSample>::open(&n, &inst).unwrap();
            let mut seq = 0;
            while running.load(Ordering::Relaxed) {
                for _ in 0..5 {
                    imu.publish(&tilted_imu(seq)).unwrap();
                    seq += 1;
                }
                act.publish(&ActuatorSample {
                    layout_version: LAYOUT_VERSION,
                    pwm_us: [1234, 1300, 1400, 1500],
                    ..ActuatorSample::default()
                })
                .unwrap();
                std::thread::sleep(Duration::from_millis(5));
            }
        })
    };

    let mut gcs = match python(&py, &["gcs", &port.to_string()]).spawn() {
        Ok(c) => Guard(Some(c)),
        Err(e) => {
            running.store(false, Ordering::Relaxed);
            skip_or_fail(&format!("cannot run {}: {e}", py.display()));
            return;
        }
    };
    let mut controls: Vec<ControlSample> = vec![];
    let mut params: Vec<ParamSample> = vec![];
    let start = Instant::now();
    loop {
        while let Ok(Some(c)) = ctl_sub.receive() {
            controls.push(c);
        }
        while let Ok(Some(p)) = par_sub.receive() {
            params.push(p);
        }
        if gcs.0.as_mut().unwrap().try_wait().unwrap().is_some() {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(60),
            "gcs_check.py hung"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    let out = gcs.0.take().unwrap().wait_with_output().unwrap();
    // let the last changes and status files settle while the sensors run
    std::thread::sleep(Duration::from_millis(1300));
    while let Ok(Some(c)) = ctl_sub.receive() {
        controls.push(c);
    }
    while let Ok(Some(p)) = par_sub.receive() {
        params.push(p);
    }
    running.store(false, Ordering::Relaxed);
    feeder.join().unwrap();
    let Some(v) = python_json(out) else { return };
    let checks = v["checks"].as_object().expect("checks");
    let failed: Vec<&String> = checks
        .iter()
        .filter(|(_, ok)| **ok != true)
        .map(|(k, _)| k)
        .collect();
    assert!(
        failed.is_empty(),
        "ground-station checks failed: {failed:?}\n{v:#}"
    );
    assert!(checks.len() >= 30, "{v:#}");
    assert_eq!(v["param_count"], 31);
    eprintln!(
        "PARAM_SET → PARAM_VALUE round trips (ms): {}",
        v["set_rtt_ms"]
    );

    // The accepted change reached the controller through iceoryx2 within a cycle.
    let tuned = params
        .iter()
        .find(|p| p.pd_alpha == 9.0)
        .unwrap_or_else(|| panic!("no ParamSample with α = 9: {params:?}"));
    assert_eq!(tuned.revision, 1);
    assert!(
        params.iter().all(|p| p.pd_alpha >= 0.0),
        "a refused value was published"
    );
    assert!(params.iter().any(|p| p.observer_k[0] == 1.2));
    let at = |c: &ControlSample| c.trace.hop_ns[hop::CONTROLLER];
    let before: Vec<f64> = controls
        .iter()
        .filter(|c| at(c) < tuned.publish_ns)
        .map(|c| c.torque_nm[0])
        .collect();
    let after: Vec<(u64, f64)> = controls
        .iter()
        .filter(|c| at(c) > tuned.publish_ns)
        .map(|c| (at(c), c.torque_nm[0]))
        .collect();
    let t0 = *before.last().expect("control before the change");
    // (6.10) at rest: τ = −α q_e, the 10° roll asks for about −0.48 N·m
    // with the shipped α = 5.5
    let alpha = Config::default_config().controller.pd.alpha;
    let want = -alpha * (5f64.to_radians()).sin();
    assert!((t0 / want - 1.0).abs() < 0.1, "{t0} vs {want}");
    // the cycle running while it was published may be old; every later one
    // is new: α 5.5 → 9 (gcs_check.py)
    for (i, (_, t)) in after.iter().enumerate().skip(1).take(20) {
        assert!(
            (t / t0 - 9.0 / alpha).abs() < 0.02,
            "control {i} after the change: {t} vs {t0}"
        );
    }
    let first_new = after
        .iter()
        .find(|(_, t)| (t / t0 - 9.0 / alpha).abs() < 0.02)
        .unwrap();
    eprintln!(
        "ParamSample published → first ControlSample with the new α: {:.0} µs",
        (first_new.0 - tuned.publish_ns) as f64 / 1e3
    );

    // … and the status files say so
    wait_until("the controller's status", Duration::from_secs(5), || {
        status(&st("controller")).is_some_and(|s| s["params_revision"].as_u64() >= Some(2))
    });
    wait_until("the estimator's status", Duration::from_secs(5), || {
        status(&st("estimator")).is_some_and(|s| s["counters"]["param_updates"].as_u64() >= Some(1))
    });
    // the overlay saved by CFG_SAVE / MAV_CMD_PREFLIGHT_STORAGE flies the tuned values
    let saved = Config::load(&dir.join("params.toml")).expect("the saved overlay loads");
    assert_eq!(saved.controller.pd.alpha, 9.0);
    assert_eq!(saved.observer.k1, 1.2);
    assert_eq!(saved.observer.k4, 0.01);
    assert_eq!(stop(&mut tel).code(), Some(0));
    let t = status(&st("telemetry")).unwrap();
    assert_eq!(t["params"]["sets_refused"], 2, "{t:#}");
    eprintln!(
        "telemetry CPU: {:.3} s in {:.1} s",
        t["cpu_s"].as_f64().unwrap(),
        t["wall_s"].as_f64().unwrap()
    );
}

/// Deterministic samples, the same for the publisher and the checks.
struct Published {
    imu: Vec<ImuSample>,
    rc: Vec<RcSample>,
    att: Vec<AttitudeSample>,
    ctl: Vec<ControlSample>,
    act: Vec<ActuatorSample>,
    truth: Vec<TruthSample>,
    params: Vec<ParamSample>,
}

const N: u64 = 1000;

fn published() -> Published {
    let mut r = rand::rngs::StdRng::seed_from_u64(8);
    let mut u = |s: f64| r.random_range(-s..s);
    let c = Config::default_config();
    let t = |k: u64| 2_000_000 + 1000 * k;
    let trace = |k: u64| Trace {
        imu_seq: k,
        sensor_time_us: t(k),
        rx_ns: 10 + k,
        hop_ns: [20 + k, 30 + k, 40 + k, 50 + k],
    };
    let mut p = Published {
        imu: vec![],
        rc: vec![],
        att: vec![],
        ctl: vec![],
        act: vec![],
        truth: vec![],
        params: vec![flight_settings::params::to_sample(&c, 0, 1)],
    };
    for k in 0..N {
        p.imu.push(ImuSample {
            layout_version: LAYOUT_VERSION,
            valid: 0x1f,
            trace: trace(k),
            gyro_rad_s: [u(1.0), u(1.0), u(1.0)],
            accel_m_s2: [u(1.0), u(1.0), -9.81 + u(0.1)],
            mag_gauss: [u(0.5), u(0.5), u(0.5)],
            velocity_ned_m_s: [0.0; 3],
        });
        if k % 20 == 0 {
            let mut ch = [1500u16; 18];
            ch[2] = 971 + k as u16;
            p.rc.push(RcSample {
                layout_version: LAYOUT_VERSION,
                flags: rc_flags::VALID,
                seq: k / 20,
                sensor_time_us: t(k),
                channels_us: ch,
                channel_count: 8,
                ..RcSample::default()
            });
        }
        let q = flight_core::math::Quat::from_euler(u(0.5), u(0.5), u(3.0));
        p.att.push(AttitudeSample {
            layout_version: LAYOUT_VERSION,
            status: attitude_status::VALID,
            trace: trace(k),
            q: q.to_array(),
            euler_rad: q.to_euler(),
            rate_rad_s: [u(1.0), u(1.0), u(1.0)],
            dt_s: 0.001,
            ..AttitudeSample::default()
        });
        p.ctl.push(ControlSample {
            layout_version: LAYOUT_VERSION,
            flags: if k >= 200 { control_flags::ARMED } else { 0 },
            trace: trace(k),
            torque_nm: [u(1.5), u(1.5), u(0.3)],
            thrust_n: 13.0 + u(1.0),
            q_desired: [1.0, 0.0, 0.0, 0.0],
            ..ControlSample::default()
        });
        p.act.push(ActuatorSample {
            layout_version: LAYOUT_VERSION,
            trace: trace(k),
            motor_rad_s: [u(600.0), u(600.0), u(600.0), 550.0 + u(10.0)],
            pwm_us: [1000 + k as u16, 1100, 1200 + (k % 7) as u16, 1300],
            commands_sent: k,
            ..ActuatorSample::default()
        });
        p.truth.push(TruthSample {
            layout_version: LAYOUT_VERSION,
            imu_seq: k,
            sim_time_us: t(k),
            q: q.to_array(),
            euler_rad: q.to_euler(),
            position_m: [u(1.0), u(1.0), -1.5 + u(0.1)],
            ..TruthSample::default()
        });
    }
    let tuned = flight_settings::params::set(&c, "ATT_PD_ALPHA", 9.0).unwrap();
    p.params
        .push(flight_settings::params::to_sample(&tuned, 1, 2));
    p
}

fn publish_all(inst: &str, p: &Published) {
    let n = node("logger-feed");
    let imu = TopicPublisher::<ImuSample>::open(&n, inst).unwrap();
    let rc = TopicPublisher::<RcSample>::open(&n, inst).unwrap();
    let att = TopicPublisher::<AttitudeSample>::open(&n, inst).unwrap();
    let ctl = TopicPublisher::<ControlSample>::open(&n, inst).unwrap();
    let act = TopicPublisher::<ActuatorSample>::open(&n, inst).unwrap();
    let truth = TopicPublisher::<TruthSample>::open(&n, inst).unwrap();
    let prm = TopicPublisher::<ParamSample>::open(&n, inst).unwrap();
    prm.publish(&p.params[0]).unwrap();
    let mut rc_i = 0;
    for k in 0..N as usize {
        imu.publish(&p.imu[k]).unwrap();
        att.publish(&p.att[k]).unwrap();
        ctl.publish(&p.ctl[k]).unwrap();
        act.publish(&p.act[k]).unwrap();
        truth.publish(&p.truth[k]).unwrap();
        if k % 20 == 0 {
            rc.publish(&p.rc[rc_i]).unwrap();
            rc_i += 1;
        }
        if k == 500 {
            prm.publish(&p.params[1]).unwrap();
        }
        // 1 kHz in batches of 8: far inside the logger's queues
        if k % 8 == 7 {
            std::thread::sleep(Duration::from_millis(8));
        }
    }
    std::thread::sleep(Duration::from_millis(100));
}

fn start_logger(dir: &Path, inst: &str, output: &str) -> Guard {
    let n = node("logger-wait");
    let g = process(
        "logger",
        inst,
        &[
            "--output".into(),
            output.into(),
            "--status-file".into(),
            dir.join("logger.status.json").display().to_string(),
        ],
    );
    // the logger opens the IMU topic last
    wait_until("the logger to subscribe", Duration::from_secs(20), || {
        connections::<ImuSample>(&n, inst).is_ok_and(|(_, s)| s >= 1)
    });
    g
}

#[test]
fn the_logger_writes_what_was_published_and_pyulog_reads_it() {
    // made first (it may take minutes): the logger must not wait on it
    let py = python_or_skip();
    let dir = scratch("gcs-logger");
    let inst = instance("gcsl");
    let _bells = ipc_types::doorbell::BellsGuard::new(&inst);
    let file = dir.join("flight.ulg");
    let mut logger = start_logger(&dir, &inst, &file.display().to_string());
    let p = published();
    publish_all(&inst, &p);
    assert_eq!(stop(&mut logger).code(), Some(0));
    let st = status(&dir.join("logger.status.json")).unwrap();
    assert_eq!(st["bytes_lost"], 0, "{st:#}");
    assert_eq!(st["imu_gaps"], 0, "{st:#}");
    eprintln!(
        "logger CPU: {:.3} s in {:.1} s for {} bytes",
        st["cpu_s"].as_f64().unwrap(),
        st["wall_s"].as_f64().unwrap(),
        st["writer"]["bytes_written"]
    );

    // Our reader: every value exactly as published.
    let log = ulog::read(&file).unwrap();
    assert_eq!(log.truncated_bytes, 0);
    assert_eq!(log.start_timestamp_us, 2_000_000);
    let topic = |n: &str| log.topic(n).unwrap_or_else(|| panic!("no topic {n}"));
    let col = |t: &str, c: &str| {
        topic(t)
            .column(c)
            .unwrap_or_else(|| panic!("no {t}.{c}"))
            .to_vec()
    };
    assert_eq!(
        col("imu", "gyro_rad_s[1]"),
        p.imu.iter().map(|s| s.gyro_rad_s[1]).collect::<Vec<_>>()
    );
    assert_eq!(
        col("imu", "timestamp"),
        p.imu
            .iter()
            .map(|s| s.trace.sensor_time_us as f64)
            .collect::<Vec<_>>()
    );
    assert_eq!(
        col("attitude", "q[3]"),
        p.att.iter().map(|s| s.q[3]).collect::<Vec<_>>()
    );
    assert_eq!(
        col("control", "torque_nm[2]"),
        p.ctl.iter().map(|s| s.torque_nm[2]).collect::<Vec<_>>()
    );
    assert_eq!(
        col("actuator", "pwm_us[0]"),
        p.act.iter().map(|s| s.pwm_us[0] as f64).collect::<Vec<_>>()
    );
    // hop_ns[3] − rx_ns = (50 + k) − (10 + k) ns, stored as a float in µs
    assert_eq!(col("actuator", "hop_latency_us[3]")[5], 0.04f32 as f64);
    assert_eq!(
        col("truth", "position_m[2]"),
        p.truth.iter().map(|s| s.position_m[2]).collect::<Vec<_>>()
    );
    assert_eq!(
        col("rc", "channels_us[2]"),
        p.rc.iter()
            .map(|s| s.channels_us[2] as f64)
            .collect::<Vec<_>>()
    );
    let shipped = Config::default_config().controller.pd.alpha;
    assert_eq!(col("params", "pd_alpha"), [shipped, 9.0]);
    assert!(log
        .changed_params
        .iter()
        .any(|(_, n, v)| n == "ATT_PD_ALPHA" && *v == 9.0));
    assert!(log
        .messages
        .iter()
        .any(|(l, t, m)| *l == b'5' && m == "Armed" && *t == 2_000_000 + 200_000));

    // pyulog, an independent reader, sees the same (unless skipped).
    let out = py.as_ref().and_then(|py| {
        match python(py, &["ulog", &file.display().to_string()]).output() {
            Ok(o) => Some(o),
            Err(e) => {
                skip_or_fail(&format!("cannot run {}: {e}", py.display()));
                None
            }
        }
    });
    if let Some(v) = out.and_then(python_json) {
        let t = &v["topics"];
        for name in [
            "imu",
            "attitude",
            "control",
            "actuator",
            "truth",
            "vehicle_attitude",
            "actuator_outputs",
        ] {
            assert_eq!(t[name]["rows"], N, "{name}: {}", t[name]);
        }
        assert_eq!(t["rc"]["rows"], N / 20);
        assert_eq!(t["params"]["rows"], 2);
        let f = |topic: &str, c: &str| -> Vec<f64> {
            t[topic]["columns"][c]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| f64::from_bits(x.as_u64().unwrap()))
                .collect()
        };
        assert_eq!(
            f("imu", "gyro_rad_s[0]"),
            p.imu.iter().map(|s| s.gyro_rad_s[0]).collect::<Vec<_>>()
        );
        assert_eq!(
            f("control", "torque_nm[0]"),
            p.ctl.iter().map(|s| s.torque_nm[0]).collect::<Vec<_>>()
        );
        assert_eq!(
            f("actuator", "pwm_us[2]"),
            p.act.iter().map(|s| s.pwm_us[2] as f64).collect::<Vec<_>>()
        );
        assert_eq!(
            f("actuator", "motor_rad_s[3]"),
            p.act.iter().map(|s| s.motor_rad_s[3]).collect::<Vec<_>>()
        );
        assert_eq!(
            f("truth", "position_m[2]"),
            p.truth.iter().map(|s| s.position_m[2]).collect::<Vec<_>>()
        );
        assert_eq!(
            f("actuator_outputs", "output[2]"),
            p.act.iter().map(|s| s.pwm_us[2] as f64).collect::<Vec<_>>()
        );
        assert_eq!(v["start"], 2_000_000);
        assert_eq!(v["info"]["sys_name"], "quadctl");
        assert_eq!(
            v["initial_params"]["ATT_PD_ALPHA"],
            Config::default_config().controller.pd.alpha
        );
        assert!(
            v["changed_params"]
                .as_array()
                .unwrap()
                .iter()
                .any(|c| c[1] == "ATT_PD_ALPHA" && c[2] == 9.0),
            "{}",
            v["changed_params"]
        );
        assert!(
            v["messages"]
                .as_array()
                .unwrap()
                .iter()
                .any(|m| m[2] == "Armed"),
            "{}",
            v["messages"]
        );
        assert_eq!(v["dropouts"], serde_json::json!([]));
    }

    // CSV export and the figures from the same file.
    let csv = dir.join("csv");
    let out = run_quadctl(
        &[
            "export",
            &file.display().to_string(),
            "--csv",
            &csv.display().to_string(),
        ],
        &dir,
        Duration::from_secs(30),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let imu_csv = std::fs::read_to_string(csv.join("flight_imu_0.csv")).unwrap();
    assert_eq!(imu_csv.lines().count(), N as usize + 1);
    assert!(imu_csv.starts_with("timestamp,imu_seq,rx_ns,valid,gyro_rad_s[0]"));
    let png = dir.join("png");
    let out = run_quadctl(
        &[
            "plot",
            &file.display().to_string(),
            "--out",
            &png.display().to_string(),
        ],
        &dir,
        Duration::from_secs(60),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for f in ["estimation.png", "attitude.png", "latency.png"] {
        let b = std::fs::read(png.join(f)).unwrap();
        assert_eq!(&b[..8], b"\x89PNG\r\n\x1a\n", "{f}");
    }
    // bad input is named
    let out = run_quadctl(
        &["plot", &dir.join("nope.ulg").display().to_string()],
        &dir,
        Duration::from_secs(30),
    );
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("nope.ulg"));
}

#[test]
fn a_full_disk_costs_data_not_the_logger() {
    let dir = scratch("gcs-full");
    let inst = instance("gcsf");
    let _bells = ipc_types::doorbell::BellsGuard::new(&inst);
    let mut logger = start_logger(&dir, &inst, "/dev/full");
    let p = published();
    publish_all(&inst, &p);
    // still running, counting what it loses
    assert!(
        logger.0.as_mut().unwrap().try_wait().unwrap().is_none(),
        "the logger died"
    );
    wait_until("the loss to be reported", Duration::from_secs(5), || {
        status(&dir.join("logger.status.json")).is_some_and(|s| s["bytes_lost"].as_u64() > Some(0))
    });
    assert_eq!(stop(&mut logger).code(), Some(0));
    let st = status(&dir.join("logger.status.json")).unwrap();
    assert!(st["writer"]["write_errors"].as_u64().unwrap() > 0, "{st:#}");
    assert!(
        st["last_write_error"].as_str().unwrap().contains("space"),
        "{st:#}"
    );
    assert_eq!(st["rows"]["imu"], N, "every sample was still read: {st:#}");
}

#[test]
fn fly_starts_the_logger_and_telemetry_and_its_log_plots() {
    let dir = scratch("gcs-fly");
    let gcs = UdpSocket::bind("127.0.0.1:0").unwrap();
    gcs.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    let port = gcs.local_addr().unwrap().port();
    let url = format!("telemetry.url=\"udpout:127.0.0.1:{port}\"");
    let out = run_quadctl(
        &[
            "fly",
            "--lockstep",
            "--duration-s",
            "6",
            "--json",
            "--quiet",
            "--no-plots",
            "--runs-dir",
            "runs",
            "--set",
            &url,
        ],
        &dir,
        Duration::from_secs(240),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary: Value = serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap();
    let run = only_run(&dir);

    // the ground station got MAVLink from the flight
    let mut parser = flight_link::frame::FrameParser::new();
    let mut kinds = std::collections::BTreeSet::new();
    let mut buf = [0u8; 2048];
    while let Ok(n) = gcs.recv(&mut buf) {
        parser.push(&buf[..n], |_, m| {
            kinds.insert(format!("{m:?}").split('(').next().unwrap_or("").to_string());
        });
    }
    for k in [
        "HEARTBEAT",
        "ATTITUDE",
        "ATTITUDE_TARGET",
        "SERVO_OUTPUT_RAW",
        "STATUSTEXT",
    ] {
        assert!(kinds.contains(k), "{k} not received: {kinds:?}");
    }

    let log = ulog::read(&run.join("flight.ulg")).unwrap();
    let samples = summary["samples"].as_u64().unwrap() as usize;
    for t in ["imu", "attitude", "control", "actuator", "truth"] {
        let n = log.topic(t).unwrap().len();
        assert!(n >= samples, "{t}: {n} rows for {samples} samples");
    }
    assert!(
        log.messages.iter().any(|(_, _, m)| m == "Armed"),
        "{:?}",
        log.messages
    );
    let st = status(&run.join("logger.status.json")).unwrap();
    assert_eq!(
        (st["bytes_lost"].as_u64(), st["imu_gaps"].as_u64()),
        (Some(0), Some(0)),
        "{st:#}"
    );
    assert!(run.join("telemetry.status.json").is_file());

    let out = run_quadctl(
        &["plot", &run.display().to_string()],
        &dir,
        Duration::from_secs(60),
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for f in ["estimation.png", "attitude.png", "latency.png"] {
        assert!(run.join(f).is_file(), "{f}");
    }

    // The log cut as a power loss cuts it: export reads what is there, says
    // where it was cut, and exits 0.
    let whole = std::fs::read(run.join("flight.ulg")).unwrap();
    let cut_at = whole.len() * 2 / 3 + 7;
    let cut = dir.join("cut.ulg");
    std::fs::write(&cut, &whole[..cut_at]).unwrap();
    let csv = dir.join("cut-csv");
    let out = run_quadctl(
        &[
            "export",
            &cut.display().to_string(),
            "--csv",
            &csv.display().to_string(),
        ],
        &dir,
        Duration::from_secs(60),
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let said = err
        .lines()
        .find(|l| l.contains("truncated at byte"))
        .unwrap_or_else(|| panic!("no truncation warning: {err}"));
    let at: usize = said
        .split("truncated at byte ")
        .nth(1)
        .and_then(|r| r.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap();
    assert!(
        at <= cut_at && at + 70_000 > cut_at,
        "{said} (cut at {cut_at})"
    );
    let rows = std::fs::read_to_string(csv.join("cut_attitude_0.csv"))
        .unwrap()
        .lines()
        .count();
    assert!(rows > samples / 3, "{rows} attitude rows of {samples}");
}

/// `telemetry.signing = "required"` against pymavlink's signing: without
/// the key (unsigned) or with a wrong one, a PARAM_SET changes nothing and
/// is counted; with the key it changes the value; a replayed signed frame
/// is refused. The key comes from `quadctl gcs-key new`/`show`.
#[test]
fn signing_required_keeps_out_a_ground_station_without_the_key() {
    let dir = scratch("gcs-signing");
    let inst = instance("gcssig");
    let _bells = ipc_types::doorbell::BellsGuard::new(&inst);
    let port = free_udp_port();
    let key = dir.join("gcs.key");
    let out = run_quadctl(
        &["gcs-key", "new", "--out", key.to_str().unwrap()],
        &dir,
        Duration::from_secs(10),
    );
    assert!(out.status.success(), "{out:?}");
    let again = run_quadctl(
        &["gcs-key", "new", "--out", key.to_str().unwrap()],
        &dir,
        Duration::from_secs(10),
    );
    assert_eq!(again.status.code(), Some(2), "refuses to overwrite");
    let show = run_quadctl(
        &["gcs-key", "show", key.to_str().unwrap()],
        &dir,
        Duration::from_secs(10),
    );
    let shown = String::from_utf8_lossy(&show.stdout).to_string();
    let hex = shown
        .lines()
        .find(|l| l.starts_with("key (hex"))
        .and_then(|l| l.rsplit(' ').next())
        .expect("the key in hex")
        .to_string();
    assert_eq!(hex.len(), 64, "{shown}");

    let st = dir.join("telemetry.status.json");
    let mut tel = process(
        "telemetry",
        &inst,
        &[
            "--set".into(),
            format!("telemetry.url=\"udpout:127.0.0.1:{port}\""),
            "--set".into(),
            "telemetry.signing=\"required\"".into(),
            "--set".into(),
            format!("telemetry.signing_key_file=\"{}\"", key.display()),
            "--status-file".into(),
            st.display().to_string(),
        ],
    );
    let Some(interp) = python_or_skip() else {
        return;
    };
    let mut py = match python(&interp, &["signing", &port.to_string(), &hex]).spawn() {
        Ok(c) => Guard(Some(c)),
        Err(e) => {
            skip_or_fail(&format!("cannot run python3: {e}"));
            return;
        }
    };
    let out = py
        .wait(Duration::from_secs(60))
        .map(|_| ())
        .and_then(|_| py.0.take().map(|c| c.wait_with_output().unwrap()));
    let out = out.expect("gcs_check.py signing finished");
    let code = stop(&mut tel);
    let Some(v) = python_json(out) else { return };
    let checks = v["checks"].as_object().expect("checks");
    let failed: Vec<&String> = checks
        .iter()
        .filter(|(_, ok)| **ok != true)
        .map(|(k, _)| k)
        .collect();
    assert!(failed.is_empty(), "failed: {failed:?}\n{v:#}");
    assert!(code.success(), "telemetry exit {code:?}");
    let s = status(&st).expect("telemetry status");
    let sig = &s["signature"];
    let n = |k: &str| sig[k].as_u64().unwrap_or(0);
    // unsigned: the heartbeat, the set and the read; wrong key: the set; replay: one
    assert!(n("unsigned_refused") >= 3, "{sig}");
    assert!(n("bad_signature") >= 1, "{sig}");
    assert_eq!(n("replayed"), 1, "{sig}");
    assert!(n("accepted") >= 5, "{sig}");
    assert_eq!(s["signing"], "required");
    let _ = std::fs::remove_dir_all(dir);
}
