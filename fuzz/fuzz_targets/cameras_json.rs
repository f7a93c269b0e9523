//! The 3DGS trainer's `cameras.json`.
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;
use lightsplat_core::scene::cameras;

fuzz_target!(|data: &[u8]| {
    if let Ok(cams) = cameras::read_cameras_json_from_reader(Path::new("cameras.json"), data) {
        for c in &cams {
            assert!(c.width > 0 && c.height > 0 && c.fx > 0.0 && c.fy > 0.0);
            assert!(c.translation.iter().all(|v| v.is_finite()));
        }
    }
});
