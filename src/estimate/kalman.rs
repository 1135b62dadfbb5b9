//! A causal 1-axis Kalman filter for a ZUPT-aided accelerometer.
//!
//! # Model
//!
//! State `x = [p, v, b, c, s, g]`: position (in), velocity (in/s), the residual
//! constant bias of the compensated acceleration `b` (in/s², the part the engine's
//! compensation has not removed), its rate `c` (in/s³), the residual scale-factor
//! error `s` (dimensionless), and the sensor's Gauss–Markov bias instability `g`
//! (in/s², zero-mean). The measured (compensated) acceleration `a_m` relates to the
//! truth as `a = a_m·(1 + s) − b − g + w_a`, so in continuous time
//!
//! ```text
//! ṗ = v,   v̇ = a_m·(1 + s) − b − g + w_a,   ḃ = c + w_b,   ċ = w_c,   ṡ = 0,
//! ġ = −g/τ + w_g
//! ```
//!
//! with white `w_a`, `w_b`, `w_c`, `w_g` of two-sided densities `q_a`, `q_b`, `q_c`,
//! `q_g`.
//!
//! - `q_a = (n₀·G)²/2 + (N_das·G)²`: `n₀` is the sensor's one-sided white floor
//!   (µG/√Hz; the QA2000 model's 4.321, [`crate::sensor::NoiseSpec`]; a one-sided
//!   density is twice the two-sided one) and `N_das` the converter's two-sided white
//!   floor ([`crate::das::floor::das_floor`]: the AD1170's conversion noise at
//!   the integration time the rate leaves, 2.6 µG/√Hz at 300 Hz — as large as the
//!   sensor's; 0 unless [`KalmanParams::with_das`] is applied). This is the floor the
//!   double integral sees: the 27 Hz and 120 Hz lines and the rising component above
//!   40 Hz integrate to bounded oscillations of a few µin (98 µG at 27 Hz: 2.2e-4 in/s,
//!   1.3e-6 in).
//! - `g`: the Gauss–Markov bias instability itself (σ 20 µG, τ 60 s from the sensor
//!   model), stationary prior σ², `q_g = 2σ²/τ`. Bounded: over a set of 625 s its
//!   variance stays σ², where a random walk of the same short-term density grew to
//!   `2σ²·625/60` (the share of runs within 2σ was 100 % in scheme 1 under Formula).
//!   The engine folds only `b` and `c` into its compensation (their values are
//!   constants); `g` keeps its absolute meaning and its mean decays to 0.
//! - `q_b = K²`: a random walk of the bias, from the sensor's (IEEE 1293's K, 0 in
//!   the Table 1 model) and the converters' offset walk (`das_floor`: 2 µV/√s per
//!   AD1170, calibration off) in quadrature.
//! - `q_c` (default 0) and the prior of `c` (default 0): a bias *rate* comes from a
//!   temperature ramp (30 µG/°C), and the default lab holds its temperature, so the
//!   state is present but inert unless configured.
//! - `s`: prior σ from the sensor's scale-factor stability (500 ppm); 0 switches the
//!   state off (it then never moves). No process noise: the scale factor is constant
//!   over a session.
//!
//! # Discretisation
//!
//! Over one sample period `dt` the input is held at the trapezoid's mean
//! `ā = (a_{k−1} + a_k)/2` (`a_k` itself at the very first sample), which makes
//! the mean propagation the engine's trapezoid twice (`v += ā·dt`,
//! `p += (v_{k−1} + v_k)·dt/2`). With `ā` constant the continuous system is linear;
//! without `g` its matrix `A` is nilpotent (`A⁴ = 0`), so `Φ = I + A·dt + A²dt²/2 +
//! A³dt³/6` and `Q = ∫₀^dt Φ(τ)·G·Qc·Gᵀ·Φ(τ)ᵀ dτ` are exact, entries worked out in
//! [`Kalman::set_dt`]. Exact means: at sample instants the covariance is the
//! continuous model's, e.g. white `w_a` alone gives `σ_p(t)² = q_a·t³/3` (tested).
//! `g`'s column of Φ is exact (`e^{−dt/τ}` and its integrals) and so is its own
//! variance `σ²(1 − e^{−2dt/τ})`; its cross terms in Q are the random walk's, whose
//! relative error is of order `dt/τ` (6e-5 at 300 Hz).
//!
//! # Measurements
//!
//! Scalar, each with its own variance, applied in Joseph form
//! `P ← (I − KH)·P·(I − KH)ᵀ + K·R·Kᵀ` and symmetrised, so `P` stays symmetric and
//! positive semi-definite even with `R` → 0 or a state whose variance is 0.
//! - Zero velocity: **one measurement per sample of a ZUPT window**. Under the model
//!   a still table has `v = 0` at every instant; measuring it once at each end of the
//!   window would give the same bias information (the mean of `a_m` over the window,
//!   variance `q_a/T_w`), but per-sample fixes also hold the position through the
//!   window, as the report's ZUPT does. Their `R` (default (2.2e-4 in/s)²) is the
//!   27 Hz line's velocity amplitude, `98 µG·G/(2π·27 Hz)`, which the white model does
//!   not carry and which would otherwise be read as bias.
//! - Position (a reference station, the encoder at a base): `R` from the encoder's
//!   quantisation, one count (1/64 000 in) over √12.

use crate::dsp::ParamError;
use crate::table::units::COUNTS_PER_INCH;
use crate::units::G_IN_S2;
use nalgebra::{SMatrix, SVector};

/// Number of states.
pub const N: usize = 6;
pub type State = SVector<f64, N>;
pub type Cov = SMatrix<f64, N, N>;
/// A measurement row.
pub type Row = SMatrix<f64, 1, N>;

/// Indices into the state.
pub const P: usize = 0;
pub const V: usize = 1;
pub const B: usize = 2;
pub const C: usize = 3;
pub const S: usize = 4;
pub const GM: usize = 5;

/// The filter's noise model and measurement variances.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KalmanParams {
    /// White acceleration floor, one-sided, µG/√Hz.
    pub accel_noise_ug_rt_hz: f64,
    /// The converter's white floor, two-sided (Allan N), µG/√Hz (0: none).
    pub das_noise_ug_rt_hz: f64,
    /// Gauss–Markov bias instability: σ and correlation time (the state `g`).
    pub bias_instability_ug: f64,
    pub bias_correlation_s: f64,
    /// Random walk of the constant bias `b`, µG/√s (sensor and converter together).
    pub bias_random_walk_ug_per_rt_s: f64,
    /// σ of the step in the constant bias at a converter self-calibration (the old
    /// offset gone, a new one drawn: √2 × the calibrated offset's σ), µG.
    pub das_recalibration_ug: f64,
    /// Random walk of the bias rate, µG/s per √s (two-sided density `q_c` = square).
    pub bias_rate_noise_ug_per_s_rt_s: f64,
    /// Prior σ of the residual bias and its rate at start.
    pub initial_bias_ug: f64,
    pub initial_bias_rate_ug_per_s: f64,
    /// Prior σ of the scale-factor error; 0: no scale-factor state.
    pub scale_factor_sigma_ppm: f64,
    /// σ of a zero-velocity measurement.
    pub zero_velocity_sigma_in_s: f64,
    /// σ of a position measurement.
    pub position_fix_sigma_in: f64,
}

impl Default for KalmanParams {
    /// From the QA2000 model's defaults ([`crate::sensor::Qa2000Params`]).
    fn default() -> Self {
        Self::from_sensor(&crate::sensor::Qa2000Params::default())
    }
}

impl KalmanParams {
    /// The filter's model of a simulated (or datasheet) sensor: its white floor, its
    /// Gauss–Markov instability, its scale-factor stability, and a bias prior of the
    /// turn-on draw and the misalignment's gravity leak together (500 µG and
    /// 2 mrad·1 G = 2000 µG by default: √(500² + 2000²) = 2062 µG).
    pub fn from_sensor(p: &crate::sensor::Qa2000Params) -> Self {
        let leak_ug = p.misalignment_rad.abs() * 1e6;
        Self {
            accel_noise_ug_rt_hz: p.noise.white_ug_rt_hz,
            das_noise_ug_rt_hz: 0.0,
            das_recalibration_ug: 0.0,
            bias_instability_ug: p.bias_instability_ug,
            bias_correlation_s: p.bias_correlation_s,
            bias_random_walk_ug_per_rt_s: p.bias_random_walk_ug_per_rt_s,
            bias_rate_noise_ug_per_s_rt_s: 0.0,
            initial_bias_ug: p.bias_turn_on_ug.hypot(leak_ug),
            // A temperature ramp's bias rate (0 when the temperature is held).
            initial_bias_rate_ug_per_s: (p.bias_tempco_ug_per_c * p.temp_rate_c_per_s).abs(),
            scale_factor_sigma_ppm: p.sf_stability_ppm,
            // The 27 Hz line's velocity amplitude: 98 µG·386.4/(2π·27).
            zero_velocity_sigma_in_s: 98e-6 * G_IN_S2 / (2.0 * std::f64::consts::PI * 27.0),
            position_fix_sigma_in: 1.0 / COUNTS_PER_INCH / 12f64.sqrt(),
        }
    }

    /// The converter's floor added ([`crate::das::floor::das_floor`]): its
    /// white noise to `q_a`, its offset walk to the bias random walk (quadrature).
    pub fn with_das(mut self, floor: &crate::das::floor::DasFloor) -> Self {
        self.das_noise_ug_rt_hz = floor.white_g_rt_hz * 1e6;
        self.das_recalibration_ug = floor.calibration_offset_g * 1e6 * 2f64.sqrt();
        self.bias_random_walk_ug_per_rt_s = self
            .bias_random_walk_ug_per_rt_s
            .hypot(floor.random_walk_g_per_rt_s * 1e6);
        self
    }

    pub fn validate(&self) -> Result<(), ParamError> {
        for (name, v) in [
            ("accel_noise_ug_rt_hz", self.accel_noise_ug_rt_hz),
            ("das_noise_ug_rt_hz", self.das_noise_ug_rt_hz),
            ("das_recalibration_ug", self.das_recalibration_ug),
            ("bias_instability_ug", self.bias_instability_ug),
            (
                "bias_random_walk_ug_per_rt_s",
                self.bias_random_walk_ug_per_rt_s,
            ),
            (
                "bias_rate_noise_ug_per_s_rt_s",
                self.bias_rate_noise_ug_per_s_rt_s,
            ),
            ("initial_bias_ug", self.initial_bias_ug),
            (
                "initial_bias_rate_ug_per_s",
                self.initial_bias_rate_ug_per_s,
            ),
            ("scale_factor_sigma_ppm", self.scale_factor_sigma_ppm),
            ("zero_velocity_sigma_in_s", self.zero_velocity_sigma_in_s),
            ("position_fix_sigma_in", self.position_fix_sigma_in),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ParamError::new(name, v, "must be finite and >= 0"));
            }
        }
        if !(self.bias_correlation_s.is_finite() && self.bias_correlation_s > 0.0) {
            return Err(ParamError::new(
                "bias_correlation_s",
                self.bias_correlation_s,
                "must be finite and > 0",
            ));
        }
        Ok(())
    }

    /// `q_a`, (in/s²)²/Hz two-sided: the sensor's (one-sided, halved) and the
    /// converter's (two-sided).
    pub fn q_accel(&self) -> f64 {
        let n = self.accel_noise_ug_rt_hz * 1e-6 * G_IN_S2;
        let d = self.das_noise_ug_rt_hz * 1e-6 * G_IN_S2;
        n * n / 2.0 + d * d
    }

    /// `q_b = K²`, (in/s²)²/s: the constant bias's random walk.
    pub fn q_bias(&self) -> f64 {
        let k = self.bias_random_walk_ug_per_rt_s * 1e-6 * G_IN_S2;
        k * k
    }

    /// `q_g = 2σ²/τ`, (in/s²)²/s: the Gauss–Markov state's drive.
    pub fn q_gauss_markov(&self) -> f64 {
        let s = self.gm_sigma_in_s2();
        if self.bias_correlation_s > 0.0 {
            2.0 * s * s / self.bias_correlation_s
        } else {
            0.0
        }
    }

    /// The Gauss–Markov state's stationary σ, in/s².
    pub fn gm_sigma_in_s2(&self) -> f64 {
        self.bias_instability_ug * 1e-6 * G_IN_S2
    }

    /// `q_c`, (in/s³)²/s.
    pub fn q_bias_rate(&self) -> f64 {
        let s = self.bias_rate_noise_ug_per_s_rt_s * 1e-6 * G_IN_S2;
        s * s
    }

    /// The prior covariance at start: position and velocity known (the engine's
    /// frame starts where it is, at rest), bias, bias rate and scale factor from the
    /// priors, the Gauss–Markov state at its stationary variance.
    pub fn initial_covariance(&self) -> Cov {
        let mut p = Cov::zeros();
        p[(GM, GM)] = self.gm_sigma_in_s2().powi(2);
        p[(B, B)] = (self.initial_bias_ug * 1e-6 * G_IN_S2).powi(2);
        p[(C, C)] = (self.initial_bias_rate_ug_per_s * 1e-6 * G_IN_S2).powi(2);
        p[(S, S)] = (self.scale_factor_sigma_ppm * 1e-6).powi(2);
        p
    }
}

/// The filter. Every per-sample method is allocation-free.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kalman {
    params: KalmanParams,
    dt_s: f64,
    x: State,
    p: Cov,
    /// The input-free part of Φ (the `s` column is filled per step).
    phi0: Cov,
    q: Cov,
    /// The previous sample's input (the trapezoid's history); NaN before the first.
    a_prev: f64,
    /// Φ of the last prediction (for the smoother).
    last_phi: Cov,
}

impl Kalman {
    pub fn new(params: KalmanParams, dt_s: f64) -> Self {
        let mut k = Self {
            params,
            dt_s,
            x: State::zeros(),
            p: params.initial_covariance(),
            phi0: Cov::identity(),
            q: Cov::zeros(),
            a_prev: f64::NAN,
            last_phi: Cov::identity(),
        };
        k.set_dt(dt_s);
        k
    }

    pub fn params(&self) -> &KalmanParams {
        &self.params
    }

    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// A new sample period: Φ and Q again, state and covariance kept.
    pub fn set_dt(&mut self, dt: f64) {
        self.dt_s = dt;
        let (d2, d3, d4, d5, d6, d7) = (
            dt * dt,
            dt.powi(3),
            dt.powi(4),
            dt.powi(5),
            dt.powi(6),
            dt.powi(7),
        );
        // Φ = I + A·dt + A²·dt²/2 + A³·dt³/6, A: p ← v, v ← −b (+ ā·s), b ← c.
        let mut phi = Cov::identity();
        phi[(P, V)] = dt;
        phi[(P, B)] = -d2 / 2.0;
        phi[(P, C)] = -d3 / 6.0;
        phi[(V, B)] = -dt;
        phi[(V, C)] = -d2 / 2.0;
        phi[(B, C)] = dt;
        // g: ġ = −g/τ, entering v̇ as −g. With β = 1/τ and e = e^{−β·dt}:
        // Φ_gg = e, Φ_vg = −(1 − e)/β, Φ_pg = −(dt − (1 − e)/β)/β; the latter two by
        // their series when β·dt is small (the closed forms cancel catastrophically).
        let beta = 1.0 / self.params.bias_correlation_s;
        let x = beta * dt;
        phi[(GM, GM)] = (-x).exp();
        if x < 1e-3 {
            phi[(V, GM)] = -dt * (1.0 - x / 2.0 + x * x / 6.0);
            phi[(P, GM)] = -d2 / 2.0 * (1.0 - x / 3.0 + x * x / 12.0);
        } else {
            let one_minus_e = -(-x).exp_m1();
            phi[(V, GM)] = -one_minus_e / beta;
            phi[(P, GM)] = -(dt - one_minus_e / beta) / beta;
        }
        self.phi0 = phi;
        // Q = Σ q_i ∫₀^dt u_i(τ)·u_i(τ)ᵀ dτ with u_i = Φ(τ)·e_i:
        //   u_v = [τ, 1, 0, 0, 0], u_b = [−τ²/2, −τ, 1, 0, 0],
        //   u_c = [−τ³/6, −τ²/2, τ, 1, 0] (the s column of Φ carries no noise).
        let (qa, qb, qc) = (
            self.params.q_accel(),
            self.params.q_bias(),
            self.params.q_bias_rate(),
        );
        let qg = self.params.q_gauss_markov();
        let mut q = Cov::zeros();
        let mut set = |i: usize, j: usize, v: f64| {
            q[(i, j)] = v;
            q[(j, i)] = v;
        };
        // b's and g's drives reach p and v alike (to first order in dt/τ for g).
        let qbg = qb + qg;
        set(P, P, qa * d3 / 3.0 + qbg * d5 / 20.0 + qc * d7 / 252.0);
        set(P, V, qa * d2 / 2.0 + qbg * d4 / 8.0 + qc * d6 / 72.0);
        set(P, B, -qb * d3 / 6.0 - qc * d5 / 30.0);
        set(P, C, -qc * d4 / 24.0);
        set(V, V, qa * dt + qbg * d3 / 3.0 + qc * d5 / 20.0);
        set(V, B, -qb * d2 / 2.0 - qc * d4 / 8.0);
        set(V, C, -qc * d3 / 6.0);
        set(B, B, qb * dt + qc * d3 / 3.0);
        set(B, C, qc * d2 / 2.0);
        set(C, C, qc * dt);
        // w_g: u_g = [Φ_pg(τ), Φ_vg(τ), 0, 0, 0, e^{−τ/τ_c}] — the random walk's
        // terms (u_g ≈ [−τ²/2, −τ, 0, 0, 0, 1]) to first order in dt/τ_c, and g's own
        // variance exact.
        set(P, GM, -qg * d3 / 6.0);
        set(V, GM, -qg * d2 / 2.0);
        let s2 = self.params.gm_sigma_in_s2().powi(2);
        set(
            GM,
            GM,
            -s2 * (-2.0 * dt / self.params.bias_correlation_s).exp_m1(),
        );
        self.q = q;
    }

    pub fn state(&self) -> &State {
        &self.x
    }

    pub fn covariance(&self) -> &Cov {
        &self.p
    }

    pub fn position_in(&self) -> f64 {
        self.x[P]
    }

    pub fn velocity_in_s(&self) -> f64 {
        self.x[V]
    }

    /// 1-σ of the position.
    pub fn position_sigma_in(&self) -> f64 {
        self.p[(P, P)].max(0.0).sqrt()
    }

    pub fn velocity_sigma_in_s(&self) -> f64 {
        self.p[(V, V)].max(0.0).sqrt()
    }

    /// 1-σ of the whole residual bias `b + g`.
    pub fn bias_sigma_in_s2(&self) -> f64 {
        (self.p[(B, B)] + self.p[(GM, GM)] + 2.0 * self.p[(B, GM)])
            .max(0.0)
            .sqrt()
    }

    /// The position's covariance with the scale-factor error over the latter's σ
    /// (in; 0 without a scale-factor state): two positions whose errors share only
    /// the scale factor have covariance `k₁·k₂`.
    pub fn position_scale_cov_in(&self) -> f64 {
        let ss = self.p[(S, S)];
        if ss > 0.0 {
            self.p[(P, S)] / ss.sqrt()
        } else {
            0.0
        }
    }

    /// Φ of the last [`Kalman::predict`].
    pub fn last_transition(&self) -> &Cov {
        &self.last_phi
    }

    /// The process noise of one step.
    pub fn process_noise(&self) -> &Cov {
        &self.q
    }

    /// Propagates one sample period with this sample's compensated acceleration.
    #[inline]
    pub fn predict(&mut self, accel_in_s2: f64) {
        let dt = self.dt_s;
        // Before the first sample there is no history: the input is held.
        let a = if self.a_prev.is_nan() {
            accel_in_s2
        } else {
            0.5 * (self.a_prev + accel_in_s2)
        };
        self.a_prev = accel_in_s2;
        let mut phi = self.phi0;
        phi[(P, S)] = a * dt * dt / 2.0;
        phi[(V, S)] = a * dt;
        let mut x = phi * self.x;
        x[P] += a * dt * dt / 2.0;
        x[V] += a * dt;
        self.x = x;
        let p = phi * self.p * phi.transpose() + self.q;
        self.p = (p + p.transpose()) * 0.5;
        self.last_phi = phi;
    }

    /// A scalar measurement `z = H·x + r`; returns the innovation (0 when the
    /// measurement carries no information: `H·P·Hᵀ + R = 0`).
    #[inline]
    pub fn update(&mut self, h: &Row, z: f64, r: f64) -> f64 {
        let ph = self.p * h.transpose();
        let s = (h * ph)[(0, 0)] + r;
        let y = z - (h * self.x)[(0, 0)];
        if !(s > 0.0 && s.is_finite()) {
            return 0.0;
        }
        let k = ph / s;
        self.x += k * y;
        let ikh = Cov::identity() - k * h;
        let p = ikh * self.p * ikh.transpose() + k * k.transpose() * r;
        self.p = (p + p.transpose()) * 0.5;
        y
    }

    /// A position fix applied with the gain the report's formulas use (not the
    /// optimal one): the position set to the fix, and `scale_gain` of the relative
    /// innovation `(z − p̂)/p̂` taken into the scale factor (1 for calibrate_QA2000 and
    /// M1, ½ for M2), nothing else learnt. Joseph's form holds for any gain, so the
    /// covariance is that of the formulas' estimate — a scale factor computed from one
    /// move carries the move's whole position error over its distance.
    #[inline]
    pub fn update_position_formula(
        &mut self,
        position_in: f64,
        sigma_in: f64,
        scale_gain: f64,
        computed_in: f64,
    ) -> f64 {
        let h = Self::row(P);
        let r = sigma_in * sigma_in;
        let y = position_in - self.x[P];
        let mut k = State::zeros();
        k[P] = 1.0;
        if computed_in.abs() > 0.0 && computed_in.is_finite() {
            k[S] = scale_gain / computed_in;
        }
        self.x += k * y;
        let ikh = Cov::identity() - k * h;
        let p = ikh * self.p * ikh.transpose() + k * k.transpose() * r;
        self.p = (p + p.transpose()) * 0.5;
        y
    }

    fn row(i: usize) -> Row {
        let mut h = Row::zeros();
        h[(0, i)] = 1.0;
        h
    }

    /// Zero velocity, with the configured σ.
    #[inline]
    pub fn update_zero_velocity(&mut self) -> f64 {
        let r = self.params.zero_velocity_sigma_in_s.powi(2);
        self.update(&Self::row(V), 0.0, r)
    }

    /// Zero mean velocity over the last `samples` sample periods (the table at
    /// rest through them), given the filter's own velocity estimates over them,
    /// `mean_estimate_in_s`. Returns the innovation (−`mean_estimate_in_s`).
    ///
    /// Read backwards through Φ (`v_k = v_{k−1} − (b + g)·dt + a·dt`), the velocity
    /// `j` periods ago is `v_k + j·dt·(b + g)` less the measured input, so the mean
    /// over `j = 0..N−1` is `H·x` with `H = e_v + (N−1)·dt/2·(e_b + e_g)` plus a known
    /// part; the measurement is `z = H·x̂ − mean(v̂)`. Its noise is what that leaves
    /// out: the white input's walk within the window, `v_k − mean` of variance
    /// `q_a·dt·Σ_{0<i<N}(1 − i/N)² = q_a·dt·(N − 1)(2N − 1)/(6N) ≈ q_a·T/3` (T = N·dt), and `line_sigma_in_s`, what
    /// the caller's window does not cancel of a periodic input (the 27 Hz line).
    /// The bias ramp is in H, so a fix does not mistake half a window's ramp for
    /// velocity.
    #[inline]
    pub fn update_mean_zero_velocity(
        &mut self,
        samples: u32,
        mean_estimate_in_s: f64,
        line_sigma_in_s: f64,
        hold_position: bool,
    ) -> f64 {
        let n = f64::from(samples.max(1));
        let dt = self.dt_s;
        let mut h = Self::row(V);
        h[(0, B)] = (n - 1.0) * dt / 2.0;
        h[(0, GM)] = (n - 1.0) * dt / 2.0;
        let z = (h * self.x)[(0, 0)] - mean_estimate_in_s;
        // Σ_{i=1}^{N−1} (1 − i/N)² = (N − 1)(2N − 1)/(6N).
        let walk = (n - 1.0) * (2.0 * n - 1.0) / (6.0 * n) * self.params.q_accel() * dt;
        let r = walk + line_sigma_in_s * line_sigma_in_s;
        self.update_consider(&h, z, r, false, hold_position)
    }

    /// Zero velocity with the scale factor as a *consider* state (Schmidt): the
    /// other states take their optimal gains, the scale factor's is 0, and Joseph's
    /// form gives the covariance of that estimate. Every commanded ZUPT and Reset,
    /// under both estimators: at rest nothing informs the scale factor (under
    /// Formula it changes only by its own updates — calibration, M1, M2; under Kalman
    /// a ZUPT taken too early taught it the motion it still saw). `hold_position`:
    /// the position is a consider state too ([`Kalman::update_consider`]).
    #[inline]
    pub fn update_zero_velocity_consider_scale(&mut self, hold_position: bool) -> f64 {
        let r = self.params.zero_velocity_sigma_in_s.powi(2);
        self.update_consider(&Self::row(V), 0.0, r, true, hold_position)
    }

    /// A scalar measurement in which the scale factor (`consider_scale`) and the
    /// position (`hold_position`) take no gain (Schmidt: their estimates stay, the
    /// other states take their optimal gains, and Joseph's form gives the covariance
    /// of that estimate). A degraded position holds: after a gap while moving its
    /// error and the velocity's are modelled as one unseen constant acceleration,
    /// fully correlated, so a zero velocity would "tell" the position — and the
    /// accelerations a gap hides are no constant (σ fell from 1200 to 0.011 in with
    /// the error 20 in).
    #[inline]
    pub fn update_consider(
        &mut self,
        h: &Row,
        z: f64,
        r: f64,
        consider_scale: bool,
        hold_position: bool,
    ) -> f64 {
        let ph = self.p * h.transpose();
        let s = (h * ph)[(0, 0)] + r;
        let y = z - (h * self.x)[(0, 0)];
        if !(s > 0.0 && s.is_finite()) {
            return 0.0;
        }
        let mut k = ph / s;
        if consider_scale {
            k[S] = 0.0;
        }
        if hold_position {
            k[P] = 0.0;
        }
        self.x += k * y;
        let ikh = Cov::identity() - k * h;
        let p = ikh * self.p * ikh.transpose() + k * k.transpose() * r;
        self.p = (p + p.transpose()) * 0.5;
        y
    }

    /// A position fix with σ `sigma_in` (the configured one when `None`).
    #[inline]
    pub fn update_position(&mut self, position_in: f64, sigma_in: Option<f64>) -> f64 {
        let s = sigma_in.unwrap_or(self.params.position_fix_sigma_in);
        self.update(&Self::row(P), position_in, s * s)
    }

    /// Sets a state component without learning anything from it (a new frame, or an
    /// assertion the estimator is not to use): the value, and its row and column of
    /// the covariance zeroed.
    #[inline]
    pub fn assign(&mut self, i: usize, value: f64) {
        self.x[i] = value;
        for j in 0..N {
            self.p[(i, j)] = 0.0;
            self.p[(j, i)] = 0.0;
        }
    }

    /// The compensation in front of the filter grew by `bias_in_s2` and
    /// `bias_rate_in_s3` (of compensated acceleration): the residual states shrink by
    /// as much, so the total the filter believes in is unchanged, and so does the held
    /// input. The covariance is unchanged.
    #[inline]
    pub fn rebase_bias(&mut self, bias_in_s2: f64, bias_rate_in_s3: f64) {
        self.x[B] -= bias_in_s2;
        self.x[C] -= bias_rate_in_s3;
        self.a_prev -= bias_in_s2;
    }

    /// The compensation's scale factor went from `old` to `new`: the residual
    /// `s` is re-expressed so that `old·(1 + s) = new·(1 + s')`, its variance by
    /// the same ratio squared.
    /// Returns the ratio `old/new` applied to `s` (None: nothing changed), the
    /// smoother's transition for this step.
    #[inline]
    pub fn rebase_scale_factor(&mut self, old: f64, new: f64) -> Option<f64> {
        if !(old.is_finite() && new.is_finite() && new != 0.0) || old == new {
            return None;
        }
        let ratio = old / new;
        self.x[S] = ratio * (1.0 + self.x[S]) - 1.0;
        for j in 0..N {
            self.p[(S, j)] *= ratio;
            self.p[(j, S)] *= ratio;
        }
        self.a_prev *= new / old;
        Some(ratio)
    }

    /// The residual constant bias and bias rate, zeroed: the caller folds them into
    /// its compensation (the held input moves with them; the covariance stays). The
    /// Gauss–Markov state is not a constant and stays in the filter.
    #[inline]
    pub fn take_bias(&mut self) -> (f64, f64) {
        let (b, c) = (self.x[B], self.x[C]);
        self.x[B] = 0.0;
        self.x[C] = 0.0;
        self.a_prev -= b;
        (b, c)
    }

    /// The sample clock stopped for `elapsed_s` with the table at rest (a SCAL, a DAS
    /// restart): no sample was integrated, so position and velocity neither move nor
    /// gain uncertainty (the velocity's error is what it was: the bias is integrated
    /// only through samples), while the bias processes run on over the elapsed time —
    /// `b ← b + c·Δ`, `g ← e^{−Δ/τ}·g`, with their drives exactly: `Q_bb = q_b·Δ +
    /// q_c·Δ³/3`, `Q_bc = q_c·Δ²/2`, `Q_cc = q_c·Δ`, `Q_gg = σ²(1 − e^{−2Δ/τ})`. The
    /// trapezoid's history is kept (the table is at rest on both sides). Φ is kept as
    /// [`Kalman::last_transition`] for the smoother. A non-positive or non-finite
    /// `elapsed_s` changes nothing (Φ = I).
    #[inline]
    pub fn pause(&mut self, elapsed_s: f64) {
        let mut phi = Cov::identity();
        if !(elapsed_s.is_finite() && elapsed_s > 0.0) {
            self.last_phi = phi;
            return;
        }
        let d = elapsed_s;
        let e = (-d / self.params.bias_correlation_s).exp();
        phi[(B, C)] = d;
        phi[(GM, GM)] = e;
        let (qb, qc) = (self.params.q_bias(), self.params.q_bias_rate());
        let mut q = Cov::zeros();
        q[(B, B)] = qb * d + qc * d.powi(3) / 3.0;
        q[(B, C)] = qc * d * d / 2.0;
        q[(C, B)] = q[(B, C)];
        q[(C, C)] = qc * d;
        q[(GM, GM)] = -self.params.gm_sigma_in_s2().powi(2)
            * (-2.0 * d / self.params.bias_correlation_s).exp_m1();
        self.x = phi * self.x;
        let p = phi * self.p * phi.transpose() + q;
        self.p = (p + p.transpose()) * 0.5;
        self.last_phi = phi;
    }

    /// An acceleration the filter did not see for `duration_s` (samples lost while
    /// moving): modelled as an unknown constant `a` of σ `sigma_a_in_s2` over the
    /// interval, it moved the position by a·T²/2 and the velocity by a·T, fully
    /// correlated: P gains σ_a²·[T⁴/4, T³/2; T³/2, T²] in its position–velocity block.
    pub fn add_unknown_input(&mut self, sigma_a_in_s2: f64, duration_s: f64) {
        if !(sigma_a_in_s2.is_finite() && duration_s.is_finite() && duration_s > 0.0) {
            return;
        }
        let (q, t) = (sigma_a_in_s2 * sigma_a_in_s2, duration_s);
        self.p[(P, P)] += q * t.powi(4) / 4.0;
        self.p[(P, V)] += q * t.powi(3) / 2.0;
        self.p[(V, P)] += q * t.powi(3) / 2.0;
        self.p[(V, V)] += q * t * t;
    }

    /// A step of unknown size in the constant bias (variance in (in/s²)²): the
    /// converters recalibrated, their offset drawn afresh.
    #[inline]
    pub fn add_bias_variance(&mut self, variance: f64) {
        if variance.is_finite() && variance > 0.0 {
            self.p[(B, B)] += variance;
        }
    }

    /// Forgets what the filter knew of state `i`: its variance back to `variance`,
    /// its correlations with the rest gone, its value kept. The report's ZUPT takes
    /// the bias from its own window alone, so under Formula the filter, which would
    /// otherwise pool every ZUPT's information about a constant bias, forgets the
    /// bias at each ZUPT's start (its covariance is then the formula's).
    #[inline]
    pub fn forget(&mut self, i: usize, variance: f64) {
        for j in 0..N {
            self.p[(i, j)] = 0.0;
            self.p[(j, i)] = 0.0;
        }
        self.p[(i, i)] = variance;
    }

    /// Overwrites state and covariance (the smoother's tests, a restored session).
    pub fn set(&mut self, x: State, p: Cov) {
        self.x = x;
        self.p = p;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Only the white acceleration floor; no bias, rate or scale-factor uncertainty.
    fn white_only() -> KalmanParams {
        KalmanParams {
            bias_instability_ug: 0.0,
            initial_bias_ug: 0.0,
            initial_bias_rate_ug_per_s: 0.0,
            scale_factor_sigma_ppm: 0.0,
            ..KalmanParams::default()
        }
    }

    #[test]
    fn defaults_come_from_the_sensor_model() {
        let k = KalmanParams::default();
        // The white floor is the sensor model's (4.321 µG/√Hz, one-sided), and q_a is
        // the two-sided density of what that model makes: measured on it, white term
        // only, at 10 kHz. The mean of T seconds of white noise of two-sided density
        // q_a has variance q_a/T (its integral, the velocity, walks as q_a·t), and the
        // sensor's ≈1 kHz response, unit gain at DC, does not change that for T ≫ 1 ms.
        // 2000 blocks of 0.05 s: the variance to √(2/2000) = 3.2 % (1σ); 15 % allowed.
        let white = crate::sensor::NoiseSpec::default().white_ug_rt_hz;
        assert_eq!(k.accel_noise_ug_rt_hz, white);
        let p = crate::sensor::Qa2000Params {
            noise: crate::sensor::NoiseSpec {
                white_ug_rt_hz: white,
                blue_ug_rt_hz_per_hz: 0.0,
                lines: Vec::new(),
                ..crate::sensor::NoiseSpec::default()
            },
            ..crate::sensor::Qa2000Params::ideal()
        };
        let (dt, block, blocks) = (1e-4, 500, 2000);
        let mut sensor = crate::sensor::Qa2000::new(p, dt, 7).unwrap();
        let mut sum_sq = 0.0;
        for b in 0..blocks {
            let mut sum_in_s2 = 0.0;
            for j in 0..block {
                let t = (b * block + j) as f64 * dt;
                // 1.25 mA/G (Table 1's K1), then G in in/s².
                sum_in_s2 += sensor.step(0.0, t) / 1.25e-3 * G_IN_S2;
            }
            sum_sq += (sum_in_s2 / block as f64).powi(2);
        }
        let measured_q = sum_sq / blocks as f64 * (block as f64 * dt);
        let ratio = measured_q / k.q_accel();
        assert!(
            (ratio - 1.0).abs() < 0.15,
            "q_a measured / q_accel() = {ratio}"
        );
        // 20 µG, 60 s: q_b = 2·(20e-6·386.4)²/60.
        let s = 20e-6 * 386.4;
        assert!((k.q_gauss_markov() / (2.0 * s * s / 60.0) - 1.0).abs() < 1e-12);
        // No random walk in the Table 1 model; the converter's is added by with_das.
        assert_eq!(k.q_bias(), 0.0);
        assert!((k.initial_bias_ug - 2061.55).abs() < 0.01);
        assert_eq!(k.scale_factor_sigma_ppm, 500.0);
        // 98e-6·386.4/(2π·27) = 2.232e-4 in/s.
        assert!((k.zero_velocity_sigma_in_s - 2.232e-4).abs() < 1e-7);
        assert!(k.validate().is_ok());
        let bad = KalmanParams {
            bias_correlation_s: 0.0,
            ..k
        };
        assert_eq!(bad.validate().unwrap_err().name, "bias_correlation_s");
    }

    #[test]
    fn white_noise_alone_grows_sigma_as_the_integrated_random_walk() {
        // White acceleration of two-sided density q_a, p and v known at t = 0: the
        // integrated random walk has σ_p(t)² = q_a·t³/3 and σ_v(t)² = q_a·t. Φ and Q are
        // the exact discretisation, so this holds at every sample instant t = k·dt.
        let prm = white_only();
        let qa = prm.q_accel();
        let dt = 1.0 / 300.0;
        let mut k = Kalman::new(prm, dt);
        for n in 1..=3000u32 {
            k.predict(0.0);
            if n % 300 == 0 {
                let t = n as f64 * dt;
                let want = (qa * t.powi(3) / 3.0).sqrt();
                let got = k.position_sigma_in();
                assert!((got / want - 1.0).abs() < 1e-9, "t = {t}: {got} vs {want}");
                assert!((k.velocity_sigma_in_s() / (qa * t).sqrt() - 1.0).abs() < 1e-9);
            }
        }
        // At 10 s: 1.181e-3·√(1000/3) = 0.0216 in (n₀ = 4.321 µG/√Hz).
        assert!((k.position_sigma_in() - 0.02157).abs() < 1e-4);
    }

    #[test]
    fn a_known_acceleration_integrates_as_the_trapezoid() {
        // No uncertainty, the input a·k for k = 0.. (a_0 = 0, so the held first
        // sample is a zero history): the trapezoid by hand, v_k = v_{k−1} + dt·(a_{k−1} + a_k)/2,
        // p_k = p_{k−1} + dt·(v_{k−1} + v_k)/2.
        let mut k = Kalman::new(white_only(), 0.01);
        let (mut v, mut p, mut a_prev) = (0.0, 0.0, 0.0);
        for i in 0..100 {
            let a = 0.3 * i as f64;
            k.predict(a);
            let v1 = v + 0.01 * (a_prev + a) / 2.0;
            p += 0.01 * (v + v1) / 2.0;
            v = v1;
            a_prev = a;
        }
        assert!((k.velocity_in_s() - v).abs() < 1e-12);
        assert!((k.position_in() - p).abs() < 1e-12);
    }

    /// The standard move's shape at 300 Hz: ±96.5 in/s² for 31 samples with a
    /// 76-sample coast between (the engine's rest-detector test uses the same).
    fn move_accel(k: usize) -> f64 {
        match k {
            0..31 => 96.5,
            31..107 => 0.0,
            107..138 => -96.5,
            _ => 0.0,
        }
    }

    #[test]
    fn a_constant_bias_over_a_zv_bracketed_move_is_recovered() {
        // Noise-free limit (q_a, q_b → 1e-20 of the defaults, so the filter trusts the
        // model), constant bias b = 1 mG = 0.3864 in/s² unknown to the filter (prior
        // 2 mG), 0.5 s at rest with ZV fixes, the move, 0.5 s at rest with ZV fixes.
        // During the first window v = 0 with a_m = b exactly gives b̂ = b (the very first
        // sample is held, so the history is b too); the move is
        // then integrated as its bias-free trapezoid (computed here independently), and
        // the closing window finds nothing left to correct.
        let prm = KalmanParams {
            accel_noise_ug_rt_hz: 4.321e-10,
            bias_instability_ug: 2e-9,
            zero_velocity_sigma_in_s: 1e-9,
            scale_factor_sigma_ppm: 0.0,
            ..KalmanParams::default()
        };
        let dt = 1.0 / 300.0;
        let b = 1e-3 * G_IN_S2;
        let mut k = Kalman::new(prm, dt);
        let (mut v, mut p, mut a_prev) = (0.0, 0.0, 0.0);
        let mut step = |k: &mut Kalman, a: f64, zv: bool| {
            k.predict(a + b);
            if zv {
                k.update_zero_velocity();
            }
            let v1 = v + dt * (a_prev + a) / 2.0;
            p += dt * (v + v1) / 2.0;
            v = v1;
            a_prev = a;
        };
        for _ in 0..150 {
            step(&mut k, 0.0, true);
        }
        assert!(
            (k.state()[B] / b - 1.0).abs() < 1e-6,
            "b̂ = {}",
            k.state()[B]
        );
        for i in 0..300 {
            step(&mut k, move_accel(i), false);
        }
        for _ in 0..150 {
            step(&mut k, 0.0, true);
        }
        // The true position is 3.58-ish in; the estimate lands within 1 µin of the
        // bias-free trapezoid.
        assert!(p > 3.0);
        assert!(
            (k.position_in() - p).abs() < 1e-6,
            "{} vs {p}",
            k.position_in()
        );
        assert!((k.state()[B] / b - 1.0).abs() < 1e-6);
    }

    #[test]
    fn a_zv_window_learns_the_bias_to_the_white_floor() {
        // With v = 0 known at every sample of a window T_w long, the bias is the
        // window's mean acceleration, whose variance under white noise of two-sided
        // density q_a is q_a/T_w (the prior, 2 mG, is 200× wider and barely counts):
        // 4.321/√(2·0.667) = 3.74 µG for 200 samples at 300 Hz.
        let prm = KalmanParams {
            bias_instability_ug: 0.0,
            zero_velocity_sigma_in_s: 1e-9,
            scale_factor_sigma_ppm: 0.0,
            ..KalmanParams::default()
        };
        let dt = 1.0 / 300.0;
        let mut k = Kalman::new(prm, dt);
        for _ in 0..200 {
            k.predict(0.0);
            k.update_zero_velocity();
        }
        let want = (prm.q_accel() / (200.0 * dt)).sqrt();
        let got = k.bias_sigma_in_s2();
        assert!((got / want - 1.0).abs() < 0.01, "{got} vs {want}");
        assert!((got / G_IN_S2 * 1e6 - 3.74).abs() < 0.05);
    }

    #[test]
    fn a_position_fix_with_a_tiny_variance_pins_the_position() {
        // σ_p before the fix is the bias prior's b·t²/2 at t = 2 s; a fix with R ≪ σ_p²
        // gives p = z and posterior σ² = R·σ_p²/(σ_p² + R) ≈ R.
        let mut k = Kalman::new(KalmanParams::default(), 1.0 / 300.0);
        for _ in 0..600 {
            k.predict(0.0);
        }
        let before = k.position_sigma_in();
        assert!(before > 0.1, "{before}");
        let r_sigma = 1e-6;
        k.update_position(1.25, Some(r_sigma));
        let want =
            (r_sigma * r_sigma * before * before / (before * before + r_sigma * r_sigma)).sqrt();
        assert!((k.position_in() - 1.25).abs() < 1e-9);
        assert!((k.position_sigma_in() / want - 1.0).abs() < 1e-6);
        assert!((k.position_sigma_in() / r_sigma - 1.0).abs() < 1e-6);
        // The covariance stays symmetric and its diagonal non-negative.
        let p = k.covariance();
        assert_eq!(*p, p.transpose());
        assert!((0..N).all(|i| p[(i, i)] >= 0.0));
    }

    #[test]
    fn a_position_fix_after_a_move_learns_the_scale_factor() {
        // Noise-free, bias known (prior 0), 500 ppm scale-factor prior; true scale
        // factor error s = +300 ppm (a = a_m·(1 + s)). After the move the estimate is
        // short by s·d; a fix at the true distance d gives ŝ = s and p = d, because
        // ∂p/∂s = ∫∫a_m = the computed distance, which the filter's Φ carries.
        let prm = KalmanParams {
            accel_noise_ug_rt_hz: 4.321e-10,
            bias_instability_ug: 0.0,
            initial_bias_ug: 0.0,
            ..KalmanParams::default()
        };
        let s_true = 300e-6;
        let dt = 1.0 / 300.0;
        let mut k = Kalman::new(prm, dt);
        // The filter holds its very first input: so does this trapezoid.
        let (mut v, mut p, mut a_prev) = (0.0, 0.0, move_accel(0));
        for i in 0..400 {
            let a = move_accel(i);
            k.predict(a / (1.0 + s_true));
            let v1 = v + dt * (a_prev + a) / 2.0;
            p += dt * (v + v1) / 2.0;
            v = v1;
            a_prev = a;
        }
        assert!((k.position_in() - p / (1.0 + s_true)).abs() < 1e-9);
        k.update_position(p, Some(1e-9));
        assert!(
            (k.state()[S] / s_true - 1.0).abs() < 1e-4,
            "{}",
            k.state()[S]
        );
        assert!((k.position_in() - p).abs() < 1e-8);
    }

    #[test]
    fn the_gauss_markov_state_stays_bounded_and_integrates_to_its_closed_form() {
        // Only g (σ 20 µG, τ 60 s), at its stationary variance from t = 0, nothing
        // else uncertain. Stationary: Var g(t) = σ² at every t (a random walk of the
        // same short-term density 2σ²/τ would reach 2σ²·t/τ = 20σ² at 600 s).
        // v(t) = −∫₀ᵗ g: Var = 2σ²τ²(t/τ − 1 + e^{−t/τ}) for a stationary
        // first-order Gauss–Markov process (its autocovariance σ²e^{−|u|/τ}
        // integrated twice).
        let prm = KalmanParams {
            accel_noise_ug_rt_hz: 0.0,
            initial_bias_ug: 0.0,
            initial_bias_rate_ug_per_s: 0.0,
            scale_factor_sigma_ppm: 0.0,
            ..KalmanParams::default()
        };
        let (sigma, tau) = (prm.gm_sigma_in_s2(), prm.bias_correlation_s);
        let dt = 1.0 / 300.0;
        let mut k = Kalman::new(prm, dt);
        for n in 1..=180_000u32 {
            k.predict(0.0);
            if n % 18_000 == 0 {
                let t = n as f64 * dt;
                let vg = k.covariance()[(GM, GM)];
                assert!((vg / (sigma * sigma) - 1.0).abs() < 1e-9, "t = {t}: {vg}");
                let want = 2.0 * sigma * sigma * tau * tau * (t / tau - 1.0 + (-t / tau).exp());
                let got = k.covariance()[(V, V)];
                // Q's cross terms are first order in dt/τ (6e-5 relative).
                assert!((got / want - 1.0).abs() < 1e-3, "t = {t}: {got} vs {want}");
            }
        }
        assert!((k.bias_sigma_in_s2() / sigma - 1.0).abs() < 1e-9);
    }

    #[test]
    fn a_fix_with_the_formulas_gain_carries_the_position_error_into_the_scale_factor() {
        // Before the fix, the position error is σ_p (bias prior over 2 s) and the
        // scale factor's 500 ppm, nearly independent (no motion: ∂p/∂s = 0). The
        // formulas set p = z and s = (z − p̂)/d: Joseph's form with that gain gives
        // Var(s) = σ_s² + (σ_p² + R)/d² and Var(p) = R (hand-derived: the error of
        // ŝ + y/d is s̃ − p̃/d + r/d).
        let mut k = Kalman::new(KalmanParams::default(), 1.0 / 300.0);
        for _ in 0..600 {
            k.predict(0.0);
        }
        let (sp2, ss2) = (k.covariance()[(P, P)], k.covariance()[(S, S)]);
        let (d, r) = (3.58, 1e-6);
        k.update_position_formula(0.01, r, 1.0, d);
        let want = ss2 + (sp2 + r * r) / (d * d);
        assert!((k.covariance()[(S, S)] / want - 1.0).abs() < 1e-9);
        assert!((k.position_sigma_in() / r - 1.0).abs() < 1e-9);
        assert!((k.state()[S] - 0.01 / d).abs() < 1e-15);
        // Half the gain (M2): Var(s) = σ_s² + (σ_p² + R)/(4d²).
        let mut k2 = Kalman::new(KalmanParams::default(), 1.0 / 300.0);
        for _ in 0..600 {
            k2.predict(0.0);
        }
        k2.update_position_formula(0.01, r, 0.5, d);
        let want = ss2 + (sp2 + r * r) / (4.0 * d * d);
        assert!((k2.covariance()[(S, S)] / want - 1.0).abs() < 1e-9);
    }

    #[test]
    fn a_consider_update_leaves_the_scale_factor_as_it_was() {
        // After a move the velocity is correlated with s (∂v/∂s = ∫a_m); the optimal
        // ZV fix shrinks Var(s), the consider update (K_s = 0) keeps both ŝ and
        // Var(s) exactly, and still pins the velocity as the optimal one does. (Bias
        // known, so the velocity's uncertainty after 10 in/s is mostly s's: 10 in/s ×
        // 500 ppm = 5e-3 in/s against the white floor's 5e-4.)
        let prm = KalmanParams {
            initial_bias_ug: 0.0,
            bias_instability_ug: 0.0,
            ..KalmanParams::default()
        };
        let mut opt = Kalman::new(prm, 1.0 / 300.0);
        for i in 0..60 {
            opt.predict(if i < 31 { 96.5 } else { 0.0 });
        }
        let mut con = opt;
        let ss = opt.covariance()[(S, S)];
        opt.update_zero_velocity();
        con.update_zero_velocity_consider_scale(false);
        assert!(opt.covariance()[(S, S)] < 0.99 * ss);
        assert_eq!(con.covariance()[(S, S)], ss);
        assert_eq!(con.state()[S], 0.0);
        let r = prm.zero_velocity_sigma_in_s;
        assert!(con.velocity_sigma_in_s() <= r && opt.velocity_sigma_in_s() <= r);
    }

    #[test]
    fn a_converter_recalibration_steps_the_bias_variance_and_from_das_its_size() {
        // The AD1170 at T(cal) = 300 ms: 3.5 ppm of 10 V for 95 % of conversions, σ =
        // 35 µV/1.96 = 17.86 µV; a SCAL leaves σ/√2 per converter, their mean σ/2 =
        // 8.93 µV = 1.786 µG at 5 V/G; old gone and new drawn: √2 × that = 2.526 µG.
        let f = crate::das::floor::das_floor("ad1170", 300.0, 5.0).unwrap();
        let k = KalmanParams::default().with_das(&f);
        assert!(
            (k.das_recalibration_ug - 2.526).abs() < 1e-3,
            "{}",
            k.das_recalibration_ug
        );
        let mut kf = Kalman::new(k, 1.0 / 300.0);
        let before = kf.covariance()[(B, B)];
        kf.add_bias_variance(0.01);
        assert_eq!(kf.covariance()[(B, B)], before + 0.01);
        kf.add_bias_variance(f64::NAN);
        assert_eq!(kf.covariance()[(B, B)], before + 0.01);
    }

    #[test]
    fn a_pause_of_the_sample_clock_grows_the_bias_processes_not_velocity() {
        // A SCAL's 1.2 s with nothing integrated. Closed forms over Δ: g's
        // first-order Gauss–Markov, from a known value g₀ (variance 0):
        // E g = g₀·e^{−Δ/τ}, Var g = σ²(1 − e^{−2Δ/τ}); b a random walk with a rate
        // c of prior variance σ_c²: E b = b₀ + c₀·Δ, Var b = q_b·Δ + q_c·Δ³/3 +
        // σ_c²·Δ², Cov(b, c) = q_c·Δ²/2 + σ_c²·Δ, Var c = σ_c² + q_c·Δ. Position and
        // velocity: value, variance and their mutual covariance as they were.
        let prm = KalmanParams {
            bias_random_walk_ug_per_rt_s: 3.0,
            bias_rate_noise_ug_per_s_rt_s: 0.5,
            initial_bias_rate_ug_per_s: 2.0,
            ..KalmanParams::default()
        };
        let mut k = Kalman::new(prm, 1.0 / 300.0);
        for _ in 0..900 {
            k.predict(0.001);
        }
        k.update_zero_velocity();
        let (g0, b0, c0) = (4e-3, 1e-3, 2e-4);
        k.assign(GM, g0);
        k.x[B] = b0;
        k.x[C] = c0;
        k.assign(C, c0);
        k.p[(C, C)] = (prm.initial_bias_rate_ug_per_s * 1e-6 * G_IN_S2).powi(2);
        let before = k;
        let d = 1.2;
        k.pause(d);
        let (sigma, tau) = (prm.gm_sigma_in_s2(), prm.bias_correlation_s);
        let (qb, qc, sc2) = (prm.q_bias(), prm.q_bias_rate(), before.p[(C, C)]);
        let close = |got: f64, want: f64| (got - want).abs() <= 1e-12 * want.abs().max(1e-30);
        assert!(close(k.x[GM], g0 * (-d / tau).exp()));
        let want_gg = sigma * sigma * (1.0 - (-2.0 * d / tau).exp());
        assert!(
            close(k.p[(GM, GM)], want_gg),
            "{} vs {want_gg}",
            k.p[(GM, GM)]
        );
        assert!(close(k.x[B], b0 + c0 * d));
        let want_bb = before.p[(B, B)] + qb * d + qc * d.powi(3) / 3.0 + sc2 * d * d;
        assert!(close(k.p[(B, B)], want_bb), "{} vs {want_bb}", k.p[(B, B)]);
        assert!(close(k.p[(B, C)], qc * d * d / 2.0 + sc2 * d));
        assert!(close(k.p[(C, C)], sc2 + qc * d));
        for (i, j) in [(P, P), (P, V), (V, V), (S, S), (P, S)] {
            assert_eq!(k.p[(i, j)], before.p[(i, j)], "({i}, {j})");
        }
        assert_eq!((k.x[P], k.x[V]), (before.x[P], before.x[V]));
        // Φ for the smoother: b ← b + c·Δ, g ← e^{−Δ/τ}g, the rest identity.
        let phi = k.last_transition();
        assert_eq!(phi[(B, C)], d);
        assert!(close(phi[(GM, GM)], (-d / tau).exp()));
        assert_eq!(phi[(V, B)], 0.0);
        // Nothing elapsed, or nonsense: nothing changes.
        let mut z = before;
        z.pause(0.0);
        z.pause(f64::NAN);
        z.pause(-1.0);
        assert_eq!((z.x, z.p), (before.x, before.p));
    }

    #[test]
    fn rebasing_keeps_the_total_bias_and_assign_learns_nothing() {
        let mut k = Kalman::new(KalmanParams::default(), 0.01);
        k.predict(1.0);
        let p0 = *k.covariance();
        k.rebase_bias(0.5, 0.0);
        assert_eq!(k.state()[B], -0.5);
        assert_eq!(*k.covariance(), p0);
        let (b, _) = k.take_bias();
        assert_eq!((b, k.state()[B]), (-0.5, 0.0));
        for _ in 0..50 {
            k.predict(0.0);
        }
        let sb = k.bias_sigma_in_s2();
        k.assign(V, 0.0);
        k.assign(P, 2.0);
        assert_eq!((k.position_in(), k.position_sigma_in()), (2.0, 0.0));
        assert_eq!(
            k.bias_sigma_in_s2(),
            sb,
            "no information flowed to the bias"
        );
    }
}
