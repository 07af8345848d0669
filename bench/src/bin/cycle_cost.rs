//! Cost of one 1 kHz cycle of the flight math: observer step (4.7)/(4.8)
//! with its prefilters, controller step (Chapter 6), mixer (inverse of
//! (3.4)–(3.7)) and PWM (5.5), on a recorded-like hover IMU stream.
//!
//! Prints ns per cycle for each controller and, when valgrind is installed,
//! instructions per cycle (callgrind counts instructions exactly; hardware
//! counters are not available on every VM).
//!
//! cargo run --release -p bench --bin cycle_cost

use std::hint::black_box;
use std::time::Instant;

use clap::Parser;
use flight_core::control::{AttitudeController, ControlInput, Mixer, PwmMap};
use flight_core::estimation::estimator::AttitudeEstimator;
use flight_core::math::{Quat, Vec3};
use flight_core::model::Vehicle;
use flight_settings::config::{Config, ControllerKind};

#[derive(Parser)]
struct Args {
    /// Cycles per timed run
    #[arg(long, default_value_t = 200_000)]
    iterations: u64,
    /// Timed runs per controller (the median is printed)
    #[arg(long, default_value_t = 7)]
    runs: usize,
    /// Only this controller, untimed (used under callgrind)
    #[arg(long, value_parser = ["pd", "pid", "nested"])]
    only: Option<String>,
    /// Skip the callgrind instruction count
    #[arg(long)]
    no_instructions: bool,
}

/// A hover-like IMU stream with deterministic pseudo-noise (BMI055-sized).
fn stream(n: usize) -> Vec<(Vec3, Vec3, Vec3)> {
    let mut x: u64 = 0x9E37_79B9_7F4A_7C15;
    let mut noise = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64 - 0.5
    };
    (0..n)
        .map(|_| {
            let g = Vec3::new(noise(), noise(), noise()) * 0.01;
            let a = Vec3::new(noise() * 0.1, noise() * 0.1, -9.81 + noise() * 0.1);
            let m = Vec3::new(0.158177, -0.010346, 0.537342)
                + Vec3::new(noise(), noise(), noise()) * 0.003;
            (g, a, m)
        })
        .collect()
}

struct Cycle {
    est: AttitudeEstimator,
    ctrl: AttitudeController,
    mixer: Mixer,
    pwm: PwmMap,
    thrust: f64,
}

impl Cycle {
    fn new(c: &Config, kind: ControllerKind) -> Self {
        let v = Vehicle::from_config(&c.vehicle);
        Self {
            est: AttitudeEstimator::new(&c.observer, c.vehicle.gravity_m_s2).expect("observer"),
            ctrl: AttitudeController::new(kind, &c.controller),
            mixer: Mixer::new(&v, &c.mixer),
            pwm: PwmMap::new(&c.pwm, &v),
            thrust: v.weight_n(),
        }
    }

    #[inline(never)]
    fn step(&mut self, s: &(Vec3, Vec3, Vec3), fresh_mag: bool) -> [u16; 4] {
        let e = self.est.update(
            &s.0,
            Some(&s.1),
            if fresh_mag { Some(&s.2) } else { None },
            0.001,
        );
        let out = self.ctrl.step(&ControlInput {
            q_hat: e.q,
            rate_rad_s: e.rate_rad_s,
            q_desired: Quat::IDENTITY,
            dt_s: 0.001,
            integrate: true,
            output_saturated_last_cycle: false,
        });
        let mix = self.mixer.mix(&out.torque_nm, self.thrust, true);
        self.pwm.to_pwm(&mix.motor_rad_s, true)
    }
}

fn run(c: &Config, kind: ControllerKind, data: &[(Vec3, Vec3, Vec3)], n: u64) -> f64 {
    let mut cyc = Cycle::new(c, kind);
    let t = Instant::now();
    let mut acc = 0u64;
    for k in 0..n as usize {
        let p = cyc.step(black_box(&data[k % data.len()]), k % 10 == 0);
        acc = acc.wrapping_add(p[0] as u64);
    }
    black_box(acc);
    t.elapsed().as_nanos() as f64 / n as f64
}

fn kind(name: &str) -> ControllerKind {
    match name {
        "pd" => ControllerKind::Pd,
        "pid" => ControllerKind::Pid,
        _ => ControllerKind::Nested,
    }
}

/// Instructions of `n` cycles under callgrind (the process's whole count).
fn callgrind_instructions(only: &str, n: u64) -> Option<u64> {
    let exe = std::env::current_exe().ok()?;
    let out = std::process::Command::new("valgrind")
        .args(["--tool=callgrind", "--callgrind-out-file=/dev/null"])
        .arg(exe)
        .args([
            "--only",
            only,
            "--iterations",
            &n.to_string(),
            "--no-instructions",
        ])
        .output()
        .ok()?;
    let text = String::from_utf8_lossy(&out.stderr);
    let line = text.lines().find(|l| l.contains("Collected :"))?;
    line.split(':').nth(1)?.trim().replace(',', "").parse().ok()
}

fn main() {
    let args = Args::parse();
    let c = Config::default_config();
    let data = stream(4096);
    if let Some(only) = &args.only {
        run(&c, kind(only), &data, args.iterations);
        return;
    }
    println!("One 1 kHz cycle: observer (4.7)/(4.8) + prefilters, controller, mixer, PWM (5.5)");
    println!(
        "{} cycles × {} runs per controller, median; release build",
        args.iterations, args.runs
    );
    println!(
        "{:<8} {:>12} {:>14} {:>20}",
        "law", "ns/cycle", "min ns/cycle", "instructions/cycle"
    );
    for name in ["pd", "pid", "nested"] {
        let mut t: Vec<f64> = (0..args.runs)
            .map(|_| run(&c, kind(name), &data, args.iterations))
            .collect();
        t.sort_by(f64::total_cmp);
        let instr = if args.no_instructions {
            "—".to_string()
        } else {
            // The difference of two counts removes start-up and set-up.
            match (
                callgrind_instructions(name, 20_000),
                callgrind_instructions(name, 40_000),
            ) {
                (Some(a), Some(b)) if b > a => format!("{:.0}", (b - a) as f64 / 20_000.0),
                _ => "n/a (no valgrind)".into(),
            }
        };
        println!(
            "{:<8} {:>12.1} {:>14.1} {:>20}",
            name,
            t[t.len() / 2],
            t[0],
            instr
        );
    }
    println!("target: ≤ 1000 ns for the three steps together on this machine");
}
