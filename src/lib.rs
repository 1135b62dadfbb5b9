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
#[cfg(test)]
mod layering;
pub mod pipeline;
pub mod plot;
pub mod process;
pub mod sampler;
pub mod sensor;
pub mod service;
pub mod study;
pub mod table;
pub mod units;

/// A path as an error shows it: whole up to 160 characters, else its last 64 (the
/// file's name) and its length — a path given on a command line or in the
/// configuration can be of any length (`das.replay`, `tls.cert` quoted it whole).
pub fn shown_path(path: &std::path::Path) -> String {
    const WHOLE_CHARS: usize = 160;
    const TAIL_CHARS: usize = 64;
    let s = path.display().to_string();
    let n = s.chars().count();
    if n <= WHOLE_CHARS {
        return s;
    }
    let tail: String = s.chars().skip(n - TAIL_CHARS).collect();
    format!("…{tail} ({} bytes)", s.len())
}
