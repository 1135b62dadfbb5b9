//! `iarctl experiment run`: a set of the report's experiments, in-process under the
//! virtual clock (`--virtual`, stored in `--db`) or on the daemon's live lab (stored
//! in the daemon's own run store), printed as a table, JSON, CSV or the Appendix E
//! log once it ends.

use super::Failure;
use super::client::{self, Conn};
use super::experiment_cmd::{parse_format, render_set};
use anyhow::Context;
use clap::Args;
use iar::experiment::plot;
use iar::experiment::record::{
    Conditions, Mode, NewSet, RunRecord, SetEstimator, SetRecord, SetStatus, Source,
};
use iar::experiment::runner::{run_stored_with, system_unix_s};
use iar::experiment::scheme::SetPlan;
use iar::experiment::store::Store;
use iar::experiment::virtual_rig::VirtualRig;
use iar::grpc::pb;
use iar::lab::virtual_lab::{VirtualLab, VirtualLabConfig};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct RunArgs {
    /// 1 single, 2 ZUPT, 3 ZUPT & unknown base, 4 ZUPT & known base, 5 two bases
    /// (M1), 6 two bases (M2).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=6))]
    scheme: u8,
    #[arg(long, default_value = "50", value_parser = clap::value_parser!(u32).range(1..=10_000))]
    runs: u32,
    /// correct (SPEC §6.4's mathematics) or compat-1989 (the listing, defects included).
    #[arg(long, default_value = "correct", value_parser = ["correct", "compat-1989"])]
    mode: String,
    /// Sampling rate of the virtual lab (the live daemon runs at its own rate).
    #[arg(long, value_name = "HZ", allow_hyphen_values = true, value_parser = crate::cli::positive)]
    rate: Option<f64>,
    /// Run in-process on the simulated lab under the virtual clock (no daemon).
    #[arg(long = "virtual")]
    virtual_lab: bool,
    /// The virtual lab's seed.
    #[arg(long, default_value = "1", requires = "virtual_lab")]
    seed: u64,
    /// The virtual lab's DAS.
    #[arg(long, value_enum, default_value = "ad1170", requires = "virtual_lab")]
    das: crate::cli::DasArg,
    /// Start from the listing's calibrate_QA2000 (always, for the virtual lab).
    #[arg(long)]
    recalibrate: bool,
    /// Keep each run's trace (position and encoder at the sample rate).
    #[arg(long)]
    trace: bool,
    /// table, json, csv or log (the report's Appendix E format).
    #[arg(long, default_value = "table")]
    format: String,
    /// Draw the set's error histogram to FILE (.svg or .png).
    #[arg(long, value_name = "FILE")]
    plot: Option<PathBuf>,
    /// The estimator: formula (the report's compensation), kalman, or smoother
    /// (kalman, each run then RTS-smoothed: its smoothed error and σ beside the causal
    /// ones). Virtual: formula when not given. Live: the daemon's `[engine] estimator`
    /// when not given; smoother smooths a Kalman daemon's runs as a virtual set's.
    #[arg(long, value_parser = ["formula", "kalman", "smoother"])]
    estimator: Option<String>,
    /// The run store for --virtual (default: the user's state directory).
    #[arg(long, value_name = "FILE")]
    db: Option<PathBuf>,
}

/// `$XDG_STATE_HOME/iar/experiments.sqlite`, or `~/.local/state/iar/…`.
pub fn default_db() -> PathBuf {
    let base = std::env::var_os("XDG_STATE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/state")))
        .unwrap_or_else(|| PathBuf::from("."));
    base.join("iar").join("experiments.sqlite")
}

fn progress(runs: u32) -> Option<indicatif::ProgressBar> {
    std::io::stderr().is_terminal().then(|| {
        let pb = indicatif::ProgressBar::new(runs as u64);
        pb.set_style(
            indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} runs  {msg}  {elapsed}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        pb
    })
}

fn print_set(
    set: &SetRecord,
    runs: &[RunRecord],
    format: &str,
    plot_to: Option<&Path>,
) -> Result<(), Failure> {
    let f = parse_format(format).map_err(|e| Failure::Usage(e.to_string()))?;
    let text = render_set(set, runs, f)?;
    if let Some(p) = plot_to {
        plot::error_histogram(set, runs, p)?;
        eprintln!("wrote {}", p.display());
    }
    std::io::stdout().lock().write_all(text.as_bytes())?;
    Ok(())
}

pub fn run(conn: Conn, a: RunArgs) -> Result<(), Failure> {
    // Refuse a bad --format before running anything.
    parse_format(&a.format).map_err(|e| Failure::Usage(e.to_string()))?;
    let mode = Mode::from_name(&a.mode).expect("clap checked the mode");
    if a.virtual_lab {
        run_virtual(a, mode)
    } else {
        if a.rate.is_some() || a.db.is_some() {
            return Err(Failure::Usage(
                "--rate and --db apply to --virtual; the daemon runs at its own rate (iarctl set-rate) and keeps its own store".into(),
            ));
        }
        run_live(conn, a, mode)
    }
}

fn run_virtual(a: RunArgs, mode: Mode) -> Result<(), Failure> {
    let rate = a.rate.unwrap_or(300.0);
    let profile: iar::das::DasProfile = a.das.into();
    let check = match profile {
        iar::das::DasProfile::Ad1170 => iar::das::ad1170::driver::check_rate(rate),
        iar::das::DasProfile::Modern => iar::das::modern::check_rate(rate),
    };
    check.map_err(|e| {
        Failure::Usage(format!(
            "invalid value '{rate}' for '--rate': {}",
            e.message
        ))
    })?;
    let db = a.db.clone().unwrap_or_else(default_db);
    let store = Store::open(&db).with_context(|| format!("opening {}", db.display()))?;
    let set_estimator = SetEstimator::from_name(a.estimator.as_deref().unwrap_or("formula"))
        .expect("clap checked the estimator");
    let estimator = set_estimator.engine();
    let d = VirtualLabConfig::default();
    let cfg = VirtualLabConfig {
        das: profile,
        seed: a.seed,
        rate_hz: rate,
        engine: iar::engine::EngineConfig {
            estimator,
            ..d.engine
        },
        ..d
    };
    let lab = VirtualLab::new(&cfg).map_err(|e| anyhow::anyhow!("virtual lab: {e}"))?;
    let info = lab.das_info().clone();
    let zupt = cfg.engine.zupt_samples;
    // No cancellation flag: an interrupted process leaves the set `running`, and the
    // store marks it `interrupted` at the next open (kill -9 is tested).
    let mut rig = VirtualRig::new(lab, zupt);
    rig.set_smoothing(set_estimator == SetEstimator::Smoother)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let set = NewSet {
        scheme: a.scheme,
        mode,
        runs_asked: a.runs,
        conditions: Conditions {
            rate_hz: info.rate_hz,
            filter_hz: info.filter_hz,
            range_g: info.range_g,
            method: cfg.engine.method.name().into(),
            das_profile: info.profile.clone(),
            seed: Some(a.seed),
            source: Source::Virtual,
        },
        software_version: env!("CARGO_PKG_VERSION").to_string(),
    };
    let plan = SetPlan {
        scheme: a.scheme,
        mode,
        runs: a.runs,
        trace: a.trace,
        calibration: None,
    };
    let bar = progress(a.runs);
    let started = std::time::Instant::now();
    let outcome = run_stored_with(
        &mut rig,
        &plan,
        &store,
        &set,
        Some(set_estimator),
        &system_unix_s,
        |id| eprintln!("experiment set {id} in {}", db.display()),
        |_, r| {
            if let Some(b) = &bar {
                b.inc(1);
                b.set_message(format!("err {:+.4} in", r.err_in));
            }
        },
    )
    .with_context(|| format!("run store {}", db.display()))?;
    if let Some(b) = bar {
        b.finish_and_clear();
    }
    let wall = started.elapsed().as_secs_f64();
    let virtual_s = rig.lab().time_total_s();
    eprintln!(
        "{} runs in {wall:.2} s wall for {virtual_s:.0} s of virtual time ({:.0}× real time)",
        outcome.runs.len(),
        virtual_s / wall.max(1e-9)
    );
    let (record, runs) = store.get_set(outcome.set_id).map_err(anyhow::Error::from)?;
    print_set(&record, &runs, &a.format, a.plot.as_deref())?;
    match outcome.status {
        SetStatus::Completed => Ok(()),
        s => Err(Failure::Other(anyhow::anyhow!(
            "experiment set {} {}: {}",
            outcome.set_id,
            s.name(),
            outcome.error.unwrap_or_default()
        ))),
    }
}

fn run_live(conn: Conn, a: RunArgs, mode: Mode) -> Result<(), Failure> {
    use pb::experiment_service_client::ExperimentServiceClient;
    client::runtime()?.block_on(async {
        let mut c = ExperimentServiceClient::new(client::connect(&conn).await?);
        let req = pb::StartExperimentRequest {
            scheme: a.scheme as u32,
            runs: a.runs,
            mode: match mode {
                Mode::Correct => pb::ExperimentMode::Correct,
                Mode::Compat1989 => pb::ExperimentMode::Compat1989,
            } as i32,
            trace: a.trace,
            recalibrate: a.recalibrate,
            // iarctl holds no lease beyond its own call: the call owns the set.
            detach: false,
            estimator: a.estimator.clone(),
        };
        let mut stream = c
            .start_experiment(client::req(&conn, req)?)
            .await?
            .into_inner();
        let bar = progress(a.runs);
        let mut set_id = None;
        let end: Result<(), tonic::Status> = loop {
            match stream.message().await {
                Ok(Some(ev)) => {
                    set_id = Some(ev.set_id);
                    match ev.event {
                        Some(pb::experiment_event::Event::Run(r)) => {
                            if let Some(b) = &bar {
                                b.inc(1);
                                b.set_message(format!("err {:+.4} in", r.err_in));
                            } else {
                                eprintln!("run {} err {:+.6} in", r.run, r.err_in);
                            }
                        }
                        Some(pb::experiment_event::Event::Started(s)) => {
                            eprintln!("experiment set {} started on the daemon", s.id);
                        }
                        Some(pb::experiment_event::Event::Summary(_)) => break Ok(()),
                        // Only the published channels carry a set's end this way.
                        Some(pb::experiment_event::Event::Ended(_)) | None => {}
                    }
                }
                Ok(None) => break Ok(()),
                Err(s) => break Err(s),
            }
        };
        if let Some(b) = bar {
            b.finish_and_clear();
        }
        if let Some(id) = set_id {
            let e = c
                .get_experiment(client::req(&conn, pb::GetExperimentRequest { id })?)
                .await?
                .into_inner();
            let set = e
                .set
                .as_ref()
                .ok_or_else(|| anyhow::anyhow!("the daemon sent a set without its record"))?;
            let record = iar::grpc::experiment::set_from_pb(set).map_err(|m| anyhow::anyhow!(m))?;
            let runs: Vec<RunRecord> = e
                .runs
                .iter()
                .map(iar::grpc::experiment::run_from_pb)
                .collect();
            print_set(&record, &runs, &a.format, a.plot.as_deref())?;
        }
        end.map_err(Failure::from)
    })
}

/// `iarctl experiment show ID --run N --plot FILE`: one run's trace.
pub fn plot_trace(db: &Path, id: i64, run: u32, to: &Path) -> Result<(), Failure> {
    if !db.exists() {
        return Err(Failure::Other(anyhow::anyhow!(
            "{}: no experiment database there",
            db.display()
        )));
    }
    let store = Store::open(db).with_context(|| format!("opening {}", db.display()))?;
    let points = store.trace(id, run).map_err(anyhow::Error::from)?;
    if points.is_empty() {
        return Err(Failure::Other(anyhow::anyhow!(
            "set {id} run {run} has no trace in {} (run the set with --trace)",
            db.display()
        )));
    }
    plot::trace(&points, &format!("set {id}, run {run}"), to)?;
    eprintln!("wrote {}", to.display());
    Ok(())
}
