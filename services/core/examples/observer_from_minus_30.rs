//! The nonlinear observer (4.1)–(4.8) alone, as Section 4.3 runs it: the
//! vehicle at rest and level, the estimate started at −30° roll, pitch and
//! yaw, noise-free sensors at 1 kHz; prints the estimated Euler angles once
//! a second. Only `flight_core` (the pure math), no configuration file:
//!
//! ```sh
//! cargo run -p flight_core --example observer_from_minus_30 [seconds]
//! ```

use flight_core::estimation::{AttitudeEstimator, Gains, ObserverSettings, Robustness};
use flight_core::math::{Quat, Vec3};

/// m_I of Section 4.3 (NED, gauss).
const M_I: [f64; 3] = [0.158177, -0.010346, 0.537342];
const G: f64 = 9.81;

fn main() {
    let seconds: f64 = match std::env::args().nth(1).map(|s| s.parse()) {
        None => 10.0,
        Some(Ok(s)) if s > 0.0 && s <= 3600.0 => s,
        Some(_) => {
            eprintln!("usage: observer_from_minus_30 [seconds in (0, 3600]]");
            std::process::exit(2);
        }
    };
    // The thesis observer: gains (4.18), the Section 4.3 prefilters
    // (40 Hz accelerometer, 10 Hz magnetometer), no extension.
    let settings = ObserverSettings {
        gains: Gains::THESIS,
        mag_ref: Vec3::from(M_I),
        initial_bias_rad_s: Vec3::zeros(),
        accel_cutoff_hz: 40.0,
        mag_cutoff_hz: 10.0,
        mag_max_age_s: 0.1,
        gravity_m_s2: G,
        robust: Robustness::default(),
    };
    let mut est =
        AttitudeEstimator::from_settings(settings).expect("the thesis settings are valid");
    let a = (-30.0f64).to_radians();
    est.reset(&Quat::from_euler(a, a, a), &Vec3::zeros());

    let (gyro, accel, mag) = (Vec3::zeros(), Vec3::new(0.0, 0.0, -G), Vec3::from(M_I));
    let dt = 1e-3;
    println!("   t s    roll °   pitch °     yaw °");
    for k in 1..=(seconds * 1000.0).round() as u64 {
        let e = est.update(&gyro, Some(&accel), Some(&mag), dt);
        if k % 1000 == 0 {
            let [r, p, y] = e.q.to_euler().map(f64::to_degrees);
            println!("{:6.1} {r:9.3} {p:9.3} {y:9.3}", k as f64 * dt);
        }
    }
}
