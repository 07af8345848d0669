//! Issue 28: the stack flown on a real PX4 (SITL with SIH physics,
//! ../shared/px4-sitl) and PX4 alone with the same stick, judged by SIH's
//! truth. `real_autopilot px4 --quick`: one 15° roll hold of 2 s each.
//! This asserts that the flights happened — both armed, truth arrived,
//! the stack held the stick within 8° and never flipped — not issue 28's
//! tight bounds (the harness prints those). PX4 SITL is $QUAD_PX4_SITL
//! (.ci/run sets it for its clone) or ../shared/px4-sitl beside the
//! workspace; where neither is there (a clone of the repository alone) it
//! skips and says so.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

#[test]
fn the_stack_and_px4_alone_fly_the_same_stick_on_px4_sitl() {
    let sitl = std::env::var_os("QUAD_PX4_SITL")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace().join("../shared/px4-sitl"));
    if !sitl.join("start").is_file() {
        eprintln!(
            "SKIPPED: no PX4 SITL at {} (set QUAD_PX4_SITL or put it at ../shared/px4-sitl); the real-autopilot flight needs it",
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
    let out = std::env::temp_dir().join(format!("quad-it-{}-real-px4", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let start = Instant::now();
    let run = Command::new(&exe)
        .args(["px4", "--quick", "--json", "--out"])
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
        "real_autopilot px4 --quick failed: {}",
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
    // With EKF2's velocity aiding the hold is within 1.2° in every full
    // run measured (IMU-only it was 4–10° off): 4° leaves room for a
    // loaded machine without letting the accelerometer-as-gravity bug back.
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
        "config/px4-sitl.toml's velocity aiding never engaged:\n{text}"
    );
    let _ = std::fs::remove_dir_all(&out);
}
