//! iard: the position service daemon. The service itself (simulated lab, real-time
//! sampling thread, gRPC API) is issue 5; until then this binary parses its flags and
//! says that it has nothing to serve.

use clap::Parser;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "iard", version, about = "iar position service daemon")]
struct Cli {
    /// TOML configuration; without one, the simulated lab.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Allow a non-loopback listen address without operator tokens.
    #[arg(long)]
    insecure: bool,
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if let Some(path) = &cli.config {
        if let Err(e) = std::fs::metadata(path) {
            eprintln!("error: --config {}: {e}", path.display());
            return ExitCode::from(2);
        }
    }
    eprintln!(
        "iard: the position service is not built yet (issue 5); use `iarctl study` meanwhile"
    );
    ExitCode::FAILURE
}
