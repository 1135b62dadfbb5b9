//! Any [`Das`] — a [`ReplayDas`](crate::das::replay::ReplayDas) over a recording, a
//! simulated DAS, hardware — through the position [`Engine`].
//!
//! [`step_with`] is the one DAS → engine step, the same for every loop that reads a
//! DAS: read a sample, let the caller act between the read and the engine (the
//! sampler times the read and latches the DAS's counter; the virtual clock's loop
//! notes the runtime's time) and take the sample's wall stamp from it, step the
//! engine. The sampler's loops and the pipeline's virtual task take it through
//! `sampler::step` (which publishes the estimate, with the lost-sample accounting and
//! the pacing around it); the virtual lab and [`run`] through [`step`]. [`run`]
//! repeats it until the DAS ends and counts what it saw, so a recording replayed
//! here gives the estimates the live pipeline gave.
//!
//! Invariant: pure apart from the DAS's own reads — no clock (the wall time is
//! passed in; offline it is 0), no output, no allocation; [`step_with`] neither
//! locks nor logs, so it runs on the sampling thread.

use crate::das::{Das, DasError, Sample};
use crate::engine::{Engine, Estimate, Estimator, MotionState};
use crate::estimate::smoother::{Extra, SmoothError, Smoothed, rest_fixes, smooth_log};

/// The one DAS → engine step: reads a sample, calls `between` with the DAS and it
/// (an error there ends the step before the engine sees the sample), and steps the
/// engine with the wall time `between` returns (Unix ns).
#[inline]
pub fn step_with<D: Das + ?Sized>(
    das: &mut D,
    engine: &mut Engine,
    between: impl FnOnce(&mut D, &Sample) -> Result<i64, DasError>,
) -> Result<(Sample, Estimate), DasError> {
    let s = das.read()?;
    let wall_time_unix_ns = between(das, &s)?;
    let e = engine.step(&s, wall_time_unix_ns);
    Ok((s, e))
}

/// [`step_with`] with nothing between the read and the engine: DAS → engine.
#[inline]
pub fn step<D: Das + ?Sized>(
    das: &mut D,
    engine: &mut Engine,
    wall_time_unix_ns: i64,
) -> Result<(Sample, Estimate), DasError> {
    step_with(das, engine, |_, _| Ok(wall_time_unix_ns))
}

/// What a run through the engine saw.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Summary {
    /// Samples processed.
    pub samples: u64,
    /// Index jumps (each a run of lost samples).
    pub gaps: u64,
    /// Samples missing in those jumps.
    pub lost_samples: u64,
    /// The last estimate (None when no sample was processed).
    pub last: Option<Estimate>,
}

/// How a run ended: its summary and the DAS's error that ended it. For a recording
/// read to its end line the error's kind is
/// [`EndOfRecording`](crate::das::DasErrorKind::EndOfRecording); anything else (a corrupt
/// or truncated file) comes after every good sample before it was processed.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    pub summary: Summary,
    pub end: DasError,
}

/// Steps `das` through `engine` until the DAS returns an error; `each` sees every
/// sample with its estimate, in order.
pub fn run<D: Das + ?Sized>(
    das: &mut D,
    engine: &mut Engine,
    mut each: impl FnMut(&Sample, &Estimate),
) -> Run {
    let mut sum = Summary::default();
    let mut next_index: Option<u64> = None;
    loop {
        match step(das, engine, 0) {
            Ok((s, e)) => {
                if let Some(n) = next_index {
                    if s.index > n {
                        sum.gaps += 1;
                        sum.lost_samples += s.index - n;
                    }
                }
                next_index = Some(s.index + 1);
                sum.samples += 1;
                sum.last = Some(e);
                each(&s, &e);
            }
            Err(end) => return Run { summary: sum, end },
        }
    }
}

/// [`run`] under the Kalman filter with its log on, then smoothed (RTS): zero
/// velocity over the first `known_rest` samples (a recording's rest before its move)
/// and wherever the engine's rest detector read `AtRest`, those stretches shrunk by
/// the detector's window at both ends and one fix per period of the 27 Hz line
/// ([`rest_fixes`]). Offline (allocates per sample). The engine must be under Kalman.
pub fn run_smoothed<D: Das + ?Sized>(
    das: &mut D,
    engine: &mut Engine,
    known_rest: u64,
) -> Result<(Run, Smoothed), SmoothError> {
    if engine.config().estimator != Estimator::Kalman {
        return Err(SmoothError::NotKalman);
    }
    engine.record_filter(true);
    let mut at_rest = Vec::new();
    let r = run(das, engine, |_, e| {
        at_rest.push(at_rest.len() < known_rest as usize || e.state == MotionState::AtRest);
    });
    let log = engine.take_filter_log();
    engine.record_filter(false);
    let cfg = engine.config();
    let extra = Extra {
        zero_velocity: rest_fixes(&at_rest, cfg.rest_window(), cfg.rate_hz),
        position_fixes: Vec::new(),
    };
    let s = smooth_log(&log, &extra)?;
    Ok((r, s))
}

/// The mean acceleration of the next `n` samples, read straight from the DAS (the
/// listing's ZUPT: the average at rest is the bias). Fewer than `n` is an error.
pub fn mean_accel_g<D: Das + ?Sized>(das: &mut D, n: u64) -> Result<f64, DasError> {
    let mut sum = 0.0;
    for _ in 0..n {
        sum += das.read()?.accel_g;
    }
    Ok(sum / n as f64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::das::{DasErrorKind, DasInfo};
    use crate::engine::EngineConfig;
    use crate::units::G_IN_S2;

    /// A scripted DAS: the given (index, accel_g) pairs at `rate`, then the end.
    struct Script {
        rate: f64,
        samples: std::vec::IntoIter<(u64, f64)>,
    }

    impl Das for Script {
        fn configure(&mut self, _: f64) -> Result<f64, DasError> {
            Ok(self.rate)
        }
        fn start(&mut self) -> Result<(), DasError> {
            Ok(())
        }
        fn read(&mut self) -> Result<Sample, DasError> {
            let (index, accel_g) = self
                .samples
                .next()
                .ok_or_else(|| DasError::new(DasErrorKind::EndOfRecording, "end"))?;
            Ok(Sample {
                index,
                time_s: (index + 1) as f64 / self.rate,
                volts: accel_g * 5.0,
                accel_g,
                saturated: false,
            })
        }
        fn stop(&mut self) -> Result<(), DasError> {
            Ok(())
        }
        fn info(&self) -> DasInfo {
            DasInfo {
                profile: "script".into(),
                rate_hz: self.rate,
                requested_rate_hz: self.rate,
                range_g: 1.0,
                filter_hz: 0.0,
                gain_v_per_a: 0.0,
                seed: None,
            }
        }
    }

    #[test]
    fn a_constant_acceleration_runs_to_the_trapezoids_closed_form() {
        // a = 0.01 G for n = 100 samples at 100 Hz. Trapezoid twice from zero history:
        // v_k = a·T·(k + ½), p_k = p_{k−1} + a·T²·k with p_0 = a·T²/4, so
        // p_{n−1} = (a/2)·T²·((n−1)² + (n−1) + ½) = (a/2)·T²·(n² − n + ½).
        let (rate, n) = (100.0, 100u64);
        let mut das = Script {
            rate,
            samples: (0..n).map(|k| (k, 0.01)).collect::<Vec<_>>().into_iter(),
        };
        let mut engine = Engine::new(EngineConfig {
            rate_hz: rate,
            ..EngineConfig::default()
        });
        let mut seen = 0;
        let r = run(&mut das, &mut engine, |_, _| seen += 1);
        let a = 0.01 * G_IN_S2;
        let t = 1.0 / rate;
        let nf = n as f64;
        let want_p = a / 2.0 * t * t * (nf * nf - nf + 0.5);
        let want_v = a * t * (nf - 0.5);
        let last = r.summary.last.unwrap();
        assert_eq!((r.summary.samples, seen, r.summary.gaps), (n, n, 0));
        assert_eq!(r.end.kind, DasErrorKind::EndOfRecording);
        assert!(
            (last.position_in - want_p).abs() < 1e-12,
            "{}",
            last.position_in
        );
        assert!((last.velocity_in_s - want_v).abs() < 1e-12);
    }

    #[test]
    fn the_step_acts_between_the_read_and_the_engine() {
        // `between` sees the sample just read (and the DAS after it), and its wall
        // stamp is the estimate's; an error there ends the step before the engine:
        // sample 1 is read but never integrated, so the engine's next sample (2) comes
        // after a gap of one.
        let mut das = Script {
            rate: 100.0,
            samples: vec![(0, 0.0), (1, 0.0), (2, 0.0)].into_iter(),
        };
        let mut engine = Engine::new(EngineConfig::default());
        let (s, e) = step_with(&mut das, &mut engine, |_, s| Ok(1_000 + s.index as i64)).unwrap();
        assert_eq!((s.index, e.sequence, e.wall_time_unix_ns), (0, 0, 1_000));
        let refused = step_with(&mut das, &mut engine, |_, _| {
            Err(DasError::new(DasErrorKind::Timeout, "latch"))
        });
        assert_eq!(refused.unwrap_err().kind, DasErrorKind::Timeout);
        let (s, e) = step(&mut das, &mut engine, 7).unwrap();
        assert_eq!((s.index, e.sequence, e.wall_time_unix_ns), (2, 2, 7));
        assert_eq!(e.gap_samples, 1);
    }

    #[test]
    fn index_jumps_are_counted_as_gaps_with_their_lost_samples() {
        // Indices 0, 1, 2, 5, 6, 9: two gaps, 2 + 2 lost.
        let mut das = Script {
            rate: 100.0,
            samples: [0, 1, 2, 5, 6, 9]
                .into_iter()
                .map(|k| (k, 0.0))
                .collect::<Vec<_>>()
                .into_iter(),
        };
        let mut engine = Engine::new(EngineConfig::default());
        let r = run(&mut das, &mut engine, |_, _| {});
        assert_eq!(
            (r.summary.samples, r.summary.gaps, r.summary.lost_samples),
            (6, 2, 4)
        );
        assert_eq!(r.summary.last.unwrap().sequence, 9);
    }

    #[test]
    fn the_mean_at_rest_is_the_average_of_the_first_samples() {
        // (0.001 + 0.002 + 0.003) / 3 = 0.002; fewer samples than asked is an error.
        let mut das = Script {
            rate: 100.0,
            samples: vec![(0, 0.001), (1, 0.002), (2, 0.003), (3, 1.0)].into_iter(),
        };
        assert!((mean_accel_g(&mut das, 3).unwrap() - 0.002).abs() < 1e-15);
        assert!(mean_accel_g(&mut das, 2).is_err());
    }
}
