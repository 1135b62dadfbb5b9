//! The engine's time base: each DAS sample's (index, time) as the engine's sequence
//! and sample time, and the samples lost before it.
//!
//! A DAS reconfigured to a new rate, or restarted (an ADC calibration, a SCAL), may
//! count its samples and time from 0 again; its sample clock stood still meanwhile, so
//! nothing was lost. [`TimeBase::rebase`] arms the offsets the next sample sets, so it
//! follows the last by one period (sequence + 1, time + one new period). A DAS that
//! went on counting gets zero offsets.
//!
//! Invariant: sequence and time go on across every rebase; a gap is only an index
//! beyond the next expected one (a rebase is never a gap).

use crate::das::Sample;

/// Where a sample falls on the engine's time base.
#[derive(Debug, Clone, Copy)]
pub(super) struct Placed {
    /// The engine's sample time (s).
    pub(super) t_s: f64,
    /// The engine's sequence number.
    pub(super) index: u64,
    /// Samples lost just before this one.
    pub(super) gap: u64,
}

#[derive(Debug, Clone, Copy, Default)]
pub(super) struct TimeBase {
    /// The sequence the next sample should have (None before the first).
    next_index: Option<u64>,
    /// Armed by [`TimeBase::rebase`]: the next sample sets the offsets.
    rebase: bool,
    last_t_s: Option<f64>,
    time_offset_s: f64,
    index_offset: u64,
}

impl TimeBase {
    /// The next sample follows the last by one period of `dt` whatever the DAS counts.
    pub(super) fn rebase(&mut self) {
        self.rebase = true;
    }

    /// Places `s`, one sample period `dt` after the last if a rebase is armed.
    pub(super) fn place(&mut self, s: &Sample, dt: f64) -> Placed {
        if std::mem::take(&mut self.rebase) {
            if let (Some(last_t), Some(next)) = (self.last_t_s, self.next_index) {
                self.time_offset_s = last_t + dt - s.time_s;
                self.index_offset = next.wrapping_sub(s.index);
            }
        }
        let t = s.time_s + self.time_offset_s;
        let index = s.index.wrapping_add(self.index_offset);
        self.last_t_s = Some(t);
        let gap = match self.next_index {
            Some(n) if index > n => index - n,
            _ => 0,
        };
        self.next_index = Some(index + 1);
        Placed { t_s: t, index, gap }
    }
}
