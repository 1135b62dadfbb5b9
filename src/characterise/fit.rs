//! Noise terms from an Allan curve.
//!
//! **Method: weighted non-negative least squares on the Allan variance over the whole
//! fitted range, one basis function per noise term** (IEEE Std 952 Annex C.2's
//! "least-squares fit of the Allan variance" generalised), not slope regions read one
//! at a time with the tangent method. Why: the terms overlap. In the QA2000 model the
//! Gauss–Markov bias already climbs at +½ slope at τ = 1 s, where the white level N
//! is read (2.1 µG of it against 4 µG of white), so a line of slope −½ through the
//! curve there reads N 14 % high; and a Gauss–Markov bias has no flat region at all
//! (its curve peaks and falls again), so a slope region has to be chosen by eye. The
//! variances of independent noises add, so a sum of basis curves fitted at once
//! separates them wherever one dominates somewhere in the range.
//!
//! σ²(τ) = 3Q²/τ² + N²/τ + σ_b²·g(τ/T) + K²τ/3 + R²τ²/2, every coefficient ≥ 0:
//! - Q: quantisation, and what else falls as 1/τ (spectral lines: a line of peak A at
//!   f adds A²·sin⁴(πfτ)/(πfτ)², the converters' A/B offset alternation);
//! - N: white noise (velocity random walk), read at τ = 1 s;
//! - σ_b, T: a first-order Gauss–Markov bias of standard deviation σ_b and correlation
//!   time T — the QA2000 model's bias instability —
//!   g(u) = (2/u)·[1 − (3 − 4e^{−u} + e^{−2u})/(2u)], which rises as K²τ/3 with
//!   K² = 2σ_b²/T for τ ≪ T, peaks at 0.6174·σ_b (deviation) at τ = 1.893·T, and falls
//!   as white noise of N² = 2σ_b²T beyond;
//! - K: a bias random walk (acceleration random walk), read at τ = 3 s;
//! - R: a bias ramp (a temperature ramp through the bias tempco).
//!
//! For each trial T (log grid, then golden-section refinement) the five coefficients
//! are an exact NNLS (every subset of the columns solved, the best feasible kept).
//! Weights: each point's variance counts by its relative confidence, 2·err_rel (a
//! deviation's relative error doubles in the variance), floored at 2 % so the
//! short-τ points, whose confidence is 0.1 %, do not make the fit chase the lines'
//! sin⁴ ripple.
//!
//! IEEE Std 1293's bias instability B is read from the curve as the standard says:
//! its minimum (over points at least as long as the fit's start and within 10 %
//! confidence) divided by 0.664, the flicker floor's factor √(2 ln 2/π).

use super::allan::AllanPoint;
use nalgebra::{DMatrix, DVector};

/// What to fit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FitConfig {
    /// Shortest τ fitted: below it the anti-alias filter and the converter's window
    /// pull the curve under N/√τ (a 40 Hz 4-pole removes ≈6 % of white variance at
    /// τ = 0.1 s, under 1 % from 1 s).
    pub min_tau_s: f64,
    /// Longest τ fitted, as record length / τ (clusters): fewer, and a point is noise.
    pub min_clusters: f64,
    /// Fit the 3Q²/τ² term. Off by default: from τ = 1 s up the QA2000's 27 Hz line
    /// (98 µG peak, A²·sin⁴(πfτ)/(πfτ)² ≤ 1.3 µG²/τ²) is what falls as 1/τ², and its
    /// sin⁴ ripple across the log-spaced points trades against N: with the term, N
    /// came out 2–8 % low over three 4 h records of the default model; without it,
    /// −2 … +4 % (the line's mean, 3/8 of its envelope, left in N). Turn it on for
    /// a fit that starts where quantisation is visible.
    pub quantisation: bool,
}

impl Default for FitConfig {
    fn default() -> Self {
        Self {
            min_tau_s: 1.0,
            min_clusters: 5.0,
            quantisation: false,
        }
    }
}

/// The fitted terms, in the series' unit u (G, m/s², …).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct NoiseFit {
    /// Q, u·s.
    pub quantisation: f64,
    /// N, u/√Hz (= u·√s): σ(1 s) of the white part.
    pub white: f64,
    /// σ_b, u, and T, s (NaN when the fit has no Gauss–Markov term).
    pub gm_sigma: f64,
    pub gm_correlation_s: f64,
    /// K, u/√s: σ(3 s) of the random-walk part.
    pub random_walk: f64,
    /// R, u/s.
    pub ramp: f64,
    /// √(K² + 2σ_b²/T): the random walk the bias shows over τ ≪ T (what Kalibr's
    /// single random-walk bias model should carry).
    pub random_walk_equivalent: f64,
    /// IEEE Std 1293 B = σ_min / 0.664, and the τ of that minimum.
    pub bias_instability: f64,
    pub bias_instability_tau_s: f64,
    /// Points fitted, their τ range, and the rms of log(σ_fit/σ) over them.
    pub points: usize,
    pub tau_min_s: f64,
    pub tau_max_s: f64,
    pub rms_log_residual: f64,
}

/// The Gauss–Markov basis g(u), u = τ/T (see the module doc); series below u = 1e-3,
/// where the bracket cancels.
pub fn gauss_markov_basis(u: f64) -> f64 {
    if u < 1e-3 {
        // (2/u)(u²/3 − u³/4 + 7u⁴/60): from e^{−u}, e^{−2u} to fifth order.
        2.0 * u / 3.0 - u * u / 2.0 + 7.0 * u * u * u / 30.0
    } else {
        let b = 3.0 - 4.0 * (-u).exp() + (-2.0 * u).exp();
        (2.0 / u) * (1.0 - b / (2.0 * u))
    }
}

/// The five basis functions at τ for a correlation time T.
fn basis(tau: f64, t: f64) -> [f64; 5] {
    [
        3.0 / (tau * tau),
        1.0 / tau,
        gauss_markov_basis(tau / t),
        tau / 3.0,
        tau * tau / 2.0,
    ]
}

/// Allan variance of the fitted model at τ.
pub fn model_avar(f: &NoiseFit, tau: f64) -> f64 {
    let gm = if f.gm_sigma > 0.0 && f.gm_correlation_s.is_finite() {
        f.gm_sigma * f.gm_sigma * gauss_markov_basis(tau / f.gm_correlation_s)
    } else {
        0.0
    };
    3.0 * f.quantisation.powi(2) / (tau * tau)
        + f.white.powi(2) / tau
        + gm
        + f.random_walk.powi(2) * tau / 3.0
        + f.ramp.powi(2) * tau * tau / 2.0
}

struct Rows {
    quantisation: bool,
    tau: Vec<f64>,
    avar: Vec<f64>,
    w: Vec<f64>,
}

/// The best non-negative coefficients for one T, and the weighted cost.
fn nnls_at(rows: &Rows, t: f64) -> ([f64; 5], f64) {
    let n = rows.tau.len();
    let cols: Vec<[f64; 5]> = rows.tau.iter().map(|&tau| basis(tau, t)).collect();
    let mut best = ([0.0; 5], f64::INFINITY);
    for mask in 1u32..32 {
        if !rows.quantisation && mask & 1 != 0 {
            continue;
        }
        let idx: Vec<usize> = (0..5).filter(|j| mask & (1 << j) != 0).collect();
        // Columns scaled to unit norm: the basis spans many decades.
        let mut a = DMatrix::<f64>::zeros(n, idx.len());
        let mut scale = vec![0.0; idx.len()];
        for (c, &j) in idx.iter().enumerate() {
            let norm = (0..n)
                .map(|i| (cols[i][j] * rows.w[i]).powi(2))
                .sum::<f64>()
                .sqrt();
            if norm <= 0.0 || !norm.is_finite() {
                continue;
            }
            scale[c] = norm;
            for i in 0..n {
                a[(i, c)] = cols[i][j] * rows.w[i] / norm;
            }
        }
        if scale.contains(&0.0) {
            continue;
        }
        let b = DVector::from_iterator(n, (0..n).map(|i| rows.avar[i] * rows.w[i]));
        let Ok(x) = a.clone().svd(true, true).solve(&b, 1e-12) else {
            continue;
        };
        if x.iter().any(|v| *v < 0.0 || !v.is_finite()) {
            continue;
        }
        let r = &a * &x - &b;
        let cost = r.norm_squared();
        if cost < best.1 {
            let mut c = [0.0; 5];
            for (k, &j) in idx.iter().enumerate() {
                c[j] = x[k] / scale[k];
            }
            best = (c, cost);
        }
    }
    best
}

/// Fits the curve of a record of `samples` samples. `None` when fewer than three
/// points fall in the range.
pub fn fit(points: &[AllanPoint], samples: u64, cfg: &FitConfig) -> Option<NoiseFit> {
    let used: Vec<&AllanPoint> = points
        .iter()
        .filter(|p| {
            p.tau_s >= cfg.min_tau_s
                && p.adev > 0.0
                && samples as f64 / p.m as f64 >= cfg.min_clusters
        })
        .collect();
    if used.len() < 3 {
        return None;
    }
    let rows = Rows {
        quantisation: cfg.quantisation,
        tau: used.iter().map(|p| p.tau_s).collect(),
        avar: used.iter().map(|p| p.adev * p.adev).collect(),
        w: used
            .iter()
            .map(|p| 1.0 / (p.adev * p.adev * 2.0 * p.err_rel.max(0.02)))
            .collect(),
    };
    let (lo, hi) = (rows.tau[0], *rows.tau.last().unwrap_or(&rows.tau[0]));
    // T from a third of the shortest τ to three times the longest, 20 per decade.
    let (l0, l1) = ((lo / 3.0).ln(), (hi * 3.0).ln());
    let steps = (((l1 - l0) / std::f64::consts::LN_10) * 20.0)
        .ceil()
        .max(2.0) as usize;
    let at = |lt: f64| nnls_at(&rows, lt.exp());
    let mut best_lt = l0;
    let mut best = at(l0);
    for s in 1..=steps {
        let lt = l0 + (l1 - l0) * s as f64 / steps as f64;
        let r = at(lt);
        if r.1 < best.1 {
            best = r;
            best_lt = lt;
        }
    }
    // Golden-section refinement within one grid step either side.
    let h = (l1 - l0) / steps as f64;
    let (mut a, mut b) = (best_lt - h, best_lt + h);
    let phi = (5f64.sqrt() - 1.0) / 2.0;
    for _ in 0..30 {
        let c = b - phi * (b - a);
        let d = a + phi * (b - a);
        if at(c).1 < at(d).1 {
            b = d;
        } else {
            a = c;
        }
    }
    let mid = 0.5 * (a + b);
    let refined = at(mid);
    let (coef, t) = if refined.1 <= best.1 {
        (refined.0, mid.exp())
    } else {
        (best.0, best_lt.exp())
    };
    let gm_sigma = coef[2].sqrt();
    let (gm_sigma, gm_t) = if gm_sigma > 0.0 {
        (gm_sigma, t)
    } else {
        (0.0, f64::NAN)
    };
    let k = coef[3].sqrt();
    let k_eq = if gm_sigma > 0.0 {
        (coef[3] + 2.0 * coef[2] / gm_t).sqrt()
    } else {
        k
    };
    let (b_min, b_tau) = points
        .iter()
        .filter(|p| p.tau_s >= cfg.min_tau_s && p.err_rel <= 0.1 && p.adev > 0.0)
        .map(|p| (p.adev, p.tau_s))
        .fold(
            (f64::INFINITY, f64::NAN),
            |acc, v| if v.0 < acc.0 { v } else { acc },
        );
    let mut f = NoiseFit {
        quantisation: coef[0].sqrt(),
        white: coef[1].sqrt(),
        gm_sigma,
        gm_correlation_s: gm_t,
        random_walk: k,
        ramp: coef[4].sqrt(),
        random_walk_equivalent: k_eq,
        bias_instability: if b_min.is_finite() {
            b_min / 0.664
        } else {
            f64::NAN
        },
        bias_instability_tau_s: b_tau,
        points: used.len(),
        tau_min_s: lo,
        tau_max_s: hi,
        rms_log_residual: 0.0,
    };
    let rr = used
        .iter()
        .map(|p| (0.5 * model_avar(&f, p.tau_s).ln() - p.adev.ln()).powi(2))
        .sum::<f64>()
        / used.len() as f64;
    f.rms_log_residual = rr.sqrt();
    Some(f)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::characterise::allan;
    use crate::sensor::Gaussian;

    /// The closed form against an independent derivation: for a stationary process of
    /// autocovariance R(s) = σ²e^{−s/T}, the cluster means ȳ₁, ȳ₂ of two adjacent
    /// windows τ long give σ²(τ) = Var ȳ − Cov(ȳ₁, ȳ₂) = τ⁻²·[2∫₀^τ (τ−s)R(s)ds −
    /// ∫₀^{2τ} min(s, 2τ−s)R(s)ds], integrated here numerically (Simpson, 20 000
    /// panels). Then the landmarks quoted for a first-order Gauss–Markov process
    /// (peak ≈ 0.62σ at τ ≈ 1.89T) and the two limits.
    #[test]
    fn gauss_markov_basis_matches_the_autocovariance_integral() {
        let r = |s: f64| (-s).exp(); // σ = 1, T = 1
        let simpson = |f: &dyn Fn(f64) -> f64, a: f64, b: f64| {
            let n = 20_000;
            let h = (b - a) / n as f64;
            let mut acc = f(a) + f(b);
            for i in 1..n {
                acc += f(a + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
            }
            acc * h / 3.0
        };
        for u in [0.01, 0.3, 1.0, 1.8926, 5.0, 40.0] {
            let var = 2.0 * simpson(&|s| (u - s) * r(s), 0.0, u);
            let cov = simpson(&|s| s.min(2.0 * u - s) * r(s), 0.0, 2.0 * u);
            let want = (var - cov) / (u * u);
            let got = gauss_markov_basis(u);
            assert!((got / want - 1.0).abs() < 1e-6, "u {u}: {got} vs {want}");
        }
        let (mut best_u, mut best) = (0.0, 0.0);
        let mut u = 0.1;
        while u < 10.0 {
            let v = gauss_markov_basis(u).sqrt();
            if v > best {
                (best_u, best) = (u, v);
            }
            u *= 1.0001;
        }
        assert!((best - 0.62).abs() < 5e-3, "{best}");
        assert!((best_u - 1.89).abs() < 1e-2, "{best_u}");
        // τ ≪ T: g ≈ 2u/3, i.e. σ² = (2σ²/T)·τ/3; both sides of the series switch.
        for u in [1e-5, 0.999e-3, 1.001e-3, 2e-3] {
            assert!((gauss_markov_basis(u) / (2.0 * u / 3.0) - 1.0).abs() < u);
        }
        // τ ≫ T: g ≈ 2/u, i.e. σ² = 2σ²T/τ.
        let u = 1e4;
        assert!((gauss_markov_basis(u) * u / 2.0 - 1.0).abs() < 2e-4);
    }

    /// White noise plus a Gauss–Markov bias, simulated independently of the basis
    /// (the exact discrete recursion): the fit recovers N, σ_b and T within 10 % from
    /// a record of 4000 correlation times (σ_b²'s estimate from a record D long has a
    /// relative spread ≈ √(2T/D) ≈ 2 %).
    #[test]
    fn white_plus_gauss_markov_is_separated() {
        let (f, n_d, sigma, t): (f64, f64, f64, f64) = (20.0, 3.0e-6, 20.0e-6, 5.0);
        let h = 1.0 / f;
        let decay = (-h / t).exp();
        let drive = sigma * (1.0 - decay * decay).sqrt();
        let mut g = Gaussian::new(3);
        let mut b = sigma * g.next();
        let y: Vec<f64> = (0..(20_000.0 * f) as usize)
            .map(|_| {
                b = decay * b + drive * g.next();
                b + n_d * f.sqrt() * g.next()
            })
            .collect();
        let pts = allan::curve(&y, f, 4);
        let fit = fit(
            &pts,
            y.len() as u64,
            &FitConfig {
                min_tau_s: 0.2,
                ..FitConfig::default()
            },
        )
        .unwrap();
        assert!((fit.white / n_d - 1.0).abs() < 0.1, "{fit:?}");
        assert!((fit.gm_sigma / sigma - 1.0).abs() < 0.1, "{fit:?}");
        assert!((fit.gm_correlation_s / t - 1.0).abs() < 0.1, "{fit:?}");
        // No random walk was put in: what the fit finds is far below the
        // Gauss–Markov's own short-τ walk √(2σ²/T) = 12.6 µG/√s.
        assert!(
            fit.random_walk < 0.2 * (2.0 * sigma * sigma / t).sqrt(),
            "{fit:?}"
        );
    }

    /// White noise plus a true random walk: N and K within 10 %.
    #[test]
    fn white_plus_random_walk_is_separated() {
        let (f, n_d, k): (f64, f64, f64) = (20.0, 3.0e-6, 0.5e-6);
        let mut g = Gaussian::new(9);
        let mut b = 0.0;
        let y: Vec<f64> = (0..(40_000.0 * f) as usize)
            .map(|_| {
                b += k / f.sqrt() * g.next();
                b + n_d * f.sqrt() * g.next()
            })
            .collect();
        let pts = allan::curve(&y, f, 4);
        let fit = fit(&pts, y.len() as u64, &FitConfig::default()).unwrap();
        assert!((fit.white / n_d - 1.0).abs() < 0.1, "{fit:?}");
        // A walk is what a long-T Gauss–Markov also looks like: the two together.
        assert!(
            (fit.random_walk_equivalent / k - 1.0).abs() < 0.1,
            "{fit:?}"
        );
    }
}
