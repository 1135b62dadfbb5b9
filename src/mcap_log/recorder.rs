//! iard's `[record]` flight recorder: every channel of its own `feed::Feed` into
//! rolling MCAP files under `record.dir` (default `<state_dir>/recordings`).
//!
//! - A file is named by its start time (`iar-2026-12-18T17-42-42.123Z.mcap`, UTC, so
//!   names sort by time) and rolled — finished with its summary and footer, then the
//!   next one opened — once its finished chunks reach `max_file_bytes` less a chunk,
//!   or it is `max_file_age_s` old. After a roll the oldest files are deleted while
//!   the directory's recordings exceed `max_total_bytes`.
//! - The feed is read by a task on the runtime; the files are written on a blocking
//!   thread (never the sampling thread). A writer that falls behind makes its feed lag:
//!   the samples it missed are counted in the next batch's `gap_count`.
//! - A write error (a full disk) is logged once, recording stops (the open file is
//!   finished if it can be), the daemon keeps serving.
//! - On shutdown the open file is finished (`start`'s handle ends when it is).

use super::{McapSink, SinkOptions};
use crate::daemon::Core;
use crate::daemon::config::RecordSection;
use crate::feed::{Feed, FeedConfig, Item};
use crate::grpc::connections::Connections;
use std::io::{Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

/// Items queued between the feed's task and the writer thread.
const QUEUE_ITEMS: usize = 4096;

/// After each sample batch the feed's task waits this long, so that the next batch
/// holds what queued meanwhile (≈100 samples at 5 kHz) instead of one sample: fewer,
/// larger messages (a file is not read live, so the wait costs nothing). The
/// broadcast ring (`stream.buffer_samples`, 8192 by default) holds far more.
const BATCH_WAIT: std::time::Duration = std::time::Duration::from_millis(20);

/// At most this many samples a batch.
const BATCH_SAMPLES: usize = 1000;

/// Starts the recorder when `[record] enabled`; the handle ends once the last file
/// is finished (after the daemon's shutdown). An unusable `record.dir` is an error.
pub fn start(
    core: &Arc<Core>,
    conns: &Arc<Connections>,
) -> anyhow::Result<Option<tokio::task::JoinHandle<()>>> {
    let cfg = core.cfg.record.clone();
    if !cfg.enabled {
        return Ok(None);
    }
    std::fs::create_dir_all(&cfg.dir)
        .map_err(|e| anyhow::anyhow!("record.dir = {}: {e}", crate::shown_path(&cfg.dir)))?;
    let (tx, mut rx) = tokio::sync::mpsc::channel::<Item>(QUEUE_ITEMS);
    let mut feed = Feed::new(
        core.clone(),
        conns.clone(),
        FeedConfig {
            batch_samples: BATCH_SAMPLES,
            ..FeedConfig::default()
        },
    );
    tokio::spawn(async move {
        while let Some(item) = feed.next().await {
            // A DAS batch follows its position batch: the pair is out.
            let paced = item.channel == crate::feed::Channel::Das;
            if tx.send(item).await.is_err() {
                break;
            }
            if paced {
                tokio::select! {
                    _ = tokio::time::sleep(BATCH_WAIT) => {}
                    _ = tx.closed() => break,
                }
            }
        }
        if feed.lagged_samples > 0 {
            tracing::warn!(
                lagged_samples = feed.lagged_samples,
                "record: samples the recorder fell behind by (counted in gap_count)"
            );
        }
    });
    tracing::info!(dir = %crate::shown_path(&cfg.dir), "record: flight recorder on");
    Ok(Some(tokio::task::spawn_blocking(move || {
        let mut r = Roller::new(cfg);
        while let Some(item) = rx.blocking_recv() {
            if let Err(e) = r.write(&item) {
                tracing::error!("record: {e}; recording stops (the daemon keeps serving)");
                r.abandon();
                return;
            }
        }
        if let Err(e) = r.close() {
            tracing::error!("record: finishing the last file: {e}");
        }
    })))
}

/// A file written straight through (no buffer: a finished chunk is in the file when
/// the write returns), counting its bytes.
struct CountingFile {
    f: std::fs::File,
    bytes: Arc<AtomicU64>,
}

impl Write for CountingFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.f.write(buf)?;
        self.bytes.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.f.flush()
    }
}

impl Seek for CountingFile {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.f.seek(pos)
    }
}

struct Open {
    sink: McapSink<CountingFile>,
    path: PathBuf,
    opened: Instant,
    bytes: Arc<AtomicU64>,
}

/// The rolling files.
pub struct Roller {
    cfg: RecordSection,
    open: Option<Open>,
    /// Files finished by this recorder.
    pub finished: Vec<PathBuf>,
}

/// `iar-<UTC start time>.mcap`, `:` written `-` (portable file names).
pub fn file_name(t: std::time::SystemTime) -> String {
    let s = humantime::format_rfc3339_millis(t)
        .to_string()
        .replace(':', "-");
    format!("iar-{s}.mcap")
}

/// Whether a file name is one of the recorder's.
pub fn is_recording(name: &str) -> bool {
    name.starts_with("iar-") && name.ends_with(".mcap")
}

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Mcap {
        path: String,
        source: mcap::McapError,
    },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> RecordError + '_ {
    move |source| RecordError::Io {
        path: crate::shown_path(path),
        source,
    }
}

fn mcap_err(path: &Path) -> impl FnOnce(mcap::McapError) -> RecordError + '_ {
    move |source| RecordError::Mcap {
        path: crate::shown_path(path),
        source,
    }
}

impl Roller {
    pub fn new(cfg: RecordSection) -> Self {
        Self {
            cfg,
            open: None,
            finished: Vec::new(),
        }
    }

    fn open_next(&mut self) -> Result<(), RecordError> {
        // A name taken (two files in one millisecond): the next millisecond's, so
        // that names keep sorting by time.
        let mut tries = 0;
        let (f, path) = loop {
            let path = self.cfg.dir.join(file_name(std::time::SystemTime::now()));
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(f) => break (f, path),
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && tries < 100 => {
                    tries += 1;
                    std::thread::sleep(std::time::Duration::from_millis(1));
                }
                Err(e) => return Err(io_err(&path)(e)),
            }
        };
        let bytes = Arc::new(AtomicU64::new(0));
        let sink = McapSink::new(
            CountingFile {
                f,
                bytes: bytes.clone(),
            },
            SinkOptions {
                compression: self.cfg.compression,
                chunk_bytes: self.cfg.chunk_bytes,
            },
        )
        .map_err(mcap_err(&path))?;
        self.open = Some(Open {
            sink,
            path,
            opened: Instant::now(),
            bytes,
        });
        Ok(())
    }

    /// Writes an item, rolling the file first when it is full or old.
    pub fn write(&mut self, item: &Item) -> Result<(), RecordError> {
        if let Some(o) = &self.open {
            let full =
                o.bytes.load(Ordering::Relaxed) + self.cfg.chunk_bytes >= self.cfg.max_file_bytes;
            let old = o.opened.elapsed().as_secs_f64() >= self.cfg.max_file_age_s;
            if full || old {
                self.close()?;
            }
        }
        if self.open.is_none() {
            self.open_next()?;
        }
        let o = self.open.as_mut().expect("opened above");
        o.sink.write(item).map_err(mcap_err(&o.path))
    }

    /// Finishes the open file (summary, footer) and applies `max_total_bytes`.
    pub fn close(&mut self) -> Result<(), RecordError> {
        let Some(o) = self.open.take() else {
            return Ok(());
        };
        let f = o.sink.finish().map_err(mcap_err(&o.path))?;
        f.f.sync_data().map_err(io_err(&o.path))?;
        self.finished.push(o.path);
        self.prune();
        Ok(())
    }

    /// After a write error: the open file finished if that still works, else left as
    /// it is (readable up to its last complete chunk).
    pub fn abandon(&mut self) {
        if let Some(o) = self.open.take() {
            let _ = o.sink.finish();
        }
    }

    /// Deletes the oldest recordings while they exceed `max_total_bytes` (never the
    /// open file).
    fn prune(&mut self) {
        let Ok(rd) = std::fs::read_dir(&self.cfg.dir) else {
            return;
        };
        let mut files: Vec<(String, PathBuf, u64)> = rd
            .flatten()
            .filter_map(|e| {
                let name = e.file_name().to_string_lossy().into_owned();
                let len = e.metadata().ok()?.len();
                is_recording(&name).then(|| (name, e.path(), len))
            })
            .collect();
        files.sort();
        let mut total: u64 = files.iter().map(|f| f.2).sum();
        let open = self.open.as_ref().map(|o| o.path.clone());
        for (_, path, len) in files {
            if total <= self.cfg.max_total_bytes {
                break;
            }
            if Some(&path) == open.as_ref() {
                continue;
            }
            match std::fs::remove_file(&path) {
                Ok(()) => {
                    tracing::info!(file = %crate::shown_path(&path), "record: deleted (record.max_total_bytes)");
                    total -= len;
                }
                Err(e) => tracing::warn!("record: {}: {e}", crate::shown_path(&path)),
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::config::RecordCompression;
    use crate::feed::Channel;

    /// Incompressible payloads (a xorshift stream), `n` bytes each.
    fn items(count: usize, n: usize) -> Vec<Item> {
        let mut x = 0x9E37_79B9_7F4A_7C15u64;
        (0..count)
            .map(|k| Item {
                channel: Channel::Status,
                log_time_unix_ns: 1_000_000 * k as u64,
                set_id: None,
                serving: true,
                payload: (0..n)
                    .map(|_| {
                        x ^= x << 13;
                        x ^= x >> 7;
                        x ^= x << 17;
                        x as u8
                    })
                    .collect::<Vec<u8>>()
                    .into(),
            })
            .collect()
    }

    /// 1000 messages of 1000 bytes, uncompressed, into 64 KiB files, 8 KiB chunks,
    /// 200 KiB in all: every file is rolled below max_file_bytes plus a chunk and its
    /// summary (the roll comes once the finished chunks reach max − chunk), at least
    /// 1 MB / 64 KiB of them, and only the newest stay within max_total_bytes.
    #[test]
    fn files_roll_by_size_and_the_oldest_are_deleted() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = RecordSection {
            enabled: true,
            dir: dir.path().to_path_buf(),
            max_file_bytes: 64 << 10,
            max_file_age_s: 3600.0,
            max_total_bytes: 200 << 10,
            chunk_bytes: 8 << 10,
            compression: RecordCompression::None,
        };
        let mut r = Roller::new(cfg.clone());
        for i in items(1000, 1000) {
            r.write(&i).unwrap();
        }
        r.close().unwrap();
        assert!(
            r.finished.len() >= 1_000_000 / (64 << 10),
            "{}",
            r.finished.len()
        );
        let schemas: u64 = Channel::ALL
            .iter()
            .map(|&c| 2 * crate::mcap_log::schema_data(c).len() as u64)
            .sum();
        let mut names: Vec<String> = std::fs::read_dir(dir.path())
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        let total: u64 = names
            .iter()
            .map(|n| std::fs::metadata(dir.path().join(n)).unwrap().len())
            .sum();
        assert!(total <= cfg.max_total_bytes, "{total}");
        // The ones kept are the newest finished, in order.
        let newest: Vec<String> = r.finished[r.finished.len() - names.len()..]
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, newest);
        for n in &names {
            let bytes = std::fs::read(dir.path().join(n)).unwrap();
            assert!(
                bytes.len() as u64 <= cfg.max_file_bytes + 1100 + schemas + 4096,
                "{n}: {} bytes",
                bytes.len()
            );
            // Finished: its summary reads.
            assert!(mcap::Summary::read(&bytes).unwrap().is_some(), "{n}");
        }
    }

    #[test]
    fn file_names_sort_by_time() {
        let t = std::time::UNIX_EPOCH + std::time::Duration::from_millis(1_766_080_962_123);
        let a = file_name(t);
        let b = file_name(t + std::time::Duration::from_millis(1));
        assert_eq!(a, "iar-2025-12-18T18-02-42.123Z.mcap");
        assert!(a < b && is_recording(&a));
        assert!(!is_recording("notes.txt"));
    }
}
