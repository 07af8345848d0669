//! The live parameters: the PX4-style names a ground station sees (at most
//! 16 characters, MAVLink's `param_id`), the configuration key behind each,
//! and the conversions configuration ↔ [`ParamSample`] ↔ TOML overlay.
//!
//! The telemetry process serves them with the MAVLink parameter protocol;
//! the controller and the estimator apply each [`ParamSample`] it
//! publishes. A change is checked by applying it to a copy of the whole
//! configuration and running [`Config::validate`], so the ranges are the
//! configuration's own and the refusal names the key. The table is
//! documented in docs/ground-station.md.

use ipc_types::{controller_id, ParamSample, LAYOUT_VERSION};

use crate::config::{Config, ControllerKind};

/// One parameter.
pub struct ParamDef {
    /// The MAVLink `param_id`.
    pub name: &'static str,
    /// The configuration key it sets (the name validation errors use).
    pub key: &'static str,
    pub unit: &'static str,
    pub description: &'static str,
    get: fn(&Config) -> f64,
    set: fn(&mut Config, f64) -> Result<(), String>,
}

impl ParamDef {
    pub fn get(&self, c: &Config) -> f64 {
        (self.get)(c)
    }
}

/// Writing 1 to this name saves the current values (see the telemetry process).
pub const SAVE_PARAM: &str = "CFG_SAVE";

/// The controller kind as a number: the `ipc_types::controller_id` values.
pub fn kind_id(kind: ControllerKind) -> u32 {
    match kind {
        ControllerKind::Pd => controller_id::PD_LIKE,
        ControllerKind::Pid => controller_id::PID_LIKE,
        ControllerKind::Nested => controller_id::NESTED,
    }
}

/// The kind of a `controller_id` value.
pub fn kind_from_id(id: u32) -> Option<ControllerKind> {
    match id {
        controller_id::PD_LIKE => Some(ControllerKind::Pd),
        controller_id::PID_LIKE => Some(ControllerKind::Pid),
        controller_id::NESTED => Some(ControllerKind::Nested),
        _ => None,
    }
}

fn set_kind(c: &mut Config, v: f64) -> Result<(), String> {
    let kind = (v.fract() == 0.0 && (0.0..=2.0).contains(&v))
        .then(|| kind_from_id(v as u32))
        .flatten()
        .ok_or_else(|| {
            format!("controller.kind: {v} is not 0 (PD-like), 1 (PID-like) or 2 (nested)")
        })?;
    c.controller.kind = kind;
    Ok(())
}

macro_rules! param {
    ($name:literal, $key:literal, $unit:literal, $doc:literal, $($field:tt)+) => {
        ParamDef {
            name: $name,
            key: $key,
            unit: $unit,
            description: $doc,
            get: |c| c.$($field)+,
            set: |c, v| {
                c.$($field)+ = v;
                Ok(())
            },
        }
    };
}

/// Every live parameter, in the order of their `param_index`.
pub static PARAMS: [ParamDef; 30] = [
    ParamDef {
        name: "ATT_CTRL_KIND",
        key: "controller.kind",
        unit: "",
        description: "control law: 0 PD-like (6.10), 1 PID-like (6.13), 2 nested (6.19)/(6.20)",
        get: |c| kind_id(c.controller.kind) as f64,
        set: set_kind,
    },
    param!(
        "ATT_TAU_MAX_R",
        "controller.torque_limit_nm[0]",
        "N·m",
        "roll torque limit",
        controller.torque_limit_nm[0]
    ),
    param!(
        "ATT_TAU_MAX_P",
        "controller.torque_limit_nm[1]",
        "N·m",
        "pitch torque limit",
        controller.torque_limit_nm[1]
    ),
    param!(
        "ATT_TAU_MAX_Y",
        "controller.torque_limit_nm[2]",
        "N·m",
        "yaw torque limit",
        controller.torque_limit_nm[2]
    ),
    param!(
        "ATT_PD_ALPHA",
        "controller.pd.alpha",
        "N·m",
        "α of (6.10), (6.11): 4.5",
        controller.pd.alpha
    ),
    param!(
        "ATT_PD_G1_R",
        "controller.pd.gamma1[0]",
        "N·m·s/rad",
        "Γ1 roll of (6.10), (6.11): 0.375",
        controller.pd.gamma1[0]
    ),
    param!(
        "ATT_PD_G1_P",
        "controller.pd.gamma1[1]",
        "N·m·s/rad",
        "Γ1 pitch of (6.10)",
        controller.pd.gamma1[1]
    ),
    param!(
        "ATT_PD_G1_Y",
        "controller.pd.gamma1[2]",
        "N·m·s/rad",
        "Γ1 yaw of (6.10)",
        controller.pd.gamma1[2]
    ),
    param!(
        "ATT_PID_ALPHA",
        "controller.pid.alpha",
        "N·m",
        "α of (6.13), (6.14): 4.5",
        controller.pid.alpha
    ),
    param!(
        "ATT_PID_G1_R",
        "controller.pid.gamma1[0]",
        "N·m·s/rad",
        "Γ1 roll of (6.13)",
        controller.pid.gamma1[0]
    ),
    param!(
        "ATT_PID_G1_P",
        "controller.pid.gamma1[1]",
        "N·m·s/rad",
        "Γ1 pitch of (6.13)",
        controller.pid.gamma1[1]
    ),
    param!(
        "ATT_PID_G1_Y",
        "controller.pid.gamma1[2]",
        "N·m·s/rad",
        "Γ1 yaw of (6.13)",
        controller.pid.gamma1[2]
    ),
    param!(
        "ATT_PID_K1",
        "controller.pid.k1",
        "N·m/rad",
        "k1 of (6.13), (6.14): 0.6",
        controller.pid.k1
    ),
    param!(
        "ATT_PID_K2",
        "controller.pid.k2",
        "N·m/s",
        "k2 of (6.13), (6.14): 1.5",
        controller.pid.k2
    ),
    param!(
        "ATT_PID_I_MAX",
        "controller.pid.integral_limit_nm",
        "N·m",
        "anti-windup limit of each integral",
        controller.pid.integral_limit_nm
    ),
    param!(
        "ATT_NST_K",
        "controller.nested.k",
        "1/s",
        "K of (6.19), (6.21): 18",
        controller.nested.k
    ),
    param!(
        "ATT_NST_GAMMA",
        "controller.nested.gamma",
        "1/s²",
        "Γ of (6.19), (6.21): 2.5",
        controller.nested.gamma
    ),
    param!(
        "ATT_NST_KP",
        "controller.nested.kp",
        "N·m·s/rad",
        "K_p of (6.20), (6.21): 0.2",
        controller.nested.kp
    ),
    param!(
        "ATT_NST_KD",
        "controller.nested.kd",
        "N·m·s²/rad",
        "K_d of (6.20), (6.21): 0.001",
        controller.nested.kd
    ),
    param!(
        "ATT_NST_D_CUT",
        "controller.nested.derivative_cutoff_hz",
        "Hz",
        "low-pass of the derivative of (6.20)",
        controller.nested.derivative_cutoff_hz
    ),
    param!(
        "ATT_NST_I_MAX",
        "controller.nested.integral_limit_rad_s",
        "rad/s",
        "limit of the integral of (6.19)",
        controller.nested.integral_limit_rad_s
    ),
    param!(
        "ATT_NST_W_MAX",
        "controller.nested.rate_limit_rad_s",
        "rad/s",
        "limit of ω_d of (6.19)",
        controller.nested.rate_limit_rad_s
    ),
    param!(
        "OBS_K1",
        "observer.k1",
        "1/s",
        "k1 of (4.5), (4.18): 0.8",
        observer.k1
    ),
    param!(
        "OBS_K2",
        "observer.k2",
        "1/s",
        "k2 of (4.5), (4.18): 0.3",
        observer.k2
    ),
    param!(
        "OBS_K3",
        "observer.k3",
        "1/s²",
        "k3 of (4.6), (4.18): 0.025 (> k4)",
        observer.k3
    ),
    param!(
        "OBS_K4",
        "observer.k4",
        "1/s²",
        "k4 of (4.6), (4.18): 0.01",
        observer.k4
    ),
    param!(
        "OBS_KB",
        "observer.kb",
        "1/s",
        "k_b of (4.8), (4.18): 30",
        observer.kb
    ),
    param!(
        "OBS_DELTA",
        "observer.delta",
        "rad/s",
        "Δ of sat_Δ (4.4), (4.18): 0.1",
        observer.delta
    ),
    param!(
        "OBS_ACC_CUT",
        "observer.accel_cutoff_hz",
        "Hz",
        "accelerometer prefilter (Section 4.3): 40",
        observer.accel_cutoff_hz
    ),
    param!(
        "OBS_MAG_CUT",
        "observer.mag_cutoff_hz",
        "Hz",
        "magnetometer prefilter (Section 4.3): 10",
        observer.mag_cutoff_hz
    ),
];

/// Parameters whose change rebuilds state: the control law (a new law
/// starts with empty integrators and filters) and the observer's prefilters
/// (restarted at their output, their dynamics lost). Refused while armed.
pub fn resets_state(name: &str) -> bool {
    matches!(name, "ATT_CTRL_KIND" | "OBS_ACC_CUT" | "OBS_MAG_CUT")
}

/// How far the shipped (thesis) value of a parameter may be scaled in
/// flight, each way: the flight envelope is [value / this, value × this].
pub const FLIGHT_ENVELOPE_FACTOR: f64 = 4.0;

/// The flight envelope of parameter `index`: what it may be set to while
/// armed, inside the configuration's plausibility range — a quarter to four
/// times its shipped value, so no gain or limit can be zeroed in flight
/// (0 passes the plausibility ranges of several).
pub fn flight_envelope(index: usize) -> Option<(f64, f64)> {
    static SHIPPED: std::sync::OnceLock<Config> = std::sync::OnceLock::new();
    let shipped = SHIPPED.get_or_init(Config::default_config);
    let v = PARAMS.get(index)?.get(shipped);
    let (a, b) = (v / FLIGHT_ENVELOPE_FACTOR, v * FLIGHT_ENVELOPE_FACTOR);
    Some((a.min(b), a.max(b)))
}

/// Whether `old → new` of parameter `index` may happen in flight, where a
/// step is at most `max_step_ratio` × |old|; the refusal says why.
pub fn check_in_flight(
    index: usize,
    old: f64,
    new: f64,
    max_step_ratio: f64,
) -> Result<(), String> {
    let def = PARAMS
        .get(index)
        .ok_or_else(|| format!("no parameter {index}"))?;
    if resets_state(def.name) && new != old {
        return Err(format!(
            "{}: changing it resets the {} state; disarm first",
            def.name,
            if def.name.starts_with("OBS") {
                "prefilter"
            } else {
                "controller"
            }
        ));
    }
    if let Some((lo, hi)) = flight_envelope(index) {
        if !(new >= lo && new <= hi) {
            return Err(format!(
                "{}: {new} is outside its flight envelope [{lo}, {hi}] (disarmed, the range is wider)",
                def.name
            ));
        }
    }
    let step = (new - old).abs();
    if step > max_step_ratio * old.abs() {
        return Err(format!(
            "{}: a step of {step} from {old} is more than {:.0} % in flight",
            def.name,
            max_step_ratio * 100.0
        ));
    }
    Ok(())
}

/// The parameter called `name` and its index.
pub fn find(name: &str) -> Option<(usize, &'static ParamDef)> {
    PARAMS.iter().enumerate().find(|(_, p)| p.name == name)
}

/// The value a ground station sent as a 32-bit float, as the decimal it
/// was typed as (4.6f32 → 4.6, not 4.599999904632568).
pub fn from_f32(v: f32) -> f64 {
    format!("{v}").parse().unwrap_or(v as f64)
}

/// `base` with parameter `name` set to `value`, validated as a whole. The
/// error names the parameter and the configuration key with its range.
pub fn set(base: &Config, name: &str, value: f64) -> Result<Config, String> {
    let (_, def) = find(name).ok_or_else(|| format!("{name}: no such parameter"))?;
    let mut c = base.clone();
    (def.set)(&mut c, value).map_err(|e| format!("{name}: {e}"))?;
    let problems = c.validate();
    if problems.is_empty() {
        Ok(c)
    } else {
        Err(format!("{name}: {}", problems.join("; ")))
    }
}

/// The tunables of `c` as a sample.
pub fn to_sample(c: &Config, revision: u64, publish_ns: u64) -> ParamSample {
    let co = &c.controller;
    let o = &c.observer;
    ParamSample {
        layout_version: LAYOUT_VERSION,
        controller_kind: kind_id(co.kind),
        revision,
        publish_ns,
        torque_limit_nm: co.torque_limit_nm,
        pd_alpha: co.pd.alpha,
        pd_gamma1: co.pd.gamma1,
        pid_alpha: co.pid.alpha,
        pid_gamma1: co.pid.gamma1,
        pid_k1: co.pid.k1,
        pid_k2: co.pid.k2,
        pid_integral_limit_nm: co.pid.integral_limit_nm,
        nested_k: co.nested.k,
        nested_gamma: co.nested.gamma,
        nested_kp: co.nested.kp,
        nested_kd: co.nested.kd,
        nested_derivative_cutoff_hz: co.nested.derivative_cutoff_hz,
        nested_integral_limit_rad_s: co.nested.integral_limit_rad_s,
        nested_rate_limit_rad_s: co.nested.rate_limit_rad_s,
        observer_k: [o.k1, o.k2, o.k3, o.k4],
        observer_kb: o.kb,
        observer_delta: o.delta,
        observer_accel_cutoff_hz: o.accel_cutoff_hz,
        observer_mag_cutoff_hz: o.mag_cutoff_hz,
    }
}

/// `base` with the tunables of `p`, validated with [`Config::validate`].
pub fn apply_sample(base: &Config, p: &ParamSample) -> Result<Config, String> {
    let mut c = base.clone();
    let co = &mut c.controller;
    co.kind = kind_from_id(p.controller_kind)
        .ok_or_else(|| format!("controller.kind: unknown id {}", p.controller_kind))?;
    co.torque_limit_nm = p.torque_limit_nm;
    co.pd.alpha = p.pd_alpha;
    co.pd.gamma1 = p.pd_gamma1;
    co.pid.alpha = p.pid_alpha;
    co.pid.gamma1 = p.pid_gamma1;
    co.pid.k1 = p.pid_k1;
    co.pid.k2 = p.pid_k2;
    co.pid.integral_limit_nm = p.pid_integral_limit_nm;
    co.nested.k = p.nested_k;
    co.nested.gamma = p.nested_gamma;
    co.nested.kp = p.nested_kp;
    co.nested.kd = p.nested_kd;
    co.nested.derivative_cutoff_hz = p.nested_derivative_cutoff_hz;
    co.nested.integral_limit_rad_s = p.nested_integral_limit_rad_s;
    co.nested.rate_limit_rad_s = p.nested_rate_limit_rad_s;
    let o = &mut c.observer;
    [o.k1, o.k2, o.k3, o.k4] = p.observer_k;
    o.kb = p.observer_kb;
    o.delta = p.observer_delta;
    o.accel_cutoff_hz = p.observer_accel_cutoff_hz;
    o.mag_cutoff_hz = p.observer_mag_cutoff_hz;
    let problems = c.validate();
    if problems.is_empty() {
        Ok(c)
    } else {
        Err(problems.join("; "))
    }
}

/// The sections and keys the parameters live in (what an overlay writes).
const OVERLAY_KEYS: [(&[&str], &[&str]); 5] = [
    (&["controller"], &["kind", "torque_limit_nm"]),
    (&["controller", "pd"], &["alpha", "gamma1"]),
    (
        &["controller", "pid"],
        &["alpha", "gamma1", "k1", "k2", "integral_limit_nm"],
    ),
    (
        &["controller", "nested"],
        &[
            "k",
            "gamma",
            "kp",
            "kd",
            "derivative_cutoff_hz",
            "integral_limit_rad_s",
            "rate_limit_rad_s",
        ],
    ),
    (
        &["observer"],
        &[
            "k1",
            "k2",
            "k3",
            "k4",
            "kb",
            "delta",
            "accel_cutoff_hz",
            "mag_cutoff_hz",
        ],
    ),
];

/// A configuration overlay (`base = "…"` form, see [`crate::config`]) that
/// holds the tunables of `c` over the file `base` ("default" = the built-in
/// configuration).
pub fn overlay_toml(c: &Config, base: &str, header: &str) -> Result<String, String> {
    let full = toml::Value::try_from(c).map_err(|e| e.to_string())?;
    let mut out = toml::Table::new();
    out.insert("base".into(), toml::Value::String(base.into()));
    for (path, keys) in OVERLAY_KEYS {
        let mut src = &full;
        for p in path {
            src = src.get(p).ok_or_else(|| format!("no section {p}"))?;
        }
        let mut dst = &mut out;
        for p in path {
            dst = dst
                .entry(p.to_string())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()))
                .as_table_mut()
                .ok_or_else(|| format!("{p} is not a table"))?;
        }
        for k in keys {
            let v = src.get(k).ok_or_else(|| format!("no key {k}"))?;
            dst.insert(k.to_string(), v.clone());
        }
    }
    let body = toml::to_string(&out).map_err(|e| e.to_string())?;
    Ok(format!("{header}{body}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_short_unique_and_their_keys_round_trip() {
        let c = Config::default_config();
        let mut names: Vec<&str> = PARAMS.iter().map(|p| p.name).collect();
        names.push(SAVE_PARAM);
        for n in &names {
            assert!(n.len() <= 16 && n.is_ascii(), "{n}");
        }
        let mut sorted = names.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), names.len());
        for p in PARAMS.iter().filter(|p| p.name != "ATT_CTRL_KIND") {
            // a value inside every range: the current one nudged by 1 %
            let v = p.get(&c) * 1.01;
            let next = set(&c, p.name, v).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(p.get(&next), v, "{}", p.name);
            // and only that key changed
            let back = set(&next, p.name, p.get(&c)).unwrap();
            assert_eq!(back, c, "{}", p.name);
        }
    }

    #[test]
    fn the_thesis_values_are_served() {
        let c = Config::thesis_config();
        let v = |n: &str| find(n).unwrap().1.get(&c);
        assert_eq!(v("ATT_PD_ALPHA"), 4.5);
        assert_eq!(v("ATT_PD_G1_R"), 0.375);
        assert_eq!((v("ATT_PID_K1"), v("ATT_PID_K2")), (0.6, 1.5));
        assert_eq!(
            [
                v("ATT_NST_K"),
                v("ATT_NST_GAMMA"),
                v("ATT_NST_KP"),
                v("ATT_NST_KD")
            ],
            [18.0, 2.5, 0.2, 0.001]
        );
        assert_eq!(
            [
                v("OBS_K1"),
                v("OBS_K2"),
                v("OBS_K3"),
                v("OBS_K4"),
                v("OBS_KB"),
                v("OBS_DELTA")
            ],
            [0.8, 0.3, 0.025, 0.01, 30.0, 0.1]
        );
        assert_eq!((v("OBS_ACC_CUT"), v("OBS_MAG_CUT")), (40.0, 10.0));
    }

    #[test]
    fn out_of_range_values_are_refused_naming_the_key() {
        let c = Config::default_config();
        let e = set(&c, "ATT_PD_ALPHA", -1.0).unwrap_err();
        assert!(
            e.contains("ATT_PD_ALPHA") && e.contains("controller.pd.alpha"),
            "{e}"
        );
        // k3 > k4 is a relation between two parameters (Section 4.1)
        let e = set(&c, "OBS_K4", 0.03).unwrap_err();
        assert!(e.contains("observer.k3"), "{e}");
        let e = set(&c, "ATT_CTRL_KIND", 1.5).unwrap_err();
        assert!(e.contains("controller.kind"), "{e}");
        assert!(set(&c, "ATT_PD_ALPHA", f64::NAN).is_err());
        assert!(set(&c, "NO_SUCH", 1.0).unwrap_err().contains("no such"));
        let k = set(&c, "ATT_CTRL_KIND", 2.0).unwrap();
        assert_eq!(k.controller.kind, ControllerKind::Nested);
    }

    #[test]
    fn samples_carry_every_tunable() {
        let c = Config::default_config();
        let mut tuned = set(&c, "ATT_PID_K2", 1.75).unwrap();
        tuned = set(&tuned, "OBS_MAG_CUT", 5.0).unwrap();
        tuned = set(&tuned, "ATT_CTRL_KIND", 1.0).unwrap();
        let s = to_sample(&tuned, 3, 0);
        assert_eq!(
            (s.revision, s.controller_kind),
            (3, controller_id::PID_LIKE)
        );
        assert_eq!(apply_sample(&c, &s).unwrap(), tuned);
        let mut bad = s;
        bad.observer_k = [0.8, 0.3, 0.01, 0.02];
        assert!(apply_sample(&c, &bad).unwrap_err().contains("observer.k3"));
        bad = s;
        bad.controller_kind = 7;
        assert!(apply_sample(&c, &bad).is_err());
    }

    #[test]
    fn an_overlay_loads_back_as_the_tuned_configuration() {
        let c = Config::default_config();
        let tuned = set(&c, "ATT_NST_KD", 0.002).unwrap();
        let tuned = set(&tuned, "OBS_K1", 1.2).unwrap();
        let text = overlay_toml(&tuned, "default", "# test\n").unwrap();
        assert!(text.starts_with("# test\nbase = \"default\""), "{text}");
        let back = Config::from_toml_str(&text, "overlay").unwrap();
        assert_eq!(back, tuned);
    }

    #[test]
    fn floats_from_the_ground_station_keep_their_decimal() {
        assert_eq!(from_f32(4.6), 4.6);
        assert_eq!(from_f32(0.001), 0.001);
        assert_eq!(from_f32(18.0), 18.0);
    }

    #[test]
    fn the_ground_station_doc_lists_every_parameter() {
        let doc = include_str!("../../../docs/ground-station.md");
        for p in PARAMS.iter().map(|p| p.name).chain([SAVE_PARAM]) {
            assert!(
                doc.contains(&format!("`{p}`")),
                "docs/ground-station.md lacks {p}"
            );
        }
    }
}
