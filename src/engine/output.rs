//! What one step returns: the [`Estimate`] and its [`MotionState`], and the one
//! classification of a sample's state.
//!
//! Invariant: the state is decided in one place ([`MotionState::of_sample`],
//! [`MotionState::in_zupt`]) with a fixed precedence: outside a ZUPT a saturated sample
//! is a `Fault`; otherwise `Degraded` wins over everything (a client that sees AT_REST
//! may trust the position to its σ), then the ZUPT or the rest latch decides.

use super::config::Compensation;
use super::events::Event;
use crate::das::Sample;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MotionState {
    #[default]
    AtRest,
    Moving,
    ZuptInProgress,
    Fault,
    /// More samples were lost than could be bridged: the position is not to be
    /// trusted until the next position fix (Reset, SetPosition, PositionFix) — a ZUPT
    /// does not end it (it fixes velocity and bias, not position). Reported at rest
    /// too: there is no separate "degraded at rest".
    Degraded,
}

impl MotionState {
    /// A sample integrated outside a ZUPT: a saturated sample is a fault, a degraded
    /// estimate is degraded whatever the latch says, else the rest latch decides.
    pub(super) fn of_sample(saturated: bool, degraded: bool, at_rest: bool) -> Self {
        if saturated {
            MotionState::Fault
        } else if degraded {
            MotionState::Degraded
        } else if at_rest {
            MotionState::AtRest
        } else {
            MotionState::Moving
        }
    }

    /// A sample in a ZUPT's window (`done`: its last): still degraded if it was — the
    /// ZUPT does not learn the position.
    pub(super) fn in_zupt(degraded: bool, done: bool) -> Self {
        if degraded {
            MotionState::Degraded
        } else if done {
            MotionState::AtRest
        } else {
            MotionState::ZuptInProgress
        }
    }
}

/// One processed sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub sequence: u64,
    pub sample_time_s: f64,
    pub wall_time_unix_ns: i64,
    pub position_in: f64,
    pub velocity_in_s: f64,
    pub accel_in_s2: f64,
    pub compensation: Compensation,
    pub time_since_zupt_s: f64,
    pub state: MotionState,
    /// NaN when unknown.
    pub encoder_in: f64,
    pub saturated: bool,
    pub event: Option<Event>,
    /// Samples lost just before this one (0 normally).
    pub gap_samples: u64,
    /// Of those, the samples bridged (at rest, while moving within the bound, or
    /// inside a ZUPT's window) rather than degrading the estimate: `gap_samples` or 0.
    pub bridged_samples: u64,
    /// Sample time of the first sample after the gap that degraded the estimate; NaN
    /// when the estimate is not degraded.
    pub degraded_since_s: f64,
    /// 1-σ of `position_in` (see *Estimators and uncertainty* in `engine/estimator.rs`).
    pub position_sigma_in: f64,
    /// The rest window's standard deviation is within `rest_accel_std_in_s2` (no
    /// change of acceleration: ramps, the filter's ringing) and its mean within what
    /// a bias can read (3σ of the filter's bias prior: no constant acceleration, as
    /// a braking table's). Unlike `state`, it does not depend on the bias being
    /// known, so it can gate the first ZUPT; it cannot tell rest from a cruise at
    /// constant speed (nothing can, from the signal alone).
    pub signal_quiet: bool,
    /// The zero-velocity detector reads rest on this sample (false when it is off or
    /// its window not yet full).
    pub zv_at_rest: bool,
    /// The covariance of `position_in` with the scale-factor error over that error's
    /// σ (in): positions whose errors share only the scale factor have covariance
    /// the product of theirs.
    pub position_scale_cov_in: f64,
    /// The DAS sample this estimate was made from, as the converter gave it (its own
    /// index and sample-clock time): what a recording of the daemon needs to replay it.
    pub raw: Sample,
}

impl Default for Estimate {
    fn default() -> Self {
        Self {
            sequence: 0,
            sample_time_s: 0.0,
            wall_time_unix_ns: 0,
            position_in: 0.0,
            velocity_in_s: 0.0,
            accel_in_s2: 0.0,
            compensation: Compensation::default(),
            time_since_zupt_s: 0.0,
            state: MotionState::default(),
            encoder_in: f64::NAN,
            saturated: false,
            event: None,
            gap_samples: 0,
            bridged_samples: 0,
            degraded_since_s: f64::NAN,
            position_sigma_in: 0.0,
            signal_quiet: false,
            position_scale_cov_in: 0.0,
            zv_at_rest: false,
            raw: Sample::default(),
        }
    }
}

/// What a sample's branch (integrated, or in a ZUPT's window) leaves for its
/// [`Estimate`] beside the engine's state.
#[derive(Debug, Clone, Copy)]
pub(super) struct Stepped {
    pub(super) accel_in_s2: f64,
    pub(super) zv_at_rest: bool,
    pub(super) bridged_samples: u64,
    pub(super) state: MotionState,
}
