//! The observer offline on a recording with optical ground truth (the
//! BROAD benchmark's form, `services/tests/data/broad/README.md`): the
//! configuration's observer, run sample by sample on the file, scored
//! against the truth as the benchmark scores the published filters.
//!
//! ```sh
//! cargo run -p services --example estimate_csv [recording.csv.gz] [config.toml]
//! ```
//! Without arguments: a cut trial kept in the repository and
//! `config/observer-broad.toml` (the observer's options for a hand-carried
//! sensor; the default configuration is tuned for flight: its rotor-drag
//! model does not hold in a hand).

use std::path::PathBuf;

use flight_core::estimation::ObserverSettings;
use flight_settings::config::Config;
use services::broad;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let file = args.next().map(PathBuf::from).unwrap_or_else(|| {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("tests/data/broad/15_undisturbed_fast_translation_A.csv.gz")
    });
    let config = match args.next() {
        Some(p) => Config::load(p.as_ref())?,
        None => Config::load(
            &PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config/observer-broad.toml"),
        )?,
    };
    let recording = broad::load(&file, None).map_err(|e| format!("{}: {e}", file.display()))?;
    let settings = ObserverSettings::from_config(&config.observer, config.vehicle.gravity_m_s2);
    let s = broad::run(&recording, &settings)?;
    println!(
        "{}: {} samples, {} scored: RMSE total {:.2}°, heading {:.2}°, inclination {:.2}°",
        file.display(),
        recording.len(),
        s.samples,
        s.total_deg,
        s.heading_deg,
        s.inclination_deg
    );
    Ok(())
}
