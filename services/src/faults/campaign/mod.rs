//! The campaign's flights. Each returns a [`Report`] of its trials plus the
//! flight-wide checks (every command sent and every pulse applied inside
//! [PWM_min, PWM_max], no panic in any log):
//!
//! - [`kill_flight`] (real time): kill -9 of ingest, estimator, controller
//!   and actuator in a shuffled order, each at a random phase of the 1 kHz
//!   cycle, the flight steady again between kills; then the actuator killed
//!   and not restarted, so the autopilot's offboard-loss failsafe lands.
//! - [`link_flight`] (real time): 200 ms link outages, corrupted, truncated
//!   and random bytes, then a 2 s outage (the autopilot lands).
//! - [`starve_flight`] (real time): the IMU stream collapses to a burst a
//!   second while RC keeps coming; the actuator fails safe, stays there
//!   through the stray bursts, disarms and waits for a new arm.
//! - [`sensor_flight`] (lockstep, deterministic): NaN, spikes, a frozen gyro
//!   and dropouts of each sensor from the simulated Pixhawk.
//! - [`mag_flights`] (lockstep): a magnetometer disturbance against the
//!   same flight without it: roll and pitch do not move ((4.5)).
//! - [`disk_full_flight`] (lockstep): the truth log on /dev/full.
//!
//! Real-time flights keep the configured placement (SCHED_FIFO, pinned), as
//! a deployment would; a [`StallDetector`] runs beside them.
//!
//! The pieces: `options` (what to run: [`Options`], [`Part`]), `setup`
//! (the flights' configuration, take-off and waits), `integrity` (the
//! flight-wide checks and sample sanity counts), one module per kind of
//! flight (`kill`, `link`, `starve`, `sensors`, `mag`, `disk`), and [`run`]
//! here.

mod disk;
mod integrity;
mod kill;
mod link;
mod mag;
mod options;
mod sensors;
mod setup;
mod soak;
mod starve;

pub use disk::disk_full_flight;
pub use integrity::{bogus_imu, flight_checks, non_finite_attitude};
pub use kill::kill_flight;
pub use link::link_flight;
pub use mag::mag_flights;
pub use options::{Options, Part};
pub use sensors::sensor_flight;
pub use setup::flight_config;
pub use soak::{soak_flight, SoakReport};
pub use starve::starve_flight;

use super::analysis::Report;
use super::flight::FlightError;
use super::stall::StallDetector;

/// The campaign, or the given parts of it.
pub fn run(o: &Options, parts: &[Part]) -> Result<Report, FlightError> {
    let det = StallDetector::start(super::stall::DEFAULT_THRESHOLD_NS);
    let mut r = Report {
        stall_detector: det.running(),
        ..Report::default()
    };
    let mut bar = o
        .progress
        .then(|| crate::progress::Progress::new("faults", parts.len()));
    for p in parts {
        if let Some(b) = &mut bar {
            b.start(&format!("{p:?}").to_lowercase());
        }
        let part = match p {
            Part::Kill => kill_flight(o, &det)?,
            Part::Link => link_flight(o, &det)?,
            Part::Starve => starve_flight(o, &det)?,
            Part::Sensors => sensor_flight(o)?,
            Part::Crafted => super::crafted::run(o)?.report,
            Part::Mag => mag_flights(o)?,
            Part::Disk => disk_full_flight(o, std::path::Path::new("/dev/full"))?,
            Part::Refusals => super::checks::refusals(o)?,
            Part::Stale => super::checks::stale_shared_memory(o)?,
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
