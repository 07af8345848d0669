//! The parameter server: the MAVLink parameter protocol over the live
//! tunables, the in-flight rules for changing them while armed, and saving
//! or loading them as a configuration overlay.

use std::path::PathBuf;

use ipc_types::ParamSample;
use mavlink::dialects::common::{
    MavCmd, MavMessage, MavParamType, MavResult, COMMAND_LONG_DATA, PARAM_REQUEST_READ_DATA,
    PARAM_SET_DATA,
};
use serde::Serialize;

use super::events::Severity;
use flight_link::messages;
use flight_settings::config::Config;
use flight_settings::params::{self, PARAMS, SAVE_PARAM};

/// Where the current values are saved.
#[derive(Debug, Clone)]
pub struct SaveTarget {
    pub path: PathBuf,
    /// The overlay's `base`: the configuration file the process started
    /// from (absolute), or "default".
    pub base: String,
}

#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct ParamStats {
    pub list_requests: u64,
    pub read_requests: u64,
    pub sets_accepted: u64,
    pub sets_refused: u64,
    /// Of the refused: by the in-flight rules (state reset, envelope, step).
    pub refused_armed: u64,
    pub saves: u64,
    pub commands: u64,
}

/// What handling one message produced.
#[derive(Debug, Default)]
pub struct Outbox {
    pub send: Vec<MavMessage>,
    /// A new parameter set for the controller and the estimator.
    pub publish: Option<ParamSample>,
    pub texts: Vec<(Severity, String)>,
}

/// The MAVLink parameter protocol over [`params::PARAMS`] (plus
/// [`SAVE_PARAM`] last), every value a MAV_PARAM_TYPE_REAL32. Changes are
/// checked by [`params::set`] (the configuration's own ranges); a refusal
/// answers the old value and says why in a STATUSTEXT.
pub struct ParamServer {
    config: Config,
    startup: Config,
    revision: u64,
    system_id: u8,
    component_id: u8,
    save: Option<SaveTarget>,
    /// Set from the controller's samples: the in-flight rules apply.
    armed: bool,
    pub stats: ParamStats,
}

impl ParamServer {
    pub fn new(config: &Config, save: Option<SaveTarget>) -> Self {
        Self {
            config: config.clone(),
            startup: config.clone(),
            revision: 0,
            system_id: config.telemetry.system_id,
            component_id: config.telemetry.component_id,
            save,
            armed: false,
            stats: ParamStats::default(),
        }
    }

    /// Whether the vehicle is armed (the controller's ARMED flag).
    pub fn set_armed(&mut self, armed: bool) {
        self.armed = armed;
    }

    /// `param_count`: the tunables and the save trigger.
    pub fn count() -> u16 {
        PARAMS.len() as u16 + 1
    }

    pub fn config(&self) -> &Config {
        &self.config
    }

    pub fn revision(&self) -> u64 {
        self.revision
    }

    pub fn sample(&self, now_ns: u64) -> ParamSample {
        params::to_sample(&self.config, self.revision, now_ns)
    }

    fn value_msg(&self, index: usize) -> Option<MavMessage> {
        let (name, value) = match PARAMS.get(index) {
            Some(p) => (p.name, p.get(&self.config) as f32),
            None if index == PARAMS.len() => (SAVE_PARAM, 0.0),
            None => return None,
        };
        Some(messages::param_value(
            name,
            value,
            Self::count(),
            index as u16,
        ))
    }

    fn index_of(name: &str) -> Option<usize> {
        params::find(name)
            .map(|(i, _)| i)
            .or((name == SAVE_PARAM).then_some(PARAMS.len()))
    }

    fn for_us(&self, target_system: u8, target_component: u8) -> bool {
        (target_system == 0 || target_system == self.system_id)
            && (target_component == 0 || target_component == self.component_id)
    }

    fn adopt(&mut self, next: Config, now_ns: u64, out: &mut Outbox) {
        if next != self.config {
            self.config = next;
            self.revision += 1;
            out.publish = Some(self.sample(now_ns));
        }
    }

    /// Writes the overlay (via a temporary file and rename).
    fn save_now(&mut self, out: &mut Outbox) -> bool {
        let Some(t) = &self.save else {
            out.texts.push((
                Severity::Warning,
                "Save refused: the telemetry process has no --save-config path".into(),
            ));
            return false;
        };
        let header = format!(
            "# Live parameters (revision {}) saved by the telemetry process.\n\
             # Fly with: quadctl fly --config {}\n",
            self.revision,
            t.path.display()
        );
        let result = params::overlay_toml(&self.config, &t.base, &header).and_then(|text| {
            let tmp = t.path.with_extension("toml.tmp");
            std::fs::write(&tmp, text)
                .and_then(|_| std::fs::rename(&tmp, &t.path))
                .map_err(|e| e.to_string())
        });
        match result {
            Ok(()) => {
                self.stats.saves += 1;
                out.texts.push((
                    Severity::Info,
                    format!("Parameters saved to {}", t.path.display()),
                ));
                true
            }
            Err(e) => {
                out.texts.push((
                    Severity::Warning,
                    format!("Save to {} failed: {e}", t.path.display()),
                ));
                false
            }
        }
    }

    fn load_saved(&mut self, now_ns: u64, out: &mut Outbox) -> bool {
        let Some(path) = self.save.as_ref().map(|t| t.path.clone()) else {
            return false;
        };
        let loaded = Config::load(&path)
            .map_err(|e| e.to_string())
            .and_then(|c| params::apply_sample(&self.config, &params::to_sample(&c, 0, 0)));
        match loaded {
            Ok(next) => {
                self.adopt(next, now_ns, out);
                out.texts.push((
                    Severity::Info,
                    format!("Parameters loaded from {}", path.display()),
                ));
                true
            }
            Err(e) => {
                out.texts
                    .push((Severity::Warning, format!("Load failed: {e}")));
                false
            }
        }
    }

    /// Back to the values the process started with.
    fn reset_to_startup(&mut self, now_ns: u64, out: &mut Outbox) -> bool {
        let start = self.startup.clone();
        let next = params::apply_sample(&self.config, &params::to_sample(&start, 0, 0));
        next.map(|n| self.adopt(n, now_ns, out)).is_ok()
    }

    /// A PARAM_SET value: the float itself, or for an integer type the
    /// bytes of the float field (the "bytewise" convention of PX4 and QGC).
    fn set_value(value: f32, ty: MavParamType) -> f64 {
        use MavParamType as T;
        match ty {
            T::MAV_PARAM_TYPE_INT32 | T::MAV_PARAM_TYPE_INT16 | T::MAV_PARAM_TYPE_INT8 => {
                i32::from_le_bytes(value.to_le_bytes()) as f64
            }
            T::MAV_PARAM_TYPE_UINT32 | T::MAV_PARAM_TYPE_UINT16 | T::MAV_PARAM_TYPE_UINT8 => {
                u32::from_le_bytes(value.to_le_bytes()) as f64
            }
            _ => params::from_f32(value),
        }
    }

    /// Handles one message from the ground station (system/component `from`).
    pub fn handle(&mut self, from: (u8, u8), msg: &MavMessage, now_ns: u64, out: &mut Outbox) {
        match msg {
            MavMessage::PARAM_REQUEST_LIST(d)
                if self.for_us(d.target_system, d.target_component) =>
            {
                self.stats.list_requests += 1;
                out.send
                    .extend((0..Self::count() as usize).filter_map(|i| self.value_msg(i)));
            }
            MavMessage::PARAM_REQUEST_READ(d)
                if self.for_us(d.target_system, d.target_component) =>
            {
                self.request_read(d, out);
            }
            MavMessage::PARAM_SET(d) if self.for_us(d.target_system, d.target_component) => {
                self.param_set(from, d, now_ns, out);
            }
            MavMessage::COMMAND_LONG(c) if self.for_us(c.target_system, c.target_component) => {
                self.command_long(from, c, now_ns, out);
            }
            MavMessage::MISSION_REQUEST_LIST(d)
                if self.for_us(d.target_system, d.target_component) =>
            {
                // No missions: an empty list ends QGroundControl's download at once.
                out.send
                    .push(messages::mission_count(0, d.mission_type, from.0, from.1));
            }
            _ => {}
        }
    }

    /// PARAM_REQUEST_READ: by index, or by name when the index is negative.
    fn request_read(&mut self, d: &PARAM_REQUEST_READ_DATA, out: &mut Outbox) {
        self.stats.read_requests += 1;
        let index = if d.param_index >= 0 {
            Some(d.param_index as usize)
        } else {
            Self::index_of(&messages::param_id_str(&d.param_id[..]))
        };
        if let Some(m) = index.and_then(|i| self.value_msg(i)) {
            out.send.push(m);
        }
    }

    /// PARAM_SET: every answer is the (new or old) PARAM_VALUE, except for
    /// a name we do not have.
    fn param_set(&mut self, from: (u8, u8), d: &PARAM_SET_DATA, now_ns: u64, out: &mut Outbox) {
        let name = messages::param_id_str(&d.param_id[..]);
        let value = Self::set_value(d.param_value, d.param_type);
        if name == SAVE_PARAM {
            if value == 1.0 {
                self.save_now(out);
            }
            out.send.extend(self.value_msg(PARAMS.len()));
            return;
        }
        let Some(index) = Self::index_of(&name) else {
            self.stats.sets_refused += 1;
            out.texts
                .push((Severity::Warning, format!("PARAM_SET: no parameter {name}")));
            return;
        };
        let old = PARAMS[index].get(&self.config);
        if self.armed && !self.allowed_in_flight(from, index, old, value, out) {
            out.send.extend(self.value_msg(index));
            return;
        }
        match params::set(&self.config, &name, value) {
            Ok(next) => {
                self.stats.sets_accepted += 1;
                if next != self.config {
                    // the source goes with every change (journal and STATUSTEXT)
                    out.texts.push((
                        Severity::Info,
                        format!(
                            "{name}: {old} -> {value} (revision {}, from {}/{}{})",
                            self.revision + 1,
                            from.0,
                            from.1,
                            if self.armed { ", armed" } else { "" }
                        ),
                    ));
                }
                self.adopt(next, now_ns, out);
            }
            Err(e) => {
                self.stats.sets_refused += 1;
                out.texts
                    .push((Severity::Warning, format!("PARAM_SET refused: {e}")));
            }
        }
        out.send.extend(self.value_msg(index));
    }

    /// The in-flight rules ([`params::check_in_flight`]); a refusal is
    /// counted and explained.
    fn allowed_in_flight(
        &mut self,
        from: (u8, u8),
        index: usize,
        old: f64,
        value: f64,
        out: &mut Outbox,
    ) -> bool {
        let step = self.config.telemetry.armed_max_step_ratio;
        let Err(e) = params::check_in_flight(index, old, value, step) else {
            return true;
        };
        self.stats.sets_refused += 1;
        self.stats.refused_armed += 1;
        out.texts.push((
            Severity::Warning,
            format!(
                "PARAM_SET refused while armed (from {}/{}): {e}",
                from.0, from.1
            ),
        ));
        false
    }

    /// COMMAND_LONG: MAV_CMD_PREFLIGHT_STORAGE is ours, anything else is
    /// acknowledged as unsupported.
    fn command_long(
        &mut self,
        from: (u8, u8),
        c: &COMMAND_LONG_DATA,
        now_ns: u64,
        out: &mut Outbox,
    ) {
        self.stats.commands += 1;
        let result =
            if c.command == MavCmd::MAV_CMD_PREFLIGHT_STORAGE && self.armed && c.param1 as i32 != 1
            {
                // loading or resetting changes every value at once
                self.stats.refused_armed += 1;
                out.texts.push((
                    Severity::Warning,
                    format!(
                        "Parameter load/reset refused while armed (from {}/{})",
                        from.0, from.1
                    ),
                ));
                MavResult::MAV_RESULT_TEMPORARILY_REJECTED
            } else if c.command == MavCmd::MAV_CMD_PREFLIGHT_STORAGE {
                // param1: 0 read from storage, 1 write, 2 reset to the start values
                let ok = match c.param1 as i32 {
                    0 => self.load_saved(now_ns, out),
                    1 => self.save_now(out),
                    2 => self.reset_to_startup(now_ns, out),
                    _ => false,
                };
                if ok {
                    MavResult::MAV_RESULT_ACCEPTED
                } else {
                    MavResult::MAV_RESULT_FAILED
                }
            } else {
                MavResult::MAV_RESULT_UNSUPPORTED
            };
        out.send
            .push(messages::command_ack(c.command, result, from.0, from.1));
    }
}
