//! A deterministic random-input driver for the fuzz targets, for toolchains without
//! libFuzzer: `drive TARGET N [SEED]` runs N generated inputs (seeds mutated, and
//! random bytes) and prints the count, the time and the rate. A panic writes the
//! input to `crash-TARGET-I.bin` and exits 1.

use iar_fuzz::{Rng, TARGETS, input, seeds};
use std::time::Instant;

fn main() -> std::process::ExitCode {
    let args: Vec<String> = std::env::args().collect();
    let usage = || {
        let names: Vec<_> = TARGETS.iter().map(|t| t.0).collect();
        eprintln!("usage: drive TARGET N [SEED]   (TARGET: {})", names.join(", "));
        std::process::ExitCode::from(2)
    };
    let (Some(name), Some(Ok(n))) = (args.get(1), args.get(2).map(|n| n.parse::<u64>())) else {
        return usage();
    };
    let Some(&(_, target)) = TARGETS.iter().find(|t| t.0 == name) else {
        return usage();
    };
    let seed = match args.get(3).map(|s| s.parse::<u64>()) {
        None => 1,
        Some(Ok(s)) => s,
        Some(Err(_)) => return usage(),
    };
    let corpus = seeds(name);
    let mut rng = Rng::new(seed);
    // Quiet: the panic is reported below with the input that caused it.
    std::panic::set_hook(Box::new(|_| {}));
    let t = Instant::now();
    let mut bytes = 0u64;
    for i in 0..n {
        let data = input(&mut rng, &corpus);
        bytes += data.len() as u64;
        if let Err(e) = std::panic::catch_unwind(|| target(&data)) {
            let path = format!("crash-{name}-{i}.bin");
            let _ = std::fs::write(&path, &data);
            let msg = e
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| e.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            eprintln!("{name}: input {i} panicked: {msg} (saved to {path})");
            return std::process::ExitCode::from(1);
        }
        if (i + 1) % 1_000_000 == 0 {
            eprintln!("{name}: {} inputs, {:.0} s", i + 1, t.elapsed().as_secs_f64());
        }
    }
    let s = t.elapsed().as_secs_f64();
    println!(
        "{name}: {n} inputs (seed {seed}, {:.1} MB) in {s:.1} s, {:.0} inputs/s, no panic",
        bytes as f64 / 1e6,
        n as f64 / s
    );
    std::process::ExitCode::SUCCESS
}
