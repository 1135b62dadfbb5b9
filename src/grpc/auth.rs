//! Who may call what: operators (motion, calibration, faults) against readers, and
//! the motion lease a request names.

use crate::daemon::Core;
use tonic::{Request, Status};

/// Who is an operator (motion, calibration, faults), in this order:
/// - a client whose certificate the TLS handshake verified against `[tls] client_ca`,
///   unless `auth.certificate_operators = false`;
/// - with tokens configured, a request carrying one (`authorization: Bearer …`), from
///   anywhere, loopback included;
/// - with none, a loopback peer (127.0.0.0/8, ::1, `::ffff:127.0.0.1`) — unless
///   `auth.local_operators = false`, when a token or a certificate is needed even
///   there.
///
/// Everyone else reads (position, status, health) only.
pub(crate) fn authorize<T>(core: &Core, req: &Request<T>) -> Result<(), Status> {
    authorize_by(&core.cfg, req)
}

/// [`authorize`] by the configuration alone (the arm daemon's services).
pub(crate) fn authorize_by<T>(
    cfg: &crate::daemon::config::Config,
    req: &Request<T>,
) -> Result<(), Status> {
    if cfg.auth.certificate_operators && req.peer_certs().is_some_and(|c| !c.is_empty()) {
        return Ok(());
    }
    if cfg.server.tokens.is_empty() {
        if !cfg.auth.local_operators {
            return Err(Status::permission_denied(
                "auth.local_operators = false: operator RPCs need an operator token (tokens) or a client certificate ([tls] client_ca), even from loopback",
            ));
        }
        return match req.remote_addr() {
            Some(a) if a.ip().to_canonical().is_loopback() => Ok(()),
            Some(a) => Err(Status::permission_denied(format!(
                "{a}: operator RPCs are served to loopback peers only"
            ))),
            None => Err(Status::permission_denied(
                "operator RPCs need a known loopback peer",
            )),
        };
    }
    let given = req
        .metadata()
        .get("authorization")
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "));
    match given {
        Some(t) if cfg.server.tokens.iter().any(|k| k == t) => Ok(()),
        Some(_) => Err(Status::unauthenticated("operator token not recognised")),
        None => Err(Status::unauthenticated(
            "operator RPC: send 'authorization: Bearer <token>'",
        )),
    }
}

/// The longest `iar-lease` a request may name: the daemon's ids (`L<n>-<16 hex>`)
/// are under 40 characters.
pub const LEASE_ID_MAX_CHARS: usize = 64;

/// The motion lease a request names (`iar-lease` metadata): none, or an id of at
/// most `LEASE_ID_MAX_CHARS` visible ASCII characters (INVALID_ARGUMENT otherwise).
pub(crate) fn lease_of<T>(req: &Request<T>) -> Result<Option<String>, Status> {
    let Some(v) = req.metadata().get("iar-lease") else {
        return Ok(None);
    };
    match v.to_str() {
        Ok(s) if s.len() <= LEASE_ID_MAX_CHARS => Ok(Some(s.to_string())),
        _ => Err(Status::invalid_argument(format!(
            "iar-lease: {} bytes; a lease id (LeaseResponse.lease_id) is at most {LEASE_ID_MAX_CHARS} visible ASCII characters",
            v.as_bytes().len()
        ))),
    }
}
