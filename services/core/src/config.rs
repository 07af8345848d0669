//! The parameters of the math, as plain structs: Table 3.3 (`vehicle`), the
//! observer's gains (4.18) and robustness extensions, the calibration of
//! Section 4.2, the RC map of Table 5.1, the three control laws of Chapter 6,
//! the mixer and the PWM map (5.5).
//!
//! Field names are the keys of the TOML sections of the same name; with the
//! `serde` feature the structs (de)serialize strictly (unknown keys refused).
//! Ranges are checked where the file is read (the `services` configuration),
//! and again by each constructor that needs them ([`crate::model::Vehicle`],
//! [`crate::estimation::Observer`], …).

#[cfg(feature = "serde")]
use serde::{Deserialize, Serialize};

/// `[vehicle]`: Table 3.3 and the motor limits of Fig. 3.2.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(Serialize, Deserialize),
    serde(deny_unknown_fields)
)]
pub struct VehicleConfig {
    pub mass_kg: f64,
    pub gravity_m_s2: f64,
    /// diag(I_φ, I_θ, I_ψ), (3.20).
    pub inertia_kg_m2: [f64; 3],
    /// b of (3.16), N·s²/rad².
    pub thrust_coeff: f64,
    /// κ of (3.17), N·m·s²/rad².
    pub torque_coeff: f64,
    /// d of Section 3.2.4: rotor to centre of mass, m.
    pub arm_length_m: f64,
    /// ϖ_max: 10464 rpm at 100 % throttle (Fig. 3.2).
    pub motor_max_rad_s: f64,
    /// Lowest speed of an armed motor (ESC idle).
    pub motor_idle_rad_s: f64,
}

/// `[observer]`: the nonlinear observer (4.3)–(4.8) with the gains (4.18).
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(Serialize, Deserialize),
    serde(deny_unknown_fields)
)]
pub struct ObserverConfig {
    pub k1: f64,
    pub k2: f64,
    pub k3: f64,
    pub k4: f64,
    pub kb: f64,
    /// Δ of sat_Δ (4.4), rad/s.
    pub delta: f64,
    /// m_I of Section 4.3 (NED, any unit: only its direction is used).
    pub mag_ref: [f64; 3],
    /// Initial b̂(0), rad/s.
    pub initial_bias_rad_s: [f64; 3],
    /// Low-pass prefilter cutoffs of Section 4.3.
    pub accel_cutoff_hz: f64,
    pub mag_cutoff_hz: f64,
    /// A magnetometer sample is reused (not fresh) for at most this long, s.
    pub mag_max_age_s: f64,
    /// Robustness extensions beyond the thesis, each off at 0
    /// (`estimation::estimator::Robustness` documents them).
    pub accel_reject_m_s2: f64,
    pub bias_accel_reject_m_s2: f64,
    pub mag_norm_reject: f64,
    pub mag_dip_reject_rad: f64,
    pub rest_bias_gain: f64,
    pub rest_gyro_rad_s: f64,
    pub rest_accel_m_s2: f64,
    pub rest_time_s: f64,
    pub prefilter_in_gyro_frame: bool,
    pub drag_per_s: f64,
    pub drag_observer_rad_s: f64,
    pub mag_yaw_only: bool,
    pub mag_new_field_s: f64,
    pub mag_new_field_min_rate_rad_s: f64,
    pub mag_max_reject_s: f64,
    pub output_lead_s: f64,
    /// Velocity aiding (`estimation::aiding`): 0 = off.
    pub velocity_observer_rad_s: f64,
    pub velocity_max_age_s: f64,
    pub velocity_max_jump_m_s: f64,
    pub velocity_recover_s: f64,
}

/// `[calibration]`: Section 4.2, applied by ingest.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(Serialize, Deserialize),
    serde(deny_unknown_fields)
)]
pub struct CalibrationConfig {
    /// b̂_g removed from every gyro sample (0 when the observer's b̂ is trusted).
    pub gyro_bias_rad_s: [f64; 3],
    /// b̂_a removed from every accelerometer sample.
    pub accel_bias_m_s2: [f64; 3],
    /// ε, δ, ϱ of D and b_m in (4.11), values (4.16); corrected with (4.17).
    pub mag_scale: [f64; 3],
    pub mag_misalignment_rad: [f64; 3],
    pub mag_offset: [f64; 3],
    /// The autopilot applies its own compass calibration before it sends
    /// the field (PX4's CAL_MAG*, ArduPilot's COMPASS_OFS/DIA/ODI): (4.16)
    /// is then the identity here, and nothing asks for `quadctl calibrate
    /// mag`.
    pub mag_by_autopilot: bool,
}

impl CalibrationConfig {
    /// Nothing calibrated: zero biases, unit scale, no misalignment, no
    /// offset (a vehicle file before `quadctl calibrate`).
    pub fn is_identity(&self) -> bool {
        self.gyro_bias_rad_s == [0.0; 3]
            && self.accel_bias_m_s2 == [0.0; 3]
            && self.mag_scale == [1.0; 3]
            && self.mag_misalignment_rad == [0.0; 3]
            && self.mag_offset == [0.0; 3]
    }
}

/// One stick channel of Table 5.1.
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(Serialize, Deserialize),
    serde(deny_unknown_fields)
)]
pub struct RcChannel {
    /// 1-based channel number.
    pub channel: u8,
    pub min_us: u16,
    pub trim_us: u16,
    pub max_us: u16,
    /// Mirror the stick (for transmitters wired the other way).
    pub reversed: bool,
}

/// `[rc]`: Section 5.1.2.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(Serialize, Deserialize),
    serde(deny_unknown_fields)
)]
pub struct RcConfig {
    pub roll: RcChannel,
    pub pitch: RcChannel,
    pub throttle: RcChannel,
    pub yaw: RcChannel,
    /// Degrees of roll/pitch per µs from trim: 1/S_f with S_f = 20 (5.2)/(5.3).
    pub angle_deg_per_us: f64,
    /// Yaw rate at full stick for the integration (5.4), deg/s.
    pub yaw_rate_max_deg_s: f64,
    /// Sticks within this many µs of trim count as centred.
    pub deadband_us: u16,
    /// Channel of the arm switch (0: arming gesture only).
    pub arm_channel: u8,
    /// Channel of the mode switch (0: none).
    pub mode_channel: u8,
    /// Seconds the arming / disarming gesture must be held.
    pub gesture_hold_s: f64,
    /// No RC frame for this long: RC lost.
    pub timeout_ms: u32,
    /// RC lost in flight: the thrust ramps from its last value to zero over
    /// this time (attitude levelled, heading held), then the motors disarm.
    pub loss_ramp_s: f64,
}

/// Which control law of Chapter 6 flies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(
    feature = "serde",
    derive(Serialize, Deserialize),
    serde(rename_all = "lowercase")
)]
pub enum ControllerKind {
    /// (6.10)
    Pd,
    /// (6.13)
    Pid,
    /// (6.19)/(6.20)
    Nested,
}

/// `[controller]`: the three laws and what they share.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(Serialize, Deserialize),
    serde(deny_unknown_fields)
)]
pub struct ControllerConfig {
    pub kind: ControllerKind,
    /// Integrators run only above this thrust, as a fraction of m·g (a
    /// vehicle on the ground would wind up).
    pub airborne_thrust_ratio: f64,
    /// Largest torque command per axis, N·m.
    pub torque_limit_nm: [f64; 3],
    pub pd: PdConfig,
    pub pid: PidConfig,
    pub nested: NestedConfig,
}

/// (6.11)
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(Serialize, Deserialize),
    serde(deny_unknown_fields)
)]
pub struct PdConfig {
    pub alpha: f64,
    pub gamma1: [f64; 3],
}

/// (6.14) plus anti-windup limits.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(Serialize, Deserialize),
    serde(deny_unknown_fields)
)]
pub struct PidConfig {
    pub alpha: f64,
    pub gamma1: [f64; 3],
    pub k1: f64,
    pub k2: f64,
    /// Largest torque each integral term may contribute, N·m.
    pub integral_limit_nm: f64,
}

/// (6.21) plus the derivative filter and anti-windup limit.
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(Serialize, Deserialize),
    serde(deny_unknown_fields)
)]
pub struct NestedConfig {
    pub k: f64,
    pub gamma: f64,
    pub kp: f64,
    pub kd: f64,
    /// First-order low-pass on the derivative term of (6.20).
    pub derivative_cutoff_hz: f64,
    /// Largest rate the integral of (6.19) may command, rad/s.
    pub integral_limit_rad_s: f64,
    /// Largest rate the outer loop may command, rad/s.
    pub rate_limit_rad_s: f64,
    /// K and Γ of (6.19) on the yaw axis, as a fraction of `k`/`gamma`
    /// (the gains are diagonal matrices; 1: the thesis's equal gains).
    pub yaw_scale: f64,
}

/// `[mixer]`: inverse of (3.4)–(3.7).
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(Serialize, Deserialize),
    serde(deny_unknown_fields)
)]
pub struct MixerConfig {
    /// Keep roll/pitch torque when the motors saturate by moving the
    /// collective (PX4's "airmode" for roll/pitch); yaw is given up first.
    pub prioritize_attitude: bool,
}

/// `[pwm]`: (5.5).
#[derive(Debug, Clone, PartialEq)]
#[cfg_attr(
    feature = "serde",
    derive(Serialize, Deserialize),
    serde(deny_unknown_fields)
)]
pub struct PwmConfig {
    /// P_𝒯,min and P_𝒯,max: the ESC range calibrated from the throttle channel.
    pub min_us: u16,
    pub max_us: u16,
    /// Sent while disarmed (motors stopped).
    pub disarmed_us: u16,
    /// The ESC and propeller's thrust curve over the pulse fraction s:
    /// T/T_max = (1 − e)·s + e·s² (ArduPilot's MOT_THST_EXPO, PX4's
    /// THR_MDL_FAC). 1 (the default) is the thesis's (5.5): the speed
    /// linear in the pulse, so T = b ϖ² is quadratic in it.
    #[cfg_attr(feature = "serde", serde(default = "thrust_expo_thesis"))]
    pub thrust_expo: f64,
}

/// (5.5)'s thrust curve: T ∝ s².
pub const fn thrust_expo_thesis() -> f64 {
    1.0
}
