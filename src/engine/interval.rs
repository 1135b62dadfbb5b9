//! The interval since the last reset: its instant, the samples integrated since, the
//! velocity it started from, and the bias in use at its end.
//!
//! Invariant: `t_reset_s` is valid once the interval is open (the first sample
//! integrated after the reset opens it); `T` is from then to the last integrated sample,
//! `V` the velocity accrued since the reset; every reset after the start goes through
//! [`Engine::new_interval`].
//!
//! # The interval since the last reset
//!
//! A *reset* is a moment when the state is known: the start, a completed ZUPT,
//! [`super::EngineCommand::Reset`] and [`super::EngineCommand::SetPosition`]. The compensation models
//! of [`crate::compensation`] work on the interval since then: `T` = time since the
//! reset, `V` = velocity error accrued since it. A reset happens between two samples;
//! the engine takes its instant as half a sample period before the first sample
//! integrated after it, which is where the trapezoid started from a zero history puts
//! the origin of a constant input (`v_k = a·(k + ½)·dt`, `p_k = a/2·((k + ½)·dt)² +
//! a·dt²/8`; AM3 matches from its second sample). SetPosition keeps the velocity
//! estimate and `V` is then counted from it, so a drift velocity carried through a
//! SetPosition at rest is not the next ZUPT's to correct: when the table is known to be
//! at rest, Reset says so.

use super::Engine;
use super::config::BiasTime;

#[derive(Debug, Clone, Copy)]
pub(super) struct Interval {
    /// The interval's instant (valid once `reset_pending` is false).
    t_reset_s: f64,
    reset_pending: bool,
    /// Samples integrated since the reset (a gap's held samples included).
    pub(super) samples_since_reset: u64,
    /// The velocity the interval started from.
    velocity_at_reset_in_s: f64,
    last_integrated_t_s: f64,
    /// The bias the last integrated sample was compensated with (B0 + B1·τ there): the
    /// bias in use at the end of the interval.
    pub(super) last_bias_g: f64,
}

impl Interval {
    /// The first interval, from the start, under a compensation of bias `bias_g`.
    pub(super) fn new(bias_g: f64) -> Self {
        Self {
            t_reset_s: 0.0,
            reset_pending: true,
            samples_since_reset: 0,
            velocity_at_reset_in_s: 0.0,
            last_integrated_t_s: 0.0,
            last_bias_g: bias_g,
        }
    }

    /// A reset: a new interval from `velocity_in_s`, its instant set by the next
    /// integrated sample.
    fn restart(&mut self, velocity_in_s: f64) {
        self.reset_pending = true;
        self.samples_since_reset = 0;
        self.velocity_at_reset_in_s = velocity_in_s;
    }

    /// Opens a pending interval at the sample at `t` after `gap` lost samples: half a
    /// sample period before the first sample integrated after the reset. (Held
    /// samples of a gap are integrated after the reset too.)
    pub(super) fn open(&mut self, t: f64, gap: u64, dt: f64) {
        if self.reset_pending {
            self.t_reset_s = t - (gap as f64 + 0.5) * dt;
            self.reset_pending = false;
            self.samples_since_reset = 0;
        }
    }

    /// τ of the bias rate term at the sample at `t` (the listing's time base counts
    /// the gap's samples).
    pub(super) fn tau_s(&self, bias_time: BiasTime, t: f64, gap: u64, dt: f64) -> f64 {
        match bias_time {
            BiasTime::SinceReset => t - self.t_reset_s,
            BiasTime::Listing1989 => dt * ((self.samples_since_reset + gap) / 2) as f64,
        }
    }

    /// The sample at `t` was integrated, compensated with `bias_g`.
    pub(super) fn integrated(&mut self, t: f64, bias_g: f64) {
        self.samples_since_reset += 1;
        self.last_integrated_t_s = t;
        self.last_bias_g = bias_g;
    }

    /// `V`: the velocity accrued since the reset.
    pub(super) fn velocity_error_in_s(&self, velocity_in_s: f64) -> f64 {
        velocity_in_s - self.velocity_at_reset_in_s
    }

    /// `T`: from the reset to the last integrated sample (0 before one).
    pub(super) fn elapsed_s(&self) -> f64 {
        if self.reset_pending || self.samples_since_reset == 0 {
            0.0
        } else {
            self.last_integrated_t_s - self.t_reset_s
        }
    }
}

impl Engine {
    /// A new interval from here on; no longer degraded when `position_fixed` (a
    /// Reset, SetPosition or PositionFix — not a ZUPT, which says nothing of where
    /// the table is).
    pub(super) fn new_interval(&mut self, velocity_in_s: f64, position_fixed: bool) {
        self.interval.restart(velocity_in_s);
        if position_fixed {
            self.gaps.position_fixed();
        }
        if self.is_kalman() {
            // τ restarts: the ramp accrued so far becomes the constant part, so the
            // compensation in front of the filter stays continuous.
            self.comp.bias_g = self.interval.last_bias_g;
        }
        let bias_g = self.interval.last_bias_g;
        if let Some(z) = self.zupt.run.as_mut() {
            // A ZUPT under way now corrects nothing from before the reset.
            z.interval_restarted(bias_g);
        }
    }
}
