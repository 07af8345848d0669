//! The ground truth out of the simulation: the truth topic's sample and the
//! CSV truth log, one row per IMU sample.

use std::io::Write;
use std::path::PathBuf;

use ipc_types::{truth_flags, TruthSample, LAYOUT_VERSION};

use crate::common::log;
use crate::error::CliError;
use flight_sim::Simulator;
use ipc_types::monotonic_ns;

/// The ground truth of this step, as published on the truth topic.
pub(super) fn truth_sample(
    sim: &Simulator,
    time_usec: u64,
    imu_seq: u64,
    armed: bool,
    lost: bool,
) -> TruthSample {
    let t = sim.truth();
    let mut flags = 0;
    if t.on_ground {
        flags |= truth_flags::ON_GROUND;
    }
    if armed {
        flags |= truth_flags::ARMED;
    }
    if lost {
        flags |= truth_flags::OFFBOARD_LOST;
    }
    TruthSample {
        layout_version: LAYOUT_VERSION,
        flags,
        imu_seq,
        sim_time_us: time_usec,
        publish_ns: monotonic_ns(),
        q: t.attitude.to_array(),
        rate_rad_s: t.omega_rad_s.into(),
        euler_rad: t.euler_rad,
        position_m: t.position_ned_m.into(),
        velocity_m_s: t.velocity_ned_m_s.into(),
        motor_rad_s: t.motor_rad_s,
        gyro_bias_rad_s: t.gyro_bias_rad_s.into(),
    }
}

/// The ground-truth CSV. A write error (disk full) stops logging, is counted
/// and reported; the simulation goes on.
pub(super) struct TruthLog {
    out: Option<std::io::BufWriter<std::fs::File>>,
    /// The row being formatted (reused: no allocation per step).
    line: String,
    /// Rows in the writer's buffer, not on the file yet: lost as well when
    /// the flush that would write them fails.
    pending: u64,
    pub(super) lost: u64,
}

impl TruthLog {
    pub(super) fn open(path: Option<&PathBuf>) -> Result<Self, CliError> {
        let out = match path {
            None => None,
            Some(p) => {
                let f = std::fs::File::create(p)
                    .map_err(|e| CliError::context(format!("truth log {}", p.display()), e))?;
                let mut w = std::io::BufWriter::with_capacity(1 << 16, f);
                let _ = writeln!(
                    w,
                    "t_s,sensor_time_us,qw,qx,qy,qz,roll_deg,pitch_deg,yaw_deg,p_n,p_e,p_d,v_n,v_e,v_d,\
                     wx,wy,wz,motor1,motor2,motor3,motor4,pwm1,pwm2,pwm3,pwm4,on_ground,armed,offboard_lost"
                );
                Some(w)
            }
        };
        Ok(Self {
            out,
            line: String::with_capacity(512),
            pending: 0,
            lost: 0,
        })
    }

    pub(super) fn row(
        &mut self,
        sim: &Simulator,
        time_usec: u64,
        pwm: &[u16; 4],
        armed: bool,
        lost: bool,
    ) {
        let Some(w) = &mut self.out else {
            if self.lost > 0 {
                self.lost += 1;
            }
            return;
        };
        let t = sim.truth();
        let q = t.attitude;
        let e = t.euler_rad.map(f64::to_degrees);
        self.line.clear();
        let _ = std::fmt::Write::write_fmt(&mut self.line, format_args!(
            "{:.6},{},{:.7},{:.7},{:.7},{:.7},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.4},{:.5},{:.5},{:.5},{:.2},{:.2},{:.2},{:.2},{},{},{},{},{},{},{}",
            sim.time_s(),
            time_usec,
            q.eta,
            q.q.x,
            q.q.y,
            q.q.z,
            e[0],
            e[1],
            e[2],
            t.position_ned_m.x,
            t.position_ned_m.y,
            t.position_ned_m.z,
            t.velocity_ned_m_s.x,
            t.velocity_ned_m_s.y,
            t.velocity_ned_m_s.z,
            t.omega_rad_s.x,
            t.omega_rad_s.y,
            t.omega_rad_s.z,
            t.motor_rad_s[0],
            t.motor_rad_s[1],
            t.motor_rad_s[2],
            t.motor_rad_s[3],
            pwm[0],
            pwm[1],
            pwm[2],
            pwm[3],
            t.on_ground as u8,
            armed as u8,
            lost as u8
        ));
        self.line.push('\n');
        // One write per row: a row is either whole in the buffer or lost.
        let flushes = w.buffer().len() + self.line.len() > w.capacity();
        match w.write_all(self.line.as_bytes()) {
            Ok(()) => self.pending = if flushes { 1 } else { self.pending + 1 },
            Err(_) => {
                log(
                    "sim",
                    "truth log write failed (disk full?): logging stopped, flight goes on",
                );
                self.out = None;
                // this row and every buffered one the failed flush did not write
                self.lost = self.pending + 1;
                self.pending = 0;
            }
        }
    }

    pub(super) fn finish(&mut self) {
        if let Some(w) = &mut self.out {
            if w.flush().is_err() {
                log("sim", "truth log: the last rows could not be written");
                self.lost += self.pending;
            }
            self.pending = 0;
        }
    }
}
