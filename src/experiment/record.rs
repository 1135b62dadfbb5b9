//! What an experiment set and its runs are made of. Plain values: no I/O, no clock
//! (times are passed in as Unix seconds by whoever has the clock).

use serde::{Deserialize, Serialize};

/// Which mathematics the schemes use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Mode {
    /// The mathematics of SPEC §6.4 (the default).
    #[serde(rename = "correct")]
    Correct,
    /// The 1989 listing exactly, defects included (+2V/T, the 3 s window as T, dt·i for
    /// 2·dt·i, the scale-factor update on the end position).
    #[serde(rename = "compat-1989")]
    Compat1989,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::Correct => "correct",
            Mode::Compat1989 => "compat-1989",
        }
    }

    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "correct" => Some(Mode::Correct),
            "compat-1989" => Some(Mode::Compat1989),
            _ => None,
        }
    }
}

/// Where the runs came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Source {
    /// The simulated lab stepped in virtual time.
    Virtual,
    /// The daemon's live path (hardware or the real-time simulated lab).
    Live,
}

impl Source {
    pub fn name(self) -> &'static str {
        match self {
            Source::Virtual => "virtual",
            Source::Live => "live",
        }
    }

    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "virtual" => Some(Source::Virtual),
            "live" => Some(Source::Live),
            _ => None,
        }
    }
}

/// A set's life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SetStatus {
    Running,
    Completed,
    Cancelled,
    /// Found `running` when the store was opened: the process died mid-set.
    Interrupted,
    Failed,
}

impl SetStatus {
    pub fn name(self) -> &'static str {
        match self {
            SetStatus::Running => "running",
            SetStatus::Completed => "completed",
            SetStatus::Cancelled => "cancelled",
            SetStatus::Interrupted => "interrupted",
            SetStatus::Failed => "failed",
        }
    }

    pub fn from_name(s: &str) -> Option<Self> {
        Some(match s {
            "running" => SetStatus::Running,
            "completed" => SetStatus::Completed,
            "cancelled" => SetStatus::Cancelled,
            "interrupted" => SetStatus::Interrupted,
            "failed" => SetStatus::Failed,
            _ => return None,
        })
    }
}

/// The experimental conditions of a set (the log's trailer and more).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Conditions {
    /// Actual sampling rate (after the counter's quantisation).
    pub rate_hz: f64,
    /// Anti-alias filter bandwidth.
    pub filter_hz: f64,
    /// A-to-D range, full scale in G.
    pub range_g: f64,
    /// Integration method name (`trapezoidal`, `adams-moulton-3`, …).
    pub method: String,
    /// DAS profile (`ad1170`, `modern`).
    pub das_profile: String,
    /// The simulated lab's seed (None on hardware).
    pub seed: Option<u64>,
    pub source: Source,
}

/// A set about to start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NewSet {
    /// 1..=6, the report's menu numbers.
    pub scheme: u8,
    pub mode: Mode,
    pub runs_asked: u32,
    pub conditions: Conditions,
    /// `CARGO_PKG_VERSION` (and a git description where known).
    pub software_version: String,
}

/// A stored set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SetRecord {
    pub id: i64,
    pub scheme: u8,
    pub mode: Mode,
    pub runs_asked: u32,
    pub conditions: Conditions,
    pub software_version: String,
    pub started_unix_s: f64,
    pub ended_unix_s: Option<f64>,
    pub status: SetStatus,
    /// Runs committed so far.
    pub runs_done: u32,
    /// Why the set failed or was cancelled, if it did.
    pub error: Option<String>,
}

/// One run: the report's `calc actual err` and what the compensation saw.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    /// 1-based within the set.
    pub run: u32,
    /// Inertially computed distance.
    pub calc_in: f64,
    /// Encoder distance.
    pub actual_in: f64,
    /// calc − actual.
    pub err_in: f64,
    /// The velocity error the scheme observed (V; 0 where the scheme has none).
    pub velocity_error_in_s: f64,
    /// The position error the scheme observed (P; the closing error of a round trip).
    pub position_error_in: f64,
    /// The elapsed time T the compensation used.
    pub elapsed_s: f64,
    /// Bias and bias rate in use after this run (raw accelerometer units, G).
    pub b0_g: f64,
    pub b1_g_per_s: f64,
    /// Scale factor in use after this run (1 = nominal).
    pub scale_factor: f64,
    /// The 1-σ the engine reported for `calc_in` at the run's end (the windows' σ in
    /// quadrature where a run is several windows); NaN where not known.
    #[serde(default = "nan")]
    pub sigma_in: f64,
}

fn nan() -> f64 {
    f64::NAN
}

/// One sample of a run's trace: the inertial position beside the truth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TracePoint {
    /// Time since the run started.
    pub t_s: f64,
    /// The inertial estimate, relative to the run's start.
    pub position_in: f64,
    /// The encoder (or the simulated table's true position), relative to the run's
    /// start; NaN where not known at this sample.
    pub encoder_in: f64,
}

/// A set's statistics, as the listing computes them: mean, population standard
/// deviation, and the signed error of largest magnitude (the first one, on ties).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub scheme: u8,
    pub mode: Mode,
    pub runs: u32,
    pub rate_hz: f64,
    pub mean_in: f64,
    pub std_in: f64,
    pub max_err_in: f64,
    /// Share of runs with |err| ≤ 2σ (their reported `sigma_in`); NaN when no run has
    /// a σ. A run without one counts as outside.
    pub within_2sigma: f64,
}

impl Summary {
    pub fn of(scheme: u8, mode: Mode, rate_hz: f64, runs: &[RunRecord]) -> Self {
        let n = runs.len();
        let (mut sum, mut max) = (0.0, 0.0f64);
        for r in runs {
            sum += r.err_in;
            if r.err_in.abs() > max.abs() {
                max = r.err_in;
            }
        }
        let mean = if n == 0 { 0.0 } else { sum / n as f64 };
        // Two-pass population variance (the listing's E[x²] − E[x]² loses digits).
        let var = if n == 0 {
            0.0
        } else {
            runs.iter().map(|r| (r.err_in - mean).powi(2)).sum::<f64>() / n as f64
        };
        let within = runs
            .iter()
            .filter(|r| r.err_in.abs() <= 2.0 * r.sigma_in)
            .count();
        let within_2sigma = if runs.iter().any(|r| r.sigma_in.is_finite()) {
            within as f64 / n as f64
        } else {
            f64::NAN
        };
        Self {
            scheme,
            mode,
            runs: n as u32,
            rate_hz,
            mean_in: mean,
            std_in: var.sqrt(),
            max_err_in: max,
            within_2sigma,
        }
    }
}

/// The report's title line for each scheme (Appendix E), 1-based.
pub fn scheme_title(scheme: u8) -> &'static str {
    match scheme {
        1 => "SINGLE",
        2 => "ZUPT ONLY",
        3 => "ZUPT W/ONE UNKNOWN BASE",
        4 => "ZUPT W/ONE BASE",
        5 => "ZUPT W/2 BASES (M1)",
        6 => "ZUPT W/2 BASES (M2)",
        _ => "UNKNOWN",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(err_in: f64) -> RunRecord {
        RunRecord {
            run: 1,
            calc_in: 3.0 + err_in,
            actual_in: 3.0,
            err_in,
            velocity_error_in_s: 0.0,
            position_error_in: 0.0,
            elapsed_s: 0.0,
            b0_g: 0.0,
            b1_g_per_s: 0.0,
            scale_factor: 1.0,
            sigma_in: 1.0,
        }
    }

    #[test]
    fn within_2sigma_is_the_share_inside_twice_the_reported_sigma() {
        // σ = 1 each: errors 1, −3, 2 (the boundary counts as inside), 2.5 → 2 of 4.
        let runs = [run(1.0), run(-3.0), run(2.0), run(2.5)];
        assert_eq!(
            Summary::of(1, Mode::Correct, 300.0, &runs).within_2sigma,
            0.5
        );
        let unknown = RunRecord {
            sigma_in: f64::NAN,
            ..run(0.0)
        };
        assert!(
            Summary::of(1, Mode::Correct, 300.0, &[unknown])
                .within_2sigma
                .is_nan()
        );
    }

    #[test]
    fn summary_is_mean_population_std_and_signed_largest() {
        // Errors 1, −3, 2: mean 0, population variance (1 + 9 + 4)/3 = 14/3; the
        // largest magnitude is −3, signed.
        let runs = [run(1.0), run(-3.0), run(2.0)];
        let s = Summary::of(2, Mode::Correct, 300.03, &runs);
        assert_eq!(s.runs, 3);
        assert!(s.mean_in.abs() < 1e-15);
        assert!((s.std_in - (14.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert_eq!(s.max_err_in, -3.0);
        // Ties keep the first, as the listing's strict comparison does.
        let s = Summary::of(1, Mode::Correct, 300.0, &[run(-2.0), run(2.0)]);
        assert_eq!(s.max_err_in, -2.0);
        let empty = Summary::of(1, Mode::Correct, 300.0, &[]);
        assert_eq!((empty.runs, empty.mean_in, empty.std_in), (0, 0.0, 0.0));
    }

    #[test]
    fn names_round_trip() {
        for m in [Mode::Correct, Mode::Compat1989] {
            assert_eq!(Mode::from_name(m.name()), Some(m));
        }
        for s in [
            SetStatus::Running,
            SetStatus::Completed,
            SetStatus::Cancelled,
            SetStatus::Interrupted,
            SetStatus::Failed,
        ] {
            assert_eq!(SetStatus::from_name(s.name()), Some(s));
        }
        assert_eq!(Mode::from_name("1989"), None);
    }
}
