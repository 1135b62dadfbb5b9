//! `[foxglove]`: Foxglove's WebSocket server (`foxglove_view`), off unless `listen`
//! is set.

use super::{ConfigError, err, short};
use std::net::SocketAddr;

#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawFoxglove {
    /// Where Foxglove's WebSocket server listens, e.g. "127.0.0.1:8765"; empty: off.
    pub listen: String,
    /// A non-loopback `listen` is refused without it: the server has no TLS, and
    /// every reader on the network would see the positions in clear text.
    pub insecure: bool,
    /// The `/iar/plot` channel's rate: every n-th sample, n = ⌈rate_hz / plot_hz⌉.
    pub plot_hz: f64,
}

impl Default for RawFoxglove {
    fn default() -> Self {
        Self {
            listen: String::new(),
            insecure: false,
            plot_hz: 50.0,
        }
    }
}

/// The highest `/iar/plot` rate (a browser's plot gains nothing above it).
pub const MAX_PLOT_HZ: f64 = 1000.0;

/// `[foxglove]` validated.
/// **Invariant:** `listen`, when set, is loopback unless `insecure`; `plot_hz` is in
/// (0, [`MAX_PLOT_HZ`]].
#[derive(Debug, Clone, PartialEq)]
pub struct FoxgloveSection {
    /// `None`: the server is off.
    pub listen: Option<SocketAddr>,
    pub insecure: bool,
    pub plot_hz: f64,
}

impl Default for FoxgloveSection {
    fn default() -> Self {
        Self::try_from(RawFoxglove::default()).expect("the defaults are valid")
    }
}

impl TryFrom<RawFoxglove> for FoxgloveSection {
    type Error = ConfigError;

    fn try_from(r: RawFoxglove) -> Result<Self, ConfigError> {
        let listen = match r.listen.trim() {
            "" => None,
            text => Some(text.parse::<SocketAddr>().map_err(|_| {
                err(
                    "foxglove.listen",
                    format!("{:?} is not an address:port", short(&r.listen)),
                )
            })?),
        };
        if let Some(a) = listen
            && !a.ip().to_canonical().is_loopback()
            && !r.insecure
        {
            return Err(err(
                "foxglove.listen",
                format!(
                    "{a} is not loopback: Foxglove's server has no TLS here; set [foxglove] insecure = true to serve it in clear text"
                ),
            ));
        }
        if !(r.plot_hz.is_finite() && r.plot_hz > 0.0 && r.plot_hz <= MAX_PLOT_HZ) {
            return Err(err(
                "foxglove.plot_hz",
                format!("{} is not in (0, {MAX_PLOT_HZ}] Hz", r.plot_hz),
            ));
        }
        Ok(Self {
            listen,
            insecure: r.insecure,
            plot_hz: r.plot_hz,
        })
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
    fn foxglove_is_off_by_default() {
        let c = RawConfig::from_toml("").unwrap().validate().unwrap();
        assert_eq!(c.foxglove.listen, None);
        assert_eq!(c.foxglove.plot_hz, 50.0);
    }

    #[test]
    fn a_loopback_listen_is_taken_as_written() {
        let c = RawConfig::from_toml("[foxglove]\nlisten = \"127.0.0.1:8765\"")
            .unwrap()
            .validate()
            .unwrap();
        assert_eq!(c.foxglove.listen, Some("127.0.0.1:8765".parse().unwrap()));
        let c = RawConfig::from_toml("[foxglove]\nlisten = \"[::1]:0\"")
            .unwrap()
            .validate()
            .unwrap();
        assert_eq!(c.foxglove.listen, Some("[::1]:0".parse().unwrap()));
    }

    #[test]
    fn a_bad_foxglove_address_names_the_key_and_the_value() {
        let e = bad("[foxglove]\nlisten = \"localhost-8765\"");
        assert_eq!(e.key, "foxglove.listen");
        assert!(e.message.contains("localhost-8765"), "{e}");
    }

    #[test]
    fn a_network_listen_needs_insecure() {
        let e = bad("[foxglove]\nlisten = \"0.0.0.0:8765\"");
        assert_eq!(e.key, "foxglove.listen");
        assert!(e.message.contains("0.0.0.0:8765"), "{e}");
        // A v4-mapped address outside loopback is not loopback either.
        assert_eq!(
            bad("[foxglove]\nlisten = \"[::ffff:192.0.2.1]:8765\"").key,
            "foxglove.listen"
        );
        let c = RawConfig::from_toml("[foxglove]\nlisten = \"0.0.0.0:8765\"\ninsecure = true")
            .unwrap()
            .validate()
            .unwrap();
        assert!(c.foxglove.insecure);
        // gRPC's insecure does not open Foxglove's server to the network.
        assert_eq!(
            bad("insecure = true\n[foxglove]\nlisten = \"0.0.0.0:8765\"").key,
            "foxglove.listen"
        );
    }

    #[test]
    fn the_plot_rate_is_bounded() {
        for v in ["0.0", "-1.0", "nan", "inf", "1000.5"] {
            let e = bad(&format!("[foxglove]\nplot_hz = {v}"));
            assert_eq!(e.key, "foxglove.plot_hz", "{v}");
        }
        let e = bad("[foxglove]\nport = 1");
        assert!(e.message.contains("port"), "{e}");
    }
}
