//! A commanded ZUPT: the table at rest by assertion for a window of samples.
//!
//! Invariant: at most one ZUPT runs ([`Zupt::run`]; a new command replaces it); `V`,
//! `T` and the reference bias are captured once, at its first sample (or zeroed by a
//! reset during the window, which leaves nothing from before it to correct); it ends
//! at its target count with one [`Event::ZuptDone`] and a new interval. Neither
//! estimator learns the scale factor from it, and it does not end a degraded estimate.
//!
//! # ZUPT
//!
//! At the first sample of a ZUPT record the engine takes `V` (the velocity estimate less
//! the velocity it had at the reset: it should be zero) and `T` (from the reset to the
//! last integrated sample); it then holds the position, reports zero velocity and
//! averages the raw acceleration for `n` samples (→ new bias `b₁`, in G). At the end it
//! subtracts the position error the configured [`ZuptModel`] infers from `V`, `T` and
//! the residual `r_T = SF·(b₁ − bias in use at the end of the interval)·G`, zeroes the
//! velocity, sets `bias_g = b₁` (B1 is left as configured), restarts the integrators at
//! (0, position) and starts a new interval. (For a bias drifting during the ZUPT the
//! average is its value at the window's middle, half a window after `T`.)
//!
//! The live engine defaults to [`ZuptModel::ConstantBias`] (`P = V·T/2`): it needs only
//! `V` and `T`, which the integration itself provides, and no averaged bias at all. The
//! ramp model `P = 2VT/3 − r_T·T²/6` multiplies the error of the averaged bias by
//! `T²/6`: 75 µG rms over 200 independent samples would average to 75/√200 = 5.3 µG,
//! i.e. 5.3e-6·386.4·5²/6 = 8.5 mil at T = 5 s (four times that at 10 s). In fact most
//! of the 75 µG is the 27 Hz line (69 µG rms), which averages out over the window's 18
//! periods; the ≈29 µG broadband rest, over ≈2·41 Hz·0.67 s ≈ 55 independent values,
//! leaves ≈3.9 µG, i.e. 6.3 mil. The constant model's own noise term is the white floor
//! (4.32 µG/√Hz one-sided) seen through `∫₀ᵀ(T/2 − s)·n(s) ds`: rms `n₀·G·√(T³/24)` =
//! 3.8 mil at T = 5 s (the ramp model's is `n₀·G·√(T³/18)`, 4.4 mil, before the bias
//! term). Measured on the simulated QA2000 at rest (noise only, 40 Hz filter, 300 Hz,
//! T = 5 s, 200-sample ZUPT, 300 seeds): the averaged bias is off by 3.9 µG rms, and the
//! position after the ZUPT is off by 4.5 mil rms with the constant model, 7.7 mil with
//! the ramp, 13 mil with the listing's, against 9.6 mil uncorrected. A residual that
//! drifts within one interval is better served by the round trip (experiments).
//!
//! [`ZuptModel::Listing1989`] reproduces the listing's free-run correction as this engine
//! had it: `r_T·T²/6` with `T` from the end of the previous ZUPT (or t = 0) to the end of
//! this one. (The listing's own `tot_time = d_cnt·dt·2` counts only integrated samples,
//! so it leaves the ZUPT window out of `T`.)
//!
//! Under Kalman a ZUPT is one zero-velocity fix per sample of its window, and at its
//! end the filter's residual bias and rate are folded into the compensation (see the
//! `estimator` part).

use super::output::{MotionState, Stepped};
use super::{Engine, Event, ZuptModel};
use crate::compensation::{self, ZuptCorrection};
use crate::das::Sample;
use crate::estimate::kalman;
use crate::units::G_IN_S2;

/// The ZUPT under way and the end of the last.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Zupt {
    pub(super) run: Option<ZuptRun>,
    /// End of the last ZUPT (0 before the first): `time_since_zupt_s` and the
    /// Listing1989 model's T.
    pub(super) last_end_s: f64,
}

#[derive(Debug, Clone, Copy)]
pub(super) struct ZuptRun {
    id: u64,
    target: u32,
    count: u32,
    sum_g: f64,
    /// V, T and the bias in use at the end of the interval, taken at the first sample.
    captured: bool,
    velocity_error_in_s: f64,
    elapsed_s: f64,
    reference_bias_g: f64,
    /// Under Kalman: the position before the window's first fix.
    position_before_in: f64,
}

impl ZuptRun {
    /// A new interval began during the window: the ZUPT now corrects nothing from
    /// before it.
    pub(super) fn interval_restarted(&mut self, bias_g: f64) {
        if !self.captured {
            self.captured = true;
            self.reference_bias_g = bias_g;
        }
        self.velocity_error_in_s = 0.0;
        self.elapsed_s = 0.0;
    }
}

impl Engine {
    /// [`super::EngineCommand::Zupt`]: `samples` (0: the configured count, at least 1).
    pub(super) fn start_zupt(&mut self, id: u64, samples: u32) {
        let target = if samples == 0 {
            self.cfg.zupt_samples
        } else {
            samples
        }
        .max(1);
        self.zupt.run = Some(ZuptRun {
            id,
            target,
            count: 0,
            sum_g: 0.0,
            captured: false,
            velocity_error_in_s: 0.0,
            elapsed_s: 0.0,
            reference_bias_g: 0.0,
            position_before_in: 0.0,
        });
    }

    /// One sample of the ZUPT `z` at `t`, after `gap` lost ones; its `ZuptDone` goes
    /// into `event` if the sample carries none yet, else into the queue.
    pub(super) fn zupt_sample(
        &mut self,
        mut z: ZuptRun,
        s: &Sample,
        t: f64,
        gap: u64,
        event: &mut Option<Event>,
    ) -> Stepped {
        // At rest by assertion: hold position, zero velocity, average the raw input.
        // (A gap here only shortens the average.)
        if !z.captured {
            self.capture_zupt(&mut z);
        }
        z.count += 1;
        z.sum_g += s.accel_g;
        // The filter: this sample's acceleration under the bias in use at the end
        // of the interval (held through the window), then v = 0. Gaps inside the
        // window are propagated over.
        let a_m = self.comp.scale_factor * (s.accel_g - self.interval.last_bias_g) * G_IN_S2;
        // The detector's verdict is its own, commanded ZUPT or not.
        let zv_at_rest = self.zv.detect(a_m);
        for _ in 0..gap {
            self.kf.predict(a_m);
        }
        self.kf.predict(a_m);
        // Neither estimator learns the scale factor from a ZUPT: at rest its
        // sensitivity is the true velocity, zero, so all a ZUPT could teach it is
        // the motion a ZUPT taken too early still saw — the modern profile's
        // start-up alignment after homing put it at −0.93 that way (the Kalman's
        // scale factor is learnt from distances: fixes and references; the
        // auto-ZUPT's mean-velocity fixes keep the optimal gain, tiny at rest,
        // as measured for the README's figures).
        self.kf
            .update_zero_velocity_consider_scale(self.gaps.degraded());
        let mut accel_in_s2 = 0.0;
        if self.is_kalman() {
            self.take_filter_state();
            accel_in_s2 = a_m;
        } else {
            self.track.velocity_in_s = 0.0;
        }
        let done = z.count >= z.target;
        if done {
            self.end_zupt(&z, t, event);
        } else {
            self.zupt.run = Some(z);
        }
        Stepped {
            accel_in_s2,
            zv_at_rest,
            bridged_samples: gap,
            state: MotionState::in_zupt(self.gaps.degraded(), done),
        }
    }

    /// The window's last sample, at `t`: the estimator's end of the ZUPT; its
    /// `ZuptDone` is carried by this sample if it carries nothing yet, else queued.
    fn end_zupt(&mut self, z: &ZuptRun, t: f64, event: &mut Option<Event>) {
        let finished = if self.is_kalman() {
            self.finish_zupt_kalman(z, t)
        } else {
            self.finish_zupt(z, t)
        };
        match event {
            None => *event = Some(finished),
            Some(_) => self.events.push(finished),
        }
    }

    /// The first sample of the window: `V`, `T`, the bias in use at the end of the
    /// interval and the position before it.
    fn capture_zupt(&mut self, z: &mut ZuptRun) {
        z.captured = true;
        z.velocity_error_in_s = self.interval.velocity_error_in_s(self.track.velocity_in_s);
        z.elapsed_s = self.interval.elapsed_s();
        z.reference_bias_g = self.interval.last_bias_g;
        z.position_before_in = self.track.position_in;
        if !self.is_kalman() {
            // The formula's bias is this window's average alone.
            let prior = self.cfg.kalman.initial_covariance()[(kalman::B, kalman::B)];
            self.kf.forget(kalman::B, prior);
        }
    }

    /// The end of a ZUPT under Formula: the model's correction, zero velocity, the
    /// window's average as the new bias.
    fn finish_zupt(&mut self, z: &ZuptRun, t: f64) -> Event {
        let b1_g = z.sum_g / z.count as f64;
        let residual_in_s2 = self.comp.scale_factor * (b1_g - z.reference_bias_g) * G_IN_S2;
        let (v, big_t) = match self.cfg.zupt_model {
            ZuptModel::Listing1989 => (z.velocity_error_in_s, t - self.zupt.last_end_s),
            _ => (z.velocity_error_in_s, z.elapsed_s),
        };
        let ZuptCorrection {
            position_correction_in,
            ..
        } = compensation::zupt_correction(self.cfg.zupt_model, v, big_t, residual_in_s2);
        self.track.position_in -= position_correction_in;
        self.track.velocity_in_s = 0.0;
        self.comp.bias_g = b1_g;
        self.interval.last_bias_g = b1_g;
        self.track.integ.reset_to(0.0, self.track.position_in);
        self.zupt.run = None;
        self.new_interval(0.0, false);
        self.zupt.last_end_s = t;
        self.rest.restart(0.0);
        Event::ZuptDone {
            id: z.id,
            bias_g: b1_g,
            correction_in: position_correction_in,
            samples: z.count,
            velocity_error_in_s: v,
            elapsed_s: big_t,
        }
    }

    /// The end of a ZUPT under Kalman: the filter's residual bias and rate are folded
    /// into the compensation; the filter keeps its position and velocity.
    fn finish_zupt_kalman(&mut self, z: &ZuptRun, t: f64) -> Event {
        let k = self.comp.scale_factor * G_IN_S2;
        let (b, c) = self.kf.take_bias();
        self.interval.last_bias_g += b / k;
        self.comp.bias_rate_g_per_s += c / k;
        self.take_filter_state();
        self.zupt.run = None;
        self.new_interval(self.track.velocity_in_s, false);
        self.zupt.last_end_s = t;
        self.rest.restart(self.track.velocity_in_s);
        Event::ZuptDone {
            id: z.id,
            bias_g: self.comp.bias_g,
            correction_in: z.position_before_in - self.track.position_in,
            samples: z.count,
            velocity_error_in_s: z.velocity_error_in_s,
            elapsed_s: z.elapsed_s,
        }
    }
}
