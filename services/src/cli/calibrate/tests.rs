//! The tests of `calibrate`.

use super::*;

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("quad-calibrate-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn rest_calibrations_recover_the_bias_and_refuse_motion_or_tilt() {
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let mut rng = rand::rngs::StdRng::seed_from_u64(3);
    let n = Normal::new(0.0, 0.006).unwrap();
    let b = Vec3::new(0.003, -0.002, 0.001);
    let still: Vec<Vec3> = (0..6000)
        .map(|_| b + Vec3::new(n.sample(&mut rng), n.sample(&mut rng), n.sample(&mut rng)))
        .collect();
    let (est, std) = gyro_bias(&still).unwrap();
    assert!(
        (est - b).norm() < 3e-4 && std.max() < 0.007,
        "{est:?} {std:?}"
    );
    // white noise: the batch estimate is σ/√N
    let se = batch_standard_error(&still);
    let expect = 0.006 / 6000f64.sqrt();
    assert!(
        se.iter().all(|x| (0.5 * expect..2.0 * expect).contains(x)),
        "{se:?} vs {expect}"
    );
    let moving: Vec<Vec3> = (0..6000)
        .map(|k| Vec3::new((k as f64 * 0.01).sin() * 0.5, 0.0, 0.0))
        .collect();
    assert!(gyro_bias(&moving).unwrap_err().contains("moved"));
    assert!(gyro_bias(&still[..10]).unwrap_err().contains("samples"));

    let ba = Vec3::new(0.05, -0.04, 0.08);
    let level: Vec<Vec3> = (0..6000).map(|_| Vec3::new(0.0, 0.0, -9.81) + ba).collect();
    let (est, _) = accel_bias(&level, 9.81).unwrap();
    assert!((est - ba).norm() < 1e-9, "{est:?}");
    let tilted: Vec<Vec3> = (0..6000)
        .map(|_| Vec3::new(9.81 * 0.2_f64.sin(), 0.0, -9.81 * 0.2_f64.cos()))
        .collect();
    assert!(accel_bias(&tilted, 9.81).unwrap_err().contains("not level"));
}

#[test]
fn magnetometer_samples_must_surround_the_field() {
    use flight_core::math::Quat;
    let m_i = Vec3::new(0.158177, -0.010346, 0.537342);
    let sphere: Vec<Vec3> = (0..1500)
        .map(|k| {
            let f = k as f64;
            Quat::from_euler(f * 0.37, (f * 0.011).sin() * 1.4, f * 0.053).rotate_inverse(&m_i)
        })
        .collect();
    assert!(mag_coverage(&sphere).is_ok());
    // yawed only: the vertical component never changes
    let yaw_only: Vec<Vec3> = (0..1500)
        .map(|k| Quat::from_euler(0.0, 0.0, k as f64 * 0.01).rotate_inverse(&m_i))
        .collect();
    assert!(mag_coverage(&yaw_only)
        .unwrap_err()
        .contains("rotate the vehicle"));
    let rest = vec![m_i; 1500];
    assert!(mag_coverage(&rest).is_err());
}

#[test]
fn stick_ranges_follow_table_5_1_and_refuse_a_stick_not_moved() {
    // a sweep to both extremes, then rest at the trim
    let sweep = |min: u16, trim: u16, max: u16| -> Vec<(f64, u16)> {
        let mut v = vec![];
        for k in 0..400 {
            let t = k as f64 * 0.02;
            let x = if t < 2.0 {
                min
            } else if t < 4.0 {
                max
            } else {
                trim
            };
            v.push((t, x));
        }
        v
    };
    let r = stick_range("pitch", 1, &sweep(955, 1500, 2045), false).unwrap();
    assert_eq!((r.min_us, r.trim_us, r.max_us), (955, 1500, 2045));
    let t = stick_range("throttle", 3, &sweep(971, 971, 2062), true).unwrap();
    assert_eq!((t.min_us, t.trim_us, t.max_us), (971, 971, 2062));
    let e = stick_range("yaw", 4, &sweep(1400, 1500, 1600), false).unwrap_err();
    assert!(e.contains("moved only 200"), "{e}");
    let e = stick_range("throttle", 3, &sweep(971, 1500, 2062), true).unwrap_err();
    assert!(e.contains("low at the end"), "{e}");
    let e = stick_range("roll", 2, &[], false).unwrap_err();
    assert!(e.contains("not received"), "{e}");
}

#[test]
fn results_are_written_into_an_overlay_keeping_its_comments() {
    let d = dir("write");
    let cfg = d.join("vehicle.toml");
    std::fs::write(
        &cfg,
        "# my vehicle\nbase = \"default\"\n\n[calibration]\n# measured on the bench\ngyro_bias_rad_s = [0.0, 0.0, 0.0] # placeholder\n\n[rc]\nroll = { channel = 2, min_us = 1000, trim_us = 1500, max_us = 2000, reversed = false }\n",
    )
    .unwrap();
    let (target, _) = output_target(None, Some(&cfg)).unwrap();
    assert_eq!(target, cfg, "an overlay is edited in place");
    write_edits(
        &target,
        "",
        &[
            (
                vec!["calibration", "gyro_bias_rad_s"],
                array3(&Vec3::new(0.003, -0.002, 0.001), 6),
            ),
            (vec!["rc", "roll", "min_us"], int(968)),
            (vec!["rc", "pitch", "max_us"], int(2045)),
            (vec!["pwm", "min_us"], int(971)),
        ],
    )
    .unwrap();
    let text = std::fs::read_to_string(&cfg).unwrap();
    for kept in [
        "# my vehicle",
        "# measured on the bench",
        "# placeholder",
        "channel = 2",
    ] {
        assert!(text.contains(kept), "{kept:?} lost:\n{text}");
    }
    let c = Config::load(&cfg).unwrap();
    assert_eq!(c.calibration.gyro_bias_rad_s, [0.003, -0.002, 0.001]);
    assert_eq!(
        (c.rc.roll.min_us, c.rc.roll.max_us, c.rc.pitch.max_us),
        (968, 2000, 2045)
    );
    assert_eq!(c.pwm.min_us, 971);
    assert!(bak_path(&cfg).exists());

    // a result that does not load leaves the file as it was
    let before = std::fs::read_to_string(&cfg).unwrap();
    let e = write_edits(&cfg, "", &[(vec!["pwm", "min_us"], int(5000))]).unwrap_err();
    assert!(e.to_string().contains("does not load"), "{e}");
    assert_eq!(std::fs::read_to_string(&cfg).unwrap(), before);

    // a complete file (no base) gets an overlay next to it
    let full = d.join("full.toml");
    std::fs::write(&full, flight_settings::config::DEFAULT_TOML).unwrap();
    let (t, base) = output_target(None, Some(&full)).unwrap();
    assert_eq!(
        (t.clone(), base.as_str()),
        (d.join("calibration.toml"), "full.toml")
    );
    write_edits(
        &t,
        &base,
        &[(
            vec!["calibration", "accel_bias_m_s2"],
            array3(&Vec3::new(0.05, -0.04, 0.08), 4),
        )],
    )
    .unwrap();
    assert_eq!(
        std::fs::read_to_string(&full).unwrap(),
        flight_settings::config::DEFAULT_TOML,
        "the base is untouched"
    );
    assert_eq!(
        Config::load(&t).unwrap().calibration.accel_bias_m_s2,
        [0.05, -0.04, 0.08]
    );
}
