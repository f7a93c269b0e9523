//! The HTTP routes' query strings (upload overrides and name, select, render, export).
#![no_main]

use libfuzzer_sys::fuzz_target;
use lightsplat_server::api::fuzzing;

fuzz_target!(|data: &[u8]| {
    // axum hands the handlers the raw query as a `String`.
    if let Ok(raw) = std::str::from_utf8(data) {
        fuzzing::parse_query_strings(raw);
    }
});
