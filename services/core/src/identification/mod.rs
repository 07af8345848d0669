//! Model identification of Section 3.2: the propeller's thrust and torque
//! coefficients b and κ (3.14)–(3.17) from test-stand data ([`prop`]), and
//! the moments of inertia by the bifilar pendulum (3.18) with the natural
//! frequency found by FFT of the oscillation record ([`pendulum`]); beyond
//! the thesis, the rotor-drag coefficient of the observer's drag model from
//! a flight log ([`drag`]).
//!
//! Everything here runs offline (`quadctl identify-prop`, `quadctl inertia`,
//! `quadctl identify-drag`);
//! bad input is an [`IdentificationError`] naming the quantity, never a panic.

pub mod drag;
pub mod pendulum;
pub mod prop;

pub use drag::{drag_coefficient, DragFit, DragSample};
pub use pendulum::{bifilar_inertia, natural_frequency_hz, FrequencyEstimate};
pub use prop::{prop_coefficients, rpm_to_rad_s, PropCoefficients};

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
