//! (being written)
use super::{CalibrateMagArgs, CliError};

pub fn run(_args: &CalibrateMagArgs) -> Result<(), CliError> {
    Err(CliError::Runtime("not yet available".into()))
}
