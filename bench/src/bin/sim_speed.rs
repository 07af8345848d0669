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
use flight_link::frame::{FrameEncoder, FrameParser};
use flight_link::messages::{self, MavMessage};
use flight_link::{Link, LinkUrl};
use flight_settings::config::Config;
use flight_sim::Simulator;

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

/// A simulated Pixhawk process and a minimal companion on its pty that
/// answers every HIGHRES_IMU at once with a motor command.
struct Companion {
    child: std::process::Child,
    link: Link,
    parser: FrameParser,
    enc: FrameEncoder,
    config: Config,
    buf: Box<[u8; 8192]>,
}

impl Companion {
    fn start(tag: &str, args: &[&str]) -> Companion {
        let dir = std::env::temp_dir().join(format!("quad-simspeed-{}-{tag}", std::process::id()));
        let _ = std::fs::create_dir_all(&dir);
        let link_file = dir.join("link.url");
        let _ = std::fs::remove_file(&link_file);
        let child = Command::new(quadctl())
            .args(["process", "sim", "--link-file"])
            .arg(&link_file)
            .args([
                "--set",
                &format!(
                    "pipeline.instance=\"simspeed-{tag}-{}\"",
                    std::process::id()
                ),
            ])
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("spawn sim");
        let url = loop {
            if let Ok(s) = std::fs::read_to_string(&link_file) {
                if s.ends_with('\n') {
                    break s.lines().next().unwrap().to_string();
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        let url: LinkUrl = url.parse().expect("link url");
        let mut c = Companion {
            child,
            link: Link::open(&url).expect("open the pty"),
            parser: FrameParser::new(),
            enc: FrameEncoder::new(1, 191),
            config: Config::default_config(),
            buf: Box::new([0u8; 8192]),
        };
        // Like ingest: ask for HIGHRES_IMU at the IMU rate (PX4 streams less by default).
        let rate = c.config.link.imu_stream_hz;
        let req = messages::set_message_interval(messages::ids::HIGHRES_IMU, rate, 0, 0);
        let _ = c.link.send(c.enc.encode(&req));
        c
    }

    /// Waits up to 5 ms for input and answers it; the number of answers.
    fn answer(&mut self) -> u64 {
        let n = match self.link.recv(&mut self.buf[..], Duration::from_millis(5)) {
            Ok(n) => n,
            // The sim closed its side (it finished): wait for it to exit
            // without spinning (a SCHED_FIFO spin would starve it).
            Err(_) => {
                std::thread::sleep(Duration::from_millis(1));
                0
            }
        };
        let mut times = [0u64; 64];
        let mut k = 0;
        self.parser.push(&self.buf[..n], |_, m| {
            if let MavMessage::HIGHRES_IMU(d) = m {
                if k < times.len() {
                    times[k] = d.time_usec;
                    k += 1;
                }
            }
        });
        let c = &self.config;
        for &t in &times[..k] {
            let msg = messages::set_actuator_control_target(
                t,
                &[c.pwm.disarmed_us; 4],
                c.pwm.min_us,
                c.pwm.max_us,
                1,
                1,
            );
            let _ = self.link.send(self.enc.encode(&msg));
        }
        k as u64
    }

    fn exited(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(Some(_)))
    }
}

impl Drop for Companion {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Lockstep for `seconds` of simulated time: (wall s, steps answered).
fn lockstep_speed(seconds: f64) -> (f64, u64) {
    let mut c = Companion::start(
        "lockstep",
        &["--lockstep", "--duration-s", &seconds.to_string()],
    );
    let start = Instant::now();
    let mut answered = 0;
    while !c.exited() {
        answered += c.answer();
    }
    (start.elapsed().as_secs_f64(), answered)
}

/// Real time: the sim's CPU time over `seconds` after 1 s of warm-up.
fn realtime_cpu(seconds: f64, extra: &[&str]) -> (f64, f64) {
    let duration = (seconds + 2.0).to_string();
    let mut args = vec!["--duration-s", duration.as_str()];
    args.extend_from_slice(extra);
    let mut c = Companion::start("rt", &args);
    let pid = c.child.id();
    let warm = Instant::now() + Duration::from_secs(1);
    while Instant::now() < warm {
        c.answer();
    }
    let (t0, c0) = (Instant::now(), cpu_s(pid));
    while t0.elapsed().as_secs_f64() < seconds {
        c.answer();
    }
    (t0.elapsed().as_secs_f64(), cpu_s(pid) - c0)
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
    let applied = flight_runtime::rt::apply(&Config::default_config().processes.sim);
    for w in applied.warnings {
        println!("  note: {w}");
    }
    let (wall, answered) = lockstep_speed(args.seconds);
    println!(
        "  lockstep, minimal companion:    {:8.1}× real time  (target ≥ 20×; {} steps in {wall:.2} s wall)",
        args.seconds / wall,
        answered
    );
}
