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
//! memory). `quadctl faults` prints the table; tests/faults_*.rs run the
//! same code with fewer trials.

pub mod analysis;
pub mod campaign;
pub mod checks;
pub mod crafted;
pub mod flight;
pub mod readers;
pub mod stall;

pub use analysis::{Report, Row, Trial};
pub use campaign::Options;
