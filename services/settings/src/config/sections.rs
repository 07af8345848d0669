//! The sections of the configuration as types: field names are the TOML
//! keys, every section refuses unknown keys. Loading and checking them is
//! the parent module's ([`super`]) and [`super::checks`]'s.

use serde::{Deserialize, Serialize};

use flight_core::config::{
    CalibrationConfig, ControllerConfig, MixerConfig, ObserverConfig, PwmConfig, RcConfig,
    VehicleConfig,
};

/// All sections. Field names are the TOML keys.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub pipeline: PipelineConfig,
    pub vehicle: VehicleConfig,
    pub observer: ObserverConfig,
    pub estimator: EstimatorConfig,
    pub calibration: CalibrationConfig,
    pub rc: RcConfig,
    pub controller: ControllerConfig,
    pub mixer: MixerConfig,
    pub pwm: PwmConfig,
    pub actuator: ActuatorConfig,
    pub link: LinkConfig,
    pub autopilot: AutopilotConfig,
    pub processes: ProcessesConfig,
    pub telemetry: TelemetryConfig,
    pub logger: LoggerConfig,
    /// `[sim]`: the simulated Pixhawk (plant, sensors, script, faults).
    pub sim: flight_sim::SimConfig,
}

/// `[pipeline]`: what ties the processes together.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineConfig {
    /// Prefix of every iceoryx2 service name (`<instance>/imu`, …); the
    /// environment variable `QUAD_INSTANCE` overrides it.
    pub instance: String,
    /// Nominal IMU rate: the estimator's 1 kHz clock and watchdog period.
    pub imu_rate_hz: f64,
    /// How a stage is woken by its input: `"event"` (iceoryx2's event
    /// service) or `"futex"` (a futex doorbell in shared memory: fewer
    /// syscalls per hop; see ipc_types::doorbell and the latency report).
    pub wake: WakeConfig,
    /// How a pipeline stage waits for its input (Aeron's idle strategies):
    /// `"block"` sleeps in the kernel; `"spin_then_block"` sleeps until
    /// `spin_window_us` before the input is due (one IMU period after the
    /// last), spins until that long after, then sleeps again (needs
    /// priorities that fall along the chain on a shared core, so a spinning
    /// stage never holds off its producer); `"spin"` never sleeps (needs a
    /// core of its own for each stage).
    pub wait: WaitConfig,
    /// Half-width of the spin window of `spin_then_block`, µs.
    pub spin_window_us: f64,
    /// The PM QoS CPU wake-up latency each real-time stage requests while
    /// it runs (`/dev/cpu_dma_latency`), µs; -1: no request.
    pub cpu_wakeup_latency_us: i32,
}

/// `pipeline.wait`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WaitConfig {
    Block,
    SpinThenBlock,
    Spin,
}

/// `pipeline.wake`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WakeConfig {
    Event,
    Futex,
}

impl From<WakeConfig> for ipc_types::WakeMode {
    fn from(w: WakeConfig) -> Self {
        match w {
            WakeConfig::Event => ipc_types::WakeMode::Event,
            WakeConfig::Futex => ipc_types::WakeMode::Futex,
        }
    }
}

/// `[estimator]`: the estimator process around the observer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorConfig {
    /// Propagate on the last gyro when a sample misses its deadline.
    pub watchdog: bool,
    /// A sample is late when it has not arrived `1 + deadline_slack` periods
    /// after the previous one.
    pub deadline_slack: f64,
    /// After this many consecutive misses the estimate is marked invalid.
    pub max_missed_in_row: u32,
    /// The IMU stream's rate is counted over windows of this length
    /// (autopilot time, watchdog steps included).
    pub rate_window_ms: f64,
    /// A window with fewer than this fraction of the configured rate's
    /// samples marks the stream starved: the estimate is not VALID.
    pub min_rate_fraction: f64,
    /// Arming needs the last window at this fraction of the rate, and a
    /// starved stream recovers only after windows at it for `rate_recover_s`.
    pub arm_rate_fraction: f64,
    pub rate_recover_s: f64,
    /// Largest dt integrated at once (a longer gap is integrated in pieces
    /// only up to this, then the estimate is marked invalid).
    pub max_dt_s: f64,
    /// Input validation (a sample outside is rejected and counted).
    pub gyro_limit_rad_s: f64,
    pub accel_limit_m_s2: f64,
    pub mag_limit_gauss: f64,
}

/// Output backend of the actuator (and what the simulated Pixhawk accepts).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OutputBackend {
    /// SET_ACTUATOR_CONTROL_TARGET, PX4 ≤ v1.13 offboard.
    Px4ActuatorTarget,
    /// RC_CHANNELS_OVERRIDE on channels 9–12 with SERVO1..4_FUNCTION = RCIN9..12, ArduPilot.
    ArdupilotRcOverride,
    /// SET_ATTITUDE_TARGET with body rates and normalised thrust (attitude
    /// ignored): the nested controller's outer loop (6.19) runs here, the
    /// autopilot's rate controller closes the inner loop (PX4 v1.14+ in
    /// OFFBOARD, any PX4 since v1.x; ArduPilot GUIDED_NOGPS).
    Px4Rates,
}

/// Which autopilot firmware the simulated Pixhawk plays
/// (`autopilot.firmware`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AutopilotFirmware {
    /// PX4 ≤ v1.13 (or ArduPilot with `ardupilot_rc_override`): takes the
    /// configured backend's command; always in OFFBOARD.
    Px4V1_13,
    /// PX4 v1.14+: no SET_ACTUATOR_CONTROL_TARGET (silently dropped, as PX4
    /// has no handler for it any more); starts in MANUAL, needs OFFBOARD
    /// (MAV_CMD_DO_SET_MODE while setpoints stream) and arming; flies
    /// SET_ATTITUDE_TARGET body rates with its own rate controller.
    Px4V1_14,
}

/// `[actuator]`: the last line of defence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActuatorConfig {
    pub backend: OutputBackend,
    /// A control input older than this is stale.
    pub input_deadline_ms: f64,
    /// Stale: keep the last good command this long…
    pub hold_ms: f64,
    /// …then ramp the collective from its last value to idle over this time,
    /// zero torque, then disarm.
    pub ramp_down_s: f64,
    /// Read-back (ingest compares SERVO_OUTPUT_RAW with the commands): an
    /// output further than this from every command of the alignment window
    /// is a mismatch, µs.
    pub readback_tolerance_us: u16,
    /// A mismatch lasting this long (autopilot time) is a warning, ms (0: off).
    pub readback_warn_ms: f64,
    /// …and this long a failsafe: the actuator ramps down and disarms, ms (0: off).
    pub readback_failsafe_ms: f64,
}

/// `[link]`: the MAVLink connection to the autopilot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkConfig {
    /// `serial:<device>:<baud>`, `udpin:<ip>:<port>` or `udpout:<ip>:<port>`;
    /// `sim` = the simulated Pixhawk started by the launcher.
    pub url: String,
    /// Where the actuator sends motor commands: empty = the same as `url`
    /// (a serial device is shared); over UDP the autopilot's own port,
    /// e.g. `udpout:127.0.0.1:14560`.
    pub command_url: String,
    /// Our MAVLink system/component id (companion computer: 1/191 on PX4;
    /// for ArduPilot's RC override the system id must equal SYSID_MYGCS).
    pub system_id: u8,
    pub component_id: u8,
    /// The autopilot's ids (0 = accept any).
    pub target_system: u8,
    pub target_component: u8,
    /// HIGHRES_IMU and RC_CHANNELS rates requested with SET_MESSAGE_INTERVAL.
    pub imu_stream_hz: f64,
    pub rc_stream_hz: f64,
    /// SERVO_OUTPUT_RAW rate requested for the read-back.
    pub servo_stream_hz: f64,
    /// LOCAL_POSITION_NED rate for the observer's velocity aiding (0: not
    /// requested).
    pub velocity_stream_hz: f64,
    /// No sign of the autopilot (HEARTBEAT, IMU or RC) for this long: link
    /// lost, reconnect. HEARTBEATs alone missing this long while the IMU
    /// flows are counted (`heartbeat_gaps` in ingest's status), not a loss.
    pub heartbeat_timeout_ms: u32,
    /// Arm and disarm the autopilot by command (MAV_CMD_COMPONENT_ARM_DISARM,
    /// ACK checked and retried) when the stack arms and disarms; off: the
    /// autopilot arms from its own switch (PX4 RC_MAP_ARM_SW).
    pub arm_autopilot: bool,
}

/// What the simulated Pixhawk does when motor commands stop (PX4's
/// COM_OBL_RC_ACT after COM_OF_LOSS_T).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OffboardLossAction {
    /// Land: hold level on the autopilot's own attitude loop and descend.
    Land,
    /// Terminate: motors off at once.
    Terminate,
}

/// How the simulated Pixhawk connects.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SimTransport {
    /// A pseudo-terminal: the same code path as a real serial port.
    Pty,
    Udp,
}

/// Whom the simulated Pixhawk streams to over UDP (`autopilot.udp_peer`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UdpPeer {
    /// `autopilot.udp_remote`, always (PX4 with MAV_x_REMOTE_PRT, broadcast off).
    Fixed,
    /// Whoever sent the last datagram (pymavlink's and MAVProxy's `udpin`).
    LastSender,
    /// The first sender, kept (PX4 locks onto the first peer it hears).
    FirstSender,
}

/// `[autopilot]`: the simulated Pixhawk's MAVLink endpoint (PX4-like).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AutopilotConfig {
    /// `px4_v1_13` (default: accepts the configured backend) or `px4_v1_14`.
    pub firmware: AutopilotFirmware,
    /// Arms from the transmitter's arm switch (PX4 RC_MAP_ARM_SW); off:
    /// only by MAV_CMD_COMPONENT_ARM_DISARM.
    pub rc_arm_switch: bool,
    pub transport: SimTransport,
    /// UDP mode: the sim binds here (commands arrive here)…
    pub udp_bind: String,
    /// …and streams to here (where ingest listens).
    pub udp_remote: String,
    /// `fixed` (udp_remote), `last_sender` or `first_sender`.
    pub udp_peer: UdpPeer,
    /// Pacing of the simulated TELEM port (0: unpaced, as fast as a pty).
    pub uart_baud: u32,
    /// Transmit buffer of the simulated port; frames beyond it are dropped.
    pub tx_buffer_bytes: u32,
    pub system_id: u8,
    pub component_id: u8,
    /// COM_OF_LOSS_T: no motor command for this long while armed → failsafe.
    pub offboard_loss_timeout_s: f64,
    pub offboard_loss_action: OffboardLossAction,
    /// Land failsafe: descent rate the autopilot holds, m/s.
    pub land_descent_m_s: f64,
    /// HIGHRES_IMU rate before any SET_MESSAGE_INTERVAL (PX4 streams far
    /// below the sensor rate by default; the companion must ask).
    pub imu_default_rate_hz: f64,
    /// ArduPilot's SYSID_MYGCS: with `actuator.backend =
    /// "ardupilot_rc_override"` RC_CHANNELS_OVERRIDE is accepted only from
    /// this system id (ArduPilot's default 255).
    pub gcs_system_id: u8,
    /// Default stream rates (SET_MESSAGE_INTERVAL changes them).
    pub rc_rate_hz: f64,
    pub servo_output_rate_hz: f64,
    /// Lockstep: how long to wait for a step's command before stepping anyway.
    pub lockstep_timeout_ms: f64,
    /// The autopilot's rate controller for `px4_rates` (PX4's
    /// MC_ROLLRATE_*/MC_PITCHRATE_*/MC_YAWRATE_*, roll/pitch/yaw): P, I, D on
    /// the body-rate error in normalised torque per rad/s, and the
    /// integrator limit (MC_RR_INT_LIM …).
    pub rate_p: [f64; 3],
    pub rate_i: [f64; 3],
    pub rate_d: [f64; 3],
    pub rate_int_lim: [f64; 3],
    /// IMU_DGYRO_CUTOFF: low-pass of the rate derivative of the D term, Hz.
    pub rate_d_cutoff_hz: f64,
    /// THR_MDL_FAC: 1 = normalised thrust is linear in force (ESCs linear
    /// in speed, thrust ∝ speed²: this vehicle, (5.5) with (3.16)).
    pub thr_mdl_fac: f64,
}

/// Where and how one process runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessPlacement {
    /// CPU core to pin to (-1: not pinned).
    pub core: i32,
    /// SCHED_FIFO priority 1–99 (0: normal scheduling).
    pub priority: u8,
}

/// `[processes.*]`
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProcessesConfig {
    pub ingest: ProcessPlacement,
    pub estimator: ProcessPlacement,
    pub controller: ProcessPlacement,
    pub actuator: ProcessPlacement,
    pub sim: ProcessPlacement,
    pub telemetry: ProcessPlacement,
    pub logger: ProcessPlacement,
}

impl ProcessesConfig {
    /// `[processes.<role>]`, by the role's name (`ipc_types::graph`).
    pub fn of(&self, role: &str) -> Option<&ProcessPlacement> {
        Some(match role {
            "ingest" => &self.ingest,
            "estimator" => &self.estimator,
            "controller" => &self.controller,
            "actuator" => &self.actuator,
            "sim" => &self.sim,
            "telemetry" => &self.telemetry,
            "logger" => &self.logger,
            _ => return None,
        })
    }
}

/// `[telemetry]`: MAVLink to a ground station and the live parameters
/// (docs/ground-station.md). Rates of 0 switch a stream off.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TelemetryConfig {
    /// `quadctl fly` starts the telemetry process.
    pub enabled: bool,
    /// Where the ground station is: `udpout:<ip>:<port>` (QGroundControl and
    /// MAVProxy listen on 14550), `udpin:`, `udp:` or `serial:<dev>:<baud>`.
    pub url: String,
    /// Our ids on this link; component 1 (MAV_COMP_ID_AUTOPILOT1) is what
    /// QGroundControl accepts as a vehicle.
    pub system_id: u8,
    pub component_id: u8,
    pub heartbeat_hz: f64,
    /// ATTITUDE and ATTITUDE_QUATERNION.
    pub attitude_hz: f64,
    pub attitude_target_hz: f64,
    pub servo_output_hz: f64,
    /// HIGHRES_IMU, decimated from the 1 kHz ImuSample stream.
    pub highres_imu_hz: f64,
    /// The thesis's serial framing for Simulink (Section 5.1.4, header
    /// [13 11 11 11], terminator [13 10 10 10]) to this link URL; "" = off.
    pub simulink_url: String,
    pub simulink_hz: f64,
    /// MAVLink 2 signing: "off", or "required" (unsigned, wrongly signed,
    /// replayed and MAVLink 1 frames are counted and dropped; ours are signed).
    #[serde(default)]
    pub signing: flight_link::signing::SigningMode,
    /// The 32-byte key (mode 0600) `quadctl gcs-key new` writes.
    #[serde(default)]
    pub signing_key_file: String,
    /// Ground-station system ids whose frames are handled; [] = any.
    #[serde(default)]
    pub gcs_system_ids: Vec<u8>,
    /// `udpin:` answers only the first peer that spoke (false: re-learn the
    /// peer from every datagram, anyone on the network can take it over).
    #[serde(default = "yes")]
    pub udpin_lock_peer: bool,
    /// At most this many received frames handled per loop (a flood cannot
    /// starve the streams); the rest waits in the socket or is dropped by it.
    #[serde(default = "default_frames_per_cycle")]
    pub max_frames_per_cycle: u32,
    /// While armed, one PARAM_SET may move a value by at most this fraction
    /// of its current value (and only inside its flight envelope).
    #[serde(default = "default_armed_step")]
    pub armed_max_step_ratio: f64,
}

fn default_armed_step() -> f64 {
    0.5
}

fn yes() -> bool {
    true
}

fn default_frames_per_cycle() -> u32 {
    64
}

/// `[logger]`: the ULog flight log (`flight.ulg` in the run folder).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoggerConfig {
    /// `quadctl fly` starts the logger process.
    pub enabled: bool,
    /// How often the topics are drained; the IMU queue holds 32 samples, so
    /// at 1 kHz this must stay well above 31 Hz.
    pub poll_hz: f64,
    /// Also log PX4-named topics (vehicle_attitude, vehicle_attitude_setpoint,
    /// actuator_outputs) for Flight Review and PlotJuggler's PX4 layouts.
    pub px4_topics: bool,
    /// Encoded data go to the writer thread in chunks of this size…
    pub chunk_kib: u32,
    /// …of which at most this many wait for the disk; beyond, data are
    /// dropped and counted (a full or slow disk never stops the flight).
    pub queue_chunks: u32,
}
