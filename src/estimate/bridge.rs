//! Bridging a short gap of lost samples while the table moves (issue 18 item 2):
//! what the anti-alias filter and the table's motion allow linear interpolation to
//! claim, as a bound the engine widens σ by.
//!
//! # The bound
//!
//! The DAS samples the accelerometer behind the 4-pole Butterworth
//! ([`crate::dsp::AnalogButterworth4`], 40 Hz on the AD1170 lab), so the signal a
//! gap hides is `a_f = h ∗ a`, the table's acceleration `a` through the filter's
//! impulse response `h`. The engine fills a gap of `n` samples by the straight line
//! between the last sample before it and the first after (both measured), spanning
//! `H = (n + 1)·dt`. For any `f` with `|f''| ≤ S` on that span, the line's error is
//! `|f(t) − L(t)| ≤ S·(t − t₀)(t₀ + H − t)/2 ≤ S·H²/8` (the classical remainder of
//! linear interpolation), so the bound per bridged sample is
//!
//! `ε(n) = S·((n + 1)·dt)²/8`.
//!
//! `S`, the largest second derivative of the filtered acceleration, comes from the
//! table's motion: the controller accelerates and decelerates at its MA rate
//! (`table::sim`: constant acceleration within each 0.498 ms servo interrupt, steps
//! between phases — an unbounded jerk, so no bound from a jerk limit alone). A step
//! of `Δa` at `tᵢ` gives `a_f'' = Δa·h'(t − tᵢ)` (an interrupt's ramp only smooths
//! it), so `|a_f''| ≤ Σ|Δaᵢ|·max|h'|`. For the Butterworth, `h` scales with the
//! cut-off, `h(t) = ωc·h₁(ωc·t)`, so `max|h'| = κ·ωc²` with κ =
//! [`MAX_IMPULSE_SLOPE_OVER_WC2`] = 0.22583 (the normalised filter's impulse
//! response is steepest at ωc·t = 1.479; checked against the filter's own exact
//! discretisation in the tests). The phases of a move are ≥ 0.1 s apart, by when
//! `h'` has decayed by e⁻⁹·⁶ at 40 Hz (slowest pole 0.383·ωc), so one step counts, and the
//! largest is a reversal from +a to −a (a triangular move): `Δa = 2·a_MA`. At MA7
//! (¼ G, 96.6 in/s², the driver's set-up) and 40 Hz: `S = 2·96.6·0.22583·(2π·40)²
//! = 2.76·10⁶ in/s⁴`. (The report's own jerk-limited profile, `study::profile`, 1600
//! in/s³ reversing to −1600: `|a_f''| ≤ ΔJ·max|h| = 3200·0.3816·ωc = 3.1·10⁵ in/s⁴`,
//! nine times less.)
//!
//! At 300 Hz that is ε(1) = 15.3 in/s² (40 mG), ε(2) = 34 in/s², ε(3) = 61 in/s²,
//! against the sensor's 75 µG = 0.029 in/s² per sample behind the filter. **So the
//! gap length up to which the bound stays below the sensor noise is zero**: at the
//! worst instant — the filter's response to an acceleration step, 6 ms after it — a
//! single lost sample hides more than the noise ([`longest_gap_below`] gives 0 for
//! the lab; it would take `S < 0.029·8·300²/4 = 5.2·10³ in/s⁴`, i.e. steps under
//! 0.36 in/s² (1 mG), or a filter under 1.7 Hz). Away from the steps (a coast, the middle of an
//! acceleration phase) the line is exact up to the noise, and nothing in the samples
//! can tell the engine which instant it is at. Bridging is still worth it: the bound
//! is what it costs, and it is far below what a degrading gap must assume (the
//! board's 1 G, [`crate::engine::EngineConfig::gap_accel_sigma_in_s2`]): ε(n) < 1 G
//! up to n = 9; the engine bridges up to
//! [`crate::engine::EngineConfig::max_bridged_moving_gap_samples`] (3: ε = 0.16 G).
//!
//! # What σ says
//!
//! Each bridged sample may be off by ε(n) (the bound) plus the noise the two end
//! samples carry into the line (≤ σ_n in rms); the engine adds an unknown
//! acceleration of σ `√(ε² + σ_n²)` held over the gap's `n·dt` to the filter's
//! covariance ([`crate::estimate::kalman::Kalman::add_unknown_input`], logged as
//! [`crate::estimate::log::FilterOp::UnknownInput`], which the smoother replays): the
//! errors of the n samples taken as fully correlated, the worst case. A bound used
//! as a 1-σ is conservative, never optimistic.

use crate::units::G_IN_S2;
use std::f64::consts::PI;

/// The normalised 4-pole Butterworth's steepest impulse-response slope:
/// `max|h'| = κ·ωc²`.
pub const MAX_IMPULSE_SLOPE_OVER_WC2: f64 = 0.225_828;

/// The largest acceleration step of the table: a reversal at MA7 (¼ G each way),
/// the driver's set-up.
pub const TABLE_ACCEL_STEP_IN_S2: f64 = 2.0 * G_IN_S2 / 4.0;

/// The AD1170 lab's anti-alias filter.
pub const LAB_FILTER_HZ: f64 = 40.0;

/// `S`: the bound on the second derivative of the filtered acceleration (in/s⁴)
/// behind a 4-pole Butterworth of `filter_hz` when the table's acceleration steps by
/// at most `accel_step_in_s2` at a time (see the module doc). NaN for a cut-off or
/// a step that is not finite and positive.
pub fn curvature_bound_in_s4(filter_hz: f64, accel_step_in_s2: f64) -> f64 {
    if !(filter_hz.is_finite() && filter_hz > 0.0)
        || !(accel_step_in_s2.is_finite() && accel_step_in_s2 >= 0.0)
    {
        return f64::NAN;
    }
    let wc = 2.0 * PI * filter_hz;
    accel_step_in_s2 * MAX_IMPULSE_SLOPE_OVER_WC2 * wc * wc
}

/// ε(n): the bound on a bridged sample's error (in/s²) for a gap of `gap_samples`
/// at `dt_s`, under the curvature bound `curvature_in_s4`.
#[inline]
pub fn interpolation_bound_in_s2(curvature_in_s4: f64, gap_samples: u64, dt_s: f64) -> f64 {
    let span = (gap_samples as f64 + 1.0) * dt_s;
    curvature_in_s4 * span * span / 8.0
}

/// The longest gap whose bound is at most `noise_in_s2` (0 when even one lost sample
/// exceeds it).
pub fn longest_gap_below(curvature_in_s4: f64, dt_s: f64, noise_in_s2: f64) -> u64 {
    let mut n = 0;
    while n < 1_000_000 && interpolation_bound_in_s2(curvature_in_s4, n + 1, dt_s) <= noise_in_s2 {
        n += 1;
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dsp::AnalogButterworth4;

    /// κ from the filter's own exact discretisation: the step response `s` through
    /// `AnalogButterworth4` at 2 µs steps, `h' = s''` by second differences.
    #[test]
    fn kappa_is_the_filters_steepest_impulse_slope() {
        let fc = 40.0;
        let d = 2e-6;
        let mut f = AnalogButterworth4::new(fc, d).unwrap();
        let (mut s0, mut s1) = (0.0, 0.0);
        let mut best: f64 = 0.0;
        for k in 0..50_000 {
            f.advance(d, 1.0, 1.0);
            let s2 = f.output();
            if k >= 2 {
                best = best.max(((s2 - 2.0 * s1 + s0) / (d * d)).abs());
            }
            (s0, s1) = (s1, s2);
        }
        let wc = 2.0 * PI * fc;
        let kappa = best / (wc * wc);
        assert!(
            (kappa - MAX_IMPULSE_SLOPE_OVER_WC2).abs() < 2e-4,
            "κ = {kappa} from the filter"
        );
    }

    #[test]
    fn the_lab_bound_exceeds_the_noise_from_the_first_lost_sample() {
        let s = curvature_bound_in_s4(LAB_FILTER_HZ, TABLE_ACCEL_STEP_IN_S2);
        // By hand: 2·96.6·0.225828·(2π·40)² = 2.756e6 in/s⁴.
        assert!((s - 2.7558e6).abs() < 1e3, "{s}");
        let dt = 1.0 / 300.0;
        // ε(1) = S·(2/300)²/8 = 15.3 in/s².
        assert!((interpolation_bound_in_s2(s, 1, dt) - 15.31).abs() < 0.01);
        let noise = 75e-6 * G_IN_S2;
        assert_eq!(longest_gap_below(s, dt, noise), 0);
        // Below 1 G up to 9 samples: ε(9) = S·(10/300)²/8 = 382.7 in/s².
        assert_eq!(longest_gap_below(s, dt, G_IN_S2), 9);
        // A quiet enough signal bridges: S = 5.2e3 in/s⁴ is the noise's edge for one.
        assert_eq!(longest_gap_below(5.0e3, dt, noise), 1);
        assert!(curvature_bound_in_s4(f64::NAN, 1.0).is_nan());
    }
}
