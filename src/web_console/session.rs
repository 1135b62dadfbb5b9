//! One page's WebSocket: `hello`, the history, then the plot bins, status and table
//! at most `frame_hz` times a second, experiment events as they come, and the page's
//! calls with their events and replies. The calls die with the socket.

use super::{PROTOCOL_VERSION, Peer, Shared, calls};
use crate::display::Bin;
use axum::extract::ws::{Message, WebSocket};
use futures_util::{SinkExt as _, StreamExt as _};
use serde_json::{Value, json};
use std::collections::HashMap;
use std::time::Duration;
use tokio::sync::{broadcast, mpsc};

/// The fields of a bin in a `plot` message, in order.
pub const BIN_FIELDS: [&str; 12] = [
    "t_s",
    "n",
    "pos_min_in",
    "pos_max_in",
    "pos_in",
    "enc_in",
    "err_min_in",
    "err_max_in",
    "err_in",
    "sigma_in",
    "state",
    "gap",
];
/// At most this many bins a `plot` message (the history is cut into several).
const BINS_PER_MESSAGE: usize = 2000;
/// A page message larger than this is refused (a call's request is small).
pub const MAX_PAGE_MESSAGE_BYTES: usize = 64 * 1024;
/// Calls a page may have running at once.
pub const MAX_CALLS: usize = 32;

fn finite(x: f64) -> Value {
    if x.is_finite() { json!(x) } else { Value::Null }
}

fn opt(x: Option<f64>) -> Value {
    x.map_or(Value::Null, finite)
}

/// One bin as the protocol's array, with the sequences it lacks since `previous`.
pub fn bin_json(b: &Bin, previous: Option<u64>) -> Value {
    json!([
        finite(b.t_s),
        b.n,
        finite(b.position_min_in),
        finite(b.position_max_in),
        finite(b.position_in),
        opt(b.encoder_in),
        opt(b.error_min_in),
        opt(b.error_max_in),
        opt(b.error_in),
        finite(b.sigma_in),
        b.state,
        b.missing_since(previous),
    ])
}

/// What call tasks send back to the socket.
enum Out {
    Text(String),
    Done(u64),
}

pub async fn run(ws: WebSocket, shared: Shared, peer: Peer) {
    let (mut tx, mut rx) = ws.split();
    let mut sub = shared.hub.subscribe();
    let mut token: Option<String> = None;
    let (operator, reason) = calls::operator(&shared.api, peer, None);
    let cfg = &shared.core.cfg.web;
    let hello = json!({
        "type": "hello",
        "protocol": PROTOCOL_VERSION,
        "version": env!("CARGO_PKG_VERSION"),
        "rate_hz": *shared.hub.rate_hz.lock().unwrap_or_else(|e| e.into_inner()),
        "simulated": shared.core.simulated(),
        "bin_s": cfg.bin_s,
        "history_s": cfg.history_s,
        "frame_hz": cfg.frame_hz,
        "bin_fields": BIN_FIELDS,
        "operator": operator,
        "operator_reason": reason,
        "standard_move": crate::table::driver::STANDARD_MOVE,
        "schemes": [1, 2, 3, 4, 5, 6],
        "rpcs": calls::RPCS.iter().map(|(r, _)| *r).collect::<Vec<_>>(),
    });
    let send = |v: Value| Message::Text(v.to_string().into());
    if tx.send(send(hello)).await.is_err() {
        return;
    }
    let mut previous: Option<u64> = None;
    for chunk in sub.history.chunks(BINS_PER_MESSAGE) {
        let bins: Vec<Value> = chunk
            .iter()
            .map(|b| {
                let v = bin_json(b, previous);
                previous = Some(b.last_sequence);
                v
            })
            .collect();
        if tx
            .send(send(json!({"type": "plot", "bins": bins})))
            .await
            .is_err()
        {
            return;
        }
    }
    let mut pending: Vec<Bin> = Vec::new();
    let mut frame = tokio::time::interval(Duration::from_secs_f64(1.0 / cfg.frame_hz));
    frame.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    sub.status.mark_changed();
    sub.table.mark_changed();
    let (out_tx, mut out_rx) = mpsc::unbounded_channel::<Out>();
    let mut running: HashMap<u64, tokio::task::AbortHandle> = HashMap::new();
    let shutdown = shared.core.shutdown.clone();
    loop {
        let msg = tokio::select! {
            _ = shutdown.cancelled() => {
                let _ = tx.send(Message::Close(None)).await;
                break;
            }
            _ = frame.tick() => {
                if !pending.is_empty() {
                    let bins: Vec<Value> = pending
                        .drain(..)
                        .map(|b| {
                            let v = bin_json(&b, previous);
                            previous = Some(b.last_sequence);
                            v
                        })
                        .collect();
                    if tx.send(send(json!({"type": "plot", "bins": bins}))).await.is_err() {
                        break;
                    }
                }
                if sub.status.has_changed().unwrap_or(false) {
                    let v = sub.status.borrow_and_update().clone();
                    if let Some(v) = v
                        && tx.send(send(json!({"type": "status", "status": *v}))).await.is_err()
                    {
                        break;
                    }
                }
                if sub.table.has_changed().unwrap_or(false) {
                    let v = sub.table.borrow_and_update().clone();
                    if let Some(v) = v
                        && tx.send(send(json!({"type": "table", "table": *v}))).await.is_err()
                    {
                        break;
                    }
                }
                continue;
            }
            b = sub.bins.recv() => {
                match b {
                    Ok(bins) => pending.extend(bins.iter().copied()),
                    // The bins this page missed show as the next bin's gap.
                    Err(broadcast::error::RecvError::Lagged(_)) => {}
                    Err(broadcast::error::RecvError::Closed) => break,
                }
                continue;
            }
            e = sub.experiments.recv() => {
                match e {
                    Ok(v) => {
                        if tx.send(send(json!({"type": "experiment", "event": *v}))).await.is_err() {
                            break;
                        }
                    }
                    Err(broadcast::error::RecvError::Lagged(n)) => {
                        let m = json!({"type": "error", "message": format!("{n} experiment events were dropped: this page fell behind; reload the set from the store")});
                        if tx.send(send(m)).await.is_err() {
                            break;
                        }
                    }
                    Err(broadcast::error::RecvError::Closed) => {}
                }
                continue;
            }
            o = out_rx.recv() => {
                match o {
                    Some(Out::Text(t)) => {
                        if tx.send(Message::Text(t.into())).await.is_err() {
                            break;
                        }
                    }
                    Some(Out::Done(id)) => {
                        running.remove(&id);
                    }
                    None => {}
                }
                continue;
            }
            m = rx.next() => m,
        };
        let text = match msg {
            None | Some(Err(_)) | Some(Ok(Message::Close(_))) => break,
            Some(Ok(Message::Text(t))) => t.to_string(),
            Some(Ok(Message::Binary(_))) => {
                let m = json!({"type": "error", "message": "binary messages are not part of the protocol: send JSON text"});
                if tx.send(send(m)).await.is_err() {
                    break;
                }
                continue;
            }
            Some(Ok(_)) => continue,
        };
        let reply = page_message(&text, &shared, peer, &mut token, &mut running, &out_tx);
        if let Some(v) = reply
            && tx.send(send(v)).await.is_err()
        {
            break;
        }
    }
    // The page went away: its calls end as a gRPC client's do when it goes.
    for (_, h) in running {
        h.abort();
    }
}

/// Handles one page message; what to send back at once, if anything.
fn page_message(
    text: &str,
    shared: &Shared,
    peer: Peer,
    token: &mut Option<String>,
    running: &mut HashMap<u64, tokio::task::AbortHandle>,
    out: &mpsc::UnboundedSender<Out>,
) -> Option<Value> {
    let error = |m: String| Some(json!({"type": "error", "message": m}));
    if text.len() > MAX_PAGE_MESSAGE_BYTES {
        return error(format!(
            "a page message of {} bytes: at most {MAX_PAGE_MESSAGE_BYTES}",
            text.len()
        ));
    }
    let v: Value = match serde_json::from_str(text) {
        Ok(v) => v,
        Err(e) => return error(format!("not JSON: {e}")),
    };
    match v.get("op").and_then(Value::as_str) {
        Some("auth") => {
            *token = match v.get("token") {
                Some(Value::String(t)) if !t.is_empty() => Some(t.clone()),
                _ => None,
            };
            let (operator, reason) = calls::operator(&shared.api, peer, token.as_deref());
            Some(json!({"type": "auth", "operator": operator, "operator_reason": reason}))
        }
        Some("call") => {
            let Some(id) = v.get("id").and_then(Value::as_u64) else {
                return error("call: id: a non-negative integer is needed".into());
            };
            let reply_err = |code: &str, m: String| {
                Some(json!({"type": "reply", "id": id, "ok": false, "code": code, "message": m}))
            };
            let Some(rpc) = v.get("rpc").and_then(Value::as_str) else {
                return reply_err(
                    "INVALID_ARGUMENT",
                    "call: rpc: a \"Service/Method\" name is needed".into(),
                );
            };
            if running.contains_key(&id) {
                return reply_err(
                    "INVALID_ARGUMENT",
                    format!("call: id {id} is still running"),
                );
            }
            if running.len() >= MAX_CALLS {
                return reply_err(
                    "RESOURCE_EXHAUSTED",
                    format!("{MAX_CALLS} calls are running on this page"),
                );
            }
            let (rpc, request) = (
                rpc.to_string(),
                v.get("request").cloned().unwrap_or_default(),
            );
            let (api, token, out2) = (shared.api.clone(), token.clone(), out.clone());
            let task = tokio::spawn(async move {
                let events = out2.clone();
                let mut event = move |m: Value| {
                    let e = json!({"type": "event", "id": id, "message": m});
                    let _ = events.send(Out::Text(e.to_string()));
                };
                let r = calls::call(&api, &rpc, request, peer, token.as_deref(), &mut event).await;
                let reply = match r {
                    Ok(m) => json!({"type": "reply", "id": id, "ok": true, "message": m}),
                    Err(s) => json!({
                        "type": "reply", "id": id, "ok": false,
                        "code": calls::code_name(s.code()), "message": s.message(),
                    }),
                };
                let _ = out2.send(Out::Text(reply.to_string()));
                let _ = out2.send(Out::Done(id));
            });
            running.insert(id, task.abort_handle());
            None
        }
        Some(other) => error(format!(
            "op {:?}: unknown (auth or call)",
            crate::daemon::clip(other)
        )),
        None => error("a page message needs an \"op\" (auth or call)".into()),
    }
}
