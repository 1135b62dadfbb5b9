//! The web console (issue 22, item 1): iard serves a page (`web/`, embedded at build
//! time) and one WebSocket per page that carries everything both ways — the decimated
//! plot, status, table and experiment events pushed, and calls into the gRPC API's own
//! handlers. The protocol is `web/PROTOCOL.md`.
//!
//! **Invariants:**
//! - The same rules as gRPC: a page's call is a `tonic::Request` handed to the
//!   generated service trait of [`Api`] with the page's peer address (and its token as
//!   `authorization: Bearer`), so authorisation, validation, refusals and status codes
//!   are the API's, and a page that goes away ends its calls as a gRPC client does (a
//!   waiting move is stopped, an owned set cancelled). `[tls]` serves the API's
//!   certificate with its client-CA rule.
//! - A WebSocket whose `Origin` is not the page's own host is refused (403): another
//!   site open in the lab's browser must not drive the table through a console that
//!   trusts loopback.
//! - The daemon decimates (`display::Envelope`, bins of `[web] bin_ms` aligned on the
//!   sample sequence), one hub for all pages; a page is sent at most `frame_hz`
//!   messages a second, and can account for every sequence: a bin's samples plus its
//!   `gap` are exactly the sequences since the page's previous bin (DAS losses, the
//!   hub's and the page's own lag).
//! - Nothing is fetched from anywhere at run time; a port that cannot be bound is a
//!   `ConfigError` naming `web.listen` (iard exits 2).

mod assets;
mod calls;
mod http;
mod hub;
mod session;

use crate::daemon::Core;
use crate::daemon::config::ConfigError;
use crate::grpc::connections::Connections;
use crate::grpc::service::Api;
use std::net::SocketAddr;
use std::sync::Arc;

pub use hub::Hub;

/// The protocol's version, in `hello`.
pub const PROTOCOL_VERSION: u32 = 1;
/// Connections served at once; one beyond is closed at accept (a page holds one, its
/// downloads another briefly).
pub const MAX_CONNECTIONS: usize = 64;

/// What each request handler shares.
#[derive(Clone)]
pub(crate) struct Shared {
    pub core: Arc<Core>,
    pub api: Api,
    pub hub: Arc<Hub>,
}

/// The peer and local address of one connection, for the calls' `TcpConnectInfo`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Peer {
    pub remote: SocketAddr,
    pub local: SocketAddr,
}

/// Binds `[web] listen` (nothing when it is empty), starts the hub and serves until
/// the daemon shuts down; the bound URL goes in `core.web_url`.
pub async fn start(core: &Arc<Core>, conns: &Arc<Connections>) -> anyhow::Result<()> {
    let Some(addr) = core.cfg.web.listen else {
        return Ok(());
    };
    let listener = tokio::net::TcpListener::bind(addr).await.map_err(|e| {
        anyhow::Error::from(ConfigError {
            key: "web.listen".into(),
            message: format!("{addr}: {e}"),
        })
    })?;
    let bound = listener.local_addr()?;
    let tls = match &core.cfg.server.tls {
        Some(files) => {
            let mut c = files
                .server_config()
                .map_err(|e| anyhow::anyhow!("[tls] for the web console: {e}"))?;
            c.alpn_protocols = vec![b"http/1.1".to_vec()];
            Some(tokio_rustls::TlsAcceptor::from(Arc::new(c)))
        }
        None => None,
    };
    let url = format!(
        "{}://{bound}/",
        if tls.is_some() { "https" } else { "http" }
    );
    tracing::info!(%url, "web console listening");
    let _ = core.web_url.set(url);
    let hub = Hub::start(core, conns);
    let shared = Shared {
        core: core.clone(),
        api: Api(core.clone(), conns.clone()),
        hub,
    };
    tokio::spawn(accept(shared, listener, tls));
    Ok(())
}

/// Accepts until shutdown; each connection served on its own task (HTTP/1.1 with
/// upgrades, for the WebSocket).
async fn accept(
    shared: Shared,
    listener: tokio::net::TcpListener,
    tls: Option<tokio_rustls::TlsAcceptor>,
) {
    let shutdown = shared.core.shutdown.clone();
    let slots = Arc::new(tokio::sync::Semaphore::new(MAX_CONNECTIONS));
    loop {
        let (stream, remote) = tokio::select! {
            _ = shutdown.cancelled() => return,
            r = listener.accept() => match r {
                Ok(x) => x,
                Err(e) => {
                    // EMFILE and the like: say so, wait, go on.
                    tracing::warn!("web console accept: {e}");
                    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
                    continue;
                }
            },
        };
        let Ok(slot) = slots.clone().try_acquire_owned() else {
            tracing::warn!(%remote, "web console: {MAX_CONNECTIONS} connections open; closing a new one");
            continue;
        };
        let _ = stream.set_nodelay(true);
        let local = stream.local_addr().unwrap_or(remote);
        let peer = Peer { remote, local };
        let router = http::router(shared.clone(), peer);
        let tls = tls.clone();
        let shutdown = shutdown.clone();
        tokio::spawn(async move {
            let _slot = slot;
            match tls {
                None => serve(stream, router, shutdown).await,
                Some(acceptor) => {
                    let handshake = tokio::time::timeout(
                        crate::grpc::server::HANDSHAKE_TIMEOUT,
                        acceptor.accept(stream),
                    );
                    match handshake.await {
                        Ok(Ok(s)) => serve(s, router, shutdown).await,
                        Ok(Err(e)) => tracing::debug!(%remote, "web console TLS handshake: {e}"),
                        Err(_) => {}
                    }
                }
            }
        });
    }
}

/// One connection, HTTP/1.1 with upgrades (the WebSocket), until it ends or shutdown.
async fn serve<S>(stream: S, router: axum::Router, shutdown: tokio_util::sync::CancellationToken)
where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin + Send + 'static,
{
    let service = hyper_util::service::TowerToHyperService::new(router);
    let conn = hyper::server::conn::http1::Builder::new()
        .serve_connection(hyper_util::rt::TokioIo::new(stream), service)
        .with_upgrades();
    tokio::select! {
        _ = conn => {}
        _ = shutdown.cancelled() => {}
    }
}
