//! Where the daemon's samples come from, and the engine that reads them: `open`
//! picks and opens the DAS (the virtual lab, the real-time simulated lab, the AD1170
//! card, a recording in place of the simulated DAS) with the table's driver over its
//! line; `configure` sets its rate; `engine_config` is the daemon's engine for it.
//!
//! **Invariant:** the configuration alone decides the source (`[lab] clock`,
//! `[hardware]`, `das.replay`), and the daemon's engine is built only here, through
//! the one constructor for a DAS (`EngineConfig::for_das`).

use super::config::{Config, LabClock};
use super::lab_handle::LabHandle;
use crate::das::Das;
use crate::dsp::Method;
use crate::engine::{Compensation, EngineConfig};
use crate::lab::{self, LabConfig};
use crate::table::driver::{AsyncTable, DriverConfig, LinkStats, Table};
use crate::table::protocol::{AXIS_ADDRESS, Command};
use crate::table::transport::{SerialSettings, open_serial};
use std::sync::Arc;
use std::time::Duration;

/// The QA2000's nominal scale factor K1 = 1.25 mA/G (Table 1;
/// `sensor::Qa2000Params::scale_factor_ma_per_g`, and the analog chain's
/// `AnalogParams::nominal_ma_per_g` that sizes its jumper and DAC currents), in A/G:
/// the transimpedance preamp turns it into volts, so the converter sees
/// `gain_v_per_a × QA2000_A_PER_G` volts per G — 5 V/G at 4000 V/A (±1 G across
/// ±5 V, `das.range_g = 1`), 10 V/G at 8000 V/A (±½ G).
pub const QA2000_A_PER_G: f64 = 1.25e-3;

/// Volts per G at the converter for the configured preamp gain, nominally (the
/// sensor's own scale-factor error is what calibration finds).
pub fn nominal_volts_per_g(cfg: &Config) -> f64 {
    cfg.das.gain_v_per_a * QA2000_A_PER_G
}

/// An opened source: the DAS (not yet configured), the lab it lives in (none on
/// hardware), and the table's driver over its line.
pub struct Source {
    pub das: Box<dyn Das>,
    /// A recording's own rate, when the DAS is one (`das.replay`).
    pub replay_rate_hz: Option<f64>,
    pub lab: LabHandle,
    pub table: AsyncTable,
    pub link_stats: Arc<LinkStats>,
}

/// Picks and opens the DAS source `cfg` names, with the table's driver addressed.
pub fn open(cfg: &Config) -> anyhow::Result<Source> {
    let mut source = if cfg.lab.clock == LabClock::Virtual {
        open_virtual(cfg)?
    } else {
        open_real_time(cfg)?
    };
    // A recording instead of the simulated DAS: the same pipeline at its own rate.
    if let Some(path) = &cfg.das.replay {
        let r = crate::das::replay::ReplayDas::open(
            path,
            Some(cfg.das.rate_hz),
            nominal_volts_per_g(cfg),
        )
        .map_err(|e| anyhow::anyhow!("das.replay: {}", e.message))?;
        source.replay_rate_hz = Some(r.rate_hz());
        source.das = Box::new(r);
    }
    Ok(source)
}

/// The virtual lab: its DAS, and the table driver called in place over its line.
fn open_virtual(cfg: &Config) -> anyhow::Result<Source> {
    let parts = lab::virtual_lab::VirtualParts::new(
        cfg.das.profile,
        cfg.lab.seed,
        &cfg.lab.sensor,
        cfg.das.filter_hz,
        cfg.das.gain_v_per_a,
        crate::table::sim::SimConfig::default(),
    )
    .map_err(|e| anyhow::anyhow!("virtual lab: {e}"))?;
    // The virtual line answers within the write or never (a deselected
    // controller); the driver waits on the virtual clock, which never reads the
    // wall clock (1 ms and no backoff: what the driver reports).
    let mut driver = Table::with_clock(
        parts.line,
        DriverConfig {
            reply_timeout: Duration::from_millis(1),
            resync_backoff: Duration::ZERO,
            ..DriverConfig::default()
        },
        crate::table::clock::VirtualClock::default(),
    );
    let link_stats = driver.stats();
    driver.send(&[Command::Address(AXIS_ADDRESS)])?;
    Ok(Source {
        das: parts.das,
        replay_rate_hz: None,
        lab: LabHandle::new(None, Some(parts.world)),
        table: AsyncTable::inline(driver),
        link_stats,
    })
}

/// The real-time simulated lab, or the hardware (the AD1170 card at its base), with
/// the table's driver on its own thread over the serial line.
fn open_real_time(cfg: &Config) -> anyhow::Result<Source> {
    let (table_path, das, sim): (String, Box<dyn Das>, _) = match &cfg.hardware {
        None => {
            let mut l = lab::build(&LabConfig {
                das: cfg.das.profile,
                seed: cfg.lab.seed,
                char_timing: cfg.lab.char_timing,
                filter_hz: cfg.das.filter_hz,
                gain_v_per_a: cfg.das.gain_v_per_a,
                sensor: cfg.lab.sensor.clone(),
                das_clock_ppm: cfg.lab.das_clock_ppm,
                ..LabConfig::default()
            })
            .map_err(|e| anyhow::anyhow!("simulated lab: {e}"))?;
            let das = l.das.take().expect("the lab has its DAS");
            (l.table_path.clone(), das, Some(l))
        }
        Some(h) => {
            let port = crate::das::port::DevPort::open(h.card_base)?;
            let dcfg = crate::das::ad1170::driver::Ad1170Config {
                volts_per_g: nominal_volts_per_g(cfg),
                filter_hz: cfg.das.filter_hz,
                gain_v_per_a: cfg.das.gain_v_per_a,
                ..Default::default()
            };
            let das = crate::das::ad1170::driver::Ad1170Das::new(port, dcfg);
            (h.table_port.clone(), Box::new(das), None)
        }
    };
    let serial = open_serial(&table_path, &SerialSettings::default())
        .map_err(|e| anyhow::anyhow!("table: {e}"))?;
    let mut driver = Table::new(serial, DriverConfig::default());
    let link_stats = driver.stats();
    driver.send(&[Command::Address(AXIS_ADDRESS)])?;
    Ok(Source {
        das,
        replay_rate_hz: None,
        lab: LabHandle::new(sim, None),
        table: AsyncTable::spawn(driver),
        link_stats,
    })
}

/// The DAS at `rate_hz` (configure waits out the converters' own timing, on a
/// blocking thread; the virtual lab's takes no time): the DAS and its actual rate.
pub async fn configure(
    mut das: Box<dyn Das>,
    rate_hz: f64,
    virtual_clock: bool,
) -> anyhow::Result<(Box<dyn Das>, f64)> {
    let actual = if virtual_clock {
        das.configure(rate_hz)
    } else {
        let (d, r) = tokio::task::spawn_blocking(move || {
            let r = das.configure(rate_hz);
            (das, r)
        })
        .await?;
        das = d;
        r
    };
    let actual = actual.map_err(|e| anyhow::anyhow!("das.rate_hz: {}", e.message))?;
    Ok((das, actual))
}

/// The daemon's engine for a configuration and the DAS it runs on (configured: its
/// `info` carries the actual rate), starting from `compensation` with `method`: the
/// daemon's estimator and its zero-velocity fixes from `[engine]`, the DAS's part
/// from the one constructor for a DAS (`EngineConfig::for_das`: the rate, the converter's
/// floor at the nominal volts per G, the bridge's bound), and the rest detector's
/// margins behind the DAS's filter. A replay of the daemon's input through this
/// engine gives the daemon's estimates.
pub fn engine_config(
    cfg: &Config,
    info: &crate::das::DasInfo,
    method: Method,
    compensation: Compensation,
) -> EngineConfig {
    let base = EngineConfig {
        method,
        compensation,
        zupt_samples: cfg.engine.zupt_samples,
        estimator: cfg.engine.estimator,
        auto_zupt: cfg.engine.auto_zupt,
        zv_window_samples: cfg.engine.zv_window_samples,
        zv_alpha: cfg.engine.zv_alpha,
        ..EngineConfig::default()
    };
    base.for_das(info, nominal_volts_per_g(cfg))
        .with_rest_noise(crate::engine::reported_accel_noise_in_s2(info.filter_hz))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The constant is the sensor model's nominal scale factor, and at the board's
    /// two gains gives the converter's ±5 V across the configured range (1 and ½ G).
    #[test]
    fn the_nominal_scale_factor_is_the_sensors_and_fills_the_range() {
        let sf_a_per_g = crate::sensor::Qa2000Params::default().scale_factor_ma_per_g / 1e3;
        assert!((QA2000_A_PER_G - sf_a_per_g).abs() < 1e-18);
        let chain = crate::sensor::analog::AnalogParams::default().nominal_ma_per_g / 1e3;
        assert!((QA2000_A_PER_G - chain).abs() < 1e-18);
        for (gain_v_per_a, range_g) in [(4000.0, 1.0), (8000.0, 0.5)] {
            let volts_at_full_range = gain_v_per_a * QA2000_A_PER_G * range_g;
            assert!((volts_at_full_range - 5.0).abs() < 1e-12, "{gain_v_per_a}");
        }
    }
}
