//! Replay of a recording through the same [`Das`] interface as live hardware.
//! Streaming: a corrupt or truncated line ends the replay with an error naming the
//! file and line, after every sample before it has been delivered.

use super::record::{CSV_COLUMNS, CSV_MAGIC};
use super::{Das, DasError, DasErrorKind, DasInfo, Sample};
use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

pub struct ReplayDas {
    path: PathBuf,
    lines: std::io::Lines<Box<dyn BufRead + Send>>,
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
        format!("{}:{line}: {why}", path.display()),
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
                format!("{}: {e}", path.display()),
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
            lines: reader.lines(),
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
        if first.trim_end() == CSV_MAGIC {
            r.csv = true;
            loop {
                let Some(l) = r.next_line()? else {
                    return Err(corrupt(path, r.line_no, "truncated header: no column row"));
                };
                if let Some(kv) = l.strip_prefix("# ") {
                    let Some((k, v)) = kv.split_once(": ") else {
                        return Err(corrupt(
                            path,
                            r.line_no,
                            format!("header line {l:?} is not '# key: value'"),
                        ));
                    };
                    r.meta.insert(k.to_string(), v.trim().to_string());
                } else if l.trim_end() == CSV_COLUMNS {
                    break;
                } else {
                    return Err(corrupt(
                        path,
                        r.line_no,
                        format!("expected the column row {CSV_COLUMNS:?}, got {l:?}"),
                    ));
                }
            }
            let rate = r
                .meta
                .get("rate_hz")
                .and_then(|v| v.parse::<f64>().ok())
                .filter(|v| *v > 0.0);
            r.rate_hz =
                rate.ok_or_else(|| corrupt(path, r.line_no, "header lacks a positive rate_hz"))?;
            if let Some(range) = r
                .meta
                .get("range_g")
                .and_then(|v| v.parse::<f64>().ok())
                .filter(|v| *v > 0.0)
            {
                r.volts_per_g = 5.0 / range;
            }
        } else {
            r.rate_hz = legacy_rate_hz
                .filter(|v| v.is_finite() && *v > 0.0)
                .ok_or_else(|| {
                    DasError::new(
                        DasErrorKind::InvalidConfiguration,
                        format!(
                            "{}: a legacy recording has no rate; give it (--rate)",
                            path.display()
                        ),
                    )
                })?;
            r.pending = Some(first);
        }
        Ok(r)
    }

    fn next_line(&mut self) -> Result<Option<String>, DasError> {
        match self.lines.next() {
            None => Ok(None),
            Some(Ok(l)) => {
                self.line_no += 1;
                Ok(Some(l))
            }
            Some(Err(e)) => Err(corrupt(&self.path, self.line_no + 1, e)),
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
                    "{}: header {key} {v:?} is not a finite number",
                    self.path.display()
                ),
            )),
        }
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn parse_legacy(&mut self, l: &str) -> Result<Sample, DasError> {
        let volts: f64 = l
            .trim()
            .parse()
            .map_err(|_| corrupt(&self.path, self.line_no, format!("{l:?} is not a number")))?;
        if !volts.is_finite() {
            return Err(corrupt(
                &self.path,
                self.line_no,
                format!("{l:?} is not finite"),
            ));
        }
        let index = self.delivered;
        Ok(self.sample(index, volts, volts / self.volts_per_g))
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

    fn parse_csv(&mut self, l: &str) -> Result<Sample, DasError> {
        let fields: Vec<&str> = l.split(',').collect();
        let [i, v, a] = fields.as_slice() else {
            return Err(corrupt(
                &self.path,
                self.line_no,
                format!("expected 3 fields, got {} in {l:?}", fields.len()),
            ));
        };
        let bad = |what: &str, x: &str| {
            corrupt(
                &self.path,
                self.line_no,
                format!("{what} {x:?} is not a number"),
            )
        };
        let index: u64 = i.trim().parse().map_err(|_| bad("index", i))?;
        let volts: f64 = v.trim().parse().map_err(|_| bad("volts", v))?;
        let accel_g: f64 = a.trim().parse().map_err(|_| bad("accel_g", a))?;
        if !(volts.is_finite() && accel_g.is_finite()) {
            return Err(corrupt(&self.path, self.line_no, "non-finite value"));
        }
        if self.last_index.is_some_and(|last| index <= last) {
            return Err(corrupt(
                &self.path,
                self.line_no,
                format!("index {index} does not increase"),
            ));
        }
        self.last_index = Some(index);
        Ok(self.sample(index, volts, accel_g))
    }
}

impl Das for ReplayDas {
    fn configure(&mut self, rate_hz: f64) -> Result<f64, DasError> {
        if (rate_hz - self.rate_hz).abs() > 1e-9 * self.rate_hz {
            return Err(DasError::new(
                DasErrorKind::InvalidConfiguration,
                format!(
                    "rate_hz = {rate_hz}: {} was recorded at {} Hz",
                    self.path.display(),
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
                format!("{}: end of recording", self.path.display()),
            ));
        }
        loop {
            let line = match self.pending.take() {
                Some(l) => Some(l),
                // An unreadable line (not UTF-8) ends the replay like a corrupt one.
                None => match self.next_line() {
                    Ok(l) => l,
                    Err(e) => {
                        self.done = true;
                        return Err(e);
                    }
                },
            };
            let Some(l) = line else {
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
                        format!("{}: end of recording", self.path.display()),
                    )
                });
            };
            if l.trim().is_empty() {
                continue;
            }
            if self.csv {
                if let Some(rest) = l.strip_prefix("# end: ") {
                    self.done = true;
                    let n: Option<u64> = rest.strip_suffix(" samples").and_then(|n| n.parse().ok());
                    return Err(match n {
                        Some(n) if n == self.delivered => DasError::new(
                            DasErrorKind::EndOfRecording,
                            format!("{}: end of recording", self.path.display()),
                        ),
                        _ => corrupt(
                            &self.path,
                            self.line_no,
                            format!("end line says {rest:?} but {} were read", self.delivered),
                        ),
                    });
                }
            }
            let s = if self.csv {
                self.parse_csv(&l)
            } else {
                self.parse_legacy(&l)
            };
            match s {
                Ok(s) => {
                    self.delivered += 1;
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
