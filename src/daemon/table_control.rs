//! The table under the daemon's control: its driver, who may move it (the busy guard,
//! the fault register, the lease), the link's state, the one status source, the
//! encoder's reference and the one stop path's state. The behaviour over these is
//! `Core`'s, in `table_ops` (motion), `monitor` (status, link, reference, freezes) and
//! `stop` (the stop path); this is what they share.
//!
//! **Invariant:** no motion command reaches `driver` without passing `faults` and
//! `lease` (`Core::motion_permitted`) and the soft limits; `last_status`, `link_up`
//! and `reference` change only from a status read (`monitor`), so motion health and
//! `run_move` refuse by the same predicates.

use super::monitor::StatusRead;
use super::safety::{Faults, Lease};
use super::stop::StopState;
use crate::table::driver::{AsyncTable, LinkStats};
use crate::table::protocol::Status;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize};
use std::sync::{Arc, Mutex};

pub struct TableControl {
    pub(super) driver: AsyncTable,
    /// Held while a calibration or an experiment drives the table; motion RPCs then
    /// fail fast.
    pub(super) busy: Arc<tokio::sync::Mutex<()>>,
    pub(super) faults: Mutex<Faults>,
    pub(super) lease: Mutex<Lease>,
    /// The table answered the last poll (cleared while the driver cannot reach it).
    pub(super) link_up: AtomicBool,
    pub(super) link_stats: Arc<LinkStats>,
    /// The last status word seen, for fault edges.
    pub(super) last_status: Mutex<Option<Status>>,
    /// The one table status source (monitor.rs, `read_status`).
    pub(super) status: StatusBoard,
    pub(super) reference: Reference,
    /// The one stop path's state (`stop`), and the stopper task's doorbell.
    pub(super) stops: Mutex<StopState>,
    pub(super) stop_wake: tokio::sync::Notify,
    /// Gap records already checked for a freeze (`Core::check_frozen_gaps`).
    pub(super) gaps_checked: AtomicU64,
}

impl TableControl {
    /// A table just opened (`link_stats` its driver's): no fault, no lease, the link
    /// up, nothing read yet.
    pub fn new(driver: AsyncTable, link_stats: Arc<LinkStats>) -> Self {
        Self {
            driver,
            busy: Arc::new(tokio::sync::Mutex::new(())),
            faults: Mutex::new(Faults::default()),
            lease: Mutex::new(Lease::default()),
            link_up: AtomicBool::new(true),
            link_stats,
            last_status: Mutex::new(None),
            status: StatusBoard::default(),
            reference: Reference::default(),
            stops: Mutex::new(StopState::default()),
            stop_wake: tokio::sync::Notify::new(),
            gaps_checked: AtomicU64::new(0),
        }
    }
}

/// The newest status read, published (monitor.rs, `read_status`). **Invariant:** a
/// ticket is taken before its query is issued, so a read whose ticket is at least one
/// taken after a command is from after it.
pub struct StatusBoard {
    pub(super) tx: tokio::sync::watch::Sender<Option<StatusRead>>,
    /// Tickets handed out before each status query is issued.
    pub(super) tickets: AtomicU64,
    /// Tasks waiting on the status (the monitor polls fast while any do).
    pub(super) waiters: AtomicUsize,
}

impl Default for StatusBoard {
    fn default() -> Self {
        Self {
            tx: tokio::sync::watch::channel(None).0,
            tickets: AtomicU64::new(0),
            waiters: AtomicUsize::new(0),
        }
    }
}

/// Whether the encoder still has its reference (monitor.rs, `check_reference`).
/// **Invariant:** `shifted` is cleared only by a Home the daemon completes.
pub struct Reference {
    /// Why the encoder's reference was lost (the controller lost its homing), until
    /// the table is homed again.
    pub(super) lost: Mutex<Option<String>>,
    /// The encoder moved while the table stood still and nothing of the daemon's had
    /// been sent since a status said so: its zero or offset changed under the daemon
    /// (line noise holding a Z or an O). The controller's homed bit does not say it.
    pub(super) shifted: Mutex<Option<String>>,
    /// `LinkStats::commands_sent` when the newest status that said "not moving" was
    /// queried at least [`COMMAND_SETTLE`] after that count's command was on the line
    /// (u64::MAX after one that said moving, or one too soon to vouch for it).
    pub(super) rest_mark: AtomicU64,
    /// The commands count and when a status query taken at it came back (the
    /// runtime's clock): the driver serves one request at a time, so that count's
    /// command had been written whole by then, however long it was.
    pub(super) count_written: Mutex<Option<(u64, tokio::time::Instant)>>,
    /// The newest encoder reading taken with the table known still, and the commands
    /// count then: whichever read the encoder (the monitor's poll, a table report)
    /// sets it, so a shift right after a stop is compared with the reading before it.
    pub(super) still_at: Mutex<Option<(f64, u64)>>,
}

/// How long after a command was written a "not moving" status is taken to mean the
/// table is still: a commanded move starts at the controller's next servo interrupt
/// (0.498 ms) and the simulated controller serves its line every 1 ms, so a status
/// answered sooner may predate the motion (|v| = 0, MOVING clear) and vouch for a
/// table about to move. 100 ms is far beyond both, and costs the check only that
/// long after each command.
pub(super) const COMMAND_SETTLE: std::time::Duration = std::time::Duration::from_millis(100);

impl Default for Reference {
    fn default() -> Self {
        Self {
            lost: Mutex::new(None),
            shifted: Mutex::new(None),
            rest_mark: AtomicU64::new(u64::MAX),
            count_written: Mutex::new(None),
            still_at: Mutex::new(None),
        }
    }
}

impl Reference {
    /// Whether the command that made the count `sent` has been on the line for
    /// [`COMMAND_SETTLE`].
    pub(super) fn settled(&self, sent: u64) -> bool {
        let written = self.count_written.lock().unwrap_or_else(|e| e.into_inner());
        written.is_some_and(|(n, at)| n == sent && at.elapsed() >= COMMAND_SETTLE)
    }

    /// A status query taken at the count `sent` came back: that count's command was
    /// written by now (kept from the first such answer).
    pub(super) fn written(&self, sent: u64) {
        let mut written = self.count_written.lock().unwrap_or_else(|e| e.into_inner());
        if written.is_none_or(|(n, _)| n != sent) {
            *written = Some((sent, tokio::time::Instant::now()));
        }
    }
}
