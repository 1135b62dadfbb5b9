//! Moves of the arm, planned and checked on the runtime before the arm is commanded:
//! the arm's soft limits are the workspace box, as the table's are its travel.
//!
//! **Invariant:** a trajectory leaves here only if every point of the flange's path
//! is inside the box: a straight line's two ends (a box is convex), a joint move's
//! forward kinematics at `JOINT_PATH_CHECKS` instants (and its end). Sans-IO: pure
//! over the model, the box and the limits.

use crate::arm::{
    ArmModel, CartesianLimits, CartesianLine, IkOptions, JointLimits, JointMove, Joints,
    Trajectory, Workspace,
};
use crate::daemon::CoreError;
use nalgebra::{Isometry3, Translation3, Vector3};

/// Instants along a joint move at which the flange is checked against the box.
pub const JOINT_PATH_CHECKS: usize = 200;

#[derive(Debug, Clone)]
pub struct Planner {
    pub model: ArmModel,
    pub workspace: Workspace,
    pub joint: JointLimits,
    pub cartesian: CartesianLimits,
}

fn out_of_range(field: &'static str, value: String, reason: String) -> CoreError {
    CoreError::OutOfRange {
        field,
        value,
        reason,
    }
}

impl Planner {
    /// A quintic joint move from `from` (where the arm's command rests) to `to`.
    pub fn joints(&self, from: &Joints, to: &[f64]) -> Result<Trajectory, CoreError> {
        if to.len() != 6 {
            return Err(crate::daemon::invalid(
                "joints_rad",
                format!("{} values", to.len()),
                "must be 6 joint angles, rad",
            ));
        }
        let mut q = [0.0; 6];
        for (i, v) in to.iter().enumerate() {
            if !(v.is_finite() && v.abs() <= 2.0 * std::f64::consts::TAU) {
                return Err(crate::daemon::invalid(
                    "joints_rad",
                    format!("{to:?}"),
                    format!("joint {} = {v} must be finite, within ±4π rad", i + 1),
                ));
            }
            q[i] = *v;
        }
        let m = JointMove::new(*from, q, &self.joint)
            .map_err(|e| crate::daemon::invalid("joints_rad", format!("{to:?}"), e.to_string()))?;
        for k in 0..=JOINT_PATH_CHECKS {
            let t = m.duration_s * k as f64 / JOINT_PATH_CHECKS as f64;
            let (qt, _) = m.eval(t);
            let p = self.model.fk(&qt).translation.vector;
            if let Err(v) = self.workspace.check(&p) {
                return Err(out_of_range(
                    "joints_rad",
                    format!("{to:?}"),
                    format!(
                        "the flange's path leaves the workspace box at t = {t:.3} s of {:.3} s: {v}",
                        m.duration_s
                    ),
                ));
            }
        }
        Ok(Trajectory::Joint(m))
    }

    /// A straight line of the flange from where `from` puts it to `to_m`, the
    /// orientation kept.
    pub fn line(&self, from: &Joints, to_m: &Vector3<f64>) -> Result<Trajectory, CoreError> {
        const FIELDS: [&str; 3] = ["x_m", "y_m", "z_m"];
        for i in 0..3 {
            if !to_m[i].is_finite() {
                return Err(crate::daemon::invalid(FIELDS[i], to_m[i], "must be finite"));
            }
        }
        if let Err(v) = self.workspace.check(to_m) {
            let i = match v.axis {
                'x' => 0,
                'y' => 1,
                _ => 2,
            };
            return Err(out_of_range(
                FIELDS[i],
                to_m[i].to_string(),
                format!("the target is outside the workspace box: {v}"),
            ));
        }
        let start = self.model.fk(from);
        if let Err(v) = self.workspace.check(&start.translation.vector) {
            return Err(CoreError::FailedPrecondition(format!(
                "the arm is outside its workspace box ({v}): move it back with MoveJoints or MoveToStation"
            )));
        }
        let end = Isometry3::from_parts(Translation3::from(*to_m), start.rotation);
        let l = CartesianLine::new(
            &self.model,
            *from,
            end,
            &self.cartesian,
            IkOptions::default(),
        )
        .map_err(|e| {
            out_of_range(
                "x_m",
                format!("({}, {}, {})", to_m.x, to_m.y, to_m.z),
                format!("no straight line to it: {e}"),
            )
        })?;
        Ok(Trajectory::Line(Box::new(l)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::models::ur5e;

    fn planner() -> Planner {
        Planner {
            model: ur5e(),
            workspace: Workspace::new(Vector3::new(-1.0, -1.0, 0.0), Vector3::new(1.0, 1.0, 1.0))
                .unwrap(),
            joint: JointLimits::default(),
            cartesian: CartesianLimits::default(),
        }
    }

    #[test]
    fn a_joint_move_whose_path_bulges_out_of_the_box_is_refused_though_both_ends_are_inside() {
        let p = planner();
        // Joint 1 (the base) swings the flange on a circle about z, from one side
        // to the other: its |y| peaks mid-way. A box whose y half-width lies between
        // the ends' |y| and that peak holds both ends and not the middle.
        let q0 = [0.0, -1.2, 1.5, -1.9, -1.57, 0.0];
        let mut q1 = q0;
        q1[0] = std::f64::consts::PI;
        let p0 = p.model.fk(&q0).translation.vector;
        let p1 = p.model.fk(&q1).translation.vector;
        let peak = (0..=100)
            .map(|k| {
                let mut q = q0;
                q[0] = std::f64::consts::PI * k as f64 / 100.0;
                p.model.fk(&q).translation.vector.y.abs()
            })
            .fold(0.0, f64::max);
        let ends = p0.y.abs().max(p1.y.abs());
        assert!(peak > ends + 0.1, "peak {peak} ends {ends}");
        let half_y = 0.5 * (peak + ends);
        let tight = Planner {
            workspace: Workspace::new(
                Vector3::new(-1.0, -half_y, 0.0),
                Vector3::new(1.0, half_y, 1.0),
            )
            .unwrap(),
            ..p.clone()
        };
        assert!(tight.workspace.check(&p0).is_ok() && tight.workspace.check(&p1).is_ok());
        match tight.joints(&q0, &q1) {
            Err(CoreError::OutOfRange { field, reason, .. }) => {
                assert_eq!(field, "joints_rad");
                assert!(reason.contains("y ="), "{reason}");
            }
            other => panic!("{other:?}"),
        }
        // The same move in the wide box is planned.
        assert!(p.joints(&q0, &q1).is_ok());
    }

    #[test]
    fn a_line_to_a_target_outside_the_box_names_the_axis() {
        let p = planner();
        let q0 = [0.0, -1.2, 1.5, -1.9, -1.57, 0.0];
        let mut to = p.model.fk(&q0).translation.vector;
        to.z = -0.2;
        match p.line(&q0, &to) {
            Err(CoreError::OutOfRange { field, value, .. }) => {
                assert_eq!(field, "z_m");
                assert_eq!(value, "-0.2");
            }
            other => panic!("{other:?}"),
        }
        assert!(matches!(
            p.joints(&q0, &[0.0; 5]),
            Err(CoreError::InvalidArgument {
                field: "joints_rad",
                ..
            })
        ));
    }
}
