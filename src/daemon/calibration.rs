//! Calibration on `Core`: the listing's calibrate_QA2000 (owning its motion; nothing
//! saved from a move that lost samples), the converters' ECAL readback, and the
//! start-up alignment (ZUPT and position at the encoder before serving).

use super::*;

impl Core {
    pub async fn calibrate_adc(
        &self,
        phase: AdcPhase,
        input_v: Option<f64>,
        save: bool,
    ) -> Result<AdcReadback, CoreError> {
        if let Some(v) = input_v {
            if !(v.is_finite() && v.abs() <= 6.0) {
                return Err(invalid("input_v", v, "must be within the converter's ±6 V"));
            }
        }
        self.with_sampler_stopped(move |p| {
            p.das
                .calibrate_adc(phase, input_v, save)
                .map_err(|e| match e.kind {
                    DasErrorKind::InvalidConfiguration => CoreError::FailedPrecondition(e.message),
                    _ => CoreError::Unavailable(e.message),
                })
        })
        .await
    }

    /// The listing's calibrate_QA2000, reporting each step: the experiments' own
    /// procedure ([`crate::experiment::scheme::calibrate_with`]) over a
    /// [`LiveRig`](super::rig::LiveRig), so the daemon's calibration and every
    /// set's are one procedure with one formula (SF = encoder distance / distance
    /// integrated from a scale factor of 1 over the 4 s window). It runs on a
    /// blocking thread holding the table; bias and scale factor are persisted as
    /// one record at the end, or not at all.
    pub async fn calibrate_accelerometer(
        self: &Arc<Self>,
        zupt_samples: u32,
        progress: &tokio::sync::mpsc::Sender<CalibrationStep>,
    ) -> Result<PersistedState, CoreError> {
        if zupt_samples > 1_000_000 {
            return Err(invalid("zupt_samples", zupt_samples, "at most 1000000"));
        }
        let guard = self.table.busy.clone().try_lock_owned().map_err(|_| {
            CoreError::FailedPrecondition(
                "the table is busy (a move, a calibration or an experiment)".into(),
            )
        })?;
        // The calibration owns its motion: dropped mid-way (its client gone), it stops
        // the table, and its thread sees the cancellation at its next sample.
        let mut owner = OwnerGuard {
            core: self,
            armed: true,
        };
        let cancel = tokio_util::sync::CancellationToken::new();
        let _cancel_on_drop = cancel.clone().drop_guard();
        let (core, rt, tx) = (
            self.clone(),
            tokio::runtime::Handle::current(),
            progress.clone(),
        );
        let r = tokio::task::spawn_blocking(move || {
            let _guard = guard;
            core.calibration_procedure(rt, cancel, zupt_samples, tx)
        })
        .await
        .map_err(|e| CoreError::Unavailable(format!("the calibration's thread: {e}")))?;
        owner.armed = false;
        r
    }

    /// The procedure itself, on the blocking thread that holds the table.
    fn calibration_procedure(
        self: Arc<Self>,
        rt: tokio::runtime::Handle,
        cancel: tokio_util::sync::CancellationToken,
        zupt_samples: u32,
        progress: tokio::sync::mpsc::Sender<CalibrationStep>,
    ) -> Result<PersistedState, CoreError> {
        use crate::experiment::scheme::{self, RigError};
        let say = |step, fraction, e, c, result, window_sequences| {
            let _ = progress.try_send(CalibrationStep {
                step,
                fraction,
                encoder_distance_in: e,
                computed_distance_in: c,
                result,
                window_sequences,
            });
        };
        let mut rig = super::rig::LiveRig::new(self.clone(), rt.clone(), cancel)
            .with_zupt_samples(zupt_samples);
        let measured = scheme::calibrate_with(&mut rig, &mut |s| {
            say(s.step, s.fraction, 0.0, 0.0, None, None)
        });
        // The window ran under a scale factor of 1 and the listing's time base off:
        // what the engine uses from here is the new calibration, or (nothing saved)
        // the daemon's own again.
        let _ = self.engine_send(EngineCommand::SetBiasTime(Default::default()));
        let cal = match measured {
            Ok(c) => c,
            Err(e) => {
                let _ = self.engine_send(EngineCommand::SetCompensation(
                    self.calibration().compensation,
                ));
                return Err(match e {
                    RigError::Cancelled => CoreError::Unavailable(
                        "calibration cancelled: nothing saved, the table stopped".into(),
                    ),
                    RigError::SamplesLost(n) => CoreError::Unavailable(format!(
                        "calibration not saved: {n} samples were lost during the calibration window, too many to bridge (the sampling loop was late); run it again"
                    )),
                    RigError::Failed(m) => CoreError::Unavailable(format!("calibration: {m}")),
                });
            }
        };
        let comp = cal.compensation;
        self.engine_send(EngineCommand::SetCompensation(comp))?;
        let result = rt.block_on(self.persist(|p| p.compensation = comp))?;
        say(
            "done",
            1.0,
            cal.encoder_distance_in,
            cal.computed_distance_in,
            Some(result.clone()),
            cal.window_sequences,
        );
        Ok(result)
    }

    /// Start-up alignment: once the sampling loop runs and the table reports ready
    /// and still, a ZUPT takes the bias (kept in the engine, not persisted) and the
    /// position is set to the encoder. The daemon serves only after it.
    pub async fn align(&self) -> Result<(), CoreError> {
        let deadline = Instant::now() + Duration::from_secs(30);
        while !(self.pipeline.shared.running.load(Ordering::Relaxed) && self.latest().is_some()) {
            if Instant::now() > deadline {
                return Err(CoreError::Unavailable(
                    "the sampling loop produced no sample within 30 s".into(),
                ));
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let s = self.read_status().await?;
        if !s.ready() || s.moving() {
            return Err(CoreError::FailedPrecondition(format!(
                "the table is not at rest ({s:?}): no alignment"
            )));
        }
        // Known at rest at the encoder: what the engine integrated before (power-up,
        // the homing move, an experiment set) is no information about the state now.
        // Restarting from it first keeps a ZUPT from explaining that integral's
        // error with the filter's other states: after the modern profile's homing
        // the estimate read 0.40 in/s at rest, and the full zero-velocity update put
        // the scale-factor error at −0.93 (a prior of 500 ppm) and the bias at
        // −2000 µG, so every later move read 7 % of its distance.
        let origin_in = self.table_report().await?.encoder_in;
        self.engine_call(
            |id| EngineCommand::Reset {
                id,
                position_in: origin_in,
            },
            Duration::from_secs(5),
        )
        .await?;
        let (_, _, n) = self.zupt_unsaved(0).await?;
        let encoder_in = self.table_report().await?.encoder_in;
        self.set_position(encoder_in).await?;
        tracing::info!(
            encoder_in,
            "aligned: bias from {n} samples at rest, position at the encoder"
        );
        Ok(())
    }
}

// Tested end to end in tests/daemon.rs
// (`calibration_is_the_sets_procedure_its_scale_factor_the_windows_ratio`): the
// procedure runs on a blocking thread, which a paused test clock does not advance
// for, so it needs the real-time lab.
