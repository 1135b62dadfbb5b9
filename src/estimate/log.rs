//! The filter's steps as values, so an offline smoother can run the same forward
//! pass again: [`FilterOp`] is one call on [`Kalman`], [`LoggedKalman`] a `Kalman`
//! that can write its calls down.
//!
//! One mapping from a step to its call, [`FilterOp::apply_to`]: the engine's filter
//! takes its logged steps through it ([`LoggedKalman`]), and the smoother's replay
//! does the same ([`super::smoother::ForwardPass::apply`]), so a replay runs the
//! filter's own step by construction, not a copy of it.
//!
//! Invariant: with the log off (the default, and always on the sampling thread)
//! [`LoggedKalman`] is the filter and nothing else: every method builds its step on
//! the stack and applies it, no allocation. With it on, each call pushes one
//! [`FilterOp`]: offline into a growing log ([`LoggedKalman::record`]), on the
//! sampling thread only into a [`FilterLogBuffer`] sized and touched beforehand
//! ([`LoggedKalman::swap_log`]), which never grows: a full buffer takes no more
//! steps (its length is then its capacity, [`log_filled`]) and so allocates nothing.

use super::kalman::{Kalman, N, State};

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
    /// The same with the scale factor a consider state (its gain 0: a ZUPT and a
    /// reset at rest never teach it, [`Kalman::update_zero_velocity_consider_scale`]).
    ZeroVelocityConsiderScale {
        hold_position: bool,
    },
    /// Zero mean velocity over the last `samples` periods, the filter's own mean
    /// estimate over them given ([`Kalman::update_mean_zero_velocity`]: the
    /// engine's fixes at detected rest).
    MeanZeroVelocity {
        samples: u32,
        mean_estimate_in_s: f64,
        line_sigma_in_s: f64,
        hold_position: bool,
    },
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
    /// The end of one sample's step: the estimate reported for it, and whether the
    /// engine's rest detector read it at rest (`MotionState::AtRest`: where a
    /// smoother adds zero velocity, [`super::smoother::rest_fixes`]).
    Sample {
        sequence: u64,
        at_rest: bool,
    },
}

impl FilterOp {
    /// This step's call on `kf`: the one place a step becomes a call, for the filter
    /// that logs it and for every replay. Returns the innovation of a measurement,
    /// the ratio `old/new` a [`FilterOp::RebaseScale`] applied (1 when it changed
    /// nothing), 0 otherwise. [`FilterOp::Init`] restarts `kf` from its copy,
    /// [`FilterOp::Sample`] changes nothing, an [`FilterOp::Assign`] to no state
    /// (index ≥ N) is ignored (a replay refuses it first).
    #[inline]
    pub fn apply_to(&self, kf: &mut Kalman) -> f64 {
        match *self {
            FilterOp::Init(ref k) => *kf = **k,
            FilterOp::SetDt(dt) => kf.set_dt(dt),
            FilterOp::Predict(a) => kf.predict(a),
            FilterOp::ZeroVelocity => return kf.update_zero_velocity(),
            FilterOp::ZeroVelocityConsiderScale { hold_position } => {
                return kf.update_zero_velocity_consider_scale(hold_position);
            }
            FilterOp::MeanZeroVelocity {
                samples,
                mean_estimate_in_s,
                line_sigma_in_s,
                hold_position,
            } => {
                return kf.update_mean_zero_velocity(
                    samples,
                    mean_estimate_in_s,
                    line_sigma_in_s,
                    hold_position,
                );
            }
            FilterOp::Position {
                position_in,
                sigma_in,
            } => return kf.update_position(position_in, Some(sigma_in)),
            FilterOp::Assign { index, value } => {
                if index < N {
                    kf.assign(index, value);
                }
            }
            FilterOp::RebaseBias {
                bias_in_s2,
                rate_in_s3,
            } => kf.rebase_bias(bias_in_s2, rate_in_s3),
            FilterOp::RebaseScale { old, new } => {
                return kf.rebase_scale_factor(old, new).unwrap_or(1.0);
            }
            FilterOp::BiasStep { variance } => kf.add_bias_variance(variance),
            FilterOp::Pause { elapsed_s } => kf.pause(elapsed_s),
            FilterOp::UnknownInput {
                sigma_a_in_s2,
                duration_s,
            } => kf.add_unknown_input(sigma_a_in_s2, duration_s),
            FilterOp::Sample { .. } => {}
        }
        0.0
    }
}

/// A [`Kalman`] with an optional log of its calls.
#[derive(Debug, Clone, PartialEq)]
pub struct LoggedKalman {
    kf: Kalman,
    log: Option<Vec<FilterOp>>,
    /// The log is a [`FilterLogBuffer`]: it never grows past its capacity.
    bounded: bool,
}

/// A filter log made off the sampling thread for the sampling thread: room for
/// `ops` steps, its pages touched, and its first step an [`FilterOp::Init`] whose box
/// the filter fills in place when the buffer is swapped in ([`LoggedKalman::swap_log`]).
#[derive(Debug)]
pub struct FilterLogBuffer(Vec<FilterOp>);

impl FilterLogBuffer {
    /// Room for `ops` steps after the start (allocates: never on the sampling thread).
    pub fn with_capacity(ops: usize, template: &Kalman) -> Self {
        let mut v = Vec::with_capacity(ops + 1);
        // Touch every page here, so the sampling thread's writes fault none in.
        v.resize(ops + 1, FilterOp::SetDt(0.0));
        // SetDt has nothing to drop: truncating frees nothing.
        v.truncate(0);
        v.push(FilterOp::Init(Box::new(*template)));
        Self(v)
    }

    /// The steps it has room for.
    pub fn capacity(&self) -> usize {
        self.0.capacity()
    }
}

/// Whether a log taken from a [`FilterLogBuffer`] filled before it was taken (its
/// later steps were not logged: it cannot be replayed).
pub fn log_filled(log: &Vec<FilterOp>) -> bool {
    log.len() == log.capacity()
}

impl LoggedKalman {
    pub fn new(kf: Kalman) -> Self {
        Self {
            kf,
            log: None,
            bounded: false,
        }
    }

    pub fn filter(&self) -> &Kalman {
        &self.kf
    }

    /// Starts (or stops) the log; a new log begins with the filter as it is now.
    pub fn record(&mut self, on: bool) {
        self.log = on.then(|| vec![FilterOp::Init(Box::new(self.kf))]);
        self.bounded = false;
    }

    /// Logs from here on into `fresh` (its start set to the filter as it is now, in
    /// the box it already holds), or stops logging (`None`); returns the log so far.
    /// Allocates and frees nothing: the sampling thread's way to log
    /// ([`crate::sampler::SamplerCommand::FilterLog`]).
    pub fn swap_log(&mut self, fresh: Option<FilterLogBuffer>) -> Option<Vec<FilterOp>> {
        let next = fresh.map(|FilterLogBuffer(mut v)| {
            if let Some(FilterOp::Init(b)) = v.first_mut() {
                **b = self.kf;
            }
            v
        });
        self.bounded = next.is_some();
        std::mem::replace(&mut self.log, next)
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
            if !(self.bounded && l.len() == l.capacity()) {
                l.push(op);
            }
        }
    }

    /// One step: applied to the filter ([`FilterOp::apply_to`]), then logged.
    #[inline]
    fn run(&mut self, op: FilterOp) -> f64 {
        let y = op.apply_to(&mut self.kf);
        self.push(op);
        y
    }

    pub fn set_dt(&mut self, dt: f64) {
        self.run(FilterOp::SetDt(dt));
    }

    #[inline]
    pub fn predict(&mut self, accel_in_s2: f64) {
        self.run(FilterOp::Predict(accel_in_s2));
    }

    #[inline]
    pub fn update_zero_velocity(&mut self) -> f64 {
        self.run(FilterOp::ZeroVelocity)
    }

    #[inline]
    pub fn update_mean_zero_velocity(
        &mut self,
        samples: u32,
        mean_estimate_in_s: f64,
        line_sigma_in_s: f64,
        hold_position: bool,
    ) -> f64 {
        self.run(FilterOp::MeanZeroVelocity {
            samples,
            mean_estimate_in_s,
            line_sigma_in_s,
            hold_position,
        })
    }

    /// A position fix with σ `sigma_in` (the configured one when `None`, logged
    /// resolved).
    #[inline]
    pub fn update_position(&mut self, position_in: f64, sigma_in: Option<f64>) -> f64 {
        let s = sigma_in.unwrap_or(self.kf.params().position_fix_sigma_in);
        self.run(FilterOp::Position {
            position_in,
            sigma_in: s,
        })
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

    /// As [`Kalman::update_zero_velocity_consider_scale`] (a commanded ZUPT's and a
    /// reset's zero velocity under either estimator).
    #[inline]
    pub fn update_zero_velocity_consider_scale(&mut self, hold_position: bool) -> f64 {
        self.run(FilterOp::ZeroVelocityConsiderScale { hold_position })
    }

    pub fn position_scale_cov_in(&self) -> f64 {
        self.kf.position_scale_cov_in()
    }

    /// As [`Kalman::assign`]; `index` must be a state (< N).
    #[inline]
    pub fn assign(&mut self, index: usize, value: f64) {
        debug_assert!(index < N, "state index {index}");
        self.run(FilterOp::Assign { index, value });
    }

    #[inline]
    pub fn rebase_bias(&mut self, bias_in_s2: f64, rate_in_s3: f64) {
        self.run(FilterOp::RebaseBias {
            bias_in_s2,
            rate_in_s3,
        });
    }

    #[inline]
    pub fn rebase_scale_factor(&mut self, old: f64, new: f64) {
        self.run(FilterOp::RebaseScale { old, new });
    }

    #[inline]
    pub fn add_bias_variance(&mut self, variance: f64) {
        self.run(FilterOp::BiasStep { variance });
    }

    #[inline]
    pub fn pause(&mut self, elapsed_s: f64) {
        self.run(FilterOp::Pause { elapsed_s });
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
        self.run(FilterOp::UnknownInput {
            sigma_a_in_s2,
            duration_s,
        });
    }

    /// Marks the end of a sample's step (`at_rest`: the rest detector's reading).
    #[inline]
    pub fn end_sample(&mut self, sequence: u64, at_rest: bool) {
        self.run(FilterOp::Sample { sequence, at_rest });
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::estimate::kalman::{B, KalmanParams, P, V};

    #[test]
    fn a_logged_filter_is_the_plain_one_and_its_log_replays_it_bit_for_bit() {
        // The reference: the same calls made directly on a plain Kalman. Every kind
        // of logged step once, with the log on; then the log applied step by step to
        // its Init copy (what a replay does) ends where the logged filter did.
        let prm = KalmanParams::default();
        let mut plain = Kalman::new(prm, 1.0 / 300.0);
        let mut lk = LoggedKalman::new(plain);
        lk.record(true);
        for i in 0..40 {
            let a = if i < 20 { 0.3 } else { -0.3 };
            plain.predict(a);
            lk.predict(a);
        }
        assert_eq!(lk.update_zero_velocity(), plain.update_zero_velocity());
        assert_eq!(
            lk.update_position(0.1, Some(1e-4)),
            plain.update_position(0.1, Some(1e-4))
        );
        lk.update_position(0.1, None);
        plain.update_position(0.1, None);
        lk.assign(P, 0.0);
        plain.assign(P, 0.0);
        lk.rebase_bias(1e-3, 0.0);
        plain.rebase_bias(1e-3, 0.0);
        lk.rebase_scale_factor(1.0, 1.0004);
        plain.rebase_scale_factor(1.0, 1.0004);
        lk.add_bias_variance(1e-6);
        plain.add_bias_variance(1e-6);
        lk.pause(1.2);
        plain.pause(1.2);
        lk.add_unknown_input(10.0, 0.01);
        plain.add_unknown_input(10.0, 0.01);
        lk.set_dt(1.0 / 200.0);
        plain.set_dt(1.0 / 200.0);
        lk.predict(0.0);
        plain.predict(0.0);
        lk.end_sample(7, false);
        assert_eq!(*lk.filter(), plain);
        let log = lk.take_log();
        // Init, 40 predictions, 3 fixes, and one of each other step.
        assert_eq!(log.len(), 1 + 40 + 3 + 9);
        assert!(matches!(log[0], FilterOp::Init(_)));
        let mut replay = Kalman::new(prm, 1.0);
        for op in &log {
            op.apply_to(&mut replay);
        }
        assert_eq!(replay, plain);
        assert_eq!(replay.state()[V], plain.state()[V]);
        assert_ne!(replay.state()[B], 0.0, "the rebase moved the bias");
        // An assignment to no state changes nothing.
        FilterOp::Assign {
            index: N,
            value: 1.0,
        }
        .apply_to(&mut replay);
        assert_eq!(replay, plain);
    }

    /// Issue 18, item 5: the sampling thread's log. A buffer swapped in starts from
    /// the filter as it is then (its Init box filled in place), takes steps up to its
    /// capacity and no more — its memory is the one it was made with (same address,
    /// same capacity: nothing reallocated on the thread) — and a full one says so;
    /// the swap hands back the log so far, and `None` stops logging.
    #[test]
    fn a_swapped_in_buffer_starts_from_the_filter_and_never_grows() {
        let prm = KalmanParams::default();
        let mut plain = Kalman::new(prm, 1.0 / 300.0);
        let mut lk = LoggedKalman::new(plain);
        for _ in 0..5 {
            plain.predict(0.2);
            lk.predict(0.2);
        }
        assert_eq!(lk.swap_log(None), None, "not logging yet");
        let template = Kalman::new(prm, 1.0);
        let buf = FilterLogBuffer::with_capacity(10, &template);
        let cap = buf.capacity();
        assert!(cap >= 11);
        assert_eq!(lk.swap_log(Some(buf)), None);
        let addr = lk.log.as_ref().unwrap().as_ptr();
        // Room for cap − 1 steps after Init; 3 more than that are offered.
        for k in 0..(cap + 2) {
            lk.predict(0.1);
            plain.predict(0.1);
            lk.end_sample(k as u64, k % 2 == 0);
        }
        // The filter itself took every step.
        assert_eq!(*lk.filter(), plain);
        let next = FilterLogBuffer::with_capacity(10, &template);
        let log = lk.swap_log(Some(next)).expect("the log so far");
        assert_eq!((log.as_ptr(), log.capacity(), log.len()), (addr, cap, cap));
        assert!(log_filled(&log));
        // It started where the filter stood at the swap: after the 5 predictions.
        let mut at_swap = Kalman::new(prm, 1.0 / 300.0);
        for _ in 0..5 {
            at_swap.predict(0.2);
        }
        assert_eq!(log[0], FilterOp::Init(Box::new(at_swap)));
        assert_eq!(
            log[2],
            FilterOp::Sample {
                sequence: 0,
                at_rest: true
            }
        );
        // The next buffer starts from the filter now; a short log is not full.
        lk.predict(0.0);
        let log = lk.swap_log(None).expect("the second log");
        assert_eq!(log[0], FilterOp::Init(Box::new(plain)));
        assert_eq!(log.len(), 2);
        assert!(!log_filled(&log));
        assert_eq!(lk.swap_log(None), None, "stopped");
    }
}
