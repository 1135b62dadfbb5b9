//! The serial line's character timing, sans-IO: at 9600 baud 7E2 every character
//! takes 11 bits = 1.146 ms in each direction. Time is passed in.

use std::collections::VecDeque;

/// Delays bytes as a serial line of `char_time_s` per character would.
#[derive(Debug, Clone)]
pub struct LinkTiming {
    char_time_s: f64,
    /// Bytes in flight, each with the time its last bit arrives.
    inbound: VecDeque<(f64, u8)>,
    outbound: VecDeque<(f64, u8)>,
    in_free_s: f64,
    out_free_s: f64,
}

impl LinkTiming {
    /// `char_time_s = 0` passes bytes straight through.
    pub fn new(char_time_s: f64) -> Self {
        Self {
            char_time_s,
            inbound: VecDeque::new(),
            outbound: VecDeque::new(),
            in_free_s: f64::NEG_INFINITY,
            out_free_s: f64::NEG_INFINITY,
        }
    }

    fn schedule(q: &mut VecDeque<(f64, u8)>, free: &mut f64, ct: f64, now: f64, bytes: &[u8]) {
        for &b in bytes {
            let done = free.max(now) + ct;
            *free = done;
            q.push_back((done, b));
        }
    }

    fn due(q: &mut VecDeque<(f64, u8)>, now: f64) -> Vec<u8> {
        let mut out = Vec::new();
        while q.front().is_some_and(|(t, _)| *t <= now) {
            out.extend(q.pop_front().map(|(_, b)| b));
        }
        out
    }

    /// Bytes the far end has started sending at `now`.
    pub fn send_in(&mut self, now_s: f64, bytes: &[u8]) {
        Self::schedule(
            &mut self.inbound,
            &mut self.in_free_s,
            self.char_time_s,
            now_s,
            bytes,
        );
    }

    /// Bytes this end has started sending at `now`.
    pub fn send_out(&mut self, now_s: f64, bytes: &[u8]) {
        Self::schedule(
            &mut self.outbound,
            &mut self.out_free_s,
            self.char_time_s,
            now_s,
            bytes,
        );
    }

    /// Inbound bytes fully received by `now`.
    pub fn received(&mut self, now_s: f64) -> Vec<u8> {
        Self::due(&mut self.inbound, now_s)
    }

    /// Outbound bytes fully sent by `now`.
    pub fn sent(&mut self, now_s: f64) -> Vec<u8> {
        Self::due(&mut self.outbound, now_s)
    }

    /// The next time a byte completes, if any are in flight.
    pub fn next_event_s(&self) -> Option<f64> {
        let a = self.inbound.front().map(|x| x.0);
        let b = self.outbound.front().map(|x| x.0);
        match (a, b) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::table::units::CHAR_TIME_S;

    #[test]
    fn a_position_query_takes_eight_character_times() {
        let mut l = LinkTiming::new(CHAR_TIME_S);
        l.send_in(0.0, b"Q");
        assert!(l.received(CHAR_TIME_S * 0.99).is_empty());
        assert_eq!(l.received(CHAR_TIME_S), b"Q");
        let t = CHAR_TIME_S;
        l.send_out(t, b"00000F\r");
        // Six of the seven characters are through after 6.5 character times.
        assert_eq!(l.sent(t + 6.5 * CHAR_TIME_S), b"00000F");
        assert_eq!(l.sent(t + 7.0 * CHAR_TIME_S + 1e-12), b"\r");
        // 1 + 7 characters at 11/9600 s each: 9.167 ms.
        assert!((8.0 * CHAR_TIME_S - 0.009_166_67).abs() < 1e-7);
    }

    #[test]
    fn zero_char_time_is_transparent() {
        let mut l = LinkTiming::new(0.0);
        l.send_in(5.0, b"AB");
        assert_eq!(l.received(5.0), b"AB");
        assert_eq!(l.next_event_s(), None);
    }
}
