//! ArduPilot Copter SITL (../shared/ardupilot-sitl, README there): the x
//! model (or a JSON airframe, `--model FILE.json`), its ports, the
//! stack's serial line (SERIAL2's TCP server bridged to a pty), the motor
//! passthrough RCIN9..12 → SERVO1..4, and ArduPilot's own STABILIZE (the
//! baseline) on the same transmitter.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use flight_link::messages::{self, MavMessage};
use flight_settings::config::Config;

use super::{
    run_start, run_stop, stop_guard, Airframe, AutopilotUnderTest, Instance, Ports, StickFrame,
    TruthSource,
};
use crate::bridge::SerialBridge;
use crate::error::HarnessError;
use crate::vehicle::{Keys, Param};

/// The x model's physics (../shared/ardupilot-sitl/README.md, "The x
/// model's physics"; ArduPilot's SIM_Frame defaults).
pub mod x_model {
    pub const MASS: f64 = 3.0;
    /// Centre to rotor, m (`diagonal_size`).
    pub const ARM_M: f64 = 0.35;
    /// The thrust at hover as a fraction of the maximum (`hoverThrOut`).
    pub const HOVER: f64 = 0.39;
}

/// SIM_STATE (common 108): the true attitude, altitude and velocity.
const SIM_STATE_ID: u32 = 108;
/// ArduPilot Copter's STABILIZE.
pub const STABILIZE: u32 = 0;
/// Channel 5 (FLTMODE_CH) at 1800 µs: FLTMODE6, STABILIZE in copter.parm.
const MODE_CH5_US: u16 = 1800;

pub struct ArdupilotSitl {
    pub dir: PathBuf,
    /// A JSON airframe (`--model x:FILE.json`), copied into each work folder.
    pub model: Option<PathBuf>,
}

/// The JSON airframe's figures the stack's vehicle file needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelFigures {
    pub mass_kg: f64,
    pub arm_m: f64,
    pub hover: f64,
    pub inertia_kg_m2: [f64; 3],
}

impl ModelFigures {
    /// SIM_Frame's defaults where the file leaves a figure out; its
    /// inertia estimate (half the mass on a ring of half the diagonal:
    /// the x model's 0.0230 / 0.0459 kg·m²) where it gives none.
    pub fn from_json(text: &str) -> Result<Self, String> {
        let v: serde_json::Value =
            serde_json::from_str(text).map_err(|e| format!("not JSON: {e}"))?;
        let num = |k: &str, d: f64| -> Result<f64, String> {
            match v.get(k) {
                None => Ok(d),
                Some(x) => x
                    .as_f64()
                    .filter(|x| x.is_finite() && *x > 0.0)
                    .ok_or_else(|| format!("{k}: expected a positive number, got {x}")),
            }
        };
        let mass_kg = num("mass", x_model::MASS)?;
        let arm_m = num("diagonal_size", x_model::ARM_M)?;
        let hover = num("hoverThrOut", x_model::HOVER)?;
        let r = arm_m / 2.0;
        let izz = 0.5 * mass_kg * r * r;
        let inertia_kg_m2 = match v.get("moment_inertia") {
            None => [izz / 2.0, izz / 2.0, izz],
            Some(x) => {
                let a: Vec<f64> = x
                    .as_array()
                    .map(|a| a.iter().filter_map(|e| e.as_f64()).collect())
                    .unwrap_or_default();
                if a.len() != 3 || a.iter().any(|e| !(e.is_finite() && *e > 0.0)) {
                    return Err(format!(
                        "moment_inertia: expected [Ixx, Iyy, Izz] > 0, got {x}"
                    ));
                }
                [a[0], a[1], a[2]]
            }
        };
        Ok(Self {
            mass_kg,
            arm_m,
            hover,
            inertia_kg_m2,
        })
    }

    fn x() -> Self {
        Self::from_json("{}").unwrap_or(Self {
            mass_kg: x_model::MASS,
            arm_m: x_model::ARM_M,
            hover: x_model::HOVER,
            inertia_kg_m2: [0.023, 0.023, 0.0459],
        })
    }
}

impl ArdupilotSitl {
    fn script(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    pub fn figures(&self) -> Result<ModelFigures, HarnessError> {
        let Some(m) = &self.model else {
            return Ok(ModelFigures::x());
        };
        let text = std::fs::read_to_string(m)
            .map_err(|e| HarnessError::Usage(format!("--model {}: {e}", m.display())))?;
        ModelFigures::from_json(&text)
            .map_err(|e| HarnessError::Usage(format!("--model {}: {e}", m.display())))
    }
}

/// ArduPilot's STABILIZE throttle (Mode::get_pilot_desired_throttle):
/// the stick s ∈ [0, 1] gives s(1 − x) + x s³ with x = −(hover − ½)/0.375,
/// mid stick → hover. Inverted by bisection: the stick for a thrust `u`.
pub fn stabilize_throttle_stick(u: f64, hover: f64) -> f64 {
    let x = (-(hover - 0.5) / 0.375).clamp(-0.5, 1.0);
    let f = |s: f64| s * (1.0 - x) + x * s * s * s;
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    let u = u.clamp(0.0, f(1.0));
    for _ in 0..40 {
        let mid = 0.5 * (lo + hi);
        if f(mid) < u {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// Roll or pitch in degrees as ArduPilot reads its stick: RCn_DZ = 20
/// around a 1500 µs trim, full stick = ANGLE_MAX at 1000 / 2000 µs.
fn angle_stick_us(deg: f64, full_stick_deg: f64) -> u16 {
    let s = (deg / full_stick_deg).clamp(-1.0, 1.0);
    let us = if s > 0.0 {
        1520.0 + s * 480.0
    } else if s < 0.0 {
        1480.0 + s * 480.0
    } else {
        1500.0
    };
    us.round() as u16
}

impl AutopilotUnderTest for ArdupilotSitl {
    fn name(&self) -> &'static str {
        "ardupilot"
    }

    fn display_name(&self) -> &'static str {
        "ArduPilot"
    }

    fn issue(&self) -> u32 {
        29
    }

    fn default_vehicle(&self) -> &'static str {
        "config/ardupilot-sitl.toml"
    }

    fn baseline_mode_name(&self) -> &'static str {
        "STABILIZE"
    }

    fn ports(&self) -> Ports {
        let a = |p: u16| SocketAddr::from(([127, 0, 0, 1], p));
        Ports {
            // SERIAL1: udpclient to 14550, from an ephemeral port
            gcs_bind: a(14550),
            gcs_peer: None,
            truth: TruthSource::SimStateOnGcs,
            transmitter: Some(a(5501)),
        }
    }

    fn stream_requests(&self) -> Vec<MavMessage> {
        vec![
            messages::set_message_interval(SIM_STATE_ID, 50.0, 1, 1),
            messages::set_message_interval(messages::ids::LOCAL_POSITION_NED, 1.0, 1, 1),
        ]
    }

    fn wait_for_position(&self) -> bool {
        // EKF3 sends LOCAL_POSITION_NED once it has an origin and a
        // position, ~40 s after boot here; before, the stack flies on the
        // drag model alone
        true
    }

    fn boot(
        &self,
        workdir: &Path,
        params: &[Param],
        companion: bool,
    ) -> Result<Instance, HarnessError> {
        std::fs::create_dir_all(workdir)
            .map_err(|e| HarnessError::Harness(format!("{}: {e}", workdir.display())))?;
        let model = match &self.model {
            None => "x".to_string(),
            Some(m) => {
                // SITL loads the file relative to its work folder
                std::fs::copy(m, workdir.join("airframe.json"))
                    .map_err(|e| HarnessError::Usage(format!("--model {}: {e}", m.display())))?;
                "x:airframe.json".to_string()
            }
        };
        let defaults = format!(
            "{},{}",
            self.script("copter.parm").display(),
            self.script("copter-X.parm").display()
        );
        let (stop, wd) = (self.script("stop"), workdir.to_path_buf());
        let mut instance = stop_guard(move || run_stop(&stop, &wd));
        run_start(
            &self.script("start"),
            workdir,
            params,
            &[("AP_MODEL", model), ("AP_DEFAULTS", defaults)],
            "ap.log",
            "ArduPilot",
        )?;
        if companion {
            let bridge = SerialBridge::open(SocketAddr::from(([127, 0, 0, 1], 5763)))?;
            let url = format!("serial:{}:921600", bridge.pty_path.display());
            // The bridge closes before the SITL stops.
            let mut inner = instance;
            instance = stop_guard(move || {
                drop(bridge);
                inner.stop();
            });
            instance.companion_url = Some(url);
        }
        Ok(instance)
    }

    fn stack_params(&self) -> Vec<Param> {
        let mut p = vec![Param::new("SERIAL2_PROTOCOL", 2.0)];
        // RCIN9..12 (functions 59..62) on the x model's motors 1..4; the
        // stack's RC_CHANNELS_OVERRIDE sets channels 9..12
        for i in 1..=4 {
            p.push(Param::new(
                &format!("SERVO{i}_FUNCTION"),
                58.0 + f64::from(i),
            ));
        }
        // Motor1..4 on outputs the simulator ignores: ArduPilot refuses to
        // arm without them ("no SERVOx_FUNCTION set to Motor1")
        for i in 5..=8 {
            p.push(Param::new(
                &format!("SERVO{i}_FUNCTION"),
                28.0 + f64::from(i),
            ));
        }
        p
    }

    fn vehicle_keys(
        &self,
        params: &[Param],
        base: &Config,
    ) -> Result<(Keys, Vec<String>), HarnessError> {
        let untranslated = params.iter().map(|p| p.name.clone()).collect();
        let mut out = Keys::new();
        if self.model.is_some() {
            let f = self.figures()?;
            let v = &base.vehicle;
            let thrust_max = f.mass_kg * v.gravity_m_s2 / (4.0 * f.hover);
            let w2 = v.motor_max_rad_s * v.motor_max_rad_s;
            let i = f.inertia_kg_m2;
            out.insert(
                "vehicle",
                vec![
                    ("mass_kg", format!("{}", f.mass_kg)),
                    ("inertia_kg_m2", format!("[{}, {}, {}]", i[0], i[1], i[2])),
                    ("arm_length_m", format!("{}", f.arm_m)),
                    ("thrust_coeff", format!("{:.6e}", thrust_max / w2)),
                    (
                        "torque_coeff",
                        format!("{:.6e}", v.torque_coeff / v.thrust_coeff * thrust_max / w2),
                    ),
                ],
            );
        }
        Ok((out, untranslated))
    }

    fn idle_channels(&self) -> [u16; 8] {
        // SITL's receiver without a pilot: ch5 1800 = STABILIZE
        [1500, 1500, 1000, 1500, MODE_CH5_US, 1000, 1000, 1800]
    }

    fn airframe(&self, _params: &[Param]) -> Airframe {
        let f = self.figures().unwrap_or_else(|_| ModelFigures::x());
        Airframe {
            mass_kg: f.mass_kg,
            thrust_max_n: f.mass_kg * 9.81 / f.hover,
        }
    }

    fn baseline_params(&self, full_stick_deg: f64, _a: &Airframe) -> Vec<Param> {
        vec![Param::new("ANGLE_MAX", (full_stick_deg * 100.0).round())]
    }

    fn baseline_mode_command(&self) -> MavMessage {
        messages::do_set_mode(STABILIZE, 1, 1)
    }

    fn in_baseline_mode(&self, custom_mode: u32) -> bool {
        custom_mode == STABILIZE
    }

    fn in_companion_mode(&self, custom_mode: u32) -> bool {
        // the passthrough flies in any mode; the harness keeps STABILIZE
        custom_mode == STABILIZE
    }

    fn baseline_sticks(
        &self,
        roll_deg: f64,
        pitch_deg: f64,
        weight_ratio: f64,
        full_stick_deg: f64,
        a: &Airframe,
    ) -> StickFrame {
        let hover = (a.mass_kg * 9.81 / a.thrust_max_n).clamp(0.1, 0.9);
        let thr = if weight_ratio <= 0.0 {
            1000
        } else {
            let s = stabilize_throttle_stick(weight_ratio * hover, hover);
            (1000.0 + 1000.0 * s).round() as u16
        };
        let mut ch = self.idle_channels();
        ch[0] = angle_stick_us(roll_deg, full_stick_deg);
        // ch2 high = nose up (positive pitch) on SITL's receiver
        ch[1] = angle_stick_us(pitch_deg, full_stick_deg);
        ch[2] = thr;
        StickFrame::Channels(ch)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_stabilize_throttle_is_centred_on_the_hover() {
        let s = stabilize_throttle_stick(0.39, 0.39);
        assert!((s - 0.5).abs() < 1e-6, "{s}");
        assert!(stabilize_throttle_stick(0.45, 0.39) > 0.5);
        assert!(stabilize_throttle_stick(0.0, 0.39) < 1e-6);
    }

    #[test]
    fn sticks_as_the_readme_reads_them() {
        // (1833 − 1520)/480 · 30° = 19.56°
        assert_eq!(angle_stick_us(19.5625, 30.0), 1833);
        assert_eq!(angle_stick_us(0.0, 30.0), 1500);
        assert_eq!(angle_stick_us(-30.0, 30.0), 1000);
    }

    #[test]
    fn the_x_models_figures_and_a_json_airframe() {
        let x = ModelFigures::x();
        assert!((x.inertia_kg_m2[0] - 0.0230).abs() < 2e-4, "{x:?}");
        assert!((x.inertia_kg_m2[2] - 0.0459).abs() < 2e-4, "{x:?}");
        let f = ModelFigures::from_json(r#"{"mass": 4.2, "moment_inertia": [0.035, 0.035, 0.07]}"#)
            .unwrap();
        assert_eq!((f.mass_kg, f.inertia_kg_m2[2]), (4.2, 0.07));
        assert!(ModelFigures::from_json(r#"{"mass": -1}"#)
            .unwrap_err()
            .contains("mass"));
        assert!(ModelFigures::from_json("{")
            .unwrap_err()
            .contains("not JSON"));
    }
}
