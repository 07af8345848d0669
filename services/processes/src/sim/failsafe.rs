//! PX4's offboard-loss failsafe: COM_OF_LOSS_T on the autopilot's clock,
//! then land (the autopilot's own level-and-descend controller) or terminate.

use mavlink::dialects::common::MavSeverity;

use super::endpoint::Endpoint;
use flight_settings::config::{Config, OffboardLossAction};
use flight_sim::Simulator;

/// The failsafe's state: tripped by COM_OF_LOSS_T without commands, cleared
/// by a fresh arm or by commands back on the ground.
pub(super) struct OffboardFailsafe {
    pub(super) lost: bool,
    timeout_s: f64,
    action: OffboardLossAction,
    land: LandFailsafe,
}

impl OffboardFailsafe {
    pub(super) fn new(c: &Config) -> Self {
        Self {
            lost: false,
            timeout_s: c.autopilot.offboard_loss_timeout_s,
            action: c.autopilot.offboard_loss_action,
            land: LandFailsafe::new(c),
        }
    }

    /// Trips or clears the failsafe for this step, with its STATUSTEXT.
    pub(super) fn check(
        &mut self,
        ep: &mut Endpoint,
        sim: &Simulator,
        armed: bool,
        sim_us: u64,
        now_ns: u64,
    ) {
        // COM_OF_LOSS_T on the autopilot's own clock (simulated time). On
        // CLOCK_MONOTONIC instead, the kill -9 actuator trials landed the
        // vehicle after a 0.2 s outage once in one campaign run (open in
        // issue 16; steps skipped under load make simulated time lag).
        let since_cmd_s = ep
            .last_cmd_sim_us
            .map_or(f64::INFINITY, |t| (sim_us.saturating_sub(t)) as f64 / 1e6);
        if armed && !self.lost && since_cmd_s > self.timeout_s {
            self.lost = true;
            ep.status.offboard_loss_events += 1;
            let what = match self.action {
                OffboardLossAction::Land => "Offboard lost: landing",
                OffboardLossAction::Terminate => "Offboard lost: motors terminated",
            };
            ep.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, what, now_ns);
        }
        if self.lost && since_cmd_s < self.timeout_s && sim.truth().on_ground {
            // Commands back and on the ground: offboard control resumes.
            self.lost = false;
            ep.statustext(
                MavSeverity::MAV_SEVERITY_INFO,
                "Offboard control regained",
                now_ns,
            );
        }
    }

    /// The armed vehicle's outputs while the failsafe holds (None: it does not).
    pub(super) fn outputs(
        &mut self,
        sim: &Simulator,
        dt: f64,
        disarmed_us: u16,
    ) -> Option<[u16; 4]> {
        if !self.lost {
            return None;
        }
        Some(match self.action {
            OffboardLossAction::Terminate => [disarmed_us; 4],
            OffboardLossAction::Land if sim.truth().on_ground => [disarmed_us; 4],
            OffboardLossAction::Land => self.land.command(sim, dt),
        })
    }
}

/// The autopilot's own land failsafe: level attitude on the true state (as
/// PX4's own estimator would provide), descending at a fixed rate.
struct LandFailsafe {
    controller: flight_core::control::AttitudeController,
    mixer: flight_core::control::Mixer,
    pwm: flight_core::control::PwmMap,
    weight_n: f64,
    descent_m_s: f64,
}

impl LandFailsafe {
    fn new(c: &Config) -> Self {
        let vehicle = flight_core::model::Vehicle::from_config(&c.vehicle);
        Self {
            controller: flight_core::control::AttitudeController::new(
                flight_settings::config::ControllerKind::Pd,
                &c.controller,
            ),
            mixer: flight_core::control::Mixer::new(&vehicle, &c.mixer),
            pwm: flight_core::control::PwmMap::new(&c.pwm, &vehicle),
            weight_n: vehicle.weight_n(),
            descent_m_s: c.autopilot.land_descent_m_s,
        }
    }

    fn command(&mut self, sim: &Simulator, dt: f64) -> [u16; 4] {
        let t = sim.truth();
        let q_d = flight_core::math::Quat::from_euler(0.0, 0.0, t.euler_rad[2]);
        let out = self.controller.step(&flight_core::control::ControlInput {
            q_hat: t.attitude,
            rate_rad_s: t.omega_rad_s,
            q_desired: q_d,
            dt_s: dt,
            integrate: false,
            output_saturated_last_cycle: false,
        });
        // NED: descending is +v_d; the collective trims the vertical speed.
        let err = self.descent_m_s - t.velocity_ned_m_s.z;
        let tilt = t.attitude.to_rotation()[(2, 2)].max(0.5);
        let thrust = (self.weight_n * (1.0 - 0.5 * err) / tilt)
            .clamp(0.3 * self.weight_n, 1.3 * self.weight_n);
        let mix = self.mixer.mix(&out.torque_nm, thrust, true);
        self.pwm.to_pwm(&mix.motor_rad_s, true)
    }
}
