//! iar — inertially aided robotics: an accelerometer on a robot's end-effector,
//! filtered, digitised and integrated twice in real time to measure its position.
//!
//! Modules:
//! - [`dsp`]: the pure signal core (integrators, filters, quantiser, decimator,
//!   counter/timer quantisation).
//! - [`das`]: data acquisition: the AD1170 pair (real and emulated), the modern
//!   profile, replay and recording.
//! - [`sensor`]: the QA2000 accelerometer and the DAS analog chain, simulated.
//! - [`study`]: the report's numerical studies (Table 9, Fig. 40, §5.1 sweeps).
//! - [`characterise`]: the sensor from its own data: Allan deviation, noise fits,
//!   the sensor-model file and Kalibr's YAML (IEEE Std 1293).
//! - [`table`]: the Anorad table: protocol, simulated controller, serial driver.
//! - [`compensation`]: the compensation mathematics of §6 (ZUPT models, round trip,
//!   two known bases) as pure functions with their derivations.
//! - [`process`]: any DAS (a replayed recording, a simulated lab) through the
//!   position engine: the one DAS → engine step.
//! - [`estimate`]: the Kalman filter and the RTS smoother (issue 11).
//! - [`bench`]: throughput figures for the signal core, printed by `iarctl bench`.

pub mod bench;
pub mod characterise;
pub mod compensation;
pub mod daemon;
pub mod das;
pub mod dsp;
pub mod engine;
pub mod estimate;
pub mod experiment;
pub mod grpc;
pub mod lab;
pub mod pipeline;
pub mod process;
pub mod sampler;
pub mod sensor;
pub mod service;
pub mod study;
pub mod table;
