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
//! - [`velocity_flight`] (lockstep): the autopilot's velocity stream, used
//!   by the observer, stops, jumps and carries NaN.
//! - [`disk_full_flight`] (lockstep): the truth log on /dev/full.
//!
//! Real-time flights keep the configured placement (SCHED_FIFO, pinned), as
//! a deployment would; a [`StallDetector`] runs beside them.
//!
//! The pieces: `options` (what to run: [`Options`], [`Part`]), `setup`
//! (the flights' configuration, take-off and waits), `integrity` (the
//! flight-wide checks and sample sanity counts), one module per kind of
//! flight (`kill`, `link`, `starve`, `sensors`, `mag`, `velocity`, `disk`). The
//! campaign's order of parts is `faults::run`, above this module, the
//! crafted frames and the start-up checks.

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
mod velocity;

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
pub use velocity::velocity_flight;
