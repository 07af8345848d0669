//! The velocity-aiding flight (lockstep): the simulated Pixhawk streams its
//! velocity (LOCAL_POSITION_NED) and the observer uses it
//! (`observer.velocity_*`); the stream stops, jumps and carries NaN. Each
//! fault turns the aiding off and is said once in the estimator's log; the
//! stream good again turns it back on; every motor command stays inside its
//! limits and the estimate within bounds.

use std::time::Duration;

use ipc_types::attitude_status;

use super::integrity::flight_checks;
use super::options::Options;
use super::setup::{flight_config, spec};
use crate::analysis::{Report, Trial};
use crate::flight::{Flight, FlightError};
use flight_processes::supervisor::Role;
use flight_sim::{Fault, FaultKind, SensorKind};

/// (row, start s, duration s, fault, the reason the estimator logs).
fn cases() -> [(&'static str, f64, f64, FaultKind, &'static str); 3] {
    use FaultKind::*;
    use SensorKind::Velocity;
    [
        (
            "velocity: stream stops 0.5 s",
            8.0,
            0.5,
            Dropout { sensor: Velocity },
            "velocity stale",
        ),
        (
            "velocity: jumps 5 m/s",
            10.0,
            0.1,
            Spikes {
                sensor: Velocity,
                magnitude: 5.0,
                probability: 1.0,
            },
            "velocity jumped",
        ),
        (
            "velocity: NaN",
            12.0,
            0.2,
            Nan { sensor: Velocity },
            "velocity invalid",
        ),
    ]
}

pub fn velocity_flight(o: &Options) -> Result<Report, FlightError> {
    let mut c = flight_config(&o.base, "velocity", true, 14.5);
    c.observer.velocity_observer_rad_s = 2.0;
    c.link.velocity_stream_hz = 30.0;
    c.sim.faults = cases()
        .iter()
        .map(|(_, start_s, duration_s, effect, _)| Fault {
            start_s: *start_s,
            duration_s: *duration_s,
            effect: *effect,
        })
        .collect();
    o.say("velocity aiding: a lockstep flight, the stream stops, jumps, carries NaN");
    let mut f = Flight::start(&spec(o, "velocity", c.clone(), true, false))?;
    f.pump_until(Duration::from_secs(120), |_| false);
    let rec = f.finish();
    let mut report = flight_checks(&rec, &c);
    let log =
        std::fs::read_to_string(o.dir.join("velocity").join("estimator.log")).unwrap_or_default();
    let base_us = rec
        .status(Role::Sim)
        .and_then(|s| s["clock_base_us"].as_u64())
        .unwrap_or(1_000_000);
    let at = |s: f64| base_us + (s * 1e6) as u64;
    // aided share of the estimates in [from, to) sim seconds
    let aided = |from: f64, to: f64| {
        let w: Vec<_> = rec
            .data
            .attitude
            .iter()
            .filter(|a| (at(from)..at(to)).contains(&a.trace.sensor_time_us))
            .collect();
        let n = w
            .iter()
            .filter(|a| a.status & attitude_status::VELOCITY_AIDED != 0)
            .count();
        (n, w.len())
    };
    let (before, before_n) = aided(6.0, 8.0);
    for (name, start_s, duration_s, _, reason) in cases() {
        let mut t = Trial::new(name, 0);
        let said = log
            .matches(&format!("velocity aiding off ({reason}"))
            .count();
        let (during, _) = aided(start_s + 0.25, start_s + duration_s);
        let end = start_s + duration_s;
        let (after, after_n) = aided(end + 1.0, end + 1.5);
        t.detected = said == 1 && (duration_s < 0.25 || during == 0);
        t.recovered = after_n > 0 && after == after_n;
        t.lost_unit = "messages";
        t.detail = format!(
            "said {said}× ({reason}); aided before {before}/{before_n}, {:.0}% 1–1.5 s after",
            100.0 * after as f64 / after_n.max(1) as f64
        );
        report.trials.push(t);
    }
    Ok(report)
}
