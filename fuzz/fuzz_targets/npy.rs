//! `.npy`: header validation and the float and integer readers.
#![no_main]

use std::io::Cursor;
use std::path::Path;

use libfuzzer_sys::fuzz_target;
use lightsplat_core::npy;

fuzz_target!(|data: &[u8]| {
    let path = Path::new("fuzz.npy");
    let len = data.len() as u64;
    if let Ok((shape, v)) = npy::read_f32_from_reader(path, &mut Cursor::new(data), len) {
        assert_eq!(shape.iter().product::<u64>(), v.len() as u64);
    }
    if let Ok((shape, v)) = npy::read_i32_from_reader(path, &mut Cursor::new(data), len) {
        assert_eq!(shape.iter().product::<u64>(), v.len() as u64);
    }
});
