//! The stack's settings: the strict TOML configuration composed from every
//! section ([`config`]: the math's own parameter structs from `flight_core`,
//! the simulated vehicle's from `flight_sim`, the link, the pipeline and the
//! processes), overlays and `--set`, one range check per section; and the
//! live parameters ([`params`]) with name, key, unit and range, as the
//! ground station reads and sets them.

pub mod config;
pub mod params;

// The crates whose sections the configuration holds, by the paths the
// modules use.
