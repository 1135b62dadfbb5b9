//! The foxglove_view part of the ecosystem tests (issue 21): the daemon in-process
//! with the simulated lab and `[foxglove] listen = "127.0.0.1:0"`, read by a plain
//! WebSocket client (tokio-tungstenite) that speaks the protocol as its specification
//! (github.com/foxglove/ws-protocol, docs/spec.md) writes it — JSON text
//! frames for serverInfo/advertise/subscribe/status, binary "Message Data" frames as
//! opcode 0x01, u32 subscription id, u64 log time (ns), payload, little-endian — not
//! with the SDK's own code; the values compared with gRPC's StreamPosition.

use crate::common::{lossless_stream, system};
use base64::Engine as _;
use futures_util::{SinkExt, StreamExt};
use iar::daemon::config::RawConfig;
use iar::grpc::pb;
use prost::Message as _;
use serde_json::{Value, json};
use std::collections::HashMap;
use std::net::SocketAddr;
use std::sync::OnceLock;
use std::time::{Duration, Instant};
use tokio_tungstenite::tungstenite::{self, client::IntoClientRequest};
use tokio_util::sync::CancellationToken;
use tonic::transport::Channel;

/// The SDK's server (foxglove 0.30) negotiates `foxglove.sdk.v1` (and `.v1.1`), the
/// spec's `foxglove.websocket.v1` under its new name (the same messages; Foxglove's
/// app offers both).
const SUBPROTOCOL: &str = "foxglove.sdk.v1";

/// The channels and schemas the server must advertise: the feed's (the proto's
/// message names) and the Foxglove-only plot.
const EXPECTED: [(&str, &str); 6] = [
    ("/iar/position", "iar.v1.PositionBatch"),
    ("/iar/das", "iar.v1.DasSampleBatch"),
    ("/iar/table", "iar.v1.TableStatus"),
    ("/iar/status", "iar.v1.SystemStatus"),
    ("/iar/experiment", "iar.v1.ExperimentEvent"),
    ("/iar/plot", "iar.v1.PositionPlot"),
];

/// The spec's capabilities through which a client sends something the server acts
/// on (publishing, parameters, services, assets, the connection graph, playback).
const SENDING_CAPABILITIES: [&str; 7] = [
    "clientPublish",
    "parameters",
    "parametersSubscribe",
    "services",
    "assets",
    "connectionGraph",
    "playbackControl",
];

struct Daemon {
    grpc: SocketAddr,
    shutdown: CancellationToken,
    done: std::sync::Mutex<std::sync::mpsc::Receiver<Result<(), String>>>,
    _state: tempfile::TempDir,
}

/// A runtime for the clients.
fn rt() -> &'static tokio::runtime::Runtime {
    static RT: OnceLock<tokio::runtime::Runtime> = OnceLock::new();
    RT.get_or_init(|| {
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap()
    })
}

/// A daemon on its own runtime (as tests/daemon.rs starts one), gRPC on port 0.
fn start(extra_toml: &str) -> Daemon {
    let state = tempfile::tempdir().unwrap();
    let text = format!(
        "listen = \"127.0.0.1:0\"\nstate_dir = {:?}\n{extra_toml}\n[rt]\npriority = 50\n",
        state.path()
    );
    let mut cfg = RawConfig::from_toml(&text).unwrap().validate().unwrap();
    // The web console (on by default) only where a test asks for it: parallel
    // daemons would all want 127.0.0.1:8080.
    if !text.contains("[web]") {
        cfg.web.listen = None;
    }
    let shutdown = CancellationToken::new();
    let (addr_tx, addr_rx) = std::sync::mpsc::channel();
    let (done_tx, done) = std::sync::mpsc::channel();
    let s = shutdown.clone();
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        let r = rt.block_on(async move {
            let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
            addr_tx.send(listener.local_addr().unwrap()).unwrap();
            iar::service::run(cfg, listener, s).await
        });
        drop(rt);
        let _ = done_tx.send(r.map_err(|e| {
            // A configuration error keeps its key for the test to check.
            match e.downcast_ref::<iar::daemon::config::ConfigError>() {
                Some(c) => format!("config error {}: {}", c.key, c.message),
                None => format!("{e:#}"),
            }
        }));
    });
    let grpc = addr_rx.recv_timeout(Duration::from_secs(10)).unwrap();
    Daemon {
        grpc,
        shutdown,
        done: std::sync::Mutex::new(done),
        _state: state,
    }
}

impl Daemon {
    async fn channel(&self) -> Channel {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            if let Ok(ch) = Channel::from_shared(format!("http://{}", self.grpc))
                .unwrap()
                .connect()
                .await
            {
                return ch;
            }
            if let Ok(r) = self.done.lock().unwrap().try_recv() {
                panic!("the daemon ended before serving: {r:?}");
            }
            assert!(Instant::now() < deadline, "the daemon did not come up");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// The Foxglove server's URL as GetStatus reports it, once it serves.
    async fn foxglove_url(&self) -> String {
        let ch = self.channel().await;
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            if let Ok(s) = pb::system_service_client::SystemServiceClient::new(ch.clone())
                .get_status(pb::GetStatusRequest {})
                .await
            {
                let url = s.into_inner().foxglove_url;
                if !url.is_empty() {
                    return url;
                }
            }
            if let Ok(r) = self.done.lock().unwrap().try_recv() {
                panic!("the daemon ended before serving: {r:?}");
            }
            assert!(Instant::now() < deadline, "no foxglove_url in 60 s");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// Waits for the daemon's end: its result.
    fn ended(&self, timeout: Duration) -> Result<(), String> {
        self.done
            .lock()
            .unwrap()
            .recv_timeout(timeout)
            .expect("the daemon ended")
    }
}

/// The old name alone is refused at the handshake (400): a client from before the
/// rename (an old `@foxglove/ws-protocol`, an old Lichtblick) cannot connect, which
/// the docs say. (Fails if the server answered it: then the docs would be wrong.)
#[test]
fn a_client_offering_only_the_old_subprotocol_name_is_refused() {
    let d = shared();
    rt().block_on(async {
        let url = d.foxglove_url().await;
        let mut req = url.as_str().into_client_request().unwrap();
        req.headers_mut().insert(
            "sec-websocket-protocol",
            "foxglove.websocket.v1".parse().unwrap(),
        );
        match tokio_tungstenite::connect_async(req).await {
            Err(tungstenite::Error::Http(r)) => assert_eq!(r.status(), 400),
            other => panic!("expected a 400, got {other:?}"),
        }
    });
}

/// The daemon the tests share: Foxglove on a port of its own choosing.
fn shared() -> &'static Daemon {
    static D: OnceLock<Daemon> = OnceLock::new();
    D.get_or_init(|| start("[foxglove]\nlisten = \"127.0.0.1:0\"\nplot_hz = 50.0\n"))
}

/// A message from the server.
#[derive(Debug)]
enum Frame {
    Json(Value),
    /// Message Data (opcode 0x01).
    Data {
        subscription: u32,
        log_time_ns: u64,
        payload: Vec<u8>,
    },
}

/// The spec's Message Data frame: opcode 0x01, u32 LE subscription id, u64 LE log
/// time, payload. Other binary opcodes: `None`.
fn message_data(b: &[u8]) -> Option<Frame> {
    if b.len() < 13 || b[0] != 0x01 {
        return None;
    }
    Some(Frame::Data {
        subscription: u32::from_le_bytes(b[1..5].try_into().unwrap()),
        log_time_ns: u64::from_le_bytes(b[5..13].try_into().unwrap()),
        payload: b[13..].to_vec(),
    })
}

type Ws =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// A client past the handshake: the server's info and its channels by topic.
struct Fox {
    ws: Ws,
    server_info: Value,
    channels: HashMap<String, Value>,
}

impl Fox {
    async fn connect(url: &str) -> Fox {
        let mut req = url.into_client_request().unwrap();
        req.headers_mut()
            .insert("sec-websocket-protocol", SUBPROTOCOL.parse().unwrap());
        let (ws, resp) = tokio_tungstenite::connect_async(req).await.unwrap();
        assert_eq!(
            resp.headers()
                .get("sec-websocket-protocol")
                .map(|v| v.to_str().unwrap()),
            Some(SUBPROTOCOL)
        );
        let mut fox = Fox {
            ws,
            server_info: Value::Null,
            channels: HashMap::new(),
        };
        // serverInfo first, then advertise (one or several) for every channel.
        let deadline = Instant::now() + Duration::from_secs(10);
        while fox.server_info.is_null() || fox.channels.len() < EXPECTED.len() {
            assert!(Instant::now() < deadline, "no serverInfo/advertise in 10 s");
            if let Frame::Json(v) = fox.next().await {
                match v["op"].as_str() {
                    Some("serverInfo") => fox.server_info = v,
                    Some("advertise") => {
                        for c in v["channels"].as_array().unwrap() {
                            let topic = c["topic"].as_str().unwrap().to_string();
                            fox.channels.insert(topic, c.clone());
                        }
                    }
                    _ => {}
                }
            }
        }
        fox
    }

    /// The next text or Message Data frame (5 s at most).
    async fn next(&mut self) -> Frame {
        loop {
            let m = tokio::time::timeout(Duration::from_secs(5), self.ws.next())
                .await
                .expect("a frame within 5 s")
                .expect("the connection open")
                .unwrap();
            match m {
                tungstenite::Message::Text(t) => {
                    return Frame::Json(serde_json::from_str(t.as_str()).unwrap());
                }
                tungstenite::Message::Binary(b) => {
                    if let Some(f) = message_data(&b) {
                        return f;
                    }
                }
                _ => {}
            }
        }
    }

    async fn send_json(&mut self, v: Value) {
        self.ws
            .send(tungstenite::Message::Text(v.to_string().into()))
            .await
            .unwrap();
    }

    async fn subscribe(&mut self, id: u32, topic: &str) {
        let channel_id = self.channels[topic]["id"].as_u64().unwrap();
        self.send_json(json!({
            "op": "subscribe",
            "subscriptions": [{"id": id, "channelId": channel_id}],
        }))
        .await;
    }

    /// The next Message Data frame of subscription `id`: (log time, payload).
    async fn data(&mut self, id: u32) -> (u64, Vec<u8>) {
        loop {
            if let Frame::Data {
                subscription,
                log_time_ns,
                payload,
            } = self.next().await
                && subscription == id
            {
                return (log_time_ns, payload);
            }
        }
    }
}

/// Every message name (package-qualified) in a FileDescriptorSet.
fn message_names(fds: &prost_types::FileDescriptorSet) -> Vec<String> {
    fds.file
        .iter()
        .flat_map(|f| {
            let pkg = f.package().to_string();
            f.message_type
                .iter()
                .map(move |m| format!("{pkg}.{}", m.name()))
        })
        .collect()
}

/// serverInfo offers nothing a client could send; advertise lists every channel
/// with its schema name, the protobuf encodings, and schema data that is a
/// FileDescriptorSet holding that message. (Fails if a channel is missing or
/// misnamed, a capability such as clientPublish is granted, or the schema is not a
/// base64 FileDescriptorSet with the message.)
#[test]
fn the_server_advertises_every_channel_read_only_with_its_protobuf_schema() {
    let d = shared();
    rt().block_on(async {
        let url = d.foxglove_url().await;
        assert!(url.starts_with("ws://127.0.0.1:"), "{url}");
        let fox = Fox::connect(&url).await;
        let caps: Vec<&str> = fox.server_info["capabilities"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_str().unwrap())
            .collect();
        for c in SENDING_CAPABILITIES {
            assert!(!caps.contains(&c), "serverInfo grants {c}: {caps:?}");
        }
        assert_eq!(
            fox.channels.len(),
            EXPECTED.len(),
            "{:?}",
            fox.channels.keys()
        );
        for (topic, schema) in EXPECTED {
            let c = fox
                .channels
                .get(topic)
                .unwrap_or_else(|| panic!("{topic} not advertised"));
            assert_eq!(c["schemaName"], schema, "{topic}");
            assert_eq!(c["encoding"], "protobuf", "{topic}");
            assert_eq!(c["schemaEncoding"], "protobuf", "{topic}");
            let data = base64::engine::general_purpose::STANDARD
                .decode(c["schema"].as_str().unwrap())
                .unwrap();
            let fds = prost_types::FileDescriptorSet::decode(data.as_slice()).unwrap();
            assert!(
                message_names(&fds).contains(&schema.to_string()),
                "{topic}: {schema} not in its schema"
            );
        }
    });
}

/// The position channel's batches are consecutive (any gap counted in gap_count),
/// each frame's log time is its last sample's wall time (the feed's definition), and
/// every sample equals gRPC's StreamPosition sample of the same sequence, whole.
/// (Fails on a batch dropped or reordered, a changed conversion, a wrong frame
/// header.)
#[test]
fn position_batches_are_consecutive_and_equal_to_grpc_samples() {
    let d = shared();
    rt().block_on(async {
        let url = d.foxglove_url().await;
        let ch = d.channel().await;
        let mut grpc = lossless_stream(&ch).await;
        let mut fox = Fox::connect(&url).await;
        fox.subscribe(7, "/iar/position").await;
        let mut samples: Vec<pb::PositionSample> = Vec::new();
        let mut batches = 0;
        while samples.len() < 300 {
            let (log_time_ns, payload) = fox.data(7).await;
            let b = pb::PositionBatch::decode(payload.as_slice()).unwrap();
            assert!(!b.samples.is_empty());
            let last = b.samples.last().unwrap();
            assert_eq!(log_time_ns, last.wall_time_unix_ns as u64);
            // The feed keeps up at this rate: nothing owed (its 8192-sample buffer is
            // 27 s at 300 Hz).
            assert_eq!(b.gap_count, 0);
            samples.extend(b.samples);
            batches += 1;
        }
        // Batched at ≤ 50 a second: fewer frames than samples at 300 Hz.
        assert!(batches < samples.len(), "{batches} batches");
        let last_seq = samples.last().unwrap().sequence;
        let mut by_seq = HashMap::new();
        while !by_seq.contains_key(&last_seq) {
            let b = tokio::time::timeout(Duration::from_secs(5), grpc.message())
                .await
                .unwrap()
                .unwrap()
                .unwrap();
            for s in b.samples {
                by_seq.insert(s.sequence, s);
            }
        }
        // The samples of both streams over the same range, in order: the same list
        // (a sequence jump both share is the DAS's, not the sink's).
        let first_grpc = *by_seq.keys().min().unwrap();
        let fox: Vec<_> = samples
            .iter()
            .filter(|s| s.sequence >= first_grpc)
            .collect();
        let from = fox[0].sequence;
        let mut grpc: Vec<_> = by_seq
            .values()
            .filter(|s| (from..=last_seq).contains(&s.sequence))
            .collect();
        grpc.sort_by_key(|s| s.sequence);
        assert!(fox.len() >= 200, "only {} samples overlapped", fox.len());
        assert_eq!(fox.len(), grpc.len(), "samples missing or extra");
        for (f, g) in fox.iter().zip(&grpc) {
            assert_eq!(f, g, "sequence {}", f.sequence);
        }
    });
}

/// `/iar/plot`: each message's error is position − encoder of the gRPC sample of the
/// same sequence (computed here), its encoder and σ that sample's, ±2σ about 0; the
/// sequences are those of gRPC's samples that are multiples of n = ⌈rate_hz /
/// plot_hz⌉, none skipped. (Fails on
/// error computed as encoder − position or from another sample, on the band
/// misplaced, on a decimation other than the stated one.)
#[test]
fn the_plot_channel_is_position_minus_encoder_at_the_stated_rate() {
    let d = shared();
    rt().block_on(async {
        let url = d.foxglove_url().await;
        let ch = d.channel().await;
        let rate_hz = system(&ch).await.rate_hz;
        let n = (rate_hz / 50.0).ceil() as u64;
        let mut grpc = lossless_stream(&ch).await;
        let mut fox = Fox::connect(&url).await;
        fox.subscribe(3, "/iar/plot").await;
        let mut plots = Vec::new();
        while plots.len() < 25 {
            let (log_time_ns, payload) = fox.data(3).await;
            let p = pb::PositionPlot::decode(payload.as_slice()).unwrap();
            plots.push((log_time_ns, p));
        }
        let last_seq = plots.last().unwrap().1.sequence;
        let mut by_seq = HashMap::new();
        while !by_seq.contains_key(&last_seq) {
            let b = tokio::time::timeout(Duration::from_secs(5), grpc.message())
                .await
                .unwrap()
                .unwrap()
                .unwrap();
            for s in b.samples {
                by_seq.insert(s.sequence, s);
            }
        }
        let first_grpc = *by_seq.keys().min().unwrap();
        let plotted: Vec<u64> = plots
            .iter()
            .map(|(_, p)| p.sequence)
            .filter(|&q| q >= first_grpc)
            .collect();
        let mut expected: Vec<u64> = by_seq
            .keys()
            .copied()
            .filter(|q| (plotted[0]..=last_seq).contains(q) && q % n == 0)
            .collect();
        expected.sort();
        assert!(plotted.len() >= 15, "only {} overlapped", plotted.len());
        assert_eq!(plotted, expected, "every {n}th sample");
        let mut with_encoder = 0;
        for (log_time_ns, p) in &plots {
            assert_eq!(p.sequence % n, 0);
            let Some(s) = by_seq.get(&p.sequence) else {
                continue; // before the gRPC stream began
            };
            assert_eq!(*log_time_ns, s.wall_time_unix_ns as u64);
            assert_eq!(p.sample_time_s, s.sample_time_s);
            assert_eq!(p.position_in, s.position_in);
            assert_eq!(p.encoder_in, s.encoder_in);
            assert_eq!(p.error_in, s.encoder_in.map(|e| s.position_in - e));
            assert_eq!(p.sigma_in, s.position_sigma_in);
            assert_eq!(p.plus_2sigma_in, 2.0 * s.position_sigma_in);
            assert_eq!(p.minus_2sigma_in, -2.0 * s.position_sigma_in);
            assert_eq!(p.state, s.state);
            with_encoder += s.encoder_in.is_some() as usize;
        }
        assert!(with_encoder >= 10, "only {with_encoder} with an encoder");
    });
}

/// A client that advertises a channel is told the server does not take client
/// publishing (a status of level error, as the SDK answers for a server without
/// clientPublish), its Client Message Data is dropped, the channel appears nowhere,
/// and its connection still serves. (Fails if the server granted clientPublish or
/// advertised the client's topic.)
#[test]
fn a_client_publishing_is_refused_and_changes_nothing() {
    let d = shared();
    rt().block_on(async {
        let url = d.foxglove_url().await;
        let mut fox = Fox::connect(&url).await;
        fox.send_json(json!({
            "op": "advertise",
            "channels": [{"id": 1, "topic": "/iar/evil", "encoding": "json", "schemaName": "Evil"}],
        }))
        .await;
        // Client Message Data: opcode 0x01, u32 channel id, payload.
        let mut frame = vec![0x01u8];
        frame.extend_from_slice(&1u32.to_le_bytes());
        frame.extend_from_slice(br#"{"position_in": 99}"#);
        fox.ws
            .send(tungstenite::Message::Binary(frame.into()))
            .await
            .unwrap();
        let deadline = Instant::now() + Duration::from_secs(5);
        let status = loop {
            assert!(
                Instant::now() < deadline,
                "no status answered the advertise"
            );
            if let Frame::Json(v) = fox.next().await
                && v["op"] == "status"
            {
                break v;
            }
        };
        assert_eq!(status["level"], 2, "{status}");
        assert!(
            status["message"]
                .as_str()
                .unwrap()
                .contains("clientPublish"),
            "{status}"
        );
        // Still served: a status message arrives on subscription.
        fox.subscribe(1, "/iar/status").await;
        let (_, payload) = fox.data(1).await;
        pb::SystemStatus::decode(payload.as_slice()).unwrap();
        // A new client sees the daemon's channels only.
        let other = Fox::connect(&url).await;
        assert!(!other.channels.contains_key("/iar/evil"));
        assert_eq!(other.channels.len(), EXPECTED.len());
    });
}

/// A client subscribing to `/iar/status` while another keeps the feed running gets
/// the latest status at once: a message logged before it subscribed (status is
/// published on change and each 1 s heartbeat, so without the replay its first
/// would be logged after). (Fails without the replay on subscribe.)
#[test]
fn a_new_status_subscriber_is_sent_the_latest_status_at_once() {
    let d = shared();
    rt().block_on(async {
        let url = d.foxglove_url().await;
        let mut first = Fox::connect(&url).await;
        first.subscribe(1, "/iar/status").await;
        first.data(1).await;
        let mut second = Fox::connect(&url).await;
        let before_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos() as u64;
        second.subscribe(2, "/iar/status").await;
        let (log_time_ns, payload) = second.data(2).await;
        pb::SystemStatus::decode(payload.as_slice()).unwrap();
        assert!(
            log_time_ns < before_ns,
            "the first status was logged {} ms after subscribing: not the latest one",
            (log_time_ns - before_ns) as f64 / 1e6
        );
    });
}

/// A Foxglove port already in use stops the daemon with a configuration error
/// naming `foxglove.listen` (iard's exit 2), as gRPC's listen in use does.
#[test]
fn a_foxglove_port_in_use_is_a_start_up_error_naming_foxglove_listen() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let d = start(&format!("[foxglove]\nlisten = \"127.0.0.1:{port}\"\n"));
    let r = d.ended(Duration::from_secs(120));
    let e = r.expect_err("the daemon ran with its Foxglove port taken");
    assert!(
        e.starts_with("config error foxglove.listen:") && e.contains(&port.to_string()),
        "{e}"
    );
    drop(taken);
    d.shutdown.cancel();
}

/// The iard binary with its Foxglove port taken exits 2 naming `foxglove.listen`
/// (the operator's to fix, as a gRPC listen in use).
#[test]
fn iard_exits_2_naming_foxglove_listen_when_its_port_is_taken() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let grpc_port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let state = tempfile::tempdir().unwrap();
    let cfg = state.path().join("iard.toml");
    std::fs::write(
        &cfg,
        format!("[foxglove]\nlisten = \"127.0.0.1:{port}\"\n[rt]\npriority = 0\n"),
    )
    .unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_iard"))
        .args(["--web-listen", ""])
        .args(["--config", cfg.to_str().unwrap()])
        .args(["--listen", &format!("127.0.0.1:{grpc_port}")])
        .args(["--state-dir", state.path().to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(120);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("iard still running with its Foxglove port taken");
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let mut err = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut err).unwrap();
    assert_eq!(status.code(), Some(2), "{err}");
    assert!(
        err.contains(&format!("foxglove.listen: 127.0.0.1:{port}")),
        "{err}"
    );
    drop(taken);
}

/// iard's CPU (utime + stime from /proc/<pid>/stat) over windows of `FIGURE_WINDOW_S`
/// with 0, 1, …, 5 Foxglove clients subscribed to every channel, then 0 again (the
/// machine's drift), at the modern DAS's 5 kHz; beside each, the sampler's lost
/// samples and overruns in the window and GetStatus's period-error p99 at its end. A figure,
/// not a check: `cargo test --test ecosystem foxglove_cpu -- --ignored --nocapture`.
#[test]
#[ignore]
fn foxglove_cpu_with_0_to_5_clients() {
    const FIGURE_WINDOW_S: u64 = 10;
    let fox_port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let grpc_port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let state = tempfile::tempdir().unwrap();
    let cfg = state.path().join("iard.toml");
    std::fs::write(
        &cfg,
        format!(
            "[das]\nprofile = \"modern\"\nrate_hz = 5000.0\n[foxglove]\nlisten = \"127.0.0.1:{fox_port}\"\n[rt]\npriority = 50\n"
        ),
    )
    .unwrap();
    let log = std::fs::File::create(state.path().join("iard.log")).unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_iard"))
        .args(["--web-listen", ""])
        .args(["--config", cfg.to_str().unwrap()])
        .args(["--listen", &format!("127.0.0.1:{grpc_port}")])
        .args(["--state-dir", state.path().to_str().unwrap()])
        .stdout(std::process::Stdio::null())
        .stderr(log)
        .spawn()
        .unwrap();
    let pid = child.id();
    rt().block_on(async {
        let url = format!("http://127.0.0.1:{grpc_port}");
        let deadline = Instant::now() + Duration::from_secs(120);
        let ch = loop {
            if let Ok(ch) = Channel::from_shared(url.clone()).unwrap().connect().await
                && pb::system_service_client::SystemServiceClient::new(ch.clone())
                    .get_status(pb::GetStatusRequest {})
                    .await
                    .is_ok_and(|s| !s.into_inner().foxglove_url.is_empty())
            {
                break ch;
            }
            assert!(Instant::now() < deadline, "iard did not come up");
            tokio::time::sleep(Duration::from_millis(200)).await;
        };
        let fox_url = system(&ch).await.foxglove_url;
        let frames = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
        let mut clients = Vec::new();
        println!("clients  cpu_%  frames/s  lost  overruns  period_err_p99_us  rate_hz");
        for n in [0usize, 1, 2, 3, 4, 5, 0] {
            while clients.len() > n {
                let c: tokio::task::JoinHandle<()> = clients.pop().unwrap();
                c.abort();
            }
            while clients.len() < n {
                let mut fox = Fox::connect(&fox_url).await;
                for (i, (topic, _)) in EXPECTED.iter().enumerate() {
                    fox.subscribe(i as u32, topic).await;
                }
                let frames = frames.clone();
                clients.push(tokio::spawn(async move {
                    while let Some(Ok(_)) = fox.ws.next().await {
                        frames.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    }
                }));
            }
            tokio::time::sleep(Duration::from_secs(1)).await;
            let s0 = system(&ch).await;
            let (c0, f0, t0) = (
                crate::common::cpu_seconds(pid),
                frames.load(std::sync::atomic::Ordering::Relaxed),
                Instant::now(),
            );
            tokio::time::sleep(Duration::from_secs(FIGURE_WINDOW_S)).await;
            let (c1, f1, dt) = (
                crate::common::cpu_seconds(pid),
                frames.load(std::sync::atomic::Ordering::Relaxed),
                t0.elapsed().as_secs_f64(),
            );
            let s1 = system(&ch).await;
            println!(
                "{n:7}  {:5.1}  {:8.0}  {:4}  {:8}  {:17.0}  {:.1}",
                (c1 - c0) / dt * 100.0,
                (f1 - f0) as f64 / dt,
                s1.lost_samples - s0.lost_samples,
                s1.overruns - s0.overruns,
                s1.period_error_p99_us,
                s1.rate_hz
            );
        }
    });
    let _ = child.kill();
    let _ = child.wait();
}

/// A second, independent client: Foxglove's own `@foxglove/ws-protocol` 0.8
/// `FoxgloveClient` (Node, over `ws`, schemas decoded by protobufjs from the
/// advertised descriptor set) subscribes to `/iar/position` and sees 200 samples in
/// order, none missing but what the DAS itself lost meanwhile (GetStatus's
/// gap_samples_total), no capability and the six channels; offering only the old subprotocol
/// name it is refused (400). Needs node and
/// `IAR_FOXGLOVE_NODE_MODULES` (see tests/ecosystem/foxglove_node_client.js).
#[test]
#[ignore]
fn a_node_ws_protocol_client_reads_the_position_batches() {
    let modules = std::env::var("IAR_FOXGLOVE_NODE_MODULES").expect(
        "IAR_FOXGLOVE_NODE_MODULES: a node_modules with @foxglove/ws-protocol, ws, protobufjs",
    );
    let d = shared();
    let url = rt().block_on(d.foxglove_url());
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/ecosystem/foxglove_node_client.js"
    );
    let run = |protocol: &str| -> Value {
        let out = std::process::Command::new("node")
            .arg(script)
            .args([url.as_str(), protocol])
            .env("NODE_PATH", &modules)
            .output()
            .unwrap();
        let text = String::from_utf8_lossy(&out.stdout);
        serde_json::from_str(text.trim())
            .unwrap_or_else(|e| panic!("{e}: {text} {}", String::from_utf8_lossy(&out.stderr)))
    };
    let das_gaps = || rt().block_on(async { system(&d.channel().await).await.gap_samples_total });
    let before = das_gaps();
    let v = run(SUBPROTOCOL);
    let das_lost = das_gaps() - before;
    let n = v["samples"].as_u64().unwrap();
    let span = v["last"].as_u64().unwrap() - v["first"].as_u64().unwrap() + 1;
    assert!(n >= 200, "{v}");
    assert_eq!(v["increasing"], true, "{v}");
    assert_eq!(v["gap_count"], 0, "{v}");
    assert!(
        span - n <= das_lost,
        "{} missing, the DAS lost {das_lost}: {v}",
        span - n
    );
    assert_eq!(v["capabilities"], json!([]), "{v}");
    assert_eq!(v["topics"].as_array().unwrap().len(), EXPECTED.len(), "{v}");
    let v = run("foxglove.websocket.v1");
    assert_eq!(v["refused"], 400, "{v}");
}
