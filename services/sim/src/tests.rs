//! Tests of the whole simulator: sensor noise densities, ground readings,
//! faults, determinism and the default script flown with an ideal attitude
//! hold (a tiny test-only controller on the true attitude).

use rustfft::{num_complex::Complex, FftPlanner};

use super::sensors::STANDARD_GRAVITY_M_S2;
use super::*;
use crate::test_config::Config;
use flight_core::math::wrap_pi;

fn sim() -> Simulator {
    Simulator::new(&Config::default_config()).unwrap()
}

/// Welch estimate of the one-sided amplitude density (units/√Hz), averaged
/// as a PSD over `[f_lo, f_hi]` after dividing out the filter's |H|².
fn welch_density(x: &[f64], fs: f64, f_lo: f64, f_hi: f64, filter: &sensors::Biquad3) -> f64 {
    let n = 4096;
    let window: Vec<f64> = (0..n)
        .map(|i| 0.5 - 0.5 * (core::f64::consts::TAU * i as f64 / n as f64).cos())
        .collect();
    let w2: f64 = window.iter().map(|w| w * w).sum();
    let fft = FftPlanner::<f64>::new().plan_fft_forward(n);
    let mut psd = vec![0.0; n / 2 + 1];
    let mut segments = 0;
    let mut start = 0;
    let mut buf = vec![Complex::new(0.0, 0.0); n];
    while start + n <= x.len() {
        let seg = &x[start..start + n];
        let mean = seg.iter().sum::<f64>() / n as f64;
        for i in 0..n {
            buf[i] = Complex::new((seg[i] - mean) * window[i], 0.0);
        }
        fft.process(&mut buf);
        for (k, p) in psd.iter_mut().enumerate() {
            *p += 2.0 * buf[k].norm_sqr() / (fs * w2);
        }
        segments += 1;
        start += n / 2;
    }
    let df = fs / n as f64;
    let (mut sum, mut count) = (0.0, 0);
    for (k, p) in psd.iter().enumerate() {
        let f = k as f64 * df;
        if f >= f_lo && f <= f_hi {
            sum += p / segments as f64 / filter.gain(f, fs).powi(2);
            count += 1;
        }
    }
    (sum / count as f64).sqrt()
}

#[test]
fn static_noise_density_matches_the_configuration() {
    let c = Config::default_config();
    let mut s = Simulator::new(&c).unwrap();
    let fs = c.sim.imu.rate_hz;
    let n = (60.0 * fs) as usize;
    let mut g = [vec![0.0; n], vec![0.0; n], vec![0.0; n]];
    let mut a = [vec![0.0; n], vec![0.0; n], vec![0.0; n]];
    for k in 0..n {
        let r = s.step_to_next_imu();
        for i in 0..3 {
            g[i][k] = r.gyro_rad_s[i];
            a[i][k] = r.accel_m_s2[i];
        }
    }
    assert!(s.truth().on_ground);
    let filter = sensors::Biquad3::new(fs, c.sim.imu.filter_cutoff_hz);
    // Expected: the white density plus the quantization noise LSB²/12 spread
    // flat over 0…fs/2 (density² = LSB²/(6 fs)). For the gyro it is 0.2 %
    // (LSB = 1/16.4 °/s ≪ σ); for the accelerometer at ±16 g the LSB is
    // 7.8 mg against σ = 3.35 mg, which lifts the density by ≈ 20 %.
    let imu = &c.sim.imu;
    let lsb_g = (1.0 / imu.gyro_lsb_per_deg_s).to_radians();
    let lsb_a = STANDARD_GRAVITY_M_S2 / imu.accel_lsb_per_g;
    let nd_g = imu.gyro_noise_density_deg_s_rt_hz.to_radians();
    let nd_a = imu.accel_noise_density_ug_rt_hz * 1e-6 * STANDARD_GRAVITY_M_S2;
    let exp_g = (nd_g * nd_g + lsb_g * lsb_g / (6.0 * fs)).sqrt();
    let exp_a = (nd_a * nd_a + lsb_a * lsb_a / (6.0 * fs)).sqrt();
    assert!(
        exp_a / nd_a > 1.15,
        "quantization is significant for the accelerometer"
    );
    for i in 0..3 {
        let mg = welch_density(&g[i], fs, 1.0, 15.0, &filter);
        let ma = welch_density(&a[i], fs, 1.0, 15.0, &filter);
        assert!(
            (mg / exp_g - 1.0).abs() < 0.10,
            "gyro axis {i}: {:.5} °/s/√Hz vs {:.5}",
            mg.to_degrees(),
            exp_g.to_degrees()
        );
        assert!(
            (ma / exp_a - 1.0).abs() < 0.10,
            "accel axis {i}: {:.1} µg/√Hz vs {:.1}",
            ma / STANDARD_GRAVITY_M_S2 * 1e6,
            exp_a / STANDARD_GRAVITY_M_S2 * 1e6
        );
    }
}

#[test]
fn on_the_ground_the_accelerometer_reads_the_reaction() {
    let c = Config::default_config();
    let mut s = Simulator::new(&c).unwrap();
    let mut mean = Vec3::zeros();
    let n = 2000;
    for _ in 0..n {
        mean += Vec3::from(s.step_to_next_imu().accel_m_s2) / n as f64;
    }
    let t = s.truth();
    assert!(t.on_ground && t.position_ned_m == Vec3::zeros());
    let expected = Vec3::new(0.0, 0.0, -c.vehicle.gravity_m_s2) + t.accel_bias_m_s2;
    assert!((mean - expected).norm() < 0.01, "{mean} vs {expected}");
    // full throttle lifts it off
    s.set_pwm([c.pwm.max_us; 4], true);
    for _ in 0..300 {
        s.step_to_next_imu();
    }
    assert!(!s.truth().on_ground && s.truth().position_ned_m.z < -0.5);
    // disarmed it falls back and stops at z = 0
    s.set_pwm([c.pwm.max_us; 4], false);
    for _ in 0..5000 {
        s.step_to_next_imu();
        assert!(s.truth().position_ned_m.z <= 0.0);
    }
    assert!(s.truth().on_ground);
    assert!(s.truth().motor_rad_s.iter().all(|w| *w < 1e-3));
}

#[test]
fn magnetometer_runs_at_its_own_rate() {
    let c = Config::default_config();
    let mut s = Simulator::new(&c).unwrap();
    let every = (c.sim.imu.rate_hz / c.sim.mag.rate_hz) as usize;
    let fresh: Vec<bool> = (0..100).map(|_| s.step_to_next_imu().mag_fresh).collect();
    for (k, f) in fresh.iter().enumerate() {
        assert_eq!(*f, k % every == 0, "sample {k}");
    }
    let r = s.step_to_next_imu();
    assert!(r.gyro_fresh && r.accel_fresh);
    assert_eq!(r.time_us, 101 * 1000);
}

#[test]
fn sensor_faults_do_what_they_say() {
    let mut s = sim();
    for _ in 0..100 {
        s.step_to_next_imu();
    }
    let t0 = s.time_s();
    // gyro dropout for 50 ms
    s.inject_now(
        FaultKind::Dropout {
            sensor: SensorKind::Gyro,
        },
        0.05,
    )
    .unwrap();
    let before = s.step_to_next_imu();
    assert!(!before.gyro_fresh && before.accel_fresh);
    for _ in 0..48 {
        let r = s.step_to_next_imu();
        assert!(!r.gyro_fresh);
        assert_eq!(r.gyro_rad_s, before.gyro_rad_s);
    }
    assert!(s.step_to_next_imu().gyro_fresh);
    // frozen accel: the same value, marked fresh
    s.inject_now(
        FaultKind::Frozen {
            sensor: SensorKind::Accel,
        },
        f64::INFINITY,
    )
    .unwrap();
    let f0 = s.step_to_next_imu();
    for _ in 0..20 {
        let r = s.step_to_next_imu();
        assert!(r.accel_fresh);
        assert_eq!(r.accel_m_s2, f0.accel_m_s2);
    }
    s.clear_faults();
    let r = s.step_to_next_imu();
    assert_ne!(r.accel_m_s2, f0.accel_m_s2);
    // NaN mag
    s.inject_now(
        FaultKind::Nan {
            sensor: SensorKind::Mag,
        },
        0.1,
    )
    .unwrap();
    let mut saw = false;
    for _ in 0..20 {
        let r = s.step_to_next_imu();
        if r.mag_fresh {
            assert!(r.mag_gauss.iter().all(|m| m.is_nan()));
            saw = true;
        }
        assert!(r.gyro_rad_s.iter().all(|g| g.is_finite()));
    }
    assert!(saw);
    s.clear_faults();
    // spikes: about `probability` of the samples carry one
    s.inject_now(
        FaultKind::Spikes {
            sensor: SensorKind::Gyro,
            magnitude: 10.0,
            probability: 0.1,
        },
        f64::INFINITY,
    )
    .unwrap();
    let spiky = (0..2000)
        .filter(|_| {
            s.step_to_next_imu()
                .gyro_rad_s
                .iter()
                .any(|g| g.abs() > 5.0)
        })
        .count();
    assert!((150..250).contains(&spiky), "{spiky}");
    s.clear_faults();
    // gyro bias jump shows in the mean (after the filter settles)
    let mean = |s: &mut Simulator| {
        for _ in 0..100 {
            s.step_to_next_imu();
        }
        (0..1000).fold(Vec3::zeros(), |m, _| {
            m + Vec3::from(s.step_to_next_imu().gyro_rad_s) / 1000.0
        })
    };
    let m0 = mean(&mut s);
    s.inject_now(
        FaultKind::GyroBiasJump {
            delta_rad_s: [0.05, 0.0, -0.02],
        },
        f64::INFINITY,
    )
    .unwrap();
    let m1 = mean(&mut s);
    assert!(
        (m1 - m0 - Vec3::new(0.05, 0.0, -0.02)).norm() < 2e-3,
        "{}",
        m1 - m0
    );
    assert!(
        (s.truth().gyro_bias_rad_s - s.imu.gyro_bias() - Vec3::new(0.05, 0.0, -0.02)).norm()
            < 1e-15
    );
    // magnetic disturbance adds its field
    let mag_mean = |s: &mut Simulator| {
        let mut m = Vec3::zeros();
        let mut n = 0.0;
        for _ in 0..1000 {
            let r = s.step_to_next_imu();
            if r.mag_fresh {
                m += Vec3::from(r.mag_gauss);
                n += 1.0;
            }
        }
        m / n
    };
    let b0 = mag_mean(&mut s);
    s.inject_now(
        FaultKind::MagDisturbance {
            field_gauss: [0.2, 0.0, 0.0],
        },
        f64::INFINITY,
    )
    .unwrap();
    let b1 = mag_mean(&mut s);
    assert!(
        (b1 - b0 - Vec3::new(0.2, 0.0, 0.0)).norm() < 3e-3,
        "{}",
        b1 - b0
    );
    assert!(s.time_s() > t0);
    // a bad fault is refused with its key
    let err = s
        .inject_now(
            FaultKind::MotorFailure {
                motor: 5,
                fraction: 0.5,
            },
            1.0,
        )
        .unwrap_err()
        .to_string();
    assert!(err.contains("motor"), "{err}");
}

#[test]
fn motor_failure_limits_the_motor() {
    let c = Config::default_config();
    let mut s = Simulator::new(&c).unwrap();
    let hover = s.vehicle().hover_speed_rad_s();
    s.set_state(PlantState::in_air(20.0, hover));
    s.inject_now(
        FaultKind::MotorFailure {
            motor: 2,
            fraction: 0.5,
        },
        f64::INFINITY,
    )
    .unwrap();
    for _ in 0..300 {
        s.set_motor_speeds_rad_s([hover; 4]);
        s.step_to_next_imu();
    }
    let m = s.truth().motor_rad_s;
    assert!((m[1] - 0.5 * hover).abs() < 0.01 * hover, "{m:?}");
    assert!((m[0] - hover).abs() < 1e-6);
    // motor 2 (rear-left) slow: rolls left (negative), pitches nose-up (+)
    // per (3.4)/(3.5), and yaws negative per (3.6)
    let w = s.truth().omega_rad_s;
    assert!(w.x < -0.1 && w.y > 0.1 && w.z < 0.0, "{w}");
}

#[test]
fn same_seed_same_run_other_seed_other_run() {
    let run = |seed: u64| {
        let mut c = Config::default_config();
        c.sim.seed = seed;
        c.sim.aero.gust_sigma_m_s = 1.0;
        c.sim.faults.push(Fault {
            start_s: 0.5,
            duration_s: 0.5,
            effect: FaultKind::Spikes {
                sensor: SensorKind::Accel,
                magnitude: 20.0,
                probability: 0.05,
            },
        });
        let mut s = Simulator::new(&c).unwrap();
        let hover = s.vehicle().hover_speed_rad_s();
        let mut out = Vec::new();
        for k in 0..3000 {
            let p = s
                .esc()
                .pulse_us(hover * (1.05 + 0.02 * ((k / 100) % 3) as f64));
            s.set_pwm([p, p + 3, p, p - 2], k > 200);
            out.push((
                s.step_to_next_imu(),
                s.truth().position_ned_m,
                s.rc_channels(),
            ));
        }
        out
    };
    let (a, b, c) = (run(7), run(7), run(8));
    assert!(a == b, "same seed, different runs");
    assert!(a != c);
    // the flight part really ran (off the ground)
    assert!(a.last().unwrap().1.z < -0.1);
}

#[test]
fn bad_configuration_names_its_key() {
    let mut c = Config::default_config();
    c.sim.motor.time_constant_s = -1.0;
    c.sim.script.keyframes[5].roll_us = 2500;
    let err = Simulator::new(&c).unwrap_err().to_string();
    assert!(err.contains("sim.motor.time_constant_s"), "{err}");
    assert!(err.contains("sim.script.keyframes[5].roll_us"), "{err}");
}

/// A test-only flight controller with perfect knowledge of the attitude:
/// (5.1)–(5.4) from the sticks, a PD on the quaternion error like (6.10),
/// the inverse of (3.4)–(3.7) and (5.5).
struct IdealAttitudeHold {
    yaw_d: f64,
}

impl IdealAttitudeHold {
    fn pwm(&mut self, c: &Config, s: &Simulator, dt: f64) -> ([u16; 4], bool) {
        let ch = s.rc_channels();
        let rc = &c.rc;
        let get = |x: &flight_core::config::RcChannel| ch[usize::from(x.channel) - 1] as f64;
        let armed = ch[usize::from(rc.arm_channel) - 1] > 1500;
        let v = s.vehicle();
        let p_thr =
            (get(&rc.throttle) - c.pwm.min_us as f64) / (c.pwm.max_us - c.pwm.min_us) as f64;
        let thrust = 4.0 * v.b * (p_thr * v.motor_max_rad_s).powi(2);
        let roll = ((get(&rc.roll) - rc.roll.trim_us as f64) * rc.angle_deg_per_us).to_radians();
        let pitch = ((get(&rc.pitch) - rc.pitch.trim_us as f64) * rc.angle_deg_per_us).to_radians();
        let dy = get(&rc.yaw) - rc.yaw.trim_us as f64;
        if armed && dy.abs() > rc.deadband_us as f64 {
            let span = if dy > 0.0 {
                (rc.yaw.max_us - rc.yaw.trim_us) as f64
            } else {
                (rc.yaw.trim_us - rc.yaw.min_us) as f64
            };
            self.yaw_d += (rc.yaw_rate_max_deg_s * dy / span).to_radians() * dt;
        }
        let t = s.truth();
        let qd = Quat::from_euler(roll, pitch, self.yaw_d);
        let qe = qd.inverse().mul(&t.attitude).positive();
        let tau = -qe.q * 4.5 - t.omega_rad_s * 0.375;
        let l = v.d * v.b / core::f64::consts::SQRT_2;
        let (a, b, k) = (thrust / (4.0 * v.b), 1.0 / (4.0 * l), 1.0 / (4.0 * v.kappa));
        let sq = [
            a - b * tau.x + b * tau.y + k * tau.z,
            a + b * tau.x - b * tau.y + k * tau.z,
            a + b * tau.x + b * tau.y - k * tau.z,
            a - b * tau.x - b * tau.y - k * tau.z,
        ];
        (sq.map(|x| s.esc().pulse_us(x.max(0.0).sqrt())), armed)
    }
}

#[test]
fn default_script_with_an_ideal_attitude_hold_the_pilot_holds_height() {
    let c = Config::default_config();
    let mut s = Simulator::new(&c).unwrap();
    let dt = 1.0 / s.imu_rate_hz();
    let mut ctl = IdealAttitudeHold { yaw_d: 0.0 };
    let phases = s.script().phases().to_vec();
    let end = s.script().end_s();
    let mut worst_hover: f64 = 0.0;
    let mut worst_any_airborne: f64 = 0.0;
    let mut max_height: f64 = 0.0;
    let mut step_reached = Vec::new();
    let mut yaw_at_end_of_turn = Vec::new();
    let mut phase = 0;
    let mut max_roll_during_roll_step: f64 = 0.0;
    while s.time_s() < end {
        let (pwm, armed) = ctl.pwm(&c, &s, dt);
        s.set_pwm(pwm, armed);
        s.step_to_next_imu();
        let t = s.time_s();
        let tr = *s.truth();
        let h = -tr.position_ned_m.z;
        max_height = max_height.max(h);
        let p = &phases[phase];
        match p.kind {
            PhaseKind::Hover { altitude_m } if t > p.start_s + 1.0 => {
                worst_hover = worst_hover.max((h - altitude_m).abs())
            }
            PhaseKind::Step { .. } | PhaseKind::YawTurn { .. } | PhaseKind::Hover { .. } => {
                worst_any_airborne = worst_any_airborne.max((h - 1.5).abs())
            }
            _ => {}
        }
        if let PhaseKind::Step {
            axis: Axis::Roll, ..
        } = p.kind
        {
            max_roll_during_roll_step = max_roll_during_roll_step.max(tr.euler_rad[0].to_degrees());
        }
        if t + 0.5 * dt >= p.end_s {
            match p.kind {
                PhaseKind::Step { axis, target_deg } => {
                    let i = if axis == Axis::Roll { 0 } else { 1 };
                    step_reached.push((tr.euler_rad[i].to_degrees(), target_deg));
                }
                PhaseKind::YawTurn { .. } => yaw_at_end_of_turn.push((
                    wrap_pi(tr.euler_rad[2]).to_degrees(),
                    ctl.yaw_d.to_degrees(),
                )),
                _ => {}
            }
            phase = (phase + 1).min(phases.len() - 1);
        }
        // never below the ground, never absurdly high
        assert!((0.0..5.0).contains(&h), "height {h} at {t}");
    }
    assert!(worst_hover < 0.15, "hover height error {worst_hover} m");
    assert!(
        worst_any_airborne < 0.6,
        "height error in steps {worst_any_airborne} m"
    );
    assert!(max_height > 1.3);
    // two doublets: +20° then −20°, roll and pitch
    assert_eq!(step_reached.len(), 4);
    for (got, want) in &step_reached {
        assert!((got - want).abs() < 1.0, "step reached {got}° of {want}°");
    }
    assert!(max_roll_during_roll_step < 25.0);
    assert_eq!(yaw_at_end_of_turn.len(), 2);
    // the yaw reference of (5.4) turned by the phases' turn_deg (45° and
    // back); a PD lags a ramp by 2 Γ ω / α ≈ 2.5° at 15 °/s
    let turns: Vec<f64> = phases
        .iter()
        .filter_map(|p| match p.kind {
            PhaseKind::YawTurn { turn_deg, .. } => Some(turn_deg),
            _ => None,
        })
        .collect();
    let (yaw0, ref0) = yaw_at_end_of_turn[0];
    let (yaw1, ref1) = yaw_at_end_of_turn[1];
    assert!((ref0 - turns[0]).abs() < 0.1 && (ref1 - turns[0] - turns[1]).abs() < 0.1);
    assert!(
        (yaw0 - ref0).abs() < 3.5 && (yaw1 - ref1).abs() < 3.5,
        "{yaw_at_end_of_turn:?}"
    );
    let tr = s.truth();
    assert!(tr.on_ground, "landed");
    assert!(tr.motor_rad_s.iter().all(|w| *w < 1e-3));
}

/// Cost of one IMU period (physics + sensors + pilot) in the default
/// configuration, flying the default script with the ideal attitude hold.
/// `cargo test --release -p services --lib sim::tests::step_cost -- --ignored --nocapture`
#[test]
#[ignore = "timing: run in release with --nocapture"]
fn step_cost() {
    let c = Config::default_config();
    let mut s = Simulator::new(&c).unwrap();
    let hover = s.vehicle().hover_speed_rad_s();
    s.set_state(PlantState::in_air(10.0, hover));
    let n = 200_000u32;
    let pwm = s.esc().pulse_us(hover);
    let t0 = std::time::Instant::now();
    let mut acc = 0.0;
    for k in 0..n {
        s.set_pwm([pwm, pwm + (k % 3) as u16, pwm, pwm], true);
        let r = s.step_to_next_imu();
        acc += r.gyro_rad_s[0] + s.rc_channels()[2] as f64;
    }
    let step_ns = t0.elapsed().as_nanos() as f64 / n as f64;
    // the closed loop including the test controller, for comparison
    let mut s = Simulator::new(&c).unwrap();
    let mut ctl = IdealAttitudeHold { yaw_d: 0.0 };
    let dt = 1.0 / s.imu_rate_hz();
    let t0 = std::time::Instant::now();
    let m = 50_000u32;
    for _ in 0..m {
        let (pwm, armed) = ctl.pwm(&c, &s, dt);
        s.set_pwm(pwm, armed);
        acc += s.step_to_next_imu().accel_m_s2[2];
    }
    let loop_ns = t0.elapsed().as_nanos() as f64 / m as f64;
    eprintln!(
        "sim step (physics {} substeps + sensors + pilot + rc_channels): {step_ns:.0} ns; \
         with the test controller: {loop_ns:.0} ns; {:.0}× real time at 1 kHz ({acc:.1})",
        c.sim.physics_substeps,
        1e6 / step_ns
    );
}

#[test]
fn turntable_turns_the_grounded_vehicle_through_every_field_direction() {
    let mut c = Config::default_config();
    c.sim.mag.rate_hz = 500.0;
    let mut s = Simulator::new(&c).unwrap();
    s.step_to_next_imu();
    s.start_turntable(4.7, 11.3, 3.0).unwrap();
    let m_i = Vec3::from(c.sim.mag.field_ned_gauss);
    let mut prev = s.truth().attitude;
    let mut octants = [0u32; 8];
    let mut extent = [(0.0f64, 0.0f64); 3];
    let dt = 1.0 / s.imu_rate_hz();
    for _ in 0..2900 {
        let r = s.step_to_next_imu();
        let t = *s.truth();
        assert!(t.on_ground && t.position_ned_m == Vec3::zeros());
        // ω_B is the rate of the attitude: Q(k) ≈ Q(k−1) ⊙ exp(ω dt / 2)
        let predicted = prev.integrate_body_rate(&t.omega_rad_s, dt);
        assert!(
            predicted.mul(&t.attitude.inverse()).angle() < 1e-3,
            "{:?}",
            t.omega_rad_s
        );
        prev = t.attitude;
        // the accelerometer sees gravity in the turned body frame (behind by
        // the 30 Hz filter's delay: ≈ 0.1 rad at the roll rate)
        let g_b = t.attitude.rotate_inverse(&Vec3::new(0.0, 0.0, -9.81));
        assert!(
            (Vec3::from(r.accel_m_s2) - g_b).norm() < 1.5,
            "{:?} vs {g_b:?}",
            r.accel_m_s2
        );
        let b = t.mag_body_gauss / m_i.norm();
        octants
            [(b.x > 0.0) as usize | ((b.y > 0.0) as usize) << 1 | ((b.z > 0.0) as usize) << 2] += 1;
        for (i, e) in extent.iter_mut().enumerate() {
            *e = (e.0.min(b[i]), e.1.max(b[i]));
        }
    }
    assert!(
        octants.iter().all(|&n| n > 80),
        "every octant of directions is visited: {octants:?}"
    );
    // every body axis sees the field (nearly) head-on, both ways
    assert!(
        extent.iter().all(|&(lo, hi)| lo < -0.9 && hi > 0.9),
        "{extent:?}"
    );
    // after the duration it is set down level and at rest
    for _ in 0..200 {
        s.step_to_next_imu();
    }
    assert!(s.turntable().is_none());
    let e = s.truth().euler_rad;
    assert!(e[0].abs() < 1e-9 && e[1].abs() < 1e-9 && s.truth().omega_rad_s == Vec3::zeros());
    // refused while the motors turn
    s.set_pwm([1500; 4], true);
    for _ in 0..100 {
        s.step_to_next_imu();
    }
    assert!(s.start_turntable(1.0, 1.0, 1.0).is_err());
}

#[test]
fn the_script_restarts_and_skips_ahead_on_the_pilots_command() {
    let mut s = sim();
    for _ in 0..500 {
        s.step_to_next_imu();
    }
    let t = s.time_s();
    // skipped to its time 12 s: the sticks are the script's at 12 s
    s.skip_script_to(12.0);
    assert!((s.script_start_s() - (t - 12.0)).abs() < 1e-9);
    assert_eq!(s.sticks().armed, s.script().sticks_at(12.0).armed);
    assert!(s.sticks().armed, "the default script is armed at 12 s");
    // started over: its time 0 again, disarmed
    s.restart_script();
    assert!((s.script_start_s() - t).abs() < 1e-9);
    assert!(!s.sticks().armed);
}
