//! `iarctl bench rt` (and the helpers the other daemon benches share: the in-process
//! daemon, percentiles, the cyclictest-style loop): figures
//! printed, nothing asserted.

use super::Failure;
use iar::daemon::config::RawConfig;
use iar::das::DasProfile;
use iar::engine::{Engine, EngineConfig};
use iar::grpc::pb;
use iar::lab::LabConfig;
use iar::pipeline::{Clock, Pipeline};
use iar::sampler::RtConfig;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

pub(crate) fn other(e: impl std::fmt::Display) -> Failure {
    Failure::Other(anyhow::anyhow!("{e}"))
}

/// The daemon on a runtime of its own, as it would be in its own process.
pub(crate) fn in_process_daemon(
    toml_text: &str,
) -> Result<
    (
        std::net::SocketAddr,
        tokio_util::sync::CancellationToken,
        std::thread::JoinHandle<Result<(), String>>,
    ),
    Failure,
> {
    let cfg = RawConfig::from_toml(toml_text)
        .map_err(other)?
        .validate()
        .map_err(other)?;
    let shutdown = tokio_util::sync::CancellationToken::new();
    let (addr_tx, addr_rx) = std::sync::mpsc::channel();
    let sd = shutdown.clone();
    let daemon = std::thread::spawn(move || -> Result<(), String> {
        let (rt, warning) = iar::service::runtime(&cfg).map_err(|e| e.to_string())?;
        if let Some(w) = warning {
            eprintln!("warning: {w}");
        }
        rt.block_on(async move {
            let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
                .await
                .map_err(|e| e.to_string())?;
            let _ = addr_tx.send(listener.local_addr().map_err(|e| e.to_string())?);
            iar::service::run(cfg, listener, sd)
                .await
                .map_err(|e| format!("{e:#}"))
        })
    });
    let addr = addr_rx
        .recv_timeout(Duration::from_secs(10))
        .map_err(|_| other("the daemon did not bind"))?;
    Ok((addr, shutdown, daemon))
}

/// Until the daemon answers GetPosition (set up, aligned, sampling).
pub(crate) async fn wait_ready(
    url: &str,
    daemon: &std::thread::JoinHandle<Result<(), String>>,
) -> Result<(), Failure> {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        if let Ok(mut c) =
            pb::position_service_client::PositionServiceClient::connect(url.to_string()).await
        {
            if c.get_position(pb::GetPositionRequest {}).await.is_ok() {
                return Ok(());
            }
        }
        if daemon.is_finished() {
            return Err(other("the daemon stopped (see its log)"));
        }
        if Instant::now() > deadline {
            return Err(other("the daemon did not come up"));
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

pub(crate) fn percentiles(mut v: Vec<f64>) -> (f64, f64, f64, f64) {
    if v.is_empty() {
        return (0.0, 0.0, 0.0, 0.0);
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let at = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
    (at(0.5), at(0.99), at(0.999), *v.last().unwrap())
}

/// Deadline-sleep lateness of a bare loop at `period` — cyclictest's measurement —
/// on a thread set up like the sampler's.
pub(crate) fn cyclictest(period: Duration, seconds: f64, rt: &RtConfig) -> Vec<f64> {
    let rt = rt.clone();
    std::thread::spawn(move || {
        // SAFETY: plain libc calls on this thread.
        unsafe {
            libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0);
            if rt.priority > 0 {
                let p = libc::sched_param {
                    sched_priority: rt.priority,
                };
                libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &p);
            }
        }
        let n = (seconds / period.as_secs_f64()) as usize;
        let mut late = Vec::with_capacity(n);
        let start = Instant::now();
        for k in 1..=n {
            let deadline = start + period * k as u32;
            let now = Instant::now();
            if now < deadline {
                std::thread::sleep(deadline - now);
            }
            late.push(
                Instant::now()
                    .saturating_duration_since(deadline)
                    .as_secs_f64()
                    * 1e6,
            );
        }
        late
    })
    .join()
    .unwrap_or_default()
}

pub fn rt(
    seconds: f64,
    das: DasProfile,
    rate: f64,
    priority: i32,
    card_ppm: f64,
    follow_das_clock: bool,
) -> Result<(), Failure> {
    let rt = RtConfig {
        priority,
        follow_das_clock,
        ..RtConfig::default()
    };
    let mut lab = iar::lab::build(&LabConfig {
        das,
        das_clock_ppm: card_ppm,
        ..LabConfig::default()
    })
    .map_err(other)?;
    let mut d = lab.das.take().ok_or_else(|| other("no DAS"))?;
    let actual = d.configure(rate).map_err(|e| other(e.message))?;
    let read_window_us = d.read_window_s() * 1e6;
    let engine = Engine::new(EngineConfig {
        rate_hz: actual,
        ..EngineConfig::default()
    });
    // The daemon's own pipeline (sampling thread, bridge), with no subscriber.
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(other)?;
    let pipeline = runtime
        .block_on(async { Pipeline::start(d, engine, Clock::RealTime(rt.clone()), 1024) })
        .map_err(other)?;
    // The baseline runs beside the sampler, over the same seconds: the machine's
    // hiccups (a hypervisor's steal, another tenant) hit both, not one of them.
    let baseline = {
        let rt = rt.clone();
        let period = Duration::from_secs_f64(1.0 / actual);
        std::thread::spawn(move || cyclictest(period, seconds, &rt))
    };
    // The runtime runs the bridge task meanwhile.
    runtime.block_on(async { tokio::time::sleep(Duration::from_secs_f64(seconds + 2.0)).await });
    if let Some(e) = runtime.block_on(pipeline.stop()) {
        return Err(other(e.message));
    }
    let shared = pipeline.shared.clone();
    let n = shared.samples.load(Ordering::Relaxed);
    let base = baseline.join().unwrap_or_default();
    // A wake-up later than the AD1170 pair's read window (the conversion result is
    // overwritten ≈1 ms after DATA RDY) loses a sample whatever the software does.
    // The loop wakes `offset` after a result is ready, so a wake-up more than
    // window − offset late misses ⌊(L − (window − offset))/period⌋ + 1 samples.
    let period_us = 1e6 / actual;
    let locked = shared.card_clock_ppm().is_some();
    let offset_us = if read_window_us.is_finite() {
        1e6 * iar::sampler::Pacing::wake_offset_s(1.0 / actual, read_window_us / 1e6, locked)
    } else {
        0.0
    };
    let slack_us = if read_window_us.is_finite() {
        read_window_us - offset_us
    } else {
        f64::INFINITY
    };
    let past_window = base.iter().filter(|l| **l > slack_us).count();
    let unavoidable: u64 = base
        .iter()
        .filter(|l| **l > slack_us)
        .map(|l| ((l - slack_us) / period_us).floor() as u64 + 1)
        .sum();
    let (b50, b99, b999, bmax) = percentiles(base);
    let name = match das {
        DasProfile::Ad1170 => "emulated AD1170 pair",
        DasProfile::Modern => "modern profile",
    };
    println!(
        "sampling loop, {name} at {actual:.3} Hz, {n} samples (SCHED_FIFO: {}):",
        shared.realtime_priority.load(Ordering::Relaxed)
    );
    println!(
        "  period error p50 ≤ {:.0} µs, p99 ≤ {:.0} µs, p99.9 ≤ {:.0} µs, max {:.0} µs (log2 buckets); overruns {}, lost {}, late wake-ups {}",
        shared.percentile_us(0.5),
        shared.percentile_us(0.99),
        shared.percentile_us(0.999),
        shared.max_error_ns.load(Ordering::Relaxed) as f64 / 1e3,
        shared.overruns.load(Ordering::Relaxed),
        shared.lost_samples.load(Ordering::Relaxed),
        shared.late_wakeups.load(Ordering::Relaxed),
    );
    println!(
        "  DAS read took p50 ≤ {:.0} µs, p99 ≤ {:.0} µs, p99.9 ≤ {:.0} µs, max {:.0} µs (log2 buckets; a read that waits for its result is a second exposure to wake-up latency)",
        shared.read_percentile_us(0.5),
        shared.read_percentile_us(0.99),
        shared.read_percentile_us(0.999),
        shared.max_read_ns.load(Ordering::Relaxed) as f64 / 1e3,
    );
    match shared.card_clock_ppm() {
        Some(ppm) => println!(
            "  reads scheduled on the card's counter: its crystal measured {ppm:+.2} ppm against the host's (set: {card_ppm:+.1}); latches refused {}",
            shared.latches_refused.load(Ordering::Relaxed)
        ),
        None => println!(
            "  reads scheduled on the host's clock from the first sample (card's crystal set {card_ppm:+.1} ppm)"
        ),
    }
    println!(
        "  simulated table trajectory not yet published when read: {} times",
        lab.underruns.load(Ordering::Relaxed)
    );
    println!("cyclictest-style baseline, same period and priority, running beside it:");
    println!(
        "  wake-up lateness p50 {b50:.0} µs, p99 {b99:.0} µs, p99.9 {b999:.0} µs, max {bmax:.0} µs; later than the {slack_us:.0} µs the loop has past its wake-up: {past_window} (a reader woken that late loses {unavoidable} samples: the floor at this period)"
    );
    drop(lab);
    Ok(())
}
