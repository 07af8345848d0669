//! `[sim]`: every parameter of the simulated Pixhawk (plant, motors, sensors,
//! scripted transmitter, virtual pilot, faults) and its range checks.
//!
//! The defaults in `config/default.toml` are documented there and on the
//! fields below; each key is checked by [`SimConfig::validate`], which names
//! the key (`sim.motor.time_constant_s: …`).

use serde::{Deserialize, Serialize};

use super::faults::{Fault, FaultKind};
use flight_core::config::{RcChannel, RcConfig};

/// `[sim]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// Seed of every random stream of the simulator: a run is reproducible.
    pub seed: u64,
    /// RK4 steps per IMU period (physics rate = imu.rate_hz · substeps ≥ 1 kHz).
    pub physics_substeps: u32,
    /// Heading of the vehicle standing on the ground at t = 0.
    pub initial_yaw_deg: f64,
    /// Faults scheduled from the start (more can be injected at run time).
    pub faults: Vec<Fault>,
    pub motor: SimMotorConfig,
    pub aero: AeroConfig,
    pub imu: ImuConfig,
    pub mag: MagConfig,
    pub pilot: PilotConfig,
    pub transmitter: TransmitterConfig,
    pub script: ScriptConfig,
    pub variation: VariationConfig,
}

/// `[sim.variation]`: how the simulated vehicle differs from the `[vehicle]`
/// the pipeline is configured for (`quadctl compare --sweep`); 1, 1, 0 is
/// the configured vehicle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VariationConfig {
    /// True mass = `[vehicle] mass_kg` × this.
    pub mass_scale: f64,
    /// True inertia = `[vehicle] inertia_kg_m2` × this.
    pub inertia_scale: f64,
    /// The IMU board turned against the body by this rotation vector (body
    /// frame), rad: the gyro and accelerometer measure in the turned frame.
    pub imu_misalignment_rad: [f64; 3],
}

/// `[sim.motor]`: the speed dynamics (3.12) as a first-order lag.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimMotorConfig {
    /// Time constant of ϖ toward the commanded speed, s.
    pub time_constant_s: f64,
}

/// `[sim.aero]`: rotor drag and wind.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AeroConfig {
    /// Rotor drag λ: horizontal (body x, y) deceleration per m/s of air-relative
    /// velocity at hover speed, 1/s; it scales with the mean rotor speed.
    pub rotor_drag_per_s: f64,
    /// Mean wind, NED, m/s.
    pub wind_mean_ned_m_s: [f64; 3],
    /// Standard deviation of the first-order Gauss–Markov gust per axis, m/s.
    pub gust_sigma_m_s: f64,
    /// Correlation time of the gusts, s.
    pub gust_time_constant_s: f64,
}

/// `[sim.imu]`: BMI055 gyro and accelerometer (Fig. 5.5) as PX4 reads them.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImuConfig {
    /// Sample rate of gyro and accelerometer (one reading per period).
    pub rate_hz: f64,
    /// PX4's 2nd-order Butterworth low-pass after the ADC (Section 5.2.2: 30 Hz).
    pub filter_cutoff_hz: f64,
    /// Reported die temperature.
    pub temperature_c: f64,
    /// One-sided white-noise density, °/s/√Hz (Fig. 5.5: 0.014).
    pub gyro_noise_density_deg_s_rt_hz: f64,
    /// Constant bias per axis, rad/s.
    pub gyro_bias_rad_s: [f64; 3],
    /// Bias random walk, rad/s per √s.
    pub gyro_bias_walk_rad_s_rt_s: f64,
    /// Sensitivity at the range used (Fig. 5.5: 16.4 LSB/(°/s) at ±2000 °/s).
    pub gyro_lsb_per_deg_s: f64,
    pub gyro_range_deg_s: f64,
    /// One-sided white-noise density, µg/√Hz (Fig. 5.5: 150).
    pub accel_noise_density_ug_rt_hz: f64,
    /// Constant bias per axis, m/s².
    pub accel_bias_m_s2: [f64; 3],
    /// Bias random walk, m/s² per √s.
    pub accel_bias_walk_m_s2_rt_s: f64,
    /// Sensitivity at the range used (Fig. 5.5: 128 LSB/g at ±16 g).
    pub accel_lsb_per_g: f64,
    pub accel_range_g: f64,
    /// Broadband vibration at hover speed (rms per axis over 0…fs/2);
    /// scales with mean ϖ² / ϖ_hover².
    pub vibration_gyro_rad_s: f64,
    pub vibration_accel_m_s2: f64,
    /// Rotor-imbalance acceleration per motor at hover speed (amplitude of a
    /// vector turning in the body x-y plane at the rotor frequency); ∝ ϖ².
    pub imbalance_accel_m_s2: f64,
}

/// `[sim.mag]`: IST8310 with the distortion model (4.11).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MagConfig {
    pub rate_hz: f64,
    /// m_I, NED, gauss (Section 4.3).
    pub field_ned_gauss: [f64; 3],
    /// ε, δ, ϱ of D and b_m in (4.11); default the found values (4.16).
    pub scale: [f64; 3],
    pub misalignment_rad: [f64; 3],
    pub offset_gauss: [f64; 3],
    /// White noise σ per sample, gauss.
    pub noise_gauss: f64,
    /// Output resolution (IST8310: 0.3 µT = 0.003 G per LSB).
    pub lsb_gauss: f64,
    pub range_gauss: f64,
    /// Body-frame field per ampere of total motor current (battery-current
    /// effect of Section 5.3), gauss/A; current ∝ ϖ³ (Fig. 3.2).
    pub current_field_gauss_per_a: [f64; 3],
}

/// `[sim.pilot]`: the virtual pilot holding height with the throttle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PilotConfig {
    /// Master switch; keyframes enable the pilot phase by phase.
    pub enabled: bool,
    pub kp_us_per_m: f64,
    pub kd_us_per_m_s: f64,
    pub ki_us_per_m_s: f64,
    /// Bound of the correction added to the scripted throttle, µs.
    pub correction_limit_us: f64,
    /// Bound of the integral's share of it, µs.
    pub integral_limit_us: f64,
    /// The integral runs only while the height error is below this, m.
    pub integral_band_m: f64,
}

/// `[sim.transmitter]`: what the channels not driven by a stick carry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransmitterConfig {
    /// Channels 1..=count carry values; the rest read 0 (not received).
    pub channel_count: u8,
    /// Value of a received channel with no function.
    pub unused_us: u16,
    /// Arm switch positions (armed above 1500 µs).
    pub arm_on_us: u16,
    pub arm_off_us: u16,
}

/// `[sim.script]`: the flight scenario as stick keyframes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScriptConfig {
    /// End of the scenario; the last keyframe holds until then (and after).
    pub end_s: f64,
    pub keyframes: Vec<Keyframe>,
}

/// One keyframe: from `t_s` the sticks move linearly from the previous
/// keyframe's values to these within `ramp_s` (0: a step) and then hold until
/// the next keyframe. Switches (arm, mode, pilot) change at `t_s`. The span to
/// the next keyframe is the phase named `name`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Keyframe {
    pub t_s: f64,
    pub name: String,
    pub ramp_s: f64,
    pub armed: bool,
    pub mode_us: u16,
    pub roll_us: u16,
    pub pitch_us: u16,
    pub yaw_us: u16,
    /// Scripted throttle; with the pilot on, its correction is added.
    pub throttle_us: u16,
    /// Virtual pilot on in this phase (and `[sim.pilot] enabled`).
    pub pilot: bool,
    /// The pilot's height target above the ground, m (ramped like the
    /// sticks; below 0 presses the vehicle onto the ground when landing).
    pub altitude_m: f64,
}

/// The problems found in `[sim]`, each naming its key.
#[derive(Default)]
struct Problems(Vec<String>);

impl Problems {
    fn range(&mut self, key: &str, x: f64, lo: f64, hi: f64) {
        if !(x.is_finite() && x >= lo && x <= hi) {
            self.0.push(format!(
                "{key}: {x} is outside the allowed range [{lo}, {hi}]"
            ));
        }
    }
}

impl SimConfig {
    /// Every range check of `[sim]`, each naming its key. Needs `[rc]` to
    /// check the script's sticks against Table 5.1.
    pub fn validate(&self, rc: &RcConfig) -> Vec<String> {
        let mut p = Problems::default();
        self.check_plant(&mut p);
        self.check_imu(&mut p);
        self.check_mag(&mut p);
        self.check_pilot(&mut p);
        self.check_transmitter(rc, &mut p);
        for (i, f) in self.faults.iter().enumerate() {
            p.0.extend(
                f.check()
                    .into_iter()
                    .map(|e| format!("sim.faults[{i}].{e}")),
            );
        }
        self.validate_script(rc, &mut p.0);
        p.0
    }

    /// The vehicle variation, the motors and the air.
    fn check_plant(&self, p: &mut Problems) {
        p.range(
            "sim.physics_substeps",
            self.physics_substeps as f64,
            1.0,
            100.0,
        );
        p.range("sim.initial_yaw_deg", self.initial_yaw_deg, -360.0, 360.0);
        let v = &self.variation;
        p.range("sim.variation.mass_scale", v.mass_scale, 0.2, 5.0);
        p.range("sim.variation.inertia_scale", v.inertia_scale, 0.2, 5.0);
        for (i, x) in v.imu_misalignment_rad.iter().enumerate() {
            p.range(
                &format!("sim.variation.imu_misalignment_rad[{i}]"),
                *x,
                -0.5,
                0.5,
            );
        }
        p.range(
            "sim.motor.time_constant_s",
            self.motor.time_constant_s,
            1e-3,
            1.0,
        );
        let a = &self.aero;
        p.range("sim.aero.rotor_drag_per_s", a.rotor_drag_per_s, 0.0, 10.0);
        for (i, w) in a.wind_mean_ned_m_s.iter().enumerate() {
            p.range(&format!("sim.aero.wind_mean_ned_m_s[{i}]"), *w, -50.0, 50.0);
        }
        p.range("sim.aero.gust_sigma_m_s", a.gust_sigma_m_s, 0.0, 30.0);
        p.range(
            "sim.aero.gust_time_constant_s",
            a.gust_time_constant_s,
            0.01,
            1000.0,
        );
    }

    fn check_imu(&self, p: &mut Problems) {
        let m = &self.imu;
        p.range("sim.imu.rate_hz", m.rate_hz, 50.0, 8000.0);
        p.range(
            "sim.imu.filter_cutoff_hz",
            m.filter_cutoff_hz,
            1.0,
            0.45 * m.rate_hz,
        );
        p.range("sim.imu.temperature_c", m.temperature_c, -40.0, 85.0);
        p.range(
            "sim.imu.gyro_noise_density_deg_s_rt_hz",
            m.gyro_noise_density_deg_s_rt_hz,
            0.0,
            1.0,
        );
        for (i, b) in m.gyro_bias_rad_s.iter().enumerate() {
            p.range(&format!("sim.imu.gyro_bias_rad_s[{i}]"), *b, -0.5, 0.5);
        }
        p.range(
            "sim.imu.gyro_bias_walk_rad_s_rt_s",
            m.gyro_bias_walk_rad_s_rt_s,
            0.0,
            0.1,
        );
        p.range(
            "sim.imu.gyro_lsb_per_deg_s",
            m.gyro_lsb_per_deg_s,
            0.1,
            1000.0,
        );
        p.range(
            "sim.imu.gyro_range_deg_s",
            m.gyro_range_deg_s,
            100.0,
            5000.0,
        );
        p.range(
            "sim.imu.accel_noise_density_ug_rt_hz",
            m.accel_noise_density_ug_rt_hz,
            0.0,
            10_000.0,
        );
        for (i, b) in m.accel_bias_m_s2.iter().enumerate() {
            p.range(&format!("sim.imu.accel_bias_m_s2[{i}]"), *b, -3.0, 3.0);
        }
        p.range(
            "sim.imu.accel_bias_walk_m_s2_rt_s",
            m.accel_bias_walk_m_s2_rt_s,
            0.0,
            1.0,
        );
        p.range("sim.imu.accel_lsb_per_g", m.accel_lsb_per_g, 1.0, 100_000.0);
        p.range("sim.imu.accel_range_g", m.accel_range_g, 2.0, 64.0);
        p.range(
            "sim.imu.vibration_gyro_rad_s",
            m.vibration_gyro_rad_s,
            0.0,
            10.0,
        );
        p.range(
            "sim.imu.vibration_accel_m_s2",
            m.vibration_accel_m_s2,
            0.0,
            100.0,
        );
        p.range(
            "sim.imu.imbalance_accel_m_s2",
            m.imbalance_accel_m_s2,
            0.0,
            100.0,
        );
        p.range(
            "sim.physics_rate_hz (imu.rate_hz · physics_substeps)",
            m.rate_hz * self.physics_substeps as f64,
            1000.0,
            1e6,
        );
    }

    fn check_mag(&self, p: &mut Problems) {
        let m = &self.imu;
        let g = &self.mag;
        p.range("sim.mag.rate_hz", g.rate_hz, 1.0, m.rate_hz);
        for (i, x) in g.field_ned_gauss.iter().enumerate() {
            p.range(&format!("sim.mag.field_ned_gauss[{i}]"), *x, -2.0, 2.0);
        }
        for (i, x) in g.scale.iter().enumerate() {
            p.range(&format!("sim.mag.scale[{i}]"), *x, 0.05, 20.0);
        }
        for (i, x) in g.misalignment_rad.iter().enumerate() {
            p.range(&format!("sim.mag.misalignment_rad[{i}]"), *x, -0.5, 0.5);
        }
        for (i, x) in g.offset_gauss.iter().enumerate() {
            p.range(&format!("sim.mag.offset_gauss[{i}]"), *x, -10.0, 10.0);
        }
        p.range("sim.mag.noise_gauss", g.noise_gauss, 0.0, 1.0);
        p.range("sim.mag.lsb_gauss", g.lsb_gauss, 0.0, 0.1);
        p.range("sim.mag.range_gauss", g.range_gauss, 0.5, 100.0);
        for (i, x) in g.current_field_gauss_per_a.iter().enumerate() {
            p.range(
                &format!("sim.mag.current_field_gauss_per_a[{i}]"),
                *x,
                -0.1,
                0.1,
            );
        }
    }

    fn check_pilot(&self, p: &mut Problems) {
        let pi = &self.pilot;
        p.range("sim.pilot.kp_us_per_m", pi.kp_us_per_m, 0.0, 10_000.0);
        p.range("sim.pilot.kd_us_per_m_s", pi.kd_us_per_m_s, 0.0, 10_000.0);
        p.range("sim.pilot.ki_us_per_m_s", pi.ki_us_per_m_s, 0.0, 10_000.0);
        p.range(
            "sim.pilot.correction_limit_us",
            pi.correction_limit_us,
            0.0,
            1000.0,
        );
        p.range(
            "sim.pilot.integral_limit_us",
            pi.integral_limit_us,
            0.0,
            pi.correction_limit_us,
        );
        p.range("sim.pilot.integral_band_m", pi.integral_band_m, 0.0, 100.0);
    }

    /// The channels must cover `[rc]`; the arm switch must cross mid-stick.
    fn check_transmitter(&self, rc: &RcConfig, p: &mut Problems) {
        let t = &self.transmitter;
        let max_ch = [
            rc.roll.channel,
            rc.pitch.channel,
            rc.throttle.channel,
            rc.yaw.channel,
            rc.arm_channel,
            rc.mode_channel,
        ]
        .into_iter()
        .max()
        .unwrap_or(0);
        if t.channel_count < max_ch || t.channel_count > 18 {
            p.0.push(format!(
                "sim.transmitter.channel_count: {} must cover every [rc] channel (≥ {max_ch}) and be ≤ 18",
                t.channel_count
            ));
        }
        for (key, us) in [
            ("sim.transmitter.unused_us", t.unused_us),
            ("sim.transmitter.arm_on_us", t.arm_on_us),
            ("sim.transmitter.arm_off_us", t.arm_off_us),
        ] {
            if !(800..=2200).contains(&us) {
                p.0.push(format!("{key}: {us} must be within 800–2200 µs"));
            }
        }
        if t.arm_on_us <= 1500 || t.arm_off_us >= 1500 {
            p.0.push(
                "sim.transmitter: arm_on_us must be above 1500 µs and arm_off_us below".into(),
            );
        }
    }

    fn validate_script(&self, rc: &RcConfig, p: &mut Vec<String>) {
        let s = &self.script;
        let k = &s.keyframes;
        if k.is_empty() {
            p.push("sim.script.keyframes: needs at least one keyframe".into());
            return;
        }
        if k[0].t_s != 0.0 {
            p.push("sim.script.keyframes[0].t_s: the first keyframe must be at 0 s".into());
        }
        let last_t = k[k.len() - 1].t_s;
        if !(s.end_s.is_finite() && s.end_s > last_t && s.end_s <= 86_400.0) {
            p.push(format!(
                "sim.script.end_s: {} must be after the last keyframe ({last_t} s) and ≤ 1 day",
                s.end_s
            ));
        }
        let stick = |p: &mut Vec<String>, key: String, us: u16, ch: &RcChannel| {
            if us < ch.min_us || us > ch.max_us {
                p.push(format!(
                    "{key}: {us} µs is outside the channel's range {}–{} µs ([rc], Table 5.1)",
                    ch.min_us, ch.max_us
                ));
            }
        };
        for (i, f) in k.iter().enumerate() {
            let key = |n: &str| format!("sim.script.keyframes[{i}].{n}");
            let next_t = k.get(i + 1).map_or(s.end_s, |n| n.t_s);
            if !f.t_s.is_finite() || (i > 0 && f.t_s <= k[i - 1].t_s) {
                p.push(format!("{}: times must increase strictly", key("t_s")));
            }
            if !(f.ramp_s.is_finite() && f.ramp_s >= 0.0 && f.ramp_s <= next_t - f.t_s) {
                p.push(format!(
                    "{}: {} must be ≥ 0 and fit before the next keyframe",
                    key("ramp_s"),
                    f.ramp_s
                ));
            }
            if f.name.trim().is_empty() || k[..i].iter().any(|o| o.name == f.name) {
                p.push(format!(
                    "{}: names must be non-empty and unique",
                    key("name")
                ));
            }
            stick(p, key("roll_us"), f.roll_us, &rc.roll);
            stick(p, key("pitch_us"), f.pitch_us, &rc.pitch);
            stick(p, key("yaw_us"), f.yaw_us, &rc.yaw);
            stick(p, key("throttle_us"), f.throttle_us, &rc.throttle);
            if !(800..=2200).contains(&f.mode_us) {
                p.push(format!("{}: must be within 800–2200 µs", key("mode_us")));
            }
            if !(f.altitude_m.is_finite() && (-1.0..=100.0).contains(&f.altitude_m)) {
                p.push(format!("{}: must be within −1 … 100 m", key("altitude_m")));
            }
        }
    }
}

impl Fault {
    /// Problems of one fault, each starting with its key (`start_s: …`).
    pub fn check(&self) -> Vec<String> {
        let mut p = Vec::new();
        if !(self.start_s.is_finite() && self.start_s >= 0.0) {
            p.push(format!("start_s: {} must be finite and ≥ 0", self.start_s));
        }
        // +inf means "until cleared"
        if self.duration_s.is_nan() || self.duration_s <= 0.0 {
            p.push(format!(
                "duration_s: {} must be > 0 (inf: until cleared)",
                self.duration_s
            ));
        }
        let finite3 = |v: &[f64; 3]| v.iter().all(|x| x.is_finite());
        match self.effect {
            FaultKind::Dropout { .. } | FaultKind::Frozen { .. } | FaultKind::Nan { .. } => {}
            FaultKind::Spikes {
                magnitude,
                probability,
                ..
            } => {
                if !magnitude.is_finite() {
                    p.push(format!("effect.magnitude: {magnitude} must be finite"));
                }
                if !(0.0..=1.0).contains(&probability) {
                    p.push(format!(
                        "effect.probability: {probability} must be in [0, 1]"
                    ));
                }
            }
            FaultKind::GyroBiasJump { delta_rad_s } => {
                if !finite3(&delta_rad_s) {
                    p.push("effect.delta_rad_s: must be finite".into());
                }
            }
            FaultKind::MagDisturbance { field_gauss } => {
                if !finite3(&field_gauss) {
                    p.push("effect.field_gauss: must be finite".into());
                }
            }
            FaultKind::MotorFailure { motor, fraction } => {
                if !(1..=4).contains(&motor) {
                    p.push(format!("effect.motor: {motor} must be 1–4"));
                }
                if !(0.0..=1.0).contains(&fraction) {
                    p.push(format!("effect.fraction: {fraction} must be in [0, 1]"));
                }
            }
        }
        p
    }
}
