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
pub mod error;
pub mod faults;
pub mod io;
pub mod logging;
pub mod process;
pub mod progress;
pub mod report;

// The thesis math lives in `flight_core` (services/core); its modules keep
// their paths here.
pub use flight_core::{control, estimation, identification, math, model};
// The MAVLink link is `flight_link` (services/link).
pub use flight_link as link;
// The simulated vehicle is `flight_sim` (services/sim).
pub use flight_sim as sim;
// The configuration and live parameters are `flight_settings`
// (services/settings), the run-time pieces `flight_runtime`
// (services/runtime), the stages `flight_stages` (services/stages).
pub use flight_runtime as runtime;
pub use flight_settings::{config, params};
pub use flight_stages as stages;
