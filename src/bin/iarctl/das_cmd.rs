//! `iarctl record`, `replay`, `adc …` and `bench das`.

use super::{Failure, process_cmd};
use crate::cli::{finite, positive};
use clap::{Args, Subcommand};
use iar::daemon::clip;
use iar::das::DasProfile;
use iar::das::ad1170::card::{CardConfig, Clock, EmulatedCard};
use iar::das::ad1170::chip::NvMemory;
use iar::das::ad1170::driver::{Ad1170Config, Ad1170Das, Converter};
use iar::das::modern::{self, ModernDas};
use iar::das::port::{DevPort, PortIo};
use iar::das::record::{self, Format, Writer};
use iar::das::{Das, DasError, DasErrorKind};
use iar::dsp::Method;
use iar::engine::Compensation;
use iar::lab::virtual_lab::{LabError, VirtualLab, VirtualLabConfig};
use iar::sensor::Qa2000Params;
use iar::sensor::analog::{AnalogParams, Input};
use iar::sensor::motion::Motion;
use iar::table::protocol::{Status, parse_commands};
use std::path::PathBuf;
use std::time::Instant;

impl From<DasError> for Failure {
    fn from(e: DasError) -> Self {
        if e.kind == DasErrorKind::InvalidConfiguration {
            Failure::Usage(e.message)
        } else {
            Failure::Other(anyhow::anyhow!(e.message))
        }
    }
}

#[derive(Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DasKind {
    /// The emulated AD1170 card (the simulated DAS).
    Sim,
    /// The modern 16-bit 20 kHz profile, simulated.
    Modern,
    /// The real AD1170 card through /dev/port.
    Port,
}

fn parse_base(s: &str) -> Result<u16, String> {
    let t = s.trim();
    let v = if let Some(h) = t.strip_prefix("0x").or_else(|| t.strip_prefix("0X")) {
        u16::from_str_radix(h, 16)
    } else {
        t.parse::<u16>()
    };
    v.map_err(|_| "not a 16-bit I/O address".to_string())
}

#[derive(Args)]
pub struct RecordArgs {
    #[arg(long, value_enum, default_value = "sim")]
    das: DasKind,
    /// Sampling rate (AD1170: 30.6–493.8 Hz after counter quantisation; modern: ≤ 5000 Hz out).
    #[arg(long, value_name = "HZ", allow_hyphen_values = true, value_parser = positive, required_unless_present = "mcap")]
    rate: Option<f64>,
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=100_000_000), required_unless_present = "mcap")]
    samples: Option<u64>,
    #[arg(long, value_name = "FILE", required_unless_present = "mcap")]
    out: Option<PathBuf>,
    /// Instead of a local DAS: the daemon's channels through its streams (positions
    /// and raw DAS samples pushed losslessly, GetStatus each second, GetTableStatus
    /// every 100 ms on change) into this MCAP file, until --seconds or Ctrl-C.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["rate", "samples", "out", "das", "format", "seed", "motion", "ideal_sensor", "table_positions", "move", "move_delay", "filter_hz", "range_g", "base"])]
    pub(crate) mcap: Option<PathBuf>,
    /// With --mcap: stop after this long.
    #[arg(long, value_name = "S", requires = "mcap", allow_hyphen_values = true, value_parser = positive)]
    pub(crate) seconds: Option<f64>,
    #[arg(long, value_enum, default_value = "csv")]
    format: Format,
    /// Seed of the simulated sensor and converters.
    #[arg(long, default_value = "1")]
    seed: u64,
    /// Scripted motion for the simulated DASes: rest (the default), const:G,
    /// sine:AMPLITUDE_G:FREQ_HZ.
    #[arg(long)]
    motion: Option<Motion>,
    /// A perfect simulated QA2000 (no bias, scale-factor error, misalignment or noise).
    #[arg(long)]
    ideal_sensor: bool,
    /// 1170ANO: read the table's encoder before the first sample and after the last
    /// into the header (`# table_start_in:`, `# table_end_in:`). Simulated DASes
    /// record in the virtual-time lab, the simulated table moving the accelerometer.
    #[arg(long)]
    table_positions: bool,
    /// 1170ANOB: send this table command (e.g. the standard move
    /// D00D001881D01FF00000000D0FE77E3000000000G) during the recording; implies
    /// --table-positions.
    #[arg(long, value_name = "TEXT")]
    r#move: Option<String>,
    /// Seconds at rest before the move is sent (their samples give `process` the
    /// bias); default 1.
    #[arg(long, value_name = "S", allow_hyphen_values = true, value_parser = non_negative)]
    move_delay: Option<f64>,
    /// Anti-alias filter jumper (AD1170 board: 40 or 80).
    #[arg(long, value_name = "HZ", default_value = "40", allow_hyphen_values = true, value_parser = positive)]
    filter_hz: f64,
    /// A-to-D range jumper (AD1170 board: 1 or 0.5).
    #[arg(long, value_name = "G", default_value = "1", allow_hyphen_values = true, value_parser = positive)]
    range_g: f64,
    /// I/O base of the real card.
    #[arg(long, default_value = "0x380", value_parser = parse_base)]
    base: u16,
}

impl RecordArgs {
    // Present unless --mcap (clap's required_unless_present), which returns before
    // any of them is read.
    fn rate(&self) -> f64 {
        self.rate.unwrap_or_default()
    }
    fn samples(&self) -> u64 {
        self.samples.unwrap_or_default()
    }
    fn out(&self) -> &std::path::Path {
        self.out.as_deref().unwrap_or(std::path::Path::new(""))
    }
}

fn board_analog(filter_hz: f64, range_g: f64) -> Result<AnalogParams, Failure> {
    if filter_hz != 40.0 && filter_hz != 80.0 {
        return Err(Failure::Usage(format!(
            "invalid value '{filter_hz}' for '--filter-hz': the AD1170 board's filter jumpers give 40 or 80 Hz"
        )));
    }
    let gain = match range_g {
        r if r == 1.0 => 4000.0,
        r if r == 0.5 => 8000.0,
        r => {
            return Err(Failure::Usage(format!(
                "invalid value '{r}' for '--range-g': the AD1170 board's gain jumper gives ±1 or ±0.5 G"
            )));
        }
    };
    Ok(AnalogParams {
        filter_hz,
        gain_v_per_a: gain,
        ..AnalogParams::default()
    })
}

fn driver_config(a: &AnalogParams, seed: Option<u64>) -> Ad1170Config {
    Ad1170Config {
        volts_per_g: a.volts_per_g(),
        gravity_offset_g: a.gravity_offset_g as f64,
        filter_hz: a.filter_hz,
        gain_v_per_a: a.gain_v_per_a,
        seed,
        ..Ad1170Config::default()
    }
}

fn non_negative(s: &str) -> Result<f64, String> {
    match s.trim().parse::<f64>() {
        Ok(v) if v.is_finite() && v >= 0.0 => Ok(v),
        Ok(_) => Err("must be a finite number >= 0".into()),
        Err(_) => Err("not a number".into()),
    }
}

fn sensor(args: &RecordArgs) -> Qa2000Params {
    if args.ideal_sensor {
        Qa2000Params::ideal()
    } else {
        Qa2000Params::default()
    }
}

const MODERN_JUMPERS: &str = "'--filter-hz' and '--range-g' are the AD1170 board's jumpers; the modern profile has a fixed 2000 Hz filter and ±2 G";

fn open_das(args: &RecordArgs) -> Result<Box<dyn Das>, Failure> {
    let motion = args.motion.unwrap_or(Motion::Rest);
    Ok(match args.das {
        DasKind::Sim => {
            let analog = board_analog(args.filter_hz, args.range_g)?;
            let cfg = CardConfig {
                seed: args.seed,
                sensor: sensor(args),
                analog: analog.clone(),
                ..CardConfig::default()
            };
            let card = EmulatedCard::new(cfg, Box::new(motion))
                .map_err(|e| Failure::Usage(e.to_string()))?;
            Box::new(Ad1170Das::new(
                card,
                driver_config(&analog, Some(args.seed)),
            ))
        }
        DasKind::Port => {
            let analog = board_analog(args.filter_hz, args.range_g)?;
            let port = DevPort::open(args.base).map_err(|e| Failure::Other(e.into()))?;
            Box::new(Ad1170Das::new(port, driver_config(&analog, None)))
        }
        DasKind::Modern => {
            if args.filter_hz != 40.0 || args.range_g != 1.0 {
                return Err(Failure::Usage(MODERN_JUMPERS.into()));
            }
            Box::new(
                ModernDas::new(
                    Box::new(motion),
                    sensor(args),
                    modern::analog_params(),
                    args.seed,
                )
                .map_err(|e| Failure::Usage(e.to_string()))?,
            )
        }
    })
}

fn sensor_header(args: &RecordArgs) -> Vec<(&'static str, String)> {
    if args.ideal_sensor {
        vec![("sensor", "ideal".to_string())]
    } else {
        Vec::new()
    }
}

pub fn record(args: RecordArgs) -> Result<(), Failure> {
    if args.move_delay.is_some() && args.r#move.is_none() {
        return Err(Failure::Usage(
            "'--move-delay' is the wait before '--move': give the move".into(),
        ));
    }
    if args.table_positions || args.r#move.is_some() {
        return record_with_table(&args);
    }
    if args.ideal_sensor && args.das == DasKind::Port {
        return Err(Failure::Usage(
            "'--ideal-sensor' is for the simulated DASes, not the real card".into(),
        ));
    }
    let mut das = open_das(&args)?;
    let actual = das.configure(args.rate())?;
    // A legacy file has no header to say so.
    let extra = match args.format {
        Format::Csv => sensor_header(&args),
        Format::Legacy => Vec::new(),
    };
    let mut w = Writer::create_with(args.out(), args.format, &das.info(), &extra)
        .map_err(header_refused)?;
    das.start()?;
    let mut result = Ok(());
    for _ in 0..args.samples() {
        match das.read() {
            Ok(s) => w.write(&s)?,
            Err(e) => {
                result = Err(e);
                break;
            }
        }
    }
    // Stop the converters and keep what was recorded, whatever happened.
    let _ = das.stop();
    let n = w.finish()?;
    eprintln!(
        "recorded {n} samples at {actual:.6} Hz to {}",
        args.out().display()
    );
    result.map_err(Failure::from)
}

fn header_refused(e: std::io::Error) -> Failure {
    if e.kind() == std::io::ErrorKind::InvalidInput {
        Failure::Usage(e.to_string())
    } else {
        Failure::Other(e.into())
    }
}

fn lab_failure(e: LabError) -> Failure {
    match e {
        LabError::Das(d) => Failure::from(d),
        other => Failure::Other(anyhow::anyhow!("simulated lab: {other}")),
    }
}

/// Virtual seconds at rest between the lab's homing and the first recorded sample.
const SETTLE_S: f64 = 1.0;

/// 1170ANO / 1170ANOB: the recording in the virtual-time lab — the simulated table's
/// controller drives the accelerometer of the emulated AD1170 pair (or the modern
/// DAS), commanded through the table's serial driver.
fn record_with_table(args: &RecordArgs) -> Result<(), Failure> {
    let profile = match args.das {
        DasKind::Sim => DasProfile::Ad1170,
        DasKind::Modern => DasProfile::Modern,
        DasKind::Port => {
            return Err(Failure::Usage(
                "'--table-positions' and '--move' drive the simulated table (the virtual lab): use them with '--das sim' or '--das modern'".into(),
            ));
        }
    };
    if args.motion.is_some() {
        return Err(Failure::Usage(
            "'--motion' cannot be used with '--table-positions' or '--move': the table's motion drives the accelerometer".into(),
        ));
    }
    if args.format == Format::Legacy {
        return Err(Failure::Usage(
            "'--format legacy' has no header for the table positions: use --format csv".into(),
        ));
    }
    let commands = match &args.r#move {
        Some(text) if text.chars().any(char::is_control) => {
            return Err(Failure::Usage(format!(
                "invalid value {:?} for '--move': control characters",
                clip(text)
            )));
        }
        Some(text) => Some(parse_commands(text).map_err(|e| {
            Failure::Usage(format!(
                "invalid value '{}' for '--move': {}",
                clip(text),
                e
            ))
        })?),
        None => None,
    };
    let (filter_hz, gain_v_per_a) = match profile {
        DasProfile::Ad1170 => {
            let a = board_analog(args.filter_hz, args.range_g)?;
            (a.filter_hz, a.gain_v_per_a)
        }
        DasProfile::Modern => {
            if args.filter_hz != 40.0 || args.range_g != 1.0 {
                return Err(Failure::Usage(MODERN_JUMPERS.into()));
            }
            let a = modern::analog_params();
            (a.filter_hz, a.gain_v_per_a)
        }
    };
    let mut lab = VirtualLab::new(&VirtualLabConfig {
        das: profile,
        seed: args.seed,
        rate_hz: args.rate(),
        filter_hz,
        gain_v_per_a,
        sensor: sensor(args),
        ..VirtualLabConfig::default()
    })
    .map_err(lab_failure)?;
    let actual = lab.das_info().rate_hz;
    // The lab has homed the table; the homing's last deceleration still rings in the
    // anti-alias filter when the table reports ready (0.24 G at 40 Hz). Wait at rest,
    // as the listing waits before each run, so the recording starts at rest.
    lab.run((SETTLE_S * actual).ceil() as u64, |_| {})
        .map_err(lab_failure)?;
    // The move goes out before sample `move_sample` is read.
    let move_delay_s = args.move_delay.unwrap_or(1.0);
    let move_sample = (move_delay_s * actual).round() as u64;
    if commands.is_some() && move_sample >= args.samples() {
        return Err(Failure::Usage(format!(
            "invalid value '{move_delay_s}' for '--move-delay': {move_sample} samples at {actual} Hz, but only {} are recorded",
            args.samples()
        )));
    }
    let start_in = lab
        .table()
        .position_in()
        .map_err(|e| lab_failure(e.into()))?;
    let mut extra = vec![("table_start_in", start_in.to_string())];
    if let Some(text) = &args.r#move {
        extra.push(("move", text.trim().to_string()));
        extra.push(("move_sample", move_sample.to_string()));
    }
    extra.extend(sensor_header(args));
    let info = lab.das_info().clone();
    let mut w =
        Writer::create_with(args.out(), args.format, &info, &extra).map_err(header_refused)?;
    // The lab's set-up (homing) has read samples already: number the recording's from 0.
    let mut first = None;
    let mut result = Ok(());
    for k in 0..args.samples() {
        if k == move_sample {
            if let Some(c) = &commands {
                if let Err(e) = lab.table().send(c) {
                    result = Err(lab_failure(e.into()));
                    break;
                }
            }
        }
        match lab.das_mut().read() {
            Ok(mut s) => {
                let base = *first.get_or_insert(s.index);
                s.index -= base;
                s.time_s = (s.index + 1) as f64 / actual;
                w.write(&s)?;
            }
            Err(e) => {
                result = Err(Failure::from(e));
                break;
            }
        }
    }
    let n = w.finish()?;
    // Keep what was recorded, with the end position if the table still answers.
    let end = lab.table().position_in();
    let moving = lab
        .table()
        .status()
        .map(|s| s.moving() || !s.ready() || s.has(Status::QUEUE_NONEMPTY));
    if let Ok(end_in) = &end {
        record::insert_header(args.out(), &[("table_end_in", end_in.to_string())])?;
    }
    eprintln!(
        "recorded {n} samples at {actual:.6} Hz to {} (table {start_in} in → {})",
        args.out().display(),
        end.as_ref().map_or("?".to_string(), |e| format!("{e} in"))
    );
    if let Ok(true) = moving {
        eprintln!(
            "warning: the table was still moving after the last sample: table_end_in is not where the move ends (record more samples)"
        );
    }
    result?;
    end.map(|_| ()).map_err(|e| lab_failure(e.into()))
}

#[derive(Args)]
pub struct ReplayArgs {
    file: PathBuf,
    /// The rate of a legacy (values-only) recording.
    #[arg(long, value_name = "HZ", allow_hyphen_values = true, value_parser = positive)]
    rate: Option<f64>,
    /// Print every sample as CSV instead of a summary (with --positions:
    /// index,time_s,accel_g,position_in,velocity_in_s,state).
    #[arg(long)]
    dump: bool,
    /// Run the samples through the position engine: final position and velocity.
    #[arg(long)]
    positions: bool,
    /// Run the recording through two engine configurations (TOML: method,
    /// scale_factor, bias_g, bias_rate_g_per_s, rest_accel_mean_in_s2, rest_accel_std_in_s2)
    /// and print both final positions and their difference, B − A.
    #[arg(long, num_args = 2, value_names = ["A.toml", "B.toml"],
          conflicts_with_all = ["positions", "dump", "method", "scale_factor", "bias_g", "bias_rate"])]
    compare: Option<Vec<PathBuf>>,
    /// With --positions: the integrator, applied twice.
    #[arg(long, value_parser = process_cmd::parse_method)]
    method: Option<Method>,
    /// With --positions: multiplies the acceleration.
    #[arg(long, allow_hyphen_values = true, value_parser = finite)]
    scale_factor: Option<f64>,
    /// With --positions: the bias subtracted (B0).
    #[arg(long, value_name = "G", allow_hyphen_values = true, value_parser = finite)]
    bias_g: Option<f64>,
    /// With --positions: the bias drift (B1), G per second.
    #[arg(long, value_name = "G_PER_S", allow_hyphen_values = true, value_parser = finite)]
    bias_rate: Option<f64>,
}

pub fn replay(args: ReplayArgs) -> Result<(), Failure> {
    if args.rate.is_some() && (args.positions || args.compare.is_some()) {
        return Err(Failure::Usage(
            "'--rate' is for legacy recordings, which the engine cannot replay: use a CSV recording".into(),
        ));
    }
    if !args.positions {
        for (given, flag) in [
            (args.method.is_some(), "--method"),
            (args.scale_factor.is_some(), "--scale-factor"),
            (args.bias_g.is_some(), "--bias-g"),
            (args.bias_rate.is_some(), "--bias-rate"),
        ] {
            // With --compare clap has refused them already.
            if given && args.compare.is_none() {
                return Err(Failure::Usage(format!(
                    "'{flag}' configures the engine: it needs '--positions'"
                )));
            }
        }
    }
    if let Some(configs) = &args.compare {
        return process_cmd::compare(&args.file, configs);
    }
    if args.positions {
        let d = Compensation::default();
        let setup = process_cmd::EngineSetup {
            method: args.method.unwrap_or(Method::Trapezoidal),
            compensation: Compensation {
                scale_factor: args.scale_factor.unwrap_or(d.scale_factor),
                bias_g: args.bias_g.unwrap_or(d.bias_g),
                bias_rate_g_per_s: args.bias_rate.unwrap_or(d.bias_rate_g_per_s),
            },
            rest_accel_mean_in_s2: None,
            rest_accel_std_in_s2: None,
        };
        return process_cmd::positions(&args.file, setup, args.dump);
    }
    let mut r = iar::mcap_log::read::open_recording(&args.file, args.rate, 5.0)?;
    let (mut n, mut sum, mut sum2, mut gsum) = (0u64, 0.0, 0.0, 0.0);
    let end = loop {
        match r.read() {
            Ok(s) => {
                if args.dump {
                    println!("{},{},{}", s.index, s.volts, s.accel_g);
                }
                n += 1;
                sum += s.volts;
                sum2 += s.volts * s.volts;
                gsum += s.accel_g;
            }
            Err(e) => break e,
        }
    };
    if !args.dump {
        let mean = if n > 0 { sum / n as f64 } else { 0.0 };
        let rms = if n > 0 {
            (sum2 / n as f64 - mean * mean).max(0.0).sqrt()
        } else {
            0.0
        };
        println!(
            "samples: {n}\nrate_hz: {}\nmean_volts: {mean}\nrms_volts: {rms}",
            r.rate_hz()
        );
        println!(
            "mean_accel_g: {}",
            if n > 0 { gsum / n as f64 } else { 0.0 }
        );
    }
    if end.kind == DasErrorKind::EndOfRecording {
        Ok(())
    } else {
        Err(Failure::Other(anyhow::anyhow!(
            "{} (the {n} samples before it were read)",
            end.message
        )))
    }
}

#[derive(Args)]
pub struct AdcArgs {
    /// Use the real card through /dev/port instead of the emulator.
    #[arg(long)]
    port: bool,
    #[arg(long, default_value = "0x380", value_parser = parse_base)]
    base: u16,
    /// Where the emulated converters' non-volatile memory is kept between runs.
    #[arg(long, value_name = "FILE")]
    nv_file: Option<PathBuf>,
    #[command(subcommand)]
    command: AdcCommand,
}

#[derive(Subcommand)]
pub enum AdcCommand {
    /// AD1170: single conversions on both converters, as a voltmeter.
    Voltmeter {
        /// Emulator only: the voltage applied to the external input.
        #[arg(long, value_name = "V", allow_hyphen_values = true, value_parser = finite)]
        input: Option<f64>,
        #[arg(long, default_value = "1", value_parser = clap::value_parser!(u32).range(1..=100_000))]
        count: u32,
    },
    /// ADCAL: ECAL on a +5 V reference, then read back at about 2 V.
    Calibrate {
        /// Emulator only: the reference actually applied.
        #[arg(long, value_name = "V", default_value = "5.0", allow_hyphen_values = true, value_parser = finite)]
        reference: f64,
        /// Emulator only: the read-back voltage applied.
        #[arg(long, value_name = "V", default_value = "2.0", allow_hyphen_values = true, value_parser = finite)]
        readback: f64,
        /// Save to non-volatile memory afterwards (SAVA).
        #[arg(long)]
        save: bool,
    },
    /// ADSAVE: save all parameters to non-volatile memory (SAVA).
    Save,
    /// ADRECAL: recall the saved parameters (RESA).
    Recall,
    /// 1170STOP: stop the conversion triggers.
    Stop,
}

fn default_nv_file() -> PathBuf {
    let dir = std::env::var_os("XDG_STATE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/state")))
        .unwrap_or_else(std::env::temp_dir);
    dir.join("iar").join("ad1170-emulator-nv.json")
}

fn load_nv(path: &std::path::Path) -> Result<Option<[NvMemory; 2]>, Failure> {
    match std::fs::read_to_string(path) {
        Ok(text) => serde_json::from_str(&text).map(Some).map_err(|e| {
            Failure::Other(anyhow::anyhow!(
                "{}: not an emulator NV file: {e}",
                path.display()
            ))
        }),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(Failure::Other(anyhow::anyhow!("{}: {e}", path.display()))),
    }
}

fn save_nv(path: &std::path::Path, nv: &[NvMemory; 2]) -> Result<(), Failure> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)
            .map_err(|e| Failure::Other(anyhow::anyhow!("{}: {e}", dir.display())))?;
    }
    // Atomic: write a sibling, then rename over.
    let tmp = path.with_extension("json.tmp");
    let text = serde_json::to_string_pretty(nv).map_err(|e| Failure::Other(e.into()))?;
    std::fs::write(&tmp, text)
        .map_err(|e| Failure::Other(anyhow::anyhow!("{}: {e}", tmp.display())))?;
    std::fs::rename(&tmp, path)
        .map_err(|e| Failure::Other(anyhow::anyhow!("{}: {e}", path.display())))
}

fn run_adc<P: PortIo>(
    das: &mut Ad1170Das<P>,
    command: &AdcCommand,
    set_input: &mut dyn FnMut(&mut Ad1170Das<P>, f64),
) -> Result<(), Failure> {
    match command {
        AdcCommand::Voltmeter { input, count } => {
            das.stop_counter()?;
            if let Some(v) = input {
                set_input(das, *v);
            }
            das.setup_defaults()?;
            for _ in 0..*count {
                let (a, sa) = das.convert_once(Converter::A)?;
                let (b, sb) = das.convert_once(Converter::B)?;
                let flag = |s: bool| if s { " (DATA SAT)" } else { "" };
                println!("A: {a:+.6} V{}  B: {b:+.6} V{}", flag(sa), flag(sb));
            }
        }
        AdcCommand::Calibrate {
            reference,
            readback,
            save,
        } => {
            set_input(das, *reference);
            das.setup_for_ecal()?;
            das.ecal()?;
            set_input(das, *readback);
            let (a, _) = das.convert_once(Converter::A)?;
            let (b, _) = das.convert_once(Converter::B)?;
            println!(
                "ECAL done on {reference} V; read-back at {readback} V: A {a:+.6} V, B {b:+.6} V"
            );
            if *save {
                das.sava()?;
                println!("saved (SAVA)");
            }
        }
        AdcCommand::Save => {
            das.sava()?;
            println!("saved (SAVA)");
        }
        AdcCommand::Recall => {
            das.resa()?;
            println!("recalled (RESA)");
        }
        AdcCommand::Stop => {
            das.stop_counter()?;
            println!("conversion triggers stopped");
        }
    }
    Ok(())
}

pub fn adc(args: AdcArgs) -> Result<(), Failure> {
    if args.port {
        if matches!(&args.command, AdcCommand::Voltmeter { input: Some(_), .. }) {
            return Err(Failure::Usage(
                "'--input' is for the emulator; on the real card apply the voltage to EXT INPUT"
                    .into(),
            ));
        }
        let port = DevPort::open(args.base).map_err(|e| Failure::Other(e.into()))?;
        let mut das = Ad1170Das::new(port, Ad1170Config::default());
        let mut prompt = |_: &mut Ad1170Das<DevPort>, v: f64| {
            eprintln!("Apply {v} V to EXT INPUT, then press Enter.");
            let mut s = String::new();
            let _ = std::io::stdin().read_line(&mut s);
        };
        return run_adc(&mut das, &args.command, &mut prompt);
    }
    let nv_path = args.nv_file.clone().unwrap_or_else(default_nv_file);
    let nv = load_nv(&nv_path)?;
    let cfg = CardConfig {
        nv,
        ..CardConfig::default()
    };
    let card = EmulatedCard::new(cfg, Box::new(Motion::Rest))
        .map_err(|e| Failure::Usage(e.to_string()))?;
    let mut das = Ad1170Das::new(card, Ad1170Config::default());
    let mut apply = |d: &mut Ad1170Das<EmulatedCard>, v: f64| {
        d.port_mut().set_input(Input::External { volts: v })
    };
    let r = run_adc(&mut das, &args.command, &mut apply);
    let nv = das.port().nv();
    save_nv(&nv_path, &nv)?;
    println!(
        "non-volatile writes: A {} B {} (endurance ≥ {})",
        nv[0].writes,
        nv[1].writes,
        iar::das::ad1170::NV_ENDURANCE
    );
    r
}

fn rate_of(das: &mut dyn Das, rate: f64, n: u64) -> Result<(f64, f64), Failure> {
    let actual = das.configure(rate)?;
    das.start()?;
    let t = Instant::now();
    for _ in 0..n {
        std::hint::black_box(das.read()?);
    }
    let s = t.elapsed().as_secs_f64();
    Ok((n as f64 / s, n as f64 / actual / s))
}

pub fn bench(samples: u64) -> Result<(), Failure> {
    let card = EmulatedCard::new(
        CardConfig {
            clock: Clock::Virtual,
            ..CardConfig::default()
        },
        Box::new(Motion::Rest),
    )
    .map_err(|e| Failure::Usage(e.to_string()))?;
    let mut ad = Ad1170Das::new(card, Ad1170Config::default());
    let (per_s, x) = rate_of(&mut ad, 490.0, samples)?;
    println!("ad1170-emulated @ 490 Hz: {per_s:.0} samples/s = {x:.0}x real time (target 1000x)");
    let mut m = ModernDas::new(
        Box::new(Motion::Rest),
        Qa2000Params::default(),
        modern::analog_params(),
        1,
    )
    .map_err(|e| Failure::Usage(e.to_string()))?;
    let (per_s, x) = rate_of(&mut m, 5000.0, samples)?;
    println!(
        "modern @ 20 kHz raw / 5 kHz out: {per_s:.0} samples/s out = {:.0} raw samples/s = {x:.0}x real time (target 100x, 2 M raw/s)",
        per_s * 4.0
    );
    Ok(())
}
