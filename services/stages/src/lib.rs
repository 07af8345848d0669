//! The pipeline's stages as plain code, copper-rs style: each declares its
//! input and output sample types and a `process` step, propagates the
//! source's [`ipc_types::Trace`] and never re-stamps it. The processes wrap
//! them in wait loops; the benchmark's in-process baseline and the tests
//! chain them directly.
//!
//! | stage | in | out |
//! |---|---|---|
//! | [`ingest`] | HIGHRES_IMU, RC_CHANNELS | `ImuSample`, `RcSample` |
//! | [`estimator`] | `ImuSample` | `AttitudeSample` |
//! | [`controller`] | `AttitudeSample`, `RcSample` | `ControlSample` |
//! | [`actuator`] | `ControlSample` | motor command, `ActuatorSample` |
//! | [`autopilot_state`] | HEARTBEAT, COMMAND_ACK, STATUSTEXT | `AutopilotSample` (the flight log's autopilot state) |
//! | [`readback`] | SERVO_OUTPUT_RAW, `ActuatorSample` | `ReadbackSample` |
//! | [`rate_target`] | `ActuatorSample`, `ControlSample` | SET_ATTITUDE_TARGET body rates + thrust (`px4_rates`) |

// The math, settings and link by the paths the stages use.

pub mod actuator;
pub mod autopilot_cmd;
pub mod autopilot_state;
pub mod controller;
pub mod estimator;
pub mod imu_rate;
pub mod ingest;
pub mod ingest_session;
pub mod link_watch;
pub mod rate_target;
pub mod readback;
#[cfg(test)]
mod starve_tests;
