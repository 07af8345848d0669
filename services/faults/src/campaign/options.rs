//! What to run: the campaign's [`Options`] (executable, run folder, base
//! configuration, seed, trial counts) and its [`Part`]s.

use std::path::PathBuf;

use flight_settings::config::Config;

/// What to run.
#[derive(Debug, Clone)]
pub struct Options {
    /// The quadctl executable (children run `quadctl process <role>`).
    pub exe: PathBuf,
    /// Run folders go below this.
    pub dir: PathBuf,
    /// The configuration the flights start from.
    pub base: Config,
    pub seed: u64,
    /// kill -9 trials per pipeline process.
    pub kill_trials: usize,
    /// 200 ms link outages.
    pub outage_trials: usize,
    /// Progress lines on stderr.
    pub progress: bool,
}

impl Options {
    /// The integration tests' size: 20 kills per process (the issue's
    /// minimum), 3 short outages.
    pub fn ci(exe: PathBuf, dir: PathBuf) -> Self {
        Self {
            exe,
            dir,
            base: Config::default_config(),
            seed: 6,
            kill_trials: 20,
            outage_trials: 3,
            progress: false,
        }
    }

    pub(super) fn say(&self, msg: &str) {
        if self.progress {
            flight_report::progress::line(&format!("[faults] {msg}"));
        }
    }
}

/// The parts of the campaign.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Part {
    /// kill -9 of each pipeline process; the actuator down for good
    Kill,
    /// link outages, corrupted, truncated and random bytes
    Link,
    /// the IMU stream starved to bursts, RC fine
    Starve,
    /// NaN, spikes, frozen, dropout from the simulated IMU
    Sensors,
    /// crafted HIGHRES_IMU frames on a pty
    Crafted,
    /// magnetometer disturbance against a clean flight
    Mag,
    /// the autopilot's velocity stream stops, jumps, carries NaN
    Velocity,
    /// truth log on /dev/full
    Disk,
    /// config, layout and version refusals
    Refusals,
    /// stale shared memory of a killed run
    Stale,
}

impl Part {
    pub const ALL: [Part; 10] = [
        Part::Kill,
        Part::Link,
        Part::Starve,
        Part::Sensors,
        Part::Crafted,
        Part::Mag,
        Part::Velocity,
        Part::Disk,
        Part::Refusals,
        Part::Stale,
    ];
}
