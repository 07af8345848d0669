//! The quadrotor plant of Chapter 3: rigid body (3.8)–(3.11) with Table 3.3,
//! motor speeds (3.12) as a first-order lag, rotor drag, wind and ground
//! contact, integrated with RK4 at a fixed step.
//!
//! Frames: position and velocity in NED (z down, the ground is the plane
//! z = 0), `Q` maps body (FRD) to NED, ω in the body frame.
//!
//! Rotor drag (Mahony, Kumar & Corke 2012, the thesis's reference [27]): a
//! rotor moving edgewise through the air feels a drag opposite to its
//! in-plane velocity, proportional to its speed ϖ (blade flapping and
//! induced drag). Summed over the rotors: `F_B = −m λ (ϖ̄/ϖ_hover) Π v_B`
//! with `Π = diag(1, 1, 0)` and `v_B` the air-relative velocity in the body
//! frame. Without it an accelerometer in flight reads only the thrust
//! (`[0, 0, −𝒯/m]` whatever the attitude) and the gravity direction of (4.1)
//! would be unobservable; with it the horizontal specific force is `−λ v_B`,
//! which is what makes the near-hover assumption of Section 4.1 hold on
//! average. λ = 0.3 s⁻¹ by default: a tilt θ then settles at
//! `v = g tan θ / λ` (≈ 12 m/s at 20°, ≈ 3 m/s at 5°), the order of the
//! forward speeds of 1–2 kg quadrotors of this size.

use flight_core::math::{Quat, Vec3};
use flight_core::model::{attitude_rate, Vehicle};

/// Parameters of the plant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantParams {
    /// Table 3.3; `gravity_m_s2` may be set to 0 for tests.
    pub vehicle: Vehicle,
    pub motor_time_constant_s: f64,
    /// λ of the rotor drag, 1/s at hover speed.
    pub rotor_drag_per_s: f64,
}

impl PlantParams {
    pub fn hover_speed_rad_s(&self) -> f64 {
        self.vehicle.hover_speed_rad_s()
    }
}

/// The plant state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantState {
    /// p, NED, m (z = −height).
    pub position_ned_m: Vec3,
    /// v, NED, m/s.
    pub velocity_ned_m_s: Vec3,
    /// Q, body → NED.
    pub attitude: Quat,
    /// ω, body, rad/s.
    pub omega_rad_s: Vec3,
    /// ϖ_i in the order of model.rs (PX4 Quad X), rad/s.
    pub motor_rad_s: [f64; 4],
    /// Resting on the ground: p_z = 0, v = ω = 0, level.
    pub on_ground: bool,
}

impl PlantState {
    /// Standing on the ground at the origin, level, heading `yaw_rad`,
    /// motors stopped.
    pub fn on_ground(yaw_rad: f64) -> Self {
        Self {
            position_ned_m: Vec3::zeros(),
            velocity_ned_m_s: Vec3::zeros(),
            attitude: Quat::from_euler(0.0, 0.0, yaw_rad),
            omega_rad_s: Vec3::zeros(),
            motor_rad_s: [0.0; 4],
            on_ground: true,
        }
    }

    /// In the air at `height_m`, level, at rest, motors at `motor_rad_s`.
    pub fn in_air(height_m: f64, motor_rad_s: f64) -> Self {
        Self {
            position_ned_m: Vec3::new(0.0, 0.0, -height_m),
            motor_rad_s: [motor_rad_s; 4],
            on_ground: false,
            ..Self::on_ground(0.0)
        }
    }
}

/// Forces and torques at one state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Loads {
    /// 𝒯 of (3.7), N.
    pub thrust_n: f64,
    /// τ of (3.4)–(3.6), N·m.
    pub torque_nm: Vec3,
    /// All non-gravitational forces in the body frame (thrust, rotor drag,
    /// ground reaction), N: the accelerometer reads this over m.
    pub body_force_n: Vec3,
}

/// The integrated variables (p, v, Q, ω, ϖ), or their derivatives.
#[derive(Clone, Copy)]
struct Rb {
    p: Vec3,
    v: Vec3,
    q: Quat,
    w: Vec3,
    m: [f64; 4],
}

impl Rb {
    /// `self + h·d`
    #[inline]
    fn add(&self, d: &Rb, h: f64) -> Rb {
        Rb {
            p: self.p + d.p * h,
            v: self.v + d.v * h,
            q: Quat {
                eta: self.q.eta + d.q.eta * h,
                q: self.q.q + d.q.q * h,
            },
            w: self.w + d.w * h,
            m: [
                self.m[0] + d.m[0] * h,
                self.m[1] + d.m[1] * h,
                self.m[2] + d.m[2] * h,
                self.m[3] + d.m[3] * h,
            ],
        }
    }
}

/// The integrator.
#[derive(Debug, Clone)]
pub struct Plant {
    pub params: PlantParams,
    state: PlantState,
    hover_speed_rad_s: f64,
}

fn squares(m: &[f64; 4]) -> [f64; 4] {
    [m[0] * m[0], m[1] * m[1], m[2] * m[2], m[3] * m[3]]
}

fn level(q: &Quat) -> Quat {
    Quat::from_euler(0.0, 0.0, q.to_euler()[2])
}

impl Plant {
    pub fn new(params: PlantParams, state: PlantState) -> Self {
        Self {
            hover_speed_rad_s: params.hover_speed_rad_s(),
            params,
            state,
        }
    }

    pub fn state(&self) -> &PlantState {
        &self.state
    }

    /// Replaces the state (a landed state is put level at z = 0).
    pub fn set_state(&mut self, mut s: PlantState) {
        s.attitude = s.attitude.normalized();
        if s.on_ground {
            s.position_ned_m.z = 0.0;
            s.velocity_ned_m_s = Vec3::zeros();
            s.omega_rad_s = Vec3::zeros();
            s.attitude = level(&s.attitude);
        }
        self.state = s;
    }

    /// Held by a calibration turntable: position at rest on the ground, but
    /// any attitude and body rate (a landed state would be put level).
    pub fn set_supported_attitude(&mut self, attitude: Quat, omega_rad_s: Vec3) {
        let s = &mut self.state;
        s.attitude = attitude.normalized();
        s.omega_rad_s = omega_rad_s;
        s.position_ned_m.z = 0.0;
        s.velocity_ned_m_s = Vec3::zeros();
        s.on_ground = true;
    }

    /// Thrust (3.7), torque (3.4)–(3.6) and the body-frame aerodynamic force
    /// for the rotor speeds `m` at attitude `q` and velocity `v` in the wind.
    #[inline]
    fn aero(&self, q: &Quat, v: &Vec3, m: &[f64; 4], wind: &Vec3) -> Loads {
        let ve = &self.params.vehicle;
        let (torque_nm, thrust_n) = ve.allocation(&squares(m));
        let mean_speed = 0.25 * (m[0] + m[1] + m[2] + m[3]);
        let v_b = q.rotate_inverse(&(v - wind));
        let k = ve.mass_kg * self.params.rotor_drag_per_s * mean_speed / self.hover_speed_rad_s;
        Loads {
            thrust_n,
            torque_nm,
            body_force_n: Vec3::new(-k * v_b.x, -k * v_b.y, -thrust_n),
        }
    }

    /// (3.8)–(3.11) and the motor lag.
    #[inline]
    fn deriv(&self, x: &Rb, cmd: &[f64; 4], wind: &Vec3) -> Rb {
        let ve = &self.params.vehicle;
        let l = self.aero(&x.q, &x.v, &x.m, wind);
        // (3.9) with the drag added: v̇ = g e3 + R F_B / m
        let dv = Vec3::new(0.0, 0.0, ve.gravity_m_s2) + x.q.rotate(&l.body_force_n) / ve.mass_kg;
        let tm = self.params.motor_time_constant_s;
        Rb {
            p: x.v,
            v: dv,
            q: attitude_rate(&x.q, &x.w),
            w: ve.angular_acceleration(&x.w, &l.torque_nm),
            m: [
                (cmd[0] - x.m[0]) / tm,
                (cmd[1] - x.m[1]) / tm,
                (cmd[2] - x.m[2]) / tm,
                (cmd[3] - x.m[3]) / tm,
            ],
        }
    }

    /// One step of `dt_s` with commanded speeds `cmd_rad_s` (held over the
    /// step) and the NED wind `wind_ned_m_s`.
    pub fn step(&mut self, dt_s: f64, cmd_rad_s: &[f64; 4], wind_ned_m_s: &Vec3) {
        let ve = self.params.vehicle;
        let wmax = ve.motor_max_rad_s;
        let cmd = cmd_rad_s.map(|c| {
            if c.is_finite() {
                c.clamp(0.0, wmax)
            } else {
                0.0
            }
        });
        let s = &mut self.state;
        if s.on_ground {
            // the motors spin up on the ground (exact solution of the lag)
            let a = 1.0 - (-dt_s / self.params.motor_time_constant_s).exp();
            for (m, c) in s.motor_rad_s.iter_mut().zip(cmd) {
                *m += (c - *m) * a;
            }
            let (_, thrust) = ve.allocation(&squares(&s.motor_rad_s));
            // level on the ground: thrust is vertical; lift off once it beats weight
            if thrust > ve.weight_n() {
                s.on_ground = false;
            }
            return;
        }

        // classic RK4
        let x = Rb {
            p: s.position_ned_m,
            v: s.velocity_ned_m_s,
            q: s.attitude,
            w: s.omega_rad_s,
            m: s.motor_rad_s,
        };
        let h = dt_s;
        let k1 = self.deriv(&x, &cmd, wind_ned_m_s);
        let k2 = self.deriv(&x.add(&k1, 0.5 * h), &cmd, wind_ned_m_s);
        let k3 = self.deriv(&x.add(&k2, 0.5 * h), &cmd, wind_ned_m_s);
        let k4 = self.deriv(&x.add(&k3, h), &cmd, wind_ned_m_s);
        let y = x
            .add(&k1, h / 6.0)
            .add(&k2, h / 3.0)
            .add(&k3, h / 3.0)
            .add(&k4, h / 6.0);
        let s = &mut self.state;
        s.position_ned_m = y.p;
        s.velocity_ned_m_s = y.v;
        s.attitude = y.q.normalized();
        s.omega_rad_s = y.w;
        s.motor_rad_s = y.m.map(|m| m.clamp(0.0, wmax));

        // ground contact: never below z = 0; arriving there, come to rest level
        if s.position_ned_m.z > 0.0 {
            s.position_ned_m.z = 0.0;
            if s.velocity_ned_m_s.z >= 0.0 {
                s.on_ground = true;
                s.velocity_ned_m_s = Vec3::zeros();
                s.omega_rad_s = Vec3::zeros();
                s.attitude = level(&s.attitude);
            }
        }
    }

    /// Forces at the current state. On the ground the reaction cancels
    /// gravity: the body force is `−m g Rᵀ e3` whatever the thrust.
    pub fn loads(&self, wind_ned_m_s: &Vec3) -> Loads {
        let s = &self.state;
        let mut l = self.aero(
            &s.attitude,
            &s.velocity_ned_m_s,
            &s.motor_rad_s,
            wind_ned_m_s,
        );
        if s.on_ground {
            let ve = &self.params.vehicle;
            l.body_force_n = s
                .attitude
                .rotate_inverse(&Vec3::new(0.0, 0.0, -ve.weight_n()));
        }
        l
    }

    /// Specific force `f_B = Rᵀ(v̇ − g e3)`, body frame, m/s²: what an ideal
    /// accelerometer at the centre of mass reads.
    pub fn specific_force_m_s2(&self, wind_ned_m_s: &Vec3) -> Vec3 {
        self.loads(wind_ned_m_s).body_force_n / self.params.vehicle.mass_kg
    }

    /// `v̇` at the current state (NED), m/s² (0 on the ground).
    pub fn acceleration_ned_m_s2(&self, wind_ned_m_s: &Vec3) -> Vec3 {
        if self.state.on_ground {
            return Vec3::zeros();
        }
        let s = &self.state;
        Vec3::new(0.0, 0.0, self.params.vehicle.gravity_m_s2)
            + s.attitude.rotate(&self.specific_force_m_s2(wind_ned_m_s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_config::Config;

    fn params() -> PlantParams {
        PlantParams {
            vehicle: Vehicle::from_config(&Config::default_config().vehicle),
            motor_time_constant_s: 0.04,
            rotor_drag_per_s: 0.3,
        }
    }

    const NO_WIND: Vec3 = Vec3::new(0.0, 0.0, 0.0);

    #[test]
    fn hover_equilibrium_stays_put() {
        let p = params();
        let w = p.hover_speed_rad_s();
        let mut plant = Plant::new(p, PlantState::in_air(2.0, w));
        let dt = 1e-3;
        for _ in 0..10_000 {
            plant.step(dt, &[w; 4], &NO_WIND);
        }
        let s = plant.state();
        assert!(!s.on_ground);
        assert!(s.attitude.angle() < 1e-12, "{}", s.attitude.angle());
        assert!(s.omega_rad_s.norm() < 1e-12);
        let drift = (s.position_ned_m - Vec3::new(0.0, 0.0, -2.0)).norm();
        assert!(drift < 1e-9, "drift {drift} m");
        assert!(s.velocity_ned_m_s.norm() < 1e-10);
    }

    #[test]
    fn torque_free_rotation_conserves_momentum_and_energy() {
        let mut p = params();
        p.vehicle.gravity_m_s2 = 0.0;
        p.rotor_drag_per_s = 0.0;
        let mut s0 = PlantState::in_air(10.0, 0.0);
        // all three components nonzero, near the intermediate axis to make
        // the motion rich (the middle axis, pitch, is unstable)
        s0.omega_rad_s = Vec3::new(0.4, 3.0, -0.7);
        s0.attitude = Quat::from_euler(0.3, -0.2, 1.0);
        let mut plant = Plant::new(p, s0);
        let inertia = p.vehicle.inertia;
        let momentum = |s: &PlantState| s.attitude.rotate(&(inertia * s.omega_rad_s));
        let energy = |s: &PlantState| 0.5 * s.omega_rad_s.dot(&(inertia * s.omega_rad_s));
        let (l0, e0) = (momentum(&s0), energy(&s0));
        let mut max_dev: f64 = 0.0;
        for _ in 0..10_000 {
            plant.step(1e-3, &[0.0; 4], &NO_WIND);
            let s = plant.state();
            max_dev = max_dev
                .max((momentum(s) - l0).norm() / l0.norm())
                .max((energy(s) - e0).abs() / e0);
        }
        assert!(max_dev < 1e-6, "relative deviation {max_dev}");
        // and it did tumble (ω changed a lot in the body frame)
        assert!((plant.state().omega_rad_s - s0.omega_rad_s).norm() > 0.5);
    }

    #[test]
    fn rests_on_the_ground_lifts_off_and_lands() {
        let p = params();
        let g = p.vehicle.gravity_m_s2;
        let mut plant = Plant::new(p, PlantState::on_ground(0.7));
        // no thrust, then a bit less than hover: stays down
        for cmd in [0.0, 0.95 * p.hover_speed_rad_s()] {
            for _ in 0..2000 {
                plant.step(1e-3, &[cmd; 4], &NO_WIND);
            }
            let s = plant.state();
            assert!(s.on_ground && s.position_ned_m == Vec3::zeros());
            assert!((s.attitude.to_euler()[2] - 0.7).abs() < 1e-12);
            let f = plant.specific_force_m_s2(&NO_WIND);
            assert!((f - Vec3::new(0.0, 0.0, -g)).norm() < 1e-12, "{f}");
        }
        // full thrust: lifts off and climbs
        for _ in 0..300 {
            plant.step(1e-3, &[p.vehicle.motor_max_rad_s; 4], &NO_WIND);
        }
        let s = *plant.state();
        assert!(!s.on_ground && s.position_ned_m.z < -0.5, "{s:?}");
        // cut the motors: it falls, stops at z = 0, level, at rest
        let mut tilted = s;
        tilted.attitude = Quat::from_euler(0.2, -0.1, 0.7);
        tilted.omega_rad_s = Vec3::new(0.5, 0.1, -0.2);
        plant.set_state(tilted);
        let mut yaw_at_touchdown = None;
        for _ in 0..5000 {
            let yaw_before = plant.state().attitude.to_euler()[2];
            plant.step(1e-3, &[0.0; 4], &NO_WIND);
            assert!(plant.state().position_ned_m.z <= 0.0);
            if plant.state().on_ground && yaw_at_touchdown.is_none() {
                yaw_at_touchdown = Some(yaw_before);
            }
        }
        let s = plant.state();
        assert!(s.on_ground);
        assert_eq!(s.velocity_ned_m_s, Vec3::zeros());
        assert_eq!(s.omega_rad_s, Vec3::zeros());
        let e = s.attitude.to_euler();
        assert!(e[0].abs() < 1e-12 && e[1].abs() < 1e-12);
        // yaw kept (up to the last step's turn at ω_z = 0.2 rad/s)
        let yaw = yaw_at_touchdown.expect("it landed");
        assert!((e[2] - yaw).abs() < 1e-3, "yaw kept: {} vs {yaw}", e[2]);
    }

    #[test]
    fn rotor_drag_carries_the_vehicle_with_the_wind() {
        let p = params();
        let w = p.hover_speed_rad_s();
        let mut plant = Plant::new(p, PlantState::in_air(5.0, w));
        let wind = Vec3::new(4.0, -2.0, 0.0);
        // level hover: drag acts on the air-relative velocity, time constant 1/λ
        for _ in 0..30_000 {
            plant.step(1e-3, &[w; 4], &wind);
        }
        let v = plant.state().velocity_ned_m_s;
        assert!((v - wind).norm() < 1e-3, "{v}");
        // now moving with the air: no drag, the accelerometer reads thrust only
        let f = plant.specific_force_m_s2(&wind);
        assert!(f.x.abs() < 1e-3 && f.y.abs() < 1e-3, "{f}");
    }

    #[test]
    fn accelerometer_reads_specific_force_in_a_manoeuvre() {
        let p = params();
        let w = p.hover_speed_rad_s();
        let mut plant = Plant::new(p, PlantState::in_air(5.0, w));
        // a climb with a roll torque: translational acceleration is present
        let cmd = [1.1 * w, 1.15 * w, 1.15 * w, 1.1 * w];
        let dt = 1e-3;
        for _ in 0..300 {
            plant.step(dt, &cmd, &NO_WIND);
        }
        // v̇ by central differences of the integrated velocity
        let v_before = plant.state().velocity_ned_m_s;
        plant.step(dt, &cmd, &NO_WIND);
        let mid = *plant.state();
        let f_mid = plant.specific_force_m_s2(&NO_WIND);
        plant.step(dt, &cmd, &NO_WIND);
        let v_dot = (plant.state().velocity_ned_m_s - v_before) / (2.0 * dt);
        let g_e3 = Vec3::new(0.0, 0.0, p.vehicle.gravity_m_s2);
        let expected = mid.attitude.rotate_inverse(&(v_dot - g_e3));
        assert!(
            (f_mid - expected).norm() < 1e-3,
            "f {f_mid} vs Rᵀ(v̇ − g e3) {expected}"
        );
        // it is not gravity alone: the climb shows up
        assert!(v_dot.norm() > 1.0);
        assert!((f_mid.norm() - p.vehicle.gravity_m_s2).abs() > 1.0);
    }

    #[test]
    fn tilted_steady_flight_tilts_the_accelerometer_off_the_thrust_axis() {
        // Hold a 10° roll (attitude fixed by hand each step) with the thrust
        // balancing the weight's body-z component, 𝒯 = m g cos φ. Drag makes
        // the body-y speed settle at g sin φ / λ and gives the specific force
        // a body-y component −λ v_B,y: it reads −g Rᵀ e3, not the thrust axis.
        let p = params();
        let phi = 10f64.to_radians();
        let w = p.hover_speed_rad_s() * phi.cos().sqrt();
        let q = Quat::from_euler(phi, 0.0, 0.0);
        let mut s = PlantState::in_air(100.0, w);
        s.attitude = q;
        let mut plant = Plant::new(p, s);
        for _ in 0..40_000 {
            plant.step(1e-3, &[w; 4], &NO_WIND);
            let mut s = *plant.state();
            s.attitude = q;
            s.omega_rad_s = Vec3::zeros();
            plant.set_state(s);
        }
        let s = plant.state();
        assert!(!s.on_ground);
        let g = p.vehicle.gravity_m_s2;
        let v_b = q.rotate_inverse(&s.velocity_ned_m_s);
        // the drag scales with ϖ/ϖ_hover = √cos φ here
        let v_expected = g * phi.sin() / (p.rotor_drag_per_s * phi.cos().sqrt());
        assert!(
            (v_b.y - v_expected).abs() / v_expected < 1e-3 && v_b.x.abs() < 1e-9,
            "{v_b} vs {v_expected}"
        );
        let f = plant.specific_force_m_s2(&NO_WIND);
        // the thrust axis is −z_B; the reading is tilted by −φ from it
        let off_axis = f.y.atan2(-f.z);
        assert!((off_axis + phi).abs() < 1e-3 * phi, "{f} ({off_axis} rad)");
        let grav = q.rotate_inverse(&Vec3::new(0.0, 0.0, -g));
        assert!((f - grav).norm() < 1e-3 * g, "{f} vs {grav}");
        // without drag the same flight reads the thrust axis only
        let mut p0 = p;
        p0.rotor_drag_per_s = 0.0;
        let f0 = Plant::new(p0, *s).specific_force_m_s2(&NO_WIND);
        assert!(f0.x.abs() < 1e-12 && f0.y.abs() < 1e-12, "{f0}");
    }
}
