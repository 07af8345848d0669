//! The disk-full flight (lockstep): the truth log on a full disk; the
//! flight goes on and every row the sim could not write is counted.

use std::time::Duration;

use super::integrity::flight_checks;
use super::options::Options;
use super::setup::{flight_config, spec};
use crate::analysis::{Report, Trial};
use crate::flight::{Flight, FlightError};
use flight_processes::supervisor::Role;
use ipc_types::monotonic_ns;

/// The truth log on a full disk (/dev/full): the flight goes on and the sim
/// reports every row it could not write.
pub fn disk_full_flight(o: &Options, full: &std::path::Path) -> Result<Report, FlightError> {
    let c = flight_config(&o.base, "disk", true, 9.0);
    let mut s = spec(o, "disk-full", c.clone(), true, false);
    s.truth_log = Some(full.to_path_buf());
    let mut f = Flight::start(&s)?;
    o.say(&format!("truth log on {}", full.display()));
    let t0 = monotonic_ns();
    f.pump_until(Duration::from_secs(120), |_| false);
    let rec = f.finish();
    let mut report = flight_checks(&rec, &c);
    report.notes.retain(|n| !n.contains("truth.csv"));
    let sim = rec.status(Role::Sim).unwrap_or_default();
    let steps = sim["steps"].as_u64().unwrap_or(0);
    let lost = sim["truth_log_lost_rows"].as_u64().unwrap_or(0);
    let commands = sim["commands_received"].as_u64().unwrap_or(0);
    let said = std::fs::read_to_string(rec.dir.join("sim.log"))
        .is_ok_and(|l| l.contains("truth log write failed"));
    let mut t = Trial::new(format!("log disk full ({})", full.display()), t0);
    t.lost_unit = "rows";
    t.detected = said && lost > 0;
    // Every row was lost (nothing can be written): all must be counted.
    t.lost = steps;
    t.reported = lost >= steps;
    let expected_steps = (c.sim.script.end_s * c.pipeline.imu_rate_hz) as u64;
    t.recovered = steps + 2 >= expected_steps && commands + 10 >= steps;
    t.detail = format!(
        "{steps} steps flown, {commands} commands received, {lost} truth rows reported lost, log message {}",
        if said { "written" } else { "missing" }
    );
    report.trials.push(t);
    Ok(report)
}
