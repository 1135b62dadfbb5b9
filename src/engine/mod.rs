//! The position engine, run per sample on the sampling thread: scale-factor and bias
//! (B0 + B1·τ) compensation, the selected integrator applied twice, ZUPTs, resets and
//! set-position, honest handling of lost samples, and a rest detector on the signal.
//!
//! Architecture invariant: pure and allocation-free per sample (fixed-size arrays only:
//! no allocation, lock, log or blocking call in [`Engine::step`] or [`Engine::apply`]);
//! commands arrive as values and results leave in the returned [`Estimate`].
//! The one exception is offline: with [`Engine::record_filter`] on, the filter's
//! steps are pushed to a log for the smoother (the sampler never turns it on).
//!
//! # Parts
//!
//! Each part holds its own state and states its invariant (and its derivations) in
//! its module doc; [`Engine`] composes them and [`Engine::step`] runs them in order.
//!
//! - `config`: [`EngineConfig`], [`Compensation`], [`BiasTime`] (*Bias time base*),
//!   the rest thresholds' defaults.
//! - `estimator`: [`Estimator`] — Formula or Kalman, and what σ means under each
//!   (*Estimators and uncertainty*).
//! - `timebase`: the sequence and sample time across DAS restarts; gaps found.
//! - `interval`: the interval since the last reset (*The interval since the last
//!   reset*: `T`, `V`, τ).
//! - `track`: the reported position and velocity, the formula's integrator.
//! - `zupt`: a commanded ZUPT (*ZUPT*: the models' derivations and measurements).
//! - `gaps`: lost samples bridged or degrading (*Lost samples*).
//! - `rest`: the rest window and latch (*Rest detector*).
//! - `zv`: the zero-velocity detector and auto-ZUPT (*Zero-velocity detector*).
//! - `command`: [`EngineCommand`] and one handler per command.
//! - `events`: [`Event`], the answers, and their fixed queue.
//! - `output`: [`Estimate`], [`MotionState`] and the one classification of a sample.
//!
//! A sample ([`Engine::step`]): placed on the time base; then either one sample of the
//! ZUPT under way, or integrated — compensated (B0 + B1·τ on the interval), the gap
//! before it bridged or degrading, the filter predicted (and under Formula the
//! integrator stepped), the detector, the rest latch and auto-ZUPT updated; the
//! filter's sample closed; the estimate read off.

mod command;
mod config;
mod estimator;
mod events;
mod gaps;
mod interval;
mod output;
mod rest;
mod timebase;
mod track;
mod zupt;
mod zv;

#[cfg(test)]
mod tests;

pub use self::command::EngineCommand;
pub use self::config::{
    ACCEL_NOISE_40HZ_IN_S2, BiasTime, Compensation, EngineConfig, REST_MARGIN_SIGMA,
    REST_WINDOW_DEFAULT_S, REST_WINDOW_MAX_SAMPLES, reported_accel_noise_in_s2,
};
pub use self::estimator::Estimator;
pub use self::events::Event;
pub use self::output::{Estimate, MotionState};
pub use self::zv::{ZV_ALPHA_DEFAULT, ZV_FIX_LINE_HZ, ZV_FIX_LINE_PEAK_UG};
pub use crate::compensation::ZuptModel;
pub use crate::estimate::kalman::KalmanParams;

use self::events::EventQueue;
use self::gaps::Gaps;
use self::interval::Interval;
use self::output::Stepped;
use self::rest::RestLatch;
use self::timebase::{Placed, TimeBase};
use self::track::Track;
use self::zupt::Zupt;
use self::zv::ZeroVelocity;
use crate::das::Sample;
use crate::estimate::kalman::Kalman;
use crate::estimate::log::{FilterOp, LoggedKalman};
use crate::units::G_IN_S2;

pub struct Engine {
    cfg: EngineConfig,
    /// The compensation in use.
    comp: Compensation,
    track: Track,
    interval: Interval,
    zupt: Zupt,
    events: EventQueue,
    time: TimeBase,
    gaps: Gaps,
    rest: RestLatch,
    kf: LoggedKalman,
    zv: ZeroVelocity,
}

impl Engine {
    pub fn new(cfg: EngineConfig) -> Self {
        Self {
            track: Track::new(cfg.method, 1.0 / cfg.rate_hz),
            comp: cfg.compensation,
            interval: Interval::new(cfg.compensation.bias_g),
            zupt: Zupt::default(),
            events: EventQueue::new(),
            time: TimeBase::default(),
            gaps: Gaps::new(),
            rest: RestLatch::new(cfg.rest_window()),
            kf: LoggedKalman::new(Kalman::new(cfg.kalman, 1.0 / cfg.rate_hz)),
            zv: ZeroVelocity::new(&cfg),
            cfg,
        }
    }

    /// Whether the zero-velocity detector runs.
    pub fn zv_enabled(&self) -> bool {
        self.zv.enabled()
    }

    pub fn config(&self) -> &EngineConfig {
        &self.cfg
    }

    pub fn compensation(&self) -> Compensation {
        self.comp
    }

    /// The Kalman filter (the estimate under Kalman, the covariance under both).
    pub fn kalman(&self) -> &Kalman {
        self.kf.filter()
    }

    /// Starts (`true`) or stops the log of the filter's steps, for an offline
    /// smoother ([`crate::estimate::smoother::smooth_log`]): every call on the filter
    /// and the end of every sample, from the filter as it is now. Off by default and
    /// never on the sampling thread — with it on, `step` and `apply` allocate.
    pub fn record_filter(&mut self, on: bool) {
        self.kf.record(on);
    }

    /// The filter's log since recording started or the last take (empty when not
    /// recording); recording goes on from here.
    pub fn take_filter_log(&mut self) -> Vec<FilterOp> {
        self.kf.take_log()
    }

    /// The sampling thread's log ([`LoggedKalman::swap_log`]): logs from here on
    /// into `fresh` (made and touched off the thread, never grown: full, it takes no
    /// more steps), or stops (`None`); returns the log so far. Allocates and frees
    /// nothing.
    pub fn swap_filter_log(
        &mut self,
        fresh: Option<crate::estimate::log::FilterLogBuffer>,
    ) -> Option<Vec<FilterOp>> {
        self.kf.swap_log(fresh)
    }

    fn is_kalman(&self) -> bool {
        self.cfg.estimator == Estimator::Kalman
    }

    /// Position and velocity from the filter (Kalman only).
    fn take_filter_state(&mut self) {
        self.track.take_filter(&self.kf);
    }

    /// A new sampling rate: the integrator restarts from the current state.
    pub fn set_rate(&mut self, rate_hz: f64) {
        self.cfg.rate_hz = rate_hz;
        self.track.restart(self.cfg.method, 1.0 / rate_hz);
        self.rest.resize(self.cfg.rest_window());
        self.kf.set_dt(1.0 / rate_hz);
        self.time.rebase();
    }

    /// The sampling loop stopped and starts again (a rate change, an ADC
    /// calibration): the DAS may count its samples and time from 0 again, but its
    /// sample clock stood still meanwhile, so nothing was lost — the next sample
    /// follows the last by one period (sequence + 1, time + one period), as after
    /// [`Engine::set_rate`]. A restarted DAS that goes on counting gets zero offsets.
    pub fn sample_clock_restarted(&mut self) {
        self.time.rebase();
    }

    /// Applies a command between two samples (one handler per command, in `command`
    /// and, for a ZUPT, `zupt`).
    pub fn apply(&mut self, c: EngineCommand) {
        match c {
            EngineCommand::Zupt { id, samples } => self.start_zupt(id, samples),
            EngineCommand::SetPosition { id, position_in } => self.set_position(id, position_in),
            EngineCommand::PositionFix {
                id,
                position_in,
                sigma_in,
                scale_gain,
            } => self.position_fix(id, position_in, sigma_in, scale_gain),
            EngineCommand::Reset { id, position_in } => self.reset(id, position_in),
            EngineCommand::SetMethod(m) => self.set_method(m),
            EngineCommand::SetBiasTime(b) => self.set_bias_time(b),
            EngineCommand::ConvertersRecalibrated => self.converters_recalibrated(),
            EngineCommand::SampleClockPaused { elapsed_s } => self.kf.pause(elapsed_s),
            EngineCommand::TableMoving(moving) => self.zv.table_moving = Some(moving),
            EngineCommand::SetCompensation(c) => self.set_compensation(c),
        }
    }

    /// One sample: placed on the time base, then one sample of the ZUPT under way or
    /// integrated, the filter's sample closed, the estimate read off.
    #[inline]
    pub fn step(&mut self, s: &Sample, wall_time_unix_ns: i64) -> Estimate {
        let dt = 1.0 / self.cfg.rate_hz;
        let Placed { t_s: t, index, gap } = self.time.place(s, dt);
        let mut event = self.events.pop();
        let out = match self.zupt.run {
            Some(z) => self.zupt_sample(z, s, t, gap, &mut event),
            None => self.integrate(s, t, gap, dt),
        };
        self.kf.end_sample(index, out.state == MotionState::AtRest);
        Estimate {
            sequence: index,
            sample_time_s: t,
            wall_time_unix_ns,
            position_in: self.track.position_in,
            velocity_in_s: self.track.velocity_in_s,
            accel_in_s2: out.accel_in_s2,
            compensation: self.comp,
            time_since_zupt_s: t - self.zupt.last_end_s,
            state: out.state,
            encoder_in: f64::NAN,
            saturated: s.saturated,
            event,
            gap_samples: gap,
            bridged_samples: out.bridged_samples,
            degraded_since_s: self.gaps.degraded_since_s(),
            position_sigma_in: self.kf.position_sigma_in(),
            signal_quiet: self.rest.signal_quiet,
            position_scale_cov_in: self.kf.position_scale_cov_in(),
            zv_at_rest: out.zv_at_rest,
            raw: *s,
        }
    }

    /// A sample outside a ZUPT, at `t` after `gap` lost ones: compensated, the gap
    /// bridged towards it, integrated, then the detector, the rest latch and
    /// auto-ZUPT.
    fn integrate(&mut self, s: &Sample, t: f64, gap: u64, dt: f64) -> Stepped {
        self.interval.open(t, gap, dt);
        // This sample's compensated acceleration first: a gap while moving is
        // bridged towards it. (The listing's time base counts the gap's samples.)
        let tau_s = self.interval.tau_s(self.cfg.bias_time, t, gap, dt);
        let bias_g = self.comp.bias_g + self.comp.bias_rate_g_per_s * tau_s;
        let accel_in_s2 = self.comp.scale_factor * (s.accel_g - bias_g) * G_IN_S2;
        let bridged_samples = if gap > 0 {
            self.bridge_gap(gap, t, dt, accel_in_s2)
        } else {
            0
        };
        self.gaps.last_accel_in_s2 = accel_in_s2;
        self.kf.predict(accel_in_s2);
        if self.is_kalman() {
            self.take_filter_state();
        } else {
            self.track.integrate(accel_in_s2);
        }
        self.interval.integrated(t, bias_g);
        let zv_at_rest = self.zv.detect(accel_in_s2);
        let velocity_in_s = self.track.velocity_in_s;
        self.rest.update(
            accel_in_s2,
            velocity_in_s,
            &self.cfg,
            self.comp.scale_factor,
        );
        self.auto_zupt(zv_at_rest, s.saturated, dt);
        Stepped {
            accel_in_s2,
            zv_at_rest,
            bridged_samples,
            state: MotionState::of_sample(s.saturated, self.gaps.degraded(), self.rest.at_rest),
        }
    }
}
