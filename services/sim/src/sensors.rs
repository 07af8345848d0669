//! The sensors of the Pixhawk 4 as PX4 delivers them: BMI055 gyro and
//! accelerometer (Fig. 5.5) and the IST8310 magnetometer with the distortion
//! model (4.11).
//!
//! Gyro and accelerometer, per sample, in this order (PX4 filters after the
//! ADC): truth + constant bias + bias random walk + white noise + motor
//! vibration → saturation at the range and quantization to the LSB →
//! 2nd-order Butterworth low-pass (PX4's `LowPassFilter2p`, Section 5.2.2).
//!
//! Noise convention: the datasheet density `N` is one-sided (units/√Hz), so
//! white noise sampled at `f_s` has the variance `N² f_s / 2` (flat one-sided
//! PSD `N²` over 0…f_s/2): per-sample σ = `N √(f_s/2)`. At 1 kHz that is
//! 0.313 °/s for the gyro and 3.35 mg for the accelerometer. The
//! accelerometer's LSB at ±16 g (7.8 mg) is larger than that σ: its
//! quantization noise (LSB/√12 = 2.26 mg) adds visibly to the density.
//!
//! Vibration: rotor imbalance is a centrifugal force ∝ ϖ², so its amplitude
//! is scaled by (ϖ/ϖ_hover)²: a rotating vector per motor at the rotor
//! frequency (≈ 90 Hz at hover, which the 30 Hz filter attenuates ≈ 9×)
//! plus broadband noise scaled by mean ϖ² / ϖ_hover² (frame resonances,
//! blade passage, ESC noise). Both vanish with the motors stopped.

use rand::rngs::StdRng;
use rand::Rng;

use super::config::{ImuConfig, MagConfig};
use super::noise::{normal3, rng_for, stream};
use flight_core::math::{Mat3, Quat, Vec3};

/// Standard gravity: the unit of the accelerometer's g and µg.
pub const STANDARD_GRAVITY_M_S2: f64 = 9.80665;

/// 2nd-order Butterworth low-pass by the bilinear transform, direct form II,
/// as PX4's `math::LowPassFilter2p`; three axes at once.
#[derive(Debug, Clone)]
pub struct Biquad3 {
    b0: f64,
    b1: f64,
    b2: f64,
    a1: f64,
    a2: f64,
    d1: Vec3,
    d2: Vec3,
    started: bool,
}

impl Biquad3 {
    pub fn new(sample_hz: f64, cutoff_hz: f64) -> Self {
        let ohm = (core::f64::consts::PI * cutoff_hz / sample_hz).tan();
        let k = 2.0 * core::f64::consts::FRAC_PI_4.cos() * ohm;
        let c = 1.0 + k + ohm * ohm;
        let b0 = ohm * ohm / c;
        Self {
            b0,
            b1: 2.0 * b0,
            b2: b0,
            a1: 2.0 * (ohm * ohm - 1.0) / c,
            a2: (1.0 - k + ohm * ohm) / c,
            d1: Vec3::zeros(),
            d2: Vec3::zeros(),
            started: false,
        }
    }

    /// Starts in steady state on the first sample (PX4 resets the filter to
    /// it), so a static reading does not ramp up from zero.
    #[inline]
    pub fn apply(&mut self, x: &Vec3) -> Vec3 {
        if !self.started {
            let d = x / (self.b0 + self.b1 + self.b2);
            self.d1 = d;
            self.d2 = d;
            self.started = true;
        }
        let d0 = x - self.d1 * self.a1 - self.d2 * self.a2;
        let y = d0 * self.b0 + self.d1 * self.b1 + self.d2 * self.b2;
        self.d2 = self.d1;
        self.d1 = d0;
        y
    }

    /// |H(e^{jω})| at `f_hz` for the sample rate it was designed for.
    pub fn gain(&self, f_hz: f64, sample_hz: f64) -> f64 {
        let w = core::f64::consts::TAU * f_hz / sample_hz;
        let (c1, s1) = (w.cos(), -w.sin());
        let (c2, s2) = ((2.0 * w).cos(), -(2.0 * w).sin());
        let num = (
            self.b0 + self.b1 * c1 + self.b2 * c2,
            self.b1 * s1 + self.b2 * s2,
        );
        let den = (
            1.0 + self.a1 * c1 + self.a2 * c2,
            self.a1 * s1 + self.a2 * s2,
        );
        (num.0.hypot(num.1)) / (den.0.hypot(den.1))
    }
}

/// Saturate at ±`range` and round to a multiple of `lsb` (no rounding if
/// `lsb` is 0). NaN stays NaN.
#[inline]
pub fn adc(x: &Vec3, lsb: f64, range: f64) -> Vec3 {
    x.map(|v| {
        let v = v.clamp(-range, range);
        if lsb > 0.0 {
            (v / lsb).round() * lsb
        } else {
            v
        }
    })
}

// D of (4.11): the one formula, shared with the calibration that inverts it.
pub use flight_core::estimation::calibration::distortion_matrix;

/// Spin direction seen in the body frame (motors 1, 2 counter-clockwise
/// from above, model.rs), for the sense of the imbalance vector.
const SPIN: [f64; 4] = [-1.0, -1.0, 1.0, 1.0];

/// BMI055 gyro + accelerometer and PX4's filter.
#[derive(Debug, Clone)]
pub struct Imu {
    dt_s: f64,
    gyro_sigma: f64,
    accel_sigma: f64,
    gyro_bias: Vec3,
    accel_bias: Vec3,
    gyro_walk: f64,
    accel_walk: f64,
    gyro_lsb: f64,
    gyro_range: f64,
    accel_lsb: f64,
    accel_range: f64,
    vibration_gyro: f64,
    vibration_accel: f64,
    imbalance: f64,
    hover_speed_sq: f64,
    rotor_phase: [f64; 4],
    gyro_lpf: Biquad3,
    accel_lpf: Biquad3,
    rng_gyro: StdRng,
    rng_accel: StdRng,
    rng_vibration: StdRng,
    /// Body → IMU board (None: aligned).
    misalignment: Option<Quat>,
}

impl Imu {
    /// The same IMU with its board turned by the rotation vector `phi`
    /// (body frame, rad) against the body.
    pub fn misaligned(mut self, phi: &Vec3) -> Self {
        let angle = phi.norm();
        self.misalignment = (angle > 0.0).then(|| Quat::from_axis_angle(phi / angle, angle));
        self
    }

    pub fn new(c: &ImuConfig, seed: u64, hover_speed_rad_s: f64) -> Self {
        let fs = c.rate_hz;
        let per_sample = (0.5 * fs).sqrt();
        let mut rng_vibration = rng_for(seed, stream::VIBRATION);
        let rotor_phase = [(); 4].map(|_| rng_vibration.random::<f64>() * core::f64::consts::TAU);
        Self {
            dt_s: 1.0 / fs,
            gyro_sigma: c.gyro_noise_density_deg_s_rt_hz.to_radians() * per_sample,
            accel_sigma: c.accel_noise_density_ug_rt_hz * 1e-6 * STANDARD_GRAVITY_M_S2 * per_sample,
            gyro_bias: Vec3::from(c.gyro_bias_rad_s),
            accel_bias: Vec3::from(c.accel_bias_m_s2),
            gyro_walk: c.gyro_bias_walk_rad_s_rt_s * (1.0 / fs).sqrt(),
            accel_walk: c.accel_bias_walk_m_s2_rt_s * (1.0 / fs).sqrt(),
            gyro_lsb: (1.0 / c.gyro_lsb_per_deg_s).to_radians(),
            gyro_range: c.gyro_range_deg_s.to_radians(),
            accel_lsb: STANDARD_GRAVITY_M_S2 / c.accel_lsb_per_g,
            accel_range: c.accel_range_g * STANDARD_GRAVITY_M_S2,
            vibration_gyro: c.vibration_gyro_rad_s,
            vibration_accel: c.vibration_accel_m_s2,
            imbalance: c.imbalance_accel_m_s2,
            hover_speed_sq: hover_speed_rad_s * hover_speed_rad_s,
            rotor_phase,
            gyro_lpf: Biquad3::new(fs, c.filter_cutoff_hz),
            accel_lpf: Biquad3::new(fs, c.filter_cutoff_hz),
            rng_gyro: rng_for(seed, stream::GYRO),
            rng_accel: rng_for(seed, stream::ACCEL),
            rng_vibration,
            misalignment: None,
        }
    }

    /// Per-sample white-noise σ (gyro rad/s, accel m/s²) before the filter.
    pub fn white_sigma(&self) -> (f64, f64) {
        (self.gyro_sigma, self.accel_sigma)
    }

    /// LSB sizes (gyro rad/s, accel m/s²).
    pub fn lsb(&self) -> (f64, f64) {
        (self.gyro_lsb, self.accel_lsb)
    }

    /// The gyro bias now (constant + walk), rad/s.
    pub fn gyro_bias(&self) -> Vec3 {
        self.gyro_bias
    }

    pub fn accel_bias(&self) -> Vec3 {
        self.accel_bias
    }

    /// One sample from the true body rate `omega`, the true specific force
    /// `f_b` and the rotor speeds; `extra_gyro_bias` is a fault's bias jump.
    /// Returns the filtered (gyro rad/s, accel m/s²).
    #[inline]
    pub fn sample(
        &mut self,
        omega: &Vec3,
        f_b: &Vec3,
        motor_rad_s: &[f64; 4],
        extra_gyro_bias: &Vec3,
    ) -> (Vec3, Vec3) {
        // bias random walk
        self.gyro_bias += normal3(&mut self.rng_gyro, self.gyro_walk);
        self.accel_bias += normal3(&mut self.rng_accel, self.accel_walk);

        // vibration
        let r2 = motor_rad_s.map(|w| w * w / self.hover_speed_sq);
        let mean_r2 = 0.25 * (r2[0] + r2[1] + r2[2] + r2[3]);
        let mut vib_a = normal3(&mut self.rng_vibration, self.vibration_accel * mean_r2);
        let vib_g = normal3(&mut self.rng_vibration, self.vibration_gyro * mean_r2);
        if self.imbalance > 0.0 {
            for i in 0..4 {
                let (s, c) = self.rotor_phase[i].sin_cos();
                let a = self.imbalance * r2[i];
                vib_a.x += a * c;
                vib_a.y += a * s * SPIN[i];
                self.rotor_phase[i] =
                    (self.rotor_phase[i] + motor_rad_s[i] * self.dt_s) % core::f64::consts::TAU;
            }
        }

        let (omega, f_b) = match &self.misalignment {
            Some(q) => (q.rotate_inverse(omega), q.rotate_inverse(f_b)),
            None => (*omega, *f_b),
        };
        let g_raw = omega
            + self.gyro_bias
            + extra_gyro_bias
            + normal3(&mut self.rng_gyro, self.gyro_sigma)
            + vib_g;
        let a_raw = f_b + self.accel_bias + normal3(&mut self.rng_accel, self.accel_sigma) + vib_a;
        let g = adc(&g_raw, self.gyro_lsb, self.gyro_range);
        let a = adc(&a_raw, self.accel_lsb, self.accel_range);
        (self.gyro_lpf.apply(&g), self.accel_lpf.apply(&a))
    }

    /// The filter (same design for both sensors), for the tests' corrections.
    pub fn filter(&self) -> &Biquad3 {
        &self.gyro_lpf
    }
}

/// IST8310 with (4.11): `m_B = D Rᵀ m_I + b_m + n`, plus the motor-current
/// field and a fault's extra field.
#[derive(Debug, Clone)]
pub struct Magnetometer {
    d: Mat3,
    offset: Vec3,
    field_ned: Vec3,
    sigma: f64,
    lsb: f64,
    range: f64,
    current_field: Vec3,
    rng: StdRng,
}

impl Magnetometer {
    pub fn new(c: &MagConfig, seed: u64) -> Self {
        Self {
            d: distortion_matrix(&c.scale, &c.misalignment_rad),
            offset: Vec3::from(c.offset_gauss),
            field_ned: Vec3::from(c.field_ned_gauss),
            sigma: c.noise_gauss,
            lsb: c.lsb_gauss,
            range: c.range_gauss,
            current_field: Vec3::from(c.current_field_gauss_per_a),
            rng: rng_for(seed, stream::MAG),
        }
    }

    /// The noiseless (4.11) reading at attitude `q` (no current, no fault).
    pub fn ideal(&self, q: &Quat) -> Vec3 {
        self.d * q.rotate_inverse(&self.field_ned) + self.offset
    }

    /// One sample, gauss.
    #[inline]
    pub fn sample(&mut self, q: &Quat, current_a: f64, extra_gauss: &Vec3) -> Vec3 {
        let m = self.ideal(q)
            + self.current_field * current_a
            + extra_gauss
            + normal3(&mut self.rng, self.sigma);
        adc(&m, self.lsb, self.range)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_config::Config;

    #[test]
    fn biquad_is_a_unit_gain_butterworth() {
        let fs = 1000.0;
        let f = Biquad3::new(fs, 30.0);
        assert!((f.gain(0.0, fs) - 1.0).abs() < 1e-12);
        // −3 dB at the cutoff (the bilinear design is exact there)
        assert!((f.gain(30.0, fs) - core::f64::consts::FRAC_1_SQRT_2).abs() < 1e-9);
        // 2nd order: −40 dB/decade well above the cutoff (≈ 1/9 at 90 Hz)
        assert!(
            (f.gain(90.0, fs) - 1.0 / 9.0).abs() < 0.02,
            "{}",
            f.gain(90.0, fs)
        );
        // starts settled on a constant
        let mut g = Biquad3::new(fs, 30.0);
        let x = Vec3::new(0.0, 0.0, -9.81);
        for _ in 0..10 {
            assert!((g.apply(&x) - x).norm() < 1e-12);
        }
    }

    #[test]
    fn adc_saturates_and_rounds() {
        let y = adc(&Vec3::new(0.26, -100.0, f64::NAN), 0.1, 5.0);
        assert!((y.x - 0.3).abs() < 1e-12 && y.y == -5.0 && y.z.is_nan());
    }

    #[test]
    fn bmi055_numbers_of_fig_5_5() {
        let c = Config::default_config();
        let imu = Imu::new(&c.sim.imu, 1, 563.0);
        let (sg, sa) = imu.white_sigma();
        // 0.014 °/s/√Hz · √500 = 0.313 °/s ; 150 µg/√Hz · √500 = 3.35 mg
        assert!(
            (sg.to_degrees() - 0.3130).abs() < 1e-3,
            "{}",
            sg.to_degrees()
        );
        assert!((sa / STANDARD_GRAVITY_M_S2 * 1e3 - 3.354).abs() < 1e-2);
        let (lg, la) = imu.lsb();
        assert!((lg.to_degrees() - 1.0 / 16.4).abs() < 1e-12);
        assert!((la / STANDARD_GRAVITY_M_S2 - 1.0 / 128.0).abs() < 1e-12);
    }

    #[test]
    fn mag_follows_4_11_with_the_4_16_values() {
        let c = Config::default_config();
        let m = &c.sim.mag;
        let d = distortion_matrix(&m.scale, &m.misalignment_rad);
        // lower triangular with the scales on the diagonal when δ = 0
        assert_eq!(d[(0, 1)], 0.0);
        assert_eq!(d[(0, 2)], 0.0);
        assert_eq!(d[(1, 2)], 0.0);
        let d0 = distortion_matrix(&m.scale, &[0.0; 3]);
        assert_eq!(d0, Mat3::from_diagonal(&Vec3::from(m.scale)));
        let mag = Magnetometer::new(m, 1);
        // level, heading north: D m_I + b_m
        let expected = d * Vec3::from(m.field_ned_gauss) + Vec3::from(m.offset_gauss);
        assert!((mag.ideal(&Quat::IDENTITY) - expected).norm() < 1e-15);
        // (4.17) recovers Rᵀ m_I at any attitude
        let q = Quat::from_euler(0.4, -0.3, 2.0);
        let back = d.try_inverse().unwrap() * (mag.ideal(&q) - Vec3::from(m.offset_gauss));
        assert!((back - q.rotate_inverse(&Vec3::from(m.field_ned_gauss))).norm() < 1e-12);
    }
}
