//! Fuzzes the Anorad decoders: any bytes must end in values or errors, never a
//! panic, and the simulated controller must survive them too.
#![no_main]

use iar::table::protocol::{CommandDecoder, ReplyDecoder, ReplyKind, parse_commands};
use iar::table::sim::{Controller, SimConfig};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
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
});
