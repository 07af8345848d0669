//! The tests' parameters: the sections of the shipped `config/default.toml`
//! (and `config/thesis.toml` laid over it) that this crate's structs cover.
//! The full configuration, with its range checks, lives in `services`; here
//! the tests only need the values, so they are deserialized directly.

use serde::Deserialize;

use crate::config::{
    CalibrationConfig, ControllerConfig, MixerConfig, ObserverConfig, PwmConfig, RcConfig,
    VehicleConfig,
};

const DEFAULT_TOML: &str = include_str!("../../../config/default.toml");
const THESIS_TOML: &str = include_str!("../../../config/thesis.toml");

/// The sections of the math (the file's other sections are ignored).
#[derive(Debug, Clone, Deserialize)]
pub struct Config {
    pub vehicle: VehicleConfig,
    pub observer: ObserverConfig,
    pub calibration: CalibrationConfig,
    pub rc: RcConfig,
    pub controller: ControllerConfig,
    pub mixer: MixerConfig,
    pub pwm: PwmConfig,
}

impl Config {
    pub fn default_config() -> Config {
        toml::from_str(DEFAULT_TOML).expect("config/default.toml")
    }

    /// `config/thesis.toml` over the default, key by key.
    pub fn thesis_config() -> Config {
        let mut merged: toml::Value = toml::from_str(DEFAULT_TOML).expect("config/default.toml");
        let mut thesis: toml::Value = toml::from_str(THESIS_TOML).expect("config/thesis.toml");
        thesis.as_table_mut().unwrap().remove("base");
        overlay(&mut merged, thesis);
        merged
            .try_into()
            .expect("config/thesis.toml over the default")
    }
}

fn overlay(base: &mut toml::Value, top: toml::Value) {
    match (base, top) {
        (toml::Value::Table(b), toml::Value::Table(t)) => {
            for (k, v) in t {
                match b.get_mut(&k) {
                    Some(slot) => overlay(slot, v),
                    None => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (slot, v) => *slot = v,
    }
}
