//! `iarctl allan` and `iarctl study budget`, end to end through the CLI.

mod common;

use common::iarctl;

use std::process::Output;

fn stdout_json(o: &Output) -> serde_json::Value {
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).expect("JSON on stdout")
}

fn toml_f64(text: &str, key: &str) -> f64 {
    let v: toml::Value = toml::from_str(text).unwrap();
    v[key]
        .as_float()
        .unwrap_or_else(|| panic!("{key} in {text}"))
}

/// The loop closed: simulate with known parameters (a model file with a white floor
/// unlike the default's, so the file is seen to be read), characterise, write the
/// model, and recover the parameters within 10 %.
///
/// Duration: 4 h of virtual time = 240 correlation times of the 60 s Gauss–Markov
/// bias. The variance of a Gauss–Markov process estimated from a record D long has
/// a relative spread of about √(2T/D) = 9 %, i.e. ≈4.5 % on σ_b (1σ), so 10 % is
/// ≈2σ; over six 4 h records (seeds 1–6, default model) σ_b and T landed within
/// 7 % and 8 %. The white level is fitted from τ = 1 s where the curve's points
/// carry ±1–3 %; the converter's own white floor (2.54 µG/√Hz, derived in
/// `characterise::model`) is subtracted, which scales N's error by N²/N_sensor² =
/// 1.36 here.
#[test]
fn allan_round_trip_recovers_the_sensor_model_within_10_percent() {
    let dir = tempfile::tempdir().unwrap();
    let known = dir.path().join("known.toml");
    let (white, sigma_b, t_b) = (6.0, 20.0, 60.0);
    std::fs::write(
        &known,
        format!(
            "white_ug_rt_hz = {white}\nbias_instability_ug = {sigma_b}\n\
             bias_correlation_s = {t_b}\nbias_random_walk_ug_per_rt_s = 0.0\n"
        ),
    )
    .unwrap();
    let out_model = dir.path().join("out.toml");
    let kalibr = dir.path().join("imu.yaml");
    let plot = dir.path().join("allan.svg");
    let o = iarctl(&[
        "allan",
        "--virtual",
        "--duration",
        "14400",
        "--seed",
        "2",
        "--model",
        known.to_str().unwrap(),
        "--write-model",
        out_model.to_str().unwrap(),
        "--kalibr",
        kalibr.to_str().unwrap(),
        "--plot",
        plot.to_str().unwrap(),
        "--json",
    ]);
    let j = stdout_json(&o);
    let text = std::fs::read_to_string(&out_model).unwrap();
    let got_white = toml_f64(&text, "white_ug_rt_hz");
    let got_sigma = toml_f64(&text, "bias_instability_ug");
    let got_t = toml_f64(&text, "bias_correlation_s");
    let got_k = toml_f64(&text, "bias_random_walk_ug_per_rt_s");
    assert!((got_white / white - 1.0).abs() < 0.10, "white {got_white}");
    assert!((got_sigma / sigma_b - 1.0).abs() < 0.10, "σ_b {got_sigma}");
    assert!((got_t / t_b - 1.0).abs() < 0.10, "T {got_t}");
    // No walk was put in; the bias's own short-τ walk is √(2σ²/T) = 3.65 µG/√s:
    // what the fit calls a walk must be a tenth of that at most.
    assert!(got_k < 0.365, "K {got_k}");

    // Kalibr: N (two-sided) in SI = the total the DAS saw: the sensor's
    // 6/√2 = 4.243 µG/√Hz and the converter's 2.541 in quadrature = 4.946 µG/√Hz
    // × 9.80665e-6 = 4.850e-5 m/s²/√Hz.
    let y = std::fs::read_to_string(&kalibr).unwrap();
    let nd: f64 = y
        .lines()
        .find_map(|l| l.strip_prefix("accelerometer_noise_density:"))
        .and_then(|v| v.split('#').next())
        .map(|v| v.trim().parse().unwrap())
        .expect("accelerometer_noise_density");
    assert!((nd / 4.850e-5 - 1.0).abs() < 0.10, "{nd}");
    assert!(y.contains("accelerometer_random_walk:") && y.contains("update_rate: 300.03"));
    assert!(!y.lines().any(|l| l.starts_with("gyroscope")), "{y}");
    // JSON carries the curve and the same fit.
    let n_fit = j["fit"]["white"].as_f64().unwrap();
    assert!((n_fit * 9.80665 / nd - 1.0).abs() < 1e-5);
    assert!(j["points"].as_array().unwrap().len() > 40);
    let svg = std::fs::read_to_string(&plot).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("Allan deviation"));
}

/// A recording through `ReplayDas`: a CSV written here with white noise of known
/// density (its own generator: a 64-bit LCG and Box–Muller), read by `iarctl allan
/// FILE`. White samples of σ_d at f have N = σ_d/√f, and the fitted white term must
/// lie within 3 of the 1 s point's 1σ figure (1/√(2(N/m − 1)) ≈ 1.6 %); nothing
/// else is in the series, so the fit finds no Gauss–Markov bias above a tenth of N.
#[test]
fn a_recording_is_characterised_through_replay() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rest.csv");
    let (f, sigma_d, n) = (100.0f64, 50e-6, 200_000usize);
    let mut s = String::from(
        "# iar recording: 1\n# das: replay-test\n# rate_hz: 100\n# range_g: 1\n\
         index,volts,accel_g\n",
    );
    let mut state: u64 = 12345;
    let mut uniform = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    for i in 0..n {
        let (u1, u2) = (uniform(), uniform());
        let g = (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos();
        let a = sigma_d * g;
        s.push_str(&format!("{i},{},{a}\n", a * 5.0));
    }
    s.push_str(&format!("# end: {n} samples\n"));
    std::fs::write(&path, s).unwrap();
    let j = stdout_json(&iarctl(&["allan", path.to_str().unwrap(), "--json"]));
    let want = sigma_d / f.sqrt();
    let got = j["fit"]["white"].as_f64().unwrap();
    let err = 1.0 / (2.0 * (n as f64 / f - 1.0)).sqrt();
    assert!((got / want - 1.0).abs() < 3.0 * err, "{got} vs {want}");
    assert!(j["das_floor"].is_null(), "an unknown DAS has no floor");
    assert_eq!(j["samples"].as_u64(), Some(n as u64));
}

#[test]
fn allan_refuses_bad_input_with_usage_errors() {
    // --virtual without a duration, a duration without --virtual, no source at all.
    for args in [
        &["allan", "--virtual"][..],
        &["allan", "--duration", "5"][..],
        &["allan"][..],
        &["allan", "--virtual", "--duration", "-3"][..],
    ] {
        let o = iarctl(args);
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        assert!(!o.stderr.is_empty());
    }
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    std::fs::write(
        &bad,
        "white_ug_rt_hz = 4.0\nbias_instability_ug = -1.0\nbias_correlation_s = 60.0\n\
         bias_random_walk_ug_per_rt_s = 0.0\n",
    )
    .unwrap();
    let o = iarctl(&[
        "allan",
        "--virtual",
        "--duration",
        "10",
        "--model",
        bad.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(e.contains("bias_instability_ug = -1"), "{e}");
    let o = iarctl(&["allan", "/nonexistent/rest.csv"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("/nonexistent/rest.csv"));
}

/// The budget through the CLI with few runs: every source row present, the
/// all-together σ at least the largest single source's within noise, and the
/// zeroed model (the ideal sensor) close to zero.
///
/// The zeroed model's bound, from the DAS path alone at 300 Hz (scheme 1): the
/// AD1170's conversion noise σ_c = 44.0 µG per sample (Fig. 4 at T(int) = 2.645 ms,
/// `characterise::model`), double-integrated over the 3 s window, gives
/// σ_c·g·√(hT³/3) = 0.0029 in; the calibration's 200-sample ZUPT leaves
/// σ_c/√200 = 3.1 µG of bias, ½·b·g·T² = 0.0054 in over the window and, through
/// the scale factor fitted on the 4 s calibration window, 0.0096 in more; that
/// window's own noise 0.0045 in; the converters' offset walk (0.28 µG/√s) over a
/// minute of set, 0.0026 in. Root-sum-square 0.0125 in; the bound is three of
/// those, 0.037 in — against ≈0.05 in all together (Table 10's σ at 300 Hz).
#[test]
fn study_budget_rows_add_up_and_the_zeroed_model_is_near_zero() {
    let dir = tempfile::tempdir().unwrap();
    let plot = dir.path().join("budget.png");
    let o = iarctl(&[
        "study",
        "budget",
        "--runs",
        "3",
        "--set-runs",
        "2",
        "--json",
        "--plot",
        plot.to_str().unwrap(),
    ]);
    let j = stdout_json(&o);
    let rows = j["rows"].as_array().unwrap();
    let row = |name: &str| {
        rows.iter()
            .find(|r| r["source"] == name)
            .unwrap_or_else(|| panic!("no row {name}"))
    };
    // Table 1's sources (SPEC §2) and the model's installation errors.
    let singles = [
        "scale-factor stability",
        "scale-factor tempco",
        "bias (constant)",
        "bias turn-on",
        "bias instability",
        "bias tempco",
        "misalignment",
        "tilt",
        "non-linearity",
        "noise",
    ];
    for name in singles {
        assert_eq!(row(name)["runs"].as_u64(), Some(6), "{name}");
    }
    let all = row("all together");
    let (sa, ea) = (
        all["std_in"].as_f64().unwrap(),
        all["std_err_in"].as_f64().unwrap(),
    );
    for name in singles {
        let (s, e) = (
            row(name)["std_in"].as_f64().unwrap(),
            row(name)["std_err_in"].as_f64().unwrap(),
        );
        // Independent sources add variance: σ_all ≥ σ_i, up to both estimates' noise.
        assert!(
            sa + 3.0 * (ea * ea + e * e).sqrt() >= s,
            "{name}: {s} > {sa}"
        );
    }
    let ideal = row("ideal sensor (DAS path)");
    // The rows add up: each single source's share is its σ² less the ideal sensor's
    // (the DAS path every row contains) over σ²_all, and the independence figure is
    // Σ(σ²_i − σ²_ideal) + σ²_ideal, added here from the rows.
    let var = |r: &serde_json::Value| r["std_in"].as_f64().unwrap().powi(2);
    let (v_ideal, v_all) = (var(ideal), var(all));
    let mut sum = v_ideal;
    let sources = rows
        .iter()
        .filter(|r| r["source"] != "all together" && r["source"] != "ideal sensor (DAS path)");
    assert!(sources.clone().count() >= singles.len());
    for r in sources {
        let excess = var(r) - v_ideal;
        sum += excess;
        let share = r["variance_share"].as_f64().unwrap();
        assert!((share - excess / v_all).abs() < 1e-9, "{r}: share {share}");
    }
    let reported = j["sum_of_variances_in2"].as_f64().unwrap();
    assert!((reported / sum - 1.0).abs() < 1e-9, "{reported} vs Σ {sum}");
    assert!((j["all_variance_in2"].as_f64().unwrap() / v_all - 1.0).abs() < 1e-9);
    assert!(ideal["std_in"].as_f64().unwrap() < 0.037, "{ideal}");
    assert!(ideal["mean_in"].as_f64().unwrap().abs() < 0.037, "{ideal}");
    assert!(j["wall_s"].as_f64().unwrap() > 0.0);
    let png = std::fs::read(&plot).unwrap();
    assert_eq!(&png[..4], b"\x89PNG");

    // The table prints the independence line and how long it took.
    let o = iarctl(&["study", "budget", "--runs", "1", "--set-runs", "1"]);
    let t = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success());
    assert!(t.contains("independence:") && t.contains("took "), "{t}");
    // Bad input is a usage error.
    let o = iarctl(&["study", "budget", "--scheme", "7"]);
    assert_eq!(o.status.code(), Some(2));
    let o = iarctl(&["study", "budget", "--rate-hz", "2000"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--rate-hz"));
}
