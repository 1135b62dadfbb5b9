//! Recording formats. `legacy`: the report's 1170SAMP file, one value (volts) per
//! line. `csv`: self-describing — `# key: value` lines (rate after counter
//! quantisation, range, filter, gain, profile, seed, start time), a column-name row,
//! one row per sample (index, volts, acceleration in G), and an end line with the
//! sample count, so a truncated file is recognised as such.
//!
//! Values are written with Rust's shortest round-trip formatting, so replay gives
//! back the recorded `f64`s bit for bit (1170SAMP's `%g` kept six digits; files in
//! that form read back as written).
//!
//! Optional header keys, written only when recorded (readers ignore keys they do not
//! know, so files with and without them read alike):
//! - `table_start_in`, `table_end_in`: the table's encoder before the first sample and
//!   after the last (1170ANO), inches as `Q` reports them (whole counts / 64000).
//! - `move`: the table command sent during the recording (1170ANOB), and
//!   `move_sample`: the index of the first sample read after it was sent — the samples
//!   before it are at rest.
//! - `sensor`: `ideal` when the simulated QA2000 had no errors.
//!
//! `table_end_in` is known only after the last sample: [`insert_header`] adds it.

use super::{DasInfo, Sample};
use std::io::{self, BufWriter, Write};
use std::path::Path;

pub const CSV_MAGIC: &str = "# iar recording: 1";
pub const CSV_COLUMNS: &str = "index,volts,accel_g";

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Legacy,
    Csv,
}

pub struct Writer<W: Write> {
    w: BufWriter<W>,
    format: Format,
    count: u64,
}

impl Writer<std::fs::File> {
    pub fn create(path: &Path, format: Format, info: &DasInfo) -> io::Result<Self> {
        Self::create_with(path, format, info, &[])
    }

    /// As [`create`](Self::create), with extra `# key: value` header lines (CSV only).
    pub fn create_with(
        path: &Path,
        format: Format,
        info: &DasInfo,
        extra: &[(&str, String)],
    ) -> io::Result<Self> {
        let f = std::fs::File::create(path)
            .map_err(|e| io::Error::new(e.kind(), format!("{}: {e}", path.display())))?;
        Writer::with_header(f, format, info, extra)
    }
}

/// A `# key: value` line, refused if it would not read back as one.
fn header_line(key: &str, value: &str) -> io::Result<String> {
    let ok_key = !key.is_empty() && key.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
    if !ok_key || value.contains(['\n', '\r']) {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("header {key:?}: {value:?} cannot be a '# key: value' line"),
        ));
    }
    Ok(format!("# {key}: {value}"))
}

impl<W: Write> Writer<W> {
    pub fn new(inner: W, format: Format, info: &DasInfo) -> io::Result<Self> {
        Self::with_header(inner, format, info, &[])
    }

    /// With extra header lines after the standard ones (CSV; a legacy file has no
    /// header, so extra lines are refused there).
    pub fn with_header(
        inner: W,
        format: Format,
        info: &DasInfo,
        extra: &[(&str, String)],
    ) -> io::Result<Self> {
        if format == Format::Legacy && !extra.is_empty() {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                "a legacy recording has no header for table positions or moves",
            ));
        }
        let lines = extra
            .iter()
            .map(|(k, v)| header_line(k, v))
            .collect::<io::Result<Vec<_>>>()?;
        let mut w = BufWriter::new(inner);
        if format == Format::Csv {
            writeln!(w, "{CSV_MAGIC}")?;
            writeln!(w, "# das: {}", info.profile)?;
            writeln!(w, "# rate_hz: {}", info.rate_hz)?;
            writeln!(w, "# requested_rate_hz: {}", info.requested_rate_hz)?;
            writeln!(w, "# range_g: {}", info.range_g)?;
            writeln!(w, "# filter_hz: {}", info.filter_hz)?;
            writeln!(w, "# gain_v_per_a: {}", info.gain_v_per_a)?;
            match info.seed {
                Some(s) => writeln!(w, "# seed: {s}")?,
                None => writeln!(w, "# seed: none")?,
            }
            writeln!(
                w,
                "# start_time: {}",
                humantime::format_rfc3339_seconds(std::time::SystemTime::now())
            )?;
            for l in &lines {
                writeln!(w, "{l}")?;
            }
            writeln!(w, "{CSV_COLUMNS}")?;
        }
        Ok(Self {
            w,
            format,
            count: 0,
        })
    }

    pub fn write(&mut self, s: &Sample) -> io::Result<()> {
        match self.format {
            Format::Legacy => writeln!(self.w, "{}", s.volts)?,
            Format::Csv => writeln!(self.w, "{},{},{}", s.index, s.volts, s.accel_g)?,
        }
        self.count += 1;
        Ok(())
    }

    /// Writes the end line (CSV) and flushes; returns the sample count.
    pub fn finish(mut self) -> io::Result<u64> {
        if self.format == Format::Csv {
            writeln!(self.w, "# end: {} samples", self.count)?;
        }
        self.w.flush()?;
        Ok(self.count)
    }
}

/// Adds `# key: value` lines to the end of a CSV recording's header (before the
/// column row): written to a sibling file, then renamed over the original, so the
/// recording is never half-rewritten.
pub fn insert_header(path: &Path, extra: &[(&str, String)]) -> io::Result<()> {
    use std::io::BufRead;
    let named = |e: io::Error| io::Error::new(e.kind(), format!("{}: {e}", path.display()));
    let lines = extra
        .iter()
        .map(|(k, v)| header_line(k, v))
        .collect::<io::Result<Vec<_>>>()?;
    let src = std::io::BufReader::new(std::fs::File::open(path).map_err(named)?);
    let mut name = path.file_name().unwrap_or_default().to_os_string();
    name.push(".tmp");
    let tmp = path.with_file_name(name);
    let mut out = BufWriter::new(std::fs::File::create(&tmp).map_err(named)?);
    let mut in_header = true;
    let mut first = true;
    for l in src.lines() {
        let l = l.map_err(named)?;
        if first && l.trim_end() != CSV_MAGIC {
            let _ = std::fs::remove_file(&tmp);
            return Err(io::Error::new(
                io::ErrorKind::InvalidData,
                format!("{}: not a CSV recording (no header)", path.display()),
            ));
        }
        first = false;
        if in_header && l.trim_end() == CSV_COLUMNS {
            for h in &lines {
                writeln!(out, "{h}")?;
            }
            in_header = false;
        }
        writeln!(out, "{l}")?;
    }
    if in_header {
        let _ = std::fs::remove_file(&tmp);
        return Err(io::Error::new(
            io::ErrorKind::InvalidData,
            format!("{}: no column row to put the header before", path.display()),
        ));
    }
    out.into_inner().map_err(|e| e.into_error())?.sync_all()?;
    std::fs::rename(&tmp, path).map_err(named)
}
