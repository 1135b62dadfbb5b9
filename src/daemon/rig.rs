//! The live lab as an experiment [`Rig`]: the same six procedures as the virtual
//! lab, driven through the daemon's own sampling thread, engine and table driver.
//!
//! Runs on a blocking thread (`spawn_blocking`) and waits on the async core with the
//! runtime's handle. Counting "N samples" follows the sample sequence, so samples the
//! sampler lost (sequence jumps) or a lagging subscription skipped still count as
//! time passed.

use super::{Core, CoreError};
use crate::engine::{BiasTime, Compensation, EngineCommand, Estimate, Event};
use crate::experiment::scheme::{OnSample, Rig, RigError, Window};
use crate::table::protocol::parse_commands;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::broadcast::{self, error::RecvError};
use tokio_util::sync::CancellationToken;

/// How long to wait for the next sample before calling the sampling loop stopped.
const SAMPLE_TIMEOUT: Duration = Duration::from_secs(3);

pub struct LiveRig {
    core: Arc<Core>,
    rt: tokio::runtime::Handle,
    cancel: CancellationToken,
    /// The window's subscription and the sequence of its first sample.
    rx: Option<broadcast::Receiver<Estimate>>,
    window_first: Option<u64>,
    window_samples: u64,
    /// The encoder at the window's start: the engine restarts *there*, so what the
    /// daemon streams to everyone stays an absolute position during a set; the
    /// window's own (relative) position is the estimate less this.
    window_origin_in: f64,
    /// The pipeline's (lost, bridged) counters when the run began.
    gaps_at_run: (u64, u64),
    /// The window's last sample so far.
    window_last: Option<u64>,
    /// Samples a ZUPT averages, when not the daemon's `zupt_samples`.
    zupt_samples: Option<u32>,
    /// The smoother's side of a smoothed set ([`LiveRig::set_smoothing`]).
    smoothing: Option<LiveSmoothing>,
}

/// What a smoothed live set keeps: the engine's filter logs into buffers this thread
/// makes (the sampling thread only swaps them, [`crate::sampler::SamplerCommand`]).
struct LiveSmoothing {
    /// Whether the engine is logging into a buffer of ours.
    logging: bool,
    /// Why the log could not be started (reported by the next smoothing).
    failed: Option<String>,
    /// Per window started since the run began: its last sample's sequence (None
    /// before its first) and its origin (the encoder it restarted at).
    windows: Vec<(Option<u64>, f64)>,
    /// Where the last smoothing's forward pass ended.
    forward: Option<crate::estimate::kalman::Kalman>,
}

/// The longest stretch one filter log covers, from one smoothing to the next (a
/// run of scheme 2 or 5 is ≈ 25 s, the set-up's calibration ≈ 11 s): its buffer holds
/// this many seconds of samples at [`LOG_OPS_PER_SAMPLE`].
pub const LOG_SPAN_S: f64 = 90.0;
/// Filter steps per sample the buffer is sized for: a prediction and the sample's
/// end each sample, a zero-velocity fix at rest every 27 Hz period, the commands'.
pub const LOG_OPS_PER_SAMPLE: f64 = 3.0;
const LOG_SWAP_TIMEOUT: Duration = Duration::from_secs(5);

fn failed(e: CoreError) -> RigError {
    RigError::Failed(e.to_string())
}

impl LiveRig {
    pub fn new(core: Arc<Core>, rt: tokio::runtime::Handle, cancel: CancellationToken) -> Self {
        Self {
            core,
            rt,
            cancel,
            rx: None,
            window_first: None,
            window_samples: 0,
            window_origin_in: 0.0,
            gaps_at_run: (0, 0),
            window_last: None,
            zupt_samples: None,
            smoothing: None,
        }
    }

    /// Smooths each run ([`Rig::smoothed_distance`]) as the virtual rig does; needs the
    /// daemon's engine under Kalman (the smoother runs the same filter again).
    pub fn set_smoothing(&mut self, on: bool) -> Result<(), RigError> {
        if on && self.core.cfg.engine.estimator != crate::engine::Estimator::Kalman {
            return Err(RigError::Failed(
                "estimator = \"smoother\": the smoother smooths the Kalman filter, and this daemon's [engine] estimator is formula".into(),
            ));
        }
        if !on {
            self.finish();
        }
        self.smoothing = on.then(|| LiveSmoothing {
            logging: false,
            failed: None,
            windows: Vec::new(),
            forward: None,
        });
        Ok(())
    }

    /// Stops the engine's filter log (a smoothed set's end); its last buffer is
    /// freed here, off the sampling thread.
    pub fn finish(&mut self) {
        if let Some(s) = self.smoothing.as_mut() {
            if s.logging {
                s.logging = false;
                let _ = self
                    .rt
                    .block_on(self.core.pipeline.swap_filter_log(None, LOG_SWAP_TIMEOUT));
            }
        }
    }

    /// A fresh log buffer for the engine: [`LOG_SPAN_S`] of samples, made here.
    fn fresh_log(&self) -> crate::estimate::log::FilterLogBuffer {
        let rate = self.rate_hz().max(1.0);
        let ops = (LOG_SPAN_S * rate * LOG_OPS_PER_SAMPLE).ceil() as usize + 1024;
        let template = crate::estimate::kalman::Kalman::new(
            crate::engine::EngineConfig::default().kalman,
            1.0 / rate,
        );
        crate::estimate::log::FilterLogBuffer::with_capacity(ops, &template)
    }

    /// Swaps a fresh buffer in; the log so far comes back.
    fn swap_log(&mut self) -> Result<Option<Vec<crate::estimate::log::FilterOp>>, String> {
        let fresh = self.fresh_log();
        self.rt
            .block_on(
                self.core
                    .pipeline
                    .swap_filter_log(Some(fresh), LOG_SWAP_TIMEOUT),
            )
            .map_err(|e| format!("the filter log: {e}"))
    }

    /// ZUPTs average `n` samples (0: the daemon's `zupt_samples`).
    pub fn with_zupt_samples(mut self, n: u32) -> Self {
        self.zupt_samples = (n > 0).then_some(n);
        self
    }

    /// The pipeline's lost and bridged sample counters.
    fn gap_counters(&self) -> (u64, u64) {
        use std::sync::atomic::Ordering::Relaxed;
        let c = &self.core.pipeline.counters;
        (c.gap_samples.load(Relaxed), c.bridged_samples.load(Relaxed))
    }

    fn check(&self) -> Result<(), RigError> {
        if self.cancel.is_cancelled() || self.core.shutdown.is_cancelled() {
            Err(RigError::Cancelled)
        } else {
            Ok(())
        }
    }

    /// The next estimate, or how many were skipped by a lagging subscription.
    fn next_sample(
        &mut self,
        rx: &mut broadcast::Receiver<Estimate>,
    ) -> Result<Result<Estimate, u64>, RigError> {
        self.check()?;
        let r = self
            .rt
            .block_on(async { tokio::time::timeout(SAMPLE_TIMEOUT, rx.recv()).await });
        match r {
            Ok(Ok(e)) => Ok(Ok(e)),
            Ok(Err(RecvError::Lagged(n))) => Ok(Err(n)),
            Ok(Err(RecvError::Closed)) | Err(_) => Err(RigError::Failed(
                "no sample from the sampling loop within 3 s".into(),
            )),
        }
    }
}

impl Rig for LiveRig {
    fn rate_hz(&self) -> f64 {
        self.core.das_info().rate_hz
    }

    fn zupt_samples(&self) -> u32 {
        self.zupt_samples
            .unwrap_or(self.core.cfg.engine.zupt_samples)
    }

    fn command_table(&mut self, text: &str) -> Result<(), RigError> {
        self.check()?;
        let cmds = parse_commands(text)
            .map_err(|e| RigError::Failed(format!("table command {text:?}: {e}")))?;
        // As every motion but homing: only with the encoder's reference.
        use crate::table::protocol::Command as C;
        if cmds
            .iter()
            .any(|c| matches!(c, C::Absolute(_) | C::Incremental(_) | C::Interpolate))
        {
            self.rt
                .block_on(self.core.require_homed())
                .map_err(failed)?;
        }
        self.rt
            .block_on(self.core.table.driver.send(cmds))
            .map_err(|e| failed(e.into()))
    }

    fn wait_samples(&mut self, n: u64) -> Result<(), RigError> {
        let mut rx = self.core.subscribe();
        let mut seen = 0;
        let mut first = None;
        while seen < n {
            match self.next_sample(&mut rx)? {
                Ok(e) => {
                    let f = *first.get_or_insert(e.sequence);
                    seen = e.sequence - f + 1;
                }
                Err(k) => seen += k,
            }
        }
        Ok(())
    }

    fn self_calibrate(&mut self) -> Result<(), RigError> {
        self.check()?;
        // Stopping the sampling thread stops the counter; restarting it runs the
        // driver's start, which SCALs both converters and re-arms the counter.
        self.rt
            .block_on(self.core.sampler_stopped_at_rest(|_| Ok(())))
            .map_err(failed)?;
        self.core
            .engine_send(EngineCommand::ConvertersRecalibrated)
            .map_err(failed)
    }

    fn read_position_in(&mut self) -> Result<f64, RigError> {
        self.check()?;
        self.rt
            .block_on(self.core.table_report())
            .map(|r| r.encoder_in)
            .map_err(failed)
    }

    fn zupt(&mut self, samples: u32) -> Result<f64, RigError> {
        self.check()?;
        self.rt
            .block_on(self.core.zupt_unsaved(samples.max(1)))
            .map(|(bias_g, _, _)| bias_g)
            .map_err(failed)
    }

    fn start_window(&mut self, comp: Compensation, listing_time: bool) -> Result<(), RigError> {
        self.check()?;
        self.core
            .engine_send(EngineCommand::SetBiasTime(BiasTime::listing(listing_time)))
            .map_err(failed)?;
        self.core
            .engine_send(EngineCommand::SetCompensation(comp))
            .map_err(failed)?;
        let origin = self
            .rt
            .block_on(self.core.table_report())
            .map_err(failed)?
            .encoder_in;
        // Subscribe before the reset so the window's first sample is not missed.
        let rx = self.core.subscribe();
        self.rt
            .block_on(self.core.engine_call(
                |id| EngineCommand::Reset {
                    id,
                    position_in: origin,
                },
                Duration::from_secs(5),
            ))
            .map_err(failed)?;
        self.rx = Some(rx);
        if let Some(s) = self.smoothing.as_mut() {
            s.windows.push((None, origin));
        }
        self.window_first = None;
        self.window_last = None;
        self.window_samples = 0;
        self.window_origin_in = origin;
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
        let mut rx = self
            .rx
            .take()
            .ok_or_else(|| RigError::Failed("integrate before start_window".into()))?;
        let rate = self.rate_hz();
        let target = self.window_samples + n;
        let mut last = None;
        let result = loop {
            if self.window_samples >= target {
                break Ok(());
            }
            match self.next_sample(&mut rx) {
                Ok(Ok(e)) => {
                    // Skip what the broadcast still held from before the reset.
                    if self.window_first.is_none() {
                        if matches!(e.event, Some(Event::Reset { .. })) {
                            self.window_first = Some(e.sequence);
                        } else {
                            continue;
                        }
                    }
                    let first = self.window_first.unwrap_or(e.sequence);
                    let samples = e.sequence - first + 1;
                    let jump = samples.saturating_sub(self.window_samples + 1);
                    if jump > 0 && e.bridged_samples < jump {
                        // The sampler lost samples inside the window (a sequence jump)
                        // and the engine could not bridge them: the window's integral
                        // is not a measurement of the move. (Bridged, the run goes on
                        // with σ widened; the counters record it.)
                        break Err(RigError::SamplesLost(jump));
                    }
                    self.window_samples = samples;
                    self.window_last = Some(e.sequence);
                    if let Some((end, _)) =
                        self.smoothing.as_mut().and_then(|s| s.windows.last_mut())
                    {
                        *end = Some(e.sequence);
                    }
                    on_sample(
                        self.window_samples as f64 / rate,
                        e.position_in - self.window_origin_in,
                        e.encoder_in,
                    );
                    last = Some(e);
                }
                Ok(Err(k)) => {
                    break Err(RigError::Failed(format!(
                        "the experiment's subscription fell {k} samples behind the sampler"
                    )));
                }
                Err(e) => break Err(e),
            }
        };
        self.rx = Some(rx);
        result?;
        let e = last.ok_or_else(|| RigError::Failed("no sample in the window".into()))?;
        Ok(Window {
            position_in: e.position_in - self.window_origin_in,
            velocity_in_s: e.velocity_in_s,
            samples: self.window_samples,
            elapsed_s: self.window_samples as f64 / rate,
            position_sigma_in: e.position_sigma_in,
            position_scale_cov_in: e.position_scale_cov_in,
        })
    }

    /// The encoder's distance since the window started, as the engine's position
    /// fix (absolute: the window's origin added back), so the live σ learns what the
    /// scheme learns from the same distance (calibrate_QA2000, M2).
    fn fix_position(&mut self, window_position_in: f64, scale_gain: f64) -> Result<(), RigError> {
        self.check()?;
        let position_in = self.window_origin_in + window_position_in;
        self.rt
            .block_on(self.core.engine_call(
                |id| EngineCommand::PositionFix {
                    id,
                    position_in,
                    sigma_in: crate::experiment::scheme::ENCODER_SIGMA_IN,
                    scale_gain,
                },
                Duration::from_secs(5),
            ))
            .map_err(failed)?;
        Ok(())
    }

    fn begin_run(&mut self) {
        self.gaps_at_run = self.gap_counters();
        let start = match self.smoothing.as_mut() {
            Some(s) => {
                s.windows.clear();
                !s.logging
            }
            None => false,
        };
        if start {
            // The first run: the engine logs from here (what it had is no log of ours).
            let r = self.swap_log();
            if let Some(s) = self.smoothing.as_mut() {
                match r {
                    Ok(_) => s.logging = true,
                    Err(e) => s.failed = Some(e),
                }
            }
        }
    }

    /// The log since the last smoothing, smoothed as the virtual rig smooths
    /// ([`crate::experiment::virtual_rig::smooth_windows`]): the rest detector's
    /// flags and the samples are the log's own, each window's end found by its
    /// sequence number.
    fn smoothed_distance(&mut self) -> Result<Option<(f64, f64)>, RigError> {
        use crate::estimate::log::{FilterOp, log_filled};
        let Some(s) = self.smoothing.as_mut() else {
            return Ok(None);
        };
        if let Some(e) = s.failed.take() {
            return Err(RigError::Failed(format!("smoothing the run: {e}")));
        }
        let log = self
            .swap_log()
            .map_err(|e| RigError::Failed(format!("smoothing the run: {e}")))?
            .ok_or_else(|| {
                RigError::Failed("smoothing the run: the engine was not logging its filter".into())
            })?;
        let rate_hz = self.rate_hz();
        // The rest window depends on the rate and the configuration only (not on the
        // integration method or the compensation).
        let guard = crate::daemon::engine_config(
            &self.core.cfg,
            &self.core.das_info(),
            crate::dsp::Method::Trapezoidal,
            Compensation::default(),
        )
        .rest_window();
        let s = self.smoothing.as_mut().expect("checked above");
        if log_filled(&log) {
            return Err(RigError::Failed(format!(
                "smoothing the run: the filter log filled ({} steps, {LOG_SPAN_S} s of samples) before the run's end",
                log.len()
            )));
        }
        let mut at_rest = Vec::new();
        let mut sequences = Vec::new();
        for op in &log {
            if let FilterOp::Sample {
                sequence,
                at_rest: r,
            } = *op
            {
                at_rest.push(r);
                sequences.push(sequence);
            }
        }
        let mut ends = Vec::new();
        for &(end, origin) in &s.windows {
            let Some(seq) = end else { continue };
            let i = sequences.iter().rposition(|&q| q == seq).ok_or_else(|| {
                RigError::Failed(format!(
                    "smoothing the run: the window's last sample {seq} is not in the filter log"
                ))
            })?;
            ends.push((i, origin));
        }
        s.windows.clear();
        crate::experiment::virtual_rig::smooth_windows(
            log,
            &mut s.forward,
            &at_rest,
            &ends,
            guard,
            rate_hz,
        )
        .map(Some)
    }

    fn take_gap_counts(&mut self) -> (u64, u64) {
        let now = self.gap_counters();
        let (l0, b0) = std::mem::replace(&mut self.gaps_at_run, now);
        (now.0.saturating_sub(l0), now.1.saturating_sub(b0))
    }

    fn window_sequences(&self) -> Option<(u64, u64)> {
        self.window_first.zip(self.window_last)
    }

    fn cancelled(&self) -> bool {
        self.cancel.is_cancelled() || self.core.shutdown.is_cancelled()
    }
}
