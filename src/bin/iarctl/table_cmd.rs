//! `iarctl table`, `iarctl table-sim` and `iarctl bench table`.

use crate::Failure;
use crate::cli::{TableArgs, TableCommand};
use crate::client::{self, Conn};
use crate::safety_cmd;
use iar::daemon::clip;
use iar::table::connect::{Link, connect};
use iar::table::driver::{
    DriverConfig, STANDARD_MOVE, Table, TableError, contour_extent, parse_contour,
};
use iar::table::protocol::{AXIS_ADDRESS, Command, parse_commands};
use iar::table::server::{self, SimOptions};
use iar::table::sim::SimConfig;
use iar::table::transport::SerialSettings;
use iar::table::units::{CHAR_TIME_S, SERVO_INTERRUPT_S, counts_to_inches};
use std::time::{Duration, Instant};

impl From<TableError> for Failure {
    fn from(e: TableError) -> Self {
        Failure::Other(e.into())
    }
}

/// `iarctl table …`: on a serial line with `--port`, else through the daemon
/// (under a motion lease with `--no-wait`).
pub fn dispatch(conn: Conn, args: TableArgs) -> Result<(), Failure> {
    match args.port {
        Some(_) => run(args),
        None if args.no_wait => safety_cmd::table_leased(conn, &args.command),
        None => client::table(conn, &args.command),
    }
}

/// Waits for the move; on any failure stops the table before reporting.
fn finish(t: &mut Table<Link>, timeout: Duration) -> Result<(), Failure> {
    if let Err(e) = t.wait_until_ready(timeout) {
        let _ = t.abort();
        return Err(e.into());
    }
    Ok(())
}

fn print_position(t: &mut Table<Link>) -> Result<(), Failure> {
    let p = t.position_in()?;
    println!("position_in: {p:.6}");
    Ok(())
}

pub fn run(args: TableArgs) -> Result<(), Failure> {
    // Validate what will be sent before opening anything.
    let raw = match &args.command {
        TableCommand::Raw { command } => Some(parse_commands(command).map_err(|e| {
            Failure::Usage(format!(
                "invalid value {:?} for 'raw': {}",
                clip(command),
                e
            ))
        })?),
        _ => None,
    };
    let frames = match &args.command {
        TableCommand::Contour { frames } => Some(parse_contour(frames).map_err(|e| {
            Failure::Usage(format!(
                "invalid value {:?} for 'contour': {}",
                clip(frames),
                e
            ))
        })?),
        TableCommand::StandardMove => {
            Some(parse_contour(STANDARD_MOVE).map_err(|e| Failure::Other(e.into()))?)
        }
        _ => None,
    };
    let settings = SerialSettings {
        baud: args.baud,
        data_bits: args.data_bits,
        parity: args.parity.clone(),
        stop_bits: args.stop_bits,
    };
    let port = args.port.clone().unwrap_or_else(|| "sim".into());
    let mut conn = connect(&port, &settings, DriverConfig::default())?;
    let t = &mut conn.table;
    let timeout = Duration::from_secs_f64(args.timeout);
    match args.command {
        TableCommand::Position => {
            let c = t.position_counts()?;
            println!(
                "position_in: {:.6}\ncounts: {c}",
                counts_to_inches(c as f64)
            );
        }
        TableCommand::Status => println!("{:?}", t.status()?),
        TableCommand::Setup => {
            t.setup()?;
            finish(t, timeout)?;
            print_position(t)?;
        }
        TableCommand::Home => {
            t.home()?;
            finish(t, timeout)?;
            print_position(t)?;
        }
        TableCommand::MoveAbs { position_in } => {
            t.move_absolute_in(position_in)?;
            finish(t, timeout)?;
            print_position(t)?;
        }
        TableCommand::MoveInc { distance_in } => {
            t.move_incremental_in(distance_in)?;
            finish(t, timeout)?;
            print_position(t)?;
        }
        TableCommand::Contour { .. } | TableCommand::StandardMove => {
            let frames = frames.unwrap_or_default();
            let (counts, interrupts) = contour_extent(&frames);
            let before = t.position_in()?;
            let start = Instant::now();
            t.contour(frames)?;
            finish(t, timeout)?;
            let took = start.elapsed().as_secs_f64();
            let after = t.position_in()?;
            println!("distance_in: {:.6}", after - before);
            println!("frames_distance_in: {:.6}", counts_to_inches(counts));
            println!("duration_s: {took:.3}");
            println!(
                "frames_duration_s: {:.4}",
                interrupts as f64 * SERVO_INTERRUPT_S
            );
        }
        TableCommand::Abort => {
            t.abort()?;
            println!("{:?}", t.status()?);
        }
        TableCommand::Raw { .. } => {
            for c in raw.unwrap_or_default() {
                match c {
                    Command::OutputPosition => println!("{}", t.position_counts()?),
                    Command::OutputStatus => println!("{:?}", t.status()?),
                    c => t.send(&[c])?,
                }
            }
        }
    }
    Ok(())
}

pub fn serve_pty(char_timing: bool, start_in: f64, travel_max_in: f64) -> Result<(), Failure> {
    let (master, slave) = serialport::TTYPort::pair()
        .map_err(|e| Failure::Other(anyhow::anyhow!("opening a pseudo-terminal: {e}")))?;
    let name = serialport::SerialPort::name(&slave).unwrap_or_default();
    let config = SimConfig {
        start_in,
        travel_max_in,
        ..SimConfig::default()
    };
    if !(config.travel_min_in..=config.travel_max_in).contains(&start_in) {
        return Err(Failure::Usage(format!(
            "invalid value '{start_in}' for '--start-in': must lie within the travel 0..={travel_max_in} in"
        )));
    }
    println!("{name}");
    eprintln!(
        "table-sim: serving a simulated Anorad controller on {name} (char timing {})",
        if char_timing { "on" } else { "off" }
    );
    // The slave stays open here so clients can come and go without hanging up the line.
    let controller = std::sync::Mutex::new(iar::table::sim::Controller::new(config));
    let stop = std::sync::atomic::AtomicBool::new(false);
    server::serve(master, &controller, char_timing, &stop).map_err(|e| Failure::Other(e.into()))?;
    drop(slave);
    Ok(())
}

fn queries_per_second(char_timing: bool, n: u32) -> Result<(f64, f64), Failure> {
    let (master, slave) = serialport::TTYPort::pair()
        .map_err(|e| Failure::Other(anyhow::anyhow!("opening a pseudo-terminal: {e}")))?;
    let sim = server::spawn(
        master,
        SimOptions {
            char_timing,
            ..SimOptions::default()
        },
    );
    let mut t = Table::new(slave, DriverConfig::default());
    t.send(&[Command::Address(AXIS_ADDRESS)])?;
    t.position_counts()?;
    let start = Instant::now();
    for _ in 0..n {
        t.position_counts()?;
    }
    let s = start.elapsed().as_secs_f64();
    drop(t);
    drop(sim);
    Ok((n as f64 / s, s / n as f64))
}

pub fn bench(queries: u32, timed_queries: u32) -> Result<(), Failure> {
    let (rate, per) = queries_per_second(false, queries)?;
    println!(
        "char timing off: {queries} queries, {rate:.0} queries/s, {:.3} ms/query",
        per * 1e3
    );
    let (rate, per) = queries_per_second(true, timed_queries)?;
    let physical = 8.0 * CHAR_TIME_S;
    println!(
        "char timing on:  {timed_queries} queries, {rate:.1} queries/s, {:.3} ms/query = {:.3}x the physical {:.3} ms",
        per * 1e3,
        per / physical,
        physical * 1e3
    );
    Ok(())
}
