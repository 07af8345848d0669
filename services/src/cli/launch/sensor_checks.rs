//! The preflight's `sensors` check: the HIGHRES_IMU samples of the stream
//! measurement run through ingest's own validation (the autopilot's units
//! included: ArduPilot's magnetometer is ×10⁶ gauss), so a sensor whose
//! every sample ingest would refuse fails here, by name, instead of flying
//! without it in silence; and the calibrated magnetometer's norm is held
//! against `observer.mag_ref` (a wrong unit or calibration is off by far
//! more than the field varies on Earth).

use mavlink::dialects::common::{MavAutopilot, HIGHRES_IMU_DATA};

use super::{report, CliError, Outcome};
use flight_link::messages;
use flight_settings::config::Config;
use flight_stages::ingest::IngestStage;

/// The calibrated field's norm may be this far from `|mag_ref|` (a factor):
/// the Earth's field is 0.25–0.65 G, a wrong unit is a factor of 10³ or more.
pub const MAG_NORM_FACTOR: f64 = 2.0;

/// What ingest made of the stream's samples.
#[derive(Default)]
pub struct SensorReport {
    pub samples: u64,
    pub gyro_invalid: u64,
    pub accel_invalid: u64,
    /// Samples whose `fields_updated` carried the magnetometer.
    pub mag_samples: u64,
    pub mag_invalid: u64,
    /// Raw and calibrated magnetometer norms (the median over the valid ones).
    pub mag_raw_norm: Option<f64>,
    pub mag_norm_gauss: Option<f64>,
    ingest: Option<IngestStage>,
    norms: Vec<(f64, f64)>,
}

impl SensorReport {
    pub fn new(config: &Config, autopilot: MavAutopilot) -> Self {
        let mut ingest = IngestStage::new(config).ok();
        if let Some(i) = &mut ingest {
            i.autopilot(autopilot);
        }
        Self {
            ingest,
            ..Self::default()
        }
    }

    /// One HIGHRES_IMU of the measurement.
    pub fn push(&mut self, d: &HIGHRES_IMU_DATA) {
        let Some(ingest) = &mut self.ingest else {
            return;
        };
        let f = messages::read_highres_imu(d);
        let before = ingest.counters;
        let Some(s) = ingest.imu(&f, 0, 0) else {
            return;
        };
        let after = ingest.counters;
        self.samples += 1;
        self.gyro_invalid += after.gyro_invalid - before.gyro_invalid;
        self.accel_invalid += after.accel_invalid - before.accel_invalid;
        if f.fields_updated & messages::fields::MAG == messages::fields::MAG {
            self.mag_samples += 1;
            self.mag_invalid += after.mag_invalid - before.mag_invalid;
            if s.valid & ipc_types::imu_valid::MAG_FRESH != 0 {
                let raw = f.mag_gauss.map(f64::from);
                let n = |v: [f64; 3]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
                self.norms.push((n(raw), n(s.mag_gauss)));
            }
        }
    }

    fn finish(&mut self) {
        let mut v = std::mem::take(&mut self.norms);
        if v.is_empty() {
            return;
        }
        v.sort_by(|a, b| a.1.total_cmp(&b.1));
        let mid = v[v.len() / 2];
        self.mag_raw_norm = Some(mid.0);
        self.mag_norm_gauss = Some(mid.1);
    }
}

fn all_refused(invalid: u64, of: u64) -> bool {
    of > 0 && invalid == of
}

/// `sensors`: gyro, accelerometer and magnetometer as ingest takes them.
pub(super) fn check_sensors(
    config: &Config,
    autopilot: &str,
    mut s: SensorReport,
) -> Result<(), CliError> {
    s.finish();
    if s.samples == 0 {
        return report(
            Outcome::Fail,
            "sensors",
            "no HIGHRES_IMU sample ingest would publish (time not advancing)".into(),
        );
    }
    let counts = format!(
        "{} samples: gyro refused {}, accel {}, magnetometer {} of {}",
        s.samples, s.gyro_invalid, s.accel_invalid, s.mag_invalid, s.mag_samples
    );
    let limits = "estimator.gyro_limit_rad_s / accel_limit_m_s2 / mag_limit_gauss";
    for (name, invalid) in [
        ("the gyro", s.gyro_invalid),
        ("the accelerometer", s.accel_invalid),
    ] {
        if all_refused(invalid, s.samples) {
            return report(
                Outcome::Fail,
                "sensors",
                format!(
                    "{counts}: ingest refuses every sample of {name} (NaN, or beyond {limits})"
                ),
            );
        }
    }
    if s.mag_samples == 0 {
        return report(
            Outcome::Warn,
            "sensors",
            format!("{counts}: {autopilot} sends no magnetometer in HIGHRES_IMU: the heading is the gyro's alone"),
        );
    }
    let reference = config
        .observer
        .mag_ref
        .iter()
        .map(|x| x * x)
        .sum::<f64>()
        .sqrt();
    let (Some(norm), Some(raw)) = (s.mag_norm_gauss, s.mag_raw_norm) else {
        return report(
            Outcome::Fail,
            "sensors",
            format!(
                "{counts}: ingest refuses every magnetometer sample of {autopilot} (a unit other than gauss, or \
                 beyond estimator.mag_limit_gauss after (4.17)): the heading would be the gyro's alone"
            ),
        );
    };
    let ratio = norm / reference.max(1e-9);
    if !(1.0 / MAG_NORM_FACTOR..=MAG_NORM_FACTOR).contains(&ratio) {
        return report(
            Outcome::Fail,
            "sensors",
            format!(
                "{counts}: the calibrated field is {norm:.3} G (raw {raw:.4}), {ratio:.2}× |observer.mag_ref| = \
                 {reference:.3} G: a wrong unit, calibration (quadctl calibrate mag) or mag_ref"
            ),
        );
    }
    report(
        Outcome::Ok,
        "sensors",
        format!("{counts}; magnetometer in use, {norm:.3} G ({ratio:.2}× |mag_ref|)"),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use flight_link::messages::ImuFields;

    fn sample(t: u64, mag: [f32; 3]) -> HIGHRES_IMU_DATA {
        let m = messages::highres_imu(&ImuFields {
            time_usec: t,
            accel_m_s2: [0.0, 0.0, -9.81],
            gyro_rad_s: [0.001 * (t % 7) as f32, 0.0, 0.0],
            mag_gauss: mag,
            temperature_c: 25.0,
            fields_updated: messages::fields::ACCEL
                | messages::fields::GYRO
                | messages::fields::MAG,
        });
        match m {
            mavlink::dialects::common::MavMessage::HIGHRES_IMU(d) => d,
            _ => unreachable!(),
        }
    }

    /// default.toml with the magnetometer calibrated by the autopilot.
    fn config() -> Config {
        let mut c = Config::default_config();
        c.calibration.mag_scale = [1.0; 3];
        c.calibration.mag_misalignment_rad = [0.0; 3];
        c.calibration.mag_offset = [0.0; 3];
        c.calibration.mag_by_autopilot = true;
        c
    }

    fn run(autopilot: MavAutopilot, mag: [f32; 3]) -> SensorReport {
        let c = config();
        let mut r = SensorReport::new(&c, autopilot);
        for k in 0..50u64 {
            let mut m = mag;
            m[0] += k as f32 * 1e-3 * mag[0].abs().max(1e-3);
            r.push(&sample(1_000 + k * 1_000, m));
        }
        r
    }

    #[test]
    fn a_magnetometer_in_the_wrong_unit_fails_by_name() {
        let c = config();
        let field = c.observer.mag_ref.map(|x| x as f32);
        // ArduPilot's ×10⁶ field: scaled, in use
        let ap = MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA;
        let r = run(ap, field.map(|x| x * 1e6));
        assert_eq!((r.mag_invalid, r.mag_samples), (0, 50));
        assert!(check_sensors(&c, "ArduPilot", r).is_ok());
        // the same from an autopilot not known for it: every sample refused
        let px4 = MavAutopilot::MAV_AUTOPILOT_PX4;
        let r = run(px4, field.map(|x| x * 1e6));
        assert_eq!(r.mag_invalid, r.mag_samples);
        let e = check_sensors(&c, "PX4", r).unwrap_err().to_string();
        assert!(e.contains("refuses every magnetometer sample"), "{e}");
        // within the limit, but 3× the field (a wrong scale)
        let r = run(px4, field.map(|x| x * 3.0));
        let e = check_sensors(&c, "PX4", r).unwrap_err().to_string();
        assert!(e.contains("mag_ref"), "{e}");
    }
}
