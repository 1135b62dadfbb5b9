//! The console's HTTP side: the assets, the enum names, a stored set's downloads and
//! a run's trace, and the WebSocket's upgrade (with its Origin check).

use super::{Peer, Shared, assets, session};
use crate::daemon::CoreError;
use crate::experiment::report::{self, Format};
use axum::extract::ws::WebSocketUpgrade;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;

/// The router of one connection (its peer address is the calls').
pub(crate) fn router(shared: Shared, peer: Peer) -> axum::Router {
    let mut r = axum::Router::new();
    for (path, content_type, bytes) in assets::ASSETS {
        r = r.route(
            path,
            get(move || async move {
                (
                    [
                        (header::CONTENT_TYPE, *content_type),
                        (header::CACHE_CONTROL, "no-cache"),
                    ],
                    *bytes,
                )
            }),
        );
    }
    r.route(
        "/api/enums",
        get(|| async {
            (
                [(header::CONTENT_TYPE, "application/json")],
                assets::ENUMS_JSON,
            )
        }),
    )
    .route("/api/experiments/{id}/export", get(export))
    .route("/api/experiments/{id}/trace", get(trace))
    .route("/ws", get(websocket))
    .with_state((shared, peer))
}

type St = State<(Shared, Peer)>;

fn text(code: StatusCode, m: impl Into<String>) -> Response {
    (
        code,
        [(header::CONTENT_TYPE, "text/plain; charset=utf-8")],
        m.into() + "\n",
    )
        .into_response()
}

fn core_error(e: CoreError) -> Response {
    let code = match &e {
        CoreError::NotFound(_) => StatusCode::NOT_FOUND,
        CoreError::InvalidArgument { .. } => StatusCode::BAD_REQUEST,
        _ => StatusCode::SERVICE_UNAVAILABLE,
    };
    text(code, e.to_string())
}

fn set_id(id: &str) -> Result<i64, Response> {
    id.parse::<i64>().map_err(|_| {
        text(
            StatusCode::BAD_REQUEST,
            format!(
                "experiment id {:?}: not an integer",
                crate::daemon::clip(id)
            ),
        )
    })
}

#[derive(serde::Deserialize)]
struct ExportQuery {
    format: Option<String>,
}

/// `GET /api/experiments/{id}/export?format=csv|log|json|mcap`: what `iarctl experiment
/// export` writes, as an attachment.
async fn export(
    State((shared, _)): St,
    Path(id): Path<String>,
    Query(q): Query<ExportQuery>,
) -> Response {
    let id = match set_id(&id) {
        Ok(id) => id,
        Err(r) => return r,
    };
    let format = q.format.unwrap_or_else(|| "csv".into());
    let core = shared.core.clone();
    // The store is SQLite: off the runtime's workers.
    let r = tokio::task::spawn_blocking(
        move || -> Result<(Vec<u8>, &'static str, &'static str), Response> {
            let (set, runs) = core.get_experiment(id).map_err(core_error)?;
            if format == "mcap" {
                let mut traces = Vec::new();
                for r in &runs {
                    match core.experiment_trace(id, r.run) {
                        Ok(points) if !points.is_empty() => traces.push((r.run, points)),
                        Ok(_) | Err(CoreError::NotFound(_)) => {}
                        Err(e) => return Err(core_error(e)),
                    }
                }
                let buf = crate::mcap_log::experiment::write_set(
                    std::io::Cursor::new(Vec::new()),
                    &set,
                    &runs,
                    &traces,
                )
                .map_err(|e| text(StatusCode::INTERNAL_SERVER_ERROR, format!("MCAP: {e}")))?;
                return Ok((buf.into_inner(), "application/octet-stream", "mcap"));
            }
            let f = match Format::parse(&format) {
                Ok(Format::Table) | Err(_) => {
                    return Err(text(
                        StatusCode::BAD_REQUEST,
                        format!(
                            "format {:?}: use csv, log, json or mcap",
                            crate::daemon::clip(&format)
                        ),
                    ));
                }
                Ok(f) => f,
            };
            let body = report::render_set(&set, &runs, f)
                .map_err(|e| text(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?;
            Ok(match f {
                Format::Json => (body.into_bytes(), "application/json", "json"),
                Format::Log => (body.into_bytes(), "text/plain; charset=utf-8", "log"),
                _ => (body.into_bytes(), "text/csv; charset=utf-8", "csv"),
            })
        },
    )
    .await;
    match r {
        Ok(Ok((body, content_type, ext))) => (
            [
                (header::CONTENT_TYPE, HeaderValue::from_static(content_type)),
                (
                    header::CONTENT_DISPOSITION,
                    HeaderValue::from_str(&format!("attachment; filename=\"iar-set-{id}.{ext}\""))
                        .expect("ASCII"),
                ),
            ],
            body,
        )
            .into_response(),
        Ok(Err(r)) => r,
        Err(e) => text(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
    }
}

#[derive(serde::Deserialize)]
struct TraceQuery {
    run: Option<u32>,
}

/// The most points a trace is sent with (every k-th kept).
pub const TRACE_POINTS_MAX: usize = 2000;

/// `GET /api/experiments/{id}/trace?run=N`: a run's stored trace (the set must have
/// been run with `trace`), `{"run", "t_s": […], "position_in": […], "encoder_in": […]}`
/// with at most `TRACE_POINTS_MAX` points, NaN as null.
async fn trace(
    State((shared, _)): St,
    Path(id): Path<String>,
    Query(q): Query<TraceQuery>,
) -> Response {
    let id = match set_id(&id) {
        Ok(id) => id,
        Err(r) => return r,
    };
    let Some(run) = q.run else {
        return text(
            StatusCode::BAD_REQUEST,
            "run: the run number is needed (?run=N)",
        );
    };
    let core = shared.core.clone();
    let r = tokio::task::spawn_blocking(move || core.experiment_trace(id, run)).await;
    let points = match r {
        Ok(Ok(p)) => p,
        Ok(Err(e)) => return core_error(e),
        Err(e) => return text(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()),
    };
    let every = points.len().div_ceil(TRACE_POINTS_MAX).max(1);
    let f = |x: f64| {
        if x.is_finite() {
            serde_json::json!(x)
        } else {
            serde_json::Value::Null
        }
    };
    let kept: Vec<_> = points.iter().step_by(every).collect();
    let body = serde_json::json!({
        "set_id": id,
        "run": run,
        "t_s": kept.iter().map(|p| f(p.t_s)).collect::<Vec<_>>(),
        "position_in": kept.iter().map(|p| f(p.position_in)).collect::<Vec<_>>(),
        "encoder_in": kept.iter().map(|p| f(p.encoder_in)).collect::<Vec<_>>(),
    });
    (
        [(header::CONTENT_TYPE, "application/json")],
        body.to_string(),
    )
        .into_response()
}

/// Whether `origin` (an `Origin` header) names the same host:port as `host`.
pub fn same_origin(origin: &str, host: &str) -> bool {
    let authority = origin
        .strip_prefix("http://")
        .or_else(|| origin.strip_prefix("https://"))
        .unwrap_or("");
    !authority.is_empty() && authority.eq_ignore_ascii_case(host)
}

async fn websocket(
    State((shared, peer)): St,
    headers: HeaderMap,
    ws: WebSocketUpgrade,
) -> Response {
    if let Some(origin) = headers.get(header::ORIGIN) {
        let host = headers
            .get(header::HOST)
            .and_then(|h| h.to_str().ok())
            .unwrap_or("");
        let origin = origin.to_str().unwrap_or("");
        if !same_origin(origin, host) {
            return text(
                StatusCode::FORBIDDEN,
                format!(
                    "Origin {:?} is not this console ({host:?}): a page from another site may not open its WebSocket",
                    crate::daemon::clip(origin)
                ),
            );
        }
    }
    ws.max_message_size(session::MAX_PAGE_MESSAGE_BYTES)
        .on_upgrade(move |socket| session::run(socket, shared, peer))
}

#[cfg(test)]
mod tests {
    use super::same_origin;

    #[test]
    fn only_the_consoles_own_origin_opens_the_socket() {
        assert!(same_origin("http://127.0.0.1:8080", "127.0.0.1:8080"));
        assert!(same_origin("https://lab.example:8443", "LAB.example:8443"));
        assert!(!same_origin("http://evil.example", "127.0.0.1:8080"));
        assert!(!same_origin("http://127.0.0.1:8081", "127.0.0.1:8080"));
        assert!(!same_origin("null", "127.0.0.1:8080"));
        assert!(!same_origin(
            "http://127.0.0.1:8080.evil.example",
            "127.0.0.1:8080"
        ));
    }
}
