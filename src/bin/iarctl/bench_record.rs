//! `iarctl bench record`: the flight recorder's cost on the sampler and its bytes per
//! hour. An in-process daemon (modern profile, 5 kHz by default) is run for the same
//! seconds three times — recorder off, on, off again (the two offs give the
//! run-to-run noise) — and each run's GetStatus is read at its end: period error
//! p50/p99/max, lost samples and overruns; the process's CPU time per second of each
//! run (the difference on − off is the recorder's, within that noise); with the
//! recorder on, its files' bytes over their log-time span. Figures printed, nothing
//! asserted.

use super::Failure;
use super::bench_rt::{in_process_daemon, other, wait_ready};
use iar::grpc::pb;
use std::time::{Duration, Instant};

/// The process's user + system CPU seconds so far.
fn cpu_s() -> f64 {
    // SAFETY: getrusage fills the struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    let t = |v: libc::timeval| v.tv_sec as f64 + v.tv_usec as f64 * 1e-6;
    t(u.ru_utime) + t(u.ru_stime)
}

struct Run {
    status: pb::SystemStatus,
    cpu_per_s: f64,
    /// With the recorder on: bytes written, over seconds of log time.
    recorded: Option<(u64, f64, u64)>,
}

fn one_run(
    rate: f64,
    seconds: f64,
    priority: i32,
    record: Option<(&str, u64)>,
) -> Result<Run, Failure> {
    let state = std::env::temp_dir().join(format!(
        "iar-bench-record-{}-{}",
        std::process::id(),
        record.is_some()
    ));
    let _ = std::fs::remove_dir_all(&state);
    let rec = match record {
        Some((compression, chunk_bytes)) => format!(
            "[record]\nenabled = true\ncompression = \"{compression}\"\nchunk_bytes = {chunk_bytes}\n"
        ),
        None => String::new(),
    };
    let text = format!(
        "listen = \"127.0.0.1:0\"\nstate_dir = {state:?}\n[das]\nprofile = \"modern\"\nrate_hz = {rate}\n[rt]\npriority = {priority}\n{rec}"
    );
    let (addr, shutdown, daemon) = in_process_daemon(&text)?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .map_err(other)?;
    let daemon_ref = &daemon;
    let r = rt.block_on(async move {
        let url = format!("http://{addr}");
        wait_ready(&url, daemon_ref).await?;
        let (c0, t0) = (cpu_s(), Instant::now());
        tokio::time::sleep(Duration::from_secs_f64(seconds)).await;
        let status = pb::system_service_client::SystemServiceClient::connect(url)
            .await
            .map_err(other)?
            .get_status(pb::GetStatusRequest {})
            .await
            .map_err(other)?
            .into_inner();
        let cpu_per_s = (cpu_s() - c0) / t0.elapsed().as_secs_f64();
        Ok::<_, Failure>((status, cpu_per_s))
    });
    shutdown.cancel();
    let _ = daemon.join();
    let (status, cpu_per_s) = r?;
    let recorded = if record.is_some() {
        let dir = state.join("recordings");
        let (mut bytes, mut span_s, mut samples) = (0u64, 0.0, 0u64);
        for e in std::fs::read_dir(&dir).map_err(other)?.flatten() {
            let i = iar::mcap_log::read::info(&e.path()).map_err(other)?;
            bytes += i.bytes;
            if let (Some(a), Some(b)) = (i.start_ns, i.end_ns) {
                span_s += (b - a) as f64 * 1e-9;
            }
            samples += i.channels.get("/iar/das").map_or(0, |c| c.samples);
        }
        Some((bytes, span_s, samples))
    } else {
        None
    };
    let _ = std::fs::remove_dir_all(&state);
    Ok(Run {
        status,
        cpu_per_s,
        recorded,
    })
}

pub fn record(
    seconds: f64,
    rate: f64,
    priority: i32,
    compression: &str,
    chunk_bytes: u64,
) -> Result<(), Failure> {
    println!(
        "flight recorder cost, in-process daemon, modern profile at {rate} Hz, {seconds} s a run, SCHED_FIFO priority {priority} (figures are the daemon's GetStatus since its start):"
    );
    let mut on_cpu = 0.0;
    let mut off_cpu = Vec::new();
    for (name, rec) in [
        ("off", None),
        ("on", Some((compression, chunk_bytes))),
        ("off again", None),
    ] {
        let r = one_run(rate, seconds, priority, rec)?;
        let s = &r.status;
        println!(
            "  recorder {name:<9}: period error p50 ≤ {:.0} µs, p99 ≤ {:.0} µs, max {:.0} µs; samples {}, lost {}, overruns {}; process CPU {:.3} s/s",
            s.period_error_p50_us,
            s.period_error_p99_us,
            s.period_error_max_us,
            s.samples,
            s.lost_samples,
            s.overruns,
            r.cpu_per_s
        );
        match r.recorded {
            Some((bytes, span_s, samples)) => {
                on_cpu = r.cpu_per_s;
                let per_h = bytes as f64 / span_s.max(1e-9) * 3600.0;
                println!(
                    "    {compression}, chunk {chunk_bytes} B: {bytes} bytes over {span_s:.2} s of log time = {:.1} MB/h ({:.1} bytes a raw sample, all five channels; {samples} samples recorded)",
                    per_h / 1e6,
                    bytes as f64 / samples.max(1) as f64
                );
            }
            None => off_cpu.push(r.cpu_per_s),
        }
    }
    let off = off_cpu.iter().sum::<f64>() / off_cpu.len().max(1) as f64;
    let spread = off_cpu.iter().fold(0.0f64, |m, c| m.max((c - off).abs()));
    println!(
        "  recorder CPU ≈ {:.3} s/s (on − mean off; the two offs differ by ±{spread:.3} s/s)",
        on_cpu - off
    );
    Ok(())
}
