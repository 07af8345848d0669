//! The pipeline's graph as data: which process wakes on what, which topics
//! it reads (waited on or polled) and which it writes. The stage runner's
//! stages are checked against it (`flight_processes::tests`), the README's
//! pipeline drawing is this table, and a process that starts reading a new
//! topic changes it here.

use crate::topics::Topic;

/// What wakes a process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WakeSource {
    /// Each sample of this topic (its event or doorbell).
    Topic(Topic),
    /// Bytes from the autopilot link (serial, pseudo-terminal, UDP).
    Link,
    /// Its own absolute-deadline ticker.
    Ticker,
}

/// One process of the graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Node {
    pub role: &'static str,
    pub wakes_on: WakeSource,
    /// Read at every wake-up, never waited on (shared-memory reads).
    pub polls: &'static [Topic],
    pub writes: &'static [Topic],
}

/// The processes of a flight, in the order the IMU sample flows.
pub const GRAPH: &[Node] = &[
    Node {
        role: "sim",
        wakes_on: WakeSource::Ticker,
        polls: &[],
        writes: &[Topic::Truth],
    },
    Node {
        role: "ingest",
        wakes_on: WakeSource::Link,
        polls: &[Topic::Actuator],
        writes: &[Topic::Imu, Topic::Rc, Topic::Readback, Topic::Autopilot],
    },
    Node {
        role: "estimator",
        wakes_on: WakeSource::Topic(Topic::Imu),
        polls: &[Topic::Params, Topic::Airborne],
        writes: &[Topic::Attitude],
    },
    Node {
        role: "controller",
        wakes_on: WakeSource::Topic(Topic::Attitude),
        polls: &[Topic::Rc, Topic::Params, Topic::Actuator],
        writes: &[Topic::Control, Topic::Airborne],
    },
    Node {
        role: "actuator",
        wakes_on: WakeSource::Topic(Topic::Control),
        polls: &[Topic::Readback],
        writes: &[Topic::Actuator],
    },
    Node {
        role: "telemetry",
        wakes_on: WakeSource::Link,
        polls: &[
            Topic::Imu,
            Topic::Attitude,
            Topic::Control,
            Topic::Actuator,
            Topic::Autopilot,
        ],
        writes: &[Topic::Params],
    },
    Node {
        role: "logger",
        wakes_on: WakeSource::Ticker,
        polls: &[
            Topic::Imu,
            Topic::Rc,
            Topic::Attitude,
            Topic::Control,
            Topic::Actuator,
            Topic::Truth,
            Topic::Params,
            Topic::Autopilot,
        ],
        writes: &[],
    },
];

/// The node of `role`.
pub fn node(role: &str) -> Option<&'static Node> {
    GRAPH.iter().find(|n| n.role == role)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_topic_read_is_written_by_exactly_one_process() {
        for t in Topic::ALL {
            let writers = GRAPH.iter().filter(|n| n.writes.contains(&t)).count();
            let readers = GRAPH
                .iter()
                .filter(|n| n.polls.contains(&t) || n.wakes_on == WakeSource::Topic(t))
                .count();
            assert_eq!(writers, 1, "{t:?}: {writers} writers");
            assert!(readers >= 1, "{t:?} is written but nobody reads it");
        }
    }
}
