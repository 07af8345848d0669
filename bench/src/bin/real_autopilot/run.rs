//! The two flights of one run and what is printed and written after them.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::args::{workspace, RunArgs};
use crate::autopilot::ardupilot::ArdupilotSitl;
use crate::autopilot::px4::Px4Sitl;
use crate::autopilot::{AutopilotUnderTest, TruthSource};
use crate::error::HarnessError;
use crate::flight::{self, FlightLinks, FlightRecord, Script};
use crate::link::{self, Shared};
use crate::pilot::{Pilot, StickLink};
use crate::report::{self, BoundCheck, FlightSummary};
use crate::signals;
use crate::stack::{self, Stack};
use crate::vehicle::{self, RcMap};

fn say(epoch: Instant, what: &str) {
    println!("[{:7.1} s] {what}", epoch.elapsed().as_secs_f64());
    let _ = std::io::stdout().flush();
}

fn out_dir(args: &RunArgs, name: &str) -> Result<PathBuf, HarnessError> {
    let dir = match &args.out {
        Some(d) => d.clone(),
        None => {
            let ts = humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string();
            let ts: String = ts.chars().filter(|c| c.is_ascii_digit()).collect();
            PathBuf::from(format!("runs/real-{name}-{}-{}", &ts[..8], &ts[8..14]))
        }
    };
    std::fs::create_dir_all(&dir)
        .map_err(|e| HarnessError::Usage(format!("--out {}: {e}", dir.display())))?;
    std::fs::canonicalize(&dir)
        .map_err(|e| HarnessError::Usage(format!("--out {}: {e}", dir.display())))
}

fn quadctl_path(args: &RunArgs) -> Result<PathBuf, HarnessError> {
    let p = match &args.quadctl {
        Some(p) => p.clone(),
        None => std::env::current_exe()
            .ok()
            .and_then(|e| e.parent().map(|d| d.join("quadctl")))
            .unwrap_or_default(),
    };
    if p.is_file() {
        Ok(p)
    } else {
        Err(HarnessError::Usage(format!(
            "no quadctl at {}: build it (cargo build --release -p services --bin quadctl) or give --quadctl PATH",
            p.display()
        )))
    }
}

/// A SITL folder: --sitl, else $`env`, else the workspace's
/// ../shared/`shared` (start, stop), or why it is not usable.
pub fn sitl_dir(args: &RunArgs, env: &str, shared: &str) -> Result<PathBuf, HarnessError> {
    let d = args
        .sitl
        .clone()
        .or_else(|| std::env::var_os(env).map(PathBuf::from))
        .unwrap_or_else(|| workspace().join("../shared").join(shared));
    if d.join("start").is_file() && d.join("stop").is_file() {
        Ok(d)
    } else {
        Err(HarnessError::Usage(format!(
            "{}: no SITL there (start, stop; see ../shared/{shared}/README.md) — give --sitl DIR or set {env}",
            d.display()
        )))
    }
}

fn links(ap: &dyn AutopilotUnderTest, epoch: Instant) -> Result<FlightLinks, HarnessError> {
    let p = ap.ports();
    let truth = Shared::default();
    let (on_gcs, truth_link) = match p.truth {
        TruthSource::HilStateQuaternion(a) => (None, Some(link::truth(a, epoch, truth.clone())?)),
        TruthSource::SimStateOnGcs => (Some(truth.clone()), None),
    };
    Ok(FlightLinks {
        gcs: Arc::new(link::ground_station(p.gcs_bind, p.gcs_peer, epoch, on_gcs)?),
        truth,
        _truth_link: truth_link,
        epoch,
    })
}

fn write_truth(path: &Path, rec: &FlightRecord) {
    let mut s = String::from("t_s,roll_deg,pitch_deg,yaw_deg,alt_m,climb_m_s\n");
    for x in &rec.truth {
        s += &format!(
            "{:.3},{:.3},{:.3},{:.3},{:.3},{:.3}\n",
            x.t, x.roll_deg, x.pitch_deg, x.yaw_deg, x.alt_m, x.climb_m_s
        );
    }
    let _ = std::fs::write(path, s);
}

struct Setup {
    out: PathBuf,
    quadctl: PathBuf,
    vehicle_file: PathBuf,
    rc: RcMap,
    full_stick_deg: f64,
    script: Script,
    epoch: Instant,
}

/// The stack's flight: boot, calibrate, launch, arm by the switch, fly.
fn fly_stack(
    ap: &Arc<dyn AutopilotUnderTest + Send + Sync>,
    s: &Setup,
    args: &RunArgs,
) -> Result<FlightRecord, HarnessError> {
    let e = s.epoch;
    say(e, &format!("booting {} for the stack's flight", ap.name()));
    let mut params = args.sih.clone();
    params.extend(ap.stack_params());
    let mut instance = ap.boot(&s.out.join(format!("{}-stack", ap.name())), &params, true)?;
    let mut sets = args.set.clone();
    if let Some(url) = &instance.companion_url {
        say(e, &format!("the stack's serial line: {url}"));
        sets.push(format!("link.url={url:?}"));
    }
    let l = links(ap.as_ref(), e)?;
    flight::wait_alive(&l, &ap.stream_requests())?;
    let pilot = Pilot::start(
        l.gcs.clone(),
        l.truth.clone(),
        StickLink::Rc(s.rc.clone()),
        ap.clone(),
    );
    let cal_s = if args.quick { 3.0 } else { 6.0 };
    for what in ["gyro", "accel"] {
        say(e, &format!("quadctl calibrate {what} ({cal_s} s at rest)"));
        stack::calibrate(
            &s.quadctl,
            what,
            &s.vehicle_file,
            &sets,
            cal_s,
            &s.out.join("calibrate.log"),
        )?;
    }
    // PX4's IMU stream slows with a loaded machine (SIH's lockstep): a
    // preflight that measured it just below 90 % is tried again.
    let mut attempt = 1;
    let mut st = loop {
        say(e, "quadctl launch");
        match Stack::launch(
            &s.quadctl,
            &s.vehicle_file,
            &sets,
            &s.out.join(format!("stack-run-{attempt}")),
            &s.out.join(format!("launch-{attempt}.log")),
        ) {
            Err(HarnessError::Harness(m)) if attempt < 3 && m.contains("FAIL  streams") => {
                let line = m
                    .lines()
                    .find(|l| l.contains("FAIL  streams"))
                    .unwrap_or("");
                say(e, &format!("preflight: {}; trying again", line.trim()));
                attempt += 1;
                signals::nap(Duration::from_secs(2))?;
            }
            other => break other?,
        }
    };
    if ap.wait_for_position() {
        say(
            e,
            "waiting for the autopilot's position (LOCAL_POSITION_NED): the velocity aiding needs it",
        );
        if signals::wait_for(Duration::from_secs(120), || {
            l.gcs.with(|g| g.position_seen).then_some(())
        })?
        .is_none()
        {
            say(
                e,
                "no LOCAL_POSITION_NED within 120 s: flying without the aiding",
            );
        }
    }
    let mut rec = FlightRecord::default();
    say(
        e,
        &format!(
            "arming by the pilot's switch (ch{}), cycled until the autopilot accepts",
            s.rc.arm_channel()
        ),
    );
    flight::arm_by_switch(&l, &pilot, &mut rec)?;
    say(
        e,
        &format!("armed after {} switch cycle(s); climbing", rec.arm_attempts),
    );
    let mut kill = |i: usize| {
        let role = *args.kill.get(i % args.kill.len().max(1))?;
        match st.kill(role.name()) {
            Ok(pid) => {
                say(
                    e,
                    &format!("kill -9 {} (pid {pid}) in the hold", role.name()),
                );
                Some(role)
            }
            Err(why) => {
                say(e, &format!("could not kill {}: {why}", role.name()));
                None
            }
        }
    };
    flight::fly_script(
        &l,
        &pilot,
        &s.script,
        ap.as_ref(),
        true,
        &mut kill,
        &mut rec,
    )?;
    if let Some(status) = st.exited() {
        rec.note.get_or_insert(format!(
            "quadctl launch exited during the flight ({status})"
        ));
    }
    flight::collect(&l, &mut rec);
    say(
        e,
        &format!("stack's flight done; stopping the stack and {}", ap.name()),
    );
    drop(pilot);
    st.stop();
    instance.stop();
    Ok(rec)
}

/// The autopilot alone in its own mode with the same sticks.
fn fly_baseline(
    ap: &Arc<dyn AutopilotUnderTest + Send + Sync>,
    s: &Setup,
    args: &RunArgs,
) -> Result<FlightRecord, HarnessError> {
    let e = s.epoch;
    let airframe = ap.airframe(&args.sih);
    let mut params = args.sih.clone();
    params.extend(ap.baseline_params(s.full_stick_deg, &airframe));
    say(
        e,
        &format!(
            "booting a fresh {} to fly alone in {}",
            ap.name(),
            ap.baseline_mode_name()
        ),
    );
    let mut instance = ap.boot(&s.out.join(format!("{}-alone", ap.name())), &params, false)?;
    let l = links(ap.as_ref(), e)?;
    flight::wait_alive(&l, &ap.stream_requests())?;
    let pilot = Pilot::start(
        l.gcs.clone(),
        l.truth.clone(),
        StickLink::Manual {
            full_stick_deg: s.full_stick_deg,
            airframe,
        },
        ap.clone(),
    );
    let mut rec = FlightRecord::default();
    say(
        e,
        "mode and arm command from the ground station, retried until the autopilot accepts",
    );
    flight::arm_by_command(&l, ap.as_ref(), &mut rec)?;
    say(
        e,
        &format!("armed after {} command(s); climbing", rec.arm_attempts),
    );
    flight::fly_script(
        &l,
        &pilot,
        &s.script,
        ap.as_ref(),
        false,
        &mut |_| None,
        &mut rec,
    )?;
    flight::collect(&l, &mut rec);
    say(e, &format!("{}'s own flight done; stopping it", ap.name()));
    drop(pilot);
    instance.stop();
    Ok(rec)
}

#[derive(Serialize)]
struct Summary<'a> {
    autopilot: &'a str,
    quick: bool,
    params: Vec<(String, String)>,
    vehicle_file: String,
    overrides: &'a [String],
    full_stick_deg: f64,
    script: &'a Script,
    stack: &'a FlightSummary,
    baseline: Option<&'a FlightSummary>,
    bounds: &'a [BoundCheck],
    bounds_met: bool,
}

pub fn px4(args: &RunArgs) -> Result<(), HarnessError> {
    if args.model.is_some() {
        return Err(HarnessError::Usage(
            "--model is ArduPilot's airframe file; PX4's SIH takes --sih NAME=VALUE".into(),
        ));
    }
    let ap = Px4Sitl {
        dir: sitl_dir(args, "QUAD_PX4_SITL", "px4-sitl")?,
    };
    run(Arc::new(ap), args)
}

pub fn ardupilot(args: &RunArgs) -> Result<(), HarnessError> {
    let model = match &args.model {
        Some(m) => Some(
            std::fs::canonicalize(m)
                .map_err(|e| HarnessError::Usage(format!("--model {}: {e}", m.display())))?,
        ),
        None => None,
    };
    let ap = ArdupilotSitl {
        dir: sitl_dir(args, "QUAD_ARDUPILOT_SITL", "ardupilot-sitl")?,
        model,
    };
    ap.figures()?;
    run(Arc::new(ap), args)
}

fn run(ap: Arc<dyn AutopilotUnderTest + Send + Sync>, args: &RunArgs) -> Result<(), HarnessError> {
    let epoch = Instant::now();
    let quadctl = quadctl_path(args)?;
    let vehicle_base = args
        .vehicle
        .clone()
        .unwrap_or_else(|| workspace().join(ap.default_vehicle()));
    let out = out_dir(args, ap.name())?;
    let instance = format!("ra{:.3}-{}", ap.name(), std::process::id());
    let (vehicle_file, config, untranslated) = vehicle::write_copy(
        &out,
        &vehicle_base,
        |base| ap.vehicle_keys(&args.sih, base),
        &instance,
        &args.set,
    )?;
    let rc = RcMap::new(&config)?;
    let full_stick_deg = rc.full_stick_deg();
    let script = Script::new(args.quick);
    if let Some((_, d)) = script.holds.iter().find(|(_, d)| d.abs() > full_stick_deg) {
        return Err(HarnessError::Usage(format!(
            "the vehicle file's full stick is {full_stick_deg:.1}°: a {d}° hold does not fit (rc.angle_deg_per_us, rc.*.min_us/max_us)"
        )));
    }
    let _lock = signals::lock()?;
    say(
        epoch,
        &format!(
            "output in {}; vehicle file {}",
            out.display(),
            vehicle_file.display()
        ),
    );
    if !untranslated.is_empty() {
        say(
            epoch,
            &format!(
                "passed to {} only (no key of the stack): {}",
                ap.name(),
                untranslated.join(", ")
            ),
        );
    }
    let setup = Setup {
        out: out.clone(),
        quadctl,
        vehicle_file,
        rc,
        full_stick_deg,
        script,
        epoch,
    };
    let stack_rec = fly_stack(&ap, &setup, args)?;
    write_truth(&out.join("truth-stack.csv"), &stack_rec);
    let stack_sum = report::summarise(&stack_rec);
    let baseline = fly_baseline(&ap, &setup, args);
    let base_rec = baseline.as_ref().ok();
    if let Some(r) = base_rec {
        write_truth(&out.join(format!("truth-{}-alone.csv", ap.name())), r);
    }
    let base_sum = base_rec.map(report::summarise);
    let checks = report::bounds(&stack_sum, base_sum.as_ref(), &setup.script);
    let backend = format!("{:?}", config.actuator.backend);
    let table = report::table(
        &stack_sum,
        base_sum.as_ref(),
        &setup.script,
        &report::Labels {
            autopilot: ap.display_name(),
            backend: &backend,
            baseline_mode: ap.baseline_mode_name(),
            issue: ap.issue(),
        },
        &checks,
    );
    println!("\n{table}");
    let _ = std::fs::write(out.join("summary.txt"), &table);
    if args.json {
        let s = Summary {
            autopilot: ap.name(),
            quick: args.quick,
            params: args
                .sih
                .iter()
                .map(|p| (p.name.clone(), p.value.clone()))
                .collect(),
            vehicle_file: setup.vehicle_file.display().to_string(),
            overrides: &args.set,
            full_stick_deg,
            script: &setup.script,
            stack: &stack_sum,
            baseline: base_sum.as_ref(),
            bounds: &checks,
            bounds_met: checks.iter().all(|c| c.passed),
        };
        let path = out.join("summary.json");
        let text = serde_json::to_string_pretty(&s).unwrap_or_default();
        std::fs::write(&path, text + "\n")
            .map_err(|e| HarnessError::Harness(format!("{}: {e}", path.display())))?;
        println!("summary: {}", path.display());
    }
    baseline.map(|_| ())?;
    if stack_sum.truth_samples == 0 {
        return Err(HarnessError::Harness(
            "no truth in the stack's flight".into(),
        ));
    }
    signals::nap(Duration::ZERO)
}
