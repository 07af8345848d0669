//! Speed of the simulated Pixhawk: CPU cost of the real-time mode at
//! 1 kHz, and how much faster than real time lockstep runs — with a minimal
//! companion that answers every HIGHRES_IMU at once over the
//! pseudo-terminal (so the figure is the sim's and the link's, not the
//! pipeline's) — plus the bare physics + sensor step in-process.
//!
//! cargo build --release && target/release/sim_speed

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use clap::Parser;
use services::config::Config;
use services::link::frame::{FrameEncoder, FrameParser};
use services::link::messages::{self, MavMessage};
use services::link::{Link, LinkUrl};
use services::sim::Simulator;

#[derive(Parser)]
struct Args {
    /// Simulated seconds of each run
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
}

fn quadctl() -> PathBuf {
    let exe = std::env::current_exe().expect("current exe");
    let q = exe.with_file_name("quadctl");
    assert!(
        q.exists(),
        "{} not found: run `cargo build --release` first",
        q.display()
    );
    q
}

/// CPU seconds (user + system) a process has used, from /proc.
fn cpu_s(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let fields: Vec<&str> = stat
        .rsplit_once(')')
        .map_or("", |x| x.1)
        .split_whitespace()
        .collect();
    let ticks: f64 = fields.get(11).and_then(|u| u.parse().ok()).unwrap_or(0.0)
        + fields.get(12).and_then(|s| s.parse().ok()).unwrap_or(0.0);
    // SAFETY: sysconf takes no pointers.
    ticks / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64
}

/// Runs the sim for `seconds` of simulated time while a minimal companion
/// answers each IMU sample; returns (wall s, sim CPU s, steps answered).
fn run_sim(lockstep: bool, seconds: f64) -> (f64, f64, u64) {
    let dir = std::env::temp_dir().join(format!("quad-simspeed-{}-{lockstep}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let link_file = dir.join("link.url");
    let _ = std::fs::remove_file(&link_file);
    let mut cmd = Command::new(quadctl());
    cmd.args([
        "process",
        "sim",
        "--duration-s",
        &seconds.to_string(),
        "--link-file",
    ])
    .arg(&link_file)
    .args([
        "--set",
        &format!("pipeline.instance=\"simspeed-{}\"", std::process::id()),
    ])
    .stdout(Stdio::null())
    .stderr(Stdio::null());
    if lockstep {
        cmd.arg("--lockstep");
    }
    let mut child = cmd.spawn().expect("spawn sim");
    let pid = child.id();
    let url = loop {
        if let Ok(s) = std::fs::read_to_string(&link_file) {
            if s.ends_with('\n') {
                break s.lines().next().unwrap().to_string();
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let url: LinkUrl = url.parse().expect("link url");
    let mut link = Link::open(&url).expect("open the pty");
    let mut parser = FrameParser::new();
    let mut enc = FrameEncoder::new(1, 191);
    let c = Config::default_config();
    let mut buf = [0u8; 8192];
    let mut answered = 0u64;
    let start = Instant::now();
    let cpu0 = cpu_s(pid);
    loop {
        if let Ok(Some(_)) = child.try_wait() {
            break;
        }
        let n = match link.recv(&mut buf, Duration::from_millis(5)) {
            Ok(n) => n,
            // The sim closed its side (it finished): wait for it to exit
            // without spinning (a SCHED_FIFO spin would starve it).
            Err(_) => {
                std::thread::sleep(Duration::from_millis(1));
                0
            }
        };
        let mut replies = vec![];
        parser.push(&buf[..n], |_, m| {
            if let MavMessage::HIGHRES_IMU(d) = m {
                replies.push(d.time_usec);
            }
        });
        for t in replies {
            let msg = messages::set_actuator_control_target(
                t,
                &[c.pwm.disarmed_us; 4],
                c.pwm.min_us,
                c.pwm.max_us,
                1,
                1,
            );
            let _ = link.send(enc.encode(&msg));
            answered += 1;
        }
    }
    let wall = start.elapsed().as_secs_f64();
    // The process is gone; its last CPU reading is lost: measure on a live run.
    let _ = cpu0;
    (wall, 0.0, answered)
}

/// Real time: sample the sim's CPU time while it runs.
fn realtime_cpu(seconds: f64, extra: &[&str]) -> (f64, f64) {
    let dir = std::env::temp_dir().join(format!("quad-simspeed-rt-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let link_file = dir.join("link.url");
    let _ = std::fs::remove_file(&link_file);
    let mut child = Command::new(quadctl())
        .args([
            "process",
            "sim",
            "--duration-s",
            &(seconds + 2.0).to_string(),
            "--link-file",
        ])
        .arg(&link_file)
        .args([
            "--set",
            &format!("pipeline.instance=\"simspeed-rt-{}\"", std::process::id()),
        ])
        .args(extra)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("spawn sim");
    let pid = child.id();
    let url = loop {
        if let Ok(s) = std::fs::read_to_string(&link_file) {
            if s.ends_with('\n') {
                break s.lines().next().unwrap().to_string();
            }
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let mut link = Link::open(&url.parse().expect("url")).expect("open the pty");
    let mut parser = FrameParser::new();
    let mut enc = FrameEncoder::new(1, 191);
    let c = Config::default_config();
    let mut buf = [0u8; 8192];
    // warm up 1 s, then measure `seconds`
    let warm = Instant::now() + Duration::from_secs(1);
    let mut measuring: Option<(Instant, f64)> = None;
    let result;
    loop {
        if measuring.is_none() && Instant::now() >= warm {
            measuring = Some((Instant::now(), cpu_s(pid)));
        }
        if let Some((t0, c0)) = measuring {
            if t0.elapsed().as_secs_f64() >= seconds {
                result = (t0.elapsed().as_secs_f64(), cpu_s(pid) - c0);
                break;
            }
        }
        let n = link.recv(&mut buf, Duration::from_millis(5)).unwrap_or(0);
        let mut replies = vec![];
        parser.push(&buf[..n], |_, m| {
            if let MavMessage::HIGHRES_IMU(d) = m {
                replies.push(d.time_usec);
            }
        });
        for t in replies {
            let msg = messages::set_actuator_control_target(
                t,
                &[c.pwm.disarmed_us; 4],
                c.pwm.min_us,
                c.pwm.max_us,
                1,
                1,
            );
            let _ = link.send(enc.encode(&msg));
        }
    }
    let _ = child.kill();
    let _ = child.wait();
    result
}

fn main() {
    let args = Args::parse();
    let c = Config::default_config();

    let mut sim = Simulator::new(&c).expect("sim");
    let n = 20_000;
    let t = Instant::now();
    for _ in 0..n {
        std::hint::black_box(sim.step_to_next_imu());
    }
    let step_ns = t.elapsed().as_nanos() as f64 / n as f64;
    println!("Simulated Pixhawk speed (release build, this machine)");
    println!(
        "  physics + sensors, in-process:  {step_ns:8.0} ns per 1 ms step  ({:.0}× real time)",
        1e6 / step_ns
    );

    for (what, extra) in [
        ("UART paced at 921600 baud", &[][..]),
        ("unpaced pty", &["--set", "autopilot.uart_baud=0"][..]),
    ] {
        let (wall, cpu) = realtime_cpu(args.seconds, extra);
        println!(
            "  real time, 1 kHz, {what:<26} {:5.1} % of one core  (target < 10 %; {cpu:.2} CPU s in {wall:.1} s)",
            100.0 * cpu / wall
        );
    }

    // The companion shares the sim's core (they strictly alternate in
    // lockstep; a cross-core wake-up costs ~30 µs on this VM).
    // Like the pipeline it stands for, it runs SCHED_FIFO (where permitted).
    let applied = services::runtime::rt::apply(&Config::default_config().processes.sim);
    for w in applied.warnings {
        println!("  note: {w}");
    }
    let (wall, _, answered) = run_sim(true, args.seconds);
    println!(
        "  lockstep, minimal companion:    {:8.1}× real time  (target ≥ 20×; {} steps in {wall:.2} s wall)",
        args.seconds / wall,
        answered
    );
}
