//! `iarctl record`, `replay`, `adc …` and `bench das`.

use super::{Failure, finite, positive};
use clap::{Args, Subcommand};
use iar::das::ad1170::card::{CardConfig, Clock, EmulatedCard};
use iar::das::ad1170::chip::NvMemory;
use iar::das::ad1170::driver::{Ad1170Config, Ad1170Das, Converter};
use iar::das::modern::{self, ModernDas};
use iar::das::port::{DevPort, PortIo};
use iar::das::record::{Format, Writer};
use iar::das::replay::ReplayDas;
use iar::das::{Das, DasError, DasErrorKind};
use iar::sensor::Qa2000Params;
use iar::sensor::analog::{AnalogParams, Input};
use iar::sensor::motion::Motion;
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
    #[arg(long, value_name = "HZ", allow_hyphen_values = true, value_parser = positive)]
    rate: f64,
    #[arg(long, value_parser = clap::value_parser!(u64).range(1..=100_000_000))]
    samples: u64,
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    #[arg(long, value_enum, default_value = "csv")]
    format: Format,
    /// Seed of the simulated sensor and converters.
    #[arg(long, default_value = "1")]
    seed: u64,
    /// Scripted motion for the simulated DASes: rest, const:G, sine:AMPLITUDE_G:FREQ_HZ.
    #[arg(long, default_value = "rest")]
    motion: Motion,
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

fn open_das(args: &RecordArgs) -> Result<Box<dyn Das>, Failure> {
    Ok(match args.das {
        DasKind::Sim => {
            let analog = board_analog(args.filter_hz, args.range_g)?;
            let cfg = CardConfig {
                seed: args.seed,
                analog: analog.clone(),
                ..CardConfig::default()
            };
            let card = EmulatedCard::new(cfg, Box::new(args.motion))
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
                return Err(Failure::Usage(
                    "'--filter-hz' and '--range-g' are the AD1170 board's jumpers; the modern profile has a fixed 2000 Hz filter and ±2 G".into(),
                ));
            }
            Box::new(
                ModernDas::new(
                    Box::new(args.motion),
                    Qa2000Params::default(),
                    modern::analog_params(),
                    args.seed,
                )
                .map_err(|e| Failure::Usage(e.to_string()))?,
            )
        }
    })
}

pub fn record(args: RecordArgs) -> Result<(), Failure> {
    let mut das = open_das(&args)?;
    let actual = das.configure(args.rate)?;
    let mut w = Writer::create(&args.out, args.format, &das.info())?;
    das.start()?;
    let mut result = Ok(());
    for _ in 0..args.samples {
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
        args.out.display()
    );
    result.map_err(Failure::from)
}

#[derive(Args)]
pub struct ReplayArgs {
    file: PathBuf,
    /// The rate of a legacy (values-only) recording.
    #[arg(long, value_name = "HZ", allow_hyphen_values = true, value_parser = positive)]
    rate: Option<f64>,
    /// Print every sample as CSV instead of a summary.
    #[arg(long)]
    dump: bool,
}

pub fn replay(args: ReplayArgs) -> Result<(), Failure> {
    let mut r = ReplayDas::open(&args.file, args.rate, 5.0)?;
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
    if end.kind == DasErrorKind::Disconnected {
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
