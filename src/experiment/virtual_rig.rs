//! The virtual-time lab as a [`Rig`]: every step of a scheme is samples through the
//! same DAS, engine and table driver as the live lab, on one thread.
//!
//! With smoothing on ([`VirtualRig::set_smoothing`], the engine under Kalman) the
//! engine logs its filter's steps; at each run's measurement instant (and the set-up
//! calibration's) the log since the last one is replayed and smoothed
//! ([`crate::estimate::smoother`]) with zero velocity added over the samples the
//! engine's rest detector read `AtRest`, each such run shrunk by the detector's window
//! at both ends (its trailing window lags the onset of motion), beside the ZUPT
//! windows and fixes already in the log. The replay starts from where the previous
//! one's forward pass ended, not from the engine's filter: the smoother's side has
//! had the rest intervals all along (so, e.g., the calibration's encoder fix teaches
//! it the scale factor once the bias is known from the rest after the move).

use super::record::ZvCounts;
use super::scheme::{OnSample, Rig, RigError, Window};
use crate::engine::{
    BiasTime, Compensation, EngineCommand, Estimate, Estimator, Event, MotionState,
};
use crate::estimate::smoother::{Extra, rest_fixes, smooth_log};
use crate::lab::virtual_lab::{LabError, VirtualLab};
use crate::table::protocol::parse_commands;

pub struct VirtualRig {
    lab: VirtualLab,
    zupt_samples: u32,
    next_id: u64,
    window_samples: u64,
    smoothing: Option<RunPass>,
    zv: ZvCounts,
    /// The lab's (lost, bridged) counts when the run began.
    gaps_at_run: (u64, u64),
    observer: Option<Observer>,
}

/// Sees every sample the rig steps: its DAS read ([`VirtualLab::reads`] counts them),
/// the estimate, and the table's true state then.
pub type Observer = Box<dyn FnMut(u64, &Estimate, &crate::table::sim::TrueState)>;

/// What a smoothed set keeps beside the engine's filter log.
#[derive(Default)]
struct RunPass {
    /// Per sample since the last smoothing: the rest detector read `AtRest`.
    at_rest: Vec<bool>,
    /// Per window started since the run began: the sample it ended at (None before
    /// its first).
    window_ends: Vec<Option<usize>>,
    /// Where the last smoothing's forward pass ended.
    forward: Option<crate::estimate::kalman::Kalman>,
}

fn failed(e: LabError) -> RigError {
    RigError::Failed(e.to_string())
}

impl VirtualRig {
    pub fn new(lab: VirtualLab, zupt_samples: u32) -> Self {
        Self {
            lab,
            zupt_samples: zupt_samples.max(1),
            next_id: 1,
            window_samples: 0,
            smoothing: None,
            zv: ZvCounts::default(),
            gaps_at_run: (0, 0),
            observer: None,
        }
    }

    /// Smooths each run ([`Rig::smoothed_distance`]); needs the engine under Kalman
    /// (the smoother runs the same filter again).
    pub fn set_smoothing(&mut self, on: bool) -> Result<(), RigError> {
        if on && self.lab.engine().config().estimator != Estimator::Kalman {
            return Err(RigError::Failed(
                "the smoother smooths the Kalman filter: the engine's estimator must be kalman"
                    .into(),
            ));
        }
        self.lab.engine_mut().record_filter(on);
        self.smoothing = on.then(RunPass::default);
        Ok(())
    }

    fn seen(&mut self, e: &Estimate) {
        if let Some(r) = self.smoothing.as_mut() {
            r.at_rest.push(e.state == MotionState::AtRest);
        }
    }

    /// Hands every sample stepped from here on to `f` (tests: where in a session a
    /// loss lands, [`VirtualLab::lose`]).
    pub fn observe(&mut self, f: Observer) {
        self.observer = Some(f);
    }

    fn step(&mut self) -> Result<Estimate, RigError> {
        let e = self.lab.step().map_err(failed)?;
        self.seen(&e);
        if let Some(o) = self.observer.as_mut() {
            let t = self.lab.true_state();
            o(self.lab.reads() - 1, &e, &t);
        }
        if self.lab.engine().zv_enabled() {
            // The controller's commanded trajectory is the table's true motion: it
            // moves while its velocity or the acceleration of the interrupt that
            // just ended is not zero.
            let t = self.lab.true_state();
            self.zv
                .record(e.zv_at_rest, t.velocity_in_s != 0.0 || t.accel_in_s2 != 0.0);
        }
        Ok(e)
    }

    pub fn lab(&mut self) -> &mut VirtualLab {
        &mut self.lab
    }

    fn id(&mut self) -> u64 {
        self.next_id += 1;
        self.next_id
    }
}

impl Rig for VirtualRig {
    fn rate_hz(&self) -> f64 {
        self.lab.das_info().rate_hz
    }

    fn zupt_samples(&self) -> u32 {
        self.zupt_samples
    }

    fn command_table(&mut self, text: &str) -> Result<(), RigError> {
        let cmds = parse_commands(text)
            .map_err(|e| RigError::Failed(format!("table command {text:?}: {e}")))?;
        self.lab
            .table()
            .send(&cmds)
            .map_err(|e| RigError::Failed(format!("table: {e}")))
    }

    /// Counted by sequence, as the live rig counts: a lost sample is time passed.
    fn wait_samples(&mut self, n: u64) -> Result<(), RigError> {
        let mut seen = 0;
        while seen < n {
            seen += 1 + self.step()?.gap_samples;
        }
        Ok(())
    }

    fn self_calibrate(&mut self) -> Result<(), RigError> {
        // The sample clock stops from the last sample to the restarted counter (the
        // table's servo clock, which never stops, measures it); the next sample comes
        // one period after the restart, as it would have without the pause.
        let before_s = self.lab.time_total_s();
        let das = self.lab.das_mut();
        das.stop()
            .and_then(|_| das.start())
            .map_err(|e| RigError::Failed(format!("SCAL: {e}")))?;
        let paused_s = self.lab.time_total_s() - before_s;
        self.lab
            .engine_command(EngineCommand::ConvertersRecalibrated);
        self.lab.engine_command(EngineCommand::SampleClockPaused {
            elapsed_s: paused_s,
        });
        Ok(())
    }

    fn read_position_in(&mut self) -> Result<f64, RigError> {
        self.lab
            .table()
            .position_in()
            .map_err(|e| RigError::Failed(format!("table: {e}")))
    }

    fn zupt(&mut self, samples: u32) -> Result<f64, RigError> {
        let id = self.id();
        self.lab.engine_command(EngineCommand::Zupt { id, samples });
        // The window plus slack: a ZUPT that never ends is a defect, not a wait.
        for _ in 0..(samples as u64 + 16) {
            let e = self.step()?;
            if let Some(Event::ZuptDone {
                id: got, bias_g, ..
            }) = e.event
            {
                if got == id {
                    return Ok(bias_g);
                }
            }
        }
        Err(RigError::Failed(format!(
            "the engine did not finish a {samples}-sample ZUPT"
        )))
    }

    fn start_window(&mut self, comp: Compensation, listing_time: bool) -> Result<(), RigError> {
        let id = self.id();
        self.lab
            .engine_command(EngineCommand::SetBiasTime(BiasTime::listing(listing_time)));
        self.lab
            .engine_command(EngineCommand::SetCompensation(comp));
        self.lab.engine_command(EngineCommand::Reset {
            id,
            position_in: 0.0,
        });
        self.window_samples = 0;
        if let Some(r) = self.smoothing.as_mut() {
            r.window_ends.push(None);
        }
        Ok(())
    }

    fn integrate(
        &mut self,
        n: u64,
        commands: Option<&str>,
        on_sample: OnSample<'_>,
    ) -> Result<Window, RigError> {
        if let Some(c) = commands {
            self.command_table(c)?;
        }
        let rate = self.rate_hz();
        let mut last = self.lab.last();
        // Counted by sequence, as the live rig counts: a lost sample is time passed.
        let target = self.window_samples + n;
        while self.window_samples < target {
            last = self.step()?;
            if last.bridged_samples < last.gap_samples {
                // Lost inside the window and not bridged (the estimate degraded).
                return Err(RigError::SamplesLost(last.gap_samples));
            }
            if let Some(r) = self.smoothing.as_mut() {
                if let Some(end) = r.window_ends.last_mut() {
                    *end = Some(r.at_rest.len() - 1);
                }
            }
            self.window_samples += 1 + last.gap_samples;
            on_sample(
                self.window_samples as f64 / rate,
                last.position_in,
                last.encoder_in,
            );
        }
        Ok(Window {
            position_in: last.position_in,
            velocity_in_s: last.velocity_in_s,
            samples: self.window_samples,
            elapsed_s: self.window_samples as f64 / rate,
            position_sigma_in: last.position_sigma_in,
            position_scale_cov_in: last.position_scale_cov_in,
        })
    }

    fn fix_position(&mut self, window_position_in: f64, scale_gain: f64) -> Result<(), RigError> {
        let id = self.id();
        self.lab.engine_command(EngineCommand::PositionFix {
            id,
            position_in: window_position_in,
            sigma_in: super::scheme::ENCODER_SIGMA_IN,
            scale_gain,
        });
        Ok(())
    }

    fn take_zv_counts(&mut self) -> ZvCounts {
        std::mem::take(&mut self.zv)
    }

    fn take_gap_counts(&mut self) -> (u64, u64) {
        let (l, b) = self.lab.gap_counts();
        let (l0, b0) = std::mem::replace(&mut self.gaps_at_run, (l, b));
        (l - l0, b - b0)
    }

    fn begin_run(&mut self) {
        self.gaps_at_run = self.lab.gap_counts();
        if let Some(r) = self.smoothing.as_mut() {
            r.window_ends.clear();
        }
    }

    fn smoothed_distance(&mut self) -> Result<Option<(f64, f64)>, RigError> {
        let rate_hz = self.rate_hz();
        let Some(r) = self.smoothing.as_mut() else {
            return Ok(None);
        };
        let at_rest = std::mem::take(&mut r.at_rest);
        let window_ends = std::mem::take(&mut r.window_ends);
        let log = self.lab.engine_mut().take_filter_log();
        let guard = self.lab.engine().config().rest_window();
        let ends: Vec<(usize, f64)> = window_ends.iter().flatten().map(|&i| (i, 0.0)).collect();
        smooth_windows(log, &mut r.forward, &at_rest, &ends, guard, rate_hz).map(Some)
    }
}

/// One run's smoothing, for the virtual and the live rig alike: `log` (the engine's
/// filter steps since the last smoothing) replayed from where that one's forward pass
/// ended (`forward`, then updated), with zero velocity over the samples the rest
/// detector read at rest (`at_rest`, one per sample, shrunk by `guard` at both ends,
/// [`rest_fixes`]); returns the smoothed sum of the windows' end positions, each
/// `(sample index in the log, the window's origin)` taken relative to its origin, and
/// its 1-σ (their covariances included).
pub(crate) fn smooth_windows(
    mut log: Vec<crate::estimate::log::FilterOp>,
    forward: &mut Option<crate::estimate::kalman::Kalman>,
    at_rest: &[bool],
    ends: &[(usize, f64)],
    guard: usize,
    rate_hz: f64,
) -> Result<(f64, f64), RigError> {
    if let (Some(k), Some(first)) = (*forward, log.first_mut()) {
        *first = crate::estimate::log::FilterOp::Init(Box::new(k));
    }
    let extra = Extra {
        zero_velocity: rest_fixes(at_rest, guard, rate_hz),
        position_fixes: Vec::new(),
    };
    let s = smooth_log(&log, &extra)
        .map_err(|e| RigError::Failed(format!("smoothing the run: {e}")))?;
    *forward = Some(*s.forward_filter());
    if s.len() != at_rest.len() {
        return Err(RigError::Failed(format!(
            "smoothing the run: the filter log has {} samples, the rig saw {}",
            s.len(),
            at_rest.len()
        )));
    }
    if ends.is_empty() {
        return Err(RigError::Failed(
            "smoothing the run: no integration window since the run began".into(),
        ));
    }
    if let Some(&(i, _)) = ends.iter().find(|(i, _)| *i >= s.len()) {
        return Err(RigError::Failed(format!(
            "smoothing the run: a window ends at sample {i} of {}",
            s.len()
        )));
    }
    let sum: f64 = ends.iter().map(|&(i, o)| s.position_in(i) - o).sum();
    let var: f64 = ends
        .iter()
        .flat_map(|&(a, _)| ends.iter().map(move |&(b, _)| (a, b)))
        .map(|(a, b)| s.position_covariance(a, b))
        .sum();
    Ok((sum, var.max(0.0).sqrt()))
}
