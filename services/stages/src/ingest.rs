//! Ingest stage: autopilot messages in, [`ImuSample`] / [`RcSample`] out.
//! Applies the calibration of Section 4.2 ((4.17) for the magnetometer),
//! validates every field, and counts what it rejects.
//!
//! Only the configured autopilot's messages count ([`IngestStage::from_target`]):
//! HIGHRES_IMU, RC_CHANNELS and HEARTBEAT of another system or component (a
//! gimbal, a camera, a ground station forwarded by the autopilot) are counted
//! and ignored; with `link.target_system/component = 0` the first autopilot
//! HEARTBEAT picks the target. RC_CHANNELS carries `time_boot_ms`, HIGHRES_IMU
//! `time_usec`, which MAVLink allows on another clock (UNIX time): an RC time
//! more than [`CLOCK_MISMATCH_US`] away from the IMU's is put on the IMU
//! clock at its reception, so the controller's RC age stays meaningful.

use ipc_types::{imu_valid, rc_flags, ImuSample, RcSample, Trace, LAYOUT_VERSION, SWITCH_UNKNOWN};
use serde::Serialize;

use flight_core::estimation::calibration::MagCorrection;
use flight_core::math::Vec3;
use flight_link::messages::ImuFields;
use flight_settings::config::Config;

/// A gyro that repeats the exact same reading this many times is stuck
/// (a real sensor's noise makes two equal consecutive f32 vectors rare, 50 in
/// a row impossible).
pub const STUCK_SAMPLES: u32 = 50;

/// RC and IMU times further apart than this are on different clocks.
pub const CLOCK_MISMATCH_US: u64 = 10_000_000;

/// A velocity beyond this is not a multicopter's (a corrupted field), m/s.
pub const VELOCITY_LIMIT_M_S: f64 = 100.0;

/// What ingest rejected, by cause.
#[derive(Debug, Clone, Copy, Default, Serialize, PartialEq, Eq)]
pub struct IngestCounters {
    pub imu_received: u64,
    pub imu_published: u64,
    /// Samples dropped whole: time going backwards or repeated.
    pub imu_time_rejected: u64,
    /// Sensor fields marked invalid (NaN, ±inf, out of range).
    pub gyro_invalid: u64,
    pub accel_invalid: u64,
    pub mag_invalid: u64,
    pub gyro_stuck: u64,
    /// Autopilot timestamps that jumped forward by more than 3 periods.
    pub imu_time_gaps: u64,
    pub rc_received: u64,
    pub rc_invalid: u64,
    /// HIGHRES_IMU / RC_CHANNELS / HEARTBEAT from another system or component.
    pub foreign_messages: u64,
    /// RC frames whose `time_boot_ms` was on another clock than `time_usec`.
    pub rc_time_remapped: u64,
    /// LOCAL_POSITION_NED velocities received, and rejected (not finite,
    /// beyond [`VELOCITY_LIMIT_M_S`]).
    pub velocity_received: u64,
    pub velocity_invalid: u64,
}

pub struct IngestStage {
    gyro_bias: Vec3,
    accel_bias: Vec3,
    mag: MagCorrection,
    gyro_limit: f64,
    accel_limit: f64,
    mag_limit: f64,
    nominal_period_us: f64,
    arm_channel: u8,
    mode_channel: u8,
    stick_channels: [u8; 4],
    last_time_us: Option<u64>,
    last_gyro: [f32; 3],
    /// The last valid calibrated magnetometer reading: a magnetometer slower
    /// than the IMU (PX4 marks it in `fields_updated` only when fresh) is
    /// republished with MAG but not MAG_FRESH, so the estimator can hold it
    /// for `observer.mag_max_age_s` instead of dropping the correction.
    last_mag: Option<[f64; 3]>,
    same_gyro: u32,
    /// The autopilot's last valid velocity (NED, m/s), attached to every
    /// IMU sample; `velocity_fresh`/`velocity_rejected`: news for the next.
    velocity: Option<[f64; 3]>,
    velocity_fresh: bool,
    velocity_rejected: bool,
    imu_seq: u64,
    rc_seq: u64,
    /// `[calibration]` holds this vehicle's values (not all zero/identity):
    /// the IMU samples carry CALIBRATED.
    calibrated: bool,
    /// The autopilot's latest HEARTBEAT said armed (`autopilot_known`: one came).
    autopilot_armed: bool,
    autopilot_known: bool,
    /// `link.target_system/component` (0: any) and the autopilot locked onto.
    target: (u8, u8),
    locked: Option<(u8, u8)>,
    /// Newest published IMU time and its reception (the RC clock check).
    last_imu: Option<(u64, u64)>,
    /// The autopilot (its HEARTBEAT) is ArduPilot: see [`ARDUPILOT_MAG_PER_GAUSS`].
    ardupilot: bool,
    pub counters: IngestCounters,
}

/// ArduPilot's HIGHRES_IMU carries the magnetometer ×10⁶ gauss (its
/// GCS_MAVLINK::send_highres_imu multiplies the milligauss field by 1000
/// and labels it gauss); RAW_IMU / SCALED_IMU carry milligauss.
pub const ARDUPILOT_MAG_PER_GAUSS: f64 = 1e6;

/// A raw HIGHRES_IMU field this large is not gauss (Earth's field is
/// 0.25–0.65 G): from ArduPilot it is the ×10⁶ field.
const NOT_GAUSS: f64 = 1e3;

fn finite_within(v: &[f32; 3], limit: f64) -> bool {
    v.iter()
        .all(|x| x.is_finite() && (*x as f64).abs() <= limit)
}

/// The calibrated value too: a published valid field is within the limit
/// the estimator applies (a raw reading at the edge of the range can leave it
/// after the bias or (4.17)).
fn within(v: &Vec3, limit: f64) -> bool {
    v.iter().all(|x| x.is_finite() && x.abs() <= limit)
}

fn vec3(v: &[f32; 3]) -> Vec3 {
    Vec3::new(v[0] as f64, v[1] as f64, v[2] as f64)
}

impl IngestStage {
    pub fn new(c: &Config) -> Result<Self, String> {
        let cal = &c.calibration;
        let e = &c.estimator;
        Ok(Self {
            gyro_bias: Vec3::from(cal.gyro_bias_rad_s),
            accel_bias: Vec3::from(cal.accel_bias_m_s2),
            mag: MagCorrection::from_config(cal).map_err(|e| e.to_string())?,
            gyro_limit: e.gyro_limit_rad_s,
            accel_limit: e.accel_limit_m_s2,
            mag_limit: e.mag_limit_gauss,
            nominal_period_us: 1e6 / c.pipeline.imu_rate_hz,
            arm_channel: c.rc.arm_channel,
            mode_channel: c.rc.mode_channel,
            stick_channels: [
                c.rc.roll.channel,
                c.rc.pitch.channel,
                c.rc.throttle.channel,
                c.rc.yaw.channel,
            ],
            last_time_us: None,
            last_gyro: [f32::NAN; 3],
            last_mag: None,
            same_gyro: 0,
            velocity: None,
            velocity_fresh: false,
            velocity_rejected: false,
            imu_seq: 0,
            rc_seq: 0,
            calibrated: !cal.is_identity(),
            autopilot_armed: false,
            autopilot_known: false,
            target: (c.link.target_system, c.link.target_component),
            locked: None,
            last_imu: None,
            ardupilot: false,
            counters: IngestCounters::default(),
        })
    }

    /// One HIGHRES_IMU → an [`ImuSample`] to publish, or `None` if the whole
    /// sample is refused (its time does not advance).
    pub fn imu(&mut self, f: &ImuFields, rx_ns: u64, now_ns: u64) -> Option<ImuSample> {
        self.counters.imu_received += 1;
        if let Some(last) = self.last_time_us {
            if f.time_usec <= last {
                self.counters.imu_time_rejected += 1;
                return None;
            }
            if (f.time_usec - last) as f64 > 3.0 * self.nominal_period_us {
                self.counters.imu_time_gaps += 1;
            }
        }
        self.last_time_us = Some(f.time_usec);

        use flight_link::messages::fields;
        let mut valid = if self.calibrated {
            imu_valid::CALIBRATED
        } else {
            0
        };
        let mut s = ImuSample {
            layout_version: LAYOUT_VERSION,
            ..ImuSample::default()
        };
        if f.fields_updated & fields::GYRO == fields::GYRO {
            let g = vec3(&f.gyro_rad_s) - self.gyro_bias;
            if !finite_within(&f.gyro_rad_s, self.gyro_limit) || !within(&g, self.gyro_limit) {
                self.counters.gyro_invalid += 1;
            } else {
                if f.gyro_rad_s == self.last_gyro {
                    self.same_gyro += 1;
                } else {
                    self.same_gyro = 0;
                }
                self.last_gyro = f.gyro_rad_s;
                if self.same_gyro >= STUCK_SAMPLES {
                    self.counters.gyro_stuck += 1;
                } else {
                    valid |= imu_valid::GYRO;
                    s.gyro_rad_s = g.into();
                }
            }
        }
        if f.fields_updated & fields::ACCEL == fields::ACCEL {
            let a = vec3(&f.accel_m_s2) - self.accel_bias;
            if finite_within(&f.accel_m_s2, self.accel_limit) && within(&a, self.accel_limit) {
                valid |= imu_valid::ACCEL;
                s.accel_m_s2 = a.into();
            } else {
                self.counters.accel_invalid += 1;
            }
        }
        if f.fields_updated & fields::MAG == fields::MAG {
            let raw = self.mag_gauss(&f.mag_gauss);
            let m = self.mag.apply(&vec3(&raw));
            if finite_within(&raw, self.mag_limit) && within(&m, self.mag_limit) {
                valid |= imu_valid::MAG | imu_valid::MAG_FRESH;
                s.mag_gauss = m.into();
                self.last_mag = Some(s.mag_gauss);
            } else {
                self.counters.mag_invalid += 1;
                self.last_mag = None;
            }
        } else if let Some(m) = self.last_mag {
            valid |= imu_valid::MAG;
            s.mag_gauss = m;
        }
        if std::mem::take(&mut self.velocity_rejected) {
            valid |= imu_valid::VELOCITY_REJECTED;
        }
        if let Some(v) = self.velocity {
            valid |= imu_valid::VELOCITY;
            if std::mem::take(&mut self.velocity_fresh) {
                valid |= imu_valid::VELOCITY_FRESH;
            }
            s.velocity_ned_m_s = v;
        }
        s.valid = valid;
        s.trace = Trace {
            imu_seq: self.imu_seq,
            sensor_time_us: f.time_usec,
            rx_ns,
            hop_ns: [now_ns, 0, 0, 0],
        };
        self.imu_seq += 1;
        self.counters.imu_published += 1;
        self.last_imu = Some((f.time_usec, rx_ns));
        Some(s)
    }

    /// HIGHRES_IMU's magnetometer in gauss: ArduPilot's ×10⁶ field
    /// scaled back (a reading already in gauss is kept, should a later
    /// ArduPilot send gauss).
    pub fn mag_gauss(&self, raw: &[f32; 3]) -> [f32; 3] {
        let norm = raw
            .iter()
            .map(|x| f64::from(*x).powi(2))
            .sum::<f64>()
            .sqrt();
        if self.ardupilot && norm > NOT_GAUSS {
            raw.map(|x| (f64::from(x) / ARDUPILOT_MAG_PER_GAUSS) as f32)
        } else {
            *raw
        }
    }

    /// The autopilot's kind, from its HEARTBEAT.
    pub fn autopilot(&mut self, autopilot: mavlink::dialects::common::MavAutopilot) {
        self.ardupilot =
            autopilot == mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA;
    }

    /// LOCAL_POSITION_NED's velocity (NED, m/s): travels with the next IMU
    /// samples (fresh on the first).
    pub fn velocity(&mut self, v_ned_m_s: [f32; 3]) {
        self.counters.velocity_received += 1;
        if finite_within(&v_ned_m_s, VELOCITY_LIMIT_M_S) {
            self.velocity = Some(v_ned_m_s.map(f64::from));
            self.velocity_fresh = true;
        } else {
            self.counters.velocity_invalid += 1;
            self.velocity = None;
            self.velocity_rejected = true;
        }
    }

    /// Whether a message from `system_id`/`component_id` is the autopilot's.
    /// `autopilot_heartbeat`: Some(true) for a HEARTBEAT of an autopilot
    /// (MAV_AUTOPILOT_* other than INVALID), Some(false) for any other
    /// HEARTBEAT, None for a data message. Not-the-target messages are counted.
    pub fn from_target(
        &mut self,
        system_id: u8,
        component_id: u8,
        autopilot_heartbeat: Option<bool>,
    ) -> bool {
        let wanted = |want: u8, got: u8| want == 0 || want == got;
        let id = (system_id, component_id);
        let ok = match self.locked {
            Some(l) => l == id,
            None => wanted(self.target.0, system_id) && wanted(self.target.1, component_id),
        } && autopilot_heartbeat != Some(false);
        if ok && autopilot_heartbeat == Some(true) && self.locked.is_none() {
            self.locked = Some(id);
        }
        if !ok {
            self.counters.foreign_messages += 1;
        }
        ok
    }

    /// The autopilot this link locked onto (None before its first HEARTBEAT).
    pub fn target(&self) -> Option<(u8, u8)> {
        self.locked
    }

    /// A new connection: the next autopilot HEARTBEAT picks the target again.
    pub fn reset_link(&mut self) {
        self.locked = None;
    }

    /// RC time on the IMU's clock: `time_boot_ms` as is, or, if it is on
    /// another clock, the IMU time at this frame's reception.
    fn rc_time_us(&mut self, time_boot_ms: u32, rx_ns: u64) -> u64 {
        let t = time_boot_ms as u64 * 1000;
        match self.last_imu {
            Some((imu_us, imu_rx)) if t.abs_diff(imu_us) > CLOCK_MISMATCH_US => {
                self.counters.rc_time_remapped += 1;
                imu_us + rx_ns.saturating_sub(imu_rx) / 1000
            }
            _ => t,
        }
    }

    /// One RC_CHANNELS → an [`RcSample`].
    pub fn rc(
        &mut self,
        channels: &[u16; 18],
        count: u8,
        rssi: u8,
        time_boot_ms: u32,
        rx_ns: u64,
        now_ns: u64,
    ) -> RcSample {
        self.counters.rc_received += 1;
        let get = |ch: u8| -> Option<u16> {
            let v = *channels.get((ch as usize).checked_sub(1)?)?;
            (800..=2200).contains(&v).then_some(v)
        };
        let sticks_ok = self.stick_channels.iter().all(|&c| get(c).is_some());
        let mut flags = 0;
        if sticks_ok && count > 0 {
            flags |= rc_flags::VALID;
        } else {
            self.counters.rc_invalid += 1;
        }
        if count == 0 {
            flags |= rc_flags::FAILSAFE;
        }
        if self.autopilot_known {
            flags |= rc_flags::AUTOPILOT_STATE_KNOWN;
        }
        if self.autopilot_armed {
            flags |= rc_flags::AUTOPILOT_ARMED;
        }
        let arm_switch = match get(self.arm_channel) {
            Some(v) if self.arm_channel > 0 => (v > 1500) as u8,
            _ => SWITCH_UNKNOWN,
        };
        let mode_switch = match get(self.mode_channel) {
            Some(v) if self.mode_channel > 0 => {
                if v < 1300 {
                    0
                } else if v < 1700 {
                    1
                } else {
                    2
                }
            }
            _ => SWITCH_UNKNOWN,
        };
        let s = RcSample {
            layout_version: LAYOUT_VERSION,
            flags,
            seq: self.rc_seq,
            sensor_time_us: self.rc_time_us(time_boot_ms, rx_ns),
            rx_ns,
            publish_ns: now_ns,
            channels_us: *channels,
            channel_count: count,
            rssi,
            arm_switch,
            mode_switch,
        };
        self.rc_seq += 1;
        s
    }

    /// The autopilot's HEARTBEAT: its arm state travels with the next RC
    /// frames (the controller tells the pilot when it disagrees).
    pub fn heartbeat(&mut self, autopilot_armed: bool) {
        self.autopilot_armed = autopilot_armed;
        self.autopilot_known = true;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use flight_link::messages::fields;

    fn stage() -> IngestStage {
        IngestStage::new(&Config::default_config()).unwrap()
    }

    fn fields_at(t: u64, gyro: [f32; 3]) -> ImuFields {
        ImuFields {
            time_usec: t,
            accel_m_s2: [0.0, 0.0, -9.81],
            gyro_rad_s: gyro,
            mag_gauss: [0.1, 0.0, 0.4],
            temperature_c: 25.0,
            fields_updated: fields::ACCEL | fields::GYRO | fields::MAG,
        }
    }

    #[test]
    fn a_slow_magnetometer_is_held_between_fresh_readings_until_one_is_bad() {
        let mut s = stage();
        let fresh = s.imu(&fields_at(1000, [0.0; 3]), 0, 0).unwrap();
        let mut f = fields_at(2000, [0.0; 3]);
        f.fields_updated = fields::ACCEL | fields::GYRO;
        let held = s.imu(&f, 0, 0).unwrap();
        assert_eq!(
            held.valid & (imu_valid::MAG | imu_valid::MAG_FRESH),
            imu_valid::MAG
        );
        assert_eq!(held.mag_gauss, fresh.mag_gauss);
        let mut bad = fields_at(3000, [0.0; 3]);
        bad.mag_gauss = [f32::NAN; 3];
        assert_eq!(s.imu(&bad, 0, 0).unwrap().valid & imu_valid::MAG, 0);
        f.time_usec = 4000;
        assert_eq!(s.imu(&f, 0, 0).unwrap().valid & imu_valid::MAG, 0);
    }

    #[test]
    fn the_autopilot_velocity_travels_fresh_then_held_and_a_bad_one_is_flagged() {
        let mut s = stage();
        let bits = |x: &ImuSample| {
            x.valid
                & (imu_valid::VELOCITY | imu_valid::VELOCITY_FRESH | imu_valid::VELOCITY_REJECTED)
        };
        assert_eq!(bits(&s.imu(&fields_at(1000, [0.0; 3]), 0, 0).unwrap()), 0);
        s.velocity([1.0, -2.0, 0.5]);
        let a = s.imu(&fields_at(2000, [0.0; 3]), 0, 0).unwrap();
        assert_eq!(bits(&a), imu_valid::VELOCITY | imu_valid::VELOCITY_FRESH);
        assert_eq!(a.velocity_ned_m_s, [1.0, -2.0, 0.5]);
        let b = s.imu(&fields_at(3000, [0.0; 3]), 0, 0).unwrap();
        assert_eq!(bits(&b), imu_valid::VELOCITY);
        assert_eq!(b.velocity_ned_m_s, [1.0, -2.0, 0.5]);
        for bad in [[f32::NAN, 0.0, 0.0], [0.0, 0.0, 1e6]] {
            s.velocity(bad);
            let c = s
                .imu(&fields_at(4000 + s.imu_seq * 1000, [0.0; 3]), 0, 0)
                .unwrap();
            assert_eq!(bits(&c), imu_valid::VELOCITY_REJECTED);
            assert_eq!(c.velocity_ned_m_s, [0.0; 3]);
        }
        assert_eq!(s.counters.velocity_received, 3);
        assert_eq!(s.counters.velocity_invalid, 2);
    }

    #[test]
    fn calibration_and_the_autopilot_arm_state_travel_with_the_samples() {
        let mut s = stage();
        let imu = s.imu(&fields_at(1000, [0.0; 3]), 0, 0).unwrap();
        assert_ne!(
            imu.valid & imu_valid::CALIBRATED,
            0,
            "default.toml is calibrated"
        );
        let mut c = Config::default_config();
        c.calibration.gyro_bias_rad_s = [0.0; 3];
        c.calibration.accel_bias_m_s2 = [0.0; 3];
        c.calibration.mag_scale = [1.0; 3];
        c.calibration.mag_misalignment_rad = [0.0; 3];
        c.calibration.mag_offset = [0.0; 3];
        let mut raw = IngestStage::new(&c).unwrap();
        let imu = raw.imu(&fields_at(1000, [0.0; 3]), 0, 0).unwrap();
        assert_eq!(imu.valid & imu_valid::CALIBRATED, 0, "nothing calibrated");
        let ch = [1500u16; 18];
        assert_eq!(
            s.rc(&ch, 8, 255, 1, 0, 0).flags & rc_flags::AUTOPILOT_ARMED,
            0
        );
        s.heartbeat(true);
        assert_ne!(
            s.rc(&ch, 8, 255, 2, 0, 0).flags & rc_flags::AUTOPILOT_ARMED,
            0
        );
        s.heartbeat(false);
        assert_eq!(
            s.rc(&ch, 8, 255, 3, 0, 0).flags & rc_flags::AUTOPILOT_ARMED,
            0
        );
    }

    #[test]
    fn a_good_sample_is_published_with_its_trace() {
        let mut s = stage();
        let out = s.imu(&fields_at(1000, [0.01, 0.02, 0.03]), 5, 6).unwrap();
        assert_eq!(out.valid & imu_valid::GYRO, imu_valid::GYRO);
        assert_eq!(out.valid & imu_valid::ACCEL, imu_valid::ACCEL);
        assert_eq!(out.valid & imu_valid::MAG_FRESH, imu_valid::MAG_FRESH);
        assert_eq!(out.trace.sensor_time_us, 1000);
        assert_eq!((out.trace.rx_ns, out.trace.hop_ns[0]), (5, 6));
        assert_eq!(out.trace.imu_seq, 0);
        assert!(out.gyro_rad_s.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn bad_values_are_marked_invalid_and_counted() {
        let mut s = stage();
        let mut f = fields_at(1000, [f32::NAN, 0.0, 0.0]);
        f.accel_m_s2 = [f32::INFINITY, 0.0, 0.0];
        f.mag_gauss = [1e9, 0.0, 0.0];
        let out = s.imu(&f, 0, 0).unwrap();
        assert_eq!(
            out.valid & (imu_valid::GYRO | imu_valid::ACCEL | imu_valid::MAG),
            0
        );
        assert_eq!(
            (
                s.counters.gyro_invalid,
                s.counters.accel_invalid,
                s.counters.mag_invalid
            ),
            (1, 1, 1)
        );
        assert!(out
            .gyro_rad_s
            .iter()
            .chain(&out.accel_m_s2)
            .chain(&out.mag_gauss)
            .all(|v| v.is_finite()));
    }

    #[test]
    fn a_field_valid_after_calibration_only_is_published_valid() {
        // Raw 3.9 G is inside the 4 G range, but (4.17) scales it beyond:
        // the estimator would refuse it, so ingest marks it invalid.
        let mut s = stage();
        let mut f = fields_at(1000, [0.0; 3]);
        f.mag_gauss = [3.9, 0.0, 0.0];
        let out = s.imu(&f, 0, 0).unwrap();
        assert_eq!(out.valid & imu_valid::MAG, 0);
        assert_eq!(s.counters.mag_invalid, 1);
        // the bias moves a gyro reading at the limit past it
        let mut f = fields_at(2000, [0.0; 3]);
        f.gyro_rad_s = [-34.899, 0.0, 0.0];
        assert_eq!(s.imu(&f, 0, 0).unwrap().valid & imu_valid::GYRO, 0);
    }

    #[test]
    fn time_going_backwards_or_repeating_is_refused() {
        let mut s = stage();
        assert!(s.imu(&fields_at(2000, [0.0; 3]), 0, 0).is_some());
        assert!(s.imu(&fields_at(2000, [0.0; 3]), 0, 0).is_none());
        assert!(s.imu(&fields_at(1000, [0.0; 3]), 0, 0).is_none());
        assert_eq!(s.counters.imu_time_rejected, 2);
        assert!(s.imu(&fields_at(9000, [0.1; 3]), 0, 0).is_some());
        assert_eq!(s.counters.imu_time_gaps, 1);
    }

    #[test]
    fn a_stuck_gyro_is_detected() {
        let mut s = stage();
        let mut last = None;
        for k in 0..(STUCK_SAMPLES as u64 + 5) {
            last = s.imu(&fields_at(1000 * (k + 1), [0.1, 0.2, 0.3]), 0, 0);
        }
        assert_eq!(last.unwrap().valid & imu_valid::GYRO, 0);
        assert!(s.counters.gyro_stuck > 0);
    }

    #[test]
    fn rc_switches_and_validity() {
        let mut s = stage();
        let mut ch = [1500u16; 18];
        ch[2] = 971;
        ch[4] = 1900; // channel 5: arm switch on
        ch[5] = 1000; // channel 6: mode position 0
        let r = s.rc(&ch, 8, 200, 10, 1, 2);
        assert_eq!(r.flags & rc_flags::VALID, rc_flags::VALID);
        assert_eq!((r.arm_switch, r.mode_switch), (1, 0));
        ch[0] = 0;
        let r = s.rc(&ch, 8, 200, 10, 1, 2);
        assert_eq!(r.flags & rc_flags::VALID, 0);
        let r = s.rc(&ch, 0, 0, 10, 1, 2);
        assert_eq!(r.flags & rc_flags::FAILSAFE, rc_flags::FAILSAFE);
    }

    /// Issue 14 item 6, with frames as they come off the wire: only the
    /// configured autopilot's HIGHRES_IMU / RC_CHANNELS / HEARTBEAT count.
    #[test]
    fn frames_of_other_components_and_systems_are_counted_and_ignored() {
        use flight_link::frame::{FrameEncoder, FrameParser};
        use flight_link::messages::{self, MavMessage};
        let mut c = Config::default_config();
        c.link.target_system = 1;
        c.link.target_component = 1;
        let mut st = IngestStage::new(&c).unwrap();
        let t0 = 1_700_000_000_000_000u64; // a clock far from zero
        let imu = |t: u64| messages::highres_imu(&fields_at(t, [0.01, 0.0, 0.0]));
        let mut bytes = Vec::new();
        for (sys, comp, msg) in [
            (1, 1, messages::heartbeat_autopilot(false)),
            (1, 154, messages::heartbeat_autopilot(false)), // a gimbal claiming to be an autopilot
            (255, 190, messages::heartbeat_companion()),    // a ground station, forwarded
            (1, 1, imu(t0)),
            (1, 154, imu(t0 + 500)),
            (2, 1, imu(t0 + 700)),
            (1, 1, imu(t0 + 1000)),
            (1, 1, messages::rc_channels(5_000, &[1500; 18], 8, 255)),
            (1, 154, messages::rc_channels(5_010, &[1000; 18], 8, 255)),
        ] {
            bytes.extend_from_slice(FrameEncoder::new(sys, comp).encode(&msg));
        }
        let (mut imus, mut rcs, mut hbs) = (vec![], vec![], 0);
        let mut parser = FrameParser::new();
        parser.push(&bytes, |h, msg| match msg {
            MavMessage::HEARTBEAT(hb) => {
                let ap =
                    hb.autopilot != mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_INVALID;
                if st.from_target(h.system_id, h.component_id, Some(ap)) {
                    hbs += 1;
                }
            }
            MavMessage::HIGHRES_IMU(d) if st.from_target(h.system_id, h.component_id, None) => {
                imus.extend(st.imu(&messages::read_highres_imu(&d), 1_000_000, 0));
            }
            MavMessage::RC_CHANNELS(d) if st.from_target(h.system_id, h.component_id, None) => {
                rcs.push(st.rc(
                    &messages::read_rc_channels(&d),
                    d.chancount,
                    d.rssi,
                    d.time_boot_ms,
                    1_500_000,
                    0,
                ));
            }
            _ => {}
        });
        assert_eq!(hbs, 1);
        assert_eq!(
            imus.iter()
                .map(|s| s.trace.sensor_time_us)
                .collect::<Vec<_>>(),
            vec![t0, t0 + 1000]
        );
        assert_eq!(imus[1].trace.imu_seq, 1, "gapless");
        assert_eq!(rcs.len(), 1);
        assert_eq!(rcs[0].channels_us[0], 1500);
        assert_eq!(st.counters.foreign_messages, 5);
        assert_eq!(st.counters.imu_time_rejected, 0);
        // RC's time_boot_ms (5 s) is not on HIGHRES_IMU's UNIX clock: put on
        // the IMU clock at reception (0.5 ms after the last IMU sample).
        assert_eq!(rcs[0].sensor_time_us, t0 + 1000 + 500);
        assert_eq!(st.counters.rc_time_remapped, 1);
    }

    /// Issue 29: ArduPilot's HIGHRES_IMU field is ×10⁶ gauss.
    #[test]
    fn ardupilots_highres_magnetometer_is_scaled_to_gauss() {
        // ArduPilot applies its own compass calibration: (4.16) the identity
        let mut c = Config::default_config();
        c.calibration.mag_scale = [1.0; 3];
        c.calibration.mag_misalignment_rad = [0.0; 3];
        c.calibration.mag_offset = [1e-6, 0.0, 0.0];
        let mut st = IngestStage::new(&c).unwrap();
        let mut f = fields_at(1_000, [0.0; 3]);
        f.mag_gauss = [231_000.0, 49_000.0, -530_000.0];
        f.fields_updated |= fields::MAG;
        let s = st.imu(&f, 0, 0).unwrap();
        assert_eq!(s.valid & imu_valid::MAG_FRESH, 0, "not gauss: refused");
        st.autopilot(mavlink::dialects::common::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA);
        f.time_usec += 1_000;
        let s = st.imu(&f, 0, 0).unwrap();
        assert_ne!(s.valid & imu_valid::MAG_FRESH, 0);
        let n = s.mag_gauss.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!((n - 0.58).abs() < 0.05, "{:?}", s.mag_gauss);
        // a field in gauss from ArduPilot stays as it is
        f.mag_gauss = [0.231, 0.049, -0.53];
        f.time_usec += 1_000;
        let s = st.imu(&f, 0, 0).unwrap();
        assert!((s.mag_gauss[2] + 0.53).abs() < 0.05, "{:?}", s.mag_gauss);
    }

    #[test]
    fn with_any_target_the_first_autopilot_heartbeat_picks_it() {
        let mut c = Config::default_config();
        c.link.target_system = 0;
        c.link.target_component = 0;
        let mut st = IngestStage::new(&c).unwrap();
        assert!(st.from_target(1, 1, None), "before any HEARTBEAT: accepted");
        assert!(!st.from_target(255, 190, Some(false)), "not an autopilot");
        assert!(st.from_target(1, 1, Some(true)));
        assert_eq!(st.target(), Some((1, 1)));
        assert!(!st.from_target(1, 154, None));
        assert!(!st.from_target(2, 1, Some(true)));
        st.reset_link();
        assert!(st.from_target(2, 1, Some(true)), "a new link locks again");
    }

    #[test]
    fn clocks_that_do_not_start_at_zero_and_a_stream_raised_later() {
        let mut st = stage();
        // boot clock at one hour, RC on the same clock: kept as is
        let t0 = 3_600_000_000u64;
        let mut published = 0;
        // the autopilot's default 50 Hz for 1 s, then 1 kHz once asked
        let mut t = t0;
        for _ in 0..50 {
            published += st.imu(&fields_at(t, [0.0; 3]), 0, 0).is_some() as u32;
            t += 20_000;
        }
        for _ in 0..1000 {
            published += st.imu(&fields_at(t, [0.0; 3]), 0, 0).is_some() as u32;
            t += 1000;
        }
        assert_eq!(published, 1050, "{:?}", st.counters);
        assert_eq!(st.counters.imu_time_rejected, 0);
        // the slow stream's 20 ms steps are gaps of a 1 kHz stream (counted), not errors
        assert_eq!(st.counters.imu_time_gaps, 50);
        let rc = st.rc(&[1500; 18], 8, 255, (t / 1000) as u32, 0, 0);
        assert_eq!(rc.sensor_time_us, t / 1000 * 1000);
        assert_eq!(st.counters.rc_time_remapped, 0);
    }
}
