//! Standard Denavit–Hartenberg kinematics of a six-revolute-joint arm.
//!
//! Link i's frame follows from frame i−1 by `Rz(θ_i + offset_i) · Tz(d_i) · Tx(a_i) ·
//! Rx(α_i)` (the standard, "distal" convention of Spong, Hutchinson & Vidyasagar,
//! *Robot Modeling and Control* §3.2; Corke, *Robotics, Vision and Control* §7.1).
//! Joint i turns about z_{i−1} through o_{i−1}, so the geometric Jacobian's column i is
//! `[z_{i−1} × (o_6 − o_{i−1}); z_{i−1}]` (linear rows first, base frame; Spong eq.
//! 4.61). Inverse kinematics is damped least squares (Wampler 1986; Buss 2004 §5):
//! `Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e` with `e = [p* − p; log(R* Rᵀ)]`, iterated from a seed.

use crate::dsp::{ParamError, positive_finite};
use nalgebra::{Isometry3, Matrix6, Translation3, UnitQuaternion, Vector3, Vector6};
use std::fmt;

/// Joint angles, rad, joint 1 (base) first.
pub type Joints = [f64; 6];

/// One standard-DH link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DhLink {
    pub a_m: f64,
    pub alpha_rad: f64,
    pub d_m: f64,
    /// Added to the joint variable (θ_i = q_i + offset).
    pub theta_offset_rad: f64,
}

impl DhLink {
    /// `Rz(θ) Tz(d) Tx(a) Rx(α)` as an isometry.
    pub fn transform(&self, q_rad: f64) -> Isometry3<f64> {
        let th = q_rad + self.theta_offset_rad;
        // Two half-angle sin/cos pairs give all of it (the arm's hottest function:
        // every RK4 stage evaluates the chain): Rz(θ)·Rx(α) as quaternions,
        // (c_z + s_z k)(c_x + s_x i) = c_z c_x + c_z s_x i + s_z s_x j + s_z c_x k,
        // and sin θ = 2 s_z c_z, cos θ = c_z² − s_z².
        let (sz, cz) = (0.5 * th).sin_cos();
        let (sx, cx) = (0.5 * self.alpha_rad).sin_cos();
        let rot = UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(
            cz * cx,
            cz * sx,
            sz * sx,
            sz * cx,
        ));
        let (s, c) = (2.0 * sz * cz, cz * cz - sz * sz);
        Isometry3::from_parts(Translation3::new(self.a_m * c, self.a_m * s, self.d_m), rot)
    }
}

/// A six-joint arm: its DH table and the point masses the compliance model weighs.
#[derive(Debug, Clone, PartialEq)]
pub struct ArmModel {
    pub name: &'static str,
    pub links: [DhLink; 6],
    /// Link masses, kg.
    pub link_mass_kg: [f64; 6],
    /// Each link's centre of mass in its own DH frame i, m.
    pub link_com_m: [Vector3<f64>; 6],
    /// The maker's rated payload, kg.
    pub rated_payload_kg: f64,
    /// The maker's stated reach, m.
    pub reach_m: f64,
}

/// Every frame of the chain in the base frame: index 0 is the base (identity), index
/// i the frame of link i, index 6 the flange.
pub type Frames = [Isometry3<f64>; 7];

impl ArmModel {
    /// The frames of all links for joint angles `q`.
    pub fn frames(&self, q: &Joints) -> Frames {
        let mut f = [Isometry3::identity(); 7];
        for i in 0..6 {
            f[i + 1] = f[i] * self.links[i].transform(q[i]);
        }
        f
    }

    /// The flange's pose in the base frame.
    pub fn fk(&self, q: &Joints) -> Isometry3<f64> {
        let mut t = Isometry3::identity();
        for (link, qi) in self.links.iter().zip(q) {
            t *= link.transform(*qi);
        }
        t
    }

    /// The geometric Jacobian at the flange, from the frames: column i =
    /// `[z_{i−1} × (o_6 − o_{i−1}); z_{i−1}]`.
    pub fn jacobian_from_frames(frames: &Frames) -> Matrix6<f64> {
        let o6 = frames[6].translation.vector;
        let mut j = Matrix6::zeros();
        for (i, f) in frames.iter().take(6).enumerate() {
            let z = f.rotation * Vector3::z();
            let o = f.translation.vector;
            let lin = z.cross(&(o6 - o));
            j.fixed_view_mut::<3, 1>(0, i).copy_from(&lin);
            j.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
        }
        j
    }

    /// The geometric Jacobian (6×6, linear rows then angular, base frame).
    pub fn jacobian(&self, q: &Joints) -> Matrix6<f64> {
        Self::jacobian_from_frames(&self.frames(q))
    }

    /// Damped-least-squares inverse kinematics of the flange pose `target`, from
    /// `seed`. Converges when the position error is below `opts.tol_m` and the
    /// rotation error below `opts.tol_rad`; otherwise an [`IkError`] naming the pose.
    pub fn ik(
        &self,
        target: &Isometry3<f64>,
        seed: &Joints,
        opts: &IkOptions,
    ) -> Result<Joints, IkError> {
        let mut q = *seed;
        let mut err = pose_error(target, &self.fk(&q));
        for iter in 0..opts.max_iterations {
            let (ep, er) = (err.fixed_rows::<3>(0).norm(), err.fixed_rows::<3>(3).norm());
            if ep < opts.tol_m && er < opts.tol_rad {
                return Ok(wrap_all(q));
            }
            let j = self.jacobian(&q);
            let jjt = j * j.transpose() + Matrix6::identity() * (opts.damping * opts.damping);
            let Some(y) = jjt.cholesky().map(|c| c.solve(&err)) else {
                return Err(IkError::new(target, ep, er, iter));
            };
            let mut dq = j.transpose() * y;
            let n = dq.amax();
            if n > opts.max_step_rad {
                dq *= opts.max_step_rad / n;
            }
            for (qi, d) in q.iter_mut().zip(dq.iter()) {
                *qi += d;
            }
            err = pose_error(target, &self.fk(&q));
        }
        let (ep, er) = (err.fixed_rows::<3>(0).norm(), err.fixed_rows::<3>(3).norm());
        if ep < opts.tol_m && er < opts.tol_rad {
            return Ok(wrap_all(q));
        }
        Err(IkError::new(target, ep, er, opts.max_iterations))
    }
}

/// `[p* − p; log(R* Rᵀ)]`: the twist (base frame) that takes `pose` to `target`.
pub fn pose_error(target: &Isometry3<f64>, pose: &Isometry3<f64>) -> Vector6<f64> {
    let dp = target.translation.vector - pose.translation.vector;
    let dr = (target.rotation * pose.rotation.inverse()).scaled_axis();
    Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

fn wrap_all(mut q: Joints) -> Joints {
    for qi in &mut q {
        *qi = wrap_pi(*qi);
    }
    q
}

/// An angle wrapped to (−π, π].
pub fn wrap_pi(x: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let y = (x + PI).rem_euclid(TAU) - PI;
    if y <= -PI { y + TAU } else { y }
}

/// Inverse-kinematics settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IkOptions {
    pub max_iterations: usize,
    pub tol_m: f64,
    pub tol_rad: f64,
    /// λ of the damped least squares, in the error's units (m ~ rad for an arm of
    /// ~1 m reach).
    pub damping: f64,
    /// Largest joint change per iteration, rad.
    pub max_step_rad: f64,
}

impl Default for IkOptions {
    fn default() -> Self {
        Self {
            max_iterations: 200,
            tol_m: 1e-10,
            tol_rad: 1e-10,
            damping: 1e-3,
            max_step_rad: 0.3,
        }
    }
}

impl IkOptions {
    /// Checks the settings: positive tolerances, damping and step, ≥ 1 iteration.
    pub fn validate(&self) -> Result<(), ParamError> {
        if self.max_iterations == 0 {
            return Err(ParamError::new("max_iterations", 0, "must be at least 1"));
        }
        positive_finite("tol_m", self.tol_m)?;
        positive_finite("tol_rad", self.tol_rad)?;
        positive_finite("damping", self.damping)?;
        positive_finite("max_step_rad", self.max_step_rad)?;
        Ok(())
    }
}

/// Inverse kinematics did not reach the pose.
#[derive(Debug, Clone, PartialEq)]
pub struct IkError {
    /// The target flange position, m (base frame).
    pub target_m: Vector3<f64>,
    /// The target orientation as roll, pitch, yaw, rad.
    pub target_rpy_rad: (f64, f64, f64),
    pub residual_m: f64,
    pub residual_rad: f64,
    pub iterations: usize,
}

impl IkError {
    fn new(target: &Isometry3<f64>, residual_m: f64, residual_rad: f64, iterations: usize) -> Self {
        Self {
            target_m: target.translation.vector,
            target_rpy_rad: target.rotation.euler_angles(),
            residual_m,
            residual_rad,
            iterations,
        }
    }
}

impl fmt::Display for IkError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let p = self.target_m;
        let (r, pi, y) = self.target_rpy_rad;
        write!(
            f,
            "inverse kinematics did not converge for the pose at ({:.4}, {:.4}, {:.4}) m, \
             rpy ({:.4}, {:.4}, {:.4}) rad: residual {:.3e} m, {:.3e} rad after {} iterations \
             (unreachable or singular)",
            p.x, p.y, p.z, r, pi, y, self.residual_m, self.residual_rad, self.iterations
        )
    }
}

impl std::error::Error for IkError {}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::models::{puma560, ur5e};
    use rand_distr::{Distribution, Open01};
    use rand_xoshiro::Xoshiro256PlusPlus;
    use rand_xoshiro::rand_core::SeedableRng;
    use std::f64::consts::{FRAC_PI_2, PI};

    fn uniform(rng: &mut Xoshiro256PlusPlus, lo: f64, hi: f64) -> f64 {
        let u: f64 = Open01.sample(rng);
        lo + (hi - lo) * u
    }

    fn rot_close(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
        a.angle_to(b)
    }

    #[test]
    fn puma560_at_qz_is_corkes_published_pose() {
        // Corke, Robotics, Vision and Control (2nd ed.) §7.2: p560.fkine(qz) =
        // [1 0 0 0.4521; 0 1 0 −0.1500; 0 0 1 0.4318]: a2 + a3 forward, −d3 sideways,
        // d4 up, identity rotation.
        let t = puma560().fk(&[0.0; 6]);
        let p = t.translation.vector;
        assert!(
            (p - Vector3::new(0.4521, -0.15005, 0.4318)).norm() < 1e-12,
            "{p}"
        );
        assert!(t.rotation.angle() < 1e-12);
    }

    #[test]
    fn ur5e_at_zero_is_the_hand_derived_pose() {
        // By hand from the DH table at q = 0: T1 = Tz(d1)Rx(π/2); T2 = Tx(a2), T3 =
        // Tx(a3) move along base x (R1 = Rx(π/2) keeps x); T4 = Tz(d4)Rx(π/2): z of
        // frame 3 is Rx(π/2)ẑ = −ŷ, so −d4 along y, R4 = Rx(π); T5 = Tz(d5)Rx(−π/2):
        // z4 = −ẑ, so −d5 in z, R5 = Rx(π/2); T6 = Tz(d6): z5 = −ŷ, −d6 in y.
        // Flange at (a2 + a3, −(d4 + d6), d1 − d5), rotation Rx(π/2).
        let t = ur5e().fk(&[0.0; 6]);
        let p = t.translation.vector;
        let want = Vector3::new(-0.425 - 0.3922, -(0.1333 + 0.0996), 0.1625 - 0.0997);
        assert!((p - want).norm() < 1e-12, "{p}");
        let r = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), FRAC_PI_2);
        assert!(rot_close(&t.rotation, &r) < 1e-12);
    }

    #[test]
    fn ur5e_shoulder_up_is_the_hand_derived_pose() {
        // q2 = −π/2 turns everything beyond joint 2 about z1 = −ŷ (through o1 =
        // (0, 0, d1)) by −π/2, i.e. Ry(+π/2) (x → −z, z → x): the upper arm, along −x
        // at q = 0, points up. The q = 0 flange offset from o1, (a2 + a3, −(d4 + d6),
        // −d5), becomes (−d5, −(d4 + d6), −(a2 + a3)); rotation Ry(π/2)·Rx(π/2).
        let t = ur5e().fk(&[0.0, -FRAC_PI_2, 0.0, 0.0, 0.0, 0.0]);
        let p = t.translation.vector;
        let want = Vector3::new(-0.0997, -(0.1333 + 0.0996), 0.1625 + 0.425 + 0.3922);
        assert!((p - want).norm() < 1e-12, "{p}");
        let r = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), FRAC_PI_2)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), FRAC_PI_2);
        assert!(rot_close(&t.rotation, &r) < 1e-12);
    }

    #[test]
    fn frames_end_at_the_flange() {
        let m = ur5e();
        let q = [0.3, -1.1, 1.4, -0.5, 0.9, 2.0];
        let f = m.frames(&q);
        assert_eq!(f[0], Isometry3::identity());
        let fk = m.fk(&q);
        assert!((f[6].translation.vector - fk.translation.vector).norm() < 1e-15);
    }

    #[test]
    fn jacobian_matches_central_differences_of_fk() {
        // Independent: column i ≈ [(p(q + h eᵢ) − p(q − h eᵢ)) / 2h;
        // log(R(q + h eᵢ) R(q − h eᵢ)ᵀ) / 2h], truncation O(h²) ≈ 1e-12 at h = 1e-6,
        // rounding ≈ 1e-16/1e-6 = 1e-10.
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(23);
        for model in [ur5e(), puma560()] {
            for _ in 0..20 {
                let q: Joints = std::array::from_fn(|_| uniform(&mut rng, -PI, PI));
                let j = model.jacobian(&q);
                let h = 1e-6;
                for i in 0..6 {
                    let (mut qp, mut qm) = (q, q);
                    qp[i] += h;
                    qm[i] -= h;
                    let (tp, tm) = (model.fk(&qp), model.fk(&qm));
                    let dp = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
                    let dr = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * h);
                    let col = j.column(i);
                    for r in 0..3 {
                        assert!((col[r] - dp[r]).abs() < 1e-8, "{} col {i} lin", model.name);
                        assert!(
                            (col[r + 3] - dr[r]).abs() < 1e-8,
                            "{} col {i} ang",
                            model.name
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn ik_round_trips_random_reachable_poses() {
        // A pose made by FK of random joints is reachable; IK from a seed 0.3 rad off
        // on every joint must land on it (not necessarily on the same joints).
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
        let opts = IkOptions::default();
        for model in [ur5e(), puma560()] {
            let mut done = 0;
            while done < 50 {
                let q: Joints = std::array::from_fn(|_| uniform(&mut rng, -PI, PI));
                // Skip near-singular draws (the test is of reachable, regular poses).
                if model.jacobian(&q).determinant().abs() < 1e-3 {
                    continue;
                }
                let target = model.fk(&q);
                let seed: Joints = std::array::from_fn(|i| q[i] + uniform(&mut rng, -0.3, 0.3));
                let sol = model
                    .ik(&target, &seed, &opts)
                    .unwrap_or_else(|e| panic!("{}: {e}", model.name));
                let got = model.fk(&sol);
                assert!((got.translation.vector - target.translation.vector).norm() < 1e-9);
                assert!(got.rotation.angle_to(&target.rotation) < 1e-9);
                done += 1;
            }
        }
    }

    #[test]
    fn ik_on_an_unreachable_pose_is_an_error_naming_it() {
        let model = ur5e();
        let target = Isometry3::translation(2.0, 0.5, 0.3);
        let err = model
            .ik(
                &target,
                &[0.0, -1.0, 1.0, 0.0, 1.0, 0.0],
                &IkOptions::default(),
            )
            .unwrap_err();
        assert!(err.residual_m > 0.5, "{err}");
        let msg = err.to_string();
        assert!(msg.contains("(2.0000, 0.5000, 0.3000) m"), "{msg}");
    }

    #[test]
    fn bad_ik_options_name_the_field() {
        let o = IkOptions {
            damping: -1.0,
            ..IkOptions::default()
        };
        assert_eq!(o.validate().unwrap_err().name, "damping");
    }
}
