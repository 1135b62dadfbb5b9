//! iard's TLS: the `[tls]` PEM files, read and checked at configuration time (each
//! problem names its key and file) and checked by rustls (ring) as the server will
//! use them; the gRPC layer builds its server config from them (`grpc::server`), so
//! the daemon knows no tonic. **Invariant:** a `TlsFiles` that exists builds a server
//! config — cert and key parse and match, `client_ca` holds at least one certificate.

use super::config::{ConfigError, RawTls};
use rustls_pki_types::pem::PemObject;
use rustls_pki_types::{CertificateDer, PrivateKeyDer};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The `[tls]` files' contents, checked.
#[derive(Clone, PartialEq)]
pub struct TlsFiles {
    pub cert: PathBuf,
    pub key: PathBuf,
    pub client_ca: Option<PathBuf>,
    cert_pem: Vec<u8>,
    key_pem: Vec<u8>,
    client_ca_pem: Option<Vec<u8>>,
}

// The key's bytes stay out of logs and panics.
impl std::fmt::Debug for TlsFiles {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TlsFiles")
            .field("cert", &self.cert)
            .field("key", &self.key)
            .field("client_ca", &self.client_ca)
            .finish_non_exhaustive()
    }
}

fn bad(key: &str, path: &Path, what: impl std::fmt::Display) -> ConfigError {
    ConfigError {
        key: key.into(),
        message: format!("{}: {what}", crate::shown_path(path)),
    }
}

/// PEM files are a few kilobytes; a bigger file is not one.
const MAX_PEM_BYTES: u64 = 1 << 20;

/// A regular file of at most `MAX_PEM_BYTES` (`/dev/zero` or a FIFO would never end).
fn read(key: &str, path: &Path) -> Result<Vec<u8>, ConfigError> {
    use std::io::Read;
    // Before opening: opening a FIFO waits for a writer.
    if !std::fs::metadata(path)
        .map_err(|e| bad(key, path, e))?
        .is_file()
    {
        return Err(bad(key, path, "not a regular file"));
    }
    let f = std::fs::File::open(path).map_err(|e| bad(key, path, e))?;
    let mut bytes = Vec::new();
    f.take(MAX_PEM_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| bad(key, path, e))?;
    if bytes.len() as u64 > MAX_PEM_BYTES {
        return Err(bad(key, path, format!("larger than {MAX_PEM_BYTES} bytes")));
    }
    Ok(bytes)
}

/// At least one PEM certificate, every one of them parsable.
fn certificates(key: &str, path: &Path, pem: &[u8]) -> Result<(), ConfigError> {
    let mut n = 0;
    for c in CertificateDer::pem_slice_iter(pem) {
        c.map_err(|e| bad(key, path, format!("not a PEM certificate: {e}")))?;
        n += 1;
    }
    if n == 0 {
        return Err(bad(key, path, "holds no PEM certificate"));
    }
    Ok(())
}

impl TlsFiles {
    pub fn load(raw: &RawTls) -> Result<Self, ConfigError> {
        let cert_pem = read("tls.cert", &raw.cert)?;
        certificates("tls.cert", &raw.cert, &cert_pem)?;
        let key_pem = read("tls.key", &raw.key)?;
        PrivateKeyDer::from_pem_slice(&key_pem)
            .map_err(|e| bad("tls.key", &raw.key, format!("not a PEM private key: {e}")))?;
        let client_ca_pem = match &raw.client_ca {
            Some(p) => {
                let pem = read("tls.client_ca", p)?;
                certificates("tls.client_ca", p, &pem)?;
                Some(pem)
            }
            None => None,
        };
        let files = Self {
            cert: raw.cert.clone(),
            key: raw.key.clone(),
            client_ca: raw.client_ca.clone(),
            cert_pem,
            key_pem,
            client_ca_pem,
        };
        // What is left for rustls to refuse: a key that is not the certificate's, an
        // unsupported algorithm, a CA that is not one.
        files.server_config_check().map_err(|why| {
            let key = if files.client_ca.is_some() {
                "tls.key (or tls.client_ca)"
            } else {
                "tls.key"
            };
            bad(
                key,
                &files.key,
                format!("{why} (with tls.cert {})", files.cert.display()),
            )
        })?;
        Ok(files)
    }

    /// Builds the rustls server config the gRPC server will build from these files
    /// (as tonic does: the client CA's parsable certificates as roots, a verified
    /// client certificate required with one), and says why not.
    fn server_config_check(&self) -> Result<(), String> {
        self.server_config().map(drop)
    }

    /// The rustls server config of these files: what tonic builds for gRPC, and what
    /// the web console serves (the same certificate, the same client-CA rule).
    pub fn server_config(&self) -> Result<rustls::ServerConfig, String> {
        let certs = |pem: &[u8]| {
            CertificateDer::pem_slice_iter(pem)
                .collect::<Result<Vec<_>, _>>()
                .map_err(|e| format!("certificate: {e}"))
        };
        let builder = rustls::ServerConfig::builder();
        let builder = match &self.client_ca_pem {
            None => builder.with_no_client_auth(),
            Some(ca) => {
                let mut roots = rustls::RootCertStore::empty();
                roots.add_parsable_certificates(certs(ca)?);
                let verifier = rustls::server::WebPkiClientVerifier::builder(Arc::new(roots))
                    .build()
                    .map_err(|e| e.to_string())?;
                builder.with_client_cert_verifier(verifier)
            }
        };
        let key = PrivateKeyDer::from_pem_slice(&self.key_pem).map_err(|e| e.to_string())?;
        builder
            .with_single_cert(certs(&self.cert_pem)?, key)
            .map_err(|e| e.to_string())
    }

    /// The certificate chain, the key and the client CA, as PEM.
    pub fn pem(&self) -> (&[u8], &[u8], Option<&[u8]>) {
        (&self.cert_pem, &self.key_pem, self.client_ca_pem.as_deref())
    }

    pub fn mutual(&self) -> bool {
        self.client_ca.is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A self-signed certificate for localhost and its key, as PEM.
    fn pair() -> (String, String) {
        let k = rcgen::KeyPair::generate().unwrap();
        let c = rcgen::CertificateParams::new(vec!["localhost".into()])
            .unwrap()
            .self_signed(&k)
            .unwrap();
        (c.pem(), k.serialize_pem())
    }

    fn load(dir: &Path, cert: &str, key: &str, ca: Option<&str>) -> Result<TlsFiles, ConfigError> {
        let w = |n: &str, t: &str| {
            let p = dir.join(n);
            std::fs::write(&p, t).unwrap();
            p
        };
        TlsFiles::load(&RawTls {
            cert: w("cert.pem", cert),
            key: w("key.pem", key),
            client_ca: ca.map(|c| w("ca.pem", c)),
        })
    }

    #[test]
    fn each_bad_file_is_named_by_its_key() {
        let dir = tempfile::tempdir().unwrap();
        let (cert, key) = pair();
        let (other_cert, other_key) = pair();
        let t = load(dir.path(), &cert, &key, Some(&other_cert)).unwrap();
        assert!(t.mutual());
        assert!(!format!("{t:?}").contains("PRIVATE KEY"));
        for (c, k, ca, named) in [
            (key.as_str(), key.as_str(), None, "tls.cert"),
            (cert.as_str(), cert.as_str(), None, "tls.key"),
            // Another certificate's key: rustls compares the public keys.
            (cert.as_str(), other_key.as_str(), None, "tls.key"),
            (
                cert.as_str(),
                key.as_str(),
                Some("not pem"),
                "tls.client_ca",
            ),
        ] {
            let e = load(dir.path(), c, k, ca).unwrap_err();
            assert_eq!(e.key, named, "{e}");
            assert!(e.message.contains(&dir.path().display().to_string()), "{e}");
        }
    }
}
