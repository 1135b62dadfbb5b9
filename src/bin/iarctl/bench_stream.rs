//! `iarctl bench stream`: the daemon's subscriber streams beside bare tonic streams of
//! the same messages in the same run: one sample source on the runtime fanned out to
//! every subscriber, as the daemon does (the target's baseline); a stream per
//! subscriber making its own samples (no fan-out wait); and the fan-out fed through
//! the daemon's thread hop (to tell the architecture's cost from the code's). `--cpu`
//! places the sampler and every server's runtime on one CPU and the subscribers on
//! the others. Then the sampling loop's losses and underruns with the subscribers on, beside
//! a cyclictest-style loop; slow readers on the push and the pull stream; what frozen
//! clients hold in the daemon. Figures printed, nothing asserted.

use super::Failure;
use super::bench_cmd::{in_process_daemon, other, percentiles, wait_ready};
use iar::das::DasProfile;
use iar::grpc::pb;
use pb::position_service_client::PositionServiceClient;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};
use tonic::transport::Channel;
use tonic::{Request, Response, Status};

fn unix_now_ns() -> i64 {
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
#[derive(Clone, Copy)]
enum Source {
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
    let ticks = iar::sampler::WakeupListener::new(Arc::new(iar::sampler::Wakeup::periodic(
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
fn bare_sample(k: u64, rate_hz: f64) -> pb::PositionSample {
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
/// (`iar::sampler::Wakeup`); a task on the server's runtime awaits it and
/// broadcasts to the streams — the daemon's architecture without a DAS, an engine
/// or the lab. Runs until `stop`; call inside the server's runtime.
fn hopped_source(
    rate_hz: f64,
    priority: i32,
    tx: tokio::sync::broadcast::Sender<pb::PositionSample>,
    stop: tokio_util::sync::CancellationToken,
) -> std::io::Result<()> {
    let (mut ring_tx, mut ring_rx) = rtrb::RingBuffer::<pb::PositionSample>::new(4096);
    let wake = Arc::new(iar::sampler::Wakeup::new()?);
    let rung = iar::sampler::WakeupListener::new(wake.clone())?;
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
/// the daemon's runtime is (`cpu`).
fn bare_server(
    rate_hz: f64,
    source: Source,
    cpu: Option<usize>,
) -> Result<(std::net::SocketAddr, tokio_util::sync::CancellationToken), Failure> {
    let stop = tokio_util::sync::CancellationToken::new();
    let (tx, rx) = std::sync::mpsc::channel();
    let s = stop.clone();
    std::thread::spawn(move || {
        let Ok(rt) = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .on_thread_start(iar::sampler::runtime_pinning(cpu.into_iter().collect()))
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
        .map_err(|_| other("the baseline server did not bind"))?;
    Ok((addr, stop))
}

/// What N push subscribers saw.
#[derive(Default)]
struct Seen {
    latency_us: Vec<f64>,
    received: u64,
    gaps: u64,
    jumps: u64,
    subscribers_done: u32,
}

impl Seen {
    /// Another slice's, pooled; `subscribers_done` counts those that finished every
    /// slice.
    fn absorb(&mut self, other: Seen) {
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
async fn push_subscribers(url: &str, n: u32, seconds: f64) -> Seen {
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
struct Freezable {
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

async fn freezable_channel(
    addr: std::net::SocketAddr,
    frozen: Arc<AtomicBool>,
) -> Result<Channel, Failure> {
    let connector = tower::service_fn(move |_: tonic::transport::Uri| {
        let frozen = frozen.clone();
        async move {
            let io = tokio::net::TcpStream::connect(addr).await?;
            io.set_nodelay(true)?;
            Ok::<_, std::io::Error>(hyper_util::rt::TokioIo::new(Freezable { io, frozen }))
        }
    });
    tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
        .map_err(other)?
        .connect_with_connector(connector)
        .await
        .map_err(other)
}

/// Bytes in the kernel send queues of the sockets serving `port` (`/proc/net/tcp`'s
/// `tx_queue` of the connections whose local port it is).
fn server_send_queue_bytes(port: u16) -> Option<u64> {
    let text = std::fs::read_to_string("/proc/net/tcp").ok()?;
    let want = format!(":{port:04X}");
    let mut total = 0;
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split_whitespace().collect();
        // sl local rem st tx_queue:rx_queue …; st 01 = ESTABLISHED.
        if f.len() > 4 && f[1].ends_with(&want) && f[3] == "01" {
            let tx = f[4].split(':').next()?;
            total += u64::from_str_radix(tx, 16).ok()?;
        }
    }
    Some(total)
}

fn rss_kib(pid: u32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
}

/// `b − a` in KiB, or why not.
fn kib(a: Option<u64>, b: Option<u64>) -> String {
    match (a, b) {
        (Some(a), Some(b)) => format!("{:.0} KiB", (b as f64 - a as f64) / 1024.0),
        _ => "unavailable".into(),
    }
}

fn print_latency(name: &str, s: &Seen, expected: u64) -> (f64, f64) {
    let (p50, p99, p999, max) = percentiles(s.latency_us.clone());
    println!(
        "  {name:<8} p50 {p50:7.0} µs  p99 {p99:7.0} µs  p99.9 {p999:7.0} µs  max {max:8.0} µs   received {} of ≈{expected} ({} subscribers), gap counts {}, sequence jumps {}",
        s.received, s.subscribers_done, s.gaps, s.jumps
    );
    (p50, p99)
}

/// Frozen subscribers: K push streams, then K pull streams, on a connection whose
/// reads stop after the first batch; what the daemon holds for them.
async fn frozen(
    addr: std::net::SocketAddr,
    url: &str,
    k: u32,
    hold_s: f64,
    stall_s: f64,
) -> Result<(), Failure> {
    let sys = || pb::system_service_client::SystemServiceClient::connect(url.to_string());
    let subscribers = || async {
        Ok::<_, Failure>(
            sys()
                .await
                .map_err(other)?
                .get_status(pb::GetStatusRequest {})
                .await
                .map_err(other)?
                .into_inner()
                .subscribers,
        )
    };
    // Until the daemon counts `to` subscribers again: the seconds since `t0`.
    let freed = |to: u32, t0: Instant| async move {
        loop {
            if subscribers().await? <= to {
                return Ok::<_, Failure>(Some(t0.elapsed().as_secs_f64()));
            }
            if t0.elapsed().as_secs_f64() > 2.0 * stall_s + 5.0 {
                return Ok(None);
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    };
    let pid = std::process::id();
    let before = subscribers().await?;
    let q0 = server_send_queue_bytes(addr.port());
    let rss0 = rss_kib(pid);
    let mut held = Vec::new();
    for _ in 0..k {
        let frozen = Arc::new(AtomicBool::new(false));
        let ch = freezable_channel(addr, frozen.clone()).await?;
        let mut s = PositionServiceClient::new(ch)
            .stream_position(pb::StreamPositionRequest::default())
            .await
            .map_err(other)?
            .into_inner();
        let _ = s.message().await;
        frozen.store(true, Ordering::Relaxed);
        held.push(s);
    }
    let t0 = Instant::now();
    tokio::time::sleep(Duration::from_secs_f64(hold_s)).await;
    let q1 = server_send_queue_bytes(addr.port());
    let rss1 = rss_kib(pid);
    let gone = freed(before, t0).await?;
    println!(
        "{k} frozen push subscribers: after {hold_s} s the daemon's socket send queues +{} ({:.0} KiB each at most: 2 × SO_SNDBUF {} B), process RSS +{}; {}",
        kib(q0, q1),
        2.0 * iar::grpc::server::SEND_BUFFER_BYTES as f64 / 1024.0,
        iar::grpc::server::SEND_BUFFER_BYTES,
        kib(rss0, rss1),
        match gone {
            Some(s) => format!(
                "connections closed by keep-alive {s:.1} s after they froze (no PING answer: stall_s + max(stall_s, 1 s) = {:.1} s)",
                stall_s + stall_s.max(1.0)
            ),
            None => "NOT closed".into(),
        }
    );
    drop(held);

    let before = subscribers().await?;
    let q0 = server_send_queue_bytes(addr.port());
    let mut held = Vec::new();
    for _ in 0..k {
        let frozen = Arc::new(AtomicBool::new(false));
        let ch = freezable_channel(addr, frozen.clone()).await?;
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        let _ = tx
            .send(pb::PositionDemand {
                options: Some(pb::StreamPositionRequest::default()),
                batches: 1,
            })
            .await;
        let mut s = PositionServiceClient::new(ch)
            .subscribe_position(tokio_stream::wrappers::ReceiverStream::new(rx))
            .await
            .map_err(other)?
            .into_inner();
        let _ = s.message().await;
        let _ = tx
            .send(pb::PositionDemand {
                options: None,
                batches: 1,
            })
            .await;
        frozen.store(true, Ordering::Relaxed);
        held.push((s, tx));
    }
    let during = subscribers().await?;
    let q1 = server_send_queue_bytes(addr.port());
    let gone = freed(before, Instant::now()).await?;
    println!(
        "{k} frozen pull subscribers (one batch asked and unread): subscribers {before} → {during}, send queues +{}; {}",
        kib(q0, q1),
        match gone {
            Some(s) => format!("all ended {s:.1} s later (stream.stall_s = {stall_s} s) and freed"),
            None => "NOT ended".into(),
        }
    );
    drop(held);
    Ok(())
}

/// A push subscriber (lossless: latest-only is refused there) and a pull latest-only
/// one, each reading once a second.
async fn slow_readers(url: &str, reads: u32) -> Result<(), Failure> {
    // Two connections: the push stream's may be torn down by its own client.
    let connect = || async {
        Channel::from_shared(url.to_string())
            .map_err(other)?
            .connect()
            .await
            .map_err(other)
    };
    let refused = PositionServiceClient::new(connect().await?)
        .stream_position(pb::StreamPositionRequest {
            lag_policy: pb::LagPolicy::LatestOnly as i32,
            ..Default::default()
        })
        .await;
    let refused = match refused {
        Ok(_) => "ACCEPTED (it cannot keep it)".to_string(),
        Err(e) => format!("{:?}: {}", e.code(), e.message()),
    };
    let mut push = PositionServiceClient::new(connect().await?)
        .stream_position(pb::StreamPositionRequest::default())
        .await
        .map_err(other)?
        .into_inner();
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    let _ = tx
        .send(pb::PositionDemand {
            options: Some(pb::StreamPositionRequest::default()),
            batches: 1,
        })
        .await;
    let mut pull = PositionServiceClient::new(connect().await?)
        .subscribe_position(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .map_err(other)?
        .into_inner();
    let (mut push_age, mut pull_age) = (Vec::new(), Vec::new());
    let (mut push_gap, mut pull_gap) = (0, 0);
    let mut push_end = None;
    let age = |b: &pb::PositionBatch| {
        b.samples.first().map_or(f64::NAN, |x| {
            (unix_now_ns() - x.wall_time_unix_ns) as f64 / 1e9
        })
    };
    for k in 0..=reads {
        if k > 0 {
            tokio::time::sleep(Duration::from_secs(1)).await;
            let _ = tx
                .send(pb::PositionDemand {
                    options: None,
                    batches: 1,
                })
                .await;
        }
        if push_end.is_none() {
            // The push stream's client may give up on its own: h2 ≥ 0.4.13 budgets
            // the small DATA frames it holds unread (half its connection window's
            // worth of 256-byte charges) and sends GOAWAY ENHANCE_YOUR_CALM past it.
            match push.message().await {
                Ok(Some(a)) => {
                    push_age.push(age(&a));
                    push_gap += a.gap_count;
                }
                Ok(None) => push_end = Some(format!("ended after {k} reads")),
                Err(e) => push_end = Some(format!("failed at read {k}: {}", e.message())),
            }
        }
        let b = pull
            .message()
            .await
            .map_err(other)?
            .ok_or_else(|| other("pull ended"))?;
        pull_age.push(age(&b));
        pull_gap += b.gap_count;
    }
    let fmt = |v: &[f64]| {
        v.iter()
            .skip(1)
            .map(|a| format!("{:.3}", a))
            .collect::<Vec<_>>()
            .join(" ")
    };
    println!("StreamPosition with LAG_POLICY_LATEST_ONLY: {refused}");
    println!("subscribers reading one batch a second, age of each sample read (s):");
    println!(
        "  StreamPosition (push, lossless: as old as the reader is slow): {}   gap counts {push_gap}{}",
        fmt(&push_age),
        push_end.map_or(String::new(), |e| format!(" ({e})"))
    );
    println!(
        "  SubscribePosition (pull, latest-only): {}   gap counts {pull_gap}",
        fmt(&pull_age)
    );
    Ok(())
}

pub fn stream(
    subscribers: u32,
    rate: f64,
    seconds: f64,
    das: DasProfile,
    priority: i32,
    cpu: Option<usize>,
) -> Result<(), Failure> {
    // Frozen and dropped clients leave sockets that a write finds closed: with SIGPIPE
    // at its default (main sets it, for `| head`) that killed the whole bench without
    // a word. Blocked here, before any thread starts, every thread inherits the mask
    // and a closed socket is an error.
    // SAFETY: sigset operations on a local set, then this thread's own mask.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGPIPE);
        libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
    }
    let state = std::env::temp_dir().join(format!("iar-bench-{}", std::process::id()));
    let profile = match das {
        DasProfile::Ad1170 => "ad1170",
        DasProfile::Modern => "modern",
    };
    const STALL_S: f64 = 2.0;
    // `--cpu` was checked against this process's CPUs when it was parsed.
    let placement = match cpu {
        Some(c) => format!("cpu = {c}\nruntime_cpus = [{c}]\n"),
        None => String::new(),
    };
    let text = format!(
        "listen = \"127.0.0.1:0\"\nstate_dir = {:?}\n[das]\nprofile = \"{profile}\"\nrate_hz = {rate}\n[stream]\nbuffer_samples = 65536\nstall_s = {STALL_S}\n[rt]\npriority = {}\n{placement}",
        state, priority
    );
    let (addr, shutdown, daemon) = in_process_daemon(&text)?;
    // The subscribers on every CPU but the daemon's.
    let others: Vec<usize> = match cpu {
        Some(c) => iar::sampler::allowed_cpus()
            .map_err(other)?
            .into_iter()
            .filter(|&o| o != c)
            .collect(),
        None => Vec::new(),
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .on_thread_start(iar::sampler::runtime_pinning(others))
        .enable_all()
        .build()
        .map_err(other)?;
    let daemon_ref = &daemon;
    let result = rt.block_on(async move {
        let url = format!("http://{addr}");
        wait_ready(&url, daemon_ref).await?;
        let rate_hz = pb::calibration_service_client::CalibrationServiceClient::connect(url.clone())
            .await
            .map_err(other)?
            .get_config(pb::GetConfigRequest {})
            .await
            .map_err(other)?
            .into_inner()
            .rate_hz;
        let sys = || pb::system_service_client::SystemServiceClient::connect(url.clone());
        let status = || async {
            Ok::<_, Failure>(
                sys().await.map_err(other)?.get_status(pb::GetStatusRequest {}).await.map_err(other)?.into_inner(),
            )
        };
        // Rounds, each the three baselines then the daemon, one after the other on the
        // same machine, a cyclictest-style loop at the sampler's period and priority
        // beside each slice (the same load on all; the daemon slices' is the sampler's
        // baseline). Interleaving cancels the machine's drift (other work comes and
        // goes), and the spread of the per-round ratio is the machine's noise.
        let bare_seconds = seconds.min(60.0);
        let rounds = (bare_seconds / 10.0).ceil().max(1.0) as u32;
        let slice_bare = bare_seconds / f64::from(rounds);
        let slice_daemon = seconds / f64::from(rounds);
        let beside = |s: f64| {
            let period = Duration::from_secs_f64(1.0 / rate_hz);
            let rt = iar::sampler::RtConfig {
                priority,
                cpu,
                ..Default::default()
            };
            std::thread::spawn(move || super::bench_cmd::cyclictest(period, s, &rt))
        };
        let p50 = |s: &Seen| percentiles(s.latency_us.clone()).0;
        // Per stream, fanned out, through the hop, the daemon.
        let mut seen: [Seen; 4] = Default::default();
        let mut ratios = Vec::new();
        let mut base = Vec::new();
        let (mut lost, mut reported, mut underruns, mut overruns) = (0u64, 0u64, 0u64, 0u64);
        let mut st = status().await?;
        for _ in 0..rounds {
            let mut fan_p50 = 0.0;
            for (i, source) in [Source::PerStream, Source::FanOut, Source::Hop(priority)]
                .into_iter()
                .enumerate()
            {
                let (at, stop) = bare_server(rate_hz, source, cpu)?;
                let cyc = beside(slice_bare);
                let one = push_subscribers(&format!("http://{at}"), subscribers, slice_bare).await;
                stop.cancel();
                let _ = cyc.join();
                if i == 1 {
                    fan_p50 = p50(&one);
                }
                seen[i].absorb(one);
            }
            let st0 = status().await?;
            let cyc = beside(slice_daemon);
            let one = push_subscribers(&url, subscribers, slice_daemon).await;
            st = status().await?;
            base.extend(cyc.join().unwrap_or_default());
            // A sample the DAS lost is a jump in every subscriber's sequence.
            let l = st.lost_samples - st0.lost_samples;
            lost += l;
            reported += one.gaps + u64::from(one.subscribers_done) * l;
            underruns += st.trajectory_underruns - st0.trajectory_underruns;
            overruns += st.overruns - st0.overruns;
            ratios.push(p50(&one) / fan_p50.max(1e-9));
            seen[3].absorb(one);
        }
        let [bare, fanned, hopped, dmn] = seen;
        let expected_bare = (rate_hz * bare_seconds) as u64 * u64::from(subscribers);
        let expected = (rate_hz * seconds) as u64 * u64::from(subscribers);
        println!(
            "{subscribers} lossless push subscribers, {profile} at {rate_hz:.1} Hz, in {rounds} rounds of {slice_bare:.0} s per baseline and {slice_daemon:.0} s of the daemon, {} (load average {}):",
            match cpu {
                Some(c) => format!("sampler and servers' runtimes on CPU {c}, subscribers on the others"),
                None => "threads placed by the scheduler".to_string(),
            },
            std::fs::read_to_string("/proc/loadavg").unwrap_or_default().split_whitespace().take(3).collect::<Vec<_>>().join(" ")
        );
        let (b50, b99) = print_latency(&format!("bare ({bare_seconds} s)"), &bare, expected_bare);
        let (f50, f99) = print_latency(
            &format!("bare, one source fanned out ({bare_seconds} s)"),
            &fanned,
            expected_bare,
        );
        let (h50, h99) = print_latency(
            &format!("bare + the daemon's thread hop ({bare_seconds} s)"),
            &hopped,
            expected_bare,
        );
        let (d50, d99) = print_latency(&format!("daemon ({seconds} s)"), &dmn, expected);
        println!(
            "  daemon / bare fanned out (one message per sample to every subscriber, as the daemon sends them): p50 {:.2}× (target ≤ 1.2×), p99 {:.2}×; daemon p99 {:.0} µs (target ≤ 1000 µs)",
            d50 / f50.max(1e-9),
            d99 / f99.max(1e-9),
            d99
        );
        ratios.sort_by(f64::total_cmp);
        println!(
            "  the same p50 ratio round by round (the machine's noise): median {:.2}×, {:.2}–{:.2}× over {rounds} rounds",
            (ratios[(ratios.len() - 1) / 2] + ratios[ratios.len() / 2]) / 2.0,
            ratios[0],
            ratios[ratios.len() - 1],
        );
        println!(
            "  daemon / bare per stream (each stream's own messages, stamped when that stream is polled, after the writes before it): p50 {:.2}×, p99 {:.2}×",
            d50 / b50.max(1e-9),
            d99 / b99.max(1e-9),
        );
        println!(
            "  daemon / bare with the hop: p50 {:.2}×, p99 {:.2}× (the hop from a paced thread to the runtime, an eventfd, costs the hopped baseline's excess over the fanned-out one)",
            d50 / h50.max(1e-9),
            d99 / h99.max(1e-9),
        );
        println!(
            "  daemon loss: sequence jumps {} against gap counts {} + subscribers × {lost} samples the DAS lost (reported): {} unreported; overruns {overruns}",
            dmn.jumps,
            dmn.gaps,
            dmn.jumps.saturating_sub(reported),
        );
        let (c50, c99, c999, cmax) = percentiles(base);
        println!(
            "  the daemon's sampling loop over its {seconds} s with these subscribers: lost {lost} samples, trajectory underruns {underruns}; period error since start p99 ≤ {:.0} µs, max {:.0} µs (log2 buckets)",
            st.period_error_p99_us,
            st.period_error_max_us,
        );
        println!(
            "  the daemon's own share, each sample's age when the bridge published it (since start, log2 buckets): p50 ≤ {:.0} µs, p99 ≤ {:.0} µs, max {:.0} µs",
            st.publish_age_p50_us, st.publish_age_p99_us, st.publish_age_max_us,
        );
        println!(
            "  cyclictest-style baseline beside it, same period and priority: lateness p50 {c50:.0} µs, p99 {c99:.0} µs, p99.9 {c999:.0} µs, max {cmax:.0} µs"
        );
        slow_readers(&url, 4).await?;
        frozen(addr, &url, 10, 1.5, STALL_S).await?;
        Ok::<(), Failure>(())
    });
    shutdown.cancel();
    let _ = daemon.join();
    let _ = std::fs::remove_dir_all(&state);
    result?;
    // Idle RSS of a separate iard process.
    let exe = std::env::current_exe()
        .map_err(other)?
        .with_file_name("iard");
    if exe.exists() {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .map_err(other)?
            .local_addr()
            .map_err(other)?
            .port();
        let dir = std::env::temp_dir().join(format!("iar-bench-rss-{}", std::process::id()));
        let mut child = std::process::Command::new(&exe)
            .args([
                "--listen",
                &format!("127.0.0.1:{port}"),
                "--state-dir",
                dir.to_str().unwrap_or("/tmp"),
            ])
            .stderr(std::process::Stdio::null())
            .spawn()
            .map_err(other)?;
        std::thread::sleep(Duration::from_secs(8));
        let rss = rss_kib(child.id());
        let _ = child.kill();
        let _ = child.wait();
        let _ = std::fs::remove_dir_all(&dir);
        match rss {
            Some(k) => println!(
                "idle iard RSS (simulated lab, 8 s after start): {:.1} MB (target ≤ 30 MB)",
                k as f64 / 1024.0
            ),
            None => println!("idle iard RSS: unavailable"),
        }
    }
    Ok(())
}
