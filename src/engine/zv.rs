//! The zero-velocity detector and the auto-ZUPT it drives.
//!
//! Invariant: the detector sees every sample's compensated acceleration, in a ZUPT's
//! window or not, and its verdict is only reported; an auto-ZUPT fix is taken only
//! under Kalman with `auto_zupt`, on an unsaturated sample, where the detector and the
//! rest latch agree (degraded: the controller's still bit stands in for the latch),
//! once per [`Engine::zv_fix_period`] samples of such agreement, of their mean
//! velocity. The detector is allocated once, at construction.
//!
//! # Zero-velocity detector
//!
//! Beside the rest latch, the windowed energy test of [`crate::estimate::zv`] runs on
//! the compensated acceleration of every sample (commanded ZUPT or not) and each
//! [`super::Estimate`] says `zv_at_rest`. With [`super::EngineConfig::auto_zupt`] under
//! Kalman, a zero-velocity fix is taken once per period of the 27 Hz line while the
//! detector and the rest latch both read rest (a coast has no acceleration, so the
//! detector alone would fix a table at 10 in/s).

use super::Engine;
use super::config::{EngineConfig, REST_MARGIN_SIGMA};
use crate::estimate::zv::ZvDetector;
use crate::units::G_IN_S2;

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

/// The detector, the fixes' accumulator and the controller's moving bit.
pub(super) struct ZeroVelocity {
    detector: Option<Box<ZvDetector>>,
    /// Samples since the last auto-ZUPT fix.
    since_fix: u32,
    /// The filter's velocity summed over the samples since the last auto-ZUPT fix.
    velocity_sum_in_s: f64,
    /// The controller's moving bit as the daemon last reported it (None: never).
    pub(super) table_moving: Option<bool>,
}

impl ZeroVelocity {
    pub(super) fn new(cfg: &EngineConfig) -> Self {
        Self {
            detector: Self::detector(cfg),
            since_fix: 0,
            velocity_sum_in_s: 0.0,
            table_moving: None,
        }
    }

    /// The detector the configuration asks for (None when off or invalid: the
    /// daemon's configuration validates the three values first).
    fn detector(cfg: &EngineConfig) -> Option<Box<ZvDetector>> {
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

    pub(super) fn enabled(&self) -> bool {
        self.detector.is_some()
    }

    /// The detector's verdict on this compensated acceleration (false when off).
    pub(super) fn detect(&mut self, accel_in_s2: f64) -> bool {
        match self.detector.as_mut() {
            Some(zv) => zv.push(accel_in_s2),
            None => false,
        }
    }

    /// Empties the detector's window (its values were compensated differently).
    pub(super) fn clear(&mut self) {
        if let Some(zv) = self.detector.as_mut() {
            zv.clear();
        }
    }

    /// One more sample of agreed rest at `velocity_in_s`: after `period` of them, the
    /// fix is due, `(n, mean velocity over them)`.
    fn tick(&mut self, velocity_in_s: f64, period: u32) -> Option<(u32, f64)> {
        self.since_fix += 1;
        self.velocity_sum_in_s += velocity_in_s;
        if self.since_fix >= period {
            let n = self.since_fix;
            let mean_in_s = self.velocity_sum_in_s / f64::from(n);
            self.since_fix = 0;
            self.velocity_sum_in_s = 0.0;
            Some((n, mean_in_s))
        } else {
            None
        }
    }

    /// No agreed rest on this sample: the next fix counts from zero.
    fn idle(&mut self) {
        self.since_fix = 0;
        self.velocity_sum_in_s = 0.0;
    }
}

impl Engine {
    /// Samples between two auto-ZUPT fixes: the whole number of samples nearest one
    /// period of the 27 Hz line (the fix measures the mean velocity over them).
    fn zv_fix_period(&self) -> u32 {
        (self.cfg.rate_hz / ZV_FIX_LINE_HZ).round().max(1.0) as u32
    }

    /// Auto-ZUPT after an integrated sample the detector read as `zv_at_rest`.
    pub(super) fn auto_zupt(&mut self, zv_at_rest: bool, saturated: bool, dt: f64) {
        // Only where the rest latch agrees — a constant-velocity coast
        // has no acceleration and reads at rest to the energy test, not to the
        // latch, which holds Moving until the velocity has come back. A degraded
        // estimate's velocity (and so its latch) is off by what the gap did not
        // see: there the controller's word that the table is still stands in
        // for the latch. The fixes then stop the velocity's walk (a freeze
        // mid-move left it at several in/s, the position running away for good);
        // the position stays DEGRADED, as only a position fix can end that.
        let degraded = self.gaps.degraded();
        let still = if degraded {
            self.zv.table_moving == Some(false)
        } else {
            self.rest.at_rest
        };
        if !(zv_at_rest && still && self.cfg.auto_zupt && self.is_kalman() && !saturated) {
            self.zv.idle();
            return;
        }
        let period = self.zv_fix_period();
        if let Some((n, mean_in_s)) = self.zv.tick(self.track.velocity_in_s, period) {
            // Zero mean velocity over one period of the 27 Hz line, not zero
            // velocity at this instant: the line (98 µG, SPEC §2) integrates
            // to a velocity swinging ±2.2e-4 in/s that is no motion; a fix at
            // an instant takes its phase there for a velocity error, and the
            // fixes, a beat apart from the line, walked the position off at
            // rest (0.011 in in 60 s, σ saying 0.001). The mean over the
            // period cancels the line (to 1 % at 300 Hz: 11 samples for its
            // 11.1) and keeps what a bias leaves.
            let line = line_residual_in_s(n, dt);
            self.kf
                .update_mean_zero_velocity(n, mean_in_s, line, degraded);
            self.take_filter_state();
            self.rest.velocity_ref_in_s = self.track.velocity_in_s;
        }
    }
}
