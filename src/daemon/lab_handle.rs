//! The simulated lab the daemon runs on, when it does: the real-time lab (its table
//! simulator behind a pty, its fault switches) or the virtual lab's world (the
//! simulated controller under the virtual clock). Neither on hardware.
//!
//! **Invariant:** at most one of the two is present, and neither with `[hardware]`;
//! the real-time lab's table simulator is stopped once, by `stop`.

use super::lock;
use crate::lab::SimLab;
use crate::lab::faults::LabFaults;
use crate::lab::virtual_lab::VirtualWorld;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};

pub struct LabHandle {
    /// The real-time simulated lab (taken at stop).
    sim: Mutex<Option<SimLab>>,
    /// The virtual lab's world (the simulated controller), under the virtual clock.
    virtual_world: Option<VirtualWorld>,
}

impl LabHandle {
    pub fn new(sim: Option<SimLab>, virtual_world: Option<VirtualWorld>) -> Self {
        debug_assert!(sim.is_none() || virtual_world.is_none());
        Self {
            sim: Mutex::new(sim),
            virtual_world,
        }
    }

    /// The real-time lab's fault switches.
    pub fn faults(&self) -> Option<Arc<LabFaults>> {
        lock(&self.sim).as_ref().map(|l| l.faults.clone())
    }

    /// The virtual lab's simulated controller (under the virtual clock only).
    pub fn virtual_world(&self) -> Option<&VirtualWorld> {
        self.virtual_world.as_ref()
    }

    /// The simulated table's line: the virtual lab's, or the real-time lab's pty;
    /// None on hardware.
    pub fn table_path(&self) -> Option<String> {
        if self.virtual_world.is_some() {
            return Some("virtual lab (in memory)".into());
        }
        lock(&self.sim).as_ref().map(|l| l.table_path.clone())
    }

    /// Times the simulated accelerometer held a stale table acceleration (0 without
    /// the real-time lab).
    pub fn underruns(&self) -> u64 {
        lock(&self.sim)
            .as_ref()
            .map_or(0, |l| l.underruns.load(Ordering::Relaxed))
    }

    /// Stops the real-time lab's table simulator (once; later calls do nothing).
    pub async fn stop(&self) {
        let lab = lock(&self.sim).take();
        if let Some(lab) = lab {
            let _ = tokio::task::spawn_blocking(move || lab.table.stop()).await;
        }
    }
}
