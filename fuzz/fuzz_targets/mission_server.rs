//! Fuzz target `mission_server`: the body and its invariants live in `fuzz/harness`, shared with the
//! stable corpus replay in `tests/fuzz_corpus.rs`.
#![no_main]

#[allow(dead_code)]
#[path = "../harness/mod.rs"]
mod harness;

libfuzzer_sys::fuzz_target!(|data: &[u8]| harness::mission_server(data));
