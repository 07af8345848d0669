//! Estimator stage: [`ImuSample`] in, [`AttitudeSample`] out — the observer
//! (4.7)/(4.8) run once per IMU sample with that sample's own dt (from the
//! autopilot's timestamps), plus the watchdog (its deadlines, and the step
//! that propagates on the last gyro when a sample misses one) and the warm
//! start of a restarted estimator ([`WarmStart`]).

use ipc_types::{
    attitude_status, imu_valid, AttitudeSample, ControlSample, ImuSample, ParamSample, Trace,
    LAYOUT_VERSION,
};
use serde::Serialize;

use crate::imu_rate::ImuRateMonitor;
use flight_core::estimation::aiding::{AidingEvent, VelocityInput};
use flight_core::estimation::estimator::{AttitudeEstimator, Estimate, MagInput, ObserverSettings};
use flight_core::estimation::initial::initial_attitude;
use flight_core::estimation::observer::{Gains, ObserverError};
use flight_core::math::{Quat, Vec3};
use flight_settings::config::Config;

/// After (re)initialisation the estimate is flagged CONVERGING this long.
pub const CONVERGING_S: f64 = 1.5;

/// A warm start older than this (autopilot time) is not used: the estimator
/// starts cold from the accelerometer and magnetometer.
pub const WARM_START_MAX_AGE_US: u64 = 1_000_000;

/// The state a restarted estimator resumes from: its predecessor's last
/// published estimate, handed over by the launcher (`--warm-start`), so a
/// restart in flight does not re-initialise from an accelerometer that reads
/// the manoeuvre, not gravity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WarmStart {
    pub q: [f64; 4],
    pub gyro_bias_rad_s: [f64; 3],
    pub rate_rad_s: [f64; 3],
    /// The autopilot time of the estimate.
    pub sensor_time_us: u64,
    /// The estimate was velocity-aided: the restart resumes the aiding at
    /// once.
    pub aided: bool,
}

impl WarmStart {
    /// From a published estimate; None unless it is VALID and finite.
    pub fn from_sample(a: &AttitudeSample) -> Option<Self> {
        let w = Self {
            q: a.q,
            gyro_bias_rad_s: a.gyro_bias_rad_s,
            rate_rad_s: a.rate_rad_s,
            sensor_time_us: a.trace.sensor_time_us,
            aided: a.status & attitude_status::VELOCITY_AIDED != 0,
        };
        (a.status & attitude_status::VALID != 0 && w.finite()).then_some(w)
    }

    fn finite(&self) -> bool {
        let norm: f64 = self.q.iter().map(|x| x * x).sum::<f64>().sqrt();
        self.q
            .iter()
            .chain(&self.gyro_bias_rad_s)
            .chain(&self.rate_rad_s)
            .all(|x| x.is_finite())
            && (norm - 1.0).abs() < 1e-3
    }

    /// `t_us:q0,q1,q2,q3:bx,by,bz:px,py,pz:aided` (what [`parse`](Self::parse)
    /// reads; aided 0 or 1).
    pub fn to_arg(&self) -> String {
        let j = |v: &[f64]| {
            v.iter()
                .map(|x| format!("{x:e}"))
                .collect::<Vec<_>>()
                .join(",")
        };
        format!(
            "{}:{}:{}:{}:{}",
            self.sensor_time_us,
            j(&self.q),
            j(&self.gyro_bias_rad_s),
            j(&self.rate_rad_s),
            u8::from(self.aided)
        )
    }

    pub fn parse(text: &str) -> Result<Self, String> {
        let bad = |why: &str| {
            format!(
                "--warm-start {text:?}: {why} (expected t_us:q0,q1,q2,q3:bx,by,bz:px,py,pz:aided)"
            )
        };
        let parts: Vec<&str> = text.split(':').collect();
        let [t, q, b, r, aided] = parts[..] else {
            return Err(bad("not five ':'-separated parts"));
        };
        fn nums<const N: usize>(p: &str) -> Option<[f64; N]> {
            let v: Vec<f64> = p
                .split(',')
                .map(|x| x.trim().parse().ok())
                .collect::<Option<_>>()?;
            v.try_into().ok()
        }
        let w = Self {
            sensor_time_us: t.trim().parse().map_err(|_| bad("time not an integer"))?,
            q: nums(q).ok_or_else(|| bad("quaternion not 4 numbers"))?,
            gyro_bias_rad_s: nums(b).ok_or_else(|| bad("bias not 3 numbers"))?,
            rate_rad_s: nums(r).ok_or_else(|| bad("rate not 3 numbers"))?,
            aided: match aided.trim() {
                "0" => false,
                "1" => true,
                _ => return Err(bad("aided not 0 or 1")),
            },
        };
        if !w.finite() {
            return Err(bad("not finite, or the quaternion is not a unit one"));
        }
        Ok(w)
    }
}

#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq)]
pub struct EstimatorCounters {
    pub samples: u64,
    /// Samples whose gyro was unusable (invalid bit or failed the checks here).
    pub rejected: u64,
    /// Samples whose time did not advance past what was already integrated.
    pub time_rejected: u64,
    /// Late samples that replaced the watchdog's extrapolation over their
    /// time (the state went back to the last real sample and took them).
    pub late_replayed: u64,
    /// Gaps longer than `estimator.max_dt_s` (integrated only up to it).
    pub long_gaps: u64,
    pub missed_deadlines: u64,
    pub max_missed_in_row: u32,
    pub initialisations: u64,
    /// Initialisations from a [`WarmStart`] (a restart resumed).
    pub warm_starts: u64,
    /// Live parameter samples that changed the observer.
    pub param_updates: u64,
    /// Times the IMU stream fell below `estimator.min_rate_fraction`.
    pub starvations: u64,
    /// Samples without the CALIBRATED bit.
    pub uncalibrated: u64,
}

/// The estimator's watchdog deadlines on absolute time: the k-th deadline
/// after the last arrival is `arrival + k·T + slack`, so missed deadlines
/// tick on the nominal grid without drift (time injected, `_ns` of
/// `CLOCK_MONOTONIC`).
#[derive(Debug, Clone, Copy)]
pub struct Watchdog {
    period_ns: u64,
    slack_ns: u64,
    enabled: bool,
    last_arrival_ns: Option<u64>,
    missed_since_arrival: u64,
}

impl Watchdog {
    /// `pipeline.imu_rate_hz`, `estimator.watchdog`, `estimator.deadline_slack`.
    pub fn new(c: &Config) -> Self {
        let period_ns = (1e9 / c.pipeline.imu_rate_hz) as u64;
        Self {
            period_ns,
            slack_ns: (c.estimator.deadline_slack * period_ns as f64) as u64,
            enabled: c.estimator.watchdog,
            last_arrival_ns: None,
            missed_since_arrival: 0,
        }
    }

    /// The next deadline; `None` before the first sample or when disabled.
    pub fn deadline_ns(&self) -> Option<u64> {
        let t = self.last_arrival_ns.filter(|_| self.enabled)?;
        Some(t + (self.missed_since_arrival + 1) * self.period_ns + self.slack_ns)
    }

    /// Samples arrived at `now_ns`: the grid restarts from them.
    pub fn arrived(&mut self, now_ns: u64) {
        self.last_arrival_ns = Some(now_ns);
        self.missed_since_arrival = 0;
    }

    /// Whether `deadline_ns` (this wait's) has passed at `now_ns` with no
    /// sample: a missed deadline, counted on the grid.
    pub fn missed(&mut self, deadline_ns: u64, now_ns: u64) -> bool {
        let missed = self.deadline_ns().is_some() && now_ns >= deadline_ns;
        if missed {
            self.missed_since_arrival += 1;
        }
        missed
    }
}

pub struct EstimatorStage {
    est: AttitudeEstimator,
    mag_ref: Vec3,
    initial_bias: Vec3,
    gyro_limit: f64,
    accel_limit: f64,
    mag_limit: f64,
    max_dt_s: f64,
    period_us: f64,
    max_missed_in_row: u32,
    initialised: bool,
    /// Autopilot time up to which the state has been integrated, µs.
    integrated_until_us: u64,
    converging_until_us: u64,
    missed_in_row: u32,
    last_trace: Trace,
    last_gyro: Vec3,
    /// The state at the last real sample while watchdog steps extrapolate
    /// past it: a sample that was only late replaces the extrapolation
    /// instead of being refused (a copy of plain data, no allocation).
    checkpoint: Option<(AttitudeEstimator, u64)>,
    rate: ImuRateMonitor,
    /// The last usable sample came without the vehicle's calibration.
    uncalibrated: bool,
    /// The configuration the live parameters are applied to.
    config: Config,
    /// Resumed from at the first usable sample when recent enough.
    warm: Option<WarmStart>,
    /// The missed-deadline clock of the process ([`after_wake`](Self::after_wake)).
    watchdog: Watchdog,
    pub counters: EstimatorCounters,
}

fn usable(v: &[f64; 3], limit: f64) -> Option<Vec3> {
    v.iter()
        .all(|x| x.is_finite() && x.abs() <= limit)
        .then(|| Vec3::from(*v))
}

impl EstimatorStage {
    pub fn new(c: &Config) -> Result<Self, ObserverError> {
        let mut est = AttitudeEstimator::new(&c.observer, c.vehicle.gravity_m_s2)?;
        // on the ground until the controller says otherwise
        est.set_airborne(false);
        Ok(Self {
            est,
            mag_ref: Vec3::from(c.observer.mag_ref),
            initial_bias: Vec3::from(c.observer.initial_bias_rad_s),
            gyro_limit: c.estimator.gyro_limit_rad_s,
            accel_limit: c.estimator.accel_limit_m_s2,
            mag_limit: c.estimator.mag_limit_gauss,
            max_dt_s: c.estimator.max_dt_s,
            period_us: 1e6 / c.pipeline.imu_rate_hz,
            max_missed_in_row: c.estimator.max_missed_in_row,
            initialised: false,
            integrated_until_us: 0,
            converging_until_us: 0,
            missed_in_row: 0,
            last_trace: Trace::default(),
            last_gyro: Vec3::zeros(),
            checkpoint: None,
            rate: ImuRateMonitor::new(c),
            uncalibrated: false,
            config: c.clone(),
            warm: None,
            watchdog: Watchdog::new(c),
            counters: EstimatorCounters::default(),
        })
    }

    /// The controller's latest command: its airborne flag
    /// (`control_flags::INTEGRATING`: armed, thrust above
    /// `controller.airborne_thrust_ratio`, valid input) switches the
    /// observer's rotor-drag model ([`AttitudeEstimator::set_airborne`]).
    pub fn on_control(&mut self, c: &ControlSample) {
        self.set_airborne(c.flags & ipc_types::control_flags::INTEGRATING != 0);
    }

    /// The airborne flag alone (what [`on_control`](Self::on_control)
    /// takes from a command; offline replay sets it from the log).
    pub fn set_airborne(&mut self, airborne: bool) {
        self.est.set_airborne(airborne);
    }

    /// Applies live observer gains and prefilter cutoffs (from the
    /// telemetry process), validated like the configuration; Q̂ and b̂ are
    /// kept. Called only when a sample arrives. Returns whether the
    /// observer changed.
    pub fn apply_params(&mut self, p: &ParamSample) -> Result<bool, String> {
        let next = flight_settings::params::apply_sample(&self.config, p)?;
        let changed = next.observer != self.config.observer;
        if changed {
            let s = ObserverSettings::from_config(&next.observer, next.vehicle.gravity_m_s2);
            self.est
                .set_gains(s.gains, s.accel_cutoff_hz, s.mag_cutoff_hz)
                .map_err(|e| e.to_string())?;
            self.counters.param_updates += 1;
        }
        self.config = next;
        Ok(changed)
    }

    /// The observer gains in use.
    pub fn gains(&self) -> Gains {
        self.est.settings().gains
    }

    /// The velocity aiding's last change not yet reported (engaged, or lost
    /// and why): the process logs each once and tells the ground station.
    pub fn take_aiding_event(&mut self) -> Option<AidingEvent> {
        self.est.aiding().take_event()
    }

    /// `--warm-start` (what [`WarmStart::to_arg`] wrote): resumes from it;
    /// the log line, or why the text is no estimate.
    pub fn warm_start_from(&mut self, text: &str) -> Result<String, String> {
        let w = WarmStart::parse(text)?;
        self.warm_start(w);
        Ok(format!(
            "warm start from the estimate at {} µs",
            w.sensor_time_us
        ))
    }

    /// The watchdog's next deadline (None: none armed).
    pub fn deadline_ns(&self) -> Option<u64> {
        self.watchdog.deadline_ns()
    }

    /// After a wake-up at `now_ns`: a sample came (`got`), or the
    /// watchdog's deadline passed and its DEGRADED sample is due.
    pub fn after_wake(
        &mut self,
        got: bool,
        deadline_ns: u64,
        now_ns: u64,
    ) -> Option<AttitudeSample> {
        if got {
            self.watchdog.arrived(now_ns);
            return None;
        }
        if !self.watchdog.missed(deadline_ns, now_ns) {
            return None;
        }
        self.on_missed_deadline()
    }

    /// Resume from `w` at the first usable sample (if it is at most
    /// [`WARM_START_MAX_AGE_US`] older), instead of a cold start.
    pub fn warm_start(&mut self, w: WarmStart) {
        self.warm = Some(w);
    }

    /// Whether the first usable sample has set the initial attitude.
    pub fn initialised(&self) -> bool {
        self.initialised
    }

    /// One IMU sample. `None` when there is nothing to publish (no usable
    /// sample yet, or time did not advance).
    pub fn process(&mut self, imu: &ImuSample) -> Option<AttitudeSample> {
        self.counters.samples += 1;
        let gyro = (imu.valid & imu_valid::GYRO != 0)
            .then(|| usable(&imu.gyro_rad_s, self.gyro_limit))
            .flatten();
        let accel = (imu.valid & imu_valid::ACCEL != 0)
            .then(|| usable(&imu.accel_m_s2, self.accel_limit))
            .flatten();
        let mag = (imu.valid & imu_valid::MAG != 0)
            .then(|| usable(&imu.mag_gauss, self.mag_limit))
            .flatten();
        let t_us = imu.trace.sensor_time_us;
        self.uncalibrated = imu.valid & imu_valid::CALIBRATED == 0;
        if self.uncalibrated {
            self.counters.uncalibrated += 1;
        }

        if !self.initialised {
            let (Some(g), Some(a)) = (gyro, accel) else {
                self.counters.rejected += 1;
                return None;
            };
            let warm = self.warm.take().filter(|w| {
                t_us > w.sensor_time_us && t_us - w.sensor_time_us <= WARM_START_MAX_AGE_US
            });
            self.converging_until_us = t_us;
            if let Some(w) = warm {
                // the predecessor's estimate, carried over the gap on its rate
                let dt = (t_us - w.sensor_time_us) as f64 * 1e-6;
                let q0 = Quat::from_array(w.q).integrate_body_rate(&Vec3::from(w.rate_rad_s), dt);
                self.est.reset(&q0, &Vec3::from(w.gyro_bias_rad_s));
                if w.aided {
                    self.est.aiding().resume();
                }
                self.counters.warm_starts += 1;
            } else {
                // Section 4.3 starts from a guess; we start from the first
                // accelerometer + magnetometer sample when there is one.
                let q0 = mag
                    .and_then(|m| initial_attitude(&a, &m, &self.mag_ref).ok())
                    .unwrap_or(Quat::IDENTITY);
                self.est.reset(&q0, &self.initial_bias);
                self.converging_until_us += (CONVERGING_S * 1e6) as u64;
            }
            self.initialised = true;
            self.counters.initialisations += 1;
            self.integrated_until_us = t_us;
            self.last_gyro = g;
            self.last_trace = imu.trace;
            self.missed_in_row = 0;
            self.rate.sample(t_us);
            return Some(self.sample(self.est.estimate(), 0.0, 0, imu.trace));
        }

        if t_us <= self.integrated_until_us {
            match &self.checkpoint {
                // Late, not lost: undo the extrapolation and take it.
                Some((est, until)) if t_us > *until => {
                    self.est = est.clone();
                    self.integrated_until_us = *until;
                    self.counters.late_replayed += 1;
                }
                // Time went back, or a repeat of what was integrated.
                _ => {
                    self.counters.time_rejected += 1;
                    return None;
                }
            }
        }
        self.checkpoint = None;
        let mut dt = (t_us - self.integrated_until_us) as f64 * 1e-6;
        let mut extra = 0;
        if dt > self.max_dt_s {
            self.counters.long_gaps += 1;
            dt = self.max_dt_s;
            extra |= attitude_status::DEGRADED;
        }
        self.integrated_until_us = t_us;
        self.missed_in_row = 0;
        self.last_trace = imu.trace;
        self.rate.sample(t_us);

        let est = match gyro {
            Some(g) => {
                self.last_gyro = g;
                let m = if imu.valid & imu_valid::MAG_FRESH != 0 {
                    mag.as_ref().map_or(MagInput::Unavailable, MagInput::Fresh)
                } else if imu.valid & imu_valid::MAG != 0 {
                    MagInput::Held
                } else {
                    MagInput::Unavailable
                };
                let v = Vec3::from(imu.velocity_ned_m_s);
                let vel = if imu.valid & imu_valid::VELOCITY_REJECTED != 0 {
                    VelocityInput::Rejected
                } else if imu.valid & imu_valid::VELOCITY == 0 {
                    VelocityInput::Unavailable
                } else if imu.valid & imu_valid::VELOCITY_FRESH != 0 {
                    VelocityInput::Fresh(&v)
                } else {
                    VelocityInput::Held
                };
                self.est.update_aided(&g, accel.as_ref(), m, vel, dt)
            }
            None => {
                self.counters.rejected += 1;
                extra |= attitude_status::INPUT_REJECTED | attitude_status::DEGRADED;
                self.est.propagate(&self.last_gyro, dt)
            }
        };
        Some(self.sample(est, dt, extra, imu.trace))
    }

    /// The watchdog fired: no sample arrived in time. Propagates one nominal
    /// period on the last gyro and returns a DEGRADED sample carrying the
    /// last sample's trace (timestamps are never re-stamped downstream).
    pub fn on_missed_deadline(&mut self) -> Option<AttitudeSample> {
        if !self.initialised {
            return None;
        }
        self.counters.missed_deadlines += 1;
        if self.missed_in_row == 0 {
            self.checkpoint = Some((self.est.clone(), self.integrated_until_us));
        }
        self.missed_in_row += 1;
        self.counters.max_missed_in_row = self.counters.max_missed_in_row.max(self.missed_in_row);
        let dt = self.period_us * 1e-6;
        self.integrated_until_us += self.period_us.round() as u64;
        self.rate.advance(self.integrated_until_us);
        let est = self.est.propagate(&self.last_gyro, dt);
        Some(self.sample(est, dt, attitude_status::DEGRADED, self.last_trace))
    }

    fn sample(&mut self, e: Estimate, dt: f64, extra: u32, trace: Trace) -> AttitudeSample {
        self.counters.starvations = self.rate.starvations;
        let mut status = e.status | extra;
        let finite = e.q.is_finite()
            && e.bias_rad_s
                .iter()
                .chain(e.rate_rad_s.iter())
                .all(|x| x.is_finite());
        // A starved stream stays invalid through stray samples (hysteresis
        // in ImuRateMonitor): the actuator's failsafe keeps the motors.
        if self.rate.starved() {
            status |= attitude_status::IMU_STARVED;
        }
        if self.rate.rate_low() {
            status |= attitude_status::IMU_RATE_LOW;
        }
        if self.uncalibrated {
            status |= attitude_status::UNCALIBRATED;
        }
        if self.est.airborne() {
            status |= attitude_status::AIRBORNE;
        }
        if finite && self.missed_in_row < self.max_missed_in_row && !self.rate.starved() {
            status |= attitude_status::VALID;
        }
        if self.integrated_until_us < self.converging_until_us {
            status |= attitude_status::CONVERGING;
        }
        AttitudeSample {
            layout_version: LAYOUT_VERSION,
            status,
            trace,
            q: e.q.to_array(),
            gyro_bias_rad_s: e.bias_rad_s.into(),
            rate_rad_s: e.rate_rad_s.into(),
            euler_rad: e.q.to_euler(),
            dt_s: dt,
            imu_rate_hz: self.rate.rate_hz(),
            missed_deadlines: self.counters.missed_deadlines,
            rejected_samples: self.counters.rejected + self.counters.time_rejected,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn imu(t_us: u64, gyro: [f64; 3]) -> ImuSample {
        ImuSample {
            layout_version: LAYOUT_VERSION,
            valid: imu_valid::GYRO | imu_valid::ACCEL | imu_valid::MAG | imu_valid::MAG_FRESH,
            trace: Trace {
                imu_seq: t_us,
                sensor_time_us: t_us,
                ..Trace::default()
            },
            gyro_rad_s: gyro,
            accel_m_s2: [0.0, 0.0, -9.81],
            mag_gauss: [0.158177, -0.010346, 0.537342],
            velocity_ned_m_s: [0.0; 3],
        }
    }

    fn stage() -> EstimatorStage {
        EstimatorStage::new(&Config::default_config()).unwrap()
    }

    #[test]
    fn a_restart_resumes_from_the_warm_start_carried_over_the_gap() {
        // the predecessor: rolled 20°, rolling at 0.5 rad/s, bias 0.01 rad/s
        let w = WarmStart {
            q: Quat::from_euler(20f64.to_radians(), 0.0, 0.3).to_array(),
            gyro_bias_rad_s: [0.01, 0.0, 0.0],
            rate_rad_s: [0.5, 0.0, 0.0],
            sensor_time_us: 10_000_000,
            aided: true,
        };
        assert_eq!(WarmStart::parse(&w.to_arg()), Ok(w));
        // the accelerometer reads a level vehicle (a banked turn): a cold
        // start would take it for level
        let mut s = stage();
        s.warm_start(w);
        let out = s.process(&imu(10_100_000, [0.5, 0.0, 0.0])).unwrap();
        let roll = out.euler_rad[0].to_degrees();
        let expect = 20.0 + (0.5 * 0.1f64).to_degrees();
        assert!((roll - expect).abs() < 0.1, "{roll}° vs {expect}°");
        assert!((out.euler_rad[2] - 0.3).abs() < 0.01);
        assert_eq!(out.gyro_bias_rad_s, [0.01, 0.0, 0.0]);
        assert_eq!(out.status & attitude_status::CONVERGING, 0);
        assert_eq!(s.counters.warm_starts, 1);
        // older than WARM_START_MAX_AGE_US: cold, from the accelerometer
        let mut s = stage();
        s.warm_start(w);
        let out = s.process(&imu(11_100_000, [0.0; 3])).unwrap();
        assert!(out.euler_rad[0].abs() < 0.01);
        assert_ne!(out.status & attitude_status::CONVERGING, 0);
        assert_eq!(s.counters.warm_starts, 0);
        for bad in [
            "",
            "1:1,0,0,0:0,0,0:0,0,0",
            "1:1,0,0:0,0,0:0,0,0:0",
            "x:1,0,0,0:0,0,0:0,0,0:0",
            "1:2,0,0,0:0,0,0:0,0,0:0",
            "1:1,0,0,0:NaN,0,0:0,0,0:1",
            "1:1,0,0,0:0,0,0:0,0,0:yes",
        ] {
            let e = WarmStart::parse(bad).unwrap_err();
            assert!(e.contains("--warm-start"), "{e}");
        }
    }

    #[test]
    fn a_velocity_stream_aids_and_its_faults_turn_it_off_once_each() {
        let mut c = Config::default_config();
        c.observer.velocity_observer_rad_s = 2.0;
        let mut s = EstimatorStage::new(&c).unwrap();
        let mut t = 0u64;
        let mut step = |s: &mut EstimatorStage, valid: u32, v: [f64; 3]| {
            t += 1000;
            let mut x = imu(t, [0.0; 3]);
            x.valid |= valid;
            x.velocity_ned_m_s = v;
            s.process(&x).unwrap().status
        };
        let fresh = imu_valid::VELOCITY | imu_valid::VELOCITY_FRESH;
        let mut status = 0;
        for k in 0..700 {
            let bits = if k % 20 == 0 {
                fresh
            } else {
                imu_valid::VELOCITY
            };
            status = step(&mut s, bits, [0.0; 3]);
        }
        assert_ne!(status & attitude_status::VELOCITY_AIDED, 0);
        assert_eq!(s.take_aiding_event(), Some(AidingEvent::Engaged));
        // ingest rejected a NaN: off at once, said once, the bit stays
        let st = step(&mut s, imu_valid::VELOCITY_REJECTED, [0.0; 3]);
        assert_eq!(st & attitude_status::VELOCITY_AIDED, 0);
        assert_ne!(st & attitude_status::VELOCITY_INVALID, 0);
        assert!(matches!(s.take_aiding_event(), Some(AidingEvent::Lost(_))));
        for _ in 0..100 {
            assert_ne!(
                step(&mut s, 0, [0.0; 3]) & attitude_status::VELOCITY_INVALID,
                0
            );
        }
        assert_eq!(s.take_aiding_event(), None);
        // a stream without the bits is never used
        let mut plain = stage();
        for _ in 0..2000 {
            t += 1000;
            let mut x = imu(t, [0.0; 3]);
            x.velocity_ned_m_s = [5.0, 0.0, 0.0];
            assert_eq!(
                plain.process(&x).unwrap().status & attitude_status::VELOCITY_AIDED,
                0
            );
        }
    }

    #[test]
    fn on_the_ground_the_drag_model_is_off_and_a_tilted_vehicle_reads_its_tilt() {
        let c = Config::default_config();
        assert!(
            c.observer.drag_per_s > 0.0,
            "the default flies the drag model"
        );
        let mut s = EstimatorStage::new(&c).unwrap();
        // at rest, rolled 10°: (4.9)/(4.10) without noise
        let q = Quat::from_euler(10f64.to_radians(), 0.0, 0.0);
        let a = -q.rotate_inverse(&Vec3::new(0.0, 0.0, c.vehicle.gravity_m_s2));
        let m = q.rotate_inverse(&Vec3::from(c.observer.mag_ref));
        let mut k = 0u64;
        let mut worst_roll_err_deg = |s: &mut EstimatorStage, n: u64| {
            let mut worst: f64 = 0.0;
            for _ in 0..n {
                k += 1;
                let mut x = imu(1000 * k, [0.0; 3]);
                x.accel_m_s2 = [a.x, a.y, a.z];
                x.mag_gauss = [m.x, m.y, m.z];
                let out = s.process(&x).unwrap();
                worst = worst.max((out.euler_rad[0].to_degrees() - 10.0).abs());
            }
            worst
        };
        // no controller yet: the thesis's gravity direction −a_B/g (4.1)
        assert!(worst_roll_err_deg(&mut s, 3000) < 0.1);
        // the controller's airborne flag: the drag model takes the slope's
        // horizontal specific force for drift (what it did on the ground)
        s.on_control(&ControlSample {
            flags: ipc_types::control_flags::INTEGRATING,
            ..ControlSample::default()
        });
        assert!(worst_roll_err_deg(&mut s, 1000) > 3.0);
        // back on the ground: v̂_B = 0 and −a_B/g again, the tilt returns
        s.on_control(&ControlSample::default());
        // ((4.5) with k1 = 0.8: a time constant of about 1.25 s)
        worst_roll_err_deg(&mut s, 8000);
        assert!(worst_roll_err_deg(&mut s, 100) < 0.5);
    }

    #[test]
    fn first_sample_initialises_level_and_later_ones_are_valid() {
        let mut s = stage();
        let a = s.process(&imu(1000, [0.0; 3])).unwrap();
        assert!(Quat::from_array(a.q).angle() < 1e-3, "{:?}", a.q);
        assert_ne!(a.status & attitude_status::CONVERGING, 0);
        let mut last = a;
        for k in 2..3000 {
            last = s.process(&imu(1000 * k, [0.0; 3])).unwrap();
        }
        assert_ne!(last.status & attitude_status::VALID, 0);
        assert_eq!(last.status & attitude_status::CONVERGING, 0);
        assert!((last.dt_s - 0.001).abs() < 1e-12);
        assert!((last.imu_rate_hz - 1000.0).abs() < 1.0);
    }

    #[test]
    fn watchdog_steps_propagate_and_do_not_double_integrate() {
        let mut s = stage();
        s.process(&imu(1000, [0.0; 3]));
        // rotate about z at 1 rad/s: three samples, then two missed deadlines
        for k in 2..5 {
            s.process(&imu(1000 * k, [0.0, 0.0, 1.0]));
        }
        let d1 = s.on_missed_deadline().unwrap();
        let d2 = s.on_missed_deadline().unwrap();
        assert_ne!(d1.status & attitude_status::DEGRADED, 0);
        assert_eq!(
            d2.trace.sensor_time_us, 4000,
            "the last real sample's trace is kept"
        );
        // the late sample at 7 ms integrates only the 1 ms not yet covered
        let a = s.process(&imu(7000, [0.0, 0.0, 1.0])).unwrap();
        assert!((a.dt_s - 0.001).abs() < 1e-9, "{}", a.dt_s);
        assert_eq!(s.counters.missed_deadlines, 2);
        // a sample older than what was integrated is refused
        assert!(s.process(&imu(6500, [0.0; 3])).is_none());
    }

    #[test]
    fn a_late_sample_replaces_the_extrapolation_instead_of_being_lost() {
        let mut s = stage();
        let mut twin = stage();
        for k in 1..5 {
            s.process(&imu(1000 * k, [0.0, 0.0, 1.0]));
            twin.process(&imu(1000 * k, [0.0, 0.0, 1.0]));
        }
        // the 5 ms sample comes after the deadline: extrapolated on 1 rad/s
        s.on_missed_deadline().unwrap();
        // ... but it says the rotation stopped; then the 6 ms one is on time
        let late = s.process(&imu(5000, [0.0; 3])).unwrap();
        assert!((late.dt_s - 0.001).abs() < 1e-9, "{}", late.dt_s);
        assert_eq!((s.counters.late_replayed, s.counters.time_rejected), (1, 0));
        twin.process(&imu(5000, [0.0; 3]));
        let a = s.process(&imu(6000, [0.0; 3])).unwrap();
        let b = twin.process(&imu(6000, [0.0; 3])).unwrap();
        assert_eq!(a.q, b.q, "as if it had come on time");
        // a repeat of an integrated time is still refused
        assert!(s.process(&imu(6000, [0.0; 3])).is_none());
        assert_eq!(s.counters.time_rejected, 1);
    }

    #[test]
    fn too_many_missed_deadlines_invalidate_the_estimate() {
        let mut s = stage();
        for k in 1..=1000 {
            s.process(&imu(1000 * k, [0.0; 3]));
        }
        let mut last = None;
        let missed = Config::default_config().estimator.max_missed_in_row;
        for _ in 0..missed {
            last = s.on_missed_deadline();
        }
        let last = last.unwrap();
        assert_eq!(last.status & attitude_status::VALID, 0);
        assert_eq!(
            last.status & attitude_status::IMU_STARVED,
            0,
            "a short gap is not a starvation"
        );
        // back within the rate window: valid at once
        let t = 1000 * (1001 + u64::from(missed));
        let back = s.process(&imu(t, [0.0; 3])).unwrap();
        assert_ne!(back.status & attitude_status::VALID, 0);
    }

    #[test]
    fn a_starved_stream_is_invalid_until_it_is_back_at_rate() {
        let c = Config::default_config();
        let mut s = stage();
        let first = s.process(&imu(1000, [0.0; 3])).unwrap();
        assert_ne!(
            first.status & attitude_status::IMU_RATE_LOW,
            0,
            "not yet proven"
        );
        let mut t = 1000;
        for _ in 0..1000 {
            t += 1000;
            s.process(&imu(t, [0.0; 3]));
        }
        let ok = s.process(&imu(t + 1000, [0.0; 3])).unwrap();
        t += 1000;
        assert_ne!(ok.status & attitude_status::VALID, 0);
        assert_eq!(ok.status & attitude_status::IMU_RATE_LOW, 0);
        assert!((ok.imu_rate_hz - 1000.0).abs() < 1.0, "{}", ok.imu_rate_hz);
        // 200 ms with a sample every 10 ms (the watchdog fills the gaps)
        let mut invalid = 0;
        for _ in 0..20 {
            for _ in 0..9 {
                s.on_missed_deadline();
            }
            t += 10_000;
            let a = s.process(&imu(t, [0.0; 3])).unwrap();
            if a.status & attitude_status::VALID == 0 {
                invalid += 1;
                assert_ne!(a.status & attitude_status::IMU_STARVED, 0);
            }
        }
        assert!(invalid >= 14, "{invalid} of 20 real samples refused");
        assert_eq!(s.counters.starvations, 1);
        // back at rate: valid again after a window at rate
        let window_ms = c.estimator.rate_window_ms as u64;
        let mut valid_after_ms = None;
        for k in 1..=4 * window_ms {
            t += 1000;
            let a = s.process(&imu(t, [0.0; 3])).unwrap();
            if a.status & attitude_status::VALID != 0 && valid_after_ms.is_none() {
                valid_after_ms = Some(k);
            }
        }
        let k = valid_after_ms.expect("valid again");
        assert!(k <= 2 * window_ms + 1, "valid after {k} ms");
    }

    #[test]
    fn live_observer_gains_keep_the_state() {
        let c = Config::default_config();
        let mut s = EstimatorStage::new(&c).unwrap();
        let mut twin = EstimatorStage::new(&c).unwrap();
        for k in 1..500 {
            s.process(&imu(1000 * k, [0.0, 0.0, 0.2]));
            twin.process(&imu(1000 * k, [0.0, 0.0, 0.2]));
        }
        let tuned = flight_settings::params::set(&c, "OBS_K1", 1.6).unwrap();
        let tuned = flight_settings::params::set(&tuned, "OBS_ACC_CUT", 20.0).unwrap();
        assert_eq!(
            s.apply_params(&flight_settings::params::to_sample(&tuned, 1, 0)),
            Ok(true)
        );
        assert_eq!(s.gains().k1, 1.6);
        assert_eq!(s.est.settings().accel_cutoff_hz, 20.0);
        // the next step starts from the same state: Q̂ moves by one step only
        let a = s.process(&imu(500_000, [0.0, 0.0, 0.2])).unwrap();
        let b = twin.process(&imu(500_000, [0.0, 0.0, 0.2])).unwrap();
        let d = Quat::from_array(a.q).inverse().mul(&Quat::from_array(b.q));
        assert!(d.angle() < 1e-4, "{}", d.angle());
        // a controller-only change leaves the observer alone
        let ctl = flight_settings::params::set(&tuned, "ATT_PD_ALPHA", 5.0).unwrap();
        assert_eq!(
            s.apply_params(&flight_settings::params::to_sample(&ctl, 2, 0)),
            Ok(false)
        );
        // k3 ≤ k4 is refused (Section 4.1)
        let mut bad = flight_settings::params::to_sample(&ctl, 3, 0);
        bad.observer_k[3] = 0.05;
        assert!(s.apply_params(&bad).unwrap_err().contains("observer.k3"));
        assert_eq!(s.gains().k4, 0.01);
    }

    #[test]
    fn bad_values_never_reach_the_estimate() {
        let mut s = stage();
        s.process(&imu(1000, [0.0; 3]));
        for (k, bad) in [f64::NAN, f64::INFINITY, -f64::INFINITY, 1e30]
            .into_iter()
            .enumerate()
        {
            let mut x = imu(2000 + 1000 * k as u64, [bad, 0.0, 0.0]);
            x.accel_m_s2 = [bad, 0.0, 0.0];
            x.mag_gauss = [0.0, bad, 0.0];
            let a = s.process(&x).unwrap();
            assert!(a
                .q
                .iter()
                .chain(&a.rate_rad_s)
                .chain(&a.gyro_bias_rad_s)
                .all(|v| v.is_finite()));
            assert_ne!(a.status & attitude_status::INPUT_REJECTED, 0);
        }
        assert_eq!(s.counters.rejected, 4);
    }

    #[test]
    fn watchdog_deadlines_tick_on_the_grid_of_the_last_arrival() {
        let c = Config::default_config();
        let mut w = Watchdog::new(&c);
        assert_eq!(w.deadline_ns(), None, "no deadline before the first sample");
        w.arrived(1_000_000);
        // period 1 ms, slack 1.0 period (estimator.deadline_slack)
        let d = w.deadline_ns().unwrap();
        assert_eq!(d, 1_000_000 + 1_000_000 + 1_000_000);
        assert!(!w.missed(d, d - 1));
        assert!(w.missed(d, d + 300_000));
        // the next one is a period later on the same grid, not from now
        assert_eq!(w.deadline_ns().unwrap(), d + 1_000_000);
        w.arrived(5_000_000);
        assert_eq!(w.deadline_ns().unwrap(), 7_000_000);
        let mut off = Watchdog::new(
            &c.with_overrides(&["estimator.watchdog=false".into()])
                .unwrap(),
        );
        off.arrived(1);
        assert_eq!(off.deadline_ns(), None);
        assert!(!off.missed(0, u64::MAX));
    }
}
