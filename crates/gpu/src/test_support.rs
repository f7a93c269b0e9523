//! For the per-stage unit tests: the GPU backend (device side forced), or a SKIP line — a
//! failure under `REQUIRE_GPU=1`.

use crate::GpuBackend;

pub fn gpu_or_skip(test: &str) -> Option<GpuBackend> {
    match GpuBackend::new(true) {
        Ok(g) => {
            g.set_device_side(true);
            Some(g)
        }
        Err(e) => lightsplat_testkit::skip_or_fail("REQUIRE_GPU", test, e),
    }
}
