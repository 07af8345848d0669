//! `quadctl gcs-key new --out FILE` and `quadctl gcs-key show FILE`: the
//! 32-byte MAVLink 2 signing key of the ground-station link (mode 0600),
//! and what to enter in the ground station.

use std::path::PathBuf;

use clap::Subcommand;

use flight_link::signing;
use flight_processes::error::CliError;

#[derive(Debug, Subcommand)]
pub enum GcsKeyCommand {
    /// Make a new random key file (mode 0600; never overwrites a file)
    New {
        /// Where to write the key (then set telemetry.signing_key_file to it)
        #[arg(long)]
        out: PathBuf,
    },
    /// Print the key of a key file as the ground stations take it
    Show {
        /// A key file written by `gcs-key new`
        file: PathBuf,
    },
}

pub fn run(c: &GcsKeyCommand) -> Result<(), CliError> {
    match c {
        GcsKeyCommand::New { out } => {
            let passphrase =
                signing::create_key_file(out).map_err(|e| CliError::Usage(e.to_string()))?;
            let key = signing::key_from_passphrase(&passphrase);
            println!("wrote {} (mode 0600)", out.display());
            println!(
                "passphrase (MAVProxy `signing setup <passphrase>`, QGroundControl and \
                 Mission Planner signing; shown only now, the file keeps its SHA-256): {passphrase}"
            );
            println!("{}", signing::describe_key(&key));
            println!(
                "then: telemetry.signing = \"required\", telemetry.signing_key_file = \"{}\"",
                out.display()
            );
            Ok(())
        }
        GcsKeyCommand::Show { file } => {
            let key = signing::read_key_file(file).map_err(|e| CliError::Usage(e.to_string()))?;
            println!("{}", signing::describe_key(&key));
            println!(
                "(MAVProxy, QGroundControl and Mission Planner take the passphrase printed by \
                 `gcs-key new`: its SHA-256 is this key)"
            );
            Ok(())
        }
    }
}
