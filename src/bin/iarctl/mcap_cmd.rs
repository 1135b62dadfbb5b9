//! `iarctl mcap info FILE`: what the Go CLI's `mcap info` prints — channels, message
//! counts, time range — for users without it, read leniently (a flight recording cut
//! by a kill -9 shows what is before the cut, and says where it was cut).
//! `iarctl record --mcap FILE [--seconds S]`: the daemon's channels through its
//! streams into one MCAP file (`mcap_log::McapSink`, as the flight recorder writes).

use super::Failure;
use clap::Subcommand;
use iar::feed::Channel;
use iar::grpc::pb;
use prost::Message as _;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(Subcommand)]
pub(crate) enum McapCommand {
    /// Channels, message counts, samples and time range of an MCAP file.
    Info { file: PathBuf },
}

pub(crate) fn run(c: McapCommand) -> Result<(), Failure> {
    match c {
        McapCommand::Info { file } => info(&file),
    }
}

fn info(file: &std::path::Path) -> Result<(), Failure> {
    let i = iar::mcap_log::read::info(file).map_err(|e| Failure::Other(e.into()))?;
    let mut o = std::io::stdout().lock();
    writeln!(o, "file: {}", file.display())?;
    writeln!(o, "bytes: {}", i.bytes)?;
    writeln!(o, "messages: {}", i.messages)?;
    if let (Some(s), Some(e)) = (i.start_ns, i.end_ns) {
        let t = |ns: u64| {
            humantime::format_rfc3339_nanos(
                std::time::UNIX_EPOCH + std::time::Duration::from_nanos(ns),
            )
        };
        writeln!(o, "start: {}", t(s))?;
        writeln!(o, "end: {}", t(e))?;
        writeln!(o, "duration_s: {:.3}", (e - s) as f64 * 1e-9)?;
    }
    match &i.summary_chunks {
        Some((n, comp)) => writeln!(o, "chunks: {n} ({})", comp.join(", "))?,
        None => writeln!(o, "chunks: no summary (the file was not finished)")?,
    }
    writeln!(o, "channels:")?;
    for (topic, c) in &i.channels {
        write!(o, "  {topic:<18} {:>9} msgs  {}", c.messages, c.schema)?;
        if c.samples > 0 || c.gap_samples > 0 {
            write!(o, "  samples {} gap {}", c.samples, c.gap_samples)?;
        }
        writeln!(o)?;
    }
    if let Some(cut) = &i.cut {
        writeln!(o, "cut: {cut}")?;
    }
    Ok(())
}

/// How often `record --mcap` reads the table's status (written when it changed) and
/// the daemon's status (written every time).
const TABLE_POLL: Duration = Duration::from_millis(100);
const STATUS_POLL: Duration = Duration::from_secs(1);
/// Samples a pushed batch holds at most.
const BATCH_SAMPLES: u32 = 50;

fn now_unix_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// `iarctl record --mcap FILE [--seconds S]`: StreamPosition and StreamDasSamples
/// (lossless pushes: what this client misses is in their gap counts), GetStatus each
/// second and GetTableStatus every 100 ms (written on change), until `seconds` or
/// Ctrl-C; then the file is finished (summary, footer). Log times: a position batch's
/// last sample's wall time, else when the message was received. Experiment events
/// have no gRPC stream outside the set's own caller: not recorded here (the flight
/// recorder has them).
pub(crate) fn record(
    c: super::client::Conn,
    file: &Path,
    seconds: Option<f64>,
) -> Result<(), Failure> {
    use pb::position_service_client::PositionServiceClient;
    use pb::system_service_client::SystemServiceClient;
    use pb::table_service_client::TableServiceClient;
    super::client::runtime()?.block_on(async {
        let ch = super::client::connect(&c).await?;
        let opts = pb::StreamPositionRequest {
            max_rate_hz: 0.0,
            batch_size: BATCH_SAMPLES,
            lag_policy: pb::LagPolicy::Lossless as i32,
        };
        let mut pos = PositionServiceClient::new(ch.clone())
            .stream_position(super::client::req(&c, opts.clone())?)
            .await?
            .into_inner();
        let mut das = PositionServiceClient::new(ch.clone())
            .stream_das_samples(super::client::req(&c, opts)?)
            .await?
            .into_inner();
        let mut system = SystemServiceClient::new(ch.clone());
        let mut table = TableServiceClient::new(ch);
        let f = std::fs::File::create(file)
            .map_err(|e| Failure::Other(anyhow::anyhow!("{}: {e}", file.display())))?;
        let mcap_err = |e: mcap::McapError| Failure::Other(anyhow::anyhow!("{}: {e}", file.display()));
        let mut sink = iar::mcap_log::McapSink::new(f, iar::mcap_log::SinkOptions::default())
            .map_err(mcap_err)?;
        let until = async {
            match seconds {
                Some(s) => tokio::time::sleep(Duration::from_secs_f64(s)).await,
                None => {
                    let _ = tokio::signal::ctrl_c().await;
                }
            }
        };
        tokio::pin!(until);
        let mut status_tick = tokio::time::interval(STATUS_POLL);
        let mut table_tick = tokio::time::interval(TABLE_POLL);
        let mut last_table: Option<pb::TableStatus> = None;
        let (mut samples, mut das_samples, mut gaps) = (0u64, 0u64, 0u64);
        loop {
            tokio::select! {
                _ = &mut until => break,
                b = pos.message() => {
                    let Some(b) = b? else { break };
                    samples += b.samples.len() as u64;
                    gaps += b.gap_count;
                    let t = b.samples.last().map_or_else(now_unix_ns, |s| s.wall_time_unix_ns.max(0) as u64);
                    sink.write_raw(Channel::Position, t, &b.encode_to_vec()).map_err(mcap_err)?;
                }
                b = das.message() => {
                    let Some(b) = b? else { break };
                    das_samples += b.samples.len() as u64;
                    sink.write_raw(Channel::Das, now_unix_ns(), &b.encode_to_vec()).map_err(mcap_err)?;
                }
                _ = status_tick.tick() => {
                    let s = system.get_status(super::client::req(&c, pb::GetStatusRequest {})?).await?.into_inner();
                    sink.write_raw(Channel::Status, now_unix_ns(), &s.encode_to_vec()).map_err(mcap_err)?;
                }
                _ = table_tick.tick() => {
                    // A failed read (the link down) shows in the status.
                    if let Ok(t) = table.get_table_status(super::client::req(&c, pb::GetTableStatusRequest {})?).await {
                        let t = t.into_inner();
                        if last_table.as_ref() != Some(&t) {
                            sink.write_raw(Channel::Table, now_unix_ns(), &t.encode_to_vec()).map_err(mcap_err)?;
                            last_table = Some(t);
                        }
                    }
                }
            }
        }
        let messages = sink.messages;
        sink.finish().map_err(mcap_err)?;
        println!(
            "{}: {messages} messages, {samples} position samples, {das_samples} raw DAS samples, {gaps} samples missed (gap_count)",
            file.display()
        );
        Ok(())
    })
}
