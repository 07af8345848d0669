//! Tests of the events, the parameter server and the Simulink framing.

use ipc_types::{
    attitude_status, control_flags, safe_state, ActuatorSample, AttitudeSample, ControlSample,
    Trace, LAYOUT_VERSION,
};
use mavlink::dialects::common::{MavCmd, MavMessage, MavResult};

use super::*;
use flight_link::messages;
use flight_settings::config::Config;
use flight_settings::params::{PARAMS, SAVE_PARAM};

fn ctl(t_us: u64, flags: u32, id: u32) -> ControlSample {
    ControlSample {
        layout_version: LAYOUT_VERSION,
        flags,
        trace: Trace {
            sensor_time_us: t_us,
            ..Trace::default()
        },
        controller_id: id,
        ..ControlSample::default()
    }
}

fn att(t_us: u64, status: u32) -> AttitudeSample {
    AttitudeSample {
        layout_version: LAYOUT_VERSION,
        status,
        trace: Trace {
            sensor_time_us: t_us,
            ..Trace::default()
        },
        ..AttitudeSample::default()
    }
}

#[test]
fn events_are_the_transitions() {
    let mut e = FlightEvents::default();
    let mut out = vec![];
    e.control(&ctl(1, 0, 0), &mut out);
    e.control(&ctl(2, 0, 0), &mut out);
    e.control(&ctl(3, control_flags::ARMED, 0), &mut out);
    e.control(&ctl(4, control_flags::ARMED, 1), &mut out);
    e.control(
        &ctl(5, control_flags::ARMED | control_flags::RC_LOST, 1),
        &mut out,
    );
    e.control(&ctl(6, 0, 1), &mut out);
    let texts: Vec<&str> = out.iter().map(|e| e.text.as_str()).collect();
    assert_eq!(
        texts,
        [
            "Controller: PD-like (6.10)",
            "Armed",
            "Controller switched to PID-like (6.13)",
            "RC lost: levelling, thrust ramps down",
            "Disarmed",
            "RC regained"
        ]
    );
    assert_eq!(out[1].time_us, 3);

    let mut out = vec![];
    let ok = attitude_status::VALID;
    let deg = ok | attitude_status::DEGRADED;
    for (t, s) in [
        (0, ok),
        (1, deg),
        (2, ok),
        (3, deg),
        (2_000_002, ok),
        (2_000_003, deg),
        (2_000_004, 0),
    ] {
        e.attitude(&att(t, s), &mut out);
    }
    let texts: Vec<&str> = out.iter().map(|e| &e.text[..17]).collect();
    // the second degradation within 2 s is not repeated
    assert_eq!(
        texts,
        [
            "Estimator degrade",
            "Estimator degrade",
            "Estimator invalid"
        ]
    );
    assert_eq!(out[2].severity, Severity::Critical);

    let mut out = vec![];
    for s in [
        safe_state::NOMINAL,
        safe_state::HOLD,
        safe_state::HOLD,
        safe_state::RAMP_DOWN,
        safe_state::NOMINAL,
    ] {
        e.actuator(
            &ActuatorSample {
                safe_state: s,
                ..ActuatorSample::default()
            },
            &mut out,
        );
    }
    assert_eq!(out.len(), 3);
    assert_eq!(out[2].text, "Failsafe cleared");
}

fn set(name: &str, value: f32) -> MavMessage {
    messages::param_set(name, value, 1, 1)
}

fn values(out: &Outbox) -> Vec<(String, f32, u16, u16)> {
    out.send
        .iter()
        .filter_map(|m| match m {
            MavMessage::PARAM_VALUE(d) => Some((
                messages::param_id_str(&d.param_id[..]),
                d.param_value,
                d.param_count,
                d.param_index,
            )),
            _ => None,
        })
        .collect()
}

#[test]
fn in_flight_changes_keep_the_law_and_stay_in_the_envelope_in_small_steps() {
    let c = Config::default_config();
    let mut s = ParamServer::new(&c, None);
    let alpha = |s: &ParamServer| s.config().controller.pd.alpha;
    s.set_armed(true);
    // the attack: α -> 0 and a new law while armed
    for (name, v) in [
        ("ATT_PD_ALPHA", 0.0),
        ("ATT_CTRL_KIND", 2.0),
        ("OBS_ACC_CUT", 30.0),
    ] {
        let mut out = Outbox::default();
        s.handle((77, 1), &set(name, v), 0, &mut out);
        assert!(out.publish.is_none(), "{name} = {v} accepted while armed");
        let said = out.texts.iter().map(|t| t.1.clone()).collect::<String>();
        assert!(
            said.contains("refused while armed") && said.contains("77/1"),
            "{said}"
        );
        assert_ne!(values(&out)[0].1, v, "answers the old value");
    }
    // outside the envelope (4 × 5.5 = 22), a step over 50 %, then a small step
    let mut out = Outbox::default();
    s.handle((255, 190), &set("ATT_PD_ALPHA", 25.0), 0, &mut out);
    assert!(
        out.texts[0].1.contains("flight envelope"),
        "{:?}",
        out.texts
    );
    s.handle((255, 190), &set("ATT_PD_ALPHA", 9.0), 0, &mut out);
    assert_eq!(alpha(&s), 5.5);
    let mut out = Outbox::default();
    s.handle((255, 190), &set("ATT_PD_ALPHA", 7.0), 0, &mut out);
    assert_eq!(alpha(&s), 7.0);
    assert!(
        out.texts[0].1.contains("5.5 -> 7") && out.texts[0].1.contains("from 255/190, armed"),
        "{:?}",
        out.texts
    );
    assert_eq!(s.stats.refused_armed, 5);
    // a reset of every value is refused too; disarmed, all of it goes
    let mut out = Outbox::default();
    let reset = MavMessage::COMMAND_LONG(mavlink::dialects::common::COMMAND_LONG_DATA {
        target_system: 1,
        target_component: 1,
        command: MavCmd::MAV_CMD_PREFLIGHT_STORAGE,
        param1: 2.0,
        ..Default::default()
    });
    s.handle((255, 190), &reset, 0, &mut out);
    assert_eq!(alpha(&s), 7.0);
    s.set_armed(false);
    s.handle((255, 190), &set("ATT_CTRL_KIND", 2.0), 0, &mut out);
    s.handle((255, 190), &set("ATT_PD_ALPHA", 0.5), 0, &mut out);
    assert_eq!(
        s.config().controller.kind,
        flight_settings::config::ControllerKind::Nested
    );
    assert_eq!(alpha(&s), 0.5);
}

#[test]
fn the_parameter_protocol_lists_sets_refuses_and_saves() {
    let c = Config::default_config();
    let dir = std::env::temp_dir().join(format!("telemetry-params-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("saved.toml");
    let mut s = ParamServer::new(
        &c,
        Some(SaveTarget {
            path: path.clone(),
            base: "default".into(),
        }),
    );
    let mut out = Outbox::default();
    let list = MavMessage::PARAM_REQUEST_LIST(mavlink::dialects::common::PARAM_REQUEST_LIST_DATA {
        target_system: 1,
        target_component: 0,
    });
    s.handle((255, 190), &list, 0, &mut out);
    let v = values(&out);
    assert_eq!(v.len(), PARAMS.len() + 1);
    for (i, (_, _, count, index)) in v.iter().enumerate() {
        assert_eq!((*count as usize, *index as usize), (PARAMS.len() + 1, i));
    }
    assert_eq!(v[4].0, "ATT_PD_ALPHA");
    assert_eq!(v[4].1, 5.5);

    // accepted: published with the next revision, the new value answered
    let mut out = Outbox::default();
    s.handle((255, 190), &set("ATT_PD_ALPHA", 6.5), 7, &mut out);
    assert_eq!(values(&out), [("ATT_PD_ALPHA".into(), 6.5, 31, 4)]);
    let p = out.publish.unwrap();
    assert_eq!((p.revision, p.pd_alpha, p.publish_ns), (1, 6.5, 7));

    // refused: the old value answered, the reason in a STATUSTEXT
    let mut out = Outbox::default();
    s.handle((255, 190), &set("ATT_PD_ALPHA", -3.0), 8, &mut out);
    assert_eq!(values(&out), [("ATT_PD_ALPHA".into(), 6.5, 31, 4)]);
    assert!(out.publish.is_none());
    assert!(
        out.texts[0].1.contains("controller.pd.alpha"),
        "{:?}",
        out.texts
    );

    // another vehicle's message is not ours
    let mut out = Outbox::default();
    s.handle(
        (255, 190),
        &messages::param_set("ATT_PD_ALPHA", 1.0, 2, 1),
        9,
        &mut out,
    );
    assert!(out.send.is_empty());

    // save: CFG_SAVE answers 0 and the overlay loads as the tuned config
    let mut out = Outbox::default();
    s.handle((255, 190), &set(SAVE_PARAM, 1.0), 10, &mut out);
    assert_eq!(values(&out), [(SAVE_PARAM.into(), 0.0, 31, 30)]);
    let saved = Config::load(&path).unwrap();
    assert_eq!(saved.controller.pd.alpha, 6.5);
    assert_eq!(&saved, s.config());

    // MAV_CMD_PREFLIGHT_STORAGE 2: back to the start values, acknowledged
    let mut out = Outbox::default();
    let cmd = messages::command_long(
        MavCmd::MAV_CMD_PREFLIGHT_STORAGE,
        [2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
        1,
        1,
    );
    s.handle((255, 190), &cmd, 11, &mut out);
    assert_eq!(out.publish.unwrap().pd_alpha, 5.5);
    assert!(
        matches!(&out.send[0], MavMessage::COMMAND_ACK(a) if a.result == MavResult::MAV_RESULT_ACCEPTED && a.target_system == 255)
    );
    // … and 0 reads the saved file back
    let mut out = Outbox::default();
    let cmd = messages::command_long(MavCmd::MAV_CMD_PREFLIGHT_STORAGE, [0.0; 7], 1, 1);
    s.handle((255, 190), &cmd, 12, &mut out);
    assert_eq!(out.publish.unwrap().pd_alpha, 6.5);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn reads_by_name_and_index() {
    let mut s = ParamServer::new(&Config::default_config(), None);
    let read = |name: &str, index: i16| {
        MavMessage::PARAM_REQUEST_READ(mavlink::dialects::common::PARAM_REQUEST_READ_DATA {
            param_index: index,
            target_system: 1,
            target_component: 1,
            param_id: messages::param_id(name).into(),
        })
    };
    let mut out = Outbox::default();
    s.handle((255, 190), &read("OBS_K3", -1), 0, &mut out);
    s.handle((255, 190), &read("", 0), 0, &mut out);
    s.handle((255, 190), &read("NOPE", -1), 0, &mut out);
    let v = values(&out);
    assert_eq!(v[0], ("OBS_K3".into(), 0.025, 31, 24));
    assert_eq!(v[1].0, "ATT_CTRL_KIND");
    assert_eq!(v.len(), 2);
    // saving without a path is refused with a reason
    let mut out = Outbox::default();
    s.handle((255, 190), &set(SAVE_PARAM, 1.0), 0, &mut out);
    assert!(out.texts[0].1.contains("--save-config"));
}

#[test]
fn simulink_frames_have_the_thesis_header_and_terminator() {
    let f = simulink_frame(&[1.0, -2.5]);
    assert_eq!(&f[..4], &[13, 11, 11, 11]);
    assert_eq!(&f[f.len() - 4..], &[13, 10, 10, 10]);
    assert_eq!(f.len(), 16);
    assert_eq!(f32::from_le_bytes(f[8..12].try_into().unwrap()), -2.5);
    let a = AttitudeSample {
        euler_rad: [0.1, 0.2, 0.3],
        ..att(2_500_000, 0)
    };
    let v = simulink_values(&a, None, None);
    assert_eq!(v[0], 2.5);
    assert_eq!(v[3], 0.3);
}

#[test]
fn the_velocity_aiding_is_said_once_when_it_engages_and_when_a_fault_ends_it() {
    let mut e = FlightEvents::default();
    let mut out = vec![];
    let v = attitude_status::VALID;
    for (t, bits) in [
        (1, 0),
        (2, attitude_status::VELOCITY_AIDED),
        (3, attitude_status::VELOCITY_AIDED),
        (4, attitude_status::VELOCITY_STALE),
        (5, attitude_status::VELOCITY_STALE),
        (6, attitude_status::VELOCITY_AIDED),
        (7, attitude_status::VELOCITY_INVALID),
    ] {
        e.attitude(&att(t, v | bits), &mut out);
    }
    let texts: Vec<&str> = out.iter().map(|e| e.text.as_str()).collect();
    assert_eq!(
        texts,
        [
            "Velocity aiding on",
            "Velocity aiding off: velocity stale; IMU-only",
            "Velocity aiding on",
            "Velocity aiding off: velocity invalid; IMU-only",
        ]
    );
}

#[test]
fn the_autopilots_texts_and_refusals_are_told_in_its_words_at_its_severity() {
    use ipc_types::{autopilot_events, AutopilotSample};
    let mut s = AutopilotSample {
        event: autopilot_events::STATUSTEXT,
        sensor_time_us: 42,
        severity: 3,
        ..AutopilotSample::default()
    };
    s.text[..24].copy_from_slice(b"PreArm: Gyros not health");
    let said = events::autopilot_texts(&s);
    assert_eq!(said.len(), 1);
    assert_eq!(said[0].text, "autopilot: PreArm: Gyros not health");
    assert_eq!((said[0].severity, said[0].time_us), (Severity::Error, 42));
    assert_eq!(said[0].severity.mav() as u32, 3);
    // a refused command, by name; an accepted one is not news
    let ack = |result: MavResult| AutopilotSample {
        event: autopilot_events::COMMAND_ACK,
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM as u32,
        command_result: result as u32,
        ..AutopilotSample::default()
    };
    let said = events::autopilot_texts(&ack(MavResult::MAV_RESULT_DENIED));
    assert_eq!(
        said[0].text,
        "autopilot refused MAV_CMD_COMPONENT_ARM_DISARM: MAV_RESULT_DENIED"
    );
    assert_eq!(said[0].severity, Severity::Warning);
    assert!(events::autopilot_texts(&ack(MavResult::MAV_RESULT_ACCEPTED)).is_empty());
    // a heartbeat change alone says nothing; a severity out of range is debug
    assert!(events::autopilot_texts(&AutopilotSample::default()).is_empty());
    assert_eq!(Severity::from_mav(9), Severity::Debug);
}
