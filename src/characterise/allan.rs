//! Overlapping Allan deviation (IEEE Std 1293 §C, IEEE Std 952 Annex C) of a rate
//! series y sampled at f: for a cluster of m samples (τ = m/f),
//!
//! σ²(τ) = 1 / (2·(N − 2m + 1)) · Σ_{k=0}^{N−2m} (ȳ_{k+m}(m) − ȳ_k(m))²,
//!
//! every start k used (overlapping clusters). With the running sum x_k = Σ_{i<k} y_i,
//! a cluster mean is (x_{k+m} − x_k)/m, so each τ costs O(N) whatever m is.
//!
//! The series' mean is removed first (it does not change σ, and it keeps the running
//! sum small against the second differences taken of it).

/// One point of the curve.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct AllanPoint {
    /// Cluster time τ = m/f.
    pub tau_s: f64,
    /// Samples per cluster.
    pub m: u64,
    /// Allan deviation, in the series' unit.
    pub adev: f64,
    /// Approximate 1σ relative uncertainty of `adev`, 1/√(2(N/m − 1)) (the white-noise
    /// figure of IEEE Std 952 Annex C; other noises have fewer degrees of freedom at
    /// the same N/m, so this is a lower bound there).
    pub err_rel: f64,
}

/// Cluster sizes log-spaced at `per_octave` points per octave (rounded, duplicates
/// removed), from 1 up to ⌊(N − 1)/2⌋.
pub fn cluster_sizes(n: usize, per_octave: u32) -> Vec<u64> {
    let max = (n.saturating_sub(1) / 2) as u64;
    let per = per_octave.max(1) as f64;
    let mut out: Vec<u64> = Vec::new();
    let mut j = 0u32;
    loop {
        let m = 2f64.powf(j as f64 / per).round() as u64;
        if m > max {
            break;
        }
        if out.last() != Some(&m) {
            out.push(m);
        }
        j += 1;
    }
    out
}

/// The overlapping Allan deviation of `y` (sampled at `rate_hz`) at each cluster size
/// in `ms` (sizes beyond ⌊(N − 1)/2⌋ are skipped).
pub fn overlapping(y: &[f64], rate_hz: f64, ms: &[u64]) -> Vec<AllanPoint> {
    let n = y.len();
    if n < 3 || !(rate_hz.is_finite() && rate_hz > 0.0) {
        return Vec::new();
    }
    let mean = y.iter().sum::<f64>() / n as f64;
    let mut x = Vec::with_capacity(n + 1);
    let mut acc = 0.0;
    x.push(0.0);
    for v in y {
        acc += v - mean;
        x.push(acc);
    }
    let max = ((n - 1) / 2) as u64;
    ms.iter()
        .copied()
        .filter(|&m| m >= 1 && m <= max)
        .map(|m| {
            let mu = m as usize;
            let terms = n - 2 * mu + 1;
            let mut sum = 0.0;
            for k in 0..terms {
                let d = x[k + 2 * mu] - 2.0 * x[k + mu] + x[k];
                sum += d * d;
            }
            let avar = sum / (2.0 * terms as f64 * (m * m) as f64);
            let clusters = n as f64 / m as f64;
            AllanPoint {
                tau_s: m as f64 / rate_hz,
                m,
                adev: avar.sqrt(),
                err_rel: 1.0 / (2.0 * (clusters - 1.0)).max(1.0).sqrt(),
            }
        })
        .collect()
}

/// The curve at `per_octave` log-spaced cluster times.
pub fn curve(y: &[f64], rate_hz: f64, per_octave: u32) -> Vec<AllanPoint> {
    overlapping(y, rate_hz, &cluster_sizes(y.len(), per_octave))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sensor::Gaussian;

    #[test]
    fn cluster_sizes_are_octaves_and_stop_at_half_the_record() {
        assert_eq!(cluster_sizes(100, 1), vec![1, 2, 4, 8, 16, 32]);
        // 2^(j/2) rounded: 1, 1.41→1 (dropped), 2, 2.83→3, 4, 5.66→6, 8, …
        assert_eq!(cluster_sizes(20, 2), vec![1, 2, 3, 4, 6, 8]);
        assert!(cluster_sizes(2, 4).is_empty());
    }

    #[test]
    fn a_constant_has_zero_deviation() {
        let y = vec![0.123_456; 10_000];
        for p in curve(&y, 100.0, 4) {
            assert!(p.adev <= 1e-15, "{p:?}");
        }
    }

    /// White noise of two-sided density N (per-sample σ = N·√f) has σ(τ) = N/√τ
    /// (IEEE Std 952 Annex C). Each point must lie within 3.5 of its own 1σ figure.
    #[test]
    fn white_noise_gives_n_over_root_tau() {
        let (f, n_density) = (100.0, 2.0e-3);
        let mut g = Gaussian::new(11);
        let y: Vec<f64> = (0..200_000)
            .map(|_| n_density * f64::sqrt(f) * g.next())
            .collect();
        let pts = curve(&y, f, 2);
        assert!(pts.len() > 25);
        for p in &pts {
            let want = n_density / p.tau_s.sqrt();
            let rel = p.adev / want - 1.0;
            assert!(rel.abs() < 3.5 * p.err_rel, "{p:?}: {rel}");
        }
    }

    /// A random walk of K per √s (increments of σ K·√(1/f)) has σ(τ) = K·√(τ/3) for
    /// τ ≫ 1/f (IEEE Std 952 Annex C; the discretely sampled walk has exactly
    /// q·(2m² + 1)/(6m) with q = K²/f, a relative excess of 1/(2m²), 0.2 % of variance
    /// from m = 16). A random walk has fewer degrees of
    /// freedom than white noise at the same N/m — NIST SP 1065 §5.2 puts the
    /// overlapping estimator's EDF near 0.75·N/m for a walk, so σ_rel ≈ 0.8/√(N/m):
    /// the bound is 4/√(N/m), five of those.
    #[test]
    fn a_random_walk_gives_k_root_tau_over_3() {
        let (f, k) = (50.0, 1.0e-4);
        let mut g = Gaussian::new(5);
        let mut b = 0.0;
        let y: Vec<f64> = (0..400_000)
            .map(|_| {
                b += k * (1.0 / f64::sqrt(f)) * g.next();
                b
            })
            .collect();
        let pts = curve(&y, f, 2);
        let mut checked = 0;
        for p in pts
            .iter()
            .filter(|p| p.m >= 16 && y.len() as u64 / p.m >= 100)
        {
            let want = k * (p.tau_s / 3.0).sqrt();
            let bound = 4.0 / ((y.len() as f64 / p.m as f64).sqrt());
            assert!((p.adev / want - 1.0).abs() < bound, "{p:?} vs {want}");
            checked += 1;
        }
        assert!(checked >= 10, "{checked}");
    }
}
