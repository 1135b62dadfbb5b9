//! The real-time sampling thread: owns the DAS and the position engine, paces
//! itself by absolute deadlines, and talks to the rest only through wait-free
//! queues and atomics.
//!
//! Architecture invariant: after the loop starts it never allocates, locks, logs or
//! blocks except for the deadline sleep itself and the DAS read; commands come in on
//! an `rtrb` ring, estimates go out on another (a full ring is an overrun, counted),
//! counters are atomics, and the bridge is woken through an eventfd ([`Wakeup`]: one
//! non-blocking 8-byte write, which the bridge task on the tokio runtime awaits). Set-up (priority, affinity, memory locking) happens
//! before the loop, where warnings may still be logged.
//!
//! Pacing: sample k is due at `w₀ + (t_k − t₀)` (the first sample's wall and sample
//! times), so the loop follows the DAS's sample clock without drift. A late wake-up
//! catches up from what the DAS holds; lateness beyond `Das::buffered_samples` means
//! those samples are gone: they are skipped, counted as lost, and show as a jump in
//! the sequence numbers.

use crate::das::trigger_clock::TriggerClock;
use crate::das::{Das, DasError, DasErrorKind, Sample};
use crate::engine::{Engine, EngineCommand, Estimate};
use crate::estimate::log::{FilterLogBuffer, FilterOp};
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Log2 buckets of period error in µs: bucket 0 is < 1 µs, bucket i is [2^(i−1), 2^i).
pub const HISTOGRAM_BUCKETS: usize = 32;

#[derive(Debug, Clone, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct RtConfig {
    /// SCHED_FIFO priority (1–99); 0 to leave the thread as it is.
    pub priority: i32,
    /// Pin to this CPU.
    pub cpu: Option<usize>,
    /// Pin the tokio runtime's threads (workers and blocking pool: the bridge task,
    /// gRPC, state writes) to these CPUs; empty leaves them to the scheduler. A thread
    /// started from one of them inherits the mask (the sampler too, unless `cpu`). Naming the sampler's `cpu`
    /// here makes its wake-up of the bridge a local one, not an inter-processor
    /// interrupt to another core (see `iarctl bench stream --cpu`).
    pub runtime_cpus: Vec<usize>,
    /// mlockall, only where CAP_IPC_LOCK or an unlimited RLIMIT_MEMLOCK allow it.
    pub lock_memory: bool,
    /// Schedule the reads on the DAS's own counter where it has one (the AD1170
    /// pair: `das::trigger_clock`); `false` paces them by the host's clock from the
    /// first sample, as before (it drifts with the card's crystal).
    pub follow_das_clock: bool,
}

impl Default for RtConfig {
    fn default() -> Self {
        Self {
            priority: 80,
            cpu: None,
            runtime_cpus: Vec::new(),
            lock_memory: false,
            follow_das_clock: true,
        }
    }
}

/// What the sampling thread reports, lock-free: its own state only (the bridge's
/// counts, publish ages and zero-velocity agreement are `pipeline::Counters`).
#[derive(Debug, Default)]
pub struct SamplerShared {
    pub samples: AtomicU64,
    pub overruns: AtomicU64,
    pub lost_samples: AtomicU64,
    pub late_wakeups: AtomicU64,
    pub histogram: [AtomicU64; HISTOGRAM_BUCKETS],
    pub max_error_ns: AtomicU64,
    pub realtime_priority: AtomicBool,
    pub running: AtomicBool,
    /// The kind of the error that stopped the loop, if one did: 0 while none did,
    /// else its index in [`FAILURE_KINDS`] + 1 ([`SamplerShared::fail`],
    /// [`SamplerShared::failed_kind`]).
    pub failed: AtomicU64,
    /// How long each `Das::read` took (log2 µs buckets, as `histogram`): a read that
    /// waits is a second exposure to scheduling latency after the deadline sleep.
    pub read_histogram: [AtomicU64; HISTOGRAM_BUCKETS],
    pub max_read_ns: AtomicU64,
    /// An injected freeze (the simulated lab's `sampler-freeze`): the loop's next
    /// wake-up comes this many ns late, as a descheduled thread's would, and it then
    /// catches up as from any late wake-up (`catch_up`). 0: none.
    pub freeze_ns: AtomicU64,
    /// Whether the loop follows the DAS's own counter (`TriggerClock`), the card's
    /// crystal against the host's as measured there (milli-ppm), and the latches it
    /// refused (preempted around, or inconsistent with the prediction).
    pub clock_locked: AtomicBool,
    pub card_clock_milli_ppm: std::sync::atomic::AtomicI64,
    pub latches_refused: AtomicU64,
}

/// The kinds [`SamplerShared::failed`] encodes, in order (index + 1).
pub const FAILURE_KINDS: [DasErrorKind; 7] = [
    DasErrorKind::Overrun,
    DasErrorKind::Saturated,
    DasErrorKind::Timeout,
    DasErrorKind::Disconnected,
    DasErrorKind::EndOfRecording,
    DasErrorKind::InvalidConfiguration,
    DasErrorKind::Corrupt,
];

impl SamplerShared {
    /// Records that an error of `kind` stopped the loop.
    pub(crate) fn fail(&self, kind: DasErrorKind) {
        let code = FAILURE_KINDS
            .iter()
            .position(|&k| k == kind)
            .map_or(FAILURE_KINDS.len() as u64 + 1, |i| i as u64 + 1);
        self.failed.store(code, Ordering::Relaxed);
    }

    /// The kind of the error that stopped the loop, if one did.
    pub fn failed_kind(&self) -> Option<DasErrorKind> {
        let code = self.failed.load(Ordering::Relaxed) as usize;
        code.checked_sub(1)
            .and_then(|i| FAILURE_KINDS.get(i).copied())
    }

    /// Period-error percentile in µs: a bound, not a figure — the percentile is at
    /// most this (the upper edge of the log2 bucket holding it, or the maximum seen
    /// when that is smaller; never above the maximum). Print it as "≤".
    pub fn percentile_us(&self, p: f64) -> f64 {
        Self::percentile_of(&self.histogram, p, &self.max_error_ns)
    }

    /// `Das::read` duration percentile in µs, a bound as `percentile_us`.
    pub fn read_percentile_us(&self, p: f64) -> f64 {
        Self::percentile_of(&self.read_histogram, p, &self.max_read_ns)
    }

    /// A log2-µs histogram's p-quantile in µs, a bound as `percentile_us` (the
    /// bridge's publish ages use it too).
    pub(crate) fn percentile_of(
        histogram: &[AtomicU64; HISTOGRAM_BUCKETS],
        p: f64,
        max_ns: &AtomicU64,
    ) -> f64 {
        let edge = Self::bucket_edge_of(histogram, p);
        // The maximum is read after the counts: a sample recorded between the two
        // reads can only raise it, so the bound stays a bound.
        let max_us = max_ns.load(Ordering::Relaxed) as f64 / 1e3;
        if edge > 0.0 { edge.min(max_us) } else { edge }
    }

    /// The upper edge (µs) of the log2 bucket holding the p-quantile; 0 when empty.
    fn bucket_edge_of(histogram: &[AtomicU64; HISTOGRAM_BUCKETS], p: f64) -> f64 {
        let counts: Vec<u64> = histogram
            .iter()
            .map(|c| c.load(Ordering::Relaxed))
            .collect();
        let total: u64 = counts.iter().sum();
        if total == 0 {
            return 0.0;
        }
        let want = (p * total as f64).ceil() as u64;
        let mut acc = 0;
        for (i, c) in counts.iter().enumerate() {
            acc += c;
            if acc >= want {
                return if i == 0 { 1.0 } else { (1u64 << i) as f64 };
            }
        }
        (1u64 << (HISTOGRAM_BUCKETS - 1)) as f64
    }

    pub(crate) fn record(&self, error: Duration) {
        self.histogram[bucket(error)].fetch_add(1, Ordering::Relaxed);
        self.max_error_ns
            .fetch_max(error.as_nanos() as u64, Ordering::Relaxed);
    }

    pub(crate) fn publish_clock(&self, clock: &TriggerClock) {
        self.clock_locked.store(true, Ordering::Relaxed);
        self.card_clock_milli_ppm
            .store((clock.card_ppm() * 1e3).round() as i64, Ordering::Relaxed);
        self.latches_refused
            .store(clock.refused(), Ordering::Relaxed);
    }

    /// The card's counter clock against the host's (ppm), where the loop follows it.
    pub fn card_clock_ppm(&self) -> Option<f64> {
        self.clock_locked
            .load(Ordering::Relaxed)
            .then(|| self.card_clock_milli_ppm.load(Ordering::Relaxed) as f64 / 1e3)
    }

    pub(crate) fn record_read(&self, took: Duration) {
        self.read_histogram[bucket(took)].fetch_add(1, Ordering::Relaxed);
        self.max_read_ns
            .fetch_max(took.as_nanos() as u64, Ordering::Relaxed);
    }
}

/// The log2-µs bucket of `d`.
pub(crate) fn bucket(d: Duration) -> usize {
    let us = d.as_micros() as u64;
    let b = if us == 0 {
        0
    } else {
        (64 - us.leading_zeros()) as usize
    };
    b.min(HISTOGRAM_BUCKETS - 1)
}

/// What the command ring carries to the sampling thread.
#[derive(Debug)]
pub enum SamplerCommand {
    Engine(EngineCommand),
    /// Log the engine's filter from here on into this buffer (made, sized and
    /// touched off the thread), or stop logging (`None`); the log so far goes back
    /// on [`SamplerParts::filter_logs`] (`None` when there was none). Neither
    /// allocates nor frees on the thread: the buffer moves in, the old log moves out.
    FilterLog(Option<FilterLogBuffer>),
}

impl From<EngineCommand> for SamplerCommand {
    fn from(c: EngineCommand) -> Self {
        SamplerCommand::Engine(c)
    }
}

/// How many filter logs may wait to be collected (one is: the collector sends the
/// next buffer only after taking the last log).
pub const FILTER_LOG_RING: usize = 4;

/// Everything the thread owns, handed back when it stops.
pub struct SamplerParts {
    pub das: Box<dyn Das>,
    pub engine: Engine,
    pub commands: rtrb::Consumer<SamplerCommand>,
    pub estimates: rtrb::Producer<Estimate>,
    /// The filter logs swapped out ([`SamplerCommand::FilterLog`]), back to their
    /// collector.
    pub filter_logs: rtrb::Producer<Option<Vec<FilterOp>>>,
    /// Woken after each estimate (the bridge task; none when the bridge runs on
    /// the same task, as in virtual time).
    pub notify: Option<Arc<Wakeup>>,
}

/// The sampling thread's doorbell: an eventfd. `wake` is one non-blocking write
/// (no lock, no allocation, never blocks: the counter cannot reach its 2⁶⁴ − 1
/// limit between reads); the bridge awaits readability on the tokio runtime, so the
/// estimate reaches the runtime's workers in one cross-thread wake-up.
#[derive(Debug)]
pub struct Wakeup(OwnedFd);

impl Wakeup {
    pub fn new() -> std::io::Result<Self> {
        // SAFETY: eventfd returns a new descriptor or −1.
        let fd = unsafe { libc::eventfd(0, libc::EFD_NONBLOCK | libc::EFD_CLOEXEC) };
        if fd < 0 {
            return Err(std::io::Error::last_os_error());
        }
        // SAFETY: fd is a fresh descriptor we own.
        Ok(Self(unsafe { OwnedFd::from_raw_fd(fd) }))
    }

    /// A doorbell that rings by itself every `period` (a CLOCK_MONOTONIC timerfd; its
    /// count, like an eventfd's, is the rings since the last [`Wakeup::take`]): a
    /// runtime task paced at µs resolution, as `iarctl bench stream`'s fan-out
    /// baseline is, where tokio's own timer has 1 ms.
    pub fn periodic(period: Duration) -> std::io::Result<Self> {
        // SAFETY: timerfd_create returns a new descriptor or −1.
        let fd = unsafe {
            libc::timerfd_create(
                libc::CLOCK_MONOTONIC,
                libc::TFD_NONBLOCK | libc::TFD_CLOEXEC,
            )
        };
        if fd < 0 {
            return Err(std::io::Error::last_os_error());
        }
        // SAFETY: fd is a fresh descriptor we own.
        let w = Self(unsafe { OwnedFd::from_raw_fd(fd) });
        let ts = libc::timespec {
            tv_sec: period.as_secs() as libc::time_t,
            tv_nsec: period.subsec_nanos() as libc::c_long,
        };
        let spec = libc::itimerspec {
            it_interval: ts,
            it_value: ts,
        };
        // SAFETY: arms our timerfd from a live itimerspec.
        if unsafe { libc::timerfd_settime(w.0.as_raw_fd(), 0, &spec, std::ptr::null_mut()) } != 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok(w)
    }

    /// Rings (from the sampling thread).
    #[inline]
    pub fn wake(&self) {
        let one: u64 = 1;
        // SAFETY: writes 8 bytes from a live u64 to our descriptor; a failure (none
        // is possible but EAGAIN at the counter's limit) loses nothing, the bridge
        // drains everything at its next wake.
        unsafe {
            libc::write(self.0.as_raw_fd(), (&one as *const u64).cast(), 8);
        }
    }

    /// Takes the rings so far: `WouldBlock` when there were none.
    pub fn take(&self) -> std::io::Result<u64> {
        let mut n: u64 = 0;
        // SAFETY: reads 8 bytes into a live u64 from our descriptor.
        let r = unsafe { libc::read(self.0.as_raw_fd(), (&mut n as *mut u64).cast(), 8) };
        if r == 8 {
            Ok(n)
        } else {
            Err(std::io::Error::last_os_error())
        }
    }
}

impl AsRawFd for Wakeup {
    fn as_raw_fd(&self) -> RawFd {
        self.0.as_raw_fd()
    }
}

/// The other end of a [`Wakeup`], on the tokio runtime (its I/O driver).
pub struct WakeupListener(tokio::io::unix::AsyncFd<Shared>);

struct Shared(Arc<Wakeup>);

impl AsRawFd for Shared {
    fn as_raw_fd(&self) -> RawFd {
        self.0.as_raw_fd()
    }
}

impl WakeupListener {
    /// Registers `wake` with the current runtime's I/O driver.
    pub fn new(wake: Arc<Wakeup>) -> std::io::Result<Self> {
        // SAFETY: `Shared` holds the Wakeup that owns the descriptor, so it stays
        // open and the same for the AsyncFd's whole life.
        let fd = unsafe {
            tokio::io::unix::AsyncFd::register_with_interest(
                Shared(wake),
                tokio::io::Interest::READABLE,
            )
        }
        .map_err(|e| e.into_parts().1)?;
        Ok(Self(fd))
    }

    /// Until the doorbell has rung: how many times since the last return (≥ 1).
    /// Readiness is cleared only once the counter reads empty, so a ring between
    /// the read and the clear is never missed.
    pub async fn rung(&self) -> std::io::Result<u64> {
        loop {
            let mut g = self.0.readable().await?;
            if let Ok(r) = g.try_io(|f| f.get_ref().0.take()) {
                return r;
            }
        }
    }
}

pub struct Sampler {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<(SamplerParts, Option<DasError>)>>,
}

/// Pins the calling thread to `cpus` (threads it spawns inherit the mask). Each must be
/// below `CPU_SETSIZE` (the daemon's configuration checks them against the machine).
pub fn pin_current_thread(cpus: &[usize]) -> std::io::Result<()> {
    if cpus.iter().any(|&c| c >= libc::CPU_SETSIZE as usize) {
        return Err(std::io::Error::from(std::io::ErrorKind::InvalidInput));
    }
    // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET is given indices below
    // CPU_SETSIZE (checked above); sched_setaffinity on this thread (pid 0).
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        for &cpu in cpus {
            libc::CPU_SET(cpu, &mut set);
        }
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(std::io::Error::last_os_error());
        }
    }
    Ok(())
}

/// A runtime builder's `on_thread_start` hook that pins each of the runtime's threads to
/// `cpus` (nothing when empty). A refusal cannot be reported from inside the hook, so
/// callers check the list first ([`check_runtime_cpus`]).
pub fn runtime_pinning(cpus: Vec<usize>) -> impl Fn() + Send + Sync + 'static {
    move || {
        if !cpus.is_empty() {
            let _ = pin_current_thread(&cpus);
        }
    }
}

/// The CPUs the calling thread may run on (at start, the process's own mask).
pub fn allowed_cpus() -> std::io::Result<Vec<usize>> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set, filled by sched_getaffinity
    // for this thread; CPU_ISSET reads indices below CPU_SETSIZE only.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        Ok((0..libc::CPU_SETSIZE as usize)
            .filter(|&c| libc::CPU_ISSET(c, &set))
            .collect())
    }
}

/// Whether the runtime's threads can be pinned to `cpus`: each is one the caller
/// may run on (the kernel refuses a mask with none of them; this refuses any).
pub fn check_runtime_cpus(cpus: &[usize]) -> std::io::Result<()> {
    let allowed = allowed_cpus()?;
    match cpus.iter().find(|c| !allowed.contains(c)) {
        None => Ok(()),
        Some(c) => Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("CPU {c} is not one this process may run on (it may use {allowed:?})"),
        )),
    }
}

/// Applies priority, affinity and memory locking where permitted; returns warnings.
pub(crate) fn make_realtime(rt: &RtConfig, shared: &SamplerShared) -> Vec<String> {
    let mut warnings = Vec::new();
    // SAFETY: plain libc calls on the current thread with valid arguments.
    unsafe {
        // Cuts wake-up lateness from ~58 µs to ~9 µs without privileges.
        libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0);
        if rt.priority > 0 {
            let param = libc::sched_param {
                sched_priority: rt.priority.clamp(1, 99),
            };
            let r = libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &param);
            if r == 0 {
                shared.realtime_priority.store(true, Ordering::Relaxed);
            } else {
                warnings.push(format!(
                    "SCHED_FIFO priority {} refused ({}): sampling runs at normal priority (needs CAP_SYS_NICE or LimitRTPRIO)",
                    rt.priority,
                    std::io::Error::from_raw_os_error(r)
                ));
            }
        }
        if let Some(cpu) = rt.cpu {
            if let Err(e) = pin_current_thread(&[cpu]) {
                warnings.push(format!("pinning to CPU {cpu} refused: {e}"));
            }
        }
        if rt.lock_memory {
            let mut lim: libc::rlimit = std::mem::zeroed();
            libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut lim);
            // Locking under a finite limit "succeeds" and then makes later thread spawns
            // fail: only lock when the limit is unlimited.
            if lim.rlim_cur == libc::RLIM_INFINITY {
                if libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) != 0 {
                    warnings.push(format!(
                        "mlockall refused: {}",
                        std::io::Error::last_os_error()
                    ));
                }
            } else {
                warnings.push(
                    "memory not locked: RLIMIT_MEMLOCK is finite (set LimitMEMLOCK=infinity)"
                        .into(),
                );
            }
        }
    }
    warnings
}

fn unix_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}

impl Sampler {
    /// Starts the DAS and the sampling loop on a dedicated thread.
    pub fn spawn(
        mut parts: SamplerParts,
        shared: Arc<SamplerShared>,
        rt: RtConfig,
    ) -> std::io::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        let thread = std::thread::Builder::new()
            .name("iar-sampler".into())
            .spawn(move || {
                for w in make_realtime(&rt, &shared) {
                    tracing::warn!("{w}");
                }
                if let Err(e) = parts.das.start() {
                    shared.fail(e.kind);
                    return (parts, Some(e));
                }
                // A DAS with a counter to lock to answers a latch.
                let lockable =
                    rt.follow_das_clock && matches!(parts.das.trigger_phase(), Ok(Some(_)));
                let pacing = Pacing::for_das(parts.das.as_ref(), true, lockable);
                shared.running.store(true, Ordering::Relaxed);
                let err = if lockable {
                    run_locked(&mut parts, &shared, &s, pacing)
                } else {
                    run_loop(&mut parts, &shared, &s, pacing)
                };
                shared.running.store(false, Ordering::Relaxed);
                let _ = parts.das.stop();
                if let Some(e) = &err {
                    shared.fail(e.kind);
                }
                (parts, err)
            })?;
        Ok(Self {
            stop,
            thread: Some(thread),
        })
    }

    /// Whether the loop has ended by itself (a DAS error).
    pub fn finished(&self) -> bool {
        self.thread.as_ref().is_none_or(|t| t.is_finished())
    }

    /// Stops the loop and hands back what it owned, with the error that ended it.
    pub fn stop(mut self) -> (SamplerParts, Option<DasError>) {
        self.stop.store(true, Ordering::Relaxed);
        let t = self.thread.take().expect("stop is called once");
        match t.join() {
            Ok(r) => r,
            Err(p) => std::panic::resume_unwind(p),
        }
    }
}

/// Samples lost to a wake-up `late_s` after its deadline (woken `offset_s` after
/// each sample is due). A DAS holding one result per converter (`buffered` = 2, the
/// AD1170 pair, read window `window_s`): sample k's result stays until its
/// converter's next trigger, `window_s` after it is due; the other converter's
/// k+1 stays one period longer, and so on. Woken `over` past k's window, the reader
/// has lost k and the ⌊over/period⌋ after it, and reads the next one still held
/// (`Das::skip` keeps the A/B order). A DAS with a FIFO of `buffered` samples loses
/// what overflowed it.
pub fn lost_after_late(
    late_s: f64,
    offset_s: f64,
    window_s: f64,
    period_s: f64,
    buffered: u64,
) -> u64 {
    if buffered == 2 {
        let over = late_s + offset_s - window_s;
        if over > 0.0 {
            (over / period_s).floor() as u64 + 1
        } else {
            0
        }
    } else {
        ((late_s / period_s) as u64).saturating_sub(buffered)
    }
}

/// Drains the command ring into the engine (before each sample).
pub(crate) fn apply_commands(parts: &mut SamplerParts) {
    while let Ok(c) = parts.commands.pop() {
        match c {
            SamplerCommand::Engine(c) => parts.engine.apply(c),
            SamplerCommand::FilterLog(fresh) => {
                let old = parts.engine.swap_filter_log(fresh);
                if let Err(rtrb::PushError::Full(old)) = parts.filter_logs.push(old) {
                    // Nobody collected FILTER_LOG_RING logs: keep the memory rather
                    // than free it here (never reached: the collector takes each log
                    // before it sends the next buffer).
                    std::mem::forget(old);
                }
            }
        }
    }
}

/// The step every sampling loop takes (the real-time ones here, the virtual clock's
/// in `pipeline`): the one DAS → engine step, [`crate::process::step_with`] — read,
/// `between` (the loop's own bookkeeping on the sample just read; it returns the
/// wall stamp), engine — then the estimate out on the ring (a full ring is an
/// overrun, counted), the bridge woken and the sample counted. `Ok(None)` when the
/// DAS went away because the loop is stopping (`stopping()`: a recording's reader
/// closed by `stop`), which is no error. The pacing and the lost-sample accounting
/// (`catch_up`) stay around it, in the loops.
pub(crate) fn step(
    parts: &mut SamplerParts,
    shared: &SamplerShared,
    stopping: impl FnOnce() -> bool,
    between: impl FnOnce(&mut (dyn Das + 'static), &Sample) -> Result<i64, DasError>,
) -> Result<Option<Estimate>, DasError> {
    let est = match crate::process::step_with(parts.das.as_mut(), &mut parts.engine, between) {
        Ok((_, est)) => est,
        Err(e) if e.kind == DasErrorKind::Disconnected && stopping() => return Ok(None),
        Err(e) => return Err(e),
    };
    if parts.estimates.push(est).is_err() {
        shared.overruns.fetch_add(1, Ordering::Relaxed);
    }
    if let Some(w) = &parts.notify {
        w.wake();
    }
    shared.samples.fetch_add(1, Ordering::Relaxed);
    Ok(Some(est))
}

/// How a loop paces its reads of one DAS: its period, how long after each sample is
/// due it wakes, and what the DAS holds for a late reader.
#[derive(Debug, Clone, Copy)]
pub struct Pacing {
    pub period_s: f64,
    pub offset_s: f64,
    pub window_s: f64,
    pub buffered: u64,
}

impl Pacing {
    /// The real-time loop's: a little after each sample is due, well inside the
    /// converters' read window. Locked to the DAS's counter (`locked`), the ready
    /// time is known to the latch's bracket (≤ 20 µs, half of it as error), so
    /// 50 µs after it is enough; paced by the host's clock, 200 µs.
    /// How long after a result is due the real-time loop wakes for it.
    pub fn wake_offset_s(period_s: f64, window_s: f64, locked: bool) -> f64 {
        let margin_s = if locked { 50e-6 } else { 200e-6 };
        (0.25 * period_s).min(margin_s).min(window_s / 4.0)
    }

    pub fn for_das(das: &dyn crate::das::Das, offset: bool, locked: bool) -> Self {
        let period_s = 1.0 / das.info().rate_hz;
        let window_s = das.read_window_s();
        Self {
            period_s,
            offset_s: if offset {
                Self::wake_offset_s(period_s, window_s, locked)
            } else {
                0.0
            },
            window_s,
            buffered: das.buffered_samples(),
        }
    }
}

/// A wake-up `late` past its deadline, accounted (every clock shares it): the period
/// error recorded, a late wake-up counted, and what the DAS no longer holds skipped
/// and counted as lost.
pub(crate) fn catch_up(
    parts: &mut SamplerParts,
    shared: &SamplerShared,
    pacing: &Pacing,
    late: Duration,
) -> Result<u64, DasError> {
    shared.record(late);
    let late_s = late.as_secs_f64();
    if (late_s / pacing.period_s) as u64 >= 1 {
        shared.late_wakeups.fetch_add(1, Ordering::Relaxed);
    }
    let lost = lost_after_late(
        late_s,
        pacing.offset_s,
        pacing.window_s,
        pacing.period_s,
        pacing.buffered,
    );
    if lost > 0 {
        parts.das.skip(lost)?;
        shared.lost_samples.fetch_add(lost, Ordering::Relaxed);
    }
    Ok(lost)
}

/// Host seconds since `epoch`.
fn host_s(epoch: Instant) -> f64 {
    epoch.elapsed().as_secs_f64()
}

/// The counter latched, with the host's time before and after it.
fn latch(
    das: &mut dyn Das,
    epoch: Instant,
) -> Result<Option<((f64, f64), crate::das::TriggerPhase)>, DasError> {
    let a = host_s(epoch);
    let phase = das.trigger_phase()?;
    let b = host_s(epoch);
    Ok(phase.map(|p| ((a, b), p)))
}

/// The loop for a DAS paced by its own counter: each wake-up is set on the
/// converters' timing — `offset_s` after the next result is ready, by a
/// [`TriggerClock`] locked to the counter after every read — so a read finds its
/// result (it does not wait), and a late wake-up costs exactly the results whose
/// read windows it missed (`lost_after_late`, measured from the true ready time).
///
/// The lock is acquired on the first result: read as soon as it is ready (that
/// read waits for the converters' first conversion, so its time is not recorded as
/// a read's), then the counter latched. A latch that came too late to be sure of is
/// retried on the next result.
fn run_locked(
    parts: &mut SamplerParts,
    shared: &SamplerShared,
    stop: &AtomicBool,
    pacing: Pacing,
) -> Option<DasError> {
    let epoch = Instant::now();
    let mut clock = loop {
        if stop.load(Ordering::Relaxed) {
            return None;
        }
        apply_commands(parts);
        let (mut done, mut latched) = (0.0, None);
        let stepped = step(parts, shared, stopping(stop), |das, _| {
            done = host_s(epoch);
            latched = latch(das, epoch)?;
            Ok(unix_ns())
        });
        match stepped {
            Ok(Some(_)) => {}
            Ok(None) => return None,
            Err(e) => return Some(e),
        }
        let Some((bracket, phase)) = latched else {
            return Some(DasError::new(
                DasErrorKind::InvalidConfiguration,
                "the DAS stopped answering its counter latch",
            ));
        };
        if let Some(c) = TriggerClock::after_first_read(done, bracket, &phase, pacing.window_s) {
            break c;
        }
    };
    while !stop.load(Ordering::Relaxed) {
        apply_commands(parts);
        let deadline =
            epoch + Duration::from_secs_f64((clock.next_ready_s() + pacing.offset_s).max(0.0));
        let wake = deadline + Duration::from_nanos(shared.freeze_ns.swap(0, Ordering::Relaxed));
        let now = Instant::now();
        if now < wake {
            std::thread::sleep(wake - now);
        }
        let late = Instant::now().saturating_duration_since(deadline);
        match catch_up(parts, shared, &pacing, late) {
            Ok(lost) => clock.advance(lost),
            Err(e) => return Some(e),
        }
        let read_start = Instant::now();
        let stepped = step(parts, shared, stopping(stop), |das, _| {
            shared.record_read(read_start.elapsed());
            clock.advance(1);
            if let Some((bracket, phase)) = latch(das, epoch)? {
                clock.observe(bracket, &phase);
            }
            shared.publish_clock(&clock);
            Ok(unix_ns())
        });
        match stepped {
            Ok(Some(_)) => {}
            Ok(None) => return None,
            Err(e) => return Some(e),
        }
    }
    None
}

fn run_loop(
    parts: &mut SamplerParts,
    shared: &SamplerShared,
    stop: &AtomicBool,
    pacing: Pacing,
) -> Option<DasError> {
    let mut origin: Option<(Instant, f64)> = None;
    let mut next_time = pacing.period_s;
    while !stop.load(Ordering::Relaxed) {
        apply_commands(parts);
        if let Some((w0, t0)) = origin {
            let deadline =
                w0 + Duration::from_secs_f64((next_time - t0).max(0.0) + pacing.offset_s);
            let wake = deadline + Duration::from_nanos(shared.freeze_ns.swap(0, Ordering::Relaxed));
            let now = Instant::now();
            if now < wake {
                std::thread::sleep(wake - now);
            }
            let late = Instant::now().saturating_duration_since(deadline);
            if let Err(e) = catch_up(parts, shared, &pacing, late) {
                return Some(e);
            }
        }
        let read_start = Instant::now();
        let stepped = step(parts, shared, stopping(stop), |_, sample| {
            shared.record_read(read_start.elapsed());
            if origin.is_none() {
                origin = Some((Instant::now(), sample.time_s));
            }
            next_time = sample.time_s + pacing.period_s;
            Ok(unix_ns())
        });
        match stepped {
            Ok(Some(_)) => {}
            Ok(None) => return None,
            Err(e) => return Some(e),
        }
    }
    None
}

/// Whether the loop is stopping, asked when the DAS went away.
fn stopping(stop: &AtomicBool) -> impl FnOnce() -> bool + '_ {
    || stop.load(Ordering::Relaxed)
}

#[cfg(test)]
mod tests {
    use super::*;

    // The AD1170 pair at 300 Hz: period 3.333 ms, a result readable for 1 ms after
    // DATA RDY, the loop waking 200 µs after each sample is due.
    const P: f64 = 1.0 / 300.0;
    const W: f64 = 1e-3;
    const O: f64 = 200e-6;

    #[test]
    fn the_failure_is_kept_as_its_kind() {
        let shared = SamplerShared::default();
        assert_eq!(shared.failed_kind(), None);
        assert_eq!(shared.failed.load(Ordering::Relaxed), 0);
        // Each kind reads back as itself, and every code is nonzero (the monitor's
        // "failed" test).
        for kind in FAILURE_KINDS {
            shared.fail(kind);
            assert_ne!(shared.failed.load(Ordering::Relaxed), 0);
            assert_eq!(shared.failed_kind(), Some(kind));
        }
        shared.fail(DasErrorKind::Overrun);
        assert_eq!(shared.failed.load(Ordering::Relaxed), 1);
    }

    #[test]
    fn the_pair_loses_nothing_inside_its_read_window() {
        // Woken up to window − offset late, the result is still there.
        assert_eq!(lost_after_late(0.0, O, W, P, 2), 0);
        assert_eq!(lost_after_late(W - O - 1e-6, O, W, P, 2), 0);
    }

    #[test]
    fn the_pair_loses_one_result_per_period_past_the_window() {
        // Just past sample k's window: k is gone (its converter was triggered
        // again), k+1 on the other converter is held one period longer.
        assert_eq!(lost_after_late(W - O + 1e-6, O, W, P, 2), 1);
        assert_eq!(lost_after_late(W - O + P - 1e-6, O, W, P, 2), 1);
        // A period past it, k+1 is gone too; two periods, k+2.
        assert_eq!(lost_after_late(W - O + P + 1e-6, O, W, P, 2), 2);
        assert_eq!(lost_after_late(W - O + 2.0 * P + 1e-6, O, W, P, 2), 3);
    }

    #[test]
    fn a_fifo_loses_only_what_overflowed_it() {
        // A FIFO of 4: 4 periods late is caught up, 5 loses one, 10 loses six.
        let p = 1.0 / 5000.0;
        assert_eq!(lost_after_late(4.5 * p, 0.0, 0.0, p, 4), 0);
        assert_eq!(lost_after_late(5.5 * p, 0.0, 0.0, p, 4), 1);
        assert_eq!(lost_after_late(10.0 * p + 1e-9, 0.0, 0.0, p, 4), 6);
    }
}
