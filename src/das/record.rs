//! Recording formats. `legacy`: the report's 1170SAMP file, one value (volts) per
//! line. `csv`: self-describing — `# key: value` lines (rate after counter
//! quantisation, range, filter, gain, profile, seed, start time), a column-name row,
//! one row per sample (index, volts, acceleration in G), and an end line with the
//! sample count, so a truncated file is recognised as such.
//!
//! Values are written with Rust's shortest round-trip formatting, so replay gives
//! back the recorded `f64`s bit for bit (1170SAMP's `%g` kept six digits; files in
//! that form read back as written).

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
        let f = std::fs::File::create(path)
            .map_err(|e| io::Error::new(e.kind(), format!("{}: {e}", path.display())))?;
        Writer::new(f, format, info)
    }
}

impl<W: Write> Writer<W> {
    pub fn new(inner: W, format: Format, info: &DasInfo) -> io::Result<Self> {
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
