//! The configuration: every parameter of the stack, in TOML, with the thesis
//! values in `config/default.toml`.
//!
//! Loading is strict: an unknown key, a missing key or a value out of its
//! range is an error that names the key (`observer.k3: must be > k4 …`).
//! A file may start with `base = "default.toml"` (relative to itself): it is
//! then laid over that base, key by key, and the result must be complete.

use std::path::{Path, PathBuf};

mod checks;
mod sections;

pub use sections::*;

// The sections the math takes are its own plain structs (flight_core::config);
// this module reads and checks them with the rest.
pub use flight_core::config::{
    CalibrationConfig, ControllerConfig, ControllerKind, MixerConfig, NestedConfig, ObserverConfig,
    PdConfig, PidConfig, PwmConfig, RcChannel, RcConfig, VehicleConfig,
};

/// The configuration shipped in the repository, compiled in so the binaries
/// run from anywhere.
pub const DEFAULT_TOML: &str = include_str!("../../../../config/default.toml");
/// `config/thesis.toml`: laid over the default, the exact thesis settings.
pub const THESIS_TOML: &str = include_str!("../../../../config/thesis.toml");

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{origin}: TOML syntax error: {message}")]
    Syntax { origin: String, message: String },
    #[error("{origin}: {key}: {message}")]
    Key {
        origin: String,
        key: String,
        message: String,
    },
    #[error("{origin}: invalid values:\n  {}", .problems.join("\n  "))]
    Invalid {
        origin: String,
        problems: Vec<String>,
    },
}

impl Config {
    /// The shipped default (the settings that fly best; README).
    pub fn default_config() -> Config {
        // The shipped file is tested; failing here is a build defect.
        Self::from_toml_str(DEFAULT_TOML, "config/default.toml")
            .unwrap_or_else(|e| panic!("the built-in config/default.toml is invalid: {e}"))
    }

    /// The exact thesis settings (`config/thesis.toml` over the default):
    /// (4.18) with the Section 4.3 prefilters and no extension, α of (6.11).
    /// Tests of the thesis's own numbers start from it.
    pub fn thesis_config() -> Config {
        let built_in = || -> Result<Config, ConfigError> {
            let mut thesis = parse(THESIS_TOML, "config/thesis.toml")?;
            take_base(&mut thesis, "config/thesis.toml")?;
            let mut merged = parse(DEFAULT_TOML, "config/default.toml")?;
            overlay(&mut merged, thesis);
            Self::from_value(merged, "config/thesis.toml")
        };
        built_in().unwrap_or_else(|e| panic!("the built-in config/thesis.toml is invalid: {e}"))
    }

    /// Loads `path`, laying it over its `base` file if it names one.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let value = load_value(path, 0)?;
        Self::from_value(value, &path.display().to_string())
    }

    /// Parses a complete configuration (or one with `base = "default"`,
    /// meaning the built-in default).
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Config, ConfigError> {
        let mut value = parse(text, origin)?;
        if let Some(base) = take_base(&mut value, origin)? {
            if base != "default" {
                return Err(ConfigError::Key {
                    origin: origin.into(),
                    key: "base".into(),
                    message: "only \"default\" can be used without a file path".into(),
                });
            }
            let mut merged = parse(DEFAULT_TOML, "config/default.toml")?;
            overlay(&mut merged, value);
            value = merged;
        }
        Self::from_value(value, origin)
    }

    /// Applies `key=value` overrides (TOML values, dotted keys) on top.
    pub fn with_overrides(&self, overrides: &[String]) -> Result<Config, ConfigError> {
        let mut value = toml::Value::try_from(self).map_err(|e| ConfigError::Syntax {
            origin: "configuration".into(),
            message: e.to_string(),
        })?;
        for o in overrides {
            let (key, raw) = o.split_once('=').ok_or_else(|| ConfigError::Key {
                origin: "--set".into(),
                key: o.clone(),
                message: "expected key=value".into(),
            })?;
            let key = key.trim();
            let parsed: toml::Value = parse(&format!("v = {}", raw.trim()), "--set")
                .ok()
                .and_then(|t| t.get("v").cloned())
                .unwrap_or_else(|| toml::Value::String(raw.trim().to_string()));
            set_dotted(&mut value, key, parsed).map_err(|message| ConfigError::Key {
                origin: "--set".into(),
                key: key.into(),
                message,
            })?;
        }
        Self::from_value(value, "--set")
    }

    fn from_value(value: toml::Value, origin: &str) -> Result<Config, ConfigError> {
        let config: Config = serde_path_to_error::deserialize(value).map_err(|e| {
            let key = e.path().to_string();
            ConfigError::Key {
                origin: origin.into(),
                // An unknown key named "" at the top reports an empty path.
                key: if key == "." || key.is_empty() {
                    "(top level)".into()
                } else {
                    key
                },
                message: e.into_inner().to_string(),
            }
        })?;
        let problems = config.validate();
        if problems.is_empty() {
            Ok(config)
        } else {
            Err(ConfigError::Invalid {
                origin: origin.into(),
                problems,
            })
        }
    }

    /// The service-name prefix: `QUAD_INSTANCE` if set, else `pipeline.instance`.
    pub fn instance(&self) -> String {
        std::env::var("QUAD_INSTANCE").unwrap_or_else(|_| self.pipeline.instance.clone())
    }

    /// Every range check except `[sim]`'s ([`Config::validate_sim`]), each
    /// problem naming its key.
    pub fn validate(&self) -> Vec<String> {
        // `[sim]` is checked where the simulator runs (`validate_sim`):
        // a real vehicle's file never fails on the simulator's script.
        checks::all(self)
    }

    /// The checks of `[sim]` (against `[rc]`: the script's sticks), needed
    /// only where the simulated Pixhawk flies (`quadctl fly`, `sim`, the
    /// fault campaign); [`Config::validate`] leaves them out.
    pub fn validate_sim(&self) -> Vec<String> {
        let mut p = self.sim.validate(&self.rc);
        if self.autopilot.firmware == AutopilotFirmware::Px4V1_14
            && self.actuator.backend == OutputBackend::Px4ActuatorTarget
        {
            p.push(
                "actuator.backend = \"px4_actuator_target\": PX4 v1.14 and newer \
                 (autopilot.firmware = \"px4_v1_14\") accept no SET_ACTUATOR_CONTROL_TARGET \
                 (no MAVLink motor commands at all); use actuator.backend = \"px4_rates\""
                    .into(),
            );
        }
        p
    }
}

/// The simulated Pixhawk is built from these sections.
impl flight_sim::SimParams for Config {
    fn sim(&self) -> &flight_sim::SimConfig {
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
    fn px4_rate_gains(&self) -> flight_sim::Px4RateGains {
        let a = &self.autopilot;
        flight_sim::Px4RateGains {
            rate_p: a.rate_p,
            rate_i: a.rate_i,
            rate_d: a.rate_d,
            rate_int_lim: a.rate_int_lim,
            rate_d_cutoff_hz: a.rate_d_cutoff_hz,
            thr_mdl_fac: a.thr_mdl_fac,
        }
    }
}

fn parse(text: &str, origin: &str) -> Result<toml::Value, ConfigError> {
    text.parse::<toml::Table>()
        .map(toml::Value::Table)
        .map_err(|e| ConfigError::Syntax {
            origin: origin.into(),
            message: e.to_string(),
        })
}

fn take_base(value: &mut toml::Value, origin: &str) -> Result<Option<String>, ConfigError> {
    let Some(table) = value.as_table_mut() else {
        return Ok(None);
    };
    match table.remove("base") {
        None => Ok(None),
        Some(toml::Value::String(s)) => Ok(Some(s)),
        Some(_) => Err(ConfigError::Key {
            origin: origin.into(),
            key: "base".into(),
            message: "must be a string (a path relative to this file, or \"default\")".into(),
        }),
    }
}

/// The largest configuration file read (the shipped default is ~20 kB).
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

fn read_bounded(path: &Path) -> Result<String, ConfigError> {
    use std::io::Read;
    let read_err = |source| ConfigError::Read {
        path: path.to_path_buf(),
        source,
    };
    let mut bytes = vec![];
    std::fs::File::open(path)
        .and_then(|f| f.take(MAX_CONFIG_BYTES + 1).read_to_end(&mut bytes))
        .map_err(read_err)?;
    if bytes.len() as u64 > MAX_CONFIG_BYTES {
        return Err(read_err(std::io::Error::other(format!(
            "larger than {MAX_CONFIG_BYTES} bytes: not a configuration file"
        ))));
    }
    String::from_utf8(bytes).map_err(|e| {
        read_err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("byte {}: not UTF-8 text", e.utf8_error().valid_up_to()),
        ))
    })
}

fn load_value(path: &Path, depth: usize) -> Result<toml::Value, ConfigError> {
    let origin = path.display().to_string();
    if depth > 8 {
        return Err(ConfigError::Key {
            origin,
            key: "base".into(),
            message: "base files nest deeper than 8 (a cycle?)".into(),
        });
    }
    let text = read_bounded(path)?;
    let mut value = parse(&text, &origin)?;
    match take_base(&mut value, &origin)? {
        None => Ok(value),
        Some(base) => {
            let mut merged = if base == "default" {
                parse(DEFAULT_TOML, "config/default.toml")?
            } else {
                let base_path = path.parent().unwrap_or(Path::new(".")).join(base);
                load_value(&base_path, depth + 1)?
            };
            overlay(&mut merged, value);
            Ok(merged)
        }
    }
}

/// Lays `top` over `base`: tables merge key by key, anything else replaces.
fn overlay(base: &mut toml::Value, top: toml::Value) {
    match (base, top) {
        (toml::Value::Table(b), toml::Value::Table(t)) => {
            for (k, v) in t {
                match b.get_mut(&k) {
                    Some(existing) if existing.is_table() && v.is_table() => overlay(existing, v),
                    _ => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, t) => *b = t,
    }
}

fn set_dotted(root: &mut toml::Value, key: &str, value: toml::Value) -> Result<(), String> {
    let mut node = root;
    let parts: Vec<&str> = key.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        let table = node
            .as_table_mut()
            .ok_or_else(|| format!("`{}` is not a table", parts[..i].join(".")))?;
        if i + 1 == parts.len() {
            if !table.contains_key(*part) {
                return Err("unknown key".into());
            }
            table.insert(part.to_string(), value);
            return Ok(());
        }
        node = table
            .get_mut(*part)
            .ok_or_else(|| "unknown key".to_string())?;
    }
    Err("empty key".into())
}

#[cfg(test)]
mod tests;
