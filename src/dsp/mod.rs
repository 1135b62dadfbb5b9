//! The signal core: integrators, anti-alias filters, quantiser, decimator and
//! counter/timer rate quantisation.
//!
//! Architecture invariant: everything here is pure. No I/O, no clock reads, no
//! logging, and no allocation in any `step`; time enters only as sample periods
//! given to constructors. The same types run in the real-time loop, the
//! simulation studies and over recordings.

pub mod butterworth;
pub mod counter;
pub mod decimator;
pub mod integrator;
pub mod quantiser;

pub use butterworth::{AnalogButterworth4, Biquad, DigitalButterworth4};
pub use counter::{COUNTER_CLOCK_HZ, CounterRate};
pub use decimator::AveragingDecimator;
pub use integrator::{DoubleIntegrator, Integrator, Method};
pub use quantiser::{Quantised, Quantiser, Rounding};

/// A parameter given to a signal-core constructor that it cannot use.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("invalid {name} = {value}: {reason}")]
pub struct ParamError {
    /// The parameter's name, with its unit (`fc_hz`, `bits`, ...).
    pub name: &'static str,
    /// The value that was given, as text so integers and floats read naturally.
    pub value: String,
    /// What the value must be.
    pub reason: String,
}

impl ParamError {
    pub(crate) fn new(name: &'static str, value: impl ToString, reason: impl Into<String>) -> Self {
        Self {
            name,
            value: value.to_string(),
            reason: reason.into(),
        }
    }
}

/// Rejects NaN, infinities and values `<= 0`.
pub(crate) fn positive_finite(name: &'static str, value: f64) -> Result<f64, ParamError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(ParamError::new(
            name,
            value,
            "must be a positive finite number",
        ))
    }
}
