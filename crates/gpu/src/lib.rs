//! # lightsplat-gpu
//!
//! The wgpu backend of LightSplat: the same [`Backend`] trait as the CPU reference rasterizer of
//! `lightsplat-core`, with projection, a stable radix depth sort, tile binning, per-tile blending
//! and the fused injection with its reduction written in WGSL (`shaders/`). Portable by
//! construction (no optional feature, every buffer sized from `adapter.limits()`, chunking where
//! a view exceeds one binding), and every stage is checked against the CPU reference.
//! [`open_backend`] turns a [`BackendChoice`] into a backend, choosing the CPU where `auto` finds
//! no hardware GPU.

mod gpu;
mod gpu_prepare;

use std::sync::Arc;

pub use gpu::{AdapterSummary, GpuBackend, RASTER_WGSL};
pub use gpu_prepare::{BIN_WGSL, PROJECT_WGSL, RADIX_WGSL, REDUCE_WGSL, SCAN_WGSL};
pub use lightsplat_core::render::{Backend, BackendChoice, CpuBackend, RenderError};

/// Opens the backend `choice` names: `cpu` the reference; `gpu` any adapter (software ones such
/// as lavapipe included); `auto` a hardware GPU, else the CPU rasterizer (saying why in the log).
pub fn open_backend(choice: BackendChoice) -> Result<Arc<dyn Backend>, RenderError> {
    match choice {
        BackendChoice::Cpu => Ok(Arc::new(CpuBackend)),
        BackendChoice::Gpu => Ok(Arc::new(GpuBackend::new(true)?)),
        BackendChoice::Auto => match GpuBackend::new(false) {
            Ok(g) => Ok(Arc::new(g)),
            Err(e) => {
                tracing::info!("no GPU for rendering ({e}); using the CPU rasterizer");
                Ok(Arc::new(CpuBackend))
            }
        },
    }
}
