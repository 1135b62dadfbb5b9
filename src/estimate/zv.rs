//! A zero-velocity detector on the one-axis acceleration alone (issue 11 item 4):
//! the windowed energy test of Skog, Händel, Nilsson and Rantakokko, "Zero-velocity
//! detection — an algorithm evaluation" (2010), for one axis of a level table.
//!
//! At rest the compensated acceleration is the sensor's noise: zero mean, variance
//! σ² per sample. Over a window of W samples the statistic `T = Σ a_k² / σ²` is then
//! χ² with W degrees of freedom (samples independent), so the threshold
//! `γ = F⁻¹_{χ²_W}(1 − α)` reads a still table as moving with probability α per
//! window. Moving, the acceleration adds `Σ a_k²/σ²` to T (the non-central χ²), which
//! for the standard move (96.5 in/s² against σ = 0.029 in/s²) is ~10⁷ per sample in
//! the window. A constant-velocity coast has no acceleration and reads at rest — the
//! engine's rest latch, not this test, bridges it.
//!
//! Invariant: per-sample [`ZvDetector::push`] is allocation-free (a fixed ring), so
//! it can run on the sampling thread.

use crate::dsp::ParamError;

/// The longest window.
pub const ZV_WINDOW_MAX: usize = 512;

/// The detector: a window of squared accelerations and its threshold.
#[derive(Clone)]
pub struct ZvDetector {
    ring: [f64; ZV_WINDOW_MAX],
    window: usize,
    head: usize,
    len: usize,
    sum_sq: f64,
    since_exact: usize,
    inv_var: f64,
    threshold: f64,
}

impl ZvDetector {
    /// `window` samples, per-sample noise σ `sigma_in_s2` at rest, and `alpha`, the
    /// probability that a still window reads as moving.
    pub fn new(window: usize, sigma_in_s2: f64, alpha: f64) -> Result<Self, ParamError> {
        if !(1..=ZV_WINDOW_MAX).contains(&window) {
            return Err(ParamError::new(
                "zv_window_samples",
                window as f64,
                "must be 1..=512",
            ));
        }
        if !(sigma_in_s2.is_finite() && sigma_in_s2 > 0.0) {
            return Err(ParamError::new(
                "zv_sigma_in_s2",
                sigma_in_s2,
                "must be finite and > 0",
            ));
        }
        if !(alpha > 0.0 && alpha < 1.0) {
            return Err(ParamError::new("zv_alpha", alpha, "must be in (0, 1)"));
        }
        Ok(Self {
            ring: [0.0; ZV_WINDOW_MAX],
            window,
            head: 0,
            len: 0,
            sum_sq: 0.0,
            since_exact: 0,
            inv_var: 1.0 / (sigma_in_s2 * sigma_in_s2),
            threshold: chi2_quantile(window as f64, 1.0 - alpha),
        })
    }

    /// γ, on the statistic `Σ a²/σ²`.
    pub fn threshold(&self) -> f64 {
        self.threshold
    }

    /// The statistic over the current window.
    pub fn statistic(&self) -> f64 {
        self.sum_sq * self.inv_var
    }

    pub fn clear(&mut self) {
        self.head = 0;
        self.len = 0;
        self.sum_sq = 0.0;
        self.since_exact = 0;
    }

    /// One compensated acceleration; true when the window is full and reads at rest.
    #[inline]
    pub fn push(&mut self, accel_in_s2: f64) -> bool {
        let x = accel_in_s2 * accel_in_s2;
        if self.len == self.window {
            self.sum_sq -= self.ring[self.head];
        } else {
            self.len += 1;
        }
        self.ring[self.head] = x;
        self.sum_sq += x;
        self.head = (self.head + 1) % self.window;
        self.since_exact += 1;
        if self.since_exact >= self.window {
            // Recomputed once per window so rounding cannot accumulate.
            self.sum_sq = self.ring[..self.len].iter().sum();
            self.since_exact = 0;
        }
        self.len == self.window && self.statistic() <= self.threshold
    }
}

/// The live daemon's running agreement between the detector and the table's moving
/// bit: the monitor stores the bit as it polls it ([`ZvAgreement::set_table_moving`]),
/// the bridge counts each sample against the bit last seen
/// ([`ZvAgreement::record`]), GetStatus reads [`ZvAgreement::snapshot`]. Atomics only:
/// no lock, no allocation. (The bit is as old as the monitor's last poll, so samples
/// within one poll period of a start or stop are counted against the previous state.)
#[derive(Debug, Default)]
pub struct ZvAgreement {
    table_moving: std::sync::atomic::AtomicBool,
    /// Whether the bit has been seen at all (no count before the first poll).
    known: std::sync::atomic::AtomicBool,
    agree: std::sync::atomic::AtomicU64,
    false_rest: std::sync::atomic::AtomicU64,
    missed_rest: std::sync::atomic::AtomicU64,
}

impl ZvAgreement {
    pub fn set_table_moving(&self, moving: bool) {
        use std::sync::atomic::Ordering::Relaxed;
        self.table_moving.store(moving, Relaxed);
        self.known.store(true, Relaxed);
    }

    /// The table's moving bit as last stored.
    pub fn table_moving(&self) -> bool {
        self.table_moving.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// One sample's verdict against the last moving bit (nothing before the first).
    #[inline]
    pub fn record(&self, detector_at_rest: bool) {
        use std::sync::atomic::Ordering::Relaxed;
        if !self.known.load(Relaxed) {
            return;
        }
        let c = match (detector_at_rest, self.table_moving.load(Relaxed)) {
            (true, true) => &self.false_rest,
            (false, false) => &self.missed_rest,
            _ => &self.agree,
        };
        c.fetch_add(1, Relaxed);
    }

    /// (agreements, false rests, missed rests).
    pub fn snapshot(&self) -> (u64, u64, u64) {
        use std::sync::atomic::Ordering::Relaxed;
        (
            self.agree.load(Relaxed),
            self.false_rest.load(Relaxed),
            self.missed_rest.load(Relaxed),
        )
    }
}

/// ln Γ(x), x > 0 (Lanczos, g = 7, n = 9; relative error < 1e-13).
fn ln_gamma(x: f64) -> f64 {
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // Reflection.
        let pi = std::f64::consts::PI;
        return (pi / (pi * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + 7.5;
    for (i, &c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// The regularised upper incomplete gamma Q(a, x) = Γ(a, x)/Γ(a): the series for
/// x < a + 1, Lentz's continued fraction otherwise (Numerical Recipes §6.2).
pub fn gamma_q(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    let lead = -x + a * x.ln() - ln_gamma(a);
    if x < a + 1.0 {
        let (mut ap, mut sum, mut del) = (a, 1.0 / a, 1.0 / a);
        for _ in 0..10_000 {
            ap += 1.0;
            del *= x / ap;
            sum += del;
            if del.abs() < sum.abs() * 1e-16 {
                break;
            }
        }
        1.0 - sum * lead.exp()
    } else {
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..10_000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let del = d * c;
            h *= del;
            if (del - 1.0).abs() < 1e-16 {
                break;
            }
        }
        lead.exp() * h
    }
}

/// P(χ²_k > x).
pub fn chi2_sf(k: f64, x: f64) -> f64 {
    gamma_q(k / 2.0, x / 2.0)
}

/// The χ²_k quantile at `p` (bisection on the survival function, to 1e-12 relative).
pub fn chi2_quantile(k: f64, p: f64) -> f64 {
    let target = 1.0 - p;
    let (mut lo, mut hi) = (0.0, k.max(1.0));
    while chi2_sf(k, hi) > target {
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if chi2_sf(k, mid) > target {
            lo = mid;
        } else {
            hi = mid;
        }
        if hi - lo <= 1e-12 * hi {
            break;
        }
    }
    0.5 * (lo + hi)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_distr::{Distribution, StandardNormal};
    use rand_xoshiro::Xoshiro256PlusPlus;
    use rand_xoshiro::rand_core::SeedableRng;

    #[test]
    fn chi_square_tails_match_closed_forms_and_tables() {
        // k = 2: P(χ²₂ > x) = e^{−x/2}; Q(1, x) = e^{−x}.
        for x in [0.1, 1.0, 3.0, 10.0, 40.0] {
            assert!((chi2_sf(2.0, x) / (-x / 2.0f64).exp() - 1.0).abs() < 1e-12);
            assert!((gamma_q(1.0, x) / (-x).exp() - 1.0).abs() < 1e-12);
        }
        // k = 1: P(χ²₁ > 3.841459) = 0.05 (the two-sided 1.96σ normal).
        assert!((chi2_sf(1.0, 3.841_458_820_694_124) - 0.05).abs() < 1e-9);
        // Tables: χ²₃₀ at 0.999 is 59.703; χ²₁₀ at 0.99 is 23.209.
        assert!((chi2_quantile(30.0, 0.999) - 59.703).abs() < 1e-3);
        assert!((chi2_quantile(10.0, 0.99) - 23.209).abs() < 1e-3);
    }

    fn normal(rng: &mut Xoshiro256PlusPlus) -> f64 {
        StandardNormal.sample(rng)
    }

    #[test]
    fn still_windows_read_as_moving_at_the_chosen_rate() {
        // White Gaussian rest noise of the threshold's σ, 20 000 disjoint windows of
        // 30 samples at α = 0.01: the count reading "moving" is binomial(20 000,
        // 0.01): 200 ± 14.1; accepted within 4σ.
        let sigma = 75e-6 * 386.4;
        let (w, alpha, n) = (30usize, 0.01, 20_000usize);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(11);
        let mut moving = 0;
        for _ in 0..n {
            let mut d = ZvDetector::new(w, sigma, alpha).unwrap();
            let mut rest = false;
            for _ in 0..w {
                rest = d.push(sigma * normal(&mut rng));
            }
            if !rest {
                moving += 1;
            }
        }
        let want = n as f64 * alpha;
        let sd = (n as f64 * alpha * (1.0 - alpha)).sqrt();
        assert!(
            (moving as f64 - want).abs() < 4.0 * sd,
            "{moving} vs {want} ± {sd}"
        );
    }

    #[test]
    fn the_standard_move_reads_as_moving_wherever_the_window_holds_acceleration() {
        // The standard move's shape at 300 Hz (±96.5 in/s², 31 samples each, a
        // 76-sample coast), with the rest noise, after 100 still samples. Any window
        // holding one accelerating sample has T ≥ (96.5 − 5σ)²/σ² ≈ 10⁷ ≫ γ ≈ 60, so
        // it reads moving from the first accelerating sample until W samples after the
        // last; the coast's windows (a = 0) read at rest except at rate α.
        let sigma = 75e-6 * 386.4;
        let w = 30;
        let mut d = ZvDetector::new(w, sigma, 1e-3).unwrap();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
        let accel = |k: usize| match k {
            100..131 => 96.5,
            131..207 => 0.0,
            207..238 => -96.5,
            _ => 0.0,
        };
        let mut flags = Vec::new();
        for k in 0..400 {
            flags.push(d.push(accel(k) + sigma * normal(&mut rng)));
        }
        for (k, &rest) in flags.iter().enumerate() {
            let holds_accel = (k + 1).saturating_sub(w)..=k;
            if holds_accel.clone().any(|j| accel(j) != 0.0) {
                assert!(!rest, "sample {k} reads rest inside the move");
            }
        }
        // Still before and well after (a few α-rate misses allowed).
        let still = (w..100).chain(238 + w..400);
        let misses = still.clone().filter(|&k| !flags[k]).count();
        assert!(misses <= 2, "{misses} still samples read as moving");
        // Bad parameters are named.
        assert_eq!(
            ZvDetector::new(0, sigma, 0.01).err().unwrap().name,
            "zv_window_samples"
        );
        assert_eq!(
            ZvDetector::new(30, sigma, 1.0).err().unwrap().name,
            "zv_alpha"
        );
    }

    #[test]
    fn the_live_agreement_counts_each_sample_against_the_last_bit() {
        // Before the first poll nothing is counted; then each sample goes to one of
        // the three counts by (detector, bit): rest/still agrees, rest/moving is a
        // false rest, moving/still a missed rest, moving/moving agrees.
        let z = ZvAgreement::default();
        z.record(true);
        assert_eq!(z.snapshot(), (0, 0, 0));
        z.set_table_moving(false);
        z.record(true);
        z.record(false);
        z.set_table_moving(true);
        z.record(true);
        z.record(false);
        z.record(false);
        assert_eq!(z.snapshot(), (3, 1, 1));
    }
}
