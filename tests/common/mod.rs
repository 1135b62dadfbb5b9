//! Helpers the daemon's test binaries share (`tests/daemon.rs`, real time, and
//! `tests/daemon_virtual.rs`, virtual time): `tokio::time` works under either clock.
#![allow(dead_code)]

use iar::grpc::pb;
use pb::system_service_client::SystemServiceClient;
use pb::table_service_client::TableServiceClient;
use std::time::Duration;
use tokio::time::Instant;
use tonic::transport::Channel;

/// A lossless push subscription to every sample from now on, one per batch.
pub async fn lossless_stream(ch: &Channel) -> tonic::Streaming<pb::PositionBatch> {
    pb::position_service_client::PositionServiceClient::new(ch.clone())
        .stream_position(pb::StreamPositionRequest {
            lag_policy: pb::LagPolicy::Lossless as i32,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner()
}

pub const STANDARD_MOVE: &str = "D00D001881D01FF00000000D0FE77E3000000000G";

/// Polls until the table reports it is not moving (20 s of the runtime's clock).
pub async fn table_still(ch: &Channel) -> pb::TableStatus {
    let mut t = TableServiceClient::new(ch.clone());
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        if let Ok(s) = t.get_table_status(pb::GetTableStatusRequest {}).await {
            let s = s.into_inner();
            if !s.moving {
                return s;
            }
        }
        assert!(Instant::now() < deadline, "the table did not stop");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// GetPosition, which must answer.
pub async fn latest(ch: &Channel) -> pb::PositionSample {
    pb::position_service_client::PositionServiceClient::new(ch.clone())
        .get_position(pb::GetPositionRequest {})
        .await
        .unwrap()
        .into_inner()
}

pub async fn system(ch: &Channel) -> pb::SystemStatus {
    SystemServiceClient::new(ch.clone())
        .get_status(pb::GetStatusRequest {})
        .await
        .unwrap()
        .into_inner()
}

pub fn record<'a>(s: &'a pb::SystemStatus, kind: &str) -> Option<&'a pb::FaultRecord> {
    s.fault_records.iter().find(|r| r.kind == kind)
}

/// The farthest a 0 → 11 in move started at rest can get if it is stopped `t_s` after
/// it began: accelerate at MA7 (386.4/512·2⁷ = 96.6 in/s²) to 10 in/s (0.1035 s,
/// 0.518 in), cruise, then the abort's deceleration at the same rate (0.518 in).
pub fn reach_in(t_s: f64) -> f64 {
    let (a, v) = (96.6, 10.0);
    let t_acc = v / a;
    let cruise = (t_s - t_acc).max(0.0) * v;
    v * v / (2.0 * a) + cruise + v * v / (2.0 * a)
}

/// How far a ZUPT-then-move estimate may be from the encoder, from the configured
/// sensor errors over `window_s` since a ZUPT of `zupt_samples` at `rate_hz`:
/// - residual bias after the ZUPT's average: the 40 Hz-filtered noise (75 µG rms,
///   ≈ 2·41 Hz·T independent values in T = zupt_samples/rate s), 5σ;
/// - the Gauss–Markov drift over the window (20 µG, τ 60 s): 20·√(2·T/60), 5σ;
///   position error = ½·b·386.4 in/s²·T²;
/// - the scale factor's power-up draw (500 ppm, 5σ) times the distance;
/// - the AD1170 codes (2.4 µV = 0.5 µG) and the trapezoid's error (< 1e-5 in at
///   300 Hz, §5.1 study) are far smaller; 0.002 in is allowed for them.
pub fn standard_move_tolerance_in(
    window_s: f64,
    zupt_samples: f64,
    rate_hz: f64,
    distance_in: f64,
) -> f64 {
    let zupt_t = zupt_samples / rate_hz;
    let b_noise = 5.0 * 75e-6 / (2.0 * 41.0 * zupt_t).sqrt();
    let b_drift = 5.0 * 20e-6 * (2.0 * window_s / 60.0).sqrt();
    0.5 * (b_noise + b_drift) * 386.4 * window_s * window_s + 5.0 * 500e-6 * distance_in + 0.002
}

/// Runs the `iarctl` binary built for this test run with `args`.
pub fn iarctl(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_iarctl"))
        .args(args)
        .output()
        .expect("iarctl runs")
}

/// FNV-1a, 64 bits: a digest of a session's output for the golden file (a regression
/// pin, not a security hash).
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The golden digests of the virtual sessions (`tests/golden/virtual_sessions.txt`):
/// one line `NAME DIGEST BYTES` per session. They were recorded before the
/// restructuring of issue 20 so that it could be shown to change no bit of what a
/// seed produces; the sessions' correctness is established by the other tests, not
/// by these digests.
const GOLDEN: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/golden/virtual_sessions.txt"
);

/// Checks `output` of session `name` against its golden digest. With
/// `IAR_BLESS_GOLDEN=1` it records the digest instead (only on a tree whose
/// behaviour is the reference). A mismatch keeps the output under
/// `target/golden-actual/NAME` for a diff against the same command on the reference
/// commit.
pub fn check_golden(name: &str, output: &[u8]) {
    let digest = format!("{:016x}", fnv1a64(output));
    let line = format!("{name} {digest} {}", output.len());
    let text = std::fs::read_to_string(GOLDEN).unwrap_or_default();
    if std::env::var_os("IAR_BLESS_GOLDEN").is_some() {
        let _guard = GOLDEN_LOCK.lock().unwrap_or_else(|e| e.into_inner());
        let text = std::fs::read_to_string(GOLDEN).unwrap_or_default();
        let mut lines: Vec<String> = text
            .lines()
            .filter(|l| l.split_whitespace().next() != Some(name))
            .map(str::to_string)
            .collect();
        lines.push(line);
        lines.sort();
        std::fs::write(GOLDEN, lines.join("\n") + "\n").expect("write the golden file");
        return;
    }
    let recorded = text
        .lines()
        .find(|l| !l.starts_with('#') && l.split_whitespace().next() == Some(name))
        .unwrap_or_else(|| panic!("no golden digest for `{name}` in {GOLDEN}"));
    if recorded != line {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/target/golden-actual");
        let _ = std::fs::create_dir_all(dir);
        let _ = std::fs::write(format!("{dir}/{name}"), output);
        panic!(
            "virtual session `{name}` is no longer bit-identical: recorded `{recorded}`, \
             now `{line}` (output kept in {dir}/{name})"
        );
    }
}

static GOLDEN_LOCK: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Seconds of CPU (user + system) process `pid` has used: stat(5) fields 14 and 15
/// over the clock tick.
pub fn cpu_seconds(pid: u32) -> f64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    let after = &s[s.rfind(')').unwrap() + 2..];
    let f: Vec<&str> = after.split(' ').collect();
    // Fields 14 and 15 of stat(5), i.e. 12 and 13 after the state field.
    let ticks = f[11].parse::<u64>().unwrap() + f[12].parse::<u64>().unwrap();
    // SAFETY: sysconf has no preconditions.
    ticks as f64 / unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64
}
