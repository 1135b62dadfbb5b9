//! `iarctl study budget`: the Monte Carlo error budget over the virtual lab.

use crate::Failure;
use crate::cli::finite;
use clap::Args;
use iar::study::budget::{self, BudgetConfig};
use std::io::Write;
use std::path::PathBuf;

#[derive(Args)]
pub(crate) struct BudgetArgs {
    /// Power-ups (Monte Carlo trials) per source.
    #[arg(long, default_value = "20", value_parser = clap::value_parser!(u32).range(1..=10_000))]
    runs: u32,
    /// Runs of the scheme after each power-up's calibration.
    #[arg(long, default_value = "5", value_parser = clap::value_parser!(u32).range(1..=1000))]
    set_runs: u32,
    #[arg(long, default_value = "1", value_parser = clap::value_parser!(u8).range(1..=6))]
    scheme: u8,
    #[arg(long, value_name = "HZ", default_value = "300", allow_hyphen_values = true, value_parser = crate::cli::positive)]
    rate_hz: f64,
    #[arg(long, default_value = "1")]
    seed: u64,
    /// The lab's temperature drift, °C per hour (the tempcos act only through it).
    #[arg(long, value_name = "C_PER_H", default_value = "0", allow_hyphen_values = true, value_parser = finite)]
    temp_rate: f64,
    #[arg(long)]
    json: bool,
    /// Bar chart (.svg or .png).
    #[arg(long, value_name = "FILE")]
    plot: Option<PathBuf>,
}

pub(crate) fn run(a: BudgetArgs) -> Result<(), Failure> {
    // The lab's DAS is the AD1170 pair: refuse a rate it cannot keep before starting.
    iar::das::ad1170::driver::check_rate(a.rate_hz).map_err(|e| {
        Failure::Usage(format!(
            "invalid value '{}' for '--rate-hz': {e}",
            a.rate_hz
        ))
    })?;
    let cfg = BudgetConfig {
        scheme: a.scheme,
        trials: a.runs,
        set_runs: a.set_runs,
        rate_hz: a.rate_hz,
        seed: a.seed,
        temp_rate_c_per_s: a.temp_rate / 3600.0,
    };
    let total = (budget::sources().len() as u64) * a.runs as u64;
    // indicatif hides itself when stderr is not a terminal.
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} trials, {elapsed} ({eta} left)",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let b = budget::budget(&cfg, &|| bar.inc(1)).map_err(|e| anyhow::anyhow!(e))?;
    bar.finish_and_clear();
    let mut out = std::io::stdout().lock();
    if a.json {
        serde_json::to_writer_pretty(&mut out, &b).map_err(anyhow::Error::from)?;
        writeln!(out)?;
    } else {
        write!(out, "{}", budget::table(&b))?;
    }
    if let Some(p) = &a.plot {
        budget::bar_chart(&b, p)?;
    }
    Ok(())
}
