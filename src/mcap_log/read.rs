//! Reading MCAP files of the daemon's channels back: every message with its channel
//! and schema, strictly (a cut or corrupt file is an error naming the file and the
//! record) or leniently (everything before the cut, and what cut it — a kill -9'd
//! flight recording); a file's `/iar/das` channel as a replayable recording; and the
//! summary `iarctl mcap info` prints.

use super::channel_of;
use crate::das::replay::ReplayDas;
use crate::das::{DasError, DasErrorKind};
use crate::feed::{self, Channel};
use crate::grpc::pb;
use std::collections::BTreeMap;
use std::path::Path;

/// What went wrong reading a file: the file, where, and what.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{path}: {message}")]
pub struct ReadError {
    pub path: String,
    pub message: String,
}

fn read_err(path: &Path, message: impl Into<String>) -> ReadError {
    ReadError {
        path: crate::shown_path(path),
        message: message.into(),
    }
}

/// Whether bytes start as an MCAP file does.
pub fn is_mcap(head: &[u8]) -> bool {
    head.starts_with(mcap::MAGIC)
}

/// Whether a file starts as an MCAP file does (an unreadable one: no).
pub fn is_mcap_file(path: &Path) -> bool {
    use std::io::Read;
    let mut head = [0u8; 8];
    std::fs::File::open(path)
        .and_then(|mut f| f.read_exact(&mut head))
        .is_ok()
        && is_mcap(&head)
}

/// The whole file (MCAP readers work on a mapped or loaded file).
pub fn load(path: &Path) -> Result<Vec<u8>, ReadError> {
    let bytes = std::fs::read(path).map_err(|e| read_err(path, e.to_string()))?;
    if !is_mcap(&bytes) {
        return Err(read_err(
            path,
            "not an MCAP file (no MCAP magic at offset 0)",
        ));
    }
    Ok(bytes)
}

/// One message as read.
pub struct Read<'a> {
    /// Our channel, when the topic is one of ours.
    pub channel: Option<Channel>,
    pub message: &'a mcap::Message<'static>,
}

/// How a linear read ended.
#[derive(Debug, Clone, PartialEq)]
pub struct ReadEnd {
    pub messages: u64,
    /// Leniently read: what stopped the read before the file's end (a cut chunk).
    pub cut: Option<String>,
}

/// Every message in file order, each handed to `f` (which may refuse it: that error
/// ends the read, naming the message). `lenient`: a record that cannot be read ends
/// the read without error (`ReadEnd::cut` says why); else it is an error naming the
/// file and the message after which it came.
pub fn messages(
    path: &Path,
    bytes: &[u8],
    lenient: bool,
    mut f: impl FnMut(Read<'_>) -> Result<(), String>,
) -> Result<ReadEnd, ReadError> {
    // Strict: the end magic is required (a file cut at a record boundary would
    // otherwise read as a shorter complete one).
    let opts = if lenient {
        mcap::read::Options::IgnoreEndMagic | mcap::read::Options::ValidateChunkCrcs
    } else {
        mcap::read::Options::ValidateChunkCrcs.into()
    };
    let stream = mcap::MessageStream::new_with_options(bytes, opts)
        .map_err(|e| read_err(path, format!("at its start: {e}")))?;
    let mut n = 0u64;
    for m in stream {
        match m {
            Ok(m) => {
                n += 1;
                let channel = channel_of(&m.channel.topic);
                f(Read {
                    channel,
                    message: &m,
                })
                .map_err(|e| {
                    read_err(
                        path,
                        format!(
                            "message {n} (topic {}, log time {} ns): {e}",
                            m.channel.topic, m.log_time
                        ),
                    )
                })?;
            }
            Err(e) => {
                let why = format!("the record after message {n}: {e}");
                if lenient {
                    return Ok(ReadEnd {
                        messages: n,
                        cut: Some(why),
                    });
                }
                return Err(read_err(path, why));
            }
        }
    }
    let cut = mcap::read::footer(bytes).err().map(|e| {
        format!("the file was not finished ({e}): read up to message {n}, the last complete chunk")
    });
    Ok(ReadEnd { messages: n, cut })
}

/// A message's schema: ours, by the name its channel's message has.
pub fn check_schema(channel: Channel, m: &mcap::Message<'_>) -> Result<(), String> {
    let Some(s) = m.channel.schema.as_ref() else {
        return Err("the channel has no schema".into());
    };
    if s.name != channel.schema_name() || s.encoding != feed::SCHEMA_ENCODING {
        return Err(format!(
            "schema {:?} ({:?}): expected {:?} ({:?})",
            s.name,
            s.encoding,
            channel.schema_name(),
            feed::SCHEMA_ENCODING
        ));
    }
    if m.channel.message_encoding != feed::MESSAGE_ENCODING {
        return Err(format!(
            "message encoding {:?}: expected {:?}",
            m.channel.message_encoding,
            feed::MESSAGE_ENCODING
        ));
    }
    Ok(())
}

/// The raw DAS samples of a file's `/iar/das` channel as a recording `ReplayDas`
/// replays through the same code path as a CSV recording: the samples are written as
/// that CSV (shortest round-trip `f64`s, so bit for bit) and read back by
/// `ReplayDas::from_reader`.
///
/// Refused, before any sample is replayed, with the file and the place named: a file
/// that is not a complete, readable MCAP (strict reading; `iarctl mcap info` reads a
/// cut one leniently), a `/iar/das` message that does not decode as its schema, a
/// file without DAS samples, and a DAS set-up (rate, range, …) that changes inside
/// the file (named by the first sample index under the new set-up: replay one set-up
/// at a time). Lost samples (an index jump, the batch's `gap_count`) stay what they
/// are in a CSV recording: an index jump, counted as a gap by the replay.
pub fn das_recording(path: &Path) -> Result<ReplayDas, DasError> {
    let corrupt = |e: ReadError| DasError::new(DasErrorKind::Corrupt, e.to_string());
    let bytes = load(path).map_err(corrupt)?;
    let mut setup: Option<pb::DasSetup> = None;
    let mut samples: Vec<pb::DasSample> = Vec::new();
    messages(path, &bytes, false, |r| {
        if r.channel != Some(Channel::Das) {
            return Ok(());
        }
        check_schema(Channel::Das, r.message)?;
        use prost::Message as _;
        let b = pb::DasSampleBatch::decode(&r.message.data[..])
            .map_err(|e| format!("not a DasSampleBatch: {e}"))?;
        let Some(s) = b.setup else {
            return Err("a DasSampleBatch without its DasSetup".into());
        };
        match &setup {
            None => setup = Some(s),
            Some(first) if *first != s => {
                return Err(format!(
                    "the DAS set-up changes at sample index {} (rate_hz {} → {}, range_g {} → {}, profile {:?} → {:?}): replay one set-up at a time",
                    b.samples.first().map_or(0, |x| x.index),
                    first.rate_hz,
                    s.rate_hz,
                    first.range_g,
                    s.range_g,
                    first.profile,
                    s.profile
                ));
            }
            Some(_) => {}
        }
        samples.extend(b.samples);
        Ok(())
    })
    .map_err(corrupt)?;
    let Some(setup) = setup else {
        return Err(DasError::new(
            DasErrorKind::Corrupt,
            format!(
                "{}: no raw DAS samples (no {} messages)",
                crate::shown_path(path),
                super::topic(Channel::Das)
            ),
        ));
    };
    let info = crate::grpc::convert::das_info(&setup);
    let io = |e: std::io::Error| {
        DasError::new(
            DasErrorKind::Corrupt,
            format!("{}: {e}", crate::shown_path(path)),
        )
    };
    let mut csv = Vec::with_capacity(samples.len() * 48 + 512);
    let mut w = crate::das::record::Writer::with_header(
        &mut csv,
        crate::das::record::Format::Csv,
        &info,
        &[("source", "mcap".to_string())],
    )
    .map_err(io)?;
    for s in &samples {
        w.write(&crate::das::Sample {
            index: s.index,
            time_s: s.time_s,
            volts: s.volts,
            accel_g: s.accel_g,
            saturated: s.saturated,
        })
        .map_err(io)?;
    }
    w.finish().map_err(io)?;
    drop(samples);
    ReplayDas::from_reader(path, std::io::Cursor::new(csv), None, 5.0)
}

/// One channel's figures in [`Info`].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ChannelInfo {
    pub schema: String,
    pub messages: u64,
    /// Decoded: for position and DAS batches, the samples they hold.
    pub samples: u64,
    /// The batches' `gap_count`s summed.
    pub gap_samples: u64,
}

/// What `mcap info` would print, read leniently.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Info {
    pub bytes: u64,
    pub messages: u64,
    pub start_ns: Option<u64>,
    pub end_ns: Option<u64>,
    pub channels: BTreeMap<String, ChannelInfo>,
    /// The file's summary (a finished file): its chunk count and compressions.
    pub summary_chunks: Option<(usize, Vec<String>)>,
    pub cut: Option<String>,
}

pub fn info(path: &Path) -> Result<Info, ReadError> {
    let bytes = load(path)?;
    let mut out = Info {
        bytes: bytes.len() as u64,
        ..Default::default()
    };
    if let Ok(Some(s)) = mcap::Summary::read(&bytes) {
        let mut comp: Vec<String> = s
            .chunk_indexes
            .iter()
            .map(|c| {
                if c.compression.is_empty() {
                    "none".to_string()
                } else {
                    c.compression.clone()
                }
            })
            .collect();
        comp.sort();
        comp.dedup();
        out.summary_chunks = Some((s.chunk_indexes.len(), comp));
    }
    let end = messages(path, &bytes, true, |r| {
        let m = r.message;
        out.start_ns = Some(out.start_ns.map_or(m.log_time, |t| t.min(m.log_time)));
        out.end_ns = Some(out.end_ns.map_or(m.log_time, |t| t.max(m.log_time)));
        let c = out.channels.entry(m.channel.topic.clone()).or_default();
        c.schema = m
            .channel
            .schema
            .as_ref()
            .map(|s| s.name.clone())
            .unwrap_or_default();
        c.messages += 1;
        use prost::Message as _;
        match r.channel {
            Some(Channel::Position) => {
                if let Ok(b) = pb::PositionBatch::decode(&m.data[..]) {
                    c.samples += b.samples.len() as u64;
                    c.gap_samples += b.gap_count;
                }
            }
            Some(Channel::Das) => {
                if let Ok(b) = pb::DasSampleBatch::decode(&m.data[..]) {
                    c.samples += b.samples.len() as u64;
                    c.gap_samples += b.gap_count;
                }
            }
            _ => {}
        }
        Ok(())
    })?;
    out.messages = end.messages;
    out.cut = end.cut;
    Ok(out)
}

/// A recording to replay: an MCAP file's `/iar/das` channel ([`das_recording`]), else
/// a native (CSV or legacy) recording (`ReplayDas::open`).
pub fn open_recording(
    path: &Path,
    legacy_rate_hz: Option<f64>,
    volts_per_g: f64,
) -> Result<ReplayDas, DasError> {
    if is_mcap_file(path) {
        das_recording(path)
    } else {
        ReplayDas::open(path, legacy_rate_hz, volts_per_g)
    }
}
