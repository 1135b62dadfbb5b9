//! The Rauch–Tung–Striebel smoother over a stored forward pass of the same filter
//! ([`super::kalman::Kalman`]), offline.
//!
//! # Forward pass
//!
//! [`ForwardPass`] drives a `Kalman` and keeps, per *node*, the transition `F` into
//! it, the predicted state and covariance, and the filtered ones after the node's
//! measurements. A node is made by every step that moves the state: a sample's
//! prediction (`F = Φ`, `Q` the step's), a pause of the sample clock (the bias states'
//! `Φ` and `Q` over it, [`Kalman::pause`]), and the engine's between-sample operations,
//! which are affine and noise-free — assigning a component (`F = I` with that diagonal
//! 0, which zeroes its row and column of `P` as [`Kalman::assign`] does), shifting the
//! residual bias when the compensation takes it (`F = I`), re-expressing the scale
//! factor (`F = I` with `F_ss = old/new`). Measurements (zero velocity, position) are
//! scalar Joseph updates on the current node, as in the causal filter, so a forward
//! pass replaying the engine's [`FilterOp`]s reproduces its estimates bit for bit; the
//! smoother may add measurements the causal filter did not have (rest intervals found
//! afterwards, base fixes read from a recording) at given samples.
//!
//! # Backward pass
//!
//! `C_k = P_k|k·F_{k+1}ᵀ·P_{k+1|k}⁻`, `x_k|N = x_k|k + C_k·(x_{k+1|N} − x_{k+1|k})`,
//! `P_k|N = P_k|k + C_k·(P_{k+1|N} − P_{k+1|k})·C_kᵀ`. `P_{k+1|k}` is often singular
//! here (a state with no variance: the bias rate when the temperature is held, the
//! position right after an assignment, everything in a noise-free limit), so `⁻` is a
//! generalised inverse: the covariance scaled to unit diagonal (states whose variance
//! is 0 left out), inverted on its eigenvectors with eigenvalues above 1e-13 of the
//! largest, scaled back. Any `G` with `P·G·P = P` gives the conditional mean and
//! covariance, because `P_k|k·Fᵀ` and the innovation `x_{k+1|N} − x_{k+1|k}` lie in
//! the range of `P_{k+1|k}`. Cross-covariances of smoothed states follow from the
//! gains: `Cov(x_a, x_b | all) = C_a·…·C_{b−1}·P_b|N` for `a < b`
//! ([`Smoothed::position_covariance`]).
//!
//! This is the smoother of Colomar, Nilsson and Händel, "Smoothing for ZUPT-aided
//! INSs" (2012; OpenShoe): the forward ZUPT-aided filter stored, an RTS pass backwards,
//! so each zero-velocity interval informs the states before it as well as after.
//!
//! Invariant: pure (no I/O, no clock); allocates (offline only, never on the sampling
//! thread).

use super::kalman::{Cov, Kalman, N, P, S, State, V};
use super::log::FilterOp;
use nalgebra::SymmetricEigen;
use std::ops::Range;

#[derive(Debug, Clone, Copy)]
struct Node {
    /// The transition into this node (identity for the first).
    f: Cov,
    x_pred: State,
    p_pred: Cov,
    x: State,
    p: Cov,
}

/// The forward pass, stored.
#[derive(Debug, Clone)]
pub struct ForwardPass {
    kf: Kalman,
    nodes: Vec<Node>,
    /// Per sample: its sequence and its node.
    samples: Vec<(u64, usize)>,
    /// A zero-velocity measurement has been made since the last prediction.
    zv_here: bool,
    /// The last node is a sample's: a measurement after it opens a new node (F = I),
    /// so the sample keeps the state it was reported with.
    sealed: bool,
}

impl ForwardPass {
    /// Starts from the filter as it is.
    pub fn new(kf: Kalman) -> Self {
        let mut f = Self {
            kf,
            nodes: Vec::new(),
            samples: Vec::new(),
            zv_here: false,
            sealed: false,
        };
        f.push(Cov::identity());
        f
    }

    pub fn filter(&self) -> &Kalman {
        &self.kf
    }

    fn push(&mut self, f: Cov) {
        self.sealed = false;
        let (x, p) = (*self.kf.state(), *self.kf.covariance());
        self.nodes.push(Node {
            f,
            x_pred: x,
            p_pred: p,
            x,
            p,
        });
    }

    fn unseal(&mut self) {
        if self.sealed {
            self.push(Cov::identity());
        }
    }

    fn updated(&mut self) {
        let n = self
            .nodes
            .last_mut()
            .expect("a forward pass has a first node");
        n.x = *self.kf.state();
        n.p = *self.kf.covariance();
    }

    pub fn set_dt(&mut self, dt: f64) {
        self.step(&FilterOp::SetDt(dt));
    }

    pub fn predict(&mut self, accel_in_s2: f64) {
        self.step(&FilterOp::Predict(accel_in_s2));
    }

    pub fn zero_velocity(&mut self) {
        self.step(&FilterOp::ZeroVelocity);
    }

    pub fn position(&mut self, position_in: f64, sigma_in: f64) {
        self.step(&FilterOp::Position {
            position_in,
            sigma_in,
        });
    }

    /// Panics for an index that is no state (a replay refuses it first).
    pub fn assign(&mut self, index: usize, value: f64) {
        assert!(index < N, "state index {index}");
        self.step(&FilterOp::Assign { index, value });
    }

    /// A bias step between samples: a transition F = I whose prediction carries the
    /// step's variance (RTS treats it as the process noise it is).
    pub fn bias_step(&mut self, variance: f64) {
        self.step(&FilterOp::BiasStep { variance });
    }

    /// The sample clock stopped ([`Kalman::pause`]): a transition of the bias states
    /// with its own process noise, a node as a prediction is.
    pub fn pause(&mut self, elapsed_s: f64) {
        self.step(&FilterOp::Pause { elapsed_s });
    }

    /// An acceleration not seen over a gap while moving ([`Kalman::add_unknown_input`]):
    /// its variance added between samples, a node with F = I.
    pub fn unknown_input(&mut self, sigma_a_in_s2: f64, duration_s: f64) {
        self.step(&FilterOp::UnknownInput {
            sigma_a_in_s2,
            duration_s,
        });
    }

    pub fn rebase_bias(&mut self, bias_in_s2: f64, rate_in_s3: f64) {
        self.step(&FilterOp::RebaseBias {
            bias_in_s2,
            rate_in_s3,
        });
    }

    pub fn rebase_scale_factor(&mut self, old: f64, new: f64) {
        self.step(&FilterOp::RebaseScale { old, new });
    }

    /// One step other than [`FilterOp::Init`]: the filter's own call
    /// ([`FilterOp::apply_to`], as the engine's filter made it), and the node it
    /// makes — a prediction or a pause its Φ, an assignment `I` with that diagonal 0,
    /// a rebase of the scale factor `I` with `F_ss = old/new` (none when nothing
    /// changed), the other between-sample steps `I`; a measurement updates the
    /// current node (a new one, `F = I`, after a sample's end).
    fn step(&mut self, op: &FilterOp) {
        let measurement = matches!(
            op,
            FilterOp::ZeroVelocity
                | FilterOp::ZeroVelocityConsiderScale { .. }
                | FilterOp::MeanZeroVelocity { .. }
                | FilterOp::Position { .. }
        );
        if measurement {
            self.unseal();
        }
        let r = op.apply_to(&mut self.kf);
        match *op {
            FilterOp::Init(_) | FilterOp::SetDt(_) => {}
            FilterOp::Predict(_) => {
                self.push(*self.kf.last_transition());
                self.zv_here = false;
            }
            FilterOp::Pause { .. } => self.push(*self.kf.last_transition()),
            FilterOp::ZeroVelocity
            | FilterOp::ZeroVelocityConsiderScale { .. }
            | FilterOp::MeanZeroVelocity { .. } => {
                self.zv_here = true;
                self.updated();
            }
            FilterOp::Position { .. } => self.updated(),
            FilterOp::Assign { index, .. } => {
                let mut f = Cov::identity();
                f[(index, index)] = 0.0;
                self.push(f);
            }
            FilterOp::RebaseScale { .. } => {
                if r != 1.0 {
                    let mut f = Cov::identity();
                    f[(S, S)] = r;
                    self.push(f);
                }
            }
            FilterOp::BiasStep { .. }
            | FilterOp::UnknownInput { .. }
            | FilterOp::RebaseBias { .. } => self.push(Cov::identity()),
            FilterOp::Sample { sequence, .. } => self.end_sample(sequence),
        }
    }

    /// The end of a sample's step.
    pub fn end_sample(&mut self, sequence: u64) {
        self.samples.push((sequence, self.nodes.len() - 1));
        self.sealed = true;
    }

    /// Samples ended so far.
    pub fn samples(&self) -> usize {
        self.samples.len()
    }

    /// Replays one logged step ([`FilterOp::Init`] restarts from its filter only
    /// when nothing has been stored yet; later it is refused).
    pub fn apply(&mut self, op: &FilterOp) -> Result<(), SmoothError> {
        match *op {
            FilterOp::Init(ref k) => {
                if self.nodes.len() > 1 || !self.samples.is_empty() {
                    return Err(SmoothError::InitInside);
                }
                *self = Self::new(**k);
            }
            FilterOp::Assign { index, .. } if index >= N => {
                return Err(SmoothError::BadIndex(index));
            }
            _ => self.step(op),
        }
        Ok(())
    }

    /// The backward pass.
    pub fn smooth(self) -> Smoothed {
        let n = self.nodes.len();
        let mut xs = vec![State::zeros(); n];
        let mut ps = vec![Cov::zeros(); n];
        let mut gains = vec![Cov::zeros(); n.saturating_sub(1)];
        xs[n - 1] = self.nodes[n - 1].x;
        ps[n - 1] = self.nodes[n - 1].p;
        for k in (0..n - 1).rev() {
            let (cur, next) = (&self.nodes[k], &self.nodes[k + 1]);
            let c = cur.p * next.f.transpose() * generalised_inverse(&next.p_pred);
            xs[k] = cur.x + c * (xs[k + 1] - next.x_pred);
            let p = cur.p + c * (ps[k + 1] - next.p_pred) * c.transpose();
            ps[k] = (p + p.transpose()) * 0.5;
            gains[k] = c;
        }
        Smoothed {
            forward: self.kf,
            nodes: self.nodes,
            xs,
            ps,
            gains,
            samples: self.samples,
        }
    }
}

/// A generalised inverse `G` of a positive semi-definite `P` (`P·G·P = P`): on the
/// unit-diagonal scaling of the states with variance, the eigenvalues above 1e-13 of
/// the largest inverted.
fn generalised_inverse(p: &Cov) -> Cov {
    let mut d = [0.0; N];
    for (i, di) in d.iter_mut().enumerate() {
        let v = p[(i, i)];
        if v > f64::MIN_POSITIVE && v.is_finite() {
            *di = 1.0 / v.sqrt();
        }
    }
    let mut r = Cov::zeros();
    for i in 0..N {
        for j in 0..N {
            r[(i, j)] = p[(i, j)] * d[i] * d[j];
        }
    }
    let eig = SymmetricEigen::new(r);
    let max = eig.eigenvalues.iter().cloned().fold(0.0, f64::max);
    let mut g = Cov::zeros();
    if max > 0.0 {
        for (k, &l) in eig.eigenvalues.iter().enumerate() {
            if l > 1e-13 * max {
                let v = eig.eigenvectors.column(k);
                g += v * v.transpose() / l;
            }
        }
    }
    for i in 0..N {
        for j in 0..N {
            g[(i, j)] *= d[i] * d[j];
        }
    }
    g
}

/// The smoothed pass.
#[derive(Debug, Clone)]
pub struct Smoothed {
    /// The forward filter at the pass's end (where a later pass can go on from).
    forward: Kalman,
    nodes: Vec<Node>,
    xs: Vec<State>,
    ps: Vec<Cov>,
    gains: Vec<Cov>,
    samples: Vec<(u64, usize)>,
}

impl Smoothed {
    /// Samples (in the order they ended).
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The forward pass's filter at its end, extra measurements included: a later
    /// pass over the log that follows can start from it (smoothed and filtered agree
    /// at the last node).
    pub fn forward_filter(&self) -> &Kalman {
        &self.forward
    }

    pub fn sequence(&self, i: usize) -> u64 {
        self.samples[i].0
    }

    /// The causal filter's state and covariance at sample `i` (of this forward pass).
    pub fn filtered(&self, i: usize) -> (&State, &Cov) {
        let n = &self.nodes[self.samples[i].1];
        (&n.x, &n.p)
    }

    /// The smoothed state and covariance at sample `i`.
    pub fn smoothed(&self, i: usize) -> (&State, &Cov) {
        let k = self.samples[i].1;
        (&self.xs[k], &self.ps[k])
    }

    pub fn position_in(&self, i: usize) -> f64 {
        self.smoothed(i).0[P]
    }

    pub fn velocity_in_s(&self, i: usize) -> f64 {
        self.smoothed(i).0[V]
    }

    pub fn position_sigma_in(&self, i: usize) -> f64 {
        self.smoothed(i).1[(P, P)].max(0.0).sqrt()
    }

    pub fn filtered_position_sigma_in(&self, i: usize) -> f64 {
        self.filtered(i).1[(P, P)].max(0.0).sqrt()
    }

    /// Cov(p_i, p_j) of the smoothed positions at samples `i` and `j`.
    pub fn position_covariance(&self, i: usize, j: usize) -> f64 {
        let (a, b) = (self.samples[i].1, self.samples[j].1);
        let (a, b) = (a.min(b), a.max(b));
        // e_Pᵀ·C_a·…·C_{b−1}·P_b|N·e_P.
        let mut row = nalgebra::SMatrix::<f64, 1, N>::zeros();
        row[(0, P)] = 1.0;
        for k in a..b {
            row *= self.gains[k];
        }
        (row * self.ps[b].column(P))[(0, 0)]
    }
}

/// Measurements the smoother adds to the logged forward pass, by sample (the
/// position of a [`FilterOp::Sample`] in the log, from 0).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Extra {
    /// Zero velocity at every sample in these ranges (not twice where the log already
    /// has one).
    pub zero_velocity: Vec<Range<usize>>,
    /// Position fixes at samples: (sample, position, σ).
    pub position_fixes: Vec<(usize, f64, f64)>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SmoothError {
    #[error("the filter log does not start with the filter's state (FilterOp::Init)")]
    NoInit,
    #[error("a FilterOp::Init inside the filter log")]
    InitInside,
    #[error("state index {0} in the filter log: the filter has {N} states")]
    BadIndex(usize),
    #[error("the filter log has no samples")]
    Empty,
    #[error("the smoother smooths the Kalman filter: the engine's estimator must be kalman")]
    NotKalman,
}

/// The runs of `true` in `flags`, each shrunk by `guard` at both ends (and dropped
/// when nothing is left): rest intervals from a detector whose window lags the
/// signal, kept clear of the motion on either side.
pub fn eroded_intervals(flags: &[bool], guard: usize) -> Vec<Range<usize>> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < flags.len() {
        if !flags[i] {
            i += 1;
            continue;
        }
        let start = i;
        while i < flags.len() && flags[i] {
            i += 1;
        }
        let (a, b) = (start + guard, i.saturating_sub(guard));
        if a < b {
            out.push(a..b);
        }
    }
    out
}

/// The frequency of the sensor's strongest line (27 Hz, 98 µG), whose velocity
/// amplitude is the zero-velocity fix's σ ([`crate::estimate::kalman::KalmanParams`]).
pub const ZV_ERROR_LINE_HZ: f64 = 27.0;

/// Zero-velocity fixes over detected rest: the eroded rest runs, one sample per
/// period of the 27 Hz line. The fix's error is that line's velocity (and the
/// filtered noise's), correlated over a period, so a fix per sample would count one
/// error ≈ 11 times at 300 Hz and make the smoother overconfident (measured: 50 runs
/// of scheme 2 at 300 Hz, one fix per sample: smoothed mean −0.0042 in, 18 % within
/// 2σ; one per 10 samples: −0.0007 in, 86 %).
pub fn rest_fixes(at_rest: &[bool], guard: usize, rate_hz: f64) -> Vec<std::ops::Range<usize>> {
    let step = (rate_hz / ZV_ERROR_LINE_HZ).ceil().max(1.0) as usize;
    eroded_intervals(at_rest, guard)
        .into_iter()
        .flat_map(|r| r.step_by(step).map(|i| i..i + 1))
        .collect()
}

/// Replays a filter log with the extra measurements and smooths it.
pub fn smooth_log(ops: &[FilterOp], extra: &Extra) -> Result<Smoothed, SmoothError> {
    let Some(FilterOp::Init(k)) = ops.first() else {
        return Err(SmoothError::NoInit);
    };
    let mut fw = ForwardPass::new(**k);
    let mut zv = extra.zero_velocity.clone();
    zv.sort_by_key(|r| r.start);
    let mut fixes = extra.position_fixes.clone();
    fixes.sort_by_key(|f| f.0);
    let (mut zi, mut fi) = (0, 0);
    for op in &ops[1..] {
        if let FilterOp::Sample { .. } = op {
            let i = fw.samples();
            while zi < zv.len() && zv[zi].end <= i {
                zi += 1;
            }
            if !fw.zv_here && zv[zi..].iter().any(|r| r.contains(&i)) {
                fw.zero_velocity();
            }
            while fi < fixes.len() && fixes[fi].0 <= i {
                if fixes[fi].0 == i {
                    fw.position(fixes[fi].1, fixes[fi].2);
                }
                fi += 1;
            }
        }
        fw.apply(op)?;
    }
    if fw.samples() == 0 {
        return Err(SmoothError::Empty);
    }
    Ok(fw.smooth())
}

#[cfg(test)]
mod tests;
