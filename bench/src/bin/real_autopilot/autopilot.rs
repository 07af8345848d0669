//! The autopilot under test: how to boot and stop one, where its truth,
//! ground-station and transmitter ports are, what its simulator's
//! parameters mean for the stack's vehicle file, and how its own attitude
//! control (the baseline) is flown. PX4 SITL with SIH ([`px4`]) and
//! ArduPilot Copter SITL ([`ardupilot`]) implement [`AutopilotUnderTest`].

pub mod ardupilot;
pub mod px4;

use std::net::SocketAddr;
use std::path::Path;

use flight_link::messages::MavMessage;
use flight_settings::config::Config;

use crate::error::HarnessError;
use crate::vehicle::{Keys, Param};

/// The UDP ports of one autopilot instance, from the harness's side.
#[derive(Debug, Clone, Copy)]
pub struct Ports {
    /// The harness binds this as the ground station (the autopilot sends here).
    pub gcs_bind: SocketAddr,
    /// The autopilot's ground-station port (the harness sends here); None:
    /// answer whoever sent the last datagram (ArduPilot's `udpclient`
    /// sends from an ephemeral port).
    pub gcs_peer: Option<SocketAddr>,
    pub truth: TruthSource,
    /// The simulator's RC receiver (UDP, 8 little-endian u16 pulses per
    /// datagram), the pilot's transmitter in both flights; None: the
    /// stack's sticks go as RC_CHANNELS_OVERRIDE to the ground-station port.
    pub transmitter: Option<SocketAddr>,
}

/// Where the simulator's rigid-body truth comes from (the judge of the
/// flight; another simulator adds its own kind).
#[derive(Debug, Clone, Copy)]
pub enum TruthSource {
    /// HIL_STATE_QUATERNION datagrams arriving on this address (PX4 SIH).
    HilStateQuaternion(SocketAddr),
    /// SIM_STATE on the ground-station link (ArduPilot SITL, once asked for).
    SimStateOnGcs,
}

/// One frame of the baseline pilot's sticks.
pub enum StickFrame {
    /// A message to the ground-station port (PX4's MANUAL_CONTROL).
    Message(Box<MavMessage>),
    /// Channels 1–8 for the transmitter.
    Channels([u16; 8]),
}

/// The simulated vehicle's rigid body, as the baseline's throttle needs it.
#[derive(Debug, Clone, Copy)]
pub struct Airframe {
    pub mass_kg: f64,
    /// Total thrust at full command, N.
    pub thrust_max_n: f64,
}

/// One booted instance; stopped when dropped.
pub struct Instance {
    stop: Option<Box<dyn FnOnce() + Send>>,
    /// The stack's `link.url` for this instance, where it is not the
    /// vehicle file's (ArduPilot: the serial line the harness bridged).
    pub companion_url: Option<String>,
}

impl Instance {
    pub fn stop(&mut self) {
        if let Some(f) = self.stop.take() {
            f();
        }
    }
}

impl Drop for Instance {
    fn drop(&mut self) {
        self.stop();
    }
}

pub trait AutopilotUnderTest {
    /// "px4", "ardupilot"
    fn name(&self) -> &'static str;
    /// "PX4", "ArduPilot"
    fn display_name(&self) -> &'static str;
    /// The issue whose bounds judge the flight (28: PX4, 29: ArduPilot).
    fn issue(&self) -> u32;
    /// The stack's vehicle file for it, relative to the workspace.
    fn default_vehicle(&self) -> &'static str;
    /// The autopilot's own attitude mode that the baseline flies in.
    fn baseline_mode_name(&self) -> &'static str;
    fn ports(&self) -> Ports;
    /// Messages that turn on what the harness needs (the truth stream),
    /// sent until the truth arrives.
    fn stream_requests(&self) -> Vec<MavMessage> {
        Vec::new()
    }
    /// Boots a fresh instance in `workdir` with these parameters (and, for
    /// the stack's flight, `companion`: its line to the stack); the
    /// returned [`Instance`] stops it when dropped (also when booting failed
    /// half-way, the caller keeps nothing running).
    fn boot(
        &self,
        workdir: &Path,
        params: &[Param],
        companion: bool,
    ) -> Result<Instance, HarnessError>;
    /// The stack waits for the autopilot's position (LOCAL_POSITION_NED,
    /// asked for by [`stream_requests`](Self::stream_requests)) before it arms.
    fn wait_for_position(&self) -> bool {
        false
    }
    /// Parameters the stack's flight adds (its serial line, the motor
    /// passthrough).
    fn stack_params(&self) -> Vec<Param> {
        Vec::new()
    }
    /// The stack's keys these simulator parameters stand for, by section,
    /// and the parameters that had no key (passed to the autopilot only).
    fn vehicle_keys(
        &self,
        params: &[Param],
        base: &Config,
    ) -> Result<(Keys, Vec<String>), HarnessError>;
    /// Channels 1–8 as the transmitter holds them when the sticks and the
    /// switches the harness uses leave them alone.
    fn idle_channels(&self) -> [u16; 8];
    /// The simulated vehicle these parameters give.
    fn airframe(&self, params: &[Param]) -> Airframe;
    /// Parameters the baseline flight adds: full stick = `full_stick_deg`
    /// of tilt, the throttle centred on the hover.
    fn baseline_params(&self, full_stick_deg: f64, airframe: &Airframe) -> Vec<Param>;
    /// The command that puts it into [`baseline_mode_name`](Self::baseline_mode_name).
    fn baseline_mode_command(&self) -> MavMessage;
    /// Whether a HEARTBEAT's custom_mode is that mode.
    fn in_baseline_mode(&self, custom_mode: u32) -> bool;
    /// Whether a HEARTBEAT's custom_mode is the companion's mode (PX4 OFFBOARD).
    fn in_companion_mode(&self, custom_mode: u32) -> bool;
    /// The arm command from the ground station (both autopilots: system 1,
    /// component 1).
    fn arm_command(&self, arm: bool) -> MavMessage {
        flight_link::messages::command_long(
            mavlink::dialects::common::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            [if arm { 1.0 } else { 0.0 }, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
            1,
            1,
        )
    }
    /// The baseline's sticks: roll and pitch in degrees (FRD: pitch up
    /// positive), thrust as a fraction of the weight.
    fn baseline_sticks(
        &self,
        roll_deg: f64,
        pitch_deg: f64,
        weight_ratio: f64,
        full_stick_deg: f64,
        airframe: &Airframe,
    ) -> StickFrame;
}

/// A guard that runs `stop` (the SITL's stop script) when dropped; made
/// before the boot, so a start that fails half-way still stops it.
pub fn stop_guard(stop: impl FnOnce() + Send + 'static) -> Instance {
    Instance {
        stop: Some(Box::new(stop)),
        companion_url: None,
    }
}

/// Runs a SITL's `start WORKDIR K=V…` with these environment variables.
pub fn run_start(
    start: &Path,
    workdir: &Path,
    params: &[Param],
    env: &[(&str, String)],
    log_name: &str,
    what: &str,
) -> Result<(), HarnessError> {
    let out = std::process::Command::new(start)
        .arg(workdir)
        .args(params.iter().map(|p| format!("{}={}", p.name, p.value)))
        .envs(env.iter().map(|(k, v)| (*k, v.as_str())))
        .stdin(std::process::Stdio::null())
        .output()
        .map_err(|e| HarnessError::Harness(format!("{}: {e}", start.display())))?;
    crate::signals::check()?;
    if !out.status.success() {
        return Err(HarnessError::Harness(format!(
            "{what} did not boot ({}): {}{}see {}",
            out.status,
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr),
            workdir.join(log_name).display()
        )));
    }
    Ok(())
}

/// Runs a SITL's `stop WORKDIR`, quietly.
pub fn run_stop(stop: &Path, workdir: &Path) {
    let _ = std::process::Command::new(stop)
        .arg(workdir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .status();
}
