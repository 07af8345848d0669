//! What ingest asks of the autopilot beyond the streams, as a pure state
//! machine (`poll` returns the next message to send):
//! - the mode for external control: PX4 OFFBOARD for the `px4_*` backends,
//!   ArduPilot GUIDED_NOGPS for `px4_rates`; requested with
//!   MAV_CMD_DO_SET_MODE only once the actuator has streamed setpoints for
//!   [`STREAM_BEFORE_MODE_US`] of autopilot time (PX4 refuses OFFBOARD
//!   without them; autopilot time, so a lockstep flight asks at the same
//!   point of its script), again every [`RETRY_NS`] while the HEARTBEAT
//!   shows another mode;
//! - `link.arm_autopilot`: MAV_CMD_COMPONENT_ARM_DISARM when the stack arms
//!   (the actuator's output turns ARMED: switch or gesture) or disarms (the
//!   pilot, or a failsafe that ended in disarm), COMMAND_ACK checked,
//!   retried up to [`MAX_TRIES`] times, every outcome reported;
//! - an autopilot that disarms on its own (HEARTBEAT armed → disarmed) or
//!   refuses to arm: the stack is told to disarm at once ([`wants_stack_disarmed`]).
//!
//! [`wants_stack_disarmed`]: AutopilotCommands::wants_stack_disarmed

use mavlink::dialects::common::{MavAutopilot, MavCmd, MavMessage, MavResult};
use serde::Serialize;

use flight_link::messages::{self, px4_mode};
use flight_settings::config::{Config, OutputBackend};

/// Setpoints must have streamed this long (autopilot time, µs) before
/// OFFBOARD is requested.
pub const STREAM_BEFORE_MODE_US: u64 = 500_000;
/// An unanswered command is sent again after this long.
pub const RETRY_NS: u64 = 500_000_000;
/// Tries per arm / disarm / mode request before giving up (and reporting).
pub const MAX_TRIES: u32 = 5;

#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct AutopilotCommandStatus {
    pub arm_commands_sent: u64,
    pub disarm_commands_sent: u64,
    pub mode_requests_sent: u64,
    pub acks_accepted: u64,
    pub acks_refused: u64,
    /// Commands given up on after [`MAX_TRIES`] without acceptance.
    pub commands_failed: u64,
    /// HEARTBEAT armed → disarmed while the stack was armed.
    pub autopilot_disarms_followed: u64,
    /// The autopilot's mode as its HEARTBEAT reports it (custom_mode).
    pub autopilot_custom_mode: u32,
    pub in_external_mode: bool,
    /// The last outcome worth telling the pilot.
    pub last_event: String,
}

/// A command waiting for its COMMAND_ACK.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Pending {
    command: MavCmd,
    /// ARM: 1, DISARM: 0; mode: the custom mode.
    param: u32,
    tries: u32,
    next_ns: u64,
}

pub struct AutopilotCommands {
    arm_autopilot: bool,
    backend: OutputBackend,
    target: (u8, u8),
    autopilot: Option<MavAutopilot>,
    autopilot_armed: Option<bool>,
    stack_armed: bool,
    /// Autopilot time (IMU `time_usec`) since which setpoints stream.
    streaming_since_us: Option<u64>,
    pending: Option<Pending>,
    /// The mode request gave up: not again until the mode changes.
    mode_given_up: bool,
    disarm_stack: bool,
    pub status: AutopilotCommandStatus,
}

impl AutopilotCommands {
    pub fn new(c: &Config) -> Self {
        Self {
            arm_autopilot: c.link.arm_autopilot,
            backend: c.actuator.backend,
            target: (c.link.target_system, c.link.target_component),
            autopilot: None,
            autopilot_armed: None,
            stack_armed: false,
            streaming_since_us: None,
            pending: None,
            mode_given_up: false,
            disarm_stack: false,
            status: AutopilotCommandStatus::default(),
        }
    }

    /// The mode this backend needs on this autopilot (None: any mode).
    fn wanted_mode(&self) -> Option<u32> {
        match (self.autopilot?, self.backend) {
            (MavAutopilot::MAV_AUTOPILOT_PX4, OutputBackend::ArdupilotRcOverride) => None,
            (MavAutopilot::MAV_AUTOPILOT_PX4, _) => Some(px4_mode::OFFBOARD as u32),
            (MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA, OutputBackend::Px4Rates) => {
                Some(messages::ARDUPILOT_GUIDED_NOGPS)
            }
            _ => None,
        }
    }

    fn in_mode(&self, custom_mode: u32, wanted: u32) -> bool {
        match self.autopilot {
            Some(MavAutopilot::MAV_AUTOPILOT_PX4) => {
                px4_mode::main_mode(custom_mode) as u32 == wanted
            }
            _ => custom_mode == wanted,
        }
    }

    /// The autopilot's HEARTBEAT (only the configured target's).
    pub fn heartbeat(&mut self, autopilot: MavAutopilot, custom_mode: u32, armed: bool) {
        self.autopilot = Some(autopilot);
        if self.status.autopilot_custom_mode != custom_mode {
            self.mode_given_up = false;
        }
        self.status.autopilot_custom_mode = custom_mode;
        self.status.in_external_mode = self
            .wanted_mode()
            .is_none_or(|m| self.in_mode(custom_mode, m));
        if self.autopilot_armed == Some(true) && !armed && self.stack_armed {
            // The autopilot disarmed (its kill switch, its own failsafe, a
            // ground station): the stack follows at once.
            self.disarm_stack = true;
            self.status.autopilot_disarms_followed += 1;
            self.status.last_event = "autopilot disarmed: the stack disarms too".into();
            // A pending ARM must not re-arm it.
            if self
                .pending
                .is_some_and(|p| p.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM)
            {
                self.pending = None;
            }
        }
        self.autopilot_armed = Some(armed);
        if let Some(p) = self.pending {
            let done = match p.command {
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => armed == (p.param == 1),
                MavCmd::MAV_CMD_DO_SET_MODE => self.status.in_external_mode,
                _ => false,
            };
            if done {
                self.pending = None;
            }
        }
    }

    /// The actuator's latest output: armed (the stack's decision, failsafe
    /// included) and whether setpoints are streaming; `ap_time_us`: the
    /// newest autopilot time seen.
    pub fn actuator(&mut self, armed: bool, streaming: bool, now_ns: u64, ap_time_us: u64) {
        if streaming {
            self.streaming_since_us.get_or_insert(ap_time_us);
        } else {
            self.streaming_since_us = None;
        }
        if armed == self.stack_armed {
            return;
        }
        self.stack_armed = armed;
        if !armed {
            self.disarm_stack = false;
        }
        if self.arm_autopilot && self.autopilot_armed != Some(armed) {
            self.pending = Some(Pending {
                command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                param: armed as u32,
                tries: 0,
                next_ns: now_ns,
            });
        }
    }

    /// A COMMAND_ACK from the autopilot.
    pub fn ack(&mut self, command: MavCmd, result: MavResult) {
        let Some(p) = self.pending.filter(|p| p.command == command) else {
            return;
        };
        match result {
            MavResult::MAV_RESULT_ACCEPTED => {
                self.status.acks_accepted += 1;
                self.pending = None;
                if command == MavCmd::MAV_CMD_DO_SET_MODE {
                    // Trusted until the next HEARTBEAT says otherwise (no
                    // request per frame in between).
                    self.status.in_external_mode = true;
                }
            }
            MavResult::MAV_RESULT_IN_PROGRESS => {}
            r => {
                self.status.acks_refused += 1;
                self.status.last_event = format!("autopilot refused {command:?}: {r:?}");
                // TEMPORARILY_REJECTED and the others are retried until MAX_TRIES.
                if p.tries >= MAX_TRIES {
                    self.give_up(p);
                }
            }
        }
    }

    fn give_up(&mut self, p: Pending) {
        self.pending = None;
        self.status.commands_failed += 1;
        match p.command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM if p.param == 1 => {
                // The autopilot will not arm: flying on would command idle motors.
                self.disarm_stack = true;
                self.status.last_event = format!(
                    "autopilot did not arm after {} tries: the stack disarms",
                    p.tries
                );
            }
            MavCmd::MAV_CMD_DO_SET_MODE => {
                self.mode_given_up = true;
                self.status.last_event = format!(
                    "autopilot did not enter the external-control mode after {} tries",
                    p.tries
                );
            }
            _ => {
                self.status.last_event =
                    format!("autopilot did not disarm after {} tries", p.tries);
            }
        }
    }

    /// The stack must disarm (the autopilot disarmed itself or refused to arm).
    pub fn wants_stack_disarmed(&self) -> bool {
        self.disarm_stack
    }

    /// The next command to send now (`ap_time_us`: the newest autopilot
    /// time), if any.
    pub fn poll(&mut self, now_ns: u64, ap_time_us: u64) -> Option<MavMessage> {
        if self.pending.is_none() && !self.mode_given_up {
            if let Some(m) = self.wanted_mode() {
                let streamed = self
                    .streaming_since_us
                    .is_some_and(|t| ap_time_us.saturating_sub(t) >= STREAM_BEFORE_MODE_US);
                if streamed && !self.status.in_external_mode {
                    self.pending = Some(Pending {
                        command: MavCmd::MAV_CMD_DO_SET_MODE,
                        param: m,
                        tries: 0,
                        next_ns: now_ns,
                    });
                }
            }
        }
        let mut p = self.pending?;
        if now_ns < p.next_ns {
            return None;
        }
        if p.tries >= MAX_TRIES {
            self.give_up(p);
            return None;
        }
        p.tries += 1;
        p.next_ns = now_ns + RETRY_NS;
        self.pending = Some(p);
        let (ts, tc) = self.target;
        Some(match p.command {
            MavCmd::MAV_CMD_DO_SET_MODE => {
                self.status.mode_requests_sent += 1;
                messages::do_set_mode(p.param, ts, tc)
            }
            _ => {
                if p.param == 1 {
                    self.status.arm_commands_sent += 1;
                } else {
                    self.status.disarm_commands_sent += 1;
                }
                messages::command_long(
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    [p.param as f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    ts,
                    tc,
                )
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    /// Autopilot time running with the wall clock (µs of ns).
    fn us(ns: u64) -> u64 {
        ns / 1000
    }

    fn cfg(arm: bool, backend: OutputBackend) -> Config {
        let mut c = Config::default_config();
        c.link.arm_autopilot = arm;
        c.actuator.backend = backend;
        c
    }

    fn cmd_of(m: &MavMessage) -> (MavCmd, f32, f32) {
        match m {
            MavMessage::COMMAND_LONG(c) => (c.command, c.param1, c.param2),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn offboard_is_requested_only_after_setpoints_streamed_and_retried() {
        let mut a = AutopilotCommands::new(&cfg(false, OutputBackend::Px4Rates));
        a.heartbeat(
            MavAutopilot::MAV_AUTOPILOT_PX4,
            (px4_mode::MANUAL as u32) << 16,
            false,
        );
        assert!(a.poll(0, us(0)).is_none(), "nothing streams yet");
        a.actuator(false, true, 0, us(0));
        assert!(a.poll(S / 4, us(S / 4)).is_none(), "streamed only 0.25 s");
        let m = a.poll(S, us(S)).expect("mode request");
        assert_eq!(
            cmd_of(&m),
            (MavCmd::MAV_CMD_DO_SET_MODE, 1.0, px4_mode::OFFBOARD as f32)
        );
        assert!(a.poll(S + 1, us(S + 1)).is_none(), "waits RETRY_NS");
        assert!(a.poll(S + RETRY_NS, us(S + RETRY_NS)).is_some(), "retried");
        a.ack(MavCmd::MAV_CMD_DO_SET_MODE, MavResult::MAV_RESULT_ACCEPTED);
        assert!(
            a.poll(S + RETRY_NS + 1, us(S + RETRY_NS + 1)).is_none(),
            "accepted: not again before the HEARTBEAT"
        );
        a.heartbeat(
            MavAutopilot::MAV_AUTOPILOT_PX4,
            (px4_mode::OFFBOARD as u32) << 16,
            false,
        );
        assert!(a.status.in_external_mode);
        assert!(a.poll(10 * S, us(10 * S)).is_none());
        assert_eq!(a.status.mode_requests_sent, 2);
        // ArduPilot with the RC override needs no mode
        let mut a = AutopilotCommands::new(&cfg(false, OutputBackend::ArdupilotRcOverride));
        a.heartbeat(MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA, 0, false);
        a.actuator(false, true, 0, us(0));
        assert!(a.poll(10 * S, us(10 * S)).is_none());
    }

    #[test]
    fn arm_and_disarm_follow_the_stack_with_ack_retry_and_give_up() {
        let mut a = AutopilotCommands::new(&cfg(true, OutputBackend::Px4ActuatorTarget));
        a.heartbeat(
            MavAutopilot::MAV_AUTOPILOT_PX4,
            (px4_mode::OFFBOARD as u32) << 16,
            false,
        );
        a.actuator(true, true, 0, us(0));
        let m = a.poll(0, us(0)).unwrap();
        assert_eq!(cmd_of(&m), (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0));
        a.ack(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            MavResult::MAV_RESULT_ACCEPTED,
        );
        assert!(a.poll(S, us(S)).is_none());
        a.heartbeat(
            MavAutopilot::MAV_AUTOPILOT_PX4,
            (px4_mode::OFFBOARD as u32) << 16,
            true,
        );
        // the pilot disarms: DISARM sent
        a.actuator(false, true, 2 * S, us(2 * S));
        assert_eq!(
            cmd_of(&a.poll(2 * S, us(2 * S)).unwrap()),
            (MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 0.0)
        );
        a.heartbeat(
            MavAutopilot::MAV_AUTOPILOT_PX4,
            (px4_mode::OFFBOARD as u32) << 16,
            false,
        );
        assert!(
            a.poll(3 * S, us(3 * S)).is_none(),
            "the HEARTBEAT confirmed it"
        );
        // arming refused every time: MAX_TRIES sends, then the stack is told to disarm
        a.actuator(true, true, 4 * S, us(4 * S));
        let mut sent = 0;
        for k in 0..20 {
            let t = 4 * S + k * RETRY_NS;
            if a.poll(t, us(t)).is_some() {
                sent += 1;
                a.ack(
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    MavResult::MAV_RESULT_TEMPORARILY_REJECTED,
                );
            }
        }
        assert_eq!(sent, MAX_TRIES);
        assert!(a.wants_stack_disarmed());
        assert_eq!(a.status.commands_failed, 1);
        assert!(
            a.status.last_event.contains("did not arm"),
            "{}",
            a.status.last_event
        );
        a.actuator(false, true, 20 * S, us(20 * S));
        assert!(!a.wants_stack_disarmed());
    }

    #[test]
    fn an_autopilot_side_disarm_is_followed_without_arm_commands_too() {
        let mut a = AutopilotCommands::new(&cfg(false, OutputBackend::Px4ActuatorTarget));
        let hb = |a: &mut AutopilotCommands, armed| {
            a.heartbeat(
                MavAutopilot::MAV_AUTOPILOT_PX4,
                (px4_mode::OFFBOARD as u32) << 16,
                armed,
            )
        };
        hb(&mut a, false);
        a.actuator(true, true, 0, us(0));
        // the autopilot's HEARTBEAT still says disarmed: no edge, nothing to follow
        hb(&mut a, false);
        assert!(!a.wants_stack_disarmed());
        hb(&mut a, true);
        hb(&mut a, false);
        assert!(a.wants_stack_disarmed());
        assert_eq!(a.status.autopilot_disarms_followed, 1);
        assert!(
            a.poll(S, us(S)).is_none(),
            "no commands without link.arm_autopilot"
        );
    }
}
