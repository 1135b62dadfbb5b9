//! Recordings through the position engine, end to end through `iarctl`: `replay
//! --positions` and `--compare`, `record --table-positions --move` in the
//! virtual-time lab (1170ANO / 1170ANOB), and `process` (MULTTRAP / MULTSIMP /
//! MULTADAM). Expected values come from closed forms, from the table's frames and
//! encoder, and from an integrator written here — never from the engine's output.

mod common;

use common::iarctl;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

const G: f64 = 386.4;
const STANDARD_MOVE: &str = "D00D001881D01FF00000000D0FE77E3000000000G";
const COUNTS_PER_IN: f64 = 64000.0;

fn ok(args: &[&str]) -> String {
    let r = iarctl(args);
    assert!(
        r.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&r.stderr)
    );
    String::from_utf8(r.stdout).unwrap()
}

/// Exit status and the stderr of a command that must fail.
fn fails(args: &[&str]) -> (i32, String) {
    let r = iarctl(args);
    let err = String::from_utf8_lossy(&r.stderr).to_string();
    assert!(!r.status.success(), "{args:?} succeeded");
    assert_eq!(
        err.trim_end().lines().count(),
        1,
        "{args:?}: not one line: {err}"
    );
    (r.status.code().unwrap(), err)
}

/// `key: value` lines.
fn summary(text: &str) -> HashMap<String, String> {
    text.lines()
        .filter_map(|l| l.split_once(": "))
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
}

fn num(m: &HashMap<String, String>, k: &str) -> f64 {
    m.get(k)
        .unwrap_or_else(|| panic!("no {k} in {m:?}"))
        .parse()
        .unwrap()
}

/// A CSV recording read here from its documented format: header keys, then
/// `index,volts,accel_g` rows.
struct Recording {
    header: HashMap<String, String>,
    accel_g: Vec<f64>,
}

impl Recording {
    fn read(path: &Path) -> Self {
        let text = std::fs::read_to_string(path).unwrap();
        let mut header = HashMap::new();
        let mut accel_g = Vec::new();
        for l in text.lines() {
            if let Some(kv) = l.strip_prefix("# ") {
                if let Some((k, v)) = kv.split_once(": ") {
                    header.insert(k.to_string(), v.to_string());
                }
            } else if l != "index,volts,accel_g" {
                accel_g.push(l.split(',').nth(2).unwrap().parse().unwrap());
            }
        }
        Self { header, accel_g }
    }

    fn key(&self, k: &str) -> f64 {
        self.header[k].parse().unwrap()
    }

    fn period_s(&self) -> f64 {
        1.0 / self.key("rate_hz")
    }

    fn table_distance_in(&self) -> f64 {
        self.key("table_end_in") - self.key("table_start_in")
    }

    /// Mean and population standard deviation of the first `k` samples, G.
    fn rest_stats_g(&self, k: usize) -> (f64, f64) {
        let x = &self.accel_g[..k];
        let m = x.iter().sum::<f64>() / k as f64;
        let v = x.iter().map(|a| (a - m).powi(2)).sum::<f64>() / k as f64;
        (m, v.sqrt())
    }
}

/// y_k = y_{k−1} + T·(w0·x_k + w1·x_{k−1} + w2·x_{k−2}) applied twice from zero
/// history: (final position, final velocity).
fn integrate_twice(x: &[f64], t: f64, w: [f64; 3]) -> (f64, f64) {
    let step = |y: &mut f64, h: &mut [f64; 2], xk: f64| {
        *y += t * (w[0] * xk + w[1] * h[0] + w[2] * h[1]);
        *h = [xk, h[0]];
        *y
    };
    let (mut v, mut p) = (0.0, 0.0);
    let (mut hv, mut hp) = ([0.0; 2], [0.0; 2]);
    for &a in x {
        let vk = step(&mut v, &mut hv, a);
        step(&mut p, &mut hp, vk);
    }
    (p, v)
}

const TRAPEZOID: [f64; 3] = [0.5, 0.5, 0.0];
/// The listing's "Simpson" (Adams–Moulton 3): (5x_k + 8x_{k−1} − x_{k−2})·T/12.
const AM3: [f64; 3] = [5.0 / 12.0, 8.0 / 12.0, -1.0 / 12.0];

/// 1σ of the final position and velocity that white noise of σ_a (in/s²) on every
/// sample leaves after double integration over N samples, with the bias taken as the
/// mean of the first K. Position: p = T²·Σ c_k·(n_k − n̄), c_k ≈ N − k, so
/// p = T²·Σ g_k·n_k with g_k = c_k − C/K for k < K and c_k after, C = Σ c_k;
/// Var = σ_a²·T⁴·Σ g_k². Velocity: the same with c_k = 1.
fn noise_sigma(sigma_a: f64, t: f64, n: usize, k: usize) -> (f64, f64) {
    let var = |c: &dyn Fn(usize) -> f64| {
        let total: f64 = (0..n).map(c).sum();
        (0..n)
            .map(|i| {
                let g = c(i) - if i < k { total / k as f64 } else { 0.0 };
                g * g
            })
            .sum::<f64>()
    };
    let p = sigma_a * t * t * var(&|i| (n - i) as f64).sqrt();
    let v = sigma_a * t * var(&|_| 1.0).sqrt();
    (p, v)
}

/// The standard move's distance from its frames, parsed here: after `D`, frames of
/// ten hex digits `ttttiiffff`, tttt interrupts at ii.ffff counts/interrupt² (signed
/// 8.16), until a zero-time frame or a non-hex character. Acceleration is constant
/// within each interrupt: x += v·k + a·k²/2, v += a·k. That is
/// 0x1881D/65536·208·(208 + 511) counts.
fn frames_distance_counts() -> f64 {
    let body = STANDARD_MOVE.strip_prefix('D').unwrap();
    let (mut x, mut v) = (0.0, 0.0);
    let mut frames = 0;
    for f in body.as_bytes().chunks(10) {
        let f = std::str::from_utf8(f).unwrap();
        if f.len() < 10 || !f.chars().all(|c| c.is_ascii_hexdigit()) {
            break;
        }
        let k = u32::from_str_radix(&f[..4], 16).unwrap() as f64;
        if k == 0.0 {
            break;
        }
        let raw = i32::from_str_radix(&f[4..10], 16).unwrap();
        let a = ((raw << 8) >> 8) as f64 / 65536.0;
        x += v * k + a * k * k / 2.0;
        v += a * k;
        frames += 1;
    }
    assert_eq!(frames, 3);
    assert!(v.abs() < 1e-12, "the move ends at rest: {v}");
    x
}

fn record_move(dir: &Path, name: &str, seed: u64) -> PathBuf {
    let out = dir.join(name);
    let seed = seed.to_string();
    ok(&[
        "record",
        "--das",
        "sim",
        "--rate",
        "300",
        "--samples",
        "900",
        "--move",
        STANDARD_MOVE,
        "--table-positions",
        "--ideal-sensor",
        "--seed",
        &seed,
        "--out",
        out.to_str().unwrap(),
    ]);
    out
}

#[test]
fn replay_positions_of_a_constant_acceleration_is_the_trapezoids_closed_form() {
    let dir = tempfile::tempdir().unwrap();
    let rec = |g: &str| {
        let out = dir.path().join(format!("const-{g}.csv"));
        ok(&[
            "record",
            "--das",
            "modern",
            "--rate",
            "5000",
            "--samples",
            "5000",
            "--motion",
            &format!("const:{g}"),
            "--ideal-sensor",
            "--out",
            out.to_str().unwrap(),
        ]);
        out
    };
    // 0.5 G on the modern profile: 2.5 V/G → 1.25 V = 8192 codes of 10 V/65536
    // exactly, so neither the quantiser nor the ideal sensor adds anything, and the
    // front end starts settled: every sample is 0.5 G.
    let f = rec("0.5");
    let r = Recording::read(&f);
    assert!(r.accel_g.iter().all(|&a| a == 0.5));
    assert_eq!(r.header["sensor"], "ideal");
    let s = summary(&ok(&["replay", f.to_str().unwrap(), "--positions"]));
    // Trapezoid twice from zero history: v_k = a·T·(k + ½), p_k = p_{k−1} + a·T²·k,
    // p_0 = a·T²/4, so after n samples p = (a/2)·T²·(n² − n + ½) and v = a·T·(n − ½).
    // With t = n·T that is ½·a·t² − ½·a·T·t + a·T²/4: the closed form less the half
    // sample the trapezoid's zero history costs.
    let (a, t, n) = (0.5 * G, 1.0 / 5000.0, 5000.0f64);
    let want_p = a / 2.0 * t * t * (n * n - n + 0.5);
    let want_v = a * t * (n - 0.5);
    let p = num(&s, "final_position_in");
    assert_eq!(num(&s, "samples"), 5000.0);
    assert_eq!(num(&s, "gaps"), 0.0);
    assert!((num(&s, "duration_s") - 1.0).abs() < 1e-12);
    assert!((p - want_p).abs() < 1e-9, "{p} vs {want_p}");
    assert!((num(&s, "final_velocity_in_s") - want_v).abs() < 1e-9);
    // σ: no measurements, so the filter's priors propagate alone (KalmanParams'
    // defaults from the QA2000 model): the bias prior √(500² + 2000²) = 2061.55 µG as
    // b·t²/2, the 500 ppm scale factor times the distance its model integrates
    // (a·t²/2: the filter holds its first sample), the white floor 4.321 µG/√Hz as
    // q_a·t³/3 with q_a = (n₀·G)²/2; and the Gauss–Markov bias state (σ_g 20 µG,
    // τ 60 s, stationary from the start): Var ∫₀ᵗ(t − u)·g(u) du =
    // σ_g²·∫∫(t−u)(t−u')·e^{−|u−u'|/τ} = σ_g²·(t⁴/4 − t⁵/(15τ) + t⁶/(72τ²) − …)
    // (the exponential's series integrated term by term); independent priors, so
    // they add in quadrature.
    let sb = 500f64.hypot(2000.0) * 1e-6 * G * 0.5;
    let ss = 500e-6 * a * 0.5;
    let qa = (4.321e-6 * G).powi(2) / 2.0;
    let (sg, tau) = (20e-6 * G, 60.0);
    let vg = sg * sg * (0.25 - 1.0 / (15.0 * tau) + 1.0 / (72.0 * tau * tau));
    let want_sigma = (sb * sb + ss * ss + qa / 3.0 + vg).sqrt();
    let sigma = num(&s, "final_position_sigma_in");
    assert!(
        (sigma / want_sigma - 1.0).abs() < 1e-6,
        "{sigma} vs {want_sigma}"
    );
    let half_at2 = a / 2.0 * 1.0;
    assert!(((half_at2 - p) - (a * t / 2.0 - a * t * t / 4.0)).abs() < 1e-9);

    // --dump: a header row, one row per sample; the first is the first trapezoid
    // step (v = a·T/2, p = a·T²/4) and the last is the summary's.
    let dump = ok(&["replay", f.to_str().unwrap(), "--positions", "--dump"]);
    let mut rows = csv::Reader::from_reader(dump.as_bytes());
    assert_eq!(
        rows.headers().unwrap().iter().collect::<Vec<_>>(),
        [
            "index",
            "time_s",
            "accel_g",
            "position_in",
            "velocity_in_s",
            "state",
            "position_sigma_in"
        ]
    );
    let rows: Vec<csv::StringRecord> = rows.records().map(Result::unwrap).collect();
    assert_eq!(rows.len(), 5000);
    let col = |r: &csv::StringRecord, i: usize| r[i].parse::<f64>().unwrap();
    assert!((col(&rows[0], 3) - a * t * t / 4.0).abs() < 1e-15);
    assert!((col(&rows[0], 4) - a * t / 2.0).abs() < 1e-15);
    assert_eq!(col(&rows[4999], 3), p);
    assert_eq!(&rows[4999][5], "moving");
    // The σ column: the summary's at the last sample, never shrinking without a fix.
    assert_eq!(col(&rows[4999], 6), sigma);
    assert!(rows.windows(2).all(|w| col(&w[1], 6) >= col(&w[0], 6)));

    // 0.3 G is no code: 0.75 V is 4915.2 codes, read as 4915. The position is linear
    // in the acceleration, so the quantiser's ½ LSB = ½·(10/65536 V)/(2.5 V/G) bounds
    // the error at ½ LSB·G/2·T²·(n² − n + ½).
    let s = summary(&ok(&[
        "replay",
        rec("0.3").to_str().unwrap(),
        "--positions",
    ]));
    let half_lsb_g = 0.5 * (10.0 / 65536.0) / 2.5;
    let exact = 0.3 * G / 2.0 * t * t * (n * n - n + 0.5);
    let bound = half_lsb_g * G / 2.0 * t * t * (n * n - n + 0.5);
    let p = num(&s, "final_position_in");
    assert!((p - exact).abs() <= bound, "{p} vs {exact} ± {bound}");
}

#[test]
fn replay_compare_runs_one_recording_through_two_engines() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("sine.csv");
    let f = f.to_str().unwrap();
    // A noisy sensor in motion: the data must cancel out of the difference.
    ok(&[
        "record",
        "--das",
        "sim",
        "--rate",
        "300",
        "--samples",
        "3000",
        "--motion",
        "sine:0.2:3",
        "--out",
        f,
    ]);
    let cfg = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    let a = cfg("a.toml", "bias_g = 0.001\n");
    let b = cfg(
        "b.toml",
        "method = \"trapezoidal\"\nscale_factor = 1.0\nbias_g = 0.0015\n",
    );
    let s = summary(&ok(&["replay", f, "--compare", &a, &b]));
    // The engine's acceleration is SF·(a_k − b)·G and the integrators are linear, so
    // B − A is the double trapezoid of the constant −Δb·G from zero history:
    // −(Δb·G/2)·T²·(n² − n + ½), i.e. −½·Δb·386.4·t² less a fraction 1/n − 1/(2n²).
    let rec = Recording::read(Path::new(f));
    let (t, n) = (rec.period_s(), 3000.0f64);
    let db = 0.0005;
    let want = -(db * G / 2.0) * t * t * (n * n - n + 0.5);
    let half_db_g_t2 = 0.5 * db * G * (n * t).powi(2);
    let d = num(&s, "difference_in");
    assert!((d - want).abs() < 1e-9, "{d} vs {want}");
    assert!(((d + half_db_g_t2) / half_db_g_t2 - (1.0 / n - 0.5 / (n * n))).abs() < 1e-9);
    assert!((num(&s, "b_final_position_in") - num(&s, "a_final_position_in") - d).abs() < 1e-12);
    assert_eq!(num(&s, "samples"), 3000.0);

    // A scale factor of 2 doubles the position (no bias): linear in SF.
    let one = cfg("one.toml", "");
    let two = cfg("two.toml", "scale_factor = 2.0\n");
    let s = summary(&ok(&["replay", f, "--compare", &one, &two]));
    let (pa, pb) = (
        num(&s, "a_final_position_in"),
        num(&s, "b_final_position_in"),
    );
    assert!(
        pa.abs() > 1e-3 && (pb - 2.0 * pa).abs() < 1e-9 * pa.abs(),
        "{pa} {pb}"
    );

    // Keys the engine does not have, bad values: one line naming the file, the line
    // and the key, exit 2.
    let unknown = cfg("c.toml", "bias_g = 0.001\nzupt_model = \"ramp\"\n");
    let (code, err) = fails(&["replay", f, "--compare", &a, &unknown]);
    assert_eq!(code, 2);
    assert!(
        err.contains(&format!("{unknown}:2:")) && err.contains("zupt_model"),
        "{err}"
    );
    let euler = cfg("d.toml", "method = \"euler\"\n");
    let (code, err) = fails(&["replay", f, "--compare", &euler, &a]);
    assert!(
        code == 2 && err.contains("d.toml:1:") && err.contains("euler"),
        "{err}"
    );
    let text = cfg("e.toml", "\n\nbias_g = \"x\"\n");
    let (code, err) = fails(&["replay", f, "--compare", &a, &text]);
    assert!(code == 2 && err.contains("e.toml:3:"), "{err}");
    let (code, err) = fails(&["replay", f, "--compare", &a, "/nonexistent.toml"]);
    assert!(code == 2 && err.contains("/nonexistent.toml"), "{err}");
    let (code, err) = fails(&["replay", f, "--compare", &a, &b, "--bias-g", "1"]);
    assert!(code == 2 && err.contains("--bias-g"), "{err}");
}

#[test]
fn replay_positions_refuses_bad_flags_and_stops_at_a_bad_line_after_the_good_samples() {
    let dir = tempfile::tempdir().unwrap();
    let f = dir.path().join("r.csv");
    let fs = f.to_str().unwrap();
    ok(&["record", "--rate", "300", "--samples", "500", "--out", fs]);
    for (args, needle) in [
        (vec!["--bias-g", "0.1"], "--positions"),
        (vec!["--positions", "--method", "euler"], "--method"),
        (vec!["--positions", "--bias-g", "x"], "--bias-g"),
        (
            vec!["--positions", "--scale-factor", "inf"],
            "--scale-factor",
        ),
        (vec!["--positions", "--rate", "300"], "--rate"),
    ] {
        let mut a = vec!["replay", fs];
        a.extend(args.iter());
        let (code, err) = fails(&a);
        assert_eq!(code, 2, "{a:?}: {err}");
        assert!(err.contains(needle), "{a:?}: {err}");
    }
    // Row 300 garbled (header: 10 lines, row k on line 11 + k): the 300 rows before
    // it are printed, then one error naming file and line, exit 1.
    let text = std::fs::read_to_string(&f).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    lines[10 + 300] = "300,0.1,zz";
    std::fs::write(&f, lines.join("\n") + "\n").unwrap();
    let r = iarctl(&["replay", fs, "--positions", "--dump"]);
    assert_eq!(r.status.code(), Some(1));
    let out = String::from_utf8_lossy(&r.stdout);
    assert_eq!(out.lines().count(), 1 + 300);
    assert!(out.lines().last().unwrap().starts_with("299,"));
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains(&format!("{fs}:311")) && err.contains("zz"),
        "{err}"
    );
    let r = iarctl(&["replay", fs, "--positions"]);
    assert_eq!(r.status.code(), Some(1));
    assert_eq!(
        num(&summary(&String::from_utf8_lossy(&r.stdout)), "samples"),
        300.0
    );
    // A legacy file has no rate or header for the engine.
    let legacy = dir.path().join("v.txt");
    std::fs::write(&legacy, "0.1\n0.2\n").unwrap();
    let (code, err) = fails(&["replay", legacy.to_str().unwrap(), "--positions"]);
    assert!(
        code == 1 && err.contains("v.txt") && err.contains("legacy"),
        "{err}"
    );
}

#[test]
fn record_the_standard_move_in_the_virtual_lab_and_replay_it_to_the_encoder() {
    let dir = tempfile::tempdir().unwrap();
    let f = record_move(dir.path(), "move.csv", 1);
    let fs = f.to_str().unwrap();
    let rec = Recording::read(&f);
    // The header: the encoder before and after, in whole counts; the move and the
    // sample it went out before (1 s of rest at 2e6/6666 = 300.03 Hz → 300).
    let d_counts = rec.table_distance_in() * COUNTS_PER_IN;
    let frames = frames_distance_counts();
    assert!((frames - 229_067.68).abs() < 0.01, "{frames}");
    assert!((d_counts - d_counts.round()).abs() < 1e-6, "{d_counts}");
    assert!((d_counts - frames).abs() < 1.0, "{d_counts} vs {frames}");
    assert!((rec.table_distance_in() - 3.579182).abs() < 1.0 / COUNTS_PER_IN);
    assert_eq!(rec.header["move"], STANDARD_MOVE);
    assert_eq!(rec.header["move_sample"], "300");
    assert_eq!(rec.header["das"], "ad1170");
    assert_eq!(rec.accel_g.len(), 900);

    // Older readers: the plain replay reads the file with the new header lines.
    assert_eq!(num(&summary(&ok(&["replay", fs])), "samples"), 900.0);

    // Calibrated by its rest: the bias is the mean of the 300 samples before the move.
    // The ideal sensor leaves the AD1170's conversion noise, white, of σ measured
    // from the same samples; the tolerance is 5σ of what it leaves after double
    // integration, plus a count of encoder rounding.
    let (bias_g, sigma_g) = rec.rest_stats_g(300);
    assert!(sigma_g > 0.0 && sigma_g < 1e-4, "{sigma_g}");
    let (sp, sv) = noise_sigma(sigma_g * G, rec.period_s(), 900, 300);
    let s = summary(&ok(&[
        "replay",
        fs,
        "--positions",
        "--bias-g",
        &bias_g.to_string(),
    ]));
    let p = num(&s, "final_position_in");
    let tol = 5.0 * sp + 1.0 / COUNTS_PER_IN;
    assert!(
        (p - rec.table_distance_in()).abs() < tol,
        "{p} vs {} ± {tol}",
        rec.table_distance_in()
    );
    assert!(num(&s, "final_velocity_in_s").abs() < 5.0 * sv);
    // Uncalibrated, the bias adds its double trapezoid, (b·G/2)·T²·(n² − n + ½), and
    // the same data miss the encoder: the check above can fail.
    let raw = num(
        &summary(&ok(&["replay", fs, "--positions"])),
        "final_position_in",
    );
    let (t, n) = (rec.period_s(), 900.0f64);
    assert!((raw - p - bias_g * G / 2.0 * t * t * (n * n - n + 0.5)).abs() < 1e-9);
    assert!((raw - rec.table_distance_in()).abs() > tol, "{raw}");

    // --table-positions alone (1170ANO): the table at rest reads the same twice.
    let still = dir.path().join("still.csv");
    ok(&[
        "record",
        "--rate",
        "300",
        "--samples",
        "300",
        "--table-positions",
        "--out",
        still.to_str().unwrap(),
    ]);
    let r = Recording::read(&still);
    assert_eq!(r.table_distance_in(), 0.0);
    assert!(!r.header.contains_key("move"));
}

#[test]
fn record_refuses_what_the_lab_cannot_do() {
    let dir = tempfile::tempdir().unwrap();
    let o = dir.path().join("x.csv");
    let o = o.to_str().unwrap();
    for (args, needle) in [
        (vec!["--move-delay", "1"], "--move"),
        (
            vec!["--move", STANDARD_MOVE, "--move-delay", "5"],
            "--move-delay",
        ),
        (
            vec!["--move", STANDARD_MOVE, "--move-delay", "-1"],
            "--move-delay",
        ),
        (vec!["--move", "D00Q"], "--move"),
        (vec!["--das", "port", "--table-positions"], "--das sim"),
        (vec!["--format", "legacy", "--table-positions"], "legacy"),
        (
            vec!["--motion", "const:0.1", "--move", STANDARD_MOVE],
            "--motion",
        ),
        (
            vec!["--das", "modern", "--filter-hz", "80", "--table-positions"],
            "modern",
        ),
        (vec!["--das", "port", "--ideal-sensor"], "--ideal-sensor"),
    ] {
        let mut a = vec!["record", "--rate", "300", "--samples", "900", "--out", o];
        a.extend(args.iter());
        let (code, err) = fails(&a);
        assert_eq!(code, 2, "{a:?}: {err}");
        assert!(err.contains(needle), "{a:?}: {err}");
    }
}

#[test]
fn process_sets_the_scale_factor_from_the_first_run_and_reports_each_runs_errors() {
    let dir = tempfile::tempdir().unwrap();
    let files: Vec<PathBuf> = (1..=3)
        .map(|s| record_move(dir.path(), &format!("run{s}.csv"), s))
        .collect();
    let names: Vec<&str> = files.iter().map(|f| f.to_str().unwrap()).collect();
    let recs: Vec<Recording> = files.iter().map(|f| Recording::read(f)).collect();
    let run = |extra: &[&str]| {
        let mut a = vec!["process"];
        a.extend(&names);
        a.extend(extra);
        ok(&a)
    };
    let rows: Vec<serde_json::Value> = serde_json::from_str(&run(&["--format", "json"])).unwrap();
    assert_eq!(rows.len(), 3);

    // The listing's procedure, computed here: bias = mean of the samples before the
    // move (move_sample = 300); run 1's distance with that bias sets SF = encoder /
    // computed; every run is then integrated with SF·(a − bias)·G.
    let t = recs[0].period_s();
    let comp = |r: &Recording, bias: f64, sf: f64, w| {
        let x: Vec<f64> = r.accel_g.iter().map(|a| sf * (a - bias) * G).collect();
        integrate_twice(&x, t, w)
    };
    let biases: Vec<f64> = recs.iter().map(|r| r.rest_stats_g(300).0).collect();
    let sf = recs[0].table_distance_in() / comp(&recs[0], biases[0], 1.0, TRAPEZOID).0;
    let f = |row: &serde_json::Value, k: &str| row[k].as_f64().unwrap_or_else(|| panic!("{k}"));
    // The tolerance the conversion noise allows (see the replay test): run 2's and 3's
    // errors carry their own noise and run 1's, through SF.
    let sigma_g = recs[0].rest_stats_g(300).1;
    let (sp, sv) = noise_sigma(sigma_g * G, t, 900, 300);
    let tol = 5.0 * 2f64.sqrt() * sp + 2.0 / COUNTS_PER_IN;
    assert!(
        (sf - 1.0).abs() < 5.0 * sp / recs[0].table_distance_in() + 1e-5,
        "{sf}"
    );
    for (i, (row, r)) in rows.iter().zip(&recs).enumerate() {
        let (p, v) = comp(r, biases[i], sf, TRAPEZOID);
        assert_eq!(row["run"], i as u64 + 1);
        assert_eq!(row["file"], names[i]);
        assert_eq!(row["samples"], 900);
        assert_eq!(row["rest_samples"], 300);
        assert!((f(row, "bias_g") - biases[i]).abs() < 1e-15);
        assert!((f(row, "scale_factor") - sf).abs() < 1e-12);
        assert_eq!(f(row, "encoder_in"), r.table_distance_in());
        assert!((f(row, "computed_in") - p).abs() < 1e-9, "run {}", i + 1);
        assert!((f(row, "velocity_error_in_s") - v).abs() < 1e-9);
        let err = f(row, "position_error_in");
        assert!((err - (p - r.table_distance_in())).abs() < 1e-9);
        // And physically: run 1 is the calibration, the others land within the noise.
        if i == 0 {
            assert!(err.abs() < 1e-9, "{err}");
        } else {
            assert!(err.abs() < tol, "run {}: {err} (tolerance {tol})", i + 1);
        }
        assert!(v.abs() < 5.0 * sv, "run {}: velocity {v}", i + 1);
    }

    // CSV: the same rows; the table ends with the set's statistics.
    let csv_text = run(&["--format", "csv"]);
    let mut c = csv::Reader::from_reader(csv_text.as_bytes());
    let heads: Vec<String> = c.headers().unwrap().iter().map(str::to_string).collect();
    for k in [
        "run",
        "file",
        "computed_in",
        "encoder_in",
        "position_error_in",
        "velocity_error_in_s",
        "scale_factor",
        "bias_g",
    ] {
        assert!(heads.iter().any(|h| h == k), "{k} in {heads:?}");
    }
    let ci = heads.iter().position(|h| h == "computed_in").unwrap();
    let back: Vec<f64> = c
        .records()
        .map(|r| r.unwrap()[ci].parse().unwrap())
        .collect();
    let json_c: Vec<f64> = rows.iter().map(|r| f(r, "computed_in")).collect();
    assert_eq!(back, json_c);
    let table = run(&[]);
    assert!(
        table.contains("runs 2..3: mean error") && table.contains("Trapezoidal"),
        "{table}"
    );

    // MULTSIMP: the listing's "Simpson" (Adams–Moulton 3), checked against the same
    // rule written here.
    let simpson: Vec<serde_json::Value> =
        serde_json::from_str(&run(&["--method", "simpson", "--format", "json"])).unwrap();
    let sf3 = recs[0].table_distance_in() / comp(&recs[0], biases[0], 1.0, AM3).0;
    let (p, v) = comp(&recs[1], biases[1], sf3, AM3);
    assert!((f(&simpson[1], "computed_in") - p).abs() < 1e-9);
    assert!((f(&simpson[1], "velocity_error_in_s") - v).abs() < 1e-9);
    assert_ne!(
        f(&simpson[1], "velocity_error_in_s"),
        f(&rows[1], "velocity_error_in_s")
    );

    // --rest-samples: the bias from the first 150 instead.
    let short: Vec<serde_json::Value> =
        serde_json::from_str(&run(&["--rest-samples", "150", "--format", "json"])).unwrap();
    assert!((f(&short[2], "bias_g") - recs[2].rest_stats_g(150).0).abs() < 1e-15);
    assert_eq!(short[2]["rest_samples"], 150);
}

#[test]
fn process_names_the_file_and_what_is_missing_and_reports_the_runs_before_it() {
    let dir = tempfile::tempdir().unwrap();
    let good = record_move(dir.path(), "good.csv", 1);
    let g = good.to_str().unwrap();
    // No table positions (a scripted recording).
    let plain = dir.path().join("plain.csv");
    let p = plain.to_str().unwrap();
    ok(&["record", "--rate", "300", "--samples", "100", "--out", p]);
    let (code, err) = fails(&["process", p]);
    assert!(
        code == 1 && err.contains(p) && err.contains("table_start_in"),
        "{err}"
    );
    // A header value that is no number.
    let text = std::fs::read_to_string(&good).unwrap();
    let bad = dir.path().join("bad.csv");
    let end = text
        .lines()
        .find(|l| l.starts_with("# table_end_in:"))
        .unwrap();
    std::fs::write(&bad, text.replace(end, "# table_end_in: abc")).unwrap();
    let (code, err) = fails(&["process", g, bad.to_str().unwrap()]);
    assert!(
        code == 1 && err.contains("bad.csv") && err.contains("table_end_in") && err.contains("abc"),
        "{err}"
    );
    // A run cut short: run 1 is still reported, then the file and line.
    let cut = dir.path().join("cut.csv");
    let lines: Vec<&str> = text.lines().collect();
    std::fs::write(&cut, lines[..lines.len() - 300].join("\n") + "\n").unwrap();
    let r = iarctl(&["process", g, cut.to_str().unwrap(), "--format", "json"]);
    assert_eq!(r.status.code(), Some(1));
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&r.stdout).unwrap();
    assert_eq!(rows.len(), 1);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains("cut.csv") && err.contains("truncated"),
        "{err}"
    );
    // A move sent before the first sample leaves nothing to average.
    let early = dir.path().join("early.csv");
    ok(&[
        "record",
        "--rate",
        "300",
        "--samples",
        "300",
        "--move",
        STANDARD_MOVE,
        "--move-delay",
        "0",
        "--out",
        early.to_str().unwrap(),
    ]);
    let (code, err) = fails(&["process", early.to_str().unwrap()]);
    assert!(code == 1 && err.contains("--rest-samples"), "{err}");
    let (code, err) = fails(&["process", g, "--method", "euler"]);
    assert!(code == 2 && err.contains("--method"), "{err}");
    let (code, err) = fails(&["process", g, "--rest-samples", "0"]);
    assert!(code == 2 && err.contains("--rest-samples"), "{err}");
    let (code, err) = fails(&["process", g, "--rest-samples", "1000"]);
    assert!(code == 1 && err.contains("good.csv"), "{err}");
}

#[test]
fn a_recording_replayed_gives_the_estimates_its_source_gave_the_engine() {
    // The modern DAS in motion (default sensor, noise) through an engine while every
    // sample is recorded; the recording replayed through a fresh engine with the same
    // configuration: the same estimates, bit for bit (shortest round-trip floats).
    use iar::das::Das;
    use iar::das::modern::{self, ModernDas};
    use iar::das::record::{Format, Writer};
    use iar::das::replay::ReplayDas;
    use iar::engine::{Compensation, Engine, EngineConfig};
    use iar::sensor::Qa2000Params;
    use iar::sensor::motion::Motion;
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("live.csv");
    let mut das = ModernDas::new(
        Box::new(Motion::Sinusoid {
            amplitude_g: 0.3,
            freq_hz: 7.0,
        }),
        Qa2000Params::default(),
        modern::analog_params(),
        9,
    )
    .unwrap();
    let rate = das.configure(2000.0).unwrap();
    das.start().unwrap();
    let cfg = EngineConfig {
        rate_hz: rate,
        compensation: Compensation {
            scale_factor: 1.001,
            bias_g: 0.0004,
            bias_rate_g_per_s: 1e-5,
        },
        ..EngineConfig::default()
    };
    let mut w = Writer::create(&path, Format::Csv, &das.info()).unwrap();
    let mut engine = Engine::new(cfg);
    let mut live = Vec::new();
    for _ in 0..4000 {
        let (s, e) = iar::process::step(&mut das, &mut engine, 0).unwrap();
        w.write(&s).unwrap();
        live.push(e);
    }
    w.finish().unwrap();
    let mut replay = ReplayDas::open(&path, None, 5.0).unwrap();
    let mut engine = Engine::new(cfg);
    let mut again = Vec::new();
    let run = iar::process::run(&mut replay, &mut engine, |_, e| again.push(*e));
    assert_eq!(run.end.kind, iar::das::DasErrorKind::EndOfRecording);
    assert_eq!(run.summary.samples, 4000);
    assert_eq!(live.len(), again.len());
    for (a, b) in live.iter().zip(&again) {
        assert_eq!(
            (
                a.sequence,
                a.position_in.to_bits(),
                a.velocity_in_s.to_bits(),
                a.state
            ),
            (
                b.sequence,
                b.position_in.to_bits(),
                b.velocity_in_s.to_bits(),
                b.state
            )
        );
    }
    assert!(live[3999].position_in.abs() > 1e-3);
}

#[test]
fn process_smooth_adds_the_smoothed_end_position_and_its_sigma() {
    // Three recordings of the standard move (ideal sensor). With --smooth each run
    // also goes through the Kalman filter and the RTS smoother; run 1 sets the
    // smoother's own scale factor, so its smoothed error is 0 by construction (to
    // the smoother's linearity in the scale factor). Without a position fix the
    // smoother cannot learn the scale factor, so its σ is at least the prior's
    // 500 ppm times the distance; every run's smoothed error lies within 2σ.
    let dir = tempfile::tempdir().unwrap();
    let files: Vec<PathBuf> = (1..=3)
        .map(|s| record_move(dir.path(), &format!("run{s}.csv"), s))
        .collect();
    let mut a = vec!["process"];
    a.extend(files.iter().map(|f| f.to_str().unwrap()));
    let plain: Vec<serde_json::Value> =
        serde_json::from_str(&ok(&[&a[..], &["--format", "json"]].concat())).unwrap();
    assert!(plain[0].get("smoothed_in").is_none());
    let rows: Vec<serde_json::Value> =
        serde_json::from_str(&ok(&[&a[..], &["--smooth", "--format", "json"]].concat())).unwrap();
    assert_eq!(rows.len(), 3);
    for (i, r) in rows.iter().enumerate() {
        let f = |k: &str| r[k].as_f64().unwrap();
        // The causal columns are the same with and without --smooth.
        assert_eq!(f("computed_in"), plain[i]["computed_in"].as_f64().unwrap());
        let (e, s) = (f("smoothed_error_in"), f("smoothed_sigma_in"));
        assert_eq!(e, f("smoothed_in") - f("encoder_in"));
        assert!(s >= 500e-6 * f("encoder_in"), "σ {s}");
        assert!(e.abs() <= 2.0 * s, "run {}: {e} vs σ {s}", i + 1);
        if i == 0 {
            assert!(e.abs() < 1e-6, "run 1 sets the scale factor: {e}");
        }
    }
    let text = ok(&[&a[..], &["--smooth"]].concat());
    assert!(text.contains("smoothed: error"), "{text}");
}
