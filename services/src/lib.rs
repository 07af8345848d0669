//! The flight library: the thesis algorithms as pure code (no I/O, no
//! allocation inside a step), and around them what the processes need.
//!
//! By thesis chapter:
//! - [`math`]: attitude representations, Chapter 2;
//! - [`model`]: the quadrotor model and rotor allocation, Chapter 3;
//! - [`identification`]: thrust/torque coefficients and bifilar-pendulum inertia, Section 3.2;
//! - [`estimation`]: the nonlinear observer, prefilters and sensor calibration, Chapter 4;
//! - [`control`]: RC mapping, the three attitude controllers, mixer and PWM, Chapters 5–6;
//!
//! and for the processes:
//! - [`config`]: the strict TOML configuration;
//! - [`sim`]: the simulated Pixhawk's plant and sensors (pure, stepped by its process).

pub mod broad;
pub mod cli;
pub mod config;
pub mod error;
pub mod faults;
pub mod io;
pub mod params;
pub mod process;
pub mod progress;
pub mod report;
pub mod runtime;
pub mod stages;

// The thesis math lives in `flight_core` (services/core); its modules keep
// their paths here.
pub use flight_core::{control, estimation, identification, math, model};
// The MAVLink link is `flight_link` (services/link).
pub use flight_link as link;
// The simulated vehicle is `flight_sim` (services/sim).
pub use flight_sim as sim;
