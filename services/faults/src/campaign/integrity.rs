//! The checks every flight's report carries: commands sent and pulses
//! applied inside [PWM_min, PWM_max] and panics ([`flight_checks`]), and the
//! sample sanity counts the trials use (bogus IMU samples, non-finite
//! attitudes, IMU samples lost on the way).

use ipc_types::{imu_valid, AttitudeSample, ImuSample};

use crate::analysis::{out_of_range, Report};
use crate::flight::{FlightData, FlightRecord};
use flight_processes::supervisor::EventKind;
use flight_settings::config::Config;

/// The flight-wide checks: commands sent and pulses applied in range, panics.
pub fn flight_checks(rec: &FlightRecord, c: &Config) -> Report {
    let lo = c.pwm.disarmed_us.min(c.pwm.min_us);
    let hi = c.pwm.max_us;
    let mut r = Report {
        commands_checked: rec.data.actuator.len() as u64,
        commands_out_of_range: out_of_range(&rec.data.actuator, 0, u64::MAX, lo, hi),
        panics: rec.panics.clone(),
        ..Report::default()
    };
    match &rec.applied {
        Some(a) => {
            r.applied_rows_checked = a.rows as u64;
            r.applied_out_of_range = a.out_of_range as u64;
        }
        None => r
            .notes
            .push(format!("{}: no readable truth.csv", rec.dir.display())),
    }
    if !rec.arm_refusals.is_empty() {
        r.notes.push(format!(
            "take-off: {} refused arm(s), the pilot cycled the switch after each: {}",
            rec.arm_refusals.len(),
            rec.arm_refusals.join("; ")
        ));
    }
    for e in &rec.events {
        if let EventKind::Exited {
            code: Some(101), ..
        } = e.what
        {
            r.panics
                .push(format!("{} exited with code 101 (panic)", e.role.name()));
        }
    }
    r
}

/// Samples in `imu` whose valid fields are not finite or out of the
/// estimator's limits, or whose time does not advance: must be none.
pub fn bogus_imu(imu: &[ImuSample], c: &Config) -> u64 {
    let e = &c.estimator;
    let ok = |v: &[f64; 3], limit: f64| v.iter().all(|x| x.is_finite() && x.abs() <= limit);
    let mut bad = 0;
    let mut last_t: Option<u64> = None;
    for s in imu {
        let mut good = last_t.is_none_or(|l| s.trace.sensor_time_us > l);
        good &= s.valid & imu_valid::GYRO == 0 || ok(&s.gyro_rad_s, e.gyro_limit_rad_s);
        good &= s.valid & imu_valid::ACCEL == 0 || ok(&s.accel_m_s2, e.accel_limit_m_s2);
        good &= s.valid & imu_valid::MAG == 0 || ok(&s.mag_gauss, e.mag_limit_gauss);
        // Fields marked invalid must not carry NaN either (a reader that
        // ignores the bits must not be poisoned).
        good &= s
            .gyro_rad_s
            .iter()
            .chain(&s.accel_m_s2)
            .chain(&s.mag_gauss)
            .all(|x| x.is_finite());
        bad += (!good) as u64;
        last_t = Some(last_t.map_or(s.trace.sensor_time_us, |l| l.max(s.trace.sensor_time_us)));
    }
    bad
}

/// Attitude samples with a non-finite quaternion, rate or bias.
pub fn non_finite_attitude(att: &[AttitudeSample]) -> u64 {
    att.iter()
        .filter(|a| {
            !a.q.iter()
                .chain(&a.rate_rad_s)
                .chain(&a.gyro_bias_rad_s)
                .chain(&a.euler_rad)
                .all(|x| x.is_finite())
        })
        .count() as u64
}

/// Truth steps sent in [from, to] (by publish time) whose IMU sample never
/// reached the pipeline.
pub(super) fn imu_lost(data: &FlightData, from_ns: u64, to_ns: u64) -> u64 {
    let got: std::collections::HashSet<u64> =
        data.imu.iter().map(|s| s.trace.sensor_time_us).collect();
    data.truth
        .iter()
        .filter(|t| t.publish_ns >= from_ns && t.publish_ns <= to_ns)
        .filter(|t| !got.contains(&t.sim_time_us))
        .count() as u64
}
