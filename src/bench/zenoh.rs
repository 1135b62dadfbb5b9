//! `iarctl bench zenoh`'s instruments: what one subscriber process saw ([`Tally`] →
//! [`Summary`], one JSON line), the pooled figures of N of them, the process's CPU
//! time, and a fleet of subscriber processes run over one measured window
//! ([`Fleet`]). Both the Zenoh subscriber (`iarctl zenoh sub --latency`) and its gRPC
//! baseline (`iarctl zenoh grpc-sub`) report through [`Tally`], so the two are counted
//! the same way.
//!
//! This module reads the clock on purpose: it is the measuring instrument.

use crate::grpc::pb;
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The line a subscriber prints on stderr once it is subscribed.
pub const SUBSCRIBED: &str = "subscribed";

/// Now, Unix nanoseconds (the clock `wall_time_unix_ns` is read from).
pub fn unix_now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

/// A latency in µs to its histogram bucket: exact to 1 µs below 1 ms, then to three
/// significant digits (≤ 0.5 % off), so that N processes' histograms merge exactly.
pub fn bucket_us(us: f64) -> u64 {
    let us = us.max(0.0);
    if us < 1000.0 {
        return us.round() as u64;
    }
    let step = 10f64.powi(us.log10().floor() as i32 - 2);
    ((us / step).round() * step) as u64
}

/// What one subscriber saw of the position channel.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Summary {
    /// Messages (batches) received.
    pub batches: u64,
    /// Samples received.
    pub samples: u64,
    /// The batches' `gap_count`s summed: samples the daemon's sink lagged by.
    pub gap_count: u64,
    /// Sequence numbers missing between consecutive received samples (lost on the
    /// way, or counted in `gap_count`).
    pub jumps: u64,
    pub first_sequence: Option<u64>,
    pub last_sequence: Option<u64>,
    /// now − `wall_time_unix_ns` per sample, µs: bucket (`bucket_us`) → count.
    pub latency_us: BTreeMap<u64, u64>,
}

impl Summary {
    /// The `p` quantile (0–1) of the latency, µs (`None` with no sample).
    pub fn quantile_us(&self, p: f64) -> Option<u64> {
        let n: u64 = self.latency_us.values().sum();
        if n == 0 {
            return None;
        }
        let rank = ((p * n as f64).ceil() as u64).clamp(1, n);
        let mut seen = 0;
        for (&b, &c) in &self.latency_us {
            seen += c;
            if seen >= rank {
                return Some(b);
            }
        }
        self.latency_us.keys().last().copied()
    }

    /// Another subscriber's, pooled (histograms and counts added; the sequences span).
    pub fn absorb(&mut self, o: &Summary) {
        self.batches += o.batches;
        self.samples += o.samples;
        self.gap_count += o.gap_count;
        self.jumps += o.jumps;
        for (&b, &c) in &o.latency_us {
            *self.latency_us.entry(b).or_default() += c;
        }
        self.first_sequence = match (self.first_sequence, o.first_sequence) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        };
        self.last_sequence = self.last_sequence.max(o.last_sequence);
    }
}

/// Counts batches as they arrive.
#[derive(Debug, Default)]
pub struct Tally {
    pub s: Summary,
}

impl Tally {
    /// A batch received at `now_unix_ns`.
    pub fn batch(&mut self, b: &pb::PositionBatch, now_unix_ns: i64) {
        self.s.batches += 1;
        self.s.gap_count += b.gap_count;
        for x in &b.samples {
            self.s.samples += 1;
            let us = (now_unix_ns - x.wall_time_unix_ns) as f64 / 1e3;
            *self.s.latency_us.entry(bucket_us(us)).or_default() += 1;
            if let Some(p) = self.s.last_sequence {
                self.s.jumps += x.sequence.saturating_sub(p + 1);
            }
            self.s.first_sequence.get_or_insert(x.sequence);
            self.s.last_sequence = Some(x.sequence);
        }
    }
}

/// This process's CPU time (user + system), seconds, from `/proc/self/stat`.
pub fn cpu_seconds() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the command name, which is in parentheses and may hold spaces.
    let rest = &text[text.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the line (11 and 12 after the name).
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    // SAFETY: sysconf reads a constant.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    (hz > 0.0).then(|| ticks / hz)
}

/// N subscriber processes, each told to stop by its standard input closing.
pub struct Fleet {
    children: Vec<(Child, std::thread::JoinHandle<()>)>,
    subscribed: std::sync::mpsc::Receiver<()>,
    pub started: usize,
}

impl Fleet {
    /// `n` processes of `cmd()` (stdin, stdout piped; stderr read for `SUBSCRIBED`,
    /// the rest passed on).
    pub fn spawn(n: usize, mut cmd: impl FnMut() -> Command) -> std::io::Result<Self> {
        let (tx, subscribed) = std::sync::mpsc::channel();
        let mut children = Vec::new();
        for _ in 0..n {
            let mut child = cmd()
                .stdin(Stdio::piped())
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()?;
            let err = child.stderr.take().expect("piped");
            let tx = tx.clone();
            let t = std::thread::spawn(move || {
                for line in BufReader::new(err).lines().map_while(Result::ok) {
                    if line.trim() == SUBSCRIBED {
                        let _ = tx.send(());
                    } else if line.starts_with("error") || line.starts_with("warning") {
                        // (Its summary line is on stdout too: not repeated.)
                        eprintln!("  subscriber: {line}");
                    }
                }
            });
            children.push((child, t));
        }
        Ok(Self {
            started: children.len(),
            children,
            subscribed,
        })
    }

    /// Until every process said it is subscribed or `timeout` passed; how many did.
    pub fn wait_subscribed(&self, timeout: Duration) -> usize {
        let end = Instant::now() + timeout;
        let mut k = 0;
        while k < self.started {
            let left = end.saturating_duration_since(Instant::now());
            match self.subscribed.recv_timeout(left) {
                Ok(()) => k += 1,
                Err(_) => break,
            }
        }
        k
    }

    /// Closes every process's standard input (the signal to stop and report), then
    /// collects each one's last stdout line as a [`Summary`]; `None` for a process
    /// that reported none.
    pub fn finish(self) -> Vec<Option<Summary>> {
        let mut children = self.children;
        for (c, _) in children.iter_mut() {
            if let Some(mut i) = c.stdin.take() {
                let _ = i.flush();
            }
        }
        children
            .into_iter()
            .map(|(c, t)| {
                let out = c.wait_with_output().ok()?;
                let _ = t.join();
                let text = String::from_utf8_lossy(&out.stdout);
                serde_json::from_str(text.lines().last()?).ok()
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(sequence: u64, wall_time_unix_ns: i64) -> pb::PositionSample {
        pb::PositionSample {
            sequence,
            wall_time_unix_ns,
            ..Default::default()
        }
    }

    /// received + gap_count + jumps = last − first + 1 when every missing sequence is
    /// either counted by the daemon or skipped on the way.
    #[test]
    fn the_tally_accounts_every_sequence() {
        let mut t = Tally::default();
        let b1 = pb::PositionBatch {
            samples: vec![sample(10, 0), sample(11, 0)],
            gap_count: 0,
        };
        // 12, 13 lagged in the daemon (gap_count 2); 16 lost on the way (jump of 1,
        // plus the 2 counted ones also show as a jump of the sequence).
        let b2 = pb::PositionBatch {
            samples: vec![sample(14, 0), sample(15, 0), sample(17, 0)],
            gap_count: 2,
        };
        t.batch(&b1, 1_000);
        t.batch(&b2, 1_000);
        let s = &t.s;
        assert_eq!((s.samples, s.batches, s.gap_count), (5, 2, 2));
        // Missing sequences: 12, 13, 16 → 3 jumps; 17 − 10 + 1 = 8 = 5 received + 3.
        assert_eq!(s.jumps, 3);
        assert_eq!(s.samples + s.jumps, 17 - 10 + 1);
        assert_eq!((s.first_sequence, s.last_sequence), (Some(10), Some(17)));
    }

    #[test]
    fn quantiles_come_from_the_merged_histogram() {
        let mut a = Summary::default();
        let mut b = Summary::default();
        // 1..=100 µs split over two subscribers: p50 = 50, p99 = 99 (ceil rank).
        for us in 1..=50u64 {
            a.latency_us.insert(us, 1);
        }
        for us in 51..=100u64 {
            b.latency_us.insert(us, 1);
        }
        a.absorb(&b);
        assert_eq!(a.quantile_us(0.5), Some(50));
        assert_eq!(a.quantile_us(0.99), Some(99));
        assert_eq!(Summary::default().quantile_us(0.5), None);
    }

    #[test]
    fn buckets_are_exact_below_a_millisecond_then_three_digits() {
        assert_eq!(bucket_us(37.4), 37);
        assert_eq!(bucket_us(999.4), 999);
        assert_eq!(bucket_us(12_345.0), 12_300);
        assert_eq!(bucket_us(1_004.0), 1_000);
        assert_eq!(bucket_us(-3.0), 0);
    }

    /// The /proc figure against the kernel's own thread CPU clock: 0.3 s of this
    /// thread's CPU (however long that takes on a shared machine) shows as at least
    /// 0.3 s less two 10 ms ticks of rounding.
    #[test]
    fn cpu_time_grows_with_work() {
        fn thread_cpu_s() -> f64 {
            let mut ts = libc::timespec {
                tv_sec: 0,
                tv_nsec: 0,
            };
            // SAFETY: clock_gettime writes one timespec.
            unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
            ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
        }
        let a = cpu_seconds().unwrap();
        let t0 = thread_cpu_s();
        let mut x = 0u64;
        while thread_cpu_s() - t0 < 0.3 {
            x = std::hint::black_box(x.wrapping_add(1));
        }
        let b = cpu_seconds().unwrap();
        assert!(b - a >= 0.3 - 0.02, "{a} → {b}");
    }
}
