//! Offline replay of a flight log (`quadctl replay`): the recorded IMU and
//! RC samples through the estimator and controller stages again, with the
//! configuration flown or another one — what PX4's replay and copper-rs's
//! resim do for tuning. Pure: a decoded [`UlogFile`] in, samples out.
//!
//! The estimator is driven the way the live process drove it, read from the
//! log: each recorded attitude sample names the IMU sample it came from, so
//! the IMU samples are taken in the same batches; a recorded sample that
//! repeats the previous one's IMU sample was the watchdog's extrapolation
//! (`on_missed_deadline`); the airborne flag of each cycle is the recorded
//! `attitude_status::AIRBORNE` (older logs: the INTEGRATING flag of the
//! last recorded command before it); the recorded parameter changes are
//! applied before the first cycle at or after their time. With the
//! configuration flown this reproduces the recorded estimate bit for bit.
//! The controller then runs open loop on the replayed estimate (the
//! recorded vehicle does not answer other commands), with each RC frame
//! given before the first attitude whose IMU sample came after it.

use ipc_types::{
    attitude_status, control_flags, hop, AttitudeSample, ControlSample, ImuSample, ParamSample,
    RcSample, TruthSample, LAYOUT_VERSION,
};

use crate::rows;
use crate::ulog::{TopicData, UlogFile};
use flight_settings::config::Config;
use flight_stages::controller::ControllerStage;
use flight_stages::estimator::EstimatorStage;

/// A topic's columns by name ([`rows::col`], [`rows::cols`]: errors name
/// the topic and field).
struct Cols<'a>(&'a TopicData);

impl<'a> Cols<'a> {
    fn get(&self, name: &str) -> Result<&'a [f64], String> {
        rows::col(self.0, name)
    }

    fn arr<const N: usize>(&self, name: &str) -> Result<[&'a [f64]; N], String> {
        rows::cols(self.0, name)
    }
}

fn at<const N: usize>(c: &[&[f64]; N], i: usize) -> [f64; N] {
    std::array::from_fn(|k| c[k][i])
}

fn need<'a>(log: &'a UlogFile, name: &str) -> Result<&'a TopicData, String> {
    log.topic(name)
        .ok_or_else(|| format!("the log has no {name} topic (not written by quadctl's logger?)"))
}

/// The recorded IMU samples (the estimator's input), in log order.
pub fn imu_samples(log: &UlogFile) -> Result<Vec<ImuSample>, String> {
    let c = Cols(need(log, "imu")?);
    let (t, seq, rx, valid) = (
        c.get("timestamp")?,
        c.get("imu_seq")?,
        c.get("rx_ns")?,
        c.get("valid")?,
    );
    let (g, a, m) = (
        c.arr::<3>("gyro_rad_s")?,
        c.arr::<3>("accel_m_s2")?,
        c.arr::<3>("mag_gauss")?,
    );
    // logs before layout 3 have no velocity (and no VELOCITY bit)
    let v = c.arr::<3>("velocity_ned_m_s").ok();
    Ok((0..t.len())
        .map(|i| {
            let mut s = ImuSample {
                layout_version: LAYOUT_VERSION,
                valid: valid[i] as u32,
                gyro_rad_s: at(&g, i),
                accel_m_s2: at(&a, i),
                mag_gauss: at(&m, i),
                velocity_ned_m_s: v.as_ref().map_or([0.0; 3], |v| at(v, i)),
                ..ImuSample::default()
            };
            s.trace.imu_seq = seq[i] as u64;
            s.trace.sensor_time_us = t[i] as u64;
            s.trace.rx_ns = rx[i] as u64;
            s
        })
        .collect())
}

/// The recorded RC frames.
pub fn rc_samples(log: &UlogFile) -> Result<Vec<RcSample>, String> {
    let Some(topic) = log.topic("rc") else {
        return Ok(Vec::new());
    };
    let c = Cols(topic);
    let (t, seq, rx, flags) = (
        c.get("timestamp")?,
        c.get("seq")?,
        c.get("rx_ns")?,
        c.get("flags")?,
    );
    let ch = c.arr::<18>("channels_us")?;
    let (n, rssi, arm, mode) = (
        c.get("channel_count")?,
        c.get("rssi")?,
        c.get("arm_switch")?,
        c.get("mode_switch")?,
    );
    Ok((0..t.len())
        .map(|i| RcSample {
            layout_version: LAYOUT_VERSION,
            flags: flags[i] as u32,
            seq: seq[i] as u64,
            sensor_time_us: t[i] as u64,
            rx_ns: rx[i] as u64,
            publish_ns: 0,
            channels_us: at(&ch, i).map(|v| v as u16),
            channel_count: n[i] as u8,
            rssi: rssi[i] as u8,
            arm_switch: arm[i] as u8,
            mode_switch: mode[i] as u8,
        })
        .collect())
}

/// The recorded attitude samples (what the estimator published).
pub fn attitude_samples(log: &UlogFile) -> Result<Vec<AttitudeSample>, String> {
    let c = Cols(need(log, "attitude")?);
    let (t, seq, status) = (c.get("timestamp")?, c.get("imu_seq")?, c.get("status")?);
    let (q, b, w, e) = (
        c.arr::<4>("q")?,
        c.arr::<3>("gyro_bias_rad_s")?,
        c.arr::<3>("rate_rad_s")?,
        c.arr::<3>("euler_rad")?,
    );
    let (dt, rate, missed, rejected) = (
        c.get("dt_s")?,
        c.get("imu_rate_hz")?,
        c.get("missed_deadlines")?,
        c.get("rejected_samples")?,
    );
    // the estimator's publish time (a log of an older layout has none)
    let published = c.get("publish_ns").ok();
    Ok((0..t.len())
        .map(|i| {
            let mut s = AttitudeSample {
                layout_version: LAYOUT_VERSION,
                status: status[i] as u32,
                q: at(&q, i),
                gyro_bias_rad_s: at(&b, i),
                rate_rad_s: at(&w, i),
                euler_rad: at(&e, i),
                dt_s: dt[i],
                imu_rate_hz: rate[i],
                missed_deadlines: missed[i] as u64,
                rejected_samples: rejected[i] as u64,
                ..AttitudeSample::default()
            };
            s.trace.imu_seq = seq[i] as u64;
            s.trace.sensor_time_us = t[i] as u64;
            s.trace.hop_ns[hop::ESTIMATOR] = published.map_or(0, |p| p[i] as u64);
            s
        })
        .collect())
}

/// The recorded commands: imu_seq, flags, torque, thrust (what replay
/// compares), the RC frames and the parameter revision they had applied
/// (`rc_rx_ns`, `params_revision`) and the attitude sample each came from
/// (its publish time in the trace); 0 in a log of an older layout, which
/// has no such fields.
pub fn control_samples(log: &UlogFile) -> Result<Vec<ControlSample>, String> {
    let c = Cols(need(log, "control")?);
    let (t, seq, flags, thrust) = (
        c.get("timestamp")?,
        c.get("imu_seq")?,
        c.get("flags")?,
        c.get("thrust_n")?,
    );
    let rc_rx = c.get("rc_rx_ns").ok();
    let from_attitude = c.get("attitude_publish_ns").ok();
    let revision = c.get("params_revision").ok();
    let torque = c.arr::<3>("torque_nm")?;
    Ok((0..t.len())
        .map(|i| {
            let mut s = ControlSample {
                layout_version: LAYOUT_VERSION,
                flags: flags[i] as u32,
                torque_nm: at(&torque, i),
                thrust_n: thrust[i],
                rc_rx_ns: rc_rx.map_or(0, |r| r[i] as u64),
                params_revision: revision.map_or(0, |r| r[i] as u64),
                ..ControlSample::default()
            };
            s.trace.imu_seq = seq[i] as u64;
            s.trace.sensor_time_us = t[i] as u64;
            s.trace.hop_ns[hop::ESTIMATOR] = from_attitude.map_or(0, |p| p[i] as u64);
            s
        })
        .collect())
}

/// The simulator's truth, when the log has it.
pub fn truth_samples(log: &UlogFile) -> Result<Vec<TruthSample>, String> {
    let Some(topic) = log.topic("truth") else {
        return Ok(Vec::new());
    };
    let c = Cols(topic);
    let (t, seq, flags) = (c.get("timestamp")?, c.get("imu_seq")?, c.get("flags")?);
    let (q, w, e) = (
        c.arr::<4>("q")?,
        c.arr::<3>("rate_rad_s")?,
        c.arr::<3>("euler_rad")?,
    );
    let (p, v, m, b) = (
        c.arr::<3>("position_m")?,
        c.arr::<3>("velocity_m_s")?,
        c.arr::<4>("motor_rad_s")?,
        c.arr::<3>("gyro_bias_rad_s")?,
    );
    Ok((0..t.len())
        .map(|i| TruthSample {
            layout_version: LAYOUT_VERSION,
            flags: flags[i] as u32,
            imu_seq: seq[i] as u64,
            sim_time_us: t[i] as u64,
            publish_ns: 0,
            q: at(&q, i),
            rate_rad_s: at(&w, i),
            euler_rad: at(&e, i),
            position_m: at(&p, i),
            velocity_m_s: at(&v, i),
            motor_rad_s: at(&m, i),
            gyro_bias_rad_s: at(&b, i),
        })
        .collect())
}

/// The recorded parameter changes (revision ≥ 1; revision 0 is the
/// configuration flown), with the logger's time of each, µs.
pub fn param_changes(log: &UlogFile) -> Result<Vec<(u64, ParamSample)>, String> {
    let Some(topic) = log.topic("params") else {
        return Ok(Vec::new());
    };
    let c = Cols(topic);
    let one = |name: &str| c.get(name);
    let (t, rev, kind) = (one("timestamp")?, one("revision")?, one("controller_kind")?);
    let (limit, pd_g, pid_g, ok) = (
        c.arr::<3>("torque_limit_nm")?,
        c.arr::<3>("pd_gamma1")?,
        c.arr::<3>("pid_gamma1")?,
        c.arr::<4>("observer_k")?,
    );
    let names = [
        "pd_alpha",
        "pid_alpha",
        "pid_k1",
        "pid_k2",
        "pid_integral_limit_nm",
        "nested_k",
        "nested_gamma",
        "nested_kp",
        "nested_kd",
        "nested_derivative_cutoff_hz",
        "nested_integral_limit_rad_s",
        "nested_rate_limit_rad_s",
        "observer_kb",
        "observer_delta",
        "observer_accel_cutoff_hz",
        "observer_mag_cutoff_hz",
    ];
    let mut v: Vec<&[f64]> = Vec::with_capacity(names.len());
    for n in names {
        v.push(one(n)?);
    }
    Ok((0..t.len())
        .filter(|&i| rev[i] >= 1.0)
        .map(|i| {
            let p = ParamSample {
                layout_version: LAYOUT_VERSION,
                controller_kind: kind[i] as u32,
                revision: rev[i] as u64,
                publish_ns: 0,
                torque_limit_nm: at(&limit, i),
                pd_alpha: v[0][i],
                pd_gamma1: at(&pd_g, i),
                pid_alpha: v[1][i],
                pid_gamma1: at(&pid_g, i),
                pid_k1: v[2][i],
                pid_k2: v[3][i],
                pid_integral_limit_nm: v[4][i],
                nested_k: v[5][i],
                nested_gamma: v[6][i],
                nested_kp: v[7][i],
                nested_kd: v[8][i],
                nested_derivative_cutoff_hz: v[9][i],
                nested_integral_limit_rad_s: v[10][i],
                nested_rate_limit_rad_s: v[11][i],
                observer_k: at(&ok, i),
                observer_kb: v[12][i],
                observer_delta: v[13][i],
                observer_accel_cutoff_hz: v[14][i],
                observer_mag_cutoff_hz: v[15][i],
            };
            (t[i] as u64, p)
        })
        .collect())
}

/// The recorded inputs and outputs of a flight, decoded.
pub struct Recording {
    pub imu: Vec<ImuSample>,
    pub rc: Vec<RcSample>,
    pub attitude: Vec<AttitudeSample>,
    pub control: Vec<ControlSample>,
    pub truth: Vec<TruthSample>,
    pub params: Vec<(u64, ParamSample)>,
}

impl Recording {
    pub fn from_log(log: &UlogFile) -> Result<Self, String> {
        let r = Self {
            imu: imu_samples(log)?,
            rc: rc_samples(log)?,
            attitude: attitude_samples(log)?,
            control: control_samples(log)?,
            truth: truth_samples(log)?,
            params: param_changes(log)?,
        };
        if r.imu.is_empty() || r.attitude.is_empty() {
            return Err("the log holds no IMU or no attitude samples: nothing to replay".into());
        }
        Ok(r)
    }
}

/// How the replayed samples compare with the recorded ones.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Agreement {
    pub compared: usize,
    /// Every field equal, bit for bit (f64 `to_bits`).
    pub identical: usize,
    /// Index of the first sample that differs.
    pub first_difference: Option<usize>,
}

impl Agreement {
    fn add(&mut self, same: bool) {
        if same {
            self.identical += 1;
        } else if self.first_difference.is_none() {
            self.first_difference = Some(self.compared);
        }
        self.compared += 1;
    }
}

/// What a replay produced.
pub struct Replay {
    /// One per recorded attitude sample (`None` where the replayed stage
    /// published nothing).
    pub attitude: Vec<Option<AttitudeSample>>,
    pub control: Vec<ControlSample>,
    pub estimate: Agreement,
    pub commands: Agreement,
    /// Recorded samples that were watchdog extrapolations.
    pub watchdog_cycles: usize,
    pub params_applied: usize,
}

fn same_bits(a: &[f64], b: &[f64]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
}

/// The fields the estimator computes (not the trace's publish times).
pub fn same_estimate(a: &AttitudeSample, b: &AttitudeSample) -> bool {
    a.status == b.status
        && a.trace.imu_seq == b.trace.imu_seq
        && a.missed_deadlines == b.missed_deadlines
        && a.rejected_samples == b.rejected_samples
        && same_bits(&a.q, &b.q)
        && same_bits(&a.gyro_bias_rad_s, &b.gyro_bias_rad_s)
        && same_bits(&a.rate_rad_s, &b.rate_rad_s)
        && same_bits(&a.euler_rad, &b.euler_rad)
        && same_bits(&[a.dt_s, a.imu_rate_hz], &[b.dt_s, b.imu_rate_hz])
}

fn same_command(a: &ControlSample, b: &ControlSample) -> bool {
    a.flags == b.flags
        && same_bits(&a.torque_nm, &b.torque_nm)
        && a.thrust_n.to_bits() == b.thrust_n.to_bits()
}

/// Runs the recording through the stages built from `config`;
/// `recorded_params` applies the flight's parameter changes (off when the
/// caller replays with settings of its own: a change carries every gain).
pub fn replay(rec: &Recording, config: &Config, recorded_params: bool) -> Result<Replay, String> {
    let mut est = EstimatorStage::new(config).map_err(|e| e.to_string())?;
    let mut ctl = ControllerStage::new(config);
    let has_airborne_bit = rec
        .attitude
        .iter()
        .any(|a| a.status & attitude_status::AIRBORNE != 0);
    let params: &[(u64, ParamSample)] = if recorded_params { &rec.params } else { &[] };
    let (mut next_imu, mut next_rc, mut next_param, mut next_cmd) = (0, 0, 0, 0);
    let mut airborne_from_commands = false;
    let mut last_seq = None;
    // The live controller's resume gate (it had not heard the actuator yet)
    // is timing the log records, not math: the replay applies it where it
    // held the recorded command.
    let gated: std::collections::HashSet<u64> = rec
        .control
        .iter()
        .filter(|c| c.flags & control_flags::RESUME_PENDING != 0)
        .map(|c| c.trace.imu_seq)
        .collect();
    // The RC frames each recorded command had applied (a log of an older
    // layout has none: then those received by the IMU sample's reception).
    let rc_recorded = rec.control.iter().any(|c| c.rc_rx_ns != 0);
    // Likewise the parameter revision each command flew with (the
    // controller polls a change at its own cycle, the logger at its own):
    // the controller takes the changes by revision, the estimator by time.
    let revisions_recorded = rec.control.iter().any(|c| c.params_revision != 0);
    let mut next_ctl_param = 0;
    let mut next_recorded_cmd = 0;
    // The live controller takes the newest attitude: it skips one that a
    // newer one (a watchdog cycle's) overtook. The commands name the
    // attitude they came from by its publish time; the replay's controller
    // takes the same ones (an older log has none: then every attitude).
    let taken: std::collections::HashSet<u64> = rec
        .control
        .iter()
        .map(|c| c.trace.hop_ns[hop::ESTIMATOR])
        .filter(|&p| p != 0)
        .collect();
    let mut out = Replay {
        attitude: Vec::with_capacity(rec.attitude.len()),
        control: Vec::with_capacity(rec.attitude.len()),
        estimate: Agreement::default(),
        commands: Agreement::default(),
        watchdog_cycles: 0,
        params_applied: 0,
    };
    for recorded in &rec.attitude {
        let t_us = recorded.trace.sensor_time_us;
        while next_param < params.len() && params[next_param].0 <= t_us {
            let p = &params[next_param].1;
            est.apply_params(p)?;
            if !revisions_recorded {
                ctl.apply_params(p)?;
            }
            out.params_applied += 1;
            next_param += 1;
        }
        let seq = recorded.trace.imu_seq;
        let airborne = if has_airborne_bit {
            recorded.status & attitude_status::AIRBORNE != 0
        } else {
            while next_cmd < rec.control.len() && rec.control[next_cmd].trace.imu_seq < seq {
                airborne_from_commands =
                    rec.control[next_cmd].flags & control_flags::INTEGRATING != 0;
                next_cmd += 1;
            }
            airborne_from_commands
        };
        est.set_airborne(airborne);
        let a = if last_seq == Some(seq) {
            out.watchdog_cycles += 1;
            est.on_missed_deadline()
        } else {
            let mut a = None;
            while next_imu < rec.imu.len() && rec.imu[next_imu].trace.imu_seq <= seq {
                a = est.process(&rec.imu[next_imu]);
                next_imu += 1;
            }
            a
        };
        last_seq = Some(seq);
        out.estimate
            .add(a.as_ref().is_some_and(|a| same_estimate(a, recorded)));
        let Some(a) = a else {
            out.attitude.push(None);
            continue;
        };
        let published = recorded.trace.hop_ns[hop::ESTIMATOR];
        if !taken.is_empty() && published != 0 && !taken.contains(&published) {
            out.attitude.push(Some(a));
            continue;
        }
        // the frames the flight's command of this cycle had applied (paired
        // in order, as `compare_commands` does); else those received by the
        // IMU sample's reception (a.trace is the IMU sample's)
        let cmds = &rec.control;
        while next_recorded_cmd < cmds.len() && cmds[next_recorded_cmd].trace.imu_seq < seq {
            next_recorded_cmd += 1;
        }
        let mut rc_until = a.trace.rx_ns;
        if let Some(c) = cmds
            .get(next_recorded_cmd)
            .filter(|c| c.trace.imu_seq == seq)
        {
            if rc_recorded {
                rc_until = c.rc_rx_ns;
            }
            // the revision the flight's command was computed with
            while revisions_recorded
                && next_ctl_param < params.len()
                && params[next_ctl_param].1.revision <= c.params_revision
            {
                ctl.apply_params(&params[next_ctl_param].1)?;
                next_ctl_param += 1;
            }
            next_recorded_cmd += 1;
        }
        while next_rc < rec.rc.len() && rec.rc[next_rc].rx_ns <= rc_until {
            ctl.on_rc(&rec.rc[next_rc]);
            next_rc += 1;
        }
        let mut c = ctl.process(&a, a.trace.rx_ns);
        if gated.contains(&a.trace.imu_seq) {
            flight_stages::controller::ResumeGate::hold(&mut c);
        }
        out.control.push(c);
        out.attitude.push(Some(a));
    }
    compare_commands(&rec.control, &out.control, &mut out.commands);
    Ok(out)
}

/// Each replayed command against the recorded one of the same IMU sample
/// (the controller takes only the newest attitude: the recorded commands
/// may skip samples, which are then not compared).
fn compare_commands(recorded: &[ControlSample], replayed: &[ControlSample], agr: &mut Agreement) {
    let mut j = 0;
    for r in recorded {
        while j < replayed.len() && replayed[j].trace.imu_seq < r.trace.imu_seq {
            j += 1;
        }
        // watchdog cycles repeat an IMU sample: pair them in order
        if let Some(p) = replayed
            .get(j)
            .filter(|p| p.trace.imu_seq == r.trace.imu_seq)
        {
            agr.add(same_command(p, r));
            j += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ulog::UlogFile;

    fn empty() -> Recording {
        Recording {
            imu: Vec::new(),
            rc: Vec::new(),
            attitude: Vec::new(),
            control: Vec::new(),
            truth: Vec::new(),
            params: Vec::new(),
        }
    }

    /// IMU sample `k` of a 1 kHz stream (gyro and accelerometer, calibrated).
    fn imu(k: u64, gyro_rad_s: [f64; 3]) -> ImuSample {
        let mut s = ImuSample {
            layout_version: LAYOUT_VERSION,
            valid: ipc_types::imu_valid::GYRO
                | ipc_types::imu_valid::ACCEL
                | ipc_types::imu_valid::CALIBRATED,
            gyro_rad_s,
            accel_m_s2: [0.0, 0.0, -9.81],
            ..ImuSample::default()
        };
        s.trace.imu_seq = k;
        s.trace.sensor_time_us = 1_000_000 + k * 1000;
        s.trace.rx_ns = 5_000_000_000 + k * 1_000_000;
        s
    }

    #[test]
    fn a_log_without_the_estimator_topics_is_refused_with_the_topic_named() {
        let e = Recording::from_log(&UlogFile::default())
            .err()
            .expect("an empty log has nothing to replay");
        assert!(e.contains("no imu topic"), "{e}");
    }

    #[test]
    fn a_replay_of_its_own_output_is_bit_identical() {
        // Samples from the stage itself, as the logger would record them:
        // the replay must take them in the same batches and reproduce them.
        let c = Config::default_config();
        let mut stage = EstimatorStage::new(&c).unwrap();
        let mut rec = empty();
        for k in 0..2000u64 {
            let mut s = ImuSample {
                layout_version: LAYOUT_VERSION,
                valid: ipc_types::imu_valid::GYRO
                    | ipc_types::imu_valid::ACCEL
                    | ipc_types::imu_valid::MAG
                    | ipc_types::imu_valid::MAG_FRESH
                    | ipc_types::imu_valid::CALIBRATED,
                gyro_rad_s: [0.01 * (k as f64 * 0.01).sin(), 0.02, -0.01],
                accel_m_s2: [0.1, -0.2, -9.8],
                mag_gauss: [0.158177, -0.010346, 0.537342],
                velocity_ned_m_s: [0.0; 3],
                ..ImuSample::default()
            };
            s.trace.imu_seq = k;
            s.trace.sensor_time_us = 1_000_000 + k * 1000;
            s.trace.rx_ns = 5_000_000_000 + k * 1_000_000;
            rec.imu.push(s);
            // a gain change in flight, applied before this sample
            if k == 1200 {
                let mut changed = c.clone();
                changed.observer.k1 = 1.1;
                let p = flight_settings::params::to_sample(&changed, 1, 0);
                stage.apply_params(&p).unwrap();
                rec.params.push((s.trace.sensor_time_us, p));
            }
            // every 500th sample is late: two watchdog cycles first
            if k % 500 == 499 {
                for _ in 0..2 {
                    rec.attitude.extend(stage.on_missed_deadline());
                }
            }
            rec.attitude.extend(stage.process(&s));
        }
        let r = replay(&rec, &c, true).unwrap();
        assert_eq!(r.watchdog_cycles, 8);
        assert_eq!(r.params_applied, 1);
        assert_eq!(r.estimate.compared, rec.attitude.len());
        assert_eq!(r.estimate.identical, rec.attitude.len(), "{:?}", r.estimate);
        // without the recorded change the estimate parts from sample 1200 on
        let r = replay(&rec, &c, false).unwrap();
        let first = r.estimate.first_difference.unwrap();
        assert!((1200..1210).contains(&first), "{:?}", r.estimate);
        // another gain changes the estimate
        let mut other = c.clone();
        other.observer.k1 = 2.0;
        let r = replay(&rec, &other, true).unwrap();
        assert!(
            r.estimate.identical < rec.attitude.len() / 2,
            "{:?}",
            r.estimate
        );
    }

    #[test]
    fn rc_frames_read_with_an_imu_frame_are_applied_as_the_flight_applied_them() {
        // The flight's controller met each RC frame received in the same
        // read as an IMU frame one cycle late (it was published after that
        // IMU sample's attitude woke the controller): equal reception times,
        // so only the recorded `rc_rx_ns` tells the replay what it applied.
        let c = Config::default_config();
        let (mut est, mut ctl) = (EstimatorStage::new(&c).unwrap(), ControllerStage::new(&c));
        let mut rec = empty();
        let mut pending: Option<RcSample> = None;
        for k in 0..600u64 {
            let s = imu(k, [0.0; 3]);
            rec.imu.push(s);
            let Some(a) = est.process(&s) else { continue };
            rec.attitude.push(a);
            // last cycle's same-read frame reaches the controller now
            if let Some(r) = pending.take() {
                ctl.on_rc(&r);
            }
            rec.control.push(ctl.process(&a, a.trace.rx_ns));
            if k % 20 == 10 {
                let mut r = RcSample {
                    layout_version: LAYOUT_VERSION,
                    flags: ipc_types::rc_flags::VALID,
                    seq: k,
                    sensor_time_us: s.trace.sensor_time_us,
                    rx_ns: s.trace.rx_ns,
                    channel_count: 8,
                    ..RcSample::default()
                };
                r.channels_us[..8]
                    .copy_from_slice(&[1500, 1500, 1000, 1500, 1000, 1000, 1000, 1000]);
                rec.rc.push(r);
                pending = Some(r);
            }
        }
        let r = replay(&rec, &c, true).unwrap();
        assert_eq!(r.commands.compared, rec.control.len());
        assert_eq!(
            r.commands.identical, r.commands.compared,
            "{:?}",
            r.commands
        );
        // a log without the field: frames by reception, one cycle early
        for c in &mut rec.control {
            c.rc_rx_ns = 0;
        }
        let r = replay(&rec, &c, true).unwrap();
        assert!(
            r.commands.identical < r.commands.compared,
            "{:?}",
            r.commands
        );
    }

    #[test]
    fn the_replays_controller_takes_the_attitudes_the_flights_took() {
        // A late controller takes the newest attitude: here the second of
        // two watchdog cycles, skipping its IMU sample's own estimate and
        // the first extrapolation. Each recorded command names its attitude
        // by the estimator's publish time.
        let c = Config::default_config();
        let (mut est, mut ctl) = (EstimatorStage::new(&c).unwrap(), ControllerStage::new(&c));
        let mut rec = empty();
        let mut published = 0;
        let mut stamp = |mut a: AttitudeSample| {
            published += 1_000;
            a.trace.hop_ns[hop::ESTIMATOR] = published;
            a
        };
        for k in 0..700u64 {
            let s = imu(k, [0.02, -0.01, 0.005]);
            rec.imu.push(s);
            let Some(a) = est.process(&s).map(&mut stamp) else {
                continue;
            };
            rec.attitude.push(a);
            let mut newest = a;
            if k % 7 == 3 {
                for _ in 0..2 {
                    if let Some(w) = est.on_missed_deadline().map(&mut stamp) {
                        rec.attitude.push(w);
                        newest = w;
                    }
                }
            }
            rec.control.push(ctl.process(&newest, newest.trace.rx_ns));
            // a gain change the logger stamped with this IMU sample's time
            // but the controller polled only after this cycle
            if k == 350 {
                let mut changed = c.clone();
                changed.controller.pd.alpha = 7.0;
                let p = flight_settings::params::to_sample(&changed, 1, 0);
                ctl.apply_params(&p).unwrap();
                rec.params.push((s.trace.sensor_time_us, p));
            }
        }
        assert!(rec.attitude.len() > rec.control.len() + 100);
        let r = replay(&rec, &c, true).unwrap();
        assert_eq!(r.control.len(), rec.control.len());
        assert_eq!(r.commands.compared, rec.control.len());
        assert_eq!(
            r.commands.identical, r.commands.compared,
            "{:?}",
            r.commands
        );
        // a log without the commands' revisions: the change by its time,
        // one cycle early
        for c in &mut rec.control {
            c.params_revision = 0;
        }
        let r = replay(&rec, &c, true).unwrap();
        assert_eq!(
            r.commands.identical + 1,
            r.commands.compared,
            "{:?}",
            r.commands
        );
        // a log without the commands' attitudes: every attitude is taken
        for c in &mut rec.control {
            c.trace.hop_ns[hop::ESTIMATOR] = 0;
        }
        let r = replay(&rec, &c, true).unwrap();
        assert!(
            r.commands.identical < r.commands.compared,
            "{:?}",
            r.commands
        );
    }
}
