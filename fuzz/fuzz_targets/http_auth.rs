//! The `Authorization` header's bearer-key check.
//! The body is `checks::http_auth` in `fuzz/checks.rs`, which the stable corpus replay
//! (`tests/it/corpus_replay.rs`) runs too.
#![no_main]

// Every target includes all the checks and runs one of them.
#[allow(dead_code)]
#[path = "../checks.rs"]
mod checks;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    checks::http_auth(data);
});
