//! The six-joint manipulator (issue 23): kinematics from published Denavit–Hartenberg
//! parameters, joint servos with their lag, trajectories between poses, and compliance
//! (the end-effector's true pose departs from the joint sensors' forward kinematics
//! under payload and acceleration). Pure and deterministic: time is an argument.
//! SI units (m, rad, kg, N·m) named in fields.
//!
//! - [`dh`]: standard DH links, forward kinematics of every frame, the geometric
//!   Jacobian, damped-least-squares IK.
//! - [`models`]: the UR5e (default) and the PUMA 560, with their published tables.
//! - [`compliance`]: Spong's flexible joint — encoders on the motor side, the link
//!   behind a spring; gravity torques of the links' and payload's point masses.
//! - [`servo`]: the second-order position loop with velocity feed-forward.
//! - [`trajectory`]: quintic joint moves, joint-rate ramps, straight Cartesian lines.
//! - [`sim`]: [`sim::ArmSim`], the 24-state RK4 simulation giving the true pose, the
//!   joint sensors' pose and the IMU case's [`crate::sensor::imu::BodyMotion`].
//! - [`workspace`]: the workspace box (soft limits).

pub mod compliance;
pub mod dh;
pub mod models;
pub mod servo;
pub mod sim;
pub mod trajectory;
pub mod workspace;

pub use dh::{ArmModel, DhLink, IkError, IkOptions, Joints};
pub use sim::{ArmSim, ArmSimParams, ArmState, ThermalGrowth};
pub use trajectory::{
    CartesianLimits, CartesianLine, JointLimits, JointMove, JointRamp, Trajectory,
};
pub use workspace::{Workspace, WorkspaceViolation};
