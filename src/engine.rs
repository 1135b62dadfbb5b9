//! The position engine, run per sample on the sampling thread: scale-factor and bias
//! (B0 + B1·τ) compensation, the selected integrator applied twice, ZUPTs, resets and
//! set-position, honest handling of lost samples, and a rest detector on the signal.
//!
//! Architecture invariant: pure and allocation-free per sample (fixed-size arrays only:
//! no allocation, lock, log or blocking call in [`Engine::step`] or [`Engine::apply`]);
//! commands arrive as values and results leave in the returned [`Estimate`].
//! The one exception is offline: with [`Engine::record_filter`] on, the filter's
//! steps are pushed to a log for the smoother (the sampler never turns it on).
//!
//! # The interval since the last reset
//!
//! A *reset* is a moment when the state is known: the start, a completed ZUPT,
//! [`EngineCommand::Reset`] and [`EngineCommand::SetPosition`]. The compensation models
//! of [`crate::compensation`] work on the interval since then: `T` = time since the
//! reset, `V` = velocity error accrued since it. A reset happens between two samples;
//! the engine takes its instant as half a sample period before the first sample
//! integrated after it, which is where the trapezoid started from a zero history puts
//! the origin of a constant input (`v_k = a·(k + ½)·dt`, `p_k = a/2·((k + ½)·dt)² +
//! a·dt²/8`; AM3 matches from its second sample). SetPosition keeps the velocity
//! estimate and `V` is then counted from it, so a drift velocity carried through a
//! SetPosition at rest is not the next ZUPT's to correct: when the table is known to be
//! at rest, Reset says so.
//!
//! # ZUPT
//!
//! At the first sample of a ZUPT record the engine takes `V` (the velocity estimate less
//! the velocity it had at the reset: it should be zero) and `T` (from the reset to the
//! last integrated sample); it then holds the position, reports zero velocity and
//! averages the raw acceleration for `n` samples (→ new bias `b₁`, in G). At the end it
//! subtracts the position error the configured [`ZuptModel`] infers from `V`, `T` and
//! the residual `r_T = SF·(b₁ − bias in use at the end of the interval)·G`, zeroes the
//! velocity, sets `bias_g = b₁` (B1 is left as configured), restarts the integrators at
//! (0, position) and starts a new interval. (For a bias drifting during the ZUPT the
//! average is its value at the window's middle, half a window after `T`.)
//!
//! The live engine defaults to [`ZuptModel::ConstantBias`] (`P = V·T/2`): it needs only
//! `V` and `T`, which the integration itself provides, and no averaged bias at all. The
//! ramp model `P = 2VT/3 − r_T·T²/6` multiplies the error of the averaged bias by
//! `T²/6`: 75 µG rms over 200 independent samples would average to 75/√200 = 5.3 µG,
//! i.e. 5.3e-6·386.4·5²/6 = 8.5 mil at T = 5 s (four times that at 10 s). In fact most
//! of the 75 µG is the 27 Hz line (69 µG rms), which averages out over the window's 18
//! periods; the ≈29 µG broadband rest, over ≈2·41 Hz·0.67 s ≈ 55 independent values,
//! leaves ≈3.9 µG, i.e. 6.3 mil. The constant model's own noise term is the white floor
//! (4.32 µG/√Hz one-sided) seen through `∫₀ᵀ(T/2 − s)·n(s) ds`: rms `n₀·G·√(T³/24)` =
//! 3.8 mil at T = 5 s (the ramp model's is `n₀·G·√(T³/18)`, 4.4 mil, before the bias
//! term). Measured on the simulated QA2000 at rest (noise only, 40 Hz filter, 300 Hz,
//! T = 5 s, 200-sample ZUPT, 300 seeds): the averaged bias is off by 3.9 µG rms, and the
//! position after the ZUPT is off by 4.5 mil rms with the constant model, 7.7 mil with
//! the ramp, 13 mil with the listing's, against 9.6 mil uncorrected. A residual that
//! drifts within one interval is better served by the round trip (experiments).
//!
//! [`ZuptModel::Listing1989`] reproduces the listing's free-run correction as this engine
//! had it: `r_T·T²/6` with `T` from the end of the previous ZUPT (or t = 0) to the end of
//! this one. (The listing's own `tot_time = d_cnt·dt·2` counts only integrated samples,
//! so it leaves the ZUPT window out of `T`.)
//!
//! # Bias time base
//!
//! [`BiasTime::SinceReset`]: bias(t) = B0 + B1·τ with τ = time since the last reset.
//! [`BiasTime::Listing1989`]: τ = dt·⌊k/2⌋ with k counting samples since the reset from
//! 0: the listing's `bias_time*dt*i`, `i` counting A/B pairs, so the ramp runs at half
//! the elapsed time (2·dt·i).
//!
//! # Lost samples
//!
//! An index gap is integrated over (the time base is kept). At rest, a gap of at most
//! [`EngineConfig::max_bridged_gap_samples`] is bridged with the rest window's mean
//! acceleration (the best estimate of the residual there). While moving, a gap of at
//! most [`EngineConfig::max_bridged_moving_gap_samples`] is bridged by the straight
//! line from the last sample before it to the first after it, and σ widened by the
//! bound the anti-alias filter and the table's acceleration steps put on that line's
//! error ([`crate::estimate::bridge`], where the bound is derived). Bridged samples are
//! counted ([`Estimate::bridged_samples`]). A longer gap puts the estimate in
//! [`MotionState::Degraded`] on every sample until the next *position fix*: Reset,
//! SetPosition or PositionFix; [`Estimate::gap_samples`] and
//! [`Estimate::degraded_since_s`] say where and since when.
//!
//! A ZUPT does not end it: a zero-velocity update learns the velocity and the bias,
//! not the position, and the position the gap lost is still unknown (σ says by how
//! much). The state enum has no "degraded at rest": `Degraded` wins over `AtRest`
//! (and over `ZuptInProgress`), so a client that sees AT_REST may trust the position
//! to its σ; velocity and `zv_at_rest` still say the table is still.
//!
//! # Rest detector
//!
//! On the compensated acceleration, never on the drifting velocity: a window of
//! `rest_window_samples` (default 0.1 s worth, at most [`REST_WINDOW_MAX_SAMPLES`]) is
//! quiet when `|mean| ≤ rest_accel_mean_in_s2` and `std ≤ rest_accel_std_in_s2`. Both
//! default to 5σ of the sensor noise after the 40 Hz filter (σ = 75 µG = 0.029 in/s²,
//! threshold 0.145 in/s²): at rest the window's std exceeds it only if the sample
//! variance is 25 times its expectation (χ²₂₉ > 725 for 30 samples, χ²₇ > 175 even if
//! the filter left only ≈8 independent values; both < 1e-30), and the mean, whose σ is
//! at most the per-sample σ, only at 5σ (P < 6e-7) with ≈300 µG of room left for a
//! residual bias (Gauss–Markov 20 µG, 30 µG/°C). A sensor not yet aligned (500 µG turn-on
//! draw) reads Moving until its first ZUPT. A table coasting at constant velocity has a
//! quiet acceleration too (the standard move coasts 0.25 s at 10 in/s): once a window
//! is not quiet the state is Moving, and it returns to AtRest when the window is quiet
//! again *and* the velocity has come back within `rest_coast_velocity_in_s` of the
//! velocity at the last sample at rest — a change over one motion episode, not the
//! absolute velocity, so the drift at rest never counts. A completed ZUPT or a Reset
//! (velocity 0 by assertion) ends an episode.

//!
//! # Zero-velocity detector
//!
//! Beside the rest latch, the windowed energy test of [`crate::estimate::zv`] runs on
//! the compensated acceleration of every sample (commanded ZUPT or not) and each
//! [`Estimate`] says `zv_at_rest`. With [`EngineConfig::auto_zupt`] under Kalman, a
//! zero-velocity fix is taken once per period of the 27 Hz line while the detector and
//! the rest latch both read rest (a coast has no acceleration, so the detector alone
//! would fix a table at 10 in/s).
//!
//! # Estimators and uncertainty
//!
//! [`EngineConfig::estimator`] selects who produces the position. [`Estimator::Formula`]
//! (the default) is everything above, unchanged. [`Estimator::Kalman`] is the filter of
//! [`crate::estimate::kalman`] fed with the same compensated acceleration: it integrates
//! it with the same trapezoid; a ZUPT is one zero-velocity fix per sample of its window,
//! and at its end the filter's residual bias and rate are folded into the compensation
//! (that is the bias `ZuptDone` reports); Reset is a zero-velocity fix (which informs
//! the bias) followed by the position as a new frame (which informs nothing);
//! SetPosition is a position fix with the encoder's σ, [`EngineCommand::PositionFix`]
//! one with the caller's. SetCompensation under Kalman keeps the total bias the filter
//! believes in (the new compensation is only the point it is measured from), so a
//! scheme's own bias update is superseded by the filter's; SetMethod changes only the
//! formula's integrator. At each new interval the compensation's accrued ramp B1·τ
//! becomes part of B0, so the input stays continuous when τ restarts.
//!
//! Every [`Estimate`] carries `position_sigma_in`, the filter's 1-σ, under both
//! estimators: the covariance does not depend on the measured values, so under Formula
//! the filter runs beside the formulas with the same events, each taken as the
//! formulas take it — the covariance is then that of the formulas' (suboptimal)
//! estimate, by Joseph's form, which holds for any gain: a ZUPT's samples as
//! zero-velocity fixes that learn the bias from this window alone (what the filter
//! knew of the constant bias is forgotten at its start) and never the scale factor (a
//! Schmidt consider state); Reset and SetPosition assign velocity and position
//! without informing anything, because the formulas learn nothing from them; a
//! PositionFix sets the position and takes its `scale_gain` of the relative
//! innovation into the scale factor, as calibrate_QA2000 (1) and M2 (½) do, so the
//! scale factor computed from one move carries that move's position error; the new
//! scale factor a SetCompensation then brings is re-expressed against (its estimate
//! returns to 0). Why that σ fits the formulas' error: the
//! constant-bias ZUPT correction `P = V·T/2` is the filter's own correction in the
//! limit where the bias prior dominates (`cov(p, v)/var(v) → σ_b²·(T²/2)·T/(σ_b²·T²) = T/2`), and its
//! averaged bias has the variance the filter's window gives it (`q_a/T_w`, 3.7 µG for
//! 200 samples at 300 Hz, against 3.9 µG measured above); where the formula throws
//! information away (a Reset's velocity), the filter is told nothing either. Lost
//! samples are propagated over, so a bridged gap grows σ as received samples would;
//! a gap that degrades adds the acceleration nobody saw
//! ([`EngineConfig::gap_accel_sigma_in_s2`]). A stopped
//! sample clock ([`EngineCommand::SampleClockPaused`]: a SCAL stops the counter) is
//! not a gap: nothing was integrated, so only the bias processes grow, over the time
//! that elapsed.

pub use crate::compensation::ZuptModel;
use crate::compensation::{self, ZuptCorrection};
use crate::das::Sample;
use crate::dsp::{DoubleIntegrator, Method};
pub use crate::estimate::kalman::KalmanParams;
use crate::estimate::kalman::{self, Kalman};
use crate::estimate::log::{FilterOp, LoggedKalman};
use crate::estimate::zv::ZvDetector;
use crate::units::G_IN_S2;

/// Which estimator produces the position.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum Estimator {
    /// The report's formulas: compensation, the integrator twice, ZUPT by a
    /// [`ZuptModel`]. The Kalman filter runs beside it for its covariance only.
    #[default]
    Formula,
    /// The Kalman filter of [`crate::estimate::kalman`].
    Kalman,
}

impl Estimator {
    pub fn name(self) -> &'static str {
        match self {
            Estimator::Formula => "formula",
            Estimator::Kalman => "kalman",
        }
    }

    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "formula" => Some(Estimator::Formula),
            "kalman" => Some(Estimator::Kalman),
            _ => None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MotionState {
    #[default]
    AtRest,
    Moving,
    ZuptInProgress,
    Fault,
    /// More samples were lost than could be bridged: the position is not to be
    /// trusted until the next position fix (Reset, SetPosition, PositionFix) — a ZUPT
    /// does not end it (it fixes velocity and bias, not position). Reported at rest
    /// too: there is no separate "degraded at rest".
    Degraded,
}

/// The time base of the bias rate term B1·τ.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "kebab-case")]
pub enum BiasTime {
    /// τ = time since the last reset.
    #[default]
    SinceReset,
    /// τ = dt·⌊k/2⌋, k = samples since the last reset from 0 (the listing's
    /// `bias_time*dt*i`, i counting sample pairs: half the elapsed time).
    Listing1989,
}

impl BiasTime {
    /// The listing's time base when `listing`, else time since the reset.
    pub fn listing(listing: bool) -> Self {
        if listing {
            BiasTime::Listing1989
        } else {
            BiasTime::SinceReset
        }
    }
}

/// The compensation in use.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Compensation {
    /// Multiplies the DAS's acceleration (dimensionless; 1 = nominal).
    pub scale_factor: f64,
    pub bias_g: f64,
    pub bias_rate_g_per_s: f64,
}

impl Default for Compensation {
    fn default() -> Self {
        Self {
            scale_factor: 1.0,
            bias_g: 0.0,
            bias_rate_g_per_s: 0.0,
        }
    }
}

/// Commands from the rest of the daemon, applied between samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum EngineCommand {
    Zupt {
        id: u64,
        samples: u32,
    },
    /// Sets the position; keeps the velocity estimate; starts a new interval.
    SetPosition {
        id: u64,
        position_in: f64,
    },
    /// The state is known: at rest at `position_in`. Velocity 0, both integrators'
    /// histories restarted from zero (as the listing's integrate_and_move does at each
    /// window), a new interval. Answered with [`Event::Reset`].
    Reset {
        id: u64,
        position_in: f64,
    },
    SetMethod(Method),
    SetCompensation(Compensation),
    /// Which time the bias-rate term runs on (the experiments' compat mode uses the
    /// listing's).
    SetBiasTime(BiasTime),
    /// A reference station: the position is known to `sigma_in` (the encoder at a
    /// base). Under Kalman a position measurement (optimal gain). Under Formula the
    /// position is set (as SetPosition), and the covariance takes the fix with the
    /// formulas' gain: `scale_gain` of the relative innovation goes into the scale
    /// factor (1 when the caller computes a scale factor from this distance as
    /// calibrate_QA2000 and M1 do, ½ for M2, 0 when it does not), nothing else is
    /// learnt ([`crate::estimate::kalman::Kalman::update_position_formula`]).
    /// Answered with [`Event::PositionSet`].
    PositionFix {
        id: u64,
        position_in: f64,
        sigma_in: f64,
        scale_gain: f64,
    },
    /// The converters self-calibrated (SCAL): their offset was drawn afresh, a step
    /// in the bias of σ [`KalmanParams::das_recalibration_ug`] the filter is told of.
    ConvertersRecalibrated,
    /// The sample clock stopped for `elapsed_s` beyond its period, the table at rest
    /// (a SCAL stops the counter for ≈1.2 s): nothing was integrated, so the filter
    /// grows only its bias processes' uncertainty over the elapsed time
    /// ([`crate::estimate::kalman::Kalman::pause`]), under both estimators. A value
    /// that is not finite and positive changes nothing.
    SampleClockPaused {
        elapsed_s: f64,
    },
    /// The table's controller reports it is moving (`true`) or still: the daemon's
    /// monitor sends each change of the status word's moving bit. A degraded
    /// estimate takes its fixes at detected rest only where the controller also
    /// says still (its velocity, and so the rest latch, are not to be trusted).
    TableMoving(bool),
}

/// Something that happened on this sample, for whoever asked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    ZuptDone {
        id: u64,
        bias_g: f64,
        /// Subtracted from the position.
        correction_in: f64,
        samples: u32,
        /// V: the velocity error the ZUPT found (and removed).
        velocity_error_in_s: f64,
        /// T: the interval the model was applied to.
        elapsed_s: f64,
    },
    PositionSet {
        id: u64,
    },
    Reset {
        id: u64,
    },
}

impl Event {
    /// The id of the command this answers.
    pub fn id(&self) -> u64 {
        match *self {
            Event::ZuptDone { id, .. } | Event::PositionSet { id } | Event::Reset { id } => id,
        }
    }
}

/// One processed sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    pub sequence: u64,
    pub sample_time_s: f64,
    pub wall_time_unix_ns: i64,
    pub position_in: f64,
    pub velocity_in_s: f64,
    pub accel_in_s2: f64,
    pub compensation: Compensation,
    pub time_since_zupt_s: f64,
    pub state: MotionState,
    /// NaN when unknown.
    pub encoder_in: f64,
    pub saturated: bool,
    pub event: Option<Event>,
    /// Samples lost just before this one (0 normally).
    pub gap_samples: u64,
    /// Of those, the samples bridged (at rest, while moving within the bound, or
    /// inside a ZUPT's window) rather than degrading the estimate: `gap_samples` or 0.
    pub bridged_samples: u64,
    /// Sample time of the first sample after the gap that degraded the estimate; NaN
    /// when the estimate is not degraded.
    pub degraded_since_s: f64,
    /// 1-σ of `position_in` (see the module doc, *Uncertainty*).
    pub position_sigma_in: f64,
    /// The rest window's standard deviation is within `rest_accel_std_in_s2` (no
    /// change of acceleration: ramps, the filter's ringing) and its mean within what
    /// a bias can read (3σ of the filter's bias prior: no constant acceleration, as
    /// a braking table's). Unlike `state`, it does not depend on the bias being
    /// known, so it can gate the first ZUPT; it cannot tell rest from a cruise at
    /// constant speed (nothing can, from the signal alone).
    pub signal_quiet: bool,
    /// The zero-velocity detector reads rest on this sample (false when it is off or
    /// its window not yet full).
    pub zv_at_rest: bool,
    /// The covariance of `position_in` with the scale-factor error over that error's
    /// σ (in): positions whose errors share only the scale factor have covariance
    /// the product of theirs.
    pub position_scale_cov_in: f64,
}

impl Default for Estimate {
    fn default() -> Self {
        Self {
            sequence: 0,
            sample_time_s: 0.0,
            wall_time_unix_ns: 0,
            position_in: 0.0,
            velocity_in_s: 0.0,
            accel_in_s2: 0.0,
            compensation: Compensation::default(),
            time_since_zupt_s: 0.0,
            state: MotionState::default(),
            encoder_in: f64::NAN,
            saturated: false,
            event: None,
            gap_samples: 0,
            bridged_samples: 0,
            degraded_since_s: f64::NAN,
            position_sigma_in: 0.0,
            signal_quiet: false,
            position_scale_cov_in: 0.0,
            zv_at_rest: false,
        }
    }
}

/// The longest rest-detector window.
pub const REST_WINDOW_MAX_SAMPLES: usize = 512;
/// The rest window when `rest_window_samples` is `None`.
pub const REST_WINDOW_DEFAULT_S: f64 = 0.1;
/// The QA2000's noise after the 40 Hz 4-pole filter (75 µG rms, Table 1/§3).
pub const ACCEL_NOISE_40HZ_IN_S2: f64 = 75e-6 * G_IN_S2;
/// Rest thresholds in units of the noise's σ.
pub const REST_MARGIN_SIGMA: f64 = 5.0;

/// The report's measured QA2000 noise per sample behind a DAS filter of `filter_hz`
/// (§3, Table 1): 75 µG rms at 40 Hz, 85 µG at 80 Hz, 1.2 mG unfiltered, which stands
/// for anything wider (the modern profile's 2 kHz) as an upper figure.
pub fn reported_accel_noise_in_s2(filter_hz: f64) -> f64 {
    let ug = if filter_hz <= 40.0 {
        75.0
    } else if filter_hz <= 80.0 {
        85.0
    } else {
        1200.0
    };
    ug * 1e-6 * G_IN_S2
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EngineConfig {
    pub method: Method,
    pub rate_hz: f64,
    pub compensation: Compensation,
    pub zupt_samples: u32,
    /// How a ZUPT corrects the position (default: constant bias, `P = V·T/2`).
    pub zupt_model: ZuptModel,
    /// The time base of the bias rate term.
    pub bias_time: BiasTime,
    /// The longest gap (in samples) bridged at rest without degrading the estimate.
    pub max_bridged_gap_samples: u32,
    /// The longest gap bridged while moving, by interpolation with σ widened by
    /// [`crate::estimate::bridge::interpolation_bound_in_s2`] (0: none). Default 3:
    /// the bound is above the sensor noise from one sample on (at the worst instant;
    /// see [`crate::estimate::bridge`]), but at 3 it is 0.16 G, six times below the
    /// 1 G a degrading gap must assume.
    pub max_bridged_moving_gap_samples: u32,
    /// `S`, the bound on the filtered acceleration's second derivative (in/s⁴) the
    /// moving bridge's error bound comes from
    /// ([`crate::estimate::bridge::curvature_bound_in_s4`]; default: the AD1170 lab's
    /// 40 Hz filter and a ¼ G reversal). Not finite: no moving bridge.
    pub bridge_curvature_in_s4: f64,
    /// The σ of the acceleration a degrading gap did not see (in/s²): the position's
    /// σ grows by σ_a·T²/2 over a gap of T s ([`Kalman::add_unknown_input`]).
    /// Default 1 G, the AD1170 board's range: all the DAS could have measured.
    pub gap_accel_sigma_in_s2: f64,
    /// Rest-detector window; `None`: 0.1 s at `rate_hz`. Clamped to
    /// 1..=[`REST_WINDOW_MAX_SAMPLES`].
    pub rest_window_samples: Option<u32>,
    /// Rest when the window's |mean| and standard deviation are at most these.
    pub rest_accel_mean_in_s2: f64,
    pub rest_accel_std_in_s2: f64,
    /// A motion episode ends only once the velocity is back within this of its value
    /// before the episode (a coast has a quiet acceleration too).
    pub rest_coast_velocity_in_s: f64,
    /// Formula (the report's) or Kalman.
    pub estimator: Estimator,
    /// The filter's noise model (both estimators: under Formula it gives σ).
    pub kalman: KalmanParams,
    /// The zero-velocity detector ([`crate::estimate::zv`]) on the compensated
    /// acceleration: its window (`None`: the rest window's; `Some(0)`: off), its
    /// false-motion probability per still window, and the per-sample σ at rest it
    /// tests against (`None`: the rest detector's, its std threshold over
    /// [`REST_MARGIN_SIGMA`] — the noise [`EngineConfig::with_rest_noise`] sets).
    pub zv_window_samples: Option<u32>,
    pub zv_alpha: f64,
    pub zv_sigma_in_s2: Option<f64>,
    /// Under Kalman: a zero-velocity fix once per period of the 27 Hz line (the
    /// fix's error, that line's velocity, is correlated within a period) while the
    /// detector reads rest and no commanded ZUPT is under way.
    pub auto_zupt: bool,
}

impl Default for EngineConfig {
    fn default() -> Self {
        Self {
            method: Method::Trapezoidal,
            rate_hz: 300.0,
            compensation: Compensation::default(),
            zupt_samples: 200,
            zupt_model: ZuptModel::ConstantBias,
            bias_time: BiasTime::SinceReset,
            max_bridged_gap_samples: 3,
            max_bridged_moving_gap_samples: 3,
            bridge_curvature_in_s4: crate::estimate::bridge::curvature_bound_in_s4(
                crate::estimate::bridge::LAB_FILTER_HZ,
                crate::estimate::bridge::TABLE_ACCEL_STEP_IN_S2,
            ),
            gap_accel_sigma_in_s2: G_IN_S2,
            rest_window_samples: None,
            rest_accel_mean_in_s2: REST_MARGIN_SIGMA * ACCEL_NOISE_40HZ_IN_S2,
            rest_accel_std_in_s2: REST_MARGIN_SIGMA * ACCEL_NOISE_40HZ_IN_S2,
            // 5 % of the table's 10 in/s: a residual at the mean threshold takes 3.4 s
            // of one episode to drift that far, a post-ZUPT residual of 10 µG ≈ 130 s.
            rest_coast_velocity_in_s: 0.5,
            estimator: Estimator::Formula,
            kalman: KalmanParams::default(),
            zv_window_samples: None,
            zv_alpha: ZV_ALPHA_DEFAULT,
            zv_sigma_in_s2: None,
            auto_zupt: false,
        }
    }
}

/// The detector's false-motion probability per still window by default: one still
/// window in a thousand reads as moving.
pub const ZV_ALPHA_DEFAULT: f64 = 1e-3;
/// The 27 Hz line: auto-ZUPT fixes are one per period of it.
pub const ZV_FIX_LINE_HZ: f64 = 27.0;
/// Its peak, µG (SPEC §2's spectral lines).
pub const ZV_FIX_LINE_PEAK_UG: f64 = 98.0;

/// What a mean over `n` samples of period `dt` leaves of the 27 Hz line's velocity
/// (peak `A/ω`), in/s: the mean of a sinusoid over a window `T` is its amplitude
/// times |sin(π·f·T)/(π·f·T)|, at most (a window of whole periods cancels it; 11
/// samples at 300 Hz, 0.99 of a period, leave 1 %).
fn line_residual_in_s(n: u32, dt: f64) -> f64 {
    let omega = 2.0 * std::f64::consts::PI * ZV_FIX_LINE_HZ;
    let amplitude = ZV_FIX_LINE_PEAK_UG * 1e-6 * G_IN_S2 / omega;
    let x = std::f64::consts::PI * ZV_FIX_LINE_HZ * f64::from(n) * dt;
    amplitude * if x > 0.0 { (x.sin() / x).abs() } else { 1.0 }
}

impl EngineConfig {
    /// Both rest thresholds at [`REST_MARGIN_SIGMA`] times the given per-sample noise
    /// (for a DAS whose bandwidth is not the 40 Hz filter's).
    pub fn with_rest_noise(mut self, noise_rms_in_s2: f64) -> Self {
        self.rest_accel_mean_in_s2 = REST_MARGIN_SIGMA * noise_rms_in_s2;
        self.rest_accel_std_in_s2 = REST_MARGIN_SIGMA * noise_rms_in_s2;
        self
    }

    /// The rest window in samples.
    pub fn rest_window(&self) -> usize {
        let n = match self.rest_window_samples {
            Some(n) => n as usize,
            None => (REST_WINDOW_DEFAULT_S * self.rate_hz).round() as usize,
        };
        n.clamp(1, REST_WINDOW_MAX_SAMPLES)
    }
}

#[derive(Debug, Clone, Copy)]
struct ZuptRun {
    id: u64,
    target: u32,
    count: u32,
    sum_g: f64,
    /// V, T and the bias in use at the end of the interval, taken at the first sample.
    captured: bool,
    velocity_error_in_s: f64,
    elapsed_s: f64,
    reference_bias_g: f64,
    /// Under Kalman: the position before the window's first fix.
    position_before_in: f64,
}

/// Mean and standard deviation of the last `window` values, in a fixed ring. Running
/// sums, recomputed exactly once per window so rounding cannot accumulate.
#[derive(Clone)]
struct RestWindow {
    ring: [f64; REST_WINDOW_MAX_SAMPLES],
    window: usize,
    head: usize,
    len: usize,
    sum: f64,
    sum_sq: f64,
    since_exact: usize,
}

impl RestWindow {
    fn new(window: usize) -> Self {
        Self {
            ring: [0.0; REST_WINDOW_MAX_SAMPLES],
            window: window.clamp(1, REST_WINDOW_MAX_SAMPLES),
            head: 0,
            len: 0,
            sum: 0.0,
            sum_sq: 0.0,
            since_exact: 0,
        }
    }

    fn clear(&mut self) {
        self.head = 0;
        self.len = 0;
        self.sum = 0.0;
        self.sum_sq = 0.0;
        self.since_exact = 0;
    }

    #[inline]
    fn push(&mut self, x: f64) {
        if self.len == self.window {
            let old = self.ring[self.head];
            self.sum -= old;
            self.sum_sq -= old * old;
        } else {
            self.len += 1;
        }
        self.ring[self.head] = x;
        self.sum += x;
        self.sum_sq += x * x;
        self.head = (self.head + 1) % self.window;
        self.since_exact += 1;
        if self.since_exact >= self.window {
            // The live entries are ring[0..len] whether or not the ring is full.
            let (mut s, mut q) = (0.0, 0.0);
            for &v in &self.ring[..self.len] {
                s += v;
                q += v * v;
            }
            self.sum = s;
            self.sum_sq = q;
            self.since_exact = 0;
        }
    }

    fn mean(&self) -> f64 {
        if self.len == 0 {
            0.0
        } else {
            self.sum / self.len as f64
        }
    }

    fn std(&self) -> f64 {
        if self.len == 0 {
            return 0.0;
        }
        let m = self.mean();
        (self.sum_sq / self.len as f64 - m * m).max(0.0).sqrt()
    }
}

/// Events waiting for a sample to carry them (one per sample), fixed capacity.
const EVENT_QUEUE: usize = 32;

#[derive(Clone, Copy)]
struct EventQueue {
    items: [Option<Event>; EVENT_QUEUE],
    head: usize,
    len: usize,
}

impl EventQueue {
    fn new() -> Self {
        Self {
            items: [None; EVENT_QUEUE],
            head: 0,
            len: 0,
        }
    }

    /// When full, the oldest is dropped (its caller times out rather than the engine
    /// blocking).
    fn push(&mut self, e: Event) {
        if self.len == EVENT_QUEUE {
            self.head = (self.head + 1) % EVENT_QUEUE;
            self.len -= 1;
        }
        self.items[(self.head + self.len) % EVENT_QUEUE] = Some(e);
        self.len += 1;
    }

    fn pop(&mut self) -> Option<Event> {
        if self.len == 0 {
            return None;
        }
        let e = self.items[self.head].take();
        self.head = (self.head + 1) % EVENT_QUEUE;
        self.len -= 1;
        e
    }
}

pub struct Engine {
    cfg: EngineConfig,
    integ: DoubleIntegrator,
    comp: Compensation,
    position_in: f64,
    velocity_in_s: f64,
    /// The current interval: its instant (valid once `reset_pending` is false), the
    /// samples integrated since, and the velocity it started from.
    t_reset_s: f64,
    reset_pending: bool,
    samples_since_reset: u64,
    velocity_at_reset_in_s: f64,
    last_integrated_t_s: f64,
    last_bias_g: f64,
    /// End of the last ZUPT (0 before the first): `time_since_zupt_s` and the
    /// Listing1989 model's T.
    last_zupt_end_s: f64,
    zupt: Option<ZuptRun>,
    events: EventQueue,
    next_index: Option<u64>,
    /// A DAS reconfigured to a new rate counts its samples and time from 0 again;
    /// the engine's time base goes on (`set_rate` arms `rebase`, the next sample sets
    /// the offsets that make it follow the last one by one new period).
    rebase: bool,
    last_t_s: Option<f64>,
    time_offset_s: f64,
    index_offset: u64,
    last_accel_in_s2: f64,
    rest: RestWindow,
    at_rest: bool,
    /// The rest window's spread alone is below its threshold (see [`Estimate::signal_quiet`]).
    signal_quiet: bool,
    rest_velocity_ref_in_s: f64,
    degraded_since_s: f64,
    kf: LoggedKalman,
    zv: Option<Box<ZvDetector>>,
    /// Samples since the last auto-ZUPT fix.
    zv_since_fix: u32,
    /// The controller's moving bit as the daemon last reported it (None: never).
    table_moving: Option<bool>,
    /// The filter's velocity summed over the samples since the last auto-ZUPT fix.
    zv_velocity_sum_in_s: f64,
}

impl Engine {
    pub fn new(cfg: EngineConfig) -> Self {
        Self {
            integ: DoubleIntegrator::new(cfg.method, 1.0 / cfg.rate_hz),
            comp: cfg.compensation,
            position_in: 0.0,
            velocity_in_s: 0.0,
            t_reset_s: 0.0,
            reset_pending: true,
            samples_since_reset: 0,
            velocity_at_reset_in_s: 0.0,
            last_integrated_t_s: 0.0,
            last_bias_g: cfg.compensation.bias_g,
            last_zupt_end_s: 0.0,
            zupt: None,
            events: EventQueue::new(),
            next_index: None,
            rebase: false,
            last_t_s: None,
            time_offset_s: 0.0,
            index_offset: 0,
            last_accel_in_s2: 0.0,
            rest: RestWindow::new(cfg.rest_window()),
            at_rest: true,
            signal_quiet: false,
            rest_velocity_ref_in_s: 0.0,
            degraded_since_s: f64::NAN,
            kf: LoggedKalman::new(Kalman::new(cfg.kalman, 1.0 / cfg.rate_hz)),
            zv: Self::zv_detector(&cfg),
            zv_since_fix: 0,
            table_moving: None,
            zv_velocity_sum_in_s: 0.0,
            cfg,
        }
    }

    /// The detector the configuration asks for (None when off or invalid: the
    /// daemon's configuration validates the three values first).
    fn zv_detector(cfg: &EngineConfig) -> Option<Box<ZvDetector>> {
        let window = match cfg.zv_window_samples {
            Some(0) => return None,
            Some(n) => n as usize,
            None => cfg.rest_window(),
        };
        let sigma = cfg
            .zv_sigma_in_s2
            .unwrap_or(cfg.rest_accel_std_in_s2 / REST_MARGIN_SIGMA);
        ZvDetector::new(window, sigma, cfg.zv_alpha)
            .ok()
            .map(Box::new)
    }

    /// Whether the zero-velocity detector runs.
    pub fn zv_enabled(&self) -> bool {
        self.zv.is_some()
    }

    /// The most a bias can plausibly read at rest, in/s² of compensated
    /// acceleration: 3σ of the filter's bias prior (the turn-on draw and the
    /// misalignment's gravity leak, 2062 µG by default: 2.4 in/s²). A window whose
    /// mean is beyond it is no rest, whatever the bias: a constant deceleration has
    /// no spread (96.5 in/s² on the standard move), and a ZUPT taken in one (an
    /// aborted move still braking) put the scale-factor error at −0.48.
    fn bias_bound_in_s2(&self) -> f64 {
        3.0 * self.cfg.kalman.initial_bias_ug * 1e-6 * G_IN_S2 * self.comp.scale_factor
    }

    /// Samples between two auto-ZUPT fixes: the whole number of samples nearest one
    /// period of the 27 Hz line (the fix measures the mean velocity over them).
    fn zv_fix_period(&self) -> u32 {
        (self.cfg.rate_hz / ZV_FIX_LINE_HZ).round().max(1.0) as u32
    }

    pub fn config(&self) -> &EngineConfig {
        &self.cfg
    }

    pub fn compensation(&self) -> Compensation {
        self.comp
    }

    /// The Kalman filter (the estimate under Kalman, the covariance under both).
    pub fn kalman(&self) -> &Kalman {
        self.kf.filter()
    }

    /// Starts (`true`) or stops the log of the filter's steps, for an offline
    /// smoother ([`crate::estimate::smoother::smooth_log`]): every call on the filter
    /// and the end of every sample, from the filter as it is now. Off by default and
    /// never on the sampling thread — with it on, `step` and `apply` allocate.
    pub fn record_filter(&mut self, on: bool) {
        self.kf.record(on);
    }

    /// The filter's log since recording started or the last take (empty when not
    /// recording); recording goes on from here.
    pub fn take_filter_log(&mut self) -> Vec<FilterOp> {
        self.kf.take_log()
    }

    /// The sampling thread's log ([`LoggedKalman::swap_log`]): logs from here on
    /// into `fresh` (made and touched off the thread, never grown: full, it takes no
    /// more steps), or stops (`None`); returns the log so far. Allocates and frees
    /// nothing.
    pub fn swap_filter_log(
        &mut self,
        fresh: Option<crate::estimate::log::FilterLogBuffer>,
    ) -> Option<Vec<FilterOp>> {
        self.kf.swap_log(fresh)
    }

    fn is_kalman(&self) -> bool {
        self.cfg.estimator == Estimator::Kalman
    }

    /// Position and velocity from the filter (Kalman only).
    fn take_filter_state(&mut self) {
        self.position_in = self.kf.position_in();
        self.velocity_in_s = self.kf.velocity_in_s();
    }

    /// A new sampling rate: the integrator restarts from the current state.
    pub fn set_rate(&mut self, rate_hz: f64) {
        self.cfg.rate_hz = rate_hz;
        self.integ = DoubleIntegrator::new(self.cfg.method, 1.0 / rate_hz);
        self.integ.reset_to(self.velocity_in_s, self.position_in);
        self.rest = RestWindow::new(self.cfg.rest_window());
        self.kf.set_dt(1.0 / rate_hz);
        self.rebase = true;
    }

    /// The sampling loop stopped and starts again (a rate change, an ADC
    /// calibration): the DAS may count its samples and time from 0 again, but its
    /// sample clock stood still meanwhile, so nothing was lost — the next sample
    /// follows the last by one period (sequence + 1, time + one period), as after
    /// [`Engine::set_rate`]. A restarted DAS that goes on counting gets zero offsets.
    pub fn sample_clock_restarted(&mut self) {
        self.rebase = true;
    }

    /// A new interval from here on; no longer degraded when `position_fixed` (a
    /// Reset, SetPosition or PositionFix — not a ZUPT, which says nothing of where
    /// the table is).
    fn new_interval(&mut self, velocity_in_s: f64, position_fixed: bool) {
        self.reset_pending = true;
        self.samples_since_reset = 0;
        self.velocity_at_reset_in_s = velocity_in_s;
        if position_fixed {
            self.degraded_since_s = f64::NAN;
        }
        if self.is_kalman() {
            // τ restarts: the ramp accrued so far becomes the constant part, so the
            // compensation in front of the filter stays continuous.
            self.comp.bias_g = self.last_bias_g;
        }
        let bias_g = self.last_bias_g;
        if let Some(z) = self.zupt.as_mut() {
            // A ZUPT under way now corrects nothing from before the reset.
            if !z.captured {
                z.captured = true;
                z.reference_bias_g = bias_g;
            }
            z.velocity_error_in_s = 0.0;
            z.elapsed_s = 0.0;
        }
    }

    pub fn apply(&mut self, c: EngineCommand) {
        match c {
            EngineCommand::Zupt { id, samples } => {
                let target = if samples == 0 {
                    self.cfg.zupt_samples
                } else {
                    samples
                }
                .max(1);
                self.zupt = Some(ZuptRun {
                    id,
                    target,
                    count: 0,
                    sum_g: 0.0,
                    captured: false,
                    velocity_error_in_s: 0.0,
                    elapsed_s: 0.0,
                    reference_bias_g: 0.0,
                    position_before_in: 0.0,
                });
            }
            EngineCommand::SetPosition { id, position_in } => {
                // The operator's word (and the start-up alignment's): the position
                // *is* this, a new frame, under either estimator — not a measurement
                // for the filter to learn from. As one (the Kalman's optimal gains),
                // the start-up alignment's 0.012 in of drift during its ZUPT was
                // half put down to the scale factor, −0.10 against a prior of
                // 500 ppm, and every later move read 10 % short. A reference station
                // is `PositionFix`.
                self.kf.assign(kalman::P, position_in);
                self.position_in = position_in;
                self.integ.reset_to(self.velocity_in_s, self.position_in);
                self.new_interval(self.velocity_in_s, true);
                self.events.push(Event::PositionSet { id });
            }
            EngineCommand::PositionFix {
                id,
                position_in,
                sigma_in,
                scale_gain,
            } => {
                let sigma = (sigma_in.is_finite() && sigma_in >= 0.0).then_some(sigma_in);
                if self.is_kalman() {
                    self.kf.update_position(position_in, sigma);
                    self.take_filter_state();
                } else {
                    let sigma = sigma.unwrap_or(self.cfg.kalman.position_fix_sigma_in);
                    let gain = if scale_gain.is_finite() {
                        scale_gain
                    } else {
                        0.0
                    };
                    self.kf
                        .update_position_formula(position_in, sigma, gain, self.position_in);
                    self.position_in = position_in;
                }
                self.integ.reset_to(self.velocity_in_s, self.position_in);
                self.new_interval(self.velocity_in_s, true);
                self.events.push(Event::PositionSet { id });
            }
            EngineCommand::Reset { id, position_in } => {
                if self.is_kalman() {
                    // At rest: a zero-velocity fix (it informs the bias, never the
                    // scale factor, as a ZUPT's), then the position as a new frame
                    // (it informs nothing).
                    self.kf.update_zero_velocity_consider_scale(false);
                } else {
                    self.kf.assign(kalman::V, 0.0);
                }
                self.kf.assign(kalman::P, position_in);
                self.position_in = position_in;
                self.velocity_in_s = if self.is_kalman() {
                    self.kf.velocity_in_s()
                } else {
                    0.0
                };
                self.integ.reset_to(0.0, position_in);
                self.new_interval(0.0, true);
                self.at_rest = true;
                self.rest_velocity_ref_in_s = 0.0;
                self.events.push(Event::Reset { id });
            }
            EngineCommand::SetMethod(m) => {
                self.cfg.method = m;
                self.integ = DoubleIntegrator::new(m, 1.0 / self.cfg.rate_hz);
                self.integ.reset_to(self.velocity_in_s, self.position_in);
            }
            EngineCommand::SetBiasTime(b) => self.cfg.bias_time = b,
            EngineCommand::ConvertersRecalibrated => {
                let s =
                    self.cfg.kalman.das_recalibration_ug * 1e-6 * G_IN_S2 * self.comp.scale_factor;
                self.kf.add_bias_variance(s * s);
            }
            EngineCommand::SampleClockPaused { elapsed_s } => self.kf.pause(elapsed_s),
            EngineCommand::TableMoving(moving) => self.table_moving = Some(moving),
            EngineCommand::SetCompensation(c) => {
                if self.is_kalman() {
                    // The filter keeps the total bias it believes in; the new
                    // compensation is only where it is measured from (evaluated at the
                    // start of the next interval, τ = 0).
                    let k = c.scale_factor * G_IN_S2;
                    self.kf.rebase_bias(
                        k * (c.bias_g - self.last_bias_g),
                        k * (c.bias_rate_g_per_s - self.comp.bias_rate_g_per_s),
                    );
                    self.kf
                        .rebase_scale_factor(self.comp.scale_factor, c.scale_factor);
                } else {
                    // The formulas' new scale factor: the residual is re-expressed
                    // against it (after a fix taken with the formulas' gain its
                    // estimate returns to 0; the covariance keeps what the fix left).
                    self.kf
                        .rebase_scale_factor(self.comp.scale_factor, c.scale_factor);
                }
                self.comp = c;
                self.last_bias_g = c.bias_g;
                // The window's values were compensated differently.
                self.rest.clear();
                if let Some(zv) = self.zv.as_mut() {
                    zv.clear();
                }
            }
        }
    }

    fn finish_zupt(&mut self, z: &ZuptRun, t: f64) -> Event {
        let b1_g = z.sum_g / z.count as f64;
        let residual_in_s2 = self.comp.scale_factor * (b1_g - z.reference_bias_g) * G_IN_S2;
        let (v, big_t) = match self.cfg.zupt_model {
            ZuptModel::Listing1989 => (z.velocity_error_in_s, t - self.last_zupt_end_s),
            _ => (z.velocity_error_in_s, z.elapsed_s),
        };
        let ZuptCorrection {
            position_correction_in,
            ..
        } = compensation::zupt_correction(self.cfg.zupt_model, v, big_t, residual_in_s2);
        self.position_in -= position_correction_in;
        self.velocity_in_s = 0.0;
        self.comp.bias_g = b1_g;
        self.last_bias_g = b1_g;
        self.integ.reset_to(0.0, self.position_in);
        self.zupt = None;
        self.new_interval(0.0, false);
        self.last_zupt_end_s = t;
        self.rest.clear();
        self.at_rest = true;
        self.rest_velocity_ref_in_s = 0.0;
        Event::ZuptDone {
            id: z.id,
            bias_g: b1_g,
            correction_in: position_correction_in,
            samples: z.count,
            velocity_error_in_s: v,
            elapsed_s: big_t,
        }
    }

    /// The end of a ZUPT under Kalman: the filter's residual bias and rate are folded
    /// into the compensation; the filter keeps its position and velocity.
    fn finish_zupt_kalman(&mut self, z: &ZuptRun, t: f64) -> Event {
        let k = self.comp.scale_factor * G_IN_S2;
        let (b, c) = self.kf.take_bias();
        self.last_bias_g += b / k;
        self.comp.bias_rate_g_per_s += c / k;
        self.take_filter_state();
        self.zupt = None;
        self.new_interval(self.velocity_in_s, false);
        self.last_zupt_end_s = t;
        self.rest.clear();
        self.at_rest = true;
        self.rest_velocity_ref_in_s = self.velocity_in_s;
        Event::ZuptDone {
            id: z.id,
            bias_g: self.comp.bias_g,
            correction_in: z.position_before_in - self.position_in,
            samples: z.count,
            velocity_error_in_s: z.velocity_error_in_s,
            elapsed_s: z.elapsed_s,
        }
    }

    #[inline]
    pub fn step(&mut self, s: &Sample, wall_time_unix_ns: i64) -> Estimate {
        let dt = 1.0 / self.cfg.rate_hz;
        if std::mem::take(&mut self.rebase) {
            if let (Some(last_t), Some(next)) = (self.last_t_s, self.next_index) {
                self.time_offset_s = last_t + dt - s.time_s;
                self.index_offset = next.wrapping_sub(s.index);
            }
        }
        let t = s.time_s + self.time_offset_s;
        let index = s.index.wrapping_add(self.index_offset);
        self.last_t_s = Some(t);
        let gap = match self.next_index {
            Some(n) if index > n => index - n,
            _ => 0,
        };
        self.next_index = Some(index + 1);
        let mut event = self.events.pop();
        let mut accel_in_s2 = 0.0;
        let mut zv_at_rest = false;
        let mut bridged_samples = 0;
        let degraded = |e: &Self| !e.degraded_since_s.is_nan();
        let state;
        if let Some(mut z) = self.zupt {
            // At rest by assertion: hold position, zero velocity, average the raw input.
            // (A gap here only shortens the average.)
            if !z.captured {
                z.captured = true;
                z.velocity_error_in_s = self.velocity_in_s - self.velocity_at_reset_in_s;
                z.elapsed_s = if self.reset_pending || self.samples_since_reset == 0 {
                    0.0
                } else {
                    self.last_integrated_t_s - self.t_reset_s
                };
                z.reference_bias_g = self.last_bias_g;
                z.position_before_in = self.position_in;
                if !self.is_kalman() {
                    // The formula's bias is this window's average alone.
                    let prior = self.cfg.kalman.initial_covariance()[(kalman::B, kalman::B)];
                    self.kf.forget(kalman::B, prior);
                }
            }
            z.count += 1;
            z.sum_g += s.accel_g;
            // The filter: this sample's acceleration under the bias in use at the end
            // of the interval (held through the window), then v = 0. Gaps inside the
            // window are propagated over.
            let a_m = self.comp.scale_factor * (s.accel_g - self.last_bias_g) * G_IN_S2;
            // The detector's verdict is its own, commanded ZUPT or not.
            if let Some(zv) = self.zv.as_mut() {
                zv_at_rest = zv.push(a_m);
            }
            for _ in 0..gap {
                self.kf.predict(a_m);
            }
            bridged_samples = gap;
            self.kf.predict(a_m);
            // Neither estimator learns the scale factor from a ZUPT: at rest its
            // sensitivity is the true velocity, zero, so all a ZUPT could teach it is
            // the motion a ZUPT taken too early still saw — the modern profile's
            // start-up alignment after homing put it at −0.93 that way (the Kalman's
            // scale factor is learnt from distances: fixes and references; the
            // auto-ZUPT's mean-velocity fixes keep the optimal gain, tiny at rest,
            // as measured for the README's figures).
            self.kf.update_zero_velocity_consider_scale(degraded(self));
            if self.is_kalman() {
                self.take_filter_state();
                accel_in_s2 = a_m;
            } else {
                self.velocity_in_s = 0.0;
            }
            if z.count >= z.target {
                let done = if self.is_kalman() {
                    self.finish_zupt_kalman(&z, t)
                } else {
                    self.finish_zupt(&z, t)
                };
                match event {
                    None => event = Some(done),
                    Some(_) => self.events.push(done),
                }
                // Still degraded if it was: the ZUPT did not learn the position.
                state = if degraded(self) {
                    MotionState::Degraded
                } else {
                    MotionState::AtRest
                };
            } else {
                self.zupt = Some(z);
                state = if degraded(self) {
                    MotionState::Degraded
                } else {
                    MotionState::ZuptInProgress
                };
            }
        } else {
            if self.reset_pending {
                // Held samples of a gap are integrated after the reset too.
                self.t_reset_s = t - (gap as f64 + 0.5) * dt;
                self.reset_pending = false;
                self.samples_since_reset = 0;
            }
            // This sample's compensated acceleration first: a gap while moving is
            // bridged towards it. (The listing's time base counts the gap's samples.)
            let tau_s = match self.cfg.bias_time {
                BiasTime::SinceReset => t - self.t_reset_s,
                BiasTime::Listing1989 => dt * ((self.samples_since_reset + gap) / 2) as f64,
            };
            let bias_g = self.comp.bias_g + self.comp.bias_rate_g_per_s * tau_s;
            accel_in_s2 = self.comp.scale_factor * (s.accel_g - bias_g) * G_IN_S2;
            if gap > 0 {
                let mean = self.rest.mean();
                // At rest, and the sample after the gap still looks it (the latch
                // lags the onset of a move by its window).
                let still = (accel_in_s2 - mean).abs()
                    <= self.cfg.rest_accel_mean_in_s2 + self.cfg.rest_accel_std_in_s2;
                let rest_bridge = self.at_rest
                    && still
                    && !degraded(self)
                    && gap <= u64::from(self.cfg.max_bridged_gap_samples);
                let moving_bridge = !rest_bridge
                    && !degraded(self)
                    && gap <= u64::from(self.cfg.max_bridged_moving_gap_samples)
                    && self.cfg.bridge_curvature_in_s4.is_finite();
                if rest_bridge || moving_bridge {
                    bridged_samples = gap;
                } else if !degraded(self) {
                    self.degraded_since_s = t;
                }
                // Integrate across the lost samples so the time base is kept (and
                // the covariance grows over them): at rest the window's mean, moving
                // the line from the last sample to this one, otherwise the last
                // acceleration held.
                let (a0, a1) = (self.last_accel_in_s2, accel_in_s2);
                let span = (gap + 1) as f64;
                for k in 1..=gap {
                    let a = if rest_bridge {
                        mean
                    } else if moving_bridge {
                        a0 + (a1 - a0) * k as f64 / span
                    } else {
                        a0
                    };
                    if !self.is_kalman() {
                        self.integ.step(a);
                    }
                    self.kf.predict(a);
                }
                if moving_bridge {
                    // The line's error bound and the noise its two ends carry, as an
                    // unknown acceleration over the gap (crate::estimate::bridge).
                    let eps = crate::estimate::bridge::interpolation_bound_in_s2(
                        self.cfg.bridge_curvature_in_s4,
                        gap,
                        dt,
                    );
                    let noise = self.cfg.rest_accel_std_in_s2 / REST_MARGIN_SIGMA;
                    self.kf.add_unknown_input(eps.hypot(noise), gap as f64 * dt);
                } else if !rest_bridge {
                    // What the table did meanwhile was not measured: the held
                    // acceleration is a guess, and σ says how poor.
                    self.kf
                        .add_unknown_input(self.cfg.gap_accel_sigma_in_s2, gap as f64 * dt);
                }
                self.samples_since_reset += gap;
            }
            self.last_accel_in_s2 = accel_in_s2;
            self.kf.predict(accel_in_s2);
            if self.is_kalman() {
                self.take_filter_state();
            } else {
                let k = self.integ.step(accel_in_s2);
                self.velocity_in_s = k.velocity;
                self.position_in = k.position;
            }
            self.samples_since_reset += 1;
            self.last_integrated_t_s = t;
            self.last_bias_g = bias_g;

            if let Some(zv) = self.zv.as_mut() {
                zv_at_rest = zv.push(accel_in_s2);
            }
            self.rest.push(accel_in_s2);
            self.signal_quiet = self.rest.std() <= self.cfg.rest_accel_std_in_s2
                && self.rest.mean().abs() <= self.bias_bound_in_s2();
            let quiet =
                self.rest.mean().abs() <= self.cfg.rest_accel_mean_in_s2 && self.signal_quiet;
            if self.at_rest {
                if quiet {
                    self.rest_velocity_ref_in_s = self.velocity_in_s;
                } else {
                    self.at_rest = false;
                }
            } else if quiet
                && (self.velocity_in_s - self.rest_velocity_ref_in_s).abs()
                    <= self.cfg.rest_coast_velocity_in_s
            {
                self.at_rest = true;
                self.rest_velocity_ref_in_s = self.velocity_in_s;
            }
            // Auto-ZUPT: only where the rest latch agrees — a constant-velocity coast
            // has no acceleration and reads at rest to the energy test, not to the
            // latch, which holds Moving until the velocity has come back. A degraded
            // estimate's velocity (and so its latch) is off by what the gap did not
            // see: there the controller's word that the table is still stands in
            // for the latch. The fixes then stop the velocity's walk (a freeze
            // mid-move left it at several in/s, the position running away for good);
            // the position stays DEGRADED, as only a position fix can end that.
            let still = if degraded(self) {
                self.table_moving == Some(false)
            } else {
                self.at_rest
            };
            if zv_at_rest && still && self.cfg.auto_zupt && self.is_kalman() && !s.saturated {
                self.zv_since_fix += 1;
                self.zv_velocity_sum_in_s += self.velocity_in_s;
                if self.zv_since_fix >= self.zv_fix_period() {
                    // Zero mean velocity over one period of the 27 Hz line, not zero
                    // velocity at this instant: the line (98 µG, SPEC §2) integrates
                    // to a velocity swinging ±2.2e-4 in/s that is no motion; a fix at
                    // an instant takes its phase there for a velocity error, and the
                    // fixes, a beat apart from the line, walked the position off at
                    // rest (0.011 in in 60 s, σ saying 0.001). The mean over the
                    // period cancels the line (to 1 % at 300 Hz: 11 samples for its
                    // 11.1) and keeps what a bias leaves.
                    let n = self.zv_since_fix;
                    let mean_in_s = self.zv_velocity_sum_in_s / f64::from(n);
                    self.zv_since_fix = 0;
                    self.zv_velocity_sum_in_s = 0.0;
                    let line = line_residual_in_s(n, dt);
                    self.kf
                        .update_mean_zero_velocity(n, mean_in_s, line, degraded(self));
                    self.take_filter_state();
                    self.rest_velocity_ref_in_s = self.velocity_in_s;
                }
            } else {
                self.zv_since_fix = 0;
                self.zv_velocity_sum_in_s = 0.0;
            }
            state = if s.saturated {
                MotionState::Fault
            } else if degraded(self) {
                MotionState::Degraded
            } else if self.at_rest {
                MotionState::AtRest
            } else {
                MotionState::Moving
            };
        }
        self.kf.end_sample(index, state == MotionState::AtRest);
        Estimate {
            sequence: index,
            sample_time_s: t,
            wall_time_unix_ns,
            position_in: self.position_in,
            velocity_in_s: self.velocity_in_s,
            accel_in_s2,
            compensation: self.comp,
            time_since_zupt_s: t - self.last_zupt_end_s,
            state,
            encoder_in: f64::NAN,
            saturated: s.saturated,
            event,
            gap_samples: gap,
            bridged_samples,
            degraded_since_s: self.degraded_since_s,
            position_sigma_in: self.kf.position_sigma_in(),
            signal_quiet: self.signal_quiet,
            position_scale_cov_in: self.kf.position_scale_cov_in(),
            zv_at_rest,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(index: u64, rate: f64, accel_g: f64) -> Sample {
        Sample {
            index,
            time_s: (index + 1) as f64 / rate,
            volts: accel_g * 5.0,
            accel_g,
            saturated: false,
        }
    }

    fn engine(rate: f64) -> Engine {
        Engine::new(EngineConfig {
            rate_hz: rate,
            ..EngineConfig::default()
        })
    }

    /// Steps samples `from..to` of a constant input; returns the last estimate.
    fn run(e: &mut Engine, rate: f64, from: u64, to: u64, accel_g: f64) -> Estimate {
        let mut last = Estimate::default();
        for k in from..to {
            last = e.step(&sample(k, rate, accel_g), 0);
        }
        last
    }

    /// Runs a ZUPT to completion from sample `k`; returns (estimate, next k).
    fn zupt(e: &mut Engine, rate: f64, mut k: u64, accel_g: f64, id: u64) -> (Estimate, u64) {
        e.apply(EngineCommand::Zupt { id, samples: 0 });
        loop {
            let s = e.step(&sample(k, rate, accel_g), 0);
            k += 1;
            if matches!(s.event, Some(Event::ZuptDone { .. })) {
                return (s, k);
            }
            assert_eq!(s.velocity_in_s, 0.0, "velocity reads zero during the ZUPT");
            assert!(k < 1_000_000);
        }
    }

    #[test]
    fn constant_bias_integrates_to_half_b_t_squared_and_compensation_removes_it() {
        // 1 mG of uncompensated bias integrates like any constant acceleration a: with the
        // trapezoid from zero history p_k = (a/2)·T²·(k² + k + ½) (derived in the dsp
        // tests for a = 2), here after k = 199 samples.
        let rate = 100.0;
        let mut e = engine(rate);
        let last = run(&mut e, rate, 0, 200, 0.001);
        let a = 0.001 * G_IN_S2;
        let t = 1.0 / rate;
        let want = a / 2.0 * t * t * (199.0f64 * 199.0 + 199.0 + 0.5);
        assert!(
            (last.position_in - want).abs() < 1e-12,
            "{} vs {want}",
            last.position_in
        );
        let mut e = Engine::new(EngineConfig {
            rate_hz: rate,
            compensation: Compensation {
                bias_g: 0.001,
                ..Compensation::default()
            },
            ..EngineConfig::default()
        });
        let last = run(&mut e, rate, 0, 200, 0.001);
        assert_eq!(last.position_in, 0.0);
        assert_eq!(last.state, MotionState::AtRest);
    }

    #[test]
    fn zupt_after_a_constant_bias_returns_the_position_to_the_truth() {
        // A fresh engine at rest with 2 mG of bias it does not know, for 10 s at 100 Hz
        // (samples k = 0..999), then a ZUPT of 50 samples. The truth stays at 0.
        //
        // From a zero history the trapezoid gives v_k = a·(k + ½)·dt and
        // p_k = (a/2)·dt²·(k² + k + ½) = (a/2)·((k + ½)·dt)² + a·dt²/8. The interval starts
        // half a sample before sample 0, so at k = 999: T = 999.5·dt = 9.995 s, V = a·T,
        // and the exact drift of a constant bias ½·a·T² is removed, leaving the
        // trapezoid's own a·dt²/8 = 0.7728·1e-4/8 = 9.66 µin (the bound on what may stay).
        let rate = 100.0;
        let dt = 1.0 / rate;
        let a = 0.002 * G_IN_S2;
        let mut e = Engine::new(EngineConfig {
            rate_hz: rate,
            zupt_samples: 50,
            ..EngineConfig::default()
        });
        let before = run(&mut e, rate, 0, 1000, 0.002);
        assert!(before.position_in > 38.0, "38.6 in of drift first");
        let (done, mut k) = zupt(&mut e, rate, 1000, 0.002, 7);
        let Some(Event::ZuptDone {
            id,
            bias_g,
            samples,
            velocity_error_in_s,
            elapsed_s,
            ..
        }) = done.event
        else {
            unreachable!()
        };
        assert_eq!((id, samples), (7, 50));
        assert!((bias_g - 0.002).abs() < 1e-15);
        assert!((elapsed_s - 9.995).abs() < 1e-9, "{elapsed_s}");
        assert!((velocity_error_in_s - a * 9.995).abs() < 1e-9);
        let residual_in = a * dt * dt / 8.0;
        assert!(
            (done.position_in - residual_in).abs() < 1e-9,
            "{} vs {residual_in}",
            done.position_in
        );
        assert_eq!(done.state, MotionState::AtRest);
        // Afterwards the bias is compensated: position stays put.
        for _ in 0..500 {
            let s = e.step(&sample(k, rate, 0.002), 0);
            k += 1;
            assert!((s.position_in - residual_in).abs() < 1e-9);
            assert_eq!(s.state, MotionState::AtRest);
        }
    }

    #[test]
    fn listing_1989_zupt_model_applies_the_free_run_ramp_correction() {
        // The listing's free-run ZUPT, as this engine had it: correction =
        // SF·(b₁ − b₀)·G·T²/6 with T from the start (t = 0) to the end of the ZUPT.
        let rate = 100.0;
        let mut e = Engine::new(EngineConfig {
            rate_hz: rate,
            zupt_samples: 50,
            zupt_model: ZuptModel::Listing1989,
            ..EngineConfig::default()
        });
        // 10 s at rest with 2 mG of bias unknown to the engine, then a ZUPT.
        let before = run(&mut e, rate, 0, 1000, 0.002).position_in;
        let (last, mut k) = zupt(&mut e, rate, 1000, 0.002, 7);
        let Some(Event::ZuptDone {
            id,
            bias_g,
            correction_in: corr,
            samples: n,
            elapsed_s,
            ..
        }) = last.event
        else {
            unreachable!()
        };
        assert_eq!((id, n), (7, 50));
        assert!((bias_g - 0.002).abs() < 1e-15, "{bias_g}");
        // T = time of the 50th ZUPT sample since the start (t = 10.5 s); correction =
        // (0.002 − 0)·386.4·T²/6.
        let big_t = 1050.0 / rate;
        assert!((elapsed_s - big_t).abs() < 1e-12);
        assert!((corr - 0.002 * G_IN_S2 * big_t * big_t / 6.0).abs() < 1e-9);
        assert!((last.position_in - (before - corr)).abs() < 1e-9);
        // The bias constant since the start leaves b·T²/3 of the drift (compensation
        // module): here 38.6 in − 14.2 in = 24.4 in where the truth is 0.
        assert!(last.position_in > 20.0);
        // Afterwards the bias is compensated: position stays put.
        let mut s = last;
        for _ in 0..100 {
            s = e.step(&sample(k, rate, 0.002), 0);
            k += 1;
        }
        assert!((s.position_in - (before - corr)).abs() < 1e-9);
        assert_eq!(s.time_since_zupt_s, 100.0 / rate);
    }

    #[test]
    fn reset_restarts_the_integrators_from_zero_and_starts_the_interval() {
        let rate = 100.0;
        let dt = 1.0 / rate;
        let mut e = engine(rate);
        // Moving: 10 mG for 0.5 s.
        run(&mut e, rate, 0, 50, 0.01);
        e.apply(EngineCommand::Reset {
            id: 9,
            position_in: 4.0,
        });
        // Histories from zero: v_0 = (a + 0)·dt/2, p_0 = 4 + (v_0 + 0)·dt/2 = 4 + a·dt²/4
        // (a continued history would give v_0 = a·dt).
        let a = 0.01 * G_IN_S2;
        let s = e.step(&sample(50, rate, 0.01), 0);
        assert_eq!(s.event, Some(Event::Reset { id: 9 }));
        assert!((s.velocity_in_s - a * dt / 2.0).abs() < 1e-15);
        assert!((s.position_in - (4.0 + a * dt * dt / 4.0)).abs() < 1e-15);

        // The interval starts at the reset: 2 mG unknown, 5 s, Reset to 1 in, 5 s, ZUPT.
        // As in the constant-bias test, from the reset T = 499.5·dt and V = a·T, and the
        // position comes back to 1 in + a·dt²/8.
        let a = 0.002 * G_IN_S2;
        let mut e = Engine::new(EngineConfig {
            rate_hz: rate,
            zupt_samples: 50,
            ..EngineConfig::default()
        });
        run(&mut e, rate, 0, 500, 0.002);
        e.apply(EngineCommand::Reset {
            id: 1,
            position_in: 1.0,
        });
        run(&mut e, rate, 500, 1000, 0.002);
        let (done, _) = zupt(&mut e, rate, 1000, 0.002, 2);
        let Some(Event::ZuptDone {
            velocity_error_in_s,
            elapsed_s,
            ..
        }) = done.event
        else {
            unreachable!()
        };
        assert!((elapsed_s - 4.995).abs() < 1e-9, "{elapsed_s}");
        assert!((velocity_error_in_s - a * 4.995).abs() < 1e-9);
        assert!((done.position_in - (1.0 + a * dt * dt / 8.0)).abs() < 1e-9);
    }

    #[test]
    fn bias_rate_time_bases() {
        // B1 = 1 mG/s, no input: the compensated acceleration is −B1·τ·G.
        // SinceReset: τ_k = (k + ½)·dt (the interval starts half a sample before k = 0).
        // Listing1989: τ_k = ⌊k/2⌋·dt (the listing's bias_time*dt*i, i = k/2).
        let rate = 100.0;
        let dt = 1.0 / rate;
        let b1 = 1e-3;
        let comp = Compensation {
            bias_rate_g_per_s: b1,
            ..Compensation::default()
        };
        let since = [0.5, 1.5, 2.5, 3.5, 4.5, 5.5];
        let listing = [0.0, 0.0, 1.0, 1.0, 2.0, 2.0];
        for (bias_time, taus) in [
            (BiasTime::SinceReset, since),
            (BiasTime::Listing1989, listing),
        ] {
            let mut e = Engine::new(EngineConfig {
                rate_hz: rate,
                compensation: comp,
                bias_time,
                ..EngineConfig::default()
            });
            for (k, tau) in taus.iter().enumerate() {
                let s = e.step(&sample(k as u64, rate, 0.0), 0);
                let want = -b1 * tau * dt * G_IN_S2;
                assert!((s.accel_in_s2 - want).abs() < 1e-15, "{bias_time:?} k={k}");
            }
            // A reset starts τ again.
            e.apply(EngineCommand::Reset {
                id: 1,
                position_in: 0.0,
            });
            for (k, tau) in taus.iter().take(3).enumerate() {
                let s = e.step(&sample(6 + k as u64, rate, 0.0), 0);
                let want = -b1 * tau * dt * G_IN_S2;
                assert!(
                    (s.accel_in_s2 - want).abs() < 1e-15,
                    "{bias_time:?} after reset k={k}"
                );
            }
        }
    }

    /// Runs `n` samples of `accel_g`, losing those in `lost`; returns the estimates.
    /// (index, estimate).
    fn gappy(
        e: &mut Engine,
        rate: f64,
        n: u64,
        accel_g: f64,
        lost: std::ops::Range<u64>,
    ) -> Vec<Estimate> {
        (0..n)
            .filter(|k| !lost.contains(k))
            .map(|k| e.step(&sample(k, rate, accel_g), 0))
            .collect()
    }

    #[test]
    fn a_short_gap_at_rest_is_bridged() {
        // 0.1 mG of residual (0.039 in/s², under the 0.145 in/s² rest threshold): at rest.
        // Lose 3 samples: the gap is bridged with the window mean, which for a constant
        // input is the input, so the estimate ends where the full run ends.
        let rate = 100.0;
        let full = gappy(&mut engine(rate), rate, 60, 1e-4, 0..0);
        let g = gappy(&mut engine(rate), rate, 60, 1e-4, 40..43);
        let last = g.last().unwrap();
        assert!((last.position_in - full.last().unwrap().position_in).abs() < 1e-12);
        assert!(
            g.iter()
                .all(|s| s.state == MotionState::AtRest && s.degraded_since_s.is_nan())
        );
        let after = g.iter().find(|s| s.sequence == 43).unwrap();
        assert_eq!(after.gap_samples, 3);
        assert_eq!(g.iter().filter(|s| s.gap_samples != 0).count(), 1);
    }

    #[test]
    fn a_long_gap_at_rest_or_any_gap_moving_degrades_until_a_reset() {
        let rate = 100.0;
        // At rest, 4 lost (> 3): degraded from sample 44 (t = 0.45 s) on.
        let mut e = engine(rate);
        let g = gappy(&mut e, rate, 80, 1e-4, 40..44);
        for s in &g {
            if s.sequence < 44 {
                assert_eq!(s.state, MotionState::AtRest);
            } else {
                assert_eq!(s.state, MotionState::Degraded, "k = {}", s.sequence);
                assert_eq!(s.degraded_since_s, 45.0 / rate);
            }
        }
        // A Reset ends it.
        e.apply(EngineCommand::Reset {
            id: 3,
            position_in: 0.0,
        });
        let s = e.step(&sample(80, rate, 1e-4), 0);
        assert_eq!(s.state, MotionState::AtRest);
        assert!(s.degraded_since_s.is_nan());

        // Moving (10 mG = 3.9 in/s²), 4 lost (> the 3 bridged while moving): degraded
        // from the sample after the gap; the acceleration is held across it, so a
        // constant input still ends where the full run ends.
        let full = gappy(&mut engine(rate), rate, 20, 0.01, 0..0);
        let mut e = engine(rate);
        let g = gappy(&mut e, rate, 20, 0.01, 5..9);
        assert!((g.last().unwrap().position_in - full.last().unwrap().position_in).abs() < 1e-12);
        assert!(
            g.iter()
                .filter(|s| s.sequence >= 9)
                .all(|s| s.state == MotionState::Degraded && s.bridged_samples == 0)
        );
        assert!(
            g.iter()
                .filter(|s| s.sequence < 5)
                .all(|s| s.state == MotionState::Moving)
        );
        // SetPosition ends it.
        e.apply(EngineCommand::SetPosition {
            id: 4,
            position_in: 1.0,
        });
        assert_eq!(
            e.step(&sample(20, rate, 0.01), 0).state,
            MotionState::Moving
        );
    }

    /// Issue 19 item 5: a ZUPT fixes velocity and bias, not the position a gap lost —
    /// it used to clear DEGRADED and report AT_REST at a position 7 in off. Only a
    /// position fix ends it (Reset and SetPosition above; PositionFix here).
    #[test]
    fn a_zupt_does_not_end_a_degraded_estimate_a_position_fix_does() {
        let rate = 100.0;
        for estimator in [Estimator::Formula, Estimator::Kalman] {
            let mut e = Engine::new(EngineConfig {
                rate_hz: rate,
                estimator,
                ..EngineConfig::default()
            });
            gappy(&mut e, rate, 20, 0.01, 5..9);
            e.apply(EngineCommand::Zupt { id: 5, samples: 0 });
            let mut k = 20;
            let done = loop {
                let s = e.step(&sample(k, rate, 0.0), 0);
                k += 1;
                if matches!(s.event, Some(Event::ZuptDone { .. })) {
                    break s;
                }
                assert_eq!(s.state, MotionState::Degraded, "during the ZUPT");
                assert!(k < 1_000);
            };
            assert_eq!(done.state, MotionState::Degraded, "{estimator:?}");
            assert!(!done.degraded_since_s.is_nan());
            let after = e.step(&sample(k, rate, 0.0), 0);
            assert_eq!(after.state, MotionState::Degraded, "{estimator:?}");
            assert!(after.velocity_in_s.abs() < 1e-6, "the ZUPT zeroed v");
            e.apply(EngineCommand::PositionFix {
                id: 6,
                position_in: 0.5,
                sigma_in: 1e-4,
                scale_gain: 0.0,
            });
            let fixed = e.step(&sample(k + 1, rate, 0.0), 0);
            assert_eq!(fixed.state, MotionState::AtRest, "{estimator:?}");
            assert!(fixed.degraded_since_s.is_nan());
        }
    }

    /// Issue 18 item 2: a short gap while moving is bridged by the line between its
    /// neighbours. On a ramp of acceleration (which the line follows exactly and a
    /// held value does not) the estimate ends where the full run ends; the state stays
    /// Moving; the sample after says 2 bridged; and σ grows by exactly the bound's
    /// unknown input carried forward: σ_a = √(ε(2)² + σ_n²) held over the gap's
    /// T = 2·dt moves p by a·T²/2 + a·T·τ at τ after it, so the variance gains
    /// σ_a²·(T²/2 + T·τ)² over the full run's (the same predictions otherwise).
    #[test]
    fn a_short_gap_while_moving_is_bridged_and_widens_sigma_by_its_bound() {
        let rate = 100.0;
        let dt = 1.0 / rate;
        let ramp = |k: u64| 0.01 + 0.002 * k as f64;
        let run = |lost: std::ops::Range<u64>| {
            let mut e = engine(rate);
            (0..20)
                .filter(|k| !lost.contains(k))
                .map(|k| e.step(&sample(k, rate, ramp(k)), 0))
                .collect::<Vec<_>>()
        };
        let full = run(0..0);
        let g = run(7..9);
        let (lf, lg) = (full.last().unwrap(), g.last().unwrap());
        assert!(
            (lg.position_in - lf.position_in).abs() < 1e-9 * lf.position_in.abs(),
            "{} against {}",
            lg.position_in,
            lf.position_in
        );
        assert!(g.iter().all(|s| s.state == MotionState::Moving));
        let after = g.iter().find(|s| s.sequence == 9).unwrap();
        assert_eq!((after.gap_samples, after.bridged_samples), (2, 2));
        assert_eq!(g.iter().map(|s| s.bridged_samples).sum::<u64>(), 2);
        let cfg = EngineConfig::default();
        // ε(2) = S·(3·dt)²/8, S from the filter and the table (estimate::bridge).
        let eps = cfg.bridge_curvature_in_s4 * (3.0 * dt).powi(2) / 8.0;
        let noise = ACCEL_NOISE_40HZ_IN_S2;
        let sa2 = eps * eps + noise * noise;
        let (big_t, tau) = (2.0 * dt, (19 - 8) as f64 * dt);
        let want = sa2 * (big_t * big_t / 2.0 + big_t * tau).powi(2);
        let got = lg.position_sigma_in.powi(2) - lf.position_sigma_in.powi(2);
        assert!(
            (got - want).abs() < 1e-6 * want,
            "variance gained {got}, want {want}"
        );
        // Held instead of interpolated, the ramp would be off by 0.002 G per sample.
        let held: f64 = (1..=2).map(|k| 0.002 * k as f64 * G_IN_S2 * dt).sum();
        assert!(held * 11.0 * dt > 100.0 * (lg.position_in - lf.position_in).abs());
    }

    #[test]
    fn a_drifting_velocity_without_acceleration_stays_at_rest() {
        // 0.1 mG of residual for 60 s at 300 Hz: the velocity drifts to
        // 0.0386·60 = 2.3 in/s (the old detector, |v| < 0.05 in/s, turned MOVING after
        // 0.05/0.0386 = 1.3 s), but the window's mean is 0.039 < 0.145 in/s² and its std 0.
        let rate = 300.0;
        let mut e = engine(rate);
        let mut last = Estimate::default();
        for k in 0..18_000 {
            last = e.step(&sample(k, rate, 1e-4), 0);
            assert_eq!(last.state, MotionState::AtRest, "k = {k}");
        }
        assert!(last.velocity_in_s > 2.3);
    }

    #[test]
    fn a_step_reads_moving_at_once_and_a_coast_stays_moving() {
        let rate = 300.0;
        let n = EngineConfig::default().rest_window();
        assert_eq!(n, 30, "0.1 s at 300 Hz");
        // A 30 in/s² step after 1 s at rest: on its first sample the window holds 29
        // zeros and 30, mean 1 in/s² > 0.145: Moving at once.
        let step_g = 30.0 / G_IN_S2;
        let mut e = engine(rate);
        run(&mut e, rate, 0, 300, 0.0);
        let s = e.step(&sample(300, rate, step_g), 0);
        assert_eq!(s.state, MotionState::Moving);

        // The standard move's shape: 96.5 in/s² for 31 samples (≈0.10 s), a 76-sample
        // coast (≈0.25 s at ≈10 in/s: the acceleration is quiet), −96.5 in/s² for 31.
        // Moving from the first sample of the move until the window holds no more of it,
        // i.e. for the 138 samples plus n − 1, at rest again on the n-th quiet sample
        // (the trapezoid brings the velocity back to dt·Σa = 0).
        let a_g = 96.5 / G_IN_S2;
        let profile = |k: u64| match k {
            0..300 => 0.0,
            300..331 => a_g,
            331..407 => 0.0,
            407..438 => -a_g,
            _ => 0.0,
        };
        let mut e = engine(rate);
        for k in 0..700u64 {
            let s = e.step(&sample(k, rate, profile(k)), 0);
            let moving = (300..438 + n as u64 - 1).contains(&k);
            let want = if moving {
                MotionState::Moving
            } else {
                MotionState::AtRest
            };
            assert_eq!(s.state, want, "k = {k}, v = {}", s.velocity_in_s);
        }
    }

    #[test]
    fn noise_at_rest_reads_at_rest() {
        // White noise of σ = 75 µG (0.029 in/s²) per sample, 100 000 samples at 300 Hz.
        // The window (30 samples) leaves rest only if |mean| > 5σ, a 5·√30 = 27σ event of
        // the mean, or std > 5σ, i.e. χ²₂₉ > 725; neither has a probability above 1e-30,
        // so AtRest on ≥ 99.9 % holds with room (any miss would be a detector defect).
        let rate = 300.0;
        let mut g = crate::sensor::Gaussian::new(20240611);
        let mut e = engine(rate);
        let n = 100_000;
        let at_rest = (0..n)
            .filter(|&k| e.step(&sample(k, rate, 75e-6 * g.next()), 0).state == MotionState::AtRest)
            .count();
        assert!(at_rest as f64 >= 0.999 * n as f64, "{at_rest} of {n}");
        // The detector is not blind to noise: at 10σ (750 µG) the std threshold is half
        // the σ, and a window's std stays under it only if χ²₂₉ < 30/4 = 7.5
        // (P ≈ 3e-5), so the state is Moving on ≥ 99.9 % of samples.
        let mut e = engine(rate);
        let moving = (0..n)
            .filter(|&k| {
                e.step(&sample(k, rate, 750e-6 * g.next()), 0).state == MotionState::Moving
            })
            .count();
        assert!(moving as f64 >= 0.999 * n as f64, "{moving} of {n}");
    }

    #[test]
    fn set_position_and_method_keep_the_state() {
        let mut e = Engine::new(EngineConfig::default());
        e.apply(EngineCommand::SetPosition {
            id: 3,
            position_in: 2.5,
        });
        let s = e.step(&sample(0, 300.0, 0.0), 0);
        assert_eq!(s.position_in, 2.5);
        assert_eq!(s.event, Some(Event::PositionSet { id: 3 }));
        e.apply(EngineCommand::SetMethod(Method::Simpson13));
        let s = e.step(&sample(1, 300.0, 0.0), 0);
        assert_eq!(s.position_in, 2.5);
    }

    fn kalman_engine(rate: f64) -> Engine {
        Engine::new(EngineConfig {
            rate_hz: rate,
            zupt_samples: 50,
            estimator: Estimator::Kalman,
            ..EngineConfig::default()
        })
    }

    #[test]
    fn every_sample_carries_sigma_and_a_gap_grows_it_as_received_samples_would() {
        // The covariance does not depend on the values, and lost samples are
        // propagated over: after a bridged 3-sample gap σ equals a gapless run's at
        // the same index, and exceeds the σ just before the gap (the bias prior alone
        // grows σ_p as b·t²/2).
        let rate = 100.0;
        let full = gappy(&mut engine(rate), rate, 80, 1e-4, 0..0);
        let g = gappy(&mut engine(rate), rate, 80, 1e-4, 40..43);
        assert!(full.iter().all(|s| s.position_sigma_in > 0.0));
        let after = g.iter().find(|s| s.sequence == 43).unwrap();
        assert_eq!(after.state, MotionState::AtRest, "the gap was bridged");
        let before = g.iter().find(|s| s.sequence == 39).unwrap();
        let same = full.iter().find(|s| s.sequence == 43).unwrap();
        assert_eq!(after.position_sigma_in, same.position_sigma_in);
        assert!(after.position_sigma_in > before.position_sigma_in);
        // A gap that degrades (4 samples, past the 3 bridged) adds an unseen
        // acceleration of σ_a = 1 G over T = 4·dt: one step later (Φ's position row
        // [1, dt] on the added block) the position variance has grown by
        // σ_a²·T²·(T/2 + dt)², here (386.09·0.04·0.03)² = 0.4633² in².
        let d = gappy(&mut engine(rate), rate, 80, 1e-4, 40..44);
        let after = d.iter().find(|s| s.sequence == 44).unwrap();
        assert_eq!(after.state, MotionState::Degraded);
        let same = full.iter().find(|s| s.sequence == 44).unwrap();
        let (dt, big_t) = (1.0 / rate, 4.0 / rate);
        let added = G_IN_S2 * big_t * (big_t / 2.0 + dt);
        let want = (same.position_sigma_in.powi(2) + added * added).sqrt();
        assert!(
            (after.position_sigma_in / want - 1.0).abs() < 1e-9,
            "σ {} after a degrading gap, want {want}",
            after.position_sigma_in
        );
        // σ_p at t = 0.45 s from the 2062 µG bias prior: 2062e-6·386.4·0.45²/2 = 0.0807 in
        // (the white floor adds √(q_a·t³/3) ≈ 2.5e-4 in in quadrature, the scale factor
        // nothing at rest).
        let t = 45.0 / rate;
        let want = 2061.55e-6 * G_IN_S2 * t * t / 2.0;
        assert!(
            (same.position_sigma_in / want - 1.0).abs() < 1e-3,
            "{}",
            same.position_sigma_in
        );
    }

    #[test]
    fn formula_sigma_shrinks_at_a_zupt_and_a_reset_zeroes_it() {
        let rate = 100.0;
        let mut e = Engine::new(EngineConfig {
            rate_hz: rate,
            zupt_samples: 50,
            ..EngineConfig::default()
        });
        let before = run(&mut e, rate, 0, 300, 0.002);
        let (done, k) = zupt(&mut e, rate, 300, 0.002, 1);
        // Bit for bit the formula: the bias is the window's mean.
        assert!(
            matches!(done.event, Some(Event::ZuptDone { bias_g, .. }) if (bias_g - 0.002).abs() < 1e-15)
        );
        // The ZV fixes tell the filter where the drift came from: σ_p drops from the
        // prior's 0.23 in to the white floor's few mil.
        assert!(before.position_sigma_in > 0.2);
        assert!(done.position_sigma_in < 0.01, "{}", done.position_sigma_in);
        e.apply(EngineCommand::Reset {
            id: 2,
            position_in: 1.0,
        });
        let s = e.step(&sample(k, rate, 0.002), 0);
        // One sample after a reset: σ_p² = q_a·dt³/3 plus the (now small) bias and
        // velocity terms; far under a mil.
        assert!(s.position_sigma_in < 1e-4, "{}", s.position_sigma_in);
    }

    #[test]
    fn kalman_without_bias_integrates_as_the_formula_trapezoid() {
        // Both estimators integrate the compensated acceleration with the trapezoid
        // (the filter holds its first sample, which is 0 here like the formula's zero
        // history): no bias, no commands, the same positions.
        let rate = 100.0;
        let mut f = engine(rate);
        let mut k = kalman_engine(rate);
        for i in 0..200u64 {
            let a = if (10..60).contains(&i) { 0.01 } else { 0.0 };
            let x = f.step(&sample(i, rate, a), 0);
            let y = k.step(&sample(i, rate, a), 0);
            assert!((x.position_in - y.position_in).abs() < 1e-12, "k = {i}");
            assert!((x.velocity_in_s - y.velocity_in_s).abs() < 1e-12);
            assert_eq!(
                x.position_sigma_in, y.position_sigma_in,
                "no fixes: one covariance"
            );
        }
    }

    #[test]
    fn kalman_zupt_learns_the_bias_and_returns_the_position() {
        // 2 mG unknown, 3 s at rest, a 50-sample ZUPT. The first ZV fix sees
        // V = a·T and moves p by cov(p, v)/var(v)·V ≈ V·T/2 (the bias prior dominates:
        // the formula's constant-bias correction); the window pins b̂ = b to the prior's
        // shrink (σ_post/σ_prior)² ≈ (4 µG/2062 µG)² ≈ 4e-6 of b.
        let rate = 100.0;
        let mut e = kalman_engine(rate);
        let before = run(&mut e, rate, 0, 300, 0.002);
        assert!(before.position_in > 3.0);
        e.apply(EngineCommand::Zupt { id: 1, samples: 0 });
        let mut k = 300;
        let done = loop {
            let s = e.step(&sample(k, rate, 0.002), 0);
            k += 1;
            if s.event.is_some() {
                break s;
            }
            assert_eq!(s.state, MotionState::ZuptInProgress);
        };
        let Some(Event::ZuptDone { bias_g, .. }) = done.event else {
            unreachable!()
        };
        // The window measures b + g; the split follows the priors, so the Gauss–Markov
        // state keeps σ_g²/(σ_b² + σ_g²) = 20²/(2061.55² + 20²) = 9.41e-5 of it (0.19
        // µG) and the compensation takes the constant rest.
        let g_g = e.kalman().state()[kalman::GM] / G_IN_S2;
        assert!((bias_g + g_g - 0.002).abs() < 2e-8, "{bias_g} + {g_g}");
        // (Within 5 %: g decays over the 3 s the velocity integrates, e^{−3/60} = 0.95.)
        assert!((g_g / 0.002 / 9.41e-5 - 1.0).abs() < 0.05, "{g_g}");
        assert!(done.position_in.abs() < 1e-3, "{}", done.position_in);
        assert!(done.velocity_in_s.abs() < 1e-5);
        assert_eq!(done.compensation.bias_g, bias_g);
        // Afterwards at rest the position stays put, but for the Gauss–Markov share
        // the model lets decay (ĝ·G·t³/(6τ) = 1.83e-7·386.4·27/360 = 5.3e-6 in over
        // 3 s, the input's bias being in truth constant) and the velocity left at the
        // ZUPT's end (< 1e-5 in/s, asserted above: < 3e-5 in over 3 s).
        let after = run(&mut e, rate, k, k + 300, 0.002);
        assert!(
            (after.position_in - done.position_in).abs() < 3.6e-5,
            "{} vs {}",
            after.position_in,
            done.position_in
        );
    }

    #[test]
    fn kalman_position_fix_pins_the_position() {
        let rate = 100.0;
        let mut e = kalman_engine(rate);
        run(&mut e, rate, 0, 100, 0.0);
        e.apply(EngineCommand::PositionFix {
            id: 5,
            position_in: 0.02,
            sigma_in: 1e-4,
            scale_gain: 0.0,
        });
        // R ≪ σ_p² (0.039 in from the bias prior after 1 s): p = z·σ_p²/(σ_p² + R) ≈ z,
        // σ² = R·σ_p²/(σ_p² + R) ≈ R.
        let kf = e.kalman();
        assert!(
            (kf.position_in() - 0.02).abs() < 1e-7,
            "{}",
            kf.position_in()
        );
        assert!((kf.position_sigma_in() / 1e-4 - 1.0).abs() < 1e-4);
        let s = e.step(&sample(100, rate, 0.0), 0);
        assert_eq!(s.event, Some(Event::PositionSet { id: 5 }));
    }

    #[test]
    fn commands_between_two_samples_are_all_answered() {
        let mut e = engine(300.0);
        e.apply(EngineCommand::SetPosition {
            id: 1,
            position_in: 1.0,
        });
        e.apply(EngineCommand::Reset {
            id: 2,
            position_in: 2.0,
        });
        let a = e.step(&sample(0, 300.0, 0.0), 0);
        let b = e.step(&sample(1, 300.0, 0.0), 0);
        assert_eq!(a.event.map(|e| e.id()), Some(1));
        assert_eq!(b.event.map(|e| e.id()), Some(2));
        assert_eq!(b.position_in, 2.0);
    }

    #[test]
    fn a_pause_of_the_sample_clock_widens_the_next_window_by_the_bias_drift_over_it() {
        // Only the Gauss–Markov bias uncertain (σ 20 µG, τ 60 s), zero velocity read
        // to 1e-6 in/s: a 1 s ZUPT learns g to ≈2e-7 in/s², far below σ. A pause of
        // Δ = 1.2 s then gives g back σ²(1 − e^{−2Δ/τ}) of variance (Kalman::pause),
        // and nothing to position or velocity. With no measurement in a window after
        // the Reset, the window's position variance is linear in the covariance it
        // starts from, so the pause adds exactly that variance times the square of
        // ∂p(T)/∂g₀ = −(τT − τ²(1 − e^{−T/τ})) (g₀e^{−t/τ} integrated twice;
        // 4.425 in per in/s² at T = 3 s) — up to the cross terms the ZUPT leaves
        // (relative 1e-3 here). Without the command the two windows are identical.
        let rate = 300.0;
        let prm = KalmanParams {
            accel_noise_ug_rt_hz: 0.0,
            initial_bias_ug: 0.0,
            initial_bias_rate_ug_per_s: 0.0,
            scale_factor_sigma_ppm: 0.0,
            zero_velocity_sigma_in_s: 1e-6,
            ..KalmanParams::default()
        };
        let window = |pause_s: Option<f64>| {
            let mut e = Engine::new(EngineConfig {
                rate_hz: rate,
                zupt_samples: 300,
                estimator: Estimator::Kalman,
                kalman: prm,
                ..EngineConfig::default()
            });
            let (_, k) = zupt(&mut e, rate, 0, 0.0, 1);
            let before = e.kalman().position_sigma_in();
            if let Some(d) = pause_s {
                e.apply(EngineCommand::SampleClockPaused { elapsed_s: d });
            }
            assert_eq!(e.kalman().position_sigma_in(), before, "no sample, no σ_p");
            e.apply(EngineCommand::Reset {
                id: 2,
                position_in: 0.0,
            });
            run(&mut e, rate, k, k + 900, 0.0).position_sigma_in
        };
        let (plain, paused) = (window(None), window(Some(1.2)));
        let (sigma, tau, t, d) = (prm.gm_sigma_in_s2(), prm.bias_correlation_s, 3.0, 1.2);
        let m = tau * t - tau * tau * (1.0 - f64::exp(-t / tau));
        assert!((m - 4.425).abs() < 1e-3, "{m}");
        let added = sigma * sigma * (1.0 - f64::exp(-2.0 * d / tau)) * m * m;
        let got = paused * paused - plain * plain;
        assert!((got / added - 1.0).abs() < 1e-3, "{got} vs {added}");
        assert_eq!(plain, window(Some(0.0)));
    }

    #[test]
    fn the_filter_log_replays_to_the_engines_kalman_estimates_bit_for_bit() {
        // Under Kalman, with the log on through ZUPTs, a Reset, SetCompensation, a
        // PositionFix, SetPosition, a gap and a rate change: the forward pass
        // replayed from the log (nothing added) gives, at every sample, the position
        // and σ the engine reported. The log starts from the filter as it was.
        use crate::estimate::smoother::{Extra, smooth_log};
        // (And a converter recalibration: a bias step, 2.5 µG as the AD1170's, and
        // the SCAL's 1.2 s pause of the sample clock.)
        let rate = 300.0;
        let mut e = Engine::new(EngineConfig {
            rate_hz: rate,
            zupt_samples: 50,
            estimator: Estimator::Kalman,
            kalman: KalmanParams {
                das_recalibration_ug: 2.5,
                ..KalmanParams::default()
            },
            ..EngineConfig::default()
        });
        let _ = run(&mut e, rate, 0, 50, 0.001);
        e.record_filter(true);
        let mut seen = Vec::new();
        let mut k = 50;
        let mut push = |x: Estimate| seen.push((x.sequence, x.position_in, x.position_sigma_in));
        e.apply(EngineCommand::ConvertersRecalibrated);
        e.apply(EngineCommand::SampleClockPaused { elapsed_s: 1.2 });
        e.apply(EngineCommand::Zupt { id: 1, samples: 40 });
        for _ in 0..60 {
            push(e.step(&sample(k, rate, 0.001), 0));
            k += 1;
        }
        e.apply(EngineCommand::Reset {
            id: 2,
            position_in: 0.0,
        });
        e.apply(EngineCommand::SetCompensation(Compensation {
            scale_factor: 1.0003,
            bias_g: 0.0011,
            bias_rate_g_per_s: 0.0,
        }));
        for i in 0..200 {
            let g = if (20..50).contains(&i) {
                0.2
            } else if (50..80).contains(&i) {
                -0.2
            } else {
                0.001
            };
            push(e.step(&sample(k, rate, g), 0));
            k += 1;
        }
        e.apply(EngineCommand::PositionFix {
            id: 3,
            position_in: 1.2,
            sigma_in: 1e-4,
            scale_gain: 0.0,
        });
        k += 2; // a gap of two samples
        for _ in 0..30 {
            push(e.step(&sample(k, rate, 0.001), 0));
            k += 1;
        }
        e.apply(EngineCommand::SetPosition {
            id: 4,
            position_in: 0.5,
        });
        e.set_rate(200.0);
        for _ in 0..30 {
            push(e.step(&sample(k, 200.0, 0.001), 0));
            k += 1;
        }
        let log = e.take_filter_log();
        let s = smooth_log(&log, &Extra::default()).unwrap();
        assert_eq!(s.len(), seen.len());
        for (i, &(seq, p, sigma)) in seen.iter().enumerate() {
            assert_eq!(s.sequence(i), seq);
            assert_eq!(s.filtered(i).0[kalman::P], p, "sample {seq}");
            assert_eq!(s.filtered_position_sigma_in(i), sigma, "sample {seq}");
        }
        // Off, it logs nothing.
        e.record_filter(false);
        let _ = e.step(&sample(k, 200.0, 0.0), 0);
        assert!(e.take_filter_log().is_empty());
    }

    /// The moving bridge's widening is a step of the filter's log (an unknown input
    /// over the gap), so the smoother's replay reports what the engine did, bit for
    /// bit, across it.
    #[test]
    fn a_gap_bridged_while_moving_is_in_the_filter_log_and_replays() {
        use crate::estimate::smoother::{Extra, smooth_log};
        let rate = 300.0;
        let mut e = Engine::new(EngineConfig {
            rate_hz: rate,
            estimator: Estimator::Kalman,
            ..EngineConfig::default()
        });
        e.record_filter(true);
        let mut seen = Vec::new();
        for k in (0..60).filter(|k| !(30..32).contains(k)) {
            let s = e.step(&sample(k, rate, 0.01 + 0.001 * k as f64), 0);
            seen.push((
                s.sequence,
                s.position_in,
                s.position_sigma_in,
                s.bridged_samples,
            ));
        }
        assert!(seen.iter().any(|x| x.3 == 2), "bridged while moving");
        let log = e.take_filter_log();
        assert_eq!(
            log.iter()
                .filter(|op| matches!(op, FilterOp::UnknownInput { .. }))
                .count(),
            1
        );
        let s = smooth_log(&log, &Extra::default()).unwrap();
        for (i, &(seq, p, sigma, _)) in seen.iter().enumerate() {
            assert_eq!(s.sequence(i), seq);
            assert_eq!(s.filtered(i).0[kalman::P], p, "sample {seq}");
            assert_eq!(s.filtered_position_sigma_in(i), sigma, "sample {seq}");
        }
    }

    #[test]
    fn a_rate_change_keeps_the_time_base_and_the_sequence_going() {
        // A reconfigured DAS counts from index 0, time 0 again: the engine's samples
        // follow the last one by one new period, and no gap is seen.
        let mut e = engine(300.0);
        let mut last = None;
        for k in 0..90 {
            last = Some(e.step(&sample(k, 300.0, 0.0), 0));
        }
        let last = last.unwrap();
        e.set_rate(250.0);
        let a = e.step(&sample(0, 250.0, 0.0), 0);
        let b = e.step(&sample(1, 250.0, 0.0), 0);
        assert_eq!((a.sequence, b.sequence), (90, 91));
        assert_eq!((a.gap_samples, b.gap_samples), (0, 0));
        assert!((a.sample_time_s - (last.sample_time_s + 1.0 / 250.0)).abs() < 1e-12);
        assert!((b.sample_time_s - a.sample_time_s - 1.0 / 250.0).abs() < 1e-12);
    }

    #[test]
    fn a_restarted_sample_clock_continues_the_sequence_and_time() {
        // The AD1170 pair restarted (CalibrateAdc, a SCAL) counts from index 0, time
        // 1/rate again; its clock stood still, so the next sample is the last + 1,
        // one period later, with no gap. A DAS that went on counting is unchanged.
        let mut e = engine(300.0);
        for k in 0..90 {
            e.step(&sample(k, 300.0, 0.0), 0);
        }
        e.sample_clock_restarted();
        let a = e.step(&sample(0, 300.0, 0.0), 0);
        assert_eq!((a.sequence, a.gap_samples), (90, 0));
        assert!((a.sample_time_s - 91.0 / 300.0).abs() < 1e-12);
        e.sample_clock_restarted();
        let b = e.step(&sample(1, 300.0, 0.0), 0);
        assert_eq!((b.sequence, b.gap_samples), (91, 0));
        assert!((b.sample_time_s - 92.0 / 300.0).abs() < 1e-12);
    }

    fn zv_engine(rate: f64, auto_zupt: bool) -> Engine {
        Engine::new(EngineConfig {
            rate_hz: rate,
            estimator: Estimator::Kalman,
            zv_window_samples: Some(30),
            auto_zupt,
            ..EngineConfig::default()
        })
    }

    #[test]
    fn detected_rest_auto_zupt_holds_a_long_rest_where_free_integration_drifts() {
        // 60 s at rest with a 20 µG residual the engine does not know (it reads rest
        // to the detector: Σa²/σ² = 30·(20/75)² = 2.1 against χ²₃₀'s 0.999 quantile,
        // 59.7; and to the rest latch: 7.7e-3 in/s² under its 0.145). Free, the
        // filter's trapezoid of a constant a with its first sample held (v_k =
        // a·dt·(k + 1)) gives p_k = (a/2)·dt²·(k + 1)² = 13.9 in at k = 17 999. With auto-ZUPT a zero-velocity fix every
        // ⌈300/27⌉ = 12 samples: noise-free, v = 0 at every fix makes b̂ the input
        // itself (to 1 %), and the velocity at a fix is at most what one fix interval
        // of the unlearnt residual and the fix's σ allow, b·0.04 s + 2.2e-4 in/s =
        // 5.3e-4 in/s, so 60 s drift at most 0.032 in.
        let rate = 300.0;
        let g = 20e-6;
        let a = g * G_IN_S2;
        let dt = 1.0 / rate;
        let mut free = zv_engine(rate, false);
        let last = run(&mut free, rate, 0, 18_000, g);
        let want = a / 2.0 * dt * dt * 18_000f64.powi(2);
        assert!(
            (last.position_in / want - 1.0).abs() < 1e-9,
            "{}",
            last.position_in
        );
        assert!(last.zv_at_rest, "the detector reads the rest");
        let mut held = zv_engine(rate, true);
        let last = run(&mut held, rate, 0, 18_000, g);
        assert!(last.position_in.abs() < 0.032, "{}", last.position_in);
        // (The fixes are now one per round(300/27) = 11 samples, each of the mean
        // velocity over them, which the bound above covers a fortiori.)
        let x = held.kalman().state();
        let b_hat = x[kalman::B] + x[kalman::GM];
        assert!((b_hat / a - 1.0).abs() < 0.01, "b̂ = {b_hat}, b = {a}");
    }

    #[test]
    fn neither_a_zupt_nor_set_position_teaches_the_kalman_scale_factor() {
        // The daemon's start-up: no compensation yet (a 2300 µG bias the engine does
        // not know, 0.89 in/s²), a move (the homing), rest, a ZUPT, SetPosition to
        // the encoder. The scale-factor error is observable only through a true
        // acceleration over a known distance; at rest its sensitivity, the true
        // velocity, is 0, so neither step carries any information about it and its
        // estimate must stay at its prior mean, 0, exactly. (Learnt from them, the
        // raw input's bias taken for acceleration and the drift during the ZUPT put
        // it at −0.06 and −0.10 in the live daemon: every later move read short.)
        let rate = 300.0;
        let mut e = Engine::new(EngineConfig {
            rate_hz: rate,
            estimator: Estimator::Kalman,
            ..EngineConfig::default()
        });
        let bias = 2300e-6;
        let mut k = 0;
        for i in 0..400u64 {
            let g = bias
                + if (100..130).contains(&i) {
                    0.25
                } else if (130..160).contains(&i) {
                    -0.25
                } else {
                    0.0
                };
            e.step(&sample(k, rate, g), 0);
            k += 1;
        }
        let s_of = |e: &Engine| e.kalman().state()[kalman::S];
        assert_eq!(s_of(&e), 0.0, "no fix yet");
        e.apply(EngineCommand::Zupt { id: 1, samples: 0 });
        loop {
            let s = e.step(&sample(k, rate, bias), 0);
            k += 1;
            if matches!(s.event, Some(Event::ZuptDone { .. })) {
                break;
            }
            assert!(k < 10_000);
        }
        assert_eq!(s_of(&e), 0.0, "after the ZUPT");
        e.apply(EngineCommand::SetPosition {
            id: 2,
            position_in: 0.0,
        });
        e.step(&sample(k, rate, bias), 0);
        assert_eq!(s_of(&e), 0.0, "after SetPosition");
        e.apply(EngineCommand::Reset {
            id: 3,
            position_in: 0.0,
        });
        assert_eq!(s_of(&e), 0.0, "after a reset at rest");
    }

    #[test]
    fn a_constant_deceleration_is_not_a_quiet_signal() {
        // Noise-free at 300 Hz. A table braking at the standard move's 96.5 in/s²
        // (0.2497 G) for a whole rest window has no spread at all, which alone read
        // quiet, so a ZUPT could start there. Its mean is 40 × the bound (3σ of the
        // 2062 µG bias prior: 6186 µG, 2.39 in/s²); a bias of 2000 µG at rest is
        // inside it and still quiet.
        let rate = 300.0;
        let mut e = engine(rate);
        let braking = run(&mut e, rate, 0, 90, -96.5 / G_IN_S2);
        assert!(!braking.signal_quiet, "{braking:?}");
        let mut e = engine(rate);
        let biased = run(&mut e, rate, 0, 90, 2000e-6);
        assert!(biased.signal_quiet, "{biased:?}");
    }

    #[test]
    fn auto_zupt_at_rest_is_not_walked_off_by_the_27_hz_line() {
        // At rest, the sensor's 27 Hz line alone (98 µG peak, SPEC §2) and nothing
        // else, at 297 Hz so that a fix window of round(297/27) = 11 samples is
        // exactly one period. The line is no motion: integrated, it swings the
        // velocity by A/ω = 98e-6·386.4/(2π·27) = 2.2e-4 in/s and the position by
        // A/ω² = 1.3e-6 in, and drifts nothing. A fix of zero velocity at an instant
        // takes the line's phase there for a velocity error; fixes 11 samples apart
        // sample it at a fixed phase, so each leaves v off by −v_line(φ) and the
        // position walks at that rate: up to 2.2e-4 in/s, 0.013 in in 60 s. A fix
        // of the mean over the period sees the line's mean, 0 (to the trapezoid's
        // O((ω·dt)²) = 0.3 % of A/ω), so the position stays within a few A/ω² —
        // 1e-5 in is 8 of them — and the filter learns no bias from the line.
        let rate = 297.0;
        let omega = 2.0 * std::f64::consts::PI * ZV_FIX_LINE_HZ;
        let peak_g = ZV_FIX_LINE_PEAK_UG * 1e-6;
        for phase in [0.0, 0.7, 1.9] {
            let mut e = zv_engine(rate, true);
            let mut last = Estimate::default();
            // From 1 s on (the first fixes have taken out the velocity the line's
            // start left: v = A/ω·cos φ on average, no motion either).
            let (mut worst, mut p1): (f64, Option<f64>) = (0.0, None);
            for k in 0..17_820u64 {
                let t = (k + 1) as f64 / rate;
                let g = peak_g * (omega * t + phase).sin();
                last = e.step(&sample(k, rate, g), 0);
                if k >= 297 {
                    let p1 = *p1.get_or_insert(last.position_in);
                    worst = worst.max((last.position_in - p1).abs());
                }
            }
            assert!(last.zv_at_rest && last.state == MotionState::AtRest);
            assert!(
                worst < 1e-5,
                "phase {phase}: position walked {worst:.2e} in at rest"
            );
            let x = e.kalman().state();
            let b_hat_ug = (x[kalman::B] + x[kalman::GM]) / G_IN_S2 * 1e6;
            assert!(b_hat_ug.abs() < 1.0, "phase {phase}: b̂ = {b_hat_ug:.2} µG");
        }
    }

    #[test]
    fn the_zv_detector_reads_the_move_and_auto_zupt_stays_out_of_the_coast() {
        // Noise-free at 300 Hz: 1 s still, the standard move's shape (±96.5 in/s² for
        // 31 samples, a 76-sample coast), 1 s still. W = 30. Expected by counting
        // windows: the first 29 samples read moving (the window is not yet full); a
        // sample with acceleration in its window reads moving (one sample adds
        // (96.5/0.029)² ≈ 1.1e7 to the statistic); so the coast reads rest from its
        // 30th sample after the first pulse, 47 samples (k = 60..106 of the move), and
        // the rest after the move from its 30th sample (29 rest samples read moving).
        let rate = 300.0;
        let mut e = zv_engine(rate, true);
        let still = 300u64;
        let accel = |k: u64| -> f64 {
            match k {
                0..31 => 96.5,
                31..107 => 0.0,
                107..138 => -96.5,
                _ => 0.0,
            }
        };
        let (mut false_rest, mut missed, mut agree) = (0, 0, 0);
        let (mut v, mut p, mut a_prev) = (0.0, 0.0, 0.0);
        let mut last = Estimate::default();
        for k in 0..(still + 138 + still) {
            let a = if k >= still { accel(k - still) } else { 0.0 };
            last = e.step(&sample(k, rate, a / G_IN_S2), 0);
            // The truth: moving while the velocity is not zero (the trapezoid here).
            let v1 = v + (a_prev + a) / 2.0 / rate;
            p += (v + v1) / 2.0 / rate;
            v = v1;
            a_prev = a;
            let moving = v.abs() > 1e-9 || a != 0.0;
            match (last.zv_at_rest, moving) {
                (true, true) => false_rest += 1,
                (false, false) => missed += 1,
                _ => agree += 1,
            }
        }
        assert_eq!(false_rest, 47, "the coast after its window clears");
        assert_eq!(missed, 29 + 29, "each rest's first window");
        assert_eq!(agree, 2 * still + 138 - 47 - 58);
        // The latch kept the fixes out of the coast: the distance is the trapezoid's.
        assert!(p > 3.0);
        assert!(
            (last.position_in - p).abs() < 1e-6,
            "{} vs {p}",
            last.position_in
        );
    }
}
