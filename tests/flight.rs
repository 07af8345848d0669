//! The whole process set — simulated Pixhawk, ingest, estimator, controller,
//! actuator, each its own process over iceoryx2 and a pseudo-terminal —
//! flies the default scenario in lockstep (deterministic), for each
//! controller, and must meet at least the thesis's own hover bounds
//! (Figs. 6.2/6.5/6.9) and track the steps.

mod common;

use std::time::Duration;

use common::*;
use serde_json::Value;

/// One recorded lockstep flight at a time: on 2 cores, parallel flights
/// starve `quadctl fly`'s own recorder (it lost 9 % of the rows once while
/// the pipeline itself lost none).
static ONE_FLIGHT: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn fly(name: &str, extra: &[&str]) -> (Value, std::path::PathBuf) {
    let _one = ONE_FLIGHT.lock().unwrap_or_else(|e| e.into_inner());
    let dir = scratch(name);
    let mut args = vec![
        "fly",
        "--lockstep",
        "--json",
        "--quiet",
        "--no-plots",
        "--runs-dir",
        "runs",
    ];
    args.extend_from_slice(extra);
    let out = run_quadctl(&args, &dir, Duration::from_secs(240));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "quadctl fly failed\nstdout:\n{stdout}\nstderr:\n{stderr}"
    );
    let summary: Value =
        serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("not JSON ({e}): {stdout}"));
    let run = only_run(&dir);
    (summary, run)
}

fn phase<'a>(s: &'a Value, name: &str) -> &'a Value {
    s["phases"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == name)
        .unwrap_or_else(|| panic!("no phase {name} in {s}"))
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

/// Flies the whole scenario and checks the thesis's bounds in the 10 s hover
/// (true attitude against the reference), and that every step was tracked.
///
/// And the flight is the recorded one: every field of the summary that does
/// not measure wall-clock time equals `tests/data/lockstep/<kind>.json`
/// (issue 15's guard: a refactor must not change what the stack computes).
/// After a change that is meant to change the flight, record it again with
/// `target/release/quadctl fly --lockstep --json --quiet --no-plots
/// --controller <kind> > tests/data/lockstep/<kind>.json` and say why in the
/// commit.
fn check_controller(kind: &str, bounds_deg: [f64; 3]) -> std::path::PathBuf {
    let (s, run) = check_flight(
        &format!("fly-{kind}"),
        kind,
        bounds_deg,
        &["--controller", kind],
    );
    assert_matches_recording(kind, s);
    run
}

/// `s` equals `tests/data/lockstep/<kind>.json` in every field that is not
/// wall-clock time.
fn assert_matches_recording(kind: &str, s: Value) {
    let golden = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/data/lockstep")
        .join(format!("{kind}.json"));
    let text =
        std::fs::read_to_string(&golden).unwrap_or_else(|e| panic!("{}: {e}", golden.display()));
    let recorded: Value = serde_json::from_str(&text).unwrap();
    let differences = summary_differences(&without_wall_clock(recorded), &without_wall_clock(s));
    assert!(
        differences.is_empty(),
        "{kind}: the lockstep flight differs from {} in {} fields, first: {:?}",
        golden.display(),
        differences.len(),
        &differences[..differences.len().min(8)]
    );
}

/// The summary less what depends on the host's timing: latency
/// percentiles, deadline misses (wall-clock watchdogs) and the order in which
/// the processes exited.
fn without_wall_clock(mut s: Value) -> Value {
    let o = s.as_object_mut().unwrap();
    for key in ["latency_us", "missed_deadlines", "notes"] {
        o.remove(key);
    }
    s
}

/// Paths (`phases[3].roll.max_err_deg`) at which two JSON values differ.
fn summary_differences(a: &Value, b: &Value) -> Vec<String> {
    fn walk(a: &Value, b: &Value, path: String, out: &mut Vec<String>) {
        match (a, b) {
            (Value::Object(x), Value::Object(y)) => {
                for k in x.keys().chain(y.keys().filter(|k| !x.contains_key(*k))) {
                    match (x.get(k), y.get(k)) {
                        (Some(p), Some(q)) => walk(p, q, format!("{path}.{k}"), out),
                        _ => out.push(format!("{path}.{k} (only on one side)")),
                    }
                }
            }
            (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
                for (i, (p, q)) in x.iter().zip(y).enumerate() {
                    walk(p, q, format!("{path}[{i}]"), out);
                }
            }
            _ if a != b => out.push(format!("{path}: {a} ≠ {b}")),
            _ => {}
        }
    }
    let mut out = Vec::new();
    walk(a, b, String::new(), &mut out);
    out
}

fn check_flight(
    name: &str,
    kind: &str,
    bounds_deg: [f64; 3],
    args: &[&str],
) -> (Value, std::path::PathBuf) {
    let (s, run) = fly(name, args);
    assert_eq!(s["controller"], kind);
    assert!(
        f(&s["flight_s"]) > 49.0,
        "the whole scenario was flown: {}",
        s["flight_s"]
    );
    assert!(s["samples"].as_u64().unwrap() > 49_000);

    let hover = phase(&s, "hover");
    for (axis, bound) in ["roll", "pitch", "yaw"].iter().zip(bounds_deg) {
        let err = f(&hover[*axis]["max_err_deg"]);
        assert!(
            err <= bound,
            "{kind}: hover {axis} max error {err:.2}° > the thesis's ±{bound}°"
        );
        let est = f(&hover[*axis]["estimator_max_err_deg"]);
        // measured 0.34–0.36° with the default observer (README)
        assert!(est < 1.0, "{kind}: hover {axis} estimator error {est:.2}°");
    }

    let steps = s["steps"].as_array().unwrap();
    assert_eq!(steps.len(), 4, "two doublets (roll, pitch): {steps:?}");
    let mut previous_target = 0.0;
    for st in steps {
        // The estimate (what the controller tracks) ends the step near the
        // reference: within 35 % of the swing for every law (20° from level,
        // 40° for a reversal). The PID-like law of (6.13) pulls back towards
        // its starting attitude through ∫ω, in proportion to the swing.
        let target = f(&st["target_deg"]);
        let swing = if st["name"].as_str().unwrap().ends_with("_step") {
            target
        } else {
            target - previous_target
        }
        .abs();
        previous_target = target;
        let err = f(&st["steady_err_deg"]);
        assert!(
            err < 0.35 * swing,
            "{kind}: step {} ({swing:.0}° swing) ends {err:.2}° from the reference",
            st["name"]
        );
        // and the true attitude went the right way and did not overshoot
        // much: with the drag-aware default observer the true overshoot is
        // ≤ 2 % (PD), 0 % (PID), ≤ 16 % (nested); the thesis observer had
        // 73–88 % (README)
        let ov = f(&st["true_overshoot_pct"]);
        // px4_rates: PX4's own rate loop (not ours) under the nested outer
        // loop overshoots 17–25 % (the thesis observer there: 85–87 %)
        let px4_rates = args.iter().any(|a| a.contains("px4_rates"));
        let ov_bound = match kind {
            "pd" => 15.0,
            _ if px4_rates => 30.0,
            _ => 25.0,
        };
        assert!(
            ov < ov_bound,
            "{kind}: step {} true overshoot {ov:.0} %",
            st["name"]
        );
        if kind == "pd" {
            let rise = st["true_rise_s"].as_f64().unwrap_or(f64::INFINITY);
            assert!(rise <= 0.35, "pd: step {} true rise {rise} s", st["name"]);
        }
    }
    // The estimator is not fooled by the manoeuvre (measured ≤ 0.53°; the
    // thesis observer 14–19°), and the heading holds (true yaw ≤ 0.64°).
    for name in ["roll_step", "roll_reverse", "pitch_step", "pitch_reverse"] {
        let p = phase(&s, name);
        for axis in ["roll", "pitch"] {
            let e = f(&p[axis]["estimator_max_err_deg"]);
            assert!(e < 2.0, "{kind}: {name} {axis} estimator error {e:.2}°");
        }
        let yaw = f(&p["yaw"]["max_err_deg"]);
        assert!(yaw < 3.0, "{kind}: {name} true yaw excursion {yaw:.2}°");
    }
    // The yaw turn is tracked too.
    let yaw = phase(&s, "yaw_hover");
    assert!(f(&yaw["yaw"]["estimated_max_err_deg"]) < 10.0);

    // Latency comes from the trace fields of every sample.
    let lat = &s["latency_us"];
    assert!(lat["count"].as_u64().unwrap() > 49_000);
    assert!(f(&lat["p50"]) > 0.0 && f(&lat["p50"]) <= f(&lat["p99"]));
    for file in [
        "flight.csv",
        "summary.json",
        "summary.txt",
        "truth.csv",
        "config.toml",
    ] {
        assert!(
            run.join(file).exists(),
            "{file} missing in {}",
            run.display()
        );
    }
    (s, run)
}

#[test]
fn every_wait_strategy_flies_the_recorded_flight() {
    // `pipeline.wait` changes when a stage looks at its input, never what it
    // computes: spinning stages (priorities falling along the chain, so a
    // spinner never holds off its producer on the shared core) fly the
    // recorded PD flight exactly. A spinner that starved its producer
    // would stall the lockstep flight instead.
    let (s, _) = check_flight(
        "fly-spin-then-block",
        "pd",
        [3.0, 5.0, 2.0],
        &[
            "--controller",
            "pd",
            "--set",
            "pipeline.wait=\"spin_then_block\"",
            "--set",
            "processes.ingest.priority=84",
            "--set",
            "processes.estimator.priority=83",
            "--set",
            "processes.controller.priority=82",
            "--set",
            "processes.actuator.priority=81",
        ],
    );
    assert_matches_recording("pd", s);
}

#[test]
fn pd_like_flies_the_scenario_within_the_thesis_bounds() {
    // Fig. 6.2: roll ±3°, pitch ±5°, yaw ±2°.
    let run = check_controller("pd", [3.0, 5.0, 2.0]);
    check_replay(&run);
}

/// `quadctl replay` (issue 12): the flight's own configuration reproduces
/// every recorded estimate and command bit for bit; another gain changes
/// the estimate, and the replay's log and plot are written.
fn check_replay(run: &std::path::Path) {
    let replay = |extra: &[&str]| -> String {
        let mut args = vec!["replay", run.to_str().unwrap()];
        args.extend_from_slice(extra);
        let out = run_quadctl(&args, run, Duration::from_secs(120));
        let stdout = String::from_utf8_lossy(&out.stdout).to_string();
        assert!(
            out.status.success(),
            "quadctl replay failed\n{stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        stdout
    };
    // "estimator: N of M attitude samples bit-identical …"
    let counts = |text: &str, what: &str| -> (u64, u64) {
        let line = text
            .lines()
            .find(|l| l.starts_with(what))
            .unwrap_or_else(|| panic!("no {what} line in\n{text}"));
        let n: Vec<u64> = line
            .split_whitespace()
            .filter_map(|w| w.parse().ok())
            .take(2)
            .collect();
        (n[0], n[1])
    };
    let same = replay(&["--no-plots"]);
    let (n, m) = counts(&same, "estimator:");
    assert!(m > 49_000 && n == m, "{same}");
    // The controller polls RC before each cycle: an RC frame ingest parsed
    // in the same read as an IMU sample is published a few µs after it, and
    // the live controller can run first. Each command records the RC frames
    // it had applied (`rc_rx_ns`), so the replay applies the same ones.
    let (n, m) = counts(&same, "controller");
    assert!(m > 49_000 && n == m, "{same}");
    let other = replay(&["--set", "observer.k1=1.6", "--out", "k1"]);
    let (n, m) = counts(&other, "estimator:");
    assert!(n < m / 100, "k1 = 1.6 changes the estimate: {other}");
    for f in ["replay.ulg", "replay.png"] {
        assert!(run.join("k1").join(f).is_file(), "{f} missing: {other}");
    }
    let log = flight_report::ulog::read(&run.join("k1/replay.ulg")).unwrap();
    assert_eq!(log.topic("attitude").unwrap().len() as u64, m);
}

#[test]
fn pid_like_flies_the_scenario_within_the_thesis_bounds() {
    // Fig. 6.5: roll ±3°, pitch ±2°, yaw ±2°.
    check_controller("pid", [3.0, 2.0, 2.0]);
}

#[test]
fn nested_pid_like_flies_the_scenario_within_the_thesis_bounds() {
    // Fig. 6.9: roll ±5°, pitch ±2°, yaw ±3°.
    check_controller("nested", [5.0, 2.0, 3.0]);
}

/// PX4 v1.14+: the outer loop (6.19) here, body rates + thrust over
/// SET_ATTITUDE_TARGET, the autopilot's rate controller closes the inner
/// loop (in OFFBOARD, requested by ingest once setpoints stream).
#[test]
fn px4_rates_on_px4_v1_14_flies_within_the_nested_bounds() {
    check_flight(
        "fly-px4-rates",
        "nested",
        [5.0, 2.0, 3.0],
        &[
            "--set",
            "actuator.backend=\"px4_rates\"",
            "--set",
            "autopilot.firmware=\"px4_v1_14\"",
        ],
    );
}

#[test]
fn motor_commands_on_px4_v1_14_are_refused_at_start() {
    let dir = scratch("fly-v114-refused");
    let out = run_quadctl(
        &[
            "fly",
            "--lockstep",
            "--quiet",
            "--no-plots",
            "--runs-dir",
            "runs",
            "--set",
            "autopilot.firmware=\"px4_v1_14\"",
        ],
        &dir,
        Duration::from_secs(60),
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(
        stderr.contains("px4_actuator_target")
            && stderr.contains("SET_ACTUATOR_CONTROL_TARGET")
            && stderr.contains("px4_rates"),
        "{stderr}"
    );
    assert!(
        !dir.join("runs").exists()
            || std::fs::read_dir(dir.join("runs"))
                .unwrap()
                .next()
                .is_none()
    );
}

fn flight_csv_without_latency(run: &std::path::Path) -> String {
    let text = std::fs::read_to_string(run.join("flight.csv")).unwrap();
    text.lines()
        .map(|l| l.rsplit_once(',').map_or(l, |(a, _)| a))
        .collect::<Vec<_>>()
        .join("\n")
}

#[test]
fn lockstep_is_deterministic_and_any_start_order_works() {
    // The same flight twice, once with the processes started in reverse
    // order: every estimate, reference and motor command is identical.
    let (a, run_a) = fly("det-a", &["--duration-s", "9"]);
    let (b, run_b) = fly(
        "det-b",
        &[
            "--duration-s",
            "9",
            "--start-order",
            "actuator,controller,estimator,ingest",
        ],
    );
    assert_eq!(a["samples"], b["samples"]);
    let (ca, cb) = (
        flight_csv_without_latency(&run_a),
        flight_csv_without_latency(&run_b),
    );
    assert!(ca.lines().count() > 8_000);
    if let Some((i, (la, lb))) = ca
        .lines()
        .zip(cb.lines())
        .enumerate()
        .find(|(_, (x, y))| x != y)
    {
        panic!(
            "two lockstep flights differ from row {i}:\n{la}\n{lb}\nnotes: {}\n{}",
            a["notes"], b["notes"]
        );
    }
    assert!(ca == cb, "two lockstep flights differ in length");
    let ta = std::fs::read_to_string(run_a.join("truth.csv")).unwrap();
    let tb = std::fs::read_to_string(run_b.join("truth.csv")).unwrap();
    assert!(ta == tb, "the simulated vehicle moved differently");
}

/// A stage that comes up late (here the estimator, controller and actuator
/// start 0.2, 0.5 and 0.8 s after the others) still gets its first input: the flight
/// starts only once every consumer is subscribed, so no lockstep step waits
/// out its timeout and every stage handles every sample. (Before the wiring
/// counted each reader, the logger and telemetry could stand in for a late
/// actuator, whose first command was then lost: 3 flights of earlier suite runs.)
#[test]
fn late_starting_stages_miss_no_sample() {
    let dir = scratch("late-stages");
    let bin = dir.join("bin");
    std::fs::create_dir_all(&bin).unwrap();
    let built = quadctl().parent().unwrap().to_path_buf();
    // quadctl finds the dedicated binaries next to itself (its current_exe,
    // so a link, not a symlink).
    let q = bin.join("quadctl");
    std::fs::hard_link(quadctl(), &q)
        .or_else(|_| std::fs::copy(quadctl(), &q).map(|_| ()))
        .unwrap();
    for b in ["ingest", "logger", "telemetry", "pixhawk_sim"] {
        std::os::unix::fs::symlink(built.join(b), bin.join(b)).unwrap();
    }
    // Staggered: the one waited for first must not stand in for the others.
    for (b, delay_s) in [("estimator", 0.2), ("controller", 0.5), ("actuator", 0.8)] {
        let script = format!(
            "#!/bin/sh\nsleep {delay_s}\nexec '{}' \"$@\"\n",
            built.join(b).display()
        );
        let path = bin.join(b);
        std::fs::write(&path, script).unwrap();
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    let _one = ONE_FLIGHT.lock().unwrap_or_else(|e| e.into_inner());
    let out = std::process::Command::new(&q)
        .args(["fly", "--lockstep", "--json", "--quiet", "--no-plots"])
        .args([
            "--runs-dir",
            "runs",
            "--duration-s",
            "2",
            "--dedicated-binaries",
        ])
        .current_dir(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = only_run(&dir);
    let status = |role: &str| -> Value {
        let text = std::fs::read_to_string(run.join(format!("{role}.status.json"))).unwrap();
        serde_json::from_str(&text).unwrap()
    };
    let sim = status("sim");
    assert_eq!(sim["lockstep_waits_timed_out"], 0, "{sim}");
    let steps = &sim["steps"];
    assert_eq!(steps, 2000);
    assert_eq!(&status("estimator")["counters"]["samples"], steps);
    assert_eq!(&status("controller")["counters"]["cycles"], steps);
    assert_eq!(&status("actuator")["counters"]["inputs"], steps);
}

#[test]
fn a_mixed_start_order_and_the_dedicated_binaries_fly_too() {
    // The dedicated binaries (`ingest`, `estimator`, … linked separately
    // from quadctl) agree with each other on every sample layout.
    let (s, _) = fly(
        "dedicated",
        &[
            "--duration-s",
            "9",
            "--dedicated-binaries",
            "--start-order",
            "estimator,actuator,ingest,controller",
        ],
    );
    let hover = phase(&s, "hover");
    assert!(f(&hover["roll"]["max_err_deg"]) < 3.0);
}

/// The shipped thesis configuration (config/thesis.toml: (4.18), 40 Hz /
/// 10 Hz prefilters, no extension) still flies the scenario within the
/// thesis's hover bounds, so the thesis can be reproduced.
#[test]
fn the_thesis_configuration_still_flies_within_the_thesis_bounds() {
    let config = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/thesis.toml");
    let (s, _) = fly("thesis-pd", &["--config", config, "--controller", "pd"]);
    assert!(f(&s["flight_s"]) > 49.0);
    let hover = phase(&s, "hover");
    for (axis, bound) in ["roll", "pitch", "yaw"].iter().zip([3.0, 5.0, 2.0]) {
        let err = f(&hover[*axis]["max_err_deg"]);
        assert!(err <= bound, "thesis.toml: hover {axis} {err:.2}°");
    }
}

/// `quadctl compare --sweep` on a reduced set: a heavier vehicle, slower
/// motors and twice the rotor drag (the pipeline's config unchanged);
/// every flight stays upright, lands, and holds the thesis's hover bounds.
/// (The gyro-bias and misaligned-IMU variations land too but miss the yaw
/// bound: README.)
#[test]
fn a_reduced_sweep_flies_and_lands() {
    let dir = scratch("sweep");
    let out = run_quadctl(
        &[
            "compare",
            "--sweep",
            "--controller",
            "pd",
            "--variations",
            "mass +20%,motor tau +50%,drag x2",
            "--json",
            "--quiet",
            "--runs-dir",
            "runs",
        ],
        &dir,
        Duration::from_secs(600),
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "sweep failed\nstdout:\n{stdout}\nstderr:\n{stderr}"
    );
    let rows: Value = serde_json::from_str(stdout.trim()).unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 3);
    for r in rows {
        assert_eq!(r["flew_and_landed"], true, "{r}");
        assert!(f(&r["max_tilt_deg"]) < 40.0, "{r}");
        let h = r["hover_max_err_deg"].as_array().unwrap();
        for (e, bound) in h.iter().zip([3.0, 5.0, 2.0]) {
            assert!(f(e) <= bound, "{r}");
        }
    }
}
