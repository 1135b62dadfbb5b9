//! `iarctl zenoh …`: a subscriber, a querier and a liveliness watcher for the daemon's
//! Zenoh keys (`iar::zenoh_bus`), each decoding the `iar.v1` message its sample's
//! encoding schema names; and `iarctl bench zenoh`, Zenoh's fan-out beside gRPC's.

use crate::Failure;
use crate::bench_rt::{in_process_daemon, other, wait_ready};
use clap::{Args, Subcommand, ValueEnum};
use iar::bench::zenoh::{Fleet, SUBSCRIBED, Summary, Tally, cpu_seconds, unix_now_ns};
use iar::grpc::pb;
use prost::Message as _;
use std::time::{Duration, Instant};

#[derive(Subcommand)]
pub(crate) enum ZenohCommand {
    /// Subscribes to a key expression and prints one line per message (or, with
    /// --latency, a summary of the position samples: counts, gaps, latency).
    Sub(SubArgs),
    /// Queries a key (`<prefix>/position/latest`, `<prefix>/status`) and prints the
    /// reply; an error reply exits 1.
    Get(GetArgs),
    /// Watches a liveliness key: PUT when the daemon's token appears, DELETE when it
    /// goes.
    Alive(AliveArgs),
    /// The gRPC baseline of `bench zenoh`: a lossless StreamPosition from --addr,
    /// summarised as `sub --latency` summarises Zenoh.
    #[command(hide = true)]
    GrpcSub(GrpcSubArgs),
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum ModeArg {
    Client,
    Peer,
}

#[derive(Args)]
pub(crate) struct Target {
    /// Zenoh endpoint to connect to (the daemon's `[zenoh] listen`, or a router),
    /// e.g. tcp/127.0.0.1:7447; repeatable.
    #[arg(long, required = true)]
    connect: Vec<String>,
    /// This session's Zenoh mode.
    #[arg(long, value_enum, default_value = "client")]
    mode: ModeArg,
    /// Multicast scouting on (off: only --connect).
    #[arg(long)]
    scout: bool,
}

#[derive(Args)]
pub(crate) struct SubArgs {
    #[command(flatten)]
    target: Target,
    /// Key expression, e.g. iar/<host>/position or iar/<host>/** (default: this
    /// host's position key).
    #[arg(long)]
    key_expr: Option<String>,
    /// Stop after this many messages.
    #[arg(long)]
    count: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long, allow_hyphen_values = true, value_parser = crate::cli::positive)]
    seconds: Option<f64>,
    /// Print only the summary of the position samples (JSON on stdout, a line on
    /// stderr): samples, gap_count, sequence jumps, now − wall_time latency.
    #[arg(long)]
    latency: bool,
    /// Each message as `key<TAB>schema<TAB>payload hex` (for tools).
    #[arg(long)]
    hex: bool,
    /// Also stop when standard input ends (the bench's stop signal).
    #[arg(long, hide = true)]
    until_eof: bool,
}

#[derive(Args)]
pub(crate) struct GetArgs {
    #[command(flatten)]
    target: Target,
    /// The key to query.
    #[arg(value_name = "KEY")]
    key_expr: String,
    /// How long to wait for replies.
    #[arg(long, default_value = "5", allow_hyphen_values = true, value_parser = crate::cli::positive)]
    timeout_s: f64,
    #[arg(long)]
    hex: bool,
}

#[derive(Args)]
pub(crate) struct AliveArgs {
    #[command(flatten)]
    target: Target,
    /// The liveliness key (default: this host's prefix, iar/<host>).
    #[arg(long)]
    key_expr: Option<String>,
    /// Stop after this many seconds.
    #[arg(long, allow_hyphen_values = true, value_parser = crate::cli::positive)]
    seconds: Option<f64>,
    /// Stop after this many changes.
    #[arg(long)]
    count: Option<u64>,
}

#[derive(Args)]
pub(crate) struct GrpcSubArgs {
    #[arg(long, allow_hyphen_values = true, value_parser = crate::cli::positive)]
    seconds: Option<f64>,
    #[arg(long, hide = true)]
    until_eof: bool,
}

pub(crate) fn dispatch(conn: crate::client::Conn, c: ZenohCommand) -> Result<(), Failure> {
    let rt = crate::client::runtime()?;
    match c {
        ZenohCommand::Sub(a) => rt.block_on(sub(a)),
        ZenohCommand::Get(a) => rt.block_on(get(a)),
        ZenohCommand::Alive(a) => rt.block_on(alive(a)),
        ZenohCommand::GrpcSub(a) => rt.block_on(grpc_sub(conn, a)),
    }
}

fn zerr(what: &str, e: impl std::fmt::Display) -> Failure {
    Failure::Other(anyhow::anyhow!("zenoh: {what}: {e}"))
}

async fn open(t: &Target) -> Result<zenoh::Session, Failure> {
    for e in &t.connect {
        iar::daemon::config::check_endpoint("--connect", e)
            .map_err(|e| Failure::Usage(e.to_string()))?;
    }
    let mut c = zenoh::Config::default();
    let mode = match t.mode {
        ModeArg::Client => "client",
        ModeArg::Peer => "peer",
    };
    let json = serde_json::to_string(&t.connect).map_err(other)?;
    let mut set = |k: &str, v: &str| c.insert_json5(k, v).map_err(|e| zerr(k, e));
    set("mode", &format!("{mode:?}"))?;
    set("connect/endpoints", &json)?;
    set(
        "scouting/multicast/enabled",
        if t.scout { "true" } else { "false" },
    )?;
    if t.mode == ModeArg::Peer {
        set("listen/endpoints", "[]")?;
    }
    zenoh::open(c)
        .await
        .map_err(|e| zerr(&format!("no session to {}", t.connect.join(", ")), e))
}

/// The schema of a sample's encoding (`application/protobuf;<schema>`), or the
/// encoding's text.
fn schema_of(e: &zenoh::bytes::Encoding) -> String {
    let text = e.to_string();
    match text.split_once(';') {
        Some((_, schema)) => schema.to_string(),
        None => text,
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// One line for a message: its key, its schema and the decoded message.
fn line(key: &str, schema: &str, payload: &[u8]) -> String {
    fn d<M: prost::Message + Default + std::fmt::Debug>(p: &[u8]) -> String {
        match M::decode(p) {
            Ok(m) => format!("{m:?}"),
            Err(e) => format!("<undecodable: {e}>"),
        }
    }
    let body = match schema {
        "iar.v1.PositionBatch" => d::<pb::PositionBatch>(payload),
        "iar.v1.PositionSample" => d::<pb::PositionSample>(payload),
        "iar.v1.DasSampleBatch" => d::<pb::DasSampleBatch>(payload),
        "iar.v1.TableStatus" => d::<pb::TableStatus>(payload),
        "iar.v1.SystemStatus" => d::<pb::SystemStatus>(payload),
        "iar.v1.ExperimentEvent" => d::<pb::ExperimentEvent>(payload),
        _ => format!("{} bytes", payload.len()),
    };
    format!("{key} {schema} {body}")
}

fn print_sample(s: &zenoh::sample::Sample, as_hex: bool) {
    let schema = schema_of(s.encoding());
    let payload = s.payload().to_bytes();
    if as_hex {
        println!("{}\t{schema}\t{}", s.key_expr(), hex(&payload));
    } else {
        println!("{}", line(s.key_expr().as_str(), &schema, &payload));
    }
}

/// Resolves when standard input ends (never when `enabled` is false).
fn stdin_eof(enabled: bool) -> tokio::sync::oneshot::Receiver<()> {
    let (tx, rx) = tokio::sync::oneshot::channel();
    if enabled {
        std::thread::spawn(move || {
            let _ = std::io::copy(&mut std::io::stdin(), &mut std::io::sink());
            let _ = tx.send(());
        });
    } else {
        std::mem::forget(tx);
    }
    rx
}

async fn until(deadline: Option<Instant>) {
    match deadline {
        Some(d) => tokio::time::sleep_until(d.into()).await,
        None => std::future::pending().await,
    }
}

fn report(t: &Tally) -> Result<(), Failure> {
    let s = &t.s;
    eprintln!(
        "{} samples in {} messages, gap_count {}, sequence jumps {}, latency p50 {} µs, p99 {} µs, max {} µs",
        s.samples,
        s.batches,
        s.gap_count,
        s.jumps,
        s.quantile_us(0.5).unwrap_or(0),
        s.quantile_us(0.99).unwrap_or(0),
        s.quantile_us(1.0).unwrap_or(0),
    );
    println!("{}", serde_json::to_string(s).map_err(other)?);
    Ok(())
}

async fn sub(a: SubArgs) -> Result<(), Failure> {
    let session = open(&a.target).await?;
    let key = a
        .key_expr
        .clone()
        .unwrap_or_else(|| format!("{}/position", iar::daemon::config::default_key_prefix()));
    let sub = session
        .declare_subscriber(&key)
        .await
        .map_err(|e| Failure::Usage(format!("invalid value '{key}' for '--key-expr': {e}")))?;
    eprintln!("{SUBSCRIBED}");
    let deadline = a
        .seconds
        .map(|s| Instant::now() + Duration::from_secs_f64(s));
    let mut eof = stdin_eof(a.until_eof);
    let mut tally = Tally::default();
    let mut n = 0u64;
    loop {
        tokio::select! {
            r = sub.recv_async() => {
                let Ok(s) = r else { break };
                let now = unix_now_ns();
                if a.latency {
                    if schema_of(s.encoding()) == "iar.v1.PositionBatch" {
                        match pb::PositionBatch::decode(&*s.payload().to_bytes()) {
                            Ok(b) => tally.batch(&b, now),
                            Err(e) => eprintln!("{}: undecodable PositionBatch: {e}", s.key_expr()),
                        }
                    }
                } else {
                    print_sample(&s, a.hex);
                }
                n += 1;
                if a.count.is_some_and(|c| n >= c) {
                    break;
                }
            }
            _ = until(deadline) => break,
            _ = &mut eof => break,
        }
    }
    if a.latency {
        report(&tally)?;
    }
    let _ = session.close().await;
    Ok(())
}

async fn get(a: GetArgs) -> Result<(), Failure> {
    let session = open(&a.target).await?;
    let replies = session
        .get(&a.key_expr)
        .timeout(Duration::from_secs_f64(a.timeout_s))
        .await
        .map_err(|e| Failure::Usage(format!("invalid value '{}' for 'KEY': {e}", a.key_expr)))?;
    let (mut answered, mut error) = (0, None);
    while let Ok(r) = replies.recv_async().await {
        answered += 1;
        match r.result() {
            Ok(s) => print_sample(s, a.hex),
            Err(e) => {
                let text = String::from_utf8_lossy(&e.payload().to_bytes()).into_owned();
                println!("{} error {text}", a.key_expr);
                error = Some(text);
            }
        }
    }
    let _ = session.close().await;
    match (answered, error) {
        (0, _) => Err(other(format!(
            "no reply for {} within {} s",
            a.key_expr, a.timeout_s
        ))),
        (_, Some(e)) => Err(other(format!("{} replied with an error: {e}", a.key_expr))),
        _ => Ok(()),
    }
}

async fn alive(a: AliveArgs) -> Result<(), Failure> {
    let session = open(&a.target).await?;
    let key = a
        .key_expr
        .clone()
        .unwrap_or_else(iar::daemon::config::default_key_prefix);
    let sub = session
        .liveliness()
        .declare_subscriber(&key)
        .history(true)
        .await
        .map_err(|e| Failure::Usage(format!("invalid value '{key}' for '--key-expr': {e}")))?;
    eprintln!("{SUBSCRIBED}");
    let deadline = a
        .seconds
        .map(|s| Instant::now() + Duration::from_secs_f64(s));
    let mut n = 0u64;
    loop {
        tokio::select! {
            r = sub.recv_async() => {
                let Ok(s) = r else { break };
                let kind = match s.kind() {
                    zenoh::sample::SampleKind::Put => "PUT",
                    zenoh::sample::SampleKind::Delete => "DELETE",
                };
                println!("{kind} {}", s.key_expr());
                n += 1;
                if a.count.is_some_and(|c| n >= c) {
                    break;
                }
            }
            _ = until(deadline) => break,
        }
    }
    let _ = session.close().await;
    Ok(())
}

async fn grpc_sub(conn: crate::client::Conn, a: GrpcSubArgs) -> Result<(), Failure> {
    let ch = crate::client::connect(&conn).await?;
    let mut s = pb::position_service_client::PositionServiceClient::new(ch)
        .stream_position(pb::StreamPositionRequest {
            lag_policy: pb::LagPolicy::Lossless as i32,
            ..Default::default()
        })
        .await
        .map_err(|e| other(format!("StreamPosition: {e}")))?
        .into_inner();
    eprintln!("{SUBSCRIBED}");
    let deadline = a
        .seconds
        .map(|s| Instant::now() + Duration::from_secs_f64(s));
    let mut eof = stdin_eof(a.until_eof);
    let mut tally = Tally::default();
    loop {
        tokio::select! {
            m = s.message() => match m {
                Ok(Some(b)) => tally.batch(&b, unix_now_ns()),
                _ => break,
            },
            _ = until(deadline) => break,
            _ = &mut eof => break,
        }
    }
    report(&tally)
}

/// `iarctl bench zenoh`: an in-process daemon at `rate_hz` (modern DAS) publishing on
/// Zenoh (peer, listening on loopback); for each N, N `zenoh sub --latency` processes
/// and then N gRPC stream processes over one window of `seconds`, beside the daemon's
/// CPU with no subscriber, measured first in the same run.
pub(crate) fn bench(
    subscribers: Vec<u32>,
    seconds: f64,
    rate_hz: f64,
    router: Option<String>,
) -> Result<(), Failure> {
    // A subscriber process that ends leaves a socket the daemon's next write finds
    // closed: with SIGPIPE at its default (main sets it, for `| head`) that would kill
    // the bench. Blocked here, before any thread starts, every thread inherits it.
    // SAFETY: sigset operations on a local set, then this thread's own mask.
    unsafe {
        let mut set: libc::sigset_t = std::mem::zeroed();
        libc::sigemptyset(&mut set);
        libc::sigaddset(&mut set, libc::SIGPIPE);
        libc::pthread_sigmask(libc::SIG_BLOCK, &set, std::ptr::null_mut());
    }
    if let Some(r) = &router {
        iar::daemon::config::check_endpoint("--router", r)
            .map_err(|e| Failure::Usage(e.to_string()))?;
    }
    let state = std::env::temp_dir().join(format!("iar-bench-zenoh-{}", std::process::id()));
    let prefix = "iar/bench";
    let (endpoint, zenoh) = match &router {
        Some(r) => (
            r.clone(),
            format!("mode = \"client\"\nconnect = [\"{r}\"]\n"),
        ),
        None => {
            let zport = std::net::TcpListener::bind("127.0.0.1:0")
                .and_then(|l| l.local_addr())
                .map_err(other)?
                .port();
            let e = format!("tcp/127.0.0.1:{zport}");
            (e.clone(), format!("listen = [\"{e}\"]\n"))
        }
    };
    let text = format!(
        "listen = \"127.0.0.1:0\"\nstate_dir = {state:?}\n[das]\nprofile = \"modern\"\nrate_hz = {rate_hz}\n[stream]\nbuffer_samples = 65536\n[rt]\npriority = 80\n[zenoh]\nenabled = true\n{zenoh}key_prefix = \"{prefix}\"\n"
    );
    let (addr, shutdown, daemon) = in_process_daemon(&text)?;
    let url = format!("http://{addr}");
    let rt = crate::client::runtime()?;
    let result = (|| -> Result<(), Failure> {
        rt.block_on(wait_ready(&url, &daemon))?;
        let exe = std::env::current_exe().map_err(other)?;
        let window = Duration::from_secs_f64(seconds);
        let cpu_over = |window: Duration| -> Result<f64, Failure> {
            let c0 = cpu_seconds().ok_or_else(|| other("no /proc/self/stat"))?;
            let t0 = Instant::now();
            std::thread::sleep(window);
            let c1 = cpu_seconds().ok_or_else(|| other("no /proc/self/stat"))?;
            Ok((c1 - c0) / t0.elapsed().as_secs_f64())
        };
        std::thread::sleep(Duration::from_secs(1));
        let idle = cpu_over(window)?;
        println!(
            "zenoh fan-out at {rate_hz} Hz (modern DAS), window {seconds} s per row; the daemon in this process, its CPU from /proc/self/stat; {}",
            match &router {
                Some(r) => format!("the daemon a client of the router at {r}, the subscribers too"),
                None => format!(
                    "the daemon a peer listening on {endpoint}, the subscribers its clients"
                ),
            }
        );
        println!(
            "baseline, 0 subscribers: daemon CPU {:.1} % of one core",
            idle * 100.0
        );
        println!(
            "{:>5} {:>4} {:>9} {:>10} {:>9} {:>9} {:>9} {:>8} {:>9} {:>12}",
            "via",
            "N",
            "reported",
            "samples",
            "p50 µs",
            "p99 µs",
            "max µs",
            "loss %",
            "CPU %",
            "CPU/sub %"
        );
        for &n in &subscribers {
            for via in ["zenoh", "grpc"] {
                let fleet = Fleet::spawn(n as usize, || {
                    let mut c = std::process::Command::new(&exe);
                    if via == "zenoh" {
                        c.args([
                            "zenoh",
                            "sub",
                            "--connect",
                            &endpoint,
                            "--key-expr",
                            &format!("{prefix}/position"),
                            "--latency",
                            "--until-eof",
                        ]);
                    } else {
                        c.args(["--addr", &url, "zenoh", "grpc-sub", "--until-eof"]);
                    }
                    c
                })
                .map_err(other)?;
                let up = fleet.wait_subscribed(Duration::from_secs(30 + u64::from(n)));
                std::thread::sleep(Duration::from_secs(1));
                let cpu = cpu_over(window)?;
                let seen = fleet.finish();
                let reported = seen.iter().filter(|s| s.is_some()).count();
                let mut all = Summary::default();
                for s in seen.iter().flatten() {
                    all.absorb(s);
                }
                let missing = all.jumps;
                let loss = 100.0 * missing as f64 / (all.samples + missing).max(1) as f64;
                let q = |p| all.quantile_us(p).map_or("-".into(), |v| v.to_string());
                println!(
                    "{via:>5} {n:>4} {:>9} {:>10} {:>9} {:>9} {:>9} {loss:>8.3} {:>9.1} {:>12.2}",
                    format!("{reported}/{up}"),
                    all.samples,
                    q(0.5),
                    q(0.99),
                    q(1.0),
                    cpu * 100.0,
                    (cpu - idle) * 100.0 / f64::from(n.max(1)),
                );
                if all.gap_count > 0 {
                    println!(
                        "      ({} of the missing samples were counted by the daemon in gap_count)",
                        all.gap_count
                    );
                }
            }
        }
        Ok(())
    })();
    shutdown.cancel();
    let _ = daemon.join();
    let _ = std::fs::remove_dir_all(&state);
    result
}
