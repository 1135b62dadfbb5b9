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
use super::bench_rt::{in_process_daemon, other, percentiles, wait_ready};
use iar::bench::stream::{
    Seen, Source, bare_server, freezable_channel, push_subscribers, rss_kib,
    server_send_queue_bytes, unix_now_ns,
};
use iar::das::DasProfile;
use iar::grpc::pb;
use pb::position_service_client::PositionServiceClient;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use tonic::transport::Channel;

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
        let ch = freezable_channel(addr, frozen.clone())
            .await
            .map_err(other)?;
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
        let ch = freezable_channel(addr, frozen.clone())
            .await
            .map_err(other)?;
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
            std::thread::spawn(move || super::bench_rt::cyclictest(period, s, &rt))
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
                let (at, stop) = bare_server(rate_hz, source, cpu).map_err(other)?;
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
