//! The filter's steps as values, so an offline smoother can run the same forward
//! pass again: [`FilterOp`] is one call on [`Kalman`], [`LoggedKalman`] a `Kalman`
//! that can write its calls down.
//!
//! Invariant: with the log off (the default, and always on the sampling thread)
//! [`LoggedKalman`] is the filter and nothing else: every method delegates, no
//! allocation. With it on, each call pushes one [`FilterOp`] (offline only).

use super::kalman::{Kalman, State};

/// One step of the filter, in the order the engine made it.
#[derive(Debug, Clone, PartialEq)]
pub enum FilterOp {
    /// Where the log starts: the filter as it was (state, covariance, history).
    Init(Box<Kalman>),
    SetDt(f64),
    /// One sample period with this compensated acceleration (in/s²).
    Predict(f64),
    /// A zero-velocity measurement with the configured σ.
    ZeroVelocity,
    /// A position measurement with this σ (the configured one resolved).
    Position {
        position_in: f64,
        sigma_in: f64,
    },
    /// A state component set without information (a new frame).
    Assign {
        index: usize,
        value: f64,
    },
    /// The compensation in front of the filter grew by this bias and rate.
    RebaseBias {
        bias_in_s2: f64,
        rate_in_s3: f64,
    },
    /// The compensation's scale factor changed.
    RebaseScale {
        old: f64,
        new: f64,
    },
    /// A step of this variance in the constant bias (the converters recalibrated).
    BiasStep {
        variance: f64,
    },
    /// The sample clock stopped this long with the table at rest
    /// ([`Kalman::pause`]).
    Pause {
        elapsed_s: f64,
    },
    /// An acceleration not seen for `duration_s` (a gap while moving), of this σ.
    UnknownInput {
        sigma_a_in_s2: f64,
        duration_s: f64,
    },
    /// The end of one sample's step: the estimate reported for it.
    Sample {
        sequence: u64,
    },
}

/// A [`Kalman`] with an optional log of its calls.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedKalman {
    kf: Kalman,
    log: Option<Vec<FilterOp>>,
}

impl LoggedKalman {
    pub fn new(kf: Kalman) -> Self {
        Self { kf, log: None }
    }

    pub fn filter(&self) -> &Kalman {
        &self.kf
    }

    /// Starts (or stops) the log; a new log begins with the filter as it is now.
    pub fn record(&mut self, on: bool) {
        self.log = on.then(|| vec![FilterOp::Init(Box::new(self.kf))]);
    }

    pub fn recording(&self) -> bool {
        self.log.is_some()
    }

    /// The log so far (empty when off); recording goes on in a new log that starts
    /// from the filter as it is now.
    pub fn take_log(&mut self) -> Vec<FilterOp> {
        match self.log.as_mut() {
            Some(l) => std::mem::replace(l, vec![FilterOp::Init(Box::new(self.kf))]),
            None => Vec::new(),
        }
    }

    #[inline]
    fn push(&mut self, op: FilterOp) {
        if let Some(l) = self.log.as_mut() {
            l.push(op);
        }
    }

    pub fn set_dt(&mut self, dt: f64) {
        self.kf.set_dt(dt);
        self.push(FilterOp::SetDt(dt));
    }

    #[inline]
    pub fn predict(&mut self, accel_in_s2: f64) {
        self.kf.predict(accel_in_s2);
        self.push(FilterOp::Predict(accel_in_s2));
    }

    #[inline]
    pub fn update_zero_velocity(&mut self) -> f64 {
        self.push(FilterOp::ZeroVelocity);
        self.kf.update_zero_velocity()
    }

    #[inline]
    pub fn update_position(&mut self, position_in: f64, sigma_in: Option<f64>) -> f64 {
        let s = sigma_in.unwrap_or(self.kf.params().position_fix_sigma_in);
        self.push(FilterOp::Position {
            position_in,
            sigma_in: s,
        });
        self.kf.update_position(position_in, Some(s))
    }

    /// As [`Kalman::update_position_formula`] (the formulas' estimate, never
    /// smoothed: logged as the position fix it is, for a log that is never replayed
    /// — the smoother runs over the Kalman estimator only).
    #[inline]
    pub fn update_position_formula(
        &mut self,
        position_in: f64,
        sigma_in: f64,
        scale_gain: f64,
        computed_in: f64,
    ) -> f64 {
        self.push(FilterOp::Position {
            position_in,
            sigma_in,
        });
        self.kf
            .update_position_formula(position_in, sigma_in, scale_gain, computed_in)
    }

    /// As [`Kalman::forget`] (under Formula only, whose log is never smoothed: not
    /// logged).
    #[inline]
    pub fn forget(&mut self, index: usize, variance: f64) {
        self.kf.forget(index, variance);
    }

    /// As [`Kalman::update_zero_velocity_consider_scale`] (under Formula only, whose
    /// log is never smoothed: not logged).
    #[inline]
    pub fn update_zero_velocity_consider_scale(&mut self) -> f64 {
        self.kf.update_zero_velocity_consider_scale()
    }

    pub fn position_scale_cov_in(&self) -> f64 {
        self.kf.position_scale_cov_in()
    }

    #[inline]
    pub fn assign(&mut self, index: usize, value: f64) {
        self.push(FilterOp::Assign { index, value });
        self.kf.assign(index, value);
    }

    #[inline]
    pub fn rebase_bias(&mut self, bias_in_s2: f64, rate_in_s3: f64) {
        self.push(FilterOp::RebaseBias {
            bias_in_s2,
            rate_in_s3,
        });
        self.kf.rebase_bias(bias_in_s2, rate_in_s3);
    }

    #[inline]
    pub fn rebase_scale_factor(&mut self, old: f64, new: f64) {
        self.push(FilterOp::RebaseScale { old, new });
        self.kf.rebase_scale_factor(old, new);
    }

    #[inline]
    pub fn add_bias_variance(&mut self, variance: f64) {
        self.push(FilterOp::BiasStep { variance });
        self.kf.add_bias_variance(variance);
    }

    #[inline]
    pub fn pause(&mut self, elapsed_s: f64) {
        self.push(FilterOp::Pause { elapsed_s });
        self.kf.pause(elapsed_s);
    }

    /// As [`Kalman::take_bias`]; logged as the rebase it is.
    #[inline]
    pub fn take_bias(&mut self) -> (f64, f64) {
        let (b, c) = self.kf.take_bias();
        self.push(FilterOp::RebaseBias {
            bias_in_s2: b,
            rate_in_s3: c,
        });
        (b, c)
    }

    #[inline]
    pub fn add_unknown_input(&mut self, sigma_a_in_s2: f64, duration_s: f64) {
        self.push(FilterOp::UnknownInput {
            sigma_a_in_s2,
            duration_s,
        });
        self.kf.add_unknown_input(sigma_a_in_s2, duration_s);
    }

    /// Marks the end of a sample's step.
    #[inline]
    pub fn end_sample(&mut self, sequence: u64) {
        self.push(FilterOp::Sample { sequence });
    }

    pub fn state(&self) -> &State {
        self.kf.state()
    }

    pub fn position_in(&self) -> f64 {
        self.kf.position_in()
    }

    pub fn velocity_in_s(&self) -> f64 {
        self.kf.velocity_in_s()
    }

    pub fn position_sigma_in(&self) -> f64 {
        self.kf.position_sigma_in()
    }
}
