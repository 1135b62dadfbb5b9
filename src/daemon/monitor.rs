//! The monitor on `Core`: polls the encoder and the status word, watches the
//! sampling loop and the bridge's counters, turns every rising edge into a fault
//! record, and stops the table on every latching fault.

use super::*;

/// How often the status is read while a task waits on it.
pub(crate) const STATUS_FAST_PERIOD: Duration = Duration::from_millis(10);
/// How long a waiter waits for the monitor's read before it reads itself (the
/// monitor busy elsewhere, or not running).
const STATUS_WAIT_FALLBACK: Duration = Duration::from_millis(25);
/// How far a still table's encoder may wander between two reads (64 counts; the
/// servo holds within a few).
pub(crate) const ENCODER_STILL_IN: f64 = 0.001;

/// One read of the status word: what it said (or why it failed), and the ticket
/// taken before its query was issued.
#[derive(Debug, Clone)]
pub(crate) struct StatusRead {
    pub status: Result<Status, String>,
    pub ticket: u64,
}

/// The table's status reads as they are published ([`Core::table_updates`]).
pub struct TableUpdates {
    rx: tokio::sync::watch::Receiver<Option<StatusRead>>,
    encoder_bits: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

impl TableUpdates {
    /// The next status read after the last one returned: the table's report, or why
    /// the read failed; `None` once the daemon has shut down.
    pub async fn next(&mut self) -> Option<Result<super::TableReport, String>> {
        loop {
            self.rx.changed().await.ok()?;
            let read = self.rx.borrow_and_update().clone();
            if let Some(read) = read {
                let encoder_in = f64::from_bits(self.encoder_bits.load(Ordering::Relaxed));
                return Some(
                    read.status
                        .map(|status| super::TableReport { encoder_in, status }),
                );
            }
        }
    }
}

/// A task waiting on the status, counted while it lives.
pub(crate) struct StatusWaiter<'a>(&'a std::sync::atomic::AtomicUsize);

impl Drop for StatusWaiter<'_> {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::Relaxed);
    }
}

impl Core {
    /// The table's status as each read publishes it, and the encoder then (the newest
    /// reading the daemon holds, NaN before the first): for publishing the table's
    /// state on change without another query on the line.
    pub fn table_updates(&self) -> TableUpdates {
        TableUpdates {
            rx: self.table.status.tx.subscribe(),
            encoder_bits: self.pipeline.encoder_bits.clone(),
        }
    }

    /// The one status read: a ticket, the query, its edges observed, and the read
    /// published to every waiter. Every status query of the daemon goes through here.
    pub(crate) async fn read_status(&self) -> Result<Status, CoreError> {
        let ticket = self.table.status.tickets.fetch_add(1, Ordering::Relaxed);
        // Taken before the query: a command sent while it is in flight changes the
        // count, so a status that said "still" vouches only for before it.
        let sent = self.commands_sent();
        let reference = &self.table.reference;
        let settled = reference.settled(sent);
        let r = self.table.driver.status().await;
        if let Ok(s) = r {
            reference.written(sent);
            let mark = if s.moving() || !settled {
                u64::MAX
            } else {
                sent
            };
            reference.rest_mark.store(mark, Ordering::Relaxed);
            self.observe_status(s);
        }
        let status = r.as_ref().map(|s| *s).map_err(|e| e.to_string());
        self.table.status.tx.send_if_modified(|cur| {
            // Published out of order, an older read never replaces a newer one.
            if cur.as_ref().is_some_and(|c| c.ticket > ticket) {
                return false;
            }
            *cur = Some(StatusRead { status, ticket });
            true
        });
        Ok(r?)
    }

    /// Counts the caller as waiting on the status until the guard drops.
    pub(crate) fn status_waiter(&self) -> StatusWaiter<'_> {
        self.table.status.waiters.fetch_add(1, Ordering::Relaxed);
        StatusWaiter(&self.table.status.waiters)
    }

    /// The ticket the next status query will take: a read with at least this ticket
    /// had its query issued after now.
    pub(crate) fn status_ticket_now(&self) -> u64 {
        self.table.status.tickets.load(Ordering::Relaxed)
    }

    /// The first status read whose query was issued at or after ticket `after` (so
    /// after whatever the caller did before taking it: never a stale read), and its
    /// ticket. The monitor's fast reads serve it; if none comes within
    /// [`STATUS_WAIT_FALLBACK`], the caller reads itself.
    pub(crate) async fn status_after(&self, after: u64) -> Result<(Status, u64), CoreError> {
        let mut rx = self.table.status.tx.subscribe();
        let got = tokio::time::timeout(STATUS_WAIT_FALLBACK, async {
            loop {
                if let Some(r) = rx.borrow_and_update().as_ref() {
                    if r.ticket >= after {
                        return Some(r.clone());
                    }
                }
                if rx.changed().await.is_err() {
                    return None;
                }
            }
        })
        .await;
        match got {
            Ok(Some(r)) => r
                .status
                .map(|s| (s, r.ticket))
                .map_err(|e| CoreError::Unavailable(format!("table: {e}"))),
            _ => {
                let ticket = self.status_ticket_now();
                let s = self.read_status().await?;
                Ok((s, ticket))
            }
        }
    }

    /// Rising edges of the table's fault bits become fault records.
    pub(crate) fn observe_status(&self, s: Status) {
        self.pipeline.counters.zv.set_table_moving(s.moving());
        let prev = lock(&self.table.last_status).replace(s);
        // The engine cross-checks rest with it where its own latch cannot be trusted
        // (a degraded estimate). Sent on every poll, not on changes only: a command
        // ring found full once must not leave the engine with a stale bit.
        let _ = self.engine_send(EngineCommand::TableMoving(s.moving()));
        let was = |bit: u16| prev.is_some_and(|p| p.has(bit));
        let limit = Status::POS_LIMIT | Status::NEG_LIMIT;
        if s.0 & limit != 0 && !(was(Status::POS_LIMIT) || was(Status::NEG_LIMIT)) {
            let side = if s.has(Status::POS_LIMIT) { "+" } else { "-" };
            self.raise(
                FaultKind::LimitSwitch,
                format!("the table hit its {side}limit switch"),
            );
        }
        if s.has(Status::COMMAND_ERROR) && !was(Status::COMMAND_ERROR) {
            self.raise(
                FaultKind::TableFault,
                "the controller reported a command error",
            );
        }
        if was(Status::SERVO_ON) && !s.has(Status::SERVO_ON) {
            // Motion commands are refused until P (ClearFaults sends it).
            self.raise(
                FaultKind::TableFault,
                "the controller's servo turned off (line noise, or the stop path's last resort): ClearFaults turns it on again",
            );
        }
        if prev.is_some_and(|p| p.has(Status::HOMED)) && !s.has(Status::HOMED) {
            let why = "the controller lost its homing (a controller reset?): home the table again";
            // Until it is homed again, only homing moves it (`Core::require_homed`).
            *lock(&self.table.reference.lost) = Some(why.into());
            self.abort_detached(FaultKind::TableFault, why);
        } else if s.has(Status::HOMED) {
            *lock(&self.table.reference.lost) = None;
        }
    }

    /// The encoder against the table standing still: read at `p` now, and before at
    /// `before` (its value and the commands count, when the table was known still).
    /// With the table known still then and nothing sent since, the encoder may not
    /// move: if it moved more than [`ENCODER_STILL_IN`], the controller's zero or
    /// offset changed under the daemon (line noise holding a `Z` or an `O`; the
    /// controller's homed bit stays set). In doubt, the reference is lost: a fault
    /// latches (the table is stopped) and only a Home moves the table again.
    /// Every encoder read at rest goes through here (the monitor's poll and
    /// `table_report`), each compared with the one before it.
    pub(crate) fn check_reference(&self, p: f64) {
        let sent = self.commands_sent();
        let reference = &self.table.reference;
        let still = reference.rest_mark.load(Ordering::Relaxed) == sent;
        let mut still_at = lock(&reference.still_at);
        let before = still_at.take();
        if let Some((q, at)) = before {
            if still && at == sent && (p - q).abs() > ENCODER_STILL_IN {
                let why = format!(
                    "the encoder moved from {q:.4} to {p:.4} in with the table still and no command sent: its zero or offset changed (line noise?); home the table again"
                );
                *lock(&self.table.reference.shifted) = Some(why.clone());
                drop(still_at);
                self.abort_detached(FaultKind::TableFault, &why);
                return;
            }
        }
        *still_at = still.then_some((p, sent));
    }

    /// A Home the daemon commanded has completed: the reference is the controller's
    /// again.
    pub(crate) fn reference_restored(&self) {
        *lock(&self.table.reference.shifted) = None;
    }

    /// A freeze of the whole daemon (SIGSTOP, a paused VM) mid-move, seen from the
    /// gap it leaves: while everything stood still the monitor could not see the
    /// stall, and on resume the sampler catches up at once, so the only trace is a
    /// gap of more than `safety.watchdog_s` of sample time. One across which the
    /// table moved latches the watchdog fault and stops the table, as a stall seen
    /// while it lasts does (unless that already latched it). Called by the monitor
    /// on every poll and, through `check_frozen_gaps_now`, by a waiting move before
    /// it reports success.
    pub(crate) fn check_frozen_gaps(&self) {
        let total = self.pipeline.counters.gaps.load(Ordering::Relaxed);
        let seen = self.table.gaps_checked.swap(total, Ordering::Relaxed);
        if total <= seen {
            return;
        }
        let new = (total - seen).min(crate::pipeline::GAP_RECORDS_KEPT as u64) as usize;
        let gaps = self.pipeline.gaps();
        let Some(g) = gaps
            .iter()
            .rev()
            .take(new)
            .find(|g| g.table_moving && g.duration_s > self.cfg.safety.watchdog_s)
        else {
            return;
        };
        if lock(&self.table.faults)
            .latched()
            .any(|r| r.kind == FaultKind::Watchdog)
        {
            return;
        }
        self.abort_detached(
            FaultKind::Watchdog,
            &format!(
                "{} samples ({:.2} s of sample time) were lost while the table moved: the \
                 daemon was frozen past the watchdog's {:.0} ms",
                g.samples,
                g.duration_s,
                self.cfg.safety.watchdog_s * 1e3
            ),
        );
    }

    /// Before a waiting move reports success: a freeze's gap shows only once the
    /// sampler has read past it and the bridge published it, and on resume the
    /// table's own reply may come first. So wait (at most `watchdog_s`) until the
    /// newest sample is fresh — then every gap that ended before now is in the
    /// records, in order — and check them. A stream still stale then is a stall the
    /// monitor latches itself.
    pub(crate) async fn check_frozen_gaps_now(&self) {
        const FRESH_S: f64 = 0.1;
        let deadline =
            tokio::time::Instant::now() + Duration::from_secs_f64(self.cfg.safety.watchdog_s);
        while self.pipeline.shared.running.load(Ordering::Relaxed) {
            let fresh = self.latest().is_some_and(|e| {
                ((self.pipeline.unix_ns() - e.wall_time_unix_ns) as f64 / 1e9) < FRESH_S
            });
            if fresh || tokio::time::Instant::now() >= deadline {
                break;
            }
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        self.check_frozen_gaps();
    }

    /// Polls the table and watches the sampling loop until shutdown: each fault
    /// becomes a record on its rising edge, and every latching one stops the table.
    pub(crate) async fn monitor(&self) {
        let period = Duration::from_secs_f64(1.0 / self.cfg.table.poll_hz);
        let mut tick = tokio::time::interval(period);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let (mut n, mut resyncs) = (0u64, self.link_resyncs());
        let (mut saturated, mut degraded) = (0u64, 0u64);
        let mut progress = (
            self.pipeline.shared.samples.load(Ordering::Relaxed),
            Instant::now(),
        );
        let (mut stalled, mut das_failed, mut saturating) = (false, false, false);
        // While someone waits on the status (a move's end, rest for a ZUPT), it is
        // read every STATUS_FAST_PERIOD instead of every other tick.
        let mut fast = tokio::time::interval(STATUS_FAST_PERIOD);
        fast.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            tokio::select! {
                _ = self.shutdown.cancelled() => break,
                _ = fast.tick(), if self.table.status.waiters.load(Ordering::Relaxed) > 0 => {
                    if self.link_up() {
                        let _ = self.read_status().await;
                    }
                    continue;
                }
                _ = tick.tick() => {}
            }
            n += 1;
            self.check_frozen_gaps();
            match self.table.driver.position_in().await {
                Ok(p) => {
                    self.pipeline
                        .encoder_bits
                        .store(p.to_bits(), Ordering::Relaxed);
                    self.check_reference(p);
                    if !self.table.link_up.swap(true, Ordering::Relaxed) {
                        // What the table did meanwhile is unknown: stop it.
                        self.request_stop(
                            "the table link recovered: what it did meanwhile is unknown",
                        );
                        tracing::info!("table link recovered; the table is being stopped");
                    }
                }
                Err(e) => {
                    self.pipeline
                        .encoder_bits
                        .store(f64::NAN.to_bits(), Ordering::Relaxed);
                    if self.table.link_up.swap(false, Ordering::Relaxed) {
                        self.abort_detached(
                            FaultKind::LinkLost,
                            format!("the table does not answer: {e}").as_str(),
                        );
                    }
                }
            }
            let r = self.link_resyncs();
            if r > resyncs {
                self.raise(
                    FaultKind::LinkResync,
                    format!(
                        "the driver resynchronised the link {} times (drain, re-address)",
                        r - resyncs
                    ),
                );
                resyncs = r;
                // Noise that garbled a reply reached the controller too: mid-move it may
                // have changed what the table does (a stray command, F or MA). In doubt,
                // the table stops.
                if lock(&self.table.last_status).is_some_and(|s| s.moving()) {
                    self.request_stop(
                        "line noise during a move (the driver resynchronised): the controller's commands may have been altered",
                    );
                }
            }
            if n % 2 == 0 && self.link_up() {
                let _ = self.read_status().await;
            }
            // The sampling loop: a stall (no sample for watchdog_s while it runs) and
            // a DAS failure stop the table.
            let samples = self.pipeline.shared.samples.load(Ordering::Relaxed);
            let running = self.pipeline.shared.running.load(Ordering::Relaxed);
            if samples != progress.0 || !running {
                progress = (samples, Instant::now());
                stalled = false;
            } else if !stalled && progress.1.elapsed().as_secs_f64() > self.cfg.safety.watchdog_s {
                stalled = true;
                self.abort_detached(
                    FaultKind::Watchdog,
                    &format!(
                        "no sample for {:.0} ms: the sampling loop stalled",
                        self.cfg.safety.watchdog_s * 1e3
                    ),
                );
            }
            let failed = !running && self.pipeline.shared.failed.load(Ordering::Relaxed) != 0;
            if failed && !das_failed {
                // Collect the loop (its thread joined off the async workers) and name
                // the error that stopped it.
                match self
                    .pipeline
                    .reap()
                    .await
                    .or_else(|| self.pipeline.failure())
                {
                    // A replay's end is not a failure: recorded, and nothing stopped.
                    Some(e) if e.kind == crate::das::DasErrorKind::EndOfRecording => self.raise(
                        FaultKind::RecordingEnded,
                        format!("{}; the sampling loop stopped", e.message),
                    ),
                    Some(e) => self.abort_detached(
                        FaultKind::DasFailure,
                        &format!(
                            "the DAS failed ({:?}): {}; the sampling loop stopped",
                            e.kind, e.message
                        ),
                    ),
                    None => self.abort_detached(
                        FaultKind::DasFailure,
                        "the DAS failed: the sampling loop stopped",
                    ),
                }
            }
            das_failed = failed;
            let s = self
                .pipeline
                .counters
                .saturated_samples
                .load(Ordering::Relaxed);
            if s > saturated && !saturating {
                self.abort_detached(
                    FaultKind::Saturation,
                    "the converters saturated: the acceleration was not measured",
                );
            }
            saturating = s > saturated;
            saturated = s;
            let d = self
                .pipeline
                .counters
                .degraded_episodes
                .load(Ordering::Relaxed);
            if d > degraded {
                self.raise(FaultKind::Degraded, "samples were lost while moving: the estimate is degraded until the next position fix (SetPosition; a ZUPT does not fix the position)");
                degraded = d;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn latched(core: &Core, kind: FaultKind) -> Option<bool> {
        core.fault_records()
            .iter()
            .find(|r| r.kind == kind)
            .map(|r| r.latched)
    }

    #[tokio::test(start_paused = true)]
    async fn status_edges_become_records_once_per_episode() {
        let (core, _state) = virtual_core("").await;
        let homed = Status(Status::READY | Status::HOMED | Status::SERVO_ON);
        core.observe_status(homed);
        assert!(core.fault_records().is_empty());
        // A limit switch: one record per rising edge, not per poll.
        let limit = Status(homed.0 | Status::POS_LIMIT);
        core.observe_status(limit);
        core.observe_status(limit);
        let r = core.fault_records();
        let l = r.iter().find(|r| r.kind == FaultKind::LimitSwitch).unwrap();
        assert_eq!(l.count, 1);
        assert!(l.latched && l.cause.contains("+limit"), "{l:?}");
        core.observe_status(homed);
        core.observe_status(Status(homed.0 | Status::NEG_LIMIT));
        let r = core.fault_records();
        assert_eq!(
            r.iter()
                .find(|r| r.kind == FaultKind::LimitSwitch)
                .unwrap()
                .count,
            2
        );
        // Homing lost (a controller reset) is a table fault.
        assert_eq!(latched(&core, FaultKind::TableFault), None);
        core.observe_status(Status(Status::READY));
        assert_eq!(latched(&core, FaultKind::TableFault), Some(true));
        core.stop().await;
    }

    #[tokio::test(start_paused = true)]
    async fn a_stopped_sampling_loop_is_a_das_failure_named_by_its_error() {
        let (core, _state) = virtual_core("").await;
        // Swap the DAS for a recording with a header and nothing else: its first read
        // fails (a truncated file is Corrupt, naming file and line); the pipeline
        // reaps the loop and the monitor names the error and its kind.
        core.pipeline
            .with_stopped(|p| {
                let _ = p.das.stop();
                p.das = Box::new(
                    crate::das::replay::ReplayDas::from_reader(
                        std::path::Path::new("empty.csv"),
                        std::io::Cursor::new(
                            format!(
                                "{}\n# rate_hz: 300\n{}\n",
                                crate::das::record::CSV_MAGIC,
                                crate::das::record::CSV_COLUMNS
                            )
                            .into_bytes(),
                        ),
                        None,
                        1.25,
                    )
                    .unwrap(),
                );
            })
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_secs(1)).await;
        let r = core.fault_records();
        let f = r
            .iter()
            .find(|r| r.kind == FaultKind::DasFailure)
            .expect("a DAS failure");
        assert!(
            f.latched && f.cause.contains("(Corrupt)") && f.cause.contains("empty.csv:3"),
            "{f:?}"
        );
        assert!(core.pipeline.failure().is_some());
        core.stop().await;
    }
}
