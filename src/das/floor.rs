//! What a DAS adds to the sensor's noise at low frequency: the AD1170 pair's
//! conversion noise and offset walk, the modern profile's quantisation. The one
//! place the floor is computed — the filter's measurement model (`estimate::kalman`),
//! the characterisation's subtraction (`characterise::model`) and the daemon and
//! virtual lab that build them all take it from here.

/// What a DAS adds to the sensor's noise at low frequency, in G.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DasFloor {
    /// White, two-sided density (Allan N), G/√Hz.
    pub white_g_rt_hz: f64,
    /// Random walk, G/√s.
    pub random_walk_g_per_rt_s: f64,
    /// σ of the converters' mean offset as a self-calibration (SCAL) leaves it, G:
    /// each SCAL draws it afresh (0 for a DAS without one).
    pub calibration_offset_g: f64,
    pub what: String,
}

/// The floor of the DAS `profile` (`ad1170`, `modern`) sampling at `rate_hz` with
/// `volts_per_g` at the converter. `None` for a DAS this does not know.
pub fn das_floor(profile: &str, rate_hz: f64, volts_per_g: f64) -> Option<DasFloor> {
    use crate::das::ad1170 as ad;
    match profile {
        "ad1170" => {
            let (tint, _) = ad::driver::integration_for_rate(rate_hz).ok()?;
            // Fig. 4's bound holds for 95 % of conversions: σ = bound / 1.96
            // (as `ad1170::chip` draws it).
            let sigma_v = ad::noise_ppm(tint) * 1e-6 * ad::SPAN_V / 1.96;
            let white = sigma_v / volts_per_g / rate_hz.sqrt();
            // Two converters alternate, each walking independently: the mean of two
            // walks walks by 1/√2 of one.
            let rw = ad::chip::OFFSET_DRIFT_V_PER_RT_S / volts_per_g / 2f64.sqrt();
            // A SCAL measures zero with conversion noise at T(cal) of its own
            // (`ad1170::chip`: σ/√2 per converter), and the mean of the two
            // converters' offsets has 1/√2 of one's: σ(T(cal))/2.
            let code = usize::from(ad::driver::Ad1170Config::default().tcal_code);
            let tcal = ad::PRESET_TINT_S[code.min(ad::PRESET_TINT_S.len() - 1)];
            let cal = ad::noise_ppm(tcal) * 1e-6 * ad::SPAN_V / 1.96 / 2.0 / volts_per_g;
            Some(DasFloor {
                white_g_rt_hz: white,
                random_walk_g_per_rt_s: rw,
                calibration_offset_g: cal,
                what: format!(
                    "AD1170 conversion noise at T(int) = {:.3} ms ({:.1} µG per sample) and \
                     the converters' offset walk (2 µV/√s each, calibration off)",
                    tint * 1e3,
                    sigma_v / volts_per_g * 1e6
                ),
            })
        }
        "modern" => {
            let m = crate::das::modern::analog_params();
            let lsb_g = 10.0 / f64::powi(2.0, crate::das::modern::BITS as i32) / m.volts_per_g();
            let raw = crate::das::modern::RAW_RATE_MAX_HZ;
            Some(DasFloor {
                white_g_rt_hz: lsb_g / 12f64.sqrt() / raw.sqrt(),
                random_walk_g_per_rt_s: 0.0,
                calibration_offset_g: 0.0,
                what: format!(
                    "16-bit quantisation at {raw} Hz raw (LSB {:.1} µG)",
                    lsb_g * 1e6
                ),
            })
        }
        _ => None,
    }
}
