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
mod error;
pub mod pendulum;
pub mod prop;

pub use drag::{drag_coefficient, DragFit, DragSample};
pub use error::IdentificationError;
pub use pendulum::{bifilar_inertia, natural_frequency_hz, FrequencyEstimate};
pub use prop::{prop_coefficients, rpm_to_rad_s, PropCoefficients};
