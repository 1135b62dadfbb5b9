//! Estimation beyond the report (issue 11): a causal Kalman filter over the 1-axis
//! acceleration ([`kalman`]), its steps as values ([`log`]), and the offline
//! Rauch–Tung–Striebel smoother over a stored forward pass of it ([`smoother`]).
//!
//! Architecture invariant: pure. No I/O, no clock, no logging; time enters as the
//! sample period. [`kalman::Kalman`]'s per-sample methods use nalgebra fixed-size
//! types only (no allocation), so the engine can run it on the sampling thread;
//! [`log::LoggedKalman`] allocates only when its log is on (offline), and the
//! smoother is offline. [`zv`]: the windowed zero-velocity test (χ² threshold).

pub mod bridge;
pub mod kalman;
pub mod log;
pub mod smoother;
pub mod zv;
