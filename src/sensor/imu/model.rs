//! The six-axis IMU model: three QA2000 accelerometers and three gyros, each channel
//! through its own analog chain, converter and averaging decimator.
//!
//! **Accelerometers.** Each axis is the report's QA2000 model ([`Qa2000`], Table 1:
//! bias, scale factor, non-linearity, noise spectrum), fed the *sensed* specific
//! force `f_s = M_a · f_b`, where `f_b` is the true specific force in b and `M_a` is
//! the misalignment and cross-axis matrix. Convention: `M_a[i][j]` for `i ≠ j` is the
//! sensitivity of accelerometer `i` to a true input along b's axis `j` (the
//! non-orthogonality of its sensitive axis plus its cross-axis sensitivity, which
//! first-order act alike); the diagonal is 1 plus any scale error beyond the
//! QA2000's own. The single-axis model's `misalignment_rad` and `tilt_rad` must be
//! zero here: they put a fixed fraction of gravity into the one axis, which the
//! three-axis model carries in its input instead. The QA2000 takes G: `f_s / G_MPS2`.
//!
//! **Gyros.** Per axis `i`, with `ω_s = M_g · ω_b` and the true specific force `f_b`
//! (IEEE Std 952-1997's rate-gyro model, its terms as a datasheet states them):
//!
//! ```text
//! ω_out,i = (1 + s_i + ε_i)·ω_s,i + b_i + β_i + b_GM,i(t) + b_RW,i(t) + (G_g·f_b)_i + n_i(t)
//! ```
//! - `s_i` the constant scale-factor error, `ε_i` drawn per power-up (σ = SF stability);
//! - `b_i` constant bias, `β_i` turn-on bias drawn per power-up;
//! - `b_GM` first-order Gauss–Markov bias instability (σ, τ), exact discretisation
//!   `b ← e^{−h/τ}·b + σ·√(1 − e^{−2h/τ})·w`; its Allan deviation peaks at 0.6174·σ at
//!   τ = 1.893·T (`characterise::fit`), so a datasheet's in-run bias stability B (the
//!   Allan minimum) gives σ = B / 0.6174;
//! - `b_RW` rate random walk K (Kalibr `gyroscope_random_walk`, rad/s²/√Hz):
//!   `b ← b + K·√h·w`; Allan σ(τ) = K·√(τ/3) (IEEE Std 952 Annex C);
//! - `G_g` the g-sensitivity (rad/s per m/s², 3×3: row i = gyro i);
//! - `n` the angle random walk N (Kalibr `gyroscope_noise_density`, Allan's N, the
//!   square root of the *two-sided* density): white samples of σ = N/√h, so that
//!   σ(τ) = N/√τ (the convention `characterise::model` documents);
//! - then the gyro's own response, a 2-pole Butterworth at `bandwidth_hz`.
//!
//! **Chain.** Per channel, the modern DAS profile's (`das::modern`, restated here
//! since `das` comes after `sensor` in the layer order): accelerometer current into a
//! 2000 V/A preamp (±2 G across ±5 V; [`AnalogChain`] with its 3 kHz pole and 6 V
//! clip), the gyro's rate as a voltage (±range across ±5 V), each through the 4-pole
//! Butterworth anti-alias filter at 2 kHz (Appendix B's continuous model, advanced
//! exactly), the 16-bit converter over ±5 V rounding to nearest, and the 4:1 averaging
//! decimator: 20 kHz internal steps, 5 kHz samples. [`ImuChain::economy`] is the
//! cheaper profile for long virtual runs: 4 kHz internal, 4:1 → 1 kHz, the filter at
//! 400 Hz (the same fc = raw/10 ratio, −56 dB at the folding frequency).

use super::{BodyMotion, ImuSample};
use crate::dsp::{
    AnalogButterworth4, AveragingDecimator, Biquad, ParamError, Quantiser, Rounding,
    positive_finite,
};
use crate::sensor::analog::{AnalogChain, AnalogParams};
use crate::sensor::{Gaussian, Qa2000, Qa2000Params};
use crate::units::G_IN_S2;
use nalgebra::{Matrix3, Vector3};
use std::f64::consts::{PI, SQRT_2};

/// The G the QA2000 model's input is in: the report's 386.4 in/s² (`units::G_IN_S2`)
/// at 0.0254 m/in, 9.814 56 m/s². (Kalibr files are SI and convert with this too.)
pub const G_MPS2: f64 = G_IN_S2 * 0.0254;

/// Degrees to radians, for datasheet figures.
const DEG: f64 = PI / 180.0;

/// A 3×3 matrix as rows, the form TOML and the field names use.
pub type Rows3 = [[f64; 3]; 3];

/// The identity, as rows.
pub const IDENTITY: Rows3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

fn matrix(r: &Rows3) -> Matrix3<f64> {
    Matrix3::from_fn(|i, j| r[i][j])
}

/// The converter, filter and decimator figures one profile gives every channel.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImuChain {
    /// Internal step rate (the converter's sampling rate).
    pub raw_rate_hz: f64,
    /// Samples averaged per output.
    pub decimation: u32,
    pub bits: u32,
    /// The converter's full span (±5 V → 10 V).
    pub span_v: f64,
    /// Where the analog chain clips.
    pub clip_v: f64,
    /// The 4-pole anti-alias filter's corner.
    pub filter_hz: f64,
    /// The accelerometers' transimpedance gain: 2000 V/A puts ±2 G across ±5 V.
    pub accel_gain_v_per_a: f64,
    /// The accelerometer preamp's single pole.
    pub preamp_pole_hz: f64,
}

impl Default for ImuChain {
    fn default() -> Self {
        Self::modern()
    }
}

impl ImuChain {
    /// The report's recommended DAS (§9) as `das::modern` builds it: 20 kHz, 4:1 →
    /// 5 kHz, 16 bits over ±5 V, the 4-pole filter at 2 kHz, 2000 V/A.
    pub fn modern() -> Self {
        Self {
            raw_rate_hz: 20_000.0,
            decimation: 4,
            bits: 16,
            span_v: 10.0,
            clip_v: 6.0,
            filter_hz: 2000.0,
            accel_gain_v_per_a: 2000.0,
            preamp_pole_hz: 3000.0,
        }
    }

    /// The cheaper profile for long virtual runs: 4 kHz, 4:1 → 1 kHz, filter 400 Hz.
    pub fn economy() -> Self {
        Self {
            raw_rate_hz: 4000.0,
            filter_hz: 400.0,
            ..Self::modern()
        }
    }

    pub fn step_s(&self) -> f64 {
        1.0 / self.raw_rate_hz
    }

    pub fn output_rate_hz(&self) -> f64 {
        self.raw_rate_hz / self.decimation as f64
    }

    /// One converter code, in volts.
    pub fn lsb_v(&self) -> f64 {
        self.span_v / 2f64.powi(self.bits as i32)
    }

    fn analog(&self, nominal_ma_per_g: f64) -> AnalogParams {
        AnalogParams {
            gain_v_per_a: self.accel_gain_v_per_a,
            preamp_pole_hz: self.preamp_pole_hz,
            filter_hz: self.filter_hz,
            gravity_offset_g: 0,
            clip_v: self.clip_v,
            nominal_ma_per_g,
        }
    }

    pub fn validate(&self) -> Result<(), ParamError> {
        positive_finite("chain.raw_rate_hz", self.raw_rate_hz)?;
        positive_finite("chain.span_v", self.span_v)?;
        positive_finite("chain.clip_v", self.clip_v)?;
        positive_finite("chain.filter_hz", self.filter_hz)?;
        positive_finite("chain.accel_gain_v_per_a", self.accel_gain_v_per_a)?;
        positive_finite("chain.preamp_pole_hz", self.preamp_pole_hz)?;
        if self.decimation == 0 {
            return Err(ParamError::new(
                "chain.decimation",
                self.decimation,
                "must be at least 1",
            ));
        }
        if !(1..=32).contains(&self.bits) {
            return Err(ParamError::new(
                "chain.bits",
                self.bits,
                "must be in 1..=32",
            ));
        }
        if self.filter_hz >= 0.5 * self.raw_rate_hz {
            return Err(ParamError::new(
                "chain.filter_hz",
                self.filter_hz,
                format!(
                    "must be below the folding frequency {} Hz",
                    0.5 * self.raw_rate_hz
                ),
            ));
        }
        Ok(())
    }
}

/// The three gyros' error terms (see the module doc for the equation).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GyroParams {
    /// Full scale: ±range across the converter's ±5 V.
    pub range_rad_s: f64,
    /// The gyro's own response (2-pole Butterworth).
    pub bandwidth_hz: f64,
    /// Angle random walk N, rad/s/√Hz (= rad/√s; Kalibr `gyroscope_noise_density`).
    pub arw_rad_s_rt_hz: f64,
    /// Rate random walk K, rad/s²/√Hz (Kalibr `gyroscope_random_walk`).
    pub rrw_rad_s2_rt_hz: f64,
    /// Gauss–Markov bias instability: σ and correlation time.
    pub bias_instability_rad_s: f64,
    pub bias_correlation_s: f64,
    /// Constant bias per axis.
    pub bias_rad_s: [f64; 3],
    /// 1σ of the bias drawn per axis at each power-up.
    pub bias_turn_on_rad_s: f64,
    /// Constant scale-factor error per axis.
    pub scale_factor_ppm: [f64; 3],
    /// 1σ of the scale-factor error drawn per axis at each power-up.
    pub sf_stability_ppm: f64,
    /// `M_g`: sensed rate = M_g · true rate (rows = gyros).
    pub misalignment: Rows3,
    /// `G_g`: rad/s of bias per m/s² of specific force (rows = gyros).
    pub g_sensitivity_rad_s_per_mps2: Rows3,
}

impl Default for GyroParams {
    fn default() -> Self {
        Self::adis16495_1()
    }
}

impl GyroParams {
    /// Analog Devices ADIS16495-1, a tactical-grade MEMS IMU (data sheet Rev. C,
    /// features list): ±125 °/s, in-run bias stability 0.8 °/h, angle random walk
    /// 0.09 °/√h, axis-to-axis misalignment ±0.05°. The terms its features list does
    /// not give are assumed, of the class, and named so: correlation time 50 s,
    /// turn-on bias 1σ 0.03 °/s, sensitivity error 1σ 0.1 %, linear-g sensitivity
    /// 0.0005 °/s per G on each axis, bandwidth 480 Hz, no rate random walk (the
    /// bias's wander is the Gauss–Markov term).
    pub fn adis16495_1() -> Self {
        let m = 0.05 * DEG;
        let g = 0.0005 * DEG / G_MPS2;
        Self {
            range_rad_s: 125.0 * DEG,
            bandwidth_hz: 480.0,
            // 0.09 °/√h = 0.09/60 °/√s.
            arw_rad_s_rt_hz: 0.09 / 60.0 * DEG,
            rrw_rad_s2_rt_hz: 0.0,
            // B = 0.8 °/h is the Allan minimum: σ_GM = B / 0.6174.
            bias_instability_rad_s: 0.8 / 3600.0 * DEG / 0.6174,
            bias_correlation_s: 50.0,
            bias_rad_s: [0.0; 3],
            bias_turn_on_rad_s: 0.03 * DEG,
            scale_factor_ppm: [0.0; 3],
            sf_stability_ppm: 1000.0,
            // One unit at the data sheet's bound, asymmetric (no rotation hides in it).
            misalignment: [[1.0, m, -m], [-m, 1.0, m], [m, -m, 1.0]],
            g_sensitivity_rad_s_per_mps2: [[g, 0.0, 0.0], [0.0, g, 0.0], [0.0, 0.0, g]],
        }
    }

    /// A perfect gyro (unit SF, no bias, noise or misalignment).
    pub fn ideal() -> Self {
        Self {
            arw_rad_s_rt_hz: 0.0,
            rrw_rad_s2_rt_hz: 0.0,
            bias_instability_rad_s: 0.0,
            bias_turn_on_rad_s: 0.0,
            sf_stability_ppm: 0.0,
            misalignment: IDENTITY,
            g_sensitivity_rad_s_per_mps2: [[0.0; 3]; 3],
            ..Self::adis16495_1()
        }
    }

    pub fn validate(&self, step_s: f64) -> Result<(), ParamError> {
        positive_finite("gyro.range_rad_s", self.range_rad_s)?;
        positive_finite("gyro.bandwidth_hz", self.bandwidth_hz)?;
        positive_finite("gyro.bias_correlation_s", self.bias_correlation_s)?;
        if self.bandwidth_hz >= 0.5 / step_s {
            return Err(ParamError::new(
                "gyro.bandwidth_hz",
                self.bandwidth_hz,
                format!("must be below the folding frequency {} Hz", 0.5 / step_s),
            ));
        }
        for (name, v) in [
            ("gyro.arw_rad_s_rt_hz", self.arw_rad_s_rt_hz),
            ("gyro.rrw_rad_s2_rt_hz", self.rrw_rad_s2_rt_hz),
            ("gyro.bias_instability_rad_s", self.bias_instability_rad_s),
            ("gyro.bias_turn_on_rad_s", self.bias_turn_on_rad_s),
            ("gyro.sf_stability_ppm", self.sf_stability_ppm),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ParamError::new(name, v, "must be finite and >= 0"));
            }
        }
        for (i, name) in [
            "gyro.bias_rad_s[0]",
            "gyro.bias_rad_s[1]",
            "gyro.bias_rad_s[2]",
        ]
        .into_iter()
        .enumerate()
        {
            finite(name, self.bias_rad_s[i])?;
        }
        for (i, name) in [
            "gyro.scale_factor_ppm[0]",
            "gyro.scale_factor_ppm[1]",
            "gyro.scale_factor_ppm[2]",
        ]
        .into_iter()
        .enumerate()
        {
            finite(name, self.scale_factor_ppm[i])?;
        }
        near_identity(&GYRO_MISALIGNMENT, &self.misalignment)?;
        for (i, row) in self.g_sensitivity_rad_s_per_mps2.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                finite(GYRO_G_SENSITIVITY[i][j], *v)?;
            }
        }
        Ok(())
    }
}

fn finite(name: &'static str, v: f64) -> Result<(), ParamError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(ParamError::new(name, v, "must be finite"))
    }
}

type Names3 = [[&'static str; 3]; 3];

const ACCEL_MISALIGNMENT: Names3 = [
    [
        "accel_misalignment[0][0]",
        "accel_misalignment[0][1]",
        "accel_misalignment[0][2]",
    ],
    [
        "accel_misalignment[1][0]",
        "accel_misalignment[1][1]",
        "accel_misalignment[1][2]",
    ],
    [
        "accel_misalignment[2][0]",
        "accel_misalignment[2][1]",
        "accel_misalignment[2][2]",
    ],
];
const GYRO_MISALIGNMENT: Names3 = [
    [
        "gyro.misalignment[0][0]",
        "gyro.misalignment[0][1]",
        "gyro.misalignment[0][2]",
    ],
    [
        "gyro.misalignment[1][0]",
        "gyro.misalignment[1][1]",
        "gyro.misalignment[1][2]",
    ],
    [
        "gyro.misalignment[2][0]",
        "gyro.misalignment[2][1]",
        "gyro.misalignment[2][2]",
    ],
];
const GYRO_G_SENSITIVITY: Names3 = [
    [
        "gyro.g_sensitivity_rad_s_per_mps2[0][0]",
        "gyro.g_sensitivity_rad_s_per_mps2[0][1]",
        "gyro.g_sensitivity_rad_s_per_mps2[0][2]",
    ],
    [
        "gyro.g_sensitivity_rad_s_per_mps2[1][0]",
        "gyro.g_sensitivity_rad_s_per_mps2[1][1]",
        "gyro.g_sensitivity_rad_s_per_mps2[1][2]",
    ],
    [
        "gyro.g_sensitivity_rad_s_per_mps2[2][0]",
        "gyro.g_sensitivity_rad_s_per_mps2[2][1]",
        "gyro.g_sensitivity_rad_s_per_mps2[2][2]",
    ],
];
const ACCEL_AXIS: [&str; 3] = ["accel[0]", "accel[1]", "accel[2]"];

/// A small-angle matrix: every entry within 0.1 of the identity's.
fn near_identity(names: &Names3, m: &Rows3) -> Result<(), ParamError> {
    for i in 0..3 {
        for j in 0..3 {
            let v = m[i][j];
            let off = v - if i == j { 1.0 } else { 0.0 };
            if !(v.is_finite() && off.abs() <= 0.1) {
                return Err(ParamError::new(
                    names[i][j],
                    v,
                    "must be finite and within 0.1 of the identity's entry (a small-angle model)",
                ));
            }
        }
    }
    Ok(())
}

/// Everything the IMU needs.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImuParams {
    /// One QA2000 per b-axis (x, y, z); `misalignment_rad` and `tilt_rad` zero.
    pub accel: [Qa2000Params; 3],
    /// `M_a`: sensed specific force = M_a · true (rows = accelerometers).
    pub accel_misalignment: Rows3,
    pub gyro: GyroParams,
    pub chain: ImuChain,
}

impl Default for ImuParams {
    /// The QA2000's Table 1 grade on each axis with its 2 mrad misalignment as
    /// the cross-axis terms (asymmetric), the ADIS16495-1 gyros, the modern chain.
    fn default() -> Self {
        let a = Self::qa2000_axis();
        let m = Qa2000Params::default().misalignment_rad;
        Self {
            accel: [a.clone(), a.clone(), a],
            accel_misalignment: [[1.0, m, -m], [-m, 1.0, m], [m, -m, 1.0]],
            gyro: GyroParams::default(),
            chain: ImuChain::modern(),
        }
    }
}

/// A digital filter's group delay at DC, samples: Σk·b_k/Σb_k − Σk·a_k/Σa_k (a₀ = 1).
fn biquad_dc_delay_samples(q: &Biquad) -> f64 {
    (q.b1 + 2.0 * q.b2) / (q.b0 + q.b1 + q.b2) - (q.a1 + 2.0 * q.a2) / (1.0 + q.a1 + q.a2)
}

/// The 4-pole analog Butterworth's group delay at DC is Σ sin((2k − 1)π/8)/ω_c over its
/// four poles (each −σ + jω on the unit circle contributes σ/|p|²).
pub fn butterworth4_dc_delay_s(fc_hz: f64) -> f64 {
    let s: f64 = (1..=4).map(|k| ((2 * k - 1) as f64 * PI / 8.0).sin()).sum();
    s / (2.0 * PI * fc_hz)
}

impl ImuParams {
    /// Each chain's group delay at DC, s — (accelerometers, gyros) — the lag of the
    /// samples behind the motion, block by block as the model implements them: the
    /// sensor's own 2-pole response (a digital biquad at the raw rate: from its
    /// coefficients), the accelerometer preamp's discrete pole ((1 − α)/α samples),
    /// the 4-pole anti-alias filter (advanced exactly: the analog figure), less half a
    /// raw step for the averaging (its D values end at the sample's instant, an
    /// interval mean's centre is D/2 steps back, theirs (D − 1)/2). The estimate lags
    /// the truth by as much, so a pose is extrapolated over it
    /// ([`crate::lab::arm_lab::ArmLabConfig::delay_compensation`]).
    pub fn group_delay_s(&self) -> (f64, f64) {
        let h = self.chain.step_s();
        let fs = 1.0 / h;
        let accel_bw = self.accel[0].bandwidth_hz;
        let own = |bw: f64| biquad_dc_delay_samples(&Biquad::lowpass(bw, fs, 1.0 / SQRT_2)) * h;
        let alpha = 1.0 - (-2.0 * PI * self.chain.preamp_pole_hz * h).exp();
        let preamp = (1.0 - alpha) / alpha * h;
        let aa = butterworth4_dc_delay_s(self.chain.filter_hz);
        (
            own(accel_bw) + preamp + aa - 0.5 * h,
            own(self.gyro.bandwidth_hz) + aa - 0.5 * h,
        )
    }

    /// Table 1's QA2000 as one axis of the three: its single-axis gravity terms off.
    pub fn qa2000_axis() -> Qa2000Params {
        Qa2000Params {
            misalignment_rad: 0.0,
            tilt_rad: 0.0,
            ..Qa2000Params::default()
        }
    }

    /// Perfect sensors on the given chain (tests of the signal path).
    pub fn ideal(chain: ImuChain) -> Self {
        let a = Qa2000Params::ideal();
        Self {
            accel: [a.clone(), a.clone(), a],
            accel_misalignment: IDENTITY,
            gyro: GyroParams::ideal(),
            chain,
        }
    }

    pub fn validate(&self) -> Result<(), ParamError> {
        self.chain.validate()?;
        let h = self.chain.step_s();
        for (k, a) in self.accel.iter().enumerate() {
            let axis = |e: ParamError| ParamError {
                reason: format!("{} (accelerometer {})", e.reason, ACCEL_AXIS[k]),
                ..e
            };
            if a.misalignment_rad != 0.0 {
                return Err(ParamError::new(
                    "accel.misalignment_rad",
                    a.misalignment_rad,
                    format!(
                        "must be 0 on {}: the three-axis model's misalignment is accel_misalignment",
                        ACCEL_AXIS[k]
                    ),
                ));
            }
            if a.tilt_rad != 0.0 {
                return Err(ParamError::new(
                    "accel.tilt_rad",
                    a.tilt_rad,
                    format!(
                        "must be 0 on {}: gravity reaches the three axes through the specific force",
                        ACCEL_AXIS[k]
                    ),
                ));
            }
            a.validate(h).map_err(axis)?;
            if a.noise.lines.len() > 4 {
                return Err(ParamError::new(
                    "accel.noise.lines",
                    a.noise.lines.len(),
                    format!("at most 4 lines ({})", ACCEL_AXIS[k]),
                ));
            }
            self.chain
                .analog(a.scale_factor_ma_per_g)
                .validate(h)
                .map_err(axis)?;
        }
        near_identity(&ACCEL_MISALIGNMENT, &self.accel_misalignment)?;
        self.gyro.validate(h)
    }
}

/// One gyro axis: the error terms, then its own response.
#[derive(Debug, Clone)]
struct GyroAxis {
    sf: f64,
    bias_rad_s: f64,
    gm_rad_s: f64,
    gm_decay: f64,
    gm_drive: f64,
    rw_rad_s: f64,
    rw_drive: f64,
    white_sigma: f64,
    response: Biquad,
    rng: Gaussian,
}

impl GyroAxis {
    fn new(p: &GyroParams, axis: usize, h: f64, seed: u64) -> Self {
        let mut rng = Gaussian::new(seed);
        let sf = 1.0 + (p.scale_factor_ppm[axis] + p.sf_stability_ppm * rng.next()) * 1e-6;
        let bias_rad_s = p.bias_rad_s[axis] + p.bias_turn_on_rad_s * rng.next();
        let gm_decay = (-h / p.bias_correlation_s).exp();
        let gm_rad_s = p.bias_instability_rad_s * rng.next();
        Self {
            sf,
            bias_rad_s,
            gm_rad_s,
            gm_decay,
            gm_drive: p.bias_instability_rad_s * (1.0 - gm_decay * gm_decay).sqrt(),
            rw_rad_s: 0.0,
            rw_drive: p.rrw_rad_s2_rt_hz * h.sqrt(),
            white_sigma: p.arw_rad_s_rt_hz / h.sqrt(),
            response: Biquad::lowpass(p.bandwidth_hz, 1.0 / h, 1.0 / SQRT_2),
            rng,
        }
    }

    /// The rate before the response, noise and the random parts' step aside.
    #[inline]
    fn deterministic(&self, sensed_rad_s: f64, g_term_rad_s: f64) -> f64 {
        self.sf * sensed_rad_s + self.bias_rad_s + self.gm_rad_s + self.rw_rad_s + g_term_rad_s
    }

    #[inline]
    fn step(&mut self, sensed_rad_s: f64, g_term_rad_s: f64) -> f64 {
        // Drawn only when present, so the terms that are off leave the rest's sequence.
        if self.gm_drive > 0.0 {
            self.gm_rad_s = self.gm_decay * self.gm_rad_s + self.gm_drive * self.rng.next();
        }
        if self.rw_drive > 0.0 {
            self.rw_rad_s += self.rw_drive * self.rng.next();
        }
        let mut x = self.deterministic(sensed_rad_s, g_term_rad_s);
        if self.white_sigma > 0.0 {
            x += self.white_sigma * self.rng.next();
        }
        self.response.step(x)
    }
}

#[derive(Debug, Clone)]
struct AccelChannel {
    sensor: Qa2000,
    chain: AnalogChain,
    decimator: AveragingDecimator,
    mps2_per_v: f64,
}

#[derive(Debug, Clone)]
struct GyroChannel {
    axis: GyroAxis,
    filter: AnalogButterworth4,
    prev_v: f64,
    decimator: AveragingDecimator,
}

/// Per-channel seeds from one: SplitMix64's finaliser over `seed + k·golden`.
fn channel_seed(seed: u64, k: u64) -> u64 {
    let mut z = seed.wrapping_add((k + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The six-axis IMU, stepped at the chain's raw rate.
#[derive(Debug, Clone)]
pub struct Imu {
    p: ImuParams,
    step_s: f64,
    k: u64,
    seq: u64,
    m_accel: Matrix3<f64>,
    m_gyro: Matrix3<f64>,
    g_sens: Matrix3<f64>,
    accel: [AccelChannel; 3],
    gyro: [GyroChannel; 3],
    quantiser: Quantiser,
    gyro_v_per_rad_s: f64,
    saturating: bool,
    saturated: bool,
}

impl Imu {
    /// A unit at power-up: `seed` fixes every per-power-up draw and every noise
    /// sample after it (channels draw from independent streams). Every field is
    /// checked; the error names it and its value.
    pub fn new(p: ImuParams, seed: u64) -> Result<Self, ParamError> {
        p.validate()?;
        let h = p.chain.step_s();
        let quantiser = Quantiser::new(p.chain.bits, p.chain.span_v, Rounding::Nearest)?;
        let mk_accel = |k: usize| -> Result<AccelChannel, ParamError> {
            let a = &p.accel[k];
            let analog = p.chain.analog(a.scale_factor_ma_per_g);
            let mps2_per_v = G_MPS2 / analog.volts_per_g();
            Ok(AccelChannel {
                sensor: Qa2000::new(a.clone(), h, channel_seed(seed, k as u64))?,
                chain: AnalogChain::new(analog, h)?,
                decimator: AveragingDecimator::new(p.chain.decimation)?,
                mps2_per_v,
            })
        };
        let mk_gyro = |k: usize| -> Result<GyroChannel, ParamError> {
            Ok(GyroChannel {
                axis: GyroAxis::new(&p.gyro, k, h, channel_seed(seed, 3 + k as u64)),
                filter: AnalogButterworth4::new(p.chain.filter_hz, h)?,
                prev_v: 0.0,
                decimator: AveragingDecimator::new(p.chain.decimation)?,
            })
        };
        let accel = [mk_accel(0)?, mk_accel(1)?, mk_accel(2)?];
        let gyro = [mk_gyro(0)?, mk_gyro(1)?, mk_gyro(2)?];
        Ok(Self {
            m_accel: matrix(&p.accel_misalignment),
            m_gyro: matrix(&p.gyro.misalignment),
            g_sens: matrix(&p.gyro.g_sensitivity_rad_s_per_mps2),
            gyro_v_per_rad_s: 0.5 * p.chain.span_v / p.gyro.range_rad_s,
            step_s: h,
            k: 0,
            seq: 0,
            accel,
            gyro,
            quantiser,
            saturating: false,
            saturated: false,
            p,
        })
    }

    pub fn params(&self) -> &ImuParams {
        &self.p
    }

    /// The internal step (1 / raw rate).
    pub fn step_s(&self) -> f64 {
        self.step_s
    }

    /// The output interval, `decimation` steps.
    pub fn sample_dt_s(&self) -> f64 {
        self.step_s * self.p.chain.decimation as f64
    }

    /// One converter code of specific force, m/s².
    pub fn accel_lsb_mps2(&self, axis: usize) -> f64 {
        self.quantiser.resolution() * self.accel[axis].mps2_per_v
    }

    /// One converter code of rate, rad/s.
    pub fn gyro_lsb_rad_s(&self) -> f64 {
        self.quantiser.resolution() / self.gyro_v_per_rad_s
    }

    /// Whether any channel clipped or hit the converter's end during the last
    /// sample's interval (the contract's sample has no flag; this is beside it).
    pub fn saturated(&self) -> bool {
        self.saturated
    }

    /// The scale-factor errors drawn at power-up: accelerometers (QA2000, fraction)
    /// and gyros (constant + drawn, fraction).
    pub fn sf_errors(&self) -> ([f64; 3], [f64; 3]) {
        (
            [0, 1, 2].map(|k| self.accel[k].sensor.sf_error()),
            [0, 1, 2].map(|k| self.gyro[k].axis.sf - 1.0),
        )
    }

    /// The accelerometers' bias now (QA2000 terms, m/s²) and the gyros' bias now
    /// (constant + turn-on + instability + walk, rad/s), before misalignment.
    pub fn biases(&self) -> (Vector3<f64>, Vector3<f64>) {
        let t = self.k as f64 * self.step_s;
        (
            Vector3::from_fn(|k, _| self.accel[k].sensor.bias_g(t) * G_MPS2),
            Vector3::from_fn(|k, _| {
                let g = &self.gyro[k].axis;
                g.bias_rad_s + g.gm_rad_s + g.rw_rad_s
            }),
        )
    }

    /// Puts every filter in the state a constant `motion` held for long leaves it in
    /// (noise aside): a unit powered up for a while.
    pub fn settle(&mut self, motion: &BodyMotion) {
        let t = self.k as f64 * self.step_s;
        let f = self.m_accel * motion.specific_force_b_mps2;
        let w = self.m_gyro * motion.omega_b_rad_s;
        let gt = self.g_sens * motion.specific_force_b_mps2;
        for (k, c) in self.accel.iter_mut().enumerate() {
            let a_g = f[k] / G_MPS2;
            c.sensor.settle(a_g, t);
            let dt = c.sensor.temp_c(t) - c.sensor.params().reference_temp_c;
            let p = c.sensor.params();
            let sf = 1.0 + c.sensor.sf_error() + p.sf_tempco_ppm_per_c * 1e-6 * dt;
            let k2 = p.nonlinearity_ug_per_g2 * 1e-6;
            let i =
                (sf * (a_g + k2 * a_g * a_g) + c.sensor.bias_g(t)) * p.scale_factor_ma_per_g * 1e-3;
            c.chain.settle(i);
        }
        for (k, c) in self.gyro.iter_mut().enumerate() {
            let x = c.axis.deterministic(w[k], gt[k]);
            c.axis.response.settle(x);
            let v = x * self.gyro_v_per_rad_s;
            c.filter.reset_to(v);
            c.prev_v = v;
        }
    }

    /// One internal step with the case's true motion at this instant; every
    /// `decimation` steps, the sample (means over its interval). No allocation.
    #[inline]
    pub fn step(&mut self, motion: &BodyMotion) -> Option<ImuSample> {
        self.k += 1;
        let t = self.k as f64 * self.step_s;
        let f = self.m_accel * motion.specific_force_b_mps2;
        let w = self.m_gyro * motion.omega_b_rad_s;
        let gt = self.g_sens * motion.specific_force_b_mps2;
        let mut accel_out = Vector3::zeros();
        let mut gyro_out = Vector3::zeros();
        let mut ready = false;
        let mut sat = false;
        for (k, c) in self.accel.iter_mut().enumerate() {
            let i = c.sensor.step(f[k] / G_MPS2, t);
            let s = c.chain.step(i);
            let q = self.quantiser.step(s.volts);
            sat |= s.clipped || q.saturated;
            if let Some(v) = c.decimator.step(q.value) {
                accel_out[k] = v * c.mps2_per_v;
                ready = true;
            }
        }
        let clip = self.p.chain.clip_v;
        for (k, c) in self.gyro.iter_mut().enumerate() {
            let v = c.axis.step(w[k], gt[k]) * self.gyro_v_per_rad_s;
            c.filter.advance(self.step_s, c.prev_v, v);
            c.prev_v = v;
            let out = c.filter.output();
            let clipped = out.abs() > clip || out.is_nan();
            let q = self.quantiser.step(if out.is_nan() {
                0.0
            } else {
                out.clamp(-clip, clip)
            });
            sat |= clipped || q.saturated;
            if let Some(v) = c.decimator.step(q.value) {
                gyro_out[k] = v / self.gyro_v_per_rad_s;
            }
        }
        self.saturating |= sat;
        if !ready {
            return None;
        }
        self.saturated = self.saturating;
        self.saturating = false;
        let seq = self.seq;
        self.seq += 1;
        let dt_s = self.sample_dt_s();
        Some(ImuSample {
            seq,
            t_s: (seq + 1) as f64 * dt_s,
            dt_s,
            gyro_rad_s: gyro_out,
            accel_mps2: accel_out,
        })
    }
}
