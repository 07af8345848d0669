//! `quadctl estimate`: the observer (4.7)/(4.8) over a recorded IMU log,
//! offline. dt comes from the timestamps; Q̂(0) from the first
//! accelerometer + magnetometer sample unless `--initial-euler-deg` is given.
//! A magnetometer sample equal to the previous row's is taken as a repeat of
//! a slower magnetometer (held, not fresh).

use std::fmt::Write as _;
use std::path::PathBuf;

use clap::Args;
use std::io::Write as _;
use std::path::Path;

use flight_core::estimation::{initial_attitude, AttitudeEstimator, MagInput};
use flight_core::math::{Quat, Vec3};
use flight_processes::error::CliError;
use flight_report::recording::{read_columns, InputError};
use flight_settings::config::{Config, ObserverConfig};

#[derive(Debug, Args)]
pub struct EstimateArgs {
    /// CSV with header t_s,gx,gy,gz,ax,ay,az,mx,my,mz (rad/s, m/s², any mag unit); .csv.gz read directly
    #[arg(long)]
    pub input: PathBuf,
    /// Output CSV: t_s,qw,qx,qy,qz,roll_deg,pitch_deg,yaw_deg,bx,by,bz
    #[arg(long)]
    pub output: PathBuf,
    /// m_I in the earth (NED) frame, any unit [default: the value of Section 4.3]
    #[arg(long, value_name = "N,E,D", value_parser = parse_vec3)]
    pub mag_ref: Option<[f64; 3]>,
    /// Initial roll,pitch,yaw in degrees [default: from the first accelerometer + magnetometer sample]
    #[arg(long, value_name = "R,P,Y", value_parser = parse_vec3, allow_hyphen_values = true)]
    pub initial_euler_deg: Option<[f64; 3]>,
    /// Observer gains k1,k2,k3,k4 [default: (4.18)]
    #[arg(long, value_name = "K1,K2,K3,K4", value_parser = parse_vec4)]
    pub gains: Option<[f64; 4]>,
    /// k_b of (4.8)
    #[arg(long)]
    pub kb: Option<f64>,
    /// Δ of sat_Δ (4.4), rad/s
    #[arg(long)]
    pub delta: Option<f64>,
    /// Accelerometer prefilter cutoff, Hz [default 40]
    #[arg(long)]
    pub accel_cutoff_hz: Option<f64>,
    /// Magnetometer prefilter cutoff, Hz [default 10]
    #[arg(long)]
    pub mag_cutoff_hz: Option<f64>,
    /// Configuration file whose [observer] section gives the defaults (without one: config/thesis.toml, the thesis observer)
    #[arg(long)]
    pub config: Option<PathBuf>,
}

fn parse_list<const N: usize>(s: &str) -> Result<[f64; N], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != N {
        return Err(format!(
            "expected {N} comma-separated numbers, got {}",
            parts.len()
        ));
    }
    let mut out = [0.0; N];
    for (o, p) in out.iter_mut().zip(parts) {
        *o = p
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("{p:?} is not a finite number"))?;
    }
    Ok(out)
}

fn parse_vec3(s: &str) -> Result<[f64; 3], String> {
    parse_list::<3>(s)
}

fn parse_vec4(s: &str) -> Result<[f64; 4], String> {
    parse_list::<4>(s)
}

const COLUMNS: [&str; 10] = ["t_s", "gx", "gy", "gz", "ax", "ay", "az", "mx", "my", "mz"];

pub fn run(args: &EstimateArgs) -> Result<(), CliError> {
    // A recording is not known to be a multirotor in flight: without a
    // file, the thesis observer (what the options' defaults describe), not
    // the flying default's rotor-drag model.
    let config = match &args.config {
        Some(p) => Config::load(p)?,
        None => Config::thesis_config(),
    };
    let observer = observer_config(&config, args)?;
    let rows = estimate_file(
        &args.input,
        &args.output,
        &observer,
        config.vehicle.gravity_m_s2,
        args.initial_euler_deg,
    )?;
    eprintln!(
        "quadctl estimate: {rows} samples from {} written to {}",
        args.input.display(),
        args.output.display()
    );
    Ok(())
}

/// `[observer]` of the configuration with the command-line options laid
/// over it, checked like the configuration file.
fn observer_config(config: &Config, args: &EstimateArgs) -> Result<ObserverConfig, CliError> {
    let mut o = config.observer.clone();
    if let Some(m) = args.mag_ref {
        o.mag_ref = m;
    }
    if let Some([k1, k2, k3, k4]) = args.gains {
        (o.k1, o.k2, o.k3, o.k4) = (k1, k2, k3, k4);
    }
    if let Some(kb) = args.kb {
        o.kb = kb;
    }
    if let Some(d) = args.delta {
        o.delta = d;
    }
    if let Some(f) = args.accel_cutoff_hz {
        o.accel_cutoff_hz = f;
    }
    if let Some(f) = args.mag_cutoff_hz {
        o.mag_cutoff_hz = f;
    }
    let mut check = config.clone();
    check.observer = o.clone();
    let problems: Vec<String> = check
        .validate()
        .into_iter()
        .filter(|p| p.starts_with("observer."))
        .collect();
    if !problems.is_empty() {
        return Err(CliError::Usage(format!(
            "invalid observer settings:\n  {}",
            problems.join("\n  ")
        )));
    }
    Ok(o)
}

/// Runs the observer over `input` and writes `output`; returns the number of
/// samples. Errors name the file, line and column.
pub fn estimate_file(
    input: &Path,
    output: &Path,
    observer: &ObserverConfig,
    gravity_m_s2: f64,
    initial_euler_deg: Option<[f64; 3]>,
) -> Result<usize, CliError> {
    let table = read_columns(input, &COLUMNS, &[], &[])?;
    let mut est = AttitudeEstimator::new(observer, gravity_m_s2)
        .map_err(|e| CliError::Usage(e.to_string()))?;
    let row = |i: usize| -> (f64, Vec3, Vec3, Vec3) {
        let r = &table.rows[i];
        (
            r[0],
            Vec3::new(r[1], r[2], r[3]),
            Vec3::new(r[4], r[5], r[6]),
            Vec3::new(r[7], r[8], r[9]),
        )
    };
    // timestamps first, so a bad file writes nothing
    for i in 1..table.rows.len() {
        if table.rows[i][0] <= table.rows[i - 1][0] {
            return Err(InputError::Cell {
                path: input.to_path_buf(),
                line: table.lines[i],
                column: 1,
                name: "t_s".into(),
                message: format!(
                    "{} does not increase (previous row {})",
                    table.rows[i][0],
                    table.rows[i - 1][0]
                ),
            }
            .into());
        }
    }
    let (_, _, a0, m0) = row(0);
    let q0 = match initial_euler_deg {
        Some([r, p, y]) => Quat::from_euler(r.to_radians(), p.to_radians(), y.to_radians()),
        None => initial_attitude(&a0, &m0, &Vec3::from(observer.mag_ref)).map_err(|e| {
            InputError::Line {
                path: input.to_path_buf(),
                line: table.lines[0],
                message: format!("no initial attitude from the first sample: {e}"),
            }
        })?,
    };
    est.reset(&q0, &Vec3::from(observer.initial_bias_rad_s));

    let mut out = String::with_capacity(table.rows.len() * 120);
    out.push_str("t_s,qw,qx,qy,qz,roll_deg,pitch_deg,yaw_deg,bx,by,bz\n");
    let n = table.rows.len();
    let dt0 = if n > 1 {
        table.rows[1][0] - table.rows[0][0]
    } else {
        1e-3
    };
    let mut prev_mag: Option<Vec3> = None;
    for i in 0..n {
        let (t, g, a, m) = row(i);
        let dt = if i == 0 {
            dt0
        } else {
            t - table.rows[i - 1][0]
        };
        let mag = if prev_mag == Some(m) {
            MagInput::Held
        } else {
            MagInput::Fresh(&m)
        };
        prev_mag = Some(m);
        let e = est.update_with_mag(&g, Some(&a), mag, dt);
        let [r, p, y] = e.q.to_euler().map(f64::to_degrees);
        let _ = writeln!(
            out,
            "{t},{:.9},{:.9},{:.9},{:.9},{r:.5},{p:.5},{y:.5},{:.8},{:.8},{:.8}",
            e.q.eta, e.q.q.x, e.q.q.y, e.q.q.z, e.bias_rad_s.x, e.bias_rad_s.y, e.bias_rad_s.z
        );
    }
    let write_err =
        |e: std::io::Error| CliError::context(format!("{}: cannot write", output.display()), e);
    let mut f = std::fs::File::create(output).map_err(write_err)?;
    f.write_all(out.as_bytes()).map_err(write_err)?;
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn dir() -> PathBuf {
        let d = std::env::temp_dir().join(format!("quad-estimate-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn observer() -> ObserverConfig {
        Config::thesis_config().observer
    }

    /// A level, resting IMU turned 40° in yaw, 1 kHz, `n` rows.
    fn recording(n: usize) -> String {
        let q = Quat::from_euler(0.0, 0.0, 40f64.to_radians());
        let a = q.rotate_inverse(&Vec3::new(0.0, 0.0, -9.81));
        let m = q.rotate_inverse(&Vec3::from(observer().mag_ref));
        let mut s = String::from("t_s,gx,gy,gz,ax,ay,az,mx,my,mz,extra\n");
        for k in 0..n {
            let _ = writeln!(
                s,
                "{},0,0,0,{},{},{},{},{},{},7",
                k as f64 * 1e-3,
                a.x,
                a.y,
                a.z,
                m.x,
                m.y,
                m.z
            );
        }
        s
    }

    #[test]
    fn estimates_a_small_file_from_the_first_sample() {
        let d = dir();
        let (i, o) = (d.join("imu.csv"), d.join("att.csv"));
        std::fs::write(&i, recording(500)).unwrap();
        let n = estimate_file(&i, &o, &observer(), 9.81, None).unwrap();
        assert_eq!(n, 500);
        let t = read_columns(
            &o,
            &[
                "t_s",
                "qw",
                "qx",
                "qy",
                "qz",
                "roll_deg",
                "pitch_deg",
                "yaw_deg",
                "bx",
            ],
            &[],
            &[],
        )
        .unwrap();
        assert_eq!(t.rows.len(), 500);
        let last = t.rows.last().unwrap();
        assert!((last[7] - 40.0).abs() < 1e-3, "yaw {}", last[7]);
        assert!(last[5].abs() < 1e-3 && last[6].abs() < 1e-3);
        let qn =
            (last[1] * last[1] + last[2] * last[2] + last[3] * last[3] + last[4] * last[4]).sqrt();
        assert!((qn - 1.0).abs() < 1e-8);
    }

    #[test]
    fn initial_euler_overrides_the_first_sample() {
        let d = dir();
        let (i, o) = (d.join("imu2.csv"), d.join("att2.csv"));
        std::fs::write(&i, recording(10)).unwrap();
        estimate_file(&i, &o, &observer(), 9.81, Some([-30.0, -30.0, -30.0])).unwrap();
        let t = read_columns(&o, &["roll_deg", "pitch_deg"], &[], &[]).unwrap();
        assert!((t.rows[0][0] + 30.0).abs() < 1.0 && (t.rows[0][1] + 30.0).abs() < 1.0);
    }

    #[test]
    fn malformed_input_names_line_and_column() {
        let d = dir();
        let o = d.join("never.csv");
        // a non-number
        let i = d.join("bad.csv");
        let mut text = recording(5);
        text = text.replacen("\n0.002,0,", "\n0.002,x,", 1);
        std::fs::write(&i, text).unwrap();
        let e = estimate_file(&i, &o, &observer(), 9.81, None).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("line 4") && msg.contains("column 2") && msg.contains("gx"),
            "{msg}"
        );
        assert_eq!(e.exit_code(), std::process::ExitCode::from(2));
        // time going back
        let i = d.join("back.csv");
        std::fs::write(&i, recording(5).replacen("\n0.003,", "\n0.001,", 1)).unwrap();
        let msg = estimate_file(&i, &o, &observer(), 9.81, None)
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("line 5") && msg.contains("t_s") && msg.contains("increase"),
            "{msg}"
        );
        // a missing column
        let i = d.join("nomag.csv");
        std::fs::write(&i, "t_s,gx,gy,gz,ax,ay,az\n0,0,0,0,0,0,-9.8\n").unwrap();
        let msg = estimate_file(&i, &o, &observer(), 9.81, None)
            .unwrap_err()
            .to_string();
        assert!(msg.contains("mx"), "{msg}");
        // no gravity in the first sample
        let i = d.join("zero.csv");
        std::fs::write(&i, "t_s,gx,gy,gz,ax,ay,az,mx,my,mz\n0,0,0,0,0,0,0,1,0,0\n").unwrap();
        let msg = estimate_file(&i, &o, &observer(), 9.81, None)
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("line 2") && msg.contains("initial attitude"),
            "{msg}"
        );
        assert!(!o.exists());
    }

    #[test]
    fn bad_options_are_usage_errors() {
        let args = EstimateArgs {
            input: "x".into(),
            output: "y".into(),
            mag_ref: None,
            initial_euler_deg: None,
            gains: Some([0.8, 0.3, 0.01, 0.02]),
            kb: None,
            delta: None,
            accel_cutoff_hz: None,
            mag_cutoff_hz: None,
            config: None,
        };
        let e = observer_config(&Config::default_config(), &args).unwrap_err();
        assert!(matches!(e, CliError::Usage(_)));
        assert!(e.to_string().contains("observer.k3"), "{e}");
    }
}
