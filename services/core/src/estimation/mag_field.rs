//! Magnetic disturbance handling for the magnetometer terms of (4.5)/(4.6):
//! the field the observer trusts is described by its norm ‖m‖ and the sine
//! of its dip against the estimated vertical û_B (4.2) — the two things a
//! heading cannot change. A field away from that reference (a magnet, a
//! steel beam, a motor current) is a disturbance: the magnetic weight is
//! then zero and the heading rides on the gyroscope. A field that differs
//! but stays put (a new room, a constant offset) becomes the new reference
//! once it has been stable for `new_field_s` of motion. The published VQF
//! filter (Laidig & Seel 2023, Section 3.3) is the model for this design.
//!
//! Plain data, no allocation: one [`MagFieldTracker::update`] per sample.

/// The settings (all in the units of the magnetometer and seconds).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MagFieldSettings {
    /// Disturbed when `|‖m‖/‖m_ref‖ − 1|` exceeds this…
    pub norm_tol: f64,
    /// …or the sine of the dip differs from the reference's by more.
    pub dip_tol: f64,
    /// A new field is accepted after it has stayed within the tolerances of
    /// itself this long while the sensor turns. 0: the reference never moves.
    pub new_field_s: f64,
    /// The sensor "turns" above this rate, rad/s (a field that stays put
    /// while the sensor turns is earth-fixed, not fixed to the sensor).
    pub new_field_min_rate_rad_s: f64,
    /// After this long disturbed, the magnetometer is used again at reduced
    /// weight (a heading on the gyro alone drifts without bound).
    pub max_reject_s: f64,
}

/// Norm and sine of the dip of a field.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NormDip {
    pub norm: f64,
    pub sin_dip: f64,
}

impl NormDip {
    fn close_to(&self, r: &NormDip, s: &MagFieldSettings) -> bool {
        r.norm > 0.0
            && (self.norm / r.norm - 1.0).abs() <= s.norm_tol
            && (self.sin_dip - r.sin_dip).abs() <= s.dip_tol
    }
}

/// After a disturbance ends, the field must look right this long before
/// the magnetometer is trusted again, s.
const MIN_UNDISTURBED_S: f64 = 0.5;
/// Time constant with which an undisturbed reference follows the field, s.
const REFERENCE_TAU_S: f64 = 20.0;
/// Time constant of the candidate's average, s.
const CANDIDATE_TAU_S: f64 = 1.0;
/// Weight of the magnetometer after `max_reject_s` of disturbance.
const LATE_WEIGHT: f64 = 0.5;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MagFieldTracker {
    settings: MagFieldSettings,
    reference: NormDip,
    candidate: NormDip,
    candidate_s: f64,
    undisturbed_s: f64,
    disturbed: bool,
    reject_s: f64,
}

impl MagFieldTracker {
    /// Starts with `reference` (from m_I) as the trusted field.
    pub fn new(settings: MagFieldSettings, reference: NormDip) -> Self {
        Self {
            settings,
            reference,
            candidate: reference,
            candidate_s: 0.0,
            undisturbed_s: MIN_UNDISTURBED_S,
            disturbed: false,
            reject_s: 0.0,
        }
    }

    /// Back to the configured reference.
    pub fn reset(&mut self, reference: NormDip) {
        *self = Self::new(self.settings, reference);
    }

    pub fn reference(&self) -> NormDip {
        self.reference
    }

    pub fn disturbed(&self) -> bool {
        self.disturbed
    }

    /// One sample of the (prefiltered) field's norm and dip, the gyro rate
    /// norm, over `dt`. Returns the weight of the magnetic terms (0..1).
    #[inline]
    pub fn update(&mut self, m: NormDip, rate_rad_s: f64, dt: f64) -> f64 {
        let s = self.settings;
        if m.close_to(&self.reference, &s) {
            self.undisturbed_s += dt;
            if self.undisturbed_s >= MIN_UNDISTURBED_S {
                self.disturbed = false;
                // the earth field itself drifts slowly (temperature, place)
                let k = (dt / REFERENCE_TAU_S).min(1.0);
                self.reference.norm += k * (m.norm - self.reference.norm);
                self.reference.sin_dip += k * (m.sin_dip - self.reference.sin_dip);
            }
        } else {
            self.undisturbed_s = 0.0;
            self.disturbed = true;
        }

        if s.new_field_s > 0.0 {
            if m.close_to(&self.candidate, &s) {
                let k = (dt / CANDIDATE_TAU_S).min(1.0);
                self.candidate.norm += k * (m.norm - self.candidate.norm);
                self.candidate.sin_dip += k * (m.sin_dip - self.candidate.sin_dip);
                if rate_rad_s >= s.new_field_min_rate_rad_s {
                    self.candidate_s += dt;
                }
            } else {
                self.candidate = m;
                self.candidate_s = 0.0;
            }
            if self.disturbed && self.candidate_s >= s.new_field_s {
                self.reference = self.candidate;
                self.disturbed = false;
                self.undisturbed_s = MIN_UNDISTURBED_S;
            }
        }

        if self.disturbed {
            self.reject_s += dt;
            if s.max_reject_s > 0.0 && self.reject_s > s.max_reject_s {
                LATE_WEIGHT
            } else {
                0.0
            }
        } else {
            self.reject_s = (self.reject_s - 2.0 * dt).max(0.0);
            1.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings() -> MagFieldSettings {
        MagFieldSettings {
            norm_tol: 0.1,
            dip_tol: 0.05,
            new_field_s: 5.0,
            new_field_min_rate_rad_s: 0.2,
            max_reject_s: 60.0,
        }
    }

    const EARTH: NormDip = NormDip {
        norm: 1.0,
        sin_dip: 0.9,
    };

    #[test]
    fn a_disturbance_is_rejected_and_the_earth_field_taken_back() {
        let mut t = MagFieldTracker::new(settings(), EARTH);
        assert_eq!(t.update(EARTH, 0.0, 0.01), 1.0);
        let magnet = NormDip {
            norm: 1.5,
            sin_dip: 0.6,
        };
        // a disturbance that does not stay put (the sensor is still)
        for _ in 0..1000 {
            assert_eq!(t.update(magnet, 0.0, 0.01), 0.0);
        }
        assert!(t.disturbed());
        // back to the earth field: trusted after 0.5 s
        let mut w = 0.0;
        for _ in 0..40 {
            w = t.update(EARTH, 0.0, 0.01);
        }
        assert_eq!(w, 0.0);
        for _ in 0..20 {
            w = t.update(EARTH, 0.0, 0.01);
        }
        assert_eq!(w, 1.0);
    }

    #[test]
    fn a_new_field_that_stays_put_while_turning_is_accepted() {
        let mut t = MagFieldTracker::new(settings(), EARTH);
        let room = NormDip {
            norm: 0.7,
            sin_dip: 0.8,
        };
        let mut accepted_after = None;
        for k in 0..1000 {
            if t.update(room, 1.0, 0.01) > 0.0 {
                accepted_after = Some(k as f64 * 0.01);
                break;
            }
        }
        let after = accepted_after.expect("never accepted");
        assert!((after - 5.0).abs() < 0.05, "{after} s");
        assert!((t.reference().norm - 0.7).abs() < 1e-9);
    }

    #[test]
    fn the_reference_never_moves_when_new_fields_are_off() {
        let mut s = settings();
        s.new_field_s = 0.0;
        s.max_reject_s = 2.0;
        let mut t = MagFieldTracker::new(s, EARTH);
        let room = NormDip {
            norm: 0.7,
            sin_dip: 0.8,
        };
        let w: Vec<f64> = (0..300).map(|_| t.update(room, 1.0, 0.01)).collect();
        assert_eq!(w[100], 0.0);
        // after max_reject_s the magnetometer is used again, at half weight
        assert_eq!(w[299], LATE_WEIGHT);
        assert_eq!(t.reference(), EARTH);
    }
}
