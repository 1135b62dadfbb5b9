//! Table 9: root-sum-square error of each integrator on a sampled unit sinusoid
//! against its exact integral.
//!
//! Definition (reverse-engineered from the report's trapezoidal column, which it
//! reproduces to every printed digit, and from the 50 Hz row, which is
//! `√50·2/(100π)` = 0.04502 for every method): x_k = sin(2πf·k/fs) for
//! k = 0 … N−1 with N = duration·fs, zero history before k = 0, exact integral
//! (1 − cos 2πft)/(2πf), and RSS = √Σ (y_k − exact_k)² (a root *sum* square, not a
//! root mean square).

use crate::dsp::{Integrator, Method, ParamError};
use std::f64::consts::PI;

/// The report's Table 9 (fs = 100 Hz, 1 s): frequency, Adams–Bashforth, Simpson,
/// Trapezoidal. The column headed "Simpson" was lost in the OCR but its position and
/// the text fix it.
pub const REPORT_TABLE_9: [(f64, f64, f64, f64); 10] = [
    (5.0, 0.34199, 0.00006, 0.00321),
    (10.0, 0.12252, 0.00047, 0.00646),
    (15.0, 0.08159, 0.00160, 0.00976),
    (20.0, 0.08688, 0.00382, 0.01318),
    (25.0, 0.08266, 0.00368, 0.01673),
    (30.0, 0.06578, 0.01379, 0.02048),
    (35.0, 0.04446, 0.02422, 0.02449),
    (40.0, 0.02896, 0.04495, 0.02883),
    (45.0, 0.02848, 0.10783, 0.03362),
    (50.0, 0.04502, 0.04502, 0.04502),
];

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct IntegratorRow {
    pub freq_hz: f64,
    pub method: &'static str,
    pub rss_error: f64,
    /// The report's figure for this method and frequency, when the run is the
    /// report's (fs = 100 Hz, 1 s). The report's "Simpson" column is shown against
    /// both Simpson candidates.
    pub report_rss_error: Option<f64>,
}

/// RSS error of `method` on a unit sinusoid at `freq_hz`.
pub fn rss_error(method: Method, freq_hz: f64, fs_hz: f64, samples: usize) -> f64 {
    let w = 2.0 * PI * freq_hz;
    let dt = 1.0 / fs_hz;
    let mut integ = Integrator::new(method, dt);
    let mut sum = 0.0;
    for k in 0..samples {
        let t = k as f64 * dt;
        let y = integ.step((w * t).sin());
        let exact = (1.0 - (w * t).cos()) / w;
        sum += (y - exact) * (y - exact);
    }
    sum.sqrt()
}

/// Table 9 at `fs_hz` over `duration_s`, for 5 Hz, 10 Hz, … up to the folding
/// frequency.
pub fn table(fs_hz: f64, duration_s: f64) -> Result<Vec<IntegratorRow>, ParamError> {
    crate::dsp::positive_finite("fs_hz", fs_hz)?;
    crate::dsp::positive_finite("duration_s", duration_s)?;
    let samples = (duration_s * fs_hz).round();
    if !(1.0..=1.0e8).contains(&samples) {
        return Err(ParamError::new(
            "duration_s",
            duration_s,
            format!("gives {samples} samples at {fs_hz} Hz; must give 1 to 1e8"),
        ));
    }
    let samples = samples as usize;
    let is_report_run = fs_hz == 100.0 && samples == 100;
    let mut rows = Vec::new();
    let mut f = 5.0;
    while f <= fs_hz / 2.0 + 1e-9 {
        let report = REPORT_TABLE_9
            .iter()
            .find(|r| r.0 == f)
            .filter(|_| is_report_run);
        for m in Method::ALL {
            let report_rss_error = report.map(|&(_, ab, simpson, trap)| match m {
                Method::Trapezoidal => trap,
                Method::AdamsMoulton3 | Method::Simpson13 => simpson,
                Method::AdamsBashforthListing => ab,
            });
            rows.push(IntegratorRow {
                freq_hz: f,
                method: m.name(),
                rss_error: rss_error(m, f, fs_hz, samples),
                report_rss_error,
            });
        }
        f += 5.0;
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trapezoidal_column_reproduces_table_9() {
        let rows = table(100.0, 1.0).unwrap();
        for &(f, _, _, trap) in &REPORT_TABLE_9 {
            let r = rows
                .iter()
                .find(|r| r.freq_hz == f && r.method == "trapezoidal")
                .unwrap();
            // Five printed decimals: agree to half a unit in the last place.
            assert!(
                (r.rss_error - trap).abs() <= 0.5e-5,
                "{f} Hz: {} vs {trap}",
                r.rss_error
            );
        }
    }

    #[test]
    fn folding_frequency_row_is_closed_form() {
        // At 50 Hz every sample of sin(πk) is zero, so every integrator outputs zero and
        // the error is the exact integral, 2/(100π) at odd k: RSS = √50·2/(100π).
        let want = 50f64.sqrt() * 2.0 / (100.0 * PI);
        for m in Method::ALL {
            assert!((rss_error(m, 50.0, 100.0, 100) - want).abs() < 1e-12);
        }
        assert!((want - 0.04502).abs() < 0.5e-5);
    }

    #[test]
    fn rows_cover_5_to_50_hz() {
        let rows = table(100.0, 1.0).unwrap();
        assert_eq!(rows.len(), 40);
        assert!(rows.iter().all(|r| r.report_rss_error.is_some()));
        let other = table(200.0, 1.0).unwrap();
        assert_eq!(other.len(), 80);
        assert!(other.iter().all(|r| r.report_rss_error.is_none()));
        assert!(table(0.0, 1.0).is_err());
        assert!(table(100.0, f64::NAN).is_err());
    }
}
