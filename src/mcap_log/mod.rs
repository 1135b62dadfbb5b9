//! MCAP recording and reading of the daemon's channels (`feed`): issue 21, item 2.
//!
//! - [`McapSink`]: one MCAP file of the five channels, each under its topic
//!   (`/iar/position`, `/iar/das`, `/iar/table`, `/iar/status`, `/iar/experiment`),
//!   one schema record per message type (encoding `protobuf`, the name the channel's
//!   message has in `iar.v1`, the data the project's FileDescriptorSet — what
//!   Foxglove's and `mcap-protobuf-support`'s readers expect).
//! - [`recorder`]: iard's `[record]` flight recorder (rolling files under the state
//!   directory).
//! - [`experiment`]: a stored experiment set, its runs and traces as one file
//!   (`iarctl experiment export ID --format mcap`).
//! - [`read`]: reading a file back (leniently: a file cut off by a kill -9 is read up
//!   to its last complete chunk), its raw DAS samples as a replayable recording, and
//!   `iarctl mcap info`'s summary.
//!
//! **Invariants:**
//! - A message's log time is the feed item's `log_time_unix_ns`; its publish time the
//!   same.
//! - Chunks are built in memory and written whole (the writer's buffered chunk mode,
//!   straight to the file, no `BufWriter` between): on disk a file is a run of
//!   complete chunks plus at most the one being written, so a kill -9 loses at most
//!   the open chunk.

pub mod experiment;
pub mod read;
pub mod recorder;

use crate::daemon::config::RecordCompression;
use crate::feed::{self, Channel, Item};
use std::collections::BTreeMap;
use std::io::{Seek, Write};
use std::sync::OnceLock;

/// The topic of a channel in an MCAP file.
pub fn topic(c: Channel) -> String {
    format!("/iar/{}", c.topic())
}

/// The channel a topic names, if it is one of ours.
pub fn channel_of(topic: &str) -> Option<Channel> {
    Channel::ALL
        .into_iter()
        .find(|c| topic.strip_prefix("/iar/") == Some(c.topic()))
}

/// A channel's schema data: `feed::descriptor_set()` cut to what its message needs —
/// the message and every message and enum its fields reach (top-level definitions of
/// `iar.v1`; a nested one comes with its parent), without services or source info
/// (the proto's comments). The whole set is ~46 KB and each file repeats a schema per
/// channel in its data and its summary; what a message needs is a few KB. The
/// definitions kept are the descriptor's own, byte for byte in meaning.
pub fn schema_data(c: Channel) -> &'static [u8] {
    static DATA: OnceLock<Vec<Vec<u8>>> = OnceLock::new();
    let all = DATA.get_or_init(|| {
        Channel::ALL
            .iter()
            .map(|c| schema_for(c.schema_name()))
            .collect()
    });
    &all[index(c)]
}

/// The FileDescriptorSet for one message (full name, `iar.v1.X`) of ours.
pub fn schema_for(full_name: &str) -> Vec<u8> {
    use prost::Message as _;
    let Ok(mut fds) = prost_types::FileDescriptorSet::decode(feed::descriptor_set()) else {
        return feed::descriptor_set().to_vec();
    };
    // Top-level names (".pkg.Name") reachable from the root through field types.
    let top = |type_name: &str, pkg: &str| -> Option<String> {
        let rest = type_name
            .strip_prefix('.')?
            .strip_prefix(pkg)?
            .strip_prefix('.')?;
        Some(rest.split('.').next()?.to_string())
    };
    fn field_types(m: &prost_types::DescriptorProto, out: &mut Vec<String>) {
        for f in &m.field {
            if !f.type_name().is_empty() {
                out.push(f.type_name().to_string());
            }
        }
        for n in &m.nested_type {
            field_types(n, out);
        }
    }
    for f in &mut fds.file {
        let pkg = f.package().to_string();
        let Some(root) = top(&format!(".{full_name}"), &pkg) else {
            continue;
        };
        let mut keep = std::collections::BTreeSet::new();
        let mut todo = vec![root];
        while let Some(n) = todo.pop() {
            if !keep.insert(n.clone()) {
                continue;
            }
            if let Some(m) = f.message_type.iter().find(|m| m.name() == n) {
                let mut types = Vec::new();
                field_types(m, &mut types);
                todo.extend(types.iter().filter_map(|t| top(t, &pkg)));
            }
        }
        f.message_type.retain(|m| keep.contains(m.name()));
        f.enum_type.retain(|e| keep.contains(e.name()));
        f.service.clear();
        f.source_code_info = None;
    }
    // Files that define nothing of it (none today: iar.v1 is one file) stay, as
    // dependencies name them.
    fds.encode_to_vec()
}

/// How an MCAP file is written.
#[derive(Debug, Clone, Copy)]
pub struct SinkOptions {
    pub compression: RecordCompression,
    /// A chunk is written out once its uncompressed contents exceed this.
    pub chunk_bytes: u64,
}

impl Default for SinkOptions {
    fn default() -> Self {
        Self {
            compression: RecordCompression::Zstd,
            chunk_bytes: 1 << 20,
        }
    }
}

/// One MCAP file of the daemon's channels.
pub struct McapSink<W: Write + Seek> {
    w: mcap::Writer<W>,
    /// Channel ids, in `Channel::ALL`'s order.
    ids: [u16; 5],
    sequence: [u32; 5],
    pub messages: u64,
}

fn index(c: Channel) -> usize {
    Channel::ALL.iter().position(|&x| x == c).unwrap_or(0)
}

impl<W: Write + Seek> McapSink<W> {
    pub fn new(out: W, opts: SinkOptions) -> mcap::McapResult<Self> {
        let compression = match opts.compression {
            RecordCompression::Zstd => Some(mcap::Compression::Zstd),
            RecordCompression::Lz4 => Some(mcap::Compression::Lz4),
            RecordCompression::None => None,
        };
        let mut w = mcap::WriteOptions::new()
            .profile("")
            .library(format!("iar {}", env!("CARGO_PKG_VERSION")))
            .compression(compression)
            .chunk_size(Some(opts.chunk_bytes))
            // Buffered chunks: each one written whole when it is finished.
            .disable_seeking(true)
            // One compressor thread: the machine's other cores are the sampler's.
            .compression_threads(0)
            .create(out)?;
        let mut ids = [0; 5];
        for c in Channel::ALL {
            let schema = w.add_schema(c.schema_name(), feed::SCHEMA_ENCODING, schema_data(c))?;
            ids[index(c)] =
                w.add_channel(schema, &topic(c), feed::MESSAGE_ENCODING, &BTreeMap::new())?;
        }
        Ok(Self {
            w,
            ids,
            sequence: [0; 5],
            messages: 0,
        })
    }

    /// Writes a feed item.
    pub fn write(&mut self, item: &Item) -> mcap::McapResult<()> {
        self.write_raw(item.channel, item.log_time_unix_ns, &item.payload)
    }

    /// Writes an encoded message on a channel.
    pub fn write_raw(
        &mut self,
        channel: Channel,
        log_time_unix_ns: u64,
        payload: &[u8],
    ) -> mcap::McapResult<()> {
        let i = index(channel);
        self.sequence[i] = self.sequence[i].wrapping_add(1);
        self.messages += 1;
        self.w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: self.ids[i],
                sequence: self.sequence[i],
                log_time: log_time_unix_ns,
                publish_time: log_time_unix_ns,
            },
            payload,
        )
    }

    /// A channel of its own (an experiment run's trace): `schema_name` a message of
    /// `iar.v1`; its id for [`write_on`](Self::write_on).
    pub fn add_channel(&mut self, topic: &str, schema_name: &str) -> mcap::McapResult<u16> {
        let schema =
            self.w
                .add_schema(schema_name, feed::SCHEMA_ENCODING, &schema_for(schema_name))?;
        self.w
            .add_channel(schema, topic, feed::MESSAGE_ENCODING, &BTreeMap::new())
    }

    /// Writes on a channel from [`add_channel`](Self::add_channel).
    pub fn write_on(
        &mut self,
        channel_id: u16,
        sequence: u32,
        log_time_unix_ns: u64,
        payload: &[u8],
    ) -> mcap::McapResult<()> {
        self.messages += 1;
        self.w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id,
                sequence,
                log_time: log_time_unix_ns,
                publish_time: log_time_unix_ns,
            },
            payload,
        )
    }

    /// Adds a metadata record (e.g. an experiment set's identity).
    pub fn metadata(
        &mut self,
        name: &str,
        entries: BTreeMap<String, String>,
    ) -> mcap::McapResult<()> {
        self.w.write_metadata(&mcap::records::Metadata {
            name: name.into(),
            metadata: entries,
        })
    }

    /// Writes out the open chunk (if any).
    pub fn flush(&mut self) -> mcap::McapResult<()> {
        self.w.flush()
    }

    /// Writes the open chunk, the summary and the footer; the file is complete.
    pub fn finish(mut self) -> mcap::McapResult<W> {
        self.w.finish()?;
        Ok(self.w.into_inner())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_name_their_channels_back() {
        for c in Channel::ALL {
            assert_eq!(channel_of(&topic(c)), Some(c));
        }
        assert_eq!(channel_of("/iar/nothing"), None);
        assert_eq!(channel_of("position"), None);
    }

    /// Every message and enum a channel's message reaches through its fields is in
    /// its schema (so a reader can decode it), and nothing else top-level is.
    #[test]
    fn schema_data_holds_each_message_and_what_it_reaches() {
        use prost::Message as _;
        let full = prost_types::FileDescriptorSet::decode(feed::descriptor_set()).unwrap();
        for c in Channel::ALL {
            let fds = prost_types::FileDescriptorSet::decode(schema_data(c)).unwrap();
            let defined: std::collections::BTreeSet<String> = fds
                .file
                .iter()
                .flat_map(|f| {
                    let pkg = f.package().to_string();
                    f.message_type
                        .iter()
                        .map(|m| m.name().to_string())
                        .chain(f.enum_type.iter().map(|e| e.name().to_string()))
                        .map(move |n| format!(".{pkg}.{n}"))
                })
                .collect();
            assert!(defined.contains(&format!(".{}", c.schema_name())), "{c:?}");
            // Every field type of every kept message resolves to a kept definition
            // (or one nested in it).
            for f in &fds.file {
                for m in &f.message_type {
                    for fl in &m.field {
                        let t = fl.type_name();
                        if !t.is_empty() {
                            assert!(
                                defined
                                    .iter()
                                    .any(|d| t == d || t.starts_with(&format!("{d}."))),
                                "{c:?}: {}.{} has type {t}, not in its schema",
                                m.name(),
                                fl.name()
                            );
                        }
                    }
                }
            }
            assert!(
                schema_data(c).len() * 4 < full.encoded_len(),
                "{c:?}: {} bytes",
                schema_data(c).len()
            );
        }
        // A message no channel reaches (a request type) is left out.
        let pos = prost_types::FileDescriptorSet::decode(schema_data(Channel::Position)).unwrap();
        assert!(
            !pos.file[0]
                .message_type
                .iter()
                .any(|m| m.name() == "GetStatusRequest")
        );
        assert!(pos.file[0].service.is_empty());
    }
}
