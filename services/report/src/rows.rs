//! The rows of the figures and of the summary (`summary::Row`) read back
//! from a ULog written by the logger: each control sample joined with the
//! attitude, truth and actuator samples of the same IMU sample.

use std::collections::HashMap;

use crate::summary::Row;
use crate::ulog::{TopicData, UlogFile};
use flight_core::math::Quat;

/// Column `name` of `t`, or an error naming both.
pub(crate) fn col<'a>(t: &'a TopicData, name: &str) -> Result<&'a [f64], String> {
    t.column(name)
        .ok_or_else(|| format!("topic {} has no field {name}", t.name))
}

/// Columns `name[0]` … `name[N-1]` of `t`.
pub(crate) fn cols<'a, const N: usize>(
    t: &'a TopicData,
    name: &str,
) -> Result<[&'a [f64]; N], String> {
    let mut out: [&[f64]; N] = [&[]; N];
    for (i, o) in out.iter_mut().enumerate() {
        *o = col(t, &format!("{name}[{i}]"))?;
    }
    Ok(out)
}

/// Row index of each IMU sequence number in a topic's `imu_seq` column.
fn by_imu_seq(seq: &[f64]) -> HashMap<u64, usize> {
    seq.iter()
        .enumerate()
        .map(|(i, s)| (*s as u64, i))
        .collect()
}

/// Rows of the figures from a log written by the logger: the control
/// samples joined with the attitude, truth (NaN without a simulator) and
/// actuator samples of the same IMU sample; time from the log's start.
pub fn rows_from_ulog(log: &UlogFile) -> Result<Vec<Row>, String> {
    let need = |n: &str| {
        log.topic(n)
            .ok_or_else(|| format!("the log has no {n} topic (not written by quadctl's logger?)"))
    };
    let (att, ctl) = (need("attitude")?, need("control")?);
    let base = log.start_timestamp_us as f64;
    let deg = |v: f64| v.to_degrees();

    let a_seq = col(att, "imu_seq")?;
    let a_q: [&[f64]; 4] = cols(att, "q")?;
    let a_e: [&[f64]; 3] = cols(att, "euler_rad")?;
    let estimate = by_imu_seq(a_seq);

    let truth = match log.topic("truth") {
        Some(t) => {
            let seq = col(t, "imu_seq")?;
            Some((
                by_imu_seq(seq),
                cols::<4>(t, "q")?,
                cols::<3>(t, "euler_rad")?,
            ))
        }
        None => None,
    };
    let actuator = match log.topic("actuator") {
        Some(t) => {
            let seq = col(t, "imu_seq")?;
            Some((
                by_imu_seq(seq),
                cols::<4>(t, "pwm_us")?,
                col(t, "hop_latency_us[3]")?,
            ))
        }
        None => None,
    };

    let c_t = col(ctl, "timestamp")?;
    let c_seq = col(ctl, "imu_seq")?;
    let c_flags = col(ctl, "flags")?;
    let c_e: [&[f64]; 3] = cols(ctl, "euler_desired_rad")?;
    let mut rows = Vec::with_capacity(ctl.len());
    for i in 0..ctl.len() {
        let seq = c_seq[i] as u64;
        let Some(&a) = estimate.get(&seq) else {
            continue;
        };
        let q_est = Quat::new(a_q[0][a], a_q[1][a], a_q[2][a], a_q[3][a]);
        let (truth_deg, angle) = match truth
            .as_ref()
            .and_then(|(m, q, e)| m.get(&seq).map(|&j| (j, q, e)))
        {
            Some((j, q, e)) => {
                let q_true = Quat::new(q[0][j], q[1][j], q[2][j], q[3][j]);
                (
                    [deg(e[0][j]), deg(e[1][j]), deg(e[2][j])],
                    q_est.inverse().mul(&q_true).angle().to_degrees(),
                )
            }
            None => ([f64::NAN; 3], f64::NAN),
        };
        let (pwm_us, latency_ns) = match actuator
            .as_ref()
            .and_then(|(m, p, l)| m.get(&seq).map(|&j| (j, p, l)))
        {
            Some((j, p, l)) => (
                [
                    p[0][j] as u16,
                    p[1][j] as u16,
                    p[2][j] as u16,
                    p[3][j] as u16,
                ],
                l[j].is_finite().then(|| (l[j] * 1e3) as u64),
            ),
            None => ([0; 4], None),
        };
        rows.push(Row {
            t_s: (c_t[i] - base) * 1e-6,
            reference_deg: [deg(c_e[0][i]), deg(c_e[1][i]), deg(c_e[2][i])],
            estimate_deg: [deg(a_e[0][a]), deg(a_e[1][a]), deg(a_e[2][a])],
            truth_deg,
            estimator_angle_deg: angle,
            pwm_us,
            armed: (c_flags[i] as u32) & ipc_types::control_flags::ARMED != 0,
            latency_ns,
        });
    }
    rows.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    rows.dedup_by(|a, b| a.t_s == b.t_s);
    Ok(rows)
}
