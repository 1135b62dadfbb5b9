//! The position service as a whole: the domain core (`daemon`) served over gRPC
//! (`grpc`), with systemd's notifications. Only this module knows both, so the core
//! never depends on the API layer over it.

use crate::daemon::config::Config;
use crate::daemon::{Core, CoreError, StartCancelled, start_until};
use std::sync::atomic::Ordering;
use std::time::Duration;
use tokio_util::sync::CancellationToken;

/// The daemon's tokio runtime: two workers, every thread of it pinned to
/// `rt.runtime_cpus` when set. The returned warning says why pinning was refused (a
/// CPU outside the process's allowed set); the runtime then runs unpinned.
pub fn runtime(cfg: &Config) -> std::io::Result<(tokio::runtime::Runtime, Option<String>)> {
    let mut cpus = cfg.rt.runtime_cpus.clone();
    let warning = match crate::sampler::check_runtime_cpus(&cpus) {
        Ok(()) => None,
        Err(e) => {
            let w = format!("rt.runtime_cpus = {cpus:?} refused ({e}): the runtime runs unpinned");
            cpus.clear();
            Some(w)
        }
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .on_thread_start(crate::sampler::runtime_pinning(cpus))
        .enable_all()
        .build()?;
    Ok((rt, warning))
}

/// The arm daemon (`[lab] kind = "arm"`): the arm lab calibrated at its station, its
/// real-time thread, the gRPC server; on shutdown the arm stopped (confirmed), then
/// the thread ended.
async fn run_arm(
    cfg: Config,
    listener: tokio::net::TcpListener,
    shutdown: CancellationToken,
) -> anyhow::Result<()> {
    let start = crate::daemon::arm::ArmCore::start(cfg);
    let core = tokio::select! {
        c = start => c?,
        _ = shutdown.cancelled() => {
            tracing::info!("shut down during start-up");
            return Ok(());
        }
    };
    tracing::info!(
        addr = %listener.local_addr()?,
        arm = %core.cfg.arm.model,
        payload_kg = core.cfg.arm.payload_kg,
        droop_mm = core.droop_m * 1e3,
        imu = %core.profile,
        "serving the arm lab"
    );
    let conns = crate::grpc::server::connections_for(&core.cfg);
    let server = tokio::spawn(crate::grpc::server::serve_arm(
        core.clone(),
        conns,
        listener,
    ));
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
    tokio::select! {
        _ = shutdown.cancelled() => {}
        _ = core.shutdown.cancelled() => {}
    }
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
    tracing::info!("shutting down: stopping the arm and its real-time thread");
    core.stop().await;
    match tokio::time::timeout(Duration::from_millis(700), server).await {
        Ok(Ok(r)) => r,
        Ok(Err(e)) => Err(e.into()),
        Err(_) => Ok(()),
    }
}

/// Runs the daemon on `listener` until `shutdown`: starts the core, serves, tells
/// systemd when ready, pings the watchdog only while the sampling loop advances,
/// and on shutdown stops the table, ends every stream and the sampling thread.
pub async fn run(
    cfg: Config,
    listener: tokio::net::TcpListener,
    shutdown: CancellationToken,
) -> anyhow::Result<()> {
    if cfg.lab.kind == crate::daemon::config::LabKind::Arm {
        return run_arm(cfg, listener, shutdown).await;
    }
    // SIGTERM is honoured at every stage: during the set-up (its homing stops the
    // table), during the alignment, and from then on.
    let core = match start_until(cfg, shutdown.clone()).await {
        Ok(core) => core,
        Err(e) if e.is::<StartCancelled>() => {
            tracing::info!("shut down during start-up");
            return Ok(());
        }
        Err(e) => return Err(e),
    };
    if core.cfg.engine.align_at_start {
        let aligned = tokio::select! {
            r = core.align() => Some(r),
            _ = shutdown.cancelled() => None,
            // The loop stopped (a DAS failure, a replay's end): no sample will come,
            // so nothing to wait for; the monitor reports why.
            _ = sampling_stopped(&core) => Some(Err(CoreError::FailedPrecondition(
                "the sampling loop stopped".into(),
            ))),
        };
        match aligned {
            Some(Ok(())) => {}
            // A table that is not at rest (hardware left moving), a loop that stopped:
            // serve unaligned, say so.
            Some(Err(CoreError::FailedPrecondition(m))) => {
                tracing::warn!("start-up alignment skipped: {m}")
            }
            Some(Err(e)) => {
                core.stop().await;
                return Err(anyhow::anyhow!("start-up alignment: {e}"));
            }
            None => {
                tracing::info!("shut down during the start-up alignment");
                core.stop().await;
                return Ok(());
            }
        }
    }
    {
        let (outer, inner) = (shutdown.clone(), core.shutdown.clone());
        tokio::spawn(async move {
            outer.cancelled().await;
            inner.cancel();
        });
    }
    tracing::info!(addr = %listener.local_addr()?, table = %core.table_path(), das = %core.das_info().profile, "serving");
    let conns = crate::grpc::server::connections(&core);
    let server = tokio::spawn(crate::grpc::server::serve_with(
        core.clone(),
        conns.clone(),
        listener,
    ));
    // The channels published outside gRPC, each sink on its own feed (`feed`), from
    // now on: nothing before the alignment.
    let sinks = match start_sinks(&core, &conns).await {
        Ok(sinks) => sinks,
        Err(e) => {
            // A sink that cannot start (a port in use) stops the daemon, as a gRPC
            // listen in use does: the table stopped first.
            core.stop().await;
            return Err(e);
        }
    };
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Ready]);
    // Faults scheduled in the configuration, timed from now.
    for f in core.cfg.lab.inject.clone() {
        let c = core.clone();
        tokio::spawn(async move {
            tokio::select! {
                _ = c.shutdown.cancelled() => {}
                _ = tokio::time::sleep(Duration::from_secs_f64(f.at_s)) => {
                    tracing::warn!(kind = ?f.kind, at_s = f.at_s, "injecting a scheduled fault");
                    if let Err(e) = c.inject(f.kind, f.duration_s, &f.bytes) {
                        tracing::error!("the scheduled fault was not injected: {e}");
                    }
                }
            }
        });
    }
    if let Some(timeout) = sd_notify::watchdog_enabled() {
        let c = core.clone();
        tokio::spawn(async move {
            let period = timeout / 2;
            let mut last = 0;
            loop {
                tokio::select! {
                    _ = c.shutdown.cancelled() => break,
                    _ = tokio::time::sleep(period) => {}
                }
                let n = c.pipeline.shared.samples.load(Ordering::Relaxed);
                if n > last && c.pipeline.shared.running.load(Ordering::Relaxed) {
                    let _ = sd_notify::notify(&[sd_notify::NotifyState::Watchdog]);
                }
                last = n;
            }
        });
    }
    core.shutdown.cancelled().await;
    let _ = sd_notify::notify(&[sd_notify::NotifyState::Stopping]);
    tracing::info!("shutting down: stopping the table and the sampling thread");
    core.stop().await;
    // The sinks' last writes (the flight recorder's file summary), bounded.
    for s in sinks {
        let _ = tokio::time::timeout(Duration::from_secs(3), s).await;
    }
    match tokio::time::timeout(Duration::from_millis(700), server).await {
        Ok(Ok(r)) => r,
        Ok(Err(e)) => Err(e.into()),
        Err(_) => Ok(()),
    }
}

/// The sinks the configuration turns on (Zenoh, the MCAP flight recorder, Foxglove),
/// each fed by its own `feed::Feed`; the handles end once each sink has finished
/// after the shutdown.
async fn start_sinks(
    core: &std::sync::Arc<Core>,
    conns: &std::sync::Arc<crate::grpc::connections::Connections>,
) -> anyhow::Result<Vec<tokio::task::JoinHandle<()>>> {
    let mut sinks = Vec::new();
    crate::foxglove_view::start(core, conns).await?;
    crate::web_console::start(core, conns).await?;
    if core.cfg.zenoh.enabled {
        crate::zenoh_bus::start(core, conns, &core.cfg.zenoh)?;
    }
    sinks.extend(crate::mcap_log::recorder::start(core, conns)?);
    Ok(sinks)
}

/// Returns once the sampling loop has stopped on an error (a DAS failure, a replay's
/// end), polled as the monitor polls it.
async fn sampling_stopped(core: &Core) {
    loop {
        if !core.pipeline.shared.running.load(Ordering::Relaxed)
            && core.pipeline.shared.failed.load(Ordering::Relaxed) != 0
        {
            return;
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}
