//! The configuration: every parameter of the stack, in TOML, with the thesis
//! values in `config/default.toml`.
//!
//! Loading is strict: an unknown key, a missing key or a value out of its
//! range is an error that names the key (`observer.k3: must be > k4 …`).
//! A file may start with `base = "default.toml"` (relative to itself): it is
//! then laid over that base, key by key, and the result must be complete.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

// The sections the math takes are its own plain structs (flight_core::config);
// this module reads and checks them with the rest.
pub use flight_core::config::{
    CalibrationConfig, ControllerConfig, ControllerKind, MixerConfig, NestedConfig, ObserverConfig,
    PdConfig, PidConfig, PwmConfig, RcChannel, RcConfig, VehicleConfig,
};

/// The configuration shipped in the repository, compiled in so the binaries
/// run from anywhere.
pub const DEFAULT_TOML: &str = include_str!("../../config/default.toml");
/// `config/thesis.toml`: laid over the default, the exact thesis settings.
pub const THESIS_TOML: &str = include_str!("../../config/thesis.toml");

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{origin}: TOML syntax error: {message}")]
    Syntax { origin: String, message: String },
    #[error("{origin}: {key}: {message}")]
    Key {
        origin: String,
        key: String,
        message: String,
    },
    #[error("{origin}: invalid values:\n  {}", .problems.join("\n  "))]
    Invalid {
        origin: String,
        problems: Vec<String>,
    },
}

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
    pub sim: crate::sim::SimConfig,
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
    pub signing: crate::link::signing::SigningMode,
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

impl Config {
    /// The shipped default (the settings that fly best; README).
    pub fn default_config() -> Config {
        // The shipped file is tested; failing here is a build defect.
        Self::from_toml_str(DEFAULT_TOML, "config/default.toml")
            .unwrap_or_else(|e| panic!("the built-in config/default.toml is invalid: {e}"))
    }

    /// The exact thesis settings (`config/thesis.toml` over the default):
    /// (4.18) with the Section 4.3 prefilters and no extension, α of (6.11).
    /// Tests of the thesis's own numbers start from it.
    pub fn thesis_config() -> Config {
        let built_in = || -> Result<Config, ConfigError> {
            let mut thesis = parse(THESIS_TOML, "config/thesis.toml")?;
            take_base(&mut thesis, "config/thesis.toml")?;
            let mut merged = parse(DEFAULT_TOML, "config/default.toml")?;
            overlay(&mut merged, thesis);
            Self::from_value(merged, "config/thesis.toml")
        };
        built_in().unwrap_or_else(|e| panic!("the built-in config/thesis.toml is invalid: {e}"))
    }

    /// Loads `path`, laying it over its `base` file if it names one.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let value = load_value(path, 0)?;
        Self::from_value(value, &path.display().to_string())
    }

    /// Parses a complete configuration (or one with `base = "default"`,
    /// meaning the built-in default).
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Config, ConfigError> {
        let mut value = parse(text, origin)?;
        if let Some(base) = take_base(&mut value, origin)? {
            if base != "default" {
                return Err(ConfigError::Key {
                    origin: origin.into(),
                    key: "base".into(),
                    message: "only \"default\" can be used without a file path".into(),
                });
            }
            let mut merged = parse(DEFAULT_TOML, "config/default.toml")?;
            overlay(&mut merged, value);
            value = merged;
        }
        Self::from_value(value, origin)
    }

    /// Applies `key=value` overrides (TOML values, dotted keys) on top.
    pub fn with_overrides(&self, overrides: &[String]) -> Result<Config, ConfigError> {
        let mut value = toml::Value::try_from(self).map_err(|e| ConfigError::Syntax {
            origin: "configuration".into(),
            message: e.to_string(),
        })?;
        for o in overrides {
            let (key, raw) = o.split_once('=').ok_or_else(|| ConfigError::Key {
                origin: "--set".into(),
                key: o.clone(),
                message: "expected key=value".into(),
            })?;
            let key = key.trim();
            let parsed: toml::Value = parse(&format!("v = {}", raw.trim()), "--set")
                .ok()
                .and_then(|t| t.get("v").cloned())
                .unwrap_or_else(|| toml::Value::String(raw.trim().to_string()));
            set_dotted(&mut value, key, parsed).map_err(|message| ConfigError::Key {
                origin: "--set".into(),
                key: key.into(),
                message,
            })?;
        }
        Self::from_value(value, "--set")
    }

    fn from_value(value: toml::Value, origin: &str) -> Result<Config, ConfigError> {
        let config: Config = serde_path_to_error::deserialize(value).map_err(|e| {
            let key = e.path().to_string();
            ConfigError::Key {
                origin: origin.into(),
                // An unknown key named "" at the top reports an empty path.
                key: if key == "." || key.is_empty() {
                    "(top level)".into()
                } else {
                    key
                },
                message: e.into_inner().to_string(),
            }
        })?;
        let problems = config.validate();
        if problems.is_empty() {
            Ok(config)
        } else {
            Err(ConfigError::Invalid {
                origin: origin.into(),
                problems,
            })
        }
    }

    /// The service-name prefix: `QUAD_INSTANCE` if set, else `pipeline.instance`.
    pub fn instance(&self) -> String {
        std::env::var("QUAD_INSTANCE").unwrap_or_else(|_| self.pipeline.instance.clone())
    }

    /// Every range check except `[sim]`'s ([`Config::validate_sim`]), each
    /// problem naming its key.
    pub fn validate(&self) -> Vec<String> {
        let mut v = Checks::default();
        let c = self;
        if ipc_types::validate_instance(&c.pipeline.instance).is_err() {
            v.fail("pipeline.instance", "use 1–64 characters of [A-Za-z0-9_-]");
        }
        v.range("pipeline.imu_rate_hz", c.pipeline.imu_rate_hz, 50.0, 8000.0);
        let period_us = 1e6 / c.pipeline.imu_rate_hz;
        v.range(
            "pipeline.spin_window_us",
            c.pipeline.spin_window_us,
            1.0,
            0.25 * period_us,
        );
        for problem in wait_placement_problems(&c.pipeline, &c.processes) {
            v.fail("pipeline.wait", &problem);
        }

        let ve = &c.vehicle;
        v.range("vehicle.mass_kg", ve.mass_kg, 0.05, 100.0);
        v.range("vehicle.gravity_m_s2", ve.gravity_m_s2, 9.7, 9.9);
        for (i, x) in ve.inertia_kg_m2.iter().enumerate() {
            v.range(&format!("vehicle.inertia_kg_m2[{i}]"), *x, 1e-5, 10.0);
        }
        v.range("vehicle.thrust_coeff", ve.thrust_coeff, 1e-9, 1e-2);
        v.range("vehicle.torque_coeff", ve.torque_coeff, 1e-11, 1e-3);
        v.range("vehicle.arm_length_m", ve.arm_length_m, 0.02, 2.0);
        v.range("vehicle.motor_max_rad_s", ve.motor_max_rad_s, 50.0, 1e5);
        v.range(
            "vehicle.motor_idle_rad_s",
            ve.motor_idle_rad_s,
            0.0,
            ve.motor_max_rad_s * 0.5,
        );
        let hover = (ve.mass_kg * ve.gravity_m_s2 / (4.0 * ve.thrust_coeff)).sqrt();
        if hover >= 0.95 * ve.motor_max_rad_s {
            v.fail(
                "vehicle.motor_max_rad_s",
                &format!("hover needs {hover:.0} rad/s per motor: no margin left to control"),
            );
        }

        let o = &c.observer;
        for (k, x) in [
            ("k1", o.k1),
            ("k2", o.k2),
            ("k3", o.k3),
            ("k4", o.k4),
            ("kb", o.kb),
        ] {
            v.range(&format!("observer.{k}"), x, 0.0, 1000.0);
        }
        if o.k3 <= o.k4 {
            v.fail(
                "observer.k3",
                "must be greater than observer.k4 (Section 4.1)",
            );
        }
        v.range("observer.delta", o.delta, 1e-6, 10.0);
        let m = o.mag_ref;
        if !m.iter().all(|x| x.is_finite()) || (m[0] * m[0] + m[1] * m[1]).sqrt() < 1e-9 {
            v.fail("observer.mag_ref", "needs a finite, non-vertical field");
        }
        let b = o.initial_bias_rad_s;
        if !b.iter().all(|x| x.is_finite())
            || b.iter().map(|x| x * x).sum::<f64>().sqrt() >= o.delta
        {
            v.fail(
                "observer.initial_bias_rad_s",
                "needs ‖b̂(0)‖ < Δ (Section 4.1)",
            );
        }
        let nyquist = 0.5 * c.pipeline.imu_rate_hz;
        v.range("observer.accel_cutoff_hz", o.accel_cutoff_hz, 0.01, nyquist);
        v.range("observer.mag_cutoff_hz", o.mag_cutoff_hz, 0.01, nyquist);
        v.range("observer.mag_max_age_s", o.mag_max_age_s, 0.0, 10.0);
        v.range(
            "observer.accel_reject_m_s2",
            o.accel_reject_m_s2,
            0.0,
            100.0,
        );
        v.range("observer.mag_norm_reject", o.mag_norm_reject, 0.0, 10.0);
        v.range(
            "observer.mag_dip_reject_rad",
            o.mag_dip_reject_rad,
            0.0,
            2.0,
        );
        v.range("observer.rest_bias_gain", o.rest_bias_gain, 0.0, 100.0);
        v.range("observer.rest_gyro_rad_s", o.rest_gyro_rad_s, 0.0, 1.0);
        v.range("observer.rest_accel_m_s2", o.rest_accel_m_s2, 0.0, 10.0);
        v.range("observer.rest_time_s", o.rest_time_s, 0.0, 60.0);
        v.range("observer.drag_per_s", o.drag_per_s, 0.0, 10.0);
        v.range(
            "observer.drag_observer_rad_s",
            o.drag_observer_rad_s,
            0.0,
            50.0,
        );
        v.range("observer.mag_new_field_s", o.mag_new_field_s, 0.0, 600.0);
        v.range(
            "observer.mag_new_field_min_rate_rad_s",
            o.mag_new_field_min_rate_rad_s,
            0.0,
            10.0,
        );
        v.range("observer.mag_max_reject_s", o.mag_max_reject_s, 0.0, 3600.0);
        v.range("observer.output_lead_s", o.output_lead_s, 0.0, 0.05);
        if o.drag_per_s > 0.0 && o.drag_observer_rad_s <= 0.0 {
            v.fail(
                "observer.drag_observer_rad_s",
                "must be > 0 when observer.drag_per_s is on",
            );
        }

        let e = &c.estimator;
        v.range("estimator.deadline_slack", e.deadline_slack, 0.05, 20.0);
        if e.max_missed_in_row == 0 {
            v.fail("estimator.max_missed_in_row", "must be at least 1");
        }
        v.range("estimator.rate_window_ms", e.rate_window_ms, 5.0, 1000.0);
        if e.rate_window_ms * 1e-3 * c.pipeline.imu_rate_hz < 5.0 {
            v.fail(
                "estimator.rate_window_ms",
                "must hold at least 5 IMU periods of pipeline.imu_rate_hz",
            );
        }
        v.range(
            "estimator.min_rate_fraction",
            e.min_rate_fraction,
            0.05,
            1.0,
        );
        v.range(
            "estimator.arm_rate_fraction",
            e.arm_rate_fraction,
            0.05,
            1.0,
        );
        if e.arm_rate_fraction < e.min_rate_fraction {
            v.fail(
                "estimator.arm_rate_fraction",
                "must not be below estimator.min_rate_fraction",
            );
        }
        v.range("estimator.rate_recover_s", e.rate_recover_s, 0.0, 60.0);
        v.range("estimator.max_dt_s", e.max_dt_s, 1e-4, 1.0);
        v.range("estimator.gyro_limit_rad_s", e.gyro_limit_rad_s, 1.0, 100.0);
        v.range(
            "estimator.accel_limit_m_s2",
            e.accel_limit_m_s2,
            10.0,
            2000.0,
        );
        v.range("estimator.mag_limit_gauss", e.mag_limit_gauss, 0.1, 100.0);

        let ca = &c.calibration;
        for (i, x) in ca.gyro_bias_rad_s.iter().enumerate() {
            v.range(&format!("calibration.gyro_bias_rad_s[{i}]"), *x, -0.5, 0.5);
        }
        for (i, x) in ca.accel_bias_m_s2.iter().enumerate() {
            v.range(&format!("calibration.accel_bias_m_s2[{i}]"), *x, -3.0, 3.0);
        }
        for (i, x) in ca.mag_scale.iter().enumerate() {
            v.range(&format!("calibration.mag_scale[{i}]"), *x, 0.05, 20.0);
        }
        for (i, x) in ca.mag_misalignment_rad.iter().enumerate() {
            v.range(
                &format!("calibration.mag_misalignment_rad[{i}]"),
                *x,
                -0.5,
                0.5,
            );
        }
        for (i, x) in ca.mag_offset.iter().enumerate() {
            v.range(&format!("calibration.mag_offset[{i}]"), *x, -10.0, 10.0);
        }

        let r = &c.rc;
        let mut channels = vec![];
        for (name, ch) in [
            ("roll", &r.roll),
            ("pitch", &r.pitch),
            ("throttle", &r.throttle),
            ("yaw", &r.yaw),
        ] {
            let key = format!("rc.{name}");
            if !(1..=18).contains(&ch.channel) {
                v.fail(&format!("{key}.channel"), "must be 1–18");
            }
            channels.push(ch.channel);
            if !(800..=2200).contains(&ch.min_us) || !(800..=2200).contains(&ch.max_us) {
                v.fail(&key, "min_us and max_us must be within 800–2200 µs");
            }
            if !(ch.min_us <= ch.trim_us && ch.trim_us <= ch.max_us && ch.min_us + 100 < ch.max_us)
            {
                v.fail(
                    &key,
                    "needs min_us ≤ trim_us ≤ max_us with at least 100 µs of travel",
                );
            }
        }
        for (key, ch) in [
            ("rc.arm_channel", r.arm_channel),
            ("rc.mode_channel", r.mode_channel),
        ] {
            if ch > 18 {
                v.fail(key, "must be 0 (none) or 1–18");
            }
            if ch != 0 {
                channels.push(ch);
            }
        }
        let mut sorted = channels.clone();
        sorted.sort_unstable();
        sorted.dedup();
        if sorted.len() != channels.len() {
            v.fail("rc", "two functions share one channel");
        }
        v.range("rc.angle_deg_per_us", r.angle_deg_per_us, 1e-3, 1.0);
        v.range("rc.yaw_rate_max_deg_s", r.yaw_rate_max_deg_s, 1.0, 720.0);
        if r.deadband_us > 100 {
            v.fail("rc.deadband_us", "must be at most 100 µs");
        }
        v.range("rc.gesture_hold_s", r.gesture_hold_s, 0.0, 10.0);
        if !(20..=10_000).contains(&r.timeout_ms) {
            v.fail("rc.timeout_ms", "must be 20–10000 ms");
        }
        v.range("rc.loss_ramp_s", r.loss_ramp_s, 0.0, 60.0);

        let co = &c.controller;
        v.range(
            "controller.airborne_thrust_ratio",
            co.airborne_thrust_ratio,
            0.0,
            1.5,
        );
        for (i, x) in co.torque_limit_nm.iter().enumerate() {
            v.range(&format!("controller.torque_limit_nm[{i}]"), *x, 1e-3, 100.0);
        }
        v.range("controller.pd.alpha", co.pd.alpha, 0.0, 1000.0);
        for (i, x) in co.pd.gamma1.iter().enumerate() {
            v.range(&format!("controller.pd.gamma1[{i}]"), *x, 0.0, 100.0);
        }
        v.range("controller.pid.alpha", co.pid.alpha, 0.0, 1000.0);
        for (i, x) in co.pid.gamma1.iter().enumerate() {
            v.range(&format!("controller.pid.gamma1[{i}]"), *x, 0.0, 100.0);
        }
        v.range("controller.pid.k1", co.pid.k1, 0.0, 1000.0);
        v.range("controller.pid.k2", co.pid.k2, 0.0, 1000.0);
        v.range(
            "controller.pid.integral_limit_nm",
            co.pid.integral_limit_nm,
            0.0,
            100.0,
        );
        let n = &co.nested;
        v.range("controller.nested.k", n.k, 0.0, 1000.0);
        v.range("controller.nested.gamma", n.gamma, 0.0, 1000.0);
        v.range("controller.nested.kp", n.kp, 0.0, 100.0);
        v.range("controller.nested.kd", n.kd, 0.0, 10.0);
        v.range(
            "controller.nested.derivative_cutoff_hz",
            n.derivative_cutoff_hz,
            0.1,
            nyquist,
        );
        v.range(
            "controller.nested.integral_limit_rad_s",
            n.integral_limit_rad_s,
            0.0,
            50.0,
        );
        v.range(
            "controller.nested.rate_limit_rad_s",
            n.rate_limit_rad_s,
            0.1,
            50.0,
        );

        let p = &c.pwm;
        if !(800 <= p.min_us && p.min_us + 100 <= p.max_us && p.max_us <= 2200) {
            v.fail("pwm", "needs 800 ≤ min_us, min_us + 100 ≤ max_us ≤ 2200");
        }
        if !(800..=p.min_us).contains(&p.disarmed_us) {
            v.fail("pwm.disarmed_us", "must be within 800 µs … pwm.min_us");
        }

        let a = &c.actuator;
        v.range(
            "actuator.input_deadline_ms",
            a.input_deadline_ms,
            1.0,
            1000.0,
        );
        v.range("actuator.hold_ms", a.hold_ms, 0.0, 5000.0);
        v.range("actuator.ramp_down_s", a.ramp_down_s, 0.0, 60.0);
        if !(1..=500).contains(&a.readback_tolerance_us) {
            v.fail("actuator.readback_tolerance_us", "must be 1–500 µs");
        }
        v.range(
            "actuator.readback_warn_ms",
            a.readback_warn_ms,
            0.0,
            60_000.0,
        );
        v.range(
            "actuator.readback_failsafe_ms",
            a.readback_failsafe_ms,
            0.0,
            60_000.0,
        );
        if a.readback_failsafe_ms > 0.0
            && a.readback_warn_ms > 0.0
            && a.readback_failsafe_ms < a.readback_warn_ms
        {
            v.fail(
                "actuator.readback_failsafe_ms",
                "must not be shorter than actuator.readback_warn_ms",
            );
        }

        let l = &c.link;
        if l.url.trim().is_empty() {
            v.fail("link.url", "must not be empty");
        }
        if l.system_id == 0 {
            v.fail("link.system_id", "must be 1–255");
        }
        v.range("link.imu_stream_hz", l.imu_stream_hz, 1.0, 8000.0);
        v.range("link.rc_stream_hz", l.rc_stream_hz, 1.0, 500.0);
        v.range("link.servo_stream_hz", l.servo_stream_hz, 1.0, 500.0);
        if !(100..=60_000).contains(&l.heartbeat_timeout_ms) {
            v.fail("link.heartbeat_timeout_ms", "must be 100–60000 ms");
        }

        let ap = &c.autopilot;
        for (key, addr) in [
            ("autopilot.udp_bind", &ap.udp_bind),
            ("autopilot.udp_remote", &ap.udp_remote),
        ] {
            if addr.parse::<std::net::SocketAddr>().is_err() {
                v.fail(key, "must be an ip:port address");
            }
        }
        if ap.uart_baud != 0 && !(9600..=12_000_000).contains(&ap.uart_baud) {
            v.fail(
                "autopilot.uart_baud",
                "must be 0 (unpaced) or 9600–12000000",
            );
        }
        if !(256..=65_536).contains(&ap.tx_buffer_bytes) {
            v.fail("autopilot.tx_buffer_bytes", "must be 256–65536");
        }
        if ap.system_id == 0 {
            v.fail("autopilot.system_id", "must be 1–255");
        }
        v.range(
            "autopilot.offboard_loss_timeout_s",
            ap.offboard_loss_timeout_s,
            0.05,
            60.0,
        );
        v.range("autopilot.land_descent_m_s", ap.land_descent_m_s, 0.1, 5.0);
        v.range(
            "autopilot.imu_default_rate_hz",
            ap.imu_default_rate_hz,
            1.0,
            8000.0,
        );
        if ap.gcs_system_id == 0 {
            v.fail("autopilot.gcs_system_id", "must be 1–255");
        }
        v.range("autopilot.rc_rate_hz", ap.rc_rate_hz, 1.0, 500.0);
        v.range(
            "autopilot.servo_output_rate_hz",
            ap.servo_output_rate_hz,
            1.0,
            500.0,
        );
        v.range(
            "autopilot.lockstep_timeout_ms",
            ap.lockstep_timeout_ms,
            1.0,
            10_000.0,
        );
        for a in 0..3 {
            v.range(&format!("autopilot.rate_p[{a}]"), ap.rate_p[a], 0.0, 10.0);
            v.range(&format!("autopilot.rate_i[{a}]"), ap.rate_i[a], 0.0, 10.0);
            v.range(&format!("autopilot.rate_d[{a}]"), ap.rate_d[a], 0.0, 1.0);
            v.range(
                &format!("autopilot.rate_int_lim[{a}]"),
                ap.rate_int_lim[a],
                0.0,
                1.0,
            );
        }
        v.range(
            "autopilot.rate_d_cutoff_hz",
            ap.rate_d_cutoff_hz,
            1.0,
            1000.0,
        );
        v.range("autopilot.thr_mdl_fac", ap.thr_mdl_fac, 0.0, 1.0);

        for (name, pl) in [
            ("ingest", &c.processes.ingest),
            ("estimator", &c.processes.estimator),
            ("controller", &c.processes.controller),
            ("actuator", &c.processes.actuator),
            ("sim", &c.processes.sim),
            ("telemetry", &c.processes.telemetry),
            ("logger", &c.processes.logger),
        ] {
            if pl.core < -1 || pl.core > 1023 {
                v.fail(
                    &format!("processes.{name}.core"),
                    "must be -1 (unpinned) or 0–1023",
                );
            }
            if pl.priority > 99 {
                v.fail(&format!("processes.{name}.priority"), "must be 0–99");
            }
        }
        let t = &c.telemetry;
        for (key, url, may_be_empty) in [
            ("telemetry.url", &t.url, false),
            ("telemetry.simulink_url", &t.simulink_url, true),
        ] {
            if !(may_be_empty && url.is_empty()) {
                if let Err(e) = url.parse::<crate::link::LinkUrl>() {
                    v.fail(key, &e.to_string());
                }
            }
        }
        if t.system_id == 0 {
            v.fail("telemetry.system_id", "must be 1–255");
        }
        if t.component_id == 0 {
            v.fail("telemetry.component_id", "must be 1–255");
        }
        v.range("telemetry.heartbeat_hz", t.heartbeat_hz, 0.2, 10.0);
        for (key, x) in [
            ("telemetry.attitude_hz", t.attitude_hz),
            ("telemetry.attitude_target_hz", t.attitude_target_hz),
            ("telemetry.servo_output_hz", t.servo_output_hz),
            ("telemetry.highres_imu_hz", t.highres_imu_hz),
        ] {
            v.range(key, x, 0.0, 500.0);
        }
        v.range("telemetry.simulink_hz", t.simulink_hz, 1.0, 500.0);
        if t.signing == crate::link::signing::SigningMode::Required && t.signing_key_file.is_empty()
        {
            v.fail(
                "telemetry.signing_key_file",
                "signing = \"required\" needs a key file (`quadctl gcs-key new --out FILE`)",
            );
        }
        if t.gcs_system_ids.contains(&0) {
            v.fail("telemetry.gcs_system_ids", "system ids are 1–255");
        }
        v.range(
            "telemetry.armed_max_step_ratio",
            t.armed_max_step_ratio,
            0.0,
            1.0,
        );
        if !(1..=4096).contains(&t.max_frames_per_cycle) {
            v.fail("telemetry.max_frames_per_cycle", "must be 1–4096");
        }
        let lg = &c.logger;
        v.range("logger.poll_hz", lg.poll_hz, 50.0, 2000.0);
        if !(4..=4096).contains(&lg.chunk_kib) {
            v.fail("logger.chunk_kib", "must be 4–4096 KiB");
        }
        if !(2..=1024).contains(&lg.queue_chunks) {
            v.fail("logger.queue_chunks", "must be 2–1024");
        }
        // `[sim]` is checked where the simulator runs (`validate_sim`):
        // a real vehicle's file never fails on the simulator's script.
        v.problems
    }

    /// The checks of `[sim]` (against `[rc]`: the script's sticks), needed
    /// only where the simulated Pixhawk flies (`quadctl fly`, `sim`, the
    /// fault campaign); [`Config::validate`] leaves them out.
    pub fn validate_sim(&self) -> Vec<String> {
        let mut p = self.sim.validate(&self.rc);
        if self.autopilot.firmware == AutopilotFirmware::Px4V1_14
            && self.actuator.backend == OutputBackend::Px4ActuatorTarget
        {
            p.push(
                "actuator.backend = \"px4_actuator_target\": PX4 v1.14 and newer \
                 (autopilot.firmware = \"px4_v1_14\") accept no SET_ACTUATOR_CONTROL_TARGET \
                 (no MAVLink motor commands at all); use actuator.backend = \"px4_rates\""
                    .into(),
            );
        }
        p
    }
}

/// Collects range problems with their key.
#[derive(Default)]
pub(crate) struct Checks {
    pub problems: Vec<String>,
}

/// The simulated Pixhawk is built from these sections.
impl crate::sim::SimParams for Config {
    fn sim(&self) -> &crate::sim::SimConfig {
        &self.sim
    }
    fn vehicle(&self) -> &VehicleConfig {
        &self.vehicle
    }
    fn pwm(&self) -> &PwmConfig {
        &self.pwm
    }
    fn rc(&self) -> &RcConfig {
        &self.rc
    }
    fn mixer(&self) -> &MixerConfig {
        &self.mixer
    }
    fn px4_rate_gains(&self) -> crate::sim::Px4RateGains {
        let a = &self.autopilot;
        crate::sim::Px4RateGains {
            rate_p: a.rate_p,
            rate_i: a.rate_i,
            rate_d: a.rate_d,
            rate_int_lim: a.rate_int_lim,
            rate_d_cutoff_hz: a.rate_d_cutoff_hz,
            thr_mdl_fac: a.thr_mdl_fac,
        }
    }
}

/// Why `pipeline.wait` cannot run with these placements: a spinning stage
/// on its producer's core must have a lower priority than the producer (a
/// SCHED_FIFO spinner of equal or higher priority would hold it off, and the
/// input it spins for could never be produced); `spin` needs each pipeline
/// stage pinned to a core of its own (a stage that never sleeps starves
/// whatever shares its core).
fn wait_placement_problems(p: &PipelineConfig, procs: &ProcessesConfig) -> Vec<String> {
    let chain = [
        ("ingest", &procs.ingest),
        ("estimator", &procs.estimator),
        ("controller", &procs.controller),
        ("actuator", &procs.actuator),
    ];
    let mut out = Vec::new();
    match p.wait {
        WaitConfig::Block => {}
        WaitConfig::SpinThenBlock => {
            for pair in chain.windows(2) {
                let ((pn, prod), (cn, cons)) = (pair[0], pair[1]);
                let shared = prod.core >= 0 && prod.core == cons.core;
                if shared && cons.priority >= prod.priority {
                    out.push(format!(
                        "\"spin_then_block\" needs processes.{cn}.priority below processes.{pn}.priority on their shared core {} (now {} and {})",
                        prod.core, cons.priority, prod.priority
                    ));
                }
            }
        }
        WaitConfig::Spin => {
            for (i, (n, pl)) in chain.iter().enumerate() {
                let shared = chain[..i].iter().find(|(_, o)| o.core == pl.core);
                if pl.core < 0 {
                    out.push(format!(
                        "\"spin\" needs processes.{n}.core set (a core of its own)"
                    ));
                } else if let Some((o, _)) = shared {
                    out.push(format!(
                        "\"spin\" needs a core per stage: processes.{n}.core and processes.{o}.core are both {}",
                        pl.core
                    ));
                }
            }
        }
    }
    out
}

impl Checks {
    pub fn fail(&mut self, key: &str, msg: &str) {
        self.problems.push(format!("{key}: {msg}"));
    }
    pub fn range(&mut self, key: &str, x: f64, lo: f64, hi: f64) {
        if !(x.is_finite() && x >= lo && x <= hi) {
            self.problems.push(format!(
                "{key}: {x} is outside the allowed range [{lo}, {hi}]"
            ));
        }
    }
}

fn parse(text: &str, origin: &str) -> Result<toml::Value, ConfigError> {
    text.parse::<toml::Table>()
        .map(toml::Value::Table)
        .map_err(|e| ConfigError::Syntax {
            origin: origin.into(),
            message: e.to_string(),
        })
}

fn take_base(value: &mut toml::Value, origin: &str) -> Result<Option<String>, ConfigError> {
    let Some(table) = value.as_table_mut() else {
        return Ok(None);
    };
    match table.remove("base") {
        None => Ok(None),
        Some(toml::Value::String(s)) => Ok(Some(s)),
        Some(_) => Err(ConfigError::Key {
            origin: origin.into(),
            key: "base".into(),
            message: "must be a string (a path relative to this file, or \"default\")".into(),
        }),
    }
}

/// The largest configuration file read (the shipped default is ~20 kB).
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

fn read_bounded(path: &Path) -> Result<String, ConfigError> {
    use std::io::Read;
    let read_err = |source| ConfigError::Read {
        path: path.to_path_buf(),
        source,
    };
    let mut bytes = vec![];
    std::fs::File::open(path)
        .and_then(|f| f.take(MAX_CONFIG_BYTES + 1).read_to_end(&mut bytes))
        .map_err(read_err)?;
    if bytes.len() as u64 > MAX_CONFIG_BYTES {
        return Err(read_err(std::io::Error::other(format!(
            "larger than {MAX_CONFIG_BYTES} bytes: not a configuration file"
        ))));
    }
    String::from_utf8(bytes).map_err(|e| {
        read_err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("byte {}: not UTF-8 text", e.utf8_error().valid_up_to()),
        ))
    })
}

fn load_value(path: &Path, depth: usize) -> Result<toml::Value, ConfigError> {
    let origin = path.display().to_string();
    if depth > 8 {
        return Err(ConfigError::Key {
            origin,
            key: "base".into(),
            message: "base files nest deeper than 8 (a cycle?)".into(),
        });
    }
    let text = read_bounded(path)?;
    let mut value = parse(&text, &origin)?;
    match take_base(&mut value, &origin)? {
        None => Ok(value),
        Some(base) => {
            let mut merged = if base == "default" {
                parse(DEFAULT_TOML, "config/default.toml")?
            } else {
                let base_path = path.parent().unwrap_or(Path::new(".")).join(base);
                load_value(&base_path, depth + 1)?
            };
            overlay(&mut merged, value);
            Ok(merged)
        }
    }
}

/// Lays `top` over `base`: tables merge key by key, anything else replaces.
fn overlay(base: &mut toml::Value, top: toml::Value) {
    match (base, top) {
        (toml::Value::Table(b), toml::Value::Table(t)) => {
            for (k, v) in t {
                match b.get_mut(&k) {
                    Some(existing) if existing.is_table() && v.is_table() => overlay(existing, v),
                    _ => {
                        b.insert(k, v);
                    }
                }
            }
        }
        (b, t) => *b = t,
    }
}

fn set_dotted(root: &mut toml::Value, key: &str, value: toml::Value) -> Result<(), String> {
    let mut node = root;
    let parts: Vec<&str> = key.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        let table = node
            .as_table_mut()
            .ok_or_else(|| format!("`{}` is not a table", parts[..i].join(".")))?;
        if i + 1 == parts.len() {
            if !table.contains_key(*part) {
                return Err("unknown key".into());
            }
            table.insert(part.to_string(), value);
            return Ok(());
        }
        node = table
            .get_mut(*part)
            .ok_or_else(|| "unknown key".to_string())?;
    }
    Err("empty key".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_default_loads_and_thesis_toml_has_the_thesis_values() {
        // default.toml flies the extended observer and α = 5.5 (README);
        // everything else there, and all of thesis.toml, is the thesis's
        let d = Config::default_config();
        assert_eq!(d.controller.pd.alpha, 5.5);
        assert!(d.observer.drag_per_s > 0.0);
        let c = Config::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/thesis.toml"))
            .unwrap();
        assert_eq!(c.observer.drag_per_s, 0.0);
        assert!(!c.observer.prefilter_in_gyro_frame && !c.observer.mag_yaw_only);
        assert_eq!(c.observer.output_lead_s, 0.0);
        assert_eq!(
            (d.vehicle.mass_kg, d.sim.aero.rotor_drag_per_s),
            (1.3913, 0.3)
        );
        assert_eq!(c.vehicle.mass_kg, 1.3913);
        assert_eq!(c.vehicle.inertia_kg_m2, [0.0114, 0.0129, 0.0178]);
        assert_eq!(c.vehicle.thrust_coeff, 1.0757e-5);
        assert_eq!(c.vehicle.torque_coeff, 1.6646e-7);
        assert_eq!(c.vehicle.arm_length_m, 0.200);
        assert_eq!(
            [
                c.observer.k1,
                c.observer.k2,
                c.observer.k3,
                c.observer.k4,
                c.observer.kb,
                c.observer.delta
            ],
            [0.8, 0.3, 0.025, 0.01, 30.0, 0.1]
        );
        assert_eq!(c.observer.mag_ref, [0.158177, -0.010346, 0.537342]);
        assert_eq!(
            (c.observer.accel_cutoff_hz, c.observer.mag_cutoff_hz),
            (40.0, 10.0)
        );
        assert_eq!(
            (c.controller.pd.alpha, c.controller.pd.gamma1),
            (4.5, [0.375; 3])
        );
        assert_eq!((c.controller.pid.k1, c.controller.pid.k2), (0.6, 1.5));
        let n = &c.controller.nested;
        assert_eq!((n.k, n.gamma, n.kp, n.kd), (18.0, 2.5, 0.2, 0.001));
        let r = &c.rc;
        assert_eq!(
            (r.pitch.min_us, r.pitch.trim_us, r.pitch.max_us),
            (955, 1500, 2045)
        );
        assert_eq!(
            (r.roll.min_us, r.roll.trim_us, r.roll.max_us),
            (968, 1513, 2062)
        );
        assert_eq!(
            (r.throttle.min_us, r.throttle.trim_us, r.throttle.max_us),
            (971, 971, 2062)
        );
        assert_eq!(
            (r.yaw.min_us, r.yaw.trim_us, r.yaw.max_us),
            (968, 1516, 2062)
        );
        assert_eq!(c.calibration.mag_scale, [0.7215, 0.6998, 0.8479]);
        assert_eq!(
            c.calibration.mag_misalignment_rad,
            [-0.0438, -0.0106, 0.0065]
        );
        assert_eq!(c.calibration.mag_offset, [-0.0033, -0.0350, 0.0393]);
    }

    #[test]
    fn unknown_key_is_named() {
        let text = DEFAULT_TOML.replace("[observer]\n", "[observer]\nk9 = 1.0\n");
        let err = Config::from_toml_str(&text, "t.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("observer") && err.contains("k9"), "{err}");
    }

    #[test]
    fn missing_key_is_named() {
        let text: String = DEFAULT_TOML
            .lines()
            .filter(|l| !l.starts_with("kb "))
            .collect::<Vec<_>>()
            .join("\n");
        let err = Config::from_toml_str(&text, "t.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("observer") && err.contains("kb"), "{err}");
    }

    #[test]
    fn out_of_range_value_is_named() {
        let err = Config::from_toml_str("base = \"default\"\n[observer]\nk3 = 0.001\n", "t.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("observer.k3"), "{err}");
        let err = Config::from_toml_str(
            "base = \"default\"\n[controller.pd]\nalpha = -1.0\n",
            "t.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("controller.pd.alpha"), "{err}");
    }

    #[test]
    fn a_wait_strategy_that_would_starve_a_stage_is_refused() {
        let with = |sets: &[&str]| {
            Config::default_config()
                .with_overrides(&sets.iter().map(|s| s.to_string()).collect::<Vec<_>>())
        };
        // The default placement: the four stages at one priority on core 1.
        let err = with(&["pipeline.wait=\"spin_then_block\""])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("pipeline.wait")
                && err.contains("processes.estimator.priority below processes.ingest.priority"),
            "{err}"
        );
        let chain = [
            "pipeline.wait=\"spin_then_block\"",
            "processes.ingest.priority=84",
            "processes.estimator.priority=83",
            "processes.controller.priority=82",
            "processes.actuator.priority=81",
        ];
        assert_eq!(
            with(&chain).unwrap().pipeline.wait,
            WaitConfig::SpinThenBlock
        );
        let err = with(&["pipeline.wait=\"spin\""]).unwrap_err().to_string();
        assert!(err.contains("a core per stage"), "{err}");
        let own_cores = [
            "pipeline.wait=\"spin\"",
            "processes.ingest.core=0",
            "processes.estimator.core=1",
            "processes.controller.core=2",
            "processes.actuator.core=3",
        ];
        assert_eq!(with(&own_cores).unwrap().pipeline.wait, WaitConfig::Spin);
        let err = with(&["pipeline.spin_window_us=600"])
            .unwrap_err()
            .to_string();
        assert!(err.contains("pipeline.spin_window_us"), "{err}");
    }

    #[test]
    fn the_sim_section_is_checked_by_validate_sim_and_the_simulator() {
        // The loader leaves `[sim]` to the simulator (a real vehicle's file
        // never fails on it); `validate_sim` and the simulator name the key.
        let c = Config::from_toml_str("base = \"default\"\n[sim.imu]\nrate_hz = 20.0\n", "t.toml")
            .unwrap();
        let err = c.validate_sim().join("\n");
        assert!(err.contains("sim.imu.rate_hz"), "{err}");
        assert!(crate::sim::Simulator::new(&c).is_err());
        let c = Config::from_toml_str(
            "base = \"default\"\n[sim]\nfaults = [{ start_s = 1.0, duration_s = 0.0, effect = { kind = \"nan\", sensor = \"gyro\" } }]\n",
            "t.toml",
        )
        .unwrap();
        let err = c.validate_sim().join("\n");
        assert!(err.contains("sim.faults[0].duration_s"), "{err}");
    }

    #[test]
    fn every_file_in_config_loads() {
        fn toml_files(dir: &Path, out: &mut Vec<PathBuf>) {
            for e in std::fs::read_dir(dir).unwrap().flatten() {
                let p = e.path();
                if p.is_dir() {
                    toml_files(&p, out);
                } else if p.extension().is_some_and(|x| x == "toml") {
                    out.push(p);
                }
            }
        }
        let mut files = vec![];
        toml_files(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("../config"),
            &mut files,
        );
        assert!(
            files.iter().any(|f| f.ends_with("companion.toml")),
            "{files:?}"
        );
        for f in &files {
            if let Err(e) = Config::load(f) {
                panic!("{}: {e}", f.display());
            }
        }
    }

    #[test]
    fn wrong_type_is_named() {
        let err = Config::from_toml_str(
            "base = \"default\"\n[vehicle]\nmass_kg = \"heavy\"\n",
            "t.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(err.contains("vehicle.mass_kg"), "{err}");
    }

    #[test]
    fn overlay_replaces_only_given_keys() {
        let c = Config::from_toml_str(
            "base = \"default\"\n[controller]\nkind = \"nested\"\n",
            "t.toml",
        )
        .unwrap();
        assert_eq!(c.controller.kind, ControllerKind::Nested);
        assert_eq!(
            c.controller.pd.alpha,
            Config::default_config().controller.pd.alpha
        );
    }

    #[test]
    fn overrides_by_dotted_key() {
        let c = Config::default_config()
            .with_overrides(&["controller.kind=\"pid\"".into(), "observer.k1=1.5".into()])
            .unwrap();
        assert_eq!(c.controller.kind, ControllerKind::Pid);
        assert_eq!(c.observer.k1, 1.5);
        let err = Config::default_config()
            .with_overrides(&["observer.nope=1".into()])
            .unwrap_err()
            .to_string();
        assert!(err.contains("observer.nope"), "{err}");
    }
}
