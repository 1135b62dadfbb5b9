//! The table driver's time, injected: [`WallClock`] on a real line (an `Instant` and
//! `thread::sleep`, as the driver always waited), [`VirtualClock`] in the virtual lab
//! (a wait advances it at once; nothing reads the wall clock).
//!
//! Invariant: the driver reads time and waits only through its [`DriverClock`]. Its
//! times are durations since the clock's own origin, so the same deadline arithmetic
//! runs on either.

use std::time::{Duration, Instant};

/// How the driver tells time and waits.
pub trait DriverClock: Send {
    /// Time since this clock's origin.
    fn now(&self) -> Duration;
    /// Waits `d` (a resynchronisation's backoff, a status poll's interval).
    fn sleep(&mut self, d: Duration);
    /// A read whose timeout was set to `timeout` came back without data. On a real
    /// line the read itself blocked (or was interrupted): time passed by itself. A
    /// virtual line never blocks — nothing arrives until the lab is stepped — so the
    /// read stands for the whole timeout.
    fn read_found_nothing(&mut self, timeout: Duration);
}

/// The wall clock: the driver over a serial port, a pty or the in-memory pipe.
#[derive(Debug, Clone, Copy)]
pub struct WallClock {
    origin: Instant,
}

impl Default for WallClock {
    fn default() -> Self {
        Self {
            origin: Instant::now(),
        }
    }
}

impl DriverClock for WallClock {
    fn now(&self) -> Duration {
        self.origin.elapsed()
    }
    fn sleep(&mut self, d: Duration) {
        std::thread::sleep(d);
    }
    fn read_found_nothing(&mut self, _timeout: Duration) {}
}

/// The virtual lab's driver clock: time is what the driver has waited. A wait
/// (sleep, or a read that found nothing) advances it by exactly its length and
/// returns at once. The lab's own time — the DAS's sample clock, which steps the
/// controller — is not moved by it: waiting in the lab is stepping
/// (`VirtualLab::wait_for_table`), and the line answers within the write or never.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct VirtualClock {
    now: Duration,
}

impl DriverClock for VirtualClock {
    fn now(&self) -> Duration {
        self.now
    }
    fn sleep(&mut self, d: Duration) {
        self.now += d;
    }
    fn read_found_nothing(&mut self, timeout: Duration) {
        self.now += timeout;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_virtual_clock_moves_by_exactly_what_was_waited() {
        let mut c = VirtualClock::default();
        assert_eq!(c.now(), Duration::ZERO);
        c.sleep(Duration::from_millis(5));
        c.read_found_nothing(Duration::from_millis(250));
        c.sleep(Duration::ZERO);
        assert_eq!(c.now(), Duration::from_millis(255));
    }

    #[test]
    fn the_wall_clock_sleeps_for_real() {
        let mut c = WallClock::default();
        let t0 = c.now();
        c.sleep(Duration::from_millis(2));
        assert!(c.now() - t0 >= Duration::from_millis(2));
        // A read that found nothing has already waited: no more time is added.
        let t1 = c.now();
        c.read_found_nothing(Duration::from_secs(3600));
        assert!(c.now() - t1 < Duration::from_secs(1));
    }
}
