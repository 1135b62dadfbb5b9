//! The zenoh_bus part of the ecosystem tests (issue 21): the daemon in-process on the
//! simulated lab publishing on Zenoh (peer, listening on a free loopback port,
//! multicast scouting off); subscribers, queriers and liveliness watchers are `iarctl
//! zenoh` processes, each a separate Zenoh session; gRPC is the reference.

use crate::common::{lossless_stream, system};
use iar::daemon::config::RawConfig;
use iar::grpc::pb;
use prost::Message as _;
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};
use tokio_util::sync::CancellationToken;
use tonic::transport::Channel;

const PREFIX: &str = "iar/test";

struct Daemon {
    addr: SocketAddr,
    endpoint: String,
    shutdown: CancellationToken,
    done: std::sync::mpsc::Receiver<Result<(), String>>,
    _state: tempfile::TempDir,
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The daemon with `[zenoh]` on, listening on a free loopback port, `extra` appended.
fn start(extra: &str) -> Daemon {
    start_with(extra, "")
}

/// As `start`, `zenoh_extra` added to `[zenoh]`.
fn start_with(extra: &str, zenoh_extra: &str) -> Daemon {
    let state = tempfile::tempdir().unwrap();
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    // SCHED_FIFO where permitted, as tests/daemon.rs does (fewer DAS losses).
    let text = format!(
        "listen = \"127.0.0.1:0\"\nstate_dir = {:?}\n{extra}\n[rt]\npriority = 50\n[zenoh]\nenabled = true\nlisten = [\"{endpoint}\"]\nkey_prefix = \"{PREFIX}\"\nbatch_samples = 50\n{zenoh_extra}\n",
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
        let rt = iar::service::runtime(&cfg).unwrap().0;
        let r = rt.block_on(async move {
            let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
            addr_tx.send(listener.local_addr().unwrap()).unwrap();
            iar::service::run(cfg, listener, s).await
        });
        drop(rt);
        let _ = done_tx.send(r.map_err(|e| format!("{e:#}")));
    });
    let addr = addr_rx.recv_timeout(Duration::from_secs(10)).unwrap();
    let d = Daemon {
        addr,
        endpoint,
        shutdown,
        done,
        _state: state,
    };
    rt().block_on(async {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            if let Ok(mut c) =
                pb::position_service_client::PositionServiceClient::connect(d.url()).await
            {
                if c.get_position(pb::GetPositionRequest {}).await.is_ok() {
                    return;
                }
            }
            if let Ok(r) = d.done.try_recv() {
                panic!("the daemon ended before serving: {r:?}");
            }
            assert!(Instant::now() < deadline, "daemon did not come up");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    });
    d
}

impl Daemon {
    fn url(&self) -> String {
        format!("http://{}", self.addr)
    }
    async fn channel(&self) -> Channel {
        Channel::from_shared(self.url())
            .unwrap()
            .connect()
            .await
            .unwrap()
    }
    fn stop(self) {
        self.shutdown.cancel();
        let r = self
            .done
            .recv_timeout(Duration::from_secs(15))
            .expect("daemon stopped");
        r.expect("daemon ran cleanly");
    }
}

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

fn iarctl() -> Command {
    Command::new(env!("CARGO_BIN_EXE_iarctl"))
}

/// A running `iarctl zenoh …`, once it has said it is subscribed; its stdout lines
/// collected by a thread.
struct Proc {
    child: std::process::Child,
    lines: std::sync::mpsc::Receiver<String>,
}

fn spawn_subscribed(args: &[&str]) -> Proc {
    let mut child = iarctl()
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let (tx, lines) = std::sync::mpsc::channel();
    let out = child.stdout.take().unwrap();
    std::thread::spawn(move || {
        for l in BufReader::new(out).lines().map_while(Result::ok) {
            let _ = tx.send(l);
        }
    });
    let (ready_tx, ready) = std::sync::mpsc::channel();
    let err = child.stderr.take().unwrap();
    std::thread::spawn(move || {
        for l in BufReader::new(err).lines().map_while(Result::ok) {
            if l.trim() == iar::bench::zenoh::SUBSCRIBED {
                let _ = ready_tx.send(());
            } else {
                eprintln!("iarctl: {l}");
            }
        }
    });
    ready
        .recv_timeout(Duration::from_secs(20))
        .expect("the subscriber process subscribed");
    Proc { child, lines }
}

impl Proc {
    /// Every stdout line until the process ends (at most `timeout`).
    fn finish(mut self, timeout: Duration) -> (Vec<String>, std::process::ExitStatus) {
        let end = Instant::now() + timeout;
        loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                // The reader thread ends with the pipe.
                let mut lines = Vec::new();
                while let Ok(l) = self.lines.recv_timeout(Duration::from_millis(500)) {
                    lines.push(l);
                }
                return (lines, s);
            }
            if Instant::now() > end {
                let _ = self.child.kill();
                panic!("iarctl did not end within {timeout:?}");
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

fn unhex(s: &str) -> Vec<u8> {
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

/// `key<TAB>schema<TAB>hex` lines → (key, schema, payload).
fn parse_hex(lines: &[String]) -> Vec<(String, String, Vec<u8>)> {
    lines
        .iter()
        .map(|l| {
            let mut f = l.split('\t');
            let (k, s, h) = (f.next().unwrap(), f.next().unwrap(), f.next().unwrap());
            (k.to_string(), s.to_string(), unhex(h))
        })
        .collect()
}

/// The subscriber's samples are gRPC's samples, field by field, for the same
/// sequences; and every sequence in the window is accounted for:
/// received + gap_count + (sequences the DAS itself lost, absent from gRPC's lossless
/// stream too) = last − first + 1. Fails if the bus drops or alters a batch, or
/// publishes a conversion of its own.
#[test]
fn zenoh_samples_are_grpcs_with_every_sequence_accounted() {
    let d = start("");
    let stop = CancellationToken::new();
    let (grpc, ch) = rt().block_on(async {
        let ch = d.channel().await;
        let mut s = lossless_stream(&ch).await;
        let stop = stop.clone();
        let grpc = tokio::spawn(async move {
            let mut seen = BTreeMap::new();
            let mut gaps = 0;
            loop {
                tokio::select! {
                    m = s.message() => match m {
                        Ok(Some(b)) => {
                            gaps += b.gap_count;
                            for x in b.samples { seen.insert(x.sequence, x); }
                        }
                        _ => break,
                    },
                    _ = stop.cancelled() => break,
                }
            }
            (seen, gaps)
        });
        (grpc, ch)
    });
    let key = format!("{PREFIX}/position");
    let p = spawn_subscribed(&[
        "zenoh",
        "sub",
        "--connect",
        &d.endpoint,
        "--key-expr",
        &key,
        "--count",
        "300",
        "--hex",
    ]);
    let (lines, status) = p.finish(Duration::from_secs(30));
    assert!(status.success());
    // Let gRPC's stream catch up past the subscriber's last sample.
    std::thread::sleep(Duration::from_millis(300));
    stop.cancel();
    let (by_seq, grpc_gaps) = rt().block_on(grpc).unwrap();
    assert_eq!(grpc_gaps, 0, "the lossless reference stream lagged");
    let msgs = parse_hex(&lines);
    assert_eq!(msgs.len(), 300);
    let mut received = Vec::new();
    let mut gap_count = 0;
    for (k, schema, payload) in &msgs {
        assert_eq!(k, &key);
        assert_eq!(schema, "iar.v1.PositionBatch");
        let b = pb::PositionBatch::decode(payload.as_slice()).unwrap();
        assert!(
            !b.samples.is_empty() && b.samples.len() <= 50,
            "{}",
            b.samples.len()
        );
        gap_count += b.gap_count;
        received.extend(b.samples);
    }
    let (first, last) = (received[0].sequence, received.last().unwrap().sequence);
    assert!(
        by_seq.keys().next().is_some_and(|&f| f <= first)
            && by_seq.keys().last().is_some_and(|&l| l >= last),
        "gRPC's window covers the subscriber's"
    );
    // In order, each once.
    assert!(received.windows(2).all(|w| w[0].sequence < w[1].sequence));
    for x in &received {
        let g = by_seq
            .get(&x.sequence)
            .unwrap_or_else(|| panic!("sequence {} is not in gRPC's stream", x.sequence));
        assert_eq!(x, g, "sequence {}", x.sequence);
    }
    let das_lost = (first..=last).filter(|s| !by_seq.contains_key(s)).count() as u64;
    assert_eq!(
        received.len() as u64 + gap_count + das_lost,
        last - first + 1,
        "received {}, gap_count {gap_count}, lost by the DAS {das_lost}, window {first}..={last}",
        received.len()
    );
    drop(ch);
    d.stop();
}

/// The `latest` query answers a sample at least as new as one a subscriber saw just
/// before (PositionSample, GetPosition's message); the `status` query answers GetStatus's
/// message (the same DAS and rate as gRPC's).
#[test]
fn the_latest_and_status_queries_answer_what_grpc_answers() {
    let d = start_with("", "das = true");
    let key = format!("{PREFIX}/position");
    let p = spawn_subscribed(&[
        "zenoh",
        "sub",
        "--connect",
        &d.endpoint,
        "--key-expr",
        &key,
        "--count",
        "1",
        "--hex",
    ]);
    let (lines, _) = p.finish(Duration::from_secs(20));
    let seen = pb::PositionBatch::decode(parse_hex(&lines)[0].2.as_slice()).unwrap();
    let seen_seq = seen.samples.last().unwrap().sequence;
    let out = iarctl()
        .args([
            "zenoh",
            "get",
            "--connect",
            &d.endpoint,
            "--hex",
            &format!("{PREFIX}/position/latest"),
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let r = parse_hex(
        &String::from_utf8(out.stdout)
            .unwrap()
            .lines()
            .map(String::from)
            .collect::<Vec<_>>(),
    );
    assert_eq!(r.len(), 1);
    assert_eq!(r[0].1, "iar.v1.PositionSample");
    let latest = pb::PositionSample::decode(r[0].2.as_slice()).unwrap();
    assert!(
        latest.sequence >= seen_seq,
        "{} < {seen_seq}",
        latest.sequence
    );

    let out = iarctl()
        .args([
            "zenoh",
            "get",
            "--connect",
            &d.endpoint,
            "--hex",
            &format!("{PREFIX}/status"),
        ])
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    let r = parse_hex(
        &String::from_utf8(out.stdout)
            .unwrap()
            .lines()
            .map(String::from)
            .collect::<Vec<_>>(),
    );
    assert_eq!(r[0].1, "iar.v1.SystemStatus");
    let z = pb::SystemStatus::decode(r[0].2.as_slice()).unwrap();
    let g = rt().block_on(async { system(&d.channel().await).await });
    assert_eq!(
        (z.das_profile.as_str(), z.rate_hz),
        (g.das_profile.as_str(), g.rate_hz)
    );
    assert!(
        z.samples > 0 && z.samples <= g.samples,
        "{} vs {}",
        z.samples,
        g.samples
    );
    d.stop();
}

/// Where GetPosition is UNAVAILABLE (a sampler frozen past `safety.watchdog_s`), the
/// `latest` query gets an error reply with its reason and `iarctl zenoh get` exits 1.
#[test]
fn the_latest_query_replies_an_error_where_get_position_is_unavailable() {
    let d = start("[lab]\nfault_injection = true\n[safety]\nwatchdog_s = 0.1");
    let ch = rt().block_on(d.channel());
    rt().block_on(async {
        pb::lab_service_client::LabServiceClient::new(ch.clone())
            .inject_fault(pb::InjectFaultRequest {
                kind: "sampler-freeze".into(),
                duration_s: 4.0,
                bytes: vec![],
            })
            .await
            .unwrap();
        tokio::time::sleep(Duration::from_millis(500)).await;
    });
    let grpc = rt().block_on(async {
        pb::position_service_client::PositionServiceClient::new(ch.clone())
            .get_position(pb::GetPositionRequest {})
            .await
            .unwrap_err()
    });
    assert_eq!(grpc.code(), tonic::Code::Unavailable, "{grpc:?}");
    let out = iarctl()
        .args([
            "zenoh",
            "get",
            "--connect",
            &d.endpoint,
            &format!("{PREFIX}/position/latest"),
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stdout} {stderr}");
    // The reason is GetPosition's: the same text up to the measured age.
    let reason = grpc.message().split(" ms").next().unwrap();
    let reason = reason.trim_end_matches(|c: char| c.is_ascii_digit());
    assert!(
        stdout.contains(&format!("{PREFIX}/position/latest error {reason}")),
        "{stdout} / gRPC: {}",
        grpc.message()
    );
    assert!(stderr.contains("replied with an error"), "{stderr}");
    d.stop();
}

/// The liveliness token is there while the daemon serves, gone while it does not (the
/// table's serial line silent for 3 s), back after, and gone when the daemon stops;
/// the status is published on each change, NOT_SERVING then SERVING.
#[test]
fn the_token_follows_serving_and_the_status_is_published_on_change() {
    let d = start("[lab]\nfault_injection = true");
    let alive = spawn_subscribed(&[
        "zenoh",
        "alive",
        "--connect",
        &d.endpoint,
        "--key-expr",
        PREFIX,
        "--count",
        "4",
        "--seconds",
        "40",
    ]);
    let status_key = format!("{PREFIX}/status");
    let status = spawn_subscribed(&[
        "zenoh",
        "sub",
        "--connect",
        &d.endpoint,
        "--key-expr",
        &status_key,
        "--seconds",
        "9",
        "--hex",
    ]);
    let ch = rt().block_on(d.channel());
    rt().block_on(async {
        tokio::time::sleep(Duration::from_millis(300)).await;
        pb::lab_service_client::LabServiceClient::new(ch.clone())
            .inject_fault(pb::InjectFaultRequest {
                kind: "serial-silence".into(),
                duration_s: 3.0,
                bytes: vec![],
            })
            .await
            .unwrap();
    });
    let (lines, _) = status.finish(Duration::from_secs(30));
    let statuses: Vec<pb::SystemStatus> = parse_hex(&lines)
        .into_iter()
        .map(|(k, s, p)| {
            assert_eq!(
                (k.as_str(), s.as_str()),
                (status_key.as_str(), "iar.v1.SystemStatus")
            );
            pb::SystemStatus::decode(p.as_slice()).unwrap()
        })
        .collect();
    let down = statuses
        .iter()
        .position(|s| !s.not_serving.is_empty())
        .unwrap_or_else(|| panic!("no NOT_SERVING status among {}", statuses.len()));
    assert!(!statuses[down].table_link_up, "{:?}", statuses[down]);
    assert!(
        statuses[down..].iter().any(|s| s.not_serving.is_empty()),
        "SERVING again after the silence"
    );
    drop(ch);
    d.stop();
    let (lines, _) = alive.finish(Duration::from_secs(30));
    let key = PREFIX;
    assert_eq!(
        lines,
        vec![
            format!("PUT {key}"),
            format!("DELETE {key}"),
            format!("PUT {key}"),
            format!("DELETE {key}"),
        ]
    );
}

/// `iard` refuses a bad endpoint naming `zenoh.listen[0]` and the value (exit 2), and
/// a listen port already taken, naming `zenoh.listen` (exit 2).
#[test]
fn iard_refuses_a_bad_or_taken_zenoh_endpoint_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let run = |zenoh: &str| {
        let cfg = dir.path().join("iard.toml");
        std::fs::write(
            &cfg,
            format!(
                "listen = \"127.0.0.1:{}\"\nstate_dir = {:?}\n[zenoh]\nenabled = true\n{zenoh}\n",
                free_port(),
                dir.path().join("state")
            ),
        )
        .unwrap();
        let out = Command::new(env!("CARGO_BIN_EXE_iard"))
            .args(["--web-listen", ""])
            .arg("--config")
            .arg(&cfg)
            .env("IARD_LOG", "error")
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (code, err) = run("listen = [\"tcp/nonsense\"]");
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("zenoh.listen[0]") && err.contains("tcp/nonsense"),
        "{err}"
    );
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let (code, err) = run(&format!("listen = [\"tcp/127.0.0.1:{port}\"]"));
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("zenoh.listen") && err.contains(&format!("tcp/127.0.0.1:{port}")),
        "{err}"
    );
    drop(taken);
}

/// A 1-run live set's events under `<prefix>/experiment/<set id>`: started, the run,
/// the summary, ended; the run and the summary equal what the gRPC caller got, field
/// by field, and the ended set is the one GetExperiment returns.
#[test]
fn a_sets_events_are_published_under_its_id() {
    let d = start("");
    let sub = spawn_subscribed(&[
        "zenoh",
        "sub",
        "--connect",
        &d.endpoint,
        "--key-expr",
        &format!("{PREFIX}/experiment/**"),
        "--count",
        "4",
        "--seconds",
        "150",
        "--hex",
    ]);
    let ch = rt().block_on(d.channel());
    let grpc: Vec<pb::ExperimentEvent> = rt().block_on(async {
        let mut s = pb::experiment_service_client::ExperimentServiceClient::new(ch.clone())
            .start_experiment(pb::StartExperimentRequest {
                scheme: 1,
                runs: 1,
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        let mut v = Vec::new();
        while let Some(e) = s.message().await.unwrap() {
            v.push(e);
        }
        v
    });
    let (lines, status) = sub.finish(Duration::from_secs(160));
    assert!(status.success());
    use pb::experiment_event::Event;
    let set_id = grpc[0].set_id;
    let z: Vec<pb::ExperimentEvent> = parse_hex(&lines)
        .into_iter()
        .map(|(k, s, p)| {
            assert_eq!(k, format!("{PREFIX}/experiment/{set_id}"));
            assert_eq!(s, "iar.v1.ExperimentEvent");
            pb::ExperimentEvent::decode(p.as_slice()).unwrap()
        })
        .collect();
    assert_eq!(z.len(), 4, "{z:?}");
    assert!(z.iter().all(|e| e.set_id == set_id));
    assert!(matches!(z[0].event, Some(Event::Started(_))), "{:?}", z[0]);
    let run = |v: &[pb::ExperimentEvent]| {
        v.iter()
            .find_map(|e| match &e.event {
                Some(Event::Run(r)) => Some(r.clone()),
                _ => None,
            })
            .unwrap()
    };
    let summary = |v: &[pb::ExperimentEvent]| {
        v.iter()
            .find_map(|e| match &e.event {
                Some(Event::Summary(r)) => Some(r.clone()),
                _ => None,
            })
            .unwrap()
    };
    assert_eq!(run(&z), run(&grpc));
    assert_eq!(summary(&z), summary(&grpc));
    let Some(Event::Ended(ended)) = &z[3].event else {
        panic!("{:?}", z[3]);
    };
    let stored = rt().block_on(async {
        pb::experiment_service_client::ExperimentServiceClient::new(ch.clone())
            .get_experiment(pb::GetExperimentRequest { id: set_id })
            .await
            .unwrap()
            .into_inner()
    });
    assert_eq!(
        Some(ended),
        stored.set.as_ref(),
        "the ended set is the stored one"
    );
    drop(ch);
    d.stop();
}

/// `python3` with the independent clients' modules (eclipse-zenoh, protobuf, mcap,
/// mcap-protobuf-support), which `.ci/run` installs; these tests are `#[ignore]`d so
/// that `cargo test --locked` needs no Python packages, and `.ci/run` runs them.
pub(crate) fn python_client(script: &str) -> Command {
    let mut c = Command::new("python3");
    c.arg(format!(
        "{}/tests/clients/{script}",
        env!("CARGO_MANIFEST_DIR")
    ));
    c
}

/// The iar.v1 descriptor set in a file, for a client that decodes against it.
pub(crate) fn descriptor_file(dir: &std::path::Path) -> std::path::PathBuf {
    let p = dir.join("iar_v1.fds");
    std::fs::write(&p, iar::feed::descriptor_set()).unwrap();
    p
}

/// A second, independent Zenoh implementation (Python's eclipse-zenoh, a client
/// session) subscribes to the position and queries the latest sample, decoding each
/// against the schema its encoding names from the descriptor set alone: every
/// message is a `PositionBatch` whose sequences rise one at a time within a batch
/// (the DAS's own losses show between batches, never inside one, as a batch is
/// consecutive estimates), and the latest reply is a `PositionSample` no older than
/// the subscription's last.
#[test]
#[ignore = "needs Python's eclipse-zenoh and protobuf (.ci/run installs them)"]
fn a_python_zenoh_client_decodes_the_position_and_the_latest_sample() {
    let d = start("");
    let dir = tempfile::tempdir().unwrap();
    let fds = descriptor_file(dir.path());
    let out = python_client("zenoh_sub.py")
        .args([
            "--connect",
            &d.endpoint,
            "--key",
            &format!("{PREFIX}/position"),
        ])
        .args([
            "--fds",
            fds.to_str().unwrap(),
            "--count",
            "20",
            "--seconds",
            "30",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let lines: Vec<serde_json::Value> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let msgs: Vec<&serde_json::Value> = lines.iter().filter(|v| v.get("msg").is_some()).collect();
    assert_eq!(msgs.len(), 20, "{lines:?}");
    let mut last_seq = 0u64;
    for m in &msgs {
        assert_eq!(m["schema"], "iar.v1.PositionBatch");
        assert_eq!(m["key"], format!("{PREFIX}/position"));
        let samples = m["msg"]["samples"].as_array().unwrap();
        // proto3 JSON writes uint64 as a string, and leaves 0 out.
        let seq = |s: &serde_json::Value| -> u64 {
            s.get("sequence")
                .map_or(0, |v| v.as_str().unwrap().parse().unwrap())
        };
        for w in samples.windows(2) {
            assert_eq!(seq(&w[1]), seq(&w[0]) + 1, "{m}");
        }
        let first = seq(&samples[0]);
        assert!(
            first > last_seq || last_seq == 0,
            "sequences rise across batches: {m}"
        );
        last_seq = seq(samples.last().unwrap());
        for s in samples {
            assert!(s["position_sigma_in"].as_f64().unwrap() > 0.0, "{s}");
        }
    }
    let out = python_client("zenoh_sub.py")
        .args([
            "--connect",
            &d.endpoint,
            "--key",
            &format!("{PREFIX}/position/latest"),
        ])
        .args(["--fds", fds.to_str().unwrap(), "--get", "--seconds", "10"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let reply: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap();
    assert_eq!(reply["schema"], "iar.v1.PositionSample", "{reply}");
    let latest: u64 = reply["ok"]["sequence"].as_str().unwrap().parse().unwrap();
    assert!(latest >= last_seq, "latest {latest} older than {last_seq}");
    d.stop();
}
