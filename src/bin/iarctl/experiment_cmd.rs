//! `iarctl experiment list | show ID | export ID`: a run store's sets as a table,
//! JSON, CSV or the report's Appendix E log.

use crate::cli::ExperimentCommand;
use crate::experiment_run;
use anyhow::{Context, bail};
use iar::experiment::plot;
use iar::experiment::record::{RunRecord, SetRecord, scheme_title};
use iar::experiment::report::{self, fmt_g};
use iar::experiment::store::{Store, StoreError};
use std::io::Write;
use std::path::Path;

/// The output formats of `list`, `show` and `export` (the library's, shared with the
/// web console's downloads).
pub(crate) use report::Format;

pub(crate) fn parse_format(s: &str) -> anyhow::Result<Format> {
    Format::parse(s).map_err(|e| anyhow::anyhow!("--format {e}"))
}

/// Opens an existing store (reading commands never create one).
fn open(db: &Path) -> anyhow::Result<Store> {
    if !db.exists() {
        bail!(
            "{}: no experiment database there (run a set first, or pass --db FILE)",
            db.display()
        );
    }
    Ok(Store::open(db)?)
}

fn get(store: &Store, db: &Path, id: i64) -> anyhow::Result<(SetRecord, Vec<RunRecord>)> {
    match store.get_set(id) {
        Err(e @ StoreError::NotFound { .. }) => Err(e).context(db.display().to_string()),
        r => Ok(r?),
    }
}

/// Unix seconds as RFC 3339 (UTC), or the number where it is no date.
fn when(t: f64) -> String {
    if (0.0..1e11).contains(&t) {
        let at = std::time::UNIX_EPOCH + std::time::Duration::from_secs_f64(t);
        humantime::format_rfc3339_seconds(at).to_string()
    } else {
        fmt_g(t, 0, 6)
    }
}

/// One line per set, newest first.
fn sets_table(sets: &[SetRecord]) -> String {
    let mut out = format!(
        "{:>5} {:>6} {:<24} {:<11} {:<11} {:>9} {:>9} {:<20}\n",
        "id", "scheme", "title", "mode", "status", "runs", "rate_hz", "started (UTC)"
    );
    for s in sets {
        out.push_str(&format!(
            "{:>5} {:>6} {:<24} {:<11} {:<11} {:>9} {:>9} {:<20}\n",
            s.id,
            s.scheme,
            scheme_title(s.scheme),
            s.mode.name(),
            s.status.name(),
            format!("{}/{}", s.runs_done, s.runs_asked),
            fmt_g(s.conditions.rate_hz, 0, 6),
            when(s.started_unix_s)
        ));
    }
    out
}

/// A set flattened for CSV.
#[derive(serde::Serialize)]
struct SetRow<'a> {
    id: i64,
    scheme: u8,
    mode: &'static str,
    status: &'static str,
    runs_asked: u32,
    runs_done: u32,
    rate_hz: f64,
    filter_hz: f64,
    range_g: f64,
    method: &'a str,
    das_profile: &'a str,
    seed: Option<u64>,
    source: &'static str,
    software_version: &'a str,
    started_unix_s: f64,
    ended_unix_s: Option<f64>,
    error: Option<&'a str>,
    estimator: Option<&'static str>,
}

impl<'a> From<&'a SetRecord> for SetRow<'a> {
    fn from(s: &'a SetRecord) -> Self {
        let c = &s.conditions;
        SetRow {
            id: s.id,
            scheme: s.scheme,
            mode: s.mode.name(),
            status: s.status.name(),
            runs_asked: s.runs_asked,
            runs_done: s.runs_done,
            rate_hz: c.rate_hz,
            filter_hz: c.filter_hz,
            range_g: c.range_g,
            method: &c.method,
            das_profile: &c.das_profile,
            seed: c.seed,
            source: c.source.name(),
            software_version: &s.software_version,
            started_unix_s: s.started_unix_s,
            ended_unix_s: s.ended_unix_s,
            error: s.error.as_deref(),
            estimator: s.estimator.map(|e| e.name()),
        }
    }
}

/// What `list` prints. `log` is every set's Appendix E log, oldest first: the file
/// the listing's log accumulated set after set.
fn render_list(db: &Path, format: &str) -> anyhow::Result<String> {
    let format = parse_format(format)?;
    let store = open(db)?;
    let sets = store.list_sets()?;
    Ok(match format {
        Format::Table => sets_table(&sets),
        Format::Json => serde_json::to_string_pretty(&sets)? + "\n",
        Format::Csv => {
            let mut w = csv::Writer::from_writer(Vec::new());
            for s in &sets {
                w.serialize(SetRow::from(s))?;
            }
            String::from_utf8(w.into_inner()?)?
        }
        Format::Log => {
            let mut out = String::new();
            for s in sets.iter().rev() {
                let (set, runs) = get(&store, db, s.id)?;
                out.push_str(&report::appendix_e_log(&set, &runs));
            }
            out.push('\n');
            out
        }
    })
}

/// What `show` and `export` write for one set.
pub(crate) fn render_set(
    set: &SetRecord,
    runs: &[RunRecord],
    format: Format,
) -> anyhow::Result<String> {
    Ok(report::render_set(set, runs, format)?)
}

/// `iarctl experiment list`: every set in the store, newest first.
pub fn list(db: &Path, format: &str) -> anyhow::Result<()> {
    let text = render_list(db, format)?;
    std::io::stdout().lock().write_all(text.as_bytes())?;
    Ok(())
}

/// `iarctl experiment show ID`: one set and its runs; with `plot`, its error histogram
/// too (SVG or PNG by the extension).
pub fn show(db: &Path, id: i64, format: &str, plot: Option<&Path>) -> anyhow::Result<()> {
    show_to(&mut std::io::stdout().lock(), db, id, format, plot)
}

fn show_to(
    w: &mut impl Write,
    db: &Path,
    id: i64,
    format: &str,
    plot: Option<&Path>,
) -> anyhow::Result<()> {
    let format = parse_format(format)?;
    let store = open(db)?;
    let (set, runs) = get(&store, db, id)?;
    let text = render_set(&set, &runs, format)?;
    // The figure first: a bad --plot fails before anything is printed.
    if let Some(p) = plot {
        plot::error_histogram(&set, &runs, p)?;
        eprintln!("wrote {}", p.display());
    }
    w.write_all(text.as_bytes())?;
    Ok(())
}

/// `iarctl experiment export ID`: one set to a file (or standard output).
pub fn export(db: &Path, id: i64, format: &str, out: Option<&Path>) -> anyhow::Result<()> {
    if format == "mcap" {
        return export_mcap(db, id, out);
    }
    let format = parse_format(format)?;
    let store = open(db)?;
    let (set, runs) = get(&store, db, id)?;
    let text = render_set(&set, &runs, format)?;
    match out {
        Some(p) => {
            std::fs::write(p, text).with_context(|| format!("writing {}", p.display()))?;
            eprintln!("wrote {}", p.display());
        }
        None => std::io::stdout().lock().write_all(text.as_bytes())?,
    }
    Ok(())
}

/// `iarctl experiment export ID --format mcap --out FILE`: the set's events and its
/// runs' traces (`mcap_log::experiment`).
fn export_mcap(db: &Path, id: i64, out: Option<&Path>) -> anyhow::Result<()> {
    let Some(p) = out else {
        bail!("--format mcap writes a binary file: give it (--out FILE.mcap)");
    };
    let store = open(db)?;
    let (set, runs) = get(&store, db, id)?;
    let mut traces = Vec::new();
    for r in &runs {
        match store.trace(id, r.run) {
            Ok(points) if !points.is_empty() => traces.push((r.run, points)),
            Ok(_) | Err(StoreError::NotFound { .. }) => {}
            Err(e) => return Err(e).context(db.display().to_string()),
        }
    }
    let f = std::fs::File::create(p).with_context(|| format!("writing {}", p.display()))?;
    iar::mcap_log::experiment::write_set(f, &set, &runs, &traces)
        .with_context(|| format!("writing {}", p.display()))?;
    eprintln!(
        "wrote {} ({} runs, {} traces)",
        p.display(),
        runs.len(),
        traces.len()
    );
    Ok(())
}

/// `iarctl experiment …`: `run` (`experiment_run`), `list`, `show` (a set, its
/// histogram, or with `--run` that run's trace) and `export`.
pub fn dispatch(conn: crate::client::Conn, c: ExperimentCommand) -> Result<(), crate::Failure> {
    let db = |db: Option<std::path::PathBuf>| db.unwrap_or_else(experiment_run::default_db);
    match c {
        ExperimentCommand::Run(args) => experiment_run::run(conn, args)?,
        ExperimentCommand::List { db: d, format } => list(&db(d), &format)?,
        ExperimentCommand::Show {
            id,
            db: d,
            format,
            plot,
            run,
        } => match (run, plot) {
            (Some(n), Some(p)) => experiment_run::plot_trace(&db(d), id, n, &p)?,
            (_, plot) => show(&db(d), id, &format, plot.as_deref())?,
        },
        ExperimentCommand::Export {
            id,
            db: d,
            format,
            out,
        } => export(&db(d), id, &format, out.as_deref())?,
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use iar::experiment::record::{Conditions, Mode, NewSet, SetStatus, Source};

    fn fixture(dir: &tempfile::TempDir) -> (std::path::PathBuf, i64, i64) {
        let db = dir.path().join("e.db");
        let s = Store::open(&db).unwrap();
        let new = |scheme| NewSet {
            scheme,
            mode: Mode::Correct,
            runs_asked: 2,
            conditions: Conditions {
                rate_hz: 300.03,
                filter_hz: 40.0,
                range_g: 1.0,
                method: "trapezoidal".into(),
                das_profile: "ad1170".into(),
                seed: Some(4),
                source: Source::Virtual,
            },
            software_version: "0.1.0".into(),
        };
        let a = s.begin_set(&new(1), 1_000_000_000.0).unwrap();
        for (n, err) in [(1, 0.5), (2, -0.25)] {
            s.add_run(
                a,
                &RunRecord {
                    run: n,
                    calc_in: 3.0 + err,
                    actual_in: 3.0,
                    err_in: err,
                    velocity_error_in_s: 0.0,
                    position_error_in: 0.0,
                    elapsed_s: 3.0,
                    b0_g: 0.0,
                    b1_g_per_s: 0.0,
                    scale_factor: 1.0,
                    sigma_in: f64::NAN,
                    smoothed_calc_in: f64::NAN,
                    smoothed_err_in: f64::NAN,
                    smoothed_sigma_in: f64::NAN,
                    zv: Default::default(),
                    lost_samples: 0,
                    bridged_samples: 0,
                },
                None,
            )
            .unwrap();
        }
        s.finish_set(a, SetStatus::Completed, 1_000_000_060.0, None)
            .unwrap();
        let b = s.begin_set(&new(2), 1_000_000_100.0).unwrap();
        s.finish_set(b, SetStatus::Cancelled, 1_000_000_101.0, Some("operator"))
            .unwrap();
        (db, a, b)
    }

    #[test]
    fn list_shows_newest_first_in_each_format() {
        let dir = tempfile::tempdir().unwrap();
        let (db, a, b) = fixture(&dir);
        let t = render_list(&db, "table").unwrap();
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 3, "{t}");
        assert!(lines[1].trim_start().starts_with(&format!("{b} ")), "{t}");
        assert!(
            lines[1].contains("cancelled") && lines[1].contains("0/2"),
            "{t}"
        );
        // 10⁹ s after the epoch is 2001-09-09T01:46:40Z.
        assert!(lines[2].contains("2001-09-09T01:46:40Z"), "{t}");
        assert!(
            lines[2].contains("SINGLE") && lines[2].contains("2/2"),
            "{t}"
        );
        let j: serde_json::Value =
            serde_json::from_str(&render_list(&db, "json").unwrap()).unwrap();
        assert_eq!(j[0]["id"], b);
        assert_eq!(j[1]["id"], a);
        let c = render_list(&db, "csv").unwrap();
        assert!(
            c.starts_with("id,scheme,mode,status,runs_asked,runs_done,rate_hz,"),
            "{c}"
        );
        assert_eq!(c.lines().count(), 3);
        // The log: the older set first, as the listing's log file grew.
        let l = render_list(&db, "log").unwrap();
        let single = l.find("\t\t\tSINGLE\n").unwrap();
        let zupt = l.find("\t\t\tZUPT ONLY\n").unwrap();
        assert!(single < zupt);
        assert!(
            l.contains("Mean Error =        0.125 (inches) STD =        0.375 (inches)"),
            "{l}"
        );
    }

    #[test]
    fn export_writes_each_format() {
        let dir = tempfile::tempdir().unwrap();
        let (db, a, _) = fixture(&dir);
        let out = dir.path().join("a.csv");
        export(&db, a, "csv", Some(&out)).unwrap();
        let text = std::fs::read_to_string(&out).unwrap();
        assert_eq!(text.lines().count(), 3);
        assert!(
            text.lines()
                .nth(2)
                .unwrap()
                .starts_with("2,2.75,3.0,-0.25,"),
            "{text}"
        );
        let out = dir.path().join("a.json");
        export(&db, a, "json", Some(&out)).unwrap();
        let j: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
        assert_eq!(j["summary"]["max_err_in"], 0.5);
        assert_eq!(j["runs"].as_array().unwrap().len(), 2);
    }

    #[test]
    fn bad_requests_are_named() {
        let dir = tempfile::tempdir().unwrap();
        let (db, a, _) = fixture(&dir);
        let mut sink = Vec::new();
        let e = format!(
            "{:#}",
            show_to(&mut sink, &db, 99, "table", None).unwrap_err()
        );
        assert_eq!(e, format!("{}: no experiment set with id 99", db.display()));
        let e = format!("{:#}", export(&db, a, "xml", None).unwrap_err());
        assert_eq!(
            e,
            "--format \"xml\": unknown format (use table, json, csv or log)"
        );
        let missing = dir.path().join("none.db");
        let e = format!("{:#}", list(&missing, "table").unwrap_err());
        assert!(
            e.starts_with(&format!("{}: no experiment database", missing.display())),
            "{e}"
        );
        assert!(!missing.exists(), "a reading command created a database");
        let plot = dir.path().join("h.bmp");
        let e = format!("{:#}", show(&db, a, "log", Some(&plot)).unwrap_err());
        assert!(
            e.contains("h.bmp") && e.contains("unsupported extension"),
            "{e}"
        );
    }

    #[test]
    fn show_draws_the_histogram() {
        let dir = tempfile::tempdir().unwrap();
        let (db, a, _) = fixture(&dir);
        let p = dir.path().join("h.svg");
        let mut out = Vec::new();
        show_to(&mut out, &db, a, "table", Some(&p)).unwrap();
        assert!(std::fs::read_to_string(&p).unwrap().contains("Freedman"));
        let text = String::from_utf8(out).unwrap();
        assert!(
            text.starts_with(&format!("set {a}: scheme 1 SINGLE (correct), completed")),
            "{text}"
        );
        assert!(
            text.ends_with("mean 0.125 in, std 0.375 in, max 0.5 in over 2 runs\n"),
            "{text}"
        );
    }
}
