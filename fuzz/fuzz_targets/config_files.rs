//! Fuzz target `config_files`: the body and its invariants live in `fuzz/harness`, shared with the
//! stable corpus replay in `tests/fuzz_corpus.rs`.
#![no_main]

#[allow(dead_code)]
#[path = "../harness/mod.rs"]
mod harness;

libfuzzer_sys::fuzz_target!(|data: &[u8]| harness::config_files(data));
