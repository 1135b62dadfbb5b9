//! The 15-state error-state Kalman filter around the strapdown ([`super::strapdown`]).
//!
//! # Model
//!
//! Nominal state: [`NavState`] `(q̂_nb, v̂, p̂)` and the bias estimates `b̂_a` (m/s²),
//! `b̂_g` (rad/s); the strapdown integrates the samples with the estimates removed,
//! `f̂ = f_m − b̂_a`, `ω̂ = ω_m − b̂_g`. Error state, in this order (indices [`IP`],
//! [`IV`], [`ITH`], [`IBA`], [`IBG`]):
//! `δx = [δp, δv, δθ, δb_a, δb_g]`, true = nominal + error, and the attitude error
//! **global** (resolved in n): `q_nb = exp(δθ) ⊗ q̂_nb`. With the sensor model
//! `f_m = f + b_a + w_a`, `ω_m = ω + b_g + w_g` and random-walk biases
//! (`ḃ_a = w_ba`, `ḃ_g = w_bg`), the error dynamics are (Solà, "Quaternion
//! kinematics for the error-state Kalman filter", 2017, §7.2, global angular error):
//!
//! ```text
//! δṗ = δv,   δv̇ = −[Ĉ f̂]× δθ − Ĉ δb_a − Ĉ w_a,   δθ̇ = −Ĉ δb_g − Ĉ w_g,
//! δḃ_a = w_ba,   δḃ_g = w_bg
//! ```
//!
//! with white noises of densities `q_a = N_a²` (the accelerometer's velocity random
//! walk N_a, m/s²/√Hz: `σ_v(t) = N_a·√t`), `q_g = N_g²` (ARW, rad/s/√Hz),
//! `q_ba`, `q_bg` (the bias random walks, m/s² per √s and rad/s per √s, squared).
//!
//! # Discretisation
//!
//! The covariance is propagated over blocks of `covariance_every` samples (1: every
//! sample): the block's mean `Ā = −[Σ Ĉ f̂ dt / T]×` and `B̄ = −Σ Ĉ dt / T` are
//! accumulated per sample (a 3-vector and a 3×3 sum, no allocation), then
//! `Φ = exp(F·T) = I + F·T + F²T²/2 + F³T³/6` (exact for constant `Ā`, `B̄`: `F` is
//! nilpotent, `F⁴ = 0`), and `Q` has the accelerometer noise's exact double-integrator
//! terms (`q_a·T³/3`, `q_a·T²/2`, `q_a·T` on pp, pv, vv; so white accelerometer noise
//! alone gives `σ_p(t)² = q_a·t³/3` at every block end, tested) and the other noises'
//! first-order terms (`q_g·T`, `q_ba·T`, `q_bg·T` on their own diagonals; the omitted
//! cross terms are of relative order `T/t`). Every update first propagates the open
//! block, so measurements always meet a current covariance.
//!
//! # Updates
//!
//! Joseph form `P ← (I − KH)P(I − KH)ᵀ + KRKᵀ`, symmetrised; then the error is
//! injected into the nominal state (`q̂ ← exp(δθ) ⊗ q̂`) and reset with the global
//! error's reset Jacobian `G = I + [½ δθ]×` on the attitude block (Solà §7.2.3).
//! Zero velocity (`v = 0`, σ m/s), zero angular rate (the last sample's `ω_m = b_g` at
//! rest, σ rad/s: it observes the gyro bias), pose fix (position, then attitude as
//! `log(z_q ⊗ q̂⁻¹)`, with a 6×6 covariance), position fix (3×3).
//!
//! # Recording (for the RTS smoother)
//!
//! [`Eskf::with_recording`] pre-allocates a store of `capacity` nodes (one per
//! covariance block: its Φ, predicted and updated covariance, the nominal state after
//! its updates and the sum of the corrections injected there). Nothing grows in the
//! hot path: when the store is full, recording stops and [`Eskf::recording_overflowed`]
//! says so.
//!
//! Invariants: no allocation per `predict`/update (fixed-size nalgebra types); no I/O,
//! no clock; `P` symmetric after every operation.

use super::strapdown::{
    Corrections, NavState, Strapdown, check_sample, check_state, quaternion_to_rotation_vector,
    rotation_vector_to_quaternion,
};
use crate::dsp::ParamError;
use crate::sensor::imu::ImuSample;
use nalgebra::{Matrix3, Matrix6, SMatrix, SVector, UnitQuaternion, Vector3, Vector6};

/// Number of error states.
pub const NX: usize = 15;
pub type ErrState = SVector<f64, NX>;
pub type Cov15 = SMatrix<f64, NX, NX>;
/// Offsets of the error-state blocks.
pub const IP: usize = 0;
pub const IV: usize = 3;
pub const ITH: usize = 6;
pub const IBA: usize = 9;
pub const IBG: usize = 12;

/// The filter's noise figures, priors and measurement σ.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EskfParams {
    /// Local gravity's magnitude.
    pub gravity_mps2: f64,
    /// Accelerometer white noise (velocity random walk), m/s²/√Hz.
    pub accel_noise_mps2_rt_hz: f64,
    /// Gyro angle random walk, rad/s/√Hz.
    pub gyro_arw_rad_s_rt_hz: f64,
    /// Bias random walks, m/s² per √s and rad/s per √s.
    pub accel_bias_rw_mps2_rt_s: f64,
    pub gyro_bias_rw_rad_s_rt_s: f64,
    /// Prior σ of the error states.
    pub initial_position_sigma_m: f64,
    pub initial_velocity_sigma_mps: f64,
    pub initial_attitude_sigma_rad: f64,
    pub initial_accel_bias_sigma_mps2: f64,
    pub initial_gyro_bias_sigma_rad_s: f64,
    /// σ of a zero-velocity and of a zero-angular-rate measurement.
    pub zero_velocity_sigma_mps: f64,
    pub zero_rate_sigma_rad_s: f64,
    /// Samples per covariance block (≥ 1).
    pub covariance_every: u32,
}

impl EskfParams {
    pub fn validate(&self) -> Result<(), ParamError> {
        for (name, v) in [
            ("accel_noise_mps2_rt_hz", self.accel_noise_mps2_rt_hz),
            ("gyro_arw_rad_s_rt_hz", self.gyro_arw_rad_s_rt_hz),
            ("accel_bias_rw_mps2_rt_s", self.accel_bias_rw_mps2_rt_s),
            ("gyro_bias_rw_rad_s_rt_s", self.gyro_bias_rw_rad_s_rt_s),
            ("initial_position_sigma_m", self.initial_position_sigma_m),
            (
                "initial_velocity_sigma_mps",
                self.initial_velocity_sigma_mps,
            ),
            (
                "initial_attitude_sigma_rad",
                self.initial_attitude_sigma_rad,
            ),
            (
                "initial_accel_bias_sigma_mps2",
                self.initial_accel_bias_sigma_mps2,
            ),
            (
                "initial_gyro_bias_sigma_rad_s",
                self.initial_gyro_bias_sigma_rad_s,
            ),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ParamError::new(name, v, "must be finite and >= 0"));
            }
        }
        for (name, v) in [
            ("gravity_mps2", self.gravity_mps2),
            ("zero_velocity_sigma_mps", self.zero_velocity_sigma_mps),
            ("zero_rate_sigma_rad_s", self.zero_rate_sigma_rad_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ParamError::new(name, v, "must be finite and > 0"));
            }
        }
        if self.covariance_every == 0 {
            return Err(ParamError::new("covariance_every", 0, "must be >= 1"));
        }
        Ok(())
    }
}

/// One covariance block of a recorded forward pass.
#[derive(Debug, Clone, Copy)]
pub struct Node {
    /// End time of the block (the last sample's `t_s`).
    pub t_s: f64,
    /// Transition into this node (identity for the first).
    pub phi: Cov15,
    /// Covariance after the prediction, before this node's updates.
    pub p_pred: Cov15,
    /// Covariance after this node's updates.
    pub p: Cov15,
    /// Nominal state after this node's updates.
    pub nav: NavState,
    pub b_a_mps2: Vector3<f64>,
    pub b_g_rad_s: Vector3<f64>,
    /// Sum of the error estimates injected at this node.
    pub injected: ErrState,
}

/// The error-state filter.
#[derive(Debug, Clone)]
pub struct Eskf {
    prm: EskfParams,
    nav: Strapdown,
    b_a: Vector3<f64>,
    b_g: Vector3<f64>,
    p: Cov15,
    // The open covariance block.
    acc_cf_dt: Vector3<f64>,
    acc_c_dt: Matrix3<f64>,
    acc_t_s: f64,
    acc_n: u32,
    /// The open block's samples were all of a body held still
    /// ([`Eskf::predict_held`]).
    acc_held: bool,
    last_gyro: Vector3<f64>,
    last_t_s: f64,
    nodes: Vec<Node>,
    record: bool,
    overflowed: bool,
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

fn check_cov<const M: usize>(name: &'static str, r: &SMatrix<f64, M, M>) -> Result<(), ParamError> {
    let ok = r.iter().all(|x| x.is_finite())
        && (0..M).all(|i| r[(i, i)] > 0.0)
        && (r - r.transpose()).abs().max() <= 1e-12 * r.abs().max();
    if ok {
        Ok(())
    } else {
        Err(ParamError::new(
            name,
            format!("{r:?}"),
            "must be finite, symmetric, with positive diagonal",
        ))
    }
}

impl Eskf {
    /// Starts at `initial` with zero bias estimates and the prior covariance.
    pub fn new(initial: NavState, params: EskfParams) -> Result<Self, ParamError> {
        params.validate()?;
        check_state(&initial)?;
        let nav = Strapdown::new(initial, params.gravity_mps2, Corrections::ALL)?;
        let mut p = Cov15::zeros();
        for (i, s) in [
            params.initial_position_sigma_m,
            params.initial_velocity_sigma_mps,
            params.initial_attitude_sigma_rad,
            params.initial_accel_bias_sigma_mps2,
            params.initial_gyro_bias_sigma_rad_s,
        ]
        .into_iter()
        .enumerate()
        {
            for j in 0..3 {
                p[(3 * i + j, 3 * i + j)] = s * s;
            }
        }
        Ok(Self {
            prm: params,
            nav,
            b_a: Vector3::zeros(),
            b_g: Vector3::zeros(),
            p,
            acc_cf_dt: Vector3::zeros(),
            acc_c_dt: Matrix3::zeros(),
            acc_t_s: 0.0,
            acc_n: 0,
            acc_held: false,
            last_gyro: Vector3::zeros(),
            last_t_s: 0.0,
            nodes: Vec::new(),
            record: false,
            overflowed: false,
        })
    }

    /// Records the forward pass for the smoother into a store of `capacity` nodes
    /// allocated here (one node per covariance block, plus the first).
    pub fn with_recording(mut self, capacity: usize) -> Self {
        self.nodes = Vec::with_capacity(capacity.max(1));
        self.record = true;
        self.overflowed = false;
        let n = self.node(Cov15::identity());
        self.push(n);
        self
    }

    /// Starts the recording again here (or starts it): the store is emptied, its
    /// allocation kept and grown to `capacity` if smaller, and its first node is the
    /// state now (the open covariance block flushed first, so the node's covariance
    /// is the state's). For smoothing a forward pass piece by piece, e.g. between two
    /// pose fixes.
    pub fn restart_recording(&mut self, capacity: usize) {
        self.record = false;
        self.flush();
        self.nodes.clear();
        self.nodes.reserve(capacity.max(1));
        self.record = true;
        self.overflowed = false;
        let n = self.node(Cov15::identity());
        self.push(n);
    }

    /// Recording, and nothing lost to a full store.
    pub fn is_recording(&self) -> bool {
        self.record && !self.overflowed
    }

    fn node(&self, phi: Cov15) -> Node {
        Node {
            t_s: self.last_t_s,
            phi,
            p_pred: self.p,
            p: self.p,
            nav: *self.nav.state(),
            b_a_mps2: self.b_a,
            b_g_rad_s: self.b_g,
            injected: ErrState::zeros(),
        }
    }

    fn push(&mut self, n: Node) {
        if !self.record {
            return;
        }
        if self.nodes.len() < self.nodes.capacity() {
            self.nodes.push(n);
        } else {
            self.overflowed = true;
            self.record = false;
        }
    }

    pub fn params(&self) -> &EskfParams {
        &self.prm
    }

    pub fn state(&self) -> &NavState {
        self.nav.state()
    }

    pub fn accel_bias_mps2(&self) -> Vector3<f64> {
        self.b_a
    }

    pub fn gyro_bias_rad_s(&self) -> Vector3<f64> {
        self.b_g
    }

    /// The full error covariance as of the last block end (see [`Self::flush`]).
    pub fn covariance(&self) -> &Cov15 {
        &self.p
    }

    /// Position (m²) then attitude (rad², global error in n) covariance, as of the
    /// last block end.
    pub fn pose_covariance(&self) -> Matrix6<f64> {
        pose_block(&self.p)
    }

    /// The recorded nodes (empty unless [`Self::with_recording`]).
    pub fn nodes(&self) -> &[Node] {
        &self.nodes
    }

    pub fn recording_overflowed(&self) -> bool {
        self.overflowed
    }

    /// One sample: the nominal state by the strapdown with the bias estimates
    /// removed; the covariance at the end of each block of `covariance_every`
    /// samples. Errors (state untouched) for a bad sample.
    pub fn predict(&mut self, s: &ImuSample) -> Result<(), ParamError> {
        self.predict_mode(s, false)
    }

    /// One sample of a body the caller knows is still (its stand-still detector and
    /// its controller agree): the zero-displacement model. A still body's position
    /// does not change, so the nominal position is not integrated (whatever the
    /// velocity estimate's residual) and its error does not evolve: in the block's Φ
    /// the position rows are the identity's, and no process noise enters them. The
    /// velocity, attitude and biases propagate as in [`Eskf::predict`]. A block is
    /// of one kind: a change of kind closes the open block first.
    pub fn predict_held(&mut self, s: &ImuSample) -> Result<(), ParamError> {
        self.predict_mode(s, true)
    }

    fn predict_mode(&mut self, s: &ImuSample, held: bool) -> Result<(), ParamError> {
        check_sample(s)?;
        if self.acc_n > 0 && self.acc_held != held {
            self.flush();
        }
        self.acc_held = held;
        let p_before = self.nav.state().p_n_m;
        let c0 = *self.nav.state().q_nb.to_rotation_matrix().matrix();
        let f_hat = s.accel_mps2 - self.b_a;
        let corrected = ImuSample {
            gyro_rad_s: s.gyro_rad_s - self.b_g,
            accel_mps2: f_hat,
            ..*s
        };
        self.nav.step(&corrected)?;
        if held {
            let mut st = *self.nav.state();
            st.p_n_m = p_before;
            self.nav.set_state(st);
        }
        self.acc_cf_dt += c0 * f_hat * s.dt_s;
        self.acc_c_dt += c0 * s.dt_s;
        self.acc_t_s += s.dt_s;
        self.acc_n += 1;
        self.last_gyro = s.gyro_rad_s;
        self.last_t_s = s.t_s;
        if self.acc_n >= self.prm.covariance_every {
            self.flush();
        }
        Ok(())
    }

    /// Propagates the covariance over the open block (nothing if it is empty).
    pub fn flush(&mut self) {
        if self.acc_n == 0 {
            return;
        }
        let t = self.acc_t_s;
        let a = -skew(&(self.acc_cf_dt / t));
        let b = -self.acc_c_dt / t;
        let ab = a * b;
        let i3 = Matrix3::identity();
        let mut phi = Cov15::identity();
        phi.fixed_view_mut::<3, 3>(IP, IV).copy_from(&(i3 * t));
        phi.fixed_view_mut::<3, 3>(IP, ITH)
            .copy_from(&(a * (0.5 * t * t)));
        phi.fixed_view_mut::<3, 3>(IP, IBA)
            .copy_from(&(b * (0.5 * t * t)));
        phi.fixed_view_mut::<3, 3>(IP, IBG)
            .copy_from(&(ab * (t * t * t / 6.0)));
        phi.fixed_view_mut::<3, 3>(IV, ITH).copy_from(&(a * t));
        phi.fixed_view_mut::<3, 3>(IV, IBA).copy_from(&(b * t));
        phi.fixed_view_mut::<3, 3>(IV, IBG)
            .copy_from(&(ab * (0.5 * t * t)));
        phi.fixed_view_mut::<3, 3>(ITH, IBG).copy_from(&(b * t));
        if self.acc_held {
            // Zero displacement: δp_{k+1} = δp_k.
            for off in [IV, ITH, IBA, IBG] {
                phi.fixed_view_mut::<3, 3>(IP, off).fill(0.0);
            }
        }
        let qa = self.prm.accel_noise_mps2_rt_hz.powi(2);
        let qg = self.prm.gyro_arw_rad_s_rt_hz.powi(2);
        let qba = self.prm.accel_bias_rw_mps2_rt_s.powi(2);
        let qbg = self.prm.gyro_bias_rw_rad_s_rt_s.powi(2);
        let mut q = Cov15::zeros();
        let qp = if self.acc_held { 0.0 } else { qa };
        for j in 0..3 {
            q[(IP + j, IP + j)] = qp * t * t * t / 3.0;
            q[(IP + j, IV + j)] = qp * t * t / 2.0;
            q[(IV + j, IP + j)] = qp * t * t / 2.0;
            q[(IV + j, IV + j)] = qa * t;
            q[(ITH + j, ITH + j)] = qg * t;
            q[(IBA + j, IBA + j)] = qba * t;
            q[(IBG + j, IBG + j)] = qbg * t;
        }
        let p = phi * self.p * phi.transpose() + q;
        self.p = 0.5 * (p + p.transpose());
        self.acc_cf_dt = Vector3::zeros();
        self.acc_c_dt = Matrix3::zeros();
        self.acc_t_s = 0.0;
        self.acc_n = 0;
        if self.record {
            let n = self.node(phi);
            self.push(n);
        }
    }

    /// A generic Joseph update with residual `y = z − h(x̂)` and `H` selecting states.
    fn update<const M: usize>(
        &mut self,
        h: &SMatrix<f64, M, NX>,
        y: &SVector<f64, M>,
        r: &SMatrix<f64, M, M>,
    ) -> Result<(), ParamError> {
        self.flush();
        let ht = h.transpose();
        let s = h * self.p * ht + r;
        let Some(s_inv) = s.try_inverse() else {
            return Err(ParamError::new(
                "innovation_covariance",
                format!("{s:?}"),
                "must be invertible",
            ));
        };
        let k = self.p * ht * s_inv;
        let dx = k * y;
        let ikh = Cov15::identity() - k * h;
        let p = ikh * self.p * ikh.transpose() + k * r * k.transpose();
        self.p = 0.5 * (p + p.transpose());
        self.inject(&dx);
        Ok(())
    }

    fn inject(&mut self, dx: &ErrState) {
        let mut st = *self.nav.state();
        st.p_n_m += dx.fixed_rows::<3>(IP);
        st.v_n_mps += dx.fixed_rows::<3>(IV);
        let dth: Vector3<f64> = dx.fixed_rows::<3>(ITH).into_owned();
        st.q_nb = UnitQuaternion::new_normalize(
            (rotation_vector_to_quaternion(&dth) * st.q_nb).into_inner(),
        );
        self.nav.set_state(st);
        self.b_a += dx.fixed_rows::<3>(IBA);
        self.b_g += dx.fixed_rows::<3>(IBG);
        // Reset: δθ⁺ = δθ − δθ̂ + ½ δθ̂ × δθ, so G = I + [½ δθ̂]× on the attitude.
        let mut g = Cov15::identity();
        g.fixed_view_mut::<3, 3>(ITH, ITH)
            .copy_from(&(Matrix3::identity() + skew(&(0.5 * dth))));
        let p = g * self.p * g.transpose();
        self.p = 0.5 * (p + p.transpose());
        if self.record
            && let Some(n) = self.nodes.last_mut()
        {
            n.p = self.p;
            n.nav = st;
            n.b_a_mps2 = self.b_a;
            n.b_g_rad_s = self.b_g;
            n.injected += dx;
        }
    }

    fn select<const M: usize>(blocks: &[usize]) -> SMatrix<f64, M, NX> {
        let mut h = SMatrix::<f64, M, NX>::zeros();
        for (bi, &off) in blocks.iter().enumerate() {
            for j in 0..3 {
                h[(3 * bi + j, off + j)] = 1.0;
            }
        }
        h
    }

    /// Zero velocity: `v = 0` with the configured σ.
    pub fn zero_velocity(&mut self) -> Result<(), ParamError> {
        let h = Self::select::<3>(&[IV]);
        let y = -self.nav.state().v_n_mps;
        let r = Matrix3::identity() * self.prm.zero_velocity_sigma_mps.powi(2);
        self.update(&h, &y, &r)
    }

    /// Zero angular rate: the last sample's gyro reading is its bias (plus noise).
    pub fn zero_angular_rate(&mut self) -> Result<(), ParamError> {
        let h = Self::select::<3>(&[IBG]);
        let y = self.last_gyro - self.b_g;
        let r = Matrix3::identity() * self.prm.zero_rate_sigma_rad_s.powi(2);
        self.update(&h, &y, &r)
    }

    /// A pose fix: position (n, m) and attitude `q_nb`, with the 6×6 covariance of
    /// (position, attitude error in n, rad).
    pub fn pose_fix(
        &mut self,
        p_n_m: &Vector3<f64>,
        q_nb: &UnitQuaternion<f64>,
        cov: &Matrix6<f64>,
    ) -> Result<(), ParamError> {
        check_cov("pose_fix_cov", cov)?;
        if !p_n_m
            .iter()
            .chain(q_nb.coords.iter())
            .all(|x| x.is_finite())
        {
            return Err(ParamError::new(
                "pose_fix",
                format!("{p_n_m:?} {q_nb:?}"),
                "must be finite",
            ));
        }
        let h = Self::select::<6>(&[IP, ITH]);
        let st = self.nav.state();
        let dp = p_n_m - st.p_n_m;
        let dth = quaternion_to_rotation_vector(&(q_nb * st.q_nb.inverse()));
        let y = Vector6::new(dp.x, dp.y, dp.z, dth.x, dth.y, dth.z);
        self.update(&h, &y, cov)
    }

    /// A position fix (n, m) with its 3×3 covariance.
    pub fn position_fix(
        &mut self,
        p_n_m: &Vector3<f64>,
        cov: &Matrix3<f64>,
    ) -> Result<(), ParamError> {
        check_cov("position_fix_cov", cov)?;
        if !p_n_m.iter().all(|x| x.is_finite()) {
            return Err(ParamError::new(
                "p_n_m",
                format!("{p_n_m:?}"),
                "must be finite",
            ));
        }
        let h = Self::select::<3>(&[IP]);
        let y = p_n_m - self.nav.state().p_n_m;
        self.update(&h, &y, cov)
    }
}

/// The (position, attitude) block of a 15-state covariance.
pub fn pose_block(p: &Cov15) -> Matrix6<f64> {
    let idx = [IP, IP + 1, IP + 2, ITH, ITH + 1, ITH + 2];
    Matrix6::from_fn(|i, j| p[(idx[i], idx[j])])
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn params() -> EskfParams {
        EskfParams {
            gravity_mps2: 9.81,
            accel_noise_mps2_rt_hz: 1e-3,
            gyro_arw_rad_s_rt_hz: 1e-4,
            accel_bias_rw_mps2_rt_s: 0.0,
            gyro_bias_rw_rad_s_rt_s: 0.0,
            initial_position_sigma_m: 0.0,
            initial_velocity_sigma_mps: 0.0,
            initial_attitude_sigma_rad: 0.0,
            initial_accel_bias_sigma_mps2: 0.0,
            initial_gyro_bias_sigma_rad_s: 0.0,
            zero_velocity_sigma_mps: 1e-3,
            zero_rate_sigma_rad_s: 1e-3,
            covariance_every: 1,
        }
    }

    #[test]
    fn bad_parameters_name_the_field() {
        let s0 = NavState::at_rest(UnitQuaternion::identity(), Vector3::zeros());
        let e = Eskf::new(
            s0,
            EskfParams {
                gyro_arw_rad_s_rt_hz: -1.0,
                ..params()
            },
        )
        .unwrap_err();
        assert_eq!(e.name, "gyro_arw_rad_s_rt_hz");
        let e = Eskf::new(
            s0,
            EskfParams {
                covariance_every: 0,
                ..params()
            },
        )
        .unwrap_err();
        assert_eq!(e.name, "covariance_every");
        let mut f = Eskf::new(s0, params()).unwrap();
        let e = f
            .position_fix(&Vector3::zeros(), &Matrix3::from_diagonal_element(-1.0))
            .unwrap_err();
        assert_eq!(e.name, "position_fix_cov");
    }

    /// The reset keeps P symmetric and the injected state consistent: a pose fix with
    /// a tiny σ puts the state on the fix.
    #[test]
    fn pose_fix_pulls_the_state_to_a_confident_fix() {
        let s0 = NavState::at_rest(UnitQuaternion::identity(), Vector3::zeros());
        let mut f = Eskf::new(
            s0,
            EskfParams {
                initial_position_sigma_m: 1.0,
                initial_attitude_sigma_rad: 0.1,
                ..params()
            },
        )
        .unwrap();
        let z_p = Vector3::new(0.1, -0.2, 0.3);
        let z_q = UnitQuaternion::from_scaled_axis(Vector3::new(0.01, -0.02, 0.03));
        f.pose_fix(&z_p, &z_q, &Matrix6::from_diagonal_element(1e-12))
            .unwrap();
        assert!((f.state().p_n_m - z_p).norm() < 1e-6);
        // Ratio σ_R²/σ_P² = 1e-12/1e-2: the residual is 1e-10 of 0.037 rad, plus the
        // second-order of the reset.
        assert!(f.state().q_nb.angle_to(&z_q) < 1e-6);
        let p = f.covariance();
        assert!((p - p.transpose()).abs().max() == 0.0);
    }
}
