//! One subscriber's batches: which samples go into each, which are skipped and
//! counted, and — for `SubscribePosition` — how many the client has asked for.
//!
//! `Batcher` is the policy, pure over a `Backlog` (the broadcast receiver, or a queue
//! in the tests); `Subscription` runs it on the daemon's broadcast; `pull` is the
//! demand-paced stream.
//!
//! Why pull. HTTP/2 flow control is the *receiver's*: what a server may have in
//! flight on a response stream is the client's window (tonic: 2 MiB per stream,
//! 5 MiB per connection), and the client's h2 releases it only as the application
//! reads — in half-window steps while the window is open. The server's own
//! `initial_*_window_size` settings bound what the *client* sends. hyper polls a
//! response body again as soon as the previous chunk is handed to h2, so "produce
//! when polled" means "produce while the client's window lasts": a subscriber reading
//! one message a second reads, one a second, what was sent up to 2 MiB ago (≈ 60 s of
//! 300 Hz samples), and nothing the server does with the push stream can make the
//! message the client reads next newer than the one already in its buffers. Freshness
//! needs the client's read to reach the server: in `SubscribePosition` the client says
//! how many batches it is ready for and the server builds each batch when it sends it
//! (latest-only: from the newest samples, the skipped ones counted).
//!
//! Memory. A pull subscriber owes at most `MAX_OWED_SAMPLES` samples' worth of
//! batches (or one batch, if a batch is larger), so what it can have sent and not
//! read is at most `MAX_OWED_SAMPLES × MAX_SAMPLE_BYTES` = 59 392 bytes — under the
//! 65 535-byte HTTP/2 default window, so flow control never blocks a pull stream
//! and its stall status can always be sent. The server holds one batch being built
//! (`batch_size × size_of::<Estimate>()`) and its broadcast cursor; the samples
//! themselves are in the daemon's shared ring (`stream.buffer_samples`), whoever
//! subscribes. A subscriber that asks for nothing for `stream.stall_s` is ended with
//! DEADLINE_EXCEEDED, which frees all of it.

use super::pb;
use crate::engine::Estimate;
use tokio::sync::broadcast;
use tonic::Status;

/// Samples a pull subscriber may be owed at once (in batches: this over the batch
/// size, at least one).
pub const MAX_OWED_SAMPLES: u32 = 512;

/// Pose samples a pull subscriber may be owed at once: a `PoseSample` encodes to at
/// most `MAX_POSE_SAMPLE_BYTES`, so 96 of them (62 208 bytes) stay under the 65 535-byte
/// HTTP/2 default window, as `MAX_OWED_SAMPLES` position samples do.
pub const MAX_OWED_POSE_SAMPLES: u32 = 96;

/// The largest a `PoseSample` can encode to inside a `PoseBatch`: 36 covariance
/// doubles packed (288, with tag and 2-byte length 291), three poses of 7 doubles
/// (63 + 2 each: 195), two vectors of 3 (27 + 2 each: 58), six joint angles packed
/// (48 + 2), three more doubles (27), a u64 and an i64 as 10-byte varints with tags
/// (22), the state (2), and the repeated field's tag and 2-byte length (3): 648.
/// Checked against prost in the tests.
pub const MAX_POSE_SAMPLE_BYTES: usize = 648;

/// The largest a `PositionSample` can encode to inside a `PositionBatch`: 10 doubles
/// with their 1-byte tags (90), a u64 and an i64 as 10-byte varints with tags (22),
/// the state enum (2), and the repeated field's tag and 1-byte length (2). Checked
/// against prost in the tests.
pub const MAX_SAMPLE_BYTES: usize = 116;

/// What one read of the backlog found.
#[derive(Debug, Clone, PartialEq)]
pub enum Next<T> {
    Sample(T),
    /// Samples overwritten before this subscriber read them.
    Lagged(u64),
    Empty,
    Closed,
}

/// Where a subscriber's samples wait: the broadcast receiver.
pub trait Backlog<T> {
    /// Samples waiting (as the receiver counts them).
    fn queued(&self) -> usize;
    fn try_next(&mut self) -> Next<T>;
}

impl<T: Clone> Backlog<T> for broadcast::Receiver<T> {
    fn queued(&self) -> usize {
        self.len()
    }
    fn try_next(&mut self) -> Next<T> {
        use broadcast::error::TryRecvError;
        match self.try_recv() {
            Ok(e) => Next::Sample(e),
            Err(TryRecvError::Lagged(n)) => Next::Lagged(n),
            Err(TryRecvError::Empty) => Next::Empty,
            Err(TryRecvError::Closed) => Next::Closed,
        }
    }
}

/// A subscriber's options.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Policy {
    /// Samples per batch, ≥ 1.
    pub batch: usize,
    /// Decimation: at least this much sample time between samples sent (0: all).
    pub min_dt_s: f64,
    /// Every sample while the ring lasts; else latest-only.
    pub lossless: bool,
}

/// How a fill from the backlog ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fill {
    /// The batch is full.
    Full,
    /// The backlog ran dry first: wait for the next sample.
    Dry,
    /// The daemon is shutting down.
    Closed,
}

/// One subscriber's decimation, skipping and gap count. Gaps are samples this
/// subscriber did not receive: overwritten in the ring (`Lagged`) or, latest-only,
/// skipped for newer ones. Decimated samples are not gaps (the client asked).
#[derive(Debug, Clone)]
pub struct Batcher {
    policy: Policy,
    next_t: f64,
    gap: u64,
}

impl Batcher {
    pub fn new(policy: Policy) -> Self {
        Self {
            policy: Policy {
                batch: policy.batch.max(1),
                ..policy
            },
            next_t: f64::NEG_INFINITY,
            gap: 0,
        }
    }

    pub fn policy(&self) -> Policy {
        self.policy
    }

    /// Before a batch's first sample: latest-only drops all but the newest batch's
    /// worth of what is queued, counting each. `false` when the backlog closed.
    pub fn skip_to_newest<T>(&mut self, src: &mut impl Backlog<T>) -> bool {
        if self.policy.lossless {
            return true;
        }
        while src.queued() > self.policy.batch {
            match src.try_next() {
                Next::Sample(_) => self.gap += 1,
                Next::Lagged(n) => self.gap += n,
                Next::Empty => break,
                Next::Closed => return false,
            }
        }
        true
    }

    /// Whether a sample taken at `t_s` (sample clock) goes into the batch.
    pub fn admit(&mut self, t_s: f64) -> bool {
        if self.policy.min_dt_s <= 0.0 {
            return true;
        }
        if t_s + 1e-9 < self.next_t {
            return false; // decimated, as asked
        }
        self.next_t = if self.next_t.is_finite() {
            self.next_t + self.policy.min_dt_s
        } else {
            t_s + self.policy.min_dt_s
        };
        if self.next_t <= t_s {
            self.next_t = t_s + self.policy.min_dt_s;
        }
        true
    }

    pub fn lagged(&mut self, n: u64) {
        self.gap += n;
    }

    /// Fills `out` (up to the batch size) from what is queued, without waiting.
    pub fn fill<T>(
        &mut self,
        src: &mut impl Backlog<T>,
        out: &mut Vec<T>,
        time_s: impl Fn(&T) -> f64,
    ) -> Fill {
        while out.len() < self.policy.batch {
            if out.is_empty() && !self.skip_to_newest(src) {
                return Fill::Closed;
            }
            match src.try_next() {
                Next::Sample(e) => {
                    if self.admit(time_s(&e)) {
                        out.push(e);
                    }
                }
                Next::Lagged(n) => self.lagged(n),
                Next::Empty => return Fill::Dry,
                Next::Closed => return Fill::Closed,
            }
        }
        Fill::Full
    }

    /// The gaps since the previous batch (and zero from now).
    pub fn take_gap(&mut self) -> u64 {
        std::mem::take(&mut self.gap)
    }
}

/// A batch's worth of owed demand: `SubscribePosition`'s credit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Demand {
    owed: u32,
    cap: u32,
}

impl Demand {
    pub fn new(batch: usize) -> Self {
        Self::with_max_samples(batch, MAX_OWED_SAMPLES)
    }
    /// At most `max_samples` owed (in batches: at least one), for samples larger than
    /// a `PositionSample` (a `PoseSample`: `MAX_OWED_POSE_SAMPLES`).
    pub fn with_max_samples(batch: usize, max_samples: u32) -> Self {
        Self {
            owed: 0,
            cap: (max_samples / batch.max(1) as u32).max(1),
        }
    }
    pub fn owed(&self) -> u32 {
        self.owed
    }
    pub fn cap(&self) -> u32 {
        self.cap
    }
    /// The client is ready for `n` more batches.
    pub fn ask(&mut self, n: u32) -> Result<(), String> {
        match self.owed.checked_add(n) {
            Some(t) if t <= self.cap => {
                self.owed = t;
                Ok(())
            }
            _ => Err(format!(
                "batches {n}: {} already owed, at most {} at once (max(1, samples / batch_size): {MAX_OWED_SAMPLES} position or {MAX_OWED_POSE_SAMPLES} pose samples)",
                self.owed, self.cap
            )),
        }
    }
    /// One batch sent.
    pub fn sent(&mut self) {
        self.owed = self.owed.saturating_sub(1);
    }
}

/// A sample with its sample-clock time (decimation reads it).
pub trait Stamped: Clone {
    fn time_s(&self) -> f64;
}

impl Stamped for Estimate {
    fn time_s(&self) -> f64 {
        self.sample_time_s
    }
}

/// A subscriber's broadcast receiver and its batcher; `guard` lives as long as it.
pub struct Subscription<G, T = Estimate> {
    pub rx: broadcast::Receiver<T>,
    pub batcher: Batcher,
    pub guard: G,
}

/// A batch message made of samples and the gaps before them.
pub trait Batch<T>: Send + 'static {
    fn of(samples: &[T], gap_count: u64) -> Self;
}

impl Batch<Estimate> for pb::PositionBatch {
    fn of(samples: &[Estimate], gap_count: u64) -> Self {
        pb::PositionBatch {
            samples: samples.iter().map(super::convert::sample).collect(),
            gap_count,
        }
    }
}

impl<G> Subscription<G, Estimate> {
    /// The next batch, built from what is queued now (waiting for samples only if
    /// there are too few); `None` when the daemon shuts down.
    pub async fn next_batch(&mut self) -> Option<pb::PositionBatch> {
        self.next_message().await
    }
}

impl<G, T: Stamped> Subscription<G, T> {
    /// The next batch as a message `B`, built as [`Subscription::next_batch`].
    pub async fn next_message<B: Batch<T>>(&mut self) -> Option<B> {
        let (out, gap_count) = self.next_estimates().await?;
        Some(B::of(&out, gap_count))
    }

    /// As [`next_batch`](Subscription::next_batch), the samples themselves and the
    /// gaps before them.
    pub async fn next_estimates(&mut self) -> Option<(Vec<T>, u64)> {
        use broadcast::error::RecvError;
        let batch = self.batcher.policy().batch;
        let mut out: Vec<T> = Vec::with_capacity(batch);
        loop {
            match self.batcher.fill(&mut self.rx, &mut out, |e| e.time_s()) {
                Fill::Full => break,
                Fill::Closed => return None,
                Fill::Dry => {}
            }
            match self.rx.recv().await {
                Ok(e) => {
                    if self.batcher.admit(e.time_s()) {
                        out.push(e);
                    }
                }
                Err(RecvError::Lagged(n)) => self.batcher.lagged(n),
                Err(RecvError::Closed) => return None,
            }
            if out.len() == batch {
                break;
            }
        }
        Some((out, self.batcher.take_gap()))
    }
}

/// The `SubscribePosition` stream: a batch for each one asked for, built when it is
/// sent; ended with DEADLINE_EXCEEDED after `stall` with nothing asked, with
/// INVALID_ARGUMENT for demand past the cap, and quietly when the client closes its
/// side with nothing owed.
pub fn pull<G: Send + 'static, T: Stamped + Send + 'static, B: Batch<T>>(
    sub: Subscription<G, T>,
    inbound: tonic::Streaming<pb::PositionDemand>,
    demand: Demand,
    stall: std::time::Duration,
) -> impl tokio_stream::Stream<Item = Result<B, Status>> + Send {
    struct St<G, T> {
        sub: Subscription<G, T>,
        inbound: tonic::Streaming<pb::PositionDemand>,
        demand: Demand,
        stall: std::time::Duration,
        ended: bool,
    }
    let st = St {
        sub,
        inbound,
        demand,
        stall,
        ended: false,
    };
    futures_util::stream::unfold(st, |mut st| async move {
        if st.ended {
            return None;
        }
        // Nothing owed: wait for the client to ask, for as long as stall_s.
        let idle_since = tokio::time::Instant::now();
        while st.demand.owed() == 0 {
            tokio::select! {
                m = st.inbound.message() => match m {
                    Ok(Some(d)) => {
                        if let Err(m) = st.demand.ask(d.batches) {
                            st.ended = true;
                            return Some((Err(Status::invalid_argument(m)), st));
                        }
                    }
                    // The client closed its side (or the call): nothing more to send.
                    Ok(None) => return None,
                    // A demand that did not decode (INVALID_ARGUMENT): said, and ended.
                    Err(e) => {
                        st.ended = true;
                        return Some((Err(e), st));
                    }
                },
                _ = tokio::time::sleep_until(idle_since + st.stall) => {
                    st.ended = true;
                    let msg = format!(
                        "subscriber stalled: no batch asked for in {:.1} s (stream.stall_s)",
                        st.stall.as_secs_f64()
                    );
                    return Some((Err(Status::deadline_exceeded(msg)), st));
                }
            }
        }
        let b = st.sub.next_message::<B>().await?;
        st.demand.sent();
        Some((Ok(b), st))
    })
}

/// A push stream that ends with DEADLINE_EXCEEDED once its client has held it up for
/// `stall`: a batch was ready (an item returned, or the stream woken after it waited
/// for a sample) and the stream was not polled again for that long. hyper polls a
/// response body only while the client's window has room (tonic's encoder polls
/// until the stream waits, then hands the chunk over), so that is a client that read
/// nothing for `stall`. The status goes out at that next poll, after what the client
/// already holds. (A client that never reads again is a connection that answers no
/// PING: HTTP/2 keep-alive, set in `service::serve` from the same `stream.stall_s`,
/// closes it.) Time is tokio's clock, so the tests run it paused.
pub struct StallLimit<S> {
    inner: S,
    stall: std::time::Duration,
    /// When the stream last had something for the consumer: an item returned.
    item_at: Option<tokio::time::Instant>,
    /// When it was woken after returning `Pending` (ns since `epoch`, 0: not woken).
    woken: std::sync::Arc<Woken>,
    waker: std::task::Waker,
    ended: bool,
}

/// The waker handed to the inner stream: stamps the first wake, passes it on.
struct Woken {
    at_ns: std::sync::atomic::AtomicU64,
    epoch: tokio::time::Instant,
    outer: futures_util::task::AtomicWaker,
}

impl futures_util::task::ArcWake for Woken {
    fn wake_by_ref(arc_self: &std::sync::Arc<Self>) {
        use std::sync::atomic::Ordering;
        let now_ns = (arc_self.epoch.elapsed().as_nanos() as u64).max(1);
        let _ = arc_self
            .at_ns
            .compare_exchange(0, now_ns, Ordering::AcqRel, Ordering::Relaxed);
        arc_self.outer.wake();
    }
}

impl<S> StallLimit<S> {
    pub fn new(inner: S, stall: std::time::Duration) -> Self {
        let woken = std::sync::Arc::new(Woken {
            at_ns: 0.into(),
            epoch: tokio::time::Instant::now(),
            outer: futures_util::task::AtomicWaker::new(),
        });
        Self {
            inner,
            stall,
            item_at: None,
            waker: futures_util::task::waker(woken.clone()),
            woken,
            ended: false,
        }
    }

    /// How long the stream has had something for a consumer that has not polled.
    fn held(&self) -> Option<std::time::Duration> {
        let woken_ns = self.woken.at_ns.load(std::sync::atomic::Ordering::Acquire);
        let woken = (woken_ns > 0).then(|| {
            self.woken
                .epoch
                .elapsed()
                .saturating_sub(std::time::Duration::from_nanos(woken_ns))
        });
        self.item_at.map(|t| t.elapsed()).max(woken)
    }
}

impl<S, T> tokio_stream::Stream for StallLimit<S>
where
    S: tokio_stream::Stream<Item = Result<T, Status>> + Unpin,
{
    type Item = Result<T, Status>;

    fn poll_next(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Option<Self::Item>> {
        use std::task::Poll;
        if self.ended {
            return Poll::Ready(None);
        }
        if let Some(held) = self.held().filter(|held| *held >= self.stall) {
            self.ended = true;
            let msg = format!(
                "subscriber stalled: the client read nothing for {:.1} s (stream.stall_s = {:.1} s)",
                held.as_secs_f64(),
                self.stall.as_secs_f64()
            );
            return Poll::Ready(Some(Err(Status::deadline_exceeded(msg))));
        }
        self.woken.outer.register(cx.waker());
        self.woken
            .at_ns
            .store(0, std::sync::atomic::Ordering::Release);
        let waker = self.waker.clone();
        let r = std::pin::Pin::new(&mut self.inner)
            .poll_next(&mut std::task::Context::from_waker(&waker));
        self.item_at = match &r {
            Poll::Ready(Some(_)) => Some(tokio::time::Instant::now()),
            _ => None,
        };
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::VecDeque;

    /// A backlog as a queue of reads: samples are their sample times.
    struct Queue(VecDeque<Next<f64>>);
    impl Backlog<f64> for Queue {
        fn queued(&self) -> usize {
            self.0
                .iter()
                .filter(|n| matches!(n, Next::Sample(_)))
                .count()
        }
        fn try_next(&mut self) -> Next<f64> {
            self.0.pop_front().unwrap_or(Next::Empty)
        }
    }

    const FS_HZ: f64 = 300.0;

    /// Samples k = from..to at 300 Hz.
    fn samples(from: u32, to: u32) -> Queue {
        Queue(
            (from..to)
                .map(|k| Next::Sample(f64::from(k) / FS_HZ))
                .collect(),
        )
    }

    fn batcher(batch: usize, max_rate_hz: f64, lossless: bool) -> Batcher {
        Batcher::new(Policy {
            batch,
            min_dt_s: if max_rate_hz > 0.0 {
                1.0 / max_rate_hz
            } else {
                0.0
            },
            lossless,
        })
    }

    fn index(t: &f64) -> u32 {
        (t * FS_HZ).round() as u32
    }

    #[test]
    fn latest_only_sends_the_newest_batch_and_counts_the_rest() {
        // 100 queued, batch 10: the newest ten are k = 90..99, the 90 before skipped.
        let mut q = samples(0, 100);
        let mut b = batcher(10, 0.0, false);
        let mut out = Vec::new();
        assert_eq!(b.fill(&mut q, &mut out, |t| *t), Fill::Full);
        assert_eq!(
            out.iter().map(index).collect::<Vec<_>>(),
            (90..100).collect::<Vec<_>>()
        );
        assert_eq!(b.take_gap(), 90);
        // The count was handed over: the next batch starts from zero.
        assert_eq!(b.take_gap(), 0);
    }

    #[test]
    fn lossless_sends_in_order_and_counts_only_what_the_ring_lost() {
        let mut q = samples(0, 100);
        let mut b = batcher(10, 0.0, true);
        for first in [0, 10] {
            let mut out = Vec::new();
            assert_eq!(b.fill(&mut q, &mut out, |t| *t), Fill::Full);
            assert_eq!(
                out.iter().map(index).collect::<Vec<_>>(),
                (first..first + 10).collect::<Vec<_>>()
            );
            assert_eq!(b.take_gap(), 0);
        }
        // Overwritten before it was read: 500 lost, then what is left.
        let mut q = Queue(
            [Next::Lagged(500)]
                .into_iter()
                .chain(samples(600, 605).0)
                .collect(),
        );
        let mut out = Vec::new();
        assert_eq!(b.fill(&mut q, &mut out, |t| *t), Fill::Dry);
        assert_eq!(out.len(), 5);
        assert_eq!(b.take_gap(), 500);
    }

    #[test]
    fn a_short_backlog_is_sent_whole_and_then_waits() {
        // Three queued, batch 10, latest-only: nothing to skip, the batch waits.
        let mut q = samples(0, 3);
        let mut b = batcher(10, 0.0, false);
        let mut out = Vec::new();
        assert_eq!(b.fill(&mut q, &mut out, |t| *t), Fill::Dry);
        assert_eq!(out.len(), 3);
        assert_eq!(b.take_gap(), 0);
        // The backlog's end is the daemon's shutdown.
        let mut q = Queue([Next::Closed].into());
        assert_eq!(b.fill(&mut q, &mut Vec::new(), |t| *t), Fill::Closed);
    }

    #[test]
    fn latest_only_counts_lagged_and_skipped_together() {
        // The ring overwrote 1000, then 50 are queued: batch 1 takes the newest.
        let mut q = Queue(
            [Next::Lagged(1000)]
                .into_iter()
                .chain(samples(1000, 1050).0)
                .collect(),
        );
        let mut b = batcher(1, 0.0, false);
        let mut out = Vec::new();
        assert_eq!(b.fill(&mut q, &mut out, |t| *t), Fill::Full);
        assert_eq!(out.iter().map(index).collect::<Vec<_>>(), vec![1049]);
        // Every sample before it: 1000 lost in the ring and 49 skipped.
        assert_eq!(b.take_gap(), 1049);
    }

    #[test]
    fn decimation_keeps_one_in_rate_ratio_and_is_not_a_gap() {
        // 50 Hz out of 300 Hz: every sixth sample (k = 6j: k/300 ≥ j/50), not counted.
        let mut q = samples(0, 60);
        let mut b = batcher(5, 50.0, true);
        let mut out = Vec::new();
        assert_eq!(b.fill(&mut q, &mut out, |t| *t), Fill::Full);
        assert_eq!(
            out.iter().map(index).collect::<Vec<_>>(),
            vec![0, 6, 12, 18, 24]
        );
        assert_eq!(b.take_gap(), 0);
    }

    #[test]
    fn demand_is_capped_at_the_owed_samples_bound() {
        // Batch 1: 512 batches; batch 10: ⌊512 / 10⌋ = 51; batch 10 000: one.
        for (batch, cap) in [(1, 512), (10, 51), (512, 1), (10_000, 1)] {
            let mut d = Demand::new(batch);
            assert_eq!(d.cap(), cap);
            d.ask(cap).unwrap();
            let e = d.ask(1).unwrap_err();
            assert!(
                e.contains("batches 1") && e.contains(&format!("at most {cap}")),
                "{e}"
            );
            d.sent();
            assert_eq!(d.owed(), cap - 1);
            d.ask(1).unwrap();
        }
        assert!(Demand::new(1).ask(u32::MAX).is_err());
    }

    #[test]
    fn the_largest_sample_encodes_to_the_stated_bound() {
        use prost::Message;
        // Every field at its longest encoding: varints at 10 bytes, no zero doubles.
        let s = pb::PositionSample {
            sequence: u64::MAX,
            sample_time_s: 1.0,
            wall_time_unix_ns: i64::MIN,
            position_in: 1.0,
            velocity_in_s: 1.0,
            accel_in_s2: 1.0,
            bias_g: 1.0,
            bias_rate_g_per_s: 1.0,
            scale_factor: 1.0,
            time_since_zupt_s: 1.0,
            state: pb::MotionState::Degraded as i32,
            encoder_in: Some(1.0),
            position_sigma_in: 1.0,
        };
        let one = pb::PositionBatch {
            samples: vec![s],
            gap_count: 0,
        };
        let two = pb::PositionBatch {
            samples: vec![s, s],
            gap_count: 0,
        };
        assert_eq!(two.encoded_len() - one.encoded_len(), MAX_SAMPLE_BYTES);
        // What a pull subscriber can have unread fits the HTTP/2 default window.
        assert!(MAX_OWED_SAMPLES as usize * MAX_SAMPLE_BYTES <= 65_535);
        assert_eq!(MAX_OWED_SAMPLES as usize * MAX_SAMPLE_BYTES, 59_392);
    }

    #[test]
    fn the_largest_pose_sample_encodes_to_the_stated_bound() {
        use prost::Message;
        // Every field at its longest encoding: varints at 10 bytes, no zero doubles,
        // every optional present, the repeated fields at their fixed lengths.
        let pose = pb::Pose {
            x_m: 1.0,
            y_m: 1.0,
            z_m: 1.0,
            qw: 1.0,
            qx: 1.0,
            qy: 1.0,
            qz: 1.0,
        };
        let v = pb::Vector3 {
            x: 1.0,
            y: 1.0,
            z: 1.0,
        };
        let s = pb::PoseSample {
            sequence: u64::MAX,
            sample_time_s: 1.0,
            wall_time_unix_ns: i64::MIN,
            pose: Some(pose),
            velocity_m_s: Some(v),
            angular_rate_rad_s: Some(v),
            covariance: vec![1.0; 36],
            state: pb::MotionState::Degraded as i32,
            time_since_zupt_s: 1.0,
            time_since_fix_s: 1.0,
            joints_pose: Some(pose),
            joints_rad: vec![1.0; 6],
            true_pose: Some(pose),
        };
        let one = pb::PoseBatch {
            samples: vec![s.clone()],
            gap_count: 0,
        };
        let two = pb::PoseBatch {
            samples: vec![s.clone(), s],
            gap_count: 0,
        };
        assert_eq!(two.encoded_len() - one.encoded_len(), MAX_POSE_SAMPLE_BYTES);
        assert!(MAX_OWED_POSE_SAMPLES as usize * MAX_POSE_SAMPLE_BYTES <= 65_535);
    }

    mod stall {
        use super::*;
        use futures_util::{FutureExt, StreamExt};
        use std::time::Duration;

        type Item = Result<pb::PositionBatch, Status>;

        fn batch() -> Item {
            Ok(pb::PositionBatch::default())
        }

        fn limited() -> (
            tokio::sync::mpsc::Sender<Item>,
            StallLimit<tokio_stream::wrappers::ReceiverStream<Item>>,
        ) {
            let (tx, rx) = tokio::sync::mpsc::channel(8);
            let s = StallLimit::new(
                tokio_stream::wrappers::ReceiverStream::new(rx),
                Duration::from_secs(10),
            );
            (tx, s)
        }

        /// One poll, as hyper makes it: an item, the stream's end, or `None` (pending).
        fn poll(s: &mut (impl tokio_stream::Stream<Item = Item> + Unpin)) -> Option<Option<Item>> {
            s.next().now_or_never()
        }

        fn is_stall(r: Option<Option<Item>>) -> bool {
            matches!(r, Some(Some(Err(ref e))) if e.code() == tonic::Code::DeadlineExceeded
                && e.message().contains("stream.stall_s = 10.0 s"))
        }

        #[tokio::test(start_paused = true)]
        async fn an_item_not_polled_for_stall_s_ends_the_stream() {
            let (tx, mut s) = limited();
            tx.send(batch()).await.unwrap();
            tx.send(batch()).await.unwrap();
            assert!(matches!(poll(&mut s), Some(Some(Ok(_)))));
            // The consumer comes back 9.9 s later: under stall_s, the next item.
            tokio::time::advance(Duration::from_millis(9_900)).await;
            assert!(matches!(poll(&mut s), Some(Some(Ok(_)))));
            // Then 10 s without a poll after an item: the status, then the end.
            tokio::time::advance(Duration::from_secs(10)).await;
            assert!(is_stall(poll(&mut s)));
            assert!(matches!(poll(&mut s), Some(None)));
        }

        #[tokio::test(start_paused = true)]
        async fn a_stream_waiting_for_samples_is_not_stalled() {
            // Nothing to send for a minute (a decimated or idle stream): polled, pending,
            // not woken — the consumer is not holding anything up.
            let (tx, mut s) = limited();
            assert!(poll(&mut s).is_none());
            tokio::time::advance(Duration::from_secs(60)).await;
            assert!(poll(&mut s).is_none());
            // A sample arrives and the consumer polls at once: no stall.
            tx.send(batch()).await.unwrap();
            assert!(matches!(poll(&mut s), Some(Some(Ok(_)))));
        }

        #[tokio::test(start_paused = true)]
        async fn woken_and_not_polled_for_stall_s_ends_the_stream() {
            // Pending, then woken by a sample — but the consumer (a full client window)
            // does not poll for 10 s.
            let (tx, mut s) = limited();
            assert!(poll(&mut s).is_none());
            tokio::time::advance(Duration::from_secs(30)).await;
            tx.send(batch()).await.unwrap();
            tokio::time::advance(Duration::from_secs(10)).await;
            assert!(is_stall(poll(&mut s)));
        }
    }
}
