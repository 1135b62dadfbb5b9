//! What the daemon keeps on disk: the state file (the calibration, `state`) and the
//! experiment run store (`state_dir/experiments.sqlite`).
//!
//! **Invariant:** `persisted` is the state in use; the file is written from it on a
//! blocking thread, one write at a time (`order`), each the newest state, so the file
//! never goes back to an older one. A store that cannot be written is kept and said
//! (`store_health`), never a reason not to serve position.

use super::state::{PersistedState, StateStore};
use super::{CoreError, StoreHealth, lock};
use crate::experiment::store::Store;
use std::sync::{Arc, Mutex};

pub struct Persistence {
    pub(super) state: Arc<StateStore>,
    /// Held while the state file is written, so writes land in order.
    order: tokio::sync::Mutex<()>,
    persisted: Mutex<PersistedState>,
    /// The experiment run store: read-only when it could not be written at start,
    /// Err (why) when it could not even be read.
    pub(super) runs: Result<Arc<Store>, String>,
}

impl Persistence {
    pub fn new(
        state: StateStore,
        persisted: PersistedState,
        runs: Result<Arc<Store>, String>,
    ) -> Self {
        Self {
            state: Arc::new(state),
            order: tokio::sync::Mutex::new(()),
            persisted: Mutex::new(persisted),
            runs,
        }
    }

    /// The persisted state in use.
    pub fn persisted(&self) -> PersistedState {
        lock(&self.persisted).clone()
    }

    /// Changes the persisted state and writes it (atomically, fsynced) on a blocking
    /// thread, off the async workers; writes are serialised and each one writes the
    /// newest state, so the file never goes back to an older one.
    pub async fn persist(
        &self,
        f: impl FnOnce(&mut PersistedState),
    ) -> Result<PersistedState, CoreError> {
        let changed = {
            let mut p = lock(&self.persisted);
            f(&mut p);
            p.clone()
        };
        let _in_order = self.order.lock().await;
        let newest = lock(&self.persisted).clone();
        let store = self.state.clone();
        tokio::task::spawn_blocking(move || store.save(&newest))
            .await
            .map_err(|e| CoreError::Unavailable(format!("state: {e}")))?
            .map_err(|e| {
                tracing::warn!("state file not written: {e}");
                CoreError::FailedPrecondition(format!(
                    "state file cannot be written ({e}): the change is in use but not \
                     saved, so a restart goes back to the file's calibration"
                ))
            })?;
        Ok(changed)
    }

    /// The stores' writability for GetStatus.
    pub fn store_health(&self) -> StoreHealth {
        let mut why = Vec::new();
        let (read_only, interrupted) = match &self.runs {
            Ok(s) => {
                if let Some(p) = s.write_problem() {
                    why.push(format!("experiment store {p}"));
                }
                (s.read_only().is_some(), s.interrupted_on_open())
            }
            Err(e) => {
                why.push(format!("experiment store unavailable: {e}"));
                (true, 0)
            }
        };
        if let Some(p) = self.state.write_problem() {
            why.push(format!("state file {p}"));
        }
        StoreHealth {
            writable: why.is_empty(),
            reason: why.join("; "),
            experiments_read_only: read_only,
            sets_interrupted_at_start: interrupted,
        }
    }
}

/// The experiment store at start: writable (sets a dead daemon left `running`
/// marked interrupted); read-only when it cannot be written (issue 19 item 7: a full
/// disk used to end iard with exit 1), its dead `running` sets read as interrupted;
/// Err (why) when it cannot even be read that way — each case said once. A file it
/// must not use (garbage, a newer schema) is still an error that ends start-up.
pub fn open_runs(path: &std::path::Path) -> anyhow::Result<Result<Arc<Store>, String>> {
    let reason = match Store::open(path) {
        Ok(s) => {
            if s.interrupted_on_open() > 0 {
                tracing::warn!(
                    sets = s.interrupted_on_open(),
                    "experiment sets left running by an earlier daemon are marked interrupted"
                );
            }
            return Ok(Ok(Arc::new(s)));
        }
        Err(e) if e.is_write_failure() => e.to_string(),
        Err(e) => return Err(anyhow::anyhow!("experiment store: {e}")),
    };
    Ok(match Store::open_read_only(path, &reason) {
        Ok(s) => {
            tracing::warn!(
                sets_read_interrupted = s.interrupted_on_open(),
                "experiment store cannot be written ({reason}): opened read-only — its \
                 sets can be listed, no set can start"
            );
            Ok(Arc::new(s))
        }
        Err(e) => {
            let why = format!("{reason}; nor can it be read: {e}");
            tracing::warn!("experiment store unavailable: {why}");
            Err(why)
        }
    })
}
