//! Estimation beyond the report (issue 11): a causal Kalman filter over the 1-axis
//! acceleration ([`kalman`]) and an offline Rauch–Tung–Striebel smoother over its
//! stored forward pass ([`smoother`]).
//!
//! Architecture invariant: pure. No I/O, no clock, no logging; time enters as the
//! sample period. [`kalman::Kalman`]'s per-sample methods use nalgebra fixed-size
//! types only (no allocation), so the engine can run it on the sampling thread; the
//! smoother is offline and keeps its pass in a `Vec`.

pub mod kalman;
// pub mod smoother;
