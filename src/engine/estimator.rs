//! Who produces the position, and what its σ means under each.
//!
//! Invariant: the Kalman filter runs under both estimators, fed the same compensated
//! acceleration and told of every event, so every [`super::Estimate`] carries its σ;
//! only under [`Estimator::Kalman`] does its state become the estimate.
//!
//! # Estimators and uncertainty
//!
//! [`super::EngineConfig::estimator`] selects who produces the position.
//! [`Estimator::Formula`] (the default) is the report's formulas: compensation, the
//! integrator twice, ZUPT by a [`super::ZuptModel`] (see the `interval`, `zupt`,
//! `gaps` and `rest` parts), unchanged. [`Estimator::Kalman`] is the filter of
//! [`crate::estimate::kalman`] fed with the same compensated acceleration: it
//! integrates it with the same trapezoid; a ZUPT is one zero-velocity fix per sample
//! of its window, and at its end the filter's residual bias and rate are folded into
//! the compensation (that is the bias `ZuptDone` reports); Reset is a zero-velocity fix
//! (which informs the bias) followed by the position as a new frame (which informs
//! nothing); SetPosition is a position fix with the encoder's σ,
//! [`super::EngineCommand::PositionFix`] one with the caller's. SetCompensation under
//! Kalman keeps the total bias the filter believes in (the new compensation is only the
//! point it is measured from), so a scheme's own bias update is superseded by the
//! filter's; SetMethod changes only the formula's integrator. At each new interval the
//! compensation's accrued ramp B1·τ becomes part of B0, so the input stays continuous
//! when τ restarts.
//!
//! Every [`super::Estimate`] carries `position_sigma_in`, the filter's 1-σ, under both
//! estimators: the covariance does not depend on the measured values, so under Formula
//! the filter runs beside the formulas with the same events, each taken as the
//! formulas take it — the covariance is then that of the formulas' (suboptimal)
//! estimate, by Joseph's form, which holds for any gain: a ZUPT's samples as
//! zero-velocity fixes that learn the bias from this window alone (what the filter
//! knew of the constant bias is forgotten at its start) and never the scale factor (a
//! Schmidt consider state); Reset and SetPosition assign velocity and position
//! without informing anything, because the formulas learn nothing from them; a
//! PositionFix sets the position and takes its `scale_gain` of the relative
//! innovation into the scale factor, as calibrate_QA2000 (1) and M2 (½) do, so the
//! scale factor computed from one move carries that move's position error; the new
//! scale factor a SetCompensation then brings is re-expressed against (its estimate
//! returns to 0). Why that σ fits the formulas' error: the
//! constant-bias ZUPT correction `P = V·T/2` is the filter's own correction in the
//! limit where the bias prior dominates (`cov(p, v)/var(v) → σ_b²·(T²/2)·T/(σ_b²·T²) = T/2`), and its
//! averaged bias has the variance the filter's window gives it (`q_a/T_w`, 3.7 µG for
//! 200 samples at 300 Hz, against 3.9 µG measured in the `zupt` part's doc); where the
//! formula throws information away (a Reset's velocity), the filter is told nothing
//! either. Lost samples are propagated over, so a bridged gap grows σ as received
//! samples would; a gap that degrades adds the acceleration nobody saw
//! ([`super::EngineConfig::gap_accel_sigma_in_s2`]). A stopped
//! sample clock ([`super::EngineCommand::SampleClockPaused`]: a SCAL stops the counter)
//! is not a gap: nothing was integrated, so only the bias processes grow, over the time
//! that elapsed.

/// Which estimator produces the position.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum Estimator {
    /// The report's formulas: compensation, the integrator twice, ZUPT by a
    /// [`super::ZuptModel`]. The Kalman filter runs beside it for its covariance only.
    #[default]
    Formula,
    /// The Kalman filter of [`crate::estimate::kalman`].
    Kalman,
}

impl Estimator {
    pub fn name(self) -> &'static str {
        match self {
            Estimator::Formula => "formula",
            Estimator::Kalman => "kalman",
        }
    }

    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "formula" => Some(Estimator::Formula),
            "kalman" => Some(Estimator::Kalman),
            _ => None,
        }
    }
}
