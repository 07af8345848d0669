//! (being written)
use super::{CliError, EstimateArgs};

pub fn run(_args: &EstimateArgs) -> Result<(), CliError> {
    Err(CliError::Runtime("not yet available".into()))
}
