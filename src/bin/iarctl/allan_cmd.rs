//! `iarctl allan`: the Allan deviation of a rest recording or of the simulated sensor
//! at rest, its noise terms, a plot, Kalibr's IMU YAML and the sensor-model file.

use crate::Failure;
use crate::cli::{DasArg, positive};
use clap::Args;
use iar::characterise::{self, fit::FitConfig, model::SensorNoiseModel, source};
use std::io::Write;
use std::path::PathBuf;

#[derive(Args)]
pub(crate) struct AllanArgs {
    /// A DAS recording (CSV or legacy) made at rest.
    #[arg(
        value_name = "FILE",
        required_unless_present = "virtual_",
        conflicts_with = "virtual_"
    )]
    file: Option<PathBuf>,
    /// Simulate the sensor at rest through the simulated DAS instead.
    #[arg(long = "virtual")]
    virtual_: bool,
    /// Virtual seconds to simulate.
    #[arg(long, value_name = "S", requires = "virtual_", allow_hyphen_values = true, value_parser = positive)]
    duration: Option<f64>,
    #[arg(long, default_value = "1", requires = "virtual_")]
    seed: u64,
    /// Sampling rate of the simulated DAS.
    #[arg(long, value_name = "F", default_value = "300", requires = "virtual_", allow_hyphen_values = true, value_parser = positive)]
    rate_hz: f64,
    #[arg(long, value_enum, default_value = "ad1170", requires = "virtual_")]
    das: DasArg,
    /// Sensor-model file (as written by --write-model) applied to the QA2000 model.
    #[arg(long, value_name = "FILE", requires = "virtual_")]
    model: Option<PathBuf>,
    /// The rate of a legacy (1170SAMP) recording, which carries none.
    #[arg(long, value_name = "HZ", allow_hyphen_values = true, value_parser = positive)]
    legacy_rate: Option<f64>,
    /// Cluster times per octave.
    #[arg(long, default_value = "4", value_parser = clap::value_parser!(u32).range(1..=64))]
    per_octave: u32,
    /// Shortest cluster time fitted.
    #[arg(long, value_name = "S", default_value = "1", allow_hyphen_values = true, value_parser = positive)]
    fit_min_tau: f64,
    /// Also fit quantisation noise (3Q²/τ²); off by default (see `characterise::fit`).
    #[arg(long)]
    fit_quantisation: bool,
    #[arg(long)]
    json: bool,
    /// Log-log plot (.svg or .png).
    #[arg(long, value_name = "FILE")]
    plot: Option<PathBuf>,
    /// Kalibr IMU YAML for the one axis.
    #[arg(long, value_name = "FILE")]
    kalibr: Option<PathBuf>,
    /// The sensor-model parameters (TOML) that `--virtual --model` reads back.
    #[arg(long, value_name = "FILE")]
    write_model: Option<PathBuf>,
}

pub(crate) fn run(a: AllanArgs) -> Result<(), Failure> {
    let series = match &a.file {
        Some(path) => source::recording(path, a.legacy_rate).map_err(|e| anyhow::anyhow!(e))?,
        None => {
            let Some(duration_s) = a.duration else {
                return Err(Failure::Usage(
                    "'--virtual' needs '--duration S' (virtual seconds to simulate)".into(),
                ));
            };
            let mut sensor = iar::sensor::Qa2000Params::default();
            if let Some(m) = &a.model {
                SensorNoiseModel::load(m)
                    .map_err(|e| Failure::Usage(format!("--model {e}")))?
                    .apply(&mut sensor);
            }
            source::at_rest(&source::AtRest {
                das: a.das.into(),
                seed: a.seed,
                rate_hz: a.rate_hz,
                duration_s,
                sensor,
                ..source::AtRest::default()
            })
            .map_err(|e| Failure::Usage(format!("--virtual: {e}")))?
        }
    };
    if series.accel_g.len() < 3 {
        return Err(anyhow::anyhow!(
            "{}: {} samples; the Allan deviation needs at least 3",
            series.source,
            series.accel_g.len()
        )
        .into());
    }
    let cfg = FitConfig {
        min_tau_s: a.fit_min_tau,
        quantisation: a.fit_quantisation,
        ..FitConfig::default()
    };
    let c = characterise::characterise(&series, a.per_octave, &cfg);
    let mut out = std::io::stdout().lock();
    if a.json {
        serde_json::to_writer_pretty(&mut out, &c).map_err(anyhow::Error::from)?;
        writeln!(out)?;
    } else {
        write!(out, "{}", characterise::table(&c))?;
    }
    if let Some(p) = &a.plot {
        characterise::plot::allan(&c, p)?;
    }
    let provenance = format!(
        "iarctl allan: {}\n{} samples at {} Hz",
        c.source, c.samples, c.rate_hz
    );
    let need_fit = || {
        c.fit.ok_or_else(|| {
            anyhow::anyhow!(
                "the record ({:.0} s) is too short to fit from tau = {} s: nothing to write",
                c.duration_s,
                a.fit_min_tau
            )
        })
    };
    if let Some(p) = &a.kalibr {
        let f = need_fit()?;
        std::fs::write(
            p,
            characterise::model::kalibr_yaml(&f, c.rate_hz, &provenance),
        )
        .map_err(|e| anyhow::anyhow!("--kalibr {}: {e}", p.display()))?;
    }
    if let Some(p) = &a.write_model {
        need_fit()?;
        let m = c.sensor_model.as_ref().expect("a fit gives a model");
        let mut text = provenance.clone();
        match &c.das_floor {
            Some(fl) => text.push_str(&format!("\nDAS floor removed: {}", fl.what)),
            None => text.push_str("\nDAS unknown: nothing removed (sensor + converter)"),
        }
        std::fs::write(p, m.to_toml(&text))
            .map_err(|e| anyhow::anyhow!("--write-model {}: {e}", p.display()))?;
    }
    Ok(())
}
