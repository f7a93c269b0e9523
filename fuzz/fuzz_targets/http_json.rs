//! The HTTP routes' JSON bodies (select, segment, edit with its selection, export).
#![no_main]

use libfuzzer_sys::fuzz_target;
use lightsplat_server::api::fuzzing;

fuzz_target!(|data: &[u8]| {
    fuzzing::parse_json_bodies(data);
});
