//! The range and consistency checks of every section but `[sim]` (the
//! simulator checks its own): one function per section, each naming the
//! key of every problem it finds.

use super::sections::{Config, PipelineConfig, ProcessesConfig, WaitConfig};

/// Every section's problems, in the order of the file.
pub(super) fn all(c: &Config) -> Vec<String> {
    let mut v = Checks::default();
    check_pipeline(c, &mut v);
    check_vehicle(c, &mut v);
    check_observer(c, &mut v);
    check_estimator(c, &mut v);
    check_calibration(c, &mut v);
    check_rc(c, &mut v);
    check_controller(c, &mut v);
    check_pwm(c, &mut v);
    check_actuator(c, &mut v);
    check_link(c, &mut v);
    check_autopilot(c, &mut v);
    check_processes(c, &mut v);
    check_telemetry(c, &mut v);
    check_logger(c, &mut v);
    v.problems
}

/// Collects range problems with their key.
#[derive(Default)]
pub(crate) struct Checks {
    pub problems: Vec<String>,
}

/// The checks of `[pipeline]`.
fn check_pipeline(c: &Config, v: &mut Checks) {
    if ipc_types::validate_instance(&c.pipeline.instance).is_err() {
        v.fail("pipeline.instance", "use 1–64 characters of [A-Za-z0-9_-]");
    }
    v.range("pipeline.imu_rate_hz", c.pipeline.imu_rate_hz, 50.0, 8000.0);
    let period_us = 1e6 / c.pipeline.imu_rate_hz;
    v.range(
        "pipeline.spin_window_us",
        c.pipeline.spin_window_us,
        1.0,
        0.25 * period_us,
    );
    v.range(
        "pipeline.cpu_wakeup_latency_us",
        c.pipeline.cpu_wakeup_latency_us as f64,
        -1.0,
        2_000_000.0,
    );
    for problem in wait_placement_problems(&c.pipeline, &c.processes) {
        v.fail("pipeline.wait", &problem);
    }
}

/// The checks of `[vehicle]`.
fn check_vehicle(c: &Config, v: &mut Checks) {
    let ve = &c.vehicle;
    v.range("vehicle.mass_kg", ve.mass_kg, 0.05, 100.0);
    v.range("vehicle.gravity_m_s2", ve.gravity_m_s2, 9.7, 9.9);
    for (i, x) in ve.inertia_kg_m2.iter().enumerate() {
        v.range(&format!("vehicle.inertia_kg_m2[{i}]"), *x, 1e-5, 10.0);
    }
    v.range("vehicle.thrust_coeff", ve.thrust_coeff, 1e-9, 1e-2);
    v.range("vehicle.torque_coeff", ve.torque_coeff, 1e-11, 1e-3);
    v.range("vehicle.arm_length_m", ve.arm_length_m, 0.02, 2.0);
    v.range("vehicle.motor_max_rad_s", ve.motor_max_rad_s, 50.0, 1e5);
    v.range(
        "vehicle.motor_idle_rad_s",
        ve.motor_idle_rad_s,
        0.0,
        ve.motor_max_rad_s * 0.5,
    );
    let hover = (ve.mass_kg * ve.gravity_m_s2 / (4.0 * ve.thrust_coeff)).sqrt();
    if hover >= 0.95 * ve.motor_max_rad_s {
        v.fail(
            "vehicle.motor_max_rad_s",
            &format!("hover needs {hover:.0} rad/s per motor: no margin left to control"),
        );
    }
}

/// The checks of `[observer]`.
fn check_observer(c: &Config, v: &mut Checks) {
    let o = &c.observer;
    for (k, x) in [
        ("k1", o.k1),
        ("k2", o.k2),
        ("k3", o.k3),
        ("k4", o.k4),
        ("kb", o.kb),
    ] {
        v.range(&format!("observer.{k}"), x, 0.0, 1000.0);
    }
    if o.k3 <= o.k4 {
        v.fail(
            "observer.k3",
            "must be greater than observer.k4 (Section 4.1)",
        );
    }
    v.range("observer.delta", o.delta, 1e-6, 10.0);
    let m = o.mag_ref;
    if !m.iter().all(|x| x.is_finite()) || (m[0] * m[0] + m[1] * m[1]).sqrt() < 1e-9 {
        v.fail("observer.mag_ref", "needs a finite, non-vertical field");
    }
    let b = o.initial_bias_rad_s;
    if !b.iter().all(|x| x.is_finite()) || b.iter().map(|x| x * x).sum::<f64>().sqrt() >= o.delta {
        v.fail(
            "observer.initial_bias_rad_s",
            "needs ‖b̂(0)‖ < Δ (Section 4.1)",
        );
    }
    let nyquist = 0.5 * c.pipeline.imu_rate_hz;
    v.range("observer.accel_cutoff_hz", o.accel_cutoff_hz, 0.01, nyquist);
    v.range("observer.mag_cutoff_hz", o.mag_cutoff_hz, 0.01, nyquist);
    v.range("observer.mag_max_age_s", o.mag_max_age_s, 0.0, 10.0);
    v.range(
        "observer.accel_reject_m_s2",
        o.accel_reject_m_s2,
        0.0,
        100.0,
    );
    v.range(
        "observer.bias_accel_reject_m_s2",
        o.bias_accel_reject_m_s2,
        0.0,
        100.0,
    );
    v.range("observer.mag_norm_reject", o.mag_norm_reject, 0.0, 10.0);
    v.range(
        "observer.mag_dip_reject_rad",
        o.mag_dip_reject_rad,
        0.0,
        2.0,
    );
    v.range("observer.rest_bias_gain", o.rest_bias_gain, 0.0, 100.0);
    v.range("observer.rest_gyro_rad_s", o.rest_gyro_rad_s, 0.0, 1.0);
    v.range("observer.rest_accel_m_s2", o.rest_accel_m_s2, 0.0, 10.0);
    v.range("observer.rest_time_s", o.rest_time_s, 0.0, 60.0);
    v.range("observer.drag_per_s", o.drag_per_s, 0.0, 10.0);
    v.range(
        "observer.drag_observer_rad_s",
        o.drag_observer_rad_s,
        0.0,
        50.0,
    );
    v.range("observer.mag_new_field_s", o.mag_new_field_s, 0.0, 600.0);
    v.range(
        "observer.mag_new_field_min_rate_rad_s",
        o.mag_new_field_min_rate_rad_s,
        0.0,
        10.0,
    );
    v.range("observer.mag_max_reject_s", o.mag_max_reject_s, 0.0, 3600.0);
    v.range("observer.output_lead_s", o.output_lead_s, 0.0, 0.05);
    if o.drag_per_s > 0.0 && o.drag_observer_rad_s <= 0.0 {
        v.fail(
            "observer.drag_observer_rad_s",
            "must be > 0 when observer.drag_per_s is on",
        );
    }
    v.range(
        "observer.velocity_observer_rad_s",
        o.velocity_observer_rad_s,
        0.0,
        50.0,
    );
    v.range(
        "observer.velocity_max_age_s",
        o.velocity_max_age_s,
        0.001,
        5.0,
    );
    v.range(
        "observer.velocity_max_jump_m_s",
        o.velocity_max_jump_m_s,
        0.01,
        100.0,
    );
    v.range(
        "observer.velocity_recover_s",
        o.velocity_recover_s,
        0.0,
        60.0,
    );
    if o.velocity_observer_rad_s > 0.0 && c.link.velocity_stream_hz <= 0.0 {
        v.fail(
            "observer.velocity_observer_rad_s",
            "velocity aiding needs the autopilot's velocity: set link.velocity_stream_hz (LOCAL_POSITION_NED, e.g. 30)",
        );
    }
}

/// The checks of `[estimator]`.
fn check_estimator(c: &Config, v: &mut Checks) {
    let e = &c.estimator;
    v.range("estimator.deadline_slack", e.deadline_slack, 0.05, 20.0);
    if e.max_missed_in_row == 0 {
        v.fail("estimator.max_missed_in_row", "must be at least 1");
    }
    v.range("estimator.rate_window_ms", e.rate_window_ms, 5.0, 1000.0);
    if e.rate_window_ms * 1e-3 * c.pipeline.imu_rate_hz < 5.0 {
        v.fail(
            "estimator.rate_window_ms",
            "must hold at least 5 IMU periods of pipeline.imu_rate_hz",
        );
    }
    v.range(
        "estimator.min_rate_fraction",
        e.min_rate_fraction,
        0.05,
        1.0,
    );
    v.range(
        "estimator.arm_rate_fraction",
        e.arm_rate_fraction,
        0.05,
        1.0,
    );
    if e.arm_rate_fraction < e.min_rate_fraction {
        v.fail(
            "estimator.arm_rate_fraction",
            "must not be below estimator.min_rate_fraction",
        );
    }
    v.range("estimator.rate_recover_s", e.rate_recover_s, 0.0, 60.0);
    v.range("estimator.max_dt_s", e.max_dt_s, 1e-4, 1.0);
    v.range("estimator.gyro_limit_rad_s", e.gyro_limit_rad_s, 1.0, 100.0);
    v.range(
        "estimator.accel_limit_m_s2",
        e.accel_limit_m_s2,
        10.0,
        2000.0,
    );
    v.range("estimator.mag_limit_gauss", e.mag_limit_gauss, 0.1, 100.0);
}

/// The checks of `[calibration]`.
fn check_calibration(c: &Config, v: &mut Checks) {
    let ca = &c.calibration;
    for (i, x) in ca.gyro_bias_rad_s.iter().enumerate() {
        v.range(&format!("calibration.gyro_bias_rad_s[{i}]"), *x, -0.5, 0.5);
    }
    for (i, x) in ca.accel_bias_m_s2.iter().enumerate() {
        v.range(&format!("calibration.accel_bias_m_s2[{i}]"), *x, -3.0, 3.0);
    }
    for (i, x) in ca.mag_scale.iter().enumerate() {
        v.range(&format!("calibration.mag_scale[{i}]"), *x, 0.05, 20.0);
    }
    for (i, x) in ca.mag_misalignment_rad.iter().enumerate() {
        v.range(
            &format!("calibration.mag_misalignment_rad[{i}]"),
            *x,
            -0.5,
            0.5,
        );
    }
    for (i, x) in ca.mag_offset.iter().enumerate() {
        v.range(&format!("calibration.mag_offset[{i}]"), *x, -10.0, 10.0);
    }
    let identity = ca.mag_scale == [1.0; 3]
        && ca.mag_misalignment_rad == [0.0; 3]
        && ca.mag_offset == [0.0; 3];
    if ca.mag_by_autopilot && !identity {
        v.problems.push(
            "calibration.mag_by_autopilot = true: the autopilot calibrates the magnetometer, so \
             mag_scale, mag_misalignment_rad and mag_offset must be the identity ([1, 1, 1], \
             [0, 0, 0], [0, 0, 0]): a second calibration would distort its field"
                .into(),
        );
    }
}

/// The checks of `[rc]`.
fn check_rc(c: &Config, v: &mut Checks) {
    let r = &c.rc;
    let mut channels = vec![];
    for (name, ch) in [
        ("roll", &r.roll),
        ("pitch", &r.pitch),
        ("throttle", &r.throttle),
        ("yaw", &r.yaw),
    ] {
        let key = format!("rc.{name}");
        if !(1..=18).contains(&ch.channel) {
            v.fail(&format!("{key}.channel"), "must be 1–18");
        }
        channels.push(ch.channel);
        if !(800..=2200).contains(&ch.min_us) || !(800..=2200).contains(&ch.max_us) {
            v.fail(&key, "min_us and max_us must be within 800–2200 µs");
        }
        if !(ch.min_us <= ch.trim_us && ch.trim_us <= ch.max_us && ch.min_us + 100 < ch.max_us) {
            v.fail(
                &key,
                "needs min_us ≤ trim_us ≤ max_us with at least 100 µs of travel",
            );
        }
    }
    for (key, ch) in [
        ("rc.arm_channel", r.arm_channel),
        ("rc.mode_channel", r.mode_channel),
    ] {
        if ch > 18 {
            v.fail(key, "must be 0 (none) or 1–18");
        }
        if ch != 0 {
            channels.push(ch);
        }
    }
    let mut sorted = channels.clone();
    sorted.sort_unstable();
    sorted.dedup();
    if sorted.len() != channels.len() {
        v.fail("rc", "two functions share one channel");
    }
    v.range("rc.angle_deg_per_us", r.angle_deg_per_us, 1e-3, 1.0);
    v.range("rc.yaw_rate_max_deg_s", r.yaw_rate_max_deg_s, 1.0, 720.0);
    if r.deadband_us > 100 {
        v.fail("rc.deadband_us", "must be at most 100 µs");
    }
    v.range("rc.gesture_hold_s", r.gesture_hold_s, 0.0, 10.0);
    if !(20..=10_000).contains(&r.timeout_ms) {
        v.fail("rc.timeout_ms", "must be 20–10000 ms");
    }
    v.range("rc.loss_ramp_s", r.loss_ramp_s, 0.0, 60.0);
}

/// The checks of `[controller]`.
fn check_controller(c: &Config, v: &mut Checks) {
    let co = &c.controller;
    v.range(
        "controller.airborne_thrust_ratio",
        co.airborne_thrust_ratio,
        0.0,
        1.5,
    );
    for (i, x) in co.torque_limit_nm.iter().enumerate() {
        v.range(&format!("controller.torque_limit_nm[{i}]"), *x, 1e-3, 100.0);
    }
    v.range("controller.pd.alpha", co.pd.alpha, 0.0, 1000.0);
    for (i, x) in co.pd.gamma1.iter().enumerate() {
        v.range(&format!("controller.pd.gamma1[{i}]"), *x, 0.0, 100.0);
    }
    v.range("controller.pid.alpha", co.pid.alpha, 0.0, 1000.0);
    for (i, x) in co.pid.gamma1.iter().enumerate() {
        v.range(&format!("controller.pid.gamma1[{i}]"), *x, 0.0, 100.0);
    }
    v.range("controller.pid.k1", co.pid.k1, 0.0, 1000.0);
    v.range("controller.pid.k2", co.pid.k2, 0.0, 1000.0);
    v.range(
        "controller.pid.integral_limit_nm",
        co.pid.integral_limit_nm,
        0.0,
        100.0,
    );
    let n = &co.nested;
    v.range("controller.nested.k", n.k, 0.0, 1000.0);
    v.range("controller.nested.gamma", n.gamma, 0.0, 1000.0);
    v.range("controller.nested.kp", n.kp, 0.0, 100.0);
    v.range("controller.nested.kd", n.kd, 0.0, 10.0);
    v.range(
        "controller.nested.derivative_cutoff_hz",
        n.derivative_cutoff_hz,
        0.1,
        0.5 * c.pipeline.imu_rate_hz,
    );
    v.range(
        "controller.nested.integral_limit_rad_s",
        n.integral_limit_rad_s,
        0.0,
        50.0,
    );
    v.range(
        "controller.nested.rate_limit_rad_s",
        n.rate_limit_rad_s,
        0.1,
        50.0,
    );
    v.range("controller.nested.yaw_scale", n.yaw_scale, 0.01, 2.0);
}

/// The checks of `[pwm]`.
fn check_pwm(c: &Config, v: &mut Checks) {
    let p = &c.pwm;
    if !(800 <= p.min_us && p.min_us + 100 <= p.max_us && p.max_us <= 2200) {
        v.fail("pwm", "needs 800 ≤ min_us, min_us + 100 ≤ max_us ≤ 2200");
    }
    if !(800..=p.min_us).contains(&p.disarmed_us) {
        v.fail("pwm.disarmed_us", "must be within 800 µs … pwm.min_us");
    }
    if !(0.0..=1.0).contains(&p.thrust_expo) {
        v.fail(
            "pwm.thrust_expo",
            "must be within 0 (thrust linear in the pulse) … 1 (the thesis's (5.5))",
        );
    }
}

/// The checks of `[actuator]`.
fn check_actuator(c: &Config, v: &mut Checks) {
    let a = &c.actuator;
    v.range(
        "actuator.input_deadline_ms",
        a.input_deadline_ms,
        1.0,
        1000.0,
    );
    v.range("actuator.hold_ms", a.hold_ms, 0.0, 5000.0);
    v.range("actuator.ramp_down_s", a.ramp_down_s, 0.0, 60.0);
    if !(1..=500).contains(&a.readback_tolerance_us) {
        v.fail("actuator.readback_tolerance_us", "must be 1–500 µs");
    }
    v.range(
        "actuator.readback_warn_ms",
        a.readback_warn_ms,
        0.0,
        60_000.0,
    );
    v.range(
        "actuator.readback_failsafe_ms",
        a.readback_failsafe_ms,
        0.0,
        60_000.0,
    );
    if a.readback_failsafe_ms > 0.0
        && a.readback_warn_ms > 0.0
        && a.readback_failsafe_ms < a.readback_warn_ms
    {
        v.fail(
            "actuator.readback_failsafe_ms",
            "must not be shorter than actuator.readback_warn_ms",
        );
    }
}

/// The checks of `[link]`.
fn check_link(c: &Config, v: &mut Checks) {
    let l = &c.link;
    if l.url.trim().is_empty() {
        v.fail("link.url", "must not be empty");
    }
    if l.system_id == 0 {
        v.fail("link.system_id", "must be 1–255");
    }
    v.range("link.imu_stream_hz", l.imu_stream_hz, 1.0, 8000.0);
    v.range("link.rc_stream_hz", l.rc_stream_hz, 1.0, 500.0);
    v.range("link.servo_stream_hz", l.servo_stream_hz, 1.0, 500.0);
    if l.velocity_stream_hz != 0.0 {
        v.range("link.velocity_stream_hz", l.velocity_stream_hz, 1.0, 500.0);
    }
    if !(100..=60_000).contains(&l.heartbeat_timeout_ms) {
        v.fail("link.heartbeat_timeout_ms", "must be 100–60000 ms");
    }
}

/// The checks of `[autopilot]`.
fn check_autopilot(c: &Config, v: &mut Checks) {
    let ap = &c.autopilot;
    for (key, addr) in [
        ("autopilot.udp_bind", &ap.udp_bind),
        ("autopilot.udp_remote", &ap.udp_remote),
    ] {
        if addr.parse::<std::net::SocketAddr>().is_err() {
            v.fail(key, "must be an ip:port address");
        }
    }
    if ap.uart_baud != 0 && !(9600..=12_000_000).contains(&ap.uart_baud) {
        v.fail(
            "autopilot.uart_baud",
            "must be 0 (unpaced) or 9600–12000000",
        );
    }
    if !(256..=65_536).contains(&ap.tx_buffer_bytes) {
        v.fail("autopilot.tx_buffer_bytes", "must be 256–65536");
    }
    if ap.system_id == 0 {
        v.fail("autopilot.system_id", "must be 1–255");
    }
    v.range(
        "autopilot.offboard_loss_timeout_s",
        ap.offboard_loss_timeout_s,
        0.05,
        60.0,
    );
    v.range("autopilot.land_descent_m_s", ap.land_descent_m_s, 0.1, 5.0);
    v.range(
        "autopilot.imu_default_rate_hz",
        ap.imu_default_rate_hz,
        1.0,
        8000.0,
    );
    if ap.gcs_system_id == 0 {
        v.fail("autopilot.gcs_system_id", "must be 1–255");
    }
    v.range("autopilot.rc_rate_hz", ap.rc_rate_hz, 1.0, 500.0);
    v.range(
        "autopilot.servo_output_rate_hz",
        ap.servo_output_rate_hz,
        1.0,
        500.0,
    );
    v.range(
        "autopilot.lockstep_timeout_ms",
        ap.lockstep_timeout_ms,
        1.0,
        10_000.0,
    );
    for a in 0..3 {
        v.range(&format!("autopilot.rate_p[{a}]"), ap.rate_p[a], 0.0, 10.0);
        v.range(&format!("autopilot.rate_i[{a}]"), ap.rate_i[a], 0.0, 10.0);
        v.range(&format!("autopilot.rate_d[{a}]"), ap.rate_d[a], 0.0, 1.0);
        v.range(
            &format!("autopilot.rate_int_lim[{a}]"),
            ap.rate_int_lim[a],
            0.0,
            1.0,
        );
    }
    v.range(
        "autopilot.rate_d_cutoff_hz",
        ap.rate_d_cutoff_hz,
        1.0,
        1000.0,
    );
    v.range("autopilot.thr_mdl_fac", ap.thr_mdl_fac, 0.0, 1.0);
}

/// The checks of `[processes]`.
fn check_processes(c: &Config, v: &mut Checks) {
    for (name, pl) in [
        ("ingest", &c.processes.ingest),
        ("estimator", &c.processes.estimator),
        ("controller", &c.processes.controller),
        ("actuator", &c.processes.actuator),
        ("sim", &c.processes.sim),
        ("telemetry", &c.processes.telemetry),
        ("logger", &c.processes.logger),
    ] {
        if pl.core < -1 || pl.core > 1023 {
            v.fail(
                &format!("processes.{name}.core"),
                "must be -1 (unpinned) or 0–1023",
            );
        }
        if pl.priority > 99 {
            v.fail(&format!("processes.{name}.priority"), "must be 0–99");
        }
    }
}

/// The checks of `[telemetry]`.
fn check_telemetry(c: &Config, v: &mut Checks) {
    let t = &c.telemetry;
    for (key, url, may_be_empty) in [
        ("telemetry.url", &t.url, false),
        ("telemetry.simulink_url", &t.simulink_url, true),
    ] {
        if !(may_be_empty && url.is_empty()) {
            if let Err(e) = url.parse::<flight_link::LinkUrl>() {
                v.fail(key, &e.to_string());
            }
        }
    }
    if t.system_id == 0 {
        v.fail("telemetry.system_id", "must be 1–255");
    }
    if t.component_id == 0 {
        v.fail("telemetry.component_id", "must be 1–255");
    }
    v.range("telemetry.heartbeat_hz", t.heartbeat_hz, 0.2, 10.0);
    for (key, x) in [
        ("telemetry.attitude_hz", t.attitude_hz),
        ("telemetry.attitude_target_hz", t.attitude_target_hz),
        ("telemetry.servo_output_hz", t.servo_output_hz),
        ("telemetry.highres_imu_hz", t.highres_imu_hz),
    ] {
        v.range(key, x, 0.0, 500.0);
    }
    v.range("telemetry.simulink_hz", t.simulink_hz, 1.0, 500.0);
    if t.signing == flight_link::signing::SigningMode::Required && t.signing_key_file.is_empty() {
        v.fail(
            "telemetry.signing_key_file",
            "signing = \"required\" needs a key file (`quadctl gcs-key new --out FILE`)",
        );
    }
    if t.gcs_system_ids.contains(&0) {
        v.fail("telemetry.gcs_system_ids", "system ids are 1–255");
    }
    v.range(
        "telemetry.armed_max_step_ratio",
        t.armed_max_step_ratio,
        0.0,
        1.0,
    );
    if !(1..=4096).contains(&t.max_frames_per_cycle) {
        v.fail("telemetry.max_frames_per_cycle", "must be 1–4096");
    }
}

/// The checks of `[logger]`.
fn check_logger(c: &Config, v: &mut Checks) {
    let lg = &c.logger;
    v.range("logger.poll_hz", lg.poll_hz, 50.0, 2000.0);
    if !(4..=4096).contains(&lg.chunk_kib) {
        v.fail("logger.chunk_kib", "must be 4–4096 KiB");
    }
    if !(2..=1024).contains(&lg.queue_chunks) {
        v.fail("logger.queue_chunks", "must be 2–1024");
    }
}

/// Why `pipeline.wait` cannot run with these placements: a spinning stage
/// on its producer's core must have a lower priority than the producer (a
/// SCHED_FIFO spinner of equal or higher priority would hold it off, and the
/// input it spins for could never be produced); `spin` needs each pipeline
/// stage pinned to a core of its own (a stage that never sleeps starves
/// whatever shares its core).
fn wait_placement_problems(p: &PipelineConfig, procs: &ProcessesConfig) -> Vec<String> {
    let chain = [
        ("ingest", &procs.ingest),
        ("estimator", &procs.estimator),
        ("controller", &procs.controller),
        ("actuator", &procs.actuator),
    ];
    let mut out = Vec::new();
    match p.wait {
        WaitConfig::Block => {}
        WaitConfig::SpinThenBlock => {
            for pair in chain.windows(2) {
                let ((pn, prod), (cn, cons)) = (pair[0], pair[1]);
                let shared = prod.core >= 0 && prod.core == cons.core;
                if shared && cons.priority >= prod.priority {
                    out.push(format!(
                        "\"spin_then_block\" needs processes.{cn}.priority below processes.{pn}.priority on their shared core {} (now {} and {})",
                        prod.core, cons.priority, prod.priority
                    ));
                }
            }
        }
        WaitConfig::Spin => {
            for (i, (n, pl)) in chain.iter().enumerate() {
                let shared = chain[..i].iter().find(|(_, o)| o.core == pl.core);
                if pl.core < 0 {
                    out.push(format!(
                        "\"spin\" needs processes.{n}.core set (a core of its own)"
                    ));
                } else if let Some((o, _)) = shared {
                    out.push(format!(
                        "\"spin\" needs a core per stage: processes.{n}.core and processes.{o}.core are both {}",
                        pl.core
                    ));
                }
            }
        }
    }
    out
}

impl Checks {
    pub fn fail(&mut self, key: &str, msg: &str) {
        self.problems.push(format!("{key}: {msg}"));
    }
    pub fn range(&mut self, key: &str, x: f64, lo: f64, hi: f64) {
        if !(x.is_finite() && x >= lo && x <= hi) {
            self.problems.push(format!(
                "{key}: {x} is outside the allowed range [{lo}, {hi}]"
            ));
        }
    }
}
