//! The `quadctl` command line (`cli`) and the BROAD evaluation (`broad`),
//! on top of the crates that do the work: `flight_processes` (the pipeline's
//! processes, the simulated Pixhawk, the supervisor and launcher),
//! `flight_faults` (the fault campaign) and `flight_report` (summary,
//! plots, ULog, replay). The thesis algorithms are pure code further down:
//! `flight_core` (Chapters 2–6), `flight_sim` (the Chapter 3 vehicle and
//! its sensors), `flight_settings`, `flight_runtime`, `flight_link` and
//! `flight_stages`.

pub mod broad;
pub mod cli;
