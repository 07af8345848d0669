//! Why an identification failed: the quantity named, never a panic.

/// Why an identification could not be done. Each variant names the quantity.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IdentificationError {
    #[error("{name}: must be a finite number > 0, got {value}")]
    NotPositive { name: &'static str, value: f64 },
    #[error("{name}: {message}")]
    BadRecord { name: &'static str, message: String },
}

/// `Ok(x)` when `x` is finite and > 0, else the error naming `name`.
pub(crate) fn positive(name: &'static str, x: f64) -> Result<f64, IdentificationError> {
    if x.is_finite() && x > 0.0 {
        Ok(x)
    } else {
        Err(IdentificationError::NotPositive { name, value: x })
    }
}
