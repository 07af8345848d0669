//! The samples: plain `#[repr(C)]` data, no pointers, no heap, so iceoryx2
//! can hand them between processes without copying or serializing.
//!
//! Units are in the field names. Frames follow the thesis (NED earth frame,
//! FRD body frame, quaternions scalar first and rotating body vectors into the
//! earth frame, `v_I = R(Q) v_B`, (2.12)).
//!
//! Every sample starts with `layout_version` (checked on receipt) and every
//! sample downstream of the IMU carries the [`Trace`] of the IMU sample it
//! descends from, with each stage's publish time filled in, so latency is
//! computed from the data at any stage.

use iceoryx2::prelude::*;

/// Bumped on every change of any sample's layout. Part of every type name, so
/// processes built from different layouts refuse to share a topic.
pub const LAYOUT_VERSION: u32 = 4;

/// Index of each pipeline stage in [`Trace::hop_ns`].
pub mod hop {
    pub const INGEST: usize = 0;
    pub const ESTIMATOR: usize = 1;
    pub const CONTROLLER: usize = 2;
    pub const ACTUATOR: usize = 3;
    pub const COUNT: usize = 4;
}

/// Provenance of a sample: which IMU sample it descends from, and when each
/// stage published its part. Copied downstream, never re-stamped; each stage
/// fills only its own `hop_ns` slot. Times are `CLOCK_MONOTONIC` ns.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("quad.Trace.v1")]
pub struct Trace {
    /// Sequence number of the originating IMU sample (gapless from the source).
    pub imu_seq: u64,
    /// The autopilot's timestamp of the IMU sample (`HIGHRES_IMU.time_usec`).
    pub sensor_time_us: u64,
    /// When the companion received the IMU sample's bytes (link → ingest).
    pub rx_ns: u64,
    /// Publish time of each stage, indexed by [`hop`]; 0 = not reached.
    pub hop_ns: [u64; hop::COUNT],
}

impl Trace {
    /// Latency from reception at ingest to the publish of stage `stage`, ns.
    pub fn latency_ns(&self, stage: usize) -> Option<u64> {
        let t = *self.hop_ns.get(stage)?;
        (t != 0 && self.rx_ns != 0 && t >= self.rx_ns).then(|| t - self.rx_ns)
    }
}

/// Validity bits of [`ImuSample::valid`].
pub mod imu_valid {
    pub const GYRO: u32 = 1 << 0;
    pub const ACCEL: u32 = 1 << 1;
    pub const MAG: u32 = 1 << 2;
    /// The magnetometer field is a fresh measurement (not repeated).
    pub const MAG_FRESH: u32 = 1 << 3;
    /// Ingest applied the calibration (gyro/accel bias, (4.17)).
    pub const CALIBRATED: u32 = 1 << 4;
    /// [`ImuSample::velocity_ned_m_s`] holds the autopilot's velocity
    /// (validated by ingest; the last one, held between its samples).
    pub const VELOCITY: u32 = 1 << 5;
    /// The velocity is a fresh measurement (not repeated).
    pub const VELOCITY_FRESH: u32 = 1 << 6;
    /// A velocity measurement arrived and ingest rejected it (not finite,
    /// out of range): the estimator stops using the stream.
    pub const VELOCITY_REJECTED: u32 = 1 << 7;
}

/// One IMU measurement as published by ingest (calibrated, validated).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("quad.ImuSample.v2")]
pub struct ImuSample {
    pub layout_version: u32,
    /// [`imu_valid`] bits; a sensor without its bit must not be used.
    pub valid: u32,
    pub trace: Trace,
    /// ω_B of (4.9): body rate, gyro bias not removed by the estimator yet.
    pub gyro_rad_s: [f64; 3],
    /// a_B of (4.10): specific force, ≈ [0, 0, −9.81] at rest, level.
    pub accel_m_s2: [f64; 3],
    /// m_B corrected with (4.17), gauss.
    pub mag_gauss: [f64; 3],
    /// The autopilot's velocity estimate v_N (LOCAL_POSITION_NED), m/s, for
    /// the observer's velocity aiding; valid with [`imu_valid::VELOCITY`].
    pub velocity_ned_m_s: [f64; 3],
}

/// Flag bits of [`RcSample::flags`].
pub mod rc_flags {
    /// At least the four stick channels are present and inside their range.
    pub const VALID: u32 = 1 << 0;
    /// The autopilot or ingest declared RC lost (no frame within the timeout).
    pub const FAILSAFE: u32 = 1 << 1;
    /// The autopilot's latest HEARTBEAT says it is armed
    /// (MAV_MODE_FLAG_SAFETY_ARMED): the controller warns when it is not.
    pub const AUTOPILOT_ARMED: u32 = 1 << 2;
    /// The autopilot disarmed on its own or refused to arm
    /// (`flight_stages::autopilot_cmd`): an armed stack disarms at once.
    pub const AUTOPILOT_DISARMED: u32 = 1 << 3;
    /// This ingest has had a HEARTBEAT from the autopilot, so
    /// AUTOPILOT_ARMED is known (a restarted ingest does not know it until
    /// the next 1 Hz HEARTBEAT).
    pub const AUTOPILOT_STATE_KNOWN: u32 = 1 << 4;
}

/// Switch position of [`RcSample::arm_switch`] / [`RcSample::mode_switch`]
/// when the channel is not configured or not received.
pub const SWITCH_UNKNOWN: u8 = 255;

/// Raw transmitter channels (PPM/PWM µs) as the autopilot received them.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("quad.RcSample.v1")]
pub struct RcSample {
    pub layout_version: u32,
    pub flags: u32,
    /// Counts RC frames published (gapless).
    pub seq: u64,
    /// Autopilot time of the frame (`RC_CHANNELS.time_boot_ms` × 1000).
    pub sensor_time_us: u64,
    pub rx_ns: u64,
    pub publish_ns: u64,
    /// Channel 1.. in µs; 0 = not received.
    pub channels_us: [u16; 18],
    pub channel_count: u8,
    /// 0..=254, 255 = unknown (MAVLink convention).
    pub rssi: u8,
    /// 0 = off, 1 = on, [`SWITCH_UNKNOWN`].
    pub arm_switch: u8,
    /// Position 0, 1, 2, or [`SWITCH_UNKNOWN`].
    pub mode_switch: u8,
}

pub use flight_core::flags::attitude_status;

/// The observer's output (4.7)/(4.8), one per IMU sample (or watchdog tick).
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("quad.AttitudeSample.v1")]
pub struct AttitudeSample {
    pub layout_version: u32,
    pub status: u32,
    pub trace: Trace,
    /// Q̂ = [η, q], body → NED.
    pub q: [f64; 4],
    /// b̂ of (4.8).
    pub gyro_bias_rad_s: [f64; 3],
    /// ω_B − b̂: the rate the controllers use.
    pub rate_rad_s: [f64; 3],
    /// Roll, pitch, yaw of Q̂ by (2.10).
    pub euler_rad: [f64; 3],
    /// The integration step used this cycle.
    pub dt_s: f64,
    /// IMU rate seen by the estimator (moving average).
    pub imu_rate_hz: f64,
    /// Cumulative count of watchdog deadlines that fired without a sample.
    pub missed_deadlines: u64,
    /// Cumulative count of rejected IMU samples.
    pub rejected_samples: u64,
}

pub use flight_core::flags::controller_id;

/// Flag bits of [`ControlSample::flags`].
pub mod control_flags {
    pub const ARMED: u32 = 1 << 0;
    /// Integrators are running this cycle (airborne, armed, input valid).
    pub const INTEGRATING: u32 = 1 << 1;
    /// An integrator sits at its anti-windup limit.
    pub const INTEGRATOR_LIMITED: u32 = 1 << 2;
    /// The mixer could not realise the command exactly.
    pub const OUTPUT_SATURATED: u32 = 1 << 3;
    /// The attitude input was flagged degraded.
    pub const INPUT_DEGRADED: u32 = 1 << 4;
    /// The attitude input was invalid: the command is the safe zero-torque one.
    pub const INPUT_INVALID: u32 = 1 << 5;
    /// No valid RC: thrust and references come from the RC-loss policy.
    pub const RC_LOST: u32 = 1 << 6;
    /// Armed, but the autopilot that passes the motor commands through
    /// (ArduPilot's RC override with `link.arm_autopilot`) does not report
    /// itself armed yet: zero thrust and torque, the actuator sends the
    /// disarmed pulse.
    pub const AWAITING_AUTOPILOT: u32 = 1 << 7;
    /// A (re)started controller held this command until it heard the
    /// actuator's arm state (its resume gate): zero torque, INPUT_INVALID.
    /// Recorded so that a replay of the log applies the same gate.
    pub const RESUME_PENDING: u32 = 1 << 8;
}

/// The controller's command: body torque and collective thrust.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("quad.ControlSample.v1")]
pub struct ControlSample {
    pub layout_version: u32,
    pub flags: u32,
    pub trace: Trace,
    /// τ = [τ_φ, τ_θ, τ_ψ], N·m.
    pub torque_nm: [f64; 3],
    /// 𝒯, N.
    pub thrust_n: f64,
    /// Q_d, body → NED.
    pub q_desired: [f64; 4],
    /// φ_d, θ_d, ψ_d of (5.2)–(5.4).
    pub euler_desired_rad: [f64; 3],
    /// The integral terms' torque contribution (PID-like, nested outer loop).
    pub integral: [f64; 3],
    pub controller_id: u32,
    /// Why the stack is not armed although the pilot or the autopilot may
    /// think it is: [`arm_notice`] bits, 0 when there is nothing to say.
    pub arm_notices: u32,
    /// ω_d of (6.19), the outer loop's body-rate setpoint (nested law; zero
    /// for the others); `actuator.backend = "px4_rates"` sends it.
    pub rate_setpoint_rad_s: [f64; 3],
    /// `rx_ns` of the newest RC sample the controller had applied (0: none
    /// yet). An RC frame read with the IMU frame may reach the controller
    /// before or after that IMU sample's attitude; replay applies the same
    /// frames as the flight from this, not from the times.
    pub rc_rx_ns: u64,
    /// The [`ParamSample::revision`] the command was computed with (0: the
    /// configuration's): a change polled just before or after a cycle is
    /// replayed where the flight took it.
    pub params_revision: u64,
}

/// Bits of [`ControlSample::arm_notices`]: conditions the pilot is told
/// about (STATUSTEXT, log, status file) until they are resolved.
pub mod arm_notice {
    /// The arm switch is on but no off → on edge was seen since start or
    /// since the last disarm: switch it off and on again.
    pub const SWITCH_ON_NO_EDGE: u32 = 1 << 0;
    /// An arm request was refused: throttle not low.
    pub const REFUSED_THROTTLE_HIGH: u32 = 1 << 1;
    /// An arm request was refused: the estimate is not valid.
    pub const REFUSED_ATTITUDE_INVALID: u32 = 1 << 2;
    /// An arm request was refused: the IMU stream is below its rate.
    pub const REFUSED_IMU_RATE_LOW: u32 = 1 << 3;
    /// An arm request was refused: the estimator is still converging.
    pub const REFUSED_CONVERGING: u32 = 1 << 4;
    /// An arm request was refused: the IMU has no vehicle calibration.
    pub const REFUSED_NOT_CALIBRATED: u32 = 1 << 5;
    /// The autopilot reports itself armed while the stack is disarmed: the
    /// motors get the disarmed command.
    pub const AUTOPILOT_ARMED_STACK_DISARMED: u32 = 1 << 6;
    /// Every bit, with the text the pilot is told.
    pub const ALL: [(u32, &str); 7] = [
        (
            SWITCH_ON_NO_EDGE,
            "Arming needs the arm switch off, then on",
        ),
        (REFUSED_THROTTLE_HIGH, "Arming refused: throttle not low"),
        (
            REFUSED_ATTITUDE_INVALID,
            "Arming refused: attitude estimate not valid",
        ),
        (
            REFUSED_IMU_RATE_LOW,
            "Arming refused: IMU stream below its rate",
        ),
        (
            REFUSED_CONVERGING,
            "Arming refused: estimator still converging",
        ),
        (
            REFUSED_NOT_CALIBRATED,
            "Arming refused: IMU not calibrated (quadctl calibrate)",
        ),
        (
            AUTOPILOT_ARMED_STACK_DISARMED,
            "Autopilot armed but the companion is not: motors off",
        ),
    ];
}

pub use flight_core::flags::actuator_flags;

/// The actuator's safe-state policy stage, [`ActuatorSample::safe_state`].
pub mod safe_state {
    /// Normal operation: the controller's command is applied.
    pub const NOMINAL: u32 = 0;
    /// Input stale or invalid: holding the last good command briefly.
    pub const HOLD: u32 = 1;
    /// Ramping the collective down to idle, zero torque.
    pub const RAMP_DOWN: u32 = 2;
    /// Motors at PWM minimum, disarmed until re-armed from the ground.
    pub const DISARMED: u32 = 3;
}

/// What the actuator commanded, after mixer and PWM mapping.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("quad.ActuatorSample.v1")]
pub struct ActuatorSample {
    pub layout_version: u32,
    pub flags: u32,
    pub trace: Trace,
    /// ϖ_i, motor order of the mixer (PX4 Quad X).
    pub motor_rad_s: [f64; 4],
    /// P_i of (5.5), always inside [PWM_min, PWM_max].
    pub pwm_us: [u16; 4],
    pub safe_state: u32,
    /// How long the link write of this command took, ns (so latency can be
    /// read both at "command sent" and at "command ready").
    pub write_ns: u32,
    /// Motor commands sent to the autopilot so far.
    pub commands_sent: u64,
    /// Commands the link refused so far.
    pub send_failures: u64,
}

/// Flag bits of [`ReadbackSample::flags`].
pub mod readback_flags {
    /// Every motor output lies within tolerance of what was commanded.
    pub const MATCH: u32 = 1 << 0;
    /// At least one output differs from every command of the alignment window.
    pub const MISMATCH: u32 = 1 << 1;
    /// The mismatch has lasted `actuator.readback_warn_ms`: a warning.
    pub const WARNING: u32 = 1 << 2;
    /// The mismatch has lasted `actuator.readback_failsafe_ms`: the
    /// actuator must enter its failsafe (ramp down, disarm).
    pub const FAILSAFE: u32 = 1 << 3;
    /// Not enough command history to compare yet (start-up, reconnect).
    pub const NO_HISTORY: u32 = 1 << 4;
}

/// Ingest's comparison of the autopilot's SERVO_OUTPUT_RAW with the motor
/// commands the actuator sent, one per SERVO_OUTPUT_RAW received.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("quad.ReadbackSample.v1")]
pub struct ReadbackSample {
    pub layout_version: u32,
    /// [`readback_flags`] bits.
    pub flags: u32,
    /// Counts SERVO_OUTPUT_RAW messages compared (gapless).
    pub seq: u64,
    /// Autopilot time of the outputs (SERVO_OUTPUT_RAW.time_usec widened to 64 bits), µs.
    pub servo_time_us: u64,
    /// When ingest received the message (`CLOCK_MONOTONIC`), ns.
    pub rx_ns: u64,
    /// How long (autopilot time) the current mismatch has lasted, µs (0: none).
    pub mismatch_us: u64,
    /// Outputs 1–8 as reported, µs.
    pub outputs_us: [u16; 8],
    /// Envelope of the commands in the alignment window, per motor, µs.
    pub commanded_min_us: [u16; 4],
    pub commanded_max_us: [u16; 4],
    /// Largest distance of an output from its envelope, µs.
    pub max_error_us: u32,
    /// Bit i set: motor i + 1 is outside its envelope.
    pub mismatched_motors: u32,
}

/// Flag bits of [`TruthSample::flags`].
pub mod truth_flags {
    pub const ON_GROUND: u32 = 1 << 0;
    pub const ARMED: u32 = 1 << 1;
    /// Offboard-loss failsafe active in the autopilot.
    pub const OFFBOARD_LOST: u32 = 1 << 2;
}

/// The simulated Pixhawk's ground truth, one per IMU sample it sent.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("quad.TruthSample.v1")]
pub struct TruthSample {
    pub layout_version: u32,
    pub flags: u32,
    /// `HIGHRES_IMU` sequence this truth belongs to (matches [`Trace::imu_seq`]).
    pub imu_seq: u64,
    /// Simulation time, equal to the IMU sample's `time_usec`.
    pub sim_time_us: u64,
    pub publish_ns: u64,
    /// True Q, body → NED.
    pub q: [f64; 4],
    pub rate_rad_s: [f64; 3],
    pub euler_rad: [f64; 3],
    /// Position of the body origin in NED, m (z < 0 is above the ground).
    pub position_m: [f64; 3],
    pub velocity_m_s: [f64; 3],
    pub motor_rad_s: [f64; 4],
    /// The gyro bias the simulated sensor applied (to score b̂).
    pub gyro_bias_rad_s: [f64; 3],
}

/// The controller's airborne flag for the estimator's rotor-drag model
/// (armed, thrust above `controller.airborne_thrust_ratio` · m g, valid
/// input: `control_flags::INTEGRATING`). Published when it changes and every
/// [`AIRBORNE_REPEAT`] commands (a restarted estimator gets it within 0.1 s),
/// so the estimator's read in a cycle where nothing changed is the topic's
/// doorbell, not the command topic changing every cycle.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("quad.AirborneSample.v1")]
pub struct AirborneSample {
    pub layout_version: u32,
    /// 1: airborne, 0: on the ground or disarmed.
    pub airborne: u32,
    /// The trace of the command that set it.
    pub trace: Trace,
}

/// Commands between two repeats of an unchanged [`AirborneSample`].
pub const AIRBORNE_REPEAT: u64 = 100;

/// What an [`AutopilotSample`] reports (bits of `event`).
pub mod autopilot_events {
    /// The autopilot's HEARTBEAT changed: its type, mode, state or armed flag.
    pub const HEARTBEAT: u32 = 1;
    /// A COMMAND_ACK came (`command`, `command_result`).
    pub const COMMAND_ACK: u32 = 2;
    /// A STATUSTEXT came (`severity`, `text`).
    pub const STATUSTEXT: u32 = 4;
}

/// Longest STATUSTEXT kept: MAVLink's 50 characters, NUL-padded to 52 (the sample is 128 bytes).
pub const AUTOPILOT_TEXT_LEN: usize = 52;

/// The autopilot's state as ingest sees it, published by ingest when it
/// changes (a HEARTBEAT with another mode, state or armed flag) and for each
/// COMMAND_ACK and STATUSTEXT, so the flight log holds what the autopilot
/// said and did beside what the stack did. Rare: never on the 1 kHz path's
/// critical hop. History 1: a restarted logger gets the current state.
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[type_name("quad.AutopilotSample.v1")]
pub struct AutopilotSample {
    pub layout_version: u32,
    /// Why it was published: [`autopilot_events`] bits.
    pub event: u32,
    /// Counts ingest's autopilot samples from 1 (a gap: a reader missed one).
    pub seq: u64,
    /// The autopilot's time of the latest IMU sample when it came, µs (the
    /// flight log's clock; 0 before the first IMU sample).
    pub sensor_time_us: u64,
    pub rx_ns: u64,
    pub publish_ns: u64,
    /// The latest HEARTBEAT: MAV_AUTOPILOT (0 before the first), MAV_TYPE,
    /// base_mode bits, custom_mode, MAV_STATE, armed (1) or not (0).
    pub autopilot: u32,
    pub vehicle_type: u32,
    pub base_mode: u32,
    pub custom_mode: u32,
    pub system_status: u32,
    pub armed: u32,
    /// The latest COMMAND_ACK: MAV_CMD and MAV_RESULT (0/0 before the first).
    pub command: u32,
    pub command_result: u32,
    /// The latest STATUSTEXT: MAV_SEVERITY and its text, NUL-padded.
    pub severity: u32,
    pub text: [u8; AUTOPILOT_TEXT_LEN],
}

impl Default for AutopilotSample {
    fn default() -> Self {
        Self {
            layout_version: LAYOUT_VERSION,
            event: 0,
            seq: 0,
            sensor_time_us: 0,
            rx_ns: 0,
            publish_ns: 0,
            autopilot: 0,
            vehicle_type: 0,
            base_mode: 0,
            custom_mode: 0,
            system_status: 0,
            armed: 0,
            command: 0,
            command_result: 0,
            severity: 0,
            text: [0; AUTOPILOT_TEXT_LEN],
        }
    }
}

impl AutopilotSample {
    /// `text` up to its first NUL (lossy UTF-8).
    pub fn text_str(&self) -> std::borrow::Cow<'_, str> {
        let end = self
            .text
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(self.text.len());
        String::from_utf8_lossy(&self.text[..end])
    }
}

/// The live-tunable parameters (gains, limits, prefilter cutoffs, the
/// controller kind), published by the telemetry process whenever a ground
/// station changes one; the controller and the estimator apply each new
/// sample within one cycle. History 1: a restarted stage gets the current
/// values. The names the ground station sees are in `flight_settings::params`.
#[repr(C)]
#[derive(Debug, Clone, Copy, Default, PartialEq, ZeroCopySend)]
#[type_name("quad.ParamSample.v1")]
pub struct ParamSample {
    pub layout_version: u32,
    /// The law to fly, a [`controller_id`] value.
    pub controller_kind: u32,
    /// 0 = the configuration's values; +1 per accepted change.
    pub revision: u64,
    /// When the telemetry process published it (`CLOCK_MONOTONIC`), ns.
    pub publish_ns: u64,
    /// `controller.torque_limit_nm`.
    pub torque_limit_nm: [f64; 3],
    /// (6.10)/(6.11): α, diag(Γ1).
    pub pd_alpha: f64,
    pub pd_gamma1: [f64; 3],
    /// (6.13)/(6.14): α, diag(Γ1), k1, k2, anti-windup limit (N·m).
    pub pid_alpha: f64,
    pub pid_gamma1: [f64; 3],
    pub pid_k1: f64,
    pub pid_k2: f64,
    pub pid_integral_limit_nm: f64,
    /// (6.19)–(6.21): K, Γ, K_p, K_d, derivative filter, limits.
    pub nested_k: f64,
    pub nested_gamma: f64,
    pub nested_kp: f64,
    pub nested_kd: f64,
    pub nested_derivative_cutoff_hz: f64,
    pub nested_integral_limit_rad_s: f64,
    pub nested_rate_limit_rad_s: f64,
    /// (4.18): k1–k4, k_b, Δ (rad/s).
    pub observer_k: [f64; 4],
    pub observer_kb: f64,
    pub observer_delta: f64,
    /// Section 4.3 prefilters.
    pub observer_accel_cutoff_hz: f64,
    pub observer_mag_cutoff_hz: f64,
}
