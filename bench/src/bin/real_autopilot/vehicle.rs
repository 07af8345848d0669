//! The vehicle file of one flight: a copy over the given vehicle file
//! (`base = <its absolute path>`) in the output folder, with the
//! simulator's parameters translated into the stack's keys, which
//! `quadctl calibrate` then writes its keys into; and the stack's RC
//! mapping as the pilot needs it (stick ↔ angle, throttle ↔ thrust).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use flight_settings::config::{Config, RcChannel};

use crate::error::HarnessError;

/// One autopilot parameter, `NAME=VALUE`, its text kept for the autopilot.
#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    pub name: String,
    pub value: String,
    pub number: f64,
}

impl Param {
    pub fn new(name: &str, number: f64) -> Self {
        Self {
            name: name.into(),
            value: format!("{number}"),
            number,
        }
    }
}

/// SIH's defaults (../shared/px4-sitl/README.md) where the harness needs
/// one the vehicle file does not hold (config/px4-sitl.toml holds the rest).
pub mod sih {
    pub const MASS: f64 = 1.0;
    /// Per rotor, N.
    pub const T_MAX: f64 = 5.0;
    /// Body drag, N/(m/s).
    pub const KDV: f64 = 1.0;
}

/// `--sih K=V`: an upper-case parameter name (≤ 16 characters, PX4's
/// limit) and a finite number.
pub fn parse_param(s: &str) -> Result<Param, String> {
    let (k, v) = s
        .split_once('=')
        .ok_or_else(|| format!("{s:?}: expected NAME=VALUE, e.g. SIH_MASS=1.3"))?;
    let k = k.trim();
    if k.is_empty()
        || k.len() > 16
        || !k
            .chars()
            .all(|c| c.is_ascii_uppercase() || c.is_ascii_digit() || c == '_')
    {
        return Err(format!(
            "{k:?}: a parameter name is 1–16 characters of A–Z, 0–9 and _ (e.g. SIH_MASS)"
        ));
    }
    let number: f64 = v
        .trim()
        .parse()
        .map_err(|_| format!("{k}={v:?}: the value is not a number"))?;
    if !number.is_finite() {
        return Err(format!("{k}={v}: the value must be finite"));
    }
    Ok(Param {
        name: k.into(),
        value: v.trim().into(),
        number,
    })
}

/// TOML keys and values by section.
pub type Keys = BTreeMap<&'static str, Vec<(&'static str, String)>>;

/// The stack's keys the SIH parameters stand for, by section, and the
/// parameters that had no key (passed to PX4 only).
pub fn sih_keys(params: &[Param], base: &Config) -> (Keys, Vec<String>) {
    let get = |n: &str| params.iter().rev().find(|p| p.name == n).map(|p| p.number);
    let v = &base.vehicle;
    let w2 = v.motor_max_rad_s * v.motor_max_rad_s;
    let mut out = Keys::new();
    let mut put = |section, key, value: String| out.entry(section).or_default().push((key, value));
    if let Some(m) = get("SIH_MASS") {
        put("vehicle", "mass_kg", format!("{m}"));
    }
    let (ixx, iyy, izz) = (get("SIH_IXX"), get("SIH_IYY"), get("SIH_IZZ"));
    if ixx.is_some() || iyy.is_some() || izz.is_some() {
        let i = v.inertia_kg_m2;
        put(
            "vehicle",
            "inertia_kg_m2",
            format!(
                "[{}, {}, {}]",
                ixx.unwrap_or(i[0]),
                iyy.unwrap_or(i[1]),
                izz.unwrap_or(i[2])
            ),
        );
    }
    if let Some(t) = get("SIH_T_MAX") {
        put("vehicle", "thrust_coeff", format!("{:.6e}", t / w2));
    }
    if let Some(q) = get("SIH_Q_MAX") {
        put("vehicle", "torque_coeff", format!("{:.6e}", q / w2));
    }
    if let Some(l) = get("SIH_L_ROLL") {
        // SIH's moment arm; the stack's d is centre to rotor of the X
        put(
            "vehicle",
            "arm_length_m",
            format!("{:.4}", l * std::f64::consts::SQRT_2),
        );
    }
    let (kdv, mass) = (get("SIH_KDV"), get("SIH_MASS"));
    if kdv.is_some() || mass.is_some() {
        let d = kdv.unwrap_or(sih::KDV) / mass.unwrap_or(v.mass_kg);
        put("observer", "drag_per_s", format!("{d:.4}"));
    }
    const TRANSLATED: [&str; 8] = [
        "SIH_MASS",
        "SIH_IXX",
        "SIH_IYY",
        "SIH_IZZ",
        "SIH_T_MAX",
        "SIH_Q_MAX",
        "SIH_L_ROLL",
        "SIH_KDV",
    ];
    let untranslated = params
        .iter()
        .filter(|p| !TRANSLATED.contains(&p.name.as_str()))
        .map(|p| p.name.clone())
        .collect();
    (out, untranslated)
}

/// Writes `dir/vehicle.toml` over `base_file` with the simulator's keys
/// (`keys_of` the base configuration) and the instance name; returns its path and the effective configuration
/// (with `overrides`).
pub fn write_copy(
    dir: &Path,
    base_file: &Path,
    keys_of: impl FnOnce(&Config) -> Result<(Keys, Vec<String>), HarnessError>,
    instance: &str,
    overrides: &[String],
) -> Result<(PathBuf, Config, Vec<String>), HarnessError> {
    let usage = |e: String| HarnessError::Usage(e);
    let base_abs = std::fs::canonicalize(base_file)
        .map_err(|e| usage(format!("--vehicle {}: {e}", base_file.display())))?;
    let base = Config::load(&base_abs).map_err(|e| usage(e.to_string()))?;
    let (keys, untranslated) = keys_of(&base)?;
    let mut text = format!(
        "# real_autopilot: the vehicle of this flight, {} with the simulator's\n\
         # parameters; `quadctl calibrate gyro|accel` writes its keys here.\n\
         base = {:?}\n\n[pipeline]\ninstance = {instance:?}\n",
        base_abs.display(),
        base_abs.display().to_string()
    );
    for (section, kv) in &keys {
        if *section == "pipeline" {
            continue;
        }
        text += &format!("\n[{section}]\n");
        for (k, v) in kv {
            text += &format!("{k} = {v}\n");
        }
    }
    let path = dir.join("vehicle.toml");
    std::fs::write(&path, &text)
        .map_err(|e| HarnessError::Harness(format!("{}: {e}", path.display())))?;
    let config = Config::load(&path)
        .and_then(|c| c.with_overrides(overrides))
        .map_err(|e| usage(format!("the flight's vehicle file: {e}")))?;
    let problems = config.validate();
    if !problems.is_empty() {
        return Err(usage(format!(
            "{}: invalid values:\n  {}",
            path.display(),
            problems.join("\n  ")
        )));
    }
    Ok((path, config, untranslated))
}

/// The stack's RC mapping: sticks in, channels out.
#[derive(Debug, Clone)]
pub struct RcMap {
    roll: RcChannel,
    pitch: RcChannel,
    throttle: RcChannel,
    yaw: RcChannel,
    arm_channel: u8,
    angle_deg_per_us: f64,
    /// 4 b ϖ_max², N: the thrust at full throttle (5.1).
    thrust_max_n: f64,
    weight_n: f64,
}

impl RcMap {
    pub fn new(c: &Config) -> Result<Self, HarnessError> {
        if c.rc.arm_channel == 0 {
            return Err(HarnessError::Usage(
                "rc.arm_channel is 0: the pilot arms the stack with a switch (ch5 in config/px4-sitl.toml)".into(),
            ));
        }
        let v = &c.vehicle;
        Ok(Self {
            roll: c.rc.roll,
            pitch: c.rc.pitch,
            throttle: c.rc.throttle,
            yaw: c.rc.yaw,
            arm_channel: c.rc.arm_channel,
            angle_deg_per_us: c.rc.angle_deg_per_us,
            thrust_max_n: 4.0 * v.thrust_coeff * v.motor_max_rad_s * v.motor_max_rad_s,
            weight_n: v.mass_kg * v.gravity_m_s2,
        })
    }

    pub fn arm_channel(&self) -> u8 {
        self.arm_channel
    }

    /// Full stick on roll and pitch, degrees (the shorter side of either).
    pub fn full_stick_deg(&self) -> f64 {
        let travel = |c: &RcChannel| {
            c.max_us
                .saturating_sub(c.trim_us)
                .min(c.trim_us.saturating_sub(c.min_us))
        };
        f64::from(travel(&self.roll).min(travel(&self.pitch))) * self.angle_deg_per_us
    }

    fn stick_us(&self, c: &RcChannel, deg: f64) -> u16 {
        let d = deg / self.angle_deg_per_us;
        let d = if c.reversed { -d } else { d };
        (f64::from(c.trim_us) + d)
            .round()
            .clamp(f64::from(c.min_us), f64::from(c.max_us)) as u16
    }

    /// Throttle for a thrust of `weight_ratio` × the weight, by (5.1).
    pub fn throttle_us(&self, weight_ratio: f64) -> u16 {
        let c = &self.throttle;
        let s = (weight_ratio.max(0.0) * self.weight_n / self.thrust_max_n)
            .sqrt()
            .clamp(0.0, 1.0);
        let s = if c.reversed { 1.0 - s } else { s };
        (f64::from(c.min_us) + s * f64::from(c.max_us.saturating_sub(c.min_us))).round() as u16
    }

    /// Channels 1–8 of one transmitter frame over `idle` (what the other
    /// channels hold).
    pub fn channels(
        &self,
        idle: [u16; 8],
        roll_deg: f64,
        pitch_deg: f64,
        weight_ratio: f64,
        arm: bool,
    ) -> [u16; 8] {
        let mut ch = idle;
        let mut set = |n: u8, v: u16| {
            if (1..=8).contains(&n) {
                ch[usize::from(n - 1)] = v;
            }
        };
        set(self.roll.channel, self.stick_us(&self.roll, roll_deg));
        set(self.pitch.channel, self.stick_us(&self.pitch, pitch_deg));
        set(self.yaw.channel, self.yaw.trim_us);
        let thr = if weight_ratio <= 0.0 {
            self.throttle.min_us
        } else {
            self.throttle_us(weight_ratio)
        };
        set(self.throttle.channel, thr);
        set(self.arm_channel, if arm { 2000 } else { 1000 });
        ch
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn params_parse_or_say_why() {
        let p = parse_param("SIH_MASS=1.3").unwrap();
        assert_eq!(
            (p.name.as_str(), p.value.as_str(), p.number),
            ("SIH_MASS", "1.3", 1.3)
        );
        assert!(parse_param("SIH_MASS").unwrap_err().contains("NAME=VALUE"));
        assert!(parse_param("sih_mass=1").unwrap_err().contains("A–Z"));
        assert!(parse_param("SIH_MASS=heavy")
            .unwrap_err()
            .contains("not a number"));
        assert!(parse_param("SIH_MASS=inf").unwrap_err().contains("finite"));
    }

    fn px4_sitl() -> Config {
        Config::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/px4-sitl.toml"))
            .unwrap()
    }

    #[test]
    fn sih_parameters_become_the_stacks_keys() {
        let c = px4_sitl();
        let ps: Vec<Param> = [
            "SIH_MASS=1.3",
            "SIH_T_MAX=6.5",
            "SIH_IXX=0.0325",
            "SIH_KDV=1.3",
            "MPC_X=1",
        ]
        .iter()
        .map(|s| parse_param(s).unwrap())
        .collect();
        let (k, untranslated) = sih_keys(&ps, &c);
        let v = &k["vehicle"];
        assert!(v.contains(&("mass_kg", "1.3".into())));
        assert!(
            v.contains(&("inertia_kg_m2", "[0.0325, 0.025, 0.03]".into())),
            "{v:?}"
        );
        let b: f64 = v
            .iter()
            .find(|x| x.0 == "thrust_coeff")
            .unwrap()
            .1
            .parse()
            .unwrap();
        assert!((b * 1095.8f64.powi(2) - 6.5).abs() < 1e-4);
        assert_eq!(k["observer"], vec![("drag_per_s", "1.0000".to_string())]);
        assert_eq!(untranslated, vec!["MPC_X".to_string()]);
    }

    #[test]
    fn the_shipped_vehicle_maps_sticks_and_throttle() {
        let c = px4_sitl();
        let rc = RcMap::new(&c).unwrap();
        assert_eq!(rc.full_stick_deg(), 25.0);
        let idle = [1500, 1500, 1500, 1500, 1500, 1000, 1500, 1500];
        let ch = rc.channels(idle, 15.0, -20.0, 1.0, true);
        assert_eq!((ch[0], ch[1], ch[4], ch[5]), (1800, 1100, 2000, 1000));
        // hover: 9.81 N of 20 N at full throttle → √0.49 of the travel
        assert!((i32::from(ch[2]) - 1700).abs() <= 1, "{ch:?}");
        assert_eq!(rc.channels(idle, 0.0, 0.0, 0.0, false)[2], 1000);
    }
}
