//! Table 10 recomputed: the report's six measured rows (scheme, rate) as sets of
//! runs on the virtual-time lab, in both modes, beside the report's maximum, mean
//! and standard deviation; and all six schemes at 300 Hz in `correct` mode. Each set
//! starts from the listing's calibrate_QA2000 on a fresh lab (40 Hz filter, ±1 G,
//! trapezoidal integration, as the report's sets).

use crate::experiment::record::{Mode, RunRecord, SetEstimator, Summary};
use crate::experiment::scheme::{SetPlan, run_set};
use crate::experiment::virtual_rig::VirtualRig;
use crate::lab::virtual_lab::{VirtualLab, VirtualLabConfig};
use std::time::Instant;

/// Table 10 as printed: scheme, rate, max error, mean, standard deviation (inches).
pub const REPORT: [(u8, f64, f64, f64, f64); 6] = [
    (1, 200.0, 0.268, 0.150, 0.055),
    (2, 200.0, -0.412, -0.281, 0.049),
    (6, 200.0, -9.255, -0.383, 1.617),
    (6, 200.0, 1.328, 0.008, 0.219),
    (1, 300.0, 0.187, 0.061, 0.054),
    (6, 300.0, -0.583, -0.012, 0.092),
];

#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Table10Row {
    pub scheme: u8,
    pub rate_hz: f64,
    pub mode: &'static str,
    pub runs: u32,
    pub max_err_in: f64,
    pub mean_in: f64,
    pub std_in: f64,
    /// The report's figures for this (scheme, rate), NaN where the report has none.
    pub report_max_err_in: f64,
    pub report_mean_in: f64,
    pub report_std_in: f64,
    /// Wall time of the set and the virtual time it covered.
    pub wall_s: f64,
    pub virtual_s: f64,
}

/// One set on a fresh virtual lab.
pub fn run_one(
    scheme: u8,
    rate_hz: f64,
    mode: Mode,
    runs: u32,
    seed: u64,
) -> Result<(Summary, f64, f64), String> {
    let lab = VirtualLab::new(&VirtualLabConfig {
        seed,
        rate_hz,
        ..VirtualLabConfig::default()
    })
    .map_err(|e| e.to_string())?;
    let zupt = crate::engine::EngineConfig::default().zupt_samples;
    let mut rig = VirtualRig::new(lab, zupt);
    let rate = rig.lab().das_info().rate_hz;
    let plan = SetPlan {
        scheme,
        mode,
        runs,
        trace: false,
        calibration: None,
    };
    let t0 = Instant::now();
    let v0 = rig.lab().time_total_s();
    let (_, recs) = run_set(&mut rig, &plan, |_, _| Ok(())).map_err(|e| e.error.to_string())?;
    let wall = t0.elapsed().as_secs_f64();
    Ok((
        Summary::of(scheme, mode, rate, &recs),
        wall,
        rig.lab().time_total_s() - v0,
    ))
}

/// The report's rows in both modes (each report row its own seed, as its own
/// session), then all six schemes at 300 Hz in `correct` mode.
pub fn table10(runs: u32, seed: u64) -> Result<Vec<Table10Row>, String> {
    let mut jobs: Vec<(u8, f64, Mode, Option<usize>)> = Vec::new();
    for (i, r) in REPORT.iter().enumerate() {
        for mode in [Mode::Correct, Mode::Compat1989] {
            jobs.push((r.0, r.1, mode, Some(i)));
        }
    }
    for scheme in 1..=6 {
        jobs.push((scheme, 300.0, Mode::Correct, None));
    }
    let mut rows = Vec::new();
    for (k, (scheme, rate, mode, report)) in jobs.into_iter().enumerate() {
        // A seed per report row (both modes see the same lab), another per extra row.
        let s = seed.wrapping_add(report.unwrap_or(100 + k) as u64);
        let (sum, wall, virt) = run_one(scheme, rate, mode, runs, s)?;
        let (rmax, rmean, rstd) = report.map_or((f64::NAN, f64::NAN, f64::NAN), |i| {
            (REPORT[i].2, REPORT[i].3, REPORT[i].4)
        });
        rows.push(Table10Row {
            scheme,
            rate_hz: sum.rate_hz,
            mode: mode.name(),
            runs: sum.runs,
            max_err_in: sum.max_err_in,
            mean_in: sum.mean_in,
            std_in: sum.std_in,
            report_max_err_in: rmax,
            report_mean_in: rmean,
            report_std_in: rstd,
            wall_s: wall,
            virtual_s: virt,
        });
    }
    Ok(rows)
}

fn g(x: f64) -> String {
    if x.is_nan() {
        "–".into()
    } else if x.abs() >= 1e4 {
        format!("{x:.2e}")
    } else {
        format!("{x:.3}")
    }
}

pub fn table(rows: &[Table10Row]) -> String {
    use std::fmt::Write as _;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:>6} {:>8} {:>12} {:>5} | {:>9} {:>9} {:>9} | {:>8} {:>8} {:>8} | {:>7} {:>6}",
        "scheme",
        "rate_hz",
        "mode",
        "runs",
        "max_in",
        "mean_in",
        "std_in",
        "rep_max",
        "rep_mean",
        "rep_std",
        "wall_s",
        "×real"
    );
    for r in rows {
        let _ = writeln!(
            s,
            "{:>6} {:>8.2} {:>12} {:>5} | {:>9} {:>9} {:>9} | {:>8} {:>8} {:>8} | {:>7.2} {:>6.0}",
            r.scheme,
            r.rate_hz,
            r.mode,
            r.runs,
            g(r.max_err_in),
            g(r.mean_in),
            g(r.std_in),
            g(r.report_max_err_in),
            g(r.report_mean_in),
            g(r.report_std_in),
            r.wall_s,
            r.virtual_s / r.wall_s.max(1e-9)
        );
    }
    s
}

/// The aims on the standard move: σ ≤ 0.002 in smoothed, ≤ 0.005 in causal,
/// and a mean within 0.001 in.
pub const AIM_STD_SMOOTHED_IN: f64 = 0.002;
pub const AIM_STD_CAUSAL_IN: f64 = 0.005;
pub const AIM_MEAN_IN: f64 = 0.001;

/// One (scheme, estimator) at 300 Hz beside Table 10.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EstimatorRow {
    pub scheme: u8,
    pub rate_hz: f64,
    pub estimator: &'static str,
    pub runs: u32,
    pub mean_in: f64,
    pub std_in: f64,
    pub max_err_in: f64,
    pub within_2sigma: f64,
    /// The median σ the estimator reported (the model's own figure for its error).
    pub median_sigma_in: f64,
    /// Table 10 at 300 Hz where the report has the scheme (NaN otherwise).
    pub report_mean_in: f64,
    pub report_std_in: f64,
    pub aim_std_in: f64,
    pub std_met: bool,
    pub mean_met: bool,
}

/// One set of `runs` on a fresh lab under `estimator` (correct mode).
pub fn run_estimator(
    scheme: u8,
    rate_hz: f64,
    runs: u32,
    seed: u64,
    estimator: SetEstimator,
) -> Result<(f64, Vec<RunRecord>), String> {
    let d = VirtualLabConfig::default();
    let lab = VirtualLab::new(&VirtualLabConfig {
        seed,
        rate_hz,
        engine: crate::engine::EngineConfig {
            estimator: estimator.engine(),
            ..d.engine
        },
        ..d
    })
    .map_err(|e| e.to_string())?;
    let zupt = crate::engine::EngineConfig::default().zupt_samples;
    let mut rig = VirtualRig::new(lab, zupt);
    rig.set_smoothing(estimator == SetEstimator::Smoother)
        .map_err(|e| e.to_string())?;
    let rate = rig.lab().das_info().rate_hz;
    let plan = SetPlan {
        scheme,
        mode: Mode::Correct,
        runs,
        trace: false,
        calibration: None,
    };
    let (_, recs) = run_set(&mut rig, &plan, |_, _| Ok(())).map_err(|e| e.error.to_string())?;
    Ok((rate, recs))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Schemes 1, 2 and 6 at 300 Hz under the formula, the Kalman filter and the smoother
/// (each its own set on the same seed, so the three see the same lab), beside Table
/// 10's 300 Hz rows and the aims.
pub fn estimators(runs: u32, seed: u64) -> Result<Vec<EstimatorRow>, String> {
    let mut rows = Vec::new();
    for scheme in [1u8, 2, 6] {
        let report = REPORT.iter().find(|r| r.0 == scheme && r.1 == 300.0);
        for est in [
            SetEstimator::Formula,
            SetEstimator::Kalman,
            SetEstimator::Smoother,
        ] {
            let (rate, recs) = run_estimator(scheme, 300.0, runs, seed, est)?;
            let s = Summary::of(scheme, Mode::Correct, rate, &recs);
            let smoothed = est == SetEstimator::Smoother;
            let (mean, std, max, within, sigmas) = if smoothed {
                (
                    s.smoothed_mean_in,
                    s.smoothed_std_in,
                    s.smoothed_max_err_in,
                    s.smoothed_within_2sigma,
                    recs.iter().map(|r| r.smoothed_sigma_in).collect(),
                )
            } else {
                (
                    s.mean_in,
                    s.std_in,
                    s.max_err_in,
                    s.within_2sigma,
                    recs.iter().map(|r| r.sigma_in).collect(),
                )
            };
            let aim = if smoothed {
                AIM_STD_SMOOTHED_IN
            } else {
                AIM_STD_CAUSAL_IN
            };
            rows.push(EstimatorRow {
                scheme,
                rate_hz: rate,
                estimator: est.name(),
                runs: s.runs,
                mean_in: mean,
                std_in: std,
                max_err_in: max,
                within_2sigma: within,
                median_sigma_in: median(sigmas),
                report_mean_in: report.map_or(f64::NAN, |r| r.3),
                report_std_in: report.map_or(f64::NAN, |r| r.4),
                aim_std_in: aim,
                std_met: std <= aim,
                mean_met: mean.abs() <= AIM_MEAN_IN,
            });
        }
    }
    Ok(rows)
}

pub fn estimators_table(rows: &[EstimatorRow]) -> String {
    use std::fmt::Write as _;
    let f = |x: f64| {
        if x.is_nan() {
            "–".to_string()
        } else {
            format!("{x:.4}")
        }
    };
    let yn = |b: bool| if b { "yes" } else { "no" };
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:>6} {:>9} {:>5} | {:>9} {:>8} {:>8} {:>6} {:>9} | {:>8} {:>7} | {:>7} {:>6} {:>6}",
        "scheme",
        "estimator",
        "runs",
        "mean_in",
        "std_in",
        "max_in",
        "in_2σ",
        "med_σ_in",
        "rep_mean",
        "rep_std",
        "aim_std",
        "σ_met",
        "μ_met"
    );
    for r in rows {
        let _ = writeln!(
            s,
            "{:>6} {:>9} {:>5} | {:>9} {:>8} {:>8} {:>6.2} {:>9} | {:>8} {:>7} | {:>7} {:>6} {:>6}",
            r.scheme,
            r.estimator,
            r.runs,
            f(r.mean_in),
            f(r.std_in),
            f(r.max_err_in),
            r.within_2sigma,
            f(r.median_sigma_in),
            f(r.report_mean_in),
            f(r.report_std_in),
            f(r.aim_std_in),
            yn(r.std_met),
            yn(r.mean_met)
        );
    }
    let _ = writeln!(
        s,
        "aims: std ≤ {AIM_STD_CAUSAL_IN} in causal, ≤ {AIM_STD_SMOOTHED_IN} in smoothed, |mean| ≤ {AIM_MEAN_IN} in"
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_of_odd_even_and_nan() {
        assert_eq!(median(vec![3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(vec![4.0, 1.0, f64::NAN, 2.0, 3.0]), 2.5);
        assert!(median(vec![f64::NAN]).is_nan());
    }
}
