//! PLY header: `ply::check_header` on arbitrary bytes (the whole input is the file).
#![no_main]

use std::io::Cursor;
use std::path::Path;

use libfuzzer_sys::fuzz_target;
use lightsplat_core::scene::ply;

fuzz_target!(|data: &[u8]| {
    let len = data.len() as u64;
    let _ = ply::check_header_from_reader(Path::new("fuzz.ply"), &mut Cursor::new(data), len);
});
