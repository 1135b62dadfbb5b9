//! The table driver: commands the controller over a [`Transport`], reads position
//! and status with timeouts and bounded retries, and waits for moves. Blocking, for
//! a thread of its own; [`AsyncTable`] wraps it for the daemon. It tells time and
//! waits only through its [`DriverClock`] (the wall clock by default, the virtual
//! lab's [`VirtualClock`](super::clock::VirtualClock) there).

use super::clock::{DriverClock, WallClock};
use super::protocol::{
    AXIS_ADDRESS, Command, CommandError, Frame, Param, Reply, ReplyDecoder, ReplyError, ReplyKind,
    Status,
};
use super::transport::{Transport, no_data_yet};
use super::units::counts_to_inches;
use std::io;
use std::time::Duration;

/// What an abort sends: the axis address, then X (immediate).
pub const ABORT: [Command; 2] = [Command::Address(AXIS_ADDRESS), Command::AbortX];

/// The experiments' standard move (§6.2): 208 interrupts accelerating, 511
/// coasting, 208 decelerating, then G.
pub const STANDARD_MOVE: &str = "D00D001881D01FF00000000D0FE77E3000000000G";

#[derive(Debug, Clone, PartialEq)]
pub struct DriverConfig {
    /// How long to wait for a reply.
    pub reply_timeout: Duration,
    /// Further attempts after a timed-out, garbled or implausible reply.
    pub retries: u32,
    /// Positions outside this range (reported inches) are rejected as implausible.
    pub plausible_min_in: f64,
    pub plausible_max_in: f64,
    /// Status polling period while waiting for a move.
    pub poll_interval: Duration,
    /// Sent by [`Table::setup`]: the listing's address, MH, H, E, F, MA.
    pub setup: Vec<Command>,
    /// Before the n-th retry the driver resynchronises the link (waits
    /// `resync_backoff · 2ⁿ⁻¹`, drains the line, re-sends the axis address): a stray
    /// address byte, line noise or a reset controller costs one retry, not the link.
    pub resync_backoff: Duration,
}

impl Default for DriverConfig {
    fn default() -> Self {
        Self {
            reply_timeout: Duration::from_millis(250),
            retries: 3,
            // The 12 in axis from any reference: a controller reset zeroes the
            // counter where the axis stops, so until it is homed again the
            // reported position may be anywhere in ±12 in (−1 refused the homing
            // run after a reset as implausible).
            plausible_min_in: -13.0,
            plausible_max_in: 13.0,
            poll_interval: Duration::from_millis(10),
            resync_backoff: Duration::from_millis(5),
            setup: vec![
                Command::Address(AXIS_ADDRESS),
                Command::Param(Param::Mh, 1000),
                Command::Home,
                Command::EarlyReady(13),
                Command::MaxVelocity(1000),
                Command::Param(Param::Ma, 7),
            ],
        }
    }
}

/// Table errors, one per way the link or the controller can fail.
#[derive(Debug, thiserror::Error)]
pub enum TableError {
    #[error("no reply to {what} within {after:?}")]
    Timeout { what: &'static str, after: Duration },
    #[error(transparent)]
    Garbled(#[from] ReplyError),
    #[error("table link disconnected: {0}")]
    Disconnected(String),
    #[error("controller fault: {0:?}")]
    Fault(Status),
    #[error("implausible position {position_in} in (expected {min_in}..={max_in} in)")]
    OutOfRange {
        position_in: f64,
        min_in: f64,
        max_in: f64,
    },
    #[error(transparent)]
    Command(#[from] CommandError),
}

impl TableError {
    /// Whether a retry may succeed.
    fn retryable(&self) -> bool {
        matches!(
            self,
            TableError::Timeout { .. } | TableError::Garbled(_) | TableError::OutOfRange { .. }
        )
    }
}

fn disconnected(e: io::Error) -> TableError {
    TableError::Disconnected(e.to_string())
}

/// Link episodes, readable from any thread while the driver works.
#[derive(Debug, Default)]
pub struct LinkStats {
    /// Resynchronisations (drain, re-address) before a retry.
    pub resyncs: std::sync::atomic::AtomicU64,
    /// Requests that failed after every retry.
    pub failures: std::sync::atomic::AtomicU64,
    /// Status queries (`W`) written to the line, each attempt counted.
    pub status_queries: std::sync::atomic::AtomicU64,
    /// Writes holding a command other than the axis address (anything that can
    /// move the table or change its reference): the daemon's own, counted.
    pub commands_sent: std::sync::atomic::AtomicU64,
}

/// The blocking driver, its time from `C` (the wall clock unless injected).
pub struct Table<T: Transport, C: DriverClock = WallClock> {
    io: T,
    decoder: ReplyDecoder,
    cfg: DriverConfig,
    stats: std::sync::Arc<LinkStats>,
    clock: C,
}

impl<T: Transport> Table<T> {
    /// The driver on the wall clock (a real line, a pty, the pipe).
    pub fn new(io: T, cfg: DriverConfig) -> Self {
        Self::with_clock(io, cfg, WallClock::default())
    }
}

impl<T: Transport, C: DriverClock> Table<T, C> {
    /// The driver telling time and waiting by `clock`.
    pub fn with_clock(io: T, cfg: DriverConfig, clock: C) -> Self {
        Self {
            io,
            decoder: ReplyDecoder::new(),
            cfg,
            stats: Default::default(),
            clock,
        }
    }

    /// The driver's clock.
    pub fn clock(&self) -> &C {
        &self.clock
    }

    pub fn config(&self) -> &DriverConfig {
        &self.cfg
    }

    /// The link's episode counters (shared: clone the `Arc` before spawning).
    pub fn stats(&self) -> std::sync::Arc<LinkStats> {
        self.stats.clone()
    }

    /// Drains the line and re-addresses the axis now (no backoff): the stop path's
    /// escalation, when an abort did not take (a deselected or confused controller).
    pub fn resync_now(&mut self) -> Result<(), TableError> {
        self.resync(Duration::ZERO)
    }

    /// Drains the line and re-addresses the axis, after `backoff`.
    fn resync(&mut self, backoff: Duration) -> Result<(), TableError> {
        use std::sync::atomic::Ordering;
        self.stats.resyncs.fetch_add(1, Ordering::Relaxed);
        self.clock.sleep(backoff);
        self.drain_input()?;
        self.send(&[Command::Address(AXIS_ADDRESS)])
    }

    /// Sends commands (validated before anything is written); counted in
    /// `LinkStats::commands_sent` unless only the axis address.
    pub fn send(&mut self, commands: &[Command]) -> Result<(), TableError> {
        if commands.iter().any(|c| !matches!(c, Command::Address(_))) {
            self.stats
                .commands_sent
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        }
        self.write(commands)
    }

    /// Writes commands; a query's (`request`) are not counted as sent commands.
    fn write(&mut self, commands: &[Command]) -> Result<(), TableError> {
        let mut bytes = Vec::new();
        for c in commands {
            c.encode(&mut bytes)?;
        }
        self.io.write_all(&bytes).map_err(disconnected)?;
        self.io.flush().map_err(disconnected)
    }

    /// The configured set-up sequence.
    pub fn setup(&mut self) -> Result<(), TableError> {
        let s = self.cfg.setup.clone();
        self.send(&s)
    }

    fn request(
        &mut self,
        cmd: Command,
        kind: ReplyKind,
        what: &'static str,
    ) -> Result<Reply, TableError> {
        // Stale bytes (a late reply to an earlier, timed-out request) must not be
        // taken for this answer.
        self.drain_input()?;
        self.write(&[cmd])?;
        let deadline = self.clock.now() + self.cfg.reply_timeout;
        let mut buf = [0u8; 64];
        // Once past the deadline, what has arrived is still read (without waiting)
        // before the request times out: a thread descheduled past its deadline does
        // not take a reply waiting in the buffer for silence.
        let mut last_look = false;
        loop {
            if let Some(r) = self.decoder.next_reply(kind)? {
                return Ok(r);
            }
            let now = self.clock.now();
            if now >= deadline && last_look {
                return Err(TableError::Timeout {
                    what,
                    after: self.cfg.reply_timeout,
                });
            }
            last_look = now >= deadline;
            let wait = deadline.saturating_sub(now);
            self.io.set_read_timeout(wait).map_err(disconnected)?;
            match self.io.read(&mut buf) {
                Ok(0) => return Err(TableError::Disconnected("end of stream".into())),
                Ok(n) => self.decoder.push(&buf[..n]),
                Err(e) if no_data_yet(&e) => self.clock.read_found_nothing(wait),
                Err(e) => return Err(disconnected(e)),
            }
        }
    }

    fn drain_input(&mut self) -> Result<(), TableError> {
        self.decoder.clear();
        self.io
            .set_read_timeout(Duration::ZERO)
            .map_err(disconnected)?;
        let mut buf = [0u8; 64];
        loop {
            match self.io.read(&mut buf) {
                Ok(0) => return Err(TableError::Disconnected("end of stream".into())),
                Ok(_) => continue,
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock
                    ) =>
                {
                    return Ok(());
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(disconnected(e)),
            }
        }
    }

    fn with_retries<R>(
        &mut self,
        mut f: impl FnMut(&mut Self) -> Result<R, TableError>,
    ) -> Result<R, TableError> {
        let mut attempt = 0;
        loop {
            match f(self) {
                Err(e) if e.retryable() && attempt < self.cfg.retries => {
                    self.resync(self.cfg.resync_backoff * (1 << attempt.min(10)))?;
                    attempt += 1;
                }
                Err(e) => {
                    self.stats
                        .failures
                        .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    return Err(e);
                }
                r => return r,
            }
        }
    }

    /// Position in counts, as reported (no plausibility check).
    pub fn position_counts(&mut self) -> Result<i32, TableError> {
        self.with_retries(|t| {
            match t.request(Command::OutputPosition, ReplyKind::Position, "Q")? {
                Reply::Position(p) => Ok(p),
                Reply::Status(_) => unreachable_reply(),
            }
        })
    }

    /// Position in inches, retried until plausible.
    pub fn position_in(&mut self) -> Result<f64, TableError> {
        self.with_retries(|t| {
            let Reply::Position(p) =
                t.request(Command::OutputPosition, ReplyKind::Position, "Q")?
            else {
                return unreachable_reply();
            };
            let position_in = counts_to_inches(p as f64);
            let (min_in, max_in) = (t.cfg.plausible_min_in, t.cfg.plausible_max_in);
            if (min_in..=max_in).contains(&position_in) {
                Ok(position_in)
            } else {
                Err(TableError::OutOfRange {
                    position_in,
                    min_in,
                    max_in,
                })
            }
        })
    }

    pub fn status(&mut self) -> Result<Status, TableError> {
        self.with_retries(|t| {
            t.stats
                .status_queries
                .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            match t.request(Command::OutputStatus, ReplyKind::Status, "W")? {
                Reply::Status(s) => Ok(s),
                Reply::Position(_) => unreachable_reply(),
            }
        })
    }

    /// Polls status until the axis is ready and still, or faults, or `timeout`.
    pub fn wait_until_ready(&mut self, timeout: Duration) -> Result<Status, TableError> {
        let deadline = self.clock.now() + timeout;
        loop {
            let s = self.status()?;
            if s.fault() {
                return Err(TableError::Fault(s));
            }
            if s.ready() && !s.moving() {
                return Ok(s);
            }
            if self.clock.now() >= deadline {
                return Err(TableError::Timeout {
                    what: "move completion",
                    after: timeout,
                });
            }
            self.clock.sleep(self.cfg.poll_interval);
        }
    }

    fn counts(inches: f64, what: &str) -> Result<i32, TableError> {
        super::units::command_counts(inches).ok_or_else(|| {
            CommandError::Invalid {
                command: what.into(),
                reason: format!("{inches} in is beyond the controller's seven digits of counts"),
            }
            .into()
        })
    }

    pub fn move_absolute_in(&mut self, position_in: f64) -> Result<(), TableError> {
        let c = Self::counts(position_in, "A")?;
        self.send(&[Command::Absolute(c)])
    }

    pub fn move_incremental_in(&mut self, distance_in: f64) -> Result<(), TableError> {
        let c = Self::counts(distance_in, "I")?;
        self.send(&[Command::Incremental(c)])
    }

    pub fn home(&mut self) -> Result<(), TableError> {
        self.send(&[Command::Home])
    }

    /// Loads contour frames and executes them (D … then G).
    pub fn contour(&mut self, frames: Vec<Frame>) -> Result<(), TableError> {
        self.send(&[Command::Contour(frames), Command::Interpolate])
    }

    /// X: abort with deceleration, after the axis address — line noise may have
    /// deselected the controller (a stray address byte), which would ignore a bare X.
    pub fn abort(&mut self) -> Result<(), TableError> {
        self.send(&ABORT)
    }

    /// Gives back the transport.
    pub fn into_inner(self) -> T {
        self.io
    }
}

fn unreachable_reply<R>() -> Result<R, TableError> {
    // The decoder only yields the kind it was asked for.
    Err(TableError::Disconnected("reply of the wrong kind".into()))
}

/// Frames of a contour string such as [`STANDARD_MOVE`] (`D…` optionally followed
/// by `G`); anything else is refused with the reason.
pub fn parse_contour(text: &str) -> Result<Vec<Frame>, CommandError> {
    let cmds = super::protocol::parse_commands(text)?;
    match cmds.as_slice() {
        [Command::Contour(f)] | [Command::Contour(f), Command::Interpolate] => Ok(f.clone()),
        _ => Err(CommandError::Invalid {
            command: "contour".into(),
            reason: format!("{text:?} is not a D frame string (optionally ending in G)"),
        }),
    }
}

/// Distance (counts) and duration (interrupts) of a contour, computed from its frames
/// with constant acceleration inside each interrupt, starting at rest.
pub fn contour_extent(frames: &[Frame]) -> (f64, u64) {
    let (mut x, mut v, mut n) = (0.0, 0.0, 0u64);
    for f in frames {
        let a = f.accel_counts_per_int2();
        let k = f.interrupts as f64;
        x += v * k + a * k * k / 2.0;
        v += a * k;
        n += f.interrupts as u64;
    }
    (x, n)
}

/// The driver on a thread of its own, for async callers (the daemon).
pub struct AsyncTable {
    worker: Worker,
}

enum Worker {
    /// The driver on its own thread (a real line blocks for each reply).
    Thread(std::sync::mpsc::Sender<Job>),
    /// The driver called in place: for a line that never blocks (the virtual lab's,
    /// whose replies come at once in virtual time), so a call takes no runtime time
    /// and the runtime's clock stays the lab's.
    Inline(std::sync::Arc<std::sync::Mutex<Box<dyn TableOps + Send>>>),
}

type Job = Box<dyn FnOnce(&mut dyn TableOps) + Send>;

/// What the async wrapper can ask of the driver, object-safe so the worker thread
/// can hold a driver over any transport.
pub trait TableOps {
    fn position_in(&mut self) -> Result<f64, TableError>;
    fn status(&mut self) -> Result<Status, TableError>;
    fn send(&mut self, commands: &[Command]) -> Result<(), TableError>;
    fn wait_until_ready(&mut self, timeout: Duration) -> Result<Status, TableError>;
    fn resync_now(&mut self) -> Result<(), TableError>;
}

impl<T: Transport, C: DriverClock> TableOps for Table<T, C> {
    fn position_in(&mut self) -> Result<f64, TableError> {
        Table::position_in(self)
    }
    fn status(&mut self) -> Result<Status, TableError> {
        Table::status(self)
    }
    fn send(&mut self, commands: &[Command]) -> Result<(), TableError> {
        Table::send(self, commands)
    }
    fn wait_until_ready(&mut self, timeout: Duration) -> Result<Status, TableError> {
        Table::wait_until_ready(self, timeout)
    }
    fn resync_now(&mut self) -> Result<(), TableError> {
        Table::resync_now(self)
    }
}

impl AsyncTable {
    /// Moves `table` onto a worker thread.
    pub fn spawn<T: Transport + 'static, C: DriverClock + 'static>(mut table: Table<T, C>) -> Self {
        let (tx, rx) = std::sync::mpsc::channel::<Job>();
        std::thread::Builder::new()
            .name("table-driver".into())
            .spawn(move || {
                for job in rx {
                    job(&mut table);
                }
            })
            .expect("spawning a thread");
        Self {
            worker: Worker::Thread(tx),
        }
    }

    /// Calls `table` in place (see [`Worker`]): only for a transport that never
    /// blocks.
    pub fn inline<T: Transport + 'static, C: DriverClock + 'static>(table: Table<T, C>) -> Self {
        Self {
            worker: Worker::Inline(std::sync::Arc::new(std::sync::Mutex::new(Box::new(table)))),
        }
    }

    async fn call<R: Send + 'static>(
        &self,
        f: impl FnOnce(&mut dyn TableOps) -> Result<R, TableError> + Send + 'static,
    ) -> Result<R, TableError> {
        let tx = match &self.worker {
            Worker::Thread(tx) => tx,
            Worker::Inline(t) => {
                let mut t = t.lock().unwrap_or_else(|e| e.into_inner());
                return f(t.as_mut());
            }
        };
        let (done, wait) = tokio::sync::oneshot::channel();
        let job: Job = Box::new(move |t| {
            let _ = done.send(f(t));
        });
        tx.send(job)
            .map_err(|_| TableError::Disconnected("driver thread ended".into()))?;
        wait.await
            .map_err(|_| TableError::Disconnected("driver thread ended".into()))?
    }

    pub async fn position_in(&self) -> Result<f64, TableError> {
        self.call(|t| t.position_in()).await
    }

    pub async fn status(&self) -> Result<Status, TableError> {
        self.call(|t| t.status()).await
    }

    pub async fn send(&self, commands: Vec<Command>) -> Result<(), TableError> {
        self.call(move |t| t.send(&commands)).await
    }

    pub async fn wait_until_ready(&self, timeout: Duration) -> Result<Status, TableError> {
        self.call(move |t| t.wait_until_ready(timeout)).await
    }

    /// Drains the line and re-addresses the axis.
    pub async fn resync_now(&self) -> Result<(), TableError> {
        self.call(|t| t.resync_now()).await
    }

    /// Queues an abort (address, X) without waiting for it: for drop guards and
    /// monitors, which cannot await. The worker sends it as soon as the request in
    /// hand (at most one reply timeout and its retries) is done. Only the first half
    /// of a stop: `daemon::stop` confirms it.
    pub fn abort_now(&self) {
        match &self.worker {
            Worker::Thread(tx) => {
                let job: Job = Box::new(|t| {
                    let _ = t.send(&ABORT);
                });
                let _ = tx.send(job);
            }
            Worker::Inline(t) => {
                // No call holds the lock across an await, so this never waits long.
                let mut t = t.lock().unwrap_or_else(|e| e.into_inner());
                let _ = t.send(&ABORT);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A line that takes every byte and never answers (a deselected controller),
    /// never blocking, as the virtual lab's.
    struct Silent;

    impl io::Read for Silent {
        fn read(&mut self, _: &mut [u8]) -> io::Result<usize> {
            Err(io::ErrorKind::WouldBlock.into())
        }
    }

    impl io::Write for Silent {
        fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
            Ok(buf.len())
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    impl Transport for Silent {
        fn set_read_timeout(&mut self, _: Duration) -> io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn on_the_virtual_clock_a_silent_line_times_out_by_the_configured_waits() {
        // Four attempts (3 retries) of a 250 ms reply timeout, and before retry n the
        // resync's backoff 5 ms · 2ⁿ⁻¹: 4 · 250 + 5 + 10 + 20 = 1035 ms of the
        // driver's time, none of it waited on the wall clock.
        let cfg = DriverConfig::default();
        let mut t = Table::with_clock(Silent, cfg, super::super::clock::VirtualClock::default());
        let e = t.status().unwrap_err();
        assert!(matches!(e, TableError::Timeout { what: "W", .. }), "{e}");
        assert_eq!(t.clock().now(), Duration::from_millis(1035));
        let stats = t.stats();
        let n = |a: &std::sync::atomic::AtomicU64| a.load(std::sync::atomic::Ordering::Relaxed);
        assert_eq!(
            (
                n(&stats.resyncs),
                n(&stats.failures),
                n(&stats.status_queries)
            ),
            (3, 1, 4)
        );
    }

    #[test]
    fn standard_move_extent_by_hand() {
        // 208·719·a counts with a = 0x1881D/65536, over 927 interrupts.
        let (x, n) = contour_extent(&parse_contour(STANDARD_MOVE).unwrap());
        assert!((x - 208.0 * 719.0 * 100_381.0 / 65_536.0).abs() < 1e-6);
        assert_eq!(n, 927);
        assert!(parse_contour("A5.").is_err());
    }
}
