//! Sensor and motor faults: what can go wrong on the vehicle side of the
//! link (link-level faults are the sim process's). A [`Fault`] has a start
//! time and a duration (`inf`: until cleared); [`FaultSet`] holds the
//! scheduled ones and folds the active ones into one [`FaultEffects`] per
//! step without allocating.

use serde::{Deserialize, Serialize};

use flight_core::math::Vec3;

/// Which sensor a fault hits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SensorKind {
    Gyro,
    Accel,
    Mag,
    /// The autopilot's velocity estimate (LOCAL_POSITION_NED): a dropout is
    /// a stream that stops, spikes are jumps.
    Velocity,
}

impl SensorKind {
    /// Position in the per-sensor arrays: gyro 0, accel 1, mag 2, velocity 3.
    pub fn index(self) -> usize {
        match self {
            SensorKind::Gyro => 0,
            SensorKind::Accel => 1,
            SensorKind::Mag => 2,
            SensorKind::Velocity => 3,
        }
    }
}

/// What a fault does.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum FaultKind {
    /// No new samples: the reading marks the sensor not fresh and repeats the
    /// last delivered value.
    Dropout { sensor: SensorKind },
    /// Stuck: the value delivered when the fault began, still marked fresh.
    Frozen { sensor: SensorKind },
    /// Every axis NaN, marked fresh.
    Nan { sensor: SensorKind },
    /// With `probability` per sample, ±`magnitude` (sensor units) added to a
    /// random axis.
    Spikes {
        sensor: SensorKind,
        magnitude: f64,
        probability: f64,
    },
    /// A step in the gyro bias (before the low-pass, like a real shift).
    GyroBiasJump { delta_rad_s: [f64; 3] },
    /// An extra body-frame field added to the magnetometer, gauss.
    MagDisturbance { field_gauss: [f64; 3] },
    /// Motor `motor` (1–4) reaches only `fraction` of its commanded speed
    /// (0: stopped).
    MotorFailure { motor: u8, fraction: f64 },
}

/// A fault with its time window `[start_s, start_s + duration_s)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fault {
    pub start_s: f64,
    /// `inf` (TOML `inf`, `f64::INFINITY`): until cleared.
    pub duration_s: f64,
    pub effect: FaultKind,
}

impl Fault {
    /// Within the window; times within 1 ns of an edge count as on it (sample
    /// times are k/f_s, which binary floating point rounds).
    pub fn is_active(&self, t_s: f64) -> bool {
        const EPS_S: f64 = 1e-9;
        t_s >= self.start_s - EPS_S && t_s - self.start_s < self.duration_s - EPS_S
    }
}

/// Everything the active faults do at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FaultEffects {
    /// Indexed by [`SensorKind`]: gyro, accel, mag, velocity.
    pub dropout: [bool; 4],
    pub frozen: [bool; 4],
    pub nan: [bool; 4],
    /// (magnitude, probability) of the spikes, if any.
    pub spikes: [Option<(f64, f64)>; 4],
    pub gyro_bias_delta_rad_s: Vec3,
    pub mag_extra_gauss: Vec3,
    pub motor_fraction: [f64; 4],
}

impl Default for FaultEffects {
    fn default() -> Self {
        Self {
            dropout: [false; 4],
            frozen: [false; 4],
            nan: [false; 4],
            spikes: [None; 4],
            gyro_bias_delta_rad_s: Vec3::zeros(),
            mag_extra_gauss: Vec3::zeros(),
            motor_fraction: [1.0; 4],
        }
    }
}

impl FaultEffects {
    pub fn dropout(&self, s: SensorKind) -> bool {
        self.dropout[s.index()]
    }
    pub fn frozen(&self, s: SensorKind) -> bool {
        self.frozen[s.index()]
    }
    pub fn nan(&self, s: SensorKind) -> bool {
        self.nan[s.index()]
    }
    pub fn spikes(&self, s: SensorKind) -> Option<(f64, f64)> {
        self.spikes[s.index()]
    }
}

/// The scheduled faults.
#[derive(Debug, Clone, Default)]
pub struct FaultSet {
    faults: Vec<Fault>,
}

impl FaultSet {
    pub fn new(initial: &[Fault]) -> Self {
        let mut faults = Vec::with_capacity(initial.len() + 16);
        faults.extend_from_slice(initial);
        Self { faults }
    }

    pub fn push(&mut self, f: Fault) {
        self.faults.push(f);
    }

    pub fn clear(&mut self) {
        self.faults.clear();
    }

    pub fn all(&self) -> &[Fault] {
        &self.faults
    }

    /// Folds the faults active at `t_s` (several of a kind add up, motor
    /// fractions multiply).
    pub fn effects_at(&self, t_s: f64) -> FaultEffects {
        let mut e = FaultEffects::default();
        for f in self.faults.iter().filter(|f| f.is_active(t_s)) {
            match f.effect {
                FaultKind::Dropout { sensor } => e.dropout[sensor.index()] = true,
                FaultKind::Frozen { sensor } => e.frozen[sensor.index()] = true,
                FaultKind::Nan { sensor } => e.nan[sensor.index()] = true,
                FaultKind::Spikes {
                    sensor,
                    magnitude,
                    probability,
                } => e.spikes[sensor.index()] = Some((magnitude, probability)),
                FaultKind::GyroBiasJump { delta_rad_s } => {
                    e.gyro_bias_delta_rad_s += Vec3::from(delta_rad_s)
                }
                FaultKind::MagDisturbance { field_gauss } => {
                    e.mag_extra_gauss += Vec3::from(field_gauss)
                }
                FaultKind::MotorFailure { motor, fraction } => {
                    if let Some(m) = e.motor_fraction.get_mut(usize::from(motor).wrapping_sub(1)) {
                        *m *= fraction;
                    }
                }
            }
        }
        e
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_and_folding() {
        let set = FaultSet::new(&[
            Fault {
                start_s: 1.0,
                duration_s: 0.5,
                effect: FaultKind::Dropout {
                    sensor: SensorKind::Mag,
                },
            },
            Fault {
                start_s: 2.0,
                duration_s: f64::INFINITY,
                effect: FaultKind::MotorFailure {
                    motor: 3,
                    fraction: 0.5,
                },
            },
            Fault {
                start_s: 2.0,
                duration_s: 1.0,
                effect: FaultKind::MotorFailure {
                    motor: 3,
                    fraction: 0.5,
                },
            },
        ]);
        assert!(!set.effects_at(0.99).dropout(SensorKind::Mag));
        assert!(set.effects_at(1.0).dropout(SensorKind::Mag));
        assert!(!set.effects_at(1.5).dropout(SensorKind::Mag));
        assert!(!set.effects_at(1.2).dropout(SensorKind::Gyro));
        assert_eq!(set.effects_at(2.5).motor_fraction, [1.0, 1.0, 0.25, 1.0]);
        assert_eq!(set.effects_at(1e6).motor_fraction, [1.0, 1.0, 0.5, 1.0]);
    }

    #[test]
    fn toml_form_is_strict() {
        #[derive(Deserialize)]
        struct W {
            f: Vec<Fault>,
        }
        let w: W = toml::from_str(
            "f = [{ start_s = 1.0, duration_s = inf, effect = { kind = \"gyro_bias_jump\", delta_rad_s = [0.01, 0.0, 0.0] } }]",
        )
        .unwrap();
        assert_eq!(w.f[0].duration_s, f64::INFINITY);
        assert!(toml::from_str::<W>(
            "f = [{ start_s = 1.0, duration_s = 1.0, effect = { kind = \"dropout\", sensor = \"gyro\", extra = 1 } }]",
        )
        .is_err());
        assert!(toml::from_str::<W>(
            "f = [{ start_s = 1.0, duration_s = 1.0, effect = { kind = \"melt\" } }]",
        )
        .is_err());
    }
}
