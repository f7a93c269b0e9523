//! LERF-OVS labelme ground truth (`label/<scene>/frame_*.json`): parsing and rasterising.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use lightsplat_bench::eval::labelme;

fuzz_target!(|data: &[u8]| {
    // The file reader refuses non-UTF-8 (read_to_string) before parsing.
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(frame) = labelme::parse_label(Path::new("frame.json"), text) {
        let px = frame.width as usize * frame.height as usize;
        assert!(frame.categories.values().all(|m| m.len() == px));
    }
});
