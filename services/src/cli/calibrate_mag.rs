//! `quadctl calibrate-mag`: fits the magnetometer model (4.11) to a
//! recording by (4.13)–(4.15) and prints D, b_m, ε, δ, ϱ of (4.16) and the
//! `[calibration]` keys for ingest's correction (4.17).

use std::fmt::Write as _;
use std::path::PathBuf;

use clap::Args;
use std::path::Path;

use flight_core::estimation::{fit_magnetometer, MagCalibration};
use flight_core::math::Vec3;
use flight_processes::error::CliError;
use flight_report::recording::read_columns;
use flight_settings::config::Config;

#[derive(Debug, Args)]
pub struct CalibrateMagArgs {
    /// CSV with columns mx,my,mz (≥ 1000 samples rotated through all axes)
    #[arg(long)]
    pub input: PathBuf,
    /// ‖m_I‖, in the recording's unit [default: ‖m_I‖ of Section 4.3]
    #[arg(long)]
    pub field_norm: Option<f64>,
}

pub fn run(args: &CalibrateMagArgs) -> Result<(), CliError> {
    let field_norm = match args.field_norm {
        Some(f) => f,
        None => Vec3::from(Config::default_config().observer.mag_ref).norm(),
    };
    let cal = calibrate_file(&args.input, field_norm)?;
    print!("{}", report(&cal, field_norm));
    Ok(())
}

/// Reads mx, my, mz of `input` and fits (4.11) for a field of norm `field_norm`.
pub fn calibrate_file(input: &Path, field_norm: f64) -> Result<MagCalibration, CliError> {
    let table = read_columns(input, &["mx", "my", "mz"], &[], &[])?;
    let samples: Vec<Vec3> = table
        .rows
        .iter()
        .map(|r| Vec3::new(r[0], r[1], r[2]))
        .collect();
    fit_magnetometer(&samples, field_norm)
        .map_err(|e| CliError::Usage(format!("{}: {e}", input.display())))
}

/// The printed result.
pub fn report(cal: &MagCalibration, field_norm: f64) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "magnetometer model (4.11) from {} samples, ‖m_I‖ = {field_norm}",
        cal.samples
    );
    let _ = writeln!(s, "D =");
    for i in 0..3 {
        // + 0.0 turns the −0 of the zero upper triangle into 0
        let r = cal.distortion.row(i).map(|x| x + 0.0);
        let _ = writeln!(s, "  [{:>10.6} {:>10.6} {:>10.6}]", r[0], r[1], r[2]);
    }
    let v = |a: &[f64]| format!("[{:.6}, {:.6}, {:.6}]", a[0], a[1], a[2]);
    let _ = writeln!(s, "b_m = ϱ = {}", v(cal.offset.as_slice()));
    let _ = writeln!(s, "ε = {}", v(&cal.scale));
    let _ = writeln!(s, "δ = {} rad", v(&cal.misalignment_rad));
    let _ = writeln!(
        s,
        "residual: RMS of ‖D⁻¹(m_B − b_m)‖/‖m_I‖ − 1 = {:.2e}\n",
        cal.residual_rms
    );
    s.push_str(&cal.toml_snippet());
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use flight_core::estimation::distortion_matrix;
    use flight_core::math::Quat;
    use std::path::PathBuf;

    fn dir() -> PathBuf {
        let d = std::env::temp_dir().join(format!("quad-calmag-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn fits_a_file_generated_with_4_16() {
        let eps = [0.7215, 0.6998, 0.8479];
        let delta = [-0.0438, -0.0106, 0.0065];
        let rho = Vec3::new(-0.0033, -0.0350, 0.0393);
        let d = distortion_matrix(&eps, &delta);
        let m_i = Vec3::from(Config::default_config().observer.mag_ref);
        // attitudes on a deterministic spiral over the whole sphere of rotations
        let mut text = String::from("t_s,mx,my,mz\n");
        for k in 0..1500 {
            let f = k as f64;
            let q = Quat::from_euler(f * 0.37, (f * 0.011).sin() * 1.4, f * 0.053);
            let m = d * q.rotate_inverse(&m_i) + rho;
            let _ = writeln!(text, "{},{},{},{}", f * 0.01, m.x, m.y, m.z);
        }
        let p = dir().join("mag.csv");
        std::fs::write(&p, text).unwrap();
        let cal = calibrate_file(&p, m_i.norm()).unwrap();
        for i in 0..3 {
            assert!((cal.scale[i] - eps[i]).abs() < 1e-6);
            assert!((cal.misalignment_rad[i] - delta[i]).abs() < 1e-6);
            assert!((cal.offset[i] - rho[i]).abs() < 1e-6);
        }
        let out = report(&cal, m_i.norm());
        assert!(
            out.contains("[calibration]") && out.contains("mag_scale = [0.721500"),
            "{out}"
        );
        // the snippet is valid configuration
        let cfg = Config::from_toml_str(
            &format!("base = \"default\"\n{}", cal.toml_snippet()),
            "snippet",
        )
        .unwrap();
        assert!((cfg.calibration.mag_offset[1] + 0.035).abs() < 1e-6);
    }

    #[test]
    fn malformed_and_degenerate_files_are_input_errors() {
        let p = dir().join("bad.csv");
        std::fs::write(&p, "mx,my,mz\n0.1,0.2,0.3\n0.1,NaN,0.3\n").unwrap();
        let e = calibrate_file(&p, 0.56).unwrap_err();
        let msg = e.to_string();
        assert!(msg.contains("line 3") && msg.contains("my"), "{msg}");
        assert_eq!(e.exit_code(), std::process::ExitCode::from(2));
        let p = dir().join("few.csv");
        std::fs::write(&p, "mx,my,mz\n0.1,0.2,0.3\n0.2,0.1,0.3\n").unwrap();
        let e = calibrate_file(&p, 0.56).unwrap_err();
        assert!(e.to_string().contains("at least 1000"), "{e}");
        assert_eq!(e.exit_code(), std::process::ExitCode::from(2));
    }
}
