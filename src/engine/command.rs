//! The commands the rest of the daemon sends, applied between samples, and how each
//! is taken under either estimator.
//!
//! Invariant: a command changes the state between two samples only; each that asks
//! for an answer queues exactly one [`Event`]; a Reset, SetPosition or PositionFix
//! starts a new interval as a position fix (the operator's word or a reference station:
//! it ends a degraded estimate), a ZUPT's end one that is not.

use super::config::{BiasTime, Compensation};
use super::{Engine, Event};
use crate::dsp::Method;
use crate::estimate::kalman;
use crate::units::G_IN_S2;

/// Commands from the rest of the daemon, applied between samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EngineCommand {
    Zupt {
        id: u64,
        samples: u32,
    },
    /// Sets the position; keeps the velocity estimate; starts a new interval.
    SetPosition {
        id: u64,
        position_in: f64,
    },
    /// The state is known: at rest at `position_in`. Velocity 0, both integrators'
    /// histories restarted from zero (as the listing's integrate_and_move does at each
    /// window), a new interval. Answered with [`Event::Reset`].
    Reset {
        id: u64,
        position_in: f64,
    },
    SetMethod(Method),
    SetCompensation(Compensation),
    /// Which time the bias-rate term runs on (the experiments' compat mode uses the
    /// listing's).
    SetBiasTime(BiasTime),
    /// A reference station: the position is known to `sigma_in` (the encoder at a
    /// base). Under Kalman a position measurement (optimal gain). Under Formula the
    /// position is set (as SetPosition), and the covariance takes the fix with the
    /// formulas' gain: `scale_gain` of the relative innovation goes into the scale
    /// factor (1 when the caller computes a scale factor from this distance as
    /// calibrate_QA2000 and M1 do, ½ for M2, 0 when it does not), nothing else is
    /// learnt ([`crate::estimate::kalman::Kalman::update_position_formula`]).
    /// Answered with [`Event::PositionSet`].
    PositionFix {
        id: u64,
        position_in: f64,
        sigma_in: f64,
        scale_gain: f64,
    },
    /// The converters self-calibrated (SCAL): their offset was drawn afresh, a step
    /// in the bias of σ [`super::KalmanParams::das_recalibration_ug`] the filter is told of.
    ConvertersRecalibrated,
    /// The sample clock stopped for `elapsed_s` beyond its period, the table at rest
    /// (a SCAL stops the counter for ≈1.2 s): nothing was integrated, so the filter
    /// grows only its bias processes' uncertainty over the elapsed time
    /// ([`crate::estimate::kalman::Kalman::pause`]), under both estimators. A value
    /// that is not finite and positive changes nothing.
    SampleClockPaused {
        elapsed_s: f64,
    },
    /// The table's controller reports it is moving (`true`) or still: the daemon's
    /// monitor sends each change of the status word's moving bit. A degraded
    /// estimate takes its fixes at detected rest only where the controller also
    /// says still (its velocity, and so the rest latch, are not to be trusted).
    TableMoving(bool),
}

impl Engine {
    /// [`EngineCommand::SetPosition`].
    pub(super) fn set_position(&mut self, id: u64, position_in: f64) {
        // The operator's word (and the start-up alignment's): the position
        // *is* this, a new frame, under either estimator — not a measurement
        // for the filter to learn from. As one (the Kalman's optimal gains),
        // the start-up alignment's 0.012 in of drift during its ZUPT was
        // half put down to the scale factor, −0.10 against a prior of
        // 500 ppm, and every later move read 10 % short. A reference station
        // is `PositionFix`.
        self.kf.assign(kalman::P, position_in);
        self.track.position_in = position_in;
        self.track.hold();
        self.new_interval(self.track.velocity_in_s, true);
        self.events.push(Event::PositionSet { id });
    }

    /// [`EngineCommand::PositionFix`].
    pub(super) fn position_fix(
        &mut self,
        id: u64,
        position_in: f64,
        sigma_in: f64,
        scale_gain: f64,
    ) {
        let sigma = (sigma_in.is_finite() && sigma_in >= 0.0).then_some(sigma_in);
        if self.is_kalman() {
            self.kf.update_position(position_in, sigma);
            self.take_filter_state();
        } else {
            let sigma = sigma.unwrap_or(self.cfg.kalman.position_fix_sigma_in);
            let gain = if scale_gain.is_finite() {
                scale_gain
            } else {
                0.0
            };
            self.kf
                .update_position_formula(position_in, sigma, gain, self.track.position_in);
            self.track.position_in = position_in;
        }
        self.track.hold();
        self.new_interval(self.track.velocity_in_s, true);
        self.events.push(Event::PositionSet { id });
    }

    /// [`EngineCommand::Reset`].
    pub(super) fn reset(&mut self, id: u64, position_in: f64) {
        if self.is_kalman() {
            // At rest: a zero-velocity fix (it informs the bias, never the
            // scale factor, as a ZUPT's), then the position as a new frame
            // (it informs nothing).
            self.kf.update_zero_velocity_consider_scale(false);
        } else {
            self.kf.assign(kalman::V, 0.0);
        }
        self.kf.assign(kalman::P, position_in);
        self.track.position_in = position_in;
        self.track.velocity_in_s = if self.is_kalman() {
            self.kf.velocity_in_s()
        } else {
            0.0
        };
        self.track.integ.reset_to(0.0, position_in);
        self.new_interval(0.0, true);
        self.rest.settle(0.0);
        self.events.push(Event::Reset { id });
    }

    /// [`EngineCommand::SetMethod`]: the formula's integrator only.
    pub(super) fn set_method(&mut self, m: Method) {
        self.cfg.method = m;
        self.track.restart(m, 1.0 / self.cfg.rate_hz);
    }

    /// [`EngineCommand::SetBiasTime`].
    pub(super) fn set_bias_time(&mut self, b: BiasTime) {
        self.cfg.bias_time = b;
    }

    /// [`EngineCommand::ConvertersRecalibrated`].
    pub(super) fn converters_recalibrated(&mut self) {
        let s = self.cfg.kalman.das_recalibration_ug * 1e-6 * G_IN_S2 * self.comp.scale_factor;
        self.kf.add_bias_variance(s * s);
    }

    /// [`EngineCommand::SetCompensation`].
    pub(super) fn set_compensation(&mut self, c: Compensation) {
        if self.is_kalman() {
            // The filter keeps the total bias it believes in; the new
            // compensation is only where it is measured from (evaluated at the
            // start of the next interval, τ = 0).
            let k = c.scale_factor * G_IN_S2;
            self.kf.rebase_bias(
                k * (c.bias_g - self.interval.last_bias_g),
                k * (c.bias_rate_g_per_s - self.comp.bias_rate_g_per_s),
            );
            self.kf
                .rebase_scale_factor(self.comp.scale_factor, c.scale_factor);
        } else {
            // The formulas' new scale factor: the residual is re-expressed
            // against it (after a fix taken with the formulas' gain its
            // estimate returns to 0; the covariance keeps what the fix left).
            self.kf
                .rebase_scale_factor(self.comp.scale_factor, c.scale_factor);
        }
        self.comp = c;
        self.interval.last_bias_g = c.bias_g;
        // The window's values were compensated differently.
        self.rest.clear();
        self.zv.clear();
    }
}
