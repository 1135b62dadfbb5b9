//! Following the converters' own clock. The AD1170 pair converts on its counter's
//! triggers, which run on the card's crystal; the host's clock is another crystal,
//! tens of ppm away. A reader that schedules its wake-ups on the host's clock from
//! the first sample drifts against the card: woken earlier and earlier it waits in
//! the read for a result not yet there (a second exposure to wake-up latency), or
//! later and later it slides out of the ≈1 ms read window and reads the next result
//! of the same converter under the old one's number. At 50 ppm that is 1 ms in 20 s.
//!
//! [`TriggerClock`] keeps, in the host's time, where the next unread result's
//! trigger was and so when that result is ready, and locks it to the counter after
//! every read: the latched count says how long ago the last trigger was, which
//! fixes the trigger lattice's phase; the prediction (one estimated period on)
//! picks which lattice point is the next result's. Sans-IO: the caller reads the
//! host clock around each latch and hands both in; times are seconds from any
//! epoch the caller keeps.
//!
//! Invariants: `next_ready_s` only moves by whole estimated periods or by a lock
//! correction smaller than a quarter period; a latch whose host bracket is wider
//! than [`MAX_LATCH_BRACKET_S`] (the reader was preempted around it), or which
//! would move the lattice by a quarter period or more, is refused and counted, and
//! the prediction stands.

use super::TriggerPhase;

/// A latch whose host-time bracket is wider than this says nothing precise about
/// when it happened: it is refused.
pub const MAX_LATCH_BRACKET_S: f64 = 20e-6;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TriggerClock {
    nominal_period_s: f64,
    ready_after_trigger_s: f64,
    /// Host time of the first trigger locked to: the lattice's origin.
    origin_s: f64,
    /// The next unread result's trigger: its count from the origin and its host time.
    next_trigger: u64,
    next_trigger_s: f64,
    refused: u64,
}

impl TriggerClock {
    /// Locks on after the first read (sample 0, read as soon as it was ready) and a
    /// latch inside `latch` (host times before and after) reading `phase`. Sample
    /// 0's result is ready `ready_after_trigger_s` (more than one period) after its
    /// trigger, so by then the next trigger — the next result's — has fired, and
    /// the one after it, which would clear sample 0's result, has not: the last
    /// trigger the latch counts from is the next result's. `None` when the latch
    /// came too late to be sure of that (the reader was descheduled between the read
    /// and the latch: `read_done_s`, the host time the read returned, is more than a
    /// quarter of the read window before the latch); read again and retry.
    pub fn after_first_read(
        read_done_s: f64,
        latch: (f64, f64),
        phase: &TriggerPhase,
        read_window_s: f64,
    ) -> Option<Self> {
        let (a, b) = latch;
        if !(b >= a && b - a <= MAX_LATCH_BRACKET_S && a - read_done_s <= read_window_s / 4.0) {
            return None;
        }
        let trigger_s = (a + b) / 2.0 - phase.since_trigger_s;
        Some(Self {
            nominal_period_s: phase.period_s,
            ready_after_trigger_s: phase.ready_after_trigger_s,
            origin_s: trigger_s,
            next_trigger: 0,
            next_trigger_s: trigger_s,
            refused: 0,
        })
    }

    /// When the next unread result is ready (host time).
    pub fn next_ready_s(&self) -> f64 {
        self.next_trigger_s + self.ready_after_trigger_s
    }

    /// The triggers' period measured on the host's clock: from the origin to the
    /// next result's trigger; the nominal period until 100 periods are spanned (a µs
    /// of latch error over 100 periods at 300 Hz is 3 ppm).
    pub fn period_s(&self) -> f64 {
        if self.next_trigger >= 100 {
            (self.next_trigger_s - self.origin_s) / self.next_trigger as f64
        } else {
            self.nominal_period_s
        }
    }

    /// The card's counter clock against the host's, in ppm (positive: the card runs
    /// fast, its triggers come sooner than the nominal period says).
    pub fn card_ppm(&self) -> f64 {
        (self.nominal_period_s / self.period_s() - 1.0) * 1e6
    }

    /// Latches refused so far.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// `n` results were read or lost: the next unread one is `n` triggers on.
    pub fn advance(&mut self, n: u64) {
        let p = self.period_s();
        self.next_trigger += n;
        self.next_trigger_s += n as f64 * p;
    }

    /// A latch inside `latch` (host times) read `phase`: the next result's trigger
    /// is put on the lattice point nearest its prediction. Returns whether the
    /// latch was used.
    pub fn observe(&mut self, latch: (f64, f64), phase: &TriggerPhase) -> bool {
        let (a, b) = latch;
        let p = self.period_s();
        if !(b >= a && b - a <= MAX_LATCH_BRACKET_S) || !phase.since_trigger_s.is_finite() {
            self.refused += 1;
            return false;
        }
        let lattice = (a + b) / 2.0 - phase.since_trigger_s;
        let j = ((self.next_trigger_s - lattice) / p).round();
        let measured = lattice + j * p;
        if (measured - self.next_trigger_s).abs() >= p / 4.0 {
            self.refused += 1;
            return false;
        }
        self.next_trigger_s = measured;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // A card whose triggers come every `true_p` from `c` (host time); the latch at
    // host time t reads t − (the last trigger), quantised to the 2 MHz count.
    fn phase_at(t: f64, c: f64, true_p: f64, nominal_p: f64) -> TriggerPhase {
        let since = (t - c).rem_euclid(true_p);
        TriggerPhase {
            since_trigger_s: (since * 2e6).floor() / 2e6,
            period_s: nominal_p,
            ready_after_trigger_s: 5.65e-3,
        }
    }

    #[test]
    fn the_lock_starts_at_the_trigger_after_the_first_result() {
        // Triggers every p from c; sample 0 (trigger at c) is ready 5.65 ms later,
        // read 30 µs after that, latched 2 µs later: the next result is the trigger
        // at c + p, ready at c + p + 5.65 ms.
        let p = 1.0 / 300.03;
        let c = 1.000_012_3;
        let done = c + 5.65e-3 + 30e-6;
        let t = done + 2e-6;
        let ph = phase_at(t, c, p, p);
        let k = TriggerClock::after_first_read(done, (t, t + 1e-6), &ph, 1e-3).unwrap();
        assert!((k.next_ready_s() - (c + p + 5.65e-3)).abs() < 2e-6);
        // Descheduled for 0.4 ms between the read and the latch (more than a
        // quarter of the 1 ms window): the lock refuses to guess.
        let t = done + 0.4e-3;
        let ph = phase_at(t, c, p, p);
        assert!(TriggerClock::after_first_read(done, (t, t), &ph, 1e-3).is_none());
    }

    /// A clock locked on at sample 0, triggers every `true_p` from `c`.
    fn locked(c: f64, true_p: f64, nominal: f64) -> TriggerClock {
        let t = c + 5.65e-3 + 20e-6;
        TriggerClock::after_first_read(t, (t, t + 1e-6), &phase_at(t, c, true_p, nominal), 1e-3)
            .unwrap()
    }

    #[test]
    fn a_fast_or_slow_crystal_is_followed_and_measured() {
        // ±100 ppm: after 10⁵ triggers (5.6 min) the host's nominal schedule would be
        // 100e-6 × 10⁵ × 3.33 ms = 33 ms off; the locked one stays within the count's
        // 0.5 µs and a µs of bracket, and the rate it measures is the crystal's.
        let nominal = 1.0 / 300.03;
        for ppm in [100.0, -100.0] {
            let true_p = nominal / (1.0 + ppm * 1e-6);
            let c = 0.25;
            let mut k = locked(c, true_p, nominal);
            for n in 1..=100_000u64 {
                let truth = c + n as f64 * true_p + 5.65e-3;
                assert!((k.next_ready_s() - truth).abs() < 2e-6, "{ppm} ppm, {n}");
                // Read at the ready time plus 40 µs, latched 1 µs later.
                let t = truth + 41e-6;
                k.advance(1);
                assert!(k.observe((t, t + 1e-6), &phase_at(t, c, true_p, nominal)));
            }
            assert!((k.card_ppm() - ppm).abs() < 0.1, "{}", k.card_ppm());
            assert_eq!(k.refused(), 0);
        }
    }

    #[test]
    fn a_preempted_latch_is_refused_and_the_prediction_stands() {
        let p = 1.0 / 300.03;
        let mut k = locked(0.0, p, p);
        let before = k.next_ready_s();
        // A 2 ms bracket: the thread was descheduled around the latch.
        assert!(!k.observe((7e-3, 9e-3), &phase_at(8e-3, 0.0, p, p)));
        // A phase a third of a period off the prediction: a corrupt count.
        let t = 9.1e-3;
        let mut bad = phase_at(t, 0.0, p, p);
        bad.since_trigger_s = (bad.since_trigger_s + p / 3.0) % p;
        assert!(!k.observe((t, t), &bad));
        assert_eq!(k.refused(), 2);
        assert_eq!(k.next_ready_s(), before);
    }

    #[test]
    fn lost_results_move_the_schedule_by_whole_periods() {
        // Three results lost to a late wake-up: the next one is the fourth trigger's.
        let p = 1.0 / 300.03;
        let mut k = locked(0.0, p, p);
        k.advance(3);
        assert!((k.next_ready_s() - (4.0 * p + 5.65e-3)).abs() < 2e-6);
    }
}
