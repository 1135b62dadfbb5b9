//! A set from start to end: begin it in the store, run it against a rig, commit each
//! run as it completes (one transaction each), and record how it ended. Used by
//! `iarctl experiment run --virtual` and by the daemon's ExperimentService, so a
//! virtual and a live set are stored the same way.

use super::record::{NewSet, RunRecord, SetEstimator, SetStatus, TracePoint};
use super::scheme::Rig;
use super::scheme::{RigError, SetAborted, SetPlan, run_set};
use super::store::Store;

/// How a stored set ended.
#[derive(Debug)]
pub struct SetOutcome {
    pub set_id: i64,
    pub status: SetStatus,
    pub runs: Vec<RunRecord>,
    /// Why it did not complete.
    pub error: Option<String>,
}

/// Runs `plan` on `rig`, storing it as `set`. `now_unix_s` is the clock for the
/// set's start and end times; `on_begin` learns the set's id before the first run,
/// `on_run` sees each run once it is committed. The set's estimator is not recorded
/// ([`run_stored_with`] records it).
pub fn run_stored(
    rig: &mut dyn Rig,
    plan: &SetPlan,
    store: &Store,
    set: &NewSet,
    now_unix_s: &dyn Fn() -> f64,
    on_begin: impl FnOnce(i64),
    on_run: impl FnMut(i64, &RunRecord),
) -> Result<SetOutcome, super::store::StoreError> {
    run_stored_with(rig, plan, store, set, None, now_unix_s, on_begin, on_run)
}

/// [`run_stored`], recording the estimator the runs are made with in the set.
#[allow(clippy::too_many_arguments)]
pub fn run_stored_with(
    rig: &mut dyn Rig,
    plan: &SetPlan,
    store: &Store,
    set: &NewSet,
    estimator: Option<SetEstimator>,
    now_unix_s: &dyn Fn() -> f64,
    on_begin: impl FnOnce(i64),
    mut on_run: impl FnMut(i64, &RunRecord),
) -> Result<SetOutcome, super::store::StoreError> {
    let set_id = store.begin_set_with(set, estimator, now_unix_s())?;
    on_begin(set_id);
    let mut store_error = None;
    let result = run_set(rig, plan, |rec: &RunRecord, trace: &[TracePoint]| {
        let trace = plan.trace.then_some(trace);
        match store.add_run(set_id, rec, trace) {
            Ok(()) => {
                on_run(set_id, rec);
                Ok(())
            }
            Err(e) => {
                let msg = e.to_string();
                store_error = Some(e);
                Err(RigError::Failed(format!("storing the run: {msg}")))
            }
        }
    });
    let (status, runs, error) = match result {
        Ok((_, runs)) => (SetStatus::Completed, runs, None),
        Err(SetAborted {
            error: RigError::Cancelled,
            completed,
        }) => (
            SetStatus::Cancelled,
            completed,
            Some("cancelled".to_string()),
        ),
        Err(SetAborted { error, completed }) => {
            (SetStatus::Failed, completed, Some(error.to_string()))
        }
    };
    // A store that failed a run may fail the set's end too (a full disk): the store
    // then keeps that end in memory (see `Store::finish_set`), and the run's failure,
    // the first, is the one reported.
    let finished = store.finish_set(set_id, status, now_unix_s(), error.as_deref());
    if let Some(e) = store_error {
        return Err(e);
    }
    finished?;
    Ok(SetOutcome {
        set_id,
        status,
        runs,
        error,
    })
}

/// Unix time now (the caller's clock for [`run_stored`]).
pub fn system_unix_s() -> f64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64())
}
