//! A deterministic random-input driver for the fuzz targets, for toolchains without
//! libFuzzer: `drive TARGET N [SEED]` (see `iar_fuzz::drive`).

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    std::process::ExitCode::from(iar_fuzz::drive(&args, true))
}
