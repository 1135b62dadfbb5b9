//! Connections bounded (issue 19, item 4): every accepted socket is counted, must send
//! its first bytes within a deadline, and past a cap a new one takes the place of the
//! connection that has been silent longest.
//!
//! What this guarantees, and what it does not:
//! - A connection that has not sent [`HANDSHAKE_BYTES`] (the HTTP/2 client preface's
//!   length; a TLS ClientHello is longer) within `connections.handshake_s` is closed.
//!   Connections that completed it and then answer nothing are closed by the HTTP/2
//!   keep-alive (`stream.stall_s`); connections that answer its PINGs are live clients
//!   and stay.
//! - At most `max` connections are served. `max` is kept [`FD_RESERVE`] descriptors
//!   below the process's `RLIMIT_NOFILE` (lowered, with a warning, when the limit is
//!   smaller), so `accept` itself, the state files, SQLite and the serial line always
//!   have descriptors: accepting never fails with EMFILE because of clients.
//! - At the cap, a new connection is accepted and only then — for that connection,
//!   never ahead of one — the connection silent longest is closed to make room: one
//!   still without its handshake first (oldest first), else
//!   an established one silent for at least [`EVICT_SILENT_S`]. So a flood of idle
//!   connections, with or without a handshake, cannot keep a new client — an
//!   EmergencyStop, a health check — out: each new connection displaces an idle one,
//!   and a new client that has sent its preface outlives every handshake-less one.
//!   Only when every one of `max` connections has sent something within
//!   `EVICT_SILENT_S` is the new connection refused (closed at once): that takes `max`
//!   clients that are all active, which this bound cannot tell from real ones.
//! - Evictions, handshake timeouts and refusals are counted (GetStatus) and logged at
//!   most once per [`LOG_EVERY_S`] with the counts since the last line.

use std::collections::HashMap;
use std::io;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll, ready};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::time::{Instant, Sleep};
use tokio_stream::Stream;
use tokio_util::sync::{CancellationToken, WaitForCancellationFutureOwned};

/// Bytes a client must send before `handshake_s`: the HTTP/2 client preface
/// (`PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n`) is 24.
pub const HANDSHAKE_BYTES: u64 = 24;

/// Descriptors kept free below `RLIMIT_NOFILE` for everything but client connections.
pub const FD_RESERVE: u64 = 64;

/// An established connection is displaced only after this long without a byte from
/// it (a live client answers the keep-alive PING, a reading subscriber sends window
/// updates).
pub const EVICT_SILENT_S: f64 = 1.0;

/// How long the accept loop waits for a closed connection's descriptor to go.
pub const CLOSE_WAIT_S: f64 = 1.0;

/// The exhaustion log's rate limit.
pub const LOG_EVERY_S: f64 = 10.0;

/// Counters for GetStatus.
#[derive(Debug, Default)]
pub struct ConnectionStats {
    /// Connections whose descriptor is open (closed ones not yet dropped included).
    pub open: AtomicU64,
    pub accepted: AtomicU64,
    /// Closed for sending no handshake within `handshake_s`.
    pub handshake_timeouts: AtomicU64,
    /// Closed at the cap to make room for a new connection.
    pub evicted: AtomicU64,
    /// New connections closed at once: the cap reached and none idle to displace.
    pub refused: AtomicU64,
    /// `accept` failures (EMFILE, ENFILE, …): retried after a pause.
    pub accept_errors: AtomicU64,
}

struct Entry {
    /// Milliseconds since the table's epoch of the last byte read (or the accept).
    last_read_ms: AtomicU64,
    handshaken: AtomicBool,
    kill: CancellationToken,
}

/// The live connections, shared by the accept loop and every connection.
pub struct Connections {
    /// The cap in force (`connections.max`, lowered to fit `RLIMIT_NOFILE`).
    pub max: u64,
    handshake: Duration,
    epoch: Instant,
    entries: Mutex<HashMap<u64, Arc<Entry>>>,
    next_id: AtomicU64,
    pub stats: ConnectionStats,
    log: Mutex<LogLimit>,
    /// Rung when a connection's descriptor is closed (dropped).
    closed: tokio::sync::Notify,
}

#[derive(Default)]
struct LogLimit {
    last: Option<Instant>,
    /// (evicted, refused, accept errors) at the last line.
    logged: (u64, u64, u64),
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// The process's soft `RLIMIT_NOFILE`, raised to its hard limit where allowed (a
/// daemon that serves connections should not stop at the shell's 1024); `None` when
/// it cannot be read.
pub fn raise_nofile() -> Option<u64> {
    let mut r = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit/setrlimit write or read the struct we pass.
    unsafe {
        if libc::getrlimit(libc::RLIMIT_NOFILE, &mut r) != 0 {
            return None;
        }
        if r.rlim_cur < r.rlim_max {
            let raised = libc::rlimit {
                rlim_cur: r.rlim_max,
                rlim_max: r.rlim_max,
            };
            if libc::setrlimit(libc::RLIMIT_NOFILE, &raised) == 0 {
                r.rlim_cur = r.rlim_max;
            }
        }
    }
    Some(r.rlim_cur)
}

impl Connections {
    /// The cap `max`, lowered to `nofile − FD_RESERVE` (at least 1) when the
    /// descriptor limit is known and smaller; the warning says so.
    pub fn new(max: u64, handshake_s: f64, nofile: Option<u64>) -> (Arc<Self>, Option<String>) {
        let (max, warning) = match nofile {
            Some(n) if max + FD_RESERVE > n => {
                let fit = n.saturating_sub(FD_RESERVE).max(1);
                (
                    fit,
                    Some(format!(
                        "connections.max = {max} does not fit RLIMIT_NOFILE {n} with {FD_RESERVE} descriptors kept for the daemon: at most {fit} connections (raise LimitNOFILE)"
                    )),
                )
            }
            _ => (max, None),
        };
        (
            Arc::new(Self {
                max,
                handshake: Duration::from_secs_f64(handshake_s),
                epoch: Instant::now(),
                entries: Mutex::new(HashMap::new()),
                next_id: AtomicU64::new(0),
                stats: ConnectionStats::default(),
                log: Mutex::new(LogLimit::default()),
                closed: tokio::sync::Notify::new(),
            }),
            warning,
        )
    }

    fn now_ms(&self) -> u64 {
        self.epoch.elapsed().as_millis() as u64
    }

    /// Called once a new connection has been accepted (never ahead of one): at the
    /// cap, closes the connection silent longest (handshake-less first, oldest
    /// first; else an established one silent for `EVICT_SILENT_S`) and waits — at most
    /// `CLOSE_WAIT_S` — until its descriptor is gone, so accepting the next one does
    /// not outrun the closing (the first version counted 2 EMFILEs in 129 evictions).
    /// Nothing to close (every connection active): returns, and `admit` refuses.
    pub async fn make_room(&self) {
        let deadline = Instant::now() + Duration::from_secs_f64(CLOSE_WAIT_S);
        loop {
            let closed = self.closed.notified();
            tokio::pin!(closed);
            closed.as_mut().enable();
            if self.stats.open.load(Ordering::Relaxed) < self.max {
                return;
            }
            {
                let mut entries = lock(&self.entries);
                if entries.len() as u64 >= self.max {
                    let now = self.now_ms();
                    let silent_ms = (EVICT_SILENT_S * 1e3) as u64;
                    let victim = entries
                        .iter()
                        .filter(|(_, e)| {
                            !e.handshaken.load(Ordering::Relaxed)
                                || now.saturating_sub(e.last_read_ms.load(Ordering::Relaxed))
                                    >= silent_ms
                        })
                        .min_by_key(|(_, e)| {
                            (
                                e.handshaken.load(Ordering::Relaxed),
                                e.last_read_ms.load(Ordering::Relaxed),
                            )
                        })
                        .map(|(id, _)| *id);
                    let Some(id) = victim else {
                        return;
                    };
                    if let Some(e) = entries.remove(&id) {
                        e.kill.cancel();
                        self.stats.evicted.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
            // Its descriptor closes when the server drops the connection.
            if tokio::time::timeout_at(deadline, closed).await.is_err() {
                return;
            }
        }
    }

    /// Counts `stream` in; `None` when it was refused (the cap reached and nothing
    /// idle to close: it is closed by being dropped).
    pub fn admit<S>(self: &Arc<Self>, stream: S) -> Option<Limited<S>> {
        let now = self.now_ms();
        let mut entries = lock(&self.entries);
        if entries.len() as u64 >= self.max {
            drop(entries);
            self.stats.refused.fetch_add(1, Ordering::Relaxed);
            self.log_exhaustion();
            return None;
        }
        let id = self.next_id.fetch_add(1, Ordering::Relaxed);
        let entry = Arc::new(Entry {
            last_read_ms: AtomicU64::new(now),
            handshaken: AtomicBool::new(false),
            kill: CancellationToken::new(),
        });
        entries.insert(id, entry.clone());
        drop(entries);
        self.stats.accepted.fetch_add(1, Ordering::Relaxed);
        self.stats.open.fetch_add(1, Ordering::Relaxed);
        self.log_exhaustion();
        Some(Limited {
            killed: Box::pin(entry.kill.clone().cancelled_owned()),
            deadline: Some(Box::pin(tokio::time::sleep(self.handshake))),
            inner: stream,
            entry,
            id,
            table: self.clone(),
            read_bytes: 0,
        })
    }

    /// Logs evictions, refusals and accept errors since the last line, at most once
    /// per `LOG_EVERY_S`.
    fn log_exhaustion(&self) {
        let now = (
            self.stats.evicted.load(Ordering::Relaxed),
            self.stats.refused.load(Ordering::Relaxed),
            self.stats.accept_errors.load(Ordering::Relaxed),
        );
        let mut l = lock(&self.log);
        if now == l.logged
            || l.last
                .is_some_and(|t| t.elapsed() < Duration::from_secs_f64(LOG_EVERY_S))
        {
            return;
        }
        tracing::warn!(
            max = self.max,
            evicted = now.0 - l.logged.0,
            refused = now.1 - l.logged.1,
            accept_errors = now.2 - l.logged.2,
            "connections exhausted: idle connections closed to make room, new ones refused or accept failing"
        );
        l.last = Some(Instant::now());
        l.logged = now;
    }

    fn forget(&self, id: u64) {
        lock(&self.entries).remove(&id);
    }

    /// The accepted sockets of `listener`, each through `setup` and counted in; an
    /// `accept` failure (out of descriptors) is counted, logged (rate-limited) and
    /// retried after a pause instead of being handed on (tonic would retry it at once,
    /// spinning).
    pub fn incoming(
        self: Arc<Self>,
        listener: tokio::net::TcpListener,
        setup: fn(&tokio::net::TcpStream),
    ) -> impl Stream<Item = io::Result<Limited<tokio::net::TcpStream>>> {
        futures_util::stream::unfold((self, listener), move |(table, listener)| async move {
            loop {
                // Room is made only for a connection that is here: evicting before
                // the accept closed the longest-silent connection at the cap while
                // no new client was waiting.
                match listener.accept().await {
                    Ok((s, _)) => {
                        setup(&s);
                        table.make_room().await;
                        if let Some(l) = table.admit(s) {
                            return Some((Ok(l), (table, listener)));
                        }
                    }
                    Err(_) => {
                        table.stats.accept_errors.fetch_add(1, Ordering::Relaxed);
                        table.log_exhaustion();
                        tokio::time::sleep(Duration::from_millis(20)).await;
                    }
                }
            }
        })
    }
}

/// An accepted connection, counted while it lives.
pub struct Limited<S> {
    inner: S,
    entry: Arc<Entry>,
    id: u64,
    table: Arc<Connections>,
    killed: Pin<Box<WaitForCancellationFutureOwned>>,
    /// Until the handshake's bytes have arrived.
    deadline: Option<Pin<Box<Sleep>>>,
    read_bytes: u64,
}

impl<S> Drop for Limited<S> {
    fn drop(&mut self) {
        self.table.forget(self.id);
        self.table.stats.open.fetch_sub(1, Ordering::Relaxed);
        self.table.closed.notify_waiters();
    }
}

fn closed(why: &'static str) -> io::Error {
    io::Error::new(io::ErrorKind::ConnectionAborted, why)
}

impl<S: AsyncRead + Unpin> AsyncRead for Limited<S> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let this = &mut *self;
        if this.killed.as_mut().poll(cx).is_ready() {
            return Poll::Ready(Err(closed("closed to make room for a new connection")));
        }
        if let Some(d) = this.deadline.as_mut() {
            if d.as_mut().poll(cx).is_ready() {
                this.deadline = None;
                this.table
                    .stats
                    .handshake_timeouts
                    .fetch_add(1, Ordering::Relaxed);
                this.table.forget(this.id);
                return Poll::Ready(Err(io::Error::new(
                    io::ErrorKind::TimedOut,
                    "no handshake within connections.handshake_s",
                )));
            }
        }
        let before = buf.filled().len();
        ready!(Pin::new(&mut this.inner).poll_read(cx, buf))?;
        let n = (buf.filled().len() - before) as u64;
        if n > 0 {
            this.entry
                .last_read_ms
                .store(this.table.now_ms(), Ordering::Relaxed);
            this.read_bytes += n;
            if this.deadline.is_some() && this.read_bytes >= HANDSHAKE_BYTES {
                this.deadline = None;
                this.entry.handshaken.store(true, Ordering::Relaxed);
            }
        }
        Poll::Ready(Ok(()))
    }
}

impl<S: AsyncWrite + Unpin> AsyncWrite for Limited<S> {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        data: &[u8],
    ) -> Poll<io::Result<usize>> {
        if self.killed.as_mut().poll(cx).is_ready() {
            return Poll::Ready(Err(closed("closed to make room for a new connection")));
        }
        Pin::new(&mut self.inner).poll_write(cx, data)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        if self.killed.as_mut().poll(cx).is_ready() {
            return Poll::Ready(Err(closed("closed to make room for a new connection")));
        }
        Pin::new(&mut self.inner).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }
}

impl<S: tonic::transport::server::Connected> tonic::transport::server::Connected for Limited<S> {
    type ConnectInfo = S::ConnectInfo;
    fn connect_info(&self) -> Self::ConnectInfo {
        self.inner.connect_info()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    /// An in-memory connection pair, accepted as the accept loop does (room made,
    /// then admitted): (the server's end, counted; the client's end).
    async fn pair(
        c: &Arc<Connections>,
    ) -> Option<(Limited<tokio::io::DuplexStream>, tokio::io::DuplexStream)> {
        c.make_room().await;
        let (server, client) = tokio::io::duplex(1024);
        c.admit(server).map(|s| (s, client))
    }

    #[tokio::test(start_paused = true)]
    async fn a_connection_without_its_handshake_is_closed_at_the_deadline() {
        let (c, _) = Connections::new(10, 2.0, None);
        let (mut quiet, _qc) = pair(&c).await.unwrap();
        let (mut talker, mut tc) = pair(&c).await.unwrap();
        tc.write_all(&[b'P'; 24]).await.unwrap();
        let mut buf = [0u8; 64];
        assert_eq!(talker.read(&mut buf).await.unwrap(), 24);
        let t = Instant::now();
        let e = quiet.read(&mut buf).await.unwrap_err();
        // Virtual time: exactly the deadline.
        assert_eq!(t.elapsed(), Duration::from_secs(2));
        assert_eq!(e.kind(), io::ErrorKind::TimedOut);
        assert_eq!(c.stats.handshake_timeouts.load(Ordering::Relaxed), 1);
        // Dropped by the server after the error, its descriptor is counted out.
        drop(quiet);
        assert_eq!(c.stats.open.load(Ordering::Relaxed), 1);
        // The one that sent its preface is not timed out later.
        tokio::time::sleep(Duration::from_secs(60)).await;
        tc.write_all(b"x").await.unwrap();
        assert_eq!(talker.read(&mut buf).await.unwrap(), 1);
    }

    #[tokio::test(start_paused = true)]
    async fn at_the_cap_a_new_connection_displaces_the_idle_one_silent_longest() {
        let (c, _) = Connections::new(3, 60.0, None);
        // One established and active, one established and silent, one handshake-less.
        let (mut active, mut ac) = pair(&c).await.unwrap();
        let (mut silent, mut sc) = pair(&c).await.unwrap();
        let (mut bare, _bc) = pair(&c).await.unwrap();
        let mut buf = [0u8; 64];
        sc.write_all(&[0; 24]).await.unwrap();
        assert_eq!(silent.read(&mut buf).await.unwrap(), 24);
        ac.write_all(&[0; 24]).await.unwrap();
        assert_eq!(active.read(&mut buf).await.unwrap(), 24);
        tokio::time::sleep(Duration::from_secs(5)).await;
        ac.write_all(b"req").await.unwrap();
        assert_eq!(active.read(&mut buf).await.unwrap(), 3);
        // The cap: the handshake-less one goes first, though it is the newest.
        let (mut n1, mut n1c) = pair(&c).await.unwrap();
        let e = bare.read(&mut buf).await.unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::ConnectionAborted);
        drop(bare);
        n1c.write_all(&[0; 24]).await.unwrap();
        assert_eq!(n1.read(&mut buf).await.unwrap(), 24);
        // Two seconds on, every one is silent past EVICT_SILENT_S: the one silent
        // longest (7 s) goes, not the one that spoke at 5 s nor the newest.
        tokio::time::sleep(Duration::from_secs(2)).await;
        let (_n2, _n2c) = pair(&c).await.unwrap();
        assert!(silent.read(&mut buf).await.is_err());
        drop(silent);
        assert_eq!(c.stats.evicted.load(Ordering::Relaxed), 2);
        assert_eq!(c.stats.open.load(Ordering::Relaxed), 3);
        ac.write_all(b"more").await.unwrap();
        assert_eq!(active.read(&mut buf).await.unwrap(), 4);
        // A dropped connection is counted out.
        drop(n1);
        assert_eq!(c.stats.open.load(Ordering::Relaxed), 2);
    }

    #[tokio::test(start_paused = true)]
    async fn at_the_cap_with_every_connection_active_the_new_one_is_refused() {
        let (c, _) = Connections::new(1, 60.0, None);
        let (mut a, mut ac) = pair(&c).await.unwrap();
        ac.write_all(&[0; 24]).await.unwrap();
        let mut buf = [0u8; 64];
        assert_eq!(a.read(&mut buf).await.unwrap(), 24);
        assert!(pair(&c).await.is_none());
        assert_eq!(c.stats.refused.load(Ordering::Relaxed), 1);
        // Silent past EVICT_SILENT_S, it makes room.
        tokio::time::sleep(Duration::from_secs_f64(EVICT_SILENT_S)).await;
        assert!(pair(&c).await.is_some());
        assert!(a.read(&mut buf).await.is_err());
    }

    #[test]
    fn the_cap_fits_the_descriptor_limit() {
        let (c, w) = Connections::new(1000, 5.0, Some(256));
        assert_eq!(c.max, 256 - FD_RESERVE);
        assert!(w.unwrap().contains("RLIMIT_NOFILE 256"));
        let (c, w) = Connections::new(100, 5.0, Some(1024));
        assert_eq!((c.max, w), (100, None));
    }
}
