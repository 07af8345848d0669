//! The preflight: its checks in order, and those of this machine (cores,
//! real-time scheduling, memory lock, calibration, shared memory).

use super::link_checks::{
    check_heartbeat, check_streams, check_timesync, measure_streams, open_device,
};
use super::{fail, pipeline_placements, report, CliError, Outcome};
use crate::cli::link_session;
use flight_link::LinkUrl;
use flight_settings::config::Config;

/// The whole preflight. Returns the effective configuration when it passed.
pub fn preflight(config: &Config, config_name: &str) -> Result<(), CliError> {
    let instance = config.instance();
    println!("preflight of instance {instance:?} ({config_name})");

    let url = check_link_url(config)?;

    // ---- this machine ----
    check_cpu_cores(config)?;
    check_real_time(config)?;
    check_calibration(config)?;
    check_shared_memory(&instance)?;

    // ---- the link ----
    let mut session = open_device(config, &url)?;
    let autopilot = check_heartbeat(config, &mut session, &url)?;
    let mut sensors = super::sensor_checks::SensorReport::new(config, autopilot.autopilot);
    let streams = measure_streams(&mut session, config, &mut sensors)?;
    check_streams(config, &url, &streams, &autopilot)?;
    super::sensor_checks::check_sensors(config, autopilot.name(), sensors)?;
    check_timesync(&mut session)?;
    println!("preflight passed");
    Ok(())
}

/// `link URL`: the configured link parses.
fn check_link_url(config: &Config) -> Result<LinkUrl, CliError> {
    let url = match link_session::link_url(config) {
        Ok(u) => u,
        Err(e) => return fail("link URL", e.to_string()),
    };
    report(Outcome::Ok, "link URL", url.to_string())?;
    Ok(url)
}

/// `CPU cores`: every configured core exists and may be pinned to.
fn check_cpu_cores(config: &Config) -> Result<(), CliError> {
    let online = flight_runtime::rt::num_cpus_online();
    let problems = core_problems(config, online, can_pin);
    if !problems.is_empty() {
        return report(Outcome::Fail, "CPU cores", problems.join("; "));
    }
    let placed: Vec<String> = pipeline_placements(config)
        .iter()
        .map(|(r, p)| {
            format!(
                "{}→{}",
                r.name(),
                if p.core < 0 {
                    "any".into()
                } else {
                    p.core.to_string()
                }
            )
        })
        .collect();
    report(
        Outcome::Ok,
        "CPU cores",
        format!("{} ({online} online, pinning permitted)", placed.join(" ")),
    )
}

/// `real time` and `memory lock`: SCHED_FIFO at the highest configured
/// priority, and whether mlockall may lock the whole process.
fn check_real_time(config: &Config) -> Result<(), CliError> {
    let prio = pipeline_placements(config)
        .iter()
        .map(|(_, p)| p.priority)
        .max()
        .unwrap_or(0);
    if prio == 0 {
        report(
            Outcome::Warn,
            "real time",
            "every processes.*.priority is 0: normal scheduling".into(),
        )?;
    } else {
        let rtprio = rlimit(libc::RLIMIT_RTPRIO).map_or("?".to_string(), |r| {
            if r == libc::RLIM_INFINITY {
                "unlimited".into()
            } else {
                r.to_string()
            }
        });
        match probe_fifo(prio) {
            Ok(()) => report(Outcome::Ok, "real time", format!("SCHED_FIFO {prio} permitted (RLIMIT_RTPRIO {rtprio})"))?,
            Err(e) => {
                return report(
                    Outcome::Fail,
                    "real time",
                    format!(
                        "SCHED_FIFO {prio} refused ({e}; RLIMIT_RTPRIO {rtprio}): run as the systemd unit \
                         (LimitRTPRIO=99) or with CAP_SYS_NICE, or set processes.*.priority = 0"
                    ),
                )
            }
        }
        let memlock = rlimit(libc::RLIMIT_MEMLOCK);
        // SAFETY: geteuid takes nothing.
        let root = unsafe { libc::geteuid() } == 0;
        if root || memlock == Some(libc::RLIM_INFINITY) {
            report(Outcome::Ok, "memory lock", "mlockall permitted".into())?;
        } else {
            report(
                Outcome::Warn,
                "memory lock",
                format!(
                    "RLIMIT_MEMLOCK {} kB: mlockall may fail, page faults add latency (LimitMEMLOCK=infinity)",
                    memlock.unwrap_or(0) / 1024
                ),
            )?;
        }
    }
    Ok(())
}

/// `calibration`: every calibration is this vehicle's.
fn check_calibration(config: &Config) -> Result<(), CliError> {
    let cal = calibration_problems(config);
    if !cal.is_empty() {
        return report(
            Outcome::Fail,
            "calibration",
            format!("not this vehicle's: {}", cal.join(", ")),
        );
    }
    report(
        Outcome::Ok,
        "calibration",
        "gyro, accel, mag, rc and esc values present".into(),
    )
}

/// `shared memory`: no live node of this instance, and the remains of a
/// dead one removed.
fn check_shared_memory(instance: &str) -> Result<(), CliError> {
    let shm = link_session::instance_in_use(instance);
    if !shm.live_nodes.is_empty() {
        return report(
            Outcome::Fail,
            "shared memory",
            format!(
                "instance {instance:?} is in use by live node(s) {}: another pipeline runs (systemctl stop quadrotor), \
                 or pick another pipeline.instance",
                shm.live_nodes.join(", ")
            ),
        );
    }
    let removed = match flight_runtime::node::create(&format!("preflight-{}", std::process::id())) {
        Ok((_node, removed)) => removed,
        Err(e) => return report(Outcome::Fail, "shared memory", e.to_string()),
    };
    let after = link_session::instance_in_use(instance);
    if after.dead_nodes > 0 {
        return report(
            Outcome::Fail,
            "shared memory",
            format!(
                "{} dead node(s) on {instance:?}/* could not be removed (permissions of /dev/shm/iox2_*, /tmp/iceoryx2?)",
                after.dead_nodes
            ),
        );
    }
    let detail = if shm.services == 0 {
        format!("nothing of {instance:?} left ({removed} stale node(s) of others removed)")
    } else {
        format!(
            "no live node on {instance:?}/*; the remains of a dead pipeline removed ({} service(s) before, {} after, \
             {removed} stale node(s))",
            shm.services, after.services
        )
    };
    report(Outcome::Ok, "shared memory", detail)
}

/// Whether a thread may be pinned to `core`, tried on a short-lived thread
/// (an isolated core or one outside systemd's CPUAffinity= can still be
/// chosen; a cgroup's cpuset cannot be left).
pub fn can_pin(core: usize) -> bool {
    std::thread::spawn(move || core_affinity::set_for_current(core_affinity::CoreId { id: core }))
        .join()
        .unwrap_or(false)
}

/// The configured cores that do not exist or that a process may not be
/// pinned to.
pub fn core_problems(c: &Config, online: usize, can_pin: impl Fn(usize) -> bool) -> Vec<String> {
    let mut out = vec![];
    for (role, pl) in pipeline_placements(c) {
        if pl.core < 0 {
            continue;
        }
        let core = pl.core as usize;
        if core >= online {
            out.push(format!(
                "processes.{}.core = {core}, but this machine has {online} online core(s) (0–{})",
                role.name(),
                online.saturating_sub(1)
            ));
        } else if !can_pin(core) {
            out.push(format!(
                "processes.{}.core = {core}: pinning there is refused (the cgroup's cpuset, systemd AllowedCPUs=?)",
                role.name()
            ));
        }
    }
    out
}

/// Tries SCHED_FIFO at `priority` on a short-lived thread: the definitive
/// answer (root without CAP_SYS_NICE, RLIMIT_RTPRIO, a cgroup without
/// real-time budget all refuse here exactly as they would in the pipeline).
pub fn probe_fifo(priority: u8) -> Result<(), String> {
    std::thread::spawn(move || {
        use thread_priority::*;
        let p = ThreadPriorityValue::try_from(priority.clamp(1, 99))
            .map(ThreadPriority::Crossplatform)
            .map_err(|e| format!("{e:?}"))?;
        set_thread_priority_and_policy(
            thread_native_id(),
            p,
            ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
        )
        .map_err(|e| format!("{e:?}"))
    })
    .join()
    .unwrap_or_else(|_| Err("the probe thread panicked".into()))
}

fn rlimit(resource: libc::__rlimit_resource_t) -> Option<u64> {
    // SAFETY: getrlimit writes the struct it is given.
    unsafe {
        let mut r: libc::rlimit = core::mem::zeroed();
        (libc::getrlimit(resource, &mut r) == 0).then_some(r.rlim_cur as u64)
    }
}

/// The calibration keys that still hold no value for this vehicle: all zero
/// / identity (never calibrated), or the shipped values of
/// config/default.toml (the simulated vehicle's biases, the thesis's (4.16)
/// and Table 5.1), each with the command that fixes it.
pub fn calibration_problems(c: &Config) -> Vec<String> {
    let d = Config::default_config();
    let (ca, da) = (&c.calibration, &d.calibration);
    let mut out = vec![];
    if ca.gyro_bias_rad_s == [0.0; 3] || ca.gyro_bias_rad_s == da.gyro_bias_rad_s {
        out.push("calibration.gyro_bias_rad_s (quadctl calibrate gyro)".to_string());
    }
    if ca.accel_bias_m_s2 == [0.0; 3] || ca.accel_bias_m_s2 == da.accel_bias_m_s2 {
        out.push("calibration.accel_bias_m_s2 (quadctl calibrate accel)".into());
    }
    let identity = ca.mag_scale == [1.0; 3]
        && ca.mag_misalignment_rad == [0.0; 3]
        && ca.mag_offset == [0.0; 3];
    let shipped = ca.mag_scale == da.mag_scale
        && ca.mag_misalignment_rad == da.mag_misalignment_rad
        && ca.mag_offset == da.mag_offset;
    if (identity || shipped) && !ca.mag_by_autopilot {
        out.push("calibration.mag_* (quadctl calibrate mag, or calibration.mag_by_autopilot = true where the autopilot calibrates it)".into());
    }
    let rc = &c.rc;
    let drc = &d.rc;
    let same = |a: &flight_settings::config::RcChannel, b: &flight_settings::config::RcChannel| {
        (a.min_us, a.trim_us, a.max_us) == (b.min_us, b.trim_us, b.max_us)
    };
    if same(&rc.roll, &drc.roll)
        && same(&rc.pitch, &drc.pitch)
        && same(&rc.yaw, &drc.yaw)
        && same(&rc.throttle, &drc.throttle)
    {
        out.push("rc.* still Table 5.1's transmitter (quadctl calibrate rc)".into());
    }
    if (c.pwm.min_us, c.pwm.max_us) == (d.pwm.min_us, d.pwm.max_us) {
        out.push("pwm.min_us/max_us still Table 5.1's (quadctl calibrate esc)".into());
    }
    out
}
