//! The `px4_rates` backend's command: body rates and normalised thrust for
//! SET_ATTITUDE_TARGET, derived from what the [`ActuatorStage`]'s failsafe
//! decided (so both backends share one failsafe):
//! - NOMINAL, armed: the controller's ω_d of (6.19) and 𝒯 / 𝒯_max;
//! - HOLD: the last good setpoint repeated;
//! - RAMP_DOWN: zero rates (the autopilot holds the attitude it has) and the
//!   ramped collective of the stage's zero-torque mix;
//! - DISARMED or not armed: zero rates, zero thrust.
//!
//! 𝒯_max = 4 b ϖ_max²: with THR_MDL_FAC = 1 PX4's normalised thrust is
//! linear in force (docs/deployment.md).
//!
//! [`ActuatorStage`]: super::actuator::ActuatorStage

use ipc_types::{actuator_flags, safe_state, ActuatorSample, ControlSample};

use flight_core::model::Vehicle;
use flight_settings::config::Config;

/// One SET_ATTITUDE_TARGET's content.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RateCommand {
    pub rate_rad_s: [f32; 3],
    /// Normalised collective thrust in [0, 1].
    pub thrust: f32,
}

pub struct RateTarget {
    b: f64,
    thrust_max_n: f64,
    rate_limit_rad_s: f64,
    last_good: Option<RateCommand>,
}

impl RateTarget {
    pub fn new(c: &Config) -> Self {
        let v = Vehicle::from_config(&c.vehicle);
        Self {
            b: v.b,
            thrust_max_n: 4.0 * v.b * v.motor_max_rad_s * v.motor_max_rad_s,
            rate_limit_rad_s: c.controller.nested.rate_limit_rad_s,
            last_good: None,
        }
    }

    /// The command for the actuator's output `a` (and the control sample it
    /// answered, if it answered one).
    pub fn command(&mut self, a: &ActuatorSample, c: Option<&ControlSample>) -> RateCommand {
        let armed = a.flags & actuator_flags::ARMED != 0;
        match (a.safe_state, c) {
            (safe_state::NOMINAL, Some(c)) if armed => {
                let lim = self.rate_limit_rad_s;
                let cmd = RateCommand {
                    rate_rad_s: c.rate_setpoint_rad_s.map(|w| {
                        if w.is_finite() {
                            w.clamp(-lim, lim) as f32
                        } else {
                            0.0
                        }
                    }),
                    thrust: self.normalise(c.thrust_n),
                };
                self.last_good = Some(cmd);
                cmd
            }
            (safe_state::HOLD, _) if armed => self.last_good.unwrap_or_default(),
            (safe_state::RAMP_DOWN, _) if armed => {
                let thrust_n: f64 = a.motor_rad_s.iter().map(|w| self.b * w * w).sum();
                RateCommand {
                    rate_rad_s: [0.0; 3],
                    thrust: self.normalise(thrust_n),
                }
            }
            _ => {
                self.last_good = None;
                RateCommand::default()
            }
        }
    }

    fn normalise(&self, thrust_n: f64) -> f32 {
        let t = thrust_n / self.thrust_max_n;
        if t.is_finite() {
            t.clamp(0.0, 1.0) as f32
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ipc_types::LAYOUT_VERSION;

    fn act(state: u32, armed: bool, motor: f64) -> ActuatorSample {
        ActuatorSample {
            layout_version: LAYOUT_VERSION,
            flags: if armed { actuator_flags::ARMED } else { 0 },
            safe_state: state,
            motor_rad_s: [motor; 4],
            ..ActuatorSample::default()
        }
    }

    #[test]
    fn follows_the_failsafe_of_the_actuator_stage() {
        let c = Config::default_config();
        let v = Vehicle::from_config(&c.vehicle);
        let mut t = RateTarget::new(&c);
        let ctl = ControlSample {
            thrust_n: v.weight_n(),
            rate_setpoint_rad_s: [0.1, -0.2, f64::NAN],
            ..ControlSample::default()
        };
        let hover = (v.weight_n() / (4.0 * v.b * v.motor_max_rad_s.powi(2))) as f32;
        let n = t.command(&act(safe_state::NOMINAL, true, 500.0), Some(&ctl));
        assert_eq!(n.rate_rad_s, [0.1, -0.2, 0.0]);
        assert!((n.thrust - hover).abs() < 1e-6 && hover > 0.2 && hover < 0.3);
        // hold repeats the last good one
        assert_eq!(t.command(&act(safe_state::HOLD, true, 0.0), None), n);
        // ramp-down: level rates, the stage's ramped collective
        let w = v.hover_speed_rad_s() * 0.5;
        let r = t.command(&act(safe_state::RAMP_DOWN, true, w), None);
        assert_eq!(r.rate_rad_s, [0.0; 3]);
        assert!((r.thrust - hover * 0.25).abs() < 1e-4, "{r:?}");
        // disarmed: nothing
        assert_eq!(
            t.command(&act(safe_state::DISARMED, false, 0.0), Some(&ctl)),
            RateCommand::default()
        );
        // a rate beyond the outer loop's limit is clamped, thrust beyond 1 too
        let wild = ControlSample {
            thrust_n: 1e6,
            rate_setpoint_rad_s: [100.0, -100.0, 0.0],
            ..ControlSample::default()
        };
        let x = t.command(&act(safe_state::NOMINAL, true, 500.0), Some(&wild));
        let lim = c.controller.nested.rate_limit_rad_s as f32;
        assert_eq!(
            (x.rate_rad_s[0], x.rate_rad_s[1], x.thrust),
            (lim, -lim, 1.0)
        );
    }
}
