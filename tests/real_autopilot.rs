//! Issues 28 and 29: the stack flown on a real PX4 (SITL with SIH physics,
//! ../shared/px4-sitl) and on a real ArduPilot (Copter SITL, motors through
//! RC 9–12, ../shared/ardupilot-sitl), and each autopilot alone with the
//! same stick, judged by the simulator's truth. `real_autopilot px4|ardupilot
//! --quick`: one 15° roll hold of 2 s each. This asserts that the flights
//! happened — both armed, truth arrived, the stack held the stick within 4°
//! with the velocity aiding on and never flipped — not the issues' tight
//! bounds (the harness prints those). Each SITL is $QUAD_PX4_SITL /
//! $QUAD_ARDUPILOT_SITL (.ci/run sets them for its clone) or ../shared/…
//! beside the workspace; where it is not there (a clone of the repository
//! alone) the test skips and says so. The two runs take the harness's lock
//! in turn (they share the ground-station port). Issue 30 on the same runs:
//! a ground station on the vehicle files' telemetry URL sees only the
//! companion (component 191) with its ATTITUDE at 50 Hz, and pyulog reads
//! the launch's flight log with the autopilot's state in it.

#[path = "common/pyenv.rs"]
mod pyenv;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn the_stack_and_px4_alone_fly_the_same_stick_on_px4_sitl() {
    quick_flight("px4", "QUAD_PX4_SITL", "px4-sitl");
}

#[test]
fn the_stack_and_ardupilot_alone_fly_the_same_stick_on_ardupilot_sitl() {
    quick_flight("ardupilot", "QUAD_ARDUPILOT_SITL", "ardupilot-sitl");
}

/// Flies `real_autopilot AUTOPILOT --quick` and checks it (skips, saying
/// so, without the SITL or quadctl).
fn quick_flight(autopilot: &str, env: &str, shared: &str) {
    let sitl = std::env::var_os(env)
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace().join("../shared").join(shared));
    if !sitl.join("start").is_file() {
        eprintln!(
            "SKIPPED: no SITL at {} (set {env} or put it at ../shared/{shared}); the real-autopilot flight needs it",
            sitl.display()
        );
        return;
    }
    let exe = PathBuf::from(env!("CARGO_BIN_EXE_real_autopilot"));
    let quadctl = exe.with_file_name("quadctl");
    if !quadctl.is_file() {
        // the README's `cargo test --workspace --test faults_kill --test
        // real_autopilot` builds it (services' test); `--test real_autopilot` alone does not
        eprintln!(
            "SKIPPED: no {} (build it: cargo build -p services --bin quadctl, or run cargo test --workspace --test faults_kill --test real_autopilot)",
            quadctl.display()
        );
        return;
    }
    let out = std::env::temp_dir().join(format!("quad-it-{}-real-{autopilot}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    // One run at a time here too: both vehicle files send the companion's
    // ground-station link to 127.0.0.1:14599, which this test listens on.
    let _one = ONE_GCS.lock().unwrap_or_else(|e| e.into_inner());
    let gcs = GroundStation::listen(14599);
    let start = Instant::now();
    let run = Command::new(&exe)
        .args([autopilot, "--quick", "--json", "--out"])
        .arg(&out)
        .arg("--sitl")
        .arg(&sitl)
        .output()
        .expect("run real_autopilot");
    let stdout = String::from_utf8_lossy(&run.stdout);
    let stderr = String::from_utf8_lossy(&run.stderr);
    eprintln!(
        "{stdout}{stderr}(took {:.0} s)",
        start.elapsed().as_secs_f64()
    );
    assert!(
        run.status.success(),
        "real_autopilot {autopilot} --quick failed: {}",
        run.status
    );
    let summary = std::fs::read_to_string(out.join("summary.json")).expect("summary.json");
    let s: serde_json::Value = serde_json::from_str(&summary).expect("summary.json parses");
    for flight in ["stack", "baseline"] {
        let f = &s[flight];
        assert_eq!(f["armed"], true, "{flight} never armed: {summary}");
        assert!(
            f["truth_samples"].as_u64().unwrap_or(0) > 100,
            "{flight}: no truth: {summary}"
        );
        assert_eq!(f["flipped"], false, "{flight} flipped: {summary}");
        assert_eq!(
            f["completed"], true,
            "{flight} did not complete the script: {summary}"
        );
    }
    let hold = &s["stack"]["holds"][0];
    let err = hold["error_deg"]
        .as_f64()
        .expect("the stack's hold has truth");
    // With the autopilot's velocity aiding the hold is within 1.2° in
    // every full run measured (IMU-only it was 4–10° off on PX4, 30° of
    // estimate error on ArduPilot): 4° leaves room for a loaded machine
    // without letting the accelerometer-as-gravity bug back.
    assert!(
        err <= 4.0,
        "the stack's 15° roll hold was {err:.1}° off (median {}°): {summary}",
        hold["median_deg"]
    );
    // the last launch attempt's run folder (stack-run-1, -2 after a retry)
    let text: String = (1..=3)
        .filter_map(|k| {
            std::fs::read_to_string(out.join(format!("stack-run-{k}")).join("estimator.log")).ok()
        })
        .collect();
    assert!(
        text.contains("velocity aiding on"),
        "the vehicle file's velocity aiding never engaged:\n{text}"
    );
    // Every magnetometer sample refused would fly gyro-only heading in
    // silence (ArduPilot's HIGHRES_IMU field is ×10⁶ gauss): most count.
    let ingest: serde_json::Value = (1..=3)
        .rev()
        .find_map(|k| {
            let p = out
                .join(format!("stack-run-{k}"))
                .join("ingest.status.json");
            serde_json::from_str(&std::fs::read_to_string(p).ok()?).ok()
        })
        .expect("ingest.status.json");
    let c = &ingest["counters"];
    let (published, mag_invalid) = (
        c["imu_published"].as_u64().unwrap_or(0),
        c["mag_invalid"].as_u64().unwrap_or(u64::MAX),
    );
    assert!(
        published > 0 && mag_invalid * 10 < published,
        "{autopilot}: {mag_invalid} of {published} magnetometer samples refused"
    );
    let last_run = (1..=3)
        .rev()
        .map(|k| out.join(format!("stack-run-{k}")))
        .find(|d| d.join("flight.ulg").is_file())
        .expect("quadctl launch left no flight.ulg in its run folder");
    flight_log_reads_back(autopilot, &exe, &last_run.join("flight.ulg"));
    gcs.stop().check(autopilot);
    let _ = std::fs::remove_dir_all(&out);
}

static ONE_GCS: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Issue 30: what a ground station on the vehicle file's telemetry URL got
/// while the harness ran: who sent, their HEARTBEATs, the ATTITUDE times,
/// the texts (the first chunk of each STATUSTEXT).
#[derive(Default)]
struct Heard {
    senders: std::collections::BTreeSet<(u8, u8)>,
    heartbeat_types: std::collections::BTreeSet<String>,
    attitude_s: Vec<f64>,
    texts: Vec<String>,
}

struct GroundStation {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: std::thread::JoinHandle<Heard>,
}

impl GroundStation {
    fn listen(port: u16) -> Self {
        use std::sync::atomic::{AtomicBool, Ordering};
        let sock = std::net::UdpSocket::bind(("127.0.0.1", port))
            .unwrap_or_else(|e| panic!("the ground station's port {port}: {e}"));
        sock.set_read_timeout(Some(std::time::Duration::from_millis(100)))
            .unwrap();
        let stop = std::sync::Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::spawn(move || {
            use mavlink::dialects::common::MavMessage;
            let mut heard = Heard::default();
            let mut parser = flight_link::frame::FrameParser::new();
            let t0 = Instant::now();
            let mut buf = [0u8; 2048];
            while !flag.load(Ordering::Relaxed) {
                let Ok(n) = sock.recv(&mut buf) else { continue };
                let t = t0.elapsed().as_secs_f64();
                parser.push(&buf[..n], |h, m| {
                    heard.senders.insert((h.system_id, h.component_id));
                    match m {
                        MavMessage::HEARTBEAT(d) => {
                            heard.heartbeat_types.insert(format!("{:?}", d.mavtype));
                        }
                        MavMessage::ATTITUDE(_) => heard.attitude_s.push(t),
                        MavMessage::STATUSTEXT(d) if d.chunk_seq == 0 => {
                            heard.texts.push(flight_link::messages::statustext_str(&d));
                        }
                        _ => {}
                    }
                });
            }
            heard
        });
        Self { stop, thread }
    }

    fn stop(self) -> Heard {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.thread.join().expect("the ground station's thread")
    }
}

impl Heard {
    /// Only the companion (component 191 of system 1, an onboard
    /// controller), its ATTITUDE at ≥ 50 Hz: the median of the whole
    /// seconds it streamed (the first and last are partial).
    fn check(&self, autopilot: &str) {
        let mut bins = std::collections::BTreeMap::<u64, u32>::new();
        for t in &self.attitude_s {
            *bins.entry(*t as u64).or_default() += 1;
        }
        let mut per_s: Vec<u32> = bins.values().copied().collect();
        let whole = per_s.len().saturating_sub(2);
        per_s = per_s.into_iter().skip(1).take(whole).collect();
        per_s.sort_unstable();
        let median = per_s.get(per_s.len() / 2).copied().unwrap_or(0);
        eprintln!(
            "{autopilot}: the ground station heard {:?}, HEARTBEAT {:?}, ATTITUDE {} in all, median {median}/s over {} s",
            self.senders,
            self.heartbeat_types,
            self.attitude_s.len(),
            per_s.len()
        );
        assert_eq!(
            self.senders.iter().copied().collect::<Vec<_>>(),
            vec![(1, 191)],
            "{autopilot}: the ground station must see the companion alone"
        );
        assert_eq!(
            self.heartbeat_types.iter().cloned().collect::<Vec<_>>(),
            vec!["MAV_TYPE_ONBOARD_CONTROLLER".to_string()]
        );
        assert!(median >= 49, "{autopilot}: ATTITUDE at {median}/s");
        // Issue 29: ArduPilot's own words reach this ground station through
        // the companion (ingest → the autopilot topic → telemetry); PX4
        // sends its texts to its ground-station link, not the onboard one.
        let relayed: Vec<&String> = self
            .texts
            .iter()
            .filter(|t| t.starts_with("autopilot: "))
            .collect();
        eprintln!("{autopilot}: the autopilot's texts relayed: {relayed:?}");
        assert!(
            autopilot == "px4" || !relayed.is_empty(),
            "{autopilot}: none of its STATUSTEXT reached the ground station: {:?}",
            self.texts
        );
    }
}

/// Issue 30: the launch's flight log, read by pyulog (an independent
/// reader): every pipeline topic has rows, and the autopilot's own state
/// is there as ingest saw it — armed at some point, its COMMAND_ACKs, and
/// (ArduPilot) its STATUSTEXT as log messages.
fn flight_log_reads_back(autopilot: &str, exe: &Path, ulg: &Path) {
    // target/<profile>/real_autopilot → target/
    let target = exe.parent().and_then(Path::parent).expect("target folder");
    let py = match pyenv::python_in(target) {
        Ok(p) => p,
        Err(why) if std::env::var("QUAD_SKIP_PYTHON").as_deref() == Ok("1") => {
            eprintln!(
                "SKIPPED (QUAD_SKIP_PYTHON=1): the pyulog check of {}: {why}",
                ulg.display()
            );
            return;
        }
        Err(why) => panic!("{why}\n(set QUAD_SKIP_PYTHON=1 to skip the Python checks)"),
    };
    let script = r#"
import sys, pyulog
u = pyulog.ULog(sys.argv[1])
rows = {d.name: len(d.data['timestamp']) for d in u.data_list}
print('rows', sorted(rows.items()))
for t in ['imu', 'rc', 'attitude', 'control', 'actuator', 'params', 'autopilot']:
    assert rows.get(t, 0) > 0, 'no %s rows' % t
for t in ['imu', 'attitude', 'control', 'actuator']:
    assert rows[t] > 1000, '%s: only %d rows' % (t, rows[t])
ap = u.get_dataset('autopilot').data
assert ap['armed'].max() == 1, 'the autopilot never armed in the log'
assert (ap['event'] & 2).any(), 'no COMMAND_ACK of the autopilot in the log'
said = [m.message for m in u.logged_messages if m.message.startswith('autopilot: ')]
print('autopilot said', said[:8])
# PX4 sends its STATUSTEXT to the ground station's link, not the onboard one
assert said or sys.argv[2] == 'px4', 'no autopilot STATUSTEXT in the log'
"#;
    let run = Command::new(&py)
        .arg("-c")
        .arg(script)
        .arg(ulg)
        .arg(autopilot)
        .output()
        .expect("run python");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
    eprintln!("{autopilot}: pyulog on {}:\n{text}", ulg.display());
    assert!(
        run.status.success(),
        "{autopilot}: pyulog on the launch log failed:\n{text}"
    );
}
