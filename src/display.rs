//! The display's decimation: samples into fixed bins of min, max and last, so that a
//! plot of a 5 kHz stream costs its viewer a bin per pixel column, not a sample —
//! and a spike between two drawn points still shows in the envelope. Sans-IO: the
//! web console feeds it the daemon's samples; a terminal chart can feed it its own.
//!
//! Bins are aligned on the sample sequence (bin `b` holds sequences `b·k … b·k+k−1`,
//! `k` samples per bin), so a viewer that receives the bins can account for every
//! sequence: a bin's `n` samples plus the sequences it lacks (`missing_in`) are
//! exactly the sequences since the previous bin.

/// One sample as the display sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Point {
    pub sequence: u64,
    pub t_s: f64,
    pub position_in: f64,
    /// The table encoder's reading beside it, when known.
    pub encoder_in: Option<f64>,
    /// 1-σ of `position_in`.
    pub sigma_in: f64,
    /// The caller's motion-state code (the API's `MotionState` number).
    pub state: i32,
}

/// Samples `first_sequence ..= last_sequence` (of which `n` arrived), reduced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bin {
    pub first_sequence: u64,
    pub last_sequence: u64,
    /// Samples in the bin (at most the bin's width; fewer where some were lost).
    pub n: u32,
    /// The last sample's time.
    pub t_s: f64,
    pub position_min_in: f64,
    pub position_max_in: f64,
    pub position_in: f64,
    /// The last encoder reading in the bin (`None`: no sample in it had one).
    pub encoder_in: Option<f64>,
    /// Position − encoder, per sample that had an encoder reading: min, max, last.
    pub error_min_in: Option<f64>,
    pub error_max_in: Option<f64>,
    pub error_in: Option<f64>,
    pub sigma_in: f64,
    /// The last sample's state, unless some sample in the bin was in `alert_state`
    /// (a degraded or fault state must not vanish in a bin of good samples).
    pub state: i32,
}

impl Bin {
    /// Sequences between `previous_last` (the last sequence of the bin before this
    /// one, as the viewer received it) and this bin's end that it did not get: lost by
    /// the DAS, or bins the viewer never received. `None` for the first bin.
    pub fn missing_since(&self, previous_last: Option<u64>) -> u64 {
        let span = match previous_last {
            Some(p) => self.last_sequence.saturating_sub(p),
            None => self.last_sequence - self.first_sequence + 1,
        };
        span.saturating_sub(self.n as u64)
    }
}

/// Reduces samples into bins of `k` consecutive sequences.
#[derive(Debug, Clone)]
pub struct Envelope {
    k: u64,
    alert_states: Vec<i32>,
    open: Option<(u64, Bin)>,
}

impl Envelope {
    /// Bins of `bin_s` at `rate_hz` (at least one sample each). A sample whose state is
    /// one of `alert_states` marks its whole bin with that state.
    pub fn new(bin_s: f64, rate_hz: f64, alert_states: &[i32]) -> Self {
        let k = (bin_s * rate_hz).round().max(1.0) as u64;
        Self {
            k,
            alert_states: alert_states.to_vec(),
            open: None,
        }
    }

    /// Samples per bin.
    pub fn width(&self) -> u64 {
        self.k
    }

    /// Adds one sample; returns the bin it closed (the previous one), if any. Samples
    /// must come in increasing sequence; an older one is ignored.
    pub fn push(&mut self, p: Point) -> Option<Bin> {
        let index = p.sequence / self.k;
        let error = p.encoder_in.map(|e| p.position_in - e);
        if let Some((open_index, bin)) = &mut self.open {
            if p.sequence <= bin.last_sequence {
                return None;
            }
            if index == *open_index {
                bin.last_sequence = p.sequence;
                bin.n += 1;
                bin.t_s = p.t_s;
                bin.position_min_in = bin.position_min_in.min(p.position_in);
                bin.position_max_in = bin.position_max_in.max(p.position_in);
                bin.position_in = p.position_in;
                if p.encoder_in.is_some() {
                    bin.encoder_in = p.encoder_in;
                }
                if let Some(e) = error {
                    bin.error_min_in = Some(bin.error_min_in.map_or(e, |m| m.min(e)));
                    bin.error_max_in = Some(bin.error_max_in.map_or(e, |m| m.max(e)));
                    bin.error_in = Some(e);
                }
                bin.sigma_in = p.sigma_in;
                if !self.alert_states.contains(&bin.state) || self.alert_states.contains(&p.state) {
                    bin.state = p.state;
                }
                return None;
            }
        }
        let fresh = Bin {
            first_sequence: p.sequence,
            last_sequence: p.sequence,
            n: 1,
            t_s: p.t_s,
            position_min_in: p.position_in,
            position_max_in: p.position_in,
            position_in: p.position_in,
            encoder_in: p.encoder_in,
            error_min_in: error,
            error_max_in: error,
            error_in: error,
            sigma_in: p.sigma_in,
            state: p.state,
        };
        self.open.replace((index, fresh)).map(|(_, b)| b)
    }

    /// The open bin, closed now (at the end of a stream).
    pub fn flush(&mut self) -> Option<Bin> {
        self.open.take().map(|(_, b)| b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(sequence: u64, position_in: f64, encoder_in: Option<f64>) -> Point {
        Point {
            sequence,
            t_s: sequence as f64 / 5000.0,
            position_in,
            encoder_in,
            sigma_in: 0.001,
            state: 1,
        }
    }

    #[test]
    fn a_bin_of_ten_ms_at_5_khz_holds_fifty_samples() {
        assert_eq!(Envelope::new(0.01, 5000.0, &[]).width(), 50);
        // A bin narrower than a sample still holds one.
        assert_eq!(Envelope::new(0.0001, 100.0, &[]).width(), 1);
    }

    #[test]
    fn a_spike_between_drawn_points_stays_in_the_envelope() {
        // 100 samples of a sine, one of them spiked: the bins' min/max equal the
        // extremes of their own samples, computed here directly.
        let mut env = Envelope::new(0.002, 5000.0, &[]); // 10 samples a bin
        let x: Vec<f64> = (0..100)
            .map(|i| (i as f64 * 0.1).sin() + if i == 37 { 5.0 } else { 0.0 })
            .collect();
        let mut bins = Vec::new();
        for (i, v) in x.iter().enumerate() {
            bins.extend(env.push(point(i as u64, *v, Some(0.0))));
        }
        bins.extend(env.flush());
        assert_eq!(bins.len(), 10);
        for (b, bin) in bins.iter().enumerate() {
            let own = &x[b * 10..b * 10 + 10];
            let max = own.iter().cloned().fold(f64::MIN, f64::max);
            let min = own.iter().cloned().fold(f64::MAX, f64::min);
            assert_eq!(bin.position_max_in, max);
            assert_eq!(bin.position_min_in, min);
            assert_eq!(bin.position_in, own[9]);
            assert_eq!(bin.error_max_in, Some(max));
            assert_eq!(bin.n, 10);
        }
        assert_eq!(bins[3].position_max_in, x[37]);
    }

    #[test]
    fn the_error_is_position_minus_encoder_only_where_the_encoder_is_known() {
        let mut env = Envelope::new(0.001, 5000.0, &[]); // 5 a bin
        for (s, p, e) in [
            (0, 1.0, None),
            (1, 1.5, Some(1.25)),
            (2, 2.0, None),
            (3, 0.5, Some(1.0)),
            (4, 0.7, None),
        ] {
            assert_eq!(env.push(point(s, p, e)), None);
        }
        let b = env.flush().unwrap();
        assert_eq!(b.error_min_in, Some(0.5 - 1.0));
        assert_eq!(b.error_max_in, Some(1.5 - 1.25));
        assert_eq!(b.error_in, Some(0.5 - 1.0));
        assert_eq!(b.encoder_in, Some(1.0));
        let mut env = Envelope::new(0.001, 5000.0, &[]);
        env.push(point(0, 1.0, None));
        let b = env.flush().unwrap();
        assert_eq!(
            (b.encoder_in, b.error_in, b.error_min_in),
            (None, None, None)
        );
    }

    #[test]
    fn every_sequence_is_accounted_for_across_losses_and_skipped_bins() {
        // Sequences 0..1000 with some lost (a whole bin among them) and a viewer that
        // skips two bins: n + missing over the bins it receives = the span it covers.
        let lost = |s: u64| (s % 97 == 5) || (200..260).contains(&s);
        let mut env = Envelope::new(0.01, 5000.0, &[]); // 50 a bin
        let mut bins = Vec::new();
        for s in (0..1000).filter(|s| !lost(*s)) {
            bins.extend(env.push(point(s, 0.0, None)));
        }
        bins.extend(env.flush());
        assert_eq!(bins.len(), 20 - 1, "bin 4 (200..250) had no sample");
        let received: Vec<&Bin> = bins
            .iter()
            .enumerate()
            .filter(|(i, _)| *i != 7 && *i != 8)
            .map(|(_, b)| b)
            .collect();
        let mut previous = None;
        let mut accounted = 0;
        for b in &received {
            accounted += b.n as u64 + b.missing_since(previous);
            previous = Some(b.last_sequence);
        }
        let first = received[0].first_sequence;
        let last = received.last().unwrap().last_sequence;
        assert_eq!(accounted, last - first + 1);
        let lost_total = (first..=last).filter(|s| lost(*s)).count() as u64;
        let skipped: u64 = bins[7].n as u64 + bins[8].n as u64;
        let missing: u64 = {
            let mut p = None;
            received
                .iter()
                .map(|b| {
                    let m = b.missing_since(p);
                    p = Some(b.last_sequence);
                    m
                })
                .sum()
        };
        assert_eq!(missing, lost_total + skipped);
    }

    #[test]
    fn a_degraded_sample_marks_its_bin() {
        const DEGRADED: i32 = 5;
        let mut env = Envelope::new(0.001, 5000.0, &[DEGRADED]);
        for s in 0..5 {
            let mut p = point(s, 0.0, None);
            if s == 2 {
                p.state = DEGRADED;
            }
            env.push(p);
        }
        assert_eq!(env.flush().unwrap().state, DEGRADED);
        // Without the alert, the last sample's state.
        let mut env = Envelope::new(0.001, 5000.0, &[]);
        for s in 0..5 {
            let mut p = point(s, 0.0, None);
            if s == 2 {
                p.state = DEGRADED;
            }
            env.push(p);
        }
        assert_eq!(env.flush().unwrap().state, 1);
    }

    #[test]
    fn an_old_or_repeated_sample_is_ignored() {
        let mut env = Envelope::new(0.001, 5000.0, &[]);
        env.push(point(3, 1.0, None));
        assert_eq!(env.push(point(3, 9.0, None)), None);
        assert_eq!(env.push(point(2, 9.0, None)), None);
        let b = env.flush().unwrap();
        assert_eq!((b.n, b.position_max_in), (1, 1.0));
    }
}
