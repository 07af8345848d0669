//! Status bits the math produces and the samples carry
//! (`ipc_types` re-exports them beside the sample types): the observer sets
//! BIAS_SATURATED / MAG_UNUSED / ACCEL_UNUSED, the mixer SATURATED /
//! YAW_REDUCED; the processes set the rest.

/// Status bits of `ipc_types::AttitudeSample::status`.
pub mod attitude_status {
    /// The estimate may be used to fly.
    pub const VALID: u32 = 1 << 0;
    /// This cycle had no IMU sample in time: propagated on the last gyro.
    pub const DEGRADED: u32 = 1 << 1;
    /// The last IMU sample was rejected (NaN, out of range, time going back).
    pub const INPUT_REJECTED: u32 = 1 << 2;
    /// ‖b̂‖ reached Δ of sat_Δ (4.4).
    pub const BIAS_SATURATED: u32 = 1 << 3;
    /// The magnetometer correction was not applied this cycle.
    pub const MAG_UNUSED: u32 = 1 << 4;
    /// The accelerometer correction was not applied this cycle.
    pub const ACCEL_UNUSED: u32 = 1 << 5;
    /// The observer (re)started recently; transients are expected.
    pub const CONVERGING: u32 = 1 << 6;
    /// The IMU stream fell below `estimator.min_rate_fraction` of its rate
    /// (or has not yet proven it): VALID is withheld until the stream has
    /// been back at `estimator.arm_rate_fraction` for `estimator.rate_recover_s`.
    pub const IMU_STARVED: u32 = 1 << 7;
    /// The last rate window was below `estimator.arm_rate_fraction` of the
    /// configured rate: no arming (set whenever IMU_STARVED is).
    pub const IMU_RATE_LOW: u32 = 1 << 8;
    /// The IMU samples come without a vehicle calibration (Section 4.2):
    /// no arming.
    pub const UNCALIBRATED: u32 = 1 << 9;
    /// The estimator held the vehicle airborne this cycle (the controller's
    /// flag it last read: the rotor-drag model may run, the rest bias may
    /// not). Logged so `quadctl replay` takes the flag at the same cycle.
    pub const AIRBORNE: u32 = 1 << 10;
    /// The autopilot's velocity took the linear acceleration out of the
    /// accelerometer this cycle (`observer.velocity_observer_rad_s`).
    pub const VELOCITY_AIDED: u32 = 1 << 11;
    /// The velocity aiding is configured but out of use since its last fault
    /// (one bit: stale, jumped, invalid), until the stream is good again.
    pub const VELOCITY_STALE: u32 = 1 << 12;
    pub const VELOCITY_JUMPED: u32 = 1 << 13;
    pub const VELOCITY_INVALID: u32 = 1 << 14;
}

/// Flag bits of `ipc_types::ActuatorSample::flags`.
pub mod actuator_flags {
    pub const ARMED: u32 = 1 << 0;
    /// A motor was limited to [ϖ_min, ϖ_max] by the mixer.
    pub const SATURATED: u32 = 1 << 1;
    /// The yaw torque was reduced to keep roll/pitch authority.
    pub const YAW_REDUCED: u32 = 1 << 2;
    /// The command was not sent (link error); counted.
    pub const SEND_FAILED: u32 = 1 << 3;
    /// The input was stale or invalid: a safe-state command was sent.
    pub const FAILSAFE: u32 = 1 << 4;
}

/// Controller ids of `ipc_types::ControlSample::controller_id`.
pub mod controller_id {
    pub const PD_LIKE: u32 = 0;
    pub const PID_LIKE: u32 = 1;
    pub const NESTED: u32 = 2;
}
