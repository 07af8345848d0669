//! The tests of `analysis`.

use super::*;
use ipc_types::{truth_flags, Trace, TruthSample, LAYOUT_VERSION};

const MS: u64 = 1_000_000;

fn cmd(sent_ms: f64, rx_ms: f64, state: u32, pwm: u16) -> ActuatorSample {
    let mut a = ActuatorSample {
        layout_version: LAYOUT_VERSION,
        safe_state: state,
        flags: actuator_flags::ARMED
            | if state == safe_state::NOMINAL {
                0
            } else {
                actuator_flags::FAILSAFE
            },
        pwm_us: [pwm; 4],
        trace: Trace {
            rx_ns: (rx_ms * 1e6) as u64,
            ..Trace::default()
        },
        ..ActuatorSample::default()
    };
    a.trace.hop_ns[ipc_types::hop::ACTUATOR] = (sent_ms * 1e6) as u64;
    a
}

fn hover(t_ms: f64) -> TruthSample {
    TruthSample {
        layout_version: LAYOUT_VERSION,
        publish_ns: (t_ms * 1e6) as u64,
        q: [1.0, 0.0, 0.0, 0.0],
        position_m: [0.0, 0.0, -1.5],
        ..TruthSample::default()
    }
}

fn event(t_ms: f64, what: EventKind) -> SupervisorEvent {
    SupervisorEvent {
        t_ns: (t_ms * 1e6) as u64,
        role: Role::Controller,
        what,
    }
}

/// A controller killed at 1000 ms: commands every ms before, the
/// actuator's HOLD at 1020.4 ms, the restart at 1060, NOMINAL at 1080.
fn flight() -> (FlightData, Vec<SupervisorEvent>) {
    let mut d = FlightData::default();
    for k in 900..1000 {
        d.actuator
            .push(cmd(k as f64, k as f64 - 0.1, safe_state::NOMINAL, 1530));
    }
    d.actuator.push(cmd(1020.4, 999.9, safe_state::HOLD, 1530));
    d.actuator.push(cmd(1040.4, 999.9, safe_state::HOLD, 1530));
    for k in 1080..1600 {
        d.actuator
            .push(cmd(k as f64, k as f64 - 0.1, safe_state::NOMINAL, 1532));
    }
    d.truth = (900..1600).map(|k| hover(k as f64)).collect();
    let ev = vec![
        event(
            1003.0,
            EventKind::Exited {
                code: None,
                signal: Some(9),
            },
        ),
        event(1060.0, EventKind::Restarted { pid: 2, attempt: 1 }),
    ];
    (d, ev)
}

fn input(ready: Option<u64>) -> KillInput {
    KillInput {
        role: Role::Controller,
        kill_ns: 1000 * MS,
        window_end_ns: 1600 * MS,
        ready_again_ns: ready,
        deadline_ms: 20.0,
        pwm_lo: 971,
        pwm_hi: 2062,
        period_ns: MS,
        took_off_again: false,
    }
}

#[test]
fn a_kill_trial_is_measured_from_the_records() {
    let (d, ev) = flight();
    let t = kill_trial(
        &input(Some(1500 * MS)),
        &d,
        &ev,
        &[],
        &RecoveryLimits::default(),
    );
    assert!(t.detected && t.recovered && t.passed(), "{t:?}");
    assert!((t.time_to_safe_ms.unwrap() - 20.4).abs() < 1e-6);
    assert_eq!(t.lost, 80, "cycles until NOMINAL again");
    assert_eq!(t.out_of_range, 0);
    assert!(t.detail.contains("phase 100 µs"), "{}", t.detail);
}

#[test]
fn late_out_of_range_unrecovered_or_unreported_trials_fail() {
    let (mut d, ev) = flight();
    // the failsafe came 30 ms after the kill
    d.actuator[100] = cmd(1030.0, 999.9, safe_state::HOLD, 1530);
    let late = kill_trial(
        &input(Some(1500 * MS)),
        &d,
        &ev,
        &[],
        &RecoveryLimits::default(),
    );
    assert!(late.late() && !late.passed());
    // …but inside a measured stall it is reported as stalled
    let stall = [Stall {
        start_ns: 1005 * MS,
        end_ns: 1028 * MS,
    }];
    let excused = kill_trial(
        &input(Some(1500 * MS)),
        &d,
        &ev,
        &stall,
        &RecoveryLimits::default(),
    );
    assert!(
        excused.excused_by_stall() && excused.passed(),
        "{excused:?}"
    );
    assert_eq!(excused.stall_ms, Some(23.0));
    // …while a stall too short to explain the lateness excuses nothing
    d.actuator[100] = cmd(1090.0, 999.9, safe_state::HOLD, 1530);
    let short = [Stall {
        start_ns: 1005 * MS,
        end_ns: 1011 * MS,
    }];
    let t = kill_trial(
        &input(Some(1500 * MS)),
        &d,
        &ev,
        &short,
        &RecoveryLimits::default(),
    );
    assert!(t.late() && !t.excused_by_stall() && !t.passed(), "{t:?}");
    // a pulse out of range
    let (mut d, ev) = flight();
    d.actuator[300].pwm_us[2] = 2100;
    let t = kill_trial(
        &input(Some(1500 * MS)),
        &d,
        &ev,
        &[],
        &RecoveryLimits::default(),
    );
    assert_eq!((t.out_of_range, t.passed()), (1, false));
    // never steady again, or the vehicle came down
    let (mut d, ev) = flight();
    assert!(!kill_trial(&input(None), &d, &ev, &[], &RecoveryLimits::default()).recovered);
    for t in &mut d.truth[150..] {
        t.position_m[2] = 0.0;
        t.flags = truth_flags::ON_GROUND;
    }
    assert!(
        !kill_trial(
            &input(Some(1500 * MS)),
            &d,
            &ev,
            &[],
            &RecoveryLimits::default()
        )
        .recovered
    );
    // no exit event: the loss is not reported, the kill not detected
    let (d, _) = flight();
    let t = kill_trial(
        &input(Some(1500 * MS)),
        &d,
        &[],
        &[],
        &RecoveryLimits::default(),
    );
    assert!(!t.detected && t.silent());
}

/// An actuator killed at 1000 ms whose replacement sends first at 1400 ms,
/// past COM_OF_LOSS_T (300 ms): the autopilot's failsafe descends from
/// 1300 ms and touches down at 1500 ms at `touchdown_m_s`.
fn late_actuator(touchdown_m_s: f64) -> (FlightData, Vec<SupervisorEvent>, KillInput) {
    let mut d = FlightData::default();
    for k in 900..1000 {
        d.actuator
            .push(cmd(k as f64, k as f64 - 0.1, safe_state::NOMINAL, 1530));
    }
    for k in 1400..1600 {
        d.actuator
            .push(cmd(k as f64, k as f64 - 0.1, safe_state::NOMINAL, 1530));
    }
    d.truth = (900..1600)
        .map(|k| {
            let mut t = hover(k as f64);
            if k >= 1300 {
                t.flags |= truth_flags::OFFBOARD_LOST;
            }
            if (1300..1500).contains(&k) {
                t.velocity_m_s[2] = touchdown_m_s;
            }
            if k >= 1500 {
                t.position_m[2] = 0.0;
                t.flags |= truth_flags::ON_GROUND;
            }
            t
        })
        .collect();
    let mut ev = vec![
        event(
            1002.0,
            EventKind::Exited {
                code: None,
                signal: Some(9),
            },
        ),
        event(1390.0, EventKind::Restarted { pid: 2, attempt: 1 }),
    ];
    for e in &mut ev {
        e.role = Role::Actuator;
    }
    let k = KillInput {
        role: Role::Actuator,
        deadline_ms: 300.0,
        ..input(Some(1590 * MS))
    };
    (d, ev, k)
}

#[test]
fn a_stalled_actuator_replacement_passes_only_on_a_safe_failsafe_landing() {
    let limits = RecoveryLimits::default();
    let stall = [Stall {
        start_ns: 1010 * MS,
        end_ns: 1200 * MS,
    }];
    let (d, ev, k) = late_actuator(0.5);
    // without a measured stall: late, and the landing is no recovery
    let t = kill_trial(&k, &d, &ev, &[], &limits);
    assert!(t.late() && !t.recovered && !t.passed(), "{t:?}");
    // the stall explains the lateness: the failsafe's safe landing is it
    let t = kill_trial(&k, &d, &ev, &stall, &limits);
    assert!(t.excused_by_stall() && t.recovered && t.passed(), "{t:?}");
    assert!(t.detail.contains("failsafe landed it"), "{}", t.detail);
    // …but not a hard one
    let (d, ev, k) = late_actuator(2.5);
    let t = kill_trial(&k, &d, &ev, &stall, &limits);
    assert!(t.excused_by_stall() && !t.recovered && !t.passed(), "{t:?}");
}

#[test]
fn rows_fold_trials_and_the_quantiles_are_nearest_rank() {
    assert_eq!(quantile(&[], 0.5), None);
    assert_eq!(quantile(&[3.0, 1.0, 2.0], 0.5), Some(2.0));
    assert_eq!(quantile(&[3.0, 1.0, 2.0, 4.0], 1.0), Some(4.0));
    let mut a = Trial::new("a", 0);
    a.detected = true;
    a.recovered = true;
    a.time_to_safe_ms = Some(19.0);
    a.deadline_ms = Some(20.0);
    let mut b = a.clone();
    b.time_to_safe_ms = Some(30.0);
    let mut c = Trial::new("b", 0);
    c.lost = 4;
    c.reported = false;
    let r = rows(&[a, b, c]);
    assert_eq!(r.len(), 2);
    assert_eq!((r[0].trials, r[0].detected, r[0].late), (2, 2, 1));
    assert_eq!(
        (r[0].safe_p50_ms, r[0].safe_max_ms),
        (Some(19.0), Some(30.0))
    );
    assert_eq!((r[1].lost, r[1].silent), (4, 1));
}

#[test]
fn tilt_is_the_angle_of_the_body_z_axis_from_the_vertical() {
    let q = flight_core::math::Quat::from_euler(0.3, 0.0, 1.0).to_array();
    assert!((tilt_deg(&q) - 0.3f64.to_degrees()).abs() < 1e-9);
    assert!(tilt_deg(&[1.0, 0.0, 0.0, 0.0]).abs() < 1e-12);
}
