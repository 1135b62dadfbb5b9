//! The position engine, run per sample on the sampling thread: scale-factor and bias
//! (B0 + B1·t) compensation, the selected integrator applied twice, ZUPTs with the
//! listing's free-run correction, set/reset position, and a rest detector.
//!
//! Architecture invariant: pure and allocation-free per sample; commands arrive as
//! values and results leave in the returned [`Estimate`].
//!
//! ZUPT (the listing's free-run display, with the time base taken from the sample
//! clock): average the raw acceleration over N samples at rest → new bias b₁; model
//! the bias as having ramped from the old value b₀ to b₁ across the T seconds since the
//! last ZUPT, whose uncompensated part integrates twice to SF·(b₁ − b₀)·T²/6 of
//! position; subtract that, zero the velocity, and carry on with B0 = b₁.

use crate::das::Sample;
use crate::dsp::{DoubleIntegrator, Method};
use crate::table::units::G_IN_S2;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MotionState {
    #[default]
    AtRest,
    Moving,
    ZuptInProgress,
    Fault,
}

/// The compensation in use.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Compensation {
    /// Multiplies the DAS's acceleration (dimensionless; 1 = nominal).
    pub scale_factor: f64,
    pub bias_g: f64,
    pub bias_rate_g_per_s: f64,
}

impl Default for Compensation {
    fn default() -> Self {
        Self {
            scale_factor: 1.0,
            bias_g: 0.0,
            bias_rate_g_per_s: 0.0,
        }
    }
}

/// Commands from the rest of the daemon, applied between samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EngineCommand {
    Zupt { id: u64, samples: u32 },
    SetPosition { id: u64, position_in: f64 },
    SetMethod(Method),
    SetCompensation(Compensation),
    /// Velocity 0, position `position_in`, integrator histories restarted from zero
    /// (the listing's integrate_and_move at each window); the time base restarts.
    Reset { id: u64, position_in: f64 },
}

/// Something that happened on this sample, for whoever asked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    ZuptDone {
        id: u64,
        bias_g: f64,
        correction_in: f64,
        samples: u32,
    },
    PositionSet {
        id: u64,
    },
    Reset {
        id: u64,
    },
}

/// One processed sample.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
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
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EngineConfig {
    pub method: Method,
    pub rate_hz: f64,
    pub compensation: Compensation,
    pub zupt_samples: u32,
    /// Rest detector thresholds.
    pub rest_velocity_in_s: f64,
    pub rest_accel_in_s2: f64,
}

impl Default for EngineConfig {
    fn default() -> Self {
        Self {
            method: Method::Trapezoidal,
            rate_hz: 300.0,
            compensation: Compensation::default(),
            zupt_samples: 200,
            rest_velocity_in_s: 0.05,
            rest_accel_in_s2: 2.0,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct ZuptRun {
    id: u64,
    target: u32,
    count: u32,
    sum_g: f64,
}

pub struct Engine {
    cfg: EngineConfig,
    integ: DoubleIntegrator,
    comp: Compensation,
    position_in: f64,
    velocity_in_s: f64,
    last_zupt_s: f64,
    zupt: Option<ZuptRun>,
    pending_event: Option<Event>,
    next_index: Option<u64>,
    last_accel_in_s2: f64,
    last_time_s: f64,
}

impl Engine {
    pub fn new(cfg: EngineConfig) -> Self {
        Self {
            integ: DoubleIntegrator::new(cfg.method, 1.0 / cfg.rate_hz),
            comp: cfg.compensation,
            cfg,
            position_in: 0.0,
            velocity_in_s: 0.0,
            last_zupt_s: 0.0,
            zupt: None,
            pending_event: None,
            next_index: None,
            last_accel_in_s2: 0.0,
            last_time_s: 0.0,
        }
    }

    pub fn config(&self) -> &EngineConfig {
        &self.cfg
    }

    pub fn compensation(&self) -> Compensation {
        self.comp
    }

    /// A new sampling rate: the integrator restarts from the current state.
    pub fn set_rate(&mut self, rate_hz: f64) {
        self.cfg.rate_hz = rate_hz;
        self.integ = DoubleIntegrator::new(self.cfg.method, 1.0 / rate_hz);
        self.integ.reset_to(self.velocity_in_s, self.position_in);
    }

    pub fn apply(&mut self, c: EngineCommand) {
        match c {
            EngineCommand::Zupt { id, samples } => {
                let target = if samples == 0 {
                    self.cfg.zupt_samples
                } else {
                    samples
                }
                .max(1);
                self.zupt = Some(ZuptRun {
                    id,
                    target,
                    count: 0,
                    sum_g: 0.0,
                });
            }
            EngineCommand::SetPosition { id, position_in } => {
                self.position_in = position_in;
                self.integ.reset_to(self.velocity_in_s, position_in);
                self.pending_event = Some(Event::PositionSet { id });
            }
            EngineCommand::SetMethod(m) => {
                self.cfg.method = m;
                self.integ = DoubleIntegrator::new(m, 1.0 / self.cfg.rate_hz);
                self.integ.reset_to(self.velocity_in_s, self.position_in);
            }
            EngineCommand::SetCompensation(c) => self.comp = c,
            EngineCommand::Reset { id, position_in } => {
                self.position_in = position_in;
                self.velocity_in_s = 0.0;
                self.integ = DoubleIntegrator::new(self.cfg.method, 1.0 / self.cfg.rate_hz);
                self.integ.reset_to(0.0, position_in);
                self.last_zupt_s = self.last_time_s;
                self.next_index = None;
                self.pending_event = Some(Event::Reset { id });
            }
        }
    }

    /// The bias now.
    fn bias_g(&self, t_s: f64) -> f64 {
        self.comp.bias_g + self.comp.bias_rate_g_per_s * (t_s - self.last_zupt_s)
    }

    #[inline]
    pub fn step(&mut self, s: &Sample, wall_time_unix_ns: i64) -> Estimate {
        let t = s.time_s;
        let mut event = self.pending_event.take();
        let mut accel_in_s2 = 0.0;
        let state;
        if let Some(mut z) = self.zupt {
            // At rest by assertion: hold position, zero velocity, average the raw input.
            z.count += 1;
            z.sum_g += s.accel_g;
            self.velocity_in_s = 0.0;
            if z.count >= z.target {
                let b1 = z.sum_g / z.count as f64;
                let big_t = t - self.last_zupt_s;
                let b0 = self.bias_g(t);
                let correction_in =
                    self.comp.scale_factor * (b1 - b0) * G_IN_S2 * big_t * big_t / 6.0;
                self.position_in -= correction_in;
                self.comp.bias_g = b1;
                self.last_zupt_s = t;
                self.integ.reset_to(0.0, self.position_in);
                self.zupt = None;
                event = Some(Event::ZuptDone {
                    id: z.id,
                    bias_g: b1,
                    correction_in,
                    samples: z.count,
                });
                state = MotionState::AtRest;
            } else {
                self.zupt = Some(z);
                state = MotionState::ZuptInProgress;
            }
        } else {
            // Lost samples (an index gap): hold the last acceleration across them so the
            // integration keeps its time base.
            if let Some(n) = self.next_index {
                for _ in n..s.index {
                    self.integ.step(self.last_accel_in_s2);
                }
            }
            accel_in_s2 = self.comp.scale_factor * (s.accel_g - self.bias_g(t)) * G_IN_S2;
            self.last_accel_in_s2 = accel_in_s2;
            let k = self.integ.step(accel_in_s2);
            self.velocity_in_s = k.velocity;
            self.position_in = k.position;
            state = if s.saturated {
                MotionState::Fault
            } else if self.velocity_in_s.abs() < self.cfg.rest_velocity_in_s
                && accel_in_s2.abs() < self.cfg.rest_accel_in_s2
            {
                MotionState::AtRest
            } else {
                MotionState::Moving
            };
        }
        self.next_index = Some(s.index + 1);
        self.last_time_s = t;
        Estimate {
            sequence: s.index,
            sample_time_s: t,
            wall_time_unix_ns,
            position_in: self.position_in,
            velocity_in_s: self.velocity_in_s,
            accel_in_s2,
            compensation: self.comp,
            time_since_zupt_s: t - self.last_zupt_s,
            state,
            encoder_in: f64::NAN,
            saturated: s.saturated,
            event,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(index: u64, rate: f64, accel_g: f64) -> Sample {
        Sample {
            index,
            time_s: (index + 1) as f64 / rate,
            volts: accel_g * 5.0,
            accel_g,
            saturated: false,
        }
    }

    #[test]
    fn constant_bias_integrates_to_half_b_t_squared_and_compensation_removes_it() {
        // 1 mG of uncompensated bias integrates like any constant acceleration a: with the
        // trapezoid from zero history p_k = (a/2)·T²·(k² + k + ½) (derived in the dsp
        // tests for a = 2), here after k = 199 samples.
        let rate = 100.0;
        let mut e = Engine::new(EngineConfig {
            rate_hz: rate,
            ..EngineConfig::default()
        });
        let mut last = Estimate::default();
        for k in 0..200 {
            last = e.step(&sample(k, rate, 0.001), 0);
        }
        let a = 0.001 * G_IN_S2;
        let t = 1.0 / rate;
        let want = a / 2.0 * t * t * (199.0f64 * 199.0 + 199.0 + 0.5);
        assert!(
            (last.position_in - want).abs() < 1e-12,
            "{} vs {want}",
            last.position_in
        );
        let mut e = Engine::new(EngineConfig {
            rate_hz: rate,
            compensation: Compensation {
                bias_g: 0.001,
                ..Compensation::default()
            },
            ..EngineConfig::default()
        });
        for k in 0..200 {
            last = e.step(&sample(k, rate, 0.001), 0);
        }
        assert_eq!(last.position_in, 0.0);
        assert_eq!(last.state, MotionState::AtRest);
    }

    #[test]
    fn zupt_estimates_bias_and_applies_the_ramp_correction() {
        let rate = 100.0;
        let mut e = Engine::new(EngineConfig {
            rate_hz: rate,
            zupt_samples: 50,
            ..EngineConfig::default()
        });
        // 10 s at rest with 2 mG of bias unknown to the engine, then a ZUPT.
        let mut k = 0;
        let mut last = Estimate::default();
        while k < 1000 {
            last = e.step(&sample(k, rate, 0.002), 0);
            k += 1;
        }
        let before = last.position_in;
        e.apply(EngineCommand::Zupt { id: 7, samples: 0 });
        let mut done = None;
        while done.is_none() {
            last = e.step(&sample(k, rate, 0.002), 0);
            if let Some(Event::ZuptDone {
                id,
                bias_g,
                correction_in,
                samples,
            }) = last.event
            {
                done = Some((id, bias_g, correction_in, samples));
            } else {
                assert_eq!(last.state, MotionState::ZuptInProgress);
                assert_eq!(last.velocity_in_s, 0.0);
            }
            k += 1;
        }
        let (id, bias, corr, n) = done.unwrap();
        assert_eq!((id, n), (7, 50));
        assert!((bias - 0.002).abs() < 1e-15);
        // T = time of the 50th ZUPT sample since the start (t = 10.5 s); correction =
        // (0.002 − 0)·386.4·T²/6.
        let big_t = 1050.0 / rate;
        assert!((corr - 0.002 * G_IN_S2 * big_t * big_t / 6.0).abs() < 1e-9);
        assert!((last.position_in - (before - corr)).abs() < 1e-9);
        // Afterwards the bias is compensated: position stays put.
        for _ in 0..100 {
            last = e.step(&sample(k, rate, 0.002), 0);
            k += 1;
        }
        assert!((last.position_in - (before - corr)).abs() < 1e-9);
        assert_eq!(last.time_since_zupt_s, 100.0 / rate);
    }

    #[test]
    fn a_gap_holds_the_acceleration_across_lost_samples() {
        // Constant acceleration with samples 5..9 lost ends where the full run ends.
        let rate = 100.0;
        let mut full = Engine::new(EngineConfig {
            rate_hz: rate,
            ..EngineConfig::default()
        });
        let mut gappy = Engine::new(EngineConfig {
            rate_hz: rate,
            ..EngineConfig::default()
        });
        let (mut a, mut b) = (Estimate::default(), Estimate::default());
        for k in 0..20 {
            a = full.step(&sample(k, rate, 0.01), 0);
            if !(5..10).contains(&k) {
                b = gappy.step(&sample(k, rate, 0.01), 0);
            }
        }
        assert!((a.position_in - b.position_in).abs() < 1e-12);
    }

    #[test]
    fn set_position_and_method_keep_the_state() {
        let mut e = Engine::new(EngineConfig::default());
        e.apply(EngineCommand::SetPosition {
            id: 3,
            position_in: 2.5,
        });
        let s = e.step(&sample(0, 300.0, 0.0), 0);
        assert_eq!(s.position_in, 2.5);
        assert_eq!(s.event, Some(Event::PositionSet { id: 3 }));
        e.apply(EngineCommand::SetMethod(Method::Simpson13));
        let s = e.step(&sample(1, 300.0, 0.0), 0);
        assert_eq!(s.position_in, 2.5);
    }
}
