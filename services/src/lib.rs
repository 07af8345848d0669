//! The `quadctl` library: the processes (`process`: ingest, estimator,
//! controller and actuator runners, the simulated Pixhawk, telemetry,
//! logger, supervisor, launcher), the fault campaign (`faults`), the
//! reports (`report`: summary, plots, ULog, replay), the BROAD evaluation
//! (`broad`) and the command line (`cli`). The thesis algorithms are pure
//! code in the crates below it: `flight_core` (Chapters 2–6), `flight_sim`
//! (the Chapter 3 vehicle and its sensors), `flight_settings`,
//! `flight_runtime`, `flight_link` and `flight_stages`.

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
