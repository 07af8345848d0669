//! The frames the endpoint accepts, handled as PX4 (or, for RC override,
//! ArduPilot) does: the motor commands of each `actuator.backend`,
//! COMMAND_LONG (SET_MESSAGE_INTERVAL, arming, mode changes) and TIMESYNC.

use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavCmd, MavMessage, MavResult, MavSeverity, COMMAND_LONG_DATA,
    RC_CHANNELS_OVERRIDE_DATA, SET_ACTUATOR_CONTROL_TARGET_DATA, SET_ATTITUDE_TARGET_DATA,
};

use super::endpoint::Endpoint;
use crate::common::log;
use flight_link::messages::{self, ids};
use flight_settings::config::{AutopilotFirmware, OutputBackend};
use flight_sim::px4_rate::RateSetpoint;

impl Endpoint {
    /// One frame from `sender_system_id`; the answer to send, if any.
    pub(super) fn handle(
        &mut self,
        sender_system_id: u8,
        msg: MavMessage,
        now_ns: u64,
        sim_time_us: u64,
    ) -> Option<MavMessage> {
        match msg {
            MavMessage::SET_ACTUATOR_CONTROL_TARGET(_)
                if self.firmware == AutopilotFirmware::Px4V1_14 =>
            {
                self.drop_actuator_target();
                None
            }
            MavMessage::SET_ATTITUDE_TARGET(d) => {
                self.attitude_target(&d, now_ns, sim_time_us);
                None
            }
            MavMessage::SET_ACTUATOR_CONTROL_TARGET(d) => {
                self.actuator_target(&d, now_ns, sim_time_us);
                None
            }
            MavMessage::RC_CHANNELS_OVERRIDE(d) => {
                self.rc_override(sender_system_id, &d, now_ns, sim_time_us);
                None
            }
            MavMessage::COMMAND_LONG(c) => Some(self.command_long(&c, now_ns, sim_time_us)),
            MavMessage::TIMESYNC(t) => {
                // A request (tc1 = 0) is answered with our clock, PX4-style (ns).
                // On the clock of HIGHRES_IMU.time_usec (boot time + simulation time).
                let now_us = self.status.clock_base_us + sim_time_us;
                (t.tc1 == 0).then(|| messages::timesync(now_us as i64 * 1000, t.ts1))
            }
            MavMessage::HEARTBEAT(_) => {
                self.companion_seen = true;
                None
            }
            _ => None,
        }
    }

    /// PX4 v1.14 removed the handler: the message is dropped, no ACK, no text.
    fn drop_actuator_target(&mut self) {
        if self.status.actuator_targets_dropped == 0 {
            log(
                "sim",
                "SET_ACTUATOR_CONTROL_TARGET dropped: PX4 v1.14 has no handler for it",
            );
        }
        self.status.actuator_targets_dropped += 1;
        self.status.commands_ignored += 1;
    }

    /// SET_ATTITUDE_TARGET body rates for the autopilot's rate loop (`px4_rates`).
    fn attitude_target(&mut self, d: &SET_ATTITUDE_TARGET_DATA, now_ns: u64, sim_time_us: u64) {
        let rates_only = d
            .type_mask
            .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE);
        if self.backend != OutputBackend::Px4Rates || !rates_only {
            self.status.commands_ignored += 1;
            return;
        }
        self.rate_sp = RateSetpoint {
            rate_rad_s: [d.body_roll_rate, d.body_pitch_rate, d.body_yaw_rate].map(f64::from),
            thrust: f64::from(d.thrust),
        };
        self.note_command(now_ns, sim_time_us);
    }

    /// SET_ACTUATOR_CONTROL_TARGET: normalised controls to PWM (`px4_actuator_target`).
    fn actuator_target(
        &mut self,
        d: &SET_ACTUATOR_CONTROL_TARGET_DATA,
        now_ns: u64,
        sim_time_us: u64,
    ) {
        if self.backend != OutputBackend::Px4ActuatorTarget
            || d.group_mlx != messages::ACTUATOR_GROUP
        {
            self.status.commands_ignored += 1;
            return;
        }
        for (p, c) in self.pwm_cmd.iter_mut().zip(d.controls) {
            *p = messages::control_to_pwm(c, self.pwm_min, self.pwm_max);
        }
        self.last_cmd_time_usec = d.time_usec;
        self.note_command(now_ns, sim_time_us);
    }

    /// RC_CHANNELS_OVERRIDE as ArduPilot takes it (`ardupilot_rc_override`):
    /// only from SYSID_MYGCS.
    fn rc_override(
        &mut self,
        sender_system_id: u8,
        d: &RC_CHANNELS_OVERRIDE_DATA,
        now_ns: u64,
        sim_time_us: u64,
    ) {
        if self.backend != OutputBackend::ArdupilotRcOverride {
            self.status.commands_ignored += 1;
            return;
        }
        if sender_system_id != self.gcs_system_id {
            // ArduPilot ignores overrides from anyone but its GCS, silently.
            if self.status.overrides_refused_sysid == 0 {
                log(
                    "sim",
                    &format!(
                        "RC_CHANNELS_OVERRIDE from system {sender_system_id} ignored: SYSID_MYGCS is {}",
                        self.gcs_system_id
                    ),
                );
            }
            self.status.overrides_refused_sysid += 1;
            self.status.commands_ignored += 1;
            return;
        }
        // SERVO1..4_FUNCTION = RCIN9..RCIN12 (messages::rc_channels_override).
        for (p, v) in
            self.pwm_cmd
                .iter_mut()
                .zip([d.chan9_raw, d.chan10_raw, d.chan11_raw, d.chan12_raw])
        {
            // 0 = release, 65535 = ignore (ArduPilot): keep the previous value.
            if v != 0 && v != u16::MAX {
                *p = v;
            }
        }
        self.note_command(now_ns, sim_time_us);
    }

    /// COMMAND_LONG, answered with a COMMAND_ACK.
    fn command_long(&mut self, c: &COMMAND_LONG_DATA, now_ns: u64, sim_time_us: u64) -> MavMessage {
        let result = match c.command {
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => self.set_interval(c.param1 as u32, c.param2),
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                self.status.arm_commands += 1;
                self.ap_armed = c.param1 >= 0.5;
                MavResult::MAV_RESULT_ACCEPTED
            }
            MavCmd::MAV_CMD_DO_SET_MODE => {
                // param2: PX4 main mode (custom mode enabled in param1)
                self.set_mode(
                    c.param2.round().clamp(0.0, 255.0) as u8,
                    sim_time_us,
                    now_ns,
                )
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        };
        messages::command_ack(c.command, result, 0, 0)
    }

    /// A mode change (PX4 main mode). OFFBOARD needs setpoints that arrived
    /// within the last 0.5 s, as PX4 requires.
    fn set_mode(&mut self, main: u8, sim_time_us: u64, now_ns: u64) -> MavResult {
        use messages::px4_mode;
        if !(1..=8).contains(&main) {
            return MavResult::MAV_RESULT_DENIED;
        }
        if main == px4_mode::OFFBOARD {
            let fresh = self
                .last_cmd_sim_us
                .is_some_and(|t| sim_time_us.saturating_sub(t) <= 500_000);
            if !fresh {
                self.status.mode_changes_refused += 1;
                self.statustext(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    "Switching to Offboard rejected: no offboard signal",
                    now_ns,
                );
                return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
            }
        }
        if main != self.mode {
            self.mode = main;
            self.status.px4_main_mode = main;
            let text = if main == px4_mode::OFFBOARD {
                "Mode: Offboard"
            } else {
                "Mode changed"
            };
            self.statustext(MavSeverity::MAV_SEVERITY_INFO, text, now_ns);
        }
        MavResult::MAV_RESULT_ACCEPTED
    }

    /// SET_MESSAGE_INTERVAL for the IMU, RC, servo and velocity streams.
    fn set_interval(&mut self, id: u32, interval_us: f32) -> MavResult {
        // interval 0 = default rate, −1 = off (MAVLink).
        let period_us = |default_us: u64| -> Option<u64> {
            if interval_us < -0.5 {
                Some(u64::MAX)
            } else if interval_us.abs() < 0.5 {
                Some(default_us)
            } else if interval_us.is_finite() && interval_us >= 100.0 {
                Some(interval_us as u64)
            } else {
                None
            }
        };
        match id {
            ids::HIGHRES_IMU => {
                match period_us(self.status.imu_interval_us * self.imu_default_decimation as u64) {
                    Some(u64::MAX) => {
                        self.imu_interval_requested = true;
                        self.imu_decimation = 0;
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    Some(p) => {
                        // Like PX4, the stream runs at the sensor rate at most.
                        self.imu_interval_requested = true;
                        self.imu_decimation =
                            ((p as f64 / self.status.imu_interval_us as f64).round() as u32).max(1);
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    None => MavResult::MAV_RESULT_DENIED,
                }
            }
            ids::RC_CHANNELS => match period_us(self.rc_default_period_us) {
                Some(p) => {
                    self.rc_period_us = p;
                    MavResult::MAV_RESULT_ACCEPTED
                }
                None => MavResult::MAV_RESULT_DENIED,
            },
            ids::SERVO_OUTPUT_RAW => match period_us(self.servo_default_period_us) {
                Some(p) => {
                    self.servo_period_us = p;
                    MavResult::MAV_RESULT_ACCEPTED
                }
                None => MavResult::MAV_RESULT_DENIED,
            },
            // off by default (0 asks for the default: off too)
            ids::LOCAL_POSITION_NED => match period_us(u64::MAX) {
                Some(p) => {
                    self.velocity_period_us = p;
                    MavResult::MAV_RESULT_ACCEPTED
                }
                None => MavResult::MAV_RESULT_DENIED,
            },
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }
}
