//! The Rauch–Tung–Striebel smoother over a recorded forward pass of the error-state
//! filter ([`super::eskf::Eskf::with_recording`]), offline.
//!
//! Each node `k` holds `Φ_k` (into it), `P_k|k−1`, `P_k|k`, the nominal state after
//! its updates and `dx_k`, the error estimate injected there. After an injection the
//! filtered error's mean is 0 about the node's nominal state, so the backward pass
//! runs on error states (Colomar, Nilsson, Händel, "Smoothing for ZUPT-aided INSs",
//! IPIN 2012, as in OpenShoe):
//!
//! ```text
//! C_k    = P_k|k · Φ_{k+1}ᵀ · P_{k+1|k}⁻
//! δx_k|N = C_k · (δx_{k+1|N} + dx_{k+1})       (δx_{k+1|N} is about the filtered
//!                                              nominal, dx_{k+1} moves it back to
//!                                              the predicted one, the prediction 0)
//! P_k|N  = P_k|k + C_k · (P_{k+1|N} − P_{k+1|k}) · C_kᵀ
//! ```
//!
//! and the smoothed state is the node's nominal state with `δx_k|N` injected. The
//! reset's second-order rotation (`G`) is neglected in the backward pass. `⁻` is a
//! generalised inverse (the covariance scaled to unit diagonal, states with zero
//! variance left out, eigenvalues below 1e-13 of the largest dropped), as in
//! [`crate::estimate::smoother`], since a state with no prior and no process noise
//! makes `P_{k+1|k}` singular.
//!
//! Invariant: pure; allocates its output (offline, never on the sampling thread).

use super::eskf::{Cov15, ErrState, IBA, IBG, IP, ITH, IV, Node, pose_block};
use super::strapdown::{NavState, rotation_vector_to_quaternion};
use nalgebra::{Matrix6, SymmetricEigen, UnitQuaternion, Vector3};

/// One smoothed node.
#[derive(Debug, Clone, Copy)]
pub struct SmoothedNode {
    pub t_s: f64,
    pub nav: NavState,
    pub b_a_mps2: Vector3<f64>,
    pub b_g_rad_s: Vector3<f64>,
    pub cov: Cov15,
}

impl SmoothedNode {
    /// Position then attitude covariance.
    pub fn pose_covariance(&self) -> Matrix6<f64> {
        pose_block(&self.cov)
    }
}

fn pinv(p: &Cov15) -> Cov15 {
    let mut d = ErrState::zeros();
    for i in 0..15 {
        let v = p[(i, i)];
        d[i] = if v > 0.0 { 1.0 / v.sqrt() } else { 0.0 };
    }
    let dm = Cov15::from_diagonal(&d);
    let scaled = dm * p * dm;
    // Where no eigenvalue would be cut below, the plain inverse (by Cholesky, ≈ 10×
    // cheaper than the eigendecomposition) is the same matrix. The unit diagonal
    // bounds λ_max ≤ 15, and λ_min ≥ 1/‖A⁻¹‖₂ ≥ 1/(15·max|A⁻¹_ij|); so
    // max|A⁻¹_ij| < 1/(225·1e-13) guarantees λ_min > 1e-13·λ_max.
    if d.iter().all(|&x| x > 0.0)
        && let Some(ch) = scaled.cholesky()
    {
        let inv = ch.inverse();
        if inv.amax() < 1.0 / (225.0 * 1e-13) {
            return dm * inv * dm;
        }
    }
    let eig = SymmetricEigen::new(scaled);
    let max = eig.eigenvalues.max();
    let mut inv = Cov15::zeros();
    for i in 0..15 {
        let l = eig.eigenvalues[i];
        if l > 1e-13 * max {
            let v = eig.eigenvectors.column(i);
            inv += v * v.transpose() / l;
        }
    }
    dm * inv * dm
}

fn apply(n: &Node, dx: &ErrState, cov: Cov15) -> SmoothedNode {
    let mut nav = n.nav;
    nav.p_n_m += dx.fixed_rows::<3>(IP);
    nav.v_n_mps += dx.fixed_rows::<3>(IV);
    let dth: Vector3<f64> = dx.fixed_rows::<3>(ITH).into_owned();
    nav.q_nb = UnitQuaternion::new_normalize(
        (rotation_vector_to_quaternion(&dth) * nav.q_nb).into_inner(),
    );
    SmoothedNode {
        t_s: n.t_s,
        nav,
        b_a_mps2: n.b_a_mps2 + dx.fixed_rows::<3>(IBA),
        b_g_rad_s: n.b_g_rad_s + dx.fixed_rows::<3>(IBG),
        cov,
    }
}

/// The smoothed states at every node, in order.
pub fn smooth(nodes: &[Node]) -> Vec<SmoothedNode> {
    let Some(last) = nodes.last() else {
        return Vec::new();
    };
    let mut out = Vec::with_capacity(nodes.len());
    let mut dx = ErrState::zeros();
    let mut ps = last.p;
    out.push(apply(last, &dx, ps));
    for k in (0..nodes.len() - 1).rev() {
        let (n, next) = (&nodes[k], &nodes[k + 1]);
        let c = n.p * next.phi.transpose() * pinv(&next.p_pred);
        dx = c * (dx + next.injected);
        let p = n.p + c * (ps - next.p_pred) * c.transpose();
        ps = 0.5 * (p + p.transpose());
        out.push(apply(n, &dx, ps));
    }
    out.reverse();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A random covariance: `A·Aᵀ` plus a diagonal, with variances spread over ten
    /// decades as the filter's are (m², rad², (m/s²)² …).
    fn spd(seed: u64, floor: f64) -> Cov15 {
        let mut g = crate::sensor::Gaussian::new(seed);
        let a = Cov15::from_fn(|_, _| g.next());
        let d = ErrState::from_fn(|i, _| 10f64.powf(-(i as f64) * 10.0 / 14.0));
        let dm = Cov15::from_diagonal(&d);
        dm * (a * a.transpose() + Cov15::identity() * floor) * dm
    }

    #[test]
    fn pinv_is_the_inverse_where_the_covariance_is_well_conditioned() {
        // The Cholesky path's answer is checked against the definition, A·A⁻¹ = I,
        // not against the eigendecomposition it replaces; in the unit-diagonal
        // scaling, where the ten decades do not amplify the rounding.
        for seed in 0..20 {
            let p = spd(seed, 1.0);
            let d = Cov15::from_diagonal(&ErrState::from_fn(|i, _| p[(i, i)].sqrt()));
            let di = d.try_inverse().unwrap();
            let r = ((di * p * di) * (d * pinv(&p) * d) - Cov15::identity()).amax();
            assert!(r < 1e-8, "seed {seed}: |A·pinv(A) − I| = {r:e}");
        }
    }

    #[test]
    fn pinv_of_a_state_with_no_variance_leaves_it_out() {
        // A state with zero variance (no prior, no process noise) makes the matrix
        // singular: the generalised inverse is the inverse of the rest, zero there.
        let mut p = spd(7, 1.0);
        for k in 0..15 {
            p[(3, k)] = 0.0;
            p[(k, 3)] = 0.0;
        }
        let inv = pinv(&p);
        assert!((0..15).all(|k| inv[(3, k)] == 0.0 && inv[(k, 3)] == 0.0));
        let mut want = p;
        want[(3, 3)] = 1.0;
        let mut want = want.try_inverse().unwrap();
        want[(3, 3)] = 0.0;
        let r = (inv - want).amax() / want.amax();
        assert!(r < 1e-8, "relative difference {r:e}");
    }
}
