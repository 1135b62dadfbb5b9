//! The engine's configuration and the compensation it applies: [`EngineConfig`] (what
//! [`super::Engine::new`] is built from), [`Compensation`] (scale factor, B0, B1),
//! [`BiasTime`] (the time base of B1·τ) and the rest detector's default thresholds.
//!
//! Invariant: plain values. The engine changes only `method`, `rate_hz` and
//! `bias_time` of its copy after construction (SetMethod, `set_rate`, SetBiasTime);
//! everything else it reads as configured.
//!
//! # Bias time base
//!
//! [`BiasTime::SinceReset`]: bias(t) = B0 + B1·τ with τ = time since the last reset.
//! [`BiasTime::Listing1989`]: τ = dt·⌊k/2⌋ with k counting samples since the reset from
//! 0: the listing's `bias_time*dt*i`, `i` counting A/B pairs, so the ramp runs at half
//! the elapsed time (2·dt·i). (`Interval::tau_s` computes it.)

use super::estimator::Estimator;
use super::zv::ZV_ALPHA_DEFAULT;
use crate::compensation::ZuptModel;
use crate::dsp::Method;
use crate::estimate::kalman::KalmanParams;
use crate::units::G_IN_S2;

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
    /// σ grows by σ_a·T²/2 over a gap of T s ([`crate::estimate::kalman::Kalman::add_unknown_input`]).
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

impl EngineConfig {
    /// The one configuration of an engine for the DAS it runs on — the daemon's
    /// (`daemon::engine_config`) and the virtual lab's (`VirtualLab::new`) — so the
    /// filter knows the converter the same way in both. `self` on the DAS `info`
    /// describes (configured: `info` carries the actual rate), whose converter sees
    /// `volts_per_g`:
    /// - the rate is the DAS's;
    /// - the filter is told the converter's noise floor (`das::floor::das_floor`: its
    ///   white noise, offset walk and self-calibration steps at that rate and gain),
    ///   computed here once; a DAS it does not know (a replay) leaves the filter as
    ///   it was;
    /// - the moving bridge's curvature bound is the one behind this DAS's anti-alias
    ///   filter, unless `self` set one other than the default's.
    pub fn for_das(self, info: &crate::das::DasInfo, volts_per_g: f64) -> EngineConfig {
        use crate::estimate::bridge::{TABLE_ACCEL_STEP_IN_S2, curvature_bound_in_s4};
        let floor = crate::das::floor::das_floor(&info.profile, info.rate_hz, volts_per_g);
        let kalman = match &floor {
            Some(floor) => self.kalman.with_das(floor),
            None => self.kalman,
        };
        let bridge_curvature_in_s4 =
            if self.bridge_curvature_in_s4 == EngineConfig::default().bridge_curvature_in_s4 {
                curvature_bound_in_s4(info.filter_hz, TABLE_ACCEL_STEP_IN_S2)
            } else {
                self.bridge_curvature_in_s4
            };
        EngineConfig {
            rate_hz: info.rate_hz,
            kalman,
            bridge_curvature_in_s4,
            ..self
        }
    }
}
