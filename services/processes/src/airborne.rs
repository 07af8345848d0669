//! The controller's airborne flag for the estimator's rotor-drag model, on
//! the `airborne` topic: it changes a few times a flight, so the estimator's
//! per-cycle read is the topic's doorbell, not the command topic (which
//! changes every cycle and cost the estimator's hop ~2 µs of polls).

use iceoryx2::prelude::{ipc, Node};
use ipc_types::{
    control_flags, AirborneSample, ControlSample, TopicPublisher, AIRBORNE_REPEAT, LAYOUT_VERSION,
};

use super::common::log;
use crate::error::CliError;

/// The airborne flag for the estimator: sent when it changes and every
/// [`AIRBORNE_REPEAT`] commands, without the iceoryx2 event (the estimator
/// polls it; only the doorbell moves).
pub struct AirborneOut {
    publisher: TopicPublisher<AirborneSample>,
    sent: Option<bool>,
    since_sent: u64,
    failures: u64,
}

impl AirborneOut {
    pub fn open(node: &Node<ipc::Service>, instance: &str) -> Result<Self, CliError> {
        Ok(Self {
            publisher: TopicPublisher::open(node, instance).map_err(CliError::runtime)?,
            sent: None,
            since_sent: 0,
            failures: 0,
        })
    }

    /// Before the command of `c` is published: in lockstep the estimator's
    /// next sample then sees the flag this command set.
    pub fn update(&mut self, c: &ControlSample) {
        let airborne = c.flags & control_flags::INTEGRATING != 0;
        self.since_sent += 1;
        if self.sent == Some(airborne) && self.since_sent < AIRBORNE_REPEAT {
            return;
        }
        let s = AirborneSample {
            layout_version: LAYOUT_VERSION,
            airborne: airborne as u32,
            trace: c.trace,
        };
        match self.publisher.publish_silent(&s) {
            Ok(_) => {
                self.sent = Some(airborne);
                self.since_sent = 0;
            }
            Err(e) => {
                self.failures += 1;
                if self.failures < 10 {
                    log("controller", &e.to_string());
                }
            }
        }
    }
}
