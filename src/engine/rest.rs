//! The rest detector: a window of the compensated acceleration and the latch that
//! holds Moving through a coast.
//!
//! Invariant: it reads only the compensated acceleration and the velocity's change
//! over one motion episode, never the absolute (drifting) velocity; the window is a
//! fixed ring (at most [`REST_WINDOW_MAX_SAMPLES`]) whose running sums are recomputed
//! exactly once per window, so rounding cannot accumulate; the window is emptied when
//! what it holds was compensated differently (SetCompensation, a ZUPT's end).
//!
//! # Rest detector
//!
//! On the compensated acceleration, never on the drifting velocity: a window of
//! `rest_window_samples` (default 0.1 s worth, at most [`REST_WINDOW_MAX_SAMPLES`]) is
//! quiet when `|mean| ≤ rest_accel_mean_in_s2` and `std ≤ rest_accel_std_in_s2`. Both
//! default to 5σ of the sensor noise after the 40 Hz filter (σ = 75 µG = 0.029 in/s²,
//! threshold 0.145 in/s²): at rest the window's std exceeds it only if the sample
//! variance is 25 times its expectation (χ²₂₉ > 725 for 30 samples, χ²₇ > 175 even if
//! the filter left only ≈8 independent values; both < 1e-30), and the mean, whose σ is
//! at most the per-sample σ, only at 5σ (P < 6e-7) with ≈300 µG of room left for a
//! residual bias (Gauss–Markov 20 µG, 30 µG/°C). A sensor not yet aligned (500 µG turn-on
//! draw) reads Moving until its first ZUPT. A table coasting at constant velocity has a
//! quiet acceleration too (the standard move coasts 0.25 s at 10 in/s): once a window
//! is not quiet the state is Moving, and it returns to AtRest when the window is quiet
//! again *and* the velocity has come back within `rest_coast_velocity_in_s` of the
//! velocity at the last sample at rest — a change over one motion episode, not the
//! absolute velocity, so the drift at rest never counts. A completed ZUPT or a Reset
//! (velocity 0 by assertion) ends an episode.
//!
//! [`RestLatch::signal_quiet`] is the window's quietness alone (its std within the
//! threshold, its mean within what a bias can read), which does not need the bias
//! known; see [`super::Estimate::signal_quiet`].

use super::config::{EngineConfig, REST_WINDOW_MAX_SAMPLES};
use crate::units::G_IN_S2;

/// The most a bias can plausibly read at rest, in/s² of compensated
/// acceleration: 3σ of the filter's bias prior (the turn-on draw and the
/// misalignment's gravity leak, 2062 µG by default: 2.4 in/s²). A window whose
/// mean is beyond it is no rest, whatever the bias: a constant deceleration has
/// no spread (96.5 in/s² on the standard move), and a ZUPT taken in one (an
/// aborted move still braking) put the scale-factor error at −0.48.
fn bias_bound_in_s2(cfg: &EngineConfig, scale_factor: f64) -> f64 {
    3.0 * cfg.kalman.initial_bias_ug * 1e-6 * G_IN_S2 * scale_factor
}

/// The rest window and the latch on it.
#[derive(Clone)]
pub(super) struct RestLatch {
    window: RestWindow,
    /// The latch: AtRest unless Moving.
    pub(super) at_rest: bool,
    /// The rest window's spread alone is below its threshold (see [`super::Estimate::signal_quiet`]).
    pub(super) signal_quiet: bool,
    /// The velocity at the last sample at rest (a motion episode is measured from it).
    pub(super) velocity_ref_in_s: f64,
}

impl RestLatch {
    /// At rest, with an empty window of `window` samples.
    pub(super) fn new(window: usize) -> Self {
        Self {
            window: RestWindow::new(window),
            at_rest: true,
            signal_quiet: false,
            velocity_ref_in_s: 0.0,
        }
    }

    /// A new window length (a new rate): the window starts empty, the latch is kept.
    pub(super) fn resize(&mut self, window: usize) {
        self.window = RestWindow::new(window);
    }

    /// Empties the window (its values were compensated differently); the latch is kept.
    pub(super) fn clear(&mut self) {
        self.window.clear();
    }

    /// At rest with velocity `velocity_in_s` by assertion (a Reset): ends an episode.
    pub(super) fn settle(&mut self, velocity_in_s: f64) {
        self.at_rest = true;
        self.velocity_ref_in_s = velocity_in_s;
    }

    /// A completed ZUPT: the window emptied, and at rest at `velocity_in_s`.
    pub(super) fn restart(&mut self, velocity_in_s: f64) {
        self.window.clear();
        self.settle(velocity_in_s);
    }

    /// The window's mean (0 when empty).
    pub(super) fn mean(&self) -> f64 {
        self.window.mean()
    }

    /// One sample's compensated acceleration, the velocity estimate after it and the
    /// scale factor in use (the bias bound is in compensated units).
    pub(super) fn update(
        &mut self,
        accel_in_s2: f64,
        velocity_in_s: f64,
        cfg: &EngineConfig,
        scale_factor: f64,
    ) {
        self.window.push(accel_in_s2);
        self.signal_quiet = self.window.std() <= cfg.rest_accel_std_in_s2
            && self.window.mean().abs() <= bias_bound_in_s2(cfg, scale_factor);
        let quiet = self.window.mean().abs() <= cfg.rest_accel_mean_in_s2 && self.signal_quiet;
        if self.at_rest {
            if quiet {
                self.velocity_ref_in_s = velocity_in_s;
            } else {
                self.at_rest = false;
            }
        } else if quiet
            && (velocity_in_s - self.velocity_ref_in_s).abs() <= cfg.rest_coast_velocity_in_s
        {
            self.at_rest = true;
            self.velocity_ref_in_s = velocity_in_s;
        }
    }
}

/// Mean and standard deviation of the last `window` values, in a fixed ring. Running
/// sums, recomputed exactly once per window so rounding cannot accumulate.
#[derive(Clone)]
struct RestWindow {
    ring: [f64; REST_WINDOW_MAX_SAMPLES],
    window: usize,
    head: usize,
    len: usize,
    sum: f64,
    sum_sq: f64,
    since_exact: usize,
}

impl RestWindow {
    fn new(window: usize) -> Self {
        Self {
            ring: [0.0; REST_WINDOW_MAX_SAMPLES],
            window: window.clamp(1, REST_WINDOW_MAX_SAMPLES),
            head: 0,
            len: 0,
            sum: 0.0,
            sum_sq: 0.0,
            since_exact: 0,
        }
    }

    fn clear(&mut self) {
        self.head = 0;
        self.len = 0;
        self.sum = 0.0;
        self.sum_sq = 0.0;
        self.since_exact = 0;
    }

    #[inline]
    fn push(&mut self, x: f64) {
        if self.len == self.window {
            let old = self.ring[self.head];
            self.sum -= old;
            self.sum_sq -= old * old;
        } else {
            self.len += 1;
        }
        self.ring[self.head] = x;
        self.sum += x;
        self.sum_sq += x * x;
        self.head = (self.head + 1) % self.window;
        self.since_exact += 1;
        if self.since_exact >= self.window {
            // The live entries are ring[0..len] whether or not the ring is full.
            let (mut s, mut q) = (0.0, 0.0);
            for &v in &self.ring[..self.len] {
                s += v;
                q += v * v;
            }
            self.sum = s;
            self.sum_sq = q;
            self.since_exact = 0;
        }
    }

    fn mean(&self) -> f64 {
        if self.len == 0 {
            0.0
        } else {
            self.sum / self.len as f64
        }
    }

    fn std(&self) -> f64 {
        if self.len == 0 {
            return 0.0;
        }
        let m = self.mean();
        (self.sum_sq / self.len as f64 - m * m).max(0.0).sqrt()
    }
}
