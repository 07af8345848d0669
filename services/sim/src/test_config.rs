//! The tests' configuration: the sections of the shipped
//! `config/default.toml` the simulator is built from. The full
//! configuration, with its range checks, lives in `services`.

use flight_core::config::{MixerConfig, PwmConfig, RcConfig, VehicleConfig};
use serde::Deserialize;

use crate::{Px4RateGains, SimConfig, SimParams};

const DEFAULT_TOML: &str = include_str!("../../../config/default.toml");

#[derive(Debug, Clone, Deserialize)]
pub struct Config {
    pub sim: SimConfig,
    pub vehicle: VehicleConfig,
    pub pwm: PwmConfig,
    pub rc: RcConfig,
    pub mixer: MixerConfig,
    /// The rate-controller keys of `[autopilot]` (the others are ignored).
    pub autopilot: Px4RateGains,
}

impl Config {
    pub fn default_config() -> Config {
        toml::from_str(DEFAULT_TOML).expect("config/default.toml")
    }
}

impl SimParams for Config {
    fn sim(&self) -> &SimConfig {
        &self.sim
    }
    fn vehicle(&self) -> &VehicleConfig {
        &self.vehicle
    }
    fn pwm(&self) -> &PwmConfig {
        &self.pwm
    }
    fn rc(&self) -> &RcConfig {
        &self.rc
    }
    fn mixer(&self) -> &MixerConfig {
        &self.mixer
    }
    fn px4_rate_gains(&self) -> Px4RateGains {
        self.autopilot
    }
}
