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
//! in turn (they share the ground-station port).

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
        // `cargo test --workspace` (CI) builds it; `cargo test -p bench` alone does not
        eprintln!(
            "SKIPPED: no {} (build it: cargo build -p services --bin quadctl, or run cargo test --workspace)",
            quadctl.display()
        );
        return;
    }
    let out = std::env::temp_dir().join(format!("quad-it-{}-real-{autopilot}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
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
    let _ = std::fs::remove_dir_all(&out);
}
