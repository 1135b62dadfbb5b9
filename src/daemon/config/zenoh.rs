//! `[zenoh]`: the daemon's channels on Zenoh (`zenoh_bus`). Disabled by default.
//!
//! **Invariants:** every endpoint is a `tcp/<host>:<port>` Zenoh endpoint (the one
//! transport built in), checked here so that a bad one is a configuration error naming
//! `zenoh.listen[i]` / `zenoh.connect[i]` and the value; the key prefix is a Zenoh key
//! expression without wildcards; a client has somewhere to connect to.

use super::{ConfigError, err, short};

/// `[zenoh]` as written.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RawZenoh {
    pub enabled: bool,
    /// `"peer"` (the daemon can listen; subscribers connect straight to it) or
    /// `"client"` (it connects to a router, `zenohd`).
    pub mode: String,
    /// Endpoints to connect to (`tcp/host:port`): routers or peers.
    pub connect: Vec<String>,
    /// Endpoints to listen on (peer mode only).
    pub listen: Vec<String>,
    /// The keys' prefix; absent: `iar/<hostname>`.
    pub key_prefix: Option<String>,
    /// Zenoh's multicast scouting (discovery on the LAN); off, only `connect`/`listen`.
    pub multicast_scouting: bool,
    /// At most this many samples a `<prefix>/position` message (1: one sample each; a
    /// batch holds only what is queued when it is built, so batching adds no latency).
    pub batch_samples: usize,
    /// Also publish `<prefix>/das`, the raw DAS samples (`DasSampleBatch`).
    pub das: bool,
}

impl Default for RawZenoh {
    fn default() -> Self {
        Self {
            enabled: false,
            mode: "peer".into(),
            connect: Vec::new(),
            listen: Vec::new(),
            key_prefix: None,
            multicast_scouting: false,
            batch_samples: 50,
            das: false,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ZenohMode {
    Peer,
    Client,
}

impl ZenohMode {
    pub fn as_str(self) -> &'static str {
        match self {
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
        }
    }
}

/// `[zenoh]`, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct ZenohSection {
    pub enabled: bool,
    pub mode: ZenohMode,
    pub connect: Vec<String>,
    pub listen: Vec<String>,
    pub key_prefix: String,
    pub multicast_scouting: bool,
    pub batch_samples: usize,
    pub das: bool,
}

/// The key prefix when none is configured: `iar/<hostname>`.
pub fn default_key_prefix() -> String {
    format!("iar/{}", hostname())
}

/// The most samples a message may hold (a second at the fastest rate).
pub const MAX_BATCH_SAMPLES: usize = 20_000;

/// This machine's host name, for the default key prefix.
fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: gethostname writes at most buf.len() bytes into buf.
    let rc = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) };
    let name = if rc == 0 {
        let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
        String::from_utf8_lossy(&buf[..end]).into_owned()
    } else {
        String::new()
    };
    // A key chunk may not hold Zenoh's special characters (none is legal in a host
    // name, but the name is not ours to trust).
    let clean: String = name
        .chars()
        .filter(|c| !matches!(c, '/' | '*' | '$' | '?' | '#'))
        .collect();
    if clean.is_empty() {
        "localhost".into()
    } else {
        clean
    }
}

/// A `tcp/<host>:<port>` endpoint, or the error naming `key` and the value.
pub fn check_endpoint(key: &str, text: &str) -> Result<(), ConfigError> {
    let bad = |why: &str| {
        err(
            key,
            format!(
                "{:?} is not a Zenoh endpoint tcp/<host>:<port> ({why})",
                short(text)
            ),
        )
    };
    let ep: zenoh::config::EndPoint = text.parse().map_err(|e| bad(&format!("{e}")))?;
    if ep.protocol().as_str() != "tcp" {
        return Err(bad("only tcp is built in"));
    }
    let addr = ep.address();
    let addr = addr.as_str();
    let Some((host, port)) = addr.rsplit_once(':') else {
        return Err(bad("no port"));
    };
    if host.is_empty() {
        return Err(bad("no host"));
    }
    match port.parse::<u16>() {
        Ok(_) => Ok(()),
        Err(_) => Err(bad("the port is not 0–65535")),
    }
}

impl TryFrom<RawZenoh> for ZenohSection {
    type Error = ConfigError;

    fn try_from(z: RawZenoh) -> Result<Self, ConfigError> {
        let mode = match z.mode.as_str() {
            "peer" => ZenohMode::Peer,
            "client" => ZenohMode::Client,
            other => {
                return Err(err(
                    "zenoh.mode",
                    format!("{:?} is not \"peer\" or \"client\"", short(other)),
                ));
            }
        };
        for (i, e) in z.connect.iter().enumerate() {
            check_endpoint(&format!("zenoh.connect[{i}]"), e)?;
        }
        for (i, e) in z.listen.iter().enumerate() {
            check_endpoint(&format!("zenoh.listen[{i}]"), e)?;
        }
        if mode == ZenohMode::Client && !z.listen.is_empty() {
            return Err(err(
                "zenoh.listen",
                "a client does not listen: use mode = \"peer\", or connect to a router",
            ));
        }
        if z.enabled && mode == ZenohMode::Client && z.connect.is_empty() && !z.multicast_scouting {
            return Err(err(
                "zenoh.connect",
                "a client with multicast scouting off needs a router to connect to",
            ));
        }
        let key_prefix = z.key_prefix.unwrap_or_else(default_key_prefix);
        let wild = key_prefix.contains('*') || key_prefix.contains('$');
        if wild || zenoh::key_expr::OwnedKeyExpr::try_from(key_prefix.clone()).is_err() {
            return Err(err(
                "zenoh.key_prefix",
                format!(
                    "{:?} is not a Zenoh key without wildcards (chunks a/b, no empty chunk, no leading or trailing '/')",
                    short(&key_prefix)
                ),
            ));
        }
        if !(1..=MAX_BATCH_SAMPLES).contains(&z.batch_samples) {
            return Err(err(
                "zenoh.batch_samples",
                format!("{} is not 1–{MAX_BATCH_SAMPLES}", z.batch_samples),
            ));
        }
        Ok(ZenohSection {
            enabled: z.enabled,
            mode,
            connect: z.connect,
            listen: z.listen,
            key_prefix,
            multicast_scouting: z.multicast_scouting,
            batch_samples: z.batch_samples,
            das: z.das,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::super::RawConfig;

    fn key_of(t: &str) -> (String, String) {
        let e = RawConfig::from_toml(t).unwrap().validate().unwrap_err();
        (e.key, e.message)
    }

    #[test]
    fn zenoh_is_off_by_default_with_the_host_prefix() {
        let c = RawConfig::from_toml("").unwrap().validate().unwrap();
        assert!(!c.zenoh.enabled);
        assert_eq!(c.zenoh.key_prefix, format!("iar/{}", super::hostname()));
        assert_eq!(c.zenoh.batch_samples, 50);
    }

    #[test]
    fn a_bad_endpoint_names_its_key_and_value() {
        for (t, key, value) in [
            (
                "[zenoh]\nlisten = [\"tcp/nonsense\"]",
                "zenoh.listen[0]",
                "tcp/nonsense",
            ),
            (
                "[zenoh]\nconnect = [\"tcp/127.0.0.1:7447\", \"udp/1.2.3.4:5\"]",
                "zenoh.connect[1]",
                "udp/1.2.3.4:5",
            ),
            (
                "[zenoh]\nlisten = [\"tcp/127.0.0.1:70000\"]",
                "zenoh.listen[0]",
                "tcp/127.0.0.1:70000",
            ),
            (
                "[zenoh]\nlisten = [\"no-protocol\"]",
                "zenoh.listen[0]",
                "no-protocol",
            ),
        ] {
            let (k, m) = key_of(t);
            assert_eq!(k, key, "{t}: {m}");
            assert!(m.contains(value), "{t}: {m}");
        }
    }

    #[test]
    fn mode_prefix_and_batch_are_checked() {
        assert_eq!(key_of("[zenoh]\nmode = \"router\"").0, "zenoh.mode");
        assert_eq!(
            key_of("[zenoh]\nkey_prefix = \"iar/*\"").0,
            "zenoh.key_prefix"
        );
        assert_eq!(
            key_of("[zenoh]\nkey_prefix = \"iar//x\"").0,
            "zenoh.key_prefix"
        );
        assert_eq!(
            key_of("[zenoh]\nkey_prefix = \"/iar\"").0,
            "zenoh.key_prefix"
        );
        assert_eq!(
            key_of("[zenoh]\nbatch_samples = 0").0,
            "zenoh.batch_samples"
        );
        assert_eq!(
            key_of("[zenoh]\nmode = \"client\"\nlisten = [\"tcp/127.0.0.1:7447\"]").0,
            "zenoh.listen"
        );
        assert_eq!(
            key_of("[zenoh]\nenabled = true\nmode = \"client\"").0,
            "zenoh.connect"
        );
        let ok = RawConfig::from_toml(
            "[zenoh]\nenabled = true\nmode = \"client\"\nconnect = [\"tcp/localhost:7447\"]\nkey_prefix = \"cell/3/iar\"\nbatch_samples = 1",
        )
        .unwrap()
        .validate()
        .unwrap();
        assert_eq!(ok.zenoh.mode, super::ZenohMode::Client);
        assert_eq!(ok.zenoh.key_prefix, "cell/3/iar");
    }
}
