//! The table's operations on `Core`: every motion passes `safety`'s checks (the
//! busy guard, latched faults, the lease, the soft limits), waits for any stop in
//! progress to be confirmed, and — but homing — needs the encoder's reference (the
//! controller homed) before a byte is sent; a waiting motion owns its move
//! (`OwnerGuard`); waiting polls the controller until it is still and stops it
//! through the one stop path (`stop`) past `move_timeout_s` or on a fault.

use super::*;

impl Core {
    pub(crate) fn table_guard(&self) -> Result<tokio::sync::MutexGuard<'_, ()>, CoreError> {
        self.table.busy.try_lock().map_err(|_| {
            CoreError::FailedPrecondition(
                "the table is busy (a move, a calibration or an experiment)".into(),
            )
        })
    }

    /// Polls the table until the move ends; aborts it on a timeout.
    pub(crate) async fn wait_table(&self) -> Result<Status, CoreError> {
        let deadline = Instant::now() + Duration::from_secs_f64(self.cfg.table.move_timeout_s);
        let _waiting = self.status_waiter();
        let mut after = self.status_ticket_now();
        loop {
            let (s, ticket) = self.status_after(after).await?;
            after = ticket + 1;
            if s.fault() {
                let why = format!("table fault: {s:?}");
                let _ = self.stop_confirmed(&why).await;
                return Err(CoreError::Unavailable(why));
            }
            if s.ready() && !s.moving() {
                return Ok(s);
            }
            if Instant::now() > deadline || self.shutdown.is_cancelled() {
                let why = format!(
                    "the move did not finish within table.move_timeout_s = {} s",
                    self.cfg.table.move_timeout_s
                );
                return Err(match self.stop_confirmed(&why).await {
                    Ok(_) => CoreError::DeadlineExceeded(format!("{why}; the table was stopped")),
                    Err(e) => e,
                });
            }
        }
    }

    pub async fn table_report(&self) -> Result<TableReport, CoreError> {
        let status = self.read_status().await?;
        let encoder_in = self.table.driver.position_in().await?;
        self.pipeline
            .encoder_bits
            .store(encoder_in.to_bits(), Ordering::Relaxed);
        self.check_reference(encoder_in);
        Ok(TableReport { encoder_in, status })
    }

    /// A motion RPC: refused while the table is busy, a fault is latched or another
    /// client holds the lease; a waiting call owns its motion (the table is stopped if
    /// the call goes away first).
    pub(crate) async fn table_move(
        &self,
        cmds: Vec<Command>,
        wait: bool,
        lease: Option<&str>,
    ) -> Result<TableReport, CoreError> {
        let _g = self.table_guard()?;
        self.motion_permitted(lease, !wait)?;
        let mut owner = OwnerGuard {
            core: self,
            armed: wait,
        };
        let before = lock(&self.table.faults).latch_count();
        let stops = self.stops_requested();
        let r = self.run_move(cmds, wait, Some((lease, !wait))).await;
        owner.armed = false;
        // A freeze of the whole daemon shows only as the gap it left (monitor.rs).
        if wait {
            self.check_frozen_gaps_now().await;
        }
        // A fault that latched meanwhile stopped the table: the move did not complete.
        {
            let faults = lock(&self.table.faults);
            if wait && faults.latch_count() != before {
                let why: Vec<String> = faults
                    .latched()
                    .map(|f| format!("{} ({})", f.kind.name(), f.cause))
                    .collect();
                return Err(CoreError::Aborted(format!(
                    "the move was stopped by a fault: {}",
                    why.join(", ")
                )));
            }
        }
        // So did any other stop (Abort, a lease's end).
        if wait && r.is_ok() && self.stops_requested() != stops {
            return Err(CoreError::Aborted(format!(
                "the move was stopped: {}",
                clip(&self.last_stop_cause())
            )));
        }
        r
    }

    /// The encoder now, for limits relative to it.
    pub(crate) async fn here_in(&self) -> Result<f64, CoreError> {
        Ok(self.table.driver.position_in().await?)
    }

    /// Sends a motion and (`wait`) waits for it: after any stop in progress is
    /// confirmed, and — unless it is only homing — with the encoder's reference.
    /// `permit`: the request's lease and whether its motion outlives the call,
    /// checked again once any stop is confirmed — the stop waited for may be an
    /// EmergencyStop, a latched fault or the lease's end, and then nothing is sent.
    /// (None: the caller owns the table outright, as a calibration does; latched
    /// faults are checked still.)
    pub(crate) async fn run_move(
        &self,
        cmds: Vec<Command>,
        wait: bool,
        permit: Option<(Option<&str>, bool)>,
    ) -> Result<TableReport, CoreError> {
        self.await_stops().await?;
        if !cmds.iter().all(|c| matches!(c, Command::Home)) {
            self.require_homed().await?;
        }
        match permit {
            Some((lease, outlives_call)) => self.motion_permitted(lease, outlives_call)?,
            None => lock(&self.table.faults).check_motion()?,
        }
        let homing = cmds.iter().all(|c| matches!(c, Command::Home));
        self.table.driver.send(cmds).await?;
        if wait {
            let s = self.wait_table().await?;
            // A Home seen to its end re-establishes the reference a shifted zero took
            // (a Home without waiting does not: its end is not seen here).
            if homing && s.has(Status::HOMED) {
                self.reference_restored();
            }
        }
        self.table_report().await
    }

    pub(crate) fn counts(field: &'static str, inches: f64) -> Result<i32, CoreError> {
        crate::table::units::command_counts(inches).ok_or_else(|| {
            invalid(
                field,
                inches,
                "must be finite and within ±156 in (seven digits of counts)",
            )
        })
    }

    pub async fn home(&self, wait: bool, lease: Option<&str>) -> Result<TableReport, CoreError> {
        self.table_move(vec![Command::Home], wait, lease).await
    }

    pub async fn move_absolute(
        &self,
        position_in: f64,
        wait: bool,
        lease: Option<&str>,
    ) -> Result<TableReport, CoreError> {
        let c = Self::counts("position_in", position_in)?;
        self.cfg
            .table
            .limits
            .check_target("position_in", position_in)?;
        self.table_move(vec![Command::Absolute(c)], wait, lease)
            .await
    }

    pub async fn move_incremental(
        &self,
        distance_in: f64,
        wait: bool,
        lease: Option<&str>,
    ) -> Result<TableReport, CoreError> {
        let c = Self::counts("distance_in", distance_in)?;
        let here = self.here_in().await?;
        self.cfg
            .table
            .limits
            .check_distance("distance_in", distance_in, here)?;
        self.table_move(vec![Command::Incremental(c)], wait, lease)
            .await
    }

    pub async fn contour(
        &self,
        frames: &str,
        wait: bool,
        lease: Option<&str>,
    ) -> Result<TableReport, CoreError> {
        if frames.len() > MAX_CONTOUR_CHARS {
            return Err(invalid(
                "frames",
                frames,
                format!("{} characters; at most {MAX_CONTOUR_CHARS}", frames.len()),
            ));
        }
        let f = parse_contour(frames)
            .map_err(|e| invalid("frames", format!("{frames:?}"), e.to_string()))?;
        if f.is_empty() {
            return Err(invalid("frames", format!("{frames:?}"), "no frames"));
        }
        let here = self.here_in().await?;
        self.cfg.table.limits.check_contour(here, &f)?;
        self.table_move(vec![Command::Contour(f), Command::Interpolate], wait, lease)
            .await
    }

    /// Abort is never refused: it stops the table whoever is driving it, and
    /// answers once the standstill is confirmed.
    pub async fn abort(&self) -> Result<TableReport, CoreError> {
        self.stop_confirmed("Abort requested").await?;
        self.table_report().await
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test(start_paused = true)]
    async fn a_move_past_its_timeout_is_stopped_and_says_so() {
        // move_timeout_s = 0.5 (its minimum); 0.5 → 11 in takes 1.15 s at 10 in/s
        // with MA7 ramps (96.6 in/s²).
        let (core, _state) = virtual_core("[table]\nmove_timeout_s = 0.5").await;
        core.move_absolute(0.5, true, None).await.unwrap();
        let e = core.move_absolute(11.0, true, None).await.unwrap_err();
        assert!(
            matches!(&e, CoreError::DeadlineExceeded(m) if m.contains("stopped")),
            "{e:?}"
        );
        // Stopped 0.5 s in: ramp 0.1035 s (0.518 in), cruise 0.3965 s (3.965 in), and
        // the abort's ramp down (0.518 in): about 5.0 in from 0.5 in; never 11.
        tokio::time::sleep(Duration::from_millis(300)).await;
        let r = core.table_report().await.unwrap();
        assert!(!r.status.moving(), "{:?}", r.status);
        let travelled = r.encoder_in - 0.5;
        assert!((4.0..5.2).contains(&travelled), "travelled {travelled} in");
        core.stop().await;
    }

    #[tokio::test(start_paused = true)]
    async fn motion_is_refused_while_a_fault_is_latched_and_nothing_is_sent() {
        let (core, _state) = virtual_core("").await;
        let before = core.table_report().await.unwrap().encoder_in;
        core.raise(FaultKind::EmergencyStop, "test");
        let e = core.move_absolute(2.0, true, None).await.unwrap_err();
        assert!(matches!(e, CoreError::FailedPrecondition(_)), "{e:?}");
        let e = core.move_absolute(11.9, true, None).await.unwrap_err();
        assert!(
            matches!(e, CoreError::OutOfRange { .. }),
            "limits first: {e:?}"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
        assert_eq!(core.table_report().await.unwrap().encoder_in, before);
        assert_eq!(core.clear_faults().await.unwrap(), 1);
        core.move_absolute(2.0, true, None).await.unwrap();
        core.stop().await;
    }
}
