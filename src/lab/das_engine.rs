//! The one constructor of an engine configuration for the DAS it runs on: the
//! daemon (`daemon::engine_config`) and the virtual lab (`VirtualLab::new`) both
//! build their engine through it, so the filter knows the converter the same way in
//! both. It lives in `lab`, the lowest layer that both use and that sees the engine,
//! the DAS's floor (`das::floor`) and the moving bridge's bound (`estimate::bridge`)
//! (layers: `das` → `estimate` → `engine` → … → `lab` → … → `daemon`); it could move
//! into `engine` beside `EngineConfig`.

use crate::das::DasInfo;
use crate::das::floor::das_floor;
use crate::engine::EngineConfig;
use crate::estimate::bridge::{TABLE_ACCEL_STEP_IN_S2, curvature_bound_in_s4};

/// `base` on the DAS `info` describes (configured: `info` carries the actual rate),
/// whose converter sees `volts_per_g`:
/// - the rate is the DAS's;
/// - the filter is told the converter's noise floor (`das::floor::das_floor`: its
///   white noise, offset walk and self-calibration steps at that rate and gain),
///   computed here once; a DAS it does not know (a replay) leaves `base`'s filter;
/// - the moving bridge's curvature bound is the one behind this DAS's anti-alias
///   filter, unless `base` set one other than the default's.
pub fn engine_config_for_das(base: EngineConfig, info: &DasInfo, volts_per_g: f64) -> EngineConfig {
    let floor = das_floor(&info.profile, info.rate_hz, volts_per_g);
    let kalman = match &floor {
        Some(floor) => base.kalman.with_das(floor),
        None => base.kalman,
    };
    let bridge_curvature_in_s4 =
        if base.bridge_curvature_in_s4 == EngineConfig::default().bridge_curvature_in_s4 {
            curvature_bound_in_s4(info.filter_hz, TABLE_ACCEL_STEP_IN_S2)
        } else {
            base.bridge_curvature_in_s4
        };
    EngineConfig {
        rate_hz: info.rate_hz,
        kalman,
        bridge_curvature_in_s4,
        ..base
    }
}
