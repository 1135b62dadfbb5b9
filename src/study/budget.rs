//! The whole-system error budget the report recommends (§9): Monte Carlo over the
//! full virtual lab, each sensor error source of Table 1 alone (every other one
//! zeroed) and all together, so that each source's contribution to an experiment's
//! error is measured rather than argued.
//!
//! A trial is one power-up: a fresh `VirtualLab` (its own seed, so the per-power-up
//! draws — scale factor, turn-on bias, the bias instability's start — differ), the
//! set-up calibration, then `set_runs` runs of the scheme, as Table 10's sets are
//! run (`experiment::scheme::run_set` on a `VirtualRig`, `correct` mode). A row's
//! mean and σ are over every run of every trial. Trial k uses seed `seed + k` in
//! every row, so rows differ by their source, not by their luck, as far as the
//! generators allow.
//!
//! The "ideal sensor" row zeroes every sensor error: what is left is the DAS path —
//! the AD1170's conversion noise and 22-bit quantisation, its offset walk, the 40 Hz
//! filter, the sampling and the trapezoidal integrator. Those cannot be separated
//! from each other without reaching into the converter's model, so they are one row;
//! every single-source row contains it too, and the independence check counts it
//! once: Σ(σ²_source − σ²_ideal) + σ²_ideal against σ²_all.

use crate::experiment::record::Mode;
use crate::experiment::scheme::{SetPlan, run_set};
use crate::experiment::virtual_rig::VirtualRig;
use crate::lab::virtual_lab::{VirtualLab, VirtualLabConfig};
use crate::sensor::Qa2000Params;
use rayon::prelude::*;

/// What to run.
#[derive(Debug, Clone, PartialEq)]
pub struct BudgetConfig {
    pub scheme: u8,
    /// Power-ups (trials) per source.
    pub trials: u32,
    /// Runs of the scheme after each power-up's calibration.
    pub set_runs: u32,
    pub rate_hz: f64,
    pub seed: u64,
    /// The lab's temperature drift, °C/s (the tempcos act only through it; the
    /// model's default is a constant temperature at the reference).
    pub temp_rate_c_per_s: f64,
}

impl Default for BudgetConfig {
    fn default() -> Self {
        Self {
            scheme: 1,
            trials: 20,
            set_runs: 5,
            rate_hz: 300.0,
            seed: 1,
            temp_rate_c_per_s: 0.0,
        }
    }
}

/// One error source: its name, and the sensor with only it switched on.
pub struct Source {
    pub name: &'static str,
    pub sensor: fn(&Qa2000Params) -> Qa2000Params,
}

/// The ideal sensor (every error zeroed) at the lab's temperature.
fn ideal(full: &Qa2000Params) -> Qa2000Params {
    Qa2000Params {
        bias_ug: 0.0,
        tilt_rad: 0.0,
        bias_random_walk_ug_per_rt_s: 0.0,
        temp_c: full.temp_c,
        temp_rate_c_per_s: full.temp_rate_c_per_s,
        reference_temp_c: full.reference_temp_c,
        ..Qa2000Params::ideal()
    }
}

/// Table 1's sources, one at a time (values from the full model), then the ideal
/// sensor and all together. Names are stable (tests and JSON use them).
pub fn sources() -> Vec<Source> {
    vec![
        Source {
            name: "scale-factor stability",
            sensor: |f| Qa2000Params {
                sf_stability_ppm: f.sf_stability_ppm,
                ..ideal(f)
            },
        },
        Source {
            name: "scale-factor tempco",
            sensor: |f| Qa2000Params {
                sf_tempco_ppm_per_c: f.sf_tempco_ppm_per_c,
                ..ideal(f)
            },
        },
        Source {
            name: "bias (constant)",
            sensor: |f| Qa2000Params {
                bias_ug: f.bias_ug,
                ..ideal(f)
            },
        },
        Source {
            name: "bias turn-on",
            sensor: |f| Qa2000Params {
                bias_turn_on_ug: f.bias_turn_on_ug,
                ..ideal(f)
            },
        },
        Source {
            name: "bias instability",
            sensor: |f| Qa2000Params {
                bias_instability_ug: f.bias_instability_ug,
                bias_correlation_s: f.bias_correlation_s,
                bias_random_walk_ug_per_rt_s: f.bias_random_walk_ug_per_rt_s,
                ..ideal(f)
            },
        },
        Source {
            name: "bias tempco",
            sensor: |f| Qa2000Params {
                bias_tempco_ug_per_c: f.bias_tempco_ug_per_c,
                ..ideal(f)
            },
        },
        Source {
            name: "misalignment",
            sensor: |f| Qa2000Params {
                misalignment_rad: f.misalignment_rad,
                ..ideal(f)
            },
        },
        Source {
            name: "tilt",
            sensor: |f| Qa2000Params {
                tilt_rad: f.tilt_rad,
                ..ideal(f)
            },
        },
        Source {
            name: "non-linearity",
            sensor: |f| Qa2000Params {
                nonlinearity_ug_per_g2: f.nonlinearity_ug_per_g2,
                ..ideal(f)
            },
        },
        Source {
            name: "noise",
            sensor: |f| Qa2000Params {
                noise: f.noise.clone(),
                ..ideal(f)
            },
        },
        Source {
            name: IDEAL,
            sensor: ideal,
        },
        Source {
            name: ALL,
            sensor: |f| f.clone(),
        },
    ]
}

pub const IDEAL: &str = "ideal sensor (DAS path)";
pub const ALL: &str = "all together";

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BudgetRow {
    pub source: &'static str,
    pub runs: u32,
    pub mean_in: f64,
    pub std_in: f64,
    /// σ's own 1σ sampling uncertainty, σ/√(2n).
    pub std_err_in: f64,
    /// σ² less the ideal sensor's, as a share of the all-together σ² (its
    /// contribution; the ideal and all rows show their own σ² share).
    pub variance_share: f64,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Budget {
    pub scheme: u8,
    pub rate_hz: f64,
    pub trials: u32,
    pub set_runs: u32,
    pub temp_rate_c_per_s: f64,
    pub rows: Vec<BudgetRow>,
    /// Σ(σ²_i − σ²_ideal) + σ²_ideal, and σ²_all (in²).
    pub sum_of_variances_in2: f64,
    pub all_variance_in2: f64,
    pub wall_s: f64,
}

/// One trial: a power-up, the calibration, `set_runs` runs; their errors.
fn trial(cfg: &BudgetConfig, sensor: Qa2000Params, k: u32) -> Result<Vec<f64>, String> {
    let lab = VirtualLab::new(&VirtualLabConfig {
        seed: cfg.seed.wrapping_add(k as u64),
        rate_hz: cfg.rate_hz,
        sensor,
        ..VirtualLabConfig::default()
    })
    .map_err(|e| e.to_string())?;
    let zupt = crate::engine::EngineConfig::default().zupt_samples;
    let mut rig = VirtualRig::new(lab, zupt);
    let plan = SetPlan {
        scheme: cfg.scheme,
        mode: Mode::Correct,
        runs: cfg.set_runs,
        trace: false,
        calibration: None,
    };
    let (_, recs) = run_set(&mut rig, &plan, |_, _| Ok(())).map_err(|e| e.error.to_string())?;
    Ok(recs.iter().map(|r| r.err_in).collect())
}

/// The budget, trials in parallel over the cores (rayon); `tick` is called after
/// each trial (from any thread) for progress.
pub fn budget(cfg: &BudgetConfig, tick: &(dyn Fn() + Sync)) -> Result<Budget, String> {
    if !(1..=6).contains(&cfg.scheme) {
        return Err(format!("scheme = {}: must be 1..=6", cfg.scheme));
    }
    if cfg.trials == 0 || cfg.set_runs == 0 {
        return Err("runs and set_runs must be at least 1".into());
    }
    let t0 = std::time::Instant::now();
    let full = Qa2000Params {
        temp_rate_c_per_s: cfg.temp_rate_c_per_s,
        ..Qa2000Params::default()
    };
    let srcs = sources();
    let jobs: Vec<(usize, u32)> = (0..srcs.len())
        .flat_map(|s| (0..cfg.trials).map(move |k| (s, k)))
        .collect();
    let results: Vec<(usize, Result<Vec<f64>, String>)> = jobs
        .par_iter()
        .map(|&(s, k)| {
            let r = trial(cfg, (srcs[s].sensor)(&full), k);
            tick();
            (s, r)
        })
        .collect();
    let mut errs: Vec<Vec<f64>> = vec![Vec::new(); srcs.len()];
    for (s, r) in results {
        let e = r.map_err(|e| format!("{}: {e}", srcs[s].name))?;
        errs[s].extend(e);
    }
    let stats = |e: &[f64]| {
        let n = e.len() as f64;
        let mean = e.iter().sum::<f64>() / n;
        let var = e.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        (mean, var)
    };
    let all_idx = srcs.iter().position(|s| s.name == ALL).unwrap_or(0);
    let ideal_idx = srcs.iter().position(|s| s.name == IDEAL).unwrap_or(0);
    let var_all = stats(&errs[all_idx]).1;
    let var_ideal = stats(&errs[ideal_idx]).1;
    let mut sum = var_ideal;
    let rows = srcs
        .iter()
        .zip(&errs)
        .enumerate()
        .map(|(i, (s, e))| {
            let (mean, var) = stats(e);
            let own = if i == all_idx || i == ideal_idx {
                var
            } else {
                sum += var - var_ideal;
                var - var_ideal
            };
            BudgetRow {
                source: s.name,
                runs: e.len() as u32,
                mean_in: mean,
                std_in: var.sqrt(),
                std_err_in: var.sqrt() / (2.0 * e.len() as f64).sqrt(),
                variance_share: if var_all > 0.0 {
                    own / var_all
                } else {
                    f64::NAN
                },
            }
        })
        .collect();
    Ok(Budget {
        scheme: cfg.scheme,
        rate_hz: cfg.rate_hz,
        trials: cfg.trials,
        set_runs: cfg.set_runs,
        temp_rate_c_per_s: cfg.temp_rate_c_per_s,
        rows,
        sum_of_variances_in2: sum,
        all_variance_in2: var_all,
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

/// The terminal table, the independence line and the dominant source.
pub fn table(b: &Budget) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "error budget: scheme {} at {} Hz, {} power-ups × {} runs per source, temperature drift {} °C/h",
        b.scheme,
        b.rate_hz,
        b.trials,
        b.set_runs,
        b.temp_rate_c_per_s * 3600.0
    );
    let _ = writeln!(
        s,
        "{:<26} {:>5} {:>10} {:>10} {:>9} {:>8}",
        "source", "runs", "mean_in", "std_in", "±std", "share"
    );
    for r in &b.rows {
        let _ = writeln!(
            s,
            "{:<26} {:>5} {:>10.5} {:>10.5} {:>9.5} {:>7.1}%",
            r.source,
            r.runs,
            r.mean_in,
            r.std_in,
            r.std_err_in,
            r.variance_share * 100.0
        );
    }
    let _ = writeln!(
        s,
        "independence: Σ(σ²_source − σ²_ideal) + σ²_ideal = {:.3e} in² vs all together {:.3e} in² (ratio {:.2})",
        b.sum_of_variances_in2,
        b.all_variance_in2,
        b.sum_of_variances_in2 / b.all_variance_in2
    );
    if let Some(d) = dominant(b) {
        let _ = writeln!(
            s,
            "dominant source: {} ({:.0} % of the all-together variance)",
            d.source,
            d.variance_share * 100.0
        );
    }
    if b.temp_rate_c_per_s == 0.0 {
        let _ = writeln!(
            s,
            "note: constant temperature at the reference (the model's default): the tempcos add nothing; --temp-rate gives them a drift"
        );
    }
    let _ = writeln!(s, "took {:.1} s", b.wall_s);
    s
}

/// The single source with the largest variance contribution.
pub fn dominant(b: &Budget) -> Option<&BudgetRow> {
    b.rows
        .iter()
        .filter(|r| r.source != ALL && r.source != IDEAL)
        .max_by(|a, c| a.variance_share.total_cmp(&c.variance_share))
}

/// The budget as a horizontal bar chart: each row's σ, with its mean as a marker
/// (through `study::plot`'s renderer: .svg or .png).
pub fn bar_chart(b: &Budget, path: &std::path::Path) -> Result<(), crate::plot::PlotError> {
    use plotters::coord::Shift;
    use plotters::prelude::*;
    if b.rows.is_empty() {
        return Err(crate::plot::PlotError::Empty);
    }
    let n = b.rows.len();
    let xmax = b
        .rows
        .iter()
        .map(|r| r.std_in.max(r.mean_in.abs()))
        .fold(0.0, f64::max)
        .max(1e-6)
        * 1.15;
    struct D<'a>(&'a Budget, usize, f64);
    impl D<'_> {
        fn go<DB: DrawingBackend>(&self, root: DrawingArea<DB, Shift>) -> crate::plot::DrawResult
        where
            DB::ErrorType: 'static,
        {
            let (b, n, xmax) = (self.0, self.1, self.2);
            root.fill(&WHITE)?;
            let names: Vec<&str> = b.rows.iter().map(|r| r.source).collect();
            let mut ch = ChartBuilder::on(&root)
                .caption(
                    format!(
                        "Error budget, scheme {} at {} Hz ({} × {} runs per source)",
                        b.scheme, b.rate_hz, b.trials, b.set_runs
                    ),
                    ("sans-serif", 20),
                )
                .margin(15)
                .x_label_area_size(40)
                .y_label_area_size(190)
                .build_cartesian_2d(-xmax * 0.05..xmax, -0.5..(n as f64 - 0.5))?;
            ch.configure_mesh()
                .disable_y_mesh()
                .y_labels(n)
                .y_label_formatter(&|y| {
                    let i = y.round();
                    if (y - i).abs() < 1e-6 && i >= 0.0 && (i as usize) < names.len() {
                        names[n - 1 - i as usize].to_string()
                    } else {
                        String::new()
                    }
                })
                .x_desc("inches (bar: σ of the run error; triangle: |mean|)")
                .draw()?;
            ch.draw_series(b.rows.iter().enumerate().map(|(i, r)| {
                let y = (n - 1 - i) as f64;
                let c = if r.source == ALL { RED } else { BLUE };
                Rectangle::new([(0.0, y - 0.35), (r.std_in, y + 0.35)], c.mix(0.7).filled())
            }))?;
            ch.draw_series(b.rows.iter().enumerate().map(|(i, r)| {
                let y = (n - 1 - i) as f64;
                TriangleMarker::new((r.mean_in.abs(), y), 6, BLACK.filled())
            }))?;
            root.present()?;
            Ok(())
        }
    }
    let d = D(b, n, xmax);
    crate::plot::render_with(path, (1000, 700), |r| d.go(r), |r| d.go(r))
}
