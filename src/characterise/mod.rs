//! Characterising the accelerometer from its own data (IEEE Std 1293): the
//! overlapping Allan deviation of a rest series, the noise terms fitted to it, and
//! the files that close the loop — the sensor-model parameters the simulated lab
//! reads back, and a Kalibr IMU YAML.
//!
//! - [`allan`]: the overlapping Allan deviation, O(N) per τ from running sums.
//! - [`fit`]: white (N), Gauss–Markov bias (σ_b, T), random walk (K), quantisation
//!   (Q) and ramp (R) by one weighted NNLS over the curve; B = σ_min/0.664.
//! - [`model`]: the DAS's own floor, the model file (TOML), Kalibr's YAML.
//! - [`source`]: a recording through `ReplayDas`, or the simulated DAS at rest.
//! - [`plot`]: the log-log figure.
//!
//! Invariant: pure functions of the series and their parameters (the sources read
//! a file or step the simulation; nothing reads a clock).

pub mod allan;
pub mod fit;
pub mod model;
pub mod plot;
pub mod source;

use allan::AllanPoint;
use fit::{FitConfig, NoiseFit};
use model::{DasFloor, SensorNoiseModel};

/// A series characterised.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Characterisation {
    pub source: String,
    pub das: String,
    pub rate_hz: f64,
    pub samples: u64,
    pub duration_s: f64,
    pub saturated: u64,
    /// The curve, in G.
    pub points: Vec<AllanPoint>,
    /// The fit, in G (`None` when the record is too short for the fitted range).
    pub fit: Option<NoiseFit>,
    /// What the DAS itself adds, where it is known.
    pub das_floor: Option<DasFloor>,
    /// The sensor's own parameters (floor removed), in the model's units.
    pub sensor_model: Option<SensorNoiseModel>,
}

pub fn characterise(series: &source::Series, per_octave: u32, cfg: &FitConfig) -> Characterisation {
    let points = allan::curve(&series.accel_g, series.rate_hz, per_octave);
    let n = series.accel_g.len() as u64;
    let fit = fit::fit(&points, n, cfg);
    let das_floor = model::das_floor(&series.das, series.rate_hz, series.volts_per_g);
    let sensor_model = fit
        .as_ref()
        .map(|f| SensorNoiseModel::from_fit(f, das_floor.as_ref()));
    Characterisation {
        source: series.source.clone(),
        das: series.das.clone(),
        rate_hz: series.rate_hz,
        samples: n,
        duration_s: n as f64 / series.rate_hz,
        saturated: series.saturated,
        points,
        fit,
        das_floor,
        sensor_model,
    }
}

fn ug(x: f64) -> String {
    if x.is_finite() {
        format!("{:.4}", x * 1e6)
    } else {
        "–".into()
    }
}

/// The terminal table: the curve, then the fitted terms.
pub fn table(c: &Characterisation) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(s, "source: {}", c.source);
    let _ = writeln!(
        s,
        "{} samples at {:.3} Hz ({:.0} s){}",
        c.samples,
        c.rate_hz,
        c.duration_s,
        if c.saturated > 0 {
            format!(", {} SATURATED", c.saturated)
        } else {
            String::new()
        }
    );
    let _ = writeln!(
        s,
        "{:>12} {:>10} {:>12} {:>8}",
        "tau_s", "m", "adev_ug", "±%"
    );
    for p in &c.points {
        let _ = writeln!(
            s,
            "{:>12.5} {:>10} {:>12.4} {:>8.2}",
            p.tau_s,
            p.m,
            p.adev * 1e6,
            p.err_rel * 100.0
        );
    }
    match &c.fit {
        None => {
            let _ = writeln!(
                s,
                "fit: too few points in the fitted range (record too short)"
            );
        }
        Some(f) => {
            let _ = writeln!(
                s,
                "fit over tau {:.3}–{:.1} s ({} points, rms log residual {:.3}):",
                f.tau_min_s, f.tau_max_s, f.points, f.rms_log_residual
            );
            let _ = writeln!(
                s,
                "  white noise N (σ at 1 s)        {:>10} µG/√Hz",
                ug(f.white)
            );
            let _ = writeln!(
                s,
                "  bias instability B (IEEE)       {:>10} µG   (curve minimum / 0.664, at tau {:.1} s)",
                ug(f.bias_instability),
                f.bias_instability_tau_s
            );
            let _ = writeln!(
                s,
                "  Gauss–Markov bias σ_b, T        {:>10} µG, {} s",
                ug(f.gm_sigma),
                if f.gm_correlation_s.is_finite() {
                    format!("{:.2}", f.gm_correlation_s)
                } else {
                    "–".into()
                }
            );
            let _ = writeln!(
                s,
                "  random walk K (σ at 3 s)        {:>10} µG/√s",
                ug(f.random_walk)
            );
            let _ = writeln!(
                s,
                "  bias walk, short tau √(K²+2σ²/T) {:>9} µG/√s",
                ug(f.random_walk_equivalent)
            );
            let _ = writeln!(
                s,
                "  quantisation Q                  {:>10} µG·s",
                ug(f.quantisation)
            );
            let _ = writeln!(
                s,
                "  ramp R                          {:>10} µG/s",
                ug(f.ramp)
            );
        }
    }
    if let Some(fl) = &c.das_floor {
        let _ = writeln!(
            s,
            "DAS floor: N {} µG/√Hz, K {} µG/√s ({})",
            ug(fl.white_g_rt_hz),
            ug(fl.random_walk_g_per_rt_s),
            fl.what
        );
    }
    if let Some(m) = &c.sensor_model {
        let _ = writeln!(
            s,
            "sensor model (DAS floor removed): white {:.4} µG/√Hz one-sided, bias instability {:.3} µG, correlation {:.2} s, random walk {:.4} µG/√s",
            m.white_ug_rt_hz,
            m.bias_instability_ug,
            m.bias_correlation_s,
            m.bias_random_walk_ug_per_rt_s
        );
    }
    s
}
