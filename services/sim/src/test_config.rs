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
    pub autopilot: AutopilotRates,
}

/// The rate-controller keys of `[autopilot]` (the others are ignored).
#[derive(Debug, Clone, Deserialize)]
pub struct AutopilotRates {
    pub rate_p: [f64; 3],
    pub rate_i: [f64; 3],
    pub rate_d: [f64; 3],
    pub rate_int_lim: [f64; 3],
    pub rate_d_cutoff_hz: f64,
    pub thr_mdl_fac: f64,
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
        let a = &self.autopilot;
        Px4RateGains {
            rate_p: a.rate_p,
            rate_i: a.rate_i,
            rate_d: a.rate_d,
            rate_int_lim: a.rate_int_lim,
            rate_d_cutoff_hz: a.rate_d_cutoff_hz,
            thr_mdl_fac: a.thr_mdl_fac,
        }
    }
}
