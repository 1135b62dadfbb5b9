//! The fuzz targets' bodies and a deterministic input generator, in one file with no
//! dependency but `iar`, so that three things build from it: the libFuzzer targets
//! (`fuzz_targets/*.rs`, cargo-fuzz), the plain driver (`drive`, here, called by
//! `src/bin/drive.rs`; any toolchain), and the main crate's `tests/das.rs`, which
//! runs the driver on every target for a few thousand inputs on each `cargo test`
//! (so all of it keeps building in CI).
//!
//! Each target states what must hold for any bytes: no panic, and its own invariant.

use iar::daemon::config::RawConfig;
use iar::das::Das;
use iar::das::replay::ReplayDas;
use iar::table::protocol::{CommandDecoder, ReplyDecoder, ReplyKind, parse_commands};
use iar::table::sim::{Controller, SimConfig};

/// The Anorad decoders and the simulated controller: values or errors, never a
/// panic; an error consumes bytes, so decoding ends.
pub fn table_decoders(data: &[u8]) {
    let mut d = CommandDecoder::new();
    d.push(data);
    while d.next_command().is_some() {}
    let _ = parse_commands(&String::from_utf8_lossy(data));
    for kind in [ReplyKind::Position, ReplyKind::Status] {
        let mut r = ReplyDecoder::new();
        r.push(data);
        while !matches!(r.next_reply(kind), Ok(None)) {}
    }
    let mut c = Controller::new(SimConfig::default());
    c.receive(&[1]);
    c.receive(data);
    for _ in 0..64 {
        c.step();
    }
    let _ = c.take_output();
}

/// iard's configuration loader: `from_toml` then `validate`. Never a panic; an
/// error names a key (non-empty, one line) with a message of bounded length.
pub fn config_loader(data: &[u8]) {
    let text = String::from_utf8_lossy(data);
    if let Err(e) = RawConfig::from_toml(&text).and_then(RawConfig::validate) {
        assert!(
            !e.key.is_empty() && !e.key.contains('\n'),
            "key {:?}",
            e.key
        );
        assert!(!e.message.is_empty());
        // Values are quoted to 80 characters; the rest of a message is ours.
        assert!(
            e.message.chars().count() <= 400,
            "{} chars",
            e.message.len()
        );
    }
}

/// The recording reader (CSV and legacy) over arbitrary bytes: samples or an error,
/// never a panic; every delivered sample is finite; CSV indices increase; after the
/// first error, nothing more is delivered.
pub fn recording_reader(data: &[u8]) {
    for legacy_rate_hz in [None, Some(300.0)] {
        let src = std::io::Cursor::new(data.to_vec());
        let Ok(mut r) =
            ReplayDas::from_reader(std::path::Path::new("fuzz.csv"), src, legacy_rate_hz, 5.0)
        else {
            continue;
        };
        let _ = r.header_f64("table_start_in");
        let _ = r.info();
        let mut last: Option<u64> = None;
        // A line is at least one byte: this bound is never the one that stops it.
        for _ in 0..=data.len() {
            match r.read() {
                Ok(s) => {
                    assert!(s.volts.is_finite() && s.accel_g.is_finite(), "{s:?}");
                    if r.meta().contains_key("rate_hz") {
                        assert!(last.is_none_or(|l| s.index > l), "{s:?} after {last:?}");
                    }
                    last = Some(s.index);
                }
                Err(_) => {
                    assert!(r.read().is_err(), "a sample after an error");
                    break;
                }
            }
        }
    }
}

/// The targets by name.
/// A target: a name and a body over bytes.
pub type Target = (&'static str, fn(&[u8]));

pub const TARGETS: [Target; 3] = [
    ("table_decoders", table_decoders),
    ("config_loader", config_loader),
    ("recording_reader", recording_reader),
];

/// Valid inputs the generator mutates, per target (a fuzzer starting from these gets
/// past the first line).
pub fn seeds(target: &str) -> Vec<Vec<u8>> {
    let s: &[&str] = match target {
        "table_decoders" => &[
            "\u{1}W\rQ\rA5.\rMH1000\rD00D001881D01FF00000000D0FE77E3000000000G\rX\r",
            "+0012345\r",
            "@1\r-0000001\r",
            "E\rF\rH\rMA\rI\r",
        ],
        "config_loader" => &[
            include_str!("../../../deploy/iard.toml"),
            "listen = \"0.0.0.0:1\"\ninsecure = true\n[das]\nprofile = \"modern\"\nrate_hz = 5000\n",
            "[table]\nmove_timeout_s = 1e20\npoll_hz = 1e-300\n[rt]\ncpu = 1024\n",
            "[hardware]\ntable_port = \"/dev/ttyS0\"\ncard_base = 0x380\n[tls]\ncert = \"c\"\nkey = \"k\"\n",
            "tokens = [\"a\", \"b\"]\n[engine]\nmethod = \"simpson\"\nzupt_samples = 5\n",
        ],
        "recording_reader" => &[
            "# iar recording: 1\n# rate_hz: 300.03\n# range_g: 1\nindex,volts,accel_g\n0,0.1,0.02\n1,0.2,0.04\n2,-0.1,-0.02\n# end: 3 samples\n",
            "# iar recording: 1\n# rate_hz: 5000\n# table_start_in: 1.5\nindex,volts,accel_g\n0,1e-3,2e-4\n5,0,0\n",
            "0.125\n-0.25\n\n4.99\n",
        ],
        _ => &[],
    };
    s.iter().map(|x| x.as_bytes().to_vec()).collect()
}

/// SplitMix64: a small, fixed generator, so a run is the same inputs on any machine.
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    pub fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

/// Tokens that break parsers: limits, non-finite numbers, separators, escapes.
const TOKENS: &[&str] = &[
    "0",
    "-1",
    "1e20",
    "1e-300",
    "nan",
    "inf",
    "-inf",
    "1e999",
    "18446744073709551615",
    "9223372036854775808",
    "0x385",
    "0o7",
    "0b1",
    "\"",
    "'",
    "\"\"\"",
    "[",
    "]",
    "[[",
    "{",
    "}",
    "=",
    ",",
    ".",
    "\n",
    "\r",
    "\r\n",
    "#",
    "# end: ",
    " samples",
    "\\u0000",
    "\u{0}",
    "é",
    "\u{FFFD}",
    "[tls]",
    "[das]",
    "[rt]",
    "rate_hz",
    "index,volts,accel_g",
    "# iar recording: 1",
    "\u{1}",
    "D0",
    "G",
    "@",
    "+",
    "\u{7f}",
];

/// Input `i` of a run: a seed mutated 1–8 times (byte flips, inserted bytes or
/// tokens, deleted or duplicated ranges, splices, truncation), or, one time in
/// eight, random bytes.
pub fn input(rng: &mut Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    if seeds.is_empty() || rng.below(8) == 0 {
        let n = rng.below(256);
        return (0..n).map(|_| rng.next() as u8).collect();
    }
    let mut v = seeds[rng.below(seeds.len())].clone();
    for _ in 0..1 + rng.below(8) {
        let at = rng.below(v.len() + 1);
        match rng.below(7) {
            0 if !v.is_empty() => {
                let i = rng.below(v.len());
                v[i] ^= 1 << rng.below(8);
            }
            1 => {
                let b: Vec<u8> = (0..1 + rng.below(4)).map(|_| rng.next() as u8).collect();
                v.splice(at..at, b);
            }
            2 => {
                let t = TOKENS[rng.below(TOKENS.len())].as_bytes().to_vec();
                v.splice(at..at, t);
            }
            3 => {
                let end = (at + 1 + rng.below(16)).min(v.len());
                v.drain(at.min(end)..end);
            }
            4 => {
                let end = (at + 1 + rng.below(32)).min(v.len());
                let dup = v[at.min(end)..end].to_vec();
                v.splice(at..at, dup);
            }
            5 => {
                let other = &seeds[rng.below(seeds.len())];
                let from = rng.below(other.len() + 1);
                v.truncate(at);
                v.extend_from_slice(&other[from..]);
            }
            _ => v.truncate(at),
        }
        if v.len() > 64 * 1024 {
            v.truncate(64 * 1024);
        }
    }
    v
}

/// The driver: `[TARGET, N, SEED?]` runs N generated inputs through TARGET and
/// prints the count, the time and the rate. A panic writes the input to
/// `crash-TARGET-I.bin` and returns 1; bad arguments return 2. `quiet` silences the
/// panic message while it runs (the input and message are reported instead).
pub fn drive(args: &[String], quiet: bool) -> u8 {
    let names: Vec<_> = TARGETS.iter().map(|t| t.0).collect();
    let usage = || {
        eprintln!(
            "usage: drive TARGET N [SEED]   (TARGET: {})",
            names.join(", ")
        );
        2
    };
    let (Some(name), Some(Ok(n))) = (args.first(), args.get(1).map(|n| n.parse::<u64>())) else {
        return usage();
    };
    let Some(&(_, target)) = TARGETS.iter().find(|t| t.0 == name) else {
        return usage();
    };
    let seed = match args.get(2).map(|s| s.parse::<u64>()) {
        None => 1,
        Some(Ok(s)) => s,
        Some(Err(_)) => return usage(),
    };
    let corpus = seeds(name);
    let mut rng = Rng::new(seed);
    let hook = quiet.then(|| {
        let h = std::panic::take_hook();
        std::panic::set_hook(Box::new(|_| {}));
        h
    });
    let t = std::time::Instant::now();
    let mut bytes = 0u64;
    let mut result = 0;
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
            result = 1;
            break;
        }
        if (i + 1) % 1_000_000 == 0 {
            eprintln!(
                "{name}: {} inputs, {:.0} s",
                i + 1,
                t.elapsed().as_secs_f64()
            );
        }
    }
    if let Some(h) = hook {
        std::panic::set_hook(h);
    }
    if result == 0 {
        let s = t.elapsed().as_secs_f64();
        println!(
            "{name}: {n} inputs (seed {seed}, {:.1} MB) in {s:.1} s, {:.0} inputs/s, no panic",
            bytes as f64 / 1e6,
            n as f64 / s.max(1e-9)
        );
    }
    result
}
