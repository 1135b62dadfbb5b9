//! End to end through `iarctl study` and `iarctl bench dsp`: the report's numbers,
//! its §5.1 findings, output formats and bad input.

mod common;

use common::iarctl;

use serde_json::Value;

fn json(args: &[&str]) -> Vec<Value> {
    let mut a = args.to_vec();
    a.extend(["--format", "json"]);
    let out = iarctl(&a);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice::<Vec<Value>>(&out.stdout).expect("a JSON array")
}

fn f(v: &Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or_else(|| panic!("{key} in {v}"))
}

/// Table 9's trapezoidal column, from the report.
const TABLE_9_TRAPEZOIDAL: [(f64, f64); 10] = [
    (5.0, 0.00321),
    (10.0, 0.00646),
    (15.0, 0.00976),
    (20.0, 0.01318),
    (25.0, 0.01673),
    (30.0, 0.02048),
    (35.0, 0.02449),
    (40.0, 0.02883),
    (45.0, 0.03362),
    (50.0, 0.04502),
];

#[test]
fn integrators_reproduce_table_9_trapezoidal_column() {
    let rows = json(&["study", "integrators"]);
    assert_eq!(rows.len(), 40);
    for (freq, want) in TABLE_9_TRAPEZOIDAL {
        let r = rows
            .iter()
            .find(|r| f(r, "freq_hz") == freq && r["method"] == "trapezoidal")
            .expect("a trapezoidal row");
        assert!((f(r, "rss_error") - want).abs() <= 0.5e-5, "{freq} Hz: {r}");
        assert_eq!(f(r, "report_rss_error"), want);
    }
}

#[test]
fn integrators_csv_has_header_and_rows() {
    let out = iarctl(&["study", "integrators", "--fs", "200", "--format", "csv"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("freq_hz,method,rss_error,report_rss_error")
    );
    // fs = 200 Hz: 5..=100 Hz in 5 Hz steps, four methods, no report column.
    assert_eq!(lines.clone().count(), 20 * 4);
    assert!(lines.all(|l| l.ends_with(',')));
}

#[test]
fn response_matches_fig_40_claims() {
    let rows = json(&["study", "response", "--fs", "100", "--points", "10"]);
    let at = |freq: f64, m: &str| {
        rows.iter()
            .find(|r| f(r, "freq_hz") == freq && r["method"] == m)
            .unwrap()
            .clone()
    };
    // Simpson's rule: infinite gain at the folding frequency (JSON null); trapezoid: zero.
    assert!(at(50.0, "simpson-1-3")["magnitude"].is_null());
    assert!(f(&at(50.0, "trapezoidal"), "magnitude") < 1e-15);
    // Ideal integrator: 1/ω, −90°.
    let ideal = at(5.0, "ideal");
    assert!((f(&ideal, "magnitude") - 1.0 / (2.0 * std::f64::consts::PI * 5.0)).abs() < 1e-15);
    assert_eq!(f(&ideal, "phase_deg"), -90.0);
}

/// Peak speed of the 5-inch jerk-limited move, derived by hand: T1 = A/S, T2 solves
/// ¾T2² + 7½T1·T2 + 24T1² = D/A, and the speed at the end of the positive
/// acceleration is 2A·T1 (ramp to 2A) + A·T2 (2A held T2/2) + 2A·T1 (ramp 2A → 0).
fn peak_speed_in_s(distance_in: f64) -> f64 {
    let (a, s) = (30.0, 1600.0);
    let t1 = a / s;
    let (qa, qb, qc) = (0.75, 7.5 * t1, 24.0 * t1 * t1 - distance_in / a);
    let t2 = (-qb + (qb * qb - 4.0 * qa * qc).sqrt()) / (2.0 * qa);
    4.0 * a * t1 + a * t2
}

#[test]
fn bandwidth_sweep_final_error_negligible_and_max_error_is_filter_delay() {
    let rows = json(&["study", "das", "--sweep", "bandwidth"]);
    assert!(rows.len() >= 10);
    let v = peak_speed_in_s(5.0);
    for r in &rows {
        // §5.1: bandwidth has a negligible effect on the final error.
        assert!(f(r, "final_error_in").abs() < 1e-6, "{r}");
        // The maximum error is the filter's DC group delay (2.6131/ωc) times the peak
        // speed; sampling and the trapezoid add little at 32 bits and 4 kHz.
        let tau = 2.6131 / (2.0 * std::f64::consts::PI * f(r, "fc_hz"));
        let want = tau * v;
        assert!(
            (f(r, "max_error_in") - want).abs() < 0.05 * want,
            "{r} vs {want}"
        );
    }
}

#[test]
fn rate_sweep_findings() {
    let rows = json(&["study", "das", "--sweep", "rate"]);
    // The conditional checks below must each have rows to check.
    assert!(rows.len() >= 8, "{} rows", rows.len());
    assert!(
        rows.iter().any(|r| f(r, "fs_hz") >= 3000.0),
        "no row at ≥ 3 kHz"
    );
    assert!(
        rows.iter().any(|r| f(r, "fs_hz") <= 1000.0),
        "no row at ≤ 1 kHz"
    );
    for r in &rows {
        assert_eq!(f(r, "fc_hz"), f(r, "fs_hz") / 4.0);
        // Negligible effect of the rate on the final error.
        assert!(f(r, "final_error_in").abs() < 1e-3, "{r}");
        // §5.1: 0.010 in of maximum error needs fs ≳ 2 kHz (here, with fc = fs/4).
        let fs = f(r, "fs_hz");
        if fs >= 3000.0 {
            assert!(f(r, "max_error_in") < 0.010, "{r}");
        }
        if fs <= 1000.0 {
            assert!(f(r, "max_error_in") > 0.010, "{r}");
        }
    }
}

#[test]
fn bits_sweep_findings() {
    let rows = json(&["study", "das", "--sweep", "bits"]);
    assert!(
        rows.iter().any(|r| f(r, "bits") > 14.0),
        "no row above 14 bits"
    );
    assert!(rows.iter().any(|r| f(r, "bits") == 12.0), "no 12-bit row");
    for r in &rows {
        let bits = f(r, "bits");
        // §5.1: more than 14 bits → final error below a thousandth of an inch.
        if bits > 14.0 {
            assert!(f(r, "final_error_in").abs() < 0.001, "{r}");
        }
        // §5.1: at least 12 bits keeps the maximum error near 0.010 in.
        if bits >= 12.0 {
            assert!(f(r, "max_error_in") <= 0.010, "{r}");
        }
    }
    let coarse = rows.iter().find(|r| f(r, "bits") == 8.0).unwrap();
    assert!(f(coarse, "final_error_in").abs() > 0.001);
}

#[test]
fn single_point_flags() {
    let rows = json(&[
        "study",
        "das",
        "--fs",
        "1000",
        "--fc",
        "100",
        "--bits",
        "16",
        "--distance-in",
        "3",
    ]);
    assert_eq!(rows.len(), 1);
    let r = &rows[0];
    assert_eq!(
        (
            f(r, "fs_hz"),
            f(r, "fc_hz"),
            f(r, "bits"),
            f(r, "distance_in")
        ),
        (1000.0, 100.0, 16.0, 3.0)
    );
    assert_eq!(r["sweep"], "point");
    // And the flags took effect: the maximum error is the 100 Hz filter's DC group
    // delay (2.6131/ωc = 4.16 ms) times the 3 in move's peak speed, which a 4 kHz,
    // 1 kHz, 5 in default run would not give (0.0056 in there).
    let want = 2.6131 / (2.0 * std::f64::consts::PI * 100.0) * peak_speed_in_s(3.0);
    assert!(
        (f(r, "max_error_in") - want).abs() < 0.1 * want,
        "{r} vs {want}"
    );
}

/// The SVG polylines with exactly `n` points (a series over `n` rows; the legend's
/// samples and the mesh have 2).
fn polylines_of(svg: &str, n: usize) -> usize {
    svg.split("<polyline")
        .skip(1)
        .filter(|el| {
            let points = el
                .split("points=\"")
                .nth(1)
                .and_then(|r| r.split('"').next());
            points.is_some_and(|p| p.split_whitespace().count() == n)
        })
        .count()
}

#[test]
fn plots_are_written() {
    let dir = std::env::temp_dir().join(format!("iar-plots-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    for (args, file) in [
        (vec!["study", "integrators"], "t9.svg"),
        (vec!["study", "response"], "f40.png"),
        (vec!["study", "das", "--sweep", "rate"], "f38.svg"),
        (vec!["study", "das", "--sweep", "bits"], "f39.png"),
    ] {
        let p = dir.join(file);
        let mut a = args.clone();
        let ps = p.to_str().unwrap().to_string();
        a.extend(["--plot", &ps]);
        let out = iarctl(&a);
        assert!(
            out.status.success(),
            "{a:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let bytes = std::fs::read(&p).unwrap();
        match file {
            // Table 9 at 100 Hz: one line per integrator over 5, 10, … 50 Hz (the
            // folding frequency in 5 Hz steps: 10 points), each named in the legend.
            "t9.svg" => {
                let svg = String::from_utf8(bytes).unwrap();
                assert!(svg.starts_with("<svg") || svg.contains("<svg"));
                assert!(svg.contains("Table 9: RSS error"), "the caption");
                for label in ["frequency (Hz)", "RSS error"] {
                    assert!(svg.contains(label), "axis {label}");
                }
                for m in iar::dsp::Method::ALL {
                    // plotters writes a text element's content on a line of its own.
                    assert!(
                        svg.contains(&format!("\n{}\n", m.name())),
                        "legend {}",
                        m.name()
                    );
                }
                assert_eq!(polylines_of(&svg, 10), 4, "four series of 10 points");
            }
            // Figs. 34–39's rate sweep: both panels (maximum and final error) over the
            // 13 rates of the sweep, a line and a marker at each.
            "f38.svg" => {
                let svg = String::from_utf8(bytes).unwrap();
                assert_eq!(polylines_of(&svg, 13), 2, "two panels of 13 rates");
                assert_eq!(svg.matches("<circle").count(), 2 * 13, "a marker per point");
            }
            // Fig. 40 (900×720) and the bits sweep (900×800), decoded: the size the
            // plot asks for, and drawn on — Fig. 40 in the colour of each of the four
            // integrators and 1/(jω) (black, red, blue, green, magenta).
            _ => {
                let img = image::load_from_memory(&bytes).unwrap().to_rgb8();
                let want = if file == "f40.png" {
                    (900, 720)
                } else {
                    (900, 800)
                };
                assert_eq!(img.dimensions(), want, "{file}");
                let inked = img.pixels().filter(|p| p.0 != [255, 255, 255]).count();
                let share = inked as f64 / (want.0 * want.1) as f64;
                assert!(
                    share > 0.01 && share < 0.5,
                    "{file}: {share} of pixels drawn"
                );
                if file == "f40.png" {
                    for c in [
                        [0, 0, 0],
                        [255, 0, 0],
                        [0, 0, 255],
                        [0, 255, 0],
                        [255, 0, 255],
                    ] {
                        assert!(img.pixels().any(|p| p.0 == c), "{file}: no {c:?} series");
                    }
                }
            }
        }
    }
    let out = iarctl(&[
        "study",
        "integrators",
        "--plot",
        dir.join("x.gif").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("x.gif"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_input_is_one_line_naming_flag_and_value_exit_2() {
    let cases: &[(&[&str], &str, &str)] = &[
        (&["study", "das", "--fs", "0"], "--fs", "'0'"),
        (&["study", "das", "--fs", "-5"], "--fs", "'-5'"),
        (&["study", "integrators", "--fs", "NaN"], "--fs", "'NaN'"),
        (&["study", "integrators", "--fs", ""], "--fs", "''"),
        (&["study", "das", "--bits", "0"], "--bits", "'0'"),
        (&["study", "das", "--bits", "65"], "--bits", "'65'"),
        (&["study", "das", "--fc", "2000"], "--fc", "'2000'"),
        (
            &["study", "das", "--fs", "1000", "--fc", "600"],
            "--fc",
            "'600'",
        ),
        (
            &["study", "das", "--sweep", "colour"],
            "--sweep",
            "'colour'",
        ),
        (
            &["study", "das", "--distance-in", "0.1"],
            "--distance-in",
            "'0.1'",
        ),
        (&["study", "response", "--fs", "inf"], "--fs", "'inf'"),
        (
            &["study", "das", "--sweep", "rate", "--fs", "100"],
            "--fs",
            "rate",
        ),
        (
            &["study", "integrators", "--duration", "0"],
            "--duration",
            "'0'",
        ),
        (&["study", "integrators", "--fs", "8"], "--fs", "'8'"),
        // No machine here has 1024 CPUs; 4096 is past the kernel's CPU set.
        (&["bench", "stream", "--cpu", "1023"], "--cpu", "'1023'"),
        (&["bench", "stream", "--cpu", "4096"], "--cpu", "'4096'"),
        (&["bench", "stream", "--cpu", "one"], "--cpu", "'one'"),
    ];
    for (args, flag, value) in cases {
        let out = iarctl(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
        assert!(err.contains(flag) && err.contains(value), "{args:?}: {err}");
        assert!(!err.contains("panicked"));
    }
}

#[test]
fn bench_dsp_prints_every_kernel() {
    let out = iarctl(&[
        "bench",
        "dsp",
        "--samples",
        "20000",
        "--no-baseline",
        "--format",
        "json",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let figs: Vec<Value> = serde_json::from_slice(&out.stdout).unwrap();
    let kernels: Vec<&str> = figs.iter().map(|v| v["kernel"].as_str().unwrap()).collect();
    for k in [
        "butterworth4-biquad",
        "double-integration/trapezoidal",
        "double-integration/adams-moulton-3",
        "double-integration/simpson-1-3",
        "double-integration/adams-bashforth-listing",
        "quantiser-16bit",
        "decimator-4to1",
        "das-sweeps/all-three",
    ] {
        assert!(kernels.contains(&k), "{k} missing from {kernels:?}");
    }
}

#[test]
fn table10_prints_every_report_row_in_both_modes_beside_the_reports_figures() {
    let rows = json(&["study", "table10", "--runs", "2"]);
    // Six report rows × two modes, then all six schemes at 300 Hz.
    assert_eq!(rows.len(), 18);
    // Table 10 as printed (SPEC §8): scheme, rate, max, mean, std.
    let report: [(u64, f64, f64, f64, f64); 6] = [
        (1, 200.0, 0.268, 0.150, 0.055),
        (2, 200.0, -0.412, -0.281, 0.049),
        (6, 200.0, -9.255, -0.383, 1.617),
        (6, 200.0, 1.328, 0.008, 0.219),
        (1, 300.0, 0.187, 0.061, 0.054),
        (6, 300.0, -0.583, -0.012, 0.092),
    ];
    for (i, r) in report.iter().enumerate() {
        for (k, mode) in ["correct", "compat-1989"].iter().enumerate() {
            let row = &rows[2 * i + k];
            assert_eq!(row["scheme"], r.0);
            assert_eq!(row["mode"], *mode);
            // The counter quantises the rate (SPEC §3: 2 MHz over a whole load): by
            // hand, 2e6/10000 = 200 Hz exactly, 2e6/6666 = 300.030003 Hz.
            let actual_hz = if r.1 == 200.0 { 200.0 } else { 300.030_003 };
            assert!((row["rate_hz"].as_f64().unwrap() - actual_hz).abs() < 1e-6);
            assert_eq!(row["report_max_err_in"].as_f64().unwrap(), r.2);
            assert_eq!(row["report_mean_in"].as_f64().unwrap(), r.3);
            assert_eq!(row["report_std_in"].as_f64().unwrap(), r.4);
            assert_eq!(row["runs"], 2);
            // Two runs e₁, e₂ fix all three statistics: the mean (e₁ + e₂)/2, the
            // signed largest (say e₁) and the population σ |e₁ − e₂|/2. So the other
            // run is e₂ = 2·mean − max, no larger in magnitude than max, and σ must
            // be |max − mean| (a sample σ would be √2 times that).
            let (mean, max, std) = (
                row["mean_in"].as_f64().unwrap(),
                row["max_err_in"].as_f64().unwrap(),
                row["std_in"].as_f64().unwrap(),
            );
            let other = 2.0 * mean - max;
            assert!(other.abs() <= max.abs() + 1e-12, "{row}");
            assert!((std - (max - other).abs() / 2.0).abs() < 1e-12, "{row}");
            // Each run is one standard move's error: far below the move (3.58 in).
            assert!(max.abs() < 3.58 && std.is_finite(), "{row}");
            assert!(
                row["virtual_s"].as_f64().unwrap() > 2.0 * 11.0,
                "two runs of ≥ 11 s each: {row}"
            );
        }
    }
    for (k, scheme) in (1..=6).enumerate() {
        let row = &rows[12 + k];
        assert_eq!(
            (
                row["scheme"].as_u64().unwrap(),
                row["mode"].as_str().unwrap()
            ),
            (scheme, "correct")
        );
        assert!(row["report_mean_in"].is_null(), "no report figure: {row}");
    }
}
