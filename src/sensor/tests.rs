//! The sensor model against the report's Table 1 and §3.2 noise figures.

use super::analog::{AnalogChain, AnalogParams};
use super::*;

const STEP_S: f64 = 1e-4;

/// Noise only: bias terms, misalignment and SF errors off, the report's noise on.
fn noisy() -> Qa2000Params {
    Qa2000Params {
        noise: NoiseSpec::default(),
        ..Qa2000Params::ideal()
    }
}

fn rms_about_mean(x: &[f64]) -> f64 {
    let m = x.iter().sum::<f64>() / x.len() as f64;
    (x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / x.len() as f64).sqrt()
}

/// Output in G after the analog chain with a `filter_hz` filter, or straight from the
/// sensor when `None`.
fn record(filter_hz: Option<f64>, seconds: f64, seed: u64) -> Vec<f64> {
    let mut s = Qa2000::new(noisy(), STEP_S, seed).unwrap();
    let mut chain = filter_hz.map(|f| {
        let mut c = AnalogChain::new(
            AnalogParams {
                filter_hz: f,
                ..AnalogParams::default()
            },
            STEP_S,
        )
        .unwrap();
        c.settle(0.0);
        c
    });
    let n = (seconds / STEP_S) as usize;
    let skip = 2000; // filter start-up
    let mut out = Vec::with_capacity(n);
    for k in 0..n + skip {
        let i = s.step(0.0, k as f64 * STEP_S);
        let g = match chain.as_mut() {
            Some(c) => c.step(i).volts / 5.0,
            None => i / 1.25e-3,
        };
        if k >= skip {
            out.push(g);
        }
    }
    out
}

#[test]
fn filtered_noise_matches_the_reports_75_and_85_micro_g() {
    // §4.2: 75 µG rms after the 40 Hz 4-pole filter, 85 µG after the 80 Hz filter.
    for (fc, want_ug) in [(40.0, 75.0), (80.0, 85.0)] {
        let r = rms_about_mean(&record(Some(fc), 30.0, 7)) * 1e6;
        eprintln!("{fc} Hz filter: {r:.1} µG rms (report {want_ug})");
        assert!(
            (r - want_ug).abs() < 0.15 * want_ug,
            "{fc} Hz: {r:.1} µG rms, want {want_ug}"
        );
    }
}

#[test]
fn unfiltered_noise_is_about_1_2_milli_g() {
    // §3.2: ≈1.2 mG rms (peak-to-peak/6) with no filter.
    let r = rms_about_mean(&record(None, 10.0, 3)) * 1e6;
    assert!((r - 1200.0).abs() < 0.15 * 1200.0, "{r:.0} µG rms");
}

/// Amplitude of the component at `f_hz` (single-bin DFT, the record being an integer
/// number of its periods).
fn amplitude(x: &[f64], f_hz: f64) -> f64 {
    let (mut re, mut im) = (0.0, 0.0);
    for (k, v) in x.iter().enumerate() {
        let ph = 2.0 * PI * f_hz * k as f64 * STEP_S;
        re += v * ph.cos();
        im += v * ph.sin();
    }
    2.0 * (re * re + im * im).sqrt() / x.len() as f64
}

#[test]
fn spectral_lines_are_where_the_report_puts_them() {
    // 27 Hz at 98 µG peak and 120 Hz at 118 µG peak; 30 s holds whole periods of both.
    let x = record(None, 30.0, 11);
    let a27 = amplitude(&x, 27.0) * 1e6;
    let a120 = amplitude(&x, 120.0) * 1e6;
    assert!((a27 - 98.0).abs() < 10.0, "27 Hz: {a27:.1} µG");
    assert!((a120 - 118.0).abs() < 10.0, "120 Hz: {a120:.1} µG");
    for f in [20.0, 25.0, 30.0, 60.0, 110.0, 130.0] {
        let a = amplitude(&x, f) * 1e6;
        assert!(
            a < 15.0,
            "{f} Hz should hold only broadband noise: {a:.1} µG"
        );
    }
}

#[test]
fn bias_instability_is_gauss_markov_with_the_configured_sigma_and_tau() {
    let (sigma_ug, tau_s, step) = (100.0, 0.5, 1e-3);
    let p = Qa2000Params {
        bias_instability_ug: sigma_ug,
        bias_correlation_s: tau_s,
        bandwidth_hz: 100.0,
        ..Qa2000Params::ideal()
    };
    let mut s = Qa2000::new(p, step, 5).unwrap();
    let n = 2_000_000; // 2000 s = 4000 correlation times
    let mut b = Vec::with_capacity(n);
    for k in 0..n {
        s.step(0.0, k as f64 * step);
        b.push(s.instability_g());
    }
    let sd = rms_about_mean(&b) * 1e6;
    assert!((sd - sigma_ug).abs() < 0.1 * sigma_ug, "σ = {sd:.1} µG");
    // Autocorrelation at lag τ: e^{-1} for a first-order Gauss–Markov process.
    let lag = (tau_s / step) as usize;
    let m = b.iter().sum::<f64>() / n as f64;
    let var = b.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / n as f64;
    let cov = (0..n - lag)
        .map(|k| (b[k] - m) * (b[k + lag] - m))
        .sum::<f64>()
        / (n - lag) as f64;
    let rho = cov / var;
    assert!((rho - (-1.0f64).exp()).abs() < 0.06, "ρ(τ) = {rho:.3}");
}

/// The settled output in G of a sensor with `p` under a constant input `a_g`.
fn settled_g(p: Qa2000Params, a_g: f64) -> f64 {
    let mut s = Qa2000::new(p, STEP_S, 1).unwrap();
    let mut i = 0.0;
    for k in 0..2000 {
        i = s.step(a_g, k as f64 * STEP_S);
    }
    i / 1.25e-3
}

#[test]
fn scale_factor_temperature_and_nonlinearity() {
    // Each coefficient measured as a lab would, from its own signature, not from the
    // model's combined expression: the scale factor is the odd part's slope (the
    // response to ±0.5 G; K2·a² and the bias cancel in the difference), the
    // non-linearity the even part (the mean of ±0.5 G less the 0 G output: K2·0.25 G²
    // at the reference temperature), the bias tempco the 0 G output's change. Table 1
    // figures: 120 ppm/°C, 30 µG/°C, K2 = 15 µG/G²; 10 °C above the 25 °C reference.
    let at = |temp_c: f64| Qa2000Params {
        sf_tempco_ppm_per_c: 120.0,
        bias_tempco_ug_per_c: 30.0,
        nonlinearity_ug_per_g2: 15.0,
        temp_c,
        ..Qa2000Params::ideal()
    };
    let slope = |t: f64| settled_g(at(t), 0.5) - settled_g(at(t), -0.5);
    let even =
        |t: f64| (settled_g(at(t), 0.5) + settled_g(at(t), -0.5)) / 2.0 - settled_g(at(t), 0.0);
    assert!(
        (slope(25.0) - 1.0).abs() < 1e-12,
        "unit SF at the reference: {}",
        slope(25.0)
    );
    let sf_ppm = (slope(35.0) / slope(25.0) - 1.0) * 1e6;
    assert!(
        (sf_ppm - 1200.0).abs() < 1e-6,
        "SF change {sf_ppm} ppm, not 120 × 10"
    );
    let k2_ug = even(25.0) / 0.25 * 1e6;
    assert!((k2_ug - 15.0).abs() < 1e-6, "K2 {k2_ug} µG/G²");
    let bias_ug = (settled_g(at(35.0), 0.0) - settled_g(at(25.0), 0.0)) * 1e6;
    assert!(
        (bias_ug - 300.0).abs() < 1e-6,
        "bias change {bias_ug} µG, not 30 × 10"
    );
}

#[test]
fn misalignment_and_tilt_leak_gravity() {
    // Geometry, not the model's expansion: a sensitive axis tilted θ from the
    // horizontal sees g·sin θ; the case misalignment δ tilts it further, so the two
    // together leak g·sin(θ + δ) — first order in δ, so the model may differ by at
    // most δ²/2·sin θ + δ³/6 (2e-8 G here). At rest the leak is the whole output.
    let (tilt, mis) = (0.01f64, 2e-3f64);
    let with = |tilt_rad, misalignment_rad| Qa2000Params {
        misalignment_rad,
        tilt_rad,
        ..Qa2000Params::ideal()
    };
    assert!((settled_g(with(tilt, 0.0), 0.0) - tilt.sin()).abs() < 1e-12);
    assert!((settled_g(with(0.0, mis), 0.0) - mis.sin()).abs() < mis.powi(3) / 6.0 + 1e-12);
    let both = settled_g(with(tilt, mis), 0.0);
    let bound = mis * mis / 2.0 * tilt.sin() + mis.powi(3) / 6.0 + 1e-12;
    assert!(
        (both - (tilt + mis).sin()).abs() < bound,
        "{both} vs sin(θ + δ)"
    );
    // The leak adds to the table's acceleration, which it does not scale.
    let moved = settled_g(with(tilt, mis), 0.3) - both;
    assert!((moved - 0.3).abs() < 1e-12, "{moved}");
}

#[test]
fn turn_on_draws_are_seeded_and_sized_by_table_1() {
    let draw = |seed| {
        let s = Qa2000::new(Qa2000Params::default(), STEP_S, seed).unwrap();
        (s.sf_error(), s.bias_g(0.0))
    };
    assert_eq!(draw(42), draw(42));
    assert_ne!(draw(42), draw(43));
    // Over many power-ups: σ(SF error) ≈ 500 ppm, σ(bias) ≈ √(500² + 20²) µG.
    let draws: Vec<(f64, f64)> = (0..4000).map(draw).collect();
    let sf: Vec<f64> = draws.iter().map(|d| d.0).collect();
    let b: Vec<f64> = draws.iter().map(|d| d.1).collect();
    assert!((rms_about_mean(&sf) * 1e6 - 500.0).abs() < 30.0);
    assert!((rms_about_mean(&b) * 1e6 - (500f64.powi(2) + 20f64.powi(2)).sqrt()).abs() < 30.0);
}

#[test]
fn bad_parameters_are_named() {
    let e = Qa2000::new(
        Qa2000Params {
            bandwidth_hz: 6000.0,
            ..Qa2000Params::default()
        },
        STEP_S,
        1,
    )
    .unwrap_err();
    assert_eq!(e.name, "bandwidth_hz");
    let e = Qa2000::new(
        Qa2000Params {
            bias_correlation_s: 0.0,
            ..Qa2000Params::default()
        },
        STEP_S,
        1,
    )
    .unwrap_err();
    assert_eq!(e.name, "bias_correlation_s");
    let e = Qa2000::new(
        Qa2000Params {
            temp_c: f64::NAN,
            ..Qa2000Params::default()
        },
        STEP_S,
        1,
    )
    .unwrap_err();
    assert_eq!(e.name, "temp_c");
}

#[test]
fn a_front_end_starts_settled_on_a_constant_acceleration() {
    // An ideal sensor (1.25 mA/G) into the AD1170 board's chain (4000 V/A): 0.2 G
    // reads 0.2 · 1.25e-3 · 4000 = 1.0 V from the first output on. Before the
    // sensor's own 1 kHz bandwidth was settled too, the first output was ≈0 and
    // the reading rose over ≈1 ms.
    use super::frontend::FrontEnd;
    use super::motion::Motion;
    let mut fe = FrontEnd::new(
        Box::new(Motion::Constant { accel_g: 0.2 }),
        Qa2000Params::ideal(),
        AnalogParams::default(),
        STEP_S,
        1,
    )
    .unwrap();
    assert!(
        (fe.output().volts - 1.0).abs() < 1e-12,
        "{}",
        fe.output().volts
    );
    for _ in 0..50 {
        let v = fe.step().volts;
        assert!((v - 1.0).abs() < 1e-12, "{v}");
    }
}
