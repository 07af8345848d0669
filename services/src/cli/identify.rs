//! `quadctl inertia` and `quadctl identify-prop`: Section 3.2 from the
//! command line; `quadctl identify-drag`: the observer's drag coefficient
//! from a flight log. The work is in [`flight_core::identification`]; this module reads
//! the record, checks the arguments and formats the result.

use std::fmt::Write as _;
use std::path::PathBuf;

use clap::Args;

use flight_core::identification::{
    bifilar_inertia, natural_frequency_hz, prop_coefficients, IdentificationError,
};
use flight_processes::error::CliError;
use flight_report::recording::{read_columns, InputError};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Axis {
    Roll,
    Pitch,
    Yaw,
}

#[derive(Debug, Args)]
// negative numbers reach the range check, which names the flag
#[command(allow_negative_numbers = true)]
pub struct InertiaArgs {
    /// CSV with columns t_s and angle (any unit: only its frequency matters)
    #[arg(long)]
    pub input: PathBuf,
    #[arg(long, value_enum)]
    pub axis: Axis,
    /// Distance between the strings, m
    #[arg(long)]
    pub d: f64,
    /// Length of the strings, m
    #[arg(long)]
    pub l: f64,
    /// Mass of the suspended body, kg
    #[arg(long)]
    pub m: f64,
    /// Gravity, m/s²
    #[arg(long, default_value_t = 9.81)]
    pub g: f64,
}

#[derive(Debug, Args)]
// negative numbers reach the range check, which names the flag
#[command(allow_negative_numbers = true)]
pub struct IdentifyPropArgs {
    /// Steady-state thrust in kilogram-force (Table 3.1: 0.527)
    #[arg(long)]
    pub thrust_kg: f64,
    /// Reactive torque, N·m (Table 3.1: 0.08)
    #[arg(long)]
    pub torque_nm: f64,
    /// Propeller speed, rpm (Table 3.1: 6620)
    #[arg(long)]
    pub rpm: f64,
    /// Gravity used to turn kgf into N
    #[arg(long, default_value_t = 9.81)]
    pub g: f64,
}

#[derive(Debug, Clone, Args)]
pub struct IdentifyDragArgs {
    /// flight.ulg, or a run folder (runs/<ts>/)
    pub log: PathBuf,
}

/// A command-line number that must be finite and > 0.
fn positive_arg(flag: &str, x: f64) -> Result<f64, CliError> {
    if x.is_finite() && x > 0.0 {
        Ok(x)
    } else {
        Err(CliError::Usage(format!(
            "{flag}: must be a finite number > 0, got {x}"
        )))
    }
}

fn usage(e: IdentificationError) -> CliError {
    match e {
        IdentificationError::NotPositive { name, value } => CliError::Usage(format!(
            "--{}: must be a finite number > 0, got {value}",
            name.replace('_', "-")
        )),
        other => CliError::Usage(other.to_string()),
    }
}

/// The report of `quadctl inertia` (printed by [`inertia`]).
pub fn inertia_report(args: &InertiaArgs) -> Result<String, CliError> {
    let d = positive_arg("--d", args.d)?;
    let l = positive_arg("--l", args.l)?;
    let m = positive_arg("--m", args.m)?;
    let g = positive_arg("--g", args.g)?;
    let table = read_columns(&args.input, &["t_s", "angle"], &[], &[])?;
    let t: Vec<f64> = table.rows.iter().map(|r| r[0]).collect();
    let a: Vec<f64> = table.rows.iter().map(|r| r[1]).collect();
    let est = natural_frequency_hz(&t, &a).map_err(|e| {
        CliError::Input(InputError::Content {
            path: args.input.clone(),
            message: e.to_string(),
        })
    })?;
    let i = bifilar_inertia(d, l, m, g, est.frequency_hz).map_err(usage)?;
    let axis = match args.axis {
        Axis::Roll => "roll",
        Axis::Pitch => "pitch",
        Axis::Yaw => "yaw",
    };
    let mut s = String::new();
    let _ = writeln!(
        s,
        "record: {} samples over {:.3} s at {:.3} Hz{}",
        est.samples,
        est.duration_s,
        est.sample_rate_hz,
        if est.resampled {
            " (uneven timestamps: resampled)"
        } else {
            ""
        }
    );
    let _ = writeln!(
        s,
        "f_n = {:.6} Hz (FFT peak {:.0}× the median spectrum)",
        est.frequency_hz, est.peak_to_median
    );
    let _ = writeln!(
        s,
        "I_{axis} = {i:.6} kg·m²  (3.18) with d = {d} m, l = {l} m, m = {m} kg, g = {g} m/s²"
    );
    Ok(s)
}

/// The report of `quadctl identify-prop` (printed by [`identify_prop`]).
pub fn identify_prop_report(args: &IdentifyPropArgs) -> Result<String, CliError> {
    let p = prop_coefficients(args.thrust_kg, args.torque_nm, args.rpm, args.g).map_err(usage)?;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "ϖ = {:.4} rad/s ({} rpm), 𝒯 = {:.5} N, Q = {} N·m",
        p.omega_rad_s, args.rpm, p.thrust_n, p.torque_nm
    );
    let _ = writeln!(s, "b = {:.5e} N·s²/rad²  (3.16)", p.b);
    let _ = writeln!(s, "κ = {:.5e} N·m·s²/rad²  (3.17)", p.kappa);
    Ok(s)
}

/// The report of `quadctl identify-drag`: μ of the observer's drag model
/// from a flight log. The velocity is the autopilot's (LOCAL_POSITION_NED,
/// logged with the IMU when `link.velocity_stream_hz` > 0), rotated into the
/// body by the logged estimate; a log of the simulated Pixhawk without it
/// uses the simulator's true velocity and attitude.
pub fn identify_drag_report(args: &IdentifyDragArgs) -> Result<String, CliError> {
    use flight_core::identification::{drag_coefficient, DragSample};
    use flight_core::math::{Quat, Vec3};
    use ipc_types::{attitude_status, imu_valid};
    use std::collections::HashMap;
    let path = super::plot::ulog_path(&args.log)
        .ok_or_else(|| CliError::Usage(format!("{}: no flight.ulg in it", args.log.display())))?;
    let log = super::plot::read_ulog(&path)?;
    let content = |message: String| {
        CliError::Input(InputError::Content {
            path: path.clone(),
            message,
        })
    };
    let rp = flight_report::replay::imu_samples(&log).map_err(content)?;
    let att = flight_report::replay::attitude_samples(&log).map_err(content)?;
    let airborne: HashMap<u64, [f64; 4]> = att
        .iter()
        .filter(|a| a.status & attitude_status::AIRBORNE != 0)
        .filter(|a| a.status & attitude_status::VALID != 0)
        .map(|a| (a.trace.imu_seq, a.q))
        .collect();
    let has_velocity = rp.iter().any(|s| s.valid & imu_valid::VELOCITY != 0);
    let truth: HashMap<u64, ([f64; 4], [f64; 3])> = if has_velocity {
        HashMap::new()
    } else {
        flight_report::replay::truth_samples(&log)
            .map_err(content)?
            .iter()
            .map(|t| (t.sim_time_us, (t.q, t.velocity_m_s)))
            .collect()
    };
    if !has_velocity && truth.is_empty() {
        return Err(content(
            "the log has no velocity: fly with link.velocity_stream_hz = 30 (the autopilot's LOCAL_POSITION_NED is then logged with the IMU)".into(),
        ));
    }
    let samples: Vec<DragSample> = rp
        .iter()
        .filter(|s| s.valid & imu_valid::ACCEL != 0)
        .filter_map(|s| {
            let q_est = airborne.get(&s.trace.imu_seq)?;
            let (q, v_n) = if has_velocity {
                (s.valid & imu_valid::VELOCITY != 0).then_some((*q_est, s.velocity_ned_m_s))?
            } else {
                *truth.get(&s.trace.sensor_time_us)?
            };
            Some(DragSample {
                accel_b_m_s2: Vec3::from(s.accel_m_s2),
                velocity_b_m_s: Quat::from_array(q).rotate_inverse(&Vec3::from(v_n)),
            })
        })
        .collect();
    let fit = drag_coefficient(&samples).map_err(|e| content(e.to_string()))?;
    let source = if has_velocity {
        "the autopilot's velocity (LOCAL_POSITION_NED) in the estimated body frame"
    } else {
        "the simulator's true velocity and attitude"
    };
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{} airborne samples, speeds up to {:.1} m/s, from {source}",
        fit.samples, fit.max_speed_m_s
    );
    let _ = writeln!(
        s,
        "μ = {:.3} 1/s (f_B,xy = −μ v_B,xy; R² {:.2}, residual {:.2} m/s² RMS)",
        fit.drag_per_s, fit.r_squared, fit.residual_rms_m_s2
    );
    let _ = writeln!(s, "[observer]\ndrag_per_s = {:.3}", fit.drag_per_s);
    Ok(s)
}

pub fn identify_drag(args: &IdentifyDragArgs) -> Result<(), CliError> {
    print!("{}", identify_drag_report(args)?);
    Ok(())
}

pub fn inertia(args: &InertiaArgs) -> Result<(), CliError> {
    print!("{}", inertia_report(args)?);
    Ok(())
}

pub fn identify_prop(args: &IdentifyPropArgs) -> Result<(), CliError> {
    print!("{}", identify_prop_report(args)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;
    use std::path::PathBuf;

    fn prop(thrust_kg: f64, torque_nm: f64, rpm: f64) -> IdentifyPropArgs {
        IdentifyPropArgs {
            thrust_kg,
            torque_nm,
            rpm,
            g: 9.81,
        }
    }

    fn pendulum_csv(name: &str, f_hz: f64) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("quad-identify-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join(name);
        let mut out = String::from("t_s,angle\n");
        for k in 0..6000 {
            let t = k as f64 * 0.01;
            let a = 3.0 * (-t / 20.0).exp() * (core::f64::consts::TAU * f_hz * t).sin() + 0.7;
            out.push_str(&format!("{t:.3},{a:.6}\n"));
        }
        std::fs::File::create(&p)
            .unwrap()
            .write_all(out.as_bytes())
            .unwrap();
        p
    }

    fn inertia_args(input: PathBuf, d: f64) -> InertiaArgs {
        InertiaArgs {
            input,
            axis: Axis::Roll,
            d,
            l: 0.540,
            m: 1.3913,
            g: 9.81,
        }
    }

    #[test]
    fn identify_prop_prints_b_and_kappa_of_table_3_1() {
        let s = identify_prop_report(&prop(0.527, 0.08, 6620.0)).unwrap();
        assert!(s.contains("b = 1.07574e-5"), "{s}");
        assert!(s.contains("κ = 1.66463e-7"), "{s}");
        assert!(s.contains("693.2448"), "{s}");
    }

    #[test]
    fn identify_prop_bad_values_are_usage_errors_naming_the_flag() {
        for (a, flag) in [
            (prop(-0.527, 0.08, 6620.0), "--thrust-kg"),
            (prop(0.527, 0.0, 6620.0), "--torque-nm"),
            (prop(0.527, 0.08, f64::NAN), "--rpm"),
        ] {
            let e = identify_prop_report(&a).unwrap_err();
            assert!(matches!(e, CliError::Usage(_)), "{e:?}");
            assert!(e.to_string().starts_with(flag), "{e}");
            assert_eq!(e.exit_code(), std::process::ExitCode::from(2));
        }
    }

    #[test]
    fn a_negative_number_on_the_command_line_reaches_the_check() {
        use clap::Parser;
        let cli = super::super::Cli::try_parse_from([
            "quadctl",
            "identify-prop",
            "--thrust-kg",
            "-0.5",
            "--torque-nm",
            "0.08",
            "--rpm",
            "6620",
        ])
        .unwrap();
        let Some(super::super::Command::IdentifyProp(a)) = cli.command else {
            panic!("parsed as {:?}", cli.command);
        };
        let e = identify_prop_report(&a).unwrap_err();
        assert!(e.to_string().starts_with("--thrust-kg"), "{e}");
    }

    #[test]
    fn inertia_from_a_record_prints_f_n_and_i() {
        let p = pendulum_csv("roll.csv", 1.06665);
        let s = inertia_report(&inertia_args(p, 0.285)).unwrap();
        assert!(s.contains("f_n = 1.0666"), "{s}");
        assert!(s.contains("I_roll = 0.0114"), "{s}");
    }

    #[test]
    fn inertia_bad_arguments_and_files() {
        let p = pendulum_csv("roll2.csv", 1.06665);
        let e = inertia_report(&inertia_args(p.clone(), -0.285)).unwrap_err();
        assert!(matches!(e, CliError::Usage(_)) && e.to_string().starts_with("--d"));
        let mut a = inertia_args(p, 0.285);
        a.m = f64::NAN;
        let e = inertia_report(&a).unwrap_err();
        assert!(e.to_string().starts_with("--m"), "{e}");
        // a file without the angle column
        let dir = std::env::temp_dir().join(format!("quad-identify-{}", std::process::id()));
        let bad = dir.join("bad.csv");
        std::fs::write(&bad, "t_s,roll\n0,1\n").unwrap();
        let e = inertia_report(&inertia_args(bad, 0.285)).unwrap_err();
        assert!(e.to_string().contains("angle"), "{e}");
        assert_eq!(e.exit_code(), std::process::ExitCode::from(2));
        // a record too short to analyse names the file
        let short = dir.join("short.csv");
        std::fs::write(&short, "t_s,angle\n0,1\n0.01,2\n").unwrap();
        let e = inertia_report(&inertia_args(short, 0.285)).unwrap_err();
        assert!(
            e.to_string().contains("short.csv") && e.to_string().contains("t_s"),
            "{e}"
        );
    }
}
