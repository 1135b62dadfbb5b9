//! A set's outputs: the report's Appendix E log (byte for byte as the listing's
//! `fprintf` calls write it), JSON, CSV and a table for the terminal.

use super::record::{RunRecord, SetRecord, Summary, scheme_title};
use crate::dsp::Method;
use std::fmt::Write as _;
use std::io::Write;

/// C's `printf("%W.Pg", x)`: `P` significant digits (0 means 1); the exponent form
/// when the exponent `X` of `x` in `%e` form (after rounding to `P` digits) is
/// `X < −4` or `X ≥ P`, else the fixed form with `P − 1 − X` decimals; trailing
/// zeros and then a trailing point removed; the exponent signed and at least two
/// digits; right-aligned in `W` characters (0: no padding). `%g` is
/// `fmt_g(x, 0, 6)`. Non-finite values print as `inf`, `-inf` and `nan` (glibc would
/// print `-nan` for a NaN with its sign bit set; this prints `nan` for every NaN).
/// Rounding is to nearest with ties to even on the exact binary value, as glibc does.
pub fn fmt_g(x: f64, width: usize, precision: usize) -> String {
    let s = g_unpadded(x, precision);
    format!("{s:>width$}")
}

fn g_unpadded(x: f64, precision: usize) -> String {
    if x.is_nan() {
        return "nan".into();
    }
    if x.is_infinite() {
        return if x < 0.0 { "-inf" } else { "inf" }.into();
    }
    let p = precision.max(1);
    let e_form = format!("{:.*e}", p - 1, x);
    let (mantissa, exp) = e_form
        .split_once('e')
        .expect("Rust's {:e} always writes an exponent");
    let exp: i32 = exp.parse().expect("Rust's exponent is an integer");
    if exp < -4 || exp >= p as i32 {
        let m = strip_zeros(mantissa);
        let sign = if exp < 0 { '-' } else { '+' };
        format!("{m}e{sign}{:02}", exp.unsigned_abs())
    } else {
        let decimals = (p as i32 - 1 - exp) as usize;
        strip_zeros(&format!("{x:.decimals$}")).to_string()
    }
}

fn strip_zeros(s: &str) -> &str {
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.')
    } else {
        s
    }
}

/// The listing's `integ_alg` code (`#define SIMP 0`, `TRAP 1`, `ADAM 2`) for a method
/// name, with a note for the methods the listing did not have.
fn method_code(name: &str) -> (i32, Option<String>) {
    match Method::from_name(name) {
        Some(Method::AdamsMoulton3) => (0, None),
        Some(Method::Trapezoidal) => (1, None),
        Some(Method::AdamsBashforthListing) => (2, None),
        Some(Method::Simpson13) => (
            3,
            Some(
                "3 = simpson-1-3: Simpson's 1/3 rule over two steps (eq. 4), \
                 which the listing did not have"
                    .into(),
            ),
        ),
        None => (
            -1,
            Some(format!("-1 = {name:?}: a method the listing did not have")),
        ),
    }
}

/// The legend line, as the listing writes it after the method's code.
///
/// The OCR of the listing is ambiguous here: three of its six copies of this `fprintf`
/// read `"\n (0-Simp 1-Trap 2-Adam)"`, the other three break the string literal onto
/// a second, far-indented line, which a one-space literal would never have needed.
/// We take the literal to be long: a newline and 21 spaces, which puts the `(` under
/// the code digit of the line above (`Integration method = ` is 21 characters).
const LEGEND: &str = "\n                     (0-Simp 1-Trap 2-Adam)";

/// The Appendix E log of one set, exactly as the listing's `fprintf` calls write it:
///
/// ```text
/// "\n\n\n\t\t\t<TITLE>\n"
/// "\n%14.6g %14.6g %14.6g"                       one per run: calc, actual, err
/// "\n\nMean Error = %12.4g (inches) STD = %12.4g (inches)"
/// "\nMax Error = %12.4g (inches)"
/// "\nSampling rate = %g (Hz)"
/// "\nFilter bandwidth = %g (Hz)"
/// "\nA-to-D Range = %g (Gs)"
/// "\nIntegration method = %d "
/// "\n                     (0-Simp 1-Trap 2-Adam)"   see the `LEGEND` note
/// "\nNumber of runs = %d "
/// ```
///
/// with no final newline (the listing's next set starts with its own `\n\n\n`, so
/// logs of successive sets concatenate into the listing's log file). Choices where the
/// OCR is garbled: one space between `(inches)` and `STD` (the copies disagree);
/// `(Hz)` where one copy reads `(H2)`; `0-Simp` where copies read `O-Simp`. The
/// statistics are [`Summary::of`]'s (its two-pass standard deviation, not the
/// listing's `E[x²] − E[x]²`, which agrees to the printed digits except when the
/// errors are nearly equal). A method the listing did not have (`simpson-1-3`) prints
/// code 3 and one more line after the legend saying what 3 is.
pub fn appendix_e_log(set: &SetRecord, runs: &[RunRecord]) -> String {
    let s = Summary::of(set.scheme, set.mode, set.conditions.rate_hz, runs);
    let mut out = format!("\n\n\n\t\t\t{}\n", scheme_title(set.scheme));
    for r in runs {
        let _ = write!(
            out,
            "\n{} {} {}",
            fmt_g(r.calc_in, 14, 6),
            fmt_g(r.actual_in, 14, 6),
            fmt_g(r.err_in, 14, 6)
        );
    }
    let _ = write!(
        out,
        "\n\nMean Error = {} (inches) STD = {} (inches)",
        fmt_g(s.mean_in, 12, 4),
        fmt_g(s.std_in, 12, 4)
    );
    let _ = write!(out, "\nMax Error = {} (inches)", fmt_g(s.max_err_in, 12, 4));
    let _ = write!(
        out,
        "\nSampling rate = {} (Hz)",
        fmt_g(set.conditions.rate_hz, 0, 6)
    );
    let _ = write!(
        out,
        "\nFilter bandwidth = {} (Hz)",
        fmt_g(set.conditions.filter_hz, 0, 6)
    );
    let _ = write!(
        out,
        "\nA-to-D Range = {} (Gs)",
        fmt_g(set.conditions.range_g, 0, 6)
    );
    let (code, note) = method_code(&set.conditions.method);
    let _ = write!(out, "\nIntegration method = {code} ");
    out.push_str(LEGEND);
    if let Some(note) = note {
        let _ = write!(out, "\n ({note})");
    }
    let _ = write!(out, "\nNumber of runs = {} ", runs.len());
    if s.within_2sigma.is_finite() {
        // Not in the 1989 log (it had no σ): one line after it, only when the runs
        // carry the engine's σ.
        let _ = write!(
            out,
            "\nWithin 2 sigma = {} (share of runs with |err| <= 2 x reported sigma)",
            fmt_g(s.within_2sigma, 0, 4)
        );
    }
    if s.smoothed_mean_in.is_finite() {
        // Nor had it a smoother: the smoothed statistics, only when the runs were.
        let _ = write!(
            out,
            "\nSmoothed Mean Error = {} (inches) STD = {} (inches)\nSmoothed Max Error = {} (inches)\nSmoothed within 2 sigma = {}",
            fmt_g(s.smoothed_mean_in, 12, 4),
            fmt_g(s.smoothed_std_in, 12, 4),
            fmt_g(s.smoothed_max_err_in, 12, 4),
            fmt_g(s.smoothed_within_2sigma, 0, 4)
        );
    }
    out
}

/// The set as JSON: `summary` ([`Summary`]'s fields: `scheme`, `mode`, `runs`,
/// `rate_hz`, `mean_in`, `std_in`, `max_err_in`, `within_2sigma`), `runs` (one object per
/// [`RunRecord`]) and `set` (the [`SetRecord`]). Non-finite numbers become `null`.
pub fn to_json(set: &SetRecord, runs: &[RunRecord]) -> serde_json::Value {
    let summary = Summary::of(set.scheme, set.mode, set.conditions.rate_hz, runs);
    serde_json::json!({
        "summary": summary,
        "runs": runs,
        "set": set,
    })
}

/// The runs as CSV, a header row of [`RunRecord`]'s field names first (`run`,
/// `calc_in`, `actual_in`, `err_in`, `velocity_error_in_s`, `position_error_in`,
/// `elapsed_s`, `b0_g`, `b1_g_per_s`, `scale_factor`, `sigma_in`, `smoothed_calc_in`,
/// `smoothed_err_in`, `smoothed_sigma_in`). Numbers in Rust's shortest
/// round-trip form; NaN as `NaN`.
pub fn write_csv(runs: &[RunRecord], w: impl Write) -> std::io::Result<()> {
    let mut c = csv::WriterBuilder::new().has_headers(false).from_writer(w);
    c.write_record(CSV_HEADER).map_err(std::io::Error::other)?;
    for r in runs {
        c.serialize(r).map_err(std::io::Error::other)?;
    }
    c.flush()
}

/// The CSV header (written even for a set with no runs).
pub const CSV_HEADER: [&str; 19] = [
    "run",
    "calc_in",
    "actual_in",
    "err_in",
    "velocity_error_in_s",
    "position_error_in",
    "elapsed_s",
    "b0_g",
    "b1_g_per_s",
    "scale_factor",
    "sigma_in",
    "smoothed_calc_in",
    "smoothed_err_in",
    "smoothed_sigma_in",
    "zv_agree",
    "zv_false_rest",
    "zv_missed_rest",
    "lost_samples",
    "bridged_samples",
];

/// A table for the terminal: the set's conditions, one line per run, the summary.
pub fn summary_table(set: &SetRecord, runs: &[RunRecord]) -> String {
    let c = &set.conditions;
    let s = Summary::of(set.scheme, set.mode, c.rate_hz, runs);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "set {}: scheme {} {} ({}), {}, {}/{} runs",
        set.id,
        set.scheme,
        scheme_title(set.scheme),
        set.mode.name(),
        set.status.name(),
        set.runs_done,
        set.runs_asked
    );
    let _ = writeln!(
        out,
        "rate {} Hz, filter {} Hz, range {} G, {}, {} DAS, {}{}, iar {}",
        fmt_g(c.rate_hz, 0, 6),
        fmt_g(c.filter_hz, 0, 6),
        fmt_g(c.range_g, 0, 6),
        c.method,
        c.das_profile,
        c.source.name(),
        c.seed.map_or(String::new(), |s| format!(" seed {s}")),
        set.software_version
    );
    if let Some(e) = &set.error {
        let _ = writeln!(out, "error: {e}");
    }
    if let Some(e) = set.estimator {
        let _ = writeln!(out, "estimator {}", e.name());
    }
    let smoothed = runs.iter().any(|r| r.smoothed_err_in.is_finite());
    let _ = write!(
        out,
        "{:>4} {:>11} {:>11} {:>11} {:>11} {:>11} {:>8} {:>11} {:>11} {:>10} {:>10}",
        "run",
        "calc_in",
        "actual_in",
        "err_in",
        "V_in_s",
        "P_in",
        "T_s",
        "b0_g",
        "b1_g_s",
        "scale",
        "sigma_in"
    );
    if smoothed {
        let _ = write!(out, " {:>11} {:>10}", "s_err_in", "s_sigma_in");
    }
    out.push('\n');
    for r in runs {
        let _ = write!(
            out,
            "{:>4} {} {} {} {} {} {} {} {} {} {}",
            r.run,
            fmt_g(r.calc_in, 11, 6),
            fmt_g(r.actual_in, 11, 6),
            fmt_g(r.err_in, 11, 6),
            fmt_g(r.velocity_error_in_s, 11, 4),
            fmt_g(r.position_error_in, 11, 4),
            fmt_g(r.elapsed_s, 8, 4),
            fmt_g(r.b0_g, 11, 4),
            fmt_g(r.b1_g_per_s, 11, 4),
            fmt_g(r.scale_factor, 10, 7),
            fmt_g(r.sigma_in, 10, 4),
        );
        if smoothed {
            let _ = write!(
                out,
                " {} {}",
                fmt_g(r.smoothed_err_in, 11, 4),
                fmt_g(r.smoothed_sigma_in, 10, 4)
            );
        }
        out.push('\n');
    }
    let _ = writeln!(
        out,
        "mean {} in, std {} in, max {} in over {} runs",
        fmt_g(s.mean_in, 0, 4),
        fmt_g(s.std_in, 0, 4),
        fmt_g(s.max_err_in, 0, 4),
        s.runs
    );
    if s.within_2sigma.is_finite() {
        let _ = writeln!(
            out,
            "within 2σ (each run's own σ): {:.0} % of runs",
            100.0 * s.within_2sigma
        );
    }
    if s.smoothed_mean_in.is_finite() {
        let _ = writeln!(
            out,
            "smoothed: mean {} in, std {} in, max {} in, within 2σ: {:.0} % of runs",
            fmt_g(s.smoothed_mean_in, 0, 4),
            fmt_g(s.smoothed_std_in, 0, 4),
            fmt_g(s.smoothed_max_err_in, 0, 4),
            100.0 * s.smoothed_within_2sigma
        );
    }
    if s.zv.total() > 0 {
        let _ = writeln!(
            out,
            "zero-velocity detector against the table: {} samples agree, {} false rests, {} missed rests",
            s.zv.agree, s.zv.false_rest, s.zv.missed_rest
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::record::{Conditions, Mode, SetStatus, Source};

    #[test]
    fn fmt_g_follows_the_c_standard() {
        // Each worked from C11 §7.21.6.1 %g: X = exponent of the %e form at P − 1
        // decimals; exponent style iff X < −4 or X ≥ P; trailing zeros removed.
        // (Cross-checked with python3's `'%14.6g' % x`, which uses C's rules.)
        let cases: &[(f64, usize, usize, &str)] = &[
            // X = −4: fixed, 6 − 1 + 4 = 9 decimals: 0.000123456|789 → …457.
            (0.000123456789, 14, 6, "   0.000123457"),
            // X = 6 ≥ P: 1.23456|7e6 → 1.23457e+06.
            (1234567.0, 14, 6, "   1.23457e+06"),
            (-1234567.0, 14, 6, "  -1.23457e+06"),
            // X = 5 < 6: fixed with 0 decimals, no point.
            (100000.0, 14, 6, "        100000"),
            // X = 0: 5 decimals, 3.57918|2.
            (3.5791820, 14, 6, "       3.57918"),
            // The sign of zero is kept; zero has X = 0.
            (-0.0, 14, 6, "            -0"),
            (0.0, 0, 6, "0"),
            // 0.000100000 → trailing zeros go.
            (0.0001, 0, 6, "0.0001"),
            // X = −5 < −4: 1.00000e-05 → 1e-05 (two exponent digits at least).
            (0.00001, 0, 6, "1e-05"),
            // Rounding carries into the exponent: 9.99999|5e5 is a tie (999999.5 is
            // exact in binary), to even rounds up: 1.00000e6, X = 6: exponent form.
            (999999.5, 0, 6, "1e+06"),
            // 1.23456|5e5, a tie, to even stays 6: X = 5, fixed, 0 decimals → 123456.
            (123456.5, 0, 6, "123456"),
            // 9.99999|96e-5 rounds to 1.00000e-4: X = −4, fixed: 0.000100000.
            (9.9999996e-5, 0, 6, "0.0001"),
            (1e100, 0, 6, "1e+100"),
            (1.5e-300, 0, 6, "1.5e-300"),
            // Precision 0 means 1.
            (0.5, 0, 0, "0.5"),
            (0.05, 0, 1, "0.05"),
            // 0.1 is 0.1000000000000000055511…: 17 digits show it.
            (0.1, 0, 17, "0.10000000000000001"),
            // The report's own numbers (Appendix E, MS C printed 2.92266e-006).
            (2.92266e-6, 14, 6, "   2.92266e-06"),
            (-0.0263327, 14, 6, "    -0.0263327"),
            (0.04982, 12, 4, "     0.04982"),
            (-0.5833, 12, 4, "     -0.5833"),
            (300.03, 0, 6, "300.03"),
            (40.0, 0, 6, "40"),
            // Wider than the width: no truncation.
            (-1.5e-300, 4, 6, "-1.5e-300"),
            (f64::INFINITY, 0, 6, "inf"),
            (f64::NEG_INFINITY, 8, 3, "    -inf"),
            (f64::NAN, 5, 6, "  nan"),
        ];
        for &(x, w, p, want) in cases {
            assert_eq!(fmt_g(x, w, p), want, "%{w}.{p}g of {x:e}");
        }
    }

    fn set(scheme: u8, method: &str, rate_hz: f64) -> SetRecord {
        SetRecord {
            id: 7,
            scheme,
            mode: Mode::Compat1989,
            runs_asked: 4,
            conditions: Conditions {
                rate_hz,
                filter_hz: 40.0,
                range_g: 1.0,
                method: method.into(),
                das_profile: "ad1170".into(),
                seed: Some(3),
                source: Source::Virtual,
            },
            software_version: "0.1.0".into(),
            started_unix_s: 1.0e9,
            ended_unix_s: Some(1.0e9 + 720.0),
            status: SetStatus::Completed,
            runs_done: 4,
            error: None,
            estimator: None,
        }
    }

    fn run(n: u32, calc: f64, actual: f64, err: f64) -> RunRecord {
        RunRecord {
            run: n,
            calc_in: calc,
            actual_in: actual,
            err_in: err,
            velocity_error_in_s: 0.01 * f64::from(n),
            position_error_in: -0.02,
            elapsed_s: 11.5,
            b0_g: 1.25e-4,
            b1_g_per_s: -3e-7,
            scale_factor: 1.002,
            // The 1989 runs had no σ.
            sigma_in: f64::NAN,
            smoothed_calc_in: f64::NAN,
            smoothed_err_in: f64::NAN,
            smoothed_sigma_in: f64::NAN,
            zv: Default::default(),
            lost_samples: 0,
            bridged_samples: 0,
        }
    }

    /// Appendix E's first M2 set: four runs at 300.03 Hz, trapezoidal.
    fn appendix_e_m2() -> Vec<RunRecord> {
        vec![
            run(1, 7.30441, 7.15834, 0.146061),
            run(2, 7.1865, 7.15834, 0.0281605),
            run(3, 7.18247, 7.15834, 0.0241231),
            run(4, 7.15927, 7.15833, 0.000940704),
        ]
    }

    #[test]
    fn appendix_e_log_reproduces_the_reports_m2_set() {
        // The report printed: Mean Error = 0.04982, STD = 0.05653, Max Error = 0.1461,
        // 300.03 Hz, 40 Hz, 1 G, method 1, 4 runs. By hand: the mean is
        // 0.199285304 / 4 = 0.049821326; the deviations 0.096239674, −0.021660826,
        // −0.025698226, −0.048880622 square-sum to 0.01278098, /4 = 0.003195245,
        // √ = 0.056527; the largest is 0.146061 → %12.4g 0.1461.
        let log = appendix_e_log(&set(6, "trapezoidal", 300.03), &appendix_e_m2());
        let want = "\n\n\n\t\t\tZUPT W/2 BASES (M2)\n\
            \n       7.30441        7.15834       0.146061\
            \n        7.1865        7.15834      0.0281605\
            \n       7.18247        7.15834      0.0241231\
            \n       7.15927        7.15833    0.000940704\
            \n\nMean Error =      0.04982 (inches) STD =      0.05653 (inches)\
            \nMax Error =       0.1461 (inches)\
            \nSampling rate = 300.03 (Hz)\
            \nFilter bandwidth = 40 (Hz)\
            \nA-to-D Range = 1 (Gs)\
            \nIntegration method = 1 \
            \n                     (0-Simp 1-Trap 2-Adam)\
            \nNumber of runs = 4 ";
        assert_eq!(log, want);
    }

    #[test]
    fn appendix_e_method_codes_are_the_listings() {
        let runs = appendix_e_m2();
        let line = |m: &str| -> String {
            let log = appendix_e_log(&set(1, m, 300.0), &runs);
            let at = log.find("\nIntegration method").unwrap();
            let end = log.find("\nNumber of runs").unwrap();
            log[at..end].to_string()
        };
        // #define SIMP 0, TRAP 1, ADAM 2; the listing's "Simpson" is AM3.
        assert_eq!(
            line("adams-moulton-3"),
            format!("\nIntegration method = 0 {LEGEND}")
        );
        assert_eq!(
            line("trapezoidal"),
            format!("\nIntegration method = 1 {LEGEND}")
        );
        assert_eq!(
            line("adams-bashforth-listing"),
            format!("\nIntegration method = 2 {LEGEND}")
        );
        let simp = line("simpson-1-3");
        assert!(
            simp.starts_with(&format!("\nIntegration method = 3 {LEGEND}\n (3 = ")),
            "{simp}"
        );
        assert!(simp.contains("did not have"), "{simp}");
        let title = appendix_e_log(&set(1, "trapezoidal", 300.0), &runs);
        assert!(title.starts_with("\n\n\n\t\t\tSINGLE\n\n"));
        assert!(title.contains("\nSampling rate = 300 (Hz)"));
    }

    #[test]
    fn an_empty_set_logs_zero_statistics() {
        let log = appendix_e_log(&set(2, "trapezoidal", 200.0), &[]);
        // Lines: three empty, the title, the title's own newline and the two before
        // "Mean" (no run lines between): "Mean" is line 6.
        assert_eq!(
            log.split('\n').nth(6).unwrap(),
            "Mean Error =            0 (inches) STD =            0 (inches)"
        );
        assert!(log.ends_with("\nNumber of runs = 0 "));
    }

    #[test]
    fn json_has_the_issues_keys_and_values() {
        let s = set(6, "trapezoidal", 300.03);
        let runs = appendix_e_m2();
        let v = to_json(&s, &runs);
        let summary = v["summary"].as_object().unwrap();
        let mut keys: Vec<&str> = summary.keys().map(String::as_str).collect();
        keys.sort_unstable();
        assert_eq!(
            keys,
            [
                "max_err_in",
                "mean_in",
                "mode",
                "rate_hz",
                "runs",
                "scheme",
                "smoothed_max_err_in",
                "smoothed_mean_in",
                "smoothed_std_in",
                "smoothed_within_2sigma",
                "std_in",
                "within_2sigma",
                "zv"
            ]
        );
        assert_eq!(v["summary"]["scheme"], 6);
        assert_eq!(v["summary"]["mode"], "compat-1989");
        assert_eq!(v["summary"]["runs"], 4);
        assert_eq!(v["summary"]["max_err_in"], 0.146061);
        assert!((v["summary"]["mean_in"].as_f64().unwrap() - 0.049821326).abs() < 1e-12);
        let row = v["runs"][1].as_object().unwrap();
        let mut keys: Vec<&str> = row.keys().map(String::as_str).collect();
        keys.sort_unstable();
        // The CSV's three zv_ columns are one object in JSON.
        let mut want: Vec<&str> = CSV_HEADER
            .iter()
            .copied()
            .filter(|k| !k.starts_with("zv_"))
            .chain(["zv"])
            .collect();
        want.sort_unstable();
        assert_eq!(keys, want);
        assert_eq!(v["runs"][1]["run"], 2);
        assert_eq!(v["runs"][1]["err_in"], 0.0281605);
        assert_eq!(v["runs"][1]["velocity_error_in_s"], 0.02);
        assert_eq!(v["set"]["id"], 7);
        assert_eq!(v["set"]["status"], "completed");
        assert_eq!(v["set"]["conditions"]["method"], "trapezoidal");
        // NaN has no JSON: null.
        let mut nan = runs.clone();
        nan[0].b0_g = f64::NAN;
        assert!(to_json(&s, &nan)["runs"][0]["b0_g"].is_null());
    }

    #[test]
    fn json_numbers_parse_back_to_the_same_bits() {
        // 0.0023493194580078126 is a bias a ZUPT produced; serde_json's default fast
        // float parser reads its shortest form back one ulp off (0.002349319458007813):
        // the `float_roundtrip` feature is what makes this exact.
        let mut runs = appendix_e_m2();
        runs[0].b0_g = 0.0023493194580078126;
        // The f64 just above 1.
        runs[1].b1_g_per_s = f64::from_bits(1.0f64.to_bits() + 1);
        let text = to_json(&set(6, "trapezoidal", 300.03), &runs).to_string();
        let back: serde_json::Value = serde_json::from_str(&text).unwrap();
        let got = back["runs"][0]["b0_g"].as_f64().unwrap();
        assert_eq!(got.to_bits(), 0.0023493194580078126f64.to_bits(), "{got:e}");
        let got = back["runs"][1]["b1_g_per_s"].as_f64().unwrap();
        assert_eq!(got.to_bits(), 1.0f64.to_bits() + 1);
    }

    #[test]
    fn csv_is_a_header_and_one_row_per_run() {
        let mut buf = Vec::new();
        write_csv(&appendix_e_m2()[..2], &mut buf).unwrap();
        let text = String::from_utf8(buf).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines,
            [
                "run,calc_in,actual_in,err_in,velocity_error_in_s,position_error_in,\
                 elapsed_s,b0_g,b1_g_per_s,scale_factor,sigma_in,smoothed_calc_in,\
                 smoothed_err_in,smoothed_sigma_in,zv_agree,zv_false_rest,zv_missed_rest,\
                 lost_samples,bridged_samples",
                "1,7.30441,7.15834,0.146061,0.01,-0.02,11.5,0.000125,-3e-7,1.002,NaN,NaN,NaN,NaN,0,0,0,0,0",
                "2,7.1865,7.15834,0.0281605,0.02,-0.02,11.5,0.000125,-3e-7,1.002,NaN,NaN,NaN,NaN,0,0,0,0,0",
            ]
        );
        let mut buf = Vec::new();
        write_csv(&[], &mut buf).unwrap();
        assert_eq!(String::from_utf8(buf).unwrap().lines().count(), 1);
    }

    #[test]
    fn the_table_has_a_line_per_run_and_the_summary() {
        let t = summary_table(&set(6, "trapezoidal", 300.03), &appendix_e_m2());
        let lines: Vec<&str> = t.lines().collect();
        assert_eq!(lines.len(), 2 + 1 + 4 + 1, "{t}");
        assert!(lines[0].starts_with("set 7: scheme 6 ZUPT W/2 BASES (M2) (compat-1989)"));
        assert!(lines[1].contains("rate 300.03 Hz"), "{}", lines[1]);
        assert!(
            lines[3].starts_with("   1     7.30441     7.15834    0.146061"),
            "{}",
            lines[3]
        );
        assert_eq!(
            lines[7],
            "mean 0.04982 in, std 0.05653 in, max 0.1461 in over 4 runs"
        );
    }
}

/// The formats a set is shown and exported in (`iarctl experiment show/export`, the
/// web console's downloads; MCAP is `mcap_log::experiment`'s).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Table,
    Json,
    Csv,
    Log,
}

impl Format {
    /// `table`, `json`, `csv` or `log`; the error quotes what was given.
    pub fn parse(s: &str) -> Result<Format, String> {
        Ok(match s {
            "table" => Format::Table,
            "json" => Format::Json,
            "csv" => Format::Csv,
            "log" => Format::Log,
            other => {
                return Err(format!(
                    "{:?}: unknown format (use table, json, csv or log)",
                    other.chars().take(40).collect::<String>()
                ));
            }
        })
    }
}

/// One set as `format` writes it.
pub fn render_set(set: &SetRecord, runs: &[RunRecord], format: Format) -> std::io::Result<String> {
    Ok(match format {
        Format::Table => summary_table(set, runs),
        Format::Json => serde_json::to_string_pretty(&to_json(set, runs))? + "\n",
        Format::Csv => {
            let mut buf = Vec::new();
            write_csv(runs, &mut buf)?;
            String::from_utf8(buf).map_err(std::io::Error::other)?
        }
        // The log ends without a newline (the next set's starts with three).
        Format::Log => appendix_e_log(set, runs) + "\n",
    })
}
