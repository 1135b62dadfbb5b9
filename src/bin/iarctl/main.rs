//! iarctl: the daemon's client, the table and DAS tools, the report's studies and
//! experiments, benchmarks. This file parses the command line (`cli`), hands each
//! subcommand to its module's handler (`run`) and maps a `Failure` to the exit code:
//! 2 for usage, 1 for the rest.

use clap::Parser;
use cli::{Cli, Command};
use std::process::ExitCode;

mod allan_cmd;
mod arm_cmd;
mod arm_live;
mod bench_cmd;
mod bench_record;
mod bench_rt;
mod bench_safety;
mod bench_stream;
mod budget_cmd;
mod cert_cmd;
mod cli;
mod client;
mod console;
mod das_cmd;
mod experiment_cmd;
mod experiment_run;
mod mcap_cmd;
mod process_cmd;
mod safety_cmd;
mod study_cmd;
mod table_cmd;
mod zenoh_cmd;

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

/// One subcommand, to its handler.
fn run(cli: Cli) -> Result<(), Failure> {
    let conn = cli.conn;
    match cli.command {
        Command::Study(c) => study_cmd::run(c)?,
        Command::Arm(c) => arm_cmd::dispatch(conn, c)?,
        Command::Bench(c) => bench_cmd::run(c)?,
        Command::Zenoh(c) => zenoh_cmd::dispatch(conn, c)?,
        Command::Experiment(c) => experiment_cmd::dispatch(conn, c)?,
        Command::Table(args) => table_cmd::dispatch(conn, args)?,
        Command::TableSim {
            char_timing,
            start_in,
            travel_max_in,
        } => table_cmd::serve_pty(char_timing, start_in, travel_max_in)?,
        Command::Cert(args) => cert_cmd::run(args)?,
        Command::Record(args) => match args.mcap.clone() {
            Some(file) => mcap_cmd::record(conn, &file, args.seconds)?,
            None => das_cmd::record(args)?,
        },
        Command::Replay(args) => das_cmd::replay(args)?,
        Command::Mcap(c) => mcap_cmd::run(c)?,
        Command::Adc(args) => das_cmd::adc(args)?,
        Command::Process(args) => process_cmd::process_runs(args)?,
        Command::Allan(args) => allan_cmd::run(args)?,
        Command::Faults => safety_cmd::faults(conn)?,
        Command::ClearFaults => safety_cmd::clear_faults(conn)?,
        Command::Estop => safety_cmd::estop(conn)?,
        Command::Console(args) => console::run(conn, args)?,
        Command::Watch { rate, count } => client::watch(conn, rate, count)?,
        Command::Status => client::status(conn)?,
        Command::Zupt { samples } => client::zupt(conn, samples)?,
        Command::SetPosition { position_in } => client::set_position(conn, position_in)?,
        Command::Calibrate(c) => client::calibrate(conn, c)?,
        Command::SetRate { rate_hz } => client::set_rate(conn, rate_hz)?,
        Command::SetMethod { method } => client::set_method(conn, method)?,
    }
    Ok(())
}
