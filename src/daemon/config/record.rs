//! `[record]`: the MCAP flight recorder (`mcap_log::recorder`).

use super::{ConfigError, err};
use std::path::{Path, PathBuf};

/// A chunk's compression (MCAP's names).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RecordCompression {
    Zstd,
    Lz4,
    None,
}

#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawRecord {
    /// Off by default: at 5 kHz the recorder writes hundreds of MB an hour (see the
    /// README's figures) into the state directory, which an operator sizes on purpose.
    pub enabled: bool,
    /// Where the files go; default `<state_dir>/recordings`.
    pub dir: Option<PathBuf>,
    /// A file is finished (summary and footer) and the next opened at this size.
    pub max_file_bytes: u64,
    /// … or at this age.
    pub max_file_age_s: f64,
    /// The oldest files are deleted while the recordings exceed this.
    pub max_total_bytes: u64,
    /// A chunk (uncompressed) is written out at this size: a kill -9 loses at most
    /// the open chunk.
    pub chunk_bytes: u64,
    pub compression: RecordCompression,
}

impl Default for RawRecord {
    fn default() -> Self {
        Self {
            enabled: false,
            dir: None,
            max_file_bytes: 256 << 20,
            max_file_age_s: 3600.0,
            max_total_bytes: 4 << 30,
            chunk_bytes: 1 << 20,
            compression: RecordCompression::Zstd,
        }
    }
}

/// The validated `[record]`. **Invariant:** `chunk_bytes ≤ max_file_bytes ≤
/// max_total_bytes`, all positive; the age is finite and positive.
#[derive(Debug, Clone, PartialEq)]
pub struct RecordSection {
    pub enabled: bool,
    pub dir: PathBuf,
    pub max_file_bytes: u64,
    pub max_file_age_s: f64,
    pub max_total_bytes: u64,
    pub chunk_bytes: u64,
    pub compression: RecordCompression,
}

/// The smallest chunk accepted (one status message is about a kilobyte).
pub const MIN_CHUNK_BYTES: u64 = 4096;

impl RecordSection {
    pub fn validate(r: RawRecord, state_dir: &Path) -> Result<Self, ConfigError> {
        if r.chunk_bytes < MIN_CHUNK_BYTES {
            return Err(err(
                "record.chunk_bytes",
                format!("{}: must be at least {MIN_CHUNK_BYTES}", r.chunk_bytes),
            ));
        }
        if r.max_file_bytes < r.chunk_bytes {
            return Err(err(
                "record.max_file_bytes",
                format!(
                    "{}: must be at least record.chunk_bytes ({})",
                    r.max_file_bytes, r.chunk_bytes
                ),
            ));
        }
        if r.max_total_bytes < r.max_file_bytes {
            return Err(err(
                "record.max_total_bytes",
                format!(
                    "{}: must be at least record.max_file_bytes ({})",
                    r.max_total_bytes, r.max_file_bytes
                ),
            ));
        }
        if !(r.max_file_age_s.is_finite() && r.max_file_age_s >= 1.0) {
            return Err(err(
                "record.max_file_age_s",
                format!(
                    "{}: must be a finite number of seconds ≥ 1",
                    r.max_file_age_s
                ),
            ));
        }
        let dir = r.dir.unwrap_or_else(|| state_dir.join("recordings"));
        if dir.as_os_str().is_empty() {
            return Err(err("record.dir", "may not be empty"));
        }
        Ok(Self {
            enabled: r.enabled,
            dir,
            max_file_bytes: r.max_file_bytes,
            max_file_age_s: r.max_file_age_s,
            max_total_bytes: r.max_total_bytes,
            chunk_bytes: r.chunk_bytes,
            compression: r.compression,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::config::RawConfig;

    fn bad(t: &str) -> ConfigError {
        RawConfig::from_toml(t)
            .and_then(|r| r.validate())
            .unwrap_err()
    }

    #[test]
    fn record_is_off_by_default_under_the_state_dir() {
        let c = RawConfig::from_toml("state_dir = \"/s\"")
            .unwrap()
            .validate()
            .unwrap();
        assert!(!c.record.enabled);
        assert_eq!(c.record.dir, PathBuf::from("/s/recordings"));
        assert_eq!(c.record.compression, RecordCompression::Zstd);
    }

    #[test]
    fn record_errors_name_the_key_and_value() {
        let e = bad("[record]\nchunk_bytes = 10");
        assert_eq!(e.key, "record.chunk_bytes");
        assert!(e.message.contains("10"), "{e}");
        let e = bad("[record]\nchunk_bytes = 8192\nmax_file_bytes = 5000");
        assert_eq!(e.key, "record.max_file_bytes");
        assert!(e.message.contains("5000"), "{e}");
        let e = bad("[record]\nmax_total_bytes = 1000000\nmax_file_bytes = 2000000");
        assert_eq!(e.key, "record.max_total_bytes");
        let e = bad("[record]\nmax_file_age_s = 0.0");
        assert_eq!(e.key, "record.max_file_age_s");
        let e = bad("[record]\ncompression = \"gzip\"");
        assert_eq!(e.key, "record.compression");
        let e = bad("[record]\nsize = 1");
        assert_eq!(e.key, "record.size");
    }
}
