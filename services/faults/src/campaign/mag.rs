//! The magnetometer flights (lockstep): a disturbance against the same
//! flight without it; by (4.5) roll and pitch do not move, yaw does.

use std::time::Duration;

use super::integrity::flight_checks;
use super::options::Options;
use super::setup::{flight_config, spec};
use crate::analysis::{Report, Trial};
use crate::flight::{Flight, FlightError, FlightRecord};
use flight_processes::supervisor::Role;
use flight_sim::{Fault, FaultKind};

/// The estimator's roll/pitch and yaw errors of two lockstep flights, one
/// with a magnetometer disturbance: by (4.5) the magnetometer's correction
/// acts only about û_B, so the disturbance moves yaw but not roll or pitch.
pub fn mag_flights(o: &Options) -> Result<Report, FlightError> {
    let (start_s, dur_s) = (8.0, 3.0);
    let field = [0.0, 0.1, 0.0];
    let fly = |name: &str, disturbed: bool| -> Result<FlightRecord, FlightError> {
        let mut c = flight_config(&o.base, name, true, start_s + dur_s + 0.5);
        if disturbed {
            c.sim.faults = vec![Fault {
                start_s,
                duration_s: dur_s,
                effect: FaultKind::MagDisturbance { field_gauss: field },
            }];
        }
        let mut f = Flight::start(&spec(o, name, c, true, false))?;
        f.pump_until(Duration::from_secs(120), |_| false);
        Ok(f.finish())
    };
    o.say("magnetometer disturbance: two lockstep flights");
    let clean = fly("mag-clean", false)?;
    let dist = fly("mag-disturbed", true)?;
    let c = flight_config(&o.base, "mag", true, 1.0);
    let mut report = flight_checks(&clean, &c);
    report.merge(flight_checks(&dist, &c));
    let base_us = dist
        .status(Role::Sim)
        .and_then(|s| s["clock_base_us"].as_u64())
        .unwrap_or(1_000_000);
    let from = base_us + (start_s * 1e6) as u64;
    let to = base_us + ((start_s + dur_s) * 1e6) as u64;
    // est − truth per axis at each sensor time
    let errs = |r: &FlightRecord| -> std::collections::HashMap<u64, [f64; 3]> {
        let truth: std::collections::HashMap<u64, [f64; 3]> = r
            .data
            .truth
            .iter()
            .map(|t| (t.sim_time_us, t.euler_rad))
            .collect();
        r.data
            .attitude
            .iter()
            .filter(|a| (from..to).contains(&a.trace.sensor_time_us))
            .filter_map(|a| {
                let t = truth.get(&a.trace.sensor_time_us)?;
                Some((
                    a.trace.sensor_time_us,
                    [0, 1, 2]
                        .map(|i| flight_core::math::wrap_pi(a.euler_rad[i] - t[i]).to_degrees()),
                ))
            })
            .collect()
    };
    let (ec, ed) = (errs(&clean), errs(&dist));
    let mut max_d = [0.0f64; 3];
    let mut n = 0;
    for (t, e) in &ed {
        if let Some(c0) = ec.get(t) {
            n += 1;
            for i in 0..3 {
                max_d[i] = max_d[i].max((e[i] - c0[i]).abs());
            }
        }
    }
    let mut t = Trial::new(
        format!("mag disturbance {:.1} G (roll/pitch decoupled)", field[1]),
        0,
    );
    // Detected: the disturbance reached the estimator (yaw moved).
    t.detected = n > 1000 && max_d[2] > 2.0;
    t.recovered = n > 1000 && max_d[0] <= 0.5 && max_d[1] <= 0.5;
    t.detail = format!(
        "{n} samples compared: estimation error changed by roll {:.3}°, pitch {:.3}°, yaw {:.2}°",
        max_d[0], max_d[1], max_d[2]
    );
    report.trials.push(t);
    Ok(report)
}
