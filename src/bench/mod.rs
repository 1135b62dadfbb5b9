//! Throughput figures for the signal core, printed by `iarctl bench dsp`, with an
//! optional baseline (scipy's `sosfilt`, numpy double integration) measured in the
//! same run when a Python with numpy and scipy is on the PATH.
//!
//! This module reads the clock on purpose: it is the measuring instrument, not part
//! of the signal path. [`stream`] holds `iarctl bench stream`'s baseline servers and
//! the subscribers that measure them and the daemon; [`virtual_lab`] times the
//! virtual lab.

use crate::dsp::{
    AveragingDecimator, DigitalButterworth4, DoubleIntegrator, Method, Quantiser, Rounding,
};
use crate::study::das::{self, DasPoint, Sweep};
use std::hint::black_box;
use std::time::Instant;

pub mod stream;
pub mod zenoh;

/// One measured kernel.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Figure {
    pub kernel: String,
    /// Samples processed per repetition (0 for whole-study timings).
    pub samples: u64,
    /// Best of the repetitions, in seconds.
    pub seconds: f64,
    pub samples_per_s: Option<f64>,
    /// Where the figure comes from: `iar` or `baseline:<library>`.
    pub source: String,
}

const REPETITIONS: usize = 5;

fn best_of<F: FnMut()>(mut f: F) -> f64 {
    (0..REPETITIONS)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

fn figure(kernel: impl Into<String>, samples: usize, seconds: f64, source: &str) -> Figure {
    Figure {
        kernel: kernel.into(),
        samples: samples as u64,
        seconds,
        samples_per_s: (samples > 0).then(|| samples as f64 / seconds),
        source: source.into(),
    }
}

/// A deterministic test signal: a 12 Hz sinusoid at 1 kHz plus an LCG's noise.
pub fn test_signal(samples: usize) -> Vec<f64> {
    let mut state: u64 = 0x2545_f491_4f6c_dd1d;
    (0..samples)
        .map(|k| {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1_442_695_040_888_963_407);
            let noise = (state >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
            (2.0 * std::f64::consts::PI * 12.0 * k as f64 / 1000.0).sin() + 0.01 * noise
        })
        .collect()
}

/// Measures every kernel over `samples` samples.
pub fn dsp(samples: usize) -> Vec<Figure> {
    let x = test_signal(samples);
    let mut y = vec![0.0; samples];
    let mut out = Vec::new();

    let mut f = DigitalButterworth4::new(40.0, 1000.0).expect("fixed, valid parameters");
    let s = best_of(|| {
        f.reset();
        f.process(black_box(&x), &mut y);
        black_box(&y);
    });
    out.push(figure("butterworth4-biquad", samples, s, "iar"));

    for m in Method::ALL {
        let mut d = DoubleIntegrator::new(m, 1e-3);
        let s = best_of(|| {
            d.reset();
            for (xi, yi) in x.iter().zip(y.iter_mut()) {
                *yi = d.step(*xi).position;
            }
            black_box(&y);
        });
        out.push(figure(
            format!("double-integration/{}", m.name()),
            samples,
            s,
            "iar",
        ));
    }

    let q = Quantiser::new(16, 4.0, Rounding::TowardZero).expect("fixed, valid parameters");
    let s = best_of(|| {
        for (xi, yi) in x.iter().zip(y.iter_mut()) {
            *yi = q.step(*xi).value;
        }
        black_box(&y);
    });
    out.push(figure("quantiser-16bit", samples, s, "iar"));

    let mut dec = AveragingDecimator::new(4).expect("fixed, valid parameters");
    let s = best_of(|| {
        dec.reset();
        black_box(dec.process(black_box(&x), &mut y));
    });
    out.push(figure("decimator-4to1", samples, s, "iar"));

    let base = DasPoint::default();
    let t = Instant::now();
    for kind in [Sweep::Bandwidth, Sweep::Rate, Sweep::Bits] {
        black_box(das::sweep(kind, &base).expect("default sweeps are valid"));
    }
    out.push(figure(
        "das-sweeps/all-three",
        0,
        t.elapsed().as_secs_f64(),
        "iar",
    ));
    out
}

/// The Python baseline script: prints one JSON object of best-of-5 seconds.
const BASELINE_PY: &str = r#"
import json, sys, time
import numpy as np
from scipy import signal
n = int(sys.argv[1])
k = np.arange(n)
x = np.sin(2*np.pi*12*k/1000) + 0.01*(np.random.default_rng(1).random(n) - 0.5)
sos = signal.butter(4, 40, fs=1000, output='sos')
def best(f):
    b = float('inf')
    for _ in range(5):
        t = time.perf_counter(); f(); b = min(b, time.perf_counter() - t)
    return b
dt = 1e-3
def dint():
    v = np.concatenate(([0.0], np.cumsum((x[1:] + x[:-1]) * (dt/2))))
    return np.concatenate(([0.0], np.cumsum((v[1:] + v[:-1]) * (dt/2))))
print(json.dumps({"sosfilt": best(lambda: signal.sosfilt(sos, x)), "double_trapezoid": best(dint)}))
"#;

/// Runs the scipy/numpy baseline with `python`; `Err` says why it is unavailable.
pub fn python_baseline(python: &str, samples: usize) -> Result<Vec<Figure>, String> {
    let out = std::process::Command::new(python)
        .arg("-c")
        .arg(BASELINE_PY)
        .arg(samples.to_string())
        .output()
        .map_err(|e| format!("{python}: {e}"))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        let last = err.lines().last().unwrap_or("no output");
        return Err(format!("{python} (needs numpy and scipy): {last}"));
    }
    let v: serde_json::Value =
        serde_json::from_slice(&out.stdout).map_err(|e| format!("baseline output: {e}"))?;
    let get = |k: &str| {
        v.get(k)
            .and_then(|x| x.as_f64())
            .ok_or_else(|| format!("baseline output lacks {k}"))
    };
    Ok(vec![
        figure(
            "butterworth4-biquad",
            samples,
            get("sosfilt")?,
            "baseline:scipy.signal.sosfilt",
        ),
        figure(
            "double-integration/trapezoidal",
            samples,
            get("double_trapezoid")?,
            "baseline:numpy.cumsum",
        ),
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_kernel_reports_a_figure() {
        let figs = dsp(10_000);
        assert_eq!(figs.len(), 8);
        assert!(
            figs.iter()
                .all(|f| f.seconds > 0.0 && f.seconds.is_finite())
        );
    }
}

/// The virtual-time lab's speed: `virtual_s` seconds of the whole simulated lab
/// (table controller, DAS, sensor, engine, serial driver) with a standard move every
/// 5 s, on one thread, against the wall clock of this run.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LabSpeed {
    pub das: &'static str,
    pub rate_hz: f64,
    pub virtual_s: f64,
    pub wall_s: f64,
    pub times_real_time: f64,
    pub samples_per_s: f64,
}

pub fn virtual_lab(
    profile: crate::das::DasProfile,
    rate_hz: f64,
    virtual_s: f64,
) -> Result<LabSpeed, String> {
    use crate::lab::virtual_lab::{VirtualLab, VirtualLabConfig};
    use crate::table::driver::{STANDARD_MOVE, parse_contour};
    let mut lab = VirtualLab::new(&VirtualLabConfig {
        das: profile,
        rate_hz,
        ..VirtualLabConfig::default()
    })
    .map_err(|e| e.to_string())?;
    let rate = lab.das_info().rate_hz;
    let frames = parse_contour(STANDARD_MOVE).map_err(|e| e.to_string())?;
    let back = crate::table::protocol::parse_commands("A5.").map_err(|e| e.to_string())?;
    let per_leg = (5.0 * rate) as u64;
    let legs = ((virtual_s * rate) as u64 / per_leg).max(1);
    let t0 = Instant::now();
    let v0 = lab.time_total_s();
    let s0 = lab.samples();
    for k in 0..legs {
        if k % 2 == 0 {
            lab.table()
                .contour(frames.clone())
                .map_err(|e| e.to_string())?;
        } else {
            lab.table().send(&back).map_err(|e| e.to_string())?;
        }
        lab.run(per_leg, |_| {}).map_err(|e| e.to_string())?;
    }
    let wall = t0.elapsed().as_secs_f64();
    let virt = lab.time_total_s() - v0;
    Ok(LabSpeed {
        das: match profile {
            crate::das::DasProfile::Ad1170 => "ad1170",
            crate::das::DasProfile::Modern => "modern",
        },
        rate_hz: rate,
        virtual_s: virt,
        wall_s: wall,
        times_real_time: virt / wall.max(1e-9),
        samples_per_s: (lab.samples() - s0) as f64 / wall.max(1e-9),
    })
}
