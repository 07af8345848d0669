//! The thesis math as pure code: no I/O, no allocation inside a step, no
//! dependency beyond nalgebra, thiserror and rustfft (serde only with the
//! `serde` feature). The same code runs live, in the simulated Pixhawk and in
//! offline replay.
//!
//! By thesis chapter:
//! - [`math`]: attitude representations, Chapter 2;
//! - [`model`]: the quadrotor model and rotor allocation, Chapter 3;
//! - [`identification`]: thrust/torque coefficients and bifilar-pendulum
//!   inertia, Section 3.2;
//! - [`estimation`]: the nonlinear observer, prefilters and sensor
//!   calibration, Chapter 4;
//! - [`control`]: RC mapping, the three attitude controllers, mixer and PWM,
//!   Chapters 5–6;
//!
//! and [`config`], the parameter structs they take; [`flags`], the status
//! bits they set.

pub mod config;
pub mod control;
pub mod estimation;
pub mod flags;
pub mod identification;
pub mod math;
pub mod model;

#[cfg(test)]
mod test_config;
