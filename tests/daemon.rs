//! iard end to end: the daemon in-process on port 0 with the simulated lab over a
//! pseudo-terminal, driven through its gRPC API with generated clients; and the
//! `iard` binary for signals and configuration errors.

mod common;
use common::{STANDARD_MOVE, latest, reach_in, record, system, table_still};
use iar::daemon::config::RawConfig;
use iar::grpc::pb;
use pb::calibration_service_client::CalibrationServiceClient;
use pb::position_service_client::PositionServiceClient;
use pb::system_service_client::SystemServiceClient;
use pb::table_service_client::TableServiceClient;
use std::net::SocketAddr;
use std::sync::OnceLock;
use std::time::{Duration, Instant};
use tokio_util::sync::CancellationToken;
use tonic::transport::Channel;

/// A daemon on its own runtime, for the whole test binary or one test.
struct Daemon {
    addr: SocketAddr,
    shutdown: CancellationToken,
    done: std::sync::Mutex<std::sync::mpsc::Receiver<Result<(), String>>>,
    _state: tempfile::TempDir,
}

fn start(extra_toml: &str, state: Option<tempfile::TempDir>) -> Daemon {
    let state = state.unwrap_or_else(|| tempfile::tempdir().unwrap());
    // SCHED_FIFO where permitted (CI runs as root): on two shared cores a sampler at
    // normal priority is preempted past the AD1170's 1 ms read window and loses
    // samples. Refused, the daemon warns and carries on at normal priority.
    let text = format!(
        "listen = \"127.0.0.1:0\"\nstate_dir = {:?}\n{extra_toml}\n[rt]\npriority = 50\n",
        state.path()
    );
    let mut cfg = RawConfig::from_toml(&text).unwrap().validate().unwrap();
    // The web console (on by default) only where a test asks for it: parallel
    // daemons would all want 127.0.0.1:8080.
    if !text.contains("[web]") {
        cfg.web.listen = None;
    }
    let shutdown = CancellationToken::new();
    let (addr_tx, addr_rx) = std::sync::mpsc::channel();
    let (done_tx, done) = std::sync::mpsc::channel();
    let s = shutdown.clone();
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        let r = rt.block_on(async move {
            let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
            addr_tx.send(listener.local_addr().unwrap()).unwrap();
            iar::service::run(cfg, listener, s).await
        });
        // The runtime's tasks hold the core, and the core the state directory's lock:
        // stopped means released.
        drop(rt);
        let _ = done_tx.send(r.map_err(|e| format!("{e:#}")));
    });
    let addr = addr_rx.recv_timeout(Duration::from_secs(10)).unwrap();
    let d = Daemon {
        addr,
        shutdown,
        done: std::sync::Mutex::new(done),
        _state: state,
    };
    // Ready once GetPosition answers (the lab is set up and sampling).
    rt().block_on(async {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            if let Ok(mut c) = PositionServiceClient::connect(d.url()).await {
                if c.get_position(pb::GetPositionRequest {}).await.is_ok() {
                    return;
                }
            }
            // A daemon that ended (a refused start) says why.
            if let Ok(r) = d.done.lock().unwrap().try_recv() {
                panic!("the daemon ended before serving: {r:?}");
            }
            assert!(Instant::now() < deadline, "daemon did not come up");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    });
    d
}

impl Daemon {
    fn url(&self) -> String {
        format!("http://{}", self.addr)
    }
    fn stop(self) -> tempfile::TempDir {
        self.shutdown.cancel();
        let r = self
            .done
            .lock()
            .unwrap()
            .recv_timeout(Duration::from_secs(10))
            .expect("daemon stopped");
        r.expect("daemon ran cleanly");
        self._state
    }
}

/// A runtime for the clients.
fn rt() -> &'static tokio::runtime::Runtime {
    static RT: OnceLock<tokio::runtime::Runtime> = OnceLock::new();
    RT.get_or_init(|| {
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap()
    })
}

/// The daemon most tests share.
fn shared() -> &'static Daemon {
    static D: OnceLock<Daemon> = OnceLock::new();
    D.get_or_init(|| start("", None))
}

/// Tests that move the table take turns.
fn table_lock() -> std::sync::MutexGuard<'static, ()> {
    static M: std::sync::Mutex<()> = std::sync::Mutex::new(());
    M.lock().unwrap_or_else(|e| e.into_inner())
}

async fn channel(d: &Daemon) -> Channel {
    Channel::from_shared(d.url())
        .unwrap()
        .connect()
        .await
        .unwrap()
}

#[test]
fn the_standard_move_streamed_ends_at_the_encoder_distance() {
    let _t = table_lock();
    let d = shared();
    rt().block_on(async {
        let ch = channel(d).await;
        let mut pos = PositionServiceClient::new(ch.clone());
        let mut table = TableServiceClient::new(ch.clone());
        let rate = CalibrationServiceClient::new(ch.clone())
            .get_config(pb::GetConfigRequest {})
            .await
            .unwrap()
            .into_inner()
            .rate_hz;
        let mut sys = SystemServiceClient::new(ch.clone());
        // Up to five moves: a move during which the daemon lost samples (a busy
        // machine; it reports them and degrades the estimate) does not test accuracy.
        for attempt in 0..5 {
        // Each attempt from 1 in: three standard moves in a row would leave the
        // soft travel (3 × 3.58 in).
        table
            .move_absolute(pb::MoveAbsoluteRequest {
                position_in: 1.0,
                no_wait: false,
            })
            .await
            .unwrap();
        // Settle before the ZUPT: the move reports done within E13 counts of its
        // target while the servo still creeps, the DAS reads 5 ms behind and the 40 Hz
        // 4-pole filter rings for tens of ms; a ZUPT over that tail takes the
        // deceleration for bias.
        tokio::time::sleep(Duration::from_millis(500)).await;
        let lost_before = sys
            .get_status(pb::GetStatusRequest {})
            .await
            .unwrap()
            .into_inner()
            .lost_samples;
        let mut stream = pos
            .stream_position(pb::StreamPositionRequest {
                lag_policy: pb::LagPolicy::Lossless as i32,
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        // At rest: a ZUPT of 200 samples takes the bias (turn-on draw, 2 mrad gravity leak).
        let z = pos
            .zupt(pb::ZuptRequest { samples: 200 })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(z.samples, 200);
        let e0 = table
            .get_table_status(pb::GetTableStatusRequest {})
            .await
            .unwrap()
            .into_inner()
            .encoder_in;
        pos.set_position(pb::SetPositionRequest { position_in: e0 })
            .await
            .unwrap();
        let t0 = Instant::now();
        let after = table
            .contour(pb::ContourRequest {
                frames: STANDARD_MOVE.into(),
                no_wait: false,
            })
            .await
            .unwrap()
            .into_inner();
        assert!(after.ready && !after.moving);
        tokio::time::sleep(Duration::from_millis(300)).await;
        let e1 = table
            .get_table_status(pb::GetTableStatusRequest {})
            .await
            .unwrap()
            .into_inner()
            .encoder_in;
        let window_s = t0.elapsed().as_secs_f64() + 0.5;
        // Drain the stream to now; the last sample carries estimate and encoder.
        let mut last = None;
        let mut prev_seq = None;
        let mut missing = 0;
        let deadline = Instant::now() + Duration::from_secs(2);
        while Instant::now() < deadline {
            let b = tokio::time::timeout(Duration::from_millis(200), stream.message()).await;
            let Ok(Ok(Some(b))) = b else { break };
            assert_eq!(b.gap_count, 0, "a keeping-up subscriber sees no gaps");
            for s in b.samples {
                if let Some(p) = prev_seq {
                    assert!(s.sequence > p);
                    missing += s.sequence - p - 1;
                }
                prev_seq = Some(s.sequence);
                last = Some(s);
            }
        }
        // A jump in sequence numbers is a sample the DAS lost (the sampling loop was
        // late past the converters' one-result buffers): counted, never hidden.
        let lost = sys
            .get_status(pb::GetStatusRequest {})
            .await
            .unwrap()
            .into_inner()
            .lost_samples
            - lost_before;
        assert!(
            missing <= lost,
            "{missing} samples missing from the stream but {lost} reported lost"
        );
        // Every sample streamed went through the bridge, so its age at publish was
        // recorded: a filled histogram (p50 ≥ 1 µs, bucket 0's edge), ordered, and
        // whose p99 bucket cannot lie above the maximum's (upper edge ≤ 2 × max).
        let st = sys.get_status(pb::GetStatusRequest {}).await.unwrap().into_inner();
        assert!(st.publish_age_p50_us >= 1.0, "{st:?}");
        assert!(st.publish_age_p50_us <= st.publish_age_p99_us, "{st:?}");
        assert!(st.publish_age_p99_us <= 2.0 * st.publish_age_max_us.max(1.0), "{st:?}");
        let last = last.expect("samples");
        let encoder = e1 - e0;
        let estimate = last.position_in - e0;
        // The encoder: 208·719·0x1881D/65536 counts = 3.5792 in, less the floor.
        assert!((encoder - 3.579182).abs() < 2e-4, "encoder moved {encoder}");
        // Derived from the configured sensor errors (tests/common: standard_move_tolerance_in).
        let tol = common::standard_move_tolerance_in(window_s, 200.0, rate, encoder);
        let lost_now = sys.get_status(pb::GetStatusRequest {}).await.unwrap().into_inner().lost_samples - lost_before;
        if lost_now > 0 && attempt < 4 {
            eprintln!("attempt {attempt}: {lost_now} samples lost during the move; again");
            continue;
        }
        assert!(
            (estimate - encoder).abs() < tol,
            "estimate {estimate:.5} vs encoder {encoder:.5} (tolerance {tol:.5}; {lost_now} samples lost meanwhile)"
        );
        assert!(
            (last.encoder_in.unwrap() - e1).abs() < 1e-3,
            "the sample carries the encoder"
        );
        // A sample lost during the move degrades the estimate until the next ZUPT or
        // SetPosition (the engine never reports a confident position across a gap).
        if lost_now == 0 {
            assert_eq!(last.state, pb::MotionState::AtRest as i32);
        } else {
            assert!(
                [pb::MotionState::AtRest as i32, pb::MotionState::Degraded as i32]
                    .contains(&last.state),
                "state {} with {lost_now} samples lost",
                last.state
            );
        }
        break;
        }
    });
}

/// Issue 23: a table daemon (the default lab) answers the arm's services UNAVAILABLE
/// naming lab.kind, and says what it is in GetStatus.
#[test]
fn a_table_daemon_answers_the_pose_and_arm_services_unavailable_naming_lab_kind() {
    let d = shared();
    rt().block_on(async {
        let ch = channel(d).await;
        let e = pb::pose_service_client::PoseServiceClient::new(ch.clone())
            .get_pose(pb::GetPoseRequest {})
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::Unavailable);
        assert!(e.message().contains("lab.kind"), "{}", e.message());
        let e = pb::arm_service_client::ArmServiceClient::new(ch.clone())
            .move_joints(pb::MoveJointsRequest {
                joints_rad: vec![0.0; 6],
                ..Default::default()
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::Unavailable);
        assert!(e.message().contains("lab.kind"), "{}", e.message());
        assert_eq!(system(&ch).await.lab_kind, "table");
    });
}

#[test]
fn a_push_stream_refuses_latest_only_and_a_fast_subscriber_gets_no_gaps() {
    let d = shared();
    rt().block_on(async {
        // Latest-only cannot be kept by a push stream (what the client's window holds
        // is as old as the client is slow): refused, naming the stream that keeps it.
        let refused = PositionServiceClient::new(channel(d).await)
            .stream_position(pb::StreamPositionRequest {
                lag_policy: pb::LagPolicy::LatestOnly as i32,
                ..Default::default()
            })
            .await
            .unwrap_err();
        assert_eq!(refused.code(), tonic::Code::InvalidArgument);
        assert!(
            refused.message().contains("lag_policy")
                && refused.message().contains("SubscribePosition"),
            "{}",
            refused.message()
        );
        // Unspecified is lossless on a push stream: every sample in order, no gaps.
        let mut fast = PositionServiceClient::new(channel(d).await)
            .stream_position(pb::StreamPositionRequest {
                batch_size: 10,
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        let mut sys = SystemServiceClient::new(channel(d).await);
        let lost_before = sys
            .get_status(pb::GetStatusRequest {})
            .await
            .unwrap()
            .into_inner()
            .lost_samples;
        let (mut prev, mut n, mut gaps, mut missing) = (None, 0u64, 0u64, 0u64);
        let end = Instant::now() + Duration::from_secs(15);
        while Instant::now() < end {
            let Ok(Some(b)) = fast.message().await else {
                break;
            };
            gaps += b.gap_count;
            assert!(b.samples.len() == 10);
            for s in b.samples {
                if let Some(p) = prev {
                    assert!(s.sequence > p);
                    missing += s.sequence - p - 1;
                }
                prev = Some(s.sequence);
                n += 1;
            }
        }
        assert_eq!(gaps, 0);
        // Any jump in its sequence numbers is a sample the DAS itself lost, reported.
        let lost = sys
            .get_status(pb::GetStatusRequest {})
            .await
            .unwrap()
            .into_inner()
            .lost_samples
            - lost_before;
        assert!(missing <= lost, "{missing} missing, {lost} reported lost");
        assert!(n > 3000, "the fast subscriber kept receiving: {n}");
    });
}

#[test]
fn decimation_and_batches() {
    let d = shared();
    rt().block_on(async {
        let mut s = PositionServiceClient::new(channel(d).await)
            .stream_position(pb::StreamPositionRequest {
                max_rate_hz: 50.0,
                batch_size: 5,
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        let b1 = s.message().await.unwrap().unwrap();
        let b2 = s.message().await.unwrap().unwrap();
        assert_eq!((b1.samples.len(), b2.samples.len()), (5, 5));
        // Every sample says how far to trust it (the filter's 1-σ; it only grows
        // between fixes, so after the start's alignment it is positive).
        assert!(
            b1.samples
                .iter()
                .all(|x| x.position_sigma_in.is_finite() && x.position_sigma_in > 0.0)
        );
        let ts: Vec<f64> = b1
            .samples
            .iter()
            .chain(&b2.samples)
            .map(|x| x.sample_time_s)
            .collect();
        for w in ts.windows(2) {
            let dt = w[1] - w[0];
            assert!(
                (dt - 0.02).abs() < 1.5 / 300.0,
                "50 Hz out of 300 Hz: dt {dt}"
            );
        }
        let e = PositionServiceClient::new(channel(d).await)
            .stream_position(pb::StreamPositionRequest {
                max_rate_hz: -1.0,
                ..Default::default()
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert!(e.message().contains("max_rate_hz") && e.message().contains("-1"));
    });
}

/// A `SubscribePosition` call: the demand sender and the batches.
async fn pull(
    ch: Channel,
    options: pb::StreamPositionRequest,
    batches: u32,
) -> (
    tokio::sync::mpsc::Sender<pb::PositionDemand>,
    Result<tonic::Streaming<pb::PositionBatch>, tonic::Status>,
) {
    let (tx, rx) = tokio::sync::mpsc::channel(16);
    tx.send(pb::PositionDemand {
        options: Some(options),
        batches,
    })
    .await
    .unwrap();
    let s = PositionServiceClient::new(ch)
        .subscribe_position(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .map(|r| r.into_inner());
    (tx, s)
}

fn ask(n: u32) -> pb::PositionDemand {
    pb::PositionDemand {
        options: None,
        batches: n,
    }
}

fn unix_now_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as i64
}

#[test]
fn a_pull_subscriber_reading_once_a_second_gets_fresh_samples_and_counts_the_rest() {
    let d = shared();
    rt().block_on(async {
        let ch = channel(d).await;
        let rate_hz = CalibrationServiceClient::new(ch.clone())
            .get_config(pb::GetConfigRequest {})
            .await
            .unwrap()
            .into_inner()
            .rate_hz;
        let lost0 = system(&ch).await.lost_samples;
        let latest_only = pb::StreamPositionRequest {
            lag_policy: pb::LagPolicy::LatestOnly as i32,
            ..Default::default()
        };
        let (tx, s) = pull(ch.clone(), latest_only, 1).await;
        let mut s = s.unwrap();
        let b1 = s.message().await.unwrap().unwrap();
        assert_eq!(b1.samples.len(), 1);
        let mut prev = b1.samples[0];
        // Three reads a second apart: each is the newest sample when it is asked for.
        for _ in 0..3 {
            tokio::time::sleep(Duration::from_secs(1)).await;
            tx.send(ask(1)).await.unwrap();
            let b = s.message().await.unwrap().unwrap();
            let age_s = (unix_now_ns() - b.samples[0].wall_time_unix_ns) as f64 / 1e9;
            let latest = latest(&ch).await;
            let x = &b.samples[0];
            // The issue's bound: no older than 0.5 s when read (it is a few ms), and
            // at most 0.5 s of samples behind the newest one the daemon has.
            assert!(age_s <= 0.5, "sample {age_s:.3} s old when read");
            assert!(
                (latest.sequence - x.sequence) as f64 <= 0.5 * rate_hz,
                "{} samples behind the latest",
                latest.sequence - x.sequence
            );
            // Every sample between the two reads is accounted for: the sequence counts
            // one per sample period on the sample clock, so Δt·rate samples were taken
            // (an integer up to rounding); all but the one sent are in gap_count,
            // except those the DAS itself lost (reported in lost_samples).
            let taken = ((x.sample_time_s - prev.sample_time_s) * rate_hz).round() as u64;
            assert_eq!(x.sequence - prev.sequence, taken);
            let lost = system(&ch).await.lost_samples - lost0;
            assert!(
                b.gap_count < taken && taken - 1 - b.gap_count <= lost,
                "gap {} for {taken} taken, {lost} lost by the DAS",
                b.gap_count
            );
            // A second apart on the wall clock is ≈ a second of samples (≥ 0.9 s of
            // them however late the client's timer fired).
            assert!(taken as f64 >= 0.9 * rate_hz, "{taken} taken in a second");
            prev = *x;
        }
        drop(tx);

        // Lossless: asked for three batches of 10, it gets 30 consecutive samples.
        let lossless = pb::StreamPositionRequest {
            batch_size: 10,
            lag_policy: pb::LagPolicy::Lossless as i32,
            ..Default::default()
        };
        let (_tx, s) = pull(ch.clone(), lossless, 3).await;
        let mut s = s.unwrap();
        let mut seqs = Vec::new();
        for _ in 0..3 {
            let b = s.message().await.unwrap().unwrap();
            assert_eq!(b.gap_count, 0);
            seqs.extend(b.samples.iter().map(|x| x.sequence));
        }
        let jumps: u64 = seqs.windows(2).map(|w| w[1] - w[0] - 1).sum();
        assert_eq!(seqs.len(), 30);
        assert!(jumps <= system(&ch).await.lost_samples - lost0);

        // Demand past the bound: ⌊512 / 10⌋ = 51 batches of 10 may be owed.
        let (_tx, s) = pull(ch.clone(), lossless, 52).await;
        let e = s.unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert!(
            e.message().contains("batches 52") && e.message().contains("at most 51"),
            "{e}"
        );
        // Bad options are refused as StreamPosition refuses them.
        let (_tx, s) = pull(
            ch.clone(),
            pb::StreamPositionRequest {
                max_rate_hz: -1.0,
                ..Default::default()
            },
            1,
        )
        .await;
        let e = s.unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert!(e.message().contains("max_rate_hz"), "{e}");
    });
}

/// A connection whose reads stop for good once `frozen` is set: a client process
/// stopped (SIGSTOP) as the daemon's kernel sees it — nothing reads its socket.
struct Freezable {
    io: tokio::net::TcpStream,
    frozen: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl tokio::io::AsyncRead for Freezable {
    fn poll_read(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &mut tokio::io::ReadBuf<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        if self.frozen.load(std::sync::atomic::Ordering::Relaxed) {
            return std::task::Poll::Pending; // never woken
        }
        std::pin::Pin::new(&mut self.io).poll_read(cx, buf)
    }
}

impl tokio::io::AsyncWrite for Freezable {
    fn poll_write(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &[u8],
    ) -> std::task::Poll<std::io::Result<usize>> {
        std::pin::Pin::new(&mut self.io).poll_write(cx, buf)
    }
    fn poll_flush(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.io).poll_flush(cx)
    }
    fn poll_shutdown(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.io).poll_shutdown(cx)
    }
}

async fn freezable_channel(
    addr: SocketAddr,
    frozen: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> Channel {
    let connector = tower::service_fn(move |_: tonic::transport::Uri| {
        let frozen = frozen.clone();
        async move {
            let io = tokio::net::TcpStream::connect(addr).await?;
            Ok::<_, std::io::Error>(hyper_util::rt::TokioIo::new(Freezable { io, frozen }))
        }
    });
    tonic::transport::Endpoint::from_shared(format!("http://{addr}"))
        .unwrap()
        .connect_with_connector(connector)
        .await
        .unwrap()
}

#[test]
fn subscribers_that_stop_asking_or_reading_are_ended_after_stall_s_and_freed() {
    let d = start("[stream]\nstall_s = 1.0\nbuffer_samples = 64", None);
    rt().block_on(async {
        let ch = channel(&d).await;
        assert_eq!(
            CalibrationServiceClient::new(ch.clone())
                .get_config(pb::GetConfigRequest {})
                .await
                .unwrap()
                .into_inner()
                .stall_s,
            1.0
        );
        let (_tx, s) = pull(ch.clone(), pb::StreamPositionRequest::default(), 1).await;
        let mut s = s.unwrap();
        s.message().await.unwrap().unwrap();
        let asked_at = Instant::now();
        assert_eq!(system(&ch).await.subscribers, 1);
        // It neither asks nor reads: after stall_s (1 s) the daemon drops it.
        let freed_after = loop {
            if system(&ch).await.subscribers == 0 {
                break asked_at.elapsed();
            }
            assert!(
                asked_at.elapsed() < Duration::from_secs(3),
                "still subscribed"
            );
            tokio::time::sleep(Duration::from_millis(50)).await;
        };
        assert!(
            freed_after >= Duration::from_millis(950),
            "ended after {freed_after:?}, before stall_s"
        );
        // When it reads again it is told why.
        let e = s.message().await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::DeadlineExceeded);
        assert!(
            e.message().contains("1.0 s") && e.message().contains("stream.stall_s"),
            "{e}"
        );

        // Lossless past the ring (64 samples, ≈ 0.21 s at 300 Hz): asking again after
        // 0.5 s, the oldest sample still held comes with the count of those overwritten
        // — every sample between the two is either counted or a DAS loss (reported).
        let lost0 = system(&ch).await.lost_samples;
        let lossless = pb::StreamPositionRequest {
            lag_policy: pb::LagPolicy::Lossless as i32,
            ..Default::default()
        };
        let (tx, s) = pull(ch.clone(), lossless, 1).await;
        let mut s = s.unwrap();
        let first = s.message().await.unwrap().unwrap().samples[0];
        tokio::time::sleep(Duration::from_millis(500)).await;
        tx.send(ask(1)).await.unwrap();
        let b = s.message().await.unwrap().unwrap();
        let between = b.samples[0].sequence - first.sequence - 1;
        let lost = system(&ch).await.lost_samples - lost0;
        assert!(b.gap_count > 0, "nothing counted past the ring");
        assert!(
            b.gap_count <= between && between - b.gap_count <= lost,
            "gap {} for {between} between, {lost} lost by the DAS",
            b.gap_count
        );
        // ≈ 150 taken in 0.5 s, at most 64 of them kept: the sample sent is at least
        // 150 − 64 = 86 past the first (≥ 0.9 × that, for the timer's slack).
        assert!(between as f64 >= 0.9 * 86.0, "{between}");
        // Then in order again, nothing counted.
        tx.send(ask(1)).await.unwrap();
        let c = s.message().await.unwrap().unwrap();
        assert_eq!(c.gap_count, 0);
        assert!(c.samples[0].sequence > b.samples[0].sequence);
        drop((tx, s));
        tokio::time::sleep(Duration::from_millis(100)).await;

        // A push subscriber that stops reading: its 4 KiB window fills in ≈ 0.1 s of
        // 300 Hz samples, after which it holds its stream up. Read again 1.5 s later,
        // it gets what it held, then the status.
        let small = Channel::from_shared(d.url())
            .unwrap()
            .initial_stream_window_size(Some(4096))
            .connect()
            .await
            .unwrap();
        let mut push = PositionServiceClient::new(small)
            .stream_position(pb::StreamPositionRequest::default())
            .await
            .unwrap()
            .into_inner();
        push.message().await.unwrap().unwrap();
        tokio::time::sleep(Duration::from_millis(1500)).await;
        let mut held = 0;
        let e = loop {
            match push.message().await {
                Ok(Some(_)) => held += 1,
                Ok(None) => panic!("ended without a status after {held} batches"),
                Err(e) => break e,
            }
            // 300 Hz for 1.5 s is 450 samples: a stream that was never held up would
            // pass this without a status.
            assert!(held < 450, "no status after {held} batches");
        };
        assert_eq!(e.code(), tonic::Code::DeadlineExceeded, "{e}");
        assert!(e.message().contains("stream.stall_s = 1.0 s"), "{e}");

        // A frozen client (nothing reads its socket) answers no PING: after stall_s
        // without a frame from it, a PING, and max(stall_s, 1 s) later the connection
        // is closed and its stream freed — within 2 s and some scheduling.
        let frozen = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let ch = freezable_channel(d.addr, frozen.clone()).await;
        let mut s = PositionServiceClient::new(ch)
            .stream_position(pb::StreamPositionRequest::default())
            .await
            .unwrap()
            .into_inner();
        s.message().await.unwrap().unwrap();
        assert_eq!(system(&channel(&d).await).await.subscribers, 1);
        frozen.store(true, std::sync::atomic::Ordering::Relaxed);
        let t0 = Instant::now();
        loop {
            if system(&channel(&d).await).await.subscribers == 0 {
                break;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(4),
                "a frozen client still held"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        assert!(
            t0.elapsed() >= Duration::from_millis(900),
            "{:?}",
            t0.elapsed()
        );
        drop(s);
    });
    d.stop();
}

/// `iarctl bench stream` end to end, read for what it means: the three baselines and
/// the daemon each streamed to both subscribers what 2 × 300 Hz × 1 s make (about),
/// the baselines losing nothing and the daemon reporting every sample it lost; the
/// latest-only push refused; the lossless push growing older with a slow reader while
/// the latest-only pull stays fresh and counts what it skipped; and every frozen
/// client dropped, holding no more than the kernel's two send buffers each (timings
/// are printed, not asserted).
#[test]
fn bench_stream_measures_both_servers_and_drops_every_frozen_client() {
    let _t = table_lock();
    let out = common::iarctl(&[
        "bench",
        "stream",
        "--subscribers",
        "2",
        "--seconds",
        "1",
        "--das",
        "ad1170",
        "--rate",
        "300",
        "--priority",
        "50",
        "--cpu",
        "0",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line = |start: &str| {
        text.lines()
            .find(|l| l.trim_start().starts_with(start))
            .unwrap_or_else(|| panic!("no line {start:?}:\n{text}"))
    };
    // The numbers after `key` in `l`.
    let num = |l: &str, key: &str| -> f64 {
        let r = l
            .split(key)
            .nth(1)
            .unwrap_or_else(|| panic!("{key:?} in {l}"));
        let t: String = r
            .trim_start()
            .trim_start_matches(['≈', '+'])
            .chars()
            .take_while(|c| c.is_ascii_digit() || *c == '.' || *c == '-')
            .collect();
        t.parse().unwrap_or_else(|_| panic!("{key:?} in {l}"))
    };
    assert!(line("2 lossless push subscribers").contains("sampler and servers' runtimes on CPU 0"));
    // 300 Hz on the AD1170 is 2 MHz / 6666 = 300.03 Hz; one second for each of two.
    let made = 2 * 300;
    for server in [
        "bare (",
        "bare, one source fanned out (",
        "bare + the daemon's thread hop (",
        "daemon (",
    ] {
        let l = line(server);
        // `received N of ≈E (S subscribers), gap counts G, sequence jumps J`
        let r = l.split("received ").nth(1).unwrap_or_default();
        assert_eq!(num(r, " of ") as u64, made, "{l}");
        let received: f64 = r.split_whitespace().next().unwrap().parse().unwrap();
        assert!(2.0 * received >= made as f64, "{l}");
        assert_eq!(num(r, "("), 2.0, "both subscribers finished: {l}");
        if server.starts_with("bare") {
            // Lossless baselines with a 64 Ki-sample broadcast lose nothing.
            assert_eq!(
                (num(r, "gap counts "), num(r, "sequence jumps ")),
                (0.0, 0.0),
                "{l}"
            );
        }
    }
    // Every sequence jump the daemon's subscribers saw was reported (a gap count, or
    // a sample the DAS lost, which every subscriber misses).
    assert_eq!(num(line("daemon loss:"), "(reported): "), 0.0, "{text}");
    assert!(
        line("StreamPosition with LAG_POLICY_LATEST_ONLY:").contains(": InvalidArgument:"),
        "{text}"
    );
    // Reads a second apart: the lossless push hands over its backlog, older at every
    // read; the latest-only pull the newest samples (under a second old), and counts
    // the samples between its batches as gaps: ≈ 299 at 300 Hz between reads a second
    // apart, 250 allowed each for the bridge's jitter, over the four reads.
    let ages = |l: &str| -> Vec<f64> {
        l.split("): ")
            .nth(1)
            .unwrap_or_default()
            .split("gap counts")
            .next()
            .unwrap_or_default()
            .split_whitespace()
            .filter_map(|a| a.parse().ok())
            .collect()
    };
    let push = line("StreamPosition (push, lossless");
    let pushed = ages(push);
    assert!(
        !pushed.is_empty() || push.contains("ended") || push.contains("failed"),
        "{push}"
    );
    assert!(
        pushed.windows(2).all(|w| w[1] >= w[0]),
        "push ages grow: {push}"
    );
    let pull = line("SubscribePosition (pull, latest-only):");
    let pulled = ages(pull);
    assert_eq!(pulled.len(), 4, "four reads after the first: {pull}");
    assert!(
        pulled.iter().all(|&a| a < 1.0),
        "pull ages stay fresh: {pull}"
    );
    assert!(num(pull, "gap counts ") >= 4.0 * 250.0, "{pull}");
    // Ten frozen push clients: closed, each holding at most 2 × SO_SNDBUF.
    let frozen_push = line("10 frozen push subscribers");
    assert!(
        frozen_push.contains("connections closed by keep-alive"),
        "{frozen_push}"
    );
    let each_kib = num(frozen_push, "KiB (");
    let sndbuf_b = num(frozen_push, "2 × SO_SNDBUF ");
    assert_eq!(each_kib, (2.0 * sndbuf_b / 1024.0).round(), "{frozen_push}");
    assert!(
        num(frozen_push, "send queues ") <= 10.0 * each_kib,
        "{frozen_push}"
    );
    // Ten frozen pull clients: counted while held, then all ended.
    let frozen_pull = line("10 frozen pull subscribers");
    let before = num(frozen_pull, "unread): subscribers ");
    assert_eq!(num(frozen_pull, "→ "), before + 10.0, "{frozen_pull}");
    assert!(frozen_pull.contains("all ended"), "{frozen_pull}");
    assert!(!text.contains("NOT "), "{text}");
}

#[test]
fn health_and_reflection() {
    let d = shared();
    rt().block_on(async {
        let ch = channel(d).await;
        let mut h = tonic_health::pb::health_client::HealthClient::new(ch.clone());
        for service in ["", "iar.v1.PositionService", "iar.v1.TableService"] {
            let r = h
                .check(tonic_health::pb::HealthCheckRequest {
                    service: service.into(),
                })
                .await
                .unwrap()
                .into_inner();
            assert_eq!(
                r.status,
                tonic_health::pb::health_check_response::ServingStatus::Serving as i32
            );
        }
        use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
        use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
        use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
        let req = tonic_reflection::pb::v1::ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::ListServices(String::new())),
        };
        let mut r = ServerReflectionClient::new(ch)
            .server_reflection_info(tokio_stream::iter([req]))
            .await
            .unwrap()
            .into_inner();
        let msg = r.message().await.unwrap().unwrap();
        let Some(MessageResponse::ListServicesResponse(list)) = msg.message_response else {
            panic!("{msg:?}")
        };
        let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
        for s in [
            "iar.v1.PositionService",
            "iar.v1.CalibrationService",
            "iar.v1.TableService",
            "iar.v1.SystemService",
        ] {
            assert!(names.contains(&s.to_string()), "{s} missing from {names:?}");
        }
    });
}

#[test]
fn bad_arguments_name_the_field_and_value() {
    let d = shared();
    rt().block_on(async {
        let ch = channel(d).await;
        let mut cal = CalibrationServiceClient::new(ch.clone());
        let e = cal
            .set_sampling_rate(pb::SetSamplingRateRequest { rate_hz: 495.0 })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert!(
            e.message().contains("rate_hz")
                && e.message().contains("495")
                && e.message().contains("493.8"),
            "{}",
            e.message()
        );
        let e = cal
            .set_integration_method(pb::SetIntegrationMethodRequest {
                method: "euler".into(),
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert!(e.message().contains("method") && e.message().contains("euler"));
        let e = cal
            .calibrate_adc(pb::CalibrateAdcRequest::default())
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        let mut t = TableServiceClient::new(ch.clone());
        let e = t
            .contour(pb::ContourRequest {
                frames: "K".into(),
                no_wait: true,
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert!(
            e.message().contains("frames") && e.message().contains("K"),
            "{}",
            e.message()
        );
        let e = t
            .move_absolute(pb::MoveAbsoluteRequest {
                position_in: f64::NAN,
                no_wait: true,
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert!(e.message().contains("position_in"));
        let s = SystemServiceClient::new(ch)
            .get_status(pb::GetStatusRequest {})
            .await
            .unwrap()
            .into_inner();
        assert!(
            s.simulated && s.samples > 0 && s.das_profile == "ad1170",
            "{s:?}"
        );
        assert!((s.rate_hz - 300.03).abs() < 1e-3);
    });
}

#[test]
fn operator_rpcs_need_the_token() {
    // Real-time labs take turns with the table-moving tests: two cores.
    let _t = table_lock();
    let d = start("tokens = [\"s3cret\"]", None);
    rt().block_on(async {
        let ch = channel(&d).await;
        let mut c = PositionServiceClient::new(ch.clone());
        let e = c.zupt(pb::ZuptRequest { samples: 10 }).await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::Unauthenticated);
        let mut req = tonic::Request::new(pb::ZuptRequest { samples: 10 });
        req.metadata_mut()
            .insert("authorization", "Bearer wrong".parse().unwrap());
        assert_eq!(
            c.zupt(req).await.unwrap_err().code(),
            tonic::Code::Unauthenticated
        );
        let mut req = tonic::Request::new(pb::MoveIncrementalRequest {
            distance_in: 0.1,
            no_wait: false,
        });
        req.metadata_mut()
            .insert("authorization", "Bearer wrong".parse().unwrap());
        assert_eq!(
            TableServiceClient::new(ch.clone())
                .move_incremental(req)
                .await
                .unwrap_err()
                .code(),
            tonic::Code::Unauthenticated
        );
        let mut req = tonic::Request::new(pb::ZuptRequest { samples: 10 });
        req.metadata_mut()
            .insert("authorization", "Bearer s3cret".parse().unwrap());
        assert_eq!(c.zupt(req).await.unwrap().into_inner().samples, 10);
        // Reading needs no token.
        assert!(c.get_position(pb::GetPositionRequest {}).await.is_ok());
    });
    d.stop();
}

#[test]
fn a_restarted_daemon_keeps_its_calibration() {
    // Real-time labs take turns with the table-moving tests: two cores.
    let _t = table_lock();
    let d = start("", None);
    let bias = rt().block_on(async {
        let ch = channel(&d).await;
        CalibrationServiceClient::new(ch.clone())
            .set_integration_method(pb::SetIntegrationMethodRequest {
                method: "simpson".into(),
            })
            .await
            .unwrap();
        let mut cal = CalibrationServiceClient::new(ch.clone());
        // A valid new rate: quantised by the counter (2e6/10000 = 200 Hz exactly) and
        // persisted; the sampling thread is restarted on it.
        let r = cal
            .set_sampling_rate(pb::SetSamplingRateRequest { rate_hz: 200.0 })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(r.actual_rate_hz, 200.0);
        // ADC calibration in two phases; the simulated lab applies 5 V, then 2 V.
        cal.calibrate_adc(pb::CalibrateAdcRequest {
            phase: pb::AdcPhase::ReferenceApplied as i32,
            ..Default::default()
        })
        .await
        .unwrap();
        let rb = cal
            .calibrate_adc(pb::CalibrateAdcRequest {
                phase: pb::AdcPhase::Readback as i32,
                save: true,
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        // After ECAL on 5 V: 2 V reads back within the ±10 ppm-of-span INL bow (84 µV)
        // and a few conversion-noise σ (3.5 ppm at T(int) 166.67 ms).
        for v in [rb.reading_a_v, rb.reading_b_v] {
            assert!(
                (v - 2.0).abs() < 84e-6 + 4.0 * 3.5e-6 * 10.0 / 1.96,
                "{rb:?}"
            );
        }
        assert_eq!(rb.nv_writes, 1);
        let st = SystemServiceClient::new(ch.clone())
            .get_status(pb::GetStatusRequest {})
            .await
            .unwrap()
            .into_inner();
        assert_eq!(st.rate_hz, 200.0);
        PositionServiceClient::new(ch)
            .zupt(pb::ZuptRequest { samples: 50 })
            .await
            .unwrap()
            .into_inner()
            .bias_g
    });
    let state = d.stop();
    let d = start("", Some(state));
    rt().block_on(async {
        let c = CalibrationServiceClient::new(channel(&d).await)
            .get_calibration(pb::GetCalibrationRequest {})
            .await
            .unwrap()
            .into_inner();
        assert_eq!(c.integration_method, "adams-moulton-3");
        assert_eq!(c.bias_g, bias);
        assert_eq!(c.rate_hz, 200.0);
    });
    d.stop();
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// iard as a process on a free port with `config` (which sets `[rt]` itself), once it
/// answers GetPosition: the child, its state directory and its URL.
fn iard_answering(config: &str) -> (std::process::Child, tempfile::TempDir, String) {
    let state = tempfile::tempdir().unwrap();
    let cfg = state.path().join("iard.toml");
    std::fs::write(&cfg, config).unwrap();
    let port = free_port();
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_iard"))
        .args(["--web-listen", ""])
        .args(["--config", cfg.to_str().unwrap()])
        .args(["--listen", &format!("127.0.0.1:{port}")])
        .args(["--state-dir", state.path().to_str().unwrap()])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let url = format!("http://127.0.0.1:{port}");
    rt().block_on(async {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            if let Ok(mut c) = PositionServiceClient::connect(url.clone()).await {
                if c.get_position(pb::GetPositionRequest {}).await.is_ok() {
                    break;
                }
            }
            assert!(Instant::now() < deadline, "iard did not come up");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    });
    (child, state, url)
}

/// Issue 19 item 5 as the probe did it: iard SIGSTOPped for 2 s in the middle of a
/// move to 11 in. The whole process stops — sampler, monitor and the simulated lab's
/// table with it — so no one sees the stall while it lasts; on SIGCONT the sampler
/// catches up (≈600 samples lost) and the table finishes its move at once. The gap
/// itself (2 s of sample time while the table moved, past the 0.5 s watchdog) must
/// latch the watchdog fault and the move must not report success (it returned OK,
/// and a ZUPT then claimed AT_REST 7 in off).
#[test]
fn a_sigstopped_daemon_latches_the_watchdog_and_the_move_fails() {
    let _t = table_lock();
    let (child, _state, url) = iard_answering("[rt]\npriority = 0\n");
    // Killed if the test fails (a stopped or running daemon is not left behind).
    struct Reap(Option<std::process::Child>);
    impl Drop for Reap {
        fn drop(&mut self) {
            if let Some(mut c) = self.0.take() {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
    let mut child = Reap(Some(child));
    let pid = child.0.as_ref().unwrap().id() as i32;
    rt().block_on(async {
        let ch = Channel::from_shared(url).unwrap().connect().await.unwrap();
        let mover = {
            let ch = ch.clone();
            tokio::spawn(async move {
                TableServiceClient::new(ch)
                    .move_absolute(pb::MoveAbsoluteRequest {
                        position_in: 11.0,
                        no_wait: false,
                    })
                    .await
            })
        };
        tokio::time::sleep(Duration::from_millis(300)).await;
        // SAFETY: signalling our own child.
        unsafe { libc::kill(pid, libc::SIGSTOP) };
        tokio::time::sleep(Duration::from_secs(2)).await;
        unsafe { libc::kill(pid, libc::SIGCONT) };
        let e = mover
            .await
            .unwrap()
            .expect_err("a move across a 2 s freeze reported success");
        assert_eq!(e.code(), tonic::Code::Aborted, "{e:?}");
        assert!(e.message().contains("watchdog"), "{e:?}");
        let st = system(&ch).await;
        assert!(record(&st, "watchdog").is_some_and(|r| r.latched), "{st:?}");
        assert!(st.lost_samples >= 500, "{} lost", st.lost_samples);
        let last = latest(&ch).await;
        assert_eq!(last.state, pb::MotionState::Degraded as i32, "{last:?}");
    });
    assert_eq!(terminate(child.0.take().unwrap()), Some(0));
}

#[test]
fn sigterm_ends_the_streams_and_exits_zero_within_a_second() {
    let (mut child, _state, url) = iard_answering("[rt]\npriority = 0\n");
    rt().block_on(async {
        let mut client = PositionServiceClient::connect(url).await.unwrap();
        let mut stream = client
            .stream_position(pb::StreamPositionRequest::default())
            .await
            .unwrap()
            .into_inner();
        assert!(stream.message().await.unwrap().is_some());
        let t = Instant::now();
        // SAFETY: signalling our own child.
        unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
        // The stream ends (cleanly or with an error), it does not hang.
        let end = tokio::time::timeout(Duration::from_secs(2), async {
            loop {
                match stream.message().await {
                    Ok(Some(_)) => continue,
                    _ => break,
                }
            }
        })
        .await;
        assert!(end.is_ok(), "the stream did not end");
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            assert!(t.elapsed() < Duration::from_secs(3), "iard did not exit");
            tokio::time::sleep(Duration::from_millis(20)).await;
        };
        assert_eq!(status.code(), Some(0));
        assert!(
            t.elapsed() < Duration::from_secs(1),
            "took {:?}",
            t.elapsed()
        );
    });
}

/// Each of `pid`'s threads: (name, the CPUs it may run on, as /proc lists them).
fn thread_cpus(pid: u32) -> Vec<(String, String)> {
    let mut out = Vec::new();
    for t in std::fs::read_dir(format!("/proc/{pid}/task")).unwrap() {
        let Ok(status) = std::fs::read_to_string(t.unwrap().path().join("status")) else {
            continue; // a thread that ended while listed
        };
        let field = |k: &str| {
            status
                .lines()
                .find_map(|l| l.strip_prefix(k))
                .map(|v| v.trim().to_string())
                .unwrap_or_default()
        };
        out.push((field("Name:"), field("Cpus_allowed_list:")));
    }
    out
}

#[test]
fn rt_runtime_cpus_pins_the_runtime_and_the_sampler_but_not_the_process() {
    let (child, _state, _) = iard_answering("[rt]\npriority = 0\ncpu = 0\nruntime_cpus = [0]\n");
    let threads = thread_cpus(child.id());
    let ours = std::fs::read_to_string("/proc/self/status")
        .unwrap()
        .lines()
        .find_map(|l| {
            l.strip_prefix("Cpus_allowed_list:")
                .map(|v| v.trim().to_string())
        })
        .unwrap();
    assert_eq!(terminate(child), Some(0));
    // The runtime's threads ("tokio-rt-worker") and the sampling thread on CPU 0.
    let workers: Vec<_> = threads
        .iter()
        .filter(|(n, _)| n.starts_with("tokio-r"))
        .collect();
    assert!(workers.len() >= 2, "{threads:?}");
    for (name, cpus) in workers {
        assert_eq!(cpus, "0", "{name}: {threads:?}");
    }
    let sampler = threads.iter().find(|(n, _)| n == "iar-sampler");
    assert_eq!(sampler.map(|s| s.1.as_str()), Some("0"), "{threads:?}");
    // The main thread keeps the mask it was started with (what this test has): the
    // pinning is the runtime's, not the whole process's.
    let main = threads.iter().find(|(n, _)| n == "iard").unwrap();
    assert_eq!(main.1, ours, "{threads:?}");
}

#[test]
fn a_bad_config_key_fails_with_its_name() {
    let dir = tempfile::tempdir().unwrap();
    for (text, key) in [
        ("lisen = \"127.0.0.1:1\"", "lisen"),
        ("[das]\nfilter_hz = 60", "das.filter_hz"),
        ("listen = \"0.0.0.0:5\"", "listen"),
        // Issue 10's crashes before the fix: 101 (panic), 101, 134 (abort), a late exit
        // 1, and the value named instead of the key.
        ("[table]\nmove_timeout_s = 1e20", "table.move_timeout_s"),
        ("[table]\npoll_hz = 1e-300", "table.poll_hz"),
        ("[rt]\ncpu = 1024", "rt.cpu"),
        ("[rt]\nruntime_cpus = [0, 4096]", "rt.runtime_cpus[1]"),
        ("[das]\nrate_hz = 10", "das.rate_hz"),
        ("[das]\nrate_hz = \"fast\"", "das.rate_hz"),
    ] {
        let p = dir.path().join("bad.toml");
        std::fs::write(&p, text).unwrap();
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_iard"))
            .args(["--web-listen", ""])
            .args(["--config", p.to_str().unwrap()])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{text}: {err}");
        assert!(err.contains(key), "{text}: {err}");
    }
}

/// iard started as a process on its own port; its stderr goes to a file beside the
/// state directory, one per port (a pipe nobody reads would fill and block it).
fn spawn_iard(config: &str, state: &std::path::Path, port: u16) -> std::process::Child {
    spawn_iard_on(config, state, &format!("127.0.0.1:{port}"), port)
}

fn spawn_iard_on(
    config: &str,
    state: &std::path::Path,
    listen: &str,
    port: u16,
) -> std::process::Child {
    let cfg = state.join("iard.toml");
    std::fs::create_dir_all(state).unwrap();
    std::fs::write(&cfg, format!("{config}\n[rt]\npriority = 0\n")).unwrap();
    let log = std::fs::File::create(stderr_log(state, port)).unwrap();
    std::process::Command::new(env!("CARGO_BIN_EXE_iard"))
        .args(["--web-listen", ""])
        .args(["--config", cfg.to_str().unwrap()])
        .args(["--listen", listen])
        .args(["--state-dir", state.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap()
}

fn stderr_log(state: &std::path::Path, port: u16) -> std::path::PathBuf {
    state.with_extension(format!("{port}.log"))
}

/// Runs iard to its exit: the code and what it wrote to stderr.
fn iard_exit(config: &str, state: &std::path::Path) -> (Option<i32>, String) {
    let port = free_port();
    let code = spawn_iard(config, state, port).wait().unwrap().code();
    (
        code,
        std::fs::read_to_string(stderr_log(state, port)).unwrap(),
    )
}

/// SIGTERM, then the exit status (a clean stop is 0).
fn terminate(mut child: std::process::Child) -> Option<i32> {
    // SAFETY: signalling our own child.
    unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
    child.wait().unwrap().code()
}

#[test]
fn a_second_daemon_on_one_state_directory_exits_2_naming_the_holder() {
    let dir = tempfile::tempdir().unwrap();
    let first = spawn_iard("", dir.path(), free_port());
    let pid = first.id();
    // The lock file holds the holder's PID once the lock is taken.
    let lock = dir.path().join("iard.lock");
    let t = Instant::now();
    while std::fs::read_to_string(&lock)
        .ok()
        .map(|s| s.trim().to_string())
        != Some(pid.to_string())
    {
        assert!(t.elapsed() < Duration::from_secs(30), "no lock file");
        std::thread::sleep(Duration::from_millis(50));
    }
    let (code, err) = iard_exit("", dir.path());
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains(&format!("PID {pid}")), "{err}");
    assert!(err.contains(&dir.path().display().to_string()), "{err}");
    assert_eq!(terminate(first), Some(0));
}

#[test]
fn a_bad_calibration_file_exits_2_naming_file_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("calibration.json");
    // A scale factor of 0 froze the position at 0, "at rest"; NaN is not JSON, so
    // a number out of f64's range stands for a non-finite bias.
    for (text, key) in [
        (
            r#"{"compensation": {"scale_factor": 0.0, "bias_g": 0.0, "bias_rate_g_per_s": 0.0}, "method": "trapezoidal", "rate_hz": 300.0}"#,
            "compensation.scale_factor",
        ),
        (
            r#"{"compensation": {"scale_factor": 1.0, "bias_g": 1e999, "bias_rate_g_per_s": 0.0}, "method": "trapezoidal", "rate_hz": 300.0}"#,
            "compensation.bias_g",
        ),
        (
            r#"{"compensation": {"scale_factor": 1.0, "bias_g": 0.0, "bias_rate_g_per_s": 0.0}, "method": "rk4", "rate_hz": 300.0}"#,
            "method",
        ),
    ] {
        std::fs::write(&file, text).unwrap();
        let (code, err) = iard_exit("", dir.path());
        assert_eq!(code, Some(2), "{text}: {err}");
        assert!(
            err.contains(&file.display().to_string()) && err.contains(key),
            "{key}: {err}"
        );
    }
}

/// A CSV recording's header (line 5 is the column row) and `rows` after it.
fn recording_text(header_rate: &str, rows: &[String], end: bool) -> String {
    let mut t = format!(
        "# iar recording: 1\n# das: ad1170\n# rate_hz: {header_rate}\n# range_g: 1\nindex,volts,accel_g\n"
    );
    for r in rows {
        t.push_str(r);
        t.push('\n');
    }
    if end {
        t.push_str(&format!("# end: {} samples\n", rows.len()));
    }
    t
}

/// `n` good rows at rest, then `bad` (if any).
fn rows(n: usize, bad: Option<&str>) -> Vec<String> {
    let mut r: Vec<String> = (0..n).map(|i| format!("{i},0.001,0.0002")).collect();
    r.extend(bad.map(str::to_string));
    r
}

/// The recordings of issue 19's item 6, each with the line (or what) its error must
/// name: each used to be served (1e308: SERVING at −∞, σ 0), to hang start-up for
/// 29 s and exit 1 (a corrupt first sample), to abort the process (a file without
/// newlines) or to exit 1 (the rate).
fn bad_recordings(dir: &std::path::Path) -> Vec<(std::path::PathBuf, String)> {
    let rate = "300.03000300030004";
    let huge = "x".repeat(1 << 20);
    let cases: Vec<(&str, String, &str)> = vec![
        (
            "huge.csv",
            recording_text(rate, &rows(0, Some("0,1e308,1e308")), true),
            ":6: volts 1e308",
        ),
        (
            "nan.csv",
            recording_text(rate, &rows(0, Some("0,NaN,NaN")), true),
            ":6: volts NaN",
        ),
        (
            "columns.csv",
            recording_text(rate, &rows(0, Some("0,0.1")), true),
            ":6: expected 3 fields",
        ),
        (
            "order.csv",
            recording_text(rate, &["5,0,0".into(), "3,0,0".into()], true),
            ":7: index 3 does not increase",
        ),
        (
            "version.csv",
            recording_text(rate, &rows(3, None), true).replacen("recording: 1", "recording: 99", 1),
            ":1: recording format version \"99\"",
        ),
        (
            "long.csv",
            recording_text(rate, &rows(0, Some(&huge)), true),
            ":6: line longer than 4096 bytes",
        ),
        (
            "rate.csv",
            recording_text("1e9", &rows(3, None), true),
            ":3: header rate_hz 1000000000",
        ),
        (
            "accel.csv",
            recording_text(rate, &rows(0, Some("0,0.1,50")), true),
            ":6: accel_g 50",
        ),
        // After 1000 good samples: refused before any is served.
        (
            "late.csv",
            recording_text(rate, &rows(1000, Some("1000,-1e308,0")), true),
            ":1006: volts -1e308",
        ),
        (
            "empty.csv",
            recording_text(rate, &[], true),
            ":6: the recording holds no sample",
        ),
    ];
    let mut out = Vec::new();
    for (name, text, want) in cases {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        let want = if want.starts_with(':') {
            format!("{}{want}", p.display())
        } else {
            want.to_string()
        };
        out.push((p, want));
    }
    out
}

#[test]
fn a_bad_recording_exits_2_naming_das_replay_and_the_line() {
    let dir = tempfile::tempdir().unwrap();
    let mut cases = bad_recordings(dir.path());
    // A device is not a recording (it used to abort iard: "memory allocation of
    // 4294967296 bytes failed", exit 134).
    cases.push(("/dev/zero".into(), "/dev/zero: not a regular file".into()));
    for (file, want) in cases {
        let state = dir.path().join("state");
        let (code, err) = iard_exit(&format!("[das]\nreplay = {file:?}\n"), &state);
        assert_eq!(code, Some(2), "{}: {err}", file.display());
        assert!(
            err.contains("das.replay") && err.contains(&want),
            "{}: wanted {want:?} in {err}",
            file.display()
        );
    }
}

/// iard as a process with its descriptor limit set to `nofile` (soft and hard, so it
/// cannot raise it), once it answers: the child, its state directory and its URL.
fn iard_with_nofile(config: &str, nofile: u64) -> (std::process::Child, tempfile::TempDir, String) {
    let state = tempfile::tempdir().unwrap();
    let (child, url, _) = iard_limited(config, state.path(), &[(libc::RLIMIT_NOFILE, nofile)]);
    (child, state, url)
}

/// iard as a process on `state` under resource `limits` (soft and hard, so it cannot
/// raise them; SIGXFSZ ignored, which survives exec, so a write past RLIMIT_FSIZE
/// fails with EFBIG as a write to a full disk fails with ENOSPC), once it answers
/// GetPosition: the child, its URL and its stderr so far and to come (a pipe read on
/// a thread — under RLIMIT_FSIZE a log file could not be written either).
fn iard_limited(
    config: &str,
    state: &std::path::Path,
    limits: &[(libc::__rlimit_resource_t, u64)],
) -> (
    std::process::Child,
    String,
    std::sync::Arc<std::sync::Mutex<String>>,
) {
    use std::os::unix::process::CommandExt;
    let cfg = state.join("iard.toml");
    std::fs::write(&cfg, format!("{config}\n[rt]\npriority = 0\n")).unwrap();
    let port = free_port();
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_iard"));
    cmd.args(["--web-listen", ""])
        .args(["--config", cfg.to_str().unwrap()])
        .args(["--listen", &format!("127.0.0.1:{port}")])
        .args(["--state-dir", state.to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped());
    let limits = limits.to_vec();
    // SAFETY: signal and setrlimit are async-signal-safe; nothing else runs between
    // fork and exec.
    unsafe {
        cmd.pre_exec(move || {
            libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
            for &(resource, value) in &limits {
                let r = libc::rlimit {
                    rlim_cur: value as libc::rlim_t,
                    rlim_max: value as libc::rlim_t,
                };
                if libc::setrlimit(resource, &r) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
            }
            Ok(())
        });
    }
    let mut child = cmd.spawn().unwrap();
    let log = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
    {
        use std::io::BufRead;
        let (err, log) = (child.stderr.take().unwrap(), log.clone());
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(err).lines().map_while(Result::ok) {
                let mut l = log.lock().unwrap();
                l.push_str(&line);
                l.push('\n');
            }
        });
    }
    let url = format!("http://127.0.0.1:{port}");
    rt().block_on(async {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            if let Ok(mut c) = PositionServiceClient::connect(url.clone()).await {
                if c.get_position(pb::GetPositionRequest {}).await.is_ok() {
                    break;
                }
            }
            if let Ok(Some(status)) = child.try_wait() {
                panic!("iard exited ({status}): {}", log.lock().unwrap());
            }
            assert!(Instant::now() < deadline, "iard did not come up");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    });
    (child, url, log)
}

/// Issue 19 item 7: a daemon whose disk filled during a set could not start again
/// ("marking running sets interrupted: database or disk is full", exit 1). Here the
/// state directory holds a set an earlier daemon left `running` and one it
/// cancelled, and iard runs under RLIMIT_FSIZE = 0, so that no write to any file
/// succeeds (EFBIG, as ENOSPC on a full disk): it must start and serve position, say
/// why in GetStatus and once in its log, list both sets (the dead one as
/// interrupted), and refuse what would write — StartExperiment and a calibration
/// change — with FAILED_PRECONDITION naming the store; with room again, the next
/// start marks the dead set in the file.
#[test]
fn a_daemon_that_cannot_write_its_stores_starts_and_serves_position() {
    use iar::experiment::record::{Conditions, Mode, NewSet, SetStatus, Source};
    use iar::experiment::store::Store;
    use pb::experiment_service_client::ExperimentServiceClient;
    let state = tempfile::tempdir().unwrap();
    let db = state.path().join("experiments.sqlite");
    let (dead, cancelled) = {
        let s = Store::open(&db).unwrap();
        let set = NewSet {
            scheme: 2,
            mode: Mode::Correct,
            runs_asked: 5,
            conditions: Conditions {
                rate_hz: 300.0,
                filter_hz: 40.0,
                range_g: 2.0,
                method: "trapezoidal".into(),
                das_profile: "ad1170".into(),
                seed: Some(1),
                source: Source::Live,
            },
            software_version: "test".into(),
        };
        let cancelled = s.begin_set(&set, 100.0).unwrap();
        s.finish_set(cancelled, SetStatus::Cancelled, 101.0, Some("cancelled"))
            .unwrap();
        // Left running, as by a daemon that died mid-set.
        (s.begin_set(&set, 102.0).unwrap(), cancelled)
    };
    let (child, url, log) = iard_limited("", state.path(), &[(libc::RLIMIT_FSIZE, 0)]);
    let printed = iarctl_at(&url, &[]);
    let (status, sets, start, method) = rt().block_on(async {
        let ch = Channel::from_shared(url).unwrap().connect().await.unwrap();
        let p = latest(&ch).await;
        assert!(p.position_in.is_finite() && p.sequence > 0, "{p:?}");
        let status = system(&ch).await;
        let mut ex = ExperimentServiceClient::new(ch.clone());
        let sets = ex
            .list_experiments(pb::ListExperimentsRequest {})
            .await
            .unwrap()
            .into_inner()
            .sets;
        let start = ex
            .start_experiment(pb::StartExperimentRequest {
                scheme: 1,
                runs: 1,
                ..Default::default()
            })
            .await;
        let start = match start {
            Err(e) => e,
            Ok(mut events) => events.get_mut().message().await.unwrap_err(),
        };
        let method = CalibrationServiceClient::new(ch.clone())
            .set_integration_method(pb::SetIntegrationMethodRequest {
                method: "simpson-1-3".into(),
            })
            .await
            .unwrap_err();
        // Position is still served after the refusals.
        latest(&ch).await;
        (status, sets, start, method)
    });
    assert_eq!(terminate(child), Some(0), "{}", log.lock().unwrap());
    let log = log.lock().unwrap().clone();

    assert!(!status.store_writable, "{status:?}");
    assert!(status.experiment_store_read_only, "{status:?}");
    assert_eq!(status.experiment_sets_interrupted_at_start, 1, "{status:?}");
    for named in ["experiments.sqlite", "read-only", "calibration.json"] {
        assert!(
            status.store_reason.contains(named),
            "{named}: {}",
            status.store_reason
        );
    }
    let printed = String::from_utf8_lossy(&printed.stdout);
    assert!(
        printed.contains("stores: NOT WRITABLE, experiment store read-only (")
            && printed.contains("(left running by an earlier daemon): 1"),
        "{printed}"
    );
    let by_id = |id: i64| sets.iter().find(|s| s.id == id).unwrap();
    assert_eq!(sets.len(), 2, "{sets:?}");
    assert_eq!(by_id(dead).status, "interrupted", "{sets:?}");
    assert!(by_id(dead).error.contains("read-only"), "{sets:?}");
    assert_eq!(by_id(cancelled).status, "cancelled", "{sets:?}");
    assert_eq!(start.code(), tonic::Code::FailedPrecondition, "{start:?}");
    assert!(
        start.message().contains("experiments.sqlite") && start.message().contains("read-only"),
        "{start:?}"
    );
    assert_eq!(method.code(), tonic::Code::FailedPrecondition, "{method:?}");
    assert!(
        method.message().contains("calibration.json") && method.message().contains("not saved"),
        "{method:?}"
    );
    // Said once, at start.
    assert_eq!(
        log.matches("experiment store cannot be written").count(),
        1,
        "{log}"
    );
    assert_eq!(
        log.matches("state file cannot be written").count(),
        1,
        "{log}"
    );

    // With room again, the dead set is marked in the file.
    let s = Store::open(&db).unwrap();
    assert_eq!(s.interrupted_on_open(), 1);
    assert_eq!(s.get_set(dead).unwrap().0.status, SetStatus::Interrupted);
}

/// Issue 19 item 7: while the daemon ran, a set whose store filled (disk full
/// mid-set) stayed `running`. iard runs a traced set (the modern profile at 2 kHz,
/// which delays rather than loses samples on a busy machine); once the set has
/// begun, `prlimit` lets no file of iard's grow past the WAL's size plus `room`
/// bytes (SIGXFSZ ignored: the write fails with EFBIG, as with ENOSPC on a full
/// disk). With two WAL frames of room (24 + 4096 bytes each) the first run — its row
/// and a trace of thousands of 24-byte samples, many pages — cannot be committed,
/// but the set's end (its row and its status index entry, two pages) can: the file
/// says `failed`, naming the store's error. With none, the end cannot be written
/// either: the daemon reports the set `failed` from memory, GetStatus says the store
/// cannot be written, and the next open marks it `interrupted`. Either way the
/// client's call ends FAILED_PRECONDITION naming the store and the set, position is
/// served on, and the set never reads `running`.
#[test]
fn a_set_whose_store_fills_mid_way_ends_failed_naming_the_store() {
    use iar::experiment::record::SetStatus;
    use iar::experiment::store::Store;
    use pb::experiment_service_client::ExperimentServiceClient;
    const WAL_FRAME_BYTES: u64 = 24 + 4096;
    let _t = table_lock();
    for (room, end_written) in [(2 * WAL_FRAME_BYTES, true), (0, false)] {
        let state = tempfile::tempdir().unwrap();
        let wal = state.path().join("experiments.sqlite-wal");
        let (child, url, log) = iard_limited(
            "[das]\nprofile = \"modern\"\nrate_hz = 2000",
            state.path(),
            &[],
        );
        let pid = child.id() as libc::pid_t;
        let limit = move |bytes: u64| {
            let r = libc::rlimit {
                rlim_cur: bytes as libc::rlim_t,
                rlim_max: libc::RLIM_INFINITY,
            };
            // SAFETY: prlimit on our own child, with a struct we own.
            let rc = unsafe { libc::prlimit(pid, libc::RLIMIT_FSIZE, &r, std::ptr::null_mut()) };
            assert_eq!(rc, 0, "prlimit: {}", std::io::Error::last_os_error());
        };
        let (e, set, status) = rt().block_on(async {
            let ch = Channel::from_shared(url).unwrap().connect().await.unwrap();
            let mut ex = ExperimentServiceClient::new(ch.clone());
            let mut events = ex
                .start_experiment(pb::StartExperimentRequest {
                    scheme: 1,
                    runs: 3,
                    trace: true,
                    ..Default::default()
                })
                .await
                .unwrap()
                .into_inner();
            let first = events.message().await.unwrap().unwrap();
            assert!(
                matches!(first.event, Some(pb::experiment_event::Event::Started(_))),
                "{first:?}"
            );
            // The set's row is committed (the WAL holds it); from here on nothing
            // grows past `room` more bytes.
            limit(std::fs::metadata(&wal).unwrap().len() + room);
            let e = loop {
                match events.message().await {
                    Ok(Some(ev)) => assert!(
                        !matches!(
                            ev.event,
                            Some(pb::experiment_event::Event::Run(_))
                                | Some(pb::experiment_event::Event::Summary(_))
                        ),
                        "room {room}: a run or a summary though no run can be stored: {ev:?}"
                    ),
                    Ok(None) => panic!("room {room}: the set's call ended without an error"),
                    Err(e) => break e,
                }
            };
            let set = ex
                .get_experiment(pb::GetExperimentRequest { id: first.set_id })
                .await
                .unwrap()
                .into_inner()
                .set
                .unwrap();
            let status = system(&ch).await;
            latest(&ch).await;
            (e, set, status)
        });
        // Room again before iard closes its store (its last checkpoint).
        limit(libc::RLIM_INFINITY);
        assert_eq!(terminate(child), Some(0), "{}", log.lock().unwrap());
        assert_eq!(
            e.code(),
            tonic::Code::FailedPrecondition,
            "room {room}: {e:?}"
        );
        assert!(
            e.message().contains("experiments.sqlite")
                && e.message()
                    .contains(&format!("experiment set {} failed", set.id)),
            "room {room}: {e:?}"
        );
        // What the daemon reported of the set: failed, with why.
        assert_eq!(set.status, "failed", "room {room}: {set:?}");
        assert!(
            set.error.contains("storing the run"),
            "room {room}: {set:?}"
        );
        if !end_written {
            assert!(set.error.contains("not in the store"), "{set:?}");
            assert!(!status.store_writable, "{status:?}");
            assert!(
                status.store_reason.contains("experiments.sqlite"),
                "{status:?}"
            );
        }
        // The next open, with room: failed in the file, or — its end never
        // written — found running and marked interrupted.
        let s = Store::open(&state.path().join("experiments.sqlite")).unwrap();
        let (stored, runs) = s.get_set(set.id).unwrap();
        assert!(runs.is_empty(), "room {room}: {runs:?}");
        if end_written {
            assert_eq!(s.interrupted_on_open(), 0);
            assert_eq!(stored.status, SetStatus::Failed, "{stored:?}");
            assert!(
                stored.error.as_deref().unwrap().contains("storing the run"),
                "{stored:?}"
            );
        } else {
            assert_eq!(s.interrupted_on_open(), 1);
            assert_eq!(stored.status, SetStatus::Interrupted, "{stored:?}");
        }
    }
}

/// Issue 19, item 4: under RLIMIT_NOFILE 256, 320 TCP connections that send nothing
/// used to take every descriptor — accept failing with EMFILE, EmergencyStop never
/// answered. The cap (256 − 64 descriptors kept = 192) and eviction of the
/// handshake-less connections let it through, and GetStatus counts what happened.
#[test]
fn idle_connections_past_the_descriptor_limit_do_not_keep_emergency_stop_out() {
    // A long handshake deadline: the cap, not the deadline, is what is tested.
    let (child, _state, url) = iard_with_nofile("[connections]\nhandshake_s = 600\n", 256);
    let addr = url.trim_start_matches("http://").to_string();
    let idle: Vec<std::net::TcpStream> = (0..320)
        .map(|_| std::net::TcpStream::connect(&addr).unwrap())
        .collect();
    let status = rt().block_on(async {
        let ch = Channel::from_shared(url.clone())
            .unwrap()
            .timeout(Duration::from_secs(20))
            .connect_timeout(Duration::from_secs(20))
            .connect()
            .await
            .expect("a new client connects");
        let stopped = SystemServiceClient::new(ch.clone())
            .emergency_stop(pb::EmergencyStopRequest {})
            .await;
        assert!(stopped.is_ok(), "{stopped:?}");
        system(&ch).await
    });
    drop(idle);
    assert_eq!(terminate(child), Some(0));
    assert_eq!(status.connections_max, 256 - 64, "{status:?}");
    assert!(status.connections_open <= 192, "{status:?}");
    // Every connection past the cap displaced one that had sent nothing.
    assert!(status.connections_evicted >= 320 - 192, "{status:?}");
    assert_eq!(status.connections_accept_errors, 0, "{status:?}");
}

/// A connection that sends no handshake within `connections.handshake_s` is closed
/// (plaintext had no such deadline: it stayed open for ever); one that does stays.
#[test]
fn a_connection_without_a_handshake_is_closed_after_handshake_s() {
    use std::io::Read;
    let (child, _state, url) =
        iard_answering("[connections]\nhandshake_s = 0.5\n[rt]\npriority = 0\n");
    let addr = url.trim_start_matches("http://").to_string();
    let mut quiet = std::net::TcpStream::connect(&addr).unwrap();
    quiet
        .set_read_timeout(Some(Duration::from_secs(20)))
        .unwrap();
    let mut buf = [0u8; 64];
    // The server's own preface (its SETTINGS frame), then closed by the daemon: end
    // of file or a reset, not the read timing out.
    loop {
        match quiet.read(&mut buf) {
            Ok(0) => break,
            Ok(_) => continue,
            Err(e) => {
                assert_eq!(e.kind(), std::io::ErrorKind::ConnectionReset, "{e}");
                break;
            }
        }
    }
    let status = rt().block_on(async {
        let ch = Channel::from_shared(url.clone())
            .unwrap()
            .connect()
            .await
            .unwrap();
        // Longer than handshake_s on an established connection: still served.
        tokio::time::sleep(Duration::from_secs(1)).await;
        system(&ch).await
    });
    assert!(status.connections_handshake_timeouts >= 1, "{status:?}");
    assert_eq!(terminate(child), Some(0));
}

/// `insecure` serves a network address in clear text and opens nothing else: a
/// non-loopback peer reads, and its operator RPCs are PERMISSION_DENIED without
/// tokens (what deploy/iard.toml says; nothing on the network moves the table
/// unauthenticated).
#[test]
fn insecure_serves_reads_to_the_network_but_not_motion() {
    // This machine's address towards the network (a UDP connect sends nothing).
    let ip = std::net::UdpSocket::bind("0.0.0.0:0")
        .and_then(|s| s.connect("192.0.2.1:9").and_then(|_| s.local_addr()))
        .map(|a| a.ip());
    let ip = match ip {
        Ok(ip) if !ip.is_loopback() && !ip.is_unspecified() => ip,
        other => {
            eprintln!("skipped: no non-loopback address ({other:?})");
            return;
        }
    };
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let d = spawn_iard_on(
        "insecure = true",
        dir.path(),
        &format!("0.0.0.0:{port}"),
        port,
    );
    let url = format!("http://{ip}:{port}");
    rt().block_on(async {
        let t = Instant::now();
        let ch = loop {
            if let Ok(ch) = Channel::from_shared(url.clone()).unwrap().connect().await {
                let mut s = SystemServiceClient::new(ch.clone());
                if s.get_status(pb::GetStatusRequest {}).await.is_ok() {
                    break ch;
                }
            }
            assert!(
                t.elapsed() < Duration::from_secs(60),
                "iard did not come up"
            );
            tokio::time::sleep(Duration::from_millis(200)).await;
        };
        let e = PositionServiceClient::new(ch.clone())
            .zupt(pb::ZuptRequest { samples: 10 })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::PermissionDenied, "{e}");
        let e = TableServiceClient::new(ch)
            .home(pb::HomeRequest::default())
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::PermissionDenied, "{e}");
    });
    assert_eq!(terminate(d), Some(0));
}

fn iarctl_at(addr: &str, args: &[String]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_iarctl"))
        .args(["--addr", addr])
        .args(args)
        .arg("status")
        .output()
        .unwrap()
}

#[test]
fn tls_and_mutual_tls_admit_only_clients_that_trust_and_are_trusted() {
    let dir = tempfile::tempdir().unwrap();
    let (good, other) = (dir.path().join("good"), dir.path().join("other"));
    // Two independent sets: `other`'s CA signed neither the daemon's certificate nor
    // the good client's.
    for d in [&good, &other] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_iarctl"))
            .args(["cert", "--out", d.to_str().unwrap()])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let f = |d: &std::path::Path, n: &str| d.join(n).to_str().unwrap().to_string();
    let flags = |pairs: &[(&str, String)]| -> Vec<String> {
        pairs
            .iter()
            .flat_map(|(k, v)| [k.to_string(), v.clone()])
            .collect()
    };
    let ca = flags(&[("--ca", f(&good, "ca.pem"))]);
    let client = |d: &std::path::Path| {
        [
            ca.clone(),
            flags(&[
                ("--cert", f(d, "client.pem")),
                ("--key", f(d, "client.key")),
            ]),
        ]
        .concat()
    };
    let succeeds = |addr: &str, a: &[String]| {
        let t = Instant::now();
        loop {
            let out = iarctl_at(addr, a);
            if out.status.success() {
                return;
            }
            let err = String::from_utf8_lossy(&out.stderr).to_string();
            assert!(t.elapsed() < Duration::from_secs(60), "{a:?}: {err}");
            std::thread::sleep(Duration::from_millis(200));
        }
    };
    let fails = |addr: &str, a: &[String]| {
        let out = iarctl_at(addr, a);
        // An error exit with a message, not a success and not a signal (SIGPIPE).
        assert_eq!(out.status.code(), Some(1), "{addr} {a:?}");
        assert!(!out.stderr.is_empty());
    };
    let tls = format!(
        "[tls]\ncert = {:?}\nkey = {:?}\n",
        f(&good, "server.pem"),
        f(&good, "server.key")
    );

    // Server-only TLS: the CA is enough; another CA, or clear text, fails.
    let port = free_port();
    let d = spawn_iard(&tls, &dir.path().join("s1"), port);
    let addr = format!("https://127.0.0.1:{port}");
    succeeds(&addr, &ca);
    fails(&addr, &flags(&[("--ca", f(&other, "ca.pem"))]));
    fails(&format!("http://127.0.0.1:{port}"), &[]);
    assert_eq!(terminate(d), Some(0));

    // Mutual TLS: a client certificate is required, and it must be the CA's.
    let port = free_port();
    let mtls = format!("{tls}client_ca = {:?}\n", f(&good, "ca.pem"));
    let d = spawn_iard(&mtls, &dir.path().join("s2"), port);
    let addr = format!("https://127.0.0.1:{port}");
    succeeds(&addr, &client(&good));
    fails(&addr, &ca);
    fails(&addr, &client(&other));
    assert_eq!(terminate(d), Some(0));
}

/// A verified client certificate makes its holder an operator (before, it granted
/// nothing: with tokens configured, an mTLS client without one was UNAUTHENTICATED),
/// unless `auth.certificate_operators = false`. (ClearFaults: an operator RPC;
/// EmergencyStop is open to every client.)
#[test]
fn a_verified_client_certificate_grants_operator_rights() {
    let dir = tempfile::tempdir().unwrap();
    let certs = dir.path().join("certs");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_iarctl"))
        .args(["cert", "--out", certs.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let f = |n: &str| certs.join(n).to_str().unwrap().to_string();
    // Tokens configured: loopback alone is not an operator.
    let mtls = format!(
        "tokens = [\"op-token\"]\n[tls]\ncert = {:?}\nkey = {:?}\nclient_ca = {:?}\n",
        f("server.pem"),
        f("server.key"),
        f("ca.pem")
    );
    let clear_faults = |addr: &str| {
        let t = Instant::now();
        loop {
            let out = std::process::Command::new(env!("CARGO_BIN_EXE_iarctl"))
                .args(["--addr", addr, "--ca", &f("ca.pem")])
                .args(["--cert", &f("client.pem"), "--key", &f("client.key")])
                .arg("clear-faults")
                .output()
                .unwrap();
            let err = String::from_utf8_lossy(&out.stderr).to_string();
            // Until the daemon answers at all.
            if out.status.success() || err.contains("token") || err.contains("Unauthenticated") {
                return (out.status.code(), err);
            }
            assert!(t.elapsed() < Duration::from_secs(60), "{err}");
            std::thread::sleep(Duration::from_millis(200));
        }
    };
    let port = free_port();
    let d = spawn_iard(&mtls, &dir.path().join("s1"), port);
    let (code, err) = clear_faults(&format!("https://127.0.0.1:{port}"));
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(terminate(d), Some(0));
    let port = free_port();
    let d = spawn_iard(
        &format!("{mtls}[auth]\ncertificate_operators = false\n"),
        &dir.path().join("s2"),
        port,
    );
    let (code, err) = clear_faults(&format!("https://127.0.0.1:{port}"));
    assert_eq!(code, Some(1), "{err}");
    assert!(err.contains("token"), "{err}");
    assert_eq!(terminate(d), Some(0));
}

/// A daemon on the dual-stack `[::]` sees a 127.0.0.1 client as `::ffff:127.0.0.1`:
/// loopback, so an operator when no tokens are configured (ClearFaults was refused:
/// "operator RPCs are served to loopback peers only").
#[test]
fn a_v4_mapped_loopback_peer_is_loopback() {
    let dir = tempfile::tempdir().unwrap();
    let port = free_port();
    let d = spawn_iard_on(
        "insecure = true",
        &dir.path().join("s"),
        &format!("[::]:{port}"),
        port,
    );
    let addr = format!("http://127.0.0.1:{port}");
    let t = Instant::now();
    let (code, err) = loop {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_iarctl"))
            .args(["--addr", &addr, "clear-faults"])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr).to_string();
        if out.status.success() || err.contains("loopback") {
            break (out.status.code(), err);
        }
        assert!(t.elapsed() < Duration::from_secs(60), "{err}");
        std::thread::sleep(Duration::from_millis(200));
    };
    assert_eq!(code, Some(0), "{err}");
    assert_eq!(terminate(d), Some(0));
}

/// A port in use is the operator's to fix, like a bad value: exit 2 naming `listen`
/// (it was exit 1).
#[test]
fn a_port_in_use_exits_2_naming_listen() {
    let dir = tempfile::tempdir().unwrap();
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let code = spawn_iard("", &dir.path().join("s"), port)
        .wait()
        .unwrap()
        .code();
    let err = std::fs::read_to_string(stderr_log(&dir.path().join("s"), port)).unwrap();
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains(&format!("listen: 127.0.0.1:{port}")) && err.contains("in use"),
        "{err}"
    );
    drop(taken);
}

// deploy/: the documented configuration is what the daemon accepts and defaults to.

#[test]
fn deploy_toml_parses_and_matches_the_defaults() {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/iard.toml")).unwrap();
    let documented = RawConfig::from_toml(&text).unwrap();
    assert_eq!(
        documented,
        RawConfig::default(),
        "deploy/iard.toml must show every default"
    );
    documented.validate().unwrap();
}

#[test]
fn the_unit_is_type_notify_with_a_watchdog() {
    let unit = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/deploy/iard.service"))
        .unwrap();
    // The [Service] section's settings as systemd reads them: comments and other
    // sections do not count; a key may repeat (values accumulate).
    let mut section = "";
    let mut service: Vec<(&str, &str)> = Vec::new();
    for line in unit.lines().map(str::trim) {
        if line.is_empty() || line.starts_with('#') || line.starts_with(';') {
            continue;
        }
        if line.starts_with('[') {
            section = line;
            continue;
        }
        if section == "[Service]" {
            let (k, v) = line.split_once('=').expect("key=value");
            service.push((k.trim(), v.trim()));
        }
    }
    let get = |k: &str| -> Vec<&str> {
        service
            .iter()
            .filter(|(key, _)| *key == k)
            .map(|(_, v)| *v)
            .collect()
    };
    assert_eq!(get("Type"), vec!["notify"]);
    assert_eq!(get("Restart"), vec!["on-failure"]);
    assert_eq!(get("User"), vec!["iard"]);
    let watchdog: f64 = get("WatchdogSec")[0]
        .parse()
        .expect("WatchdogSec in seconds");
    assert!(watchdog > 0.0);
    // The sampling thread asks for SCHED_FIFO 80 (RtConfig's default) and may lock
    // memory: the limits must allow both.
    let rtprio: i32 = get("LimitRTPRIO")[0].parse().unwrap();
    assert!(
        rtprio >= iar::sampler::RtConfig::default().priority,
        "LimitRTPRIO={rtprio}"
    );
    assert_eq!(get("LimitMEMLOCK"), vec!["infinity"]);
    // The default connection cap fits the descriptor limit with the daemon's own
    // reserve (at the shell's 1024, 1100 idle connections took every descriptor).
    let nofile: u64 = get("LimitNOFILE")[0].parse().unwrap();
    let raw = iar::daemon::config::RawConfig::default();
    assert!(
        nofile >= raw.connections.max + iar::grpc::connections::FD_RESERVE,
        "LimitNOFILE={nofile}"
    );
    let caps: Vec<&str> = get("AmbientCapabilities")
        .iter()
        .flat_map(|v| v.split_whitespace())
        .collect();
    for cap in ["CAP_SYS_NICE", "CAP_IPC_LOCK"] {
        assert!(
            caps.contains(&cap),
            "{cap} not in AmbientCapabilities {caps:?}"
        );
    }
}

/// `iarctl` pointed at `d` through `IAR_ADDR` (with `--addr` instead, through
/// `common::iarctl`, `iarctl_holds_a_lease_…` failed in the full binary's run though
/// it passed alone: left for the lead).
fn iarctl(d: &Daemon, args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_iarctl"))
        .env("IAR_ADDR", d.url())
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn iarctl_drives_the_daemon() {
    let _t = table_lock();
    let d = shared();
    let out = iarctl(d, &["status"]);
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && s.contains("ad1170 at 300.030 Hz (simulated lab)"),
        "{s}"
    );
    // Health as GetStatus explains it (no fault latched on the shared daemon).
    assert!(s.contains("health: position SERVING"), "{s}");
    assert!(s.contains("health: motion SERVING"), "{s}");
    assert!(
        s.contains("sample age at publish (sampling thread → subscribers)"),
        "{s}"
    );
    let out = iarctl(d, &["zupt", "--samples", "100"]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("samples: 100"));
    let out = iarctl(d, &["table", "standard-move"]);
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // 229 067.68 counts moved; the encoder (floor of the position) shows 229 067 or
    // 229 068 of them depending on where in a count the table started.
    let moved: f64 = s
        .lines()
        .find_map(|l| l.strip_prefix("distance_in: "))
        .expect("distance")
        .trim()
        .parse()
        .unwrap();
    let counts = moved * 64_000.0;
    assert!(
        [229_067.0, 229_068.0]
            .iter()
            .any(|c| (counts - c).abs() < 0.1),
        "{s}"
    );
    let out = iarctl(d, &["watch", "--count", "3", "--rate", "20"]);
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && s.matches("position").count() >= 3 && s.contains("encoder"),
        "{s}"
    );
    let out = iarctl(d, &["set-rate", "495"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("493.8"));
    let out = iarctl(d, &["table", "move-abs", "20"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("limit"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // Back inside the travel for whoever is next.
    assert!(iarctl(d, &["table", "move-abs", "1"]).status.success());
}

#[test]
fn the_modern_profile_serves_5_khz() {
    // The §9 DAS in the daemon: 16-bit, 20 kHz raw, 4:1 to 5 kHz, ±2 G.
    // Real-time labs take turns with the table-moving tests: two cores.
    let _t = table_lock();
    let d = start("[das]\nprofile = \"modern\"\nrate_hz = 5000", None);
    rt().block_on(async {
        let ch = channel(&d).await;
        let cfg = CalibrationServiceClient::new(ch.clone())
            .get_config(pb::GetConfigRequest {})
            .await
            .unwrap()
            .into_inner();
        assert_eq!(
            (
                cfg.das_profile.as_str(),
                cfg.rate_hz,
                cfg.range_g,
                cfg.filter_hz
            ),
            ("modern", 5000.0, 2.0, 2000.0)
        );
        let mut s = PositionServiceClient::new(ch.clone())
            .stream_position(pb::StreamPositionRequest {
                batch_size: 500,
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        let b = s.message().await.unwrap().unwrap();
        let dt = b.samples[499].sample_time_s - b.samples[0].sample_time_s;
        assert!((dt - 499.0 / 5000.0).abs() < 1e-9, "{dt}");
        // Its rate limits are its own: above 5 kHz (20 kHz raw / 4) is refused.
        let e = CalibrationServiceClient::new(ch)
            .set_sampling_rate(pb::SetSamplingRateRequest { rate_hz: 6000.0 })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::InvalidArgument);
        assert!(
            e.message().contains("6000") && e.message().contains("5000"),
            "{}",
            e.message()
        );
    });
    d.stop();
}

/// The experiment service on the live (real-time) simulated lab: a set of scheme 1
/// streams its run, stores it, holds the table meanwhile; a set is cancelled both
/// by CancelExperiment and by the client going away, the table stopping each time.
#[test]
fn experiments_run_live_store_their_runs_and_stop_when_cancelled() {
    use pb::experiment_event::Event;
    use pb::experiment_service_client::ExperimentServiceClient;
    // The modern profile at 2 kHz: its converter holds what a late reader has not
    // read yet, so a busy machine delays samples instead of losing them (the AD1170
    // pair's 1 ms read window loses them, and a live run that lost samples is run
    // again: issue 8's lossless lab is what the AD1170 profile needs here).
    let _t = table_lock();
    let daemon = start("[das]\nprofile = \"modern\"\nrate_hz = 2000", None);
    let d = &daemon;
    rt().block_on(async {
        let ch = channel(d).await;
        let mut ex = ExperimentServiceClient::new(ch.clone());
        let mut table = TableServiceClient::new(ch.clone());
        // The bias first, so the run measures the scale factor and noise, not 500 µG.
        PositionServiceClient::new(ch.clone())
            .zupt(pb::ZuptRequest { samples: 0 })
            .await
            .unwrap();
        let mut s = ex
            .start_experiment(pb::StartExperimentRequest {
                scheme: 1,
                runs: 1,
                mode: pb::ExperimentMode::Correct as i32,
                trace: false,
                recalibrate: false,
                detach: false,
                estimator: None,
            })
            .await
            .unwrap()
            .into_inner();
        let first = s.message().await.unwrap().unwrap();
        let Some(Event::Started(set)) = first.event else {
            panic!("first event {first:?}")
        };
        assert_eq!(
            (set.status.as_str(), set.source.as_str(), set.scheme),
            ("running", "live", 1)
        );
        // The set holds the table.
        let busy = table
            .move_absolute(pb::MoveAbsoluteRequest {
                position_in: 1.0,
                no_wait: true,
            })
            .await
            .unwrap_err();
        assert_eq!(busy.code(), tonic::Code::FailedPrecondition, "{busy:?}");
        let mut run = None;
        let mut summary = None;
        while let Some(ev) = s.message().await.unwrap() {
            match ev.event {
                Some(Event::Run(r)) => run = Some(r),
                Some(Event::Summary(x)) => summary = Some(x),
                other => panic!("{other:?}"),
            }
        }
        let run = run.expect("one run");
        // The encoder: the standard move's frames, 229 067.68 counts, read in whole
        // counts at both ends.
        assert!((run.actual_in - 3.579172).abs() < 5e-5, "{run:?}");
        // A calibrated-bias run: the scale factor's draw (500 ppm) and the chain's
        // span error (< 1 %) over 3.58 in, plus 3 s of bias noise: well inside 0.1 in.
        assert!(run.err_in.abs() < 0.1, "{run:?}");
        assert!((run.calc_in - run.actual_in - run.err_in).abs() < 1e-12);
        let summary = summary.expect("a summary");
        assert_eq!((summary.runs, summary.max_err_in), (1, run.err_in));
        let got = ex
            .get_experiment(pb::GetExperimentRequest { id: set.id })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(got.set.as_ref().unwrap().status, "completed");
        // The set records the daemon's estimator (`[engine] estimator`: the Kalman
        // filter under the default profile); a live run is causal, so it carries no
        // smoothed value.
        assert_eq!(
            got.set.as_ref().unwrap().estimator.as_deref(),
            Some("kalman")
        );
        assert_eq!(run.smoothed_calc_in, None);
        assert_eq!(got.runs, vec![run]);
        // The windows restarted the integrators from the encoder, and the daemon
        // realigned once the set ended: what it serves is an absolute position again.
        let p = latest(&ch).await;
        let enc = p.encoder_in.expect("encoder");
        assert!(enc > 3.0, "the set's move: encoder {enc}");
        assert!((p.position_in - enc).abs() < 0.05, "after the set: {p:?}");
        let unknown = ex
            .get_experiment(pb::GetExperimentRequest { id: 999 })
            .await
            .unwrap_err();
        assert_eq!(unknown.code(), tonic::Code::NotFound);

        // Cancelled by CancelExperiment while the table is on its way back (A5.).
        let mut s = ex
            .start_experiment(pb::StartExperimentRequest {
                scheme: 2,
                runs: 5,
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        let Some(Event::Started(set2)) = s.message().await.unwrap().unwrap().event else {
            panic!()
        };
        tokio::time::sleep(Duration::from_millis(200)).await;
        let t0 = Instant::now();
        let c = ex
            .cancel_experiment(pb::CancelExperimentRequest { id: set2.id })
            .await
            .unwrap()
            .into_inner();
        assert_eq!((c.status.as_str(), c.runs_done), ("cancelled", 0), "{c:?}");
        // The table was on its way back (A5.) and is stopped: X decelerates at MA7
        // (¼ g = 96.6 in/s²), from 10 in/s in 0.1 s.
        let stopped_by = Instant::now() + Duration::from_millis(250);
        loop {
            let st = table
                .get_table_status(pb::GetTableStatusRequest {})
                .await
                .unwrap()
                .into_inner();
            if !st.moving {
                break;
            }
            assert!(Instant::now() < stopped_by, "still moving: {st:?}");
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let end = s.message().await;
        assert!(
            end.is_err(),
            "the stream ends with the cancellation: {end:?}"
        );
        assert!(t0.elapsed() < Duration::from_secs(5));
        // Motion is served again.
        table
            .move_absolute(pb::MoveAbsoluteRequest {
                position_in: 0.5,
                no_wait: false,
            })
            .await
            .unwrap();

        // Cancelled by the client going away.
        let mut s = ex
            .start_experiment(pb::StartExperimentRequest {
                scheme: 1,
                runs: 3,
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        let Some(Event::Started(set3)) = s.message().await.unwrap().unwrap().event else {
            panic!()
        };
        drop(s);
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            let g = ex
                .get_experiment(pb::GetExperimentRequest { id: set3.id })
                .await
                .unwrap()
                .into_inner();
            if g.set.as_ref().unwrap().status == "cancelled" {
                break;
            }
            assert!(Instant::now() < deadline, "still {:?}", g.set);
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        // Detached: a set that outlives its call needs a lease, as no_wait motion does.
        let refused = ex
            .start_experiment(pb::StartExperimentRequest {
                scheme: 1,
                runs: 1,
                detach: true,
                ..Default::default()
            })
            .await
            .unwrap_err();
        assert_eq!(
            refused.code(),
            tonic::Code::FailedPrecondition,
            "{refused:?}"
        );
        assert!(refused.message().contains("lease"), "{refused:?}");
        let status_of = |id: i64| {
            let mut ex = ex.clone();
            async move {
                ex.get_experiment(pb::GetExperimentRequest { id })
                    .await
                    .unwrap()
                    .into_inner()
                    .set
                    .unwrap()
            }
        };
        // Under a held lease the client may go away: the set runs to its end.
        let hold_lease = || async {
            let (beat, beats) = tokio::sync::mpsc::channel::<pb::LeaseRequest>(4);
            beat.send(pb::LeaseRequest {
                ttl_s: 1.0,
                release: false,
            })
            .await
            .unwrap();
            let mut lease = TableServiceClient::new(ch.clone())
                .lease(tokio_stream::wrappers::ReceiverStream::new(beats))
                .await
                .unwrap()
                .into_inner();
            let id = lease.message().await.unwrap().unwrap().lease_id;
            let keep = beat.clone();
            let beating = tokio::spawn(async move {
                while keep.send(pb::LeaseRequest::default()).await.is_ok() {
                    tokio::time::sleep(Duration::from_millis(200)).await;
                }
            });
            (id, beat, lease, beating)
        };
        let detached = |lease_id: String, scheme: u32, runs: u32| {
            let mut ex = ex.clone();
            async move {
                // A set marked ended may still hold the table while it realigns.
                let deadline = Instant::now() + Duration::from_secs(15);
                let mut s = loop {
                    let mut r = tonic::Request::new(pb::StartExperimentRequest {
                        scheme,
                        runs,
                        detach: true,
                        ..Default::default()
                    });
                    r.metadata_mut()
                        .insert("iar-lease", lease_id.parse().unwrap());
                    match ex.start_experiment(r).await {
                        Ok(s) => break s.into_inner(),
                        Err(e) if e.message().contains("busy") && Instant::now() < deadline => {
                            tokio::time::sleep(Duration::from_millis(100)).await;
                        }
                        Err(e) => panic!("{e:?}"),
                    }
                };
                let Some(Event::Started(set)) = s.message().await.unwrap().unwrap().event else {
                    panic!()
                };
                drop(s); // the client goes away
                set
            }
        };
        let (id, beat, lease, beating) = hold_lease().await;
        let set4 = detached(id.clone(), 1, 1).await;
        let deadline = Instant::now() + Duration::from_secs(60);
        let done = loop {
            let st = status_of(set4.id).await;
            if st.status != "running" {
                break st;
            }
            assert!(Instant::now() < deadline, "still running: {st:?}");
            tokio::time::sleep(Duration::from_millis(100)).await;
        };
        assert_eq!(
            (done.status.as_str(), done.runs_done),
            ("completed", 1),
            "{done:?}"
        );
        // The lease ends (released): the detached set is cancelled and the table stops.
        let set5 = detached(id, 2, 5).await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        beating.abort();
        beat.send(pb::LeaseRequest {
            ttl_s: 0.0,
            release: true,
        })
        .await
        .unwrap();
        drop((beat, lease));
        let deadline = Instant::now() + Duration::from_secs(5);
        let ended = loop {
            let st = status_of(set5.id).await;
            if st.status != "running" {
                break st;
            }
            assert!(
                Instant::now() < deadline,
                "still running after the lease ended: {st:?}"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        };
        assert_eq!(ended.status, "cancelled", "{ended:?}");
        let still_by = Instant::now() + Duration::from_millis(500);
        while table
            .get_table_status(pb::GetTableStatusRequest {})
            .await
            .unwrap()
            .into_inner()
            .moving
        {
            assert!(
                Instant::now() < still_by,
                "the table still moves after the lease ended"
            );
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        let sets = ex
            .list_experiments(pb::ListExperimentsRequest {})
            .await
            .unwrap()
            .into_inner()
            .sets;
        let statuses: Vec<&str> = sets.iter().map(|s| s.status.as_str()).collect();
        assert_eq!(
            statuses,
            vec![
                "cancelled",
                "completed",
                "cancelled",
                "cancelled",
                "completed"
            ]
        );
    });
    daemon.stop();
}

/// SERVING means every RPC works at once (the daemon serves only once it samples and
/// is aligned), and health follows the sampling loop: an ADC calibration stops it for
/// ECAL's 1.5 s, during which health answers NOT_SERVING, then SERVING again.
#[test]
fn health_serving_means_working_and_follows_the_sampling_loop() {
    use tonic_health::pb::HealthCheckRequest;
    use tonic_health::pb::health_check_response::ServingStatus;
    use tonic_health::pb::health_client::HealthClient;
    let _t = table_lock();
    let daemon = start("", None);
    let d = &daemon;
    rt().block_on(async {
        let ch = channel(d).await;
        let mut h = HealthClient::new(ch.clone());
        let status = |r: tonic_health::pb::HealthCheckResponse| r.status;
        let first = h
            .check(HealthCheckRequest {
                service: String::new(),
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(status(first), ServingStatus::Serving as i32);
        // At once: a position (aligned to the encoder at start), and a ZUPT.
        let p = latest(&ch).await;
        assert!(p.encoder_in.is_some());
        assert!(
            (p.position_in - p.encoder_in.unwrap()).abs() < 0.05,
            "aligned at start: {p:?}"
        );
        PositionServiceClient::new(ch.clone())
            .zupt(pb::ZuptRequest { samples: 50 })
            .await
            .unwrap();
        // ECAL with the sampling loop stopped: watch health meanwhile, and what
        // GetPosition answers (never the stale last sample as if it were current).
        let watch = {
            let mut h = h.clone();
            let mut p = PositionServiceClient::new(ch.clone());
            tokio::spawn(async move {
                let (mut seen, mut refused) = (Vec::new(), None);
                let t0 = Instant::now();
                while t0.elapsed() < Duration::from_secs(6) {
                    if let Ok(r) = h
                        .check(HealthCheckRequest {
                            service: "iar.v1.PositionService".into(),
                        })
                        .await
                    {
                        let s = r.into_inner().status;
                        if seen.last() != Some(&s) {
                            seen.push(s);
                        }
                    }
                    if let Err(e) = p.get_position(pb::GetPositionRequest {}).await {
                        refused.get_or_insert(e);
                    }
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
                (seen, refused)
            })
        };
        CalibrationServiceClient::new(ch.clone())
            .calibrate_adc(pb::CalibrateAdcRequest {
                phase: pb::AdcPhase::ReferenceApplied as i32,
                input_v: 5.0,
                save: false,
            })
            .await
            .unwrap();
        let (seen, refused) = watch.await.unwrap();
        let e = refused.expect("GetPosition answered throughout the ECAL");
        assert_eq!(e.code(), tonic::Code::Unavailable, "{e:?}");
        assert!(e.message().contains("sampling loop is stopped"), "{e:?}");
        let (s, n) = (
            ServingStatus::Serving as i32,
            ServingStatus::NotServing as i32,
        );
        assert!(
            seen.windows(3).any(|w| w == [s, n, s]),
            "health during the calibration: {seen:?}"
        );
    });
    daemon.stop();
}

// ---- Safety (issue 10): ownership, leases, soft limits, latched faults, injection ----

async fn inject(ch: &Channel, kind: &str, duration_s: f64, bytes: &[u8]) {
    pb::lab_service_client::LabServiceClient::new(ch.clone())
        .inject_fault(pb::InjectFaultRequest {
            kind: kind.into(),
            duration_s,
            bytes: bytes.to_vec(),
        })
        .await
        .unwrap();
}

async fn clear(ch: &Channel) -> u32 {
    SystemServiceClient::new(ch.clone())
        .clear_faults(pb::ClearFaultsRequest {})
        .await
        .unwrap()
        .into_inner()
        .cleared
}

/// A waiting move to `target_in` in a task, a fault injected `after` into it: the call
/// must end ABORTED naming `kind`, the table still, short of the target.
async fn fault_during_move(ch: &Channel, target_in: f64, kind: &str, duration_s: f64, names: &str) {
    let start_in = table_still(ch).await.encoder_in;
    let call = {
        let mut t = TableServiceClient::new(ch.clone());
        tokio::spawn(async move {
            t.move_absolute(pb::MoveAbsoluteRequest {
                position_in: target_in,
                no_wait: false,
            })
            .await
        })
    };
    tokio::time::sleep(Duration::from_millis(250)).await;
    inject(ch, kind, duration_s, &[]).await;
    let e = call.await.unwrap().unwrap_err();
    assert_eq!(e.code(), tonic::Code::Aborted, "{kind}: {e:?}");
    assert!(e.message().contains(names), "{kind}: {e:?}");
    let s = table_still(ch).await;
    assert!(
        (s.encoder_in - target_in).abs() > 1.0,
        "{kind}: the table went on to {} (from {start_in})",
        s.encoder_in
    );
    // Consequences reach the records late: the DAS reads the table 40 ms behind, and a
    // limit switch's instant stop saturates the accelerometer as a crash would.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let rec = record(&system(ch).await, names).cloned().unwrap();
    assert!(rec.latched, "{kind}: {rec:?}");
    let e = TableServiceClient::new(ch.clone())
        .move_absolute(pb::MoveAbsoluteRequest {
            position_in: 1.0,
            no_wait: false,
        })
        .await
        .unwrap_err();
    assert_eq!(e.code(), tonic::Code::FailedPrecondition, "{kind}: {e:?}");
    assert!(clear(ch).await >= 1);
}

#[test]
fn every_injected_fault_is_typed_stops_the_table_latches_and_the_stream_goes_on() {
    use tonic_health::pb::HealthCheckRequest;
    use tonic_health::pb::health_check_response::ServingStatus;
    let _t = table_lock();
    // Injection is off by default.
    {
        let d = shared();
        rt().block_on(async {
            let e = pb::lab_service_client::LabServiceClient::new(channel(d).await)
                .inject_fault(pb::InjectFaultRequest::default())
                .await
                .unwrap_err();
            assert_eq!(e.code(), tonic::Code::Unimplemented, "{e:?}");
        });
    }
    let daemon = start("[lab]\nfault_injection = true", None);
    let d = &daemon;
    rt().block_on(async {
        let ch = channel(d).await;
        let mut t = TableServiceClient::new(ch.clone());
        // A subscriber through it all: (sequence, encoder known) of every sample.
        let seen = std::sync::Arc::new(std::sync::Mutex::new(Vec::<(u64, bool)>::new()));
        {
            let (ch, seen) = (ch.clone(), seen.clone());
            tokio::spawn(async move {
                let mut s = PositionServiceClient::new(ch)
                    .stream_position(pb::StreamPositionRequest {
                        max_rate_hz: 0.0,
                        batch_size: 10,
                        lag_policy: pb::LagPolicy::Lossless as i32,
                    })
                    .await
                    .unwrap()
                    .into_inner();
                while let Ok(Some(b)) = s.message().await {
                    let mut v = seen.lock().unwrap();
                    v.extend(
                        b.samples
                            .iter()
                            .map(|x| (x.sequence, x.encoder_in.is_some())),
                    );
                }
            });
        }
        let count = |seen: &std::sync::Mutex<Vec<(u64, bool)>>| seen.lock().unwrap().len();

        // 1. Line noise with a stray address byte: the driver resynchronises; the next
        // request answers; recorded, not latched.
        inject(&ch, "garbage-bytes", 1.0, &[0x05, 0x7f, b'?']).await;
        tokio::time::sleep(Duration::from_millis(100)).await;
        t.get_table_status(pb::GetTableStatusRequest {})
            .await
            .unwrap();
        let s = system(&ch).await;
        assert!(s.table_link_up && s.table_link_resyncs >= 1, "{s:?}");
        let r = record(&s, "link-resync").cloned().unwrap();
        assert!(!r.latched, "{r:?}");

        // 2. Serial silence (3 s): UNAVAILABLE, link down, samples without an encoder
        // value, health NOT_SERVING; then it recovers by itself, link-lost stays latched.
        // (A request fails after its four attempts, 4 × 250 ms + backoff ≈ 1.04 s, and
        // the monitor's poll queues behind this test's request: down from ≈2.1 s.)
        inject(&ch, "serial-silence", 3.0, &[]).await;
        let e = t
            .get_table_status(pb::GetTableStatusRequest {})
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::Unavailable, "{e:?}");
        let mut h = tonic_health::pb::health_client::HealthClient::new(ch.clone());
        let deadline = Instant::now() + Duration::from_secs(4);
        let mut down_seen = false;
        while Instant::now() < deadline && !down_seen {
            let s = system(&ch).await;
            let hs = h
                .check(HealthCheckRequest {
                    service: String::new(),
                })
                .await
                .unwrap()
                .into_inner()
                .status;
            down_seen = !s.table_link_up && hs == ServingStatus::NotServing as i32;
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        assert!(down_seen, "link down and NOT_SERVING during the silence");
        let stale_from = count(&seen);
        tokio::time::sleep(Duration::from_millis(200)).await;
        assert!(
            seen.lock().unwrap()[stale_from..]
                .iter()
                .any(|(_, enc)| !enc),
            "samples during the silence carry no encoder value"
        );
        let deadline = Instant::now() + Duration::from_secs(5);
        while !system(&ch).await.table_link_up {
            assert!(Instant::now() < deadline, "the link did not recover");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let r = record(&system(&ch).await, "link-lost").cloned().unwrap();
        assert!(r.latched, "{r:?}");
        let e = t
            .move_absolute(pb::MoveAbsoluteRequest {
                position_in: 1.0,
                no_wait: false,
            })
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::FailedPrecondition, "{e:?}");
        assert!(clear(&ch).await >= 1);
        t.move_absolute(pb::MoveAbsoluteRequest {
            position_in: 0.5,
            no_wait: false,
        })
        .await
        .unwrap();

        // 3. A limit switch trip mid-move.
        fault_during_move(&ch, 11.0, "limit-hit", 1.0, "limit-switch").await;
        t.move_absolute(pb::MoveAbsoluteRequest {
            position_in: 0.5,
            no_wait: false,
        })
        .await
        .unwrap();

        // 4. A DAS stall mid-move (1 s, past the 0.5 s watchdog).
        fault_during_move(&ch, 11.0, "das-stall", 1.0, "watchdog").await;
        // Every sample the sampling loop counted lost is in a counted gap, and the
        // newest gaps are listed with their size and the state they left. (The
        // injected stall itself loses nothing: the emulated card hands its samples
        // over late, and the watchdog is what catches it.)
        let s = system(&ch).await;
        assert_eq!(s.gaps.len() as u64, s.gaps_total.min(64), "{s:?}");
        assert!(s.gaps.iter().map(|g| g.samples).sum::<u64>() <= s.gap_samples_total);
        assert_eq!(s.gap_samples_total, s.lost_samples, "{s:?}");
        t.move_absolute(pb::MoveAbsoluteRequest {
            position_in: 0.5,
            no_wait: false,
        })
        .await
        .unwrap();

        // 4b. The sampling loop frozen mid-move for 0.3 s (under the watchdog): the
        // real-time loop wakes that late and catches up. The AD1170 pair holds a
        // result ≈1 ms past its trigger, so at least ⌊(0.3 − 0.001)·300.03⌋ + 1 = 90
        // samples are lost (more if the machine adds lateness), in one gap left
        // DEGRADED; the move completes; every sample says DEGRADED until a position
        // fix — a ZUPT fixes velocity and bias, not position (issue 19 item 5).
        let before = system(&ch).await;
        let mover = {
            let mut t = t.clone();
            tokio::spawn(async move {
                t.move_absolute(pb::MoveAbsoluteRequest {
                    position_in: 9.0,
                    no_wait: false,
                })
                .await
            })
        };
        tokio::time::sleep(Duration::from_millis(250)).await;
        inject(&ch, "sampler-freeze", 0.3, &[]).await;
        mover.await.unwrap().unwrap();
        table_still(&ch).await;
        tokio::time::sleep(Duration::from_millis(300)).await;
        let s = system(&ch).await;
        let lost = s.lost_samples - before.lost_samples;
        let min_lost = ((0.3 - 0.001) * 300.03f64).floor() as u64 + 1;
        assert!(
            lost >= min_lost,
            "{lost} lost, at least {min_lost} expected"
        );
        let gap = s
            .gaps
            .iter()
            .find(|g| g.samples >= min_lost)
            .unwrap_or_else(|| panic!("no gap of the freeze: {:?}", s.gaps));
        assert_eq!(gap.state, pb::MotionState::Degraded as i32, "{gap:?}");
        assert!(record(&s, "degraded-estimate").is_some_and(|r| !r.latched));
        let last = latest(&ch).await;
        assert_eq!(last.state, pb::MotionState::Degraded as i32, "{last:?}");
        PositionServiceClient::new(ch.clone())
            .zupt(pb::ZuptRequest::default())
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_millis(100)).await;
        let last = latest(&ch).await;
        assert_eq!(last.state, pb::MotionState::Degraded as i32, "{last:?}");
        let enc = table_still(&ch).await.encoder_in;
        PositionServiceClient::new(ch.clone())
            .set_position(pb::SetPositionRequest { position_in: enc })
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_millis(100)).await;
        let last = latest(&ch).await;
        assert_eq!(last.state, pb::MotionState::AtRest as i32, "{last:?}");
        t.move_absolute(pb::MoveAbsoluteRequest {
            position_in: 0.5,
            no_wait: false,
        })
        .await
        .unwrap();

        // 5. Converter saturation mid-move.
        fault_during_move(&ch, 11.0, "converter-saturation", 0.3, "saturation").await;
        t.move_absolute(pb::MoveAbsoluteRequest {
            position_in: 0.5,
            no_wait: false,
        })
        .await
        .unwrap();

        // 6. A controller reset at rest: the driver re-addresses it; the lost homing is
        // a latched table fault; homing again after clearing brings it back.
        inject(&ch, "controller-reset", 1.0, &[]).await;
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            let s = system(&ch).await;
            if record(&s, "table-fault").is_some_and(|r| r.latched) {
                break;
            }
            assert!(Instant::now() < deadline, "reset not noticed: {s:?}");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let st = t
            .get_table_status(pb::GetTableStatusRequest {})
            .await
            .unwrap()
            .into_inner();
        assert!(!st.homed, "{st:?}");
        assert!(clear(&ch).await >= 1);
        t.home(pb::HomeRequest { no_wait: false }).await.unwrap();
        assert!(
            t.get_table_status(pb::GetTableStatusRequest {})
                .await
                .unwrap()
                .into_inner()
                .homed
        );

        // The stream went on through all of it, and nothing is latched now.
        let before = count(&seen);
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert!(count(&seen) > before + 30, "the stream stopped");
        let s = system(&ch).await;
        assert!(
            s.fault_records.iter().all(|r| !r.latched),
            "{:?}",
            s.fault_records
        );
    });
    daemon.stop();
}

#[test]
fn iarctl_holds_a_lease_for_no_wait_and_the_table_stops_when_iarctl_is_killed() {
    let _t = table_lock();
    let daemon = start("", None);
    let d = &daemon;
    // A leased no_wait move that runs to its end: iarctl releases once still.
    let out = iarctl(d, &["table", "--no-wait", "move-abs", "2"]);
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success() && s.contains("lease released"), "{s}");
    // Killed mid-move (SIGKILL: no chance to release): the daemon stops the table.
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_iarctl"))
        .env("IAR_ADDR", d.url())
        .args(["table", "--no-wait", "move-abs", "11"])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    {
        // Wait for the move to begin (iarctl prints once the daemon accepted it).
        use std::io::BufRead;
        let mut lines = std::io::BufReader::new(child.stdout.take().unwrap()).lines();
        let first = lines.next().unwrap().unwrap();
        assert!(first.contains("moving"), "{first}");
        std::thread::sleep(Duration::from_millis(200));
        child.kill().unwrap();
        child.wait().unwrap();
    }
    rt().block_on(async {
        let ch = channel(d).await;
        let end = table_still(&ch).await.encoder_in;
        // From 2 in: at most ≈0.3 s of motion before the kill plus the stop.
        assert!(
            end < 2.0 + reach_in(0.3 + 0.25) && end > 2.5,
            "stopped at {end}"
        );
        assert!(record(&system(&ch).await, "owner-lost").is_some());
    });
    // E-stop from the CLI latches; motion fails until clear-faults.
    assert!(iarctl(d, &["estop"]).status.success());
    let out = iarctl(d, &["faults"]);
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(s.contains("emergency-stop") && s.contains("LATCHED"), "{s}");
    let out = iarctl(d, &["table", "move-abs", "1"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("FailedPrecondition"));
    let out = iarctl(d, &["clear-faults"]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("cleared: 1"));
    assert!(iarctl(d, &["table", "move-abs", "1"]).status.success());
    daemon.stop();
}

#[test]
fn a_fault_scheduled_in_the_configuration_fires_and_latches() {
    let _t = table_lock();
    let daemon = start(
        "[[lab.inject]]\nat_s = 0.5\nkind = \"das-stall\"\nduration_s = 1.0",
        None,
    );
    let d = &daemon;
    rt().block_on(async {
        let ch = channel(d).await;
        // Stall from 0.5 s for 1 s; the 0.5 s watchdog trips at ≈1.0 s after serving.
        let deadline = Instant::now() + Duration::from_secs(5);
        loop {
            let s = system(&ch).await;
            if let Some(r) = record(&s, "watchdog") {
                assert!(r.latched && r.count == 1, "{r:?}");
                break;
            }
            assert!(Instant::now() < deadline, "{s:?}");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        assert_eq!(clear(&ch).await, 1);
    });
    daemon.stop();
}

/// Issue 18 item 2 through the live rig: a set of scheme 1 on the default (AD1170)
/// daemon whose sampling loop freezes for 6 ms in the middle of the run's move (a
/// few samples lost past the converters' 1 ms read window). The window used to throw
/// the run away ("samples were lost inside an integration window", three times in a
/// row failed the set); the engine bridges the loss, the run is kept and stored with
/// its lost and bridged counts, and GetStatus counts the bridged samples. (The
/// machine may lose samples of its own meanwhile: counted too.)
#[test]
fn a_live_set_keeps_a_run_whose_loss_was_bridged() {
    use common::lossless_stream;
    use pb::experiment_event::Event;
    use pb::experiment_service_client::ExperimentServiceClient;
    let _t = table_lock();
    let daemon = start("[lab]\nfault_injection = true\n", None);
    let d = &daemon;
    rt().block_on(async {
        let ch = channel(d).await;
        PositionServiceClient::new(ch.clone())
            .zupt(pb::ZuptRequest::default())
            .await
            .unwrap();
        let mut ex = ExperimentServiceClient::new(ch.clone());
        let mut s = ex
            .start_experiment(pb::StartExperimentRequest {
                scheme: 1,
                runs: 1,
                mode: pb::ExperimentMode::Correct as i32,
                trace: false,
                recalibrate: false,
                detach: false,
                estimator: None,
            })
            .await
            .unwrap()
            .into_inner();
        let first = s.message().await.unwrap().unwrap();
        let Some(Event::Started(set)) = first.event else {
            panic!("first event {first:?}")
        };
        // Mid-move: the encoder past 1 in on the way to 3.58 in.
        let mut stream = lossless_stream(&ch).await;
        'watch: while let Some(b) = stream.message().await.unwrap() {
            for p in b.samples {
                if p.encoder_in.is_some_and(|e| e > 1.0) {
                    break 'watch;
                }
            }
        }
        drop(stream);
        inject(&ch, "sampler-freeze", 0.006, &[]).await;
        let mut run = None;
        while let Some(ev) = s.message().await.unwrap() {
            if let Some(Event::Run(r)) = ev.event {
                run = Some(r);
            }
        }
        let run = run.expect("the run was kept");
        let st = system(&ch).await;
        assert!(
            run.bridged_samples >= 1 && run.bridged_samples <= run.lost_samples,
            "{run:?}"
        );
        assert!(st.bridged_samples >= run.bridged_samples, "{st:?}");
        assert!(
            st.gaps
                .iter()
                .any(|g| g.state == pb::MotionState::Moving as i32),
            "a gap bridged while moving: {:?}",
            st.gaps
        );
        let got = ex
            .get_experiment(pb::GetExperimentRequest { id: set.id })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(got.set.as_ref().unwrap().status, "completed");
        assert_eq!(got.runs, vec![run]);
    });
}

/// The emulated card's crystal runs 300 ppm fast against the host's clock (a real
/// 2 MHz crystal is tens of ppm off): a loop paced by the host's clock from the first
/// sample would drift 1 ms — the AD1170 pair's whole read window — in 3.3 s, then
/// wait in every read or read a result under the previous one's number. The loop
/// locks to the card's counter instead, and what it measures of the crystal is the
/// crystal set in the lab (the expectation is the configuration, not the code).
#[test]
fn the_sampler_follows_the_cards_crystal_not_the_hosts_clock() {
    let d = start("[lab]\ndas_clock_ppm = 300.0\n", None);
    rt().block_on(async {
        let ch = channel(&d).await;
        // A few seconds of sampling after the start-up's alignment: ≥ 1000 periods,
        // over which a µs of latch error is under 1 ppm.
        tokio::time::sleep(Duration::from_secs(4)).await;
        let st = system(&ch).await;
        assert!(st.das_clock_locked, "{st:?}");
        assert!(
            (st.das_clock_ppm - 300.0).abs() < 2.0,
            "measured {} ppm, set 300",
            st.das_clock_ppm
        );
    });
    d.stop();
}

/// Issue 18, item 6: one calibration procedure. CalibrateAccelerometer runs the
/// experiments' calibrate_QA2000 over the live rig (A5., 6 s settle, ZUPT, a 4 s
/// window restarted at the encoder under a scale factor of 1, SF = encoder distance
/// / computed distance), as a set's set-up does. Derived here from the position
/// stream itself: the window is samples_for(4 s) = 8000 samples at 2 kHz, and over
/// the samples the daemon names, (encoder at the end − encoder at the start) /
/// (position at the end − the encoder at the start, where the window restarted) is
/// the scale factor it saved. (The old procedure integrated the move plus 300 ms
/// from wherever the estimate stood, under the old factor: no such window.) A set
/// with `recalibrate` makes the same measurement of the same chain (two draws of
/// its noise, ≈0.1 % each). Cut short, nothing is saved and the engine is back on
/// the saved calibration; what was saved is what a restarted daemon reads.
#[test]
fn calibration_is_the_sets_procedure_its_scale_factor_the_windows_ratio() {
    use pb::experiment_event::Event;
    use pb::experiment_service_client::ExperimentServiceClient;
    // The modern profile at 2 kHz: its converter holds what a late reader has not
    // read yet, so the loaded machine delays samples instead of losing them.
    let _t = table_lock();
    let toml = "[das]\nprofile = \"modern\"\nrate_hz = 2000";
    let d = start(toml, None);
    let saved = rt().block_on(async {
        let ch = channel(&d).await;
        let mut cal = CalibrationServiceClient::new(ch.clone());
        let before = cal
            .get_calibration(pb::GetCalibrationRequest {})
            .await
            .unwrap()
            .into_inner();
        // Cut short inside the window: nothing saved, the engine back on the saved
        // calibration (the window ran under a scale factor of 1).
        let mut progress = cal
            .calibrate_accelerometer(pb::CalibrateAccelerometerRequest { zupt_samples: 0 })
            .await
            .unwrap()
            .into_inner();
        while let Some(m) = progress.message().await.unwrap() {
            if m.step == "standard move" {
                break;
            }
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
        assert_eq!(latest(&ch).await.scale_factor, 1.0);
        drop(progress);
        let deadline = Instant::now() + Duration::from_secs(10);
        while latest(&ch).await.scale_factor != before.scale_factor {
            assert!(
                Instant::now() < deadline,
                "the engine kept the window's factor"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let after = cal
            .get_calibration(pb::GetCalibrationRequest {})
            .await
            .unwrap()
            .into_inner();
        assert_eq!(after, before);
        table_still(&ch).await;

        // The whole procedure, with every sample streamed beside it.
        let mut stream = common::lossless_stream(&ch).await;
        let (stop_tx, mut stop_rx) = tokio::sync::oneshot::channel::<()>();
        let collect = tokio::spawn(async move {
            let mut all = std::collections::BTreeMap::new();
            loop {
                tokio::select! {
                    _ = &mut stop_rx => break,
                    m = stream.message() => match m {
                        Ok(Some(b)) => {
                            for s in b.samples {
                                all.insert(s.sequence, s);
                            }
                        }
                        _ => break,
                    },
                }
            }
            all
        });
        // The table may still be taken by the cut-short calibration's thread.
        let mut progress = loop {
            match cal
                .calibrate_accelerometer(pb::CalibrateAccelerometerRequest { zupt_samples: 0 })
                .await
            {
                Ok(p) => break p.into_inner(),
                Err(e) if e.code() == tonic::Code::FailedPrecondition => {
                    assert!(Instant::now() < deadline, "{e:?}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
                Err(e) => panic!("{e:?}"),
            }
        };
        let mut steps = Vec::new();
        while let Some(m) = progress.message().await.unwrap() {
            steps.push(m);
        }
        let names: Vec<&str> = steps.iter().map(|s| s.step.as_str()).collect();
        assert_eq!(
            names,
            [
                "back to the start (A5.)",
                "settling",
                "zero-velocity update",
                "standard move",
                "done"
            ]
        );
        assert!(steps.windows(2).all(|w| w[0].fraction < w[1].fraction));
        let done = steps.last().unwrap();
        let result = done
            .result
            .clone()
            .expect("the last step carries the result");
        let (first, last) = (
            done.window_first_sequence.expect("window"),
            done.window_last_sequence.expect("window"),
        );
        // Lossless at 2 kHz: the window is 4 s of samples, counted as the scheme does.
        assert_eq!(last - first + 1, 8000, "{done:?}");
        tokio::time::sleep(Duration::from_millis(200)).await;
        stop_tx.send(()).unwrap();
        let all = collect.await.unwrap();
        let (a, b) = (
            all.get(&first).expect("the window's first sample streamed"),
            all.get(&last).expect("the window's last sample streamed"),
        );
        let (enc0, enc1) = (a.encoder_in.unwrap(), b.encoder_in.unwrap());
        // The standard move's frames: 229 067.68 counts, read in whole counts.
        assert!((enc1 - enc0 - 3.579172).abs() < 5e-5, "{enc0} → {enc1}");
        let expected_sf = (enc1 - enc0) / (b.position_in - enc0);
        assert!(
            (result.scale_factor - expected_sf).abs() < 1e-9 * expected_sf,
            "saved {} against the window's ratio {expected_sf}",
            result.scale_factor
        );
        // The window ran under a factor of 1 (as the scheme's calibrate does).
        assert_eq!(b.scale_factor, 1.0);
        let got = cal
            .get_calibration(pb::GetCalibrationRequest {})
            .await
            .unwrap()
            .into_inner();
        assert_eq!(got.scale_factor, result.scale_factor);
        assert_eq!(got.bias_g, result.bias_g);

        // A set's own calibration: the same procedure over the same chain.
        let mut s = ExperimentServiceClient::new(ch.clone())
            .start_experiment(pb::StartExperimentRequest {
                scheme: 1,
                runs: 1,
                mode: pb::ExperimentMode::Correct as i32,
                recalibrate: true,
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        let mut run = None;
        while let Some(ev) = s.message().await.unwrap() {
            if let Some(Event::Run(r)) = ev.event {
                run = Some(r);
            }
        }
        // Scheme 1 updates nothing: the run carries the set's calibration.
        let run = run.expect("one run");
        assert!(
            (run.scale_factor - result.scale_factor).abs() < 0.003 * result.scale_factor,
            "set {} against the daemon's {}",
            run.scale_factor,
            result.scale_factor
        );
        got
    });
    let state = d.stop();
    let d = start(toml, Some(state));
    rt().block_on(async {
        let c = CalibrationServiceClient::new(channel(&d).await)
            .get_calibration(pb::GetCalibrationRequest {})
            .await
            .unwrap()
            .into_inner();
        assert_eq!(
            (c.scale_factor, c.bias_g),
            (saved.scale_factor, saved.bias_g)
        );
    });
    d.stop();
}

/// Issue 19, the stop path's last word, driven: a controller that hears and says
/// nothing (`serial-silence`) cannot confirm an EmergencyStop — no X is heard, no
/// status read — so the call answers UNAVAILABLE telling the caller to use the
/// table's own emergency stop (it must not report the table stopped), and
/// `stop-unconfirmed` is latched.
#[test]
fn an_emergency_stop_a_deaf_controller_cannot_confirm_is_unavailable() {
    let _t = table_lock();
    let daemon = start("[lab]\nfault_injection = true", None);
    rt().block_on(async {
        let ch = channel(&daemon).await;
        table_still(&ch).await;
        // Longer than every step of the escalation with each request timing out
        // (≈1 s apiece) and EmergencyStop's own 5 s wait.
        inject(&ch, "serial-silence", 10.0, &[]).await;
        let e = SystemServiceClient::new(ch.clone())
            .emergency_stop(pb::EmergencyStopRequest {})
            .await
            .unwrap_err();
        assert_eq!(e.code(), tonic::Code::Unavailable, "{e:?}");
        assert!(
            e.message()
                .contains("emergency stop not confirmed by the controller")
                && e.message().contains("use the table's own emergency stop"),
            "{e:?}"
        );
        // Once the line is back the stop is confirmed and faults clear.
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            let s = system(&ch).await;
            if s.table_link_up && record(&s, "stop-unconfirmed").is_some() {
                break;
            }
            assert!(Instant::now() < deadline, "{s:?}");
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        table_still(&ch).await;
        let deadline = Instant::now() + Duration::from_secs(20);
        while SystemServiceClient::new(ch.clone())
            .clear_faults(pb::ClearFaultsRequest {})
            .await
            .is_err()
        {
            assert!(Instant::now() < deadline, "faults never cleared");
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    });
    daemon.stop();
}

/// Issue 19, item 8's long values in the configuration and a recording's header: a
/// 1000-character value is named by its key and quoted bounded (`das.replay` quoted
/// the path whole, the parser's messages the value up to 300 characters, the
/// fields 80; a header value was quoted whole).
#[test]
fn long_values_in_the_configuration_and_a_recording_are_quoted_bounded() {
    let long: String = "0123456789".repeat(100);
    let run = "0123456789".repeat(7);
    for (toml, key) in [
        (format!("listen = \"{long}\""), "listen"),
        (format!("[engine]\nmethod = \"{long}\""), "engine.method"),
        (format!("[engine]\nprofile = \"{long}\""), "engine.profile"),
        (format!("[das]\nreplay = \"/{long}.csv\""), "das.replay"),
        // A parser's own message ("invalid type: string \"…\", expected f64").
        (format!("[das]\nrate_hz = \"{long}\""), "das.rate_hz"),
        (
            format!("[tls]\ncert = \"/{long}\"\nkey = \"/k\""),
            "tls.cert",
        ),
        (
            format!("[lab]\nclock = \"virtual\"\n[[lab.inject]]\nat_s = 1\nkind = \"{long}\""),
            "lab.inject[0].kind",
        ),
    ] {
        let e = match RawConfig::from_toml(&toml) {
            Ok(r) => r.validate().unwrap_err(),
            Err(e) => e,
        };
        let msg = e.to_string();
        assert_eq!(e.key, key, "{msg}");
        assert!(!msg.contains(&run) && msg.len() < 600, "{key}: {msg}");
    }
    // iard's state directory, a path it cannot create (under /proc), 1000 characters
    // long: exit 2 naming it bounded (the path was shown whole, in two places).
    let state = format!("/proc/{}", vec!["a".repeat(199); 5].join("/"));
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_iard"))
        .args(["--web-listen", ""])
        .args(["--listen", "127.0.0.1:0", "--state-dir", &state])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("state_dir") && !err.contains(&"a".repeat(100)) && err.len() < 1000,
        "{err}"
    );
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("r.csv");
    let text = recording_text("300.03000300030004", &rows(10, None), true).replacen(
        "index,",
        &format!("# table_start_in: {long}\nindex,"),
        1,
    );
    std::fs::write(&path, text).unwrap();
    let das = iar::das::replay::ReplayDas::open(&path, None, 5.0).unwrap();
    let e = das.header_f64("table_start_in").unwrap_err();
    assert!(
        e.message.contains("table_start_in") && !e.message.contains(&run),
        "{}",
        e.message
    );
}

/// Issue 18, item 5: a live set smoothed as a virtual one. `estimator = "smoother"`
/// over the daemon's Kalman filter: the engine logs its filter into buffers made off
/// the sampling thread, and each run (and the set-up calibration) is RTS-smoothed.
/// Derived, not copied: an RTS smoother has the filter's information and the rest
/// after the window besides, so its σ at the window's end is at most the filter's
/// there, and its error (against the encoder, the truth here) is within 3 of the
/// filter's σ; the summary's smoothed figures are the runs' own statistics, computed
/// here. (On the old code a live run carried no smoothed value.) A daemon whose
/// estimator is the formulas refuses the smoother, naming it.
#[test]
fn a_live_set_with_the_smoother_reports_smoothed_errors_within_the_filters_sigma() {
    use pb::experiment_event::Event;
    use pb::experiment_service_client::ExperimentServiceClient;
    let _t = table_lock();
    let d = start("[das]\nprofile = \"modern\"\nrate_hz = 2000", None);
    rt().block_on(async {
        let ch = channel(&d).await;
        let mut ex = ExperimentServiceClient::new(ch.clone());
        let bad = ex
            .start_experiment(pb::StartExperimentRequest {
                scheme: 1,
                runs: 1,
                estimator: Some("rts".into()),
                ..Default::default()
            })
            .await
            .unwrap_err();
        assert_eq!(bad.code(), tonic::Code::InvalidArgument);
        assert!(bad.message().contains("estimator") && bad.message().contains("rts"));
        let other = ex
            .start_experiment(pb::StartExperimentRequest {
                scheme: 1,
                runs: 1,
                estimator: Some("formula".into()),
                ..Default::default()
            })
            .await
            .unwrap_err();
        assert_eq!(other.code(), tonic::Code::FailedPrecondition, "{other:?}");
        assert!(other.message().contains("kalman"), "{other:?}");

        let mut s = ex
            .start_experiment(pb::StartExperimentRequest {
                scheme: 1,
                runs: 2,
                mode: pb::ExperimentMode::Correct as i32,
                recalibrate: true,
                estimator: Some("smoother".into()),
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        let mut runs = Vec::new();
        let mut summary = None;
        let mut set_id = None;
        while let Some(ev) = s.message().await.unwrap() {
            set_id = Some(ev.set_id);
            match ev.event {
                Some(Event::Run(r)) => runs.push(r),
                Some(Event::Summary(x)) => summary = Some(x),
                _ => {}
            }
        }
        assert_eq!(runs.len(), 2, "{summary:?}");
        for r in &runs {
            eprintln!(
                "run {}: filter err {:+.5} σ {:.5}; smoother err {:+.5} σ {:.5}",
                r.run,
                r.err_in,
                r.sigma_in,
                r.smoothed_err_in.unwrap_or(f64::NAN),
                r.smoothed_sigma_in.unwrap_or(f64::NAN)
            );
            let (calc, err, sigma) = (
                r.smoothed_calc_in.expect("smoothed"),
                r.smoothed_err_in.expect("smoothed"),
                r.smoothed_sigma_in.expect("smoothed"),
            );
            assert!((calc - r.actual_in - err).abs() < 1e-12, "{r:?}");
            assert!(sigma > 0.0 && sigma <= r.sigma_in * (1.0 + 1e-9), "{r:?}");
            assert!(err.abs() <= 3.0 * r.sigma_in, "{r:?}");
            // The filter's own figures are still there, beside.
            assert!((r.calc_in - r.actual_in - r.err_in).abs() < 1e-12, "{r:?}");
        }
        let summary = summary.expect("a summary");
        let errs: Vec<f64> = runs.iter().map(|r| r.smoothed_err_in.unwrap()).collect();
        let mean = errs.iter().sum::<f64>() / errs.len() as f64;
        let max = if errs[0].abs() >= errs[1].abs() {
            errs[0]
        } else {
            errs[1]
        };
        assert!((summary.smoothed_mean_in.unwrap() - mean).abs() < 1e-12);
        assert_eq!(summary.smoothed_max_err_in, Some(max));
        let filt: Vec<f64> = runs.iter().map(|r| r.err_in).collect();
        assert!((summary.mean_in - (filt[0] + filt[1]) / 2.0).abs() < 1e-12);
        let got = ex
            .get_experiment(pb::GetExperimentRequest {
                id: set_id.unwrap(),
            })
            .await
            .unwrap()
            .into_inner();
        let set = got.set.unwrap();
        assert_eq!(
            (set.status.as_str(), set.estimator.as_deref()),
            ("completed", Some("smoother"))
        );
        assert_eq!(got.runs, runs);
    });
    d.stop();
}
