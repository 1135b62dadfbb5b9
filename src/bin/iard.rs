//! iard: the position service daemon. Parses flags, reads the config, sets up
//! logging and signals, binds, and runs `iar::service::run`.

use clap::Parser;
use iar::daemon::config::{ConfigError, RawConfig};
use iar::daemon::state::StateError;
use std::path::PathBuf;
use std::process::ExitCode;
use tokio_util::sync::CancellationToken;

#[derive(Parser)]
#[command(
    name = "iard",
    version,
    about = "iar position service daemon (the simulated lab when no hardware is configured)"
)]
struct Cli {
    /// TOML configuration (every key is documented in deploy/iard.toml).
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Allow a non-loopback listen address without operator tokens.
    #[arg(long)]
    insecure: bool,
    /// Overrides `listen`.
    #[arg(long, value_name = "ADDR:PORT")]
    listen: Option<String>,
    /// Overrides `[web] listen` (the web console; "" turns it off).
    #[arg(long, value_name = "ADDR:PORT")]
    web_listen: Option<String>,
    /// Overrides `state_dir`.
    #[arg(long, value_name = "DIR")]
    state_dir: Option<PathBuf>,
    /// Overrides `[lab] kind`: `table` (the single-axis table) or `arm` (the simulated
    /// six-joint arm with its IMU: PoseService, ArmService).
    #[arg(long, value_name = "KIND", value_parser = ["table", "arm"])]
    lab: Option<String>,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_env("IARD_LOG")
                .unwrap_or_else(|_| "info".into()),
        )
        .with_writer(std::io::stderr)
        .init();
    let text = match &cli.config {
        Some(p) => match std::fs::read_to_string(p) {
            Ok(t) => t,
            Err(e) => {
                eprintln!("error: --config {}: {e}", iar::shown_path(p));
                return ExitCode::from(2);
            }
        },
        None => String::new(),
    };
    let shown = cli
        .config
        .as_ref()
        .map_or("(defaults)".to_string(), |p| p.display().to_string());
    let mut raw = match RawConfig::from_toml(&text) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {shown}: {e}");
            return ExitCode::from(2);
        }
    };
    raw.insecure |= cli.insecure;
    if let Some(l) = cli.listen {
        raw.listen = l;
    }
    if let Some(l) = cli.web_listen {
        raw.web.listen = l;
    }
    if let Some(d) = cli.state_dir {
        raw.state_dir = Some(d);
    }
    match cli.lab.as_deref() {
        Some("arm") => raw.lab.kind = iar::daemon::config::LabKind::Arm,
        Some(_) => raw.lab.kind = iar::daemon::config::LabKind::Table,
        None => {}
    }
    let cfg = match raw.validate() {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {shown}: {e}");
            return ExitCode::from(2);
        }
    };
    let rt = match iar::service::runtime(&cfg) {
        Ok((rt, warning)) => {
            if let Some(w) = warning {
                tracing::warn!("{w}");
            }
            rt
        }
        Err(e) => {
            eprintln!("error: starting the runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let result = rt.block_on(async move {
        // A port in use (or an address not this host's) is the operator's to fix:
        // exit 2 naming `listen`, as a bad value would.
        let listener = tokio::net::TcpListener::bind(cfg.server.listen)
            .await
            .map_err(|e| ConfigError {
                key: "listen".into(),
                message: format!("{}: {e}", cfg.server.listen),
            })?;
        let shutdown = CancellationToken::new();
        let s = shutdown.clone();
        tokio::spawn(async move {
            use tokio::signal::unix::{SignalKind, signal};
            let (Ok(mut term), Ok(mut int)) = (
                signal(SignalKind::terminate()),
                signal(SignalKind::interrupt()),
            ) else {
                return;
            };
            tokio::select! { _ = term.recv() => {}, _ = int.recv() => {} }
            s.cancel();
        });
        iar::service::run(cfg, listener, shutdown).await
    });
    rt.shutdown_timeout(std::time::Duration::from_millis(200));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            // What the operator gave (the state directory, the state file): usage, 2.
            if e.downcast_ref::<StateError>().is_some() || e.downcast_ref::<ConfigError>().is_some()
            {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
