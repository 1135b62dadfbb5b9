//! The web console's server through its public interface (web/PROTOCOL.md), with a
//! plain WebSocket client — what the page relies on, checked against the daemon's
//! gRPC answers read independently.

use super::daemon::{Iard, free_port};
use futures_util::{SinkExt as _, StreamExt as _};
use iar::grpc::pb;
use serde_json::{Value, json};
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::Message;
use tonic::transport::Channel;

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn open(d: &Iard) -> (Ws, Value) {
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://127.0.0.1:{}/ws", d.web_port))
        .await
        .expect("the console's WebSocket opens");
    let hello = next_json(&mut ws).await;
    assert_eq!(hello["type"], "hello", "{hello}");
    (ws, hello)
}

async fn next_json(ws: &mut Ws) -> Value {
    loop {
        let m = tokio::time::timeout(Duration::from_secs(30), ws.next())
            .await
            .expect("a message within 30 s")
            .expect("the socket stays open")
            .unwrap();
        if let Message::Text(t) = m {
            return serde_json::from_str(&t).unwrap();
        }
    }
}

async fn send(ws: &mut Ws, v: Value) {
    ws.send(Message::Text(v.to_string().into())).await.unwrap();
}

/// Calls `rpc` and returns its reply, collecting its events (other messages skipped).
async fn call(ws: &mut Ws, id: u64, rpc: &str, request: Value) -> (Value, Vec<Value>) {
    send(
        ws,
        json!({"op": "call", "id": id, "rpc": rpc, "request": request}),
    )
    .await;
    let mut events = Vec::new();
    loop {
        let m = next_json(ws).await;
        if m["id"] == id {
            match m["type"].as_str() {
                Some("event") => events.push(m["message"].clone()),
                Some("reply") => return (m, events),
                _ => {}
            }
        }
    }
}

async fn channel(d: &Iard) -> Channel {
    Channel::from_shared(d.grpc_url())
        .unwrap()
        .connect()
        .await
        .unwrap()
}

fn code_name(c: tonic::Code) -> String {
    // tonic's Debug names (`FailedPrecondition`) in the gRPC spec's spelling.
    let d = format!("{c:?}");
    let mut out = String::new();
    for (i, ch) in d.chars().enumerate() {
        if ch.is_uppercase() && i > 0 {
            out.push('_');
        }
        out.push(ch.to_ascii_uppercase());
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn web_api_bins_are_the_samples_min_max_and_account_for_every_sequence() {
    let d = Iard::start("");
    let ch = channel(&d).await;
    // Every sample from gRPC (lossless push), beside the page's bins.
    let mut grpc = super::common::lossless_stream(&ch).await;
    let (mut ws, hello) = open(&d).await;
    let fields: Vec<String> = serde_json::from_value(hello["bin_fields"].clone()).unwrap();
    let at = |name: &str| fields.iter().position(|f| f == name).unwrap();
    let (t, n, pmin, pmax, plast, enc, emin, emax, sig, gap) = (
        at("t_s"),
        at("n"),
        at("pos_min_in"),
        at("pos_max_in"),
        at("pos_in"),
        at("enc_in"),
        at("err_min_in"),
        at("err_max_in"),
        at("sigma_in"),
        at("gap"),
    );
    let collect = async {
        let mut bins: Vec<Vec<Value>> = Vec::new();
        let mut history_done = false;
        let deadline = Instant::now() + Duration::from_secs(4);
        while Instant::now() < deadline {
            let m = next_json(&mut ws).await;
            if m["type"] == "plot" {
                let b: Vec<Vec<Value>> = serde_json::from_value(m["bins"].clone()).unwrap();
                // The history first (possibly several messages); keep what follows.
                if history_done {
                    bins.extend(b);
                } else if !b.is_empty() {
                    history_done = true;
                }
            }
        }
        bins
    };
    let samples = async {
        let mut all: Vec<pb::PositionSample> = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(6);
        while Instant::now() < deadline {
            if let Ok(Some(b)) = tokio::time::timeout(Duration::from_secs(1), grpc.message())
                .await
                .unwrap_or(Ok(None))
            {
                all.extend(b.samples);
            }
        }
        all
    };
    let (bins, samples) = tokio::join!(collect, samples);
    assert!(bins.len() > 100, "{} bins in 4 s", bins.len());
    let by_time: std::collections::HashMap<u64, &pb::PositionSample> = samples
        .iter()
        .map(|s| (s.sample_time_s.to_bits(), s))
        .collect();
    let f = |v: &Value| v.as_f64();
    let mut checked = 0;
    let mut previous_last: Option<u64> = None;
    let mut accounted = 0u64;
    let mut first_last: Option<u64> = None;
    for b in &bins {
        let t_s = f(&b[t]).unwrap();
        let Some(last) = by_time.get(&t_s.to_bits()) else {
            // Before gRPC's stream began.
            previous_last = None;
            continue;
        };
        let (count, missing) = (b[n].as_u64().unwrap(), b[gap].as_u64().unwrap());
        if let Some(p) = previous_last {
            // n + gap = the sequences since the previous bin, exactly.
            assert_eq!(count + missing, last.sequence - p, "bin at t = {t_s}");
            accounted += count + missing;
        } else {
            first_last = Some(last.sequence);
        }
        previous_last = Some(last.sequence);
        // The bin's own samples, from gRPC: the n sequences before and at its last.
        let lo = last.sequence + 1 - (count + missing);
        let own: Vec<&pb::PositionSample> = samples
            .iter()
            .filter(|s| s.sequence >= lo && s.sequence <= last.sequence)
            .collect();
        if own.len() as u64 != count {
            continue;
        }
        let pos: Vec<f64> = own.iter().map(|s| s.position_in).collect();
        assert_eq!(
            f(&b[pmin]),
            Some(pos.iter().cloned().fold(f64::MAX, f64::min))
        );
        assert_eq!(
            f(&b[pmax]),
            Some(pos.iter().cloned().fold(f64::MIN, f64::max))
        );
        assert_eq!(f(&b[plast]), Some(last.position_in));
        assert_eq!(f(&b[sig]), Some(last.position_sigma_in));
        let errors: Vec<f64> = own
            .iter()
            .filter_map(|s| s.encoder_in.map(|e| s.position_in - e))
            .collect();
        if errors.is_empty() {
            assert!(b[emin].is_null() && b[emax].is_null());
        } else {
            assert_eq!(
                f(&b[emin]),
                Some(errors.iter().cloned().fold(f64::MAX, f64::min))
            );
            assert_eq!(
                f(&b[emax]),
                Some(errors.iter().cloned().fold(f64::MIN, f64::max))
            );
            let last_enc = own.iter().rev().find_map(|s| s.encoder_in);
            assert_eq!(f(&b[enc]), last_enc);
        }
        checked += 1;
    }
    assert!(
        checked * 10 >= bins.len() * 8,
        "{checked} of {} bins checked against gRPC's samples",
        bins.len()
    );
    assert_eq!(accounted, previous_last.unwrap() - first_last.unwrap());
    // Bins are the configured width: at the DAS rate, ⌈10 ms⌉ of samples at most.
    let width = (hello["bin_s"].as_f64().unwrap() * hello["rate_hz"].as_f64().unwrap()).round();
    assert!(bins.iter().all(|b| b[n].as_f64().unwrap() <= width));
    drop(d);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn web_api_calls_meet_the_grpc_handlers_answers_and_refusals() {
    let d = Iard::start("");
    let ch = channel(&d).await;
    let (mut ws, hello) = open(&d).await;
    assert_eq!(
        hello["operator"], true,
        "loopback is trusted without tokens"
    );
    // A ZUPT from the page reaches the daemon: its bias is GetCalibration's after, and
    // the position's time since a ZUPT restarts.
    let before = super::common::latest(&ch).await.time_since_zupt_s;
    let (r, _) = call(&mut ws, 1, "PositionService/Zupt", json!({})).await;
    assert_eq!(r["ok"], true, "{r}");
    let cal = pb::calibration_service_client::CalibrationServiceClient::new(ch.clone())
        .get_calibration(pb::GetCalibrationRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r["message"]["bias_g"].as_f64(), Some(cal.bias_g));
    let after = super::common::latest(&ch).await.time_since_zupt_s;
    assert!(
        after < 2.0 && (before > 2.0 || after < before),
        "{before} → {after}"
    );
    // A refusal: the same request over gRPC gets the same code and message.
    let bad = pb::MoveAbsoluteRequest {
        position_in: 1e6,
        no_wait: false,
    };
    let g = pb::table_service_client::TableServiceClient::new(ch.clone())
        .move_absolute(bad)
        .await
        .unwrap_err();
    let (r, _) = call(
        &mut ws,
        2,
        "TableService/MoveAbsolute",
        json!({"position_in": 1e6}),
    )
    .await;
    assert_eq!(r["ok"], false);
    assert_eq!(
        r["code"].as_str(),
        Some(code_name(g.code()).as_str()),
        "{r}"
    );
    assert_eq!(r["message"].as_str(), Some(g.message()));
    // Not an RPC of the console; a request that does not decode names its field.
    let (r, _) = call(&mut ws, 3, "LabService/InjectFault", json!({})).await;
    assert_eq!(
        (r["ok"].clone(), r["code"].clone()),
        (json!(false), json!("UNIMPLEMENTED"))
    );
    let (r, _) = call(
        &mut ws,
        4,
        "TableService/MoveIncremental",
        json!({"distance_in": "far"}),
    )
    .await;
    assert_eq!(r["code"], "INVALID_ARGUMENT");
    assert!(
        r["message"].as_str().unwrap().contains("distance_in"),
        "{r}"
    );
    // Garbage is answered, and the socket stays open.
    send(&mut ws, json!("not an object")).await;
    ws.send(Message::Text("{nope".into())).await.unwrap();
    let mut errors = 0;
    while errors < 2 {
        let m = next_json(&mut ws).await;
        if m["type"] == "error" {
            errors += 1;
        }
    }
    let (r, _) = call(&mut ws, 5, "TableService/GetTableStatus", json!(null)).await;
    assert_eq!(r["ok"], true, "{r}");
    let table = pb::table_service_client::TableServiceClient::new(ch.clone())
        .get_table_status(pb::GetTableStatusRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r["message"]["homed"].as_bool(), Some(table.homed));
    drop(d);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn web_api_with_tokens_a_loopback_page_needs_one() {
    let d = Iard::start_with_top_level("tokens = [\"s3cret-token\"]", "");
    let (mut ws, hello) = open(&d).await;
    assert_eq!(hello["operator"], false);
    assert!(
        hello["operator_reason"]
            .as_str()
            .unwrap()
            .starts_with("UNAUTHENTICATED"),
        "{hello}"
    );
    let (r, _) = call(&mut ws, 1, "PositionService/Zupt", json!({})).await;
    assert_eq!(r["code"], "UNAUTHENTICATED", "{r}");
    send(&mut ws, json!({"op": "auth", "token": "wrong"})).await;
    let a = loop {
        let m = next_json(&mut ws).await;
        if m["type"] == "auth" {
            break m;
        }
    };
    assert_eq!(a["operator"], false);
    assert!(
        a["operator_reason"]
            .as_str()
            .unwrap()
            .contains("not recognised"),
        "{a}"
    );
    send(&mut ws, json!({"op": "auth", "token": "s3cret-token"})).await;
    let a = loop {
        let m = next_json(&mut ws).await;
        if m["type"] == "auth" {
            break m;
        }
    };
    assert_eq!(a["operator"], true, "{a}");
    let (r, _) = call(&mut ws, 2, "PositionService/Zupt", json!({})).await;
    assert_eq!(r["ok"], true, "{r}");
    // Readers need no token.
    send(&mut ws, json!({"op": "auth", "token": null})).await;
    let (r, _) = call(&mut ws, 3, "SystemService/GetStatus", json!({})).await;
    assert_eq!(r["ok"], true, "{r}");
    drop(d);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn web_api_a_page_that_goes_away_stops_its_move() {
    let d = Iard::start("");
    let ch = channel(&d).await;
    let mut table = pb::table_service_client::TableServiceClient::new(ch.clone());
    let start = super::common::table_still(&ch).await.encoder_in;
    let (mut ws, _) = open(&d).await;
    // A waiting move of 4 in, the way the page's jog/standard move are made.
    send(
        &mut ws,
        json!({"op": "call", "id": 1, "rpc": "TableService/MoveIncremental", "request": {"distance_in": 4.0}}),
    )
    .await;
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let s = table
            .get_table_status(pb::GetTableStatusRequest {})
            .await
            .unwrap()
            .into_inner();
        if s.moving && (s.encoder_in - start).abs() > 0.05 {
            break;
        }
        assert!(Instant::now() < deadline, "the move never started");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // The tab closes: the TCP connection goes, no close frame.
    drop(ws);
    let gone = Instant::now();
    let stopped = super::common::table_still(&ch).await;
    let travelled = stopped.encoder_in - start;
    assert!(
        travelled < 3.5,
        "the table went on to {travelled:.3} of 4 in after the page went away ({:.2} s)",
        gone.elapsed().as_secs_f64()
    );
    // Stopped as a gRPC client's waiting move is when its call goes: owner lost.
    let s = super::common::system(&ch).await;
    let r = super::common::record(&s, "owner-lost").expect("an owner-lost record");
    assert!(r.count >= 1 && r.cause.contains("call ended"), "{r:?}");
    drop(d);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn web_api_another_sites_page_may_not_open_the_socket() {
    use tokio_tungstenite::tungstenite::client::IntoClientRequest as _;
    let d = Iard::start("");
    let mut req = format!("ws://127.0.0.1:{}/ws", d.web_port)
        .into_client_request()
        .unwrap();
    req.headers_mut()
        .insert("origin", "http://evil.example".parse().unwrap());
    match tokio_tungstenite::connect_async(req).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => assert_eq!(r.status(), 403),
        Err(e) => panic!("refused, but not with 403: {e}"),
        Ok(_) => panic!("a foreign Origin opened the console's socket"),
    }
    // The console's own origin opens it.
    let mut req = format!("ws://127.0.0.1:{}/ws", d.web_port)
        .into_client_request()
        .unwrap();
    req.headers_mut().insert(
        "origin",
        format!("http://127.0.0.1:{}", d.web_port).parse().unwrap(),
    );
    assert!(tokio_tungstenite::connect_async(req).await.is_ok());
    drop(d);
}

#[test]
fn web_api_a_taken_port_means_exit_2_naming_web_listen() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let state = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_iard"))
        .args(["--listen", &format!("127.0.0.1:{}", free_port())])
        .args(["--web-listen", &format!("127.0.0.1:{port}")])
        .args(["--state-dir", state.path().to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&format!("web.listen: 127.0.0.1:{port}")),
        "{err}"
    );
    // A bad value is refused before anything starts, naming the key and the value.
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_iard"))
        .args(["--web-listen", "nowhere"])
        .args(["--state-dir", state.path().to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("web.listen") && err.contains("nowhere"),
        "{err}"
    );
    drop(taken);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn web_api_a_set_started_from_a_page_streams_and_downloads_as_iarctl_exports() {
    let d = Iard::start("");
    let (mut ws, _) = open(&d).await;
    let (r, events) = call(
        &mut ws,
        1,
        "ExperimentService/StartExperiment",
        json!({"scheme": 2, "runs": 2, "trace": true}),
    )
    .await;
    assert_eq!(r["ok"], true, "{r} {events:?}");
    // started, one event per run, the summary: the gRPC stream's messages.
    let kinds: Vec<String> = events
        .iter()
        .map(|e| {
            e["event"]
                .as_object()
                .unwrap()
                .keys()
                .next()
                .unwrap()
                .clone()
        })
        .collect();
    assert_eq!(kinds, ["started", "run", "run", "summary"], "{events:?}");
    let id = events[0]["set_id"].as_i64().unwrap();
    let db = d.state.path().join("experiments.sqlite");
    let http = |path: String| {
        let port = d.web_port;
        async move {
            let mut s = tokio::net::TcpStream::connect(("127.0.0.1", port))
                .await
                .unwrap();
            use tokio::io::{AsyncReadExt, AsyncWriteExt};
            s.write_all(
                format!(
                    "GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\n\r\n"
                )
                .as_bytes(),
            )
            .await
            .unwrap();
            let mut buf = Vec::new();
            s.read_to_end(&mut buf).await.unwrap();
            let split = buf.windows(4).position(|w| w == b"\r\n\r\n").unwrap();
            let head = String::from_utf8_lossy(&buf[..split]).to_string();
            (head, buf[split + 4..].to_vec())
        }
    };
    for format in ["csv", "json", "log", "mcap"] {
        let (head, body) = http(format!("/api/experiments/{id}/export?format={format}")).await;
        assert!(head.starts_with("HTTP/1.1 200"), "{format}: {head}");
        assert!(head.contains(&format!("iar-set-{id}.{format}")), "{head}");
        let out = tempfile::NamedTempFile::new().unwrap();
        let o = d.iarctl(&[
            "experiment",
            "export",
            &id.to_string(),
            "--format",
            format,
            "--db",
            db.to_str().unwrap(),
            "--out",
            out.path().to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        // Chunked transfer would interleave sizes: the body is sent whole.
        assert_eq!(
            body,
            std::fs::read(out.path()).unwrap(),
            "{format} differs from iarctl's"
        );
    }
    // A run's trace: the store's points (every k-th of at most 2000).
    let (head, body) = http(format!("/api/experiments/{id}/trace?run=1")).await;
    assert!(head.starts_with("HTTP/1.1 200"), "{head}");
    let t: Value = serde_json::from_slice(&body).unwrap();
    assert!(t["t_s"].as_array().unwrap().len() > 10, "{t}");
    assert_eq!(
        t["t_s"].as_array().unwrap().len(),
        t["encoder_in"].as_array().unwrap().len()
    );
    for (path, code) in [
        (
            format!("/api/experiments/{}/export?format=csv", id + 1000),
            "404",
        ),
        (format!("/api/experiments/{id}/export?format=xls"), "400"),
        ("/api/experiments/x/export".to_string(), "400"),
        (format!("/api/experiments/{id}/trace"), "400"),
    ] {
        let (head, body) = http(path.clone()).await;
        assert!(
            head.starts_with(&format!("HTTP/1.1 {code}")),
            "{path}: {head}"
        );
        assert!(!body.is_empty(), "{path}: the refusal says why");
    }
    drop(d);
}
