//! [`GpuBackend`]: the [`Backend`] trait on wgpu. Each call decides once where the view is
//! prepared and the records reduced (the device on hardware GPUs; the host on CPU adapters such
//! as lavapipe, where the host's own code is faster), then runs the stages.

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};

use parking_lot::Mutex;

use lightsplat_core::render::contrib::ViewContributions;
use lightsplat_core::render::cpu::PreparedView;
use lightsplat_core::render::{
    check_alpha_input, check_mask_input, with_keep, Backend, BoundScene, CpuBackend, CpuScene,
    DeviceCounters, RenderError,
};
use lightsplat_core::scene::{Camera, Gaussians};

use crate::context::{AdapterSummary, GpuContext};
use crate::pipelines::{Gpu, Pipelines};
use crate::raster::{self, Blended, Reduction};
use crate::view::{self, ViewBuffers};

pub struct GpuBackend {
    ctx: GpuContext,
    pipes: Pipelines,
    /// One view at a time: buffers are per call, the queue is shared.
    serial: Mutex<()>,
    /// Views prepared on the device (the rest were prepared on the host): for logs and tests.
    device_prepared: AtomicU64,
    /// Whether projection/sorting/binning and the pair reduction run on the device (default on
    /// hardware GPUs) or on the host (default on CPU adapters such as lavapipe, where the
    /// host's own code is faster: 4.1 s against 16.4 s for the tiny synthetic scene).
    device_side: AtomicBool,
    /// Pairs a device-prepared view's buffers are made for: grown (never shrunk) whenever a
    /// view needs more, that view then rendered again.
    pair_capacity: AtomicU32,
    /// Records (mask, Gaussian, w) a device-reduced injection's buffers are made for: grown the
    /// same way.
    record_capacity: AtomicU32,
    /// Reduced (mask, Gaussian) pairs such an injection reads back: all of this capacity comes
    /// back, so it follows the counts seen (grown the same way).
    compact_capacity: AtomicU32,
    /// Views rendered again for want of pair or record room (for logs and tests).
    pair_retries: AtomicU64,
}

/// The capacities one attempt at a view is made with.
#[derive(Debug, Clone, Copy)]
struct Room {
    pairs: u32,
    records: u32,
    compact: u32,
}

/// The pair capacity a backend starts with (256 KiB a buffer); binding a scene raises it to two
/// pairs a Gaussian, and a view that needs more raises it to its own total and a quarter.
const FIRST_PAIR_CAPACITY: u32 = 1 << 16;

/// The compact list's first capacity (48 KiB read back a view until views need more).
const FIRST_COMPACT_CAPACITY: u32 = 1 << 12;

impl GpuBackend {
    /// Opens the first adapter of the backends in `WGPU_BACKEND` (default: all enabled, i.e.
    /// Vulkan here) and compiles the pipelines. `allow_cpu` admits software adapters (lavapipe).
    pub fn new(allow_cpu: bool) -> Result<GpuBackend, RenderError> {
        let ctx = GpuContext::open(allow_cpu)?;
        let pipes = Pipelines::new(&ctx)?;
        let a = &ctx.adapter;
        tracing::info!(
            "GPU backend: {} ({}, {}, driver {}), max storage binding {} MiB",
            a.name,
            a.backend,
            a.device_type,
            a.driver,
            ctx.max_binding() >> 20
        );
        // LIGHTSPLAT_GPU_PREPARE=device|host overrides the default (benchmarks).
        let device_side = match std::env::var("LIGHTSPLAT_GPU_PREPARE").as_deref() {
            Ok("device") => true,
            Ok("host") => false,
            _ => !a.is_cpu,
        };
        Ok(GpuBackend {
            ctx,
            pipes,
            serial: Mutex::new(()),
            device_prepared: AtomicU64::new(0),
            device_side: AtomicBool::new(device_side),
            pair_capacity: AtomicU32::new(FIRST_PAIR_CAPACITY),
            record_capacity: AtomicU32::new(FIRST_PAIR_CAPACITY),
            compact_capacity: AtomicU32::new(FIRST_COMPACT_CAPACITY),
            pair_retries: AtomicU64::new(0),
        })
    }

    pub fn adapter(&self) -> &AdapterSummary {
        &self.ctx.adapter
    }

    pub(crate) fn gpu(&self) -> Gpu<'_> {
        Gpu {
            ctx: &self.ctx,
            pipes: &self.pipes,
        }
    }

    /// Lowers the per-binding size this backend plans with (never above the adapter's limit):
    /// a smaller cap forces the chunked paths, which the tests use to cover scenes larger than
    /// one binding without allocating gigabytes.
    pub fn set_max_binding(&mut self, bytes: u64) {
        self.ctx.set_max_binding(bytes);
    }

    /// Lowers the per-dimension workgroup count (default 65 535) so tests exercise the 2D
    /// dispatch of every kernel without scenes of millions of tiles.
    pub fn set_max_dispatch_x(&self, x: u32) {
        self.ctx.set_max_dispatch_x(x);
    }

    /// Runs view preparation and the pair reduction on the device (`true`) or the host.
    pub fn set_device_side(&self, on: bool) {
        self.device_side.store(on, Ordering::Relaxed);
    }

    pub fn device_side(&self) -> bool {
        self.device_side.load(Ordering::Relaxed)
    }

    /// How many times a view was rendered again because its pairs or records outgrew the
    /// capacity.
    pub fn pair_retries(&self) -> u64 {
        self.pair_retries.load(Ordering::Relaxed)
    }

    /// Sets the pair capacity device-prepared views start from (tests: a small one forces the
    /// grow-and-render-again path).
    pub fn set_pair_capacity(&self, pairs: u32) {
        self.pair_capacity.store(pairs.max(1), Ordering::Relaxed);
    }

    /// Sets the capacity of a device-reduced injection's compact list (tests, as above).
    pub fn set_compact_capacity(&self, pairs: u32) {
        self.compact_capacity.store(pairs.max(1), Ordering::Relaxed);
    }

    /// Sets the record capacity of device-reduced injections (tests, as above).
    pub fn set_record_capacity(&self, records: u32) {
        self.record_capacity
            .store(records.max(1), Ordering::Relaxed);
    }

    /// Runs `attempt` with the current pair capacity until its view's pairs fit, growing the
    /// capacity to what the view needed (with a quarter more) each time they did not. A view's
    /// pair total does not change between attempts, so the second attempt fits (or the view no
    /// longer fits the device and the attempt prepares it on the host).
    fn with_pair_room<T>(
        &self,
        mut attempt: impl FnMut(Room) -> Result<Blended<T>, RenderError>,
    ) -> Result<T, RenderError> {
        let grown =
            |total: u32| (total as u64 + total as u64 / 4 + 1024).min(u32::MAX as u64) as u32;
        loop {
            let room = Room {
                pairs: self.pair_capacity.load(Ordering::Relaxed),
                records: self.record_capacity.load(Ordering::Relaxed),
                compact: self.compact_capacity.load(Ordering::Relaxed),
            };
            match attempt(room)? {
                Blended::Done(t) => return Ok(t),
                Blended::NeedsPairs(total) => {
                    self.pair_capacity
                        .fetch_max(grown(total), Ordering::Relaxed);
                }
                Blended::NeedsRecords(total) => {
                    self.record_capacity
                        .fetch_max(grown(total), Ordering::Relaxed);
                }
                Blended::NeedsCompact(total) => {
                    self.compact_capacity
                        .fetch_max(grown(total), Ordering::Relaxed);
                }
            }
            self.pair_retries.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// How many views were projected, sorted and binned on the device so far.
    pub fn device_prepared_views(&self) -> u64 {
        self.device_prepared.load(Ordering::Relaxed)
    }

    /// The view's buffers: prepared on the device when asked and everything fits one binding
    /// each, else prepared on the host and chunked.
    fn view(
        &self,
        gaussians: &Gaussians,
        camera: &Camera,
        subset: Option<&[bool]>,
        on_device: bool,
        pair_capacity: u32,
    ) -> Result<ViewBuffers, RenderError> {
        if on_device {
            if let Some(v) =
                crate::prepare::device_view(self.gpu(), gaussians, camera, subset, pair_capacity)?
            {
                self.device_prepared.fetch_add(1, Ordering::Relaxed);
                return Ok(v);
            }
        }
        let prepared = with_keep(subset, |keep| PreparedView::new(gaussians, camera, keep));
        Ok(view::upload(&self.ctx, &prepared))
    }

    fn reduction(on_device: bool) -> Reduction {
        if on_device {
            Reduction::Device
        } else {
            Reduction::Host
        }
    }

    /// 1 − T per pixel of a prepared view (projection, sorting and binning done on the host).
    pub fn alpha_prepared(&self, prepared: &PreparedView) -> Result<Vec<f32>, RenderError> {
        let _guard = self.serial.lock();
        self.ctx.scoped("alpha render", || {
            // A host-prepared view has no pair room to run out of.
            self.with_pair_room(|_| raster::alpha(self.gpu(), &view::upload(&self.ctx, prepared)))
        })
    }

    /// Fused injection of a host-prepared view.
    pub fn contributions_prepared(
        &self,
        prepared: &PreparedView,
        mask_ids: &[i32],
        threshold: f32,
    ) -> Result<ViewContributions, RenderError> {
        let _guard = self.serial.lock();
        let reduction = Self::reduction(self.device_side());
        self.ctx.scoped("fused injection", || {
            let view = view::upload(&self.ctx, prepared);
            self.with_pair_room(|room| {
                raster::contributions(
                    self.gpu(),
                    &view,
                    mask_ids,
                    threshold,
                    reduction,
                    room.records,
                    room.compact,
                )
            })
        })
    }
}

/// A scene bound to the GPU backend: on the device side its Gaussians are uploaded once, at
/// binding, and every view is projected, sorted and binned from that buffer; on the host side
/// (CPU adapters, or scenes past one binding) views are prepared from the CPU's chunked scene,
/// reusing its buffers from view to view, and only each view's kernels and entries go up.
struct GpuScene<'a> {
    backend: &'a GpuBackend,
    gaussians: &'a Gaussians,
    /// Where views are prepared and reduced, decided once at binding.
    on_device: bool,
    /// The packed Gaussians on the device (device side, when they fit one binding).
    packed: Option<wgpu::Buffer>,
    /// The host side's chunked scene, made on first use.
    host: std::sync::OnceLock<CpuScene<'a>>,
}

impl GpuScene<'_> {
    fn view(
        &self,
        camera: &Camera,
        subset: Option<&[bool]>,
        pair_capacity: u32,
    ) -> Result<ViewBuffers, RenderError> {
        let b = self.backend;
        if let Some(packed) = &self.packed {
            let n = self.gaussians.len();
            let view =
                crate::prepare::device_view_of(b.gpu(), packed, n, camera, subset, pair_capacity)?;
            if let Some(v) = view {
                b.device_prepared.fetch_add(1, Ordering::Relaxed);
                return Ok(v);
            }
        }
        let host = self.host.get_or_init(|| CpuScene::new(self.gaussians));
        let upload = |prepared: &PreparedView| view::upload(&b.ctx, prepared);
        Ok(with_keep(subset, |keep| {
            host.with_view(camera, keep, upload)
        }))
    }
}

impl BoundScene for GpuScene<'_> {
    fn contributions(
        &self,
        camera: &Camera,
        mask_ids: &[i32],
        threshold: f32,
    ) -> Result<ViewContributions, RenderError> {
        check_mask_input(camera, mask_ids)?;
        let b = self.backend;
        let _guard = b.serial.lock();
        b.ctx.scoped("fused injection", || {
            b.with_pair_room(|room| {
                let view = self.view(camera, None, room.pairs)?;
                raster::contributions(
                    b.gpu(),
                    &view,
                    mask_ids,
                    threshold,
                    GpuBackend::reduction(self.on_device),
                    room.records,
                    room.compact,
                )
            })
        })
    }

    fn alpha(&self, camera: &Camera, subset: Option<&[bool]>) -> Result<Vec<f32>, RenderError> {
        check_alpha_input(self.gaussians, camera, subset)?;
        let b = self.backend;
        let _guard = b.serial.lock();
        b.ctx.scoped("alpha render", || {
            b.with_pair_room(|room| raster::alpha(b.gpu(), &self.view(camera, subset, room.pairs)?))
        })
    }
}

impl Backend for GpuBackend {
    fn device_counters(&self) -> Option<DeviceCounters> {
        Some(self.ctx.counters())
    }

    fn bind<'a>(
        &'a self,
        gaussians: &'a Gaussians,
    ) -> Result<Box<dyn BoundScene + 'a>, RenderError> {
        let on_device = self.device_side();
        // Room for two pairs a Gaussian from the start: most views then fit at the first try.
        let two_per_gaussian = (gaussians.len() as u64 * 2).min(u32::MAX as u64) as u32;
        self.pair_capacity
            .fetch_max(two_per_gaussian, Ordering::Relaxed);
        let packed = if on_device && crate::prepare::fits_device(self.gpu(), gaussians.len()) {
            let _guard = self.serial.lock();
            Some(self.ctx.scoped("uploading the Gaussians", || {
                Ok(crate::prepare::upload_gaussians(self.gpu(), gaussians))
            })?)
        } else {
            None
        };
        Ok(Box::new(GpuScene {
            backend: self,
            gaussians,
            on_device,
            packed,
            host: std::sync::OnceLock::new(),
        }))
    }

    fn name(&self) -> String {
        // "llvmpipe (LLVM 15.0.6, 256 bits)" → "llvmpipe": the first word names the device.
        let a = &self.ctx.adapter;
        let short = a.name.split(" (").next().unwrap_or(&a.name);
        let side = if self.device_side() {
            ""
        } else {
            ", host prep"
        };
        format!("gpu ({short}, {}{side})", a.backend)
    }

    fn contributions(
        &self,
        gaussians: &Gaussians,
        camera: &Camera,
        mask_ids: &[i32],
        threshold: f32,
    ) -> Result<ViewContributions, RenderError> {
        check_mask_input(camera, mask_ids)?;
        let _guard = self.serial.lock();
        // Decided once per call: a concurrent set_device_side cannot mix the two paths.
        let on_device = self.device_side();
        self.ctx.scoped("fused injection", || {
            self.with_pair_room(|room| {
                let view = self.view(gaussians, camera, None, on_device, room.pairs)?;
                raster::contributions(
                    self.gpu(),
                    &view,
                    mask_ids,
                    threshold,
                    Self::reduction(on_device),
                    room.records,
                    room.compact,
                )
            })
        })
    }

    fn alpha(
        &self,
        gaussians: &Gaussians,
        camera: &Camera,
        subset: Option<&[bool]>,
    ) -> Result<Vec<f32>, RenderError> {
        check_alpha_input(gaussians, camera, subset)?;
        let _guard = self.serial.lock();
        let on_device = self.device_side();
        self.ctx.scoped("alpha render", || {
            self.with_pair_room(|room| {
                let view = self.view(gaussians, camera, subset, on_device, room.pairs)?;
                raster::alpha(self.gpu(), &view)
            })
        })
    }

    /// Colour images are rendered by the CPU reference (SH evaluation and colour blending on the
    /// GPU are not implemented; distillation does not need them).
    fn rgb(
        &self,
        gaussians: &Gaussians,
        camera: &Camera,
        background: [f32; 3],
    ) -> Result<Vec<[f32; 3]>, RenderError> {
        CpuBackend.rgb(gaussians, camera, background)
    }
}
