//! The MAVLink messages this stack exchanges with an autopilot, built and
//! read in one place so the simulated Pixhawk and the pipeline agree.
//!
//! Motor commands travel either as
//! - `SET_ACTUATOR_CONTROL_TARGET` (PX4 ≤ v1.13 offboard): `controls[i]` in
//!   [−1, 1] maps linearly onto [PWM_min, PWM_max] of output i (a
//!   pass-through mixer on the chosen group; docs/deployment.md), or
//! - `RC_CHANNELS_OVERRIDE` (ArduPilot, SERVO1..4_FUNCTION = RCIN9..RCIN12):
//!   `chan9..chan12` are the motor PWMs in µs themselves.

use mavlink::dialects::common::*;

pub use mavlink::dialects::common::MavMessage;

/// PX4's default actuator-control group for offboard motor pass-through.
pub const ACTUATOR_GROUP: u8 = 0;

/// `fields_updated` bits of HIGHRES_IMU.
pub mod fields {
    pub const ACCEL: u16 = 0b111;
    pub const GYRO: u16 = 0b111 << 3;
    pub const MAG: u16 = 0b111 << 6;
    pub const TEMPERATURE: u16 = 1 << 12;
}

/// PX4's main modes (custom_mode bits 16–23; sub mode in 24–31).
pub mod px4_mode {
    pub const MANUAL: u8 = 1;
    pub const OFFBOARD: u8 = 6;
    /// The main mode of a PX4 HEARTBEAT's `custom_mode`.
    pub fn main_mode(custom_mode: u32) -> u8 {
        ((custom_mode >> 16) & 0xff) as u8
    }
}

/// ArduPilot Copter's GUIDED_NOGPS mode number (attitude/rate targets without GPS).
pub const ARDUPILOT_GUIDED_NOGPS: u32 = 20;

pub fn heartbeat_autopilot(armed: bool) -> MavMessage {
    heartbeat_px4(armed, px4_mode::OFFBOARD)
}

/// A PX4 HEARTBEAT in main mode `main_mode` ([`px4_mode`]).
pub fn heartbeat_px4(armed: bool, main_mode: u8) -> MavMessage {
    let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: (main_mode as u32) << 16,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: base,
        system_status: if armed {
            MavState::MAV_STATE_ACTIVE
        } else {
            MavState::MAV_STATE_STANDBY
        },
        mavlink_version: 3,
    })
}

pub fn heartbeat_companion() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// Whether a HEARTBEAT reports the vehicle armed.
pub fn heartbeat_armed(h: &HEARTBEAT_DATA) -> bool {
    h.base_mode
        .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
}

/// One IMU measurement as PX4 sends it (FRD body frame, specific force).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ImuFields {
    pub time_usec: u64,
    pub accel_m_s2: [f32; 3],
    pub gyro_rad_s: [f32; 3],
    pub mag_gauss: [f32; 3],
    pub temperature_c: f32,
    pub fields_updated: u16,
}

pub fn highres_imu(f: &ImuFields) -> MavMessage {
    MavMessage::HIGHRES_IMU(HIGHRES_IMU_DATA {
        time_usec: f.time_usec,
        xacc: f.accel_m_s2[0],
        yacc: f.accel_m_s2[1],
        zacc: f.accel_m_s2[2],
        xgyro: f.gyro_rad_s[0],
        ygyro: f.gyro_rad_s[1],
        zgyro: f.gyro_rad_s[2],
        xmag: f.mag_gauss[0],
        ymag: f.mag_gauss[1],
        zmag: f.mag_gauss[2],
        abs_pressure: 0.0,
        diff_pressure: 0.0,
        pressure_alt: 0.0,
        temperature: f.temperature_c,
        fields_updated: HighresImuUpdatedFlags::from_bits_truncate(f.fields_updated),
        id: 0,
    })
}

pub fn read_highres_imu(d: &HIGHRES_IMU_DATA) -> ImuFields {
    ImuFields {
        time_usec: d.time_usec,
        accel_m_s2: [d.xacc, d.yacc, d.zacc],
        gyro_rad_s: [d.xgyro, d.ygyro, d.zgyro],
        mag_gauss: [d.xmag, d.ymag, d.zmag],
        temperature_c: d.temperature,
        fields_updated: d.fields_updated.bits(),
    }
}

pub fn rc_channels(time_boot_ms: u32, ch: &[u16; 18], count: u8, rssi: u8) -> MavMessage {
    MavMessage::RC_CHANNELS(RC_CHANNELS_DATA {
        time_boot_ms,
        chan1_raw: ch[0],
        chan2_raw: ch[1],
        chan3_raw: ch[2],
        chan4_raw: ch[3],
        chan5_raw: ch[4],
        chan6_raw: ch[5],
        chan7_raw: ch[6],
        chan8_raw: ch[7],
        chan9_raw: ch[8],
        chan10_raw: ch[9],
        chan11_raw: ch[10],
        chan12_raw: ch[11],
        chan13_raw: ch[12],
        chan14_raw: ch[13],
        chan15_raw: ch[14],
        chan16_raw: ch[15],
        chan17_raw: ch[16],
        chan18_raw: ch[17],
        chancount: count,
        rssi,
    })
}

/// Channels 1–18 of RC_CHANNELS (µs; 0 or 65535 = not received).
pub fn read_rc_channels(d: &RC_CHANNELS_DATA) -> [u16; 18] {
    [
        d.chan1_raw,
        d.chan2_raw,
        d.chan3_raw,
        d.chan4_raw,
        d.chan5_raw,
        d.chan6_raw,
        d.chan7_raw,
        d.chan8_raw,
        d.chan9_raw,
        d.chan10_raw,
        d.chan11_raw,
        d.chan12_raw,
        d.chan13_raw,
        d.chan14_raw,
        d.chan15_raw,
        d.chan16_raw,
        d.chan17_raw,
        d.chan18_raw,
    ]
}

pub fn servo_output_raw(time_usec: u32, pwm: &[u16; 8]) -> MavMessage {
    MavMessage::SERVO_OUTPUT_RAW(SERVO_OUTPUT_RAW_DATA {
        time_usec,
        servo1_raw: pwm[0],
        servo2_raw: pwm[1],
        servo3_raw: pwm[2],
        servo4_raw: pwm[3],
        servo5_raw: pwm[4],
        servo6_raw: pwm[5],
        servo7_raw: pwm[6],
        servo8_raw: pwm[7],
        port: 0,
        ..Default::default()
    })
}

/// LOCAL_POSITION_NED: the autopilot's position and velocity estimate (NED).
pub fn local_position_ned(
    time_boot_ms: u32,
    position_m: [f32; 3],
    velocity_m_s: [f32; 3],
) -> MavMessage {
    MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
        time_boot_ms,
        x: position_m[0],
        y: position_m[1],
        z: position_m[2],
        vx: velocity_m_s[0],
        vy: velocity_m_s[1],
        vz: velocity_m_s[2],
    })
}

pub fn read_servo_output_raw(d: &SERVO_OUTPUT_RAW_DATA) -> [u16; 8] {
    [
        d.servo1_raw,
        d.servo2_raw,
        d.servo3_raw,
        d.servo4_raw,
        d.servo5_raw,
        d.servo6_raw,
        d.servo7_raw,
        d.servo8_raw,
    ]
}

pub fn statustext(severity: MavSeverity, text: &str) -> MavMessage {
    // 50 characters fit one STATUSTEXT; longer texts are cut (no chunking).
    let mut bytes = [0u8; 50];
    let t = text.as_bytes();
    let n = t.len().min(50);
    bytes[..n].copy_from_slice(&t[..n]);
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity,
        text: bytes.into(),
        id: 0,
        chunk_seq: 0,
    })
}

pub fn statustext_str(d: &STATUSTEXT_DATA) -> String {
    let bytes: &[u8] = &d.text[..];
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

/// MAV_CMD `n` by its name (its number where this dialect has none).
pub fn command_name(n: u32) -> String {
    use num_traits::FromPrimitive;
    MavCmd::from_u32(n).map_or_else(|| format!("MAV_CMD {n}"), |c| format!("{c:?}"))
}

/// MAV_RESULT `n` by its name (its number where this dialect has none).
pub fn result_name(n: u32) -> String {
    use num_traits::FromPrimitive;
    mavlink::dialects::common::MavResult::from_u32(n)
        .map_or_else(|| format!("MAV_RESULT {n}"), |r| format!("{r:?}"))
}

/// PWM (µs) → actuator control in [−1, 1] for the PX4 pass-through mixer.
pub fn pwm_to_control(pwm_us: u16, min_us: u16, max_us: u16) -> f32 {
    let span = (max_us.saturating_sub(min_us)).max(1) as f32;
    (2.0 * (pwm_us.clamp(min_us, max_us) - min_us) as f32 / span - 1.0).clamp(-1.0, 1.0)
}

/// Actuator control in [−1, 1] → PWM (µs); NaN → `min_us`.
pub fn control_to_pwm(control: f32, min_us: u16, max_us: u16) -> u16 {
    if !control.is_finite() {
        return min_us;
    }
    let c = control.clamp(-1.0, 1.0);
    let span = max_us.saturating_sub(min_us) as f32;
    (min_us as f32 + 0.5 * (c + 1.0) * span).round() as u16
}

/// The PX4 ≤ v1.13 offboard motor command. `time_usec` carries the IMU
/// sample time the command descends from (the sim's lockstep matches it).
pub fn set_actuator_control_target(
    time_usec: u64,
    pwm_us: &[u16; 4],
    min_us: u16,
    max_us: u16,
    target_system: u8,
    target_component: u8,
) -> MavMessage {
    let mut controls = [0.0f32; 8];
    for (c, p) in controls.iter_mut().zip(pwm_us) {
        *c = pwm_to_control(*p, min_us, max_us);
    }
    MavMessage::SET_ACTUATOR_CONTROL_TARGET(SET_ACTUATOR_CONTROL_TARGET_DATA {
        time_usec,
        controls,
        group_mlx: ACTUATOR_GROUP,
        target_system,
        target_component,
    })
}

/// The ArduPilot RC-passthrough motor command: channels 9–12 = motor PWM.
pub fn rc_channels_override(
    pwm_us: &[u16; 4],
    target_system: u8,
    target_component: u8,
) -> MavMessage {
    // Motors on channels 9–12 (SERVO1..4_FUNCTION = RCIN9..RCIN12): when an
    // override expires, those fall back to receiver channels a transmitter
    // does not drive (no pulse: the ESCs stop), not to the pilot's sticks
    // on 1–4. Channels 1–8 are left to the transmitter (65535 = ignore).
    MavMessage::RC_CHANNELS_OVERRIDE(RC_CHANNELS_OVERRIDE_DATA {
        chan1_raw: u16::MAX,
        chan2_raw: u16::MAX,
        chan3_raw: u16::MAX,
        chan4_raw: u16::MAX,
        chan5_raw: u16::MAX,
        chan6_raw: u16::MAX,
        chan7_raw: u16::MAX,
        chan8_raw: u16::MAX,
        chan9_raw: pwm_us[0],
        chan10_raw: pwm_us[1],
        chan11_raw: pwm_us[2],
        chan12_raw: pwm_us[3],
        target_system,
        target_component,
        ..Default::default()
    })
}

/// The PX4 v1.14+ / ArduPilot GUIDED_NOGPS command of the `px4_rates`
/// backend: body rates (rad/s, FRD) and normalised thrust, attitude ignored.
/// `time_boot_ms` carries the IMU sample time the command descends from.
pub fn set_attitude_target_rates(
    time_boot_ms: u32,
    rate_rad_s: [f32; 3],
    thrust: f32,
    target_system: u8,
    target_component: u8,
) -> MavMessage {
    MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        time_boot_ms,
        q: [1.0, 0.0, 0.0, 0.0],
        body_roll_rate: rate_rad_s[0],
        body_pitch_rate: rate_rad_s[1],
        body_yaw_rate: rate_rad_s[2],
        thrust,
        target_system,
        target_component,
        type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
        thrust_body: [0.0; 3],
    })
}

/// MAV_CMD_DO_SET_MODE with a custom mode: PX4 `main_mode` ([`px4_mode`],
/// param2) or ArduPilot's mode number (param2).
pub fn do_set_mode(custom_mode: u32, target_system: u8, target_component: u8) -> MavMessage {
    command_long(
        MavCmd::MAV_CMD_DO_SET_MODE,
        [
            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as f32,
            custom_mode as f32,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        ],
        target_system,
        target_component,
    )
}

pub fn command_long(
    command: MavCmd,
    params: [f32; 7],
    target_system: u8,
    target_component: u8,
) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: params[0],
        param2: params[1],
        param3: params[2],
        param4: params[3],
        param5: params[4],
        param6: params[5],
        param7: params[6],
        command,
        target_system,
        target_component,
        confirmation: 0,
    })
}

/// MAV_CMD_SET_MESSAGE_INTERVAL for message `id` at `rate_hz` (0 = stop).
pub fn set_message_interval(
    id: u32,
    rate_hz: f64,
    target_system: u8,
    target_component: u8,
) -> MavMessage {
    let interval_us = if rate_hz > 0.0 {
        (1e6 / rate_hz).round() as f32
    } else {
        -1.0
    };
    command_long(
        MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
        [id as f32, interval_us, 0.0, 0.0, 0.0, 0.0, 0.0],
        target_system,
        target_component,
    )
}

pub fn command_ack(
    command: MavCmd,
    result: MavResult,
    target_system: u8,
    target_component: u8,
) -> MavMessage {
    MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
        command,
        result,
        progress: 0,
        result_param2: 0,
        target_system,
        target_component,
    })
}

/// TIMESYNC request (`tc1 = 0`) or answer.
pub fn timesync(tc1: i64, ts1: i64) -> MavMessage {
    MavMessage::TIMESYNC(TIMESYNC_DATA {
        tc1,
        ts1,
        target_system: 0,
        target_component: 0,
    })
}

/// Message ids used with SET_MESSAGE_INTERVAL.
pub mod ids {
    pub const HIGHRES_IMU: u32 = 105;
    pub const RC_CHANNELS: u32 = 65;
    pub const SERVO_OUTPUT_RAW: u32 = 36;
    pub const ATTITUDE: u32 = 30;
    pub const LOCAL_POSITION_NED: u32 = 32;
}

// ---- Ground station (the telemetry process, docs/ground-station.md) ----

/// The vehicle as a ground station sees it: a quadrotor with a generic
/// autopilot (QGroundControl then uses its generic firmware plugin: the
/// parameter editor, attitude instruments and messages work, no PX4- or
/// ArduPilot-specific assumptions). `failsafe` reports MAV_STATE_CRITICAL.
pub fn heartbeat_vehicle(armed: bool, failsafe: bool) -> MavMessage {
    let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED
        | MavModeFlag::MAV_MODE_FLAG_MANUAL_INPUT_ENABLED;
    if armed {
        base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_GENERIC,
        base_mode: base,
        system_status: if failsafe {
            MavState::MAV_STATE_CRITICAL
        } else if armed {
            MavState::MAV_STATE_ACTIVE
        } else {
            MavState::MAV_STATE_STANDBY
        },
        mavlink_version: 3,
    })
}

/// MAV_COMP_ID_AUTOPILOT1: the component a ground station takes for the
/// vehicle itself.
pub const COMP_ID_AUTOPILOT1: u8 = 1;

/// The ground-station link's HEARTBEAT as component `component_id`: the
/// vehicle ([`heartbeat_vehicle`]) as component 1, where the telemetry is
/// the only vehicle the station sees (the simulated flight); otherwise an
/// onboard computer beside the autopilot (MAV_TYPE_ONBOARD_CONTROLLER,
/// MAV_AUTOPILOT_INVALID), so that a station beside a real autopilot never
/// sees two autopilots. Both report the arm state and a failsafe.
pub fn heartbeat_gcs_link(component_id: u8, armed: bool, failsafe: bool) -> MavMessage {
    if component_id == COMP_ID_AUTOPILOT1 {
        return heartbeat_vehicle(armed, failsafe);
    }
    let mut base = MavModeFlag::empty();
    if armed {
        base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: base,
        system_status: if failsafe {
            MavState::MAV_STATE_CRITICAL
        } else {
            MavState::MAV_STATE_ACTIVE
        },
        mavlink_version: 3,
    })
}

/// ATTITUDE: roll, pitch, yaw (2.10) and the body rates, rad and rad/s.
pub fn attitude(time_boot_ms: u32, euler_rad: &[f64; 3], rate_rad_s: &[f64; 3]) -> MavMessage {
    MavMessage::ATTITUDE(ATTITUDE_DATA {
        time_boot_ms,
        roll: euler_rad[0] as f32,
        pitch: euler_rad[1] as f32,
        yaw: euler_rad[2] as f32,
        rollspeed: rate_rad_s[0] as f32,
        pitchspeed: rate_rad_s[1] as f32,
        yawspeed: rate_rad_s[2] as f32,
    })
}

/// ATTITUDE_QUATERNION: Q = [η, q] scalar first, body → NED, as MAVLink's
/// q1..q4 (w, x, y, z).
pub fn attitude_quaternion(time_boot_ms: u32, q: &[f64; 4], rate_rad_s: &[f64; 3]) -> MavMessage {
    MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
        time_boot_ms,
        q1: q[0] as f32,
        q2: q[1] as f32,
        q3: q[2] as f32,
        q4: q[3] as f32,
        rollspeed: rate_rad_s[0] as f32,
        pitchspeed: rate_rad_s[1] as f32,
        yawspeed: rate_rad_s[2] as f32,
        repr_offset_q: [0.0; 4],
    })
}

/// ATTITUDE_TARGET: Q_d and the collective thrust normalised to [0, 1]
/// (𝒯 / 4bϖ_max²); the body-rate fields are marked ignored.
pub fn attitude_target(time_boot_ms: u32, q_desired: &[f64; 4], thrust_01: f64) -> MavMessage {
    MavMessage::ATTITUDE_TARGET(ATTITUDE_TARGET_DATA {
        time_boot_ms,
        q: q_desired.map(|v| v as f32),
        body_roll_rate: 0.0,
        body_pitch_rate: 0.0,
        body_yaw_rate: 0.0,
        thrust: thrust_01.clamp(0.0, 1.0) as f32,
        type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
    })
}

/// A MAVLink `param_id`: up to 16 ASCII bytes, NUL-padded (no NUL when 16 long).
pub fn param_id(name: &str) -> [u8; 16] {
    let mut id = [0u8; 16];
    let b = name.as_bytes();
    let n = b.len().min(16);
    id[..n].copy_from_slice(&b[..n]);
    id
}

/// The name in a received `param_id`.
pub fn param_id_str(id: &[u8]) -> String {
    let end = id.iter().position(|&b| b == 0).unwrap_or(id.len());
    String::from_utf8_lossy(&id[..end]).into_owned()
}

/// PARAM_VALUE of parameter `index` of `count`, a 32-bit float.
pub fn param_value(name: &str, value: f32, count: u16, index: u16) -> MavMessage {
    MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
        param_value: value,
        param_count: count,
        param_index: index,
        param_id: param_id(name).into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    })
}

pub fn param_set(name: &str, value: f32, target_system: u8, target_component: u8) -> MavMessage {
    MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: value,
        target_system,
        target_component,
        param_id: param_id(name).into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    })
}

/// STATUSTEXT for any length: MAVLink 2 chunks of 50 bytes sharing `id`
/// (ground stations join them); one unchunked message (id 0) when it fits.
pub fn statustext_chunks(severity: MavSeverity, text: &str, id: u16) -> Vec<MavMessage> {
    let bytes = text.as_bytes();
    if bytes.len() <= 50 {
        return vec![statustext(severity, text)];
    }
    // a text of exactly k·50 bytes needs an empty (NUL) chunk to end
    let chunks = bytes.len() / 50 + 1;
    (0..chunks)
        .map(|i| {
            let mut t = [0u8; 50];
            let part = &bytes[(i * 50).min(bytes.len())..((i + 1) * 50).min(bytes.len())];
            t[..part.len()].copy_from_slice(part);
            MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity,
                text: t.into(),
                id,
                chunk_seq: i as u8,
            })
        })
        .collect()
}

/// MISSION_COUNT (the vehicle has no mission: `count` 0 ends a ground
/// station's mission download at once).
pub fn mission_count(
    count: u16,
    mission_type: MavMissionType,
    target_system: u8,
    target_component: u8,
) -> MavMessage {
    MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count,
        target_system,
        target_component,
        mission_type,
        opaque_id: 0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn control_mapping_round_trips_over_the_pwm_range() {
        for p in [971u16, 1000, 1516, 2000, 2062] {
            let c = pwm_to_control(p, 971, 2062);
            assert!((-1.0..=1.0).contains(&c));
            assert_eq!(control_to_pwm(c, 971, 2062), p);
        }
        assert_eq!(pwm_to_control(5000, 971, 2062), 1.0);
        assert_eq!(control_to_pwm(f32::NAN, 971, 2062), 971);
        assert_eq!(control_to_pwm(7.0, 971, 2062), 2062);
    }

    #[test]
    fn statustext_is_cut_to_50_bytes_and_read_back() {
        let m = statustext(MavSeverity::MAV_SEVERITY_WARNING, "offboard lost");
        let MavMessage::STATUSTEXT(d) = m else {
            unreachable!()
        };
        assert_eq!(statustext_str(&d), "offboard lost");
        let long = "x".repeat(80);
        let MavMessage::STATUSTEXT(d) = statustext(MavSeverity::MAV_SEVERITY_INFO, &long) else {
            unreachable!()
        };
        assert_eq!(statustext_str(&d).len(), 50);
    }

    #[test]
    fn set_message_interval_encodes_microseconds() {
        let MavMessage::COMMAND_LONG(c) = set_message_interval(ids::HIGHRES_IMU, 1000.0, 1, 1)
        else {
            unreachable!()
        };
        assert_eq!(c.param1, 105.0);
        assert_eq!(c.param2, 1000.0);
    }

    #[test]
    fn long_statustexts_are_chunked_and_param_ids_padded() {
        let text = "y".repeat(120);
        let parts = statustext_chunks(MavSeverity::MAV_SEVERITY_WARNING, &text, 7);
        assert_eq!(parts.len(), 3);
        let mut joined = String::new();
        for (i, m) in parts.iter().enumerate() {
            let MavMessage::STATUSTEXT(d) = m else {
                unreachable!()
            };
            assert_eq!((d.id, d.chunk_seq as usize), (7, i));
            joined.push_str(&statustext_str(d));
        }
        assert_eq!(joined, text);
        assert_eq!(
            statustext_chunks(MavSeverity::MAV_SEVERITY_INFO, "short", 1).len(),
            1
        );
        assert_eq!(param_id_str(&param_id("OBS_K1")), "OBS_K1");
        assert_eq!(
            param_id_str(&param_id("ABCDEFGHIJKLMNOP")),
            "ABCDEFGHIJKLMNOP"
        );
    }
}
