//! The scripted RC transmitter and the virtual pilot.
//!
//! [`Script`] turns the `[sim.script]` keyframes into stick values (µs, the
//! Table 5.1 ranges of `[rc]`) at any time and names the phases between
//! keyframes, each with a [`PhaseKind`] derived from what its sticks do.
//!
//! [`VirtualPilot`]: the thesis flies attitude only (thrust straight from the
//! throttle stick, (5.1)), so a constant scripted throttle drifts up or down
//! as the tilt, the battery or the drag change. A human pilot holds the
//! height with the throttle; the virtual pilot does the same from the TRUE
//! height and vertical speed, a bounded PID correction added to the scripted
//! throttle towards the keyframes' height target. It never touches roll,
//! pitch or yaw: those are the reference steps under test.

use super::config::{Keyframe, PilotConfig, ScriptConfig, TransmitterConfig};
use flight_core::config::{RcChannel, RcConfig};

/// Number of channels of RC_CHANNELS.
pub const RC_CHANNELS: usize = 18;

/// Which attitude a step phase moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Axis {
    Roll,
    Pitch,
}

/// What a phase is, derived from its keyframe (sticks off trim by more than
/// `rc.deadband_us` count as moved).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PhaseKind {
    /// Arm switch off.
    Disarmed,
    /// Armed, no pilot, throttle at its minimum (on the ground).
    Idle,
    /// Pilot on, sticks centred, height target above the previous one.
    Climb { to_m: f64 },
    /// Pilot on, sticks centred, height target unchanged.
    Hover { altitude_m: f64 },
    /// Pilot on, sticks centred, height target lower but above the ground.
    Descend { to_m: f64 },
    /// Pilot on, height target at or below the ground.
    Land,
    /// One of roll/pitch held off trim: the angle reference (5.2)/(5.3)
    /// `(P − P_trim) · rc.angle_deg_per_us`.
    Step { axis: Axis, target_deg: f64 },
    /// Yaw stick held off trim: the rate of (5.4) assuming the full-stick
    /// scaling `rc.yaw_rate_max_deg_s · (P − P_trim)/(P_max − P_trim)` (or
    /// `P_trim − P_min` below trim), and the turn over the phase.
    YawTurn { rate_deg_s: f64, turn_deg: f64 },
    /// Anything else (several sticks at once, throttle without pilot).
    Manual,
}

/// A named span of the script.
#[derive(Debug, Clone, PartialEq)]
pub struct Phase {
    pub name: String,
    pub start_s: f64,
    pub end_s: f64,
    pub kind: PhaseKind,
}

/// The transmitter's state at one instant, before the pilot's correction.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sticks {
    pub roll_us: f64,
    pub pitch_us: f64,
    pub yaw_us: f64,
    /// Scripted throttle (the pilot's correction comes on top).
    pub throttle_us: f64,
    pub armed: bool,
    pub mode_us: u16,
    /// Virtual pilot active now.
    pub pilot: bool,
    /// Height target, m, and its rate during a ramp, m/s.
    pub altitude_m: f64,
    pub climb_rate_m_s: f64,
}

/// The stick script.
#[derive(Debug, Clone)]
pub struct Script {
    keyframes: Vec<Keyframe>,
    end_s: f64,
    phases: Vec<Phase>,
    rc: RcConfig,
    tx: TransmitterConfig,
    pilot_enabled: bool,
}

fn off_trim(us: u16, ch: &RcChannel, deadband_us: u16) -> Option<f64> {
    let d = us as f64 - ch.trim_us as f64;
    if d.abs() > deadband_us as f64 {
        Some(if ch.reversed { -d } else { d })
    } else {
        None
    }
}

impl Script {
    /// Builds the script; the configuration must have passed
    /// [`SimConfig::validate`](super::SimConfig::validate).
    pub fn new(
        cfg: &ScriptConfig,
        rc: &RcConfig,
        tx: &TransmitterConfig,
        pilot: &PilotConfig,
    ) -> Self {
        let k = &cfg.keyframes;
        let mut phases = Vec::with_capacity(k.len());
        for (i, f) in k.iter().enumerate() {
            let end_s = k.get(i + 1).map_or(cfg.end_s, |n| n.t_s);
            let prev_alt = match i.checked_sub(1).map(|j| &k[j]) {
                Some(p) if p.pilot => p.altitude_m,
                _ => 0.0,
            };
            let db = rc.deadband_us;
            let roll = off_trim(f.roll_us, &rc.roll, db);
            let pitch = off_trim(f.pitch_us, &rc.pitch, db);
            let yaw = off_trim(f.yaw_us, &rc.yaw, db);
            let moved = [roll, pitch, yaw].iter().filter(|x| x.is_some()).count();
            let throttle_low = f.throttle_us <= rc.throttle.min_us + db;
            let kind = if !f.armed {
                PhaseKind::Disarmed
            } else if moved > 1 {
                PhaseKind::Manual
            } else if let Some(d) = roll {
                PhaseKind::Step {
                    axis: Axis::Roll,
                    target_deg: d * rc.angle_deg_per_us,
                }
            } else if let Some(d) = pitch {
                PhaseKind::Step {
                    axis: Axis::Pitch,
                    target_deg: d * rc.angle_deg_per_us,
                }
            } else if let Some(d) = yaw {
                let span = if d > 0.0 {
                    (rc.yaw.max_us - rc.yaw.trim_us) as f64
                } else {
                    (rc.yaw.trim_us - rc.yaw.min_us) as f64
                };
                let rate = rc.yaw_rate_max_deg_s * d / span;
                PhaseKind::YawTurn {
                    rate_deg_s: rate,
                    turn_deg: rate * (end_s - f.t_s),
                }
            } else if f.pilot {
                if f.altitude_m <= 0.0 {
                    PhaseKind::Land
                } else if f.altitude_m > prev_alt {
                    PhaseKind::Climb { to_m: f.altitude_m }
                } else if f.altitude_m < prev_alt {
                    PhaseKind::Descend { to_m: f.altitude_m }
                } else {
                    PhaseKind::Hover {
                        altitude_m: f.altitude_m,
                    }
                }
            } else if throttle_low {
                PhaseKind::Idle
            } else {
                PhaseKind::Manual
            };
            phases.push(Phase {
                name: f.name.clone(),
                start_s: f.t_s,
                end_s,
                kind,
            });
        }
        Self {
            keyframes: k.clone(),
            end_s: cfg.end_s,
            phases,
            rc: rc.clone(),
            tx: tx.clone(),
            pilot_enabled: pilot.enabled,
        }
    }

    pub fn phases(&self) -> &[Phase] {
        &self.phases
    }

    /// End of the scenario, s.
    pub fn end_s(&self) -> f64 {
        self.end_s
    }

    /// Index of the phase containing `t_s` (the last one after the end).
    pub fn phase_index_at(&self, t_s: f64) -> usize {
        self.keyframes
            .partition_point(|k| k.t_s <= t_s)
            .saturating_sub(1)
    }

    pub fn phase_at(&self, t_s: f64) -> &Phase {
        &self.phases[self.phase_index_at(t_s)]
    }

    /// The sticks at `t_s`: the keyframe's values, reached by a linear ramp
    /// over its `ramp_s` from the previous keyframe's.
    pub fn sticks_at(&self, t_s: f64) -> Sticks {
        let i = self.phase_index_at(t_s);
        let cur = &self.keyframes[i];
        let prev = &self.keyframes[i.saturating_sub(1)];
        // the pilot's previous target is the ground if it was off before
        let prev_alt = if prev.pilot { prev.altitude_m } else { 0.0 };
        let into = t_s - cur.t_s;
        let ramping = i > 0 && cur.ramp_s > 0.0 && into < cur.ramp_s;
        let (a, climb_rate_m_s) = if ramping {
            (
                (into / cur.ramp_s).max(0.0),
                (cur.altitude_m - prev_alt) / cur.ramp_s,
            )
        } else {
            (1.0, 0.0)
        };
        let lerp = |p: f64, c: f64| p + a * (c - p);
        Sticks {
            roll_us: lerp(prev.roll_us as f64, cur.roll_us as f64),
            pitch_us: lerp(prev.pitch_us as f64, cur.pitch_us as f64),
            yaw_us: lerp(prev.yaw_us as f64, cur.yaw_us as f64),
            throttle_us: lerp(prev.throttle_us as f64, cur.throttle_us as f64),
            armed: cur.armed,
            mode_us: cur.mode_us,
            pilot: cur.pilot && self.pilot_enabled,
            altitude_m: lerp(prev_alt, cur.altitude_m),
            climb_rate_m_s,
        }
    }

    /// RC_CHANNELS values (µs; channels beyond `channel_count` read 0) for
    /// the sticks and the pilot's throttle correction.
    pub fn channels(&self, s: &Sticks, throttle_correction_us: f64) -> [u16; RC_CHANNELS] {
        let mut out = [0u16; RC_CHANNELS];
        let n = usize::from(self.tx.channel_count).min(RC_CHANNELS);
        for v in out.iter_mut().take(n) {
            *v = self.tx.unused_us;
        }
        let rc = &self.rc;
        let put = |out: &mut [u16; RC_CHANNELS], ch: &RcChannel, us: f64| {
            let v = us.round().clamp(ch.min_us as f64, ch.max_us as f64) as u16;
            if let Some(slot) = out.get_mut(usize::from(ch.channel).wrapping_sub(1)) {
                *slot = v;
            }
        };
        put(&mut out, &rc.roll, s.roll_us);
        put(&mut out, &rc.pitch, s.pitch_us);
        put(&mut out, &rc.yaw, s.yaw_us);
        let sign = if rc.throttle.reversed { -1.0 } else { 1.0 };
        let correction = if s.pilot { throttle_correction_us } else { 0.0 };
        put(&mut out, &rc.throttle, s.throttle_us + sign * correction);
        let arm = if s.armed {
            self.tx.arm_on_us
        } else {
            self.tx.arm_off_us
        };
        for (ch, v) in [(rc.arm_channel, arm), (rc.mode_channel, s.mode_us)] {
            if ch != 0 {
                if let Some(slot) = out.get_mut(usize::from(ch) - 1) {
                    *slot = v;
                }
            }
        }
        out
    }
}

/// A pilot holding height with the throttle stick.
#[derive(Debug, Clone)]
pub struct VirtualPilot {
    kp: f64,
    kd: f64,
    ki: f64,
    limit: f64,
    integral_limit: f64,
    integral_band_m: f64,
    integral_m_s: f64,
    correction_us: f64,
}

impl VirtualPilot {
    pub fn new(c: &PilotConfig) -> Self {
        Self {
            kp: c.kp_us_per_m,
            kd: c.kd_us_per_m_s,
            ki: c.ki_us_per_m_s,
            limit: c.correction_limit_us,
            integral_limit: c.integral_limit_us,
            integral_band_m: c.integral_band_m,
            integral_m_s: 0.0,
            correction_us: 0.0,
        }
    }

    /// The throttle correction now, µs (0 when the pilot is off).
    pub fn correction_us(&self) -> f64 {
        self.correction_us
    }

    /// One update of `dt_s` from the true height and climb rate (m, m/s,
    /// up positive). The integral runs only in the air (a pilot does not
    /// push harder because the vehicle sits on the ground) and is bounded so
    /// its share stays within the correction limit.
    pub fn update(
        &mut self,
        dt_s: f64,
        s: &Sticks,
        height_m: f64,
        climb_m_s: f64,
        on_ground: bool,
    ) -> f64 {
        if !s.pilot {
            self.integral_m_s = 0.0;
            self.correction_us = 0.0;
            return 0.0;
        }
        let e = s.altitude_m - height_m;
        // a pilot trims out a steady offset, not a transient: integrate only
        // near the target and in the air
        if !on_ground && self.ki > 0.0 && e.abs() < self.integral_band_m {
            let bound = self.integral_limit / self.ki;
            self.integral_m_s = (self.integral_m_s + e * dt_s).clamp(-bound, bound);
        }
        let u =
            self.kp * e + self.kd * (s.climb_rate_m_s - climb_m_s) + self.ki * self.integral_m_s;
        self.correction_us = if u.is_finite() {
            u.clamp(-self.limit, self.limit)
        } else {
            0.0
        };
        self.correction_us
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_config::Config;

    fn default_script() -> (Script, Config) {
        let c = Config::default_config();
        (
            Script::new(&c.sim.script, &c.rc, &c.sim.transmitter, &c.sim.pilot),
            c,
        )
    }

    #[test]
    fn default_phases_are_consistent_and_cover_the_plan() {
        let (s, c) = default_script();
        let ph = s.phases();
        assert_eq!(ph[0].start_s, 0.0);
        for w in ph.windows(2) {
            assert_eq!(w[0].end_s, w[1].start_s);
            assert!(w[0].end_s > w[0].start_s);
        }
        assert_eq!(ph.last().unwrap().end_s, s.end_s());
        assert!((40.0..=55.0).contains(&s.end_s()), "{}", s.end_s());
        let kinds: Vec<PhaseKind> = ph.iter().map(|p| p.kind).collect();
        // starts disarmed on the ground, ends disarmed
        assert_eq!(kinds[0], PhaseKind::Disarmed);
        assert!(ph[0].end_s >= 1.5);
        assert_eq!(*kinds.last().unwrap(), PhaseKind::Disarmed);
        // a climb to ~1.5 m, then a 10 s hover
        let climb = kinds
            .iter()
            .position(|k| matches!(k, PhaseKind::Climb { .. }))
            .unwrap();
        assert!(matches!(kinds[climb], PhaseKind::Climb { to_m } if (to_m - 1.5).abs() < 0.3));
        let hover = &ph[climb + 1];
        assert!(matches!(hover.kind, PhaseKind::Hover { .. }));
        assert!((hover.end_s - hover.start_s - 10.0).abs() < 1e-9);
        // roll and pitch doublets: +20° for 1.5 s, −20° for 1.5 s, then hover
        for axis in [Axis::Roll, Axis::Pitch] {
            let i = ph
                .iter()
                .position(|p| matches!(p.kind, PhaseKind::Step { axis: a, .. } if a == axis))
                .unwrap_or_else(|| panic!("no {axis:?} step"));
            for (j, want) in [(i, 20.0), (i + 1, -20.0)] {
                let PhaseKind::Step {
                    target_deg,
                    axis: a,
                } = ph[j].kind
                else {
                    panic!("phase {} is not a step", ph[j].name)
                };
                assert_eq!(a, axis);
                assert!((target_deg - want).abs() < 1e-9, "{target_deg}");
                assert!((ph[j].end_s - ph[j].start_s - 1.5).abs() < 1e-9);
            }
            assert!(matches!(ph[i + 2].kind, PhaseKind::Hover { .. }));
        }
        // a yaw turn and back (net zero within a degree)
        let turns: Vec<f64> = kinds
            .iter()
            .filter_map(|k| match k {
                PhaseKind::YawTurn { turn_deg, .. } => Some(*turn_deg),
                _ => None,
            })
            .collect();
        assert_eq!(turns.len(), 2);
        assert!(
            turns[0] > 30.0 && turns.iter().sum::<f64>().abs() < 1.0,
            "{turns:?}"
        );
        // then a landing
        assert!(kinds.contains(&PhaseKind::Land));
        // 20° needs 400 µs from trim at 0.05 °/µs: inside Table 5.1
        assert_eq!(c.rc.angle_deg_per_us, 0.05);
    }

    #[test]
    fn rc_values_stay_in_the_table_5_1_ranges() {
        let (s, c) = default_script();
        let rc = &c.rc;
        let mut t = 0.0;
        while t < s.end_s() + 1.0 {
            let st = s.sticks_at(t);
            for corr in [-1e4, 0.0, 1e4] {
                let ch = s.channels(&st, corr);
                for (chan, name) in [
                    (&rc.roll, "roll"),
                    (&rc.pitch, "pitch"),
                    (&rc.throttle, "throttle"),
                    (&rc.yaw, "yaw"),
                ] {
                    let v = ch[usize::from(chan.channel) - 1];
                    assert!(
                        (chan.min_us..=chan.max_us).contains(&v),
                        "{name} = {v} at {t} s"
                    );
                }
                let arm = ch[usize::from(rc.arm_channel) - 1];
                assert_eq!(arm > 1500, st.armed);
                // unused channels of the 8-channel transmitter are centred, beyond read 0
                assert_eq!(ch[6], c.sim.transmitter.unused_us);
                assert_eq!(ch[17], 0);
            }
            t += 0.01;
        }
    }

    #[test]
    fn ramps_are_linear_and_steps_are_steps() {
        let (s, _) = default_script();
        let climb = s
            .phases()
            .iter()
            .find(|p| matches!(p.kind, PhaseKind::Climb { .. }))
            .unwrap()
            .clone();
        let k = s.keyframes[s.phase_index_at(climb.start_s)].clone();
        assert!(k.ramp_s > 0.0);
        let mid = s.sticks_at(climb.start_s + 0.5 * k.ramp_s);
        assert!((mid.altitude_m - 0.5 * k.altitude_m).abs() < 1e-9);
        assert!((mid.climb_rate_m_s - k.altitude_m / k.ramp_s).abs() < 1e-9);
        let end = s.sticks_at(climb.start_s + k.ramp_s + 1e-9);
        assert_eq!(end.altitude_m, k.altitude_m);
        assert_eq!(end.climb_rate_m_s, 0.0);
        let step = s
            .phases()
            .iter()
            .find(|p| matches!(p.kind, PhaseKind::Step { .. }))
            .unwrap();
        let before = s.sticks_at(step.start_s - 1e-6);
        let after = s.sticks_at(step.start_s);
        assert!((after.roll_us - before.roll_us).abs() >= 400.0);
    }

    #[test]
    fn pilot_is_bounded_and_off_outside_its_phases() {
        let c = Config::default_config();
        let mut p = VirtualPilot::new(&c.sim.pilot);
        let mut st = Sticks {
            roll_us: 1500.0,
            pitch_us: 1500.0,
            yaw_us: 1500.0,
            throttle_us: 1500.0,
            armed: true,
            mode_us: 1000,
            pilot: true,
            altitude_m: 100.0,
            climb_rate_m_s: 0.0,
        };
        let u = p.update(0.001, &st, 0.0, 0.0, false);
        assert_eq!(u, c.sim.pilot.correction_limit_us);
        let u = p.update(0.001, &st, 200.0, 0.0, false);
        assert_eq!(u, -c.sim.pilot.correction_limit_us);
        st.pilot = false;
        assert_eq!(p.update(0.001, &st, 0.0, 0.0, false), 0.0);
        assert_eq!(p.correction_us(), 0.0);
    }
}
