//! `quadctl compare --sweep`: the default scenario flown in lockstep over
//! variations of the simulated vehicle (mass, inertia, motor lag, rotor
//! drag, sensor noise, gyro bias, IMU misalignment). Only `[sim.*]` keys
//! change: the pipeline keeps the configuration it was given, as it would
//! on a vehicle that is not the one it was tuned for.

use clap::Args;

use super::fly::{self, ControllerArg, FlightResult, FlyArgs};
use flight_processes::error::CliError;
use flight_settings::config::Config;

#[derive(Debug, Clone, Args)]
pub struct CompareArgs {
    #[command(flatten)]
    pub fly: FlyArgs,
    /// Fly every controller (or the one given) over the vehicle variations
    /// (in lockstep) and print the worst hover error per controller
    #[arg(long)]
    pub sweep: bool,
    /// Only these variations of the sweep (names as printed, comma-separated)
    #[arg(long, value_delimiter = ',')]
    pub variations: Vec<String>,
}

/// The thesis's hover bounds (roll, pitch, yaw; deg) of Figs. 6.2/6.5/6.9.
pub fn thesis_hover_bounds_deg(c: ControllerArg) -> [f64; 3] {
    match c {
        ControllerArg::Pd => [3.0, 5.0, 2.0],
        ControllerArg::Pid => [3.0, 2.0, 2.0],
        ControllerArg::Nested => [5.0, 2.0, 3.0],
    }
}

/// One variation: its name and the `[sim.*]` overrides for the base config.
pub struct Variation {
    pub name: &'static str,
    pub overrides: Vec<String>,
}

fn set(key: &str, v: impl std::fmt::Display) -> String {
    format!("{key}={v}")
}

fn arr(v: [f64; 3]) -> String {
    format!("[{}, {}, {}]", v[0], v[1], v[2])
}

/// The variations of the sweep, relative to the simulator of `c`.
pub fn variations(c: &Config) -> Vec<Variation> {
    let s = &c.sim;
    let tau = s.motor.time_constant_s;
    let drag = s.aero.rotor_drag_per_s;
    let one_deg_s = 1f64.to_radians();
    let b = s.imu.gyro_bias_rad_s;
    // 2° about the horizontal diagonal: 1.4° in roll and in pitch
    let mis = 2f64.to_radians() * core::f64::consts::FRAC_1_SQRT_2;
    let v = |name, overrides: Vec<String>| Variation { name, overrides };
    vec![
        v("nominal", vec![]),
        v("mass -20%", vec![set("sim.variation.mass_scale", 0.8)]),
        v("mass +20%", vec![set("sim.variation.mass_scale", 1.2)]),
        v(
            "inertia -30%",
            vec![set("sim.variation.inertia_scale", 0.7)],
        ),
        v(
            "inertia +30%",
            vec![set("sim.variation.inertia_scale", 1.3)],
        ),
        v(
            "motor tau -50%",
            vec![set("sim.motor.time_constant_s", tau * 0.5)],
        ),
        v(
            "motor tau +50%",
            vec![set("sim.motor.time_constant_s", tau * 1.5)],
        ),
        v("drag 0", vec![set("sim.aero.rotor_drag_per_s", 0.0)]),
        v(
            "drag x2",
            vec![set("sim.aero.rotor_drag_per_s", drag * 2.0)],
        ),
        v(
            "noise x2",
            vec![
                set(
                    "sim.imu.gyro_noise_density_deg_s_rt_hz",
                    s.imu.gyro_noise_density_deg_s_rt_hz * 2.0,
                ),
                set(
                    "sim.imu.accel_noise_density_ug_rt_hz",
                    s.imu.accel_noise_density_ug_rt_hz * 2.0,
                ),
                set(
                    "sim.imu.vibration_gyro_rad_s",
                    s.imu.vibration_gyro_rad_s * 2.0,
                ),
                set(
                    "sim.imu.vibration_accel_m_s2",
                    s.imu.vibration_accel_m_s2 * 2.0,
                ),
                set(
                    "sim.imu.imbalance_accel_m_s2",
                    s.imu.imbalance_accel_m_s2 * 2.0,
                ),
                set("sim.mag.noise_gauss", s.mag.noise_gauss * 2.0),
            ],
        ),
        v(
            "gyro bias 1deg/s",
            vec![set(
                "sim.imu.gyro_bias_rad_s",
                arr(b.map(|x| x + one_deg_s)),
            )],
        ),
        v(
            "IMU misaligned 2deg",
            vec![set(
                "sim.variation.imu_misalignment_rad",
                arr([mis, mis, 0.0]),
            )],
        ),
    ]
}

/// Whether a flight stayed upright and ended on the ground.
pub fn flew_and_landed(r: &FlightResult) -> bool {
    r.outcome.max_tilt_deg < 60.0 && r.outcome.landed && r.summary.flight_s > 45.0
}

/// `quadctl compare [--sweep]`.
pub fn run(args: &CompareArgs) -> Result<(), CliError> {
    if !args.sweep {
        if !args.variations.is_empty() {
            return Err(CliError::Usage("--variations needs --sweep".into()));
        }
        return fly::compare(&args.fly);
    }
    let mut base = args.fly.clone();
    base.lockstep = true;
    base.no_plots = true;
    let config = fly::flight_config(&base)?;
    let all = variations(&config);
    for name in &args.variations {
        if !all.iter().any(|v| v.name == name) {
            let names: Vec<&str> = all.iter().map(|v| v.name).collect();
            return Err(CliError::Usage(format!(
                "--variations: no variation {name:?} (there are: {})",
                names.join(", ")
            )));
        }
    }
    let chosen: Vec<&Variation> = all
        .iter()
        .filter(|v| args.variations.is_empty() || args.variations.iter().any(|n| n == v.name))
        .collect();
    let controllers = match args.fly.controller {
        Some(c) => vec![c],
        None => vec![ControllerArg::Pd, ControllerArg::Pid, ControllerArg::Nested],
    };

    // rows[variation][controller]
    let mut rows: Vec<Vec<FlightResult>> = vec![];
    // a bar on a terminal, a line per flight elsewhere
    let mut progress = (!args.fly.quiet)
        .then(|| flight_report::progress::Progress::new("sweep", chosen.len() * controllers.len()));
    for v in &chosen {
        let mut row = vec![];
        for &c in &controllers {
            let mut a = base.clone();
            a.controller = Some(c);
            a.overrides.extend(v.overrides.iter().cloned());
            if let Some(p) = &mut progress {
                p.start(&format!("{} / {c:?}", v.name).to_lowercase());
            }
            row.push(fly::fly(&a, false)?);
            if let Some(p) = &mut progress {
                p.finish_step();
            }
        }
        rows.push(row);
    }
    if let Some(p) = progress {
        p.finish();
    }

    if args.fly.json {
        let mut out = vec![];
        for (v, row) in chosen.iter().zip(&rows) {
            for r in row {
                out.push(serde_json::json!({
                    "variation": v.name,
                    "controller": r.summary.controller,
                    "flew_and_landed": flew_and_landed(r),
                    "max_tilt_deg": r.outcome.max_tilt_deg,
                    "landed": r.outcome.landed,
                    "hover_max_err_deg": hover_max(r),
                    "run_dir": r.run_dir,
                }));
            }
        }
        println!("{}", serde_json::Value::Array(out));
    } else {
        println!("Sweep (lockstep, default scenario; hover: max |error| of the true attitude, roll/pitch/yaw °)\n");
        print!("{:<20}", "variation");
        for c in &controllers {
            print!(" {:>28}", format!("{c:?}").to_lowercase());
        }
        println!();
        for (v, row) in chosen.iter().zip(&rows) {
            print!("{:<20}", v.name);
            for r in row {
                let h = hover_max(r);
                let ok = if flew_and_landed(r) {
                    "landed"
                } else {
                    "FAILED"
                };
                print!(
                    " {:>28}",
                    format!("{:.2}/{:.2}/{:.2} {ok}", h[0], h[1], h[2])
                );
            }
            println!();
        }
        println!();
        for (i, c) in controllers.iter().enumerate() {
            let mut worst = [0.0f64; 3];
            for row in &rows {
                let h = hover_max(&row[i]);
                for (w, x) in worst.iter_mut().zip(h) {
                    *w = w.max(x);
                }
            }
            let b = thesis_hover_bounds_deg(*c);
            let within = (0..3).all(|k| worst[k] <= b[k]);
            println!(
                "worst hover {:<7} {:.2}/{:.2}/{:.2}°  (thesis ±{}/±{}/±{}°: {})",
                format!("{c:?}").to_lowercase(),
                worst[0],
                worst[1],
                worst[2],
                b[0],
                b[1],
                b[2],
                if within { "within" } else { "OUTSIDE" }
            );
        }
    }
    let failed = rows
        .iter()
        .flatten()
        .filter(|r| !flew_and_landed(r))
        .count();
    if failed > 0 {
        return Err(CliError::runtime(format!(
            "{failed} sweep flight(s) did not stay upright and land"
        )));
    }
    Ok(())
}

fn hover_max(r: &FlightResult) -> [f64; 3] {
    r.summary.phase("hover").map_or([f64::NAN; 3], |p| {
        [p.roll.max_err_deg, p.pitch.max_err_deg, p.yaw.max_err_deg]
    })
}
