//! `iarctl study integrators | response | table10 | das` (`study budget` is
//! `budget_cmd`): the library's studies, printed as a table, JSON or CSV, with the
//! report's figure on `--plot`.

use crate::Failure;
use crate::cli::{OutputArgs, StudyCommand, SweepArg};
use iar::dsp::ParamError;
use iar::study::{self, das, output::Format};
use std::io::Write;

pub fn run(c: StudyCommand) -> Result<(), Failure> {
    match c {
        StudyCommand::Budget(args) => crate::budget_cmd::run(args)?,
        StudyCommand::Table10 {
            runs,
            seed,
            format,
            estimators,
        } => table10(runs, seed, format, estimators)?,
        StudyCommand::Integrators { fs, duration, out } => {
            let rows = study::integrators::table(fs, duration).map_err(usage)?;
            if rows.is_empty() {
                return Err(Failure::Usage(format!(
                    "invalid value '{fs}' for '--fs': the folding frequency must reach 5 Hz"
                )));
            }
            emit(&rows, out.format, study::output::integrators_table)?;
            if let Some(p) = out.plot {
                study::plot::integrators(&rows, &p)?;
            }
        }
        StudyCommand::Response { fs, points, out } => {
            let rows = study::response::table(fs, points as usize).map_err(usage)?;
            emit(&rows, out.format, study::output::response_table)?;
            if let Some(p) = out.plot {
                study::plot::response(&rows, &p)?;
            }
        }
        StudyCommand::Das {
            sweep,
            fs,
            fc,
            bits,
            distance_in,
            out,
        } => das_study(sweep, fs, fc, bits, distance_in, out)?,
    }
    Ok(())
}

/// Table 10 (or, with `estimators`, schemes 1, 2 and 6 under the three estimators).
fn table10(runs: u32, seed: u64, format: Format, estimators: bool) -> Result<(), Failure> {
    let t0 = std::time::Instant::now();
    if estimators {
        let rows = study::table10::estimators(runs, seed).map_err(|e| anyhow::anyhow!(e))?;
        print_sets(&rows, format, runs, t0, study::table10::estimators_table)
    } else {
        let rows = study::table10::table10(runs, seed).map_err(|e| anyhow::anyhow!(e))?;
        print_sets(&rows, format, runs, t0, study::table10::table)
    }
}

/// §5.1: one point, or a sweep of one parameter (whose own flag it then refuses).
fn das_study(
    sweep: Option<SweepArg>,
    fs: Option<f64>,
    fc: Option<f64>,
    bits: Option<u32>,
    distance_in: f64,
    out: OutputArgs,
) -> Result<(), Failure> {
    let defaults = das::DasPoint::default();
    let base = das::DasPoint {
        fs_hz: fs.unwrap_or(defaults.fs_hz),
        fc_hz: fc.unwrap_or(defaults.fc_hz),
        bits: bits.unwrap_or(defaults.bits),
        distance_in,
    };
    let conflict = |flag: &str, why: &str| {
        Failure::Usage(format!("'{flag}' cannot be used with '--sweep {why}'"))
    };
    let rows = match sweep {
        None => vec![das::simulate(&base, "point").map_err(usage)?],
        Some(SweepArg::Bandwidth) => {
            if fc.is_some() {
                return Err(conflict("--fc", "bandwidth' (it sweeps fc"));
            }
            das::validate(&das::DasPoint {
                fc_hz: das::BANDWIDTHS_HZ[0],
                ..base
            })
            .map_err(usage)?;
            das::sweep(das::Sweep::Bandwidth, &base).map_err(usage)?
        }
        Some(SweepArg::Rate) => {
            if fs.is_some() || fc.is_some() {
                return Err(conflict("--fs/--fc", "rate' (it sweeps fs with fc = fs/4"));
            }
            das::sweep(das::Sweep::Rate, &base).map_err(usage)?
        }
        Some(SweepArg::Bits) => {
            if bits.is_some() {
                return Err(conflict("--bits", "bits' (it sweeps bits"));
            }
            das::validate(&base).map_err(usage)?;
            das::sweep(das::Sweep::Bits, &base).map_err(usage)?
        }
    };
    emit(&rows, out.format, study::output::das_table)?;
    if let Some(p) = out.plot {
        study::plot::das(&rows, &p)?;
    }
    Ok(())
}

/// Names the flag behind a library parameter.
fn usage(e: ParamError) -> Failure {
    let flag = match e.name {
        "fs_hz" => "--fs",
        "fc_hz" => "--fc",
        "bits" => "--bits",
        "distance_in" => "--distance-in",
        "duration_s" => "--duration",
        other => other,
    };
    Failure::Usage(format!(
        "invalid value '{}' for '{flag}': {}",
        e.value, e.reason
    ))
}

fn emit<T: serde::Serialize>(
    rows: &[T],
    format: Format,
    table: impl Fn(&[T]) -> String,
) -> Result<(), Failure> {
    let stdout = std::io::stdout();
    let mut w = stdout.lock();
    match format {
        Format::Table => w.write_all(table(rows).as_bytes())?,
        Format::Json => study::output::write_json(rows, &mut w)?,
        Format::Csv => study::output::write_csv(rows, &mut w)?,
    }
    Ok(())
}

/// Table 10's rows (either kind) as a table with the set count and wall time, or JSON/CSV.
fn print_sets<R: serde::Serialize>(
    rows: &[R],
    format: Format,
    runs: u32,
    t0: std::time::Instant,
    table: fn(&[R]) -> String,
) -> Result<(), Failure> {
    let mut out = std::io::stdout().lock();
    match format {
        Format::Table => {
            write!(out, "{}", table(rows))?;
            writeln!(
                out,
                "{} sets of {runs} runs in {:.1} s",
                rows.len(),
                t0.elapsed().as_secs_f64()
            )?;
        }
        Format::Json => study::output::write_json(rows, &mut out)?,
        Format::Csv => study::output::write_csv(rows, &mut out)?,
    }
    Ok(())
}
