//! Estimation beyond the report (issue 11): a causal Kalman filter over the 1-axis
//! acceleration ([`kalman`]). (The offline Rauch–Tung–Striebel smoother over its
//! stored forward pass is not built yet; [`kalman::Kalman::last_transition`] and
//! [`kalman::Kalman::process_noise`] are what it will need.)
//!
//! Architecture invariant: pure. No I/O, no clock, no logging; time enters as the
//! sample period. [`kalman::Kalman`]'s per-sample methods use nalgebra fixed-size
//! types only (no allocation), so the engine can run it on the sampling thread.

pub mod kalman;
