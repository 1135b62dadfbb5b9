//! Replay of a recording through the same [`Das`] interface as live hardware.
//! Streaming: a corrupt or truncated line ends the replay with an error naming the
//! file and line, after every sample before it has been delivered.
//!
//! What a recording may hold is what a DAS can produce: lines of at most
//! [`MAX_LINE_BYTES`] (read with that bound, so a file without newlines — `/dev/zero`
//! — is an error, not an unbounded allocation), every value finite, volts within the
//! converters' ±5 V, acceleration within the range (header `range_g`, at most the
//! widest profile's ±2 G) plus the 1 G gravity-offset jumper, and a header rate within
//! the recorded profile's (`das`; any profile's when unnamed). [`ReplayDas::check`]
//! reads a whole file so, for callers (the daemon's `das.replay`) that refuse a bad
//! one before serving any of it.

use super::record::{CSV_COLUMNS, CSV_MAGIC};
use super::{Das, DasError, DasErrorKind, DasInfo, Sample};
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

/// The longest line a recording may hold (bytes, without its newline). A data row is
/// under 80 bytes (an index and two shortest-round-trip `f64`s); header lines are
/// short `key: value` pairs.
pub const MAX_LINE_BYTES: usize = 4096;

/// The converters' full scale: the AD1170's and the modern profile's ±5 V.
pub const VOLTS_FULL_SCALE: f64 = 5.0;

/// The widest range any profile records (the modern profile's ±2 G; the AD1170's is
/// 1 G or 0.5 G by its gain).
pub const MAX_RANGE_G: f64 = 2.0;

/// The gravity-offset jumper adds up to ±1 G to the recorded acceleration.
const GRAVITY_OFFSET_MAX_G: f64 = 1.0;

pub struct ReplayDas {
    path: PathBuf,
    reader: Box<dyn BufRead + Send>,
    /// The line being read, reused (no allocation per sample once it has grown).
    buf: Vec<u8>,
    line_no: u64,
    csv: bool,
    meta: BTreeMap<String, String>,
    rate_hz: f64,
    volts_per_g: f64,
    delivered: u64,
    last_index: Option<u64>,
    done: bool,
    /// Held back when the first data line is read while parsing the header.
    pending: Option<String>,
}

fn corrupt(path: &Path, line: u64, why: impl std::fmt::Display) -> DasError {
    DasError::new(
        DasErrorKind::Corrupt,
        format!("{}:{line}: {why}", crate::shown_path(path)),
    )
}

impl ReplayDas {
    /// Opens a recording. A legacy file carries no rate, so `legacy_rate_hz` must
    /// give it (and its volts are scaled to G at `volts_per_g`).
    pub fn open(
        path: &Path,
        legacy_rate_hz: Option<f64>,
        volts_per_g: f64,
    ) -> Result<Self, DasError> {
        let f = std::fs::File::open(path).map_err(|e| {
            DasError::new(
                DasErrorKind::Disconnected,
                format!("{}: {e}", crate::shown_path(path)),
            )
        })?;
        Self::from_reader(path, BufReader::new(f), legacy_rate_hz, volts_per_g)
    }

    /// A recording from any reader (`path` only names it in errors): what `open`
    /// does after opening the file; the fuzz targets read arbitrary bytes with it.
    pub fn from_reader(
        path: &Path,
        reader: impl BufRead + Send + 'static,
        legacy_rate_hz: Option<f64>,
        volts_per_g: f64,
    ) -> Result<Self, DasError> {
        let reader: Box<dyn BufRead + Send> = Box::new(reader);
        let mut r = Self {
            path: path.to_path_buf(),
            reader,
            buf: Vec::with_capacity(256),
            line_no: 0,
            csv: false,
            meta: BTreeMap::new(),
            rate_hz: 0.0,
            volts_per_g,
            delivered: 0,
            last_index: None,
            done: false,
            pending: None,
        };
        // Find the first non-blank line to tell the format.
        let first = loop {
            match r.next_line()? {
                None => return Err(corrupt(path, r.line_no, "empty recording")),
                Some(l) if l.trim().is_empty() => continue,
                Some(l) => break l,
            }
        };
        let magic_prefix = CSV_MAGIC.trim_end_matches(|c: char| c.is_ascii_digit());
        if let Some(v) = first.trim_end().strip_prefix(magic_prefix) {
            if first.trim_end() != CSV_MAGIC {
                return Err(corrupt(
                    path,
                    r.line_no,
                    format!(
                        "recording format version {:?}: this build reads version {}",
                        truncated(v),
                        &CSV_MAGIC[magic_prefix.len()..]
                    ),
                ));
            }
        }
        if first.trim_end() == CSV_MAGIC {
            r.csv = true;
            // Where the keys the replay uses were given (errors name them).
            let (mut rate_line, mut range_line) = (0, 0);
            loop {
                let Some(l) = r.next_line()? else {
                    return Err(corrupt(path, r.line_no, "truncated header: no column row"));
                };
                if let Some(kv) = l.strip_prefix("# ") {
                    let Some((k, v)) = kv.split_once(": ") else {
                        return Err(corrupt(
                            path,
                            r.line_no,
                            format!("header line {:?} is not '# key: value'", truncated(&l)),
                        ));
                    };
                    if k == "rate_hz" {
                        rate_line = r.line_no;
                    } else if k == "range_g" {
                        range_line = r.line_no;
                    }
                    r.meta.insert(k.to_string(), v.trim().to_string());
                } else if l.trim_end() == CSV_COLUMNS {
                    break;
                } else {
                    return Err(corrupt(
                        path,
                        r.line_no,
                        format!(
                            "expected the column row {CSV_COLUMNS:?}, got {:?}",
                            truncated(&l)
                        ),
                    ));
                }
            }
            let header_line = if rate_line > 0 { rate_line } else { r.line_no };
            let rate = r
                .meta
                .get("rate_hz")
                .and_then(|v| v.parse::<f64>().ok())
                .filter(|v| v.is_finite() && *v > 0.0);
            r.rate_hz =
                rate.ok_or_else(|| corrupt(path, header_line, "header lacks a positive rate_hz"))?;
            let profile = r.meta.get("das").map(String::as_str);
            if let Err(why) = check_recorded_rate(profile, r.rate_hz) {
                return Err(corrupt(
                    path,
                    header_line,
                    format!("header rate_hz {}: {why}", r.rate_hz),
                ));
            }
            if let Some(v) = r.meta.get("range_g") {
                match v.parse::<f64>() {
                    Ok(range) if range > 0.0 && range <= MAX_RANGE_G => {
                        r.volts_per_g = VOLTS_FULL_SCALE / range
                    }
                    _ => {
                        return Err(corrupt(
                            path,
                            range_line,
                            format!(
                                "header range_g {:?}: a DAS records a range in (0, {MAX_RANGE_G}] G",
                                truncated(v)
                            ),
                        ));
                    }
                }
            }
        } else {
            r.rate_hz = legacy_rate_hz
                .filter(|v| v.is_finite() && *v > 0.0)
                .ok_or_else(|| {
                    DasError::new(
                        DasErrorKind::InvalidConfiguration,
                        format!(
                            "{}: a legacy recording has no rate; give it (--rate)",
                            crate::shown_path(path)
                        ),
                    )
                })?;
            r.pending = Some(first);
        }
        Ok(r)
    }

    /// The next line into `self.buf` (its newline and a `\r` before it removed), read
    /// with a bound: `Ok(false)` at the end of the file.
    fn fill_line(&mut self) -> Result<bool, DasError> {
        use std::io::Read;
        self.buf.clear();
        let n = (&mut self.reader)
            .take(MAX_LINE_BYTES as u64 + 2)
            .read_until(b'\n', &mut self.buf)
            .map_err(|e| corrupt(&self.path, self.line_no + 1, e))?;
        if n == 0 {
            return Ok(false);
        }
        self.line_no += 1;
        if self.buf.last() == Some(&b'\n') {
            self.buf.pop();
            if self.buf.last() == Some(&b'\r') {
                self.buf.pop();
            }
        }
        if self.buf.len() > MAX_LINE_BYTES {
            return Err(corrupt(
                &self.path,
                self.line_no,
                format!("line longer than {MAX_LINE_BYTES} bytes"),
            ));
        }
        if std::str::from_utf8(&self.buf).is_err() {
            return Err(corrupt(
                &self.path,
                self.line_no,
                "stream did not contain valid UTF-8",
            ));
        }
        Ok(true)
    }

    /// The next line as an owned string (the header's; samples are parsed in place).
    fn next_line(&mut self) -> Result<Option<String>, DasError> {
        Ok(self.fill_line()?.then(|| self.line().to_string()))
    }

    /// The line `fill_line` read (checked UTF-8 there).
    fn line(&self) -> &str {
        std::str::from_utf8(&self.buf).unwrap_or_default()
    }

    /// Reads the whole recording as a replay would, without serving any of it: the
    /// number of samples, or the first error (file and line). A recording without a
    /// sample, and a path that is not a regular file (a device or a FIFO never ends
    /// as a recording does), are refused too.
    pub fn check(
        path: &Path,
        legacy_rate_hz: Option<f64>,
        volts_per_g: f64,
    ) -> Result<u64, DasError> {
        match std::fs::metadata(path) {
            Ok(m) if !m.is_file() => {
                return Err(DasError::new(
                    DasErrorKind::InvalidConfiguration,
                    format!("{}: not a regular file", crate::shown_path(path)),
                ));
            }
            _ => {}
        }
        let mut r = Self::open(path, legacy_rate_hz, volts_per_g)?;
        loop {
            match r.read() {
                Ok(_) => {}
                Err(e) if e.kind == DasErrorKind::EndOfRecording => {
                    if r.delivered == 0 {
                        return Err(corrupt(path, r.line_no, "the recording holds no sample"));
                    }
                    return Ok(r.delivered);
                }
                Err(e) => return Err(e),
            }
        }
    }

    pub fn meta(&self) -> &BTreeMap<String, String> {
        &self.meta
    }

    pub fn rate_hz(&self) -> f64 {
        self.rate_hz
    }

    /// A numeric header value (`None` when the key is absent); a value that is not
    /// a finite number is refused naming the file, the key and the value.
    pub fn header_f64(&self, key: &str) -> Result<Option<f64>, DasError> {
        let Some(v) = self.meta.get(key) else {
            return Ok(None);
        };
        match v.parse::<f64>() {
            Ok(x) if x.is_finite() => Ok(Some(x)),
            _ => Err(DasError::new(
                DasErrorKind::Corrupt,
                format!(
                    "{}: header {key} {:?} is not a finite number",
                    crate::shown_path(&self.path),
                    truncated(v)
                ),
            )),
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn parse_legacy(&self, l: &str) -> Result<Sample, DasError> {
        let volts: f64 = l.trim().parse().map_err(|_| {
            corrupt(
                &self.path,
                self.line_no,
                format!("{:?} is not a number", truncated(l)),
            )
        })?;
        self.check_volts(volts, l.trim())?;
        let index = self.delivered;
        Ok(self.sample(index, volts, volts / self.volts_per_g))
    }

    /// A converter's value (`raw` as written): finite, within its full scale.
    fn check_volts(&self, volts: f64, raw: &str) -> Result<(), DasError> {
        if !(volts.is_finite() && volts.abs() <= VOLTS_FULL_SCALE) {
            return Err(corrupt(
                &self.path,
                self.line_no,
                format!(
                    "volts {}: outside the converters' ±{VOLTS_FULL_SCALE} V",
                    truncated(raw)
                ),
            ));
        }
        Ok(())
    }

    fn sample(&self, index: u64, volts: f64, accel_g: f64) -> Sample {
        Sample {
            index,
            // In floating point: a recorded index of u64::MAX overflowed `index + 1`.
            time_s: (index as f64 + 1.0) / self.rate_hz,
            volts,
            accel_g,
            saturated: volts.abs() >= 5.0,
        }
    }

    /// A data row: `index,volts,accel_g`, each in range, the index increasing.
    fn parse_csv(&self, l: &str) -> Result<Sample, DasError> {
        let mut fields = l.split(',');
        let (Some(i), Some(v), Some(a), None) =
            (fields.next(), fields.next(), fields.next(), fields.next())
        else {
            return Err(corrupt(
                &self.path,
                self.line_no,
                format!(
                    "expected 3 fields, got {} in {:?}",
                    l.split(',').count(),
                    truncated(l)
                ),
            ));
        };
        let bad = |what: &str, x: &str| {
            corrupt(
                &self.path,
                self.line_no,
                format!("{what} {:?} is not a number", truncated(x)),
            )
        };
        let index: u64 = i.trim().parse().map_err(|_| bad("index", i))?;
        let volts: f64 = v.trim().parse().map_err(|_| bad("volts", v))?;
        let accel_g: f64 = a.trim().parse().map_err(|_| bad("accel_g", a))?;
        self.check_volts(volts, v.trim())?;
        let range_g = VOLTS_FULL_SCALE / self.volts_per_g + GRAVITY_OFFSET_MAX_G;
        if !(accel_g.is_finite() && accel_g.abs() <= range_g) {
            return Err(corrupt(
                &self.path,
                self.line_no,
                format!(
                    "accel_g {}: outside the recorded range ±{} G (and the ±{GRAVITY_OFFSET_MAX_G} G gravity offset)",
                    truncated(a.trim()),
                    VOLTS_FULL_SCALE / self.volts_per_g
                ),
            ));
        }
        if self.last_index.is_some_and(|last| index <= last) {
            return Err(corrupt(
                &self.path,
                self.line_no,
                format!("index {index} does not increase"),
            ));
        }
        Ok(self.sample(index, volts, accel_g))
    }
}

impl ReplayDas {
    /// The end line `l` (`# end: N samples`): the end of the recording when N is the
    /// count delivered, else a corrupt line.
    fn end_line(&self, l: &str) -> DasError {
        let rest = &l["# end: ".len()..];
        let n: Option<u64> = rest.strip_suffix(" samples").and_then(|n| n.parse().ok());
        match n {
            Some(n) if n == self.delivered => DasError::new(
                DasErrorKind::EndOfRecording,
                format!("{}: end of recording", crate::shown_path(&self.path)),
            ),
            _ => corrupt(
                &self.path,
                self.line_no,
                format!(
                    "end line says {:?} but {} were read",
                    truncated(rest),
                    self.delivered
                ),
            ),
        }
    }
}

/// At most `MAX_QUOTED_CHARS` of a value quoted in an error (a line can be 4 KiB).
fn truncated(s: &str) -> std::borrow::Cow<'_, str> {
    const MAX_QUOTED_CHARS: usize = 40;
    match s.char_indices().nth(MAX_QUOTED_CHARS) {
        None => s.into(),
        Some((at, _)) => format!("{}…", &s[..at]).into(),
    }
}

/// A recorded rate a profile can produce: the profile's own check when the header
/// names one (`das`), else the widest any profile has (the modern profile's).
fn check_recorded_rate(profile: Option<&str>, rate_hz: f64) -> Result<(), String> {
    let r = match profile {
        Some("ad1170") => super::ad1170::driver::check_rate(rate_hz),
        _ => super::modern::check_rate(rate_hz),
    };
    r.map_err(|e| e.message)
}

impl Das for ReplayDas {
    fn configure(&mut self, rate_hz: f64) -> Result<f64, DasError> {
        if (rate_hz - self.rate_hz).abs() > 1e-9 * self.rate_hz {
            return Err(DasError::new(
                DasErrorKind::InvalidConfiguration,
                format!(
                    "rate_hz = {rate_hz}: {} was recorded at {} Hz",
                    crate::shown_path(&self.path),
                    self.rate_hz
                ),
            ));
        }
        Ok(self.rate_hz)
    }

    fn start(&mut self) -> Result<(), DasError> {
        Ok(())
    }

    fn read(&mut self) -> Result<Sample, DasError> {
        if self.done {
            return Err(DasError::new(
                DasErrorKind::EndOfRecording,
                format!("{}: end of recording", crate::shown_path(&self.path)),
            ));
        }
        loop {
            let have = match self.pending.take() {
                Some(l) => {
                    self.buf.clear();
                    self.buf.extend_from_slice(l.as_bytes());
                    true
                }
                // An unreadable line (not UTF-8, too long) ends the replay like a
                // corrupt one.
                None => match self.fill_line() {
                    Ok(have) => have,
                    Err(e) => {
                        self.done = true;
                        return Err(e);
                    }
                },
            };
            if !have {
                self.done = true;
                return Err(if self.csv {
                    corrupt(
                        &self.path,
                        self.line_no,
                        format!("truncated: no end line after {} samples", self.delivered),
                    )
                } else {
                    DasError::new(
                        DasErrorKind::EndOfRecording,
                        format!("{}: end of recording", crate::shown_path(&self.path)),
                    )
                });
            }
            let l = self.line();
            if l.trim().is_empty() {
                continue;
            }
            if self.csv && l.starts_with("# end: ") {
                let e = self.end_line(l);
                self.done = true;
                return Err(e);
            }
            let s = if self.csv {
                self.parse_csv(l)
            } else {
                self.parse_legacy(l)
            };
            match s {
                Ok(s) => {
                    self.delivered += 1;
                    if self.csv {
                        self.last_index = Some(s.index);
                    }
                    return Ok(s);
                }
                Err(e) => {
                    self.done = true;
                    return Err(e);
                }
            }
        }
    }

    fn stop(&mut self) -> Result<(), DasError> {
        Ok(())
    }

    fn info(&self) -> DasInfo {
        let num = |k: &str| self.meta.get(k).and_then(|v| v.parse().ok()).unwrap_or(0.0);
        DasInfo {
            profile: "replay".into(),
            rate_hz: self.rate_hz,
            requested_rate_hz: self.rate_hz,
            range_g: 5.0 / self.volts_per_g,
            filter_hz: num("filter_hz"),
            gain_v_per_a: num("gain_v_per_a"),
            seed: self.meta.get("seed").and_then(|v| v.parse().ok()),
        }
    }
}
