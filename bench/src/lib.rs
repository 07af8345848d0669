//! Shared pieces of the benchmarks: the 1 kHz IMU source ([`source`]), the
//! machine's timing floor and the CPU hog ([`floor`]), /proc readings
//! ([`procstat`]) and the baselines the latency harness compares against
//! ([`variants`]).

pub mod floor;
pub mod procstat;
pub mod source;
pub mod variants;
