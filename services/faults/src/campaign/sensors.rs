//! The sensor flight (lockstep, deterministic): NaN, spikes, a frozen gyro
//! and dropouts of each sensor from the simulated Pixhawk. Owns the cases
//! and their windows, the judgement of each window (rejected by ingest or
//! the estimator, flagged, counted, the estimate within bounds) and the
//! check that the processes' counters cover every rejection.

use std::collections::{HashMap, HashSet};
use std::time::Duration;

use ipc_types::{attitude_status, imu_valid, AttitudeSample, ImuSample};

use super::integrity::{bogus_imu, flight_checks, non_finite_attitude};
use super::options::Options;
use super::setup::{flight_config, spec};
use crate::analysis::{Report, Trial};
use crate::flight::{Flight, FlightData, FlightError, FlightRecord};
use flight_core::math::Quat;
use flight_processes::supervisor::Role;
use flight_settings::config::Config;
use flight_sim::{Fault, FaultKind, SensorKind};

/// What a sensor fault should do to the samples in its window.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Expect {
    /// Every sample of the window rejected.
    All,
    /// Some samples rejected (random spikes), none let through (the
    /// estimate stays within bounds).
    Some,
    /// The first `STUCK_SAMPLES` accepted, then every one rejected.
    AfterStuck,
}

struct SensorCase {
    name: &'static str,
    start_s: f64,
    duration_s: f64,
    effect: FaultKind,
    sensor: SensorKind,
    expect: Expect,
}

fn sensor_cases() -> Vec<SensorCase> {
    use FaultKind::*;
    use SensorKind::*;
    let mut v = vec![];
    let mut t = 8.0;
    let mut add = |name, dur: f64, effect, sensor, expect| {
        v.push(SensorCase {
            name,
            start_s: t,
            duration_s: dur,
            effect,
            sensor,
            expect,
        });
        t += dur + 0.6;
    };
    add(
        "IMU: gyro NaN",
        0.2,
        Nan { sensor: Gyro },
        Gyro,
        Expect::All,
    );
    add(
        "IMU: accel NaN",
        0.3,
        Nan { sensor: Accel },
        Accel,
        Expect::All,
    );
    add("IMU: mag NaN", 0.3, Nan { sensor: Mag }, Mag, Expect::All);
    let spikes = |sensor, magnitude| Spikes {
        sensor,
        magnitude,
        probability: 0.05,
    };
    add(
        "IMU: gyro spikes 100 rad/s",
        0.5,
        spikes(Gyro, 100.0),
        Gyro,
        Expect::Some,
    );
    add(
        "IMU: accel spikes 500 m/s²",
        0.5,
        spikes(Accel, 500.0),
        Accel,
        Expect::Some,
    );
    add(
        "IMU: mag spikes 50 G",
        0.5,
        Spikes {
            sensor: Mag,
            magnitude: 50.0,
            // 100 Hz: enough spikes in half a second
            probability: 0.3,
        },
        Mag,
        Expect::Some,
    );
    add(
        "IMU: gyro frozen",
        0.3,
        Frozen { sensor: Gyro },
        Gyro,
        Expect::AfterStuck,
    );
    add(
        "IMU: gyro dropout",
        0.05,
        Dropout { sensor: Gyro },
        Gyro,
        Expect::All,
    );
    add(
        "IMU: accel dropout",
        0.3,
        Dropout { sensor: Accel },
        Accel,
        Expect::All,
    );
    add(
        "IMU: mag dropout",
        0.5,
        Dropout { sensor: Mag },
        Mag,
        Expect::All,
    );
    v
}

/// The bit a valid new reading of the sensor sets (the magnetometer's held
/// value between its 100 Hz readings carries MAG without MAG_FRESH).
pub(super) fn valid_bit(s: SensorKind) -> u32 {
    match s {
        SensorKind::Gyro => imu_valid::GYRO,
        SensorKind::Accel => imu_valid::ACCEL,
        SensorKind::Mag => imu_valid::MAG_FRESH,
        SensorKind::Velocity => imu_valid::VELOCITY_FRESH,
    }
}

/// The estimator's flag for a sample without this sensor.
pub(super) fn unused_flag(s: SensorKind) -> u32 {
    match s {
        SensorKind::Gyro => attitude_status::INPUT_REJECTED,
        SensorKind::Accel => attitude_status::ACCEL_UNUSED,
        SensorKind::Mag => attitude_status::MAG_UNUSED,
        SensorKind::Velocity => {
            attitude_status::VELOCITY_STALE
                | attitude_status::VELOCITY_JUMPED
                | attitude_status::VELOCITY_INVALID
        }
    }
}

/// Estimation error against the truth per sensor time, degrees.
fn estimator_errors_deg(d: &FlightData) -> HashMap<u64, f64> {
    let truth: HashMap<u64, [f64; 4]> = d.truth.iter().map(|t| (t.sim_time_us, t.q)).collect();
    d.attitude
        .iter()
        .filter_map(|a| {
            let q = truth.get(&a.trace.sensor_time_us)?;
            let e = Quat::from_array(a.q)
                .inverse()
                .mul(&Quat::from_array(*q))
                .angle()
                .to_degrees();
            Some((a.trace.sensor_time_us, e))
        })
        .collect()
}

/// NaN, spikes, a frozen gyro and dropouts from the simulated Pixhawk, in
/// lockstep: each rejected by ingest (the sensor's valid bit cleared) or
/// the estimator, flagged in its output, counted, and the estimate stays
/// finite and within 5° of the truth.
pub fn sensor_flight(o: &Options) -> Result<Report, FlightError> {
    let cases = sensor_cases();
    let last = cases.last().map_or(10.0, |c| c.start_s + c.duration_s);
    let mut c = flight_config(&o.base, "sensors", true, last + 1.0);
    c.sim.faults = cases
        .iter()
        .map(|k| Fault {
            start_s: k.start_s,
            duration_s: k.duration_s,
            effect: k.effect,
        })
        .collect();
    let mut f = Flight::start(&spec(o, "sensors", c.clone(), true, true))?;
    o.say(&format!(
        "sensor faults (lockstep) in {}",
        f.dir().display()
    ));
    f.pump_until(Duration::from_secs(120), |_| false);
    let rec = f.finish();
    let mut report = flight_checks(&rec, &c);
    let judge = Judge::new(&rec, &c);
    let ingest = rec.status(Role::Ingest).unwrap_or_default();
    let estimator = rec.status(Role::Estimator).unwrap_or_default();
    // What the counters must cover, summed over the windows of each kind.
    let mut need = HashMap::<&str, u64>::new();
    for k in &cases {
        let t = judge.trial(k);
        *need.entry(counter_key(k)).or_default() += t.lost;
        report.trials.push(t);
    }
    count_mag_spikes(&mut report, &need, &ingest);
    need.remove("mag_spikes");
    check_counters(&mut report, &need, &ingest, &estimator);
    let nonfinite = judge.nonfinite;
    let bogus = judge.bogus;
    report.notes.push(format!(
        "sensor flight: ingest gyro_invalid {}, accel_invalid {}, mag_invalid {}, gyro_stuck {}; estimator rejected {}; {nonfinite} non-finite attitudes, {bogus} bogus IMU samples",
        count(&ingest, "gyro_invalid"),
        count(&ingest, "accel_invalid"),
        count(&ingest, "mag_invalid"),
        count(&ingest, "gyro_stuck"),
        count(&estimator, "rejected"),
    ));
    Ok(report)
}

/// A counter from a process's status file (0: none).
fn count(s: &serde_json::Value, k: &str) -> u64 {
    s["counters"][k].as_u64().unwrap_or(0)
}

/// The ingest counter a case's rejections must show up in.
fn counter_key(k: &SensorCase) -> &'static str {
    match (
        k.sensor,
        k.expect,
        matches!(k.effect, FaultKind::Dropout { .. }),
    ) {
        (_, _, true) => "dropout",
        (SensorKind::Gyro, Expect::AfterStuck, _) => "gyro_stuck",
        (SensorKind::Gyro, _, _) => "gyro_invalid",
        (SensorKind::Accel, _, _) => "accel_invalid",
        (SensorKind::Mag, Expect::Some, _) => "mag_spikes",
        (SensorKind::Mag, _, _) => "mag_invalid",
        (SensorKind::Velocity, _, _) => "velocity_invalid",
    }
}

/// Mag spikes: the counter has more than the NaN window can explain.
fn count_mag_spikes(report: &mut Report, need: &HashMap<&str, u64>, ingest: &serde_json::Value) {
    let mag_nan = need.get("mag_invalid").copied().unwrap_or(0);
    if let Some(t) = report
        .trials
        .iter_mut()
        .find(|t| t.fault.starts_with("IMU: mag spikes"))
    {
        let spikes = count(ingest, "mag_invalid").saturating_sub(mag_nan + 1);
        t.detected = spikes > 0;
        t.lost = spikes;
        t.detail = format!("{spikes} spikes rejected by ingest; {}", t.detail);
    }
}

/// The counters of ingest and the estimator cover every rejection; where
/// not, no trial counts as reported and a note says which fell short.
fn check_counters(
    report: &mut Report,
    need: &HashMap<&str, u64>,
    ingest: &serde_json::Value,
    estimator: &serde_json::Value,
) {
    let mut short = vec![];
    for (key, n) in need {
        let have = match *key {
            "dropout" => continue,
            k => count(ingest, k),
        };
        if have < *n {
            short.push(format!("ingest {key} = {have} < {n} rejected"));
        }
    }
    let gyro_rejected =
        need.get("gyro_invalid").unwrap_or(&0) + need.get("gyro_stuck").unwrap_or(&0);
    if count(estimator, "rejected") < gyro_rejected {
        short.push(format!(
            "estimator rejected = {} < {gyro_rejected}",
            count(estimator, "rejected")
        ));
    }
    if !short.is_empty() {
        for t in &mut report.trials {
            t.reported = false;
        }
        report
            .notes
            .push(format!("counters short: {}", short.join(", ")));
    }
}

/// One case's window, sensor times [from, to), and what ingest did to the
/// samples in it.
struct Window<'a> {
    from: u64,
    to: u64,
    /// The sensor's valid bit ([`valid_bit`]).
    bit: u32,
    /// The IMU samples in the window.
    samples: Vec<&'a ImuSample>,
    /// Those with the bit set.
    with_bit: usize,
    /// The sensor times of those without it.
    rejected: Vec<u64>,
}

/// What every case is judged against: the flight's samples, the
/// estimator's errors, and the rates the windows are measured in.
struct Judge<'a> {
    d: &'a FlightData,
    /// The sim's clock at the script's start, µs.
    base_us: u64,
    errors: HashMap<u64, f64>,
    nonfinite: u64,
    bogus: u64,
    period_ms: f64,
    mag_rate_hz: f64,
    mag_period_ms: f64,
    held_ms: f64,
    stuck: usize,
}

impl<'a> Judge<'a> {
    fn new(rec: &'a FlightRecord, c: &Config) -> Self {
        let d = &rec.data;
        let base_us = rec
            .status(Role::Sim)
            .and_then(|s| s["clock_base_us"].as_u64())
            .unwrap_or(1_000_000);
        Self {
            d,
            base_us,
            errors: estimator_errors_deg(d),
            nonfinite: non_finite_attitude(&d.attitude),
            bogus: bogus_imu(&d.imu, c),
            period_ms: 1e3 / c.pipeline.imu_rate_hz,
            mag_rate_hz: c.sim.mag.rate_hz,
            mag_period_ms: 1e3 / c.sim.mag.rate_hz,
            held_ms: c.observer.mag_max_age_s * 1e3,
            stuck: flight_stages::ingest::STUCK_SAMPLES as usize,
        }
    }

    /// The IMU samples with a sensor time in [a, b).
    fn in_window(&self, a: u64, b: u64) -> Vec<&'a ImuSample> {
        self.d
            .imu
            .iter()
            .filter(|s| (a..b).contains(&s.trace.sensor_time_us))
            .collect()
    }

    /// The largest estimation error at sensor times in [a, b), degrees.
    fn max_error(&self, a: u64, b: u64) -> f64 {
        self.errors
            .iter()
            .filter(|(s, _)| (a..b).contains(*s))
            .map(|(_, e)| *e)
            .fold(0.0, f64::max)
    }

    fn window(&self, k: &SensorCase) -> Window<'a> {
        let from = self.base_us + (k.start_s * 1e6).round() as u64;
        let to = self.base_us + ((k.start_s + k.duration_s) * 1e6).round() as u64;
        let samples = self.in_window(from, to);
        let bit = valid_bit(k.sensor);
        let with_bit = samples.iter().filter(|s| s.valid & bit != 0).count();
        let rejected: Vec<u64> = samples
            .iter()
            .filter(|s| s.valid & bit == 0)
            .map(|s| s.trace.sensor_time_us)
            .collect();
        Window {
            from,
            to,
            bit,
            samples,
            with_bit,
            rejected,
        }
    }

    /// The case's trial: detected, lost, reported, recovered, detail.
    fn trial(&self, k: &SensorCase) -> Trial {
        let w = self.window(k);
        let mut t = Trial::new(k.name, 0);
        self.judge_detected(k, &w, &mut t);
        let flagged = self.judge_reported(k, &w, &mut t);
        let (to, bit) = (w.to, w.bit);
        let during = self.max_error(w.from, to + 500_000);
        let after = self.max_error(to + 500_000, to + 600_000);
        let back = self
            .in_window(to + 20_000, to + 150_000)
            .iter()
            .any(|s| s.valid & bit != 0);
        t.recovered =
            during <= 5.0 && after <= 2.0 && back && self.nonfinite == 0 && self.bogus == 0;
        let (n, with_bit) = (w.samples.len(), w.with_bit);
        t.detail = format!(
            "{} of {n} samples without the sensor ({with_bit} valid), {flagged} flagged by the estimator, max error {during:.2}° (then {after:.2}°)",
            w.rejected.len()
        );
        t
    }

    /// Detected, lost, time to safe and its deadline, by what the case
    /// expects.
    fn judge_detected(&self, k: &SensorCase, w: &Window, t: &mut Trial) {
        let (from, to, n) = (w.from, w.to, w.samples.len());
        let (with_bit, rejected, stuck) = (w.with_bit, &w.rejected, self.stuck);
        let is_mag = k.sensor == SensorKind::Mag;
        // Mag samples are fresh at 100 Hz only (the others carry the held
        // value without MAG_FRESH): the check is that none in the window is
        // fresh, where the same span before it had some.
        let baseline = self
            .in_window(from.saturating_sub(to - from), from)
            .iter()
            .filter(|s| s.valid & w.bit != 0)
            .count();
        match (k.expect, is_mag) {
            (Expect::All, false) => {
                t.detected = n > 0 && with_bit == 0;
                t.lost = rejected.len() as u64;
                t.time_to_safe_ms = rejected.first().map(|r| (r - from) as f64 / 1e3);
                t.deadline_ms = Some(self.period_ms);
            }
            (Expect::All, true) => {
                t.detected = with_bit == 0 && baseline > 0;
                t.lost = (k.duration_s * self.mag_rate_hz).round() as u64;
            }
            (Expect::Some, _) => {
                t.detected = !is_mag && !rejected.is_empty();
                t.lost = if is_mag { 0 } else { rejected.len() as u64 };
            }
            (Expect::AfterStuck, _) => {
                t.detected = n > stuck && rejected.len() + stuck + 1 >= n;
                t.lost = rejected.len() as u64;
                t.time_to_safe_ms = rejected.first().map(|r| (r - from) as f64 / 1e3);
                t.deadline_ms = Some(stuck as f64 * self.period_ms);
            }
        }
    }

    /// Reported in the estimator's output: every affected sample flagged
    /// (mag: after the held field's age). Sets `t.reported` (after
    /// [`Self::judge_detected`] has set `t.lost`); the samples flagged.
    fn judge_reported(&self, k: &SensorCase, w: &Window, t: &mut Trial) -> u64 {
        let flag = unused_flag(k.sensor);
        let is_mag = k.sensor == SensorKind::Mag;
        let att_in: Vec<&AttitudeSample> = self
            .d
            .attitude
            .iter()
            .filter(|a| (w.from..w.to).contains(&a.trace.sensor_time_us))
            .collect();
        let rejected_set: HashSet<u64> = w.rejected.iter().copied().collect();
        let flagged = if is_mag {
            att_in.iter().filter(|a| a.status & flag != 0).count() as u64
        } else {
            att_in
                .iter()
                .filter(|a| rejected_set.contains(&a.trace.sensor_time_us))
                .filter(|a| a.status & flag != 0)
                .count() as u64
        };
        let (held_ms, mag_period_ms, period_ms) =
            (self.held_ms, self.mag_period_ms, self.period_ms);
        t.reported = match (k.expect, is_mag) {
            (Expect::Some, true) => true,
            (_, true) => {
                flagged as f64 + (held_ms + mag_period_ms) / period_ms + 1.0 >= att_in.len() as f64
            }
            _ => flagged == t.lost,
        };
        flagged
    }
}
