//! The wgpu backend: per-tile blending and the fused injection on the GPU
//! (`shaders/raster.wgsl`), behind the same [`Backend`] trait as the CPU reference.
//!
//! This stage keeps projection, depth sorting and tile binning on the host (the f64
//! [`PreparedView`], exact to the reference) and runs the per-pixel work — the part that costs —
//! on the device: an ALPHA pass for mask images, and for injection a COUNT pass (pairs with
//! w ≥ τ per pixel), a host-side scan, and a WRITE pass that emits the compact (mask, Gaussian, w)
//! list in the CPU visitor's order. Only that list is read back.
//!
//! Portability: no optional feature is requested; every buffer is sized against
//! `adapter.limits()` (lavapipe allows 128 MiB per storage binding), and a view whose tile lists
//! or pair lists exceed a binding is processed in tile-range chunks; dispatches are 2D past
//! 65 535 workgroups. Validation errors, out-of-memory and device loss become [`RenderError`]s.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

use wgpu::util::DeviceExt;

use lightsplat_core::render::contrib::ViewContributions;
use lightsplat_core::render::cpu::PreparedView;
use lightsplat_core::render::project::{TileGrid, TILE};
use lightsplat_core::render::{
    check_alpha_input, check_mask_input, Backend, CpuBackend, RenderError,
};
use lightsplat_core::scene::{Camera, Gaussians};

/// The WGSL sources, compiled into the binary (and validated by naga in the tests).
pub const RASTER_WGSL: &str = include_str!("../shaders/raster.wgsl");

const MODE_ALPHA: u32 = 0;
const MODE_COUNT: u32 = 1;
const MODE_WRITE: u32 = 2;
const PIXELS_PER_TILE: usize = (TILE * TILE) as usize;
const KERNEL_BYTES: u64 = 32;
const PAIR_BYTES: u64 = 12;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    width: u32,
    height: u32,
    tiles_x: u32,
    tile_begin: u32,
    tile_end: u32,
    dispatch_x: u32,
    mode: u32,
    threshold: f32,
    entry_base: u32,
    pair_base: u32,
    chunk_tile: u32,
    _pad: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GpuKernel {
    mx: f32,
    my: f32,
    ca: f32,
    cb: f32,
    cc: f32,
    opacity: f32,
    cutoff: f32,
    index: u32,
}

/// What the adapter is, for logs and for `auto` (which skips CPU adapters such as lavapipe).
#[derive(Debug, Clone)]
pub struct AdapterSummary {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
    pub is_cpu: bool,
    pub max_binding: u64,
}

pub struct GpuBackend {
    device: wgpu::Device,
    queue: wgpu::Queue,
    pipeline: wgpu::ComputePipeline,
    layout: wgpu::BindGroupLayout,
    pub adapter: AdapterSummary,
    /// Largest storage binding we use (the device limit, capped by max buffer size).
    max_binding: u64,
    lost: Arc<AtomicBool>,
    /// One view at a time: buffers are per call, the queue is shared.
    serial: Mutex<()>,
    prep: crate::gpu_prepare::PreparePipelines,
    /// Views prepared on the device (the rest were prepared on the host): for logs and tests.
    device_prepared: std::sync::atomic::AtomicU64,
    /// Whether projection/sorting/binning and the pair reduction run on the device (default on
    /// hardware GPUs) or on the host (default on CPU adapters such as lavapipe, where the
    /// host's own code is faster: 4.1 s against 16.4 s for the tiny synthetic scene).
    device_side: AtomicBool,
    max_dispatch_x: std::sync::atomic::AtomicU32,
}

fn device_err(e: impl std::fmt::Display) -> RenderError {
    RenderError::Device(e.to_string())
}

impl GpuBackend {
    /// Opens the first adapter of the backends in `WGPU_BACKEND` (default: all enabled, i.e.
    /// Vulkan here). `allow_cpu` admits software adapters (lavapipe).
    pub fn new(allow_cpu: bool) -> Result<GpuBackend, RenderError> {
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            force_fallback_adapter: false,
            compatible_surface: None,
            ..Default::default()
        }))
        .map_err(|e| RenderError::Device(format!("no GPU adapter: {e}")))?;
        let info = adapter.get_info();
        let limits = adapter.limits();
        let is_cpu = info.device_type == wgpu::DeviceType::Cpu;
        if is_cpu && !allow_cpu {
            return Err(RenderError::Device(format!(
                "the only adapter is a CPU implementation ({}); use --backend gpu to run on it",
                info.name
            )));
        }
        let max_binding =
            (limits.max_storage_buffer_binding_size as u64).min(limits.max_buffer_size);
        let summary = AdapterSummary {
            name: info.name.clone(),
            backend: format!("{:?}", info.backend),
            device_type: format!("{:?}", info.device_type),
            driver: format!("{} {}", info.driver, info.driver_info),
            is_cpu,
            max_binding,
        };
        // Ask for the adapter's own limits on what we size against; nothing optional.
        let required_limits = wgpu::Limits {
            max_storage_buffer_binding_size: limits.max_storage_buffer_binding_size,
            max_buffer_size: limits.max_buffer_size,
            max_compute_workgroups_per_dimension: limits.max_compute_workgroups_per_dimension,
            ..wgpu::Limits::default()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("lightsplat"),
            required_features: wgpu::Features::empty(),
            required_limits,
            ..Default::default()
        }))
        .map_err(|e| RenderError::Device(format!("opening {}: {e}", info.name)))?;
        let lost = Arc::new(AtomicBool::new(false));
        {
            let lost = lost.clone();
            device.set_device_lost_callback(move |reason, message| {
                tracing::error!("GPU device lost ({reason:?}): {message}");
                lost.store(true, Ordering::SeqCst);
            });
        }
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("raster.wgsl"),
            source: wgpu::ShaderSource::Wgsl(RASTER_WGSL.into()),
        });
        let entry = |binding: u32, ty: wgpu::BufferBindingType| wgpu::BindGroupLayoutEntry {
            binding,
            visibility: wgpu::ShaderStages::COMPUTE,
            ty: wgpu::BindingType::Buffer {
                ty,
                has_dynamic_offset: false,
                min_binding_size: None,
            },
            count: None,
        };
        let ro = wgpu::BufferBindingType::Storage { read_only: true };
        let rw = wgpu::BufferBindingType::Storage { read_only: false };
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("raster"),
            entries: &[
                entry(0, wgpu::BufferBindingType::Uniform),
                entry(1, ro),
                entry(2, ro),
                entry(3, ro),
                entry(4, ro),
                entry(5, rw),
                entry(6, rw),
                entry(7, rw),
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("raster"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("raster"),
            layout: Some(&pipeline_layout),
            module: &module,
            entry_point: Some("main"),
            compilation_options: Default::default(),
            cache: None,
        });
        let prep = crate::gpu_prepare::PreparePipelines::new(&device);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(RenderError::Device(format!("compiling the shaders: {e}")));
        }
        tracing::info!(
            "GPU backend: {} ({}, {}, driver {}), max storage binding {} MiB",
            summary.name,
            summary.backend,
            summary.device_type,
            summary.driver,
            max_binding >> 20
        );
        Ok(GpuBackend {
            device,
            queue,
            pipeline,
            layout,
            adapter: summary,
            max_binding,
            lost,
            serial: Mutex::new(()),
            prep,
            device_prepared: std::sync::atomic::AtomicU64::new(0),
            // LIGHTSPLAT_GPU_PREPARE=device|host overrides the default (benchmarks).
            device_side: AtomicBool::new(
                match std::env::var("LIGHTSPLAT_GPU_PREPARE").as_deref() {
                    Ok("device") => true,
                    Ok("host") => false,
                    _ => !is_cpu,
                },
            ),
            max_dispatch_x: std::sync::atomic::AtomicU32::new(65_535),
        })
    }

    /// Lowers the per-binding size this backend plans with (never above the adapter's limit):
    /// a smaller cap forces the chunked paths, which the tests use to cover scenes larger than
    /// one binding without allocating gigabytes.
    pub fn set_max_binding(&mut self, bytes: u64) {
        self.max_binding = bytes.clamp(1024, self.adapter.max_binding);
    }

    /// Runs view preparation and the pair reduction on the device (`true`) or the host.
    pub fn set_device_side(&self, on: bool) {
        self.device_side.store(on, Ordering::Relaxed);
    }

    pub fn device_side(&self) -> bool {
        self.device_side.load(Ordering::Relaxed)
    }

    /// How many views were projected, sorted and binned on the device so far.
    pub fn device_prepared_views(&self) -> u64 {
        self.device_prepared.load(Ordering::Relaxed)
    }

    pub(crate) fn device(&self) -> &wgpu::Device {
        &self.device
    }
    pub(crate) fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }
    pub(crate) fn prep(&self) -> &crate::gpu_prepare::PreparePipelines {
        &self.prep
    }
    pub(crate) fn max_binding(&self) -> u64 {
        self.max_binding
    }

    fn check_alive(&self) -> Result<(), RenderError> {
        if self.lost.load(Ordering::SeqCst) {
            return Err(RenderError::Device("the GPU device was lost".into()));
        }
        Ok(())
    }

    pub(crate) fn storage(&self, label: &str, bytes: &[u8]) -> wgpu::Buffer {
        // wgpu refuses zero-sized bindings: pad to one element.
        let padded;
        let contents = if bytes.is_empty() {
            padded = [0u8; 64];
            &padded[..]
        } else {
            bytes
        };
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents,
                usage: wgpu::BufferUsages::STORAGE
                    | wgpu::BufferUsages::COPY_SRC
                    | wgpu::BufferUsages::COPY_DST,
            })
    }

    pub(crate) fn zeroed(&self, label: &str, bytes: u64) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: bytes.max(16).next_multiple_of(4),
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    /// Copies `bytes` bytes of `buffer` back to the host.
    pub(crate) fn read_back(
        &self,
        buffer: &wgpu::Buffer,
        bytes: u64,
    ) -> Result<Vec<u8>, RenderError> {
        self.read_back_at(buffer, 0, bytes)
    }

    /// Copies `bytes` bytes of `buffer` from `offset` (a multiple of 4) back to the host.
    pub(crate) fn read_back_at(
        &self,
        buffer: &wgpu::Buffer,
        offset: u64,
        bytes: u64,
    ) -> Result<Vec<u8>, RenderError> {
        if bytes == 0 {
            return Ok(Vec::new());
        }
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: bytes.next_multiple_of(4),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut enc = self.device.create_command_encoder(&Default::default());
        enc.copy_buffer_to_buffer(buffer, offset, &staging, 0, bytes.next_multiple_of(4));
        self.queue.submit([enc.finish()]);
        let slice = staging.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(device_err)?;
        rx.recv()
            .map_err(device_err)?
            .map_err(|e| RenderError::Device(format!("reading back: {e}")))?;
        let data = slice.get_mapped_range().map_err(device_err)?;
        let out = data[..bytes as usize].to_vec();
        drop(data);
        staging.unmap();
        Ok(out)
    }

    #[allow(clippy::too_many_arguments)]
    fn dispatch(
        &self,
        params: Params,
        kernels: &wgpu::Buffer,
        offsets: &wgpu::Buffer,
        entries: &wgpu::Buffer,
        masks: &wgpu::Buffer,
        alpha: &wgpu::Buffer,
        slots: &wgpu::Buffer,
        pairs: &wgpu::Buffer,
    ) -> Result<(), RenderError> {
        let tiles = params.tile_end - params.tile_begin;
        if tiles == 0 {
            return Ok(());
        }
        let uniform = self
            .device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("params"),
                contents: bytemuck::bytes_of(&params),
                usage: wgpu::BufferUsages::UNIFORM,
            });
        let bind = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("raster"),
            layout: &self.layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: uniform.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: kernels.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: offsets.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 3,
                    resource: entries.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 4,
                    resource: masks.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 5,
                    resource: alpha.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 6,
                    resource: slots.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 7,
                    resource: pairs.as_entire_binding(),
                },
            ],
        });
        let mut enc = self.device.create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups(params.dispatch_x, tiles.div_ceil(params.dispatch_x), 1);
        }
        self.queue.submit([enc.finish()]);
        Ok(())
    }

    /// Runs `f` inside out-of-memory and validation error scopes; their errors, and a lost
    /// device, become [`RenderError::Device`].
    fn scoped<T>(
        &self,
        what: &str,
        f: impl FnOnce() -> Result<T, RenderError>,
    ) -> Result<T, RenderError> {
        self.check_alive()?;
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let result = f();
        let v = pollster::block_on(validation.pop());
        let o = pollster::block_on(oom.pop());
        if let Some(e) = o {
            return Err(RenderError::Device(format!(
                "{what}: out of GPU memory: {e}"
            )));
        }
        if let Some(e) = v {
            return Err(RenderError::Device(format!("{what}: {e}")));
        }
        self.check_alive()?;
        result
    }

    /// Tile-range chunks whose entry slice fits one binding — and, when the view's kernels do
    /// not fit one binding, whose own kernels (at most one per entry) do.
    fn chunks(&self, prepared: &PreparedView, kernels_fit: bool) -> Vec<(usize, usize)> {
        let per_entry = if kernels_fit { 4 } else { KERNEL_BYTES };
        let max_entries = (self.max_binding / per_entry) as usize;
        // Slots: 256 u32 per tile, plus the total.
        let max_tiles = (((self.max_binding / 4) as usize - 1) / PIXELS_PER_TILE).max(1);
        let tiles = prepared.grid.tile_count();
        let off = &prepared.tile_offsets;
        let mut out = Vec::new();
        let mut begin = 0;
        while begin < tiles {
            let mut end = begin + 1;
            while end < tiles
                && end - begin < max_tiles
                && (off[end + 1] - off[begin]) as usize <= max_entries
            {
                end += 1;
            }
            out.push((begin, end));
            begin = end;
        }
        out
    }

    fn kernels_of(prepared: &PreparedView) -> Vec<GpuKernel> {
        prepared
            .splats
            .iter()
            .map(|s| {
                let k = s.kernel;
                GpuKernel {
                    mx: k.mean[0],
                    my: k.mean[1],
                    ca: k.conic[0],
                    cb: k.conic[1],
                    cc: k.conic[2],
                    opacity: k.opacity,
                    cutoff: k.power_cutoff,
                    index: k.index,
                }
            })
            .collect()
    }

    fn kernels_fit(&self, prepared: &PreparedView) -> bool {
        prepared.splats.len() as u64 * KERNEL_BYTES <= self.max_binding
    }

    /// The kernel and entry buffers of chunk `[begin, end)`: the view's own when its kernels fit
    /// one binding, else the chunk's kernels alone with its entries renumbered to them.
    fn chunk_buffers(
        &self,
        prepared: &PreparedView,
        all: &[GpuKernel],
        shared: Option<&wgpu::Buffer>,
        begin: usize,
        end: usize,
    ) -> (Option<wgpu::Buffer>, wgpu::Buffer) {
        let (e0, e1) = (
            prepared.tile_offsets[begin] as usize,
            prepared.tile_offsets[end] as usize,
        );
        let slice = &prepared.tile_entries[e0..e1];
        if shared.is_some() {
            return (None, self.storage("entries", bytemuck::cast_slice(slice)));
        }
        let mut local_of = rustc_hash::FxHashMap::default();
        let mut kernels = Vec::new();
        let entries: Vec<u32> = slice
            .iter()
            .map(|&k| {
                *local_of.entry(k).or_insert_with(|| {
                    kernels.push(all[k as usize]);
                    kernels.len() as u32 - 1
                })
            })
            .collect();
        (
            Some(self.storage("chunk kernels", bytemuck::cast_slice(&kernels))),
            self.storage("entries", bytemuck::cast_slice(&entries)),
        )
    }

    fn base_params(grid: TileGrid, mode: u32, threshold: f32, dispatch_x: u32) -> Params {
        Params {
            width: grid.width,
            height: grid.height,
            tiles_x: grid.tiles_x,
            tile_begin: 0,
            tile_end: 0,
            dispatch_x,
            mode,
            threshold,
            entry_base: 0,
            pair_base: 0,
            chunk_tile: 0,
            _pad: 0,
        }
    }

    fn dispatch_x(&self, tiles: usize) -> u32 {
        tiles.clamp(1, self.max_dispatch_x.load(Ordering::Relaxed) as usize) as u32
    }

    /// (x, y) workgroup counts for `groups` workgroups, x at most the dispatch limit (65 535).
    pub(crate) fn grid_2d(&self, groups: u32) -> (u32, u32) {
        let x = groups.clamp(1, self.max_dispatch_x.load(Ordering::Relaxed));
        (x, groups.div_ceil(x).max(1))
    }

    /// Lowers the per-dimension workgroup count (default 65 535) so tests exercise the 2D
    /// dispatch of every kernel without scenes of millions of tiles.
    pub fn set_max_dispatch_x(&self, x: u32) {
        self.max_dispatch_x
            .store(x.clamp(1, 65_535), Ordering::Relaxed);
    }

    /// Uploads a host-prepared view, in tile-range chunks that fit the bindings.
    fn host_view(&self, prepared: &PreparedView) -> ViewBuffers {
        let all = Self::kernels_of(prepared);
        let fit = self.kernels_fit(prepared);
        let shared = fit.then(|| self.storage("kernels", bytemuck::cast_slice(&all)));
        let offsets = self.storage("tile offsets", bytemuck::cast_slice(&prepared.tile_offsets));
        let chunks = self
            .chunks(prepared, fit)
            .into_iter()
            .map(|(begin, end)| {
                let (kernels, entries) =
                    self.chunk_buffers(prepared, &all, shared.as_ref(), begin, end);
                ChunkBuffers {
                    begin,
                    end,
                    entry_base: prepared.tile_offsets[begin],
                    kernels,
                    entries,
                    entry_count: prepared.tile_offsets[end] - prepared.tile_offsets[begin],
                }
            })
            .collect();
        ViewBuffers {
            grid: prepared.grid,
            offsets,
            kernels: shared,
            chunks,
        }
    }

    /// The view's buffers: prepared on the device when everything fits one binding each,
    /// else prepared on the host and chunked.
    fn view(
        &self,
        gaussians: &Gaussians,
        camera: &Camera,
        subset: Option<&[bool]>,
    ) -> Result<ViewBuffers, RenderError> {
        if self.device_side() {
            if let Some(v) = self.device_view(gaussians, camera, subset)? {
                self.device_prepared.fetch_add(1, Ordering::Relaxed);
                return Ok(v);
            }
        }
        let prepared = match subset {
            Some(s) => PreparedView::new(gaussians, camera, Some(&|i: usize| s[i])),
            None => PreparedView::new(gaussians, camera, None),
        };
        Ok(self.host_view(&prepared))
    }

    /// 1 − T per pixel of a prepared view (projection, sorting and binning done on the host).
    pub fn alpha_prepared(&self, prepared: &PreparedView) -> Result<Vec<f32>, RenderError> {
        let _guard = self.serial.lock().unwrap_or_else(|p| p.into_inner());
        self.scoped("alpha render", || {
            let view = self.host_view(prepared);
            self.alpha_view(&view)
        })
    }

    /// Fused injection of a host-prepared view.
    pub fn contributions_prepared(
        &self,
        prepared: &PreparedView,
        mask_ids: &[i32],
        threshold: f32,
    ) -> Result<ViewContributions, RenderError> {
        let _guard = self.serial.lock().unwrap_or_else(|p| p.into_inner());
        self.scoped("fused injection", || {
            let view = self.host_view(prepared);
            self.contributions_view(&view, mask_ids, threshold)
        })
    }

    fn alpha_view(&self, view: &ViewBuffers) -> Result<Vec<f32>, RenderError> {
        let grid = view.grid;
        let pixels = grid.width as usize * grid.height as usize;
        if pixels as u64 * 4 > self.max_binding {
            return Err(RenderError::Device(format!(
                "a {}x{} image does not fit one storage binding",
                grid.width, grid.height
            )));
        }
        let alpha = self.zeroed("alpha", pixels as u64 * 4);
        // Unused bindings: one buffer each (a read-write binding may not alias another).
        let (no_masks, no_slots, no_pairs) = (
            self.zeroed("no masks", 16),
            self.zeroed("no slots", 16),
            self.zeroed("no pairs", 16),
        );
        for c in &view.chunks {
            let Some(kernels) = c.kernels.as_ref().or(view.kernels.as_ref()) else {
                return Err(RenderError::Device("no kernel buffer".into()));
            };
            let mut p = Self::base_params(grid, MODE_ALPHA, 0.0, self.dispatch_x(c.end - c.begin));
            p.tile_begin = c.begin as u32;
            p.tile_end = c.end as u32;
            p.chunk_tile = c.begin as u32;
            p.entry_base = c.entry_base;
            self.dispatch(
                p,
                kernels,
                &view.offsets,
                &c.entries,
                &no_masks,
                &alpha,
                &no_slots,
                &no_pairs,
            )?;
        }
        let bytes = self.read_back(&alpha, pixels as u64 * 4)?;
        Ok(bytemuck::pod_collect_to_vec::<u8, f32>(&bytes))
    }

    fn contributions_view(
        &self,
        view: &ViewBuffers,
        mask_ids: &[i32],
        threshold: f32,
    ) -> Result<ViewContributions, RenderError> {
        if mask_ids.len() as u64 * 4 > self.max_binding {
            return Err(RenderError::Device(
                "the mask map does not fit one storage binding".into(),
            ));
        }
        let grid = view.grid;
        let max_mask = mask_ids.iter().copied().max().unwrap_or(-1).max(0) as u32;
        let mask_bits = 32 - max_mask.leading_zeros();
        let masks = self.storage("mask ids", bytemuck::cast_slice(mask_ids));
        let (no_alpha, no_pairs) = (self.zeroed("no alpha", 16), self.zeroed("no pairs", 16));
        let mut per_tile_pairs: Vec<Vec<(u64, f32)>> = Vec::new();
        for c in &view.chunks {
            let (begin, end) = (c.begin, c.end);
            let Some(kernels) = c.kernels.as_ref().or(view.kernels.as_ref()) else {
                return Err(RenderError::Device("no kernel buffer".into()));
            };
            let entries = &c.entries;
            let offsets = &view.offsets;
            let n_slots = (end - begin) * PIXELS_PER_TILE;
            // The u32 scan must not wrap: a pixel records at most 1/τ + 1 weights w ≥ τ (they sum
            // to at most 1), and never more than the chunk's splats.
            let per_pixel = if threshold > 0.0 {
                (1.0 / threshold) as u64 + 1
            } else {
                u64::MAX
            };
            let chunk_entries = view
                .chunks
                .iter()
                .find(|x| x.begin == begin)
                .map(|x| x.entry_count)
                .unwrap_or(0);
            if (n_slots as u64).saturating_mul(per_pixel.min(chunk_entries as u64 + 1))
                >= u32::MAX as u64
            {
                return Err(RenderError::Device(format!(
                    "this view could record more than 2^32 contributions at τ = {threshold}; use the CPU backend"
                )));
            }
            // One slot per pixel of the chunk, plus one that the scan turns into the total.
            let slots = self.zeroed("slots", (n_slots as u64 + 1) * 4);
            let mut p =
                Self::base_params(grid, MODE_COUNT, threshold, self.dispatch_x(end - begin));
            p.tile_begin = begin as u32;
            p.tile_end = end as u32;
            p.chunk_tile = begin as u32;
            p.entry_base = c.entry_base;
            self.dispatch(
                p, kernels, offsets, entries, &masks, &no_alpha, &slots, &no_pairs,
            )?;
            // Exclusive scan on the device → each slot's pair offset; only the total comes back
            // unless the host needs the per-tile split (host reduction, or more pairs than one
            // binding holds).
            self.scan(&slots, n_slots as u32 + 1);
            let total = u32::from_le_bytes(
                self.read_back_at(&slots, n_slots as u64 * 4, 4)?
                    .try_into()
                    .map_err(|_| RenderError::Device("reading the pair total".into()))?,
            ) as u64;
            let max_pairs = self.max_binding / PAIR_BYTES;
            let scanned: Vec<u32> = if !self.device_side() || total > max_pairs {
                bytemuck::pod_collect_to_vec(&self.read_back(&slots, n_slots as u64 * 4)?)
            } else {
                Vec::new()
            };
            let tile_start = |t: usize| -> u64 {
                if t >= end {
                    total
                } else {
                    scanned
                        .get((t - begin) * PIXELS_PER_TILE)
                        .map(|&v| v as u64)
                        .unwrap_or(0)
                }
            };
            let tile_pairs = |t: usize| -> u64 { tile_start(t + 1) - tile_start(t) };
            let mut sub = begin;
            while sub < end {
                let (mut sub_end, mut n_pairs) = (sub, 0u64);
                if scanned.is_empty() {
                    // Everything fits: one WRITE over the chunk.
                    sub_end = end;
                    n_pairs = total;
                } else {
                    while sub_end < end
                        && (sub_end == sub || n_pairs + tile_pairs(sub_end) <= max_pairs)
                    {
                        n_pairs += tile_pairs(sub_end);
                        sub_end += 1;
                    }
                }
                if n_pairs > max_pairs {
                    return Err(RenderError::Device(format!(
                        "one tile produces {n_pairs} pairs, more than a storage binding holds"
                    )));
                }
                if n_pairs == 0 {
                    sub = sub_end;
                    continue;
                }
                let pair_base = tile_start(sub) as u32;
                let pairs = self.zeroed("pairs", n_pairs * PAIR_BYTES);
                let mut p = p;
                p.mode = MODE_WRITE;
                p.tile_begin = sub as u32;
                p.tile_end = sub_end as u32;
                p.pair_base = pair_base;
                p.dispatch_x = self.dispatch_x(sub_end - sub);
                self.dispatch(
                    p, kernels, offsets, entries, &masks, &no_alpha, &slots, &pairs,
                )?;
                if self.device_side() {
                    // Reduced on the device; only the compact (mask, Gaussian, influence) list
                    // comes back. Sub-ranges that share a key are merged by from_pairs below.
                    per_tile_pairs.push(self.reduce_pairs(&pairs, n_pairs as u32, mask_bits)?);
                } else {
                    // The raw records come back and each tile is compacted as the CPU visitor
                    // does (faster where the "GPU" is the CPU itself, as with lavapipe).
                    let raw: Vec<u32> = bytemuck::pod_collect_to_vec(
                        &self.read_back(&pairs, n_pairs * PAIR_BYTES)?,
                    );
                    let mut at = 0usize;
                    for t in sub..sub_end {
                        let n = tile_pairs(t) as usize;
                        let tile: Vec<(u64, f32)> = raw[at * 3..(at + n) * 3]
                            .chunks_exact(3)
                            .map(|p| (((p[0] as u64) << 32) | p[1] as u64, f32::from_bits(p[2])))
                            .collect();
                        per_tile_pairs.push(lightsplat_core::render::contrib::compact_tile(tile));
                        at += n;
                    }
                }
                sub = sub_end;
            }
        }
        Ok(ViewContributions::from_pairs(per_tile_pairs.concat()))
    }
}

/// A view's blending inputs on the device.
pub(crate) struct ViewBuffers {
    pub(crate) grid: TileGrid,
    /// Global tile offsets into the view's entry list (tiles + 1).
    pub(crate) offsets: wgpu::Buffer,
    /// Kernels of the whole view, indexed as the entries index them (absent when each chunk
    /// carries its own).
    pub(crate) kernels: Option<wgpu::Buffer>,
    pub(crate) chunks: Vec<ChunkBuffers>,
}

pub(crate) struct ChunkBuffers {
    pub(crate) begin: usize,
    pub(crate) end: usize,
    /// Index of `entries[0]` in the view's entry list.
    pub(crate) entry_base: u32,
    pub(crate) kernels: Option<wgpu::Buffer>,
    pub(crate) entries: wgpu::Buffer,
    /// Number of entries in `entries`.
    pub(crate) entry_count: u32,
}

impl Backend for GpuBackend {
    fn name(&self) -> String {
        // "llvmpipe (LLVM 15.0.6, 256 bits)" → "llvmpipe": the first word names the device.
        let short = self
            .adapter
            .name
            .split(" (")
            .next()
            .unwrap_or(&self.adapter.name);
        let side = if self.device_side() {
            ""
        } else {
            ", host prep"
        };
        format!("gpu ({short}, {}{side})", self.adapter.backend)
    }

    fn contributions(
        &self,
        gaussians: &Gaussians,
        camera: &Camera,
        mask_ids: &[i32],
        threshold: f32,
    ) -> Result<ViewContributions, RenderError> {
        check_mask_input(camera, mask_ids)?;
        let _guard = self.serial.lock().unwrap_or_else(|p| p.into_inner());
        self.scoped("fused injection", || {
            let view = self.view(gaussians, camera, None)?;
            self.contributions_view(&view, mask_ids, threshold)
        })
    }

    fn alpha(
        &self,
        gaussians: &Gaussians,
        camera: &Camera,
        subset: Option<&[bool]>,
    ) -> Result<Vec<f32>, RenderError> {
        check_alpha_input(gaussians, camera, subset)?;
        let _guard = self.serial.lock().unwrap_or_else(|p| p.into_inner());
        self.scoped("alpha render", || {
            let view = self.view(gaussians, camera, subset)?;
            self.alpha_view(&view)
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
