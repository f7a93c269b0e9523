//! # lightsplat-gpu
//!
//! The wgpu backend of LightSplat: the same [`Backend`] trait as the CPU reference rasterizer of
//! `lightsplat-core`, with projection, a stable radix depth sort, tile binning, per-tile blending
//! and the fused injection with its reduction written in WGSL (`shaders/`). Portable by
//! construction (no optional feature, every buffer sized from `adapter.limits()`, chunking where
//! a view exceeds one binding), and every stage is checked against the CPU reference.
//! [`open_backend`] turns a [`BackendChoice`] into a backend, choosing the CPU where `auto` finds
//! no hardware GPU.

//!
//! The crate is split by stage, each depending only on those before it: [`constants`] and
//! [`layouts`] (the one source of the values and structs the shaders share with the host; the
//! build script composes and validates every shader with them), `context` (device, buffers,
//! dispatch, error scopes), `pipelines`, `primitives` (scan, radix sort), `view` (host-prepared
//! views and their chunked upload), `prepare` (projection, depth sort and binning on the
//! device), `reduce`, `raster` (blending and fused injection), and `backend`.

mod backend;
pub mod constants;
mod context;
pub mod layouts;
mod pipelines;
mod prepare;
mod primitives;
mod raster;
mod reduce;
pub mod shaders;
mod view;

#[cfg(test)]
mod test_support;

use std::sync::Arc;

pub use backend::GpuBackend;
pub use context::AdapterSummary;
pub use lightsplat_core::render::{Backend, BackendChoice, CpuBackend, RenderError};
pub use shaders::{BIN_WGSL, PROJECT_WGSL, RADIX_WGSL, RASTER_WGSL, REDUCE_WGSL, SCAN_WGSL};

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
