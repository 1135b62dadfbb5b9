//! libFuzzer entry point; the body and its invariants are in src/lib.rs.
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| iar_fuzz::recording_reader(data));
