//! The experiment host: the one set the daemon runs at a time (`experiments`), over
//! the run store `Persistence` holds.
//!
//! **Invariant:** at most one set runs; `running` holds it from its start to its end
//! (its id once the store has one, and the token that cancels it), and is empty
//! otherwise.

use super::experiments::{RunningSet, SetEvent};
use std::sync::Mutex;
use tokio::sync::broadcast;

pub struct ExperimentHost {
    pub(super) running: Mutex<Option<RunningSet>>,
    /// Every set's events as its caller gets them, for the channels published outside
    /// gRPC (`feed`); nobody listening costs nothing.
    pub(super) tap: broadcast::Sender<SetEvent>,
}

impl Default for ExperimentHost {
    fn default() -> Self {
        Self {
            running: Mutex::new(None),
            tap: broadcast::channel(256).0,
        }
    }
}
