//! Shared pieces of the benchmarks: the 1 kHz IMU source ([`source`]), the
//! machine's timing floor and the CPU hog ([`floor`]), /proc readings
//! ([`procstat`]), the baselines the latency harness compares against
//! ([`variants`]) and the machine's IPC floor, the bare relay ([`relay`]).

pub mod floor;
pub mod procstat;
pub mod relay;
pub mod source;
pub mod variants;
