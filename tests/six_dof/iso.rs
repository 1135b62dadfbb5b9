//! `iarctl arm iso9283`, end to end through the CLI: the figures it prints are
//! recomputed here from the visits it reports (ISO 9283's formulas written again,
//! independently of `experiment::iso9283::metrics`), the run is in the store, bad
//! flags are refused by name, and the inertial estimate beats the joint sensors
//! under a payload that bends the arm.

use serde_json::Value;
use std::path::Path;
use std::process::{Command, Output};

fn iarctl(db: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_iarctl"))
        .args(args)
        .arg("--db")
        .arg(db)
        .output()
        .expect("iarctl runs")
}

fn v3(v: &Value) -> [f64; 3] {
    let a = v.as_array().expect("a 3-vector");
    [
        a[0].as_f64().unwrap(),
        a[1].as_f64().unwrap(),
        a[2].as_f64().unwrap(),
    ]
}

fn dist(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// ISO 9283 §7.2: AP = |barycentre − reference|, RP = l̄ + 3 S_l about the
/// barycentre, for deviations given as points relative to the reference.
fn ap_rp(dev: &[[f64; 3]]) -> (f64, f64) {
    let n = dev.len() as f64;
    let mut bary = [0.0; 3];
    for d in dev {
        for k in 0..3 {
            bary[k] += d[k] / n;
        }
    }
    let l: Vec<f64> = dev.iter().map(|d| dist(*d, bary)).collect();
    let lm = l.iter().sum::<f64>() / n;
    let s = (l.iter().map(|x| (x - lm).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    (dist(bary, [0.0; 3]), lm + 3.0 * s)
}

fn run_json(db: &Path, extra: &[&str]) -> Value {
    let mut args = vec!["arm", "iso9283", "--virtual", "--format", "json"];
    args.extend_from_slice(extra);
    let out = iarctl(db, &args);
    assert!(
        out.status.success(),
        "iarctl {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("JSON on stdout")
}

#[test]
fn iso9283_figures_recompute_from_the_visits_and_the_run_is_stored() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("runs.sqlite");
    let r = run_json(&db, &["--cycles", "3", "--path-cycles", "0", "--seed", "4"]);
    let visits = r["visits"].as_array().unwrap();
    assert_eq!(visits.len(), 15, "3 cycles × 5 poses");
    for p in r["poses"].as_array().unwrap() {
        let pose = p["pose"].as_u64().unwrap();
        let commanded = v3(&p["commanded_m"]);
        let vs: Vec<&Value> = visits
            .iter()
            .filter(|v| v["pose"].as_u64() == Some(pose))
            .collect();
        assert_eq!(vs.len(), 3);
        let rel = |key: &str, to: &dyn Fn(&Value) -> [f64; 3]| -> Vec<[f64; 3]> {
            vs.iter()
                .map(|v| {
                    let (a, b) = (v3(&v[key]), to(v));
                    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
                })
                .collect()
        };
        for (figure, dev) in [
            ("robot", rel("true_m", &|_| commanded)),
            ("joints_error", rel("joints_m", &|v| v3(&v["true_m"]))),
            ("inertial_error", rel("inertial_m", &|v| v3(&v["true_m"]))),
            ("smoothed_error", rel("smoothed_m", &|v| v3(&v["true_m"]))),
        ] {
            let (ap, rp) = ap_rp(&dev);
            let got_ap = p[figure]["ap_m"].as_f64().unwrap();
            let got_rp = p[figure]["rp_m"].as_f64().unwrap();
            assert!(
                (got_ap - ap).abs() < 1e-12,
                "P{pose} {figure} AP {got_ap} vs {ap}"
            );
            assert!(
                (got_rp - rp).abs() < 1e-12,
                "P{pose} {figure} RP {got_rp} vs {rp}"
            );
        }
    }
    // The store has it, and `show` gives the same report.
    let list = iarctl(&db, &["arm", "list"]);
    assert!(list.status.success());
    let listing = String::from_utf8_lossy(&list.stdout);
    assert!(
        listing
            .lines()
            .nth(1)
            .is_some_and(|l| l.starts_with("1 ") && l.contains("ur5e")),
        "{listing}"
    );
    let shown = iarctl(&db, &["arm", "show", "1", "--format", "json"]);
    assert!(
        shown.status.success(),
        "{}",
        String::from_utf8_lossy(&shown.stderr)
    );
    let stored: Value = serde_json::from_slice(&shown.stdout).unwrap();
    assert_eq!(stored, r);
    // And as a table: P2's line carries the robot's AP from the JSON, in mm.
    let table = iarctl(&db, &["arm", "show", "1", "--format", "table"]);
    assert!(
        table.status.success(),
        "{}",
        String::from_utf8_lossy(&table.stderr)
    );
    let text = String::from_utf8_lossy(&table.stdout);
    let ap2_mm = r["poses"][1]["robot"]["ap_m"].as_f64().unwrap() * 1e3;
    let p2 = text
        .lines()
        .find(|l| l.starts_with("P2 "))
        .expect("a P2 line");
    assert!(
        p2.contains(&format!("{ap2_mm:.4}")),
        "{p2} lacks {ap2_mm:.4}"
    );
}

#[test]
fn iso9283_inertial_estimate_beats_the_joint_sensors_under_payload() {
    // Under the rated 5 kg the flange droops below what the encoders say (the arm's
    // compliance tests derive it): the joint sensors' pose error is the droop, the
    // inertial estimate, re-initialised at the station and at every stop, is not
    // bent by it. The goal of issue 23: its AP at every pose smaller than the
    // joints'.
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("runs.sqlite");
    let r = run_json(&db, &["--cycles", "3", "--path-cycles", "2", "--seed", "9"]);
    let droop = r["conditions"]["droop_at_p1_m"].as_f64().unwrap();
    assert!(droop > 3e-4, "the payload bends the arm: {droop} m");
    for p in r["poses"].as_array().unwrap() {
        let j = p["joints_error"]["ap_m"].as_f64().unwrap();
        let i = p["inertial_error"]["ap_m"].as_f64().unwrap();
        assert!(
            i < 0.5 * j,
            "P{}: inertial AP {i} m vs joints {j} m",
            p["pose"]
        );
    }
    let path = &r["path"];
    assert!(
        path["inertial_error"]["at_m"].as_f64().unwrap()
            < path["joints_error"]["at_m"].as_f64().unwrap(),
        "{path}"
    );
    // With no payload the arm droops only under its own links' weight: less.
    let r0 = run_json(
        &db,
        &[
            "--cycles",
            "2",
            "--path-cycles",
            "0",
            "--payload",
            "0",
            "--seed",
            "9",
        ],
    );
    let droop0 = r0["conditions"]["droop_at_p1_m"].as_f64().unwrap();
    assert!(
        droop0 < 0.5 * droop,
        "less droop without the payload: {droop0} vs {droop}"
    );
}

#[test]
fn iso9283_smoother_shrinks_the_estimate_between_fixes_as_the_bridge_predicts() {
    // Between two station fixes the estimate's position error is, to first order, a
    // random walk that grows during each segment's motion by w_i ∝ T_i³ (white
    // accelerometer noise integrated twice, the stops' zero-velocity updates at both
    // ends of each segment) and stands still at the stops. The forward filter at the
    // k-th stop after a fix has Σ_{i≤k} w_i; the RTS smoother, which also knows the
    // next fix, has the Brownian bridge's Σ_{i≤k} w_i · Σ_{i>k} w_i / W. So at P5 (the
    // fourth stop, one segment before the fix at P1) σ_forward / σ_smoothed =
    // √(W / w_5), ≈ √5 for five alike segments. Checked on the filter's own σ at P5
    // against the ratio from the visits' segment times, within 35 % (the walk is not
    // exactly white, and the settling adds time the T_i carry roughly).
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("runs.sqlite");
    let r = run_json(&db, &["--cycles", "3", "--path-cycles", "0", "--seed", "5"]);
    let dwell = r["conditions"]["dwell_s"].as_f64().unwrap();
    let visits = r["visits"].as_array().unwrap();
    // Cycle 2: its P1 visit (just after the fix), P2…P5, then the next cycle's P1.
    let cyc: Vec<&Value> = visits
        .iter()
        .filter(|v| v["cycle"].as_u64() == Some(2))
        .collect();
    let next_p1 = visits
        .iter()
        .find(|v| v["cycle"].as_u64() == Some(3) && v["pose"].as_u64() == Some(1))
        .unwrap();
    let mut t: Vec<f64> = cyc.iter().map(|v| v["t_s"].as_f64().unwrap()).collect();
    t.push(next_p1["t_s"].as_f64().unwrap());
    let w: Vec<f64> = t
        .windows(2)
        .map(|p| (p[1] - p[0] - dwell).powi(3))
        .collect();
    let total: f64 = w.iter().sum();
    let want = (total / w[4]).sqrt();
    let p5 = cyc.iter().find(|v| v["pose"].as_u64() == Some(5)).unwrap();
    let sf = v3(&p5["inertial_sigma_m"]);
    let ss = v3(&p5["smoothed_sigma_m"]);
    let norm = |a: [f64; 3]| dist(a, [0.0; 3]);
    let got = norm(sf) / norm(ss);
    eprintln!("σ at P5: forward {sf:?}, smoothed {ss:?}: ratio {got:.3}, bridge {want:.3}");
    assert!(
        (got / want - 1.0).abs() < 0.35,
        "σ_forward/σ_smoothed at P5 {got:.3}, the bridge's {want:.3}"
    );
    // And the smoothed σ is never above the forward one at any stop.
    for v in &cyc {
        assert!(norm(v3(&v["smoothed_sigma_m"])) <= norm(v3(&v["inertial_sigma_m"])) * 1.0001);
    }
}

#[test]
fn iso9283_thermal_growth_moves_the_true_flange_where_the_joints_do_not_look() {
    // Every DH length grows by s(t) = 1 + α·ΔT·(1 − e^(−t/τ)) (arm::ThermalGrowth);
    // at the same joint angles the flange's position then scales by s (every
    // translation of the chain does, its rotations do not), up to the droop's change
    // (its share, ≈ α·ΔT·droop, is a micrometre's thousandths here). So between two
    // visits to a pose the true position moves by (s_j − s_i)·p while the joint
    // sensors, reading the same encoders, stay put.
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("runs.sqlite");
    let rise_k = 50.0;
    let r = run_json(
        &db,
        &[
            "--cycles",
            "3",
            "--path-cycles",
            "0",
            "--seed",
            "6",
            "--thermal-rise",
            "50",
        ],
    );
    assert_eq!(r["conditions"]["thermal_rise_k"].as_f64(), Some(rise_k));
    let s = |t: f64| 1.0 + 23.6e-6 * rise_k * (1.0 - (-t / 600.0).exp());
    let visits = r["visits"].as_array().unwrap();
    for pose in 2..=5u64 {
        let vs: Vec<&Value> = visits
            .iter()
            .filter(|v| v["pose"].as_u64() == Some(pose))
            .collect();
        let (a, b) = (vs[0], vs[vs.len() - 1]);
        let (ta, tb) = (a["t_s"].as_f64().unwrap(), b["t_s"].as_f64().unwrap());
        let pa = v3(&a["true_m"]);
        let want: Vec<f64> = pa.iter().map(|x| x / s(ta) * (s(tb) - s(ta))).collect();
        let pb = v3(&b["true_m"]);
        let moved = [pb[0] - pa[0], pb[1] - pa[1], pb[2] - pa[2]];
        let err = dist(moved, [want[0], want[1], want[2]]);
        let size = dist([want[0], want[1], want[2]], [0.0; 3]);
        eprintln!("P{pose}: moved {moved:?}, closed form {want:?}");
        assert!(size > 1e-5, "the growth is visible: {size} m");
        assert!(err < 0.02 * size, "P{pose}: {err} m off {size} m");
        let joints = dist(v3(&b["joints_m"]), v3(&a["joints_m"]));
        assert!(joints < 0.01 * size, "P{pose}: the joints moved {joints} m");
    }
}

#[test]
fn iso9283_bad_flags_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("runs.sqlite");
    for (args, names) in [
        (vec!["arm", "iso9283", "--cycles", "3"], "--virtual"),
        (
            vec!["arm", "iso9283", "--virtual", "--cycles", "1"],
            "--cycles",
        ),
        (
            vec!["arm", "iso9283", "--virtual", "--payload=-1"],
            "--payload",
        ),
        (
            vec!["arm", "iso9283", "--virtual", "--payload", "nan"],
            "--payload",
        ),
        (
            vec!["arm", "iso9283", "--virtual", "--speed", "0"],
            "--speed",
        ),
        (
            vec!["arm", "iso9283", "--virtual", "--format", "xml"],
            "--format",
        ),
        (
            vec!["arm", "iso9283", "--virtual", "--arm", "kuka"],
            "--arm",
        ),
        (
            vec!["arm", "iso9283", "--virtual", "--gyro", "hrg"],
            "--gyro",
        ),
        (
            vec!["arm", "iso9283", "--virtual", "--thermal-rise=-1"],
            "--thermal-rise",
        ),
        (
            vec!["arm", "show", "7", "--format", "json"],
            "no ISO 9283 run with id 7",
        ),
    ] {
        let out = iarctl(&db, &args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(err.contains(names), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

#[test]
fn iso9283_csv_has_a_row_per_visit_and_the_plot_is_a_png() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("runs.sqlite");
    let png = dir.path().join("iso.png");
    let out = iarctl(
        &db,
        &[
            "arm",
            "iso9283",
            "--virtual",
            "--cycles",
            "2",
            "--path-cycles",
            "0",
            "--format",
            "csv",
            "--plot",
            png.to_str().unwrap(),
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    let rows: Vec<&str> = text.lines().collect();
    assert_eq!(rows.len(), 1 + 2 * 5, "{text}");
    let cols = rows[0].split(',').count();
    assert!(rows.iter().all(|r| r.split(',').count() == cols), "{text}");
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
}
