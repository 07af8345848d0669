//! PX4 SITL with SIH physics (../shared/px4-sitl): boot, ports, the SIH
//! parameters as the stack's keys, and PX4's own Stabilized (the baseline).

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use flight_link::messages::{self, px4_mode, MavMessage};
use flight_settings::config::Config;
use mavlink::dialects::common::MANUAL_CONTROL_DATA;

use super::{
    run_start, run_stop, stop_guard, Airframe, AutopilotUnderTest, Instance, Ports, StickFrame,
    TruthSource,
};
use crate::error::HarnessError;
use crate::vehicle::{self, sih, Keys, Param};

/// PX4 SITL with SIH (../shared/px4-sitl: `start WORKDIR K=V…`, `stop WORKDIR`).
pub struct Px4Sitl {
    pub dir: PathBuf,
}

/// PX4's Stabilized throttle curve (mc_att_control, MPC_THR_CURVE = 0):
/// stick −1 → MPC_MANTHR_MIN, 0 → MPC_THR_HOVER, 1 → MPC_THR_MAX.
const MANTHR_MIN: f64 = 0.08;
const THR_MAX: f64 = 1.0;

impl Px4Sitl {
    fn script(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }
}

/// The normalised thrust `u` as a Stabilized throttle stick in [0, 1].
pub fn px4_throttle_stick(u: f64, hover: f64) -> f64 {
    let t = if u <= hover {
        -1.0 + (u - MANTHR_MIN) / (hover - MANTHR_MIN).max(1e-3)
    } else {
        (u - hover) / (THR_MAX - hover).max(1e-3)
    };
    ((t + 1.0) / 2.0).clamp(0.0, 1.0)
}

impl AutopilotUnderTest for Px4Sitl {
    fn name(&self) -> &'static str {
        "px4"
    }

    fn display_name(&self) -> &'static str {
        "PX4"
    }

    fn issue(&self) -> u32 {
        28
    }

    fn default_vehicle(&self) -> &'static str {
        "config/px4-sitl.toml"
    }

    fn baseline_mode_name(&self) -> &'static str {
        "Stabilized"
    }

    fn ports(&self) -> Ports {
        let a = |p: u16| SocketAddr::from(([127, 0, 0, 1], p));
        Ports {
            gcs_bind: a(14550),
            gcs_peer: Some(a(18570)),
            truth: TruthSource::HilStateQuaternion(a(19410)),
            transmitter: None,
        }
    }

    fn boot(
        &self,
        workdir: &Path,
        params: &[Param],
        _companion: bool,
    ) -> Result<Instance, HarnessError> {
        std::fs::create_dir_all(workdir)
            .map_err(|e| HarnessError::Harness(format!("{}: {e}", workdir.display())))?;
        let (stop, wd) = (self.script("stop"), workdir.to_path_buf());
        let instance = stop_guard(move || run_stop(&stop, &wd));
        run_start(
            &self.script("start"),
            workdir,
            params,
            &[],
            "px4.log",
            "PX4",
        )?;
        Ok(instance)
    }

    fn vehicle_keys(
        &self,
        params: &[Param],
        base: &Config,
    ) -> Result<(Keys, Vec<String>), HarnessError> {
        Ok(vehicle::sih_keys(params, base))
    }

    fn idle_channels(&self) -> [u16; 8] {
        [1500, 1500, 1500, 1500, 1500, 1000, 1500, 1500]
    }

    fn airframe(&self, params: &[Param]) -> Airframe {
        let get = |n: &str, d: f64| {
            params
                .iter()
                .rev()
                .find(|p| p.name == n)
                .map_or(d, |p| p.number)
        };
        Airframe {
            mass_kg: get("SIH_MASS", sih::MASS),
            thrust_max_n: 4.0 * get("SIH_T_MAX", sih::T_MAX),
        }
    }

    fn baseline_params(&self, full_stick_deg: f64, a: &Airframe) -> Vec<Param> {
        let hover = (a.mass_kg * 9.81 / a.thrust_max_n).clamp(0.1, 0.8);
        vec![
            Param::new("MPC_MAN_TILT_MAX", full_stick_deg),
            Param::new("MPC_THR_HOVER", (hover * 1000.0).round() / 1000.0),
        ]
    }

    fn baseline_mode_command(&self) -> MavMessage {
        // param2 is the main mode itself (PX4: DO_SET_MODE 1, 7)
        messages::do_set_mode(u32::from(PX4_STABILIZED), 1, 1)
    }

    fn in_baseline_mode(&self, custom_mode: u32) -> bool {
        px4_mode::main_mode(custom_mode) == PX4_STABILIZED
    }

    fn in_companion_mode(&self, custom_mode: u32) -> bool {
        px4_mode::main_mode(custom_mode) == px4_mode::OFFBOARD
    }

    fn baseline_sticks(
        &self,
        roll_deg: f64,
        pitch_deg: f64,
        weight_ratio: f64,
        full_stick_deg: f64,
        a: &Airframe,
    ) -> StickFrame {
        let hover = (a.mass_kg * 9.81 / a.thrust_max_n).clamp(0.1, 0.8);
        let u = weight_ratio * hover;
        let z = if weight_ratio <= 0.0 {
            0.0
        } else {
            px4_throttle_stick(u, hover)
        };
        let stick = |deg: f64| ((deg / full_stick_deg).clamp(-1.0, 1.0) * 1000.0).round() as i16;
        StickFrame::Message(Box::new(MavMessage::MANUAL_CONTROL(MANUAL_CONTROL_DATA {
            // x: stick forward = nose down
            x: stick(-pitch_deg),
            y: stick(roll_deg),
            z: (z * 1000.0).round() as i16,
            r: 0,
            buttons: 0,
            target: 1,
            ..Default::default()
        })))
    }
}

/// PX4's main mode Stabilized.
pub const PX4_STABILIZED: u8 = 7;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stabilized_throttle_curve_is_centred_on_the_hover() {
        assert!((px4_throttle_stick(0.49, 0.49) - 0.5).abs() < 1e-12);
        assert!((px4_throttle_stick(1.0, 0.49) - 1.0).abs() < 1e-12);
        assert!(px4_throttle_stick(0.0, 0.49) == 0.0);
        assert!(px4_throttle_stick(0.55, 0.49) > 0.5);
    }
}
