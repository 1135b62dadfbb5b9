//! Recordings through the position engine: `iarctl replay FILE --positions`,
//! `iarctl replay FILE --compare A.toml B.toml`, and `iarctl process FILES…` (the
//! report's MULTTRAP / MULTSIMP / MULTADAM). Everything goes through
//! [`iar::process::run`], the DAS → engine step the live and virtual labs use.

use super::Failure;
use iar::das::replay::ReplayDas;
use iar::das::{DasError, DasErrorKind};
use iar::dsp::Method;
use iar::engine::{Compensation, Engine, EngineConfig, MotionState};
use iar::process;
use iar::study::output::{self, Format};
use std::io::Write;
use std::path::{Path, PathBuf};

/// `--method`: the canonical names and the report's menu names.
pub fn parse_method(s: &str) -> Result<Method, String> {
    Method::from_name(s).ok_or_else(|| {
        "not an integrator (trapezoidal, adams-moulton-3 alias simpson, simpson-1-3, \
         adams-bashforth-listing alias adams-bashforth)"
            .into()
    })
}

/// The engine's state as snake_case (`AtRest` → `at_rest`).
fn state_name(s: MotionState) -> String {
    let mut out = String::new();
    for (i, c) in format!("{s:?}").chars().enumerate() {
        if c.is_ascii_uppercase() {
            if i > 0 {
                out.push('_');
            }
            out.push(c.to_ascii_lowercase());
        } else {
            out.push(c);
        }
    }
    out
}

/// What a recording's engine is configured with (the rate is the recording's).
#[derive(Debug, Clone, Copy)]
pub struct EngineSetup {
    pub method: Method,
    pub compensation: Compensation,
    pub rest_accel_mean_in_s2: Option<f64>,
    pub rest_accel_std_in_s2: Option<f64>,
}

impl EngineSetup {
    fn engine(&self, rate_hz: f64) -> Engine {
        let d = EngineConfig::default();
        Engine::new(EngineConfig {
            method: self.method,
            rate_hz,
            compensation: self.compensation,
            rest_accel_mean_in_s2: self
                .rest_accel_mean_in_s2
                .unwrap_or(d.rest_accel_mean_in_s2),
            rest_accel_std_in_s2: self.rest_accel_std_in_s2.unwrap_or(d.rest_accel_std_in_s2),
            ..d
        })
    }
}

fn open(path: &Path) -> Result<ReplayDas, Failure> {
    iar::mcap_log::read::open_recording(path, None, 5.0).map_err(|e| {
        if e.kind == DasErrorKind::InvalidConfiguration {
            // Only a legacy file (no header, so no rate) is refused this way.
            Failure::Other(anyhow::anyhow!(
                "{}: a legacy (values-only) recording has no header; the engine needs a CSV recording's rate",
                path.display()
            ))
        } else {
            Failure::Other(anyhow::anyhow!(e.message))
        }
    })
}

/// A run that ended on anything but the recording's end line: an error naming the
/// file and line, after the samples before it were processed.
fn clean_end(end: &DasError, samples: u64) -> Result<(), Failure> {
    if end.kind == DasErrorKind::EndOfRecording {
        Ok(())
    } else {
        Err(Failure::Other(anyhow::anyhow!(
            "{} (the {samples} samples before it were processed)",
            end.message
        )))
    }
}

#[derive(serde::Serialize)]
struct PositionRow<'a> {
    index: u64,
    time_s: f64,
    accel_g: f64,
    position_in: f64,
    velocity_in_s: f64,
    state: &'a str,
    /// The engine's 1-σ of `position_in`.
    position_sigma_in: f64,
}

/// `iarctl replay FILE --positions [--dump]`.
pub fn positions(file: &Path, setup: EngineSetup, dump: bool) -> Result<(), Failure> {
    let mut das = open(file)?;
    let rate = das.rate_hz();
    let mut engine = setup.engine(rate);
    let stdout = std::io::stdout();
    let mut csv = dump.then(|| csv::Writer::from_writer(stdout.lock()));
    let mut write_err = None;
    let run = process::run(&mut das, &mut engine, |s, e| {
        if let (Some(w), None) = (csv.as_mut(), &write_err) {
            let state = state_name(e.state);
            if let Err(err) = w.serialize(PositionRow {
                index: s.index,
                time_s: s.time_s,
                accel_g: s.accel_g,
                position_in: e.position_in,
                velocity_in_s: e.velocity_in_s,
                state: &state,
                position_sigma_in: e.position_sigma_in,
            }) {
                write_err = Some(err);
            }
        }
    });
    if let Some(mut w) = csv {
        w.flush()?;
    }
    if let Some(e) = write_err {
        return Err(Failure::Other(e.into()));
    }
    let s = run.summary;
    if !dump {
        let last = s.last.unwrap_or_default();
        let mut o = stdout.lock();
        writeln!(o, "samples: {}", s.samples)?;
        writeln!(o, "gaps: {}", s.gaps)?;
        writeln!(o, "lost_samples: {}", s.lost_samples)?;
        writeln!(o, "rate_hz: {rate}")?;
        writeln!(o, "method: {}", setup.method.name())?;
        writeln!(o, "duration_s: {}", last.sample_time_s)?;
        writeln!(o, "final_position_in: {}", last.position_in)?;
        writeln!(o, "final_velocity_in_s: {}", last.velocity_in_s)?;
        writeln!(o, "final_position_sigma_in: {}", last.position_sigma_in)?;
    }
    clean_end(&run.end, s.samples)
}

/// An engine configuration file for `--compare`: only keys the engine has today.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct EngineFile {
    #[serde(default, deserialize_with = "de_method")]
    method: Option<Method>,
    #[serde(default, deserialize_with = "de_finite")]
    scale_factor: Option<f64>,
    #[serde(default, deserialize_with = "de_finite")]
    bias_g: Option<f64>,
    #[serde(default, deserialize_with = "de_finite")]
    bias_rate_g_per_s: Option<f64>,
    #[serde(default, deserialize_with = "de_finite")]
    rest_accel_mean_in_s2: Option<f64>,
    #[serde(default, deserialize_with = "de_finite")]
    rest_accel_std_in_s2: Option<f64>,
}

fn de_method<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<Method>, D::Error> {
    let s: String = serde::Deserialize::deserialize(d)?;
    parse_method(&s).map(Some).map_err(|why| {
        serde::de::Error::custom(format!("method {:?}: {why}", iar::daemon::clip(&s)))
    })
}

fn de_finite<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<f64>, D::Error> {
    let v: f64 = serde::Deserialize::deserialize(d)?;
    if v.is_finite() {
        Ok(Some(v))
    } else {
        Err(serde::de::Error::custom(format!(
            "{v} is not a finite number"
        )))
    }
}

/// Reads an engine configuration; errors name the file, the line and the key.
pub fn load_engine_file(path: &Path) -> Result<EngineSetup, Failure> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| Failure::Usage(format!("--compare {}: {e}", path.display())))?;
    let f: EngineFile = toml::from_str(&text).map_err(|e| {
        let line = e
            .span()
            .map(|s| text[..s.start.min(text.len())].matches('\n').count() + 1);
        let msg = e.message().trim().to_string();
        Failure::Usage(match line {
            Some(l) => format!("{}:{l}: {msg}", path.display()),
            None => format!("{}: {msg}", path.display()),
        })
    })?;
    let d = Compensation::default();
    Ok(EngineSetup {
        method: f.method.unwrap_or(Method::Trapezoidal),
        compensation: Compensation {
            scale_factor: f.scale_factor.unwrap_or(d.scale_factor),
            bias_g: f.bias_g.unwrap_or(d.bias_g),
            bias_rate_g_per_s: f.bias_rate_g_per_s.unwrap_or(d.bias_rate_g_per_s),
        },
        rest_accel_mean_in_s2: f.rest_accel_mean_in_s2,
        rest_accel_std_in_s2: f.rest_accel_std_in_s2,
    })
}

/// `iarctl replay FILE --compare A.toml B.toml`: the same samples through both.
pub fn compare(file: &Path, configs: &[PathBuf]) -> Result<(), Failure> {
    let [a_path, b_path] = configs else {
        return Err(Failure::Usage("'--compare' takes two files".into()));
    };
    let setups = [load_engine_file(a_path)?, load_engine_file(b_path)?];
    let mut finals = Vec::new();
    for setup in &setups {
        let mut das = open(file)?;
        let mut engine = setup.engine(das.rate_hz());
        let run = process::run(&mut das, &mut engine, |_, _| {});
        clean_end(&run.end, run.summary.samples)?;
        finals.push(run.summary);
    }
    let (a, b) = (finals[0], finals[1]);
    let (la, lb) = (a.last.unwrap_or_default(), b.last.unwrap_or_default());
    let mut o = std::io::stdout().lock();
    writeln!(o, "samples: {}", a.samples)?;
    writeln!(o, "a: {}", a_path.display())?;
    writeln!(o, "a_final_position_in: {}", la.position_in)?;
    writeln!(o, "a_final_velocity_in_s: {}", la.velocity_in_s)?;
    writeln!(o, "b: {}", b_path.display())?;
    writeln!(o, "b_final_position_in: {}", lb.position_in)?;
    writeln!(o, "b_final_velocity_in_s: {}", lb.velocity_in_s)?;
    writeln!(o, "difference_in: {}", lb.position_in - la.position_in)?;
    Ok(())
}

#[derive(clap::Args)]
pub struct ProcessArgs {
    /// Recordings made with `iarctl record --move … --table-positions`; the first
    /// sets the scale factor.
    #[arg(required = true, value_name = "FILES")]
    files: Vec<PathBuf>,
    /// The integrator applied twice (MULTTRAP: trapezoidal, MULTSIMP: simpson,
    /// MULTADAM: adams-bashforth).
    #[arg(long, default_value = "trapezoidal", value_parser = parse_method)]
    method: Method,
    /// Samples at rest at the start of each run, averaged for its bias; default:
    /// each file's `move_sample` header (the samples before the move was sent).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    rest_samples: Option<u64>,
    /// Also each run through the Kalman filter, smoothed (RTS): zero velocity over
    /// the rest before the move and the rest detected after it; its own scale factor
    /// from run 1's smoothed distance. Adds smoothed_in, smoothed_error_in and
    /// smoothed_sigma_in (the end position is what is measured, so the table's end
    /// position is never a fix).
    #[arg(long)]
    smooth: bool,
    #[arg(long, value_enum, default_value = "table")]
    format: Format,
}

/// One run as the report's programs print it.
#[derive(Debug, Clone, serde::Serialize)]
struct RunRow {
    run: usize,
    file: String,
    samples: u64,
    rest_samples: u64,
    bias_g: f64,
    scale_factor: f64,
    computed_in: f64,
    encoder_in: f64,
    position_error_in: f64,
    velocity_error_in_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    smoothed_scale_factor: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    smoothed_in: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    smoothed_error_in: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    smoothed_sigma_in: Option<f64>,
}

struct Recording {
    path: PathBuf,
    rate_hz: f64,
    encoder_in: f64,
    rest_samples: u64,
    bias_g: f64,
}

fn header_value(das: &ReplayDas, key: &str, hint: &str) -> Result<f64, Failure> {
    das.header_f64(key)
        .map_err(|e| Failure::Other(anyhow::anyhow!(e.message)))?
        .ok_or_else(|| {
            Failure::Other(anyhow::anyhow!(
                "{}: no {key} in its header ({hint})",
                das.path().display()
            ))
        })
}

/// The header's table distance, the rest stretch and its mean (the run's bias).
fn survey(path: &Path, rest_samples: Option<u64>) -> Result<Recording, Failure> {
    let mut das = open(path)?;
    let record_hint = "record it with --table-positions";
    let start = header_value(&das, "table_start_in", record_hint)?;
    let end = header_value(&das, "table_end_in", record_hint)?;
    let rest = match rest_samples {
        Some(n) => n,
        None => {
            let k = header_value(&das, "move_sample", "give --rest-samples N")?;
            if k.fract() != 0.0 || k < 0.0 {
                return Err(Failure::Other(anyhow::anyhow!(
                    "{}: header move_sample {k} is not a sample index",
                    path.display()
                )));
            }
            if k == 0.0 {
                return Err(Failure::Other(anyhow::anyhow!(
                    "{}: the move was sent before the first sample, so no samples at rest give the bias (record with --move-delay > 0, or give --rest-samples N)",
                    path.display()
                )));
            }
            k as u64
        }
    };
    let bias_g = process::mean_accel_g(&mut das, rest).map_err(|e| {
        Failure::Other(anyhow::anyhow!(
            "{}: averaging the first {rest} samples for the bias: {}",
            path.display(),
            e.message
        ))
    })?;
    Ok(Recording {
        path: path.to_path_buf(),
        rate_hz: das.rate_hz(),
        encoder_in: end - start,
        rest_samples: rest,
        bias_g,
    })
}

/// The run through the engine with its bias and `scale_factor`: (samples, final
/// position, final velocity).
fn integrate(r: &Recording, method: Method, scale_factor: f64) -> Result<(u64, f64, f64), Failure> {
    let mut das = open(&r.path)?;
    let setup = EngineSetup {
        method,
        compensation: Compensation {
            scale_factor,
            bias_g: r.bias_g,
            bias_rate_g_per_s: 0.0,
        },
        rest_accel_mean_in_s2: None,
        rest_accel_std_in_s2: None,
    };
    let mut engine = setup.engine(r.rate_hz);
    let run = process::run(&mut das, &mut engine, |_, _| {});
    clean_end(&run.end, run.summary.samples)?;
    let last = run.summary.last.unwrap_or_default();
    Ok((run.summary.samples, last.position_in, last.velocity_in_s))
}

/// The run through the Kalman filter with its bias and `scale_factor`, smoothed:
/// the smoothed final position and its σ.
fn integrate_smoothed(
    r: &Recording,
    method: Method,
    scale_factor: f64,
) -> Result<(f64, f64), Failure> {
    let mut das = open(&r.path)?;
    let setup = EngineSetup {
        method,
        compensation: Compensation {
            scale_factor,
            bias_g: r.bias_g,
            bias_rate_g_per_s: 0.0,
        },
        rest_accel_mean_in_s2: None,
        rest_accel_std_in_s2: None,
    };
    let mut cfg = *setup.engine(r.rate_hz).config();
    cfg.estimator = iar::engine::Estimator::Kalman;
    let mut engine = Engine::new(cfg);
    let (run, s) = process::run_smoothed(&mut das, &mut engine, r.rest_samples)
        .map_err(|e| Failure::Other(anyhow::anyhow!("{}: {e}", r.path.display())))?;
    clean_end(&run.end, run.summary.samples)?;
    let last = s.len() - 1;
    Ok((s.position_in(last), s.position_sigma_in(last)))
}

/// `iarctl process FILES…`.
pub fn process_runs(args: ProcessArgs) -> Result<(), Failure> {
    let mut rows: Vec<RunRow> = Vec::new();
    let mut scale_factor = None;
    let mut smoothed_sf: Option<f64> = None;
    let mut result = Ok(());
    for (i, path) in args.files.iter().enumerate() {
        let mut step = || -> Result<RunRow, Failure> {
            let r = survey(path, args.rest_samples)?;
            let sf = match scale_factor {
                Some(sf) => sf,
                None => {
                    // The first run calibrates: encoder distance / computed distance.
                    let (_, raw_in, _) = integrate(&r, args.method, 1.0)?;
                    let sf = r.encoder_in / raw_in;
                    if !(sf.is_finite() && sf != 0.0) {
                        return Err(Failure::Other(anyhow::anyhow!(
                            "{}: run 1 computed {raw_in} in against the encoder's {} in: no scale factor",
                            path.display(),
                            r.encoder_in
                        )));
                    }
                    sf
                }
            };
            let (samples, computed_in, velocity_in_s) = integrate(&r, args.method, sf)?;
            scale_factor = Some(sf);
            let smoothed = if args.smooth {
                let ssf = match smoothed_sf {
                    Some(s) => s,
                    None => {
                        let (raw_in, _) = integrate_smoothed(&r, args.method, 1.0)?;
                        r.encoder_in / raw_in
                    }
                };
                smoothed_sf = Some(ssf);
                Some((ssf, integrate_smoothed(&r, args.method, ssf)?))
            } else {
                None
            };
            Ok(RunRow {
                run: i + 1,
                file: path.display().to_string(),
                samples,
                rest_samples: r.rest_samples,
                bias_g: r.bias_g,
                scale_factor: sf,
                computed_in,
                encoder_in: r.encoder_in,
                position_error_in: computed_in - r.encoder_in,
                velocity_error_in_s: velocity_in_s,
                smoothed_scale_factor: smoothed.map(|s| s.0),
                smoothed_in: smoothed.map(|s| s.1.0),
                smoothed_error_in: smoothed.map(|s| s.1.0 - r.encoder_in),
                smoothed_sigma_in: smoothed.map(|s| s.1.1),
            })
        };
        match step() {
            Ok(row) => rows.push(row),
            Err(e) => {
                result = Err(e);
                break;
            }
        }
    }
    // The runs done before a bad one are still reported.
    if rows.is_empty() {
        return result;
    }
    let mut o = std::io::stdout().lock();
    match args.format {
        Format::Json => output::write_json(&rows, &mut o)?,
        Format::Csv => output::write_csv(&rows, &mut o)?,
        Format::Table => o.write_all(table(&rows, args.method).as_bytes())?,
    }
    result
}

fn table(rows: &[RunRow], method: Method) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(s, "integration: {} (applied twice)", method.report_name());
    let _ = writeln!(
        s,
        "{:>3}  {:>11}  {:>11}  {:>11}  {:>14}  {:>12}  {:>10}  file",
        "run", "computed_in", "encoder_in", "error_in", "vel_err_in_s", "scale_factor", "bias_g"
    );
    for r in rows {
        let _ = writeln!(
            s,
            "{:>3}  {:>11.6}  {:>11.6}  {:>+11.6}  {:>+14.6}  {:>12.8}  {:>+10.7}  {}",
            r.run,
            r.computed_in,
            r.encoder_in,
            r.position_error_in,
            r.velocity_error_in_s,
            r.scale_factor,
            r.bias_g,
            r.file
        );
        if let (Some(e), Some(sg)) = (r.smoothed_error_in, r.smoothed_sigma_in) {
            let _ = writeln!(s, "     smoothed: error {e:+.6} in, σ {sg:.6} in");
        }
    }
    // The report's set statistics over the runs the scale factor did not come from.
    let errs: Vec<f64> = rows.iter().skip(1).map(|r| r.position_error_in).collect();
    if !errs.is_empty() {
        let n = errs.len() as f64;
        let mean = errs.iter().sum::<f64>() / n;
        let std = (errs.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / n).sqrt();
        let max = errs
            .iter()
            .fold(0.0f64, |m, e| if e.abs() > m.abs() { *e } else { m });
        let _ = writeln!(
            s,
            "runs 2..{}: mean error {mean:+.6} in, std {std:.6} in (population), max {max:+.6} in",
            rows.len()
        );
    }
    let _ = writeln!(
        s,
        "run 1 sets the scale factor (its error is 0 by construction)"
    );
    s
}
