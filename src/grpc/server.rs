//! The server: the services, health and reflection on one listener, with bounded
//! connections, keepalive, socket options and TLS.

use crate::daemon::Core;
use crate::grpc::pb;
use crate::grpc::service::Api;
use std::sync::Arc;
use tonic::transport::{Certificate, Identity, ServerTlsConfig};

/// A client that connects and does not finish its handshake is dropped after this.
pub const HANDSHAKE_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(10);

/// rustls through tonic from the checked `[tls]` files; with `client_ca`, a client
/// certificate it signed is required.
fn tls_config(files: &crate::daemon::tls::TlsFiles) -> ServerTlsConfig {
    let (cert, key, client_ca) = files.pem();
    let c = ServerTlsConfig::new()
        .identity(Identity::from_pem(cert, key))
        .timeout(HANDSHAKE_TIMEOUT);
    match client_ca {
        Some(ca) => c.client_ca_root(Certificate::from_pem(ca)),
        None => c,
    }
}

/// The request headers' total the server accepts (HTTP/2's 16 KiB default refused a
/// 16 KB `iar-lease` before any handler saw it: the client read UNKNOWN).
pub const MAX_HEADER_LIST_BYTES: u32 = 64 * 1024;

/// The send buffer each accepted socket gets (Linux doubles it for its bookkeeping:
/// `SO_SNDBUF` reads back 131 072). Left alone, Linux grows a socket's send buffer up
/// to `net.ipv4.tcp_wmem`'s maximum (4 MiB by default): ten frozen clients held
/// 24 MB of the server's memory in their send queues. Samples are small: 128 KiB is
/// ≈ 0.2 s of the modern profile's 5 kHz stream, far beyond a LAN's
/// bandwidth-delay product, so a subscriber that keeps up is not slowed.
pub const SEND_BUFFER_BYTES: usize = 64 * 1024;

/// Each accepted socket's options: TCP_NODELAY (the builder's option only applies to
/// listeners tonic binds itself, and Nagle's algorithm held samples ≈ 2 ms) and
/// `SEND_BUFFER_BYTES`.
fn socket_setup(s: &tokio::net::TcpStream) {
    if let Err(e) = s.set_nodelay(true) {
        tracing::warn!("TCP_NODELAY on an accepted socket: {e}");
    }
    if let Err(e) = socket2::SockRef::from(s).set_send_buffer_size(SEND_BUFFER_BYTES) {
        tracing::warn!("SO_SNDBUF on an accepted socket: {e}");
    }
}

/// The server as both daemons (table and arm) configure it: TLS from `[tls]`, and a
/// client that reads nothing at all (a frozen process) answers no PING: after stall_s
/// without a frame from it, a PING, and stall_s (at least 1 s) later without its
/// answer the connection is closed and its streams freed. Samples are small and
/// latency matters: no Nagle coalescing.
fn builder(cfg: &crate::daemon::config::Config) -> anyhow::Result<tonic::transport::Server> {
    let mut b = tonic::transport::Server::builder();
    if let Some(tls) = &cfg.server.tls {
        b = b.tls_config(tls_config(tls))?;
    }
    let stall = std::time::Duration::from_secs_f64(cfg.stream.stall_s);
    Ok(b.http2_keepalive_interval(Some(stall))
        .http2_keepalive_timeout(Some(stall.max(std::time::Duration::from_secs(1))))
        .tcp_nodelay(true)
        .http2_max_header_list_size(MAX_HEADER_LIST_BYTES))
}

/// Sets grpc.health.v1 from `health()` now and then every 50 ms until `shutdown`:
/// `position` (and "") SERVING while `health().position` is, `motion` while
/// `health().motion` is. One mechanism for both daemons (the table's `Core` and the
/// arm's `ArmCore`), so GetStatus's reasons and health's answer are the same.
async fn follow_health(
    reporter: tonic_health::server::HealthReporter,
    shutdown: tokio_util::sync::CancellationToken,
    position: &'static [&'static str],
    motion: &'static [&'static str],
    health: impl Fn() -> crate::daemon::Health + Send + 'static,
) {
    let status = |ok: bool| {
        if ok {
            tonic_health::ServingStatus::Serving
        } else {
            tonic_health::ServingStatus::NotServing
        }
    };
    let set = move |r: tonic_health::server::HealthReporter,
                    names: &'static [&'static str],
                    ok: bool| async move {
        for name in names {
            r.set_service_status(*name, status(ok)).await;
        }
    };
    let h = health();
    let mut last = (h.position.is_ok(), h.motion.is_ok());
    set(reporter.clone(), position, last.0).await;
    set(reporter.clone(), motion, last.1).await;
    tokio::spawn(async move {
        loop {
            tokio::select! {
                _ = shutdown.cancelled() => break,
                _ = tokio::time::sleep(std::time::Duration::from_millis(50)) => {}
            }
            let h = health();
            let now = (h.position.is_ok(), h.motion.is_ok());
            if now.0 != last.0 {
                set(reporter.clone(), position, now.0).await;
            }
            if now.1 != last.1 {
                set(reporter.clone(), motion, now.1).await;
            }
            last = now;
        }
    });
}

/// Serves the API, health and reflection on `listener` until `shutdown`.
pub async fn serve(core: Arc<Core>, listener: tokio::net::TcpListener) -> anyhow::Result<()> {
    let conns = connections(&core);
    serve_with(core, conns, listener).await
}

/// The server's connection table (`connections`): counted, a handshake deadline, a cap
/// that fits the descriptor limit (raised to its hard limit first). GetStatus and the
/// published status (`feed`) read the same one.
pub fn connections(core: &Core) -> Arc<crate::grpc::connections::Connections> {
    connections_for(&core.cfg)
}

/// [`connections`] from the configuration alone.
pub fn connections_for(
    cfg: &crate::daemon::config::Config,
) -> Arc<crate::grpc::connections::Connections> {
    let (conns, warning) = crate::grpc::connections::Connections::new(
        cfg.connections.max,
        cfg.connections.handshake_s,
        crate::grpc::connections::raise_nofile(),
    );
    if let Some(w) = warning {
        tracing::warn!("{w}");
    }
    conns
}

/// [`serve`] over a connection table made beforehand.
pub async fn serve_with(
    core: Arc<Core>,
    conns: Arc<crate::grpc::connections::Connections>,
    listener: tokio::net::TcpListener,
) -> anyhow::Result<()> {
    let (health, health_svc) = tonic_health::server::health_reporter();
    // The position path's services (and the server as a whole, ""), and the services
    // whose RPCs move the table, which also need no fault latched.
    const POSITION: [&str; 3] = ["iar.v1.PositionService", "iar.v1.SystemService", ""];
    const MOTION: [&str; 3] = [
        "iar.v1.TableService",
        "iar.v1.CalibrationService",
        "iar.v1.ExperimentService",
    ];
    // Serving is only called once the core is up, aligned and sampling; from then on
    // health follows `Core::health` (GetStatus gives the same answer's reasons): the
    // sampling loop stopped (a rate change, an ADC calibration, a DAS failure, a
    // replay's end) or the table silent turns everything NOT_SERVING; a latched fault
    // turns the motion services NOT_SERVING.
    {
        let core = core.clone();
        follow_health(
            health,
            core.shutdown.clone(),
            &POSITION,
            &MOTION,
            move || core.health(),
        )
        .await;
    }
    let reflection_v1 = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    let reflection_v1alpha = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1alpha()?;
    let api = Api(core.clone(), conns.clone());
    let shutdown = core.shutdown.clone();
    builder(&core.cfg)?
        // Each request's gRPC framing checked as it arrives (INVALID_ARGUMENT).
        .layer(tower::util::MapRequestLayer::new(
            crate::grpc::codec::checked_request,
        ))
        .add_service(health_svc)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(pb::position_service_server::PositionServiceServer::new(
            api.clone(),
        ))
        .add_service(pb::calibration_service_server::CalibrationServiceServer::new(api.clone()))
        .add_service(pb::table_service_server::TableServiceServer::new(
            api.clone(),
        ))
        .add_service(pb::experiment_service_server::ExperimentServiceServer::new(
            api.clone(),
        ))
        .add_service(pb::system_service_server::SystemServiceServer::new(
            api.clone(),
        ))
        // The arm's services answer UNAVAILABLE naming lab.kind here.
        .add_service(pb::pose_service_server::PoseServiceServer::new(api.clone()))
        .add_service(pb::arm_service_server::ArmServiceServer::new(api.clone()))
        .add_optional_service(
            (core.cfg.lab.fault_injection && core.simulated())
                .then(|| pb::lab_service_server::LabServiceServer::new(api)),
        )
        .serve_with_incoming_shutdown(
            conns.incoming(listener, socket_setup),
            shutdown.cancelled_owned(),
        )
        .await?;
    Ok(())
}

/// The arm daemon's server (`[lab] kind = "arm"`): PoseService, ArmService and
/// SystemService over the arm lab, PositionService answering UNAVAILABLE naming
/// lab.kind, health and reflection; the same connection table, TLS, keep-alive and
/// request checks as [`serve_with`]. Health: PoseService, SystemService and "" follow
/// the pose's freshness; ArmService also needs no fault latched.
pub async fn serve_arm(
    core: Arc<crate::daemon::arm::ArmCore>,
    conns: Arc<crate::grpc::connections::Connections>,
    listener: tokio::net::TcpListener,
) -> anyhow::Result<()> {
    let (health, health_svc) = tonic_health::server::health_reporter();
    const POSE: [&str; 3] = ["iar.v1.PoseService", "iar.v1.SystemService", ""];
    const MOTION: [&str; 1] = ["iar.v1.ArmService"];
    {
        let core = core.clone();
        follow_health(health, core.shutdown.clone(), &POSE, &MOTION, move || {
            core.health()
        })
        .await;
    }
    let reflection_v1 = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    let reflection_v1alpha = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1alpha()?;
    let api = crate::grpc::service::ArmApi(core.clone(), conns.clone());
    let shutdown = core.shutdown.clone();
    builder(&core.cfg)?
        .layer(tower::util::MapRequestLayer::new(
            crate::grpc::codec::checked_request,
        ))
        .add_service(health_svc)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(pb::pose_service_server::PoseServiceServer::new(api.clone()))
        .add_service(pb::arm_service_server::ArmServiceServer::new(api.clone()))
        .add_service(pb::system_service_server::SystemServiceServer::new(
            api.clone(),
        ))
        .add_service(pb::position_service_server::PositionServiceServer::new(api))
        .serve_with_incoming_shutdown(
            conns.incoming(listener, socket_setup),
            shutdown.cancelled_owned(),
        )
        .await?;
    Ok(())
}
