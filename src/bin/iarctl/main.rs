//! iarctl: offline tools (studies, benchmarks) and, later, the daemon's client.

use clap::{Args, Parser, Subcommand};
use iar::bench;
use iar::dsp::ParamError;
use iar::study::{self, das, output::Format};
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

mod allan_cmd;
mod bench_cmd;
mod bench_safety;
mod bench_stream;
mod budget_cmd;
mod cert_cmd;
mod client;
mod das_cmd;
mod experiment_cmd;
mod experiment_run;
mod process_cmd;
mod safety_cmd;
mod table_cmd;

#[derive(Parser)]
#[command(
    name = "iarctl",
    version,
    about = "iar: the daemon's client, the table and DAS tools, the report's studies, benchmarks"
)]
struct Cli {
    #[command(flatten)]
    conn: client::Conn,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The report's numerical studies, offline.
    #[command(subcommand)]
    Study(StudyCommand),
    /// Throughput figures.
    #[command(subcommand)]
    Bench(BenchCommand),
    /// Makes a test CA, a server and a client certificate for iard's [tls] (rcgen).
    Cert(cert_cmd::CertArgs),
    /// Live position from the daemon, updating in place.
    Watch {
        /// Updates per second.
        #[arg(long, default_value = "20", allow_hyphen_values = true, value_parser = positive)]
        rate: f64,
        /// Exit after this many updates.
        #[arg(long)]
        count: Option<u64>,
    },
    /// The daemon's fault records and table link.
    Faults,
    /// Unlatches the daemon's faults (their records stay).
    ClearFaults,
    /// Emergency stop: the table stops at once and motion is refused until clear-faults.
    Estop,
    /// The daemon's status, calibration and configuration.
    Status,
    /// Zero-velocity update (the table must be at rest).
    Zupt {
        #[arg(long, default_value = "0")]
        samples: u32,
    },
    /// Sets the estimated position.
    SetPosition {
        #[arg(value_name = "IN", allow_hyphen_values = true, value_parser = finite)]
        position_in: f64,
    },
    /// Calibration through the daemon.
    #[command(subcommand)]
    Calibrate(client::CalibrateCommand),
    /// Sets the sampling rate (validated for the DAS).
    SetRate {
        #[arg(value_name = "HZ", allow_hyphen_values = true, value_parser = positive)]
        rate_hz: f64,
    },
    /// Selects the integrator (trapezoidal, simpson, simpson-1-3, adams-bashforth).
    SetMethod { method: String },
    /// The Anorad table (the ANORAD.BAS equivalent): through the daemon, or with
    /// `--port PATH|sim` directly on a serial line.
    Table(TableArgs),
    /// Records samples from a DAS to a file (1170SAMP, without its 2048-sample limit).
    Record(das_cmd::RecordArgs),
    /// Replays a recording and summarises it; --positions / --compare run it through
    /// the position engine.
    Replay(das_cmd::ReplayArgs),
    /// MULTTRAP / MULTSIMP / MULTADAM: a set of recorded runs through the engine —
    /// the first sets the scale factor; per run the bias, velocity and position error.
    Process(process_cmd::ProcessArgs),
    /// The AD1170 tools of Table 7 (voltmeter, ADCAL, ADSAVE, ADRECAL, 1170STOP).
    Adc(das_cmd::AdcArgs),
    /// Allan deviation of a rest recording or the simulated sensor at rest (IEEE Std
    /// 1293): noise terms, plot, Kalibr YAML, the sensor-model file.
    Allan(allan_cmd::AllanArgs),
    /// The report's experiments (§6.2, Table 10): run a set, list, show, export.
    #[command(subcommand)]
    Experiment(ExperimentCommand),
    /// Serves a simulated Anorad controller on a pseudo-terminal until stopped;
    /// prints the device path to open.
    TableSim {
        /// Model 9600-baud 7E2 character time (1.146 ms per character).
        #[arg(long)]
        char_timing: bool,
        /// Machine position at power-on.
        #[arg(long, value_name = "IN", default_value = "1.0", allow_hyphen_values = true, value_parser = finite)]
        start_in: f64,
        /// Upper travel limit (the lower is 0).
        #[arg(long, value_name = "IN", default_value = "12.0", allow_hyphen_values = true, value_parser = positive)]
        travel_max_in: f64,
    },
}

#[derive(Subcommand)]
enum ExperimentCommand {
    /// Runs a set of one scheme: in-process under the virtual clock (--virtual) or
    /// on the daemon's live lab.
    Run(experiment_run::RunArgs),
    /// Every set in a run store, newest first.
    List {
        #[arg(long, value_name = "FILE")]
        db: Option<PathBuf>,
        #[arg(long, default_value = "table")]
        format: String,
    },
    /// One set and its runs.
    Show {
        id: i64,
        #[arg(long, value_name = "FILE")]
        db: Option<PathBuf>,
        #[arg(long, default_value = "table")]
        format: String,
        /// Draw the set's error histogram to FILE (.svg or .png); with --run, that
        /// run's inertial position against the encoder (a set run with --trace).
        #[arg(long, value_name = "FILE")]
        plot: Option<PathBuf>,
        #[arg(long, value_name = "N", requires = "plot")]
        run: Option<u32>,
    },
    /// One set to a file (or standard output).
    Export {
        id: i64,
        #[arg(long, value_name = "FILE")]
        db: Option<PathBuf>,
        #[arg(long, default_value = "log")]
        format: String,
        #[arg(long, value_name = "FILE")]
        out: Option<PathBuf>,
    },
}

#[derive(Args)]
struct TableArgs {
    /// Serial device of the controller, or `sim` for a simulator in this process;
    /// without it, the table goes through the daemon.
    #[arg(long)]
    port: Option<String>,
    #[arg(long, default_value = "9600", value_parser = clap::value_parser!(u32).range(50..=4_000_000))]
    baud: u32,
    #[arg(long, default_value = "7", value_parser = clap::value_parser!(u8).range(5..=8))]
    data_bits: u8,
    #[arg(long, default_value = "even", value_parser = ["none", "even", "odd"])]
    parity: String,
    #[arg(long, default_value = "2", value_parser = clap::value_parser!(u8).range(1..=2))]
    stop_bits: u8,
    /// How long to wait for a move to finish before aborting it.
    #[arg(long, value_name = "S", default_value = "60", value_parser = positive)]
    timeout: f64,
    /// Through the daemon: send the move with no_wait under a motion lease that iarctl
    /// holds (heartbeats) until the table is still; if iarctl goes away, the daemon
    /// stops the table.
    #[arg(long)]
    no_wait: bool,
    #[command(subcommand)]
    command: TableCommand,
}

#[derive(Subcommand)]
pub(crate) enum TableCommand {
    /// Reads the position (Q).
    Position,
    /// Reads the status word (W).
    Status,
    /// Sends the listing's set-up sequence (address, MH, H, E, F, MA) and waits for homing.
    Setup,
    /// Homes the axis (H) and waits.
    Home,
    /// Moves to a position (A) and waits.
    MoveAbs {
        #[arg(value_name = "IN", allow_hyphen_values = true, value_parser = finite)]
        position_in: f64,
    },
    /// Moves by a distance (I) and waits.
    MoveInc {
        #[arg(value_name = "IN", allow_hyphen_values = true, value_parser = finite)]
        distance_in: f64,
    },
    /// Runs contour frames (`D…`, optionally ending in G) and waits.
    Contour { frames: String },
    /// Runs the experiments' standard move and reports distance and duration.
    StandardMove,
    /// Aborts motion with deceleration (X).
    Abort,
    /// Sends a command string as typed (validated first); prints Q and W replies.
    Raw { command: String },
}

#[derive(Args)]
struct OutputArgs {
    /// Output format.
    #[arg(long, value_enum, default_value = "table")]
    format: Format,
    /// Also draw the report's figure to FILE (.svg or .png).
    #[arg(long, value_name = "FILE")]
    plot: Option<PathBuf>,
}

#[derive(Subcommand)]
enum StudyCommand {
    /// Table 9: RSS error of each integrator on sampled unit sinusoids, 5 Hz steps.
    Integrators {
        /// Sampling rate.
        #[arg(long, value_name = "HZ", default_value = "100", allow_hyphen_values = true, value_parser = positive)]
        fs: f64,
        /// Length of each sinusoid.
        #[arg(long, value_name = "S", default_value = "1", allow_hyphen_values = true, value_parser = positive)]
        duration: f64,
        #[command(flatten)]
        out: OutputArgs,
    },
    /// Fig. 40: magnitude and phase of each integrator and of 1/(jω).
    Response {
        #[arg(long, value_name = "HZ", default_value = "100", allow_hyphen_values = true, value_parser = positive)]
        fs: f64,
        /// Frequencies from fs/2/POINTS to fs/2.
        #[arg(long, default_value = "50", value_parser = clap::value_parser!(u32).range(1..=100_000))]
        points: u32,
        #[command(flatten)]
        out: OutputArgs,
    },
    /// The whole-system error budget (§9): each Table 1 error source alone and all
    /// together, Monte Carlo over the virtual lab, in parallel.
    Budget(budget_cmd::BudgetArgs),
    /// Table 10 recomputed on the virtual lab: the report's six rows in both modes
    /// beside its figures, and all six schemes at 300 Hz.
    Table10 {
        #[arg(long, default_value = "50", value_parser = clap::value_parser!(u32).range(1..=10_000))]
        runs: u32,
        #[arg(long, default_value = "1")]
        seed: u64,
        /// Instead: schemes 1, 2 and 6 at 300 Hz under the formula, the Kalman filter
        /// and the smoother, beside Table 10 and the aims.
        #[arg(long)]
        estimators: bool,
        /// table, json or csv.
        #[arg(long, value_enum, default_value = "table")]
        format: Format,
    },
    /// §5.1 / Appendix B: position error of a DAS on the jerk-limited move.
    Das {
        /// Sweep one parameter (Figs. 34–39); without it, run the single point given.
        #[arg(long, value_enum)]
        sweep: Option<SweepArg>,
        /// Sampling rate (Table 8 default 4 kHz).
        #[arg(long, value_name = "HZ", allow_hyphen_values = true, value_parser = positive)]
        fs: Option<f64>,
        /// Filter bandwidth (Table 8 default 1 kHz).
        #[arg(long, value_name = "HZ", allow_hyphen_values = true, value_parser = positive)]
        fc: Option<f64>,
        /// Resolution (Table 8 default 32).
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..=64))]
        bits: Option<u32>,
        /// Length of the move.
        #[arg(long, value_name = "IN", default_value = "5", allow_hyphen_values = true, value_parser = positive)]
        distance_in: f64,
        #[command(flatten)]
        out: OutputArgs,
    },
}

#[derive(Clone, Copy, clap::ValueEnum)]
pub(crate) enum DasArg {
    Ad1170,
    Modern,
}

impl From<DasArg> for iar::das::DasProfile {
    fn from(d: DasArg) -> Self {
        match d {
            DasArg::Ad1170 => iar::das::DasProfile::Ad1170,
            DasArg::Modern => iar::das::DasProfile::Modern,
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum PacingArg {
    Counter,
    Host,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum SweepArg {
    Bandwidth,
    Rate,
    Bits,
}

#[derive(Subcommand)]
enum BenchCommand {
    /// Single-thread throughput of the signal core, beside a scipy/numpy baseline.
    Dsp {
        #[arg(long, default_value = "4000000", value_parser = clap::value_parser!(u64).range(1000..=200_000_000))]
        samples: u64,
        /// table or json.
        #[arg(long, value_enum, default_value = "table")]
        format: Format,
        /// Python used for the baseline (needs numpy and scipy).
        #[arg(long, default_value = "python3")]
        python: String,
        /// Skip the baseline.
        #[arg(long)]
        no_baseline: bool,
    },
    /// Simulated samples per second for each DAS, against real time.
    Das {
        /// Samples per measurement.
        #[arg(long, default_value = "200000", value_parser = clap::value_parser!(u64).range(100..=100_000_000))]
        samples: u64,
    },
    /// The virtual-time lab's speed against real time (whole lab on one thread).
    Lab {
        /// Virtual seconds to run.
        #[arg(long, default_value = "120", allow_hyphen_values = true, value_parser = positive)]
        seconds: f64,
    },
    /// How long each way of stopping the table takes (Abort, E-stop, deadline,
    /// disconnect, lease lapse), on an in-process daemon, beside Abort in the same run.
    Safety {
        #[arg(long, default_value = "5", value_parser = clap::value_parser!(u32).range(1..=100))]
        trials: u32,
    },
    /// The sampling loop's period error beside a cyclictest-style baseline, same run.
    Rt {
        #[arg(long, default_value = "10", allow_hyphen_values = true, value_parser = positive)]
        seconds: f64,
        #[arg(long, value_enum, default_value = "modern")]
        das: DasArg,
        /// Sampling (output) rate.
        #[arg(long, default_value = "5000", allow_hyphen_values = true, value_parser = positive)]
        rate: f64,
        /// SCHED_FIFO priority (0: none).
        #[arg(long, default_value = "80", value_parser = clap::value_parser!(i32).range(0..=99))]
        priority: i32,
        /// The emulated AD1170 card's crystal against the host's clock, ppm.
        #[arg(long, default_value = "0", allow_hyphen_values = true, value_parser = card_ppm)]
        card_ppm: f64,
        /// What the reads are scheduled by: the card's counter (the default) or the
        /// host's clock from the first sample (the earlier loop, a baseline).
        #[arg(long, value_enum, default_value = "counter")]
        pacing: PacingArg,
    },
    /// Sample-to-client latency and loss with N subscribers on an in-process daemon,
    /// and the idle RSS of a separate iard.
    Stream {
        #[arg(long, default_value = "10", value_parser = clap::value_parser!(u32).range(1..=1000))]
        subscribers: u32,
        #[arg(long, default_value = "5000", allow_hyphen_values = true, value_parser = positive)]
        rate: f64,
        #[arg(long, default_value = "10", allow_hyphen_values = true, value_parser = positive)]
        seconds: f64,
        #[arg(long, value_enum, default_value = "modern")]
        das: DasArg,
        /// The sampling thread's SCHED_FIFO priority (0: none).
        #[arg(long, default_value = "80", value_parser = clap::value_parser!(i32).range(0..=99))]
        priority: i32,
        /// Put the sampling thread and the daemon's runtime on this CPU
        /// (`rt.cpu`, `rt.runtime_cpus`), the subscribers on the others; the baselines
        /// (bare server, hop thread, cyclictest loop) get the same placement.
        #[arg(long, value_parser = allowed_cpu)]
        cpu: Option<usize>,
    },
    /// Position queries per second over a pseudo-terminal, with character timing
    /// off (protocol and driver overhead) and on (against the physical 9.17 ms).
    Table {
        #[arg(long, default_value = "2000", value_parser = clap::value_parser!(u32).range(1..=1_000_000))]
        queries: u32,
        #[arg(long, default_value = "100", value_parser = clap::value_parser!(u32).range(1..=100_000))]
        timed_queries: u32,
    },
}

pub(crate) fn finite(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err("must be a finite number".into()),
        Err(_) => Err("not a number".into()),
    }
}

/// A CPU this process may run on (its affinity mask, as the kernel reports it).
pub(crate) fn allowed_cpu(s: &str) -> Result<usize, String> {
    let cpu: usize = s
        .trim()
        .parse()
        .map_err(|_| "not a CPU number".to_string())?;
    let allowed =
        iar::sampler::allowed_cpus().map_err(|e| format!("reading this process's CPUs: {e}"))?;
    if allowed.contains(&cpu) {
        Ok(cpu)
    } else {
        Err(format!(
            "not a CPU this process may run on (it may use {allowed:?})"
        ))
    }
}

pub(crate) fn positive(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        Ok(_) => Err("must be a positive finite number".into()),
        Err(_) => Err("not a number".into()),
    }
}

fn card_ppm(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v.abs() <= 1000.0 => Ok(v),
        Ok(_) => Err("must be within ±1000 ppm".into()),
        Err(_) => Err("not a number".into()),
    }
}

/// A failure to report: usage errors exit 2, others 1.
pub(crate) enum Failure {
    Usage(String),
    Other(anyhow::Error),
}

impl From<anyhow::Error> for Failure {
    fn from(e: anyhow::Error) -> Self {
        Failure::Other(e)
    }
}

impl From<std::io::Error> for Failure {
    fn from(e: std::io::Error) -> Self {
        Failure::Other(e.into())
    }
}

impl From<iar::plot::PlotError> for Failure {
    fn from(e: iar::plot::PlotError) -> Self {
        Failure::Other(e.into())
    }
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

fn main() -> ExitCode {
    // `iarctl … | head` must end quietly when the reader goes away, as other Unix
    // tools do, not panic in println! on EPIPE.
    // SAFETY: restoring a signal's default disposition at start-up, before any thread.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            if !e.use_stderr() {
                let _ = e.print();
                return ExitCode::SUCCESS;
            }
            // One line: clap's first line names the flag and the value — the value
            // clipped as the daemon's errors clip it (clap quotes it whole, and a
            // parser's reason may quote it again).
            let mut text = e.render().to_string();
            if let Some(clap::error::ContextValue::String(v)) =
                e.get(clap::error::ContextKind::InvalidValue)
            {
                let short = iar::daemon::clip(v);
                if short.len() < v.len() {
                    text = text.replace(v.as_str(), &short);
                }
            }
            eprintln!("{}", text.lines().next().unwrap_or("error: bad arguments"));
            return ExitCode::from(2);
        }
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(Failure::Usage(m)) => {
            eprintln!("error: {m}");
            ExitCode::from(2)
        }
        Err(Failure::Other(e)) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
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

fn run(cli: Cli) -> Result<(), Failure> {
    match cli.command {
        Command::Table(args) => match args.port {
            Some(_) => table_cmd::run(args)?,
            None if args.no_wait => safety_cmd::table_leased(cli.conn, &args.command)?,
            None => client::table(cli.conn, &args.command)?,
        },
        Command::Faults => safety_cmd::faults(cli.conn)?,
        Command::ClearFaults => safety_cmd::clear_faults(cli.conn)?,
        Command::Estop => safety_cmd::estop(cli.conn)?,
        Command::Cert(args) => cert_cmd::run(args)?,
        Command::Watch { rate, count } => client::watch(cli.conn, rate, count)?,
        Command::Status => client::status(cli.conn)?,
        Command::Zupt { samples } => client::zupt(cli.conn, samples)?,
        Command::SetPosition { position_in } => client::set_position(cli.conn, position_in)?,
        Command::Calibrate(c) => client::calibrate(cli.conn, c)?,
        Command::SetRate { rate_hz } => client::set_rate(cli.conn, rate_hz)?,
        Command::SetMethod { method } => client::set_method(cli.conn, method)?,
        Command::Record(args) => das_cmd::record(args)?,
        Command::Allan(args) => allan_cmd::run(args)?,
        Command::Experiment(ExperimentCommand::Run(args)) => experiment_run::run(cli.conn, args)?,
        Command::Experiment(ExperimentCommand::List { db, format }) => {
            experiment_cmd::list(&db.unwrap_or_else(experiment_run::default_db), &format)?
        }
        Command::Experiment(ExperimentCommand::Show {
            id,
            db,
            format,
            plot,
            run,
        }) => {
            let db = db.unwrap_or_else(experiment_run::default_db);
            match (run, plot) {
                (Some(n), Some(p)) => experiment_run::plot_trace(&db, id, n, &p)?,
                (_, plot) => experiment_cmd::show(&db, id, &format, plot.as_deref())?,
            }
        }
        Command::Experiment(ExperimentCommand::Export {
            id,
            db,
            format,
            out,
        }) => experiment_cmd::export(
            &db.unwrap_or_else(experiment_run::default_db),
            id,
            &format,
            out.as_deref(),
        )?,
        Command::Replay(args) => das_cmd::replay(args)?,
        Command::Process(args) => process_cmd::process_runs(args)?,
        Command::Adc(args) => das_cmd::adc(args)?,
        Command::Bench(BenchCommand::Das { samples }) => das_cmd::bench(samples)?,
        Command::Bench(BenchCommand::Safety { trials }) => bench_safety::run(trials)?,
        Command::Bench(BenchCommand::Lab { seconds }) => {
            for (profile, rate) in [
                (iar::das::DasProfile::Ad1170, 300.0),
                (iar::das::DasProfile::Ad1170, 490.0),
                (iar::das::DasProfile::Modern, 5000.0),
            ] {
                let f =
                    bench::virtual_lab(profile, rate, seconds).map_err(|e| anyhow::anyhow!(e))?;
                println!(
                    "virtual lab {:>6} at {:>8.2} Hz: {:>6.0} s virtual in {:>6.2} s wall = {:>6.0}× real time ({:.0} samples/s)",
                    f.das, f.rate_hz, f.virtual_s, f.wall_s, f.times_real_time, f.samples_per_s
                );
            }
        }
        Command::Bench(BenchCommand::Rt {
            seconds,
            das,
            rate,
            priority,
            card_ppm,
            pacing,
        }) => bench_cmd::rt(
            seconds,
            das.into(),
            rate,
            priority,
            card_ppm,
            pacing == PacingArg::Counter,
        )?,
        Command::Bench(BenchCommand::Stream {
            subscribers,
            rate,
            seconds,
            das,
            priority,
            cpu,
        }) => bench_stream::stream(subscribers, rate, seconds, das.into(), priority, cpu)?,
        Command::TableSim {
            char_timing,
            start_in,
            travel_max_in,
        } => table_cmd::serve_pty(char_timing, start_in, travel_max_in)?,
        Command::Bench(BenchCommand::Table {
            queries,
            timed_queries,
        }) => table_cmd::bench(queries, timed_queries)?,
        Command::Study(StudyCommand::Budget(args)) => budget_cmd::run(args)?,
        Command::Study(StudyCommand::Table10 {
            runs,
            seed,
            format,
            estimators: true,
        }) => {
            let t0 = std::time::Instant::now();
            let rows = study::table10::estimators(runs, seed).map_err(|e| anyhow::anyhow!(e))?;
            print_sets(&rows, format, runs, t0, study::table10::estimators_table)?;
        }
        Command::Study(StudyCommand::Table10 {
            runs, seed, format, ..
        }) => {
            let t0 = std::time::Instant::now();
            let rows = study::table10::table10(runs, seed).map_err(|e| anyhow::anyhow!(e))?;
            print_sets(&rows, format, runs, t0, study::table10::table)?;
        }
        Command::Study(StudyCommand::Integrators { fs, duration, out }) => {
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
        Command::Study(StudyCommand::Response { fs, points, out }) => {
            let rows = study::response::table(fs, points as usize).map_err(usage)?;
            emit(&rows, out.format, study::output::response_table)?;
            if let Some(p) = out.plot {
                study::plot::response(&rows, &p)?;
            }
        }
        Command::Study(StudyCommand::Das {
            sweep,
            fs,
            fc,
            bits,
            distance_in,
            out,
        }) => {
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
        }
        Command::Bench(BenchCommand::Dsp {
            samples,
            format,
            python,
            no_baseline,
        }) => {
            let mut figs = bench::dsp(samples as usize);
            let mut note = None;
            if !no_baseline {
                match bench::python_baseline(&python, samples as usize) {
                    Ok(b) => figs.extend(b),
                    Err(why) => note = Some(why),
                }
            }
            match format {
                Format::Json => study::output::write_json(&figs, std::io::stdout().lock())?,
                Format::Csv => study::output::write_csv(&figs, std::io::stdout().lock())?,
                Format::Table => {
                    println!(
                        "{:<44} {:>10} {:>12} {:>16}  source",
                        "kernel", "samples", "seconds", "samples/s"
                    );
                    for f in &figs {
                        let rate = f
                            .samples_per_s
                            .map_or("-".into(), |r| format!("{:.1} M", r / 1e6));
                        println!(
                            "{:<44} {:>10} {:>12.6} {:>16}  {}",
                            f.kernel, f.samples, f.seconds, rate, f.source
                        );
                    }
                    if let Some(why) = &note {
                        println!("baseline unavailable: {why}");
                    }
                    for f in figs.iter().filter(|f| f.source.starts_with("baseline:")) {
                        let ours = figs
                            .iter()
                            .find(|o| o.kernel == f.kernel && o.source == "iar");
                        if let (Some(o), Some(b)) =
                            (ours.and_then(|o| o.samples_per_s), f.samples_per_s)
                        {
                            println!(
                                "{}: {:.2}x {}",
                                f.kernel,
                                o / b,
                                &f.source["baseline:".len()..]
                            );
                        }
                    }
                }
            }
        }
    }
    Ok(())
}
