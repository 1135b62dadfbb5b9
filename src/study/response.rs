//! Fig. 40: frequency response of each integrator and of the ideal 1/(jω), from
//! near DC up to the folding frequency.

use crate::dsp::{Method, ParamError};
use std::f64::consts::PI;

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ResponseRow {
    pub freq_hz: f64,
    /// A method name, or `ideal`.
    pub method: &'static str,
    /// |H| in seconds (the gain of an integrator); infinite at a pole (JSON: null).
    pub magnitude: f64,
    pub magnitude_db: f64,
    pub phase_deg: f64,
}

/// `points` frequencies evenly spaced from fs/2/points to fs/2 inclusive.
pub fn table(fs_hz: f64, points: usize) -> Result<Vec<ResponseRow>, ParamError> {
    crate::dsp::positive_finite("fs_hz", fs_hz)?;
    if points == 0 {
        return Err(ParamError::new("points", points, "must be at least 1"));
    }
    let mut rows = Vec::with_capacity(points * 5);
    for i in 1..=points {
        let f = fs_hz / 2.0 * i as f64 / points as f64;
        let w = 2.0 * PI * f;
        rows.push(row(f, "ideal", 1.0 / w, -90.0));
        for m in Method::ALL {
            let h = m.frequency_response(f, fs_hz);
            let (mag, phase) = if h.norm().is_finite() {
                (h.norm(), h.arg().to_degrees())
            } else {
                (f64::INFINITY, f64::NAN)
            };
            rows.push(row(f, m.name(), mag, phase));
        }
    }
    Ok(rows)
}

fn row(freq_hz: f64, method: &'static str, magnitude: f64, phase_deg: f64) -> ResponseRow {
    ResponseRow {
        freq_hz,
        method,
        magnitude,
        magnitude_db: 20.0 * magnitude.log10(),
        phase_deg,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn report_claims_about_fig_40() {
        // "The gain of Simpson integrator becomes infinite at the folding frequency
        // while the gain of trapezoidal integrator becomes zero at that frequency."
        let rows = table(100.0, 50).unwrap();
        let at = |f: f64, m: &str| {
            rows.iter()
                .find(|r| r.freq_hz == f && r.method == m)
                .unwrap()
        };
        assert!(at(50.0, "simpson-1-3").magnitude.is_infinite());
        assert!(at(50.0, "trapezoidal").magnitude < 1e-15);
        // Near DC every rule approaches the ideal 1/ω with −90° phase.
        for m in Method::ALL {
            let r = at(1.0, m.name());
            let ideal = at(1.0, "ideal").magnitude;
            assert!(
                (r.magnitude / ideal - 1.0).abs() < 0.01,
                "{} at 1 Hz",
                m.name()
            );
        }
        assert!((at(1.0, "trapezoidal").phase_deg + 90.0).abs() < 1e-9);
    }
}
