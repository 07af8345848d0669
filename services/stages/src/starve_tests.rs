//! The estimator, controller and actuator stages chained in-process on a
//! starved IMU stream (seen on a UDP link: the stack armed on stray samples
//! at ~1 Hz and flipped). Time is injected: wall ns = IMU µs × 1000.

use ipc_types::{
    attitude_status, imu_valid, rc_flags, safe_state, ImuSample, RcSample, Trace, LAYOUT_VERSION,
};

use super::actuator::{ActuatorStage, MotorCommand};
use super::controller::ControllerStage;
use super::estimator::EstimatorStage;
use flight_settings::config::Config;

struct Chain {
    est: EstimatorStage,
    ctl: ControllerStage,
    act: ActuatorStage,
    t_us: u64,
    arm: bool,
    throttle_us: u16,
}

impl Chain {
    fn new(c: &Config) -> Self {
        Self {
            est: EstimatorStage::new(c).unwrap(),
            ctl: ControllerStage::new(c),
            act: ActuatorStage::new(c),
            t_us: 0,
            arm: false,
            throttle_us: 971,
        }
    }

    fn rc(&mut self) {
        let mut ch = [1500u16; 18];
        ch[1] = 1513;
        ch[2] = self.throttle_us;
        ch[3] = 1516;
        ch[4] = if self.arm { 1900 } else { 1000 };
        self.ctl.on_rc(&RcSample {
            layout_version: LAYOUT_VERSION,
            flags: rc_flags::VALID,
            sensor_time_us: self.t_us,
            rx_ns: self.t_us * 1000,
            channels_us: ch,
            channel_count: 8,
            ..RcSample::default()
        });
    }

    /// One period: a real sample when `sample`, else the watchdog's step.
    fn tick(&mut self, sample: bool) -> Option<(u32, MotorCommand)> {
        self.t_us += 1000;
        if self.t_us % 20_000 == 0 {
            self.rc();
        }
        let att = if sample {
            self.est.process(&ImuSample {
                layout_version: LAYOUT_VERSION,
                valid: imu_valid::GYRO
                    | imu_valid::ACCEL
                    | imu_valid::MAG
                    | imu_valid::MAG_FRESH
                    | imu_valid::CALIBRATED,
                trace: Trace {
                    imu_seq: self.t_us,
                    sensor_time_us: self.t_us,
                    rx_ns: self.t_us * 1000,
                    ..Trace::default()
                },
                gyro_rad_s: [0.0; 3],
                accel_m_s2: [0.0, 0.0, -9.81],
                mag_gauss: [0.158177, -0.010346, 0.537342],
                velocity_ned_m_s: [0.0; 3],
            })
        } else {
            self.est.on_missed_deadline()
        }?;
        let now_ns = self.t_us * 1000;
        let cmd = self.ctl.process(&att, now_ns);
        Some((att.status, self.act.process(&cmd, now_ns)))
    }

    fn run(&mut self, ms: u64) -> Vec<(u32, MotorCommand)> {
        (0..ms).filter_map(|_| self.tick(true)).collect()
    }
}

fn flying(c: &Config) -> Chain {
    let mut ch = Chain::new(c);
    ch.run(2000);
    ch.arm = true;
    ch.run(100);
    ch.throttle_us = 1532;
    let out = ch.run(500);
    let last = out.last().unwrap().1.sample;
    assert_eq!(last.safe_state, safe_state::NOMINAL);
    assert!(last.pwm_us.iter().all(|&p| p > c.pwm.min_us), "{last:?}");
    ch
}

#[test]
fn a_collapsed_stream_fails_safe_in_time_and_stray_bursts_do_not_bring_it_back() {
    let c = Config::default_config();
    let mut ch = flying(&c);
    let a = &c.actuator;
    // 1 Hz bursts of 25 samples, for longer than hold + ramp
    let collapse_us = ch.t_us;
    let mut out = vec![];
    for k in 0..6000u64 {
        let sample = k % 1000 >= 975;
        if let Some(x) = ch.tick(sample) {
            out.push((ch.t_us, x));
        }
    }
    let first_ramp = out
        .iter()
        .find(|(_, (_, m))| m.sample.safe_state != safe_state::NOMINAL)
        .expect("the failsafe");
    let to_ramp = out
        .iter()
        .find(|(_, (_, m))| m.sample.safe_state == safe_state::RAMP_DOWN)
        .expect("a ramp down");
    assert!(
        ((first_ramp.0 - collapse_us) as f64) <= a.input_deadline_ms * 1e3 + 1000.0,
        "HOLD after {} µs",
        first_ramp.0 - collapse_us
    );
    assert!(
        ((to_ramp.0 - collapse_us) as f64) <= (a.input_deadline_ms + a.hold_ms) * 1e3 + 1000.0,
        "RAMP_DOWN after {} µs",
        to_ramp.0 - collapse_us
    );
    let after: Vec<_> = out.iter().filter(|(t, _)| *t >= first_ramp.0).collect();
    assert!(after
        .iter()
        .all(|(_, (_, m))| m.sample.safe_state != safe_state::NOMINAL));
    assert!(after
        .iter()
        .all(|(_, (s, _))| s & attitude_status::VALID == 0));
    assert!(out
        .iter()
        .filter(|(t, _)| *t >= to_ramp.0)
        .all(|(_, (s, _))| s & attitude_status::IMU_STARVED != 0));
    assert_eq!(
        out.last().unwrap().1 .1.sample.safe_state,
        safe_state::DISARMED
    );
    assert!(out
        .iter()
        .all(|(_, (_, m))| m.pwm_us.iter().all(|&p| p <= c.pwm.max_us)));

    // The stream back at rate, the switch still on: the estimate is valid
    // again after rate_recover_s, but the motors stay off until a new arm.
    let back = ch.run(2000);
    assert_ne!(back.last().unwrap().0 & attitude_status::VALID, 0);
    assert!(back
        .iter()
        .all(|(_, m)| m.sample.safe_state == safe_state::DISARMED));
    ch.arm = false;
    ch.throttle_us = 971;
    ch.run(100);
    ch.arm = true;
    let rearmed = ch.run(100);
    let last = rearmed.last().unwrap().1.sample;
    assert_eq!(last.safe_state, safe_state::NOMINAL);
    assert_ne!(last.flags & ipc_types::actuator_flags::ARMED, 0);
}

#[test]
fn no_arming_on_a_stream_below_its_rate() {
    let c = Config::default_config();
    let mut ch = Chain::new(&c);
    // 300 Hz (every third period), the watchdog fills the rest
    let mut last = None;
    for k in 0..4000u64 {
        if k == 2000 {
            ch.arm = true;
        }
        if let Some(x) = ch.tick(k % 3 == 0) {
            last = Some(x);
        }
    }
    let (status, m) = last.unwrap();
    assert_ne!(status & attitude_status::IMU_STARVED, 0);
    assert_eq!(m.sample.flags & ipc_types::actuator_flags::ARMED, 0);
    assert_eq!(m.sample.safe_state, safe_state::DISARMED);
    assert!(ch.ctl.counters.arm_refused >= 1);
}
