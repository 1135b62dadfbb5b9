//! Experiment sets on the live lab: one at a time, holding the table for the whole
//! set (motion RPCs get FAILED_PRECONDITION meanwhile), each run committed to the
//! daemon's run store before it is announced, the daemon's own calibration restored
//! afterwards (a set measures compensation; it does not recalibrate the daemon).

use super::rig::LiveRig;
use super::{Core, CoreError, invalid, lock};
use crate::engine::EngineCommand;
use crate::experiment::record::{
    Conditions, Mode, NewSet, RunRecord, SetEstimator, SetRecord, SetStatus, Source, Summary,
};
use crate::experiment::runner::{run_stored_with, system_unix_s};
use crate::experiment::scheme::SetPlan;
use crate::experiment::store::StoreError;
use std::sync::Arc;
use tokio::sync::mpsc;
use tokio_util::sync::CancellationToken;

/// The most runs one request may ask for.
pub const MAX_RUNS: u32 = 10_000;

/// What a set reports as it goes.
#[derive(Debug, Clone, PartialEq)]
pub enum SetEvent {
    Started {
        set_id: i64,
    },
    Run {
        set_id: i64,
        run: RunRecord,
    },
    Done {
        set_id: i64,
        status: SetStatus,
        summary: Summary,
        error: Option<String>,
    },
    Failed(CoreError),
}

/// The set running now: its id once the store has one, and how to stop it.
#[derive(Default)]
pub struct RunningSet {
    pub id: Option<i64>,
    pub cancel: CancellationToken,
}

#[derive(Debug, Clone, PartialEq)]
pub struct ExperimentRequest {
    pub scheme: u32,
    pub runs: u32,
    pub mode: Mode,
    pub trace: bool,
    pub recalibrate: bool,
    /// The set outlives its caller's channel, owned by `lease` instead (required).
    pub detach: bool,
    /// The lease the request named (`iar-lease`).
    pub lease: Option<String>,
    /// The estimator the runs are made with: the daemon's own (`None`, or its name),
    /// or `Smoother` (the daemon's Kalman filter, each run then RTS-smoothed as a
    /// virtual set's: the filter's log handed to the sampling thread in buffers made
    /// off it).
    pub estimator: Option<SetEstimator>,
}

/// A store that cannot write (disk full, read-only) is FAILED_PRECONDITION: nothing
/// the caller retries fixes it, the operator must make room (and restart iard, for a
/// store opened read-only).
fn store_error(e: StoreError) -> CoreError {
    match e {
        StoreError::NotFound { id } => CoreError::NotFound(format!("no experiment set {id}")),
        e if e.is_write_failure() => {
            CoreError::FailedPrecondition(format!("experiment store cannot be written: {e}"))
        }
        other => CoreError::Unavailable(format!("experiment store: {other}")),
    }
}

impl Core {
    /// Starts a set; events arrive on `events` until `Done` or `Failed`. Returns the
    /// set's cancellation token (cancelled also when `events` is closed).
    pub fn start_experiment(
        self: &Arc<Self>,
        req: ExperimentRequest,
        events: mpsc::Sender<SetEvent>,
    ) -> Result<CancellationToken, CoreError> {
        if !(1..=6).contains(&req.scheme) {
            return Err(invalid(
                "scheme",
                req.scheme,
                "must be 1..=6 (the report's menu numbers)",
            ));
        }
        if !(1..=MAX_RUNS).contains(&req.runs) {
            return Err(invalid("runs", req.runs, format!("must be 1..={MAX_RUNS}")));
        }
        let store = self.run_store()?.clone();
        if let Some(reason) = store.read_only() {
            return Err(CoreError::FailedPrecondition(format!(
                "experiment store {} is read-only ({reason}): no set can be stored until \
                 iard is restarted with room to write it",
                store.path().display()
            )));
        }
        let own = match self.cfg.engine.estimator {
            crate::engine::Estimator::Formula => SetEstimator::Formula,
            crate::engine::Estimator::Kalman => SetEstimator::Kalman,
        };
        let estimator = match req.estimator {
            None => own,
            Some(e) if e == own => e,
            Some(SetEstimator::Smoother) if own == SetEstimator::Kalman => SetEstimator::Smoother,
            Some(e) => {
                return Err(CoreError::FailedPrecondition(format!(
                    "estimator = {:?}: a live set runs on the daemon's engine, whose [engine] estimator is {}{}",
                    e.name(),
                    own.name(),
                    if e == SetEstimator::Smoother {
                        " (the smoother smooths the Kalman filter)"
                    } else {
                        ""
                    }
                )));
            }
        };
        let guard = self.table.busy.clone().try_lock_owned().map_err(|_| {
            CoreError::FailedPrecondition(
                "the table is busy (a move, a calibration or an experiment)".into(),
            )
        })?;
        let cancel = CancellationToken::new();
        *lock(&self.experiments.running) = Some(RunningSet {
            id: None,
            cancel: cancel.clone(),
        });
        let info = self.das_info();
        let persisted = self.calibration();
        let set = NewSet {
            scheme: req.scheme as u8,
            mode: req.mode,
            runs_asked: req.runs,
            conditions: Conditions {
                rate_hz: info.rate_hz,
                filter_hz: info.filter_hz,
                range_g: info.range_g,
                method: persisted.method.clone(),
                das_profile: info.profile.clone(),
                seed: self.simulated().then_some(self.cfg.lab.seed),
                source: Source::Live,
            },
            software_version: env!("CARGO_PKG_VERSION").to_string(),
        };
        let plan = SetPlan {
            scheme: req.scheme as u8,
            mode: req.mode,
            runs: req.runs,
            trace: req.trace,
            calibration: (!req.recalibrate).then_some(persisted.compensation),
        };
        // Who owns the set: its caller (the caller's channel closing cancels it) or,
        // detached, the lease (its end cancels it). Either way a latched fault (an
        // EmergencyStop) cancels it: the blocking thread then stops the table.
        if req.detach && req.lease.is_none() {
            return Err(CoreError::FailedPrecondition(
                "detach: a set that outlives its call needs a lease: open TableService/Lease and send its id in the `iar-lease` metadata".into(),
            ));
        }
        {
            let (events, cancel, core) = (events.clone(), cancel.clone(), self.clone());
            let (detach, lease) = (req.detach, req.lease.clone());
            tokio::spawn(async move {
                let mut tick = tokio::time::interval(std::time::Duration::from_millis(20));
                loop {
                    tokio::select! {
                        _ = events.closed(), if !detach => {
                            cancel.cancel();
                            break;
                        }
                        _ = cancel.cancelled() => break,
                        _ = tick.tick() => {
                            let lease_gone = detach
                                && lease.as_deref().is_some_and(|id| core.lease_deadline(id).is_none());
                            let latched = lock(&core.table.faults).check_motion().is_err();
                            if lease_gone || latched {
                                tracing::warn!(
                                    lease_gone,
                                    latched,
                                    "experiment set cancelled: its owner is gone or a fault latched"
                                );
                                cancel.cancel();
                                break;
                            }
                        }
                    }
                }
            });
        }
        let core = self.clone();
        let rt = tokio::runtime::Handle::current();
        let token = cancel.clone();
        let rt_abort = rt.clone();
        tokio::task::spawn_blocking(move || {
            let _guard = guard;
            let mut rig = LiveRig::new(core.clone(), rt, cancel.clone());
            let tx = events.clone();
            let tap = core.experiments.tap.clone();
            let send = move |ev: SetEvent| {
                let _ = tap.send(ev.clone());
                let _ = tx.blocking_send(ev);
            };
            let set_id = std::cell::Cell::new(None);
            // Checked against the daemon's estimator above.
            let _ = rig.set_smoothing(estimator == SetEstimator::Smoother);
            let outcome = run_stored_with(
                &mut rig,
                &plan,
                &store,
                &set,
                Some(estimator),
                &system_unix_s,
                |id| {
                    set_id.set(Some(id));
                    if let Some(r) = lock(&core.experiments.running).as_mut() {
                        r.id = Some(id);
                    }
                    send(SetEvent::Started { set_id: id });
                },
                |set_id, run| send(SetEvent::Run { set_id, run: *run }),
            );
            // The engine stops logging its filter (the buffer is freed here).
            rig.finish();
            if cancel.is_cancelled() {
                // Whoever cancelled, the table stops.
                let _ = rt_abort.block_on(core.abort());
            }
            // Back to the daemon's own calibration and time base, and to a position
            // it can stand behind: the set's windows restarted the integrators and
            // left their bias in the engine, so once the table is still, align again
            // (ZUPT, position to the encoder) as at start.
            let _ = core.engine_send(EngineCommand::SetBiasTime(Default::default()));
            let _ = core.engine_send(EngineCommand::SetCompensation(
                core.calibration().compensation,
            ));
            if let Err(e) = rt_abort.block_on(async {
                core.wait_table().await?;
                core.align().await
            }) {
                tracing::warn!("after experiment set: not realigned: {e}");
            }
            *lock(&core.experiments.running) = None;
            let ev = match outcome {
                Ok(o) => SetEvent::Done {
                    set_id: o.set_id,
                    status: o.status,
                    summary: Summary::of(set.scheme, set.mode, set.conditions.rate_hz, &o.runs),
                    error: o.error,
                },
                Err(e) => {
                    // The set's end as the store reports it (in the file, or kept in
                    // memory when that write failed too).
                    let id = set_id.get();
                    let end = id.and_then(|id| store.get_set(id).ok()).map(|(s, _)| s);
                    tracing::warn!(set = ?id, "experiment set failed on the store: {e}");
                    SetEvent::Failed(match (store_error(e), end) {
                        (CoreError::FailedPrecondition(m), Some(s)) => {
                            CoreError::FailedPrecondition(format!(
                                "experiment set {} {}: {m}",
                                s.id,
                                s.status.name()
                            ))
                        }
                        (other, _) => other,
                    })
                }
            };
            let _ = core.experiments.tap.send(ev.clone());
            let _ = events.blocking_send(ev);
        });
        Ok(token)
    }

    /// Every experiment set's events from now on, as each set's caller gets them.
    pub fn experiment_events(&self) -> tokio::sync::broadcast::Receiver<SetEvent> {
        self.experiments.tap.subscribe()
    }

    /// Cancels the running set `id`: the table is stopped, completed runs are kept.
    pub async fn cancel_experiment(&self, id: i64) -> Result<SetRecord, CoreError> {
        let token = match lock(&self.experiments.running).as_ref() {
            Some(r) if r.id == Some(id) => r.cancel.clone(),
            _ => {
                // Known but not running, or unknown.
                let (set, _) = self.run_store()?.get_set(id).map_err(store_error)?;
                return Err(CoreError::FailedPrecondition(format!(
                    "experiment set {id} is not running (it is {})",
                    set.status.name()
                )));
            }
        };
        token.cancel();
        let _ = self.abort().await;
        // The set is marked once its thread has seen the cancellation.
        for _ in 0..500 {
            let (set, _) = self.run_store()?.get_set(id).map_err(store_error)?;
            if set.status != SetStatus::Running {
                return Ok(set);
            }
            tokio::time::sleep(std::time::Duration::from_millis(10)).await;
        }
        Err(CoreError::DeadlineExceeded(format!(
            "experiment set {id} did not stop within 5 s; the table was stopped"
        )))
    }

    /// The experiment store, or FAILED_PRECONDITION naming why there is none.
    fn run_store(&self) -> Result<&Arc<crate::experiment::store::Store>, CoreError> {
        self.persistence.runs.as_ref().map_err(|why| {
            CoreError::FailedPrecondition(format!(
                "experiment store unavailable (it could not be opened at start): {why}"
            ))
        })
    }

    pub fn list_experiments(&self) -> Result<Vec<SetRecord>, CoreError> {
        self.run_store()?.list_sets().map_err(store_error)
    }

    pub fn get_experiment(&self, id: i64) -> Result<(SetRecord, Vec<RunRecord>), CoreError> {
        self.run_store()?.get_set(id).map_err(store_error)
    }

    /// One run's stored trace (empty or NOT_FOUND where the set kept none).
    pub fn experiment_trace(
        &self,
        id: i64,
        run: u32,
    ) -> Result<Vec<crate::experiment::record::TracePoint>, CoreError> {
        self.run_store()?.trace(id, run).map_err(store_error)
    }
}
