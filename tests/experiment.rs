//! The experiments end to end: the six schemes' mathematics observed through the
//! virtual-time lab (table controller, modern DAS, engine, serial driver), and
//! `iarctl experiment run --virtual | list | show | export` through the CLI.
//!
//! The scheme tests use an ideal sensor with a known 500 µG bias on the modern
//! profile (16-bit, no converter noise), so each scheme's arithmetic shows in the
//! errors: what a wrong bias leaves, what each update removes, how the listing's
//! defects grow. Expected values are worked out here from the physics, not taken
//! from the code.

mod common;

use common::iarctl;

use iar::das::DasProfile;
use iar::engine::Compensation;
use iar::experiment::record::{Mode, RunRecord};
use iar::experiment::scheme::{SetPlan, run_set};
use iar::experiment::virtual_rig::VirtualRig;
use iar::lab::virtual_lab::{VirtualLab, VirtualLabConfig};
use iar::sensor::Qa2000Params;
use std::path::Path;
use std::process::{Command, Output};

const G: f64 = 386.4;
const RATE_HZ: f64 = 2000.0;
const BIAS_UG: f64 = 500.0;

/// The bias the modern profile's converter reports for 500 µG: 16 bits over ±5 V at
/// 2.5 V/G (2000 V/A × 1.25 mA/G), rounded to the nearest code.
fn quantised_bias_g() -> f64 {
    let lsb_v = 10.0 / 65536.0;
    let v = BIAS_UG * 1e-6 * 2.5;
    (v / lsb_v).round() * lsb_v / 2.5
}

/// The trapezoid twice from zero history over N samples of a constant a: the
/// velocity is a·(k + ½)·dt after sample k, so the position after N samples is
/// a·dt²/2·(N² − N + ½) (sum the trapezoids of that velocity).
fn trapezoid_position(a: f64, n: f64, dt: f64) -> f64 {
    a * dt * dt / 2.0 * (n * n - n + 0.5)
}

fn runs(scheme: u8, mode: Mode, n: u32, scale_factor: f64) -> Vec<RunRecord> {
    let lab = VirtualLab::new(&VirtualLabConfig {
        das: DasProfile::Modern,
        rate_hz: RATE_HZ,
        sensor: Qa2000Params {
            bias_ug: BIAS_UG,
            ..Qa2000Params::ideal()
        },
        ..VirtualLabConfig::default()
    })
    .unwrap();
    let mut rig = VirtualRig::new(lab, 200);
    let plan = SetPlan {
        scheme,
        mode,
        runs: n,
        trace: false,
        // The engine believes in no bias and in `scale_factor`.
        calibration: Some(Compensation {
            scale_factor,
            ..Compensation::default()
        }),
    };
    run_set(&mut rig, &plan, |_, _| Ok(())).unwrap().1
}

/// What a move's own measurement leaves on this ideal lab (the quantiser during the
/// move): well under this, in every scheme below that removes the bias.
const MOVE_TOLERANCE_IN: f64 = 2e-3;

#[test]
fn scheme_1_leaves_the_uncompensated_bias_as_its_closed_form() {
    let b = quantised_bias_g() * G;
    let n = 3.0 * RATE_HZ;
    let want = trapezoid_position(b, n, 1.0 / RATE_HZ);
    for r in runs(1, Mode::Correct, 2, 1.0) {
        // 0.849 in: the report's "bias is the dominant error" in one number.
        assert!(
            (r.err_in - want).abs() < 1e-3,
            "run {}: {} vs {want}",
            r.run,
            r.err_in
        );
        assert!(
            (r.velocity_error_in_s - b * 3.0).abs() < 1e-3,
            "{}",
            r.velocity_error_in_s
        );
        assert!(
            (r.actual_in - 3.579172).abs() < 3e-5,
            "encoder distance {}",
            r.actual_in
        );
    }
}

#[test]
fn scheme_2_zupts_remove_the_bias_before_each_move() {
    let rs = runs(2, Mode::Correct, 2, 1.0);
    for r in &rs {
        // Three standard moves.
        assert!(
            (r.actual_in - 3.0 * 3.579172).abs() < 1e-4,
            "{}",
            r.actual_in
        );
        assert!(
            r.err_in.abs() < MOVE_TOLERANCE_IN,
            "run {}: {}",
            r.run,
            r.err_in
        );
        assert!((r.b0_g - quantised_bias_g()).abs() < 1e-9, "{}", r.b0_g);
    }
}

#[test]
fn scheme_3_correct_recovers_a_constant_bias_from_one_round_trip() {
    // Run 1 integrates 8 s (3 + 2 + 3) with the whole bias: P = b·T²/2 (the table
    // returns to where it started), V = b·T. Eq. 14–15 then give B0 = −2V/T + 6P/T² =
    // b and B1 = 6V/T² − 12P/T³ = 0: run 2 starts compensated.
    let b = quantised_bias_g() * G;
    let rs = runs(3, Mode::Correct, 3, 1.0);
    let t = rs[0].elapsed_s;
    assert!((t - 8.0).abs() < 1e-9, "T = {t}");
    let want = trapezoid_position(b, t * RATE_HZ, 1.0 / RATE_HZ);
    assert!(
        (rs[0].err_in - want).abs() < 2e-3,
        "{} vs {want}",
        rs[0].err_in
    );
    assert!(
        rs[0].actual_in.abs() < 1e-4,
        "a round trip: {}",
        rs[0].actual_in
    );
    for r in &rs[1..] {
        assert!(
            r.err_in.abs() < MOVE_TOLERANCE_IN,
            "run {}: {}",
            r.run,
            r.err_in
        );
        assert!(r.b1_g_per_s.abs() < 1e-6, "B1 {}", r.b1_g_per_s);
    }
}

#[test]
fn scheme_3_as_the_listing_wrote_it_multiplies_the_bias_error_by_eleven_each_run() {
    // The listing: two restarted 3 s windows, vel_sum = 2·b·τ = 6b, err = 2·b·τ²/2 = 9b
    // (τ = 3 s), and bias −= (2·vel_sum/τ + 6·err/τ²) = 4b + 6b = 10b. The residual
    // goes from b to b + 10b = 11b; its B1 term, 6·vel_sum/τ² − 12·err/τ³ = 4b − 4b, is
    // zero. Each run's error is 11 times the last: why schemes 3–5 "provided no useful
    // results" (§8.2).
    let rs = runs(3, Mode::Compat1989, 3, 1.0);
    let b = quantised_bias_g() * G;
    assert!(
        (rs[0].err_in - 9.0 * b).abs() < 5e-3,
        "{} vs {}",
        rs[0].err_in,
        9.0 * b
    );
    for w in rs.windows(2) {
        let ratio = w[1].err_in / w[0].err_in;
        assert!((ratio - 11.0).abs() < 0.05, "ratio {ratio}");
    }
}

#[test]
fn scheme_5_correct_fixes_scale_factor_and_bias_in_one_run() {
    // The engine starts 5 % low on the scale factor and without the bias. Two forward
    // moves between two known bases: V = b·T gives the bias, and the position error
    // left after b·T²/2 is the scale factor's: β = true / (computed − V·T/2). The
    // ideal sensor's true scale factor is 1.
    let rs = runs(5, Mode::Correct, 2, 0.95);
    assert!(
        (rs[0].scale_factor - 1.0).abs() < 1e-3,
        "{}",
        rs[0].scale_factor
    );
    assert!(
        (rs[0].b0_g - quantised_bias_g()).abs() < 2e-6,
        "{}",
        rs[0].b0_g
    );
    assert!(rs[1].err_in.abs() < MOVE_TOLERANCE_IN, "{}", rs[1].err_in);
}

#[test]
fn scheme_6_m2_halves_the_scale_factor_error_each_run() {
    // K_new = (β·K + K)/2 with β = K_true/K: K_new − K_true = (K − K_true)/2. With the
    // bias ZUPTed out, each run's error (∝ K − K_true) halves; run 1 is −10 % of the
    // two moves' 7.158 in.
    let rs = runs(6, Mode::Correct, 4, 0.9);
    assert!(
        (rs[0].err_in + 0.1 * 2.0 * 3.579172).abs() < 5e-3,
        "{}",
        rs[0].err_in
    );
    for w in rs.windows(2) {
        let ratio = w[1].err_in / w[0].err_in;
        assert!((ratio - 0.5).abs() < 0.01, "ratio {ratio}");
    }
}

// ---- the CLI ----

fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "iarctl failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout.clone()).unwrap()
}

/// `iarctl … --format json` parsed.
fn json_of(args: &[&str]) -> serde_json::Value {
    let mut a = args.to_vec();
    a.extend(["--format", "json"]);
    serde_json::from_str(&ok(&iarctl(&a))).unwrap()
}

fn db_arg(dir: &Path) -> String {
    dir.join("e.sqlite").display().to_string()
}

#[test]
fn a_virtual_set_prints_json_that_adds_up_and_repeats_bit_for_bit() {
    let dir = tempfile::tempdir().unwrap();
    let db = db_arg(dir.path());
    let args = [
        "experiment",
        "run",
        "--virtual",
        "--scheme",
        "2",
        "--runs",
        "3",
        "--seed",
        "5",
        "--format",
        "json",
        "--db",
        &db,
    ];
    let a: serde_json::Value = serde_json::from_str(&ok(&iarctl(&args))).unwrap();
    let b: serde_json::Value = serde_json::from_str(&ok(&iarctl(&args))).unwrap();
    let runs = a["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 3);
    // The summary is the runs' mean, population σ and signed largest error, checked
    // through identities rather than the summary's own formulas: the population
    // variance is the mean squared pairwise difference, Σ_{i<j}(e_i − e_j)²/n² (no
    // mean in it; a sample σ would be n/(n − 1) = 1.5 times it), the second moment
    // about zero is σ² + mean², the mean has the sign of the errors' sum, and the
    // largest is one of the runs, at least as large as each in magnitude.
    let errs: Vec<f64> = runs.iter().map(|r| r["err_in"].as_f64().unwrap()).collect();
    let s = &a["summary"];
    let (mean, std, max) = (
        s["mean_in"].as_f64().unwrap(),
        s["std_in"].as_f64().unwrap(),
        s["max_err_in"].as_f64().unwrap(),
    );
    let mut pairs = 0.0;
    for i in 0..3 {
        for j in i + 1..3 {
            pairs += (errs[i] - errs[j]).powi(2);
        }
    }
    assert!(
        (std * std - pairs / 9.0).abs() < 1e-12,
        "σ² {} vs {}",
        std * std,
        pairs / 9.0
    );
    let second = errs.iter().map(|e| e * e).sum::<f64>() / 3.0;
    assert!((std * std + mean * mean - second).abs() < 1e-12);
    assert_eq!(mean.signum(), errs.iter().sum::<f64>().signum());
    assert!(errs.contains(&max), "{max} is not a run's error: {errs:?}");
    assert!(errs.iter().all(|e| e.abs() <= max.abs()));
    assert_eq!(s["scheme"], 2);
    assert_eq!(s["mode"], "correct");
    for r in runs {
        for k in [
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
        ] {
            assert!(r.get(k).is_some(), "row lacks {k}: {r}");
        }
        let (c, act, e) = (
            r["calc_in"].as_f64().unwrap(),
            r["actual_in"].as_f64().unwrap(),
            r["err_in"].as_f64().unwrap(),
        );
        assert!((c - act - e).abs() < 1e-12, "err = calc − actual");
        // Three standard moves on the encoder (whole counts of 1/64000 in).
        assert!((act - 3.0 * 3.579172).abs() < 1e-4, "{act}");
    }
    // One seed, one session: the same runs to the bit (the sets' ids differ).
    assert_eq!(a["runs"], b["runs"]);
    // Both sets are in the store.
    let list: serde_json::Value = json_of(&["experiment", "list", "--db", &db]);
    assert_eq!(list.as_array().unwrap().len(), 2, "{list}");
}

#[test]
fn the_appendix_e_log_and_the_other_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let db = db_arg(dir.path());
    let svg = dir.path().join("h.svg");
    let log = ok(&iarctl(&[
        "experiment",
        "run",
        "--virtual",
        "--scheme",
        "1",
        "--runs",
        "2",
        "--format",
        "log",
        "--db",
        &db,
        "--plot",
        svg.to_str().unwrap(),
        "--trace",
    ]));
    assert!(log.starts_with("\n\n\n\t\t\tSINGLE\n"), "{log:?}");
    let lines: Vec<&str> = log.lines().collect();
    // Title, then one `calc actual err` line per run: three %14.6g fields.
    let run_lines: Vec<&&str> = lines.iter().filter(|l| l.len() == 44).collect();
    assert_eq!(run_lines.len(), 2, "{log}");
    for l in run_lines {
        let f: Vec<f64> = l.split_whitespace().map(|x| x.parse().unwrap()).collect();
        assert_eq!(f.len(), 3);
        assert!((f[0] - f[1] - f[2]).abs() < 2e-5, "{l}");
    }
    for want in [
        "Mean Error =",
        "Max Error =",
        "Sampling rate = 300.03 (Hz)",
        "Filter bandwidth = 40 (Hz)",
        "A-to-D Range = 1 (Gs)",
        "Integration method = 1",
        "Number of runs = 2",
    ] {
        assert!(log.contains(want), "log lacks {want:?}: {log}");
    }
    assert!(std::fs::read_to_string(&svg).unwrap().contains("<svg"));
    // One run's inertial position against the encoder, from its stored trace.
    let trace_svg = dir.path().join("run2.svg");
    ok(&iarctl(&[
        "experiment",
        "show",
        "1",
        "--db",
        &db,
        "--run",
        "2",
        "--plot",
        trace_svg.to_str().unwrap(),
    ]));
    let t = std::fs::read_to_string(&trace_svg).unwrap();
    assert!(
        t.contains("<svg") && t.contains("encoder"),
        "{}",
        &t[..t.len().min(300)]
    );
    // show and export read the same set back.
    let csv = ok(&iarctl(&[
        "experiment",
        "show",
        "1",
        "--db",
        &db,
        "--format",
        "csv",
    ]));
    assert_eq!(csv.lines().count(), 3, "{csv}");
    assert!(csv.starts_with("run,calc_in,actual_in,err_in"));
    let out = dir.path().join("set1.log");
    ok(&iarctl(&[
        "experiment",
        "export",
        "1",
        "--db",
        &db,
        "--out",
        out.to_str().unwrap(),
    ]));
    assert_eq!(std::fs::read_to_string(&out).unwrap(), log);
}

#[test]
fn bad_experiment_input_is_refused_with_the_flag_named() {
    let dir = tempfile::tempdir().unwrap();
    let db = db_arg(dir.path());
    for (args, want) in [
        (
            vec![
                "experiment",
                "run",
                "--virtual",
                "--scheme",
                "7",
                "--db",
                &db,
            ],
            "--scheme",
        ),
        (
            vec![
                "experiment",
                "run",
                "--virtual",
                "--scheme",
                "1",
                "--runs",
                "0",
                "--db",
                &db,
            ],
            "--runs",
        ),
        (
            vec![
                "experiment",
                "run",
                "--virtual",
                "--scheme",
                "1",
                "--format",
                "xml",
                "--db",
                &db,
            ],
            "xml",
        ),
        (
            vec![
                "experiment",
                "run",
                "--virtual",
                "--scheme",
                "1",
                "--rate",
                "10",
                "--db",
                &db,
            ],
            "--rate",
        ),
        (
            vec![
                "experiment",
                "run",
                "--virtual",
                "--scheme",
                "1",
                "--mode",
                "1989",
                "--db",
                &db,
            ],
            "--mode",
        ),
    ] {
        let out = iarctl(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(want), "{args:?}: {err}");
    }
    // Nothing ran, so nothing was stored; an unknown set is named.
    ok(&iarctl(&[
        "experiment",
        "run",
        "--virtual",
        "--scheme",
        "1",
        "--runs",
        "1",
        "--db",
        &db,
    ]));
    let out = iarctl(&["experiment", "show", "42", "--db", &db]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("42"));
}

#[test]
fn kill_9_mid_set_keeps_every_committed_run_and_marks_the_set_interrupted() {
    let dir = tempfile::tempdir().unwrap();
    let db = db_arg(dir.path());
    let mut child = Command::new(env!("CARGO_BIN_EXE_iarctl"))
        .args([
            "experiment",
            "run",
            "--virtual",
            "--scheme",
            "1",
            "--runs",
            "10000",
            "--db",
            &db,
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    // Wait (bounded) until a few runs are committed, reading with SQLite directly.
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    loop {
        let n: i64 = rusqlite::Connection::open_with_flags(
            dir.path().join("e.sqlite"),
            rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY,
        )
        .and_then(|c| c.query_row("SELECT COUNT(*) FROM runs", [], |r| r.get(0)))
        .unwrap_or(0);
        if n >= 3 {
            break;
        }
        assert!(std::time::Instant::now() < deadline, "no runs committed");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    let list: serde_json::Value = json_of(&["experiment", "list", "--db", &db]);
    let set = &list[0];
    assert_eq!(set["status"], "interrupted", "{set}");
    let done = set["runs_done"].as_u64().unwrap();
    assert!(done >= 3, "{set}");
    let shown: serde_json::Value = json_of(&["experiment", "show", "1", "--db", &db]);
    let runs = shown["runs"].as_array().unwrap();
    assert_eq!(runs.len() as u64, done);
    for (i, r) in runs.iter().enumerate() {
        assert_eq!(r["run"].as_u64().unwrap(), i as u64 + 1);
    }
    let ok_check: String = rusqlite::Connection::open(dir.path().join("e.sqlite"))
        .unwrap()
        .query_row("PRAGMA integrity_check", [], |r| r.get(0))
        .unwrap();
    assert_eq!(ok_check, "ok");
}

/// The AD1170 pair at 200 Hz, right after the per-run stop–SCAL–restart: the move
/// must start after the integration has (the listing sends it one character per
/// sample pair). Commanded before the first conversion, its first milliseconds of
/// acceleration fell before the first window: the standard move (96.5 in/s²) ended
/// at −0.14 in/s — ≈1.4 ms of its acceleration never integrated. With an ideal sensor
/// what remains is the converters' noise: ≈56 µG per sample (Fig. 4 at T(int) 6 ms,
/// 12 ppm of 10 V pk-pk / 2·1.96 … well under 0.01 in/s over 3 s at 200 Hz).
#[test]
fn a_window_after_the_runs_scal_integrates_the_whole_move() {
    let lab = VirtualLab::new(&VirtualLabConfig {
        rate_hz: 200.0,
        sensor: Qa2000Params::ideal(),
        ..VirtualLabConfig::default()
    })
    .unwrap();
    let mut rig = VirtualRig::new(lab, 200);
    let plan = SetPlan {
        scheme: 1,
        mode: Mode::Correct,
        runs: 3,
        trace: false,
        calibration: None,
    };
    let (_, rs) = run_set(&mut rig, &plan, |_, _| Ok(())).unwrap();
    for r in rs {
        assert!(
            r.velocity_error_in_s.abs() < 0.01,
            "run {}: V = {}",
            r.run,
            r.velocity_error_in_s
        );
        assert!(r.err_in.abs() < 0.01, "run {}: err = {}", r.run, r.err_in);
    }
}

/// 50 virtual runs of scheme 6 under each causal estimator: every run carries the σ
/// the engine reported, and the summary's `within_2sigma` is the share of runs with
/// |err| ≤ 2σ recomputed here from the rows. The share itself is reported, not
/// asserted to a band: with the random-walk bias model and the windows in
/// quadrature it is not yet in 90–98 % for every scheme (README, *Honest
/// uncertainty*), and no factor is tuned to make it so.
#[test]
fn kalman_and_formula_sets_report_sigma_and_the_share_within_2_sigma() {
    let dir = tempfile::tempdir().unwrap();
    let db = db_arg(dir.path());
    for est in ["formula", "kalman"] {
        let v = json_of(&[
            "experiment",
            "run",
            "--virtual",
            "--scheme",
            "6",
            "--runs",
            "50",
            "--seed",
            "3",
            "--estimator",
            est,
            "--db",
            &db,
        ]);
        let runs = v["runs"].as_array().unwrap();
        assert_eq!(runs.len(), 50);
        let mut inside = 0;
        for r in runs {
            let sigma = r["sigma_in"].as_f64().unwrap();
            // Two 3 s windows after ZUPTs: at least the white floor's
            // √(2·q_a·T³/3) = 1.18e-3·3·√2 = 5.0 mil, and far under the move.
            assert!(sigma > 0.005 && sigma < 0.5, "{est}: σ = {sigma}");
            if r["err_in"].as_f64().unwrap().abs() <= 2.0 * sigma {
                inside += 1;
            }
        }
        let share = v["summary"]["within_2sigma"].as_f64().unwrap();
        assert_eq!(share, f64::from(inside) / 50.0, "{est}");
    }
    // An estimator that does not exist is named. (Without --virtual the estimator
    // goes to the daemon, which runs its own or smooths it: tests/daemon.rs.)
    let out = iarctl(&[
        "experiment",
        "run",
        "--virtual",
        "--scheme",
        "1",
        "--estimator",
        "magic",
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--estimator"));
}

/// A smoother set end to end: every run carries its smoothed distance, error and σ
/// beside the causal ones (err = calc − actual for both), the summary's smoothed
/// figures are the rows' own statistics recomputed here, the set records its
/// estimator, and `experiment show` reads the same values back from the store. The
/// smoothed σ is below the causal σ on every run (RTS: P_k|N ≤ P_k|k, and the
/// smoother's pass has more measurements), and so is the spread of the errors.
#[test]
fn a_smoother_set_stores_the_smoothed_values_beside_the_causal_ones() {
    let dir = tempfile::tempdir().unwrap();
    let db = db_arg(dir.path());
    let v = json_of(&[
        "experiment",
        "run",
        "--virtual",
        "--scheme",
        "2",
        "--runs",
        "12",
        "--seed",
        "4",
        "--estimator",
        "smoother",
        "--db",
        &db,
    ]);
    assert_eq!(v["set"]["estimator"], "smoother");
    let runs = v["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 12);
    let f = |r: &serde_json::Value, k: &str| r[k].as_f64().unwrap();
    let (mut errs, mut causal) = (Vec::new(), Vec::new());
    let mut inside = 0;
    for r in runs {
        let (sc, se, ss) = (
            f(r, "smoothed_calc_in"),
            f(r, "smoothed_err_in"),
            f(r, "smoothed_sigma_in"),
        );
        assert_eq!(se, sc - f(r, "actual_in"));
        assert!(
            ss > 0.0 && ss < f(r, "sigma_in"),
            "σ_s {ss} vs σ {}",
            f(r, "sigma_in")
        );
        if se.abs() <= 2.0 * ss {
            inside += 1;
        }
        errs.push(se);
        causal.push(f(r, "err_in"));
    }
    let stats = |e: &[f64]| {
        let m = e.iter().sum::<f64>() / e.len() as f64;
        let s = (e.iter().map(|x| (x - m).powi(2)).sum::<f64>() / e.len() as f64).sqrt();
        (m, s)
    };
    let (m, s) = stats(&errs);
    let sum = &v["summary"];
    assert!((f(sum, "smoothed_mean_in") - m).abs() < 1e-15);
    assert!((f(sum, "smoothed_std_in") - s).abs() < 1e-15);
    assert_eq!(f(sum, "smoothed_within_2sigma"), f64::from(inside) / 12.0);
    assert!(
        s < stats(&causal).1,
        "smoothed σ {s} vs causal {}",
        stats(&causal).1
    );
    // Read back from the store: the same values, bit for bit.
    let id = v["set"]["id"].as_i64().unwrap().to_string();
    let back = json_of(&["experiment", "show", &id, "--db", &db]);
    assert_eq!(back["set"]["estimator"], "smoother");
    for (a, b) in runs.iter().zip(back["runs"].as_array().unwrap()) {
        for k in [
            "smoothed_calc_in",
            "smoothed_err_in",
            "smoothed_sigma_in",
            "err_in",
        ] {
            assert_eq!(f(a, k).to_bits(), f(b, k).to_bits(), "{k}");
        }
    }
    // A causal set has no smoothed values and records its estimator too.
    let k = json_of(&[
        "experiment",
        "run",
        "--virtual",
        "--scheme",
        "1",
        "--runs",
        "1",
        "--estimator",
        "kalman",
        "--db",
        &db,
    ]);
    assert_eq!(k["set"]["estimator"], "kalman");
    assert!(k["runs"][0]["smoothed_err_in"].is_null());
    assert!(k["summary"]["smoothed_mean_in"].is_null());
}

/// One power-up of the virtual lab from `seed` (its own calibration) and one run of
/// `scheme` under `estimator`, smoothed if asked.
fn one_power_up(
    seed: u64,
    scheme: u8,
    estimator: iar::engine::Estimator,
    smoothing: bool,
) -> Vec<iar::experiment::record::RunRecord> {
    let mut cfg = VirtualLabConfig {
        seed,
        ..VirtualLabConfig::default()
    };
    cfg.engine = iar::engine::EngineConfig {
        estimator,
        ..cfg.engine
    };
    let mut rig = VirtualRig::new(VirtualLab::new(&cfg).unwrap(), 200);
    rig.set_smoothing(smoothing).unwrap();
    let plan = SetPlan {
        scheme,
        mode: Mode::Correct,
        runs: 1,
        trace: false,
        calibration: None,
    };
    run_set(&mut rig, &plan, |_, _| Ok(())).unwrap().1
}

/// Honest σ (issue 11 item 2), where the criterion means what it says: 50
/// independent power-ups (seeds 1..=50, each its own calibration and one run), so
/// the 50 errors share nothing. With an honest σ each run is inside ±2σ with
/// probability 0.954 (Gaussian), so the count of 50 is Binomial(50, 0.954): mean
/// 47.7, σ 1.48, and 3σ puts the share in [0.86, 1.0]; and the mean of (err/σ)² is
/// χ²₅₀/50 (mean 1, σ √(2/50) = 0.2), so 3σ puts the rms of err/σ in
/// [√0.4, √1.6] = [0.63, 1.26] — an σ twice too wide (0.5) or too narrow (2) fails.
/// Every scheme under both estimators (scheme 4 runs scheme 3's first run; README,
/// *Honest uncertainty*, for one 50-run set, whose runs share the set's calibration).
/// Schemes 1, 3 and 5 under Kalman depend on the run's SCAL being told to the engine
/// as the pause of the sample clock it is (they were at 0.86 without).
#[test]
fn independent_power_ups_land_within_2_sigma_as_an_honest_sigma_must() {
    use iar::engine::Estimator;
    for (scheme, est) in [
        (1, Estimator::Kalman),
        (2, Estimator::Kalman),
        (3, Estimator::Kalman),
        (5, Estimator::Kalman),
        (6, Estimator::Kalman),
        (1, Estimator::Formula),
        (2, Estimator::Formula),
        (3, Estimator::Formula),
        (5, Estimator::Formula),
        (6, Estimator::Formula),
    ] {
        let runs: Vec<_> = (1..=50)
            .flat_map(|seed| one_power_up(seed, scheme, est, false))
            .collect();
        let inside = runs
            .iter()
            .filter(|r| r.err_in.abs() <= 2.0 * r.sigma_in)
            .count();
        let share = inside as f64 / 50.0;
        let z_rms = (runs
            .iter()
            .map(|r| (r.err_in / r.sigma_in).powi(2))
            .sum::<f64>()
            / 50.0)
            .sqrt();
        assert!(
            (0.86..=1.0).contains(&share) && (0.63..=1.26).contains(&z_rms),
            "scheme {scheme} {est:?}: {share} within 2σ, rms err/σ {z_rms}"
        );
    }
}

/// The smoother's σ by the same criterion and the same bands (see above): 50
/// independent power-ups of schemes 1, 2 and 6 under the Kalman filter, each run
/// smoothed (RTS over the forward pass); its smoothed error against its smoothed σ.
#[test]
fn independent_power_ups_smoothed_land_within_2_sigma_too() {
    use iar::engine::Estimator;
    for scheme in [1, 2, 6] {
        let mut z = Vec::new();
        for seed in 1..=50 {
            for r in one_power_up(seed, scheme, Estimator::Kalman, true) {
                assert!(
                    r.smoothed_err_in.is_finite() && r.smoothed_sigma_in > 0.0,
                    "scheme {scheme} seed {seed}: not smoothed"
                );
                z.push(r.smoothed_err_in / r.smoothed_sigma_in);
            }
        }
        assert_eq!(z.len(), 50);
        let share = z.iter().filter(|x| x.abs() <= 2.0).count() as f64 / 50.0;
        let rms = (z.iter().map(|x| x * x).sum::<f64>() / 50.0).sqrt();
        assert!(
            (0.86..=1.0).contains(&share) && (0.63..=1.26).contains(&rms),
            "scheme {scheme} smoothed: {share} within 2σ, rms err/σ {rms}"
        );
    }
}

/// The zero-velocity detector against the table's moving bit (issue 11 item 4), end
/// to end: `iarctl experiment run --virtual --format json` gives each run its counts
/// and the summary their sums. Expected, from the scheme's timing at 300.03 Hz: a
/// scheme 2 run after the first is 8 s of settling (2400 samples), three ZUPTs of
/// 200, three 3 s windows (900 each) and two 2 s waits (600 each): 6900 samples,
/// each counted once; the first also holds the set-up calibration, 6 s + 200 + 4 s
/// (3200). Each run has four moves (A5. back, three standard moves), and each move
/// a coast at 10 in/s of 0.2545 s (2.545 in of 3.58 at 10 in/s after 0.1035 s of
/// 0.25 G each way), 76 samples, which the energy test reads as rest once its 30-sample
/// window has no acceleration left (less the 40 Hz filter's tail, ≤ 26 samples): at
/// least 20 false rests per move. And after each stop the window still holds the
/// deceleration for 29 samples: at least 29 missed rests per move.
#[test]
fn a_virtual_set_counts_the_zero_velocity_detector_against_the_moving_bit() {
    let dir = tempfile::tempdir().unwrap();
    let db = db_arg(dir.path());
    let v = json_of(&[
        "experiment",
        "run",
        "--virtual",
        "--scheme",
        "2",
        "--runs",
        "3",
        "--db",
        &db,
    ]);
    let runs = v["runs"].as_array().unwrap();
    let (mut sum_a, mut sum_f, mut sum_m) = (0, 0, 0);
    for (i, r) in runs.iter().enumerate() {
        let n = |k: &str| r["zv"][k].as_u64().unwrap();
        let (a, f, m) = (n("agree"), n("false_rest"), n("missed_rest"));
        let want = if i == 0 { 6900 + 3200 } else { 6900 };
        assert_eq!(a + f + m, want, "run {}", i + 1);
        assert!(f >= 4 * 20, "run {}: {f} false rests", i + 1);
        assert!(m >= 4 * 29, "run {}: {m} missed rests", i + 1);
        (sum_a, sum_f, sum_m) = (sum_a + a, sum_f + f, sum_m + m);
    }
    let s = &v["summary"]["zv"];
    assert_eq!(s["agree"].as_u64(), Some(sum_a));
    assert_eq!(s["false_rest"].as_u64(), Some(sum_f));
    assert_eq!(s["missed_rest"].as_u64(), Some(sum_m));
    // Stored: `experiment show` reads the same counts back.
    let id = v["set"]["id"].as_i64().unwrap().to_string();
    let shown = json_of(&["experiment", "show", &id, "--db", &db]);
    assert_eq!(shown["summary"]["zv"], v["summary"]["zv"]);
}

/// A rig that keeps the calibration window's end (the σ the engine reported and the
/// window's computed distance) for the fix that follows it.
struct CalibrationProbe {
    rig: VirtualRig,
    last: iar::experiment::scheme::Window,
    /// (error against the encoder, σ) of each calibration window.
    windows: Vec<(f64, f64)>,
}

impl iar::experiment::scheme::Rig for CalibrationProbe {
    fn rate_hz(&self) -> f64 {
        self.rig.rate_hz()
    }
    fn zupt_samples(&self) -> u32 {
        self.rig.zupt_samples()
    }
    fn command_table(&mut self, text: &str) -> Result<(), iar::experiment::scheme::RigError> {
        self.rig.command_table(text)
    }
    fn wait_samples(&mut self, n: u64) -> Result<(), iar::experiment::scheme::RigError> {
        self.rig.wait_samples(n)
    }
    fn self_calibrate(&mut self) -> Result<(), iar::experiment::scheme::RigError> {
        self.rig.self_calibrate()
    }
    fn read_position_in(&mut self) -> Result<f64, iar::experiment::scheme::RigError> {
        self.rig.read_position_in()
    }
    fn zupt(&mut self, samples: u32) -> Result<f64, iar::experiment::scheme::RigError> {
        self.rig.zupt(samples)
    }
    fn start_window(
        &mut self,
        comp: Compensation,
        listing_time: bool,
    ) -> Result<(), iar::experiment::scheme::RigError> {
        self.rig.start_window(comp, listing_time)
    }
    fn integrate(
        &mut self,
        n: u64,
        commands: Option<&str>,
        on_sample: iar::experiment::scheme::OnSample<'_>,
    ) -> Result<iar::experiment::scheme::Window, iar::experiment::scheme::RigError> {
        self.last = self.rig.integrate(n, commands, on_sample)?;
        Ok(self.last)
    }
    fn fix_position(
        &mut self,
        window_position_in: f64,
        scale_gain: f64,
    ) -> Result<(), iar::experiment::scheme::RigError> {
        self.windows.push((
            self.last.position_in - window_position_in,
            self.last.position_sigma_in,
        ));
        self.rig.fix_position(window_position_in, scale_gain)
    }
}

/// Issue 11's "first calibration after power-up is off" (rms 0.025 in against σ
/// 0.020 over seeds 1–40), looked at over 100 independent power-ups: calibrate_QA2000's
/// window error against the σ the engine reports for it, each power-up its own draw of
/// every error source, so the 100 errors share nothing. The same bands as the honest-σ
/// test, for 100: the count within ±2σ is Binomial(100, 0.954), mean 95.4, σ 2.09, so
/// 3σ puts the share in [0.89, 1.0]; the mean of (err/σ)² is χ²₁₀₀/100 (σ 0.141), so
/// 3σ puts rms(err/σ) in [√0.576, √1.424] = [0.76, 1.19]. (Seeds 1–40 hold seed 3's
/// −0.074 in, 4.1σ: the sensor's Gauss–Markov bias, rebuilt from the sensor model
/// with the seed, falls 19 µG from the ZUPT's second to the window's last (2.6σ of a
/// 4 s change, 7.2 µG), and the white floors' one-second mean is −11 µG (2.8σ of
/// 4.0 µG) as the window begins: two in-model excursions together; README.)
#[test]
fn the_first_calibration_after_power_up_reports_an_honest_sigma() {
    use iar::engine::{EngineConfig, Estimator};
    for est in [Estimator::Kalman, Estimator::Formula] {
        let mut z = Vec::new();
        for seed in 1..=100 {
            let mut cfg = VirtualLabConfig {
                seed,
                ..VirtualLabConfig::default()
            };
            cfg.engine = EngineConfig {
                estimator: est,
                ..cfg.engine
            };
            let mut probe = CalibrationProbe {
                rig: VirtualRig::new(VirtualLab::new(&cfg).unwrap(), 200),
                last: Default::default(),
                windows: Vec::new(),
            };
            iar::experiment::scheme::calibrate(&mut probe).unwrap();
            let [(err, sigma)] = probe.windows[..] else {
                panic!("one fix per calibration: {:?}", probe.windows)
            };
            assert!(
                sigma > 0.0 && err.is_finite(),
                "seed {seed}: {err} ± {sigma}"
            );
            z.push(err / sigma);
        }
        let share = z.iter().filter(|x| x.abs() <= 2.0).count() as f64 / 100.0;
        let rms = (z.iter().map(|x| x * x).sum::<f64>() / 100.0).sqrt();
        assert!(
            (0.89..=1.0).contains(&share) && (0.76..=1.19).contains(&rms),
            "{est:?}: {share} within 2σ, rms err/σ {rms}"
        );
    }
}

// ---- Short gaps bridged honestly (issue 18 item 2) ----

/// What the rig saw of one sample: its DAS read, the estimate, the table's true
/// velocity and acceleration.
#[derive(Clone, Copy)]
struct Seen {
    read: u64,
    est: iar::engine::Estimate,
    v_in_s: f64,
    a_in_s2: f64,
}

/// One power-up of the AD1170 lab from `seed` (its own calibration) and one scheme 1
/// run, the DAS reads in `lose` lost before the engine sees them; the run and every
/// sample the rig stepped.
fn power_up_losing(seed: u64, lose: &[u64]) -> (RunRecord, Vec<Seen>) {
    use std::cell::RefCell;
    use std::rc::Rc;
    let cfg = VirtualLabConfig {
        seed,
        ..VirtualLabConfig::default()
    };
    let mut rig = VirtualRig::new(VirtualLab::new(&cfg).unwrap(), 200);
    let log = Rc::new(RefCell::new(Vec::new()));
    let sink = log.clone();
    rig.observe(Box::new(move |read, e, t| {
        sink.borrow_mut().push(Seen {
            read,
            est: *e,
            v_in_s: t.velocity_in_s,
            a_in_s2: t.accel_in_s2,
        })
    }));
    rig.lab().lose(lose.iter().copied());
    let plan = SetPlan {
        scheme: 1,
        mode: Mode::Correct,
        runs: 1,
        trace: false,
        calibration: None,
    };
    let mut runs = run_set(&mut rig, &plan, |_, _| Ok(())).unwrap().1;
    drop(rig);
    let seen = log.borrow().clone();
    (runs.remove(0), seen)
}

/// The run's integration window in DAS reads: from the sample that carries its
/// Reset (the last one of the session) for the window's 900 samples (3 s at
/// 300.03 Hz, even).
fn run_window(seen: &[Seen]) -> std::ops::Range<u64> {
    let w0 = seen
        .iter()
        .rev()
        .find(|s| matches!(s.est.event, Some(iar::engine::Event::Reset { .. })))
        .expect("a window")
        .read;
    w0..w0 + 900
}

/// What a loss of read `k` may change in a bridged scheme 1 run's error beyond the
/// σ it widened: the lost sample's own deviation from what replaced it (at rest the
/// window's mean: at most 3σ of the report's 75 µG behind the 40 Hz filter), carried
/// as a velocity error of dt·3σ_n for the rest of the window (`window.end − k`
/// samples), where the window's end position is the measurement.
fn rest_allowance_in(k: u64, window: &std::ops::Range<u64>) -> f64 {
    let dt = 1.0 / 300.03;
    let sigma_n = 75e-6 * G;
    3.0 * sigma_n * dt * ((window.end - k) as f64 * dt)
}

/// Losses at chosen instants of a scheme 1 window (AD1170 lab, 300 Hz, 40 Hz
/// filter): at rest after the move, at the signal's sharpest bend (the filter's
/// response to the move's first acceleration step: the largest second difference of
/// the measured acceleration, where the bridge's bound is met), and mid-coast. Each
/// run is kept (1 lost, 1 bridged; it used to be thrown away and run again), and its
/// error differs from the same seed's without the loss by no more than the σ the
/// bridge added (√(σ² − σ₀²), the bound as a 1-σ) plus the lost sample's own noise
/// (see `rest_allowance_in`). At rest the bridge adds no variance (the window's
/// mean stands in, propagated as a received sample); moving it adds the bound's.
#[test]
fn a_lost_sample_at_rest_at_the_sharpest_bend_or_mid_coast_is_bridged_within_its_sigma() {
    let seed = 11;
    let (full, seen) = power_up_losing(seed, &[]);
    assert_eq!((full.lost_samples, full.bridged_samples), (0, 0));
    let w = run_window(&seen);
    let win: Vec<&Seen> = seen.iter().filter(|s| w.contains(&s.read)).collect();
    assert_eq!(win.len(), 900);
    let moving: Vec<&&Seen> = win
        .iter()
        .filter(|s| s.v_in_s != 0.0 || s.a_in_s2 != 0.0)
        .collect();
    let (m0, m1) = (moving[0].read, moving.last().unwrap().read);
    let at_rest = m1 + 150;
    let bend = win
        .windows(3)
        .filter(|t| t[1].read < (m0 + m1) / 2)
        .max_by(|a, b| {
            let d2 = |t: &[&Seen]| {
                (t[0].est.accel_in_s2 - 2.0 * t[1].est.accel_in_s2 + t[2].est.accel_in_s2).abs()
            };
            d2(a).total_cmp(&d2(b))
        })
        .unwrap()[1]
        .read;
    let coast: Vec<u64> = win
        .iter()
        .filter(|s| s.a_in_s2 == 0.0 && s.v_in_s != 0.0)
        .map(|s| s.read)
        .collect();
    let mid_coast = coast[coast.len() / 2];
    assert!(w.contains(&at_rest) && m0 < bend && bend < mid_coast && mid_coast < m1);
    for (name, k, moved) in [
        ("at rest", at_rest, false),
        ("sharpest bend", bend, true),
        ("mid-coast", mid_coast, true),
    ] {
        let (r, _) = power_up_losing(seed, &[k]);
        assert_eq!(
            (r.lost_samples, r.bridged_samples),
            (1, 1),
            "{name}: the run is kept with its loss bridged"
        );
        let added_var = r.sigma_in.powi(2) - full.sigma_in.powi(2);
        let d = (r.err_in - full.err_in).abs();
        let allowed = added_var.max(0.0).sqrt() + rest_allowance_in(k, &w);
        eprintln!(
            "{name} (read {k}): error {:.6} in against {:.6} without the loss, σ {:.6} → {:.6} in, |Δ| {d:.2e} ≤ {allowed:.2e}",
            r.err_in, full.err_in, full.sigma_in, r.sigma_in
        );
        assert!(
            d <= allowed,
            "{name}: the error moved {d} in, allowed {allowed}"
        );
        if moved {
            assert!(added_var > 0.0, "{name}: σ not widened");
        } else {
            // Nothing but the filter's Φ, which depends on the acceleration through
            // the scale-factor state (the window's mean for the lost sample).
            assert!(
                (r.sigma_in / full.sigma_in - 1.0).abs() < 1e-5,
                "{name}: a rest bridge costs nothing"
            );
        }
    }
}

/// Fifty power-ups (seeds 1..=50), each one scheme 1 run that loses 1–3 reads at
/// random inside its window (splitmix64 from the seed): every run kept with all its
/// losses bridged, each within its widened σ of the same seed without the losses
/// (as above), and the set's σ still honest. With an honest σ each error is inside
/// ±2σ with probability p = 0.9545, so the count of 50 is Binomial(50, p): the band
/// holding all but ≤ 0.5 % on each side is computed here from its CDF ([43, 50], i.e.
/// 86–100 %: at n = 50 an honest σ puts all 50 inside 9.7 % of the time, so no
/// upper cut below 100 % is derivable — the 90–98 % is the ±1.5σ region). A σ
/// too wide shows in the rms of err/σ instead: χ²₅₀/50 has σ √(2/50), so 3σ puts
/// it in [√0.4, √1.6] = [0.63, 1.26] (the bridge's bound is a worst case, so runs
/// that lost a moving sample pull it down; it must not fall out).
#[test]
fn fifty_runs_with_random_losses_are_all_kept_and_their_sigma_stays_honest() {
    let splitmix = |x: &mut u64| {
        *x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = *x;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    let (mut inside, mut z2, mut moving_losses, mut lost_total) = (0u32, 0.0, 0u64, 0u64);
    for seed in 1..=50u64 {
        let (full, seen) = power_up_losing(seed, &[]);
        let w = run_window(&seen);
        let mut x = seed;
        let n = 1 + splitmix(&mut x) % 3;
        let mut lose = std::collections::BTreeSet::new();
        while lose.len() < n as usize {
            lose.insert(w.start + splitmix(&mut x) % 900);
        }
        let lose: Vec<u64> = lose.into_iter().collect();
        moving_losses += lose
            .iter()
            .filter(|&&k| {
                seen.iter()
                    .find(|s| s.read == k)
                    .is_some_and(|s| s.v_in_s != 0.0 || s.a_in_s2 != 0.0)
            })
            .count() as u64;
        let (r, _) = power_up_losing(seed, &lose);
        assert_eq!(
            (r.lost_samples, r.bridged_samples),
            (n, n),
            "seed {seed}: losses {lose:?}"
        );
        lost_total += n;
        let added_var = r.sigma_in.powi(2) - full.sigma_in.powi(2);
        let allowed =
            added_var.max(0.0).sqrt() + lose.iter().map(|&k| rest_allowance_in(k, &w)).sum::<f64>();
        let d = (r.err_in - full.err_in).abs();
        assert!(
            d <= allowed,
            "seed {seed}, losses {lose:?}: the error moved {d} in, allowed {allowed}"
        );
        if r.err_in.abs() <= 2.0 * r.sigma_in {
            inside += 1;
        }
        z2 += (r.err_in / r.sigma_in).powi(2);
    }
    // Binomial(50, p) CDF, and the band it gives.
    let p = 0.9545_f64;
    let pmf = |k: u32| -> f64 {
        let ln_choose: f64 = (1..=k).map(|i| ((50 - k + i) as f64 / i as f64).ln()).sum();
        (ln_choose + k as f64 * p.ln() + (50 - k) as f64 * (1.0 - p).ln()).exp()
    };
    let below = |k: u32| -> f64 { (0..k).map(pmf).sum() };
    let lo = (0..=50).rev().find(|&k| below(k) <= 0.005).unwrap();
    let hi = (0..=50)
        .find(|&k| ((k + 1)..=50).map(pmf).sum::<f64>() <= 0.005)
        .unwrap();
    let rms = (z2 / 50.0).sqrt();
    eprintln!(
        "{lost_total} samples lost in 50 runs ({moving_losses} while moving), all bridged; {inside}/50 within 2σ (band [{lo}, {hi}]), rms err/σ {rms:.3}"
    );
    assert_eq!((lo, hi), (43, 50), "the band derived above");
    assert!(
        (lo..=hi).contains(&inside) && (0.63..=1.26).contains(&rms),
        "{inside}/50 within 2σ, rms err/σ {rms}"
    );
    assert!(moving_losses > 0, "no loss fell in the move");
}

// ---- bit-identical virtual sessions (issue 20) ----

/// Every virtual session the CLI runs — the six schemes, the three estimators, the
/// 1989 mode, both DAS profiles, a recording with a move, its replay and offline
/// processing, Table 10 and an Allan deviation — must give the same bytes as on the
/// commit the digests were recorded on (`tests/golden/virtual_sessions.txt`), before
/// the restructuring of issue 20. A change to any computed number, any sample of a
/// recording or any column fails here, and names the session.
#[test]
fn virtual_sessions_stay_bit_identical_for_a_seed() {
    let dir = tempfile::tempdir().unwrap();
    let run = |args: &[&str]| -> Vec<u8> {
        let out = Command::new(env!("CARGO_BIN_EXE_iarctl"))
            .args(args)
            .current_dir(dir.path())
            .output()
            .expect("running iarctl");
        assert!(
            out.status.success(),
            "iarctl {args:?}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        out.stdout
    };
    // A recording's header carries its wall-clock start time: everything else counts.
    let recording = |file: &str| -> Vec<u8> {
        let text = std::fs::read_to_string(dir.path().join(file)).unwrap();
        let kept: Vec<&str> = text
            .lines()
            .filter(|l| !l.starts_with("# start_time:"))
            .collect();
        assert!(
            kept.len() + 1 == text.lines().count(),
            "{file} has one start time"
        );
        kept.join("\n").into_bytes()
    };
    let mut db = 0;
    let mut set = |name: &str, extra: &[&str]| {
        db += 1;
        let db_path = format!("s{db}.sqlite");
        let mut args = vec!["experiment", "run", "--virtual", "--format", "csv", "--db"];
        args.push(&db_path);
        args.extend_from_slice(extra);
        let out = run(&args);
        common::check_golden(name, &out);
    };
    for s in ["1", "2", "3", "4", "5", "6"] {
        set(
            &format!("experiment_scheme{s}_formula"),
            &["--scheme", s, "--runs", "2", "--seed", "11"],
        );
    }
    for s in ["1", "2", "6"] {
        set(
            &format!("experiment_scheme{s}_smoother"),
            &[
                "--scheme",
                s,
                "--runs",
                "2",
                "--seed",
                "12",
                "--estimator",
                "smoother",
            ],
        );
    }
    set(
        "experiment_scheme2_compat1989",
        &[
            "--scheme",
            "2",
            "--runs",
            "2",
            "--seed",
            "13",
            "--mode",
            "compat-1989",
        ],
    );
    set(
        "experiment_scheme1_modern_kalman",
        &[
            "--scheme",
            "1",
            "--runs",
            "1",
            "--seed",
            "14",
            "--das",
            "modern",
            "--estimator",
            "kalman",
            "--rate",
            "5000",
        ],
    );
    let std_move = common::STANDARD_MOVE;
    run(&[
        "record",
        "--das",
        "sim",
        "--rate",
        "300",
        "--samples",
        "1200",
        "--move",
        std_move,
        "--seed",
        "3",
        "--out",
        "move.csv",
    ]);
    common::check_golden("record_ad1170_move", &recording("move.csv"));
    common::check_golden(
        "replay_ad1170_move_positions",
        &run(&["replay", "move.csv", "--positions", "--dump"]),
    );
    common::check_golden(
        "process_ad1170_move_smoothed",
        &run(&["process", "move.csv", "--format", "json", "--smooth"]),
    );
    run(&[
        "record",
        "--das",
        "modern",
        "--rate",
        "5000",
        "--samples",
        "5000",
        "--motion",
        "sine:0.1:2",
        "--seed",
        "4",
        "--out",
        "sine.csv",
    ]);
    common::check_golden("record_modern_sine", &recording("sine.csv"));
    common::check_golden(
        "study_table10_estimators",
        &run(&[
            "study",
            "table10",
            "--runs",
            "2",
            "--seed",
            "1",
            "--estimators",
            "--format",
            "csv",
        ]),
    );
    common::check_golden(
        "allan_virtual_rest",
        &run(&[
            "allan",
            "--virtual",
            "--duration",
            "30",
            "--seed",
            "1",
            "--json",
        ]),
    );
}
