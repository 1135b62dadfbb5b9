//! `[web]`: the web console (`web_console`), served by iard on 127.0.0.1:8080 unless
//! `listen` is emptied.

use super::{ConfigError, err, short};
use std::net::SocketAddr;

#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawWeb {
    /// Where the console is served, e.g. "127.0.0.1:8080" (the default); empty: off.
    pub listen: String,
    /// A non-loopback `listen` is refused without `[tls]` unless this is set: the page
    /// carries the operator token and the positions.
    pub insecure: bool,
    /// The plot's bin: each bin holds this many milliseconds of samples as min, max and
    /// last (the daemon decimates; the page draws bins, never samples).
    pub bin_ms: f64,
    /// How much of the plot the daemon keeps for a page that opens (the longest
    /// window the page offers).
    pub history_s: f64,
    /// The most messages a second each page is sent (plot bins are batched into them).
    pub frame_hz: f64,
}

impl Default for RawWeb {
    fn default() -> Self {
        Self {
            listen: DEFAULT_WEB_LISTEN.into(),
            insecure: false,
            bin_ms: 10.0,
            history_s: 120.0,
            frame_hz: 30.0,
        }
    }
}

/// Where the console is served unless configured otherwise.
pub const DEFAULT_WEB_LISTEN: &str = "127.0.0.1:8080";
/// A browser draws at most this many frames a second.
pub const MAX_FRAME_HZ: f64 = 60.0;
/// The plot's history is at most this many bins (memory: ≈ 100 bytes a bin).
pub const MAX_HISTORY_BINS: f64 = 1_000_000.0;

/// `[web]` validated.
/// **Invariant:** `listen`, when set, is loopback unless the server has `[tls]` or
/// `insecure`; `bin_ms` in [1, 1000]; `frame_hz` in (0, [`MAX_FRAME_HZ`]];
/// `history_s` positive and at most [`MAX_HISTORY_BINS`] bins.
#[derive(Debug, Clone, PartialEq)]
pub struct WebSection {
    /// `None`: the console is off.
    pub listen: Option<SocketAddr>,
    pub insecure: bool,
    pub bin_s: f64,
    pub history_s: f64,
    pub frame_hz: f64,
}

impl Default for WebSection {
    fn default() -> Self {
        Self::validate(RawWeb::default(), false).expect("the defaults are valid")
    }
}

impl WebSection {
    /// Checks `r`; `tls` says whether the server has `[tls]` (the console serves the
    /// same certificate).
    pub fn validate(r: RawWeb, tls: bool) -> Result<Self, ConfigError> {
        let listen = match r.listen.trim() {
            "" => None,
            text => Some(text.parse::<SocketAddr>().map_err(|_| {
                err(
                    "web.listen",
                    format!("{:?} is not an address:port", short(&r.listen)),
                )
            })?),
        };
        if let Some(a) = listen
            && !a.ip().to_canonical().is_loopback()
            && !tls
            && !r.insecure
        {
            return Err(err(
                "web.listen",
                format!(
                    "{a} is not loopback: configure [tls] (the console serves the API's certificate), or set [web] insecure = true to serve it in clear text"
                ),
            ));
        }
        if !(r.bin_ms.is_finite() && (1.0..=1000.0).contains(&r.bin_ms)) {
            return Err(err(
                "web.bin_ms",
                format!("{} is not in [1, 1000] ms", r.bin_ms),
            ));
        }
        if !(r.frame_hz.is_finite() && r.frame_hz > 0.0 && r.frame_hz <= MAX_FRAME_HZ) {
            return Err(err(
                "web.frame_hz",
                format!("{} is not in (0, {MAX_FRAME_HZ}] Hz", r.frame_hz),
            ));
        }
        let bins = r.history_s / (r.bin_ms / 1000.0);
        if !(r.history_s.is_finite() && r.history_s > 0.0 && bins <= MAX_HISTORY_BINS) {
            return Err(err(
                "web.history_s",
                format!(
                    "{} s is not positive with at most {MAX_HISTORY_BINS} bins of {} ms",
                    r.history_s, r.bin_ms
                ),
            ));
        }
        Ok(Self {
            listen,
            insecure: r.insecure,
            bin_s: r.bin_ms / 1000.0,
            history_s: r.history_s,
            frame_hz: r.frame_hz,
        })
    }

    /// Bins the history holds.
    pub fn history_bins(&self) -> usize {
        (self.history_s / self.bin_s).ceil() as usize
    }
}

#[cfg(test)]
mod tests {
    use super::super::RawConfig;
    use super::*;

    fn bad(t: &str) -> ConfigError {
        match RawConfig::from_toml(t) {
            Ok(r) => r.validate().unwrap_err(),
            Err(e) => e,
        }
    }

    #[test]
    fn the_console_is_on_loopback_8080_by_default() {
        let c = RawConfig::from_toml("").unwrap().validate().unwrap();
        assert_eq!(c.web.listen, Some("127.0.0.1:8080".parse().unwrap()));
        assert_eq!(c.web.bin_s, 0.01);
        assert_eq!(c.web.history_bins(), 12_000);
    }

    #[test]
    fn an_empty_listen_turns_it_off() {
        let c = RawConfig::from_toml("[web]\nlisten = \"\"")
            .unwrap()
            .validate()
            .unwrap();
        assert_eq!(c.web.listen, None);
    }

    #[test]
    fn bad_values_name_their_key_and_value() {
        for (toml, key, value) in [
            ("[web]\nlisten = \"localhost\"", "web.listen", "localhost"),
            (
                "[web]\nlisten = \"0.0.0.0:8080\"",
                "web.listen",
                "0.0.0.0:8080",
            ),
            ("[web]\nbin_ms = 0.5", "web.bin_ms", "0.5"),
            ("[web]\nframe_hz = 61", "web.frame_hz", "61"),
            ("[web]\nframe_hz = 0", "web.frame_hz", "0"),
            ("[web]\nhistory_s = -1", "web.history_s", "-1"),
            ("[web]\nhistory_s = 100000", "web.history_s", "100000"),
        ] {
            let e = bad(toml).to_string();
            assert!(e.contains(key) && e.contains(value), "{toml}: {e}");
        }
        let e = bad("[web]\nport = 1").to_string();
        assert!(e.contains("port"), "{e}");
    }

    #[test]
    fn a_non_loopback_console_needs_tls_or_insecure() {
        let c = RawConfig::from_toml("[web]\nlisten = \"0.0.0.0:8080\"\ninsecure = true")
            .unwrap()
            .validate()
            .unwrap();
        assert_eq!(c.web.listen, Some("0.0.0.0:8080".parse().unwrap()));
    }
}
