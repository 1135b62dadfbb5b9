//! iard's configuration: a serde `RawConfig` from TOML (unknown keys refused), then
//! `validate()` into the typed values each subsystem is handed. Every key and its
//! default is documented in `deploy/iard.toml`.

use crate::das::DasProfile;
use crate::dsp::Method;
use crate::engine::Estimator;
use crate::sampler::RtConfig;
use std::net::SocketAddr;
use std::path::PathBuf;

mod foxglove;
pub use foxglove::*;
mod web;
pub use web::*;
mod zenoh;
pub use self::zenoh::*;
mod record;
pub use record::*;
mod arm;
pub use arm::*;

#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawConfig {
    pub listen: String,
    pub insecure: bool,
    pub tokens: Vec<String>,
    pub state_dir: Option<PathBuf>,
    pub tls: Option<RawTls>,
    pub lab: RawLab,
    pub hardware: Option<RawHardware>,
    pub das: RawDas,
    pub engine: RawEngine,
    pub table: RawTable,
    pub rt: RtConfig,
    pub stream: RawStream,
    pub safety: RawSafety,
    pub connections: RawConnections,
    pub auth: RawAuth,
    pub foxglove: RawFoxglove,
    pub zenoh: RawZenoh,
    pub record: RawRecord,
    pub web: RawWeb,
    pub arm: RawArm,
}

/// `[connections]`: how many clients are served at once and how long a connection may
/// stay silent before its handshake (`grpc::connections`).
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawConnections {
    /// Connections served at once; at the cap a new one displaces the one silent
    /// longest. Lowered to fit `RLIMIT_NOFILE` (less 64 for the daemon's own files).
    pub max: u64,
    /// A connection that has not sent its handshake (the HTTP/2 preface, a TLS
    /// ClientHello) within this long is closed.
    pub handshake_s: f64,
}

impl Default for RawConnections {
    fn default() -> Self {
        Self {
            max: 1024,
            handshake_s: 5.0,
        }
    }
}

/// `[auth]`: who may call the operator RPCs (motion, calibration, faults).
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawAuth {
    /// With no tokens configured, loopback peers are operators. `false`: they are
    /// not — an operator RPC needs a token or a verified client certificate even from
    /// loopback.
    pub local_operators: bool,
    /// A client certificate verified against `[tls] client_ca` makes its holder an
    /// operator. `false`: certificates only admit (reads), operators need a token.
    pub certificate_operators: bool,
}

impl Default for RawAuth {
    fn default() -> Self {
        Self {
            local_operators: true,
            certificate_operators: true,
        }
    }
}

#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawSafety {
    /// A motion lease ends (and the table is stopped) this long after its last heartbeat.
    pub lease_ttl_s: f64,
    /// The sampling loop is declared stalled (table stopped, fault latched) after this
    /// long without a sample.
    pub watchdog_s: f64,
}

impl Default for RawSafety {
    fn default() -> Self {
        Self {
            lease_ttl_s: 1.0,
            watchdog_s: 0.5,
        }
    }
}

/// `[tls]`: PEM files. With `client_ca`, clients must present a certificate it signed
/// (mutual TLS).
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawTls {
    pub cert: PathBuf,
    pub key: PathBuf,
    pub client_ca: Option<PathBuf>,
}

#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawStream {
    /// Samples buffered for subscribers; a subscriber further behind gets a gap count.
    pub buffer_samples: usize,
    /// A `SubscribePosition` stream that asks for nothing for this long is ended.
    pub stall_s: f64,
}

impl Default for RawStream {
    fn default() -> Self {
        Self {
            buffer_samples: 8192,
            stall_s: 10.0,
        }
    }
}

impl Default for RawConfig {
    fn default() -> Self {
        Self {
            listen: "127.0.0.1:50051".into(),
            insecure: false,
            tokens: Vec::new(),
            state_dir: None,
            tls: None,
            lab: RawLab::default(),
            hardware: None,
            das: RawDas::default(),
            engine: RawEngine::default(),
            table: RawTable::default(),
            rt: RtConfig::default(),
            stream: RawStream::default(),
            safety: RawSafety::default(),
            connections: RawConnections::default(),
            auth: RawAuth::default(),
            foxglove: RawFoxglove::default(),
            zenoh: RawZenoh::default(),
            record: RawRecord::default(),
            web: RawWeb::default(),
            arm: RawArm::default(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawLab {
    pub seed: u64,
    pub char_timing: bool,
    /// Serve `LabService/InjectFault` (tests and drills only; off by default).
    pub fault_injection: bool,
    /// Faults injected at set times after start.
    pub inject: Vec<crate::lab::faults::ScheduledFault>,
    /// A sensor noise model (`iarctl allan --write-model`) for the simulated QA2000.
    pub sensor_model: Option<PathBuf>,
    /// `real-time`: the table simulator behind a pseudo-terminal and the sampling
    /// thread on the wall clock; `virtual`: the virtual lab stepped by the runtime's
    /// clock (see `pipeline`), for tests and benches under a paused tokio clock.
    pub clock: LabClock,
    /// The emulated AD1170 card's crystal against the host's clock, in ppm (a real
    /// 2 MHz crystal is tens of ppm off; the sampling loop locks to the card's
    /// counter either way). Real-time lab only; 0 by default.
    pub das_clock_ppm: f64,
    /// What the lab is: `table` (the report's single-axis Anorad table, the
    /// default: PositionService, TableService, …) or `arm` (the six-joint arm with
    /// its IMU, `[arm]`: PoseService and ArmService).
    pub kind: LabKind,
}

/// What the simulated lab is (`lab.kind`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LabKind {
    #[default]
    Table,
    Arm,
}

impl LabKind {
    pub fn name(self) -> &'static str {
        match self {
            LabKind::Table => "table",
            LabKind::Arm => "arm",
        }
    }
}

/// How the simulated lab keeps time (`lab.clock`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LabClock {
    #[default]
    RealTime,
    Virtual,
}

impl Default for RawLab {
    fn default() -> Self {
        Self {
            seed: 1,
            char_timing: false,
            fault_injection: false,
            inject: Vec::new(),
            sensor_model: None,
            clock: LabClock::RealTime,
            das_clock_ppm: 0.0,
            kind: LabKind::Table,
        }
    }
}

#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawHardware {
    pub table_port: String,
    #[serde(default = "default_base")]
    pub card_base: u16,
}

fn default_base() -> u16 {
    crate::das::port::DEFAULT_BASE
}

#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawDas {
    pub profile: DasProfile,
    pub rate_hz: f64,
    pub filter_hz: f64,
    pub range_g: f64,
    /// A recording (`iarctl record`) to replay through the pipeline instead of the
    /// simulated DAS, at its own rate; the simulated table stays. Its end stops the
    /// sampling loop (reported as the DAS's end, `das_failure`).
    pub replay: Option<PathBuf>,
}

impl Default for RawDas {
    fn default() -> Self {
        Self {
            profile: DasProfile::Ad1170,
            rate_hz: 300.0,
            filter_hz: 40.0,
            range_g: 1.0,
            replay: None,
        }
    }
}

/// `engine.profile`: the defaults of the estimator keys, as one switch.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EngineProfile {
    /// The best this project knows, and what a new user gets: the Kalman filter
    /// (ZUPTs as zero-velocity measurements, positions as fixes, an honest σ) with
    /// zero-velocity fixes wherever the detector and the rest latch agree the table
    /// is still, so a tool held at rest is reported at rest without anyone asking.
    Iar,
    /// The 1989 report's behaviour: its compensation formulas (scale factor,
    /// B0 + B1·t, a ZUPT's P = V·T/2), ZUPTs only when an operator asks for one.
    Report1989,
}

impl EngineProfile {
    pub fn name(self) -> &'static str {
        match self {
            EngineProfile::Iar => "iar",
            EngineProfile::Report1989 => "report-1989",
        }
    }

    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "iar" => Some(EngineProfile::Iar),
            "report-1989" => Some(EngineProfile::Report1989),
            _ => None,
        }
    }

    /// `engine.estimator` when the key is absent.
    pub fn estimator(self) -> Estimator {
        match self {
            EngineProfile::Iar => Estimator::Kalman,
            EngineProfile::Report1989 => Estimator::Formula,
        }
    }

    /// `engine.auto_zupt` when the key is absent (and the estimator can take them).
    pub fn auto_zupt(self) -> bool {
        self == EngineProfile::Iar
    }
}

#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawEngine {
    pub method: String,
    pub zupt_samples: u32,
    /// At start, with the table at rest: a ZUPT for the bias, then the position set to
    /// the encoder, before the daemon serves.
    pub align_at_start: bool,
    /// What the keys below default to: `"iar"` (the best this project knows: the
    /// Kalman filter with zero-velocity fixes at detected rest) or `"report-1989"`
    /// (the report's compensation formulas, ZUPTs only when asked for).
    pub profile: String,
    /// `formula` (the report's compensation) or `kalman`; absent: the profile's.
    pub estimator: Option<String>,
    /// Zero-velocity fixes during detected rest (Kalman only); absent: the profile's.
    pub auto_zupt: Option<bool>,
    /// The zero-velocity detector's window; absent: the rest window; 0: off.
    pub zv_window_samples: Option<u32>,
    /// Its false-rest probability per window at rest (the χ² threshold's tail).
    pub zv_alpha: f64,
}

impl Default for RawEngine {
    fn default() -> Self {
        Self {
            method: "trapezoidal".into(),
            zupt_samples: 200,
            align_at_start: true,
            profile: EngineProfile::Iar.name().into(),
            estimator: None,
            auto_zupt: None,
            zv_window_samples: None,
            zv_alpha: crate::engine::ZV_ALPHA_DEFAULT,
        }
    }
}

#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawTable {
    /// Encoder polling rate.
    pub poll_hz: f64,
    /// Send the set-up sequence (address, MH, H, E, F, MA) at start.
    pub setup: bool,
    /// How long a move may take before it is aborted.
    pub move_timeout_s: f64,
    /// Soft limits, reported inches: a target or contour outside them is refused
    /// before any byte is sent. The simulated table's switches are at −0.25 and
    /// 11.75 in.
    pub travel_min_in: f64,
    pub travel_max_in: f64,
    /// A contour's peak speed and acceleration, and the point-to-point settings the
    /// set-up sends (F, MA), may not exceed these.
    pub max_speed_in_s: f64,
    pub max_accel_in_s2: f64,
}

impl Default for RawTable {
    fn default() -> Self {
        Self {
            poll_hz: 20.0,
            setup: true,
            move_timeout_s: 60.0,
            travel_min_in: 0.0,
            travel_max_in: 11.5,
            max_speed_in_s: 10.0,
            // Half a G: the standard move's 96.5 in/s² and MA7's 96.6 pass; the ±1 G
            // accelerometer range keeps a factor of two.
            max_accel_in_s2: 193.2,
        }
    }
}

/// A configuration error: the key and what is wrong with its value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key}: {message}")]
pub struct ConfigError {
    pub key: String,
    pub message: String,
}

/// A configuration error; its message bounded (`MESSAGE_CHARS`): a message may quote
/// a path or a parser's text of any length (`das.replay` quoted a path whole).
fn err(key: &str, message: impl Into<String>) -> ConfigError {
    ConfigError {
        key: key.into(),
        message: cut(&message.into(), MESSAGE_CHARS),
    }
}

/// Error messages quote at most this much of a bad key.
const QUOTE_CHARS: usize = 80;

/// A value as its error quotes it: as every error of the daemon's does
/// (`daemon::clip`, 64 characters and the length).
fn short(text: &str) -> String {
    super::clip(text)
}

/// A parser's message (which may quote the value) keeps its list of expected keys.
const MESSAGE_CHARS: usize = 300;

fn cut(text: &str, n: usize) -> String {
    match text.char_indices().nth(n) {
        Some((i, _)) => format!("{}…", &text[..i]),
        None => text.to_string(),
    }
}

/// A parser's message with each quoted string in it (`"…"`, or serde's `` `…` ``)
/// clipped as a value is (`short`): serde quotes the value it refused whole
/// ("invalid type: string \"…\", expected f64", "unknown variant `…`").
fn clip_quoted(msg: &str) -> String {
    let mut out = String::new();
    let mut rest = msg;
    while let Some(i) = rest.find(['"', '`']) {
        let quote = rest[i..].chars().next().unwrap_or('"');
        out.push_str(&rest[..=i]);
        rest = &rest[i + 1..];
        let mut escaped = false;
        let end = rest.char_indices().find_map(|(j, c)| {
            if escaped {
                escaped = false;
            } else if c == '\\' && quote == '"' {
                escaped = true;
            } else if c == quote {
                return Some(j);
            }
            None
        });
        let inner = &rest[..end.unwrap_or(rest.len())];
        out.push_str(&short(inner));
        match end {
            Some(j) => {
                out.push(quote);
                rest = &rest[j + 1..];
            }
            None => rest = "",
        }
    }
    out.push_str(rest);
    out
}

/// A key as the document would write it: bare if it can be, else quoted and escaped
/// (the empty key `""`, one with a newline), and at most `QUOTE_CHARS` long.
fn key_name(k: &str) -> String {
    let bare = k
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-');
    if bare && !k.is_empty() {
        cut(k, QUOTE_CHARS)
    } else {
        format!("{:?}", cut(k, QUOTE_CHARS))
    }
}

// The numeric keys' ranges (inclusive), checked by `validate` and documented in
// deploy/iard.toml. `das.rate_hz` is the chosen profile's (`check_rate`).

/// `table.poll_hz`: below 0.1 Hz the encoder attached to samples is older than 10 s;
/// 9600-baud 7E2 allows at most ~109 position queries a second.
pub const POLL_HZ: (f64, f64) = (0.1, 100.0);
/// `table.move_timeout_s`: the longest move (the full 11.75 in at the slowest jog) is
/// well inside an hour; 1e20 s overflowed the deadline's `Instant`.
pub const MOVE_TIMEOUT_S: (f64, f64) = (0.5, 3600.0);
/// `engine.zupt_samples`: the same bound a ZUPT request has.
pub const ZUPT_SAMPLES: (u32, u32) = (1, 1_000_000);
/// `engine.zv_window_samples`: 0 (off) up to the rest window's own maximum.
pub const ZV_WINDOW_SAMPLES: (u32, u32) = (0, crate::engine::REST_WINDOW_MAX_SAMPLES as u32);
/// `engine.zv_alpha`: a detector that calls rest wrongly in more than one window in
/// ten is not a detector.
pub const ZV_ALPHA_MAX: f64 = 0.1;
/// `rt.priority`: SCHED_FIFO's 1–99, 0 for none.
pub const RT_PRIORITY: (i32, i32) = (0, 99);
/// `stream.buffer_samples`.
pub const BUFFER_SAMPLES: (usize, usize) = (16, 1_000_000);
/// `stream.stall_s`: a tenth of a second (a few batches at the slowest useful rate)
/// to an hour (the longest a client may hold a subscription without asking).
pub const STALL_S: (f64, f64) = (0.1, 3600.0);
/// `connections.max`: one connection (the operator's) up to a million.
pub const CONNECTIONS_MAX: (u64, u64) = (1, 1_000_000);
/// `connections.handshake_s`: a tenth of a second (a loopback or LAN round trip with
/// room) to ten minutes.
pub const HANDSHAKE_S: (f64, f64) = (0.1, 600.0);
/// `hardware.card_base`: the card decodes 16 ports in the ISA I/O space (10 bits)
/// above the mainboard's 0x000–0x0FF, on a 16-port boundary.
pub const CARD_BASE: (u16, u16) = (0x100, 0x3F0);

fn float_in(key: &str, v: f64, (lo, hi): (f64, f64), unit: &str) -> Result<f64, ConfigError> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(err(key, format!("{v}: must be {lo} to {hi}{unit}")))
    }
}

fn int_in<T: PartialOrd + std::fmt::Display + Copy>(
    key: &str,
    v: T,
    (lo, hi): (T, T),
) -> Result<T, ConfigError> {
    if lo <= v && v <= hi {
        Ok(v)
    } else {
        Err(err(key, format!("{v}: must be {lo} to {hi}")))
    }
}

/// CPUs the kernel was configured with: `rt.cpu` must name one of them (a CPU beyond
/// `CPU_SETSIZE` aborted the daemon in `CPU_SET`).
fn cpus_configured() -> usize {
    // SAFETY: sysconf has no preconditions.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_CONF) };
    (n.max(1) as usize).min(libc::CPU_SETSIZE as usize)
}

/// The validated configuration: one typed section per TOML section, each validated
/// by itself (`validate` checks them in the document's order of concern and hands a
/// section what it needs of another: `[hardware]`'s presence).
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    /// The top-level keys: `listen`, `insecure`, `tokens`, and `[tls]`.
    pub server: ServerSection,
    pub state_dir: PathBuf,
    pub lab: LabSection,
    /// `[hardware]`: absent, the simulated (or virtual) lab.
    pub hardware: Option<HardwareSection>,
    pub das: DasSection,
    pub engine: EngineSection,
    pub table: TableSection,
    pub rt: RtConfig,
    pub stream: StreamSection,
    pub safety: SafetySection,
    pub connections: ConnectionsSection,
    pub auth: AuthSection,
    pub foxglove: FoxgloveSection,
    pub zenoh: ZenohSection,
    pub record: RecordSection,
    pub web: WebSection,
    /// `[arm]`: used when `lab.kind = "arm"`.
    pub arm: ArmSection,
}

/// Where and how iard serves: `listen`, `insecure`, `tokens`, `[tls]`.
/// **Invariant:** a non-loopback `listen` has TLS or `insecure`; every token is
/// sendable as a bearer header.
#[derive(Debug, Clone, PartialEq)]
pub struct ServerSection {
    pub listen: SocketAddr,
    pub insecure: bool,
    pub tokens: Vec<String>,
    pub tls: Option<super::tls::TlsFiles>,
}

impl ServerSection {
    pub fn validate(
        listen: &str,
        insecure: bool,
        tokens: Vec<String>,
        tls: Option<&RawTls>,
    ) -> Result<Self, ConfigError> {
        let listen: SocketAddr = listen.parse().map_err(|_| {
            err(
                "listen",
                format!("{:?} is not an address:port", short(listen)),
            )
        })?;
        let tls = match tls {
            Some(t) => Some(super::tls::TlsFiles::load(t)?),
            None => None,
        };
        // Tokens and positions in clear text on a network: only when asked for.
        if !listen.ip().to_canonical().is_loopback() && tls.is_none() && !insecure {
            return Err(err(
                "listen",
                format!(
                    "{listen} is not loopback: configure [tls] (cert, key), or set insecure = true (--insecure) to serve it in clear text"
                ),
            ));
        }
        // A token travels as `authorization: Bearer <token>`: visible ASCII only.
        for (i, t) in tokens.iter().enumerate() {
            let n = t.chars().count();
            if !(1..=256).contains(&n) || !t.bytes().all(|b| b.is_ascii_graphic()) {
                return Err(err(
                    &format!("tokens[{i}]"),
                    "a token is 1 to 256 visible ASCII characters (no spaces)",
                ));
            }
        }
        Ok(Self {
            listen,
            insecure,
            tokens,
            tls,
        })
    }
}

/// `[hardware]`: the real table's serial port and the AD1170 card's I/O base.
/// **Invariant:** a port named, a base the card can decode.
#[derive(Debug, Clone, PartialEq)]
pub struct HardwareSection {
    pub table_port: String,
    pub card_base: u16,
}

impl TryFrom<RawHardware> for HardwareSection {
    type Error = ConfigError;

    fn try_from(h: RawHardware) -> Result<Self, ConfigError> {
        if h.table_port.trim().is_empty() {
            return Err(err("hardware.table_port", "may not be empty"));
        }
        int_in("hardware.card_base", h.card_base, CARD_BASE)?;
        if h.card_base % 16 != 0 {
            return Err(err(
                "hardware.card_base",
                format!("{:#x}: must be a multiple of 0x10", h.card_base),
            ));
        }
        Ok(Self {
            table_port: h.table_port,
            card_base: h.card_base,
        })
    }
}

/// `[das]`: the converter. **Invariant:** the rate is the profile's to give, the
/// range and filter are the board's jumpers, a replay is read whole and checked
/// (`ReplayDas::check`).
#[derive(Debug, Clone, PartialEq)]
pub struct DasSection {
    pub profile: DasProfile,
    pub rate_hz: f64,
    /// `das.replay`, read whole and checked (`ReplayDas::check`).
    pub replay: Option<PathBuf>,
    /// The anti-alias filter (the modern profile's own 2000 Hz).
    pub filter_hz: f64,
    /// The preamp's gain, from `das.range_g` (the modern profile's own 2000 V/A).
    pub gain_v_per_a: f64,
}

impl DasSection {
    /// `hardware`: whether `[hardware]` is configured (the card is an AD1170, and a
    /// replay needs the simulated lab).
    pub fn validate(d: RawDas, hardware: bool) -> Result<Self, ConfigError> {
        // The lab's hardware is the AD1170 card; the modern profile is simulated
        // only, and running it over the card's driver would be a lie.
        if hardware && d.profile == DasProfile::Modern {
            return Err(err(
                "das.profile",
                "\"modern\" exists only in the simulated lab; with [hardware] the DAS is the AD1170 card (profile = \"ad1170\")",
            ));
        }
        if let Some(path) = &d.replay {
            if hardware {
                return Err(err(
                    "das.replay",
                    "a recording is replayed in the simulated lab; remove [hardware]",
                ));
            }
            // The whole file, as the replay will read it: a bad line anywhere is
            // refused here, naming it, not served up to it.
            crate::das::replay::ReplayDas::check(path, Some(d.rate_hz), 1.25)
                .map_err(|e| err("das.replay", e.message))?;
        }
        // The profile's own limits, before anything starts.
        let rate = match d.profile {
            DasProfile::Modern => crate::das::modern::check_rate(d.rate_hz),
            DasProfile::Ad1170 => crate::das::ad1170::driver::check_rate(d.rate_hz),
        };
        rate.map_err(|e| {
            err(
                "das.rate_hz",
                format!("{} (profile {:?})", e.message, d.profile),
            )
        })?;
        let gain_v_per_a = match (d.profile, d.range_g) {
            (DasProfile::Modern, _) => 2000.0,
            (_, r) if r == 1.0 => 4000.0,
            (_, r) if r == 0.5 => 8000.0,
            (_, r) => {
                return Err(err(
                    "das.range_g",
                    format!("{r}: the AD1170 board's jumpers give 1 or 0.5 G"),
                ));
            }
        };
        if d.profile == DasProfile::Ad1170 && d.filter_hz != 40.0 && d.filter_hz != 80.0 {
            return Err(err(
                "das.filter_hz",
                format!(
                    "{}: the AD1170 board's jumpers give 40 or 80 Hz",
                    d.filter_hz
                ),
            ));
        }
        Ok(Self {
            profile: d.profile,
            rate_hz: d.rate_hz,
            replay: d.replay,
            filter_hz: if d.profile == DasProfile::Modern {
                2000.0
            } else {
                d.filter_hz
            },
            gain_v_per_a,
        })
    }
}

/// `[engine]`: the estimator and its fixes. **Invariant:** `estimator` and
/// `auto_zupt` are the profile's where the keys were absent, and automatic fixes only
/// under the Kalman filter.
#[derive(Debug, Clone, PartialEq)]
pub struct EngineSection {
    pub method: Method,
    pub zupt_samples: u32,
    pub align_at_start: bool,
    /// `engine.profile`: what `estimator` and `auto_zupt` defaulted to.
    pub profile: EngineProfile,
    pub estimator: Estimator,
    pub auto_zupt: bool,
    pub zv_window_samples: Option<u32>,
    pub zv_alpha: f64,
}

impl TryFrom<RawEngine> for EngineSection {
    type Error = ConfigError;

    fn try_from(e: RawEngine) -> Result<Self, ConfigError> {
        let method = Method::from_name(&e.method).ok_or_else(|| {
            err(
                "engine.method",
                format!("{:?} is not an integrator", short(&e.method)),
            )
        })?;
        let profile = EngineProfile::from_name(&e.profile).ok_or_else(|| {
            err(
                "engine.profile",
                format!(
                    "{:?}: must be \"iar\" or \"report-1989\"",
                    short(&e.profile)
                ),
            )
        })?;
        let estimator = match &e.estimator {
            None => profile.estimator(),
            Some(name) => Estimator::from_name(name).ok_or_else(|| {
                err(
                    "engine.estimator",
                    format!("{:?}: must be \"formula\" or \"kalman\"", short(name)),
                )
            })?,
        };
        // An explicit formula estimator under the default profile turns the automatic
        // fixes off with it (the formulas have no zero-velocity measurement); asked
        // for explicitly, the combination is refused.
        let auto_zupt = match e.auto_zupt {
            Some(true) if estimator != Estimator::Kalman => {
                return Err(err(
                    "engine.auto_zupt",
                    "true needs estimator = \"kalman\" (the formulas have no zero-velocity measurement)",
                ));
            }
            Some(on) => on,
            None => profile.auto_zupt() && estimator == Estimator::Kalman,
        };
        if let Some(n) = e.zv_window_samples {
            int_in("engine.zv_window_samples", n, ZV_WINDOW_SAMPLES)?;
        }
        if !(e.zv_alpha > 0.0 && e.zv_alpha <= ZV_ALPHA_MAX) {
            return Err(err(
                "engine.zv_alpha",
                format!("{}: must be in (0, {ZV_ALPHA_MAX}]", e.zv_alpha),
            ));
        }
        int_in("engine.zupt_samples", e.zupt_samples, ZUPT_SAMPLES)?;
        Ok(Self {
            method,
            zupt_samples: e.zupt_samples,
            align_at_start: e.align_at_start,
            profile,
            estimator,
            auto_zupt,
            zv_window_samples: e.zv_window_samples,
            zv_alpha: e.zv_alpha,
        })
    }
}

/// `[table]`: polling, the set-up, move timeouts and the soft limits.
/// **Invariant:** the limits lie inside the table's switches and admit the set-up's
/// own speed and acceleration.
#[derive(Debug, Clone, PartialEq)]
pub struct TableSection {
    pub poll_hz: f64,
    /// Send the set-up sequence at start (`table.setup`).
    pub setup: bool,
    pub move_timeout_s: f64,
    pub limits: super::safety::SoftLimits,
}

impl TryFrom<RawTable> for TableSection {
    type Error = ConfigError;

    fn try_from(t: RawTable) -> Result<Self, ConfigError> {
        float_in("table.poll_hz", t.poll_hz, POLL_HZ, " Hz")?;
        float_in(
            "table.move_timeout_s",
            t.move_timeout_s,
            MOVE_TIMEOUT_S,
            " s",
        )?;
        for (key, v, lo, hi) in [
            ("table.travel_min_in", t.travel_min_in, -156.0, 156.0),
            ("table.travel_max_in", t.travel_max_in, -156.0, 156.0),
            ("table.max_speed_in_s", t.max_speed_in_s, 1e-3, 10.0),
            ("table.max_accel_in_s2", t.max_accel_in_s2, 1e-3, 1545.6),
        ] {
            in_interval(key, v, lo, hi)?;
        }
        if t.travel_min_in >= t.travel_max_in {
            return Err(err(
                "table.travel_max_in",
                format!(
                    "{}: must be above table.travel_min_in = {}",
                    t.travel_max_in, t.travel_min_in
                ),
            ));
        }
        check_inside_switches(&t)?;
        if t.setup {
            check_setup_fits(&t)?;
        }
        Ok(Self {
            poll_hz: t.poll_hz,
            setup: t.setup,
            move_timeout_s: t.move_timeout_s,
            limits: super::safety::SoftLimits {
                travel_min_in: t.travel_min_in,
                travel_max_in: t.travel_max_in,
                max_speed_in_s: t.max_speed_in_s,
                max_accel_in_s2: t.max_accel_in_s2,
            },
        })
    }
}

fn in_interval(key: &str, v: f64, lo: f64, hi: f64) -> Result<(), ConfigError> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(err(key, format!("{v}: must be in [{lo}, {hi}]")))
    }
}

/// Soft limits inside the switches: a target at or past one runs the table into it.
/// The switches are the table's (the simulated table models the report's Anorad axis:
/// 12 in of travel, homed 0.25 in from its − end).
fn check_inside_switches(t: &RawTable) -> Result<(), ConfigError> {
    let (switch_min_in, switch_max_in) =
        crate::table::sim::SimConfig::default().switches_reported_in();
    if t.travel_min_in <= switch_min_in {
        return Err(err(
            "table.travel_min_in",
            format!(
                "{}: at or past the table's −limit switch at {switch_min_in} in (homed); soft limits must lie inside the switches",
                t.travel_min_in
            ),
        ));
    }
    if t.travel_max_in >= switch_max_in {
        return Err(err(
            "table.travel_max_in",
            format!(
                "{}: at or past the table's +limit switch at {switch_max_in} in (homed); soft limits must lie inside the switches",
                t.travel_max_in
            ),
        ));
    }
    Ok(())
}

/// The point-to-point speed and acceleration the set-up sequence gives the controller
/// must fit the limits too.
fn check_setup_fits(t: &RawTable) -> Result<(), ConfigError> {
    use crate::table::protocol::{Command, Param};
    use crate::table::units::{f_to_velocity_in_s, ma_to_decel_in_s2};
    for c in crate::table::driver::DriverConfig::default().setup {
        match c {
            Command::MaxVelocity(f) if f_to_velocity_in_s(f) > t.max_speed_in_s => {
                return Err(err(
                    "table.max_speed_in_s",
                    format!(
                        "{}: below the set-up's point-to-point speed F{f} = {} in/s",
                        t.max_speed_in_s,
                        f_to_velocity_in_s(f)
                    ),
                ));
            }
            Command::Param(Param::Ma, n)
                if ma_to_decel_in_s2(n.clamp(0, 11) as u32) > t.max_accel_in_s2 =>
            {
                return Err(err(
                    "table.max_accel_in_s2",
                    format!(
                        "{}: below the set-up's acceleration MA{n} = {:.1} in/s²",
                        t.max_accel_in_s2,
                        ma_to_decel_in_s2(n.clamp(0, 11) as u32)
                    ),
                ));
            }
            _ => {}
        }
    }
    Ok(())
}

/// `[rt]`: a priority SCHED_FIFO has, CPUs the kernel was configured with.
fn validate_rt(rt: &RtConfig) -> Result<(), ConfigError> {
    int_in("rt.priority", rt.priority, RT_PRIORITY)?;
    if let Some(cpu) = rt.cpu {
        int_in("rt.cpu", cpu, (0, cpus_configured() - 1))?;
    }
    for (i, &cpu) in rt.runtime_cpus.iter().enumerate() {
        int_in(
            &format!("rt.runtime_cpus[{i}]"),
            cpu,
            (0, cpus_configured() - 1),
        )?;
    }
    Ok(())
}

/// `[stream]`: what subscribers are buffered and how long a pull may stay silent.
#[derive(Debug, Clone, PartialEq)]
pub struct StreamSection {
    pub buffer_samples: usize,
    pub stall_s: f64,
}

impl TryFrom<RawStream> for StreamSection {
    type Error = ConfigError;

    fn try_from(s: RawStream) -> Result<Self, ConfigError> {
        int_in("stream.buffer_samples", s.buffer_samples, BUFFER_SAMPLES)?;
        float_in("stream.stall_s", s.stall_s, STALL_S, " s")?;
        Ok(Self {
            buffer_samples: s.buffer_samples,
            stall_s: s.stall_s,
        })
    }
}

/// `[connections]`, as configured (`grpc::connections` fits `max` to the descriptor
/// limit).
#[derive(Debug, Clone, PartialEq)]
pub struct ConnectionsSection {
    pub max: u64,
    pub handshake_s: f64,
}

impl TryFrom<RawConnections> for ConnectionsSection {
    type Error = ConfigError;

    fn try_from(c: RawConnections) -> Result<Self, ConfigError> {
        int_in("connections.max", c.max, CONNECTIONS_MAX)?;
        float_in("connections.handshake_s", c.handshake_s, HANDSHAKE_S, " s")?;
        Ok(Self {
            max: c.max,
            handshake_s: c.handshake_s,
        })
    }
}

/// `[safety]`: the lease's TTL and the sampling loop's watchdog.
#[derive(Debug, Clone, PartialEq)]
pub struct SafetySection {
    pub lease_ttl_s: f64,
    pub watchdog_s: f64,
}

impl TryFrom<RawSafety> for SafetySection {
    type Error = ConfigError;

    fn try_from(s: RawSafety) -> Result<Self, ConfigError> {
        in_interval("safety.lease_ttl_s", s.lease_ttl_s, 0.05, 60.0)?;
        in_interval("safety.watchdog_s", s.watchdog_s, 0.05, 60.0)?;
        Ok(Self {
            lease_ttl_s: s.lease_ttl_s,
            watchdog_s: s.watchdog_s,
        })
    }
}

/// `[auth]`: `local_operators`, `certificate_operators` (no check of their own).
pub type AuthSection = RawAuth;

/// `[lab]`: the simulated lab. **Invariant:** its clock, injected faults and card
/// crystal are ones the configured lab has (none with `[hardware]`); `sensor` is the
/// datasheet's, or a noise model file applied.
#[derive(Debug, Clone, PartialEq)]
pub struct LabSection {
    pub seed: u64,
    pub char_timing: bool,
    /// `lab.das_clock_ppm`.
    pub das_clock_ppm: f64,
    pub fault_injection: bool,
    pub inject: Vec<crate::lab::faults::ScheduledFault>,
    pub clock: LabClock,
    /// The simulated sensor (datasheet defaults, or a noise model file applied).
    pub sensor: crate::sensor::Qa2000Params,
    /// `lab.kind`.
    pub kind: LabKind,
}

impl LabSection {
    /// `hardware`: whether `[hardware]` is configured (then there is no lab).
    pub fn validate(l: RawLab, hardware: bool) -> Result<Self, ConfigError> {
        if l.clock == LabClock::Virtual && hardware {
            return Err(err(
                "lab.clock",
                "\"virtual\" is the simulated lab's; remove [hardware] or use \"real-time\"",
            ));
        }
        check_injections(&l, hardware)?;
        if l.kind == LabKind::Arm {
            if hardware {
                return Err(err(
                    "lab.kind",
                    "\"arm\" is a simulated arm: remove [hardware] (the hardware is the table)",
                ));
            }
            if l.clock == LabClock::Virtual {
                return Err(err(
                    "lab.kind",
                    "\"arm\" runs on the wall clock (lab.clock = \"real-time\"); its virtual runs are `iarctl arm iso9283 --virtual`",
                ));
            }
            if !l.inject.is_empty() || l.fault_injection {
                return Err(err(
                    "lab.kind",
                    "\"arm\": faults are injected into the table's lab only (lab.inject, lab.fault_injection)",
                ));
            }
        }
        let ppm = l.das_clock_ppm;
        if !(ppm.is_finite() && ppm.abs() <= 1000.0) {
            return Err(err(
                "lab.das_clock_ppm",
                format!("{ppm}: must be within ±1000 ppm"),
            ));
        }
        if ppm != 0.0 && (hardware || l.clock == LabClock::Virtual) {
            return Err(err(
                "lab.das_clock_ppm",
                format!(
                    "{ppm}: the emulated card's crystal exists in the real-time simulated lab only"
                ),
            ));
        }
        let mut sensor = crate::sensor::Qa2000Params::default();
        if let Some(path) = &l.sensor_model {
            crate::characterise::model::SensorNoiseModel::load(path)
                .map_err(|e| err("lab.sensor_model", e.to_string()))?
                .apply(&mut sensor);
        }
        Ok(Self {
            seed: l.seed,
            char_timing: l.char_timing,
            das_clock_ppm: ppm,
            fault_injection: l.fault_injection,
            inject: l.inject,
            clock: l.clock,
            sensor,
            kind: l.kind,
        })
    }
}

/// `lab.inject`: faults the configured lab can take, each valid.
fn check_injections(l: &RawLab, hardware: bool) -> Result<(), ConfigError> {
    if l.clock == LabClock::Virtual {
        if let Some((i, f)) = l.inject.iter().enumerate().find(|(_, f)| {
            use crate::lab::faults::FaultInjection as F;
            !matches!(
                f.kind,
                F::SamplerFreeze | F::GarbageBytes | F::ControllerReset | F::LimitHit
            )
        }) {
            return Err(err(
                &format!("lab.inject[{i}].kind"),
                format!(
                    "{:?} is injected into the real-time lab only (its serial line's timing and card); the virtual lab takes sampler-freeze, garbage-bytes, controller-reset and limit-hit",
                    f.kind
                ),
            ));
        }
    }
    if !l.inject.is_empty() && hardware {
        return Err(err(
            "lab.inject",
            "faults are injected into the simulated lab only",
        ));
    }
    for (i, f) in l.inject.iter().enumerate() {
        f.validate()
            .map_err(|m| err(&format!("lab.inject[{i}]"), m))?;
    }
    Ok(())
}

impl RawConfig {
    /// Parses TOML; unknown keys and bad types are refused with the full dotted key
    /// named (`das.rate_hz`), syntax errors with their line.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let line_of = |e: &toml::de::Error| {
            e.span().map_or_else(
                || "config".to_string(),
                |s| {
                    let line = text.as_bytes()[..s.start.min(text.len())]
                        .iter()
                        .filter(|&&b| b == b'\n')
                        .count();
                    format!("line {}", line + 1)
                },
            )
        };
        let de = toml::Deserializer::parse(text)
            .map_err(|e| err(&line_of(&e), clip_quoted(e.message().trim())))?;
        serde_path_to_error::deserialize(de).map_err(|e| {
            // The path ends at the offending key (an unknown one included), each
            // segment written as the document would write it.
            let mut key = String::new();
            for seg in e.path().iter() {
                use serde_path_to_error::Segment;
                match seg {
                    Segment::Seq { index } => key.push_str(&format!("[{index}]")),
                    Segment::Map { key: k } | Segment::Enum { variant: k } => {
                        if !key.is_empty() {
                            key.push('.');
                        }
                        key.push_str(&key_name(k));
                    }
                    Segment::Unknown => key.push_str(if key.is_empty() { "?" } else { ".?" }),
                }
            }
            let inner = e.into_inner();
            if key.is_empty() {
                key = line_of(&inner);
            }
            err(&key, clip_quoted(inner.message().trim()))
        })
    }

    /// Each section validated by itself, in this order (the first error found is the
    /// one reported).
    pub fn validate(self) -> Result<Config, ConfigError> {
        let server =
            ServerSection::validate(&self.listen, self.insecure, self.tokens, self.tls.as_ref())?;
        let hardware = self.hardware.map(HardwareSection::try_from).transpose()?;
        let das = DasSection::validate(self.das, hardware.is_some())?;
        let engine = EngineSection::try_from(self.engine)?;
        let table = TableSection::try_from(self.table)?;
        validate_rt(&self.rt)?;
        let stream = StreamSection::try_from(self.stream)?;
        let connections = ConnectionsSection::try_from(self.connections)?;
        let safety = SafetySection::try_from(self.safety)?;
        let lab = LabSection::validate(self.lab, hardware.is_some())?;
        let foxglove = FoxgloveSection::try_from(self.foxglove)?;
        let zenoh = ZenohSection::try_from(self.zenoh)?;
        let state_dir = self.state_dir.unwrap_or_else(default_state_dir);
        if state_dir.as_os_str().is_empty() {
            return Err(err("state_dir", "may not be empty"));
        }
        let record = RecordSection::validate(self.record, &state_dir)?;
        let web = WebSection::validate(self.web, server.tls.is_some())?;
        let arm = ArmSection::try_from(self.arm)?;
        Ok(Config {
            server,
            state_dir,
            lab,
            hardware,
            das,
            engine,
            table,
            rt: self.rt,
            stream,
            safety,
            connections,
            auth: self.auth,
            foxglove,
            zenoh,
            record,
            web,
            arm,
        })
    }
}

/// `$STATE_DIRECTORY` (systemd), else `$XDG_STATE_HOME/iard`, else `~/.local/state/iard`.
pub fn default_state_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("STATE_DIRECTORY") {
        return PathBuf::from(d);
    }
    std::env::var_os("XDG_STATE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/state")))
        .unwrap_or_else(std::env::temp_dir)
        .join("iard")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bad(t: &str) -> ConfigError {
        match RawConfig::from_toml(t) {
            Ok(r) => r.validate().unwrap_err(),
            Err(e) => e,
        }
    }

    #[test]
    fn empty_config_is_the_simulated_lab_on_loopback() {
        let c = RawConfig::from_toml("").unwrap().validate().unwrap();
        assert_eq!(c.server.listen.to_string(), "127.0.0.1:50051");
        assert!(c.hardware.is_none() && c.server.tls.is_none());
        assert_eq!(
            (c.das.profile, c.das.rate_hz, c.das.gain_v_per_a),
            (DasProfile::Ad1170, 300.0, 4000.0)
        );
        // The best by default: the Kalman filter with fixes at detected rest.
        assert_eq!(
            (c.engine.profile, c.engine.estimator, c.engine.auto_zupt),
            (EngineProfile::Iar, Estimator::Kalman, true)
        );
        let parse = |t: &str| RawConfig::from_toml(t).unwrap().validate().unwrap();
        // The report's behaviour is one switch away.
        let r = parse("[engine]\nprofile = \"report-1989\"");
        assert_eq!(
            (r.engine.estimator, r.engine.auto_zupt),
            (Estimator::Formula, false)
        );
        // An explicit key wins over its profile's default.
        let f = parse("[engine]\nestimator = \"formula\"");
        assert_eq!(
            (f.engine.estimator, f.engine.auto_zupt),
            (Estimator::Formula, false)
        );
        let k = parse("[engine]\nprofile = \"report-1989\"\nestimator = \"kalman\"");
        assert_eq!(
            (k.engine.estimator, k.engine.auto_zupt),
            (Estimator::Kalman, false)
        );
        let m = parse("[engine]\nauto_zupt = false");
        assert_eq!(
            (m.engine.estimator, m.engine.auto_zupt),
            (Estimator::Kalman, false)
        );
    }

    /// `::ffff:127.0.0.1` is loopback (it was refused as a network address without
    /// TLS); `::ffff:192.0.2.1` is not.
    #[test]
    fn a_v4_mapped_loopback_listen_address_is_loopback() {
        let c = RawConfig::from_toml("listen = \"[::ffff:127.0.0.1]:50051\"")
            .unwrap()
            .validate()
            .unwrap();
        assert_eq!(c.server.listen.to_string(), "[::ffff:127.0.0.1]:50051");
        assert_eq!(bad("listen = \"[::ffff:192.0.2.1]:50051\"").key, "listen");
    }

    #[test]
    fn connections_and_auth_keys_are_ranged_and_named() {
        let c = RawConfig::from_toml("").unwrap().validate().unwrap();
        assert_eq!((c.connections.max, c.connections.handshake_s), (1024, 5.0));
        assert!(c.auth.local_operators && c.auth.certificate_operators);
        for (text, key) in [
            ("[connections]\nmax = 0", "connections.max"),
            (
                "[connections]\nhandshake_s = 0.0",
                "connections.handshake_s",
            ),
            (
                "[connections]\nhandshake_s = nan",
                "connections.handshake_s",
            ),
            (
                "[connections]\nhandshake_s = 1e9",
                "connections.handshake_s",
            ),
            ("[auth]\nlocal_operators = \"no\"", "auth.local_operators"),
            ("[auth]\noperators = false", "auth.operators"),
        ] {
            let e = bad(text);
            assert_eq!(e.key, key, "{text}: {e}");
        }
    }

    #[test]
    fn the_cards_crystal_is_ranged_and_real_time_lab_only() {
        let c = RawConfig::from_toml("[lab]\ndas_clock_ppm = -50.0")
            .unwrap()
            .validate()
            .unwrap();
        assert_eq!(c.lab.das_clock_ppm, -50.0);
        for text in [
            "[lab]\ndas_clock_ppm = 1500.0",
            "[lab]\ndas_clock_ppm = nan",
            "[lab]\ndas_clock_ppm = 20.0\nclock = \"virtual\"",
            "[lab]\ndas_clock_ppm = 20.0\n[hardware]\ntable_port = \"/dev/ttyS0\"",
        ] {
            let e = bad(text);
            assert_eq!(e.key, "lab.das_clock_ppm", "{text}: {e}");
        }
    }

    #[test]
    fn unknown_keys_and_bad_values_are_named() {
        assert_eq!(bad("lisen = \"x\"").key, "lisen");
        assert_eq!(bad("[das]\nrate = 3").key, "das.rate");
        assert_eq!(bad("[das]\nfilter_hz = 60").key, "das.filter_hz");
        assert_eq!(bad("[engine]\nmethod = \"euler\"").key, "engine.method");
        assert_eq!(bad("listen = \"0.0.0.0:50051\"").key, "listen");
        assert_eq!(bad("tokens = [\"ok\", \"\"]").key, "tokens[1]");
        assert_eq!(bad("tokens = [\"two words\"]").key, "tokens[0]");
        // Tokens alone no longer open a network listener: they would travel in clear.
        assert_eq!(
            bad("listen = \"0.0.0.0:1\"\ntokens = [\"s3cret\"]").key,
            "listen"
        );
        assert_eq!(
            bad("[engine]\nestimator = \"smoother\"").key,
            "engine.estimator"
        );
        assert!(
            RawConfig::from_toml("listen = \"0.0.0.0:1\"\ninsecure = true")
                .unwrap()
                .validate()
                .is_ok()
        );
    }

    /// The crashes and late failures of issue 10, each now refused at load with its key.
    #[test]
    fn values_that_crashed_the_daemon_are_refused_with_the_key() {
        for (text, key) in [
            // Instant + 1e20 s overflowed (panic, exit 101).
            ("[table]\nmove_timeout_s = 1e20", "table.move_timeout_s"),
            // 1 / 1e-300 s is not a Duration (panic, exit 101).
            ("[table]\npoll_hz = 1e-300", "table.poll_hz"),
            // CPU_SET(1024) indexes past cpu_set_t (abort, exit 134).
            ("[rt]\ncpu = 1024", "rt.cpu"),
            ("[rt]\nruntime_cpus = [0, 1024]", "rt.runtime_cpus[1]"),
            // The AD1170 counter's slowest is 2 MHz / 65535 = 30.5 Hz (was exit 1, late).
            ("[das]\nrate_hz = 10", "das.rate_hz"),
            // The modern profile's fastest is 20 kHz / 4 = 5 kHz.
            ("[das]\nprofile = \"modern\"\nrate_hz = 5001", "das.rate_hz"),
            // The AD1170 pair's fastest is 493.8 Hz (converter timing).
            ("[das]\nrate_hz = 600", "das.rate_hz"),
            ("[das]\nrate_hz = nan", "das.rate_hz"),
            ("[engine]\nzupt_samples = 0", "engine.zupt_samples"),
            (
                "[engine]\nprofile = \"report-1989\"\nauto_zupt = true",
                "engine.auto_zupt",
            ),
            (
                "[engine]\nestimator = \"formula\"\nauto_zupt = true",
                "engine.auto_zupt",
            ),
            ("[engine]\nprofile = \"kalman\"", "engine.profile"),
            ("[engine]\nzv_alpha = 0.5", "engine.zv_alpha"),
            ("[engine]\nzv_alpha = 0", "engine.zv_alpha"),
            (
                "[engine]\nzv_window_samples = 513",
                "engine.zv_window_samples",
            ),
            ("[das]\nreplay = \"/nonexistent/run.csv\"", "das.replay"),
            (
                "[lab]\nclock = \"virtual\"\n[[lab.inject]]\nat_s = 1\nkind = \"sampler-freeze\"\n[[lab.inject]]\nat_s = 2\nkind = \"das-stall\"",
                "lab.inject[1].kind",
            ),
            ("[engine]\nzupt_samples = 1000001", "engine.zupt_samples"),
            ("[rt]\npriority = 100", "rt.priority"),
            ("[rt]\npriority = -1", "rt.priority"),
            ("[stream]\nbuffer_samples = 15", "stream.buffer_samples"),
            ("[stream]\nstall_s = 0.09", "stream.stall_s"),
            ("[stream]\nstall_s = 3601", "stream.stall_s"),
            ("[stream]\nstall_s = nan", "stream.stall_s"),
            (
                "[hardware]\ntable_port = \"/dev/ttyS0\"\ncard_base = 0x385",
                "hardware.card_base",
            ),
            (
                "[hardware]\ntable_port = \"/dev/ttyS0\"\ncard_base = 0x3f8",
                "hardware.card_base",
            ),
            ("[hardware]\ntable_port = \"\"", "hardware.table_port"),
            (
                "[hardware]\ntable_port = \"/dev/ttyS0\"\n[das]\nprofile = \"modern\"\nrate_hz = 5000",
                "das.profile",
            ),
            (
                "[tls]\ncert = \"/nonexistent/c.pem\"\nkey = \"/nonexistent/k.pem\"",
                "tls.cert",
            ),
            // A device is not a PEM file (reading /dev/zero would never end).
            (
                "[tls]\ncert = \"/dev/zero\"\nkey = \"/dev/zero\"",
                "tls.cert",
            ),
            ("[tls]\ncert = \"/etc\"\nkey = \"/etc\"", "tls.cert"),
        ] {
            let e = bad(text);
            assert_eq!(e.key, key, "{text}: {e}");
        }
        // The edges of each range are accepted (the ranges are inclusive).
        for ok in [
            "[table]\nmove_timeout_s = 3600\npoll_hz = 0.1",
            "[table]\nmove_timeout_s = 0.5\npoll_hz = 100",
            "[rt]\ncpu = 0\npriority = 99",
            "[das]\nprofile = \"modern\"\nrate_hz = 5000",
            "[das]\nrate_hz = 31",
            "[stream]\nstall_s = 0.1",
            "[stream]\nstall_s = 3600",
            "[hardware]\ntable_port = \"/dev/ttyS0\"\ncard_base = 0x3f0",
        ] {
            RawConfig::from_toml(ok).unwrap().validate().unwrap();
        }
    }

    #[test]
    fn wrong_types_name_the_dotted_key_not_the_value() {
        for (text, key) in [
            ("[das]\nrate_hz = \"fast\"", "das.rate_hz"),
            ("[rt]\ncpu = \"one\"", "rt.cpu"),
            ("[rt]\nruntime_cpus = 1", "rt.runtime_cpus"),
            ("[rt]\npriority = 1e3", "rt.priority"),
            ("[lab]\nseed = -1", "lab.seed"),
            (
                "[hardware]\ntable_port = \"x\"\ncard_base = 70000",
                "hardware.card_base",
            ),
            ("tokens = [\"a\", 3]", "tokens[1]"),
            ("das = 3", "das"),
            ("[hardware]\ncard_base = 0x380", "hardware"),
        ] {
            let e = RawConfig::from_toml(text).unwrap_err();
            assert_eq!(e.key, key, "{text}: {e}");
        }
        // Unknown keys as TOML writes them: the empty key (found by the config_loader
        // fuzz target: it was named ""), a newline escaped, a long one cut.
        assert_eq!(RawConfig::from_toml("''=''").unwrap_err().key, "\"\"");
        assert_eq!(
            RawConfig::from_toml("[das]\n\"a\\nb\" = 1")
                .unwrap_err()
                .key,
            "das.\"a\\nb\""
        );
        let long = "k".repeat(1000);
        let e = RawConfig::from_toml(&format!("{long} = 1")).unwrap_err();
        assert_eq!(e.key, format!("{}…", &long[..80]));
        let e = RawConfig::from_toml("[das]\nrate_hz = 3\nrate_hz = 4").unwrap_err();
        assert_eq!(e.key, "line 3", "{e}");
    }

    /// The keys deploy/iard.toml documents (commented-out ones included), dotted.
    fn documented_keys() -> Vec<String> {
        let text = include_str!("../../deploy/iard.toml");
        let mut section = String::new();
        let mut keys = Vec::new();
        // Keys under an array of tables (`[[lab.inject]]`) are not plain dotted keys.
        let mut in_array = false;
        for line in text.lines() {
            let l = line.trim_start_matches('#').trim();
            if l.starts_with("[[") {
                in_array = true;
            } else if let Some(s) = l.strip_prefix('[').and_then(|r| r.strip_suffix(']')) {
                in_array = false;
                section = s.to_string();
                keys.push(section.clone());
            } else if in_array {
                continue;
            } else if let Some((k, _)) = l.split_once('=') {
                let k = k.trim();
                if !k.is_empty() && k.chars().all(|c| c.is_ascii_lowercase() || c == '_') {
                    keys.push(if section.is_empty() {
                        k.to_string()
                    } else {
                        format!("{section}.{k}")
                    });
                }
            }
        }
        keys
    }

    use proptest::prelude::*;

    fn value() -> impl Strategy<Value = toml::Value> {
        use toml::Value as V;
        let scalar = prop_oneof![
            any::<i64>().prop_map(V::Integer),
            (-3i64..2000).prop_map(V::Integer),
            prop::sample::select(vec![0x380i64, 0x100, 1024, 65536, 1_000_000, 5000, 16])
                .prop_map(V::Integer),
            any::<f64>().prop_map(V::Float),
            prop::sample::select(vec![
                1e20,
                1e-300,
                0.0,
                -0.0,
                0.5,
                1.0,
                40.0,
                80.0,
                300.0,
                493.8,
                5000.0,
                3600.0,
                f64::NAN,
                f64::INFINITY,
                f64::NEG_INFINITY,
                f64::MIN_POSITIVE,
            ])
            .prop_map(V::Float),
            any::<bool>().prop_map(V::Boolean),
            prop::sample::select(vec![
                "",
                "fast",
                "modern",
                "ad1170",
                "trapezoidal",
                "simpson",
                "127.0.0.1:0",
                "0.0.0.0:1",
                "[::1]:5",
                "/dev/null",
                "/nonexistent",
                " ",
            ])
            .prop_map(|s| V::String(s.into())),
            ".{0,12}".prop_map(V::String),
        ];
        scalar.prop_recursive(2, 8, 4, |inner| {
            prop_oneof![
                prop::collection::vec(inner.clone(), 0..4).prop_map(V::Array),
                prop::collection::btree_map("[a-z_]{1,8}", inner, 0..3)
                    .prop_map(|m| V::Table(m.into_iter().collect())),
            ]
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]

        /// Random documents over the real keys (and a few unknown ones) with random
        /// values and types: load + validate never panics, and every error names a
        /// key of the document (a documented key, its array element, or the unknown
        /// key itself).
        #[test]
        fn the_loader_never_panics_and_names_a_real_key(
            entries in prop::collection::vec(
                (prop::sample::select(documented_keys()), value()), 0..8),
            unknown in prop::option::of("[a-z]{1,6}"),
        ) {
            let mut doc = toml::Table::new();
            for (key, v) in &entries {
                match key.split_once('.') {
                    None => { doc.insert(key.clone(), v.clone()); }
                    Some((sec, k)) => {
                        let t = doc.entry(sec.to_string())
                            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
                        if let toml::Value::Table(t) = t {
                            t.insert(k.to_string(), v.clone());
                        }
                    }
                }
            }
            let mut known = documented_keys();
            if let Some(u) = &unknown {
                doc.insert(format!("x{u}"), toml::Value::Integer(1));
                known.push(format!("x{u}"));
            }
            let text = toml::to_string(&doc).unwrap();
            if let Err(e) = RawConfig::from_toml(&text).and_then(RawConfig::validate) {
                // Inside a documented key: its array elements, or a key of a value
                // that was given as a table.
                let named = known.iter().any(|k| {
                    e.key == *k
                        || e.key.strip_prefix(k.as_str()).is_some_and(|r| r.starts_with('[') || r.starts_with('.'))
                });
                prop_assert!(named, "{e} in\n{text}");
                prop_assert!(e.message.chars().count() < 400, "{e}");
            }
        }
    }

    #[test]
    fn soft_limits_are_ranged_and_must_admit_the_setup() {
        let bad = |t: &str| RawConfig::from_toml(t).unwrap().validate().unwrap_err().key;
        assert_eq!(bad("[table]\ntravel_max_in = -1"), "table.travel_max_in");
        // Past the switches (−0.25 and 11.75 in homed): a move to −0.9 would hit one.
        assert_eq!(bad("[table]\ntravel_min_in = -1"), "table.travel_min_in");
        assert_eq!(bad("[table]\ntravel_min_in = -0.25"), "table.travel_min_in");
        assert_eq!(bad("[table]\ntravel_max_in = 11.75"), "table.travel_max_in");
        assert_eq!(bad("[table]\ntravel_max_in = 20"), "table.travel_max_in");
        assert!(
            RawConfig::from_toml("[table]\ntravel_min_in = -0.2\ntravel_max_in = 11.7")
                .and_then(|r| r.validate())
                .is_ok()
        );
        assert_eq!(
            bad("[table]\nmax_speed_in_s = 1e300"),
            "table.max_speed_in_s"
        );
        // F1000 = 10 in/s and MA7 = 386.4/512·2⁷ = 96.6 in/s² are sent at set-up.
        assert_eq!(bad("[table]\nmax_speed_in_s = 9.5"), "table.max_speed_in_s");
        assert_eq!(
            bad("[table]\nmax_accel_in_s2 = 96"),
            "table.max_accel_in_s2"
        );
        assert_eq!(bad("[safety]\nlease_ttl_s = 0"), "safety.lease_ttl_s");
        let ok = RawConfig::from_toml("[table]\nmax_accel_in_s2 = 96.7")
            .unwrap()
            .validate()
            .unwrap();
        assert_eq!(ok.table.limits.travel_max_in, 11.5);
    }
}
