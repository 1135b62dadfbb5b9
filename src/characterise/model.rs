//! From a fit to files: the sensor-model parameters the simulated lab reads back
//! (TOML), and a Kalibr IMU YAML for the one axis.
//!
//! Conventions — the one trap in closing the loop:
//! - Allan's N (and Kalibr's `accelerometer_noise_density`, "continuous-time") is
//!   the square root of the *two-sided* density: white samples of σ_d at f have
//!   σ(τ) = σ_d/√(fτ), so N = σ_d/√f.
//! - The QA2000 model's `noise.white_ug_rt_hz` is a *one-sided* density over
//!   [0, f/2] (per-sample σ = n·√(f/2), `sensor::Qa2000::new`), so n = √2·N.
//!
//! What the DAS adds. A recording or the simulated DAS shows the sensor *and* the
//! converter. The AD1170's own conversion noise (Fig. 4, at the integration time the
//! rate leaves) is white, and with background calibration off (the listing's CALDI)
//! each converter's offset walks by 2 µV/√s; the modern profile adds 16-bit
//! quantisation. [`das_floor`] (in `das::floor`) computes both from the DAS's description, and
//! [`SensorNoiseModel::from_fit`] subtracts them (variances add) so the file holds
//! the sensor's parameters, not the sensor-plus-converter's.

use super::fit::NoiseFit;
pub use crate::das::floor::{DasFloor, das_floor};
use crate::sensor::Qa2000Params;
use std::path::Path;

/// Standard gravity, m/s² per G (Kalibr's SI units).
pub const G_M_S2: f64 = 9.80665;

/// The noise parameters Allan deviation identifies, in the QA2000 model's units
/// and conventions (`Qa2000Params`). Applying them leaves everything else — the
/// Table 1 static errors, the blue component and the spectral lines — as it was.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SensorNoiseModel {
    /// One-sided white density (`noise.white_ug_rt_hz`), µG/√Hz.
    pub white_ug_rt_hz: f64,
    /// Gauss–Markov bias: σ (µG) and correlation time (s).
    pub bias_instability_ug: f64,
    pub bias_correlation_s: f64,
    /// Bias random walk, µG/√s.
    pub bias_random_walk_ug_per_rt_s: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error("{path}: {message}")]
    Io { path: String, message: String },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{path}: {field} = {value}: {reason}")]
    Invalid {
        path: String,
        field: &'static str,
        value: f64,
        reason: &'static str,
    },
}

impl SensorNoiseModel {
    /// The sensor's parameters from a fit in G, the DAS's floor taken out. A term
    /// the floor explains entirely is written as zero.
    pub fn from_fit(fit: &NoiseFit, floor: Option<&DasFloor>) -> Self {
        let less = |total: f64, floor: f64| (total * total - floor * floor).max(0.0).sqrt();
        let (fw, frw) = floor.map_or((0.0, 0.0), |f| (f.white_g_rt_hz, f.random_walk_g_per_rt_s));
        let n = less(fit.white, fw);
        let k = less(fit.random_walk, frw);
        let (gm, t) = if fit.gm_sigma > 0.0 && fit.gm_correlation_s.is_finite() {
            (fit.gm_sigma, fit.gm_correlation_s)
        } else {
            (0.0, Qa2000Params::default().bias_correlation_s)
        };
        Self {
            white_ug_rt_hz: n * 2f64.sqrt() * 1e6,
            bias_instability_ug: gm * 1e6,
            bias_correlation_s: t,
            bias_random_walk_ug_per_rt_s: k * 1e6,
        }
    }

    /// The parameters of `p`.
    pub fn of(p: &Qa2000Params) -> Self {
        Self {
            white_ug_rt_hz: p.noise.white_ug_rt_hz,
            bias_instability_ug: p.bias_instability_ug,
            bias_correlation_s: p.bias_correlation_s,
            bias_random_walk_ug_per_rt_s: p.bias_random_walk_ug_per_rt_s,
        }
    }

    pub fn apply(&self, p: &mut Qa2000Params) {
        p.noise.white_ug_rt_hz = self.white_ug_rt_hz;
        p.bias_instability_ug = self.bias_instability_ug;
        p.bias_correlation_s = self.bias_correlation_s;
        p.bias_random_walk_ug_per_rt_s = self.bias_random_walk_ug_per_rt_s;
    }

    fn validate(&self, path: &str) -> Result<(), ModelError> {
        let bad = |field, value, reason| ModelError::Invalid {
            path: path.to_string(),
            field,
            value,
            reason,
        };
        for (field, v) in [
            ("white_ug_rt_hz", self.white_ug_rt_hz),
            ("bias_instability_ug", self.bias_instability_ug),
            (
                "bias_random_walk_ug_per_rt_s",
                self.bias_random_walk_ug_per_rt_s,
            ),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(field, v, "must be finite and >= 0"));
            }
        }
        let t = self.bias_correlation_s;
        if !(t.is_finite() && t > 0.0) {
            return Err(bad("bias_correlation_s", t, "must be positive and finite"));
        }
        Ok(())
    }

    /// The TOML file, with a header saying where it came from.
    pub fn to_toml(&self, provenance: &str) -> String {
        let mut s = String::new();
        for l in provenance.lines() {
            s.push_str("# ");
            s.push_str(l);
            s.push('\n');
        }
        s.push_str("# QA2000 model units: white_ug_rt_hz is one-sided (= sqrt(2) x Allan N).\n");
        s.push_str(&toml::to_string(self).unwrap_or_default());
        s
    }

    pub fn from_toml(text: &str, path: &str) -> Result<Self, ModelError> {
        let m: Self = toml::from_str(text).map_err(|e| ModelError::Parse {
            path: path.to_string(),
            message: e.message().to_string(),
        })?;
        m.validate(path)?;
        Ok(m)
    }

    pub fn load(path: &Path) -> Result<Self, ModelError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ModelError::Io {
            path: shown.clone(),
            message: e.to_string(),
        })?;
        Self::from_toml(&text, &shown)
    }
}

/// Kalibr's IMU YAML (`imu.yaml`) for the one accelerometer axis, SI units. The
/// random walk is the bias's short-τ walk √(K² + 2σ_b²/T) (Kalibr models the bias as
/// a pure walk); the gyroscope fields have no value here and are left as comments, so
/// a tool that needs them fails loudly instead of reading invented numbers.
pub fn kalibr_yaml(fit: &NoiseFit, rate_hz: f64, provenance: &str) -> String {
    let mut s = String::new();
    for l in provenance.lines() {
        s.push_str("# ");
        s.push_str(l);
        s.push('\n');
    }
    s.push_str("# One accelerometer axis (QA2000); no gyroscope.\n");
    s.push_str("#Accelerometers\n");
    s.push_str(&format!(
        "accelerometer_noise_density: {:.6e}   #Noise density (continuous-time), m/s^2/sqrt(Hz)\n",
        fit.white * G_M_S2
    ));
    s.push_str(&format!(
        "accelerometer_random_walk: {:.6e}     #Bias random walk, m/s^3/sqrt(Hz)\n",
        fit.random_walk_equivalent * G_M_S2
    ));
    s.push_str("#Gyroscopes: not applicable (single-axis accelerometer)\n");
    s.push_str("# gyroscope_noise_density: n/a\n");
    s.push_str("# gyroscope_random_walk: n/a\n");
    s.push_str("rostopic: /imu0                        #the IMU ROS topic (placeholder)\n");
    s.push_str(&format!(
        "update_rate: {rate_hz}                  #Hz (for discretization of the values above)\n"
    ));
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fit(white: f64, gm: f64, t: f64, k: f64) -> NoiseFit {
        NoiseFit {
            quantisation: 0.0,
            white,
            gm_sigma: gm,
            gm_correlation_s: t,
            random_walk: k,
            ramp: 0.0,
            random_walk_equivalent: if gm > 0.0 {
                (k * k + 2.0 * gm * gm / t).sqrt()
            } else {
                k
            },
            bias_instability: f64::NAN,
            bias_instability_tau_s: f64::NAN,
            points: 0,
            tau_min_s: 0.0,
            tau_max_s: 0.0,
            rms_log_residual: 0.0,
        }
    }

    /// 300.03 Hz on the AD1170: slot 2/f = 6.6660 ms, less 3 ms compute and the 1 ms
    /// read window, in 21.333 µs quanta: ⌊2.666/0.021333⌋ = 124 → T(int) = 2.6453 ms.
    /// Fig. 4 log-log between (1 ms, 110 ppm) and (10 ms, 12 ppm) at 2.6453 ms:
    /// 110·(12/110)^(log10 2.6453) = 43.13 ppm → σ = 43.13e-6·10 V/1.96 = 220.1 µV
    /// = 44.02 µG at 5 V/G → N = 44.02/√300.03 = 2.541 µG/√Hz. Offset walk: 2 µV/√s
    /// at 5 V/G = 0.4 µG/√s per converter, /√2 for the pair = 0.2828 µG/√s.
    #[test]
    fn the_ad1170_floor_at_300_hz() {
        let f = das_floor("ad1170", 300.03, 5.0).unwrap();
        assert!((f.white_g_rt_hz * 1e6 - 2.541).abs() < 0.003, "{f:?}");
        assert!(
            (f.random_walk_g_per_rt_s * 1e6 - 0.2828).abs() < 1e-4,
            "{f:?}"
        );
        // Modern: LSB = 10 V/65536 / 2.5 V/G = 61.04 µG; /√12 /√20000 = 0.1246.
        let m = das_floor("modern", 5000.0, 2.5).unwrap();
        assert!((m.white_g_rt_hz * 1e6 - 0.1246).abs() < 1e-3, "{m:?}");
        assert!(das_floor("replay", 300.0, 5.0).is_none());
    }

    #[test]
    fn the_model_takes_the_floor_out_and_converts_to_one_sided() {
        // N² = 3.055² + 2.541² (µG): the sensor keeps 3.055, one-sided ×√2 = 4.321.
        let floor = DasFloor {
            white_g_rt_hz: 2.541e-6,
            random_walk_g_per_rt_s: 0.3e-6,
            calibration_offset_g: 0.0,
            what: String::new(),
        };
        let total = (3.055f64.powi(2) + 2.541f64.powi(2)).sqrt() * 1e-6;
        let m = SensorNoiseModel::from_fit(&fit(total, 20e-6, 60.0, 0.5e-6), Some(&floor));
        assert!((m.white_ug_rt_hz - 3.055 * 2f64.sqrt()).abs() < 1e-9);
        assert!((m.bias_random_walk_ug_per_rt_s - 0.4).abs() < 1e-9);
        assert_eq!((m.bias_instability_ug, m.bias_correlation_s), (20.0, 60.0));
        // Round trip through the file, and into the parameters.
        let back = SensorNoiseModel::from_toml(&m.to_toml("test"), "x.toml").unwrap();
        assert_eq!(back, m);
        let mut p = Qa2000Params::default();
        back.apply(&mut p);
        assert_eq!(SensorNoiseModel::of(&p), m);
        assert_eq!(p.noise.lines, Qa2000Params::default().noise.lines);
    }

    #[test]
    fn a_bad_model_file_names_the_field_and_value() {
        let e = SensorNoiseModel::from_toml(
            "white_ug_rt_hz = 4.0\nbias_instability_ug = 1.0\nbias_correlation_s = -3.0\n\
             bias_random_walk_ug_per_rt_s = 0.0\n",
            "m.toml",
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.contains("m.toml") && e.contains("bias_correlation_s = -3"),
            "{e}"
        );
        let e = SensorNoiseModel::from_toml("white = 1\n", "m.toml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("m.toml") && e.contains("white"), "{e}");
    }

    #[test]
    fn kalibr_yaml_is_si_and_has_no_gyroscope_values() {
        // N = 3 µG/√Hz → 3e-6·9.80665 = 2.941995e-5 m/s²/√Hz.
        let y = kalibr_yaml(&fit(3e-6, 0.0, f64::NAN, 1e-6), 300.0, "t");
        assert!(
            y.contains("accelerometer_noise_density: 2.941995e-5"),
            "{y}"
        );
        assert!(y.contains("accelerometer_random_walk: 9.806650e-6"), "{y}");
        assert!(y.contains("update_rate: 300"));
        assert!(!y.lines().any(|l| l.starts_with("gyroscope")));
    }
}
