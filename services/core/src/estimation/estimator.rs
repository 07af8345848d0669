//! [`AttitudeEstimator`]: the per-IMU-sample object the estimator process,
//! `quadctl estimate` and the BROAD evaluation call. It prefilters the
//! samples (Section 4.3), runs the [`Observer`] of (4.1)–(4.8) and, around
//! it, the robustness extensions.
//!
//! ## Robustness extensions
//! Each one is a key of `[observer]` (see [`Robustness`]), off at zero;
//! `config/thesis.toml` turns them all off and is exactly the thesis
//! observer, `config/default.toml` flies with the rotor-drag model, the
//! yaw-only magnetometer correction and the magnetometer tests.

use crate::config::ObserverConfig;
use crate::estimation::aiding::{VelocityAiding, VelocityAidingSettings, VelocityInput};
use crate::estimation::filters::{BodyTurn, LowPass3};
use crate::estimation::mag_field::{MagFieldSettings, MagFieldTracker, NormDip};
use crate::estimation::observer::{sat, Corrections, Gains, Observer, ObserverError, E3};
use crate::flags::attitude_status;
use crate::math::{Quat, Vec3};

/// Extensions beyond the thesis, each off at zero (the thesis equations).
///
/// Evaluated on the ten BROAD trials (`bench --bin broad_eval`, mean total
/// RMSE with the gains (4.18) throughout): thesis 9.30°; gyro-frame
/// prefilters at 40/10 Hz 9.00°, at 0.05/1 Hz 4.71°; + magnetometer norm
/// test 3.08°; + dip test 2.75°; + rest bias 2.71°; + the bias learning
/// gated by ‖a‖ (1 m/s²) 2.40°, no trial more than 0.7° worse than VQF's
/// (`config/observer-broad.toml`; without the gate fast translation was
/// 2.0° worse).
/// The accelerometer norm gate made it worse alone (13.1–13.8°: it lets
/// through the instants of a shaking motion where ‖a‖ crosses g tilted,
/// while the linear u_B = −a_B/g of (4.1) averages translation out) and
/// changes nothing on top of the gyro-frame filter; it stays off.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Robustness {
    /// The gravity terms (k1, k3) fade linearly to zero as `|‖a_B‖ − g|`
    /// (prefiltered) grows to this, m/s²: the accelerometer measures more
    /// than gravity under translation. 0: off.
    pub accel_reject_m_s2: f64,
    /// The bias terms of (4.6) (σ_b: k3 and k4) fade linearly to zero as
    /// `|‖a_B‖ − g|` of the raw sample grows to this, m/s². Under
    /// translation the gravity innovation is wrong in a direction that
    /// persists for seconds, and b̂ integrates it: the BROAD fast
    /// translation trial drove ‖b̂‖ 0.005 rad/s off the bias it had at rest
    /// before and after, and the heading drifted 5°. The attitude
    /// corrections (k1, k2) are untouched. 0: off.
    pub bias_accel_reject_m_s2: f64,
    /// The magnetic terms (k2, k4) keep their weight while
    /// `|‖m_B‖/‖m_I‖ − 1|` (prefiltered m_B) is below this and fade linearly
    /// to zero at twice this (needs m_I in the magnetometer's unit). 0: off.
    pub mag_norm_reject: f64,
    /// …and the same for the sine of the dip of m_B (against û_B) against
    /// that of m_I (≈ rad for small differences). 0: off.
    pub mag_dip_reject_rad: f64,
    /// At rest, b̂ is pulled to the low-passed gyro with this rate, 1/s. 0: off.
    /// Never while airborne once the pipeline has said the vehicle is on the
    /// ground ([`AttitudeEstimator::set_airborne`]): a steady hover looks like
    /// rest and would drag b̂; offline (no airborne flag) the detector alone
    /// decides.
    pub rest_bias_gain: f64,
    /// Rest: the low-passed gyro stays below this, rad/s…
    pub rest_gyro_rad_s: f64,
    /// …and the low-passed accelerometer within this of where it was, m/s²…
    pub rest_accel_m_s2: f64,
    /// …for at least this long, s.
    pub rest_time_s: f64,
    /// Run the prefilters in the frame propagated by the gyro alone
    /// (ω_B − b̂, no correction) instead of the body frame: each step the
    /// filter state turns with the body as the gyro says before the new
    /// sample is blended in. Rotation then causes no filter lag, so the
    /// cutoffs can be low enough to average out translational acceleration
    /// without delaying the attitude (the idea of the VQF filter's
    /// almost-inertial frame, Laidig & Seel 2023). false: the thesis
    /// body-frame filters.
    pub prefilter_in_gyro_frame: bool,
    /// Rotor-drag accelerometer model: μ̂, the body-horizontal specific
    /// force per m/s of body-horizontal velocity, 1/s (Martin & Salaün
    /// 2010; Leishman et al. 2014). A multirotor's accelerometer reads
    /// `a_xy ≈ −μ v_xy`, not gravity, while it accelerates; with μ̂ > 0 the
    /// estimator carries a body velocity v̂_B and the gravity direction
    /// handed to (4.5)/(4.6) is corrected by the velocity innovation (see
    /// [`AttitudeEstimator`]'s drag model). 0: off (u_B = −a_B/g of (4.1)).
    pub drag_per_s: f64,
    /// Natural frequency of the velocity–tilt loop of the drag model,
    /// rad/s (damping 1/√2).
    pub drag_observer_rad_s: f64,
    /// The magnetometer corrects the heading about the estimated vertical
    /// only ([`Observer::corrections_with`]). false: (4.5)/(4.6) as written.
    pub mag_yaw_only: bool,
    /// Track the field ([`MagFieldTracker`]): a field that differs from the
    /// reference (norm `mag_norm_reject`, dip `mag_dip_reject_rad`) gets
    /// no weight at all; one that has stayed within those tolerances of
    /// itself this long while the sensor turns becomes the new reference,
    /// s. 0: off (the fixed ramps against m_I above).
    pub mag_new_field_s: f64,
    /// "Turns": above this rate, rad/s.
    pub mag_new_field_min_rate_rad_s: f64,
    /// Disturbed longer than this, the magnetometer is used again at half
    /// weight, s (0: never).
    pub mag_max_reject_s: f64,
    /// The published Q̂ is carried forward by this much along ω_B − b̂, s:
    /// the group delay of the autopilot's IMU filter (PX4's 30 Hz
    /// second-order low-pass, Section 5.2.2: ≈ 7.5 ms), which otherwise
    /// shows as an attitude lag of rate × delay in fast manoeuvres. The
    /// observer's own state is not changed. 0: off.
    pub output_lead_s: f64,
    /// The autopilot's velocity takes the linear acceleration out of the
    /// accelerometer ([`crate::estimation::aiding`]); while it is in use it
    /// replaces the drag model. `observer_rad_s` 0: off.
    pub velocity: VelocityAidingSettings,
}

impl Robustness {
    fn check(&self) -> Result<(), ObserverError> {
        for (name, v) in [
            ("accel_reject_m_s2", self.accel_reject_m_s2),
            ("bias_accel_reject_m_s2", self.bias_accel_reject_m_s2),
            ("mag_norm_reject", self.mag_norm_reject),
            ("mag_dip_reject_rad", self.mag_dip_reject_rad),
            ("rest_bias_gain", self.rest_bias_gain),
            ("rest_gyro_rad_s", self.rest_gyro_rad_s),
            ("rest_accel_m_s2", self.rest_accel_m_s2),
            ("rest_time_s", self.rest_time_s),
            ("drag_per_s", self.drag_per_s),
            ("drag_observer_rad_s", self.drag_observer_rad_s),
            ("mag_new_field_s", self.mag_new_field_s),
            (
                "mag_new_field_min_rate_rad_s",
                self.mag_new_field_min_rate_rad_s,
            ),
            ("mag_max_reject_s", self.mag_max_reject_s),
            ("output_lead_s", self.output_lead_s),
            ("velocity_observer_rad_s", self.velocity.observer_rad_s),
            ("velocity_max_age_s", self.velocity.max_age_s),
            ("velocity_max_jump_m_s", self.velocity.max_jump_m_s),
            ("velocity_recover_s", self.velocity.recover_s),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ObserverError::Setting(name, format!("{v} must be ≥ 0")));
            }
        }
        if self.drag_per_s > 0.0 && self.drag_observer_rad_s <= 0.0 {
            return Err(ObserverError::Setting(
                "drag_observer_rad_s",
                "must be > 0 when drag_per_s is on".into(),
            ));
        }
        let v = &self.velocity;
        if v.enabled() && !(v.max_age_s > 0.0 && v.max_jump_m_s > 0.0) {
            return Err(ObserverError::Setting(
                "velocity_max_age_s",
                "velocity_max_age_s and velocity_max_jump_m_s must be > 0 when velocity aiding is on"
                    .into(),
            ));
        }
        Ok(())
    }
}

/// Everything [`AttitudeEstimator`] needs (the `[observer]` section plus g).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObserverSettings {
    pub gains: Gains,
    /// m_I, NED; only its direction matters unless `mag_norm_reject` is on.
    pub mag_ref: Vec3,
    pub initial_bias_rad_s: Vec3,
    pub accel_cutoff_hz: f64,
    pub mag_cutoff_hz: f64,
    /// A held magnetometer value is used for at most this long, s.
    pub mag_max_age_s: f64,
    /// g of u_B = −a_B/g (4.1).
    pub gravity_m_s2: f64,
    pub robust: Robustness,
}

impl ObserverSettings {
    /// From the `[observer]` section and g (`[vehicle] gravity_m_s2`).
    pub fn from_config(c: &ObserverConfig, gravity_m_s2: f64) -> Self {
        Self {
            gains: Gains {
                k1: c.k1,
                k2: c.k2,
                k3: c.k3,
                k4: c.k4,
                kb: c.kb,
                delta: c.delta,
            },
            mag_ref: Vec3::from(c.mag_ref),
            initial_bias_rad_s: Vec3::from(c.initial_bias_rad_s),
            accel_cutoff_hz: c.accel_cutoff_hz,
            mag_cutoff_hz: c.mag_cutoff_hz,
            mag_max_age_s: c.mag_max_age_s,
            gravity_m_s2,
            robust: Robustness {
                accel_reject_m_s2: c.accel_reject_m_s2,
                bias_accel_reject_m_s2: c.bias_accel_reject_m_s2,
                mag_norm_reject: c.mag_norm_reject,
                mag_dip_reject_rad: c.mag_dip_reject_rad,
                rest_bias_gain: c.rest_bias_gain,
                rest_gyro_rad_s: c.rest_gyro_rad_s,
                rest_accel_m_s2: c.rest_accel_m_s2,
                rest_time_s: c.rest_time_s,
                prefilter_in_gyro_frame: c.prefilter_in_gyro_frame,
                drag_per_s: c.drag_per_s,
                drag_observer_rad_s: c.drag_observer_rad_s,
                mag_yaw_only: c.mag_yaw_only,
                mag_new_field_s: c.mag_new_field_s,
                mag_new_field_min_rate_rad_s: c.mag_new_field_min_rate_rad_s,
                mag_max_reject_s: c.mag_max_reject_s,
                output_lead_s: c.output_lead_s,
                velocity: VelocityAidingSettings {
                    observer_rad_s: c.velocity_observer_rad_s,
                    max_age_s: c.velocity_max_age_s,
                    max_jump_m_s: c.velocity_max_jump_m_s,
                    recover_s: c.velocity_recover_s,
                },
            },
        }
    }
}

/// What the magnetometer gives in one IMU step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MagInput<'a> {
    /// A new measurement.
    Fresh(&'a Vec3),
    /// No new measurement; the last one is still good (slower magnetometer).
    Held,
    /// No usable magnetometer: the magnetic terms are skipped.
    Unavailable,
}

/// The observer's output for one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Q̂, sensor → NED, η ≥ 0.
    pub q: Quat,
    /// b̂ of (4.8), rad/s.
    pub bias_rad_s: Vec3,
    /// ω_B − b̂, rad/s (the rate the controllers use).
    pub rate_rad_s: Vec3,
    /// `crate::flags::attitude_status` bits: BIAS_SATURATED, MAG_UNUSED,
    /// ACCEL_UNUSED (the process adds VALID, DEGRADED, …).
    pub status: u32,
}

/// Largest tilt innovation ‖κ e‖ of the drag model (sin 30°).
const DRAG_MAX_INNOVATION: f64 = 0.5;

/// Low-pass used by the rest detector (fixed: it only smooths sensor noise).
const REST_FILTER_HZ: f64 = 2.0;

/// The observer with its prefilters and the optional robustness logic:
/// call [`update`](Self::update) once per IMU sample.
#[derive(Debug, Clone)]
pub struct AttitudeEstimator {
    settings: ObserverSettings,
    observer: Observer,
    accel_lp: LowPass3,
    mag_lp: LowPass3,
    /// Time since the last fresh magnetometer sample went into `mag_lp`.
    mag_age_s: f64,
    last_gyro: Vec3,
    rate: Vec3,
    status: u32,
    // rest detector
    rest_gyro_lp: LowPass3,
    rest_accel_lp: LowPass3,
    rest_anchor: Vec3,
    rest_s: f64,
    /// v̂_B of the rotor-drag model, m/s.
    drag_v_b: Vec3,
    /// The rotors carry the vehicle ([`set_airborne`](Self::set_airborne)):
    /// only then does the drag model hold.
    airborne: bool,
    /// `set_airborne(false)` was called: the airborne flag is known (the
    /// pipeline), not assumed (a recording).
    airborne_known: bool,
    mag_field: MagFieldTracker,
    aiding: VelocityAiding,
}

impl AttitudeEstimator {
    /// From the `[observer]` section and g.
    pub fn new(config: &ObserverConfig, gravity_m_s2: f64) -> Result<Self, ObserverError> {
        Self::from_settings(ObserverSettings::from_config(config, gravity_m_s2))
    }

    pub fn from_settings(s: ObserverSettings) -> Result<Self, ObserverError> {
        s.robust.check()?;
        if !(s.gravity_m_s2.is_finite() && s.gravity_m_s2 > 0.0) {
            return Err(ObserverError::Setting(
                "gravity",
                format!("{} must be > 0", s.gravity_m_s2),
            ));
        }
        for (name, v) in [
            ("accel_cutoff_hz", s.accel_cutoff_hz),
            ("mag_cutoff_hz", s.mag_cutoff_hz),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ObserverError::Setting(name, format!("{v} must be > 0")));
            }
        }
        if !(s.mag_max_age_s.is_finite() && s.mag_max_age_s >= 0.0) {
            return Err(ObserverError::Setting(
                "mag_max_age_s",
                format!("{} must be ≥ 0", s.mag_max_age_s),
            ));
        }
        let mut observer = Observer::new(s.gains, &s.mag_ref)?;
        observer.reset(&Quat::IDENTITY, &s.initial_bias_rad_s);
        Ok(Self {
            settings: s,
            observer,
            accel_lp: LowPass3::new(s.accel_cutoff_hz),
            mag_lp: LowPass3::new(s.mag_cutoff_hz),
            mag_age_s: f64::INFINITY,
            last_gyro: Vec3::zeros(),
            rate: Vec3::zeros(),
            status: 0,
            rest_gyro_lp: LowPass3::new(REST_FILTER_HZ),
            rest_accel_lp: LowPass3::new(REST_FILTER_HZ),
            rest_anchor: Vec3::zeros(),
            rest_s: 0.0,
            drag_v_b: Vec3::zeros(),
            airborne: true,
            airborne_known: false,
            mag_field: MagFieldTracker::new(mag_field_settings(&s.robust), reference_field(&s)),
            aiding: VelocityAiding::new(s.robust.velocity),
        })
    }

    pub fn settings(&self) -> &ObserverSettings {
        &self.settings
    }

    /// New gains (4.18) and prefilter cutoffs while running (live tuning
    /// from a ground station): Q̂, b̂ and the prefilter outputs are kept, so
    /// the estimate does not jump; only the dynamics from now on change.
    pub fn set_gains(
        &mut self,
        gains: Gains,
        accel_cutoff_hz: f64,
        mag_cutoff_hz: f64,
    ) -> Result<(), ObserverError> {
        gains.check()?;
        for (name, v) in [
            ("accel_cutoff_hz", accel_cutoff_hz),
            ("mag_cutoff_hz", mag_cutoff_hz),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ObserverError::Setting(name, format!("{v} must be > 0")));
            }
        }
        // A filter restarted at its current output continues from there.
        let refilter = |old: &LowPass3, cutoff_hz: f64| {
            let mut f = LowPass3::new(cutoff_hz);
            if old.started() {
                f.update(&old.value(), 0.0);
            }
            f
        };
        if accel_cutoff_hz != self.settings.accel_cutoff_hz {
            self.accel_lp = refilter(&self.accel_lp, accel_cutoff_hz);
        }
        if mag_cutoff_hz != self.settings.mag_cutoff_hz {
            self.mag_lp = refilter(&self.mag_lp, mag_cutoff_hz);
        }
        self.observer.gains = gains;
        self.settings.gains = gains;
        self.settings.accel_cutoff_hz = accel_cutoff_hz;
        self.settings.mag_cutoff_hz = mag_cutoff_hz;
        Ok(())
    }

    /// Restarts the observer at `q0`, `b0` and clears the prefilters.
    pub fn reset(&mut self, q0: &Quat, b0: &Vec3) {
        self.observer.reset(q0, b0);
        self.accel_lp.reset();
        self.mag_lp.reset();
        self.mag_age_s = f64::INFINITY;
        self.last_gyro = Vec3::zeros();
        self.rate = Vec3::zeros();
        self.status = 0;
        self.rest_gyro_lp.reset();
        self.rest_accel_lp.reset();
        self.rest_s = 0.0;
        self.drag_v_b = Vec3::zeros();
        self.mag_field.reset(reference_field(&self.settings));
        self.aiding.reset();
    }

    /// Q̂ (sensor → NED), η ≥ 0.
    pub fn q(&self) -> Quat {
        self.observer.q().positive()
    }

    /// b̂, rad/s.
    pub fn bias(&self) -> Vec3 {
        *self.observer.bias()
    }

    /// ω_B − b̂ of the last step, rad/s.
    pub fn rate(&self) -> Vec3 {
        self.rate
    }

    /// attitude_status bits of the last step.
    pub fn status(&self) -> u32 {
        self.status
    }

    pub fn estimate(&self) -> Estimate {
        let lead = self.settings.robust.output_lead_s;
        let q = if lead > 0.0 {
            self.observer
                .q
                .integrate_body_rate(&self.rate, lead)
                .positive()
        } else {
            self.q()
        };
        Estimate {
            q,
            bias_rad_s: self.bias(),
            rate_rad_s: self.rate,
            status: self.status,
        }
    }

    /// One IMU sample: gyro ω_B (rad/s), accelerometer a_B (m/s²) and a
    /// fresh magnetometer sample m_B, over `dt` seconds since the previous
    /// sample. `None` (or a non-finite value) means that sensor is not
    /// usable this sample and its correction is skipped. A non-finite gyro
    /// is replaced by the last good one; a non-finite or non-positive dt
    /// leaves the state as it is.
    #[inline]
    pub fn update(
        &mut self,
        gyro: &Vec3,
        accel: Option<&Vec3>,
        mag: Option<&Vec3>,
        dt: f64,
    ) -> Estimate {
        let mag = match mag {
            Some(m) => MagInput::Fresh(m),
            None => MagInput::Unavailable,
        };
        self.update_with_mag(gyro, accel, mag, dt)
    }

    /// [`update_aided`](Self::update_aided) without a velocity stream.
    pub fn update_with_mag(
        &mut self,
        gyro: &Vec3,
        accel: Option<&Vec3>,
        mag: MagInput<'_>,
        dt: f64,
    ) -> Estimate {
        self.update_aided(gyro, accel, mag, VelocityInput::Unavailable, dt)
    }

    /// [`update`](Self::update) for a magnetometer slower than the IMU: the
    /// magnetometer prefilter runs at the magnetometer's own sample times,
    /// and its output is used while it is younger than `mag_max_age_s`;
    /// and with the autopilot's velocity (NED, m/s), used while the stream
    /// is healthy ([`VelocityAiding`]).
    pub fn update_aided(
        &mut self,
        gyro: &Vec3,
        accel: Option<&Vec3>,
        mag: MagInput<'_>,
        velocity: VelocityInput<'_>,
        dt: f64,
    ) -> Estimate {
        if !(dt.is_finite() && dt > 0.0) {
            return self.estimate();
        }
        let finite = |v: &&Vec3| v.iter().all(|x| x.is_finite());
        if finite(&gyro) {
            self.last_gyro = *gyro;
        }
        let omega = self.last_gyro;
        let s = &self.settings;
        let g = s.gravity_m_s2;
        if s.robust.prefilter_in_gyro_frame {
            let turn = BodyTurn::new(&((omega - self.observer.b) * dt));
            // the drag model reads the specific force in the body frame
            // (thrust and rotor drag are body-fixed): its filter stays there
            if s.robust.drag_per_s <= 0.0 {
                self.accel_lp.turn(&turn);
            }
            self.mag_lp.turn(&turn);
        }

        let accel = accel.filter(finite);
        let a_f = accel.map(|a| self.accel_lp.update(a, dt));
        self.aiding.feed(velocity, dt);
        let k1 = self.observer.gains.k1;
        let aided = match accel {
            Some(a) if self.aiding.active() => self.aiding.gravity(&self.observer.q, a, k1, g, dt),
            _ => None,
        };
        // the drag model runs beside the aiding, so it takes over warm
        let drag = match a_f {
            Some(f) if s.robust.drag_per_s > 0.0 && self.airborne => {
                Some(self.drag_gravity(&f, &(omega - self.observer.b), dt))
            }
            _ => None,
        };
        let u_b = aided.or(drag).or(a_f.map(|a| a * (-1.0 / g)));
        let s = &self.settings;

        self.mag_age_s += dt;
        let m_f = match mag {
            MagInput::Fresh(m) if finite(&m) => {
                let age = if self.mag_lp.started() {
                    self.mag_age_s
                } else {
                    0.0
                };
                self.mag_age_s = 0.0;
                Some(self.mag_lp.update(m, age))
            }
            MagInput::Held if self.mag_lp.started() && self.mag_age_s <= s.mag_max_age_s => {
                Some(self.mag_lp.value())
            }
            _ => None,
        };

        // the aided direction has the acceleration taken out: no norm gate
        let w_u = match a_f {
            Some(_) if aided.is_some() => 1.0,
            Some(a) => ramp((a.norm() - g).abs(), s.robust.accel_reject_m_s2),
            None => 0.0,
        };
        let w_v = match m_f {
            Some(m) if s.robust.mag_new_field_s > 0.0 => {
                let rate = (omega - self.observer.b).norm();
                self.track_field(&m, rate, dt)
            }
            Some(m) => self.mag_weight(&m),
            None => 0.0,
        };
        let s = &self.settings;

        let mut c = self.observer.corrections_with(
            u_b.as_ref(),
            m_f.as_ref(),
            w_u,
            w_v,
            s.robust.mag_yaw_only,
        );
        let gate = s.robust.bias_accel_reject_m_s2;
        if let Some(a) = accel.filter(|_| gate > 0.0 && aided.is_none()) {
            c.sigma_b *= ramp((a.norm() - g).abs(), gate);
        }
        let before = self.observer;
        self.rate = self.observer.step(&omega, &c, dt);
        if let Some(a) = accel {
            self.rest_bias(&omega, a, dt);
        }
        if !(self.observer.q.is_finite() && self.observer.b.iter().all(|x| x.is_finite())) {
            // cannot happen with finite inputs; never hand out a NaN state
            self.observer = before;
        }

        let mut status = 0;
        if self.observer.bias_saturated() {
            status |= attitude_status::BIAS_SATURATED;
        }
        if !c.used_v {
            status |= attitude_status::MAG_UNUSED;
        }
        if !c.used_u {
            status |= attitude_status::ACCEL_UNUSED;
        }
        status |= self.aiding.status(aided.is_some());
        self.status = status;
        self.estimate()
    }

    /// Gyro-only propagation (the watchdog's step when a sample is late):
    /// (4.7) with σ_R = 0, b̂ held; the prefilters age (and turn with the
    /// body in the gyro frame) but take no sample.
    pub fn propagate(&mut self, gyro: &Vec3, dt: f64) -> Estimate {
        if !(dt.is_finite() && dt > 0.0) {
            return self.estimate();
        }
        if gyro.iter().all(|x| x.is_finite()) {
            self.last_gyro = *gyro;
        }
        let c = Corrections {
            sigma_r: Vec3::zeros(),
            sigma_b: Vec3::zeros(),
            used_u: false,
            used_v: false,
        };
        if self.settings.robust.prefilter_in_gyro_frame {
            let turn = BodyTurn::new(&((self.last_gyro - self.observer.b) * dt));
            if self.settings.robust.drag_per_s <= 0.0 {
                self.accel_lp.turn(&turn);
            }
            self.mag_lp.turn(&turn);
        }
        self.mag_age_s += dt;
        self.aiding.feed(VelocityInput::Held, dt);
        self.rate = self.observer.step(&self.last_gyro, &c, dt);
        self.status = attitude_status::MAG_UNUSED | attitude_status::ACCEL_UNUSED;
        if self.observer.bias_saturated() {
            self.status |= attitude_status::BIAS_SATURATED;
        }
        self.estimate()
    }

    /// The drag model's gravity direction for (4.5)/(4.6), and one step of
    /// its velocity v̂_B.
    ///
    /// Body-frame kinematics with the specific force f = a_B (prefiltered):
    /// `v̇_B = g R̂ᵀe₃ + f − ω × v_B` ((3.9) in the body frame), and the
    /// rotor drag gives a measurement of the body-horizontal velocity,
    /// `Π v_B = −Π f/μ̂`. The innovation `e = −Π f/μ̂ − Π v̂_B` corrects v̂_B
    /// (gain √2 ω_n) and the tilt: u = û_B + κ e enters (4.5) in place of
    /// −a_B/g, so σ_R = k1 κ e × û_B. Linearised per axis the velocity and
    /// tilt errors obey `s² + √2 ω_n s + g k1 κ = 0`; κ = ω_n²/(g k1).
    /// In any steady flight (v̇ = 0) the fixed point is û_B = R̂ᵀe₃ = Rᵀe₃,
    /// whatever μ̂: a wrong μ̂ only shapes the transients. The vertical
    /// (NED) velocity is pulled to zero at ω_n (nothing measures it; a
    /// hovering vehicle holds its height).
    #[inline]
    fn drag_gravity(&mut self, f: &Vec3, rate: &Vec3, dt: f64) -> Vec3 {
        let r = &self.settings.robust;
        let g = self.settings.gravity_m_s2;
        let wn = r.drag_observer_rad_s;
        let k_v = core::f64::consts::SQRT_2 * wn;
        let kappa = wn * wn / (g * self.observer.gains.k1.max(1e-6));
        let u_hat = self.observer.q.rotate_inverse(&E3);
        let v = self.drag_v_b;
        let inv_mu = 1.0 / r.drag_per_s;
        let e = Vec3::new(-f.x * inv_mu - v.x, -f.y * inv_mu - v.y, 0.0);
        let v_dot = u_hat * g + f - rate.cross(&v) + e * k_v - u_hat * (wn * u_hat.dot(&v));
        self.drag_v_b = v + v_dot * dt;
        // a tilt innovation beyond 30° is a spike or a crash, not a manoeuvre
        u_hat + sat(&(e * kappa), DRAG_MAX_INNOVATION)
    }

    /// Whether the rotors carry the vehicle (the pipeline: the controller's
    /// airborne flag). The rotor-drag model holds only then: on the ground
    /// the accelerometer's body-horizontal reading is gravity on a slope,
    /// not drag (a vehicle at rest rolled 10° read as 24° after 1 s, and
    /// lifting off level after 8 s there left a 15° error). On the ground
    /// the gravity direction is −a_B/g of (4.1) and v̂_B = 0, the velocity
    /// at lift-off. Offline (recordings) it stays true.
    pub fn set_airborne(&mut self, airborne: bool) {
        if !airborne {
            self.drag_v_b = Vec3::zeros();
            self.airborne_known = true;
        }
        self.airborne = airborne;
    }

    /// The airborne flag last set ([`set_airborne`](Self::set_airborne);
    /// true offline, where nobody sets it).
    pub fn airborne(&self) -> bool {
        self.airborne
    }

    /// The velocity aiding: its state, its events to report once
    /// ([`VelocityAiding::take_event`]), a resume after a warm reset.
    pub fn aiding(&mut self) -> &mut VelocityAiding {
        &mut self.aiding
    }

    /// v̂_B of the drag model, m/s (zero when it is off).
    pub fn drag_velocity(&self) -> Vec3 {
        self.drag_v_b
    }

    /// Weight of the magnetic terms from the field tracker.
    #[inline]
    fn track_field(&mut self, m: &Vec3, rate_rad_s: f64, dt: f64) -> f64 {
        let nm = m.norm();
        if nm <= 0.0 {
            return 0.0;
        }
        let u_hat = self.observer.q.rotate_inverse(&E3);
        let now = NormDip {
            norm: nm,
            sin_dip: u_hat.dot(m) / nm,
        };
        self.mag_field.update(now, rate_rad_s, dt)
    }

    /// Whether the field tracker holds the magnetometer as disturbed.
    pub fn mag_disturbed(&self) -> bool {
        self.settings.robust.mag_new_field_s > 0.0 && self.mag_field.disturbed()
    }

    /// Weight of the magnetic terms from the field's norm and dip.
    #[inline]
    fn mag_weight(&self, m: &Vec3) -> f64 {
        let r = &self.settings.robust;
        let mut w = 1.0;
        if r.mag_norm_reject > 0.0 || r.mag_dip_reject_rad > 0.0 {
            let nm = m.norm();
            let nref = self.settings.mag_ref.norm();
            if r.mag_norm_reject > 0.0 {
                w *= dead_zone_ramp((nm / nref - 1.0).abs(), r.mag_norm_reject);
            }
            if r.mag_dip_reject_rad > 0.0 && nm > 0.0 {
                let u_hat = self.observer.q.rotate_inverse(&E3);
                let sin_dip = u_hat.dot(m) / nm;
                let sin_dip_ref = self.settings.mag_ref.z / nref;
                w *= dead_zone_ramp((sin_dip - sin_dip_ref).abs(), r.mag_dip_reject_rad);
            }
        }
        w
    }

    /// Rest detection and the rest bias pull (off when `rest_bias_gain` = 0).
    #[inline]
    fn rest_bias(&mut self, omega: &Vec3, accel: &Vec3, dt: f64) {
        let r = self.settings.robust;
        if r.rest_bias_gain <= 0.0 {
            return;
        }
        if self.airborne && self.airborne_known {
            self.rest_s = 0.0;
            return;
        }
        let w = self.rest_gyro_lp.update(omega, dt);
        let a = self.rest_accel_lp.update(accel, dt);
        if w.norm() < r.rest_gyro_rad_s && (a - self.rest_anchor).norm() < r.rest_accel_m_s2 {
            self.rest_s += dt;
        } else {
            self.rest_s = 0.0;
            self.rest_anchor = a;
        }
        if self.rest_s >= r.rest_time_s {
            let k = (r.rest_bias_gain * dt).min(1.0);
            let db = (w - self.observer.b) * k;
            self.observer.nudge_bias(&db, dt);
        }
    }

    /// True while the rest detector holds.
    pub fn at_rest(&self) -> bool {
        self.settings.robust.rest_bias_gain > 0.0 && self.rest_s >= self.settings.robust.rest_time_s
    }
}

fn mag_field_settings(r: &Robustness) -> MagFieldSettings {
    let tol = |x: f64| if x > 0.0 { x } else { f64::INFINITY };
    MagFieldSettings {
        norm_tol: tol(r.mag_norm_reject),
        dip_tol: tol(r.mag_dip_reject_rad),
        new_field_s: r.mag_new_field_s,
        new_field_min_rate_rad_s: r.mag_new_field_min_rate_rad_s,
        max_reject_s: r.mag_max_reject_s,
    }
}

/// m_I's norm and dip (NED: the dip's sine is m_z/‖m‖).
fn reference_field(s: &ObserverSettings) -> NormDip {
    let n = s.mag_ref.norm();
    NormDip {
        norm: n,
        sin_dip: if n > 0.0 { s.mag_ref.z / n } else { 0.0 },
    }
}

/// 1 up to `tol`, falling linearly to 0 at 2·`tol` (always 1 when `tol` = 0: off).
#[inline]
fn dead_zone_ramp(x: f64, tol: f64) -> f64 {
    if tol <= 0.0 {
        1.0
    } else {
        (2.0 - x / tol).clamp(0.0, 1.0)
    }
}

/// 1 at 0, falling linearly to 0 at `tol` (always 1 when `tol` = 0: off).
#[inline]
fn ramp(x: f64, tol: f64) -> f64 {
    if tol <= 0.0 {
        1.0
    } else {
        (1.0 - x / tol).clamp(0.0, 1.0)
    }
}
