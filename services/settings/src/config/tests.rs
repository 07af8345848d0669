use super::*;

#[test]
fn shipped_default_loads_and_thesis_toml_has_the_thesis_values() {
    // default.toml flies the extended observer and α = 5.5 (README);
    // everything else there, and all of thesis.toml, is the thesis's
    let d = Config::default_config();
    assert_eq!(d.controller.pd.alpha, 5.5);
    assert!(d.observer.drag_per_s > 0.0);
    let c = Config::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/thesis.toml"))
        .unwrap();
    assert_eq!(c.observer.drag_per_s, 0.0);
    assert!(!c.observer.prefilter_in_gyro_frame && !c.observer.mag_yaw_only);
    assert_eq!(c.observer.output_lead_s, 0.0);
    assert_eq!(
        (d.vehicle.mass_kg, d.sim.aero.rotor_drag_per_s),
        (1.3913, 0.3)
    );
    assert_eq!(c.vehicle.mass_kg, 1.3913);
    assert_eq!(c.vehicle.inertia_kg_m2, [0.0114, 0.0129, 0.0178]);
    assert_eq!(c.vehicle.thrust_coeff, 1.0757e-5);
    assert_eq!(c.vehicle.torque_coeff, 1.6646e-7);
    assert_eq!(c.vehicle.arm_length_m, 0.200);
    assert_eq!(
        [
            c.observer.k1,
            c.observer.k2,
            c.observer.k3,
            c.observer.k4,
            c.observer.kb,
            c.observer.delta
        ],
        [0.8, 0.3, 0.025, 0.01, 30.0, 0.1]
    );
    assert_eq!(c.observer.mag_ref, [0.158177, -0.010346, 0.537342]);
    assert_eq!(
        (c.observer.accel_cutoff_hz, c.observer.mag_cutoff_hz),
        (40.0, 10.0)
    );
    assert_eq!(
        (c.controller.pd.alpha, c.controller.pd.gamma1),
        (4.5, [0.375; 3])
    );
    assert_eq!((c.controller.pid.k1, c.controller.pid.k2), (0.6, 1.5));
    let n = &c.controller.nested;
    assert_eq!((n.k, n.gamma, n.kp, n.kd), (18.0, 2.5, 0.2, 0.001));
    let r = &c.rc;
    assert_eq!(
        (r.pitch.min_us, r.pitch.trim_us, r.pitch.max_us),
        (955, 1500, 2045)
    );
    assert_eq!(
        (r.roll.min_us, r.roll.trim_us, r.roll.max_us),
        (968, 1513, 2062)
    );
    assert_eq!(
        (r.throttle.min_us, r.throttle.trim_us, r.throttle.max_us),
        (971, 971, 2062)
    );
    assert_eq!(
        (r.yaw.min_us, r.yaw.trim_us, r.yaw.max_us),
        (968, 1516, 2062)
    );
    assert_eq!(c.calibration.mag_scale, [0.7215, 0.6998, 0.8479]);
    assert_eq!(
        c.calibration.mag_misalignment_rad,
        [-0.0438, -0.0106, 0.0065]
    );
    assert_eq!(c.calibration.mag_offset, [-0.0033, -0.0350, 0.0393]);
}

#[test]
fn unknown_key_is_named() {
    let text = DEFAULT_TOML.replace("[observer]\n", "[observer]\nk9 = 1.0\n");
    let err = Config::from_toml_str(&text, "t.toml")
        .unwrap_err()
        .to_string();
    assert!(err.contains("observer") && err.contains("k9"), "{err}");
}

#[test]
fn missing_key_is_named() {
    let text: String = DEFAULT_TOML
        .lines()
        .filter(|l| !l.starts_with("kb "))
        .collect::<Vec<_>>()
        .join("\n");
    let err = Config::from_toml_str(&text, "t.toml")
        .unwrap_err()
        .to_string();
    assert!(err.contains("observer") && err.contains("kb"), "{err}");
}

#[test]
fn out_of_range_value_is_named() {
    let err = Config::from_toml_str("base = \"default\"\n[observer]\nk3 = 0.001\n", "t.toml")
        .unwrap_err()
        .to_string();
    assert!(err.contains("observer.k3"), "{err}");
    let err = Config::from_toml_str(
        "base = \"default\"\n[controller.pd]\nalpha = -1.0\n",
        "t.toml",
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("controller.pd.alpha"), "{err}");
}

#[test]
fn velocity_aiding_without_the_autopilot_velocity_stream_is_refused() {
    let err = Config::from_toml_str(
        "base = \"default\"\n[observer]\nvelocity_observer_rad_s = 2.0\n",
        "t.toml",
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("link.velocity_stream_hz"), "{err}");
    Config::from_toml_str(
        "base = \"default\"\n[observer]\nvelocity_observer_rad_s = 2.0\n[link]\nvelocity_stream_hz = 30.0\n",
        "t.toml",
    )
    .unwrap();
}

#[test]
fn a_wait_strategy_that_would_starve_a_stage_is_refused() {
    let with = |sets: &[&str]| {
        Config::default_config()
            .with_overrides(&sets.iter().map(|s| s.to_string()).collect::<Vec<_>>())
    };
    // The four stages at one priority on core 1.
    let equal = [
        "pipeline.wait=\"spin_then_block\"",
        "processes.ingest.priority=80",
        "processes.estimator.priority=80",
        "processes.controller.priority=80",
        "processes.actuator.priority=80",
    ];
    let err = with(&equal).unwrap_err().to_string();
    assert!(
        err.contains("pipeline.wait")
            && err.contains("processes.estimator.priority below processes.ingest.priority"),
        "{err}"
    );
    let chain = [
        "pipeline.wait=\"spin_then_block\"",
        "processes.ingest.priority=84",
        "processes.estimator.priority=83",
        "processes.controller.priority=82",
        "processes.actuator.priority=81",
    ];
    assert_eq!(
        with(&chain).unwrap().pipeline.wait,
        WaitConfig::SpinThenBlock
    );
    // The default placement falls along the chain already.
    assert_eq!(
        with(&["pipeline.wait=\"spin_then_block\""])
            .unwrap()
            .pipeline
            .wait,
        WaitConfig::SpinThenBlock
    );
    let err = with(&["pipeline.wait=\"spin\""]).unwrap_err().to_string();
    assert!(err.contains("a core per stage"), "{err}");
    let own_cores = [
        "pipeline.wait=\"spin\"",
        "processes.ingest.core=0",
        "processes.estimator.core=1",
        "processes.controller.core=2",
        "processes.actuator.core=3",
    ];
    assert_eq!(with(&own_cores).unwrap().pipeline.wait, WaitConfig::Spin);
    let err = with(&["pipeline.spin_window_us=600"])
        .unwrap_err()
        .to_string();
    assert!(err.contains("pipeline.spin_window_us"), "{err}");
    let err = with(&["pipeline.cpu_wakeup_latency_us=-2"])
        .unwrap_err()
        .to_string();
    assert!(err.contains("pipeline.cpu_wakeup_latency_us"), "{err}");
    assert_eq!(
        with(&["pipeline.cpu_wakeup_latency_us=0"])
            .unwrap()
            .pipeline
            .cpu_wakeup_latency_us,
        0
    );
}

#[test]
fn the_sim_section_is_checked_by_validate_sim_and_the_simulator() {
    // The loader leaves `[sim]` to the simulator (a real vehicle's file
    // never fails on it); `validate_sim` and the simulator name the key.
    let c =
        Config::from_toml_str("base = \"default\"\n[sim.imu]\nrate_hz = 20.0\n", "t.toml").unwrap();
    let err = c.validate_sim().join("\n");
    assert!(err.contains("sim.imu.rate_hz"), "{err}");
    assert!(flight_sim::Simulator::new(&c).is_err());
    let c = Config::from_toml_str(
        "base = \"default\"\n[sim]\nfaults = [{ start_s = 1.0, duration_s = 0.0, effect = { kind = \"nan\", sensor = \"gyro\" } }]\n",
        "t.toml",
    )
    .unwrap();
    let err = c.validate_sim().join("\n");
    assert!(err.contains("sim.faults[0].duration_s"), "{err}");
}

#[test]
fn every_file_in_config_loads() {
    fn toml_files(dir: &Path, out: &mut Vec<PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap().flatten() {
            let p = e.path();
            if p.is_dir() {
                toml_files(&p, out);
            } else if p.extension().is_some_and(|x| x == "toml") {
                out.push(p);
            }
        }
    }
    let mut files = vec![];
    toml_files(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config"),
        &mut files,
    );
    assert!(
        files.iter().any(|f| f.ends_with("companion.toml")),
        "{files:?}"
    );
    for f in &files {
        if let Err(e) = Config::load(f) {
            panic!("{}: {e}", f.display());
        }
    }
}

#[test]
fn wrong_type_is_named() {
    let err = Config::from_toml_str(
        "base = \"default\"\n[vehicle]\nmass_kg = \"heavy\"\n",
        "t.toml",
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("vehicle.mass_kg"), "{err}");
}

#[test]
fn overlay_replaces_only_given_keys() {
    let c = Config::from_toml_str(
        "base = \"default\"\n[controller]\nkind = \"nested\"\n",
        "t.toml",
    )
    .unwrap();
    assert_eq!(c.controller.kind, ControllerKind::Nested);
    assert_eq!(
        c.controller.pd.alpha,
        Config::default_config().controller.pd.alpha
    );
}

#[test]
fn overrides_by_dotted_key() {
    let c = Config::default_config()
        .with_overrides(&["controller.kind=\"pid\"".into(), "observer.k1=1.5".into()])
        .unwrap();
    assert_eq!(c.controller.kind, ControllerKind::Pid);
    assert_eq!(c.observer.k1, 1.5);
    let err = Config::default_config()
        .with_overrides(&["observer.nope=1".into()])
        .unwrap_err()
        .to_string();
    assert!(err.contains("observer.nope"), "{err}");
}
