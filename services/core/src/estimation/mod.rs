//! Chapter 4: attitude estimation.
//!
//! - [`observer`]: the nonlinear observer (4.1)–(4.8) in quaternion form;
//! - [`estimator`]: [`AttitudeEstimator`], the per-IMU-sample object
//!   (prefilters, observer, optional robustness extensions) the estimator
//!   process calls;
//! - [`aiding`]: the autopilot's velocity in place of the drag model
//!   under sustained acceleration;
//! - [`filters`]: the low-pass prefilters of Section 4.3;
//! - [`initial`]: Q̂(0) from one accelerometer + magnetometer sample;
//! - [`calibration`]: Section 4.2 (gyro/accel bias at rest, the magnetometer
//!   model (4.11) fitted by (4.13)–(4.15), the correction (4.17));
//!
//! (The offline evaluation against the BROAD recordings, which reads files,
//! is `services::broad`.)
//!
//! Everything here is pure: no I/O, and no allocation in the per-sample
//! steps.

pub mod aiding;
pub mod calibration;
pub mod estimator;
pub mod filters;
pub mod initial;
pub mod mag_field;
pub mod observer;

#[cfg(test)]
mod tests;

pub use calibration::{
    distortion_matrix, fit_magnetometer, AccelBiasCalibration, CalibrationError,
    GyroBiasCalibration, MagCalibration, MagCorrection,
};
pub use estimator::{AttitudeEstimator, Estimate, MagInput, ObserverSettings, Robustness};
pub use filters::LowPass3;
pub use initial::{initial_attitude, InitialAttitudeError};
pub use observer::{Gains, Observer, ObserverError};
