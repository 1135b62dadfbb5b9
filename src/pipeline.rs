//! The one place where DAS → sampling → engine → bridge → subscribers is wired, for
//! the daemon, `iarctl bench` and the tests, under either clock:
//!
//! - [`Clock::RealTime`]: the dedicated real-time sampling thread (`sampler`), paced
//!   by the wall clock, and a bridge task on the tokio runtime, woken by the
//!   sampler's eventfd ([`crate::sampler::Wakeup`]), that moves estimates from its
//!   ring to the broadcast/watch channels: one cross-thread wake-up from sample to
//!   subscriber (a bridge *thread* made it two, and doubled the stream's latency).
//! - [`Clock::Virtual`]: one tokio task reads each sample when the runtime's clock
//!   reaches its time and bridges it at once. Under a paused tokio clock
//!   (`start_paused`, tests and benches) the runtime jumps from sample to sample, so
//!   a session runs as fast as the CPU allows and, on a current-thread runtime, in
//!   the same order every time. The DAS must then be a virtual-time one (the
//!   virtual lab's), which never waits on the wall clock.
//!
//! Both clocks take the same step (`sampler::step`, over `process::step_with`), the same
//! engine and the same bridge ([`Bridge::publish`]): only the pacing differs.
//!
//! Invariants: estimates reach subscribers in sequence order; the event of a command
//! (ZUPT done, position set, reset) is answered after `latest` holds the sample that
//! carries it; every gap the engine reports is counted and the newest
//! [`GAP_RECORDS_KEPT`] are kept; the error that stopped the sampling loop is kept
//! (and logged, with its kind) once the loop is reaped.

use crate::das::DasError;
use crate::engine::{Engine, EngineCommand, Estimate, Event, MotionState};
use crate::estimate::log::{FilterLogBuffer, FilterOp};
use crate::sampler::{
    Pacing, RtConfig, Sampler, SamplerCommand, SamplerParts, SamplerShared, Wakeup, WakeupListener,
    apply_commands, catch_up, step,
};
use std::collections::{HashMap, VecDeque};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::{broadcast, oneshot, watch};
use tokio_util::sync::CancellationToken;

/// How the pipeline keeps time.
#[derive(Debug, Clone, PartialEq)]
pub enum Clock {
    /// The real-time sampling thread with these settings, and the bridge task.
    RealTime(RtConfig),
    /// One task on the tokio runtime's clock (see the module doc).
    Virtual,
}

/// One gap in the sample stream (samples the sampling loop could not read).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GapRecord {
    /// Sample time of the first sample after the gap.
    pub sample_time_s: f64,
    pub wall_time_unix_ns: i64,
    pub samples: u64,
    /// Of those, the samples the engine bridged (all of them, or none).
    pub bridged: u64,
    /// Sample time from the last sample before the gap to the first after it.
    pub duration_s: f64,
    /// The table moved across it: the estimate before it read `Moving`, or the
    /// table's moving bit (the monitor's last status poll) was set.
    pub table_moving: bool,
    /// The estimate's state after it: bridged (`AtRest`, `Moving`), or `Degraded`.
    pub state: MotionState,
}

/// How many gap records are kept (the counters count all of them).
pub const GAP_RECORDS_KEPT: usize = 64;

/// What the bridge counts and records (its own state, beside the sampling loop's
/// `SamplerShared`), lock-free.
#[derive(Debug, Default)]
pub struct Counters {
    pub saturated_samples: AtomicU64,
    /// Episodes of `Degraded` (entered from any other state).
    pub degraded_episodes: AtomicU64,
    pub gaps: AtomicU64,
    pub gap_samples: AtomicU64,
    /// Of the lost samples, those the engine bridged (at rest, or moving within the
    /// bound of `estimate::bridge`) instead of degrading the estimate.
    pub bridged_samples: AtomicU64,
    /// How old each sample was when the bridge published it to the subscribers: the
    /// sampling thread's wall stamp to the bridge task's drain (the hop to the
    /// runtime plus any queueing), log2 µs buckets as `SamplerShared::histogram`.
    /// Real-time clock only (under the virtual clock the bridge runs in the sampling
    /// task itself).
    pub publish_histogram: [AtomicU64; crate::sampler::HISTOGRAM_BUCKETS],
    pub max_publish_age_ns: AtomicU64,
    /// The zero-velocity detector against the table's moving bit: the daemon's
    /// monitor stores the bit from each status poll, the bridge counts (and marks a
    /// gap across which the table moved); GetStatus reads.
    pub zv: crate::estimate::zv::ZvAgreement,
}

impl Counters {
    /// Publish-age percentile in µs, a bound as `SamplerShared::percentile_us`; 0
    /// before any.
    pub fn publish_age_percentile_us(&self, p: f64) -> f64 {
        SamplerShared::percentile_of(&self.publish_histogram, p, &self.max_publish_age_ns)
    }

    fn record_publish_age(&self, age: Duration) {
        self.publish_histogram[crate::sampler::bucket(age)].fetch_add(1, Ordering::Relaxed);
        self.max_publish_age_ns
            .fetch_max(age.as_nanos() as u64, Ordering::Relaxed);
    }
}

type Pending = Arc<Mutex<HashMap<u64, oneshot::Sender<Event>>>>;

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Estimates out of the sampling loop → subscribers: stamped with the encoder,
/// counted, events answered.
pub struct Bridge {
    rx: rtrb::Consumer<Estimate>,
    stream: broadcast::Sender<Estimate>,
    latest: watch::Sender<Option<Estimate>>,
    pending: Pending,
    encoder_bits: Arc<AtomicU64>,
    counters: Arc<Counters>,
    gaps: Arc<Mutex<VecDeque<GapRecord>>>,
    was_degraded: bool,
    /// The previous estimate's state and sample time (what a gap interrupted).
    prev_state: MotionState,
    prev_time_s: f64,
}

impl Bridge {
    /// One estimate to the subscribers; returns it as they got it.
    fn publish(&mut self, mut e: Estimate) -> Estimate {
        e.encoder_in = f64::from_bits(self.encoder_bits.load(Ordering::Relaxed));
        self.counters.zv.record(e.zv_at_rest);
        if e.saturated {
            self.counters
                .saturated_samples
                .fetch_add(1, Ordering::Relaxed);
        }
        let degraded = e.state == MotionState::Degraded;
        if degraded && !self.was_degraded {
            self.counters
                .degraded_episodes
                .fetch_add(1, Ordering::Relaxed);
        }
        self.was_degraded = degraded;
        if e.gap_samples > 0 {
            self.counters.gaps.fetch_add(1, Ordering::Relaxed);
            self.counters
                .gap_samples
                .fetch_add(e.gap_samples, Ordering::Relaxed);
            self.counters
                .bridged_samples
                .fetch_add(e.bridged_samples, Ordering::Relaxed);
            let mut g = lock(&self.gaps);
            if g.len() == GAP_RECORDS_KEPT {
                g.pop_front();
            }
            g.push_back(GapRecord {
                sample_time_s: e.sample_time_s,
                wall_time_unix_ns: e.wall_time_unix_ns,
                samples: e.gap_samples,
                bridged: e.bridged_samples,
                duration_s: e.sample_time_s - self.prev_time_s,
                table_moving: self.prev_state == MotionState::Moving
                    || self.counters.zv.table_moving(),
                state: e.state,
            });
        }
        self.prev_state = e.state;
        self.prev_time_s = e.sample_time_s;
        if let Some(ev) = e.event {
            // Whoever is answered reads the state after the event.
            self.latest.send_replace(Some(e));
            let id = match ev {
                Event::ZuptDone { id, .. } | Event::PositionSet { id } | Event::Reset { id } => id,
            };
            if let Some(tx) = lock(&self.pending).remove(&id) {
                let _ = tx.send(ev);
            }
        }
        let _ = self.stream.send(e);
        e
    }

    /// Everything waiting on the ring; `latest` ends at the newest. With `now_unix_ns`
    /// (wall clock, as the sampling thread stamps: the real-time bridge), each
    /// sample's age at publish is recorded.
    fn drain(&mut self, now_unix_ns: Option<i64>) {
        let mut last = None;
        while let Ok(e) = self.rx.pop() {
            if let Some(now) = now_unix_ns {
                let age_ns = now.saturating_sub(e.wall_time_unix_ns).max(0);
                self.counters
                    .record_publish_age(Duration::from_nanos(age_ns as u64));
            }
            last = Some(self.publish(e));
        }
        if last.is_some() {
            self.latest.send_replace(last);
        }
    }
}

/// Why a call into the sampling loop failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PipelineError {
    #[error("the sampling loop is not running")]
    NotRunning,
    #[error("the sampling thread's command queue is full")]
    QueueFull,
    #[error("the sampling thread did not answer in time")]
    NoAnswer,
    #[error("restarting the sampling loop: {0}")]
    Restart(String),
}

type VirtualDone = (SamplerParts, Bridge, Option<DasError>);

enum Runner {
    RealTime {
        sampler: Sampler,
    },
    Virtual {
        stop: CancellationToken,
        task: tokio::task::JoinHandle<VirtualDone>,
    },
    /// Stopped by a failure and reaped: what it owned, for a restart.
    Stopped(SamplerParts, Option<Bridge>),
}

/// The running pipeline.
pub struct Pipeline {
    clock: Clock,
    commands: Mutex<rtrb::Producer<SamplerCommand>>,
    /// The filter logs the sampling loop swapped out ([`Pipeline::swap_filter_log`]).
    filter_logs: tokio::sync::Mutex<rtrb::Consumer<Option<Vec<FilterOp>>>>,
    next_id: AtomicU64,
    pending: Pending,
    latest: watch::Receiver<Option<Estimate>>,
    stream: broadcast::Sender<Estimate>,
    /// The sampling loop's own state (its counters and timing).
    pub shared: Arc<SamplerShared>,
    /// The encoder (inches, as f64 bits; NaN when unknown) stamped on each sample.
    pub encoder_bits: Arc<AtomicU64>,
    /// The bridge's counts, publish ages and zero-velocity agreement.
    pub counters: Arc<Counters>,
    gaps: Arc<Mutex<VecDeque<GapRecord>>>,
    runner: tokio::sync::Mutex<Option<Runner>>,
    /// The real-time clock's bridge task (it outlives sampler restarts; under the
    /// virtual clock the bridge runs in the sampling task, handed back and forth with
    /// it, and this is `None`).
    bridge_task: Mutex<Option<tokio::task::JoinHandle<()>>>,
    bridge_stop: CancellationToken,
    /// The error that stopped the sampling loop, kept once it was reaped
    /// ([`Pipeline::failure`]); cleared by a restart.
    failure: Mutex<Option<DasError>>,
    /// The virtual clock's origin: (runtime instant, Unix ns) at start.
    epoch: (tokio::time::Instant, i64),
}

fn unix_ns_now() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}

impl Pipeline {
    /// Starts sampling from a configured `das` into `engine`. The virtual clock needs
    /// a tokio runtime (it spawns its task); the real-time one spawns its threads.
    pub fn start(
        das: Box<dyn crate::das::Das>,
        engine: Engine,
        clock: Clock,
        stream_buffer_samples: usize,
    ) -> std::io::Result<Self> {
        let (cmd_tx, cmd_rx) = rtrb::RingBuffer::new(256);
        let (log_tx, log_rx) = rtrb::RingBuffer::new(crate::sampler::FILTER_LOG_RING);
        let (est_tx, est_rx) = rtrb::RingBuffer::<Estimate>::new(65_536);
        let (stream, _) = broadcast::channel(stream_buffer_samples.max(1));
        let (latest_tx, latest) = watch::channel(None);
        let pending: Pending = Arc::default();
        let encoder_bits = Arc::new(AtomicU64::new(f64::NAN.to_bits()));
        let counters = Arc::new(Counters::default());
        let gaps = Arc::new(Mutex::new(VecDeque::with_capacity(GAP_RECORDS_KEPT)));
        let shared = Arc::new(SamplerShared::default());
        let bridge = Bridge {
            rx: est_rx,
            stream: stream.clone(),
            latest: latest_tx,
            pending: pending.clone(),
            encoder_bits: encoder_bits.clone(),
            counters: counters.clone(),
            gaps: gaps.clone(),
            was_degraded: false,
            prev_state: MotionState::AtRest,
            prev_time_s: 0.0,
        };
        let bridge_stop = CancellationToken::new();
        let mut parts = SamplerParts {
            das,
            engine,
            commands: cmd_rx,
            estimates: est_tx,
            filter_logs: log_tx,
            notify: None,
        };
        let epoch = (tokio::time::Instant::now(), unix_ns_now());
        let (runner, bridge_task) = match &clock {
            Clock::RealTime(rt) => {
                let wake = Arc::new(Wakeup::new()?);
                let rung = WakeupListener::new(wake.clone())?;
                let t = tokio::spawn(run_bridge(bridge, rung, bridge_stop.clone()));
                parts.notify = Some(wake);
                let sampler = Sampler::spawn(parts, shared.clone(), rt.clone())?;
                (Runner::RealTime { sampler }, Some(t))
            }
            Clock::Virtual => (
                Self::spawn_virtual(parts, bridge, shared.clone(), epoch),
                None,
            ),
        };
        Ok(Self {
            clock,
            commands: Mutex::new(cmd_tx),
            filter_logs: tokio::sync::Mutex::new(log_rx),
            next_id: AtomicU64::new(1),
            pending,
            latest,
            stream,
            shared,
            encoder_bits,
            counters,
            gaps,
            runner: tokio::sync::Mutex::new(Some(runner)),
            bridge_task: Mutex::new(bridge_task),
            bridge_stop,
            failure: Mutex::new(None),
            epoch,
        })
    }

    fn spawn_virtual(
        parts: SamplerParts,
        bridge: Bridge,
        shared: Arc<SamplerShared>,
        epoch: (tokio::time::Instant, i64),
    ) -> Runner {
        let stop = CancellationToken::new();
        let task = tokio::spawn(run_virtual(parts, bridge, shared, stop.clone(), epoch));
        Runner::Virtual { stop, task }
    }

    pub fn clock(&self) -> &Clock {
        &self.clock
    }

    /// Whether the sampling loop is producing samples.
    pub fn running(&self) -> bool {
        self.shared.running.load(Ordering::Relaxed)
    }

    pub fn latest(&self) -> Option<Estimate> {
        *self.latest.borrow()
    }

    /// A receiver that changes with every new newest sample.
    pub fn watch_latest(&self) -> watch::Receiver<Option<Estimate>> {
        self.latest.clone()
    }

    pub fn subscribe(&self) -> broadcast::Receiver<Estimate> {
        self.stream.subscribe()
    }

    /// The newest gaps, oldest first.
    pub fn gaps(&self) -> Vec<GapRecord> {
        lock(&self.gaps).iter().copied().collect()
    }

    /// The error that stopped the sampling loop, once it was reaped.
    pub fn failure(&self) -> Option<DasError> {
        lock(&self.failure).clone()
    }

    /// Unix time now on the pipeline's clock (ns): the wall clock in real time, the
    /// start's wall time plus the runtime's elapsed time in virtual time.
    pub fn unix_ns(&self) -> i64 {
        match self.clock {
            Clock::RealTime(_) => unix_ns_now(),
            Clock::Virtual => self.epoch.1 + self.epoch.0.elapsed().as_nanos() as i64,
        }
    }

    /// Sends a command and waits for its event.
    pub async fn call(
        &self,
        make: impl FnOnce(u64) -> EngineCommand,
        timeout: Duration,
    ) -> Result<Event, PipelineError> {
        if !self.running() {
            return Err(PipelineError::NotRunning);
        }
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let (tx, rx) = oneshot::channel();
        lock(&self.pending).insert(id, tx);
        if lock(&self.commands).push(make(id).into()).is_err() {
            lock(&self.pending).remove(&id);
            return Err(PipelineError::QueueFull);
        }
        match tokio::time::timeout(timeout, rx).await {
            Ok(Ok(ev)) => Ok(ev),
            _ => {
                lock(&self.pending).remove(&id);
                Err(PipelineError::NoAnswer)
            }
        }
    }

    /// Sends a command without waiting (applied before the next sample).
    pub fn send(&self, c: EngineCommand) -> Result<(), PipelineError> {
        lock(&self.commands)
            .push(c.into())
            .map_err(|_| PipelineError::QueueFull)
    }

    /// Hands the engine's filter a fresh log buffer (or stops its log: `None`) and
    /// waits (≤ `timeout`) for the log so far to come back from the sampling loop
    /// (`None` when it had none). The buffer is made and touched by the caller, off
    /// the sampling thread, which only moves it in and the old log out
    /// ([`SamplerCommand::FilterLog`]). One swap at a time (the return ring is held).
    pub async fn swap_filter_log(
        &self,
        fresh: Option<FilterLogBuffer>,
        timeout: Duration,
    ) -> Result<Option<Vec<FilterOp>>, PipelineError> {
        let mut back = self.filter_logs.lock().await;
        if !self.running() {
            return Err(PipelineError::NotRunning);
        }
        // A log that came back after an earlier swap timed out is not this one's.
        while back.pop().is_ok() {}
        if lock(&self.commands)
            .push(SamplerCommand::FilterLog(fresh))
            .is_err()
        {
            return Err(PipelineError::QueueFull);
        }
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            if let Ok(log) = back.pop() {
                return Ok(log);
            }
            if tokio::time::Instant::now() >= deadline {
                return Err(PipelineError::NoAnswer);
            }
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
    }

    /// Whether the loop ended by itself (a DAS error) and was not reaped yet.
    pub async fn finished(&self) -> bool {
        match &*self.runner.lock().await {
            Some(Runner::RealTime { sampler }) => sampler.finished(),
            Some(Runner::Virtual { task, .. }) => task.is_finished(),
            _ => false,
        }
    }

    /// After the loop ended by itself: collects what it owned and the error that
    /// ended it, logs the error with its kind and keeps it ([`Pipeline::failure`]).
    pub async fn reap(&self) -> Option<DasError> {
        let mut guard = self.runner.lock().await;
        let done = match &*guard {
            Some(Runner::RealTime { sampler }) => sampler.finished(),
            Some(Runner::Virtual { task, .. }) => task.is_finished(),
            _ => false,
        };
        if !done {
            return None;
        }
        let (parts, bridge, err) = Self::take_apart(guard.take()?).await.ok()?;
        *guard = Some(Runner::Stopped(parts, bridge));
        if let Some(e) = &err {
            tracing::error!(kind = ?e.kind, error = %e.message, "the DAS stopped the sampling loop");
            *lock(&self.failure) = Some(e.clone());
        }
        err
    }

    /// Stops a runner (off the async workers for the real-time thread's join).
    async fn take_apart(
        r: Runner,
    ) -> Result<(SamplerParts, Option<Bridge>, Option<DasError>), PipelineError> {
        match r {
            Runner::RealTime { sampler } => {
                let (parts, err) = tokio::task::spawn_blocking(move || sampler.stop())
                    .await
                    .map_err(|e| PipelineError::Restart(e.to_string()))?;
                Ok((parts, None, err))
            }
            Runner::Virtual { stop, task } => {
                stop.cancel();
                let (parts, bridge, err) = task
                    .await
                    .map_err(|e| PipelineError::Restart(e.to_string()))?;
                Ok((parts, Some(bridge), err))
            }
            Runner::Stopped(parts, bridge) => Ok((parts, bridge, None)),
        }
    }

    /// Stops the sampling loop, runs `f` on what it owned (the DAS, the engine), and
    /// starts it again; answers once it samples again (or 10 s of its clock passed).
    pub async fn with_stopped<R: Send + 'static>(
        &self,
        f: impl FnOnce(&mut SamplerParts) -> R + Send + 'static,
    ) -> Result<R, PipelineError> {
        let mut guard = self.runner.lock().await;
        let Some(r) = guard.take() else {
            return Err(PipelineError::NotRunning);
        };
        let (mut parts, bridge, _) = Self::take_apart(r).await?;
        // Whatever `f` does to the DAS (a restart counts from index 0, time 0 on the
        // AD1170), the stream goes on from its last sample: never a repeat.
        parts.engine.sample_clock_restarted();
        let (result, runner) = match &self.clock {
            Clock::RealTime(rt) => {
                let (shared, rt) = (self.shared.clone(), rt.clone());
                tokio::task::spawn_blocking(move || {
                    let r = f(&mut parts);
                    let s = Sampler::spawn(parts, shared, rt)
                        .map(|sampler| Runner::RealTime { sampler });
                    (r, s)
                })
                .await
                .map_err(|e| PipelineError::Restart(e.to_string()))?
            }
            Clock::Virtual => {
                let r = f(&mut parts);
                let bridge = bridge.expect("the virtual runner hands its bridge back");
                let runner = Self::spawn_virtual(parts, bridge, self.shared.clone(), self.epoch);
                (r, Ok(runner))
            }
        };
        let runner = runner.map_err(|e| PipelineError::Restart(e.to_string()))?;
        *lock(&self.failure) = None;
        *guard = Some(runner);
        drop(guard);
        let deadline = tokio::time::Instant::now() + Duration::from_secs(10);
        while !self.running() && !self.finished().await && tokio::time::Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        Ok(result)
    }

    /// Stops the sampling loop and the bridge; returns the error that had stopped
    /// the loop, if one had.
    pub async fn stop(&self) -> Option<DasError> {
        let r = self.runner.lock().await.take();
        let err = match r {
            Some(r) => Self::take_apart(r).await.ok().and_then(|(_, _, e)| e),
            None => None,
        };
        self.bridge_stop.cancel();
        let b = lock(&self.bridge_task).take();
        if let Some(b) = b {
            let _ = b.await;
        }
        err.or_else(|| self.failure())
    }
}

/// The real-time clock's bridge: a task on the runtime, woken by the sampling
/// thread's eventfd, draining each estimate to the subscribers as it comes; it
/// outlives sampler restarts and drains once more when stopped.
async fn run_bridge(mut b: Bridge, rung: WakeupListener, stop: CancellationToken) {
    loop {
        tokio::select! {
            biased;
            _ = stop.cancelled() => break,
            r = rung.rung() => if let Err(e) = r {
                tracing::error!("the bridge's eventfd failed ({e}); polling every 10 ms");
                tokio::time::sleep(Duration::from_millis(10)).await;
            },
        }
        b.drain(Some(unix_ns_now()));
    }
    b.drain(Some(unix_ns_now()));
}

/// The virtual clock's loop: sample k is read when the runtime's clock reaches
/// `w₀ + (t_k − t₀)`, stepped through the engine and bridged at once.
async fn run_virtual(
    mut parts: SamplerParts,
    mut bridge: Bridge,
    shared: Arc<SamplerShared>,
    stop: CancellationToken,
    epoch: (tokio::time::Instant, i64),
) -> VirtualDone {
    if let Err(e) = parts.das.start() {
        shared.fail(e.kind);
        return (parts, bridge, Some(e));
    }
    // Read when each sample is due (no wake-up latency to allow for); only an
    // injected freeze makes a wake-up late, and it is caught up as the real-time
    // loop catches up.
    let pacing = Pacing::for_das(parts.das.as_ref(), false, false);
    shared.running.store(true, Ordering::Relaxed);
    let mut origin: Option<(tokio::time::Instant, f64)> = None;
    let mut next_time = pacing.period_s;
    let mut err = None;
    loop {
        if let Some((w0, t0)) = origin {
            let due = w0 + Duration::from_secs_f64((next_time - t0).max(0.0));
            let wake = due + Duration::from_nanos(shared.freeze_ns.swap(0, Ordering::Relaxed));
            tokio::select! {
                biased;
                _ = stop.cancelled() => break,
                _ = tokio::time::sleep_until(wake) => {}
            }
            let late = tokio::time::Instant::now().saturating_duration_since(due);
            if let Err(e) = catch_up(&mut parts, &shared, &pacing, late) {
                err = Some(e);
                break;
            }
        } else if stop.is_cancelled() {
            break;
        }
        apply_commands(&mut parts);
        let stepped = step(
            &mut parts,
            &shared,
            || stop.is_cancelled(),
            |_, sample| {
                let now = tokio::time::Instant::now();
                if origin.is_none() {
                    origin = Some((now, sample.time_s));
                }
                next_time = sample.time_s + pacing.period_s;
                Ok(epoch.1 + now.duration_since(epoch.0).as_nanos() as i64)
            },
        );
        match stepped {
            Ok(Some(_)) => bridge.drain(None),
            Ok(None) => break,
            Err(e) => {
                err = Some(e);
                break;
            }
        }
    }
    shared.running.store(false, Ordering::Relaxed);
    let _ = parts.das.stop();
    if let Some(e) = &err {
        shared.fail(e.kind);
    }
    (parts, bridge, err)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::das::replay::ReplayDas;
    use crate::engine::EngineConfig;

    fn bridge_parts() -> (
        Bridge,
        rtrb::Producer<Estimate>,
        broadcast::Receiver<Estimate>,
    ) {
        let (tx, rx) = rtrb::RingBuffer::new(16);
        let (stream, sub) = broadcast::channel(64);
        let (latest, _) = watch::channel(None);
        (
            Bridge {
                rx,
                stream,
                latest,
                pending: Arc::default(),
                encoder_bits: Arc::new(AtomicU64::new(1.5f64.to_bits())),
                counters: Arc::default(),
                gaps: Arc::default(),
                was_degraded: false,
                prev_state: MotionState::AtRest,
                prev_time_s: 0.0,
            },
            tx,
            sub,
        )
    }

    #[test]
    fn the_bridge_stamps_the_encoder_and_counts_gaps_and_degraded_episodes() {
        let (mut b, mut tx, mut sub) = bridge_parts();
        let states = [
            (0, MotionState::AtRest),
            (2, MotionState::AtRest),
            (5, MotionState::Degraded),
            (0, MotionState::Moving),
            (3, MotionState::Moving),
            (1, MotionState::Degraded),
        ];
        for (i, (gap, state)) in states.iter().enumerate() {
            let bridged = if *state == MotionState::Degraded {
                0
            } else {
                *gap
            };
            tx.push(Estimate {
                sequence: i as u64,
                sample_time_s: (i * i) as f64,
                gap_samples: *gap,
                bridged_samples: bridged,
                state: *state,
                ..Estimate::default()
            })
            .unwrap();
        }
        b.drain(None);
        // Four gaps of 2, 5, 3 and 1 samples, 2 and 3 of them bridged; Degraded
        // entered twice. Each record has its duration (sample time since the
        // previous sample: t = i²) and whether the table moved (the estimate before
        // it read Moving: only before the last two).
        assert_eq!(b.counters.gaps.load(Ordering::Relaxed), 4);
        assert_eq!(b.counters.gap_samples.load(Ordering::Relaxed), 11);
        assert_eq!(b.counters.bridged_samples.load(Ordering::Relaxed), 5);
        assert_eq!(b.counters.degraded_episodes.load(Ordering::Relaxed), 2);
        let g = lock(&b.gaps).clone();
        assert_eq!(
            g.iter()
                .map(|r| (
                    r.sample_time_s,
                    r.samples,
                    r.bridged,
                    r.duration_s,
                    r.table_moving
                ))
                .collect::<Vec<_>>(),
            [
                (1.0, 2, 2, 1.0, false),
                (4.0, 5, 0, 3.0, false),
                (16.0, 3, 3, 7.0, true),
                (25.0, 1, 0, 9.0, true)
            ]
        );
        assert_eq!(g[1].state, MotionState::Degraded);
        for i in 0..states.len() as u64 {
            let e = sub.try_recv().unwrap();
            assert_eq!(e.sequence, i);
            assert_eq!(e.encoder_in, 1.5);
        }
        let newest = b.latest.borrow().unwrap();
        assert_eq!((newest.sequence, newest.encoder_in), (5, 1.5));
    }

    #[test]
    fn the_bridge_keeps_the_newest_gap_records() {
        let (mut b, mut tx, _sub) = bridge_parts();
        for i in 0..(GAP_RECORDS_KEPT as u64 + 10) {
            tx.push(Estimate {
                sample_time_s: i as f64,
                gap_samples: 1,
                ..Estimate::default()
            })
            .unwrap();
            b.drain(None);
        }
        let g = lock(&b.gaps).clone();
        assert_eq!(g.len(), GAP_RECORDS_KEPT);
        assert_eq!(g[0].sample_time_s, 10.0);
        assert_eq!(
            b.counters.gaps.load(Ordering::Relaxed),
            GAP_RECORDS_KEPT as u64 + 10
        );
    }

    #[test]
    fn the_bridge_records_each_samples_age_when_it_publishes() {
        let (mut b, mut tx, mut sub) = bridge_parts();
        // Stamped 5 µs, 100 µs and 3 ms before the drain: log2 buckets [4, 8),
        // [64, 128) and [2048, 4096) µs; one stamped after "now" (a stepped clock)
        // counts as 0, bucket 0. Of the four, the 2nd is at p50 (upper edge 8 µs),
        // the 3rd at p75 (128 µs), the 4th at p100 (its bucket's edge is 4096 µs,
        // above the 3 ms maximum: the bound printed is the maximum, never above it).
        let now_ns = 1_000_000_000_i64;
        for (i, age_ns) in [5_000_i64, 100_000, 3_000_000, -7].into_iter().enumerate() {
            tx.push(Estimate {
                sequence: i as u64,
                wall_time_unix_ns: now_ns - age_ns,
                ..Estimate::default()
            })
            .unwrap();
        }
        b.drain(Some(now_ns));
        let sh = &b.counters;
        assert_eq!(sh.publish_age_percentile_us(0.5), 8.0);
        assert_eq!(sh.publish_age_percentile_us(0.75), 128.0);
        assert_eq!(sh.publish_age_percentile_us(1.0), 3000.0);
        assert_eq!(sh.max_publish_age_ns.load(Ordering::Relaxed), 3_000_000);
        assert_eq!(sh.publish_histogram[0].load(Ordering::Relaxed), 1);
        // Published, all four, in order.
        for i in 0..4 {
            assert_eq!(sub.try_recv().unwrap().sequence, i);
        }
    }

    #[test]
    fn an_event_is_answered_after_latest_holds_its_sample() {
        let (mut b, mut tx, _sub) = bridge_parts();
        let (etx, mut erx) = oneshot::channel();
        lock(&b.pending).insert(7, etx);
        let latest = b.latest.subscribe();
        tx.push(Estimate {
            sequence: 3,
            event: Some(Event::PositionSet { id: 7 }),
            ..Estimate::default()
        })
        .unwrap();
        b.drain(None);
        assert_eq!(erx.try_recv().unwrap(), Event::PositionSet { id: 7 });
        assert_eq!(latest.borrow().unwrap().sequence, 3);
    }

    /// A recording of `n` samples at `rate_hz` of constant acceleration `a` (in/s²).
    fn recording(n: usize, rate_hz: f64, a_in_s2: f64) -> ReplayDas {
        let g = a_in_s2 / crate::units::G_IN_S2;
        let mut text = format!(
            "{}\n# rate_hz: {rate_hz}\n{}\n",
            crate::das::record::CSV_MAGIC,
            crate::das::record::CSV_COLUMNS
        );
        for i in 0..n {
            text.push_str(&format!("{i},0,{g}\n"));
        }
        ReplayDas::from_reader(
            std::path::Path::new("test.csv"),
            std::io::Cursor::new(text.into_bytes()),
            None,
            1.25,
        )
        .unwrap()
    }

    #[tokio::test(start_paused = true)]
    async fn the_virtual_clock_paces_samples_by_their_time_and_runs_them_all() {
        // 600 samples at 300 Hz: 2 s of sample time. Under the paused clock the
        // runtime's time advances by the sample clock (1.997 s from the first to the
        // last), however fast the machine is.
        let das = recording(600, 300.0, 0.0);
        let engine = Engine::new(EngineConfig {
            rate_hz: 300.0,
            ..EngineConfig::default()
        });
        let t0 = tokio::time::Instant::now();
        let p = Pipeline::start(Box::new(das), engine, Clock::Virtual, 1024).unwrap();
        let mut sub = p.subscribe();
        let mut n = 0u64;
        let (mut first, mut last) = (f64::NAN, 0.0);
        while let Ok(e) = sub.recv().await {
            assert_eq!(e.sequence, n);
            if n == 0 {
                first = e.sample_time_s;
            }
            n += 1;
            last = e.sample_time_s;
            if n == 600 {
                break;
            }
        }
        assert_eq!(n, 600);
        assert!(
            (last - first - 599.0 / 300.0).abs() < 1e-9,
            "{first} → {last}"
        );
        let elapsed = t0.elapsed().as_secs_f64();
        assert!(
            (elapsed - 599.0 / 300.0).abs() < 2e-3,
            "runtime clock advanced {elapsed} s"
        );
        // The recording's end stops the loop; reaping keeps the error with its kind.
        while !p.finished().await {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let e = p.reap().await.expect("the end of a recording is an error");
        assert_eq!(p.failure().map(|f| f.kind), Some(e.kind));
        assert!(!p.running());
        p.stop().await;
    }

    #[tokio::test(start_paused = true)]
    async fn a_command_is_answered_by_the_sample_that_applied_it() {
        let das = recording(3000, 300.0, 0.0);
        let engine = Engine::new(EngineConfig {
            rate_hz: 300.0,
            ..EngineConfig::default()
        });
        let p = Pipeline::start(Box::new(das), engine, Clock::Virtual, 1024).unwrap();
        while !p.running() {
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        let ev = p
            .call(
                |id| EngineCommand::SetPosition {
                    id,
                    position_in: 2.5,
                },
                Duration::from_secs(1),
            )
            .await
            .unwrap();
        assert!(matches!(ev, Event::PositionSet { .. }));
        // At rest with no acceleration the position stays where it was set.
        assert_eq!(p.latest().unwrap().position_in, 2.5);
        // Stopped and restarted around a change, the sample clock goes on.
        let before = p.latest().unwrap().sequence;
        p.with_stopped(|parts| parts.engine.set_rate(300.0))
            .await
            .unwrap();
        assert!(p.running());
        tokio::time::sleep(Duration::from_millis(100)).await;
        assert!(p.latest().unwrap().sequence > before);
        assert!(p.stop().await.is_none());
    }
}
