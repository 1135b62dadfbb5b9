//! `iarctl bench stream`'s baselines: bare tonic servers streaming the daemon's
//! message type at the daemon's rate in the same run as the daemon — each sample made
//! per stream (`Source::PerStream`), one source fanned out to every stream as the
//! daemon does (`Source::FanOut`), or the fan-out fed from a paced thread through the
//! daemon's one hop (`Source::Hop`: rtrb ring, eventfd) — and what measures both
//! sides: N lossless push subscribers (`push_subscribers`, their latencies, gaps and
//! sequence jumps in `Seen`), a connection whose reads can be frozen
//! (`freezable_channel`), the kernel's send queues of a port and a process's RSS.
//!
//! Reads the wall clock on purpose: each sample is stamped when it is made, and a
//! subscriber's latency is its age on arrival.

use crate::grpc::pb;
use pb::position_service_client::PositionServiceClient;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};
use tonic::transport::Channel;
use tonic::{Request, Response, Status};

/// The wall clock now, Unix nanoseconds (what the daemon stamps a sample with).
pub fn unix_now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64)
}

/// The baselines: a bare tonic server streaming the daemon's message type at the
/// daemon's rate, each sample stamped when it is made (as the daemon stamps a sample
/// when the sampling thread has it).
struct Bare {
    rate_hz: f64,
    /// The fanned-out baselines' broadcast (None: a tokio interval per stream).
    fanned: Option<tokio::sync::broadcast::Sender<pb::PositionSample>>,
}

/// Where a baseline's samples come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    /// A tokio interval in each stream, stamped as that stream makes its sample:
    /// each subscriber gets its own messages, and no stream waits for another.
    PerStream,
    /// One paced task on the runtime (a timerfd, for the daemon's µs pacing) makes
    /// each sample once, stamped, and broadcasts it to every stream: the same
    /// messages to all, as the daemon sends them, with no thread in between.
    FanOut,
    /// The fan-out fed from a paced thread at this SCHED_FIFO priority through the
    /// daemon's hop (rtrb, eventfd).
    Hop(i32),
}

/// The fan-out baseline's source: a task on the server's runtime woken by a timerfd at
/// the rate, one sample per period elapsed, each stamped as it is made and broadcast.
fn fanned_source(
    rate_hz: f64,
    tx: tokio::sync::broadcast::Sender<pb::PositionSample>,
    stop: tokio_util::sync::CancellationToken,
) -> std::io::Result<()> {
    let ticks = crate::sampler::WakeupListener::new(Arc::new(crate::sampler::Wakeup::periodic(
        Duration::from_secs_f64(1.0 / rate_hz),
    )?))?;
    tokio::spawn(async move {
        let mut k = 0u64;
        loop {
            let n = tokio::select! {
                _ = stop.cancelled() => break,
                r = ticks.rung() => match r { Ok(n) => n, Err(_) => break },
            };
            for _ in 0..n {
                k += 1;
                let _ = tx.send(bare_sample(k, rate_hz));
            }
        }
    });
    Ok(())
}

/// A sample of the daemon's magnitudes (so the messages encode alike), stamped now.
pub fn bare_sample(k: u64, rate_hz: f64) -> pb::PositionSample {
    pb::PositionSample {
        sequence: k,
        sample_time_s: k as f64 / rate_hz,
        wall_time_unix_ns: unix_now_ns(),
        position_in: 5.000_123,
        velocity_in_s: 1e-5,
        accel_in_s2: -2e-4,
        bias_g: 1.2e-4,
        bias_rate_g_per_s: 1e-7,
        scale_factor: 1.000_3,
        time_since_zupt_s: k as f64 / rate_hz,
        state: pb::MotionState::AtRest as i32,
        encoder_in: Some(5.0),
        position_sigma_in: 3e-4,
    }
}

/// The daemon's one thread hop and nothing else: a paced thread (the sampler's
/// priority) stamps each sample, pushes it on an rtrb ring and rings an eventfd
/// (`crate::sampler::Wakeup`); a task on the server's runtime awaits it and
/// broadcasts to the streams — the daemon's architecture without a DAS, an engine
/// or the lab. Runs until `stop`; call inside the server's runtime.
fn hopped_source(
    rate_hz: f64,
    priority: i32,
    tx: tokio::sync::broadcast::Sender<pb::PositionSample>,
    stop: tokio_util::sync::CancellationToken,
) -> std::io::Result<()> {
    let (mut ring_tx, mut ring_rx) = rtrb::RingBuffer::<pb::PositionSample>::new(4096);
    let wake = Arc::new(crate::sampler::Wakeup::new()?);
    let rung = crate::sampler::WakeupListener::new(wake.clone())?;
    let s = stop.clone();
    tokio::spawn(async move {
        loop {
            tokio::select! {
                _ = s.cancelled() => break,
                r = rung.rung() => if r.is_err() { break },
            }
            while let Ok(x) = ring_rx.pop() {
                let _ = tx.send(x);
            }
        }
    });
    std::thread::spawn(move || {
        if priority > 0 {
            // SAFETY: plain libc call on this thread.
            unsafe {
                let p = libc::sched_param {
                    sched_priority: priority,
                };
                libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &p);
            }
        }
        let period = Duration::from_secs_f64(1.0 / rate_hz);
        let start = Instant::now();
        let mut k = 0u64;
        while !stop.is_cancelled() {
            k += 1;
            let deadline = start + period * k as u32;
            let now = Instant::now();
            if now < deadline {
                std::thread::sleep(deadline - now);
            }
            let _ = ring_tx.push(bare_sample(k, rate_hz));
            wake.wake();
        }
    });
    Ok(())
}

type Batches = Pin<Box<dyn tokio_stream::Stream<Item = Result<pb::PositionBatch, Status>> + Send>>;

#[tonic::async_trait]
impl pb::position_service_server::PositionService for Bare {
    type StreamPositionStream = Batches;
    type SubscribePositionStream = Batches;

    async fn stream_position(
        &self,
        _: Request<pb::StreamPositionRequest>,
    ) -> Result<Response<Batches>, Status> {
        use futures_util::StreamExt;
        let rate_hz = self.rate_hz;
        if let Some(tx) = &self.fanned {
            let s = tokio_stream::wrappers::BroadcastStream::new(tx.subscribe()).filter_map(
                |x| async move {
                    x.ok().map(|x| {
                        Ok(pb::PositionBatch {
                            samples: vec![x],
                            gap_count: 0,
                        })
                    })
                },
            );
            return Ok(Response::new(Box::pin(s)));
        }
        let tick = tokio::time::interval(Duration::from_secs_f64(1.0 / rate_hz));
        let s = tokio_stream::wrappers::IntervalStream::new(tick)
            .enumerate()
            .map(move |(k, _)| {
                Ok(pb::PositionBatch {
                    samples: vec![bare_sample(k as u64, rate_hz)],
                    gap_count: 0,
                })
            });
        Ok(Response::new(Box::pin(s)))
    }

    async fn subscribe_position(
        &self,
        _: Request<tonic::Streaming<pb::PositionDemand>>,
    ) -> Result<Response<Batches>, Status> {
        Err(Status::unimplemented("the baseline pushes only"))
    }
    type StreamDasSamplesStream =
        Pin<Box<dyn tokio_stream::Stream<Item = Result<pb::DasSampleBatch, Status>> + Send>>;
    async fn stream_das_samples(
        &self,
        _: Request<pb::StreamPositionRequest>,
    ) -> Result<Response<Self::StreamDasSamplesStream>, Status> {
        Err(Status::unimplemented("the baseline pushes positions only"))
    }
    async fn get_position(
        &self,
        _: Request<pb::GetPositionRequest>,
    ) -> Result<Response<pb::PositionSample>, Status> {
        Err(Status::unimplemented("baseline"))
    }
    async fn zupt(
        &self,
        _: Request<pb::ZuptRequest>,
    ) -> Result<Response<pb::ZuptResponse>, Status> {
        Err(Status::unimplemented("baseline"))
    }
    async fn set_position(
        &self,
        _: Request<pb::SetPositionRequest>,
    ) -> Result<Response<pb::SetPositionResponse>, Status> {
        Err(Status::unimplemented("baseline"))
    }
}

/// The bare server on a 2-worker runtime of its own, as the daemon has, pinned where
/// the daemon's runtime is (`cpu`): its address, and the token that stops it (and
/// its source) when cancelled. Only `StreamPosition` is served, one sample per batch.
pub fn bare_server(
    rate_hz: f64,
    source: Source,
    cpu: Option<usize>,
) -> std::io::Result<(std::net::SocketAddr, tokio_util::sync::CancellationToken)> {
    let stop = tokio_util::sync::CancellationToken::new();
    let (tx, rx) = std::sync::mpsc::channel();
    let s = stop.clone();
    std::thread::spawn(move || {
        let Ok(rt) = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .on_thread_start(crate::sampler::runtime_pinning(cpu.into_iter().collect()))
            .enable_all()
            .build()
        else {
            return;
        };
        rt.block_on(async move {
            let Ok(l) = tokio::net::TcpListener::bind("127.0.0.1:0").await else {
                return;
            };
            let Ok(addr) = l.local_addr() else { return };
            let fanned = match source {
                Source::PerStream => None,
                Source::FanOut | Source::Hop(_) => {
                    let (btx, _) = tokio::sync::broadcast::channel(65_536);
                    let started = match source {
                        Source::Hop(priority) => {
                            hopped_source(rate_hz, priority, btx.clone(), s.clone())
                        }
                        _ => fanned_source(rate_hz, btx.clone(), s.clone()),
                    };
                    if started.is_err() {
                        return;
                    }
                    Some(btx)
                }
            };
            let _ = tx.send(addr);
            let _ = tonic::transport::Server::builder()
                .add_service(pb::position_service_server::PositionServiceServer::new(
                    Bare { rate_hz, fanned },
                ))
                .serve_with_incoming_shutdown(
                    tonic::transport::server::TcpIncoming::from(l).with_nodelay(Some(true)),
                    s.cancelled_owned(),
                )
                .await;
        });
    });
    let addr = rx
        .recv_timeout(Duration::from_secs(10))
        .map_err(|_| std::io::Error::other("the baseline server did not bind"))?;
    Ok((addr, stop))
}

/// What N push subscribers saw.
#[derive(Debug, Default)]
pub struct Seen {
    /// Each sample's age when it arrived: now − its wall-clock stamp.
    pub latency_us: Vec<f64>,
    pub received: u64,
    /// The batches' `gap_count`s, summed.
    pub gaps: u64,
    /// Sequence numbers skipped between consecutive samples of one subscriber.
    pub jumps: u64,
    /// Subscribers that connected and read to the end.
    pub subscribers_done: u32,
}

impl Seen {
    /// Another slice's, pooled; `subscribers_done` counts those that finished every
    /// slice.
    pub fn absorb(&mut self, other: Seen) {
        let first = self.received == 0 && self.latency_us.is_empty();
        self.latency_us.extend(other.latency_us);
        self.received += other.received;
        self.gaps += other.gaps;
        self.jumps += other.jumps;
        self.subscribers_done = if first {
            other.subscribers_done
        } else {
            self.subscribers_done.min(other.subscribers_done)
        };
    }
}

/// N lossless push subscribers, each on its own connection, for `seconds`.
pub async fn push_subscribers(url: &str, n: u32, seconds: f64) -> Seen {
    let mut tasks = Vec::new();
    for _ in 0..n {
        let url = url.to_string();
        tasks.push(tokio::spawn(async move {
            let ch = Channel::from_shared(url)
                .ok()?
                .initial_stream_window_size(Some(1 << 20))
                .initial_connection_window_size(Some(1 << 22))
                .tcp_nodelay(true)
                .connect()
                .await
                .ok()?;
            let mut s = PositionServiceClient::new(ch)
                .stream_position(pb::StreamPositionRequest {
                    lag_policy: pb::LagPolicy::Lossless as i32,
                    ..Default::default()
                })
                .await
                .ok()?
                .into_inner();
            let end = Instant::now() + Duration::from_secs_f64(seconds);
            let mut seen = Seen::default();
            let mut prev = None::<u64>;
            while Instant::now() < end {
                let Ok(Some(b)) = s.message().await else {
                    break;
                };
                let now = unix_now_ns();
                seen.gaps += b.gap_count;
                for x in b.samples {
                    seen.latency_us
                        .push((now - x.wall_time_unix_ns) as f64 / 1e3);
                    seen.received += 1;
                    if let Some(p) = prev {
                        seen.jumps += x.sequence.saturating_sub(p + 1);
                    }
                    prev = Some(x.sequence);
                }
            }
            Some(seen)
        }));
    }
    let mut all = Seen::default();
    for t in tasks {
        if let Ok(Some(s)) = t.await {
            all.latency_us.extend(s.latency_us);
            all.received += s.received;
            all.gaps += s.gaps;
            all.jumps += s.jumps;
            all.subscribers_done += 1;
        }
    }
    all
}

/// A connection whose reads can be stopped for good: a client process frozen
/// (SIGSTOP) or wedged, as the kernel sees it — nothing reads its socket.
pub struct Freezable {
    io: tokio::net::TcpStream,
    frozen: Arc<AtomicBool>,
}

impl tokio::io::AsyncRead for Freezable {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut tokio::io::ReadBuf<'_>,
    ) -> Poll<std::io::Result<()>> {
        if self.frozen.load(Ordering::Relaxed) {
            return Poll::Pending; // never woken: frozen
        }
        Pin::new(&mut self.io).poll_read(cx, buf)
    }
}

impl tokio::io::AsyncWrite for Freezable {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<std::io::Result<usize>> {
        Pin::new(&mut self.io).poll_write(cx, buf)
    }
    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.io).poll_flush(cx)
    }
    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.io).poll_shutdown(cx)
    }
}

/// A channel to `addr` over one [`Freezable`] connection: reads stop for good once
/// `frozen` is set.
pub async fn freezable_channel(
    addr: std::net::SocketAddr,
    frozen: Arc<AtomicBool>,
) -> Result<Channel, tonic::transport::Error> {
    let connector = tower::service_fn(move |_: tonic::transport::Uri| {
        let frozen = frozen.clone();
        async move {
            let io = tokio::net::TcpStream::connect(addr).await?;
            io.set_nodelay(true)?;
            Ok::<_, std::io::Error>(hyper_util::rt::TokioIo::new(Freezable { io, frozen }))
        }
    });
    tonic::transport::Endpoint::from_shared(format!("http://{addr}"))?
        .connect_with_connector(connector)
        .await
}

/// Bytes in the kernel send queues of the sockets serving `port` (`/proc/net/tcp`'s
/// `tx_queue` of the connections whose local port it is).
pub fn server_send_queue_bytes(port: u16) -> Option<u64> {
    send_queue_bytes(&std::fs::read_to_string("/proc/net/tcp").ok()?, port)
}

/// The `tx_queue` bytes of the ESTABLISHED connections whose local port is `port`,
/// summed, in `tcp` (the text of `/proc/net/tcp`: a header, then one line a socket,
/// addresses and queues in hexadecimal); None if a queue does not parse.
pub fn send_queue_bytes(tcp: &str, port: u16) -> Option<u64> {
    let want = format!(":{port:04X}");
    let mut total = 0;
    for line in tcp.lines().skip(1) {
        let f: Vec<&str> = line.split_whitespace().collect();
        // sl local rem st tx_queue:rx_queue …; st 01 = ESTABLISHED.
        if f.len() > 4 && f[1].ends_with(&want) && f[3] == "01" {
            let tx = f[4].split(':').next()?;
            total += u64::from_str_radix(tx, 16).ok()?;
        }
    }
    Some(total)
}

/// The resident set of process `pid` in KiB (`VmRSS` of `/proc/PID/status`).
pub fn rss_kib(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
}

#[cfg(test)]
mod tests {
    use super::*;

    const RATE_HZ: f64 = 1000.0;

    /// One lossless push subscription to the server at `addr`.
    async fn subscribe(addr: std::net::SocketAddr) -> tonic::Streaming<pb::PositionBatch> {
        PositionServiceClient::connect(format!("http://{addr}"))
            .await
            .expect("the baseline server accepts")
            .stream_position(pb::StreamPositionRequest {
                lag_policy: pb::LagPolicy::Lossless as i32,
                ..Default::default()
            })
            .await
            .expect("StreamPosition is served")
            .into_inner()
    }

    /// The next `n` batches (each within 10 s: the server paces at 1 kHz).
    async fn read(s: &mut tonic::Streaming<pb::PositionBatch>, n: usize) -> Vec<pb::PositionBatch> {
        let mut out = Vec::with_capacity(n);
        for _ in 0..n {
            let b = tokio::time::timeout(Duration::from_secs(10), s.message())
                .await
                .expect("a batch within 10 s")
                .expect("the stream does not fail")
                .expect("the stream does not end");
            out.push(b);
        }
        out
    }

    /// The samples of `batches`, after checking the framing every baseline promises:
    /// one sample per batch, no gap reported, each stamped with its own sample time
    /// (k / rate, as the daemon's sample clock counts) and `n` batches holding `n`
    /// consecutive sequence numbers.
    fn consecutive(batches: Vec<pb::PositionBatch>) -> Vec<pb::PositionSample> {
        let n = batches.len();
        let samples: Vec<pb::PositionSample> = batches
            .into_iter()
            .map(|b| {
                assert_eq!(b.samples.len(), 1, "one sample per batch");
                assert_eq!(b.gap_count, 0);
                b.samples.into_iter().next().unwrap()
            })
            .collect();
        assert_eq!(samples.len(), n);
        for w in samples.windows(2) {
            assert_eq!(w[1].sequence, w[0].sequence + 1, "consecutive sequences");
        }
        for x in &samples {
            assert_eq!(x.sample_time_s, x.sequence as f64 / RATE_HZ);
        }
        samples
    }

    #[tokio::test]
    async fn fan_out_sends_every_subscriber_the_same_consecutive_samples() {
        let (addr, stop) = bare_server(RATE_HZ, Source::FanOut, None).unwrap();
        let mut a = subscribe(addr).await;
        let first = read(&mut a, 50).await;
        let mut b = subscribe(addr).await;
        let (rest, of_b) = tokio::join!(read(&mut a, 1950), read(&mut b, 100));
        stop.cancel();
        let of_a = consecutive(first.into_iter().chain(rest).collect());
        let of_b = consecutive(of_b);
        // The fan-out makes each sample once: b, subscribed later, gets a's messages,
        // stamp for stamp (a stream of its own would stamp its own).
        let start = of_b[0].sequence;
        assert!(
            start >= of_a[50].sequence,
            "b subscribed after a's 50th sample"
        );
        let offset = (start - of_a[0].sequence) as usize;
        assert!(
            offset + of_b.len() <= of_a.len(),
            "b's samples lie within a's 2 s"
        );
        assert_eq!(&of_a[offset..offset + of_b.len()], &of_b[..]);
    }

    #[tokio::test]
    async fn per_stream_gives_each_subscriber_its_own_samples_from_zero() {
        let (addr, stop) = bare_server(RATE_HZ, Source::PerStream, None).unwrap();
        let mut a = subscribe(addr).await;
        let of_a = consecutive(read(&mut a, 200).await);
        let mut b = subscribe(addr).await;
        let of_b = consecutive(read(&mut b, 100).await);
        stop.cancel();
        // Each stream's own interval, counted from its first tick: b, subscribed
        // 200 samples after a, starts where a did.
        assert_eq!(of_a[0].sequence, 0);
        assert_eq!(of_b[0].sequence, 0);
    }

    #[tokio::test]
    async fn the_hop_delivers_the_paced_threads_samples_in_order() {
        let (addr, stop) = bare_server(RATE_HZ, Source::Hop(0), None).unwrap();
        let mut a = subscribe(addr).await;
        let of_a = consecutive(read(&mut a, 500).await);
        stop.cancel();
        // The thread counts from 1 (`k += 1` before the first push): a subscriber
        // that joins later starts past it, never before.
        assert!(of_a[0].sequence >= 1);
    }

    #[tokio::test]
    async fn push_subscribers_count_what_the_fan_out_sends_and_no_jumps() {
        let t0 = Instant::now();
        let (addr, stop) = bare_server(RATE_HZ, Source::FanOut, None).unwrap();
        let seen = push_subscribers(&format!("http://{addr}"), 3, 0.5).await;
        let elapsed_s = t0.elapsed().as_secs_f64();
        stop.cancel();
        assert_eq!(seen.subscribers_done, 3);
        assert_eq!(
            (seen.gaps, seen.jumps),
            (0, 0),
            "a lossless fan-out loses nothing"
        );
        assert_eq!(
            seen.latency_us.len() as u64,
            seen.received,
            "one age per sample"
        );
        assert!(
            seen.latency_us.iter().all(|&l| l >= 0.0),
            "ages are not negative"
        );
        // The source makes one sample per 1 ms period since the server started, and
        // each subscriber gets each at most once: at most rate × elapsed each.
        let most = 3 * ((RATE_HZ * elapsed_s) as u64 + 1);
        assert!(
            seen.received > 0 && seen.received <= most,
            "{} of at most {most}",
            seen.received
        );
    }

    #[test]
    fn absorb_pools_slices_and_counts_subscribers_that_finished_all() {
        let slice = |n: u64, done: u32| Seen {
            latency_us: vec![1.0; n as usize],
            received: n,
            gaps: 1,
            jumps: 2,
            subscribers_done: done,
        };
        let mut all = Seen::default();
        for (n, done) in [(10, 3), (20, 2), (30, 3)] {
            all.absorb(slice(n, done));
        }
        assert_eq!(all.received, 60);
        assert_eq!(all.latency_us.len(), 60);
        assert_eq!((all.gaps, all.jumps), (3, 6));
        assert_eq!(
            all.subscribers_done, 2,
            "only two finished the second slice"
        );
    }

    #[test]
    fn send_queues_sum_the_established_connections_of_the_local_port() {
        // Port 50051 = 0xC383. Lines: two established connections served on it (tx
        // 0x400 and 0x10 bytes), its listening socket (st 0A), a connection *to* it
        // from a local client (remote port 50051: not the server's queue), another port.
        let tcp = "  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  timeout inode
   0: 0100007F:C383 00000000:0000 0A 00000000:00000000 00:00000000 00000000  1000        0 1
   1: 0100007F:C383 0100007F:D431 01 00000400:00000000 00:00000000 00000000  1000        0 2
   2: 0100007F:C383 0100007F:D432 01 00000010:00000000 00:00000000 00000000  1000        0 3
   3: 0100007F:D431 0100007F:C383 01 00009999:00000000 00:00000000 00000000  1000        0 4
   4: 0100007F:1F90 0100007F:D433 01 00000777:00000000 00:00000000 00000000  1000        0 5
";
        assert_eq!(send_queue_bytes(tcp, 50051), Some(0x400 + 0x10));
        assert_eq!(send_queue_bytes(tcp, 8080), Some(0x777));
        assert_eq!(send_queue_bytes(tcp, 1), Some(0));
    }

    #[test]
    fn a_bare_sample_encodes_every_field_the_daemon_sends() {
        use prost::Message;
        // Protobuf by hand: 10 doubles (tag + 8 bytes; sample_time and
        // time_since_zupt are 1/rate, not the default 0, so they are sent), sequence 1
        // (tag + 1), the state AtRest = 1 (tag + 1), a wall stamp of ≈ 1.8e18 ns
        // (61 bits: tag + 9 varint bytes until 2043).
        let x = bare_sample(1, RATE_HZ);
        assert_eq!(x.encoded_len(), 10 * 9 + 2 + 2 + 10);
        // The batch: field 1, length 104 (one byte), the message; gap_count 0 omitted.
        let b = pb::PositionBatch {
            samples: vec![x],
            gap_count: 0,
        };
        assert_eq!(b.encoded_len(), 1 + 1 + 104);
    }
}
