//! The simulated Pixhawk, pure part: the Chapter 3 plant, the Pixhawk 4's
//! sensors as PX4 delivers them, the scripted RC transmitter with its
//! virtual pilot, and sensor/motor faults. A stepping library with no I/O;
//! the sim process (MAVLink endpoint, lockstep, truth topic, logging) drives
//! a [`Simulator`]:
//!
//! ```text
//! let mut sim = Simulator::new(&config)?;
//! loop {
//!     sim.set_pwm(pwm_us, armed);            // from the autopilot's outputs
//!     let imu = sim.step_to_next_imu();      // one IMU period of physics
//!     send HIGHRES_IMU(imu) ; every 20 ms: send RC_CHANNELS(sim.rc_channels())
//!     publish(sim.truth())
//! }
//! ```
//!
//! Owns: [`config`] (`[sim]`), [`plant`] (rigid body, ground, drag, wind),
//! [`motors`] (ESC map, lag, current), [`sensors`] (BMI055, IST8310, PX4
//! filter), [`transmitter`] (script, phases, virtual pilot), [`faults`],
//! [`noise`] (seeded streams).

pub mod config;
pub mod faults;
pub mod motors;
pub mod noise;
pub mod plant;
pub mod px4_rate;
pub mod sensors;
pub mod transmitter;

#[cfg(test)]
mod test_config;
#[cfg(test)]
mod tests;

use rand::rngs::StdRng;
use rand::Rng;

pub use config::{Keyframe, SimConfig};
pub use px4_rate::Px4RateGains;

pub use faults::{Fault, FaultKind, SensorKind};
use flight_core::config::{MixerConfig, PwmConfig, RcConfig, VehicleConfig};
pub use plant::{PlantParams, PlantState};
pub use transmitter::{Axis, Phase, PhaseKind, Script, Sticks, RC_CHANNELS};

use faults::{FaultEffects, FaultSet};
use flight_core::control::PwmMap;
use flight_core::math::{Quat, Vec3};
use flight_core::model::Vehicle;
use noise::{rng_for, stream, GaussMarkov};
use plant::Plant;
use sensors::{Imu, Magnetometer};
use transmitter::VirtualPilot;

/// The sections of the configuration the simulated Pixhawk is built from
/// (`flight_settings::config::Config` implements it; the tests' own reader too).
pub trait SimParams {
    /// `[sim]`: plant, sensors, script, faults.
    fn sim(&self) -> &SimConfig;
    /// `[vehicle]`: Table 3.3.
    fn vehicle(&self) -> &VehicleConfig;
    /// `[pwm]`: the ESC map (5.5) the simulated motors answer.
    fn pwm(&self) -> &PwmConfig;
    /// `[rc]`: the channels the scripted transmitter moves.
    fn rc(&self) -> &RcConfig;
    /// `[mixer]`: the simulated PX4's own mixer (`px4_rates`).
    fn mixer(&self) -> &MixerConfig;
    /// The simulated PX4's rate controller gains (`[autopilot]`).
    fn px4_rate_gains(&self) -> Px4RateGains;
}

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("invalid simulator configuration:\n  {}", .0.join("\n  "))]
    Config(Vec<String>),
    #[error("invalid fault: {0}")]
    Fault(String),
}

/// One IMU period's output, what HIGHRES_IMU needs. A sensor that is not
/// fresh repeats its last delivered value (its `fields_updated` bits clear).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuReading {
    /// Sample time since the start of the simulation, µs.
    pub time_us: u64,
    /// Body rate, rad/s (bias included).
    pub gyro_rad_s: [f64; 3],
    /// Specific force, m/s² (≈ [0, 0, −9.81] at rest, level).
    pub accel_m_s2: [f64; 3],
    /// Raw (distorted, (4.11)) field, gauss.
    pub mag_gauss: [f64; 3],
    pub temperature_c: f64,
    pub gyro_fresh: bool,
    pub accel_fresh: bool,
    pub mag_fresh: bool,
}

/// A calibration turntable (a two-axis gimbal) turning the grounded,
/// disarmed vehicle through attitudes that cover the sphere, so the
/// magnetometer sees the field from every direction (Section 4.2: "at least
/// 1000 samples … rotated about all axes"): the outer axis is horizontal
/// (the field is mostly vertical: turning about the vertical would leave it
/// unseen along body x), pitch at `pitch_rate_rad_s`, the inner axis the
/// turned body x, roll at `roll_rate_rad_s`:
/// `Q(τ) = R_z(ψ₀) ⊗ R_y(a τ) ⊗ R_x(b τ)`, `ω_B = R_x(b τ)ᵀ [0, a, 0] + [b, 0, 0]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Turntable {
    pub pitch_rate_rad_s: f64,
    pub roll_rate_rad_s: f64,
    pub start_s: f64,
    pub end_s: f64,
    pub initial_yaw_rad: f64,
}

impl Turntable {
    /// Attitude and body rate at simulation time `t_s`.
    pub fn pose(&self, t_s: f64) -> (Quat, Vec3) {
        let tau = (t_s - self.start_s).max(0.0);
        let (a, b) = (self.pitch_rate_rad_s, self.roll_rate_rad_s);
        let qz = Quat::from_axis_angle(Vec3::z(), self.initial_yaw_rad);
        let qy = Quat::from_axis_angle(Vec3::y(), a * tau);
        let qx = Quat::from_axis_angle(Vec3::x(), b * tau);
        let omega = qx.rotate_inverse(&Vec3::new(0.0, a, 0.0)) + Vec3::new(b, 0.0, 0.0);
        (qz.mul(&qy).mul(&qx), omega)
    }
}

/// The true state after the last step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Truth {
    pub time_us: u64,
    /// Q, body → NED.
    pub attitude: Quat,
    /// [φ, θ, ψ] of (2.10), rad.
    pub euler_rad: [f64; 3],
    pub omega_rad_s: Vec3,
    pub position_ned_m: Vec3,
    pub velocity_ned_m_s: Vec3,
    pub acceleration_ned_m_s2: Vec3,
    /// f_B = Rᵀ(v̇ − g e3), body, m/s²: the noiseless accelerometer.
    pub specific_force_m_s2: Vec3,
    pub motor_rad_s: [f64; 4],
    /// Commanded speeds after the ESC map and motor faults.
    pub motor_cmd_rad_s: [f64; 4],
    pub thrust_n: f64,
    pub torque_nm: Vec3,
    pub on_ground: bool,
    pub wind_ned_m_s: Vec3,
    /// Battery current of the four motors, A.
    pub motor_current_a: f64,
    /// The gyro's true bias now (constant + walk + fault jump), rad/s.
    pub gyro_bias_rad_s: Vec3,
    pub accel_bias_m_s2: Vec3,
    /// Rᵀ m_I: the undistorted field in the body frame, gauss.
    pub mag_body_gauss: Vec3,
}

/// The simulated vehicle: plant, sensors, transmitter, faults.
#[derive(Debug, Clone)]
pub struct Simulator {
    vehicle: Vehicle,
    /// The ESC input: the inverse of (5.5), shared with the actuator's map.
    esc: PwmMap,
    plant: Plant,
    imu: Imu,
    mag: Magnetometer,
    script: Script,
    pilot: VirtualPilot,
    faults: FaultSet,
    fault_rng: StdRng,
    gust: GaussMarkov,
    wind_rng: StdRng,
    wind_mean: Vec3,
    wind: Vec3,
    cmd_rad_s: [f64; 4],
    cmd_eff_rad_s: [f64; 4],
    samples: u64,
    imu_rate_hz: f64,
    mag_rate_hz: f64,
    substeps: u32,
    temperature_c: f64,
    mag_field_ned: Vec3,
    /// Last delivered value per sensor (gyro, accel, mag) and frozen values.
    last: [Vec3; 4],
    frozen: [Option<Vec3>; 4],
    truth: Truth,
    turntable: Option<Turntable>,
    /// The sample at which the transmitter's script (re)started; negative
    /// where the script was skipped ahead of the simulation's own time.
    script_start_samples: i64,
}

impl Simulator {
    /// Builds the simulator from the whole configuration (`[sim]`,
    /// `[vehicle]`, `[pwm]`, `[rc]`): on the ground, level, disarmed, t = 0.
    pub fn new<C: SimParams + ?Sized>(c: &C) -> Result<Self, SimError> {
        let problems = c.sim().validate(c.rc());
        if !problems.is_empty() {
            return Err(SimError::Config(problems));
        }
        let s = c.sim();
        let mut vehicle = Vehicle::from_config(c.vehicle());
        vehicle.mass_kg *= s.variation.mass_scale;
        vehicle.inertia *= s.variation.inertia_scale;
        let params = PlantParams {
            vehicle,
            motor_time_constant_s: s.motor.time_constant_s,
            rotor_drag_per_s: s.aero.rotor_drag_per_s,
        };
        let hover = vehicle.hover_speed_rad_s();
        let plant = Plant::new(
            params,
            PlantState::on_ground(s.initial_yaw_deg.to_radians()),
        );
        let dt = 1.0 / s.imu.rate_hz;
        let mut sim = Self {
            vehicle,
            esc: PwmMap::new(c.pwm(), &vehicle),
            plant,
            imu: Imu::new(&s.imu, s.seed, hover)
                .misaligned(&Vec3::from(s.variation.imu_misalignment_rad)),
            mag: Magnetometer::new(&s.mag, s.seed),
            script: Script::new(&s.script, c.rc(), &s.transmitter, &s.pilot),
            pilot: VirtualPilot::new(&s.pilot),
            faults: FaultSet::new(&s.faults),
            fault_rng: rng_for(s.seed, stream::FAULTS),
            gust: GaussMarkov::new(s.aero.gust_sigma_m_s, s.aero.gust_time_constant_s, dt),
            wind_rng: rng_for(s.seed, stream::WIND),
            wind_mean: Vec3::from(s.aero.wind_mean_ned_m_s),
            wind: Vec3::from(s.aero.wind_mean_ned_m_s),
            cmd_rad_s: [0.0; 4],
            cmd_eff_rad_s: [0.0; 4],
            samples: 0,
            imu_rate_hz: s.imu.rate_hz,
            mag_rate_hz: s.mag.rate_hz,
            substeps: s.physics_substeps,
            temperature_c: s.imu.temperature_c,
            mag_field_ned: Vec3::from(s.mag.field_ned_gauss),
            last: [Vec3::zeros(); 4],
            frozen: [None; 4],
            truth: Truth {
                time_us: 0,
                attitude: Quat::IDENTITY,
                euler_rad: [0.0; 3],
                omega_rad_s: Vec3::zeros(),
                position_ned_m: Vec3::zeros(),
                velocity_ned_m_s: Vec3::zeros(),
                acceleration_ned_m_s2: Vec3::zeros(),
                specific_force_m_s2: Vec3::zeros(),
                motor_rad_s: [0.0; 4],
                motor_cmd_rad_s: [0.0; 4],
                thrust_n: 0.0,
                torque_nm: Vec3::zeros(),
                on_ground: true,
                wind_ned_m_s: Vec3::zeros(),
                motor_current_a: 0.0,
                gyro_bias_rad_s: Vec3::zeros(),
                accel_bias_m_s2: Vec3::zeros(),
                mag_body_gauss: Vec3::zeros(),
            },
            turntable: None,
            script_start_samples: 0,
        };
        sim.update_truth(&FaultEffects::default());
        sim.reset_last_readings();
        Ok(sim)
    }

    /// Noiseless values as the "last delivered" readings (before the first
    /// sample of a sensor, and after [`set_state`](Self::set_state)).
    fn reset_last_readings(&mut self) {
        let t = &self.truth;
        self.last = [
            t.omega_rad_s + t.gyro_bias_rad_s,
            t.specific_force_m_s2 + t.accel_bias_m_s2,
            self.mag.ideal(&t.attitude),
            t.velocity_ned_m_s,
        ];
    }

    /// The autopilot's velocity estimate now (what LOCAL_POSITION_NED
    /// carries: the true velocity, through the velocity faults); `None`
    /// while a dropout stops the stream.
    pub fn velocity_reading(&mut self) -> Option<Vec3> {
        let e = self.faults.effects_at(self.time_s());
        let v = self.truth.velocity_ned_m_s;
        match self.deliver(SensorKind::Velocity, Some(v), &e) {
            (v, true) => Some(v),
            (_, false) => None,
        }
    }

    /// Motor command from the autopilot's PWM outputs (µs, motor order of
    /// model.rs) through the inverse of (5.5); disarmed stops the motors.
    pub fn set_pwm(&mut self, pwm_us: [u16; 4], armed: bool) {
        self.cmd_rad_s = if armed {
            self.esc.from_pwm(&pwm_us)
        } else {
            [0.0; 4]
        };
    }

    /// Motor command as speeds, rad/s (clamped to [0, ϖ_max]; NaN → 0).
    pub fn set_motor_speeds_rad_s(&mut self, cmd: [f64; 4]) {
        let max = self.vehicle.motor_max_rad_s;
        self.cmd_rad_s = cmd.map(|c| {
            if c.is_finite() {
                c.clamp(0.0, max)
            } else {
                0.0
            }
        });
    }

    /// Advances the physics by one IMU period (RK4 substeps) and samples the
    /// sensors at its end; the virtual pilot then reacts to the new truth.
    pub fn step_to_next_imu(&mut self) -> ImuReading {
        let dt = 1.0 / self.imu_rate_hz;
        let t0 = self.time_s();
        let motor_effects = self.faults.effects_at(t0);
        for i in 0..4 {
            self.cmd_eff_rad_s[i] = self.cmd_rad_s[i] * motor_effects.motor_fraction[i];
        }
        self.wind = self.wind_mean + self.gust.step(&mut self.wind_rng);
        let h = dt / self.substeps as f64;
        for _ in 0..self.substeps {
            self.plant.step(h, &self.cmd_eff_rad_s, &self.wind);
        }
        self.samples += 1;
        let t1 = self.time_s();
        if let Some(tt) = self.turntable {
            if t1 < tt.end_s && self.plant.state().on_ground {
                let (q, w) = tt.pose(t1);
                self.plant.set_supported_attitude(q, w);
            } else {
                // Off the turntable: set down level at the heading reached.
                let yaw = self.plant.state().attitude.to_euler()[2];
                let mut s = *self.plant.state();
                s.attitude = Quat::from_euler(0.0, 0.0, yaw);
                self.plant.set_state(s);
                self.turntable = None;
            }
        }
        let e = self.faults.effects_at(t1);
        self.update_truth(&e);

        let t = self.truth;
        let (g, a) = self.imu.sample(
            &t.omega_rad_s,
            &t.specific_force_m_s2,
            &t.motor_rad_s,
            &e.gyro_bias_delta_rad_s,
        );
        // the bias the sample just used (the walk moved it)
        self.truth.gyro_bias_rad_s = self.imu.gyro_bias() + e.gyro_bias_delta_rad_s;
        self.truth.accel_bias_m_s2 = self.imu.accel_bias();
        let k = self.samples;
        let mag_index = |k: u64| ((k - 1) as f64 * self.mag_rate_hz / self.imu_rate_hz).floor();
        let mag_due = k == 1 || mag_index(k) != mag_index(k - 1);
        let m = mag_due.then(|| {
            self.mag
                .sample(&t.attitude, t.motor_current_a, &e.mag_extra_gauss)
        });
        let (g, gf) = self.deliver(SensorKind::Gyro, Some(g), &e);
        let (a, af) = self.deliver(SensorKind::Accel, Some(a), &e);
        let (m, mf) = self.deliver(SensorKind::Mag, m, &e);

        let sticks = self.script.sticks_at(t1 - self.script_start_s());
        self.pilot.update(
            dt,
            &sticks,
            -t.position_ned_m.z,
            -t.velocity_ned_m_s.z,
            t.on_ground,
        );

        ImuReading {
            time_us: t.time_us,
            gyro_rad_s: g.into(),
            accel_m_s2: a.into(),
            mag_gauss: m.into(),
            temperature_c: self.temperature_c,
            gyro_fresh: gf,
            accel_fresh: af,
            mag_fresh: mf,
        }
    }

    /// Applies the output faults to a new sample (`None`: the sensor was not
    /// due this period).
    fn deliver(&mut self, s: SensorKind, new: Option<Vec3>, e: &FaultEffects) -> (Vec3, bool) {
        let i = s.index();
        if !e.frozen(s) {
            self.frozen[i] = None;
        }
        let Some(mut v) = new else {
            return (self.last[i], false);
        };
        if e.dropout(s) {
            return (self.last[i], false);
        }
        if e.frozen(s) {
            v = *self.frozen[i].get_or_insert(self.last[i]);
        } else {
            if let Some((magnitude, probability)) = e.spikes(s) {
                if self.fault_rng.random::<f64>() < probability {
                    let axis = self.fault_rng.random_range(0..3);
                    let sign = if self.fault_rng.random::<bool>() {
                        1.0
                    } else {
                        -1.0
                    };
                    v[axis] += sign * magnitude;
                }
            }
            if e.nan(s) {
                v = Vec3::repeat(f64::NAN);
            }
        }
        self.last[i] = v;
        (v, true)
    }

    fn update_truth(&mut self, e: &FaultEffects) {
        let s = *self.plant.state();
        let loads = self.plant.loads(&self.wind);
        let m = self.vehicle.mass_kg;
        let f = loads.body_force_n / m;
        self.truth = Truth {
            time_us: self.time_us(),
            attitude: s.attitude,
            euler_rad: s.attitude.to_euler(),
            omega_rad_s: s.omega_rad_s,
            position_ned_m: s.position_ned_m,
            velocity_ned_m_s: s.velocity_ned_m_s,
            acceleration_ned_m_s2: if s.on_ground {
                Vec3::zeros()
            } else {
                Vec3::new(0.0, 0.0, self.vehicle.gravity_m_s2) + s.attitude.rotate(&f)
            },
            specific_force_m_s2: f,
            motor_rad_s: s.motor_rad_s,
            motor_cmd_rad_s: self.cmd_eff_rad_s,
            thrust_n: loads.thrust_n,
            torque_nm: loads.torque_nm,
            on_ground: s.on_ground,
            wind_ned_m_s: self.wind,
            motor_current_a: motors::total_current_a(&s.motor_rad_s),
            gyro_bias_rad_s: self.imu.gyro_bias() + e.gyro_bias_delta_rad_s,
            accel_bias_m_s2: self.imu.accel_bias(),
            mag_body_gauss: s.attitude.rotate_inverse(&self.mag_field_ned),
        };
    }

    /// Sample time of the last reading, µs.
    pub fn time_us(&self) -> u64 {
        (self.samples as f64 * 1e6 / self.imu_rate_hz).round() as u64
    }

    /// Sample time of the last reading, s.
    pub fn time_s(&self) -> f64 {
        self.samples as f64 / self.imu_rate_hz
    }

    pub fn imu_rate_hz(&self) -> f64 {
        self.imu_rate_hz
    }

    pub fn truth(&self) -> &Truth {
        &self.truth
    }

    pub fn vehicle(&self) -> &Vehicle {
        &self.vehicle
    }

    /// The ESC map (for PWM ↔ speed conversions in tests and tools).
    pub fn esc(&self) -> &PwmMap {
        &self.esc
    }

    pub fn script(&self) -> &Script {
        &self.script
    }

    /// The transmitter's sticks now (scripted, before the pilot).
    pub fn sticks(&self) -> Sticks {
        self.script.sticks_at(self.time_s() - self.script_start_s())
    }

    /// Simulated time at which the script (re)started, s (the script's
    /// time is the simulated time minus this).
    pub fn script_start_s(&self) -> f64 {
        self.script_start_samples as f64 / self.imu_rate_hz
    }

    /// The pilot starts the script over from now: the arm switch off and
    /// the throttle low on the ground, then the arm and the take-off, as a
    /// pilot answers a refused arm. The simulation still ends at the
    /// simulated time it was given.
    pub fn restart_script(&mut self) {
        self.script_start_samples = self.samples as i64;
    }

    /// The script jumps to its time `to_s` now (a pilot who skips the wait
    /// on the ground; the tests arm as soon as the pipeline is up). A jump
    /// back repeats keyframes; one past the script's end holds its last.
    pub fn skip_script_to(&mut self, to_s: f64) {
        let to = (to_s.max(0.0) * self.imu_rate_hz).round() as i64;
        self.script_start_samples = self.samples as i64 - to;
    }

    /// The virtual pilot's throttle correction now, µs.
    pub fn pilot_correction_us(&self) -> f64 {
        self.pilot.correction_us()
    }

    /// RC_CHANNELS for the current time, virtual pilot included (µs,
    /// channels beyond `sim.transmitter.channel_count` read 0).
    pub fn rc_channels(&self) -> [u16; RC_CHANNELS] {
        self.script
            .channels(&self.sticks(), self.pilot.correction_us())
    }

    /// Schedules a fault (its `start_s` is simulation time).
    pub fn inject(&mut self, fault: Fault) -> Result<(), SimError> {
        let p = fault.check();
        if !p.is_empty() {
            return Err(SimError::Fault(p.join("; ")));
        }
        self.faults.push(fault);
        Ok(())
    }

    /// A fault starting now, for `duration_s` (`f64::INFINITY`: until cleared).
    pub fn inject_now(&mut self, effect: FaultKind, duration_s: f64) -> Result<(), SimError> {
        self.inject(Fault {
            start_s: self.time_s(),
            duration_s,
            effect,
        })
    }

    /// Puts the grounded vehicle on a calibration [`Turntable`] from now for
    /// `duration_s`. Refused while the motors turn or in the air.
    pub fn start_turntable(
        &mut self,
        pitch_rate_rad_s: f64,
        roll_rate_rad_s: f64,
        duration_s: f64,
    ) -> Result<(), SimError> {
        let s = self.plant.state();
        if !s.on_ground || s.motor_rad_s.iter().any(|m| *m > 1.0) {
            return Err(SimError::Fault(
                "the turntable needs the vehicle on the ground with the motors stopped".into(),
            ));
        }
        let ok = |x: f64| x.is_finite() && x.abs() <= 20.0;
        let valid = ok(pitch_rate_rad_s)
            && ok(roll_rate_rad_s)
            && duration_s.is_finite()
            && duration_s > 0.0;
        if !valid {
            return Err(SimError::Fault(
                "turntable rates must be finite and at most 20 rad/s, the duration finite and > 0"
                    .into(),
            ));
        }
        let t = self.time_s();
        self.turntable = Some(Turntable {
            pitch_rate_rad_s,
            roll_rate_rad_s,
            start_s: t,
            end_s: t + duration_s,
            initial_yaw_rad: s.attitude.to_euler()[2],
        });
        Ok(())
    }

    pub fn turntable(&self) -> Option<&Turntable> {
        self.turntable.as_ref()
    }

    /// Removes every fault, scheduled or active.
    pub fn clear_faults(&mut self) {
        self.faults.clear();
    }

    pub fn faults(&self) -> &[Fault] {
        self.faults.all()
    }

    /// Puts the vehicle in a given state (e.g. in the air for a test); time,
    /// sensors and script go on.
    pub fn set_state(&mut self, state: PlantState) {
        self.plant.set_state(state);
        self.update_truth(&self.faults.effects_at(self.time_s()));
        self.reset_last_readings();
    }

    pub fn plant_state(&self) -> &PlantState {
        self.plant.state()
    }
}
