//! The judge: what the simulator's rigid body did (SIH truth only), per
//! stick hold and over the hover. Angles in degrees, times on the
//! harness's clock (s).

use serde::Serialize;

/// One truth sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TruthSample {
    pub t: f64,
    pub roll_deg: f64,
    pub pitch_deg: f64,
    pub yaw_deg: f64,
    /// Above the first sample's altitude (the ground), m.
    pub alt_m: f64,
    /// Up, m/s.
    pub climb_m_s: f64,
}

/// Roll, pitch, yaw (ZYX, degrees) of a unit quaternion [w, x, y, z]
/// (NED → body, as HIL_STATE_QUATERNION carries it).
pub fn euler_deg(q: [f64; 4]) -> [f64; 3] {
    let n = q.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-12);
    let [w, x, y, z] = q.map(|v| v / n);
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll.to_degrees(), pitch.to_degrees(), yaw.to_degrees()]
}

/// The axis a hold tilts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    Roll,
    Pitch,
}

impl Axis {
    pub fn angle(self, s: &TruthSample) -> f64 {
        match self {
            Axis::Roll => s.roll_deg,
            Axis::Pitch => s.pitch_deg,
        }
    }
}

/// A pipeline process `--kill` can take down in a hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum KillRole {
    Ingest,
    Estimator,
    Controller,
    Actuator,
}

impl KillRole {
    /// The role's name in `quadctl process <role>`.
    pub fn name(self) -> &'static str {
        match self {
            KillRole::Ingest => "ingest",
            KillRole::Estimator => "estimator",
            KillRole::Controller => "controller",
            KillRole::Actuator => "actuator",
        }
    }
}

/// When one hold happened.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HoldTimes {
    pub axis: Axis,
    pub command_deg: f64,
    /// Stick onset, stick release, end of the release window.
    pub onset_s: f64,
    pub release_s: f64,
    pub end_s: f64,
    /// A process killed in the hold, and when.
    pub kill: Option<(KillRole, f64)>,
}

/// What a kill in a hold did to the vehicle: the largest departure of the
/// held angle and of the heading from their medians over the second before
/// the kill, until the release (at most 2 s).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct KillResult {
    pub role: KillRole,
    pub tilt_transient_deg: f64,
    pub heading_transient_deg: f64,
}

pub fn kill_transient(s: &[TruthSample], h: &HoldTimes) -> Option<KillResult> {
    let (role, t) = h.kill?;
    let before: Vec<&TruthSample> = window(s, t - 1.0, t).collect();
    let angle0 = median(before.iter().map(|x| h.axis.angle(x)).collect())?;
    let yaw0 = median(before.iter().map(|x| x.yaw_deg).collect())?;
    let after: Vec<&TruthSample> = window(s, t, h.release_s.min(t + 2.0)).collect();
    if after.is_empty() {
        return None;
    }
    Some(KillResult {
        role,
        tilt_transient_deg: after
            .iter()
            .map(|x| (h.axis.angle(x) - angle0).abs())
            .fold(0.0, f64::max),
        heading_transient_deg: after
            .iter()
            .map(|x| wrap_deg(x.yaw_deg - yaw0).abs())
            .fold(0.0, f64::max),
    })
}

/// What the vehicle did in one hold.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct HoldResult {
    pub axis: Axis,
    pub command_deg: f64,
    /// Median of the axis from 1 s after onset to the release.
    pub median_deg: f64,
    /// |median − command|.
    pub error_deg: f64,
    /// Largest excursion past zero on the opposite side within 2 s after release (≥ 0).
    pub overshoot_deg: f64,
    /// Median |angle| over the last 1 s of the release window.
    pub centre_deg: f64,
    /// Largest |yaw − yaw before the stick| over the hold and the release window.
    pub heading_change_deg: f64,
    /// Truth samples in the hold window (from 1 s after onset to the release).
    pub samples: usize,
}

fn wrap_deg(a: f64) -> f64 {
    let r = (a + 180.0).rem_euclid(360.0) - 180.0;
    if r == -180.0 {
        180.0
    } else {
        r
    }
}

pub fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

fn window(s: &[TruthSample], from: f64, to: f64) -> impl Iterator<Item = &TruthSample> {
    s.iter().filter(move |x| x.t >= from && x.t <= to)
}

/// The metrics of one hold; None where a window holds no truth.
pub fn hold(s: &[TruthSample], h: &HoldTimes) -> Option<HoldResult> {
    let held: Vec<f64> = window(s, h.onset_s + 1.0, h.release_s)
        .map(|x| h.axis.angle(x))
        .collect();
    let samples = held.len();
    let median_deg = median(held)?;
    let sign = h.command_deg.signum();
    let overshoot_deg = window(s, h.release_s, h.release_s + 2.0)
        .map(|x| -sign * h.axis.angle(x))
        .fold(0.0, f64::max);
    let centre_deg = median(
        window(s, h.end_s - 1.0, h.end_s)
            .map(|x| h.axis.angle(x).abs())
            .collect(),
    )?;
    let yaw0 = median(
        window(s, h.onset_s - 0.5, h.onset_s)
            .map(|x| x.yaw_deg)
            .collect(),
    )?;
    let heading_change_deg = window(s, h.onset_s, h.end_s)
        .map(|x| wrap_deg(x.yaw_deg - yaw0).abs())
        .fold(0.0, f64::max);
    Some(HoldResult {
        axis: h.axis,
        command_deg: h.command_deg,
        median_deg,
        error_deg: (median_deg - h.command_deg).abs(),
        overshoot_deg,
        centre_deg,
        heading_change_deg,
        samples,
    })
}

/// Largest tilt (max of |roll|, |pitch|) in [from, to].
pub fn max_tilt(s: &[TruthSample], from: f64, to: f64) -> f64 {
    window(s, from, to)
        .map(|x| x.roll_deg.abs().max(x.pitch_deg.abs()))
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t: f64, roll: f64, yaw: f64) -> TruthSample {
        TruthSample {
            t,
            roll_deg: roll,
            pitch_deg: 0.0,
            yaw_deg: yaw,
            alt_m: 5.0,
            climb_m_s: 0.0,
        }
    }

    #[test]
    fn euler_of_a_roll_and_a_yaw() {
        let h = 10f64.to_radians() / 2.0;
        let r = euler_deg([h.cos(), h.sin(), 0.0, 0.0]);
        assert!((r[0] - 10.0).abs() < 1e-9 && r[1].abs() < 1e-9 && r[2].abs() < 1e-9);
        let y = euler_deg([h.cos(), 0.0, 0.0, h.sin()]);
        assert!((y[2] - 10.0).abs() < 1e-9 && y[0].abs() < 1e-9);
    }

    #[test]
    fn a_hold_that_sags_overshoots_and_turns() {
        // 25 Hz: level until 10 s, 14° from 10 to 15 s, −4° for 1 s, then
        // 0.5°; the heading wanders 2° (and wraps across ±180°).
        let mut s = vec![];
        for i in 0..(25 * 25) {
            let t = f64::from(i) / 25.0;
            let roll = if t < 10.0 {
                0.0
            } else if t < 15.0 {
                14.0
            } else if t < 16.0 {
                -4.0
            } else {
                0.5
            };
            let yaw = if (12.0..13.0).contains(&t) {
                -178.0
            } else {
                180.0
            };
            s.push(sample(t, roll, yaw));
        }
        let r = hold(
            &s,
            &HoldTimes {
                axis: Axis::Roll,
                command_deg: 15.0,
                onset_s: 10.0,
                release_s: 15.0,
                end_s: 20.0,
                kill: None,
            },
        )
        .unwrap();
        assert_eq!(r.median_deg, 14.0);
        assert!((r.error_deg - 1.0).abs() < 1e-12);
        assert_eq!(r.overshoot_deg, 4.0);
        assert_eq!(r.centre_deg, 0.5);
        assert!((r.heading_change_deg - 2.0).abs() < 1e-9, "{r:?}");
        assert_eq!(max_tilt(&s, 0.0, 30.0), 14.0);
        assert!(hold(
            &s,
            &HoldTimes {
                axis: Axis::Roll,
                command_deg: 15.0,
                onset_s: 100.0,
                release_s: 105.0,
                end_s: 110.0,
                kill: None,
            }
        )
        .is_none());
    }

    #[test]
    fn a_kill_transient_is_the_departure_from_the_second_before() {
        let s: Vec<TruthSample> = (0..2000)
            .map(|k| {
                let t = k as f64 * 0.01;
                let bump = if (12.0..12.3).contains(&t) { 2.5 } else { 0.0 };
                sample(t, 15.0 + bump, 10.0 - bump)
            })
            .collect();
        let h = HoldTimes {
            axis: Axis::Roll,
            command_deg: 15.0,
            onset_s: 9.0,
            release_s: 14.0,
            end_s: 19.0,
            kill: Some((KillRole::Estimator, 11.9)),
        };
        let k = kill_transient(&s, &h).unwrap();
        assert_eq!(k.role, KillRole::Estimator);
        assert!((k.tilt_transient_deg - 2.5).abs() < 1e-9, "{k:?}");
        assert!((k.heading_transient_deg - 2.5).abs() < 1e-9, "{k:?}");
        assert!(kill_transient(&s, &HoldTimes { kill: None, ..h }).is_none());
    }
}
