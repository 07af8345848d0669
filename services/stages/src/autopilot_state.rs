//! The autopilot's state as ingest sees it ([`AutopilotState`]): its
//! HEARTBEAT's mode, state and armed flag, its COMMAND_ACKs and its
//! STATUSTEXT, turned into [`AutopilotSample`]s for the flight log. A
//! sample is made when the HEARTBEAT changes (not for each repeat) and for
//! every ACK and text; each carries the whole latest state, so one sample
//! tells a reader everything.

use ipc_types::{autopilot_events, AutopilotSample, AUTOPILOT_TEXT_LEN, LAYOUT_VERSION};
use mavlink::dialects::common::{COMMAND_ACK_DATA, HEARTBEAT_DATA, STATUSTEXT_DATA};

/// The latest state and the samples' sequence counter.
#[derive(Debug, Clone, Default)]
pub struct AutopilotState {
    last: AutopilotSample,
    /// A HEARTBEAT came since the link opened.
    seen: bool,
}

/// When a message came: the autopilot's time of the latest IMU sample (µs),
/// its reception and now (CLOCK_MONOTONIC ns).
#[derive(Debug, Clone, Copy)]
pub struct Stamp {
    pub sensor_time_us: u64,
    pub rx_ns: u64,
    pub now_ns: u64,
}

impl AutopilotState {
    /// A HEARTBEAT: a sample when its type, mode, state or armed flag
    /// changed (or it is the first since the link opened).
    pub fn heartbeat(&mut self, hb: &HEARTBEAT_DATA, at: Stamp) -> Option<AutopilotSample> {
        let mut next = self.last;
        next.autopilot = hb.autopilot as u32;
        next.vehicle_type = hb.mavtype as u32;
        next.base_mode = hb.base_mode.bits() as u32;
        next.custom_mode = hb.custom_mode;
        next.system_status = hb.system_status as u32;
        next.armed = flight_link::messages::heartbeat_armed(hb) as u32;
        // Only the HEARTBEAT's fields differ between the two.
        if self.seen && next == self.last {
            return None;
        }
        self.seen = true;
        self.last = next;
        Some(self.sample(autopilot_events::HEARTBEAT, at))
    }

    /// A COMMAND_ACK: always a sample.
    pub fn ack(&mut self, a: &COMMAND_ACK_DATA, at: Stamp) -> AutopilotSample {
        self.last.command = a.command as u32;
        self.last.command_result = a.result as u32;
        self.sample(autopilot_events::COMMAND_ACK, at)
    }

    /// A STATUSTEXT: always a sample.
    pub fn text(&mut self, d: &STATUSTEXT_DATA, at: Stamp) -> AutopilotSample {
        self.last.severity = d.severity as u32;
        let n = d.text.len().min(AUTOPILOT_TEXT_LEN);
        self.last.text = [0; AUTOPILOT_TEXT_LEN];
        self.last.text[..n].copy_from_slice(&d.text[..n]);
        self.sample(autopilot_events::STATUSTEXT, at)
    }

    /// A new link: the next HEARTBEAT is reported whatever it says.
    pub fn reset_link(&mut self) {
        self.seen = false;
    }

    fn sample(&mut self, event: u32, at: Stamp) -> AutopilotSample {
        let l = &mut self.last;
        l.layout_version = LAYOUT_VERSION;
        l.seq += 1;
        l.event = event;
        l.sensor_time_us = at.sensor_time_us;
        l.rx_ns = at.rx_ns;
        l.publish_ns = at.now_ns;
        *l
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::{MavCmd, MavModeFlag, MavResult, MavSeverity, MavState};

    const AT: Stamp = Stamp {
        sensor_time_us: 5,
        rx_ns: 6,
        now_ns: 7,
    };

    #[test]
    fn a_heartbeat_is_reported_when_it_changes_and_texts_and_acks_always() {
        let mut s = AutopilotState::default();
        // (mavlink's default base_mode is its first flag, SAFETY_ARMED)
        let mut hb = HEARTBEAT_DATA {
            custom_mode: 0,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_STANDBY,
            ..HEARTBEAT_DATA::default()
        };
        let first = s.heartbeat(&hb, AT).expect("the first is reported");
        assert_eq!(
            (first.seq, first.event, first.armed),
            (1, autopilot_events::HEARTBEAT, 0)
        );
        assert_eq!(first.system_status, MavState::MAV_STATE_STANDBY as u32);
        assert!(s.heartbeat(&hb, AT).is_none(), "a repeat is not");
        hb.base_mode = MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        hb.system_status = MavState::MAV_STATE_ACTIVE;
        let armed = s.heartbeat(&hb, AT).expect("arming is a change");
        assert_eq!((armed.seq, armed.armed), (2, 1));

        let mut text = [0u8; 50];
        text[..11].copy_from_slice(b"PreArm: Gyr");
        let t = s.text(
            &STATUSTEXT_DATA {
                severity: MavSeverity::MAV_SEVERITY_CRITICAL,
                text: text.into(),
                ..STATUSTEXT_DATA::default()
            },
            AT,
        );
        assert_eq!((t.seq, t.event), (3, autopilot_events::STATUSTEXT));
        assert_eq!(t.text_str(), "PreArm: Gyr");
        assert_eq!(t.severity, MavSeverity::MAV_SEVERITY_CRITICAL as u32);
        assert_eq!(t.armed, 1, "every sample carries the whole state");

        let a = s.ack(
            &COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                result: MavResult::MAV_RESULT_DENIED,
                ..COMMAND_ACK_DATA::default()
            },
            AT,
        );
        assert_eq!(a.command, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM as u32);
        assert_eq!(a.command_result, MavResult::MAV_RESULT_DENIED as u32);
        assert_eq!(a.text_str(), "PreArm: Gyr");
        assert_eq!((a.sensor_time_us, a.rx_ns, a.publish_ns), (5, 6, 7));

        s.reset_link();
        assert!(s.heartbeat(&hb, AT).is_some(), "a new link reports again");
    }
}
