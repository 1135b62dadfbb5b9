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

    /// The listing's calibrate_QA2000, reporting each step.
    pub async fn calibrate_accelerometer(
        &self,
        zupt_samples: u32,
        progress: &tokio::sync::mpsc::Sender<CalibrationStep>,
    ) -> Result<PersistedState, CoreError> {
        let _g = self.table_guard()?;
        // The calibration owns its motion: dropped mid-way (its client gone), it stops
        // the table.
        let mut owner = OwnerGuard {
            core: self,
            armed: true,
        };
        let r = self.calibration_procedure(zupt_samples, progress).await;
        owner.armed = false;
        r
    }

    pub(crate) async fn calibration_procedure(
        &self,
        zupt_samples: u32,
        progress: &tokio::sync::mpsc::Sender<CalibrationStep>,
    ) -> Result<PersistedState, CoreError> {
        let say = |step, fraction, e, c, result| {
            let _ = progress.try_send(CalibrationStep {
                step,
                fraction,
                encoder_distance_in: e,
                computed_distance_in: c,
                result,
            });
        };
        say("back to the start (A5.)", 0.0, 0.0, 0.0, None);
        self.run_move(vec![Command::Absolute(5)], true, None)
            .await?;
        say("settling", 0.2, 0.0, 0.0, None);
        tokio::time::sleep(Duration::from_secs(1)).await;
        say("zero-velocity update", 0.35, 0.0, 0.0, None);
        // The bias is used from here on but persisted only with the scale factor, as
        // one record at the end: a calibration cut short leaves the file as it was
        // (it saved the new bias beside the old scale factor).
        let (bias_g, _, _) = self.zupt_unsaved(zupt_samples).await?;
        let p0 = self.table_report().await?.encoder_in;
        let e0 = self.latest().map_or(0.0, |e| e.position_in);
        let lost0 = self.shared.lost_samples.load(Ordering::Relaxed);
        say("standard move", 0.5, 0.0, 0.0, None);
        let frames: Vec<Frame> =
            parse_contour(STANDARD_MOVE).map_err(|e| CoreError::Unavailable(e.to_string()))?;
        self.table
            .send(vec![Command::Contour(frames), Command::Interpolate])
            .await?;
        self.wait_table().await?;
        tokio::time::sleep(Duration::from_millis(300)).await;
        let p1 = self.table_report().await?.encoder_in;
        let e1 = self.latest().map_or(0.0, |e| e.position_in);
        let (encoder, computed) = (p1 - p0, e1 - e0);
        // A sample lost during the move leaves the estimate wrong by the acceleration
        // it missed: nothing is saved from a move the daemon did not fully see.
        let lost = self.shared.lost_samples.load(Ordering::Relaxed) - lost0;
        if lost > 0 {
            return Err(CoreError::Unavailable(format!(
                "calibration not saved: {lost} samples were lost during the calibration move (the sampling loop was late); run it again"
            )));
        }
        if computed.abs() < 0.1 * encoder.abs().max(0.1) {
            return Err(CoreError::Unavailable(format!(
                "calibration failed: computed {computed:.4} in for an encoder distance of {encoder:.4} in"
            )));
        }
        let old = self.calibration().compensation;
        let comp = Compensation {
            scale_factor: old.scale_factor * encoder / computed,
            bias_g,
            ..old
        };
        self.engine_send(EngineCommand::SetCompensation(comp))?;
        let result = self.persist(|p| p.compensation = comp).await?;
        say("done", 1.0, encoder, computed, Some(result.clone()));
        Ok(result)
    }

    /// Start-up alignment: once the sampling loop runs and the table reports ready
    /// and still, a ZUPT takes the bias (kept in the engine, not persisted) and the
    /// position is set to the encoder. The daemon serves only after it.
    pub async fn align(&self) -> Result<(), CoreError> {
        let deadline = Instant::now() + Duration::from_secs(30);
        while !(self.shared.running.load(Ordering::Relaxed) && self.latest().is_some()) {
            if Instant::now() > deadline {
                return Err(CoreError::Unavailable(
                    "the sampling loop produced no sample within 30 s".into(),
                ));
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let s = self.table.status().await?;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Issue 19, item 7: a calibration dropped after its ZUPT (its client gone during
    /// the standard move) persisted the new bias with the old scale factor. Bias and
    /// scale factor are one record, written at the end or not at all.
    #[tokio::test(start_paused = true)]
    async fn a_calibration_cut_short_after_its_zupt_persists_nothing() {
        let (core, state) = virtual_core("").await;
        let file = state.path().join("calibration.json");
        let read = || -> PersistedState {
            serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap()
        };
        let before = read();
        let (tx, mut rx) = tokio::sync::mpsc::channel(16);
        let mut cal = Box::pin(core.calibrate_accelerometer(150, &tx));
        loop {
            tokio::select! {
                r = &mut cal => panic!("the calibration ended: {r:?}"),
                s = rx.recv() => if s.unwrap().step == "standard move" { break },
            }
        }
        drop(cal);
        tokio::time::sleep(Duration::from_millis(500)).await;
        // The ZUPT ran and the engine uses its bias (what used to be saved)…
        let used = core.latest().unwrap().compensation.bias_g;
        assert_ne!(used, before.compensation.bias_g);
        // …but the file holds the calibration it held before, bias and factor.
        assert_eq!(read(), before);
        assert_eq!(core.calibration(), before);
        core.shutdown.cancel();
        core.stop().await;
    }

    #[tokio::test(start_paused = true)]
    async fn calibration_reports_its_steps_in_order_and_persists_what_it_returns() {
        let (core, state) = virtual_core("").await;
        let (tx, mut rx) = tokio::sync::mpsc::channel(16);
        let result = core.calibrate_accelerometer(150, &tx).await.unwrap();
        drop(tx);
        let mut steps = Vec::new();
        while let Some(s) = rx.recv().await {
            steps.push(s);
        }
        let names: Vec<&str> = steps.iter().map(|s| s.step).collect();
        assert_eq!(
            names,
            [
                "back to the start (A5.)",
                "settling",
                "zero-velocity update",
                "standard move",
                "done"
            ]
        );
        assert!(steps.windows(2).all(|w| w[0].fraction < w[1].fraction));
        let done = steps.last().unwrap();
        // SF = encoder distance / computed distance, from the engine's SF of 1.
        assert!(
            (result.compensation.scale_factor
                - done.encoder_distance_in / done.computed_distance_in)
                .abs()
                < 1e-12
        );
        assert_eq!(done.result.as_ref(), Some(&result));
        core.shutdown.cancel();
        core.stop().await;
        // The monitor task lets go of the core (and the state directory's lock).
        tokio::time::sleep(Duration::from_millis(100)).await;
        drop(core);
        // What was returned is what a restarted daemon reads back.
        let store = StateStore::open(state.path(), crate::lab::DasProfile::Ad1170).unwrap();
        assert_eq!(store.load().unwrap(), Some(result));
    }
}
