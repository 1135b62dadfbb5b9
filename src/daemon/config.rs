//! iard's configuration: a serde `RawConfig` from TOML (unknown keys refused), then
//! `validate()` into the typed values each subsystem is handed. Every key and its
//! default is documented in `deploy/iard.toml`.

use crate::dsp::Method;
use crate::engine::Estimator;
use crate::lab::DasProfile;
use crate::sampler::RtConfig;
use std::net::SocketAddr;
use std::path::PathBuf;

#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawConfig {
    pub listen: String,
    pub insecure: bool,
    pub tokens: Vec<String>,
    pub state_dir: Option<PathBuf>,
    pub lab: RawLab,
    pub hardware: Option<RawHardware>,
    pub das: RawDas,
    pub engine: RawEngine,
    pub table: RawTable,
    pub rt: RtConfig,
    pub stream: RawStream,
    pub safety: RawSafety,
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

#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawStream {
    /// Samples buffered for subscribers; a subscriber further behind gets a gap count.
    pub buffer_samples: usize,
}

impl Default for RawStream {
    fn default() -> Self {
        Self {
            buffer_samples: 8192,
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
            lab: RawLab::default(),
            hardware: None,
            das: RawDas::default(),
            engine: RawEngine::default(),
            table: RawTable::default(),
            rt: RtConfig::default(),
            stream: RawStream::default(),
            safety: RawSafety::default(),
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
}

impl Default for RawLab {
    fn default() -> Self {
        Self {
            seed: 1,
            char_timing: false,
            fault_injection: false,
            inject: Vec::new(),
            sensor_model: None,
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
}

impl Default for RawDas {
    fn default() -> Self {
        Self {
            profile: DasProfile::Ad1170,
            rate_hz: 300.0,
            filter_hz: 40.0,
            range_g: 1.0,
        }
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
    /// `formula` (the report's compensation) or `kalman`.
    pub estimator: String,
}

impl Default for RawEngine {
    fn default() -> Self {
        Self {
            method: "trapezoidal".into(),
            zupt_samples: 200,
            align_at_start: true,
            estimator: "formula".into(),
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

fn err(key: &str, message: impl Into<String>) -> ConfigError {
    ConfigError {
        key: key.into(),
        message: message.into(),
    }
}

/// The validated configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct Config {
    pub listen: SocketAddr,
    pub insecure: bool,
    pub tokens: Vec<String>,
    pub state_dir: PathBuf,
    pub seed: u64,
    pub char_timing: bool,
    pub hardware: Option<RawHardware>,
    pub das: DasProfile,
    pub rate_hz: f64,
    pub filter_hz: f64,
    pub gain_v_per_a: f64,
    pub method: Method,
    pub zupt_samples: u32,
    pub align_at_start: bool,
    pub estimator: Estimator,
    pub poll_hz: f64,
    pub table_setup: bool,
    pub move_timeout_s: f64,
    pub rt: RtConfig,
    pub stream_buffer_samples: usize,
    pub limits: super::safety::SoftLimits,
    pub lease_ttl_s: f64,
    pub watchdog_s: f64,
    pub fault_injection: bool,
    pub inject: Vec<crate::lab::faults::ScheduledFault>,
    /// The simulated sensor (datasheet defaults, or a noise model file applied).
    pub sensor: crate::sensor::Qa2000Params,
}

impl RawConfig {
    /// Parses TOML; unknown keys and bad types are refused with the key named.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| {
            let msg = e.message().to_string();
            // toml names the key in unknown-field messages; keep its span for the rest.
            let key = msg
                .strip_prefix("unknown field `")
                .and_then(|r| r.split('`').next())
                .map(str::to_string)
                .unwrap_or_else(|| {
                    e.span().map_or("config".into(), |s| {
                        text.get(s).unwrap_or("config").to_string()
                    })
                });
            err(&key, msg.trim().to_string())
        })
    }

    pub fn validate(self) -> Result<Config, ConfigError> {
        let listen: SocketAddr = self.listen.parse().map_err(|_| {
            err(
                "listen",
                format!("{:?} is not an address:port", self.listen),
            )
        })?;
        if !listen.ip().is_loopback() && self.tokens.is_empty() && !self.insecure {
            return Err(err(
                "listen",
                format!("{listen} is not loopback: configure tokens, or start with --insecure"),
            ));
        }
        if self.tokens.iter().any(|t| t.trim().is_empty()) {
            return Err(err("tokens", "a token may not be empty"));
        }
        let d = &self.das;
        if !(d.rate_hz.is_finite() && d.rate_hz > 0.0) {
            return Err(err(
                "das.rate_hz",
                format!("{} must be a positive number", d.rate_hz),
            ));
        }
        let gain = match (d.profile, d.range_g) {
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
        let method = Method::from_name(&self.engine.method).ok_or_else(|| {
            err(
                "engine.method",
                format!("{:?} is not an integrator", self.engine.method),
            )
        })?;
        let estimator = Estimator::from_name(&self.engine.estimator).ok_or_else(|| {
            err(
                "engine.estimator",
                format!(
                    "{:?}: must be \"formula\" or \"kalman\"",
                    self.engine.estimator
                ),
            )
        })?;
        if self.engine.zupt_samples == 0 {
            return Err(err("engine.zupt_samples", "0: must be at least 1"));
        }
        if !(self.table.poll_hz.is_finite()
            && self.table.poll_hz > 0.0
            && self.table.poll_hz <= 100.0)
        {
            return Err(err(
                "table.poll_hz",
                format!("{}: must be in (0, 100]", self.table.poll_hz),
            ));
        }
        if !(self.table.move_timeout_s.is_finite() && self.table.move_timeout_s > 0.0) {
            return Err(err(
                "table.move_timeout_s",
                format!("{}: must be positive", self.table.move_timeout_s),
            ));
        }
        if !(0..=99).contains(&self.rt.priority) {
            return Err(err(
                "rt.priority",
                format!("{}: must be 0 (off) to 99", self.rt.priority),
            ));
        }
        if !(16..=1_000_000).contains(&self.stream.buffer_samples) {
            return Err(err(
                "stream.buffer_samples",
                format!("{}: must be 16 to 1000000", self.stream.buffer_samples),
            ));
        }
        let t = &self.table;
        for (key, v, lo, hi) in [
            ("table.travel_min_in", t.travel_min_in, -156.0, 156.0),
            ("table.travel_max_in", t.travel_max_in, -156.0, 156.0),
            ("table.max_speed_in_s", t.max_speed_in_s, 1e-3, 10.0),
            ("table.max_accel_in_s2", t.max_accel_in_s2, 1e-3, 1545.6),
            ("safety.lease_ttl_s", self.safety.lease_ttl_s, 0.05, 60.0),
            ("safety.watchdog_s", self.safety.watchdog_s, 0.05, 60.0),
        ] {
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err(err(key, format!("{v}: must be in [{lo}, {hi}]")));
            }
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
        // The point-to-point speed and acceleration the set-up sequence gives the
        // controller must fit the limits too.
        if t.setup {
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
        }
        if !self.lab.inject.is_empty() && self.hardware.is_some() {
            return Err(err(
                "lab.inject",
                "faults are injected into the simulated lab only",
            ));
        }
        for (i, f) in self.lab.inject.iter().enumerate() {
            f.validate()
                .map_err(|m| err(&format!("lab.inject[{i}]"), m))?;
        }
        let mut sensor = crate::sensor::Qa2000Params::default();
        if let Some(path) = &self.lab.sensor_model {
            crate::characterise::model::SensorNoiseModel::load(path)
                .map_err(|e| err("lab.sensor_model", e.to_string()))?
                .apply(&mut sensor);
        }
        let state_dir = self.state_dir.clone().unwrap_or_else(default_state_dir);
        Ok(Config {
            listen,
            insecure: self.insecure,
            tokens: self.tokens,
            state_dir,
            seed: self.lab.seed,
            char_timing: self.lab.char_timing,
            hardware: self.hardware,
            das: d.profile,
            rate_hz: d.rate_hz,
            filter_hz: if d.profile == DasProfile::Modern {
                2000.0
            } else {
                d.filter_hz
            },
            gain_v_per_a: gain,
            method,
            zupt_samples: self.engine.zupt_samples,
            estimator,
            align_at_start: self.engine.align_at_start,
            poll_hz: self.table.poll_hz,
            table_setup: self.table.setup,
            move_timeout_s: self.table.move_timeout_s,
            rt: self.rt,
            stream_buffer_samples: self.stream.buffer_samples,
            limits: super::safety::SoftLimits {
                travel_min_in: self.table.travel_min_in,
                travel_max_in: self.table.travel_max_in,
                max_speed_in_s: self.table.max_speed_in_s,
                max_accel_in_s2: self.table.max_accel_in_s2,
            },
            lease_ttl_s: self.safety.lease_ttl_s,
            watchdog_s: self.safety.watchdog_s,
            fault_injection: self.lab.fault_injection,
            inject: self.lab.inject,
            sensor,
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

    #[test]
    fn empty_config_is_the_simulated_lab_on_loopback() {
        let c = RawConfig::from_toml("").unwrap().validate().unwrap();
        assert_eq!(c.listen.to_string(), "127.0.0.1:50051");
        assert!(c.hardware.is_none());
        assert_eq!(
            (c.das, c.rate_hz, c.gain_v_per_a),
            (DasProfile::Ad1170, 300.0, 4000.0)
        );
        assert_eq!(c.estimator, Estimator::Formula);
        let k = RawConfig::from_toml("[engine]\nestimator = \"kalman\"")
            .unwrap()
            .validate()
            .unwrap();
        assert_eq!(k.estimator, Estimator::Kalman);
    }

    #[test]
    fn unknown_keys_and_bad_values_are_named() {
        assert_eq!(
            RawConfig::from_toml("lisen = \"x\"").unwrap_err().key,
            "lisen"
        );
        assert_eq!(
            RawConfig::from_toml("[das]\nrate = 3").unwrap_err().key,
            "rate"
        );
        let bad = |t: &str| RawConfig::from_toml(t).unwrap().validate().unwrap_err().key;
        assert_eq!(bad("[das]\nfilter_hz = 60"), "das.filter_hz");
        assert_eq!(bad("[engine]\nmethod = \"euler\""), "engine.method");
        assert_eq!(
            bad("[engine]\nestimator = \"smoother\""),
            "engine.estimator"
        );
        assert_eq!(bad("listen = \"0.0.0.0:50051\""), "listen");
        assert!(
            RawConfig::from_toml("listen = \"0.0.0.0:1\"\ninsecure = true")
                .unwrap()
                .validate()
                .is_ok()
        );
        assert!(
            RawConfig::from_toml("listen = \"0.0.0.0:1\"\ntokens = [\"s3cret\"]")
                .unwrap()
                .validate()
                .is_ok()
        );
        assert!(RawConfig::from_toml("[das]\nrate_hz = \"fast\"").is_err());
    }

    #[test]
    fn soft_limits_are_ranged_and_must_admit_the_setup() {
        let bad = |t: &str| RawConfig::from_toml(t).unwrap().validate().unwrap_err().key;
        assert_eq!(bad("[table]\ntravel_max_in = -1"), "table.travel_max_in");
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
        assert_eq!(ok.limits.travel_max_in, 11.5);
    }
}
