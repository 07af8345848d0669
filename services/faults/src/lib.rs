//! Fault injection (docs/failsafe.md): the campaign that kills every
//! pipeline process, cuts and corrupts the link, feeds bad IMU data,
//! disturbs the magnetometer, fills the log disk and leaves stale shared
//! memory behind — and measures, for every trial, whether the fault was
//! detected, how long the motors took to reach a safe command, whether the
//! flight recovered, that every motor command stayed inside
//! [PWM_min, PWM_max], and that no data was lost silently.
//!
//! Owns: [`flight`] (one supervised flight, recorded), [`stall`] (machine
//! stall detector), [`analysis`] (pure: trials and the table), [`campaign`]
//! (the flights and checks), [`crafted`] (hand-made HIGHRES_IMU frames on a
//! pty), [`checks`] (refusals at start: config, sample layout; stale shared
//! memory), and [`run`] here: the parts in their order (it calls those
//! modules; none of them calls it). `quadctl faults` prints the table;
//! tests/faults_*.rs run the same code with fewer trials.

pub mod analysis;
pub mod campaign;
pub mod checks;
pub mod crafted;
pub mod flight;
pub mod readers;
pub mod stall;

pub use analysis::{Report, Row, Trial};
pub use campaign::Options;

use campaign::{
    disk_full_flight, kill_flight, link_flight, mag_flights, sensor_flight, starve_flight,
    velocity_flight, Part,
};
use flight::FlightError;
use stall::StallDetector;

/// The campaign, or the given parts of it.
pub fn run(o: &Options, parts: &[Part]) -> Result<Report, FlightError> {
    let det = StallDetector::start(stall::DEFAULT_THRESHOLD_NS);
    let mut r = Report {
        stall_detector: det.running(),
        ..Report::default()
    };
    let mut bar = o
        .progress
        .then(|| flight_report::progress::Progress::new("faults", parts.len()));
    for p in parts {
        if let Some(b) = &mut bar {
            b.start(&format!("{p:?}").to_lowercase());
        }
        let part = match p {
            Part::Kill => kill_flight(o, &det)?,
            Part::Link => link_flight(o, &det)?,
            Part::Starve => starve_flight(o, &det)?,
            Part::Sensors => sensor_flight(o)?,
            Part::Crafted => crafted::run(o)?.report,
            Part::Mag => mag_flights(o)?,
            Part::Velocity => velocity_flight(o)?,
            Part::Disk => disk_full_flight(o, std::path::Path::new("/dev/full"))?,
            Part::Refusals => checks::refusals(o)?,
            Part::Stale => checks::stale_shared_memory(o)?,
        };
        r.merge(part);
        if let Some(b) = &mut bar {
            b.finish_step();
        }
    }
    if let Some(b) = bar {
        b.finish();
    }
    r.stalls = det.stalls();
    if let Ok(j) = serde_json::to_string_pretty(&r) {
        let _ = std::fs::write(o.dir.join("report.json"), j);
    }
    Ok(r)
}
