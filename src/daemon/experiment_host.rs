//! The experiment host: the one set the daemon runs at a time (`experiments`), over
//! the run store `Persistence` holds.
//!
//! **Invariant:** at most one set runs; `running` holds it from its start to its end
//! (its id once the store has one, and the token that cancels it), and is empty
//! otherwise.

use super::experiments::RunningSet;
use std::sync::Mutex;

#[derive(Default)]
pub struct ExperimentHost {
    pub(super) running: Mutex<Option<RunningSet>>,
}
