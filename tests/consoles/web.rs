//! The web console in headless Chromium (helper h22-web): each test starts its own
//! iard, drives the page with `tests/clients/web_console.mjs` (playwright-core over
//! Debian's `/usr/bin/chromium`, never a downloaded browser) and checks what the page
//! showed against the daemon read independently over gRPC. `#[ignore]`d: they need
//! Chromium and `tests/clients/node_modules` (`.ci/run` installs both):
//!
//! ```text
//! (cd tests/clients && npm ci) && cargo test --test consoles -- --ignored web_
//! ```
//!
//! Screenshots of each state land in `target/consoles/web/`.

use super::common;
use super::daemon::Iard;
use iar::grpc::pb;
use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use tonic::transport::Channel;

/// The Anorad controller's in-position window (E13): a move reports done within 13
/// counts of its target, 64 000 counts to the inch.
const IN_POSITION_IN: f64 = 13.0 / iar::table::units::COUNTS_PER_INCH;

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

fn channel(rt: &tokio::runtime::Runtime, d: &Iard) -> Channel {
    rt.block_on(Channel::from_shared(d.grpc_url()).unwrap().connect())
        .unwrap()
}

fn node_modules() -> PathBuf {
    let m = std::env::var_os("IAR_CLIENTS_NODE_MODULES")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/tests/clients/node_modules"
            ))
        });
    assert!(
        m.join("playwright-core").is_dir(),
        "{}: no playwright-core (run `npm ci` in tests/clients, or set IAR_CLIENTS_NODE_MODULES)",
        m.display()
    );
    m
}

fn shots_dir() -> PathBuf {
    PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/target/consoles/web"))
}

fn script() -> &'static str {
    concat!(env!("CARGO_MANIFEST_DIR"), "/tests/clients/web_console.mjs")
}

fn node(scenario: &str, d: &Iard, args: &[&str]) -> Command {
    let mut c = Command::new("node");
    c.arg(script())
        .arg(scenario)
        .arg(d.web_url())
        .arg(shots_dir())
        .args(args)
        .env("IAR_CLIENTS_NODE_MODULES", node_modules())
        .env("NODE_PATH", node_modules());
    c
}

/// Runs one scenario of the page driver; its JSON line, checked for a clean page (no
/// console error, no failed request).
fn page(scenario: &str, d: &Iard, args: &[&str]) -> Value {
    let out = node(scenario, d, args).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    let last = text.lines().last().unwrap_or("");
    let v: Value = serde_json::from_str(last).unwrap_or_else(|e| {
        panic!(
            "{scenario}: {e}: stdout {text:?}\nstderr {}\niard:\n{}",
            String::from_utf8_lossy(&out.stderr),
            d.log_text()
        )
    });
    assert!(out.status.success(), "{scenario}: {v}");
    assert_eq!(v["errors"], serde_json::json!([]), "console errors: {v}");
    assert_eq!(v["failed"], serde_json::json!([]), "failed requests: {v}");
    v
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

async fn table_status(ch: &Channel) -> pb::TableStatus {
    pb::table_service_client::TableServiceClient::new(ch.clone())
        .get_table_status(pb::GetTableStatusRequest {})
        .await
        .unwrap()
        .into_inner()
}

async fn config(ch: &Channel) -> pb::Config {
    pb::calibration_service_client::CalibrationServiceClient::new(ch.clone())
        .get_config(pb::GetConfigRequest {})
        .await
        .unwrap()
        .into_inner()
}

/// The page loads clean, its plot's newest sample time advances, and what it shows
/// is the daemon's: position (at rest) within a few σ of GetPosition read after it,
/// the encoder GetTableStatus's, the motion state and health GetPosition's and
/// GetStatus's.
#[test]
#[ignore]
fn web_page_shows_the_live_position_and_status() {
    let d = Iard::start("");
    let rt = rt();
    let ch = channel(&rt, &d);
    rt.block_on(common::table_still(&ch));
    let v = page("load", &d, &[]);
    let ch = channel(&rt, &d); // iard closes a connection left idle
    let (p, table, status) = rt.block_on(async {
        (
            common::latest(&ch).await,
            table_status(&ch).await,
            common::system(&ch).await,
        )
    });
    let (first, second) = (&v["first"], &v["second"]);
    // Two reads 2 s apart: the newest bin's sample time moved on by about that.
    let advance = f(&second["newest_t_s"]) - f(&first["newest_t_s"]);
    assert!(
        (1.0..4.0).contains(&advance),
        "t_s advanced {advance} s: {v}"
    );
    assert!(f(&second["frames"]) > f(&first["frames"]), "{v}");
    let shown = &second["latest"];
    let sigma = f(&shown["sigma_in"]).max(p.position_sigma_in);
    let dp = (f(&shown["pos_in"]) - p.position_in).abs();
    assert!(
        dp <= 4.0 * sigma,
        "the page's position {} vs GetPosition's {} (σ {sigma}): {v}",
        shown["pos_in"],
        p.position_in
    );
    // The readout shows the same number, to its four decimals.
    let ro: f64 = v["shown"]["pos"].as_str().unwrap().parse().unwrap();
    assert!((ro - p.position_in).abs() <= 4.0 * sigma + 5e-5, "{v}");
    let enc = f(&shown["enc_in"]);
    assert!(
        (enc - table.encoder_in).abs() <= IN_POSITION_IN,
        "encoder {enc} vs {table:?}"
    );
    let state = pb::MotionState::try_from(p.state).unwrap().as_str_name();
    assert_eq!(
        format!("MOTION_STATE_{}", v["shown"]["state"].as_str().unwrap()),
        state,
        "{v}"
    );
    let health = v["shown"]["health"].as_str().unwrap();
    if status.not_serving.is_empty() {
        assert_eq!(health, "SERVING");
    } else {
        assert!(
            health.contains(&status.not_serving),
            "{health} vs {status:?}"
        );
    }
    assert_eq!(v["wide_window_s"], 60, "{v}");
}

/// A ZUPT clicked on the page reaches the daemon: the reply shown is the daemon's
/// (its sample count the configured zupt_samples) and GetPosition's
/// time_since_zupt_s has restarted since the click.
#[test]
#[ignore]
fn web_zupt_clicked_on_the_page_reaches_the_daemon() {
    let d = Iard::start("");
    let rt = rt();
    let ch = channel(&rt, &d);
    let cfg = rt.block_on(config(&ch));
    rt.block_on(common::table_still(&ch));
    let before = rt.block_on(common::latest(&ch)).time_since_zupt_s;
    let t0 = Instant::now();
    let v = page("zupt", &d, &[]);
    let ch = channel(&rt, &d); // iard closes a connection left idle
    let after = rt.block_on(common::latest(&ch));
    let reply = &v["reply"];
    assert_eq!(reply["ok"], true, "{v}");
    assert_eq!(reply["class"], "reply ok", "{v}");
    assert_eq!(
        reply["message"]["samples"], cfg.zupt_samples,
        "the ZUPT averaged the configured samples: {v}"
    );
    let since = t0.elapsed().as_secs_f64();
    assert!(
        after.time_since_zupt_s < since,
        "time_since_zupt_s {} (before: {before}) not restarted within the {since} s of the page's run",
        after.time_since_zupt_s
    );
    let cal = rt.block_on(async {
        pb::calibration_service_client::CalibrationServiceClient::new(ch.clone())
            .get_calibration(pb::GetCalibrationRequest {})
            .await
            .unwrap()
            .into_inner()
    });
    assert_eq!(f(&reply["message"]["bias_g"]), cal.bias_g, "{v} vs {cal:?}");
}

/// A jog from the page moves the table by the jog step, and the standard move by
/// its frames' distance (`contour_extent`), each within the in-position window.
#[test]
#[ignore]
fn web_jog_and_standard_move_move_the_table() {
    let d = Iard::start("");
    let rt = rt();
    let ch = channel(&rt, &d);
    let e0 = rt.block_on(common::table_still(&ch)).encoder_in;
    let v = page("jog", &d, &["0.5"]);
    let ch = channel(&rt, &d); // iard closes a connection left idle
    assert_eq!(v["reply"]["ok"], true, "{v}");
    std::thread::sleep(Duration::from_millis(500));
    let e1 = rt.block_on(common::table_still(&ch)).encoder_in;
    assert!(
        (e1 - e0 - 0.5).abs() <= IN_POSITION_IN,
        "jog +0.5 in: {e0} → {e1}: {v}"
    );
    assert!(
        (f(&v["reply"]["message"]["encoder_in"]) - e1).abs() <= IN_POSITION_IN,
        "{v}"
    );
    let frames = iar::table::driver::parse_contour(common::STANDARD_MOVE).unwrap();
    let distance_in =
        iar::table::driver::contour_extent(&frames).0 / iar::table::units::COUNTS_PER_INCH;
    let v = page("standard", &d, &[]);
    let ch = channel(&rt, &d); // iard closes a connection left idle
    assert_eq!(v["reply"]["ok"], true, "{v}");
    std::thread::sleep(Duration::from_millis(500));
    let e2 = rt.block_on(common::table_still(&ch)).encoder_in;
    assert!(
        (e2 - e1 - distance_in).abs() <= IN_POSITION_IN,
        "standard move ({distance_in} in): {e1} → {e2}: {v}"
    );
}

/// A 3-run set of scheme 2 started from the page fills its runs table (3 rows) and
/// histogram live; the numbers are the store's (GetExperiment), the set is listed
/// with its downloads, and the page's CSV link serves an attachment.
#[test]
#[ignore]
fn web_experiment_set_started_on_the_page_fills_runs_and_histogram() {
    // The sampler at SCHED_FIFO 50: a live set fails when more samples are lost
    // inside a window than can be bridged, as on a machine busy building.
    let d = Iard::start_realtime(50, "");
    let rt = rt();
    let ch = channel(&rt, &d);
    rt.block_on(common::table_still(&ch));
    let v = page("experiment", &d, &["2", "3", "3"]);
    eprintln!("sets started from the page: {}", v["tries"]);
    assert_eq!(v["reply"]["ok"], true, "{v}");
    assert_eq!(v["exp"]["status"], "completed", "{v}");
    let id = v["exp"]["set_id"].as_i64().unwrap();
    // A new connection: the first one sat idle through the set.
    let ch = channel(&rt, &d);
    let x = rt.block_on(async {
        pb::experiment_service_client::ExperimentServiceClient::new(ch.clone())
            .get_experiment(pb::GetExperimentRequest { id })
            .await
            .unwrap()
            .into_inner()
    });
    let set = x.set.as_ref().unwrap();
    assert_eq!(
        (set.scheme, set.runs_done, set.status.as_str()),
        (2, 3, "completed")
    );
    let rows = v["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 3, "{v}");
    for (row, run) in rows.iter().zip(&x.runs) {
        let cells: Vec<&str> = row
            .as_array()
            .unwrap()
            .iter()
            .map(|c| c.as_str().unwrap())
            .collect();
        assert_eq!(cells[0], run.run.to_string(), "{v}");
        assert_eq!(cells[1], format!("{:.4}", run.calc_in), "{run:?}");
        assert_eq!(cells[2], format!("{:.4}", run.actual_in), "{run:?}");
        assert_eq!(cells[3], format!("{:.4}", run.err_in), "{run:?}");
    }
    // The histogram holds every run's error, each in its bin.
    let edges: Vec<f64> = v["hist"]["edges"]
        .as_array()
        .unwrap()
        .iter()
        .map(f)
        .collect();
    let counts: Vec<u64> = v["hist"]["counts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_u64().unwrap())
        .collect();
    assert_eq!(counts.iter().sum::<u64>(), 3, "{v}");
    for run in &x.runs {
        let k = edges
            .windows(2)
            .position(|w| run.err_in >= w[0] - 1e-12 && run.err_in <= w[1] + 1e-12)
            .unwrap_or_else(|| panic!("err {} outside the histogram {edges:?}", run.err_in));
        assert!(counts[k] >= 1, "{run:?} in bin {k}: {counts:?}");
    }
    let summary = x.summary.as_ref().unwrap();
    let shown = v["summary"].as_str().unwrap();
    assert!(
        shown.contains(&format!("mean {:.4} in", summary.mean_in))
            && shown.contains(&format!("std {:.4} in", summary.std_in))
            && shown.contains(&format!("max err {:.4} in", summary.max_err_in)),
        "{shown} vs {summary:?}"
    );
    assert_eq!(v["progress"]["value"], 3, "{v}");
    let listed = v["sets"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["id"].as_str().and_then(|x| x.parse::<i64>().ok()) == Some(id))
        .unwrap_or_else(|| panic!("set {id} not among the stored sets: {v}"));
    assert_eq!(listed["cells"][5], "completed", "{listed}");
    let links = listed["links"].as_array().unwrap();
    for fmt in ["csv", "log", "json", "mcap"] {
        let want = format!("/api/experiments/{id}/export?format={fmt}");
        assert!(links.iter().any(|l| l == &want), "{want} not in {links:?}");
    }
    assert_eq!(v["csv"]["status"], 200, "{v}");
    assert!(
        v["csv"]["disposition"]
            .as_str()
            .is_some_and(|s| s.starts_with("attachment")),
        "{v}"
    );
    assert_eq!(v["standard"]["ok"], true, "{v}");
}

/// A refused action shows its refusal: a move past the soft travel (GetConfig's
/// travel_max_in + 1 in) is OUT_OF_RANGE, shown in red in the reply line and the
/// log, and the table did not move.
#[test]
#[ignore]
fn web_a_move_past_the_travel_shows_its_refusal() {
    let d = Iard::start("");
    let rt = rt();
    let ch = channel(&rt, &d);
    let cfg = rt.block_on(config(&ch));
    let e0 = rt.block_on(common::table_still(&ch)).encoder_in;
    let target = format!("{}", cfg.travel_max_in + 1.0);
    let v = page("refusal", &d, &[&target]);
    let ch = channel(&rt, &d); // iard closes a connection left idle
    let reply = &v["reply"];
    assert_eq!(reply["ok"], false, "{v}");
    assert_eq!(reply["code"], "OUT_OF_RANGE", "{v}");
    assert_eq!(reply["class"], "reply refused", "{v}");
    assert!(
        reply["shown"]
            .as_str()
            .unwrap()
            .starts_with("TableService/MoveAbsolute: OUT_OF_RANGE"),
        "{v}"
    );
    assert!(
        v["log"]
            .as_array()
            .unwrap()
            .iter()
            .any(|l| l.as_str().unwrap().contains("OUT_OF_RANGE")),
        "{v}"
    );
    // Red: the refusal's colour, not the text's.
    assert_eq!(v["color"], "rgb(255, 123, 115)", "{v}");
    let e1 = rt.block_on(table_status(&ch)).encoder_in;
    assert!((e1 - e0).abs() <= IN_POSITION_IN, "moved {e0} → {e1}");
}

/// With a token configured, a loopback page is read-only: hello says so, the token
/// field shows, a ZUPT is refused with the code a token-less gRPC client gets
/// (iarctl's own answer), then works once the token is entered, and a reload keeps it
/// (sessionStorage).
#[test]
#[ignore]
fn web_without_the_token_a_zupt_is_unauthenticated_then_works_with_it() {
    const TOKEN: &str = "web-console-test-token";
    let d = Iard::start_with_top_level(&format!("tokens = [\"{TOKEN}\"]"), "");
    let grpc = d.iarctl(&["zupt"]);
    assert!(!grpc.status.success());
    let grpc_err = String::from_utf8_lossy(&grpc.stderr).to_string();
    let v = page("token", &d, &[TOKEN]);
    assert_eq!(v["operator_at_start"], false, "{v}");
    assert_eq!(v["form_visible"], true, "{v}");
    let code = v["refused"]["code"].as_str().unwrap();
    assert_eq!(code, "UNAUTHENTICATED", "{v}");
    assert!(
        grpc_err.to_lowercase().contains("unauthenticated"),
        "iarctl without a token: {grpc_err}"
    );
    assert_eq!(v["accepted"]["ok"], true, "{v}");
    assert_eq!(v["stored"], true, "{v}");
}

/// The cost of the page: the sampler's lost samples and period error over a fixed
/// window with no browser, then with five (each its own Chromium process), each
/// page's frame rate, and iard's CPU per browser above the baseline (utime + stime,
/// /proc/<pid>/stat). A figure beside the machine's load; it fails only if a page
/// stops drawing or shows an error.
/// `cargo test --test consoles web_costs -- --ignored --nocapture`.
#[test]
#[ignore]
fn web_costs_with_five_browsers() {
    const WINDOW_S: u64 = 30;
    const BROWSERS: usize = 5;
    let d = Iard::start("[das]\nprofile = \"modern\"\nrate_hz = 5000.0\n");
    let rt = rt();
    // A connection for each read: iard closes one that sits idle through a window.
    let status = || rt.block_on(common::system(&channel(&rt, &d)));
    let pid = d.child.id();
    let loadavg = || {
        std::fs::read_to_string("/proc/loadavg")
            .unwrap()
            .trim()
            .to_string()
    };
    std::thread::sleep(Duration::from_secs(2));
    struct Row {
        browsers: usize,
        cpu_pct: f64,
        lost: u64,
        overruns: u64,
        p99_us: f64,
        max_us: f64,
        load: String,
    }
    let measure = |browsers: usize, s0: &pb::SystemStatus, c0: f64, t0: Instant| {
        let (c1, dt) = (common::cpu_seconds(pid), t0.elapsed().as_secs_f64());
        let s1 = status();
        Row {
            browsers,
            cpu_pct: (c1 - c0) / dt * 100.0,
            lost: s1.lost_samples - s0.lost_samples,
            overruns: s1.overruns - s0.overruns,
            p99_us: s1.period_error_p99_us,
            max_us: s1.period_error_max_us,
            load: loadavg(),
        }
    };
    let s0 = status();
    let (c0, t0) = (common::cpu_seconds(pid), Instant::now());
    std::thread::sleep(Duration::from_secs(WINDOW_S));
    let base = measure(0, &s0, c0, t0);

    let secs = WINDOW_S.to_string();
    let n = BROWSERS.to_string();
    let mut child = node("costs", &d, &[&n, &secs])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let ready = lines.next().unwrap().unwrap();
    assert!(ready.contains("\"ready\":true"), "{ready}");
    let s2 = status();
    let (c2, t2) = (common::cpu_seconds(pid), Instant::now());
    let result = lines.next().unwrap().unwrap();
    let with = measure(BROWSERS, &s2, c2, t2);
    let status = child.wait().unwrap();
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
    assert!(status.success(), "{stderr}");
    let v: Value = serde_json::from_str(&result).unwrap();
    assert_eq!(v["errors"], serde_json::json!([]), "{v}");
    assert_eq!(v["failed"], serde_json::json!([]), "{v}");

    println!("web console costs, {WINDOW_S} s windows, modern DAS at 5 kHz, one iard");
    println!("browsers  iard_cpu_%  lost  overruns  period_err_p99_us  period_err_max_us  loadavg");
    for r in [&base, &with] {
        println!(
            "{:8}  {:10.1}  {:4}  {:8}  {:17.0}  {:17.0}  {}",
            r.browsers, r.cpu_pct, r.lost, r.overruns, r.p99_us, r.max_us, r.load
        );
    }
    println!(
        "iard CPU per browser above the baseline: {:.2} % of one core",
        (with.cpu_pct - base.cpu_pct) / BROWSERS as f64
    );
    println!("(period error p99/max: GetStatus's, since iard's start, read at each window's end)");
    println!("page  fps(2 s)  frames/s  bins/s");
    for (i, p) in v["pages"].as_array().unwrap().iter().enumerate() {
        println!(
            "{i:4}  {:8.1}  {:8.1}  {:6.0}",
            f(&p["fps"]),
            f(&p["frames_per_s"]),
            f(&p["bins_per_s"])
        );
        assert!(
            f(&p["frames_per_s"]) >= 1.0,
            "page {i} stopped drawing: {v}"
        );
    }
}
