//! The engine's answers: an [`Event`] per command that asks for one (ZUPT done,
//! position set, reset), carried out on the samples that follow.
//!
//! Invariant: the [`EventQueue`] is a fixed ring of [`EVENT_QUEUE`] events; each
//! sample carries at most one (the oldest waiting); full, it drops the oldest (its
//! caller times out rather than the engine blocking) — it never allocates or blocks.

/// Something that happened on this sample, for whoever asked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    ZuptDone {
        id: u64,
        bias_g: f64,
        /// Subtracted from the position.
        correction_in: f64,
        samples: u32,
        /// V: the velocity error the ZUPT found (and removed).
        velocity_error_in_s: f64,
        /// T: the interval the model was applied to.
        elapsed_s: f64,
    },
    PositionSet {
        id: u64,
    },
    Reset {
        id: u64,
    },
}

impl Event {
    /// The id of the command this answers.
    pub fn id(&self) -> u64 {
        match *self {
            Event::ZuptDone { id, .. } | Event::PositionSet { id } | Event::Reset { id } => id,
        }
    }
}

/// Events waiting for a sample to carry them (one per sample), fixed capacity.
pub(super) const EVENT_QUEUE: usize = 32;

#[derive(Clone, Copy)]
pub(super) struct EventQueue {
    items: [Option<Event>; EVENT_QUEUE],
    head: usize,
    len: usize,
}

impl EventQueue {
    pub(super) fn new() -> Self {
        Self {
            items: [None; EVENT_QUEUE],
            head: 0,
            len: 0,
        }
    }

    /// When full, the oldest is dropped (its caller times out rather than the engine
    /// blocking).
    pub(super) fn push(&mut self, e: Event) {
        if self.len == EVENT_QUEUE {
            self.head = (self.head + 1) % EVENT_QUEUE;
            self.len -= 1;
        }
        self.items[(self.head + self.len) % EVENT_QUEUE] = Some(e);
        self.len += 1;
    }

    pub(super) fn pop(&mut self) -> Option<Event> {
        if self.len == 0 {
            return None;
        }
        let e = self.items[self.head].take();
        self.head = (self.head + 1) % EVENT_QUEUE;
        self.len -= 1;
        e
    }
}
