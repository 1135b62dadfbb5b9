//! Row output for the studies: a readable table, JSON (an array of row objects) or
//! CSV, all from the same `Serialize` rows.

use super::das::DasRow;
use super::integrators::IntegratorRow;
use super::response::ResponseRow;
use crate::dsp::Method;
use std::fmt::Write as _;
use std::io::Write;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Table,
    Json,
    Csv,
}

/// Writes rows as a pretty JSON array. Non-finite numbers become `null`.
pub fn write_json<T: serde::Serialize>(rows: &[T], mut w: impl Write) -> std::io::Result<()> {
    serde_json::to_writer_pretty(&mut w, rows)?;
    writeln!(w)
}

/// Writes rows as CSV with a header row of the field names.
pub fn write_csv<T: serde::Serialize>(rows: &[T], w: impl Write) -> std::io::Result<()> {
    let mut c = csv::Writer::from_writer(w);
    for r in rows {
        c.serialize(r).map_err(std::io::Error::other)?;
    }
    c.flush()
}

fn num(x: f64) -> String {
    if x.is_infinite() {
        "inf".into()
    } else if x.is_nan() {
        "-".into()
    } else {
        format!("{x:.5}")
    }
}

/// Table 9 layout: one line per frequency, a column per method, and the report's
/// three columns when the run is the report's.
pub fn integrators_table(rows: &[IntegratorRow]) -> String {
    let mut out = String::new();
    let has_report = rows.iter().any(|r| r.report_rss_error.is_some());
    let _ = write!(out, "{:>8}", "freq_hz");
    for m in Method::ALL {
        let _ = write!(out, " {:>24}", m.name());
    }
    if has_report {
        let _ = write!(
            out,
            " | {:>9} {:>9} {:>9}",
            "rep.trap", "rep.simp", "rep.AB"
        );
    }
    out.push('\n');
    let mut freqs: Vec<f64> = rows.iter().map(|r| r.freq_hz).collect();
    freqs.dedup();
    for f in freqs {
        let _ = write!(out, "{f:>8.1}");
        let of = |m: Method| rows.iter().find(|r| r.freq_hz == f && r.method == m.name());
        for m in Method::ALL {
            let _ = write!(
                out,
                " {:>24}",
                of(m).map_or("-".into(), |r| num(r.rss_error))
            );
        }
        if has_report {
            let rep = |m: Method| {
                of(m)
                    .and_then(|r| r.report_rss_error)
                    .map_or("-".into(), num)
            };
            let _ = write!(
                out,
                " | {:>9} {:>9} {:>9}",
                rep(Method::Trapezoidal),
                rep(Method::AdamsMoulton3),
                rep(Method::AdamsBashforthListing)
            );
        }
        out.push('\n');
    }
    out
}

/// Fig. 40 as numbers: per frequency, magnitude (dB re 1 s) and phase per method.
pub fn response_table(rows: &[ResponseRow]) -> String {
    let mut out = String::new();
    let names: Vec<&str> = {
        let mut v: Vec<&str> = rows.iter().map(|r| r.method).collect();
        let mut seen = Vec::new();
        v.retain(|n| {
            if seen.contains(n) {
                false
            } else {
                seen.push(*n);
                true
            }
        });
        v
    };
    let _ = write!(out, "{:>8}", "freq_hz");
    for n in &names {
        let _ = write!(out, " {:>24}", format!("{n} dB/deg"));
    }
    out.push('\n');
    let mut freqs: Vec<f64> = rows.iter().map(|r| r.freq_hz).collect();
    freqs.dedup();
    for f in freqs {
        let _ = write!(out, "{f:>8.2}");
        for n in &names {
            let cell = rows
                .iter()
                .find(|r| r.freq_hz == f && r.method == *n)
                .map_or("-".into(), |r| {
                    let db = if r.magnitude_db.is_finite() {
                        format!("{:.2}", r.magnitude_db)
                    } else {
                        num(r.magnitude_db)
                    };
                    let ph = if r.phase_deg.is_finite() {
                        format!("{:.1}", r.phase_deg)
                    } else {
                        "-".into()
                    };
                    format!("{db}/{ph}")
                });
            let _ = write!(out, " {cell:>24}");
        }
        out.push('\n');
    }
    out
}

/// One line per run.
pub fn das_table(rows: &[DasRow]) -> String {
    let mut out = format!(
        "{:>10} {:>9} {:>9} {:>5} {:>11} {:>8} {:>15} {:>13}\n",
        "sweep",
        "fs_hz",
        "fc_hz",
        "bits",
        "distance_in",
        "samples",
        "final_error_in",
        "max_error_in"
    );
    for r in rows {
        let _ = writeln!(
            out,
            "{:>10} {:>9.1} {:>9.1} {:>5} {:>11.3} {:>8} {:>15.3e} {:>13.3e}",
            r.sweep,
            r.fs_hz,
            r.fc_hz,
            r.bits,
            r.distance_in,
            r.samples,
            r.final_error_in,
            r.max_error_in
        );
    }
    out
}
