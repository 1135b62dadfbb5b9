//! `iarctl bench …`: the dispatch, and the two benches of library figures — `dsp`
//! (the signal core beside scipy/numpy) and `lab` (the virtual lab against real
//! time). The daemon benches are `bench_rt`, `bench_safety` and `bench_stream`.

use crate::Failure;
use crate::cli::{BenchCommand, PacingArg};
use iar::bench;
use iar::study::{self, output::Format};

pub fn run(c: BenchCommand) -> Result<(), Failure> {
    match c {
        BenchCommand::Dsp {
            samples,
            format,
            python,
            no_baseline,
        } => dsp(samples as usize, format, &python, no_baseline),
        BenchCommand::Das { samples } => crate::das_cmd::bench(samples),
        BenchCommand::Lab { seconds } => lab(seconds),
        BenchCommand::Safety { trials } => crate::bench_safety::run(trials),
        BenchCommand::Rt {
            seconds,
            das,
            rate,
            priority,
            card_ppm,
            pacing,
        } => crate::bench_rt::rt(
            seconds,
            das.into(),
            rate,
            priority,
            card_ppm,
            pacing == PacingArg::Counter,
        ),
        BenchCommand::Record {
            seconds,
            rate,
            priority,
            compression,
            chunk_bytes,
        } => crate::bench_record::record(seconds, rate, priority, &compression, chunk_bytes),
        BenchCommand::Stream {
            subscribers,
            rate,
            seconds,
            das,
            priority,
            cpu,
        } => crate::bench_stream::stream(subscribers, rate, seconds, das.into(), priority, cpu),
        BenchCommand::Zenoh {
            subscribers,
            seconds,
            rate,
            router,
        } => crate::zenoh_cmd::bench(subscribers, seconds, rate, router),
        BenchCommand::Table {
            queries,
            timed_queries,
        } => crate::table_cmd::bench(queries, timed_queries),
    }
}

/// The virtual lab's speed for the AD1170 at 300 and 490 Hz and the modern DAS at 5 kHz.
fn lab(seconds: f64) -> Result<(), Failure> {
    for (profile, rate) in [
        (iar::das::DasProfile::Ad1170, 300.0),
        (iar::das::DasProfile::Ad1170, 490.0),
        (iar::das::DasProfile::Modern, 5000.0),
    ] {
        let f = bench::virtual_lab(profile, rate, seconds).map_err(|e| anyhow::anyhow!(e))?;
        println!(
            "virtual lab {:>6} at {:>8.2} Hz: {:>6.0} s virtual in {:>6.2} s wall = {:>6.0}× real time ({:.0} samples/s)",
            f.das, f.rate_hz, f.virtual_s, f.wall_s, f.times_real_time, f.samples_per_s
        );
    }
    Ok(())
}

/// The signal core's kernels, and the Python baseline unless `no_baseline`.
fn dsp(samples: usize, format: Format, python: &str, no_baseline: bool) -> Result<(), Failure> {
    let mut figs = bench::dsp(samples);
    let mut note = None;
    if !no_baseline {
        match bench::python_baseline(python, samples) {
            Ok(b) => figs.extend(b),
            Err(why) => note = Some(why),
        }
    }
    match format {
        Format::Json => study::output::write_json(&figs, std::io::stdout().lock())?,
        Format::Csv => study::output::write_csv(&figs, std::io::stdout().lock())?,
        Format::Table => print_dsp_table(&figs, note.as_deref()),
    }
    Ok(())
}

fn print_dsp_table(figs: &[bench::Figure], note: Option<&str>) {
    println!(
        "{:<44} {:>10} {:>12} {:>16}  source",
        "kernel", "samples", "seconds", "samples/s"
    );
    for f in figs {
        let rate = f
            .samples_per_s
            .map_or("-".into(), |r| format!("{:.1} M", r / 1e6));
        println!(
            "{:<44} {:>10} {:>12.6} {:>16}  {}",
            f.kernel, f.samples, f.seconds, rate, f.source
        );
    }
    if let Some(why) = note {
        println!("baseline unavailable: {why}");
    }
    for f in figs.iter().filter(|f| f.source.starts_with("baseline:")) {
        let ours = figs
            .iter()
            .find(|o| o.kernel == f.kernel && o.source == "iar");
        if let (Some(o), Some(b)) = (ours.and_then(|o| o.samples_per_s), f.samples_per_s) {
            println!(
                "{}: {:.2}x {}",
                f.kernel,
                o / b,
                &f.source["baseline:".len()..]
            );
        }
    }
}
