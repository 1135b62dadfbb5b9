//! `iarctl cert`: a test certificate authority, a server certificate signed by it
//! (SANs localhost, 127.0.0.1, ::1 and any `--san`) and a client certificate for
//! mutual TLS, made in-process with rcgen (ECDSA P-256) — no openssl binary needed.

use super::Failure;
use clap::Args;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

#[derive(Args)]
pub struct CertArgs {
    /// Directory for ca.pem, ca.key, server.pem, server.key, client.pem, client.key
    /// (created if needed; existing files are kept unless --force).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// A further server name or IP address (repeatable), beside localhost, 127.0.0.1, ::1.
    #[arg(long = "san", value_name = "NAME")]
    pub sans: Vec<String>,
    /// Validity of all three certificates, from now.
    #[arg(long, default_value = "365", value_parser = clap::value_parser!(u32).range(1..=3650))]
    pub days: u32,
    /// Overwrite existing files.
    #[arg(long)]
    pub force: bool,
}

const FILES: [&str; 6] = [
    "ca.pem",
    "ca.key",
    "server.pem",
    "server.key",
    "client.pem",
    "client.key",
];

fn rc(e: rcgen::Error) -> Failure {
    Failure::Other(anyhow::anyhow!("making the certificates: {e}"))
}

fn params(
    sans: Vec<String>,
    cn: &str,
    days: u32,
    flag: &str,
) -> Result<CertificateParams, Failure> {
    let mut p = CertificateParams::new(sans)
        .map_err(|e| Failure::Usage(format!("invalid value for '{flag}': {e}")))?;
    p.distinguished_name.push(DnType::CommonName, cn);
    let now = SystemTime::now();
    // An hour back: a client whose clock is a little behind still accepts it.
    p.not_before = (now - Duration::from_secs(3600)).into();
    p.not_after = (now + Duration::from_secs(u64::from(days) * 86_400)).into();
    Ok(p)
}

fn write(dir: &Path, name: &str, text: &str, secret: bool) -> Result<(), Failure> {
    use std::os::unix::fs::OpenOptionsExt;
    let path = dir.join(name);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create(true)
        .truncate(true)
        .mode(if secret { 0o600 } else { 0o644 })
        .open(&path)
        .map_err(|e| Failure::Other(anyhow::anyhow!("{}: {e}", path.display())))?;
    f.write_all(text.as_bytes())
        .map_err(|e| Failure::Other(anyhow::anyhow!("{}: {e}", path.display())))
}

pub fn run(a: CertArgs) -> Result<(), Failure> {
    std::fs::create_dir_all(&a.out)
        .map_err(|e| Failure::Other(anyhow::anyhow!("{}: {e}", a.out.display())))?;
    if !a.force {
        if let Some(f) = FILES.iter().find(|f| a.out.join(f).exists()) {
            return Err(Failure::Usage(format!(
                "{} exists: pass --force to replace the set",
                a.out.join(f).display()
            )));
        }
    }
    let ca_key = KeyPair::generate().map_err(rc)?;
    let mut ca = params(Vec::new(), "iar test CA", a.days, "--out")?;
    ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    ca.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    let ca_cert = ca.self_signed(&ca_key).map_err(rc)?;
    let issuer = Issuer::new(ca, &ca_key);

    let mut names = vec!["localhost".into(), "127.0.0.1".into(), "::1".into()];
    names.extend(a.sans.iter().cloned());
    let server_key = KeyPair::generate().map_err(rc)?;
    let mut server = params(names, "iard", a.days, "--san")?;
    server.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth];
    server.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    let server_cert = server.signed_by(&server_key, &issuer).map_err(rc)?;

    let client_key = KeyPair::generate().map_err(rc)?;
    let mut client = params(Vec::new(), "iarctl", a.days, "--out")?;
    client.extended_key_usages = vec![ExtendedKeyUsagePurpose::ClientAuth];
    client.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    let client_cert = client.signed_by(&client_key, &issuer).map_err(rc)?;

    write(&a.out, "ca.pem", &ca_cert.pem(), false)?;
    write(&a.out, "ca.key", &ca_key.serialize_pem(), true)?;
    write(&a.out, "server.pem", &server_cert.pem(), false)?;
    write(&a.out, "server.key", &server_key.serialize_pem(), true)?;
    write(&a.out, "client.pem", &client_cert.pem(), false)?;
    write(&a.out, "client.key", &client_key.serialize_pem(), true)?;
    let d = a.out.display();
    println!(
        "wrote {d}/{{ca,server,client}}.{{pem,key}} (valid {} days)\n\n\
         # iard.toml\n[tls]\ncert = \"{d}/server.pem\"\nkey = \"{d}/server.key\"\n\
         client_ca = \"{d}/ca.pem\"   # mutual TLS; omit for server-only TLS\n\n\
         # iarctl\niarctl --addr https://127.0.0.1:50051 --ca {d}/ca.pem --cert {d}/client.pem --key {d}/client.key status",
        a.days
    );
    Ok(())
}
