//! Lost samples: bridged, or the estimate degraded until the next position fix.
//!
//! Invariant: a gap is always integrated over (the time base and the covariance go
//! on); `degraded_since_s` is set only by a gap that could not be bridged, at the
//! first sample after it, and cleared only by a position fix (Reset, SetPosition,
//! PositionFix: [`Engine::new_interval`] with `position_fixed`).
//!
//! # Lost samples
//!
//! An index gap is integrated over (the time base is kept). At rest, a gap of at most
//! [`super::EngineConfig::max_bridged_gap_samples`] is bridged with the rest window's mean
//! acceleration (the best estimate of the residual there). While moving, a gap of at
//! most [`super::EngineConfig::max_bridged_moving_gap_samples`] is bridged by the straight
//! line from the last sample before it to the first after it, and σ widened by the
//! bound the anti-alias filter and the table's acceleration steps put on that line's
//! error ([`crate::estimate::bridge`], where the bound is derived). Bridged samples are
//! counted ([`super::Estimate::bridged_samples`]). A longer gap puts the estimate in
//! [`super::MotionState::Degraded`] on every sample until the next *position fix*: Reset,
//! SetPosition or PositionFix; [`super::Estimate::gap_samples`] and
//! [`super::Estimate::degraded_since_s`] say where and since when.
//!
//! A ZUPT does not end it: a zero-velocity update learns the velocity and the bias,
//! not the position, and the position the gap lost is still unknown (σ says by how
//! much). The state enum has no "degraded at rest": `Degraded` wins over `AtRest`
//! (and over `ZuptInProgress`), so a client that sees AT_REST may trust the position
//! to its σ; velocity and `zv_at_rest` still say the table is still.

use super::Engine;
use super::config::REST_MARGIN_SIGMA;

#[derive(Debug, Clone, Copy)]
pub(super) struct Gaps {
    /// The last integrated sample's compensated acceleration: a moving bridge's start,
    /// the value a degrading gap holds.
    pub(super) last_accel_in_s2: f64,
    /// The first sample after the gap that degraded the estimate; NaN when it is not.
    degraded_since_s: f64,
}

impl Gaps {
    pub(super) fn new() -> Self {
        Self {
            last_accel_in_s2: 0.0,
            degraded_since_s: f64::NAN,
        }
    }

    pub(super) fn degraded(&self) -> bool {
        !self.degraded_since_s.is_nan()
    }

    /// NaN when not degraded.
    pub(super) fn degraded_since_s(&self) -> f64 {
        self.degraded_since_s
    }

    /// A position fix ends the degraded state.
    pub(super) fn position_fixed(&mut self) {
        self.degraded_since_s = f64::NAN;
    }
}

impl Engine {
    /// Integrates across the `gap` samples lost before the sample at `t`, whose
    /// compensated acceleration is `accel_in_s2`; returns the samples bridged (`gap`
    /// or 0).
    pub(super) fn bridge_gap(&mut self, gap: u64, t: f64, dt: f64, accel_in_s2: f64) -> u64 {
        let mut bridged_samples = 0;
        let degraded = self.gaps.degraded();
        let mean = self.rest.mean();
        // At rest, and the sample after the gap still looks it (the latch
        // lags the onset of a move by its window).
        let still = (accel_in_s2 - mean).abs()
            <= self.cfg.rest_accel_mean_in_s2 + self.cfg.rest_accel_std_in_s2;
        let rest_bridge = self.rest.at_rest
            && still
            && !degraded
            && gap <= u64::from(self.cfg.max_bridged_gap_samples);
        let moving_bridge = !rest_bridge
            && !degraded
            && gap <= u64::from(self.cfg.max_bridged_moving_gap_samples)
            && self.cfg.bridge_curvature_in_s4.is_finite();
        if rest_bridge || moving_bridge {
            bridged_samples = gap;
        } else if !degraded {
            self.gaps.degraded_since_s = t;
        }
        // Integrate across the lost samples so the time base is kept (and
        // the covariance grows over them): at rest the window's mean, moving
        // the line from the last sample to this one, otherwise the last
        // acceleration held.
        let (a0, a1) = (self.gaps.last_accel_in_s2, accel_in_s2);
        let span = (gap + 1) as f64;
        for k in 1..=gap {
            let a = if rest_bridge {
                mean
            } else if moving_bridge {
                a0 + (a1 - a0) * k as f64 / span
            } else {
                a0
            };
            if !self.is_kalman() {
                self.track.integ.step(a);
            }
            self.kf.predict(a);
        }
        if moving_bridge {
            // The line's error bound and the noise its two ends carry, as an
            // unknown acceleration over the gap (crate::estimate::bridge).
            let eps = crate::estimate::bridge::interpolation_bound_in_s2(
                self.cfg.bridge_curvature_in_s4,
                gap,
                dt,
            );
            let noise = self.cfg.rest_accel_std_in_s2 / REST_MARGIN_SIGMA;
            self.kf.add_unknown_input(eps.hypot(noise), gap as f64 * dt);
        } else if !rest_bridge {
            // What the table did meanwhile was not measured: the held
            // acceleration is a guess, and σ says how poor.
            self.kf
                .add_unknown_input(self.cfg.gap_accel_sigma_in_s2, gap as f64 * dt);
        }
        self.interval.samples_since_reset += gap;
        bridged_samples
    }
}
