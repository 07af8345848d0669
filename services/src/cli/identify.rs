//! (being written)
use super::{CliError, IdentifyPropArgs, InertiaArgs};

pub fn inertia(_args: &InertiaArgs) -> Result<(), CliError> {
    Err(CliError::Runtime("not yet available".into()))
}

pub fn identify_prop(_args: &IdentifyPropArgs) -> Result<(), CliError> {
    Err(CliError::Runtime("not yet available".into()))
}
