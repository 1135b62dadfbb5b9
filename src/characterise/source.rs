//! Where the series comes from: a recording read through [`ReplayDas`] (the same
//! reader `iarctl replay` and `process` use), or the simulated lab's DAS with the
//! sensor at rest — [`crate::lab::simulated_das`], the virtual lab's own path (the
//! emulated AD1170 card behind its driver, or the modern profile), with no table
//! motion to step.

use crate::das::DasProfile;
use crate::das::replay::ReplayDas;
use crate::das::{Das, DasErrorKind};
use crate::sensor::Qa2000Params;
use crate::sensor::motion::Motion;
use std::path::Path;

/// A contiguous acceleration series and what produced it.
#[derive(Debug, Clone)]
pub struct Series {
    pub accel_g: Vec<f64>,
    pub rate_hz: f64,
    /// `ad1170`, `modern`, or what a recording's header says (`unknown` if nothing).
    pub das: String,
    pub volts_per_g: f64,
    /// For the files written: the recording's path or the simulation's set-up.
    pub source: String,
    /// Samples flagged saturated (a saturated series is no noise measurement).
    pub saturated: u64,
}

/// Every sample of a recording. A gap in the indices (samples lost while recording)
/// is refused: the Allan deviation needs an unbroken series.
pub fn recording(path: &Path, legacy_rate_hz: Option<f64>) -> Result<Series, String> {
    let mut das = ReplayDas::open(path, legacy_rate_hz, 5.0).map_err(|e| e.to_string())?;
    let info = das.info();
    let das_name = das
        .meta()
        .get("das")
        .cloned()
        .unwrap_or_else(|| "unknown".into());
    let mut y = Vec::new();
    let mut saturated = 0;
    let mut next = 0u64;
    loop {
        match das.read() {
            Ok(s) => {
                if s.index != next {
                    return Err(format!(
                        "{}: sample index {} follows {}: {} samples were lost while \
                         recording, and the Allan deviation needs an unbroken series",
                        path.display(),
                        s.index,
                        next.wrapping_sub(1),
                        s.index - next
                    ));
                }
                next += 1;
                saturated += s.saturated as u64;
                y.push(s.accel_g);
            }
            Err(e) if e.kind() == DasErrorKind::EndOfRecording => break,
            Err(e) => return Err(e.to_string()),
        }
    }
    Ok(Series {
        accel_g: y,
        rate_hz: info.rate_hz,
        das: das_name,
        volts_per_g: 5.0 / info.range_g,
        source: path.display().to_string(),
        saturated,
    })
}

/// What to simulate.
#[derive(Debug, Clone, PartialEq)]
pub struct AtRest {
    pub das: DasProfile,
    pub seed: u64,
    pub rate_hz: f64,
    pub duration_s: f64,
    pub filter_hz: f64,
    pub gain_v_per_a: f64,
    pub sensor: Qa2000Params,
}

impl Default for AtRest {
    fn default() -> Self {
        Self {
            das: DasProfile::Ad1170,
            seed: 1,
            rate_hz: 300.0,
            duration_s: 3600.0,
            filter_hz: 40.0,
            gain_v_per_a: 4000.0,
            sensor: Qa2000Params::default(),
        }
    }
}

/// The simulated sensor at rest for `duration_s`, through the simulated DAS.
pub fn at_rest(cfg: &AtRest) -> Result<Series, String> {
    if !(cfg.duration_s.is_finite() && cfg.duration_s > 0.0) {
        return Err(format!(
            "duration_s = {}: must be positive and finite",
            cfg.duration_s
        ));
    }
    let (mut das, analog) = crate::lab::simulated_das(
        cfg.das,
        cfg.seed,
        &cfg.sensor,
        cfg.filter_hz,
        cfg.gain_v_per_a,
        Box::new(Motion::Rest),
        None,
        0.0,
    )?;
    let rate = das.configure(cfg.rate_hz).map_err(|e| e.to_string())?;
    das.start().map_err(|e| e.to_string())?;
    let n = (cfg.duration_s * rate).round() as usize;
    let mut y = Vec::with_capacity(n);
    let mut saturated = 0;
    for _ in 0..n {
        let s = das.read().map_err(|e| e.to_string())?;
        saturated += s.saturated as u64;
        y.push(s.accel_g);
    }
    let das_name = match cfg.das {
        DasProfile::Ad1170 => "ad1170",
        DasProfile::Modern => "modern",
    };
    Ok(Series {
        accel_g: y,
        rate_hz: rate,
        das: das_name.into(),
        volts_per_g: analog.volts_per_g(),
        source: format!(
            "simulated at rest: {das_name} DAS at {rate:.3} Hz, {} s, seed {}, filter {} Hz",
            cfg.duration_s, cfg.seed, cfg.filter_hz
        ),
        saturated,
    })
}
