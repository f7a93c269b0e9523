//! The device and what every stage does with it: opening an adapter within its own limits,
//! buffers (uploads, zeroed scratch, uniforms, readbacks), one dispatch of a pipeline, 2D
//! workgroup grids, and error scopes that turn validation errors, out-of-memory and device loss
//! into [`RenderError`]s.

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::sync::Arc;

use wgpu::util::DeviceExt;

use lightsplat_core::render::{DeviceCounters, RenderError};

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

pub(crate) fn device_err(e: impl std::fmt::Display) -> RenderError {
    RenderError::Device(e.to_string())
}

#[derive(Default)]
struct Counters {
    submissions: AtomicU64,
    dispatches: AtomicU64,
    bytes_up: AtomicU64,
    bytes_down: AtomicU64,
}

pub struct GpuContext {
    pub(crate) device: wgpu::Device,
    pub(crate) queue: wgpu::Queue,
    /// Dispatches recorded since the last submission: they go to the device together, with the
    /// next read-back or at the end of the stage ([`GpuContext::flush`]).
    pending: parking_lot::Mutex<Option<wgpu::CommandEncoder>>,
    counters: Counters,
    pub adapter: AdapterSummary,
    /// Largest storage binding we plan with (the device limit, capped by max buffer size, or
    /// lower for tests).
    max_binding: u64,
    lost: Arc<AtomicBool>,
    /// Workgroups per dispatch dimension we plan with (the limit, or lower for tests).
    max_dispatch_x: AtomicU32,
}

impl GpuContext {
    /// Opens the first adapter of the backends in `WGPU_BACKEND` (default: all enabled, i.e.
    /// Vulkan here). `allow_cpu` admits software adapters (lavapipe).
    pub fn open(allow_cpu: bool) -> Result<GpuContext, RenderError> {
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
        Ok(GpuContext {
            device,
            queue,
            pending: parking_lot::Mutex::new(None),
            counters: Counters::default(),
            adapter: summary,
            max_binding,
            lost,
            max_dispatch_x: AtomicU32::new(65_535),
        })
    }

    pub fn max_binding(&self) -> u64 {
        self.max_binding
    }

    /// The counts so far (see [`DeviceCounters`]).
    pub fn counters(&self) -> DeviceCounters {
        let c = &self.counters;
        DeviceCounters {
            submissions: c.submissions.load(Ordering::Relaxed),
            dispatches: c.dispatches.load(Ordering::Relaxed),
            bytes_up: c.bytes_up.load(Ordering::Relaxed),
            bytes_down: c.bytes_down.load(Ordering::Relaxed),
        }
    }

    fn count_up(&self, bytes: usize) {
        self.counters
            .bytes_up
            .fetch_add(bytes as u64, Ordering::Relaxed);
    }

    /// Submits `encoder`, after everything still pending (in one submission).
    fn submit_with(&self, encoder: Option<wgpu::CommandEncoder>) {
        let pending = self.pending.lock().take();
        let buffers: Vec<wgpu::CommandBuffer> = pending
            .into_iter()
            .chain(encoder)
            .map(|e| e.finish())
            .collect();
        if buffers.is_empty() {
            return;
        }
        self.queue.submit(buffers);
        self.counters.submissions.fetch_add(1, Ordering::Relaxed);
    }

    /// Submits the dispatches recorded so far, if any.
    pub fn flush(&self) {
        self.submit_with(None);
    }

    /// Lowers the per-binding size we plan with (never above the adapter's limit).
    pub fn set_max_binding(&mut self, bytes: u64) {
        self.max_binding = bytes.clamp(1024, self.adapter.max_binding);
    }

    /// Lowers the per-dimension workgroup count (default 65 535).
    pub fn set_max_dispatch_x(&self, x: u32) {
        self.max_dispatch_x
            .store(x.clamp(1, 65_535), Ordering::Relaxed);
    }

    /// Workgroups along x for a dispatch over `tiles` tiles (y covers the rest).
    pub fn dispatch_x(&self, tiles: usize) -> u32 {
        tiles.clamp(1, self.max_dispatch_x.load(Ordering::Relaxed) as usize) as u32
    }

    /// (x, y) workgroup counts for `groups` workgroups, x at most the dispatch limit.
    pub fn grid_2d(&self, groups: u32) -> (u32, u32) {
        let x = groups.clamp(1, self.max_dispatch_x.load(Ordering::Relaxed));
        (x, groups.div_ceil(x).max(1))
    }

    fn check_alive(&self) -> Result<(), RenderError> {
        if self.lost.load(Ordering::SeqCst) {
            return Err(RenderError::Device("the GPU device was lost".into()));
        }
        Ok(())
    }

    /// A storage buffer holding `bytes` (padded: wgpu refuses zero-sized bindings).
    pub fn storage(&self, label: &str, bytes: &[u8]) -> wgpu::Buffer {
        let padded;
        let contents = if bytes.is_empty() {
            padded = [0u8; 64];
            &padded[..]
        } else {
            bytes
        };
        self.count_up(contents.len());
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents,
                usage: wgpu::BufferUsages::STORAGE
                    | wgpu::BufferUsages::COPY_SRC
                    | wgpu::BufferUsages::COPY_DST,
            })
    }

    /// A zeroed storage buffer of at least `bytes` bytes.
    pub fn zeroed(&self, label: &str, bytes: u64) -> wgpu::Buffer {
        self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: bytes.max(16).next_multiple_of(4),
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        })
    }

    /// A uniform buffer holding one host struct.
    pub fn uniform<T: bytemuck::Pod>(&self, value: &T) -> wgpu::Buffer {
        self.count_up(std::mem::size_of::<T>());
        self.device
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some(std::any::type_name::<T>()),
                contents: bytemuck::bytes_of(value),
                usage: wgpu::BufferUsages::UNIFORM,
            })
    }

    /// Copies `bytes` bytes of `buffer` back to the host.
    pub fn read_back(&self, buffer: &wgpu::Buffer, bytes: u64) -> Result<Vec<u8>, RenderError> {
        self.read_back_at(buffer, 0, bytes)
    }

    /// One little-endian u32 of `buffer` at element `index`.
    pub fn read_u32(&self, buffer: &wgpu::Buffer, index: u64) -> Result<u32, RenderError> {
        let bytes = self.read_back_at(buffer, index * 4, 4)?;
        bytes
            .try_into()
            .map(u32::from_le_bytes)
            .map_err(|_| RenderError::Device("reading back one u32".into()))
    }

    /// Copies `bytes` bytes of `buffer` from `offset` (a multiple of 4) back to the host.
    pub fn read_back_at(
        &self,
        buffer: &wgpu::Buffer,
        offset: u64,
        bytes: u64,
    ) -> Result<Vec<u8>, RenderError> {
        let mut out = self.read_back_many(&[(buffer, offset, bytes)])?;
        Ok(out.pop().unwrap_or_default())
    }

    /// Copies several `(buffer, offset, bytes)` ranges back to the host in one submission (with
    /// the dispatches recorded before it), one `Vec` per range.
    pub fn read_back_many(
        &self,
        ranges: &[(&wgpu::Buffer, u64, u64)],
    ) -> Result<Vec<Vec<u8>>, RenderError> {
        let total: u64 = ranges.iter().map(|r| r.2.next_multiple_of(4)).sum();
        if total == 0 {
            return Ok(ranges.iter().map(|_| Vec::new()).collect());
        }
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: total,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut enc = self.device.create_command_encoder(&Default::default());
        let mut at = 0u64;
        for &(buffer, offset, bytes) in ranges {
            let padded = bytes.next_multiple_of(4);
            if padded > 0 {
                enc.copy_buffer_to_buffer(buffer, offset, &staging, at, padded);
            }
            at += padded;
        }
        // The dispatches that produce the buffers go in the same submission.
        self.submit_with(Some(enc));
        self.counters.bytes_down.fetch_add(total, Ordering::Relaxed);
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
        let mut out = Vec::with_capacity(ranges.len());
        let mut at = 0usize;
        for &(_, _, bytes) in ranges {
            out.push(data[at..at + bytes as usize].to_vec());
            at += bytes.next_multiple_of(4) as usize;
        }
        drop(data);
        staging.unmap();
        Ok(out)
    }

    /// Records a copy of the u32 at element `index` of `src` into the first u32 of `dst` (on the
    /// device, with the pending dispatches: no read-back).
    pub fn copy_u32(&self, src: &wgpu::Buffer, index: u64, dst: &wgpu::Buffer) {
        let mut pending = self.pending.lock();
        let enc =
            pending.get_or_insert_with(|| self.device.create_command_encoder(&Default::default()));
        enc.copy_buffer_to_buffer(src, index * 4, dst, 0, 4);
    }

    /// One dispatch of `pipeline` with `bindings` (binding number, buffer) of group 0, on
    /// `layout` (the pipeline's own when `None`).
    pub fn run(
        &self,
        pipeline: &wgpu::ComputePipeline,
        layout: Option<&wgpu::BindGroupLayout>,
        bindings: &[(u32, &wgpu::Buffer)],
        groups: (u32, u32),
    ) {
        let own;
        let layout = match layout {
            Some(l) => l,
            None => {
                own = pipeline.get_bind_group_layout(0);
                &own
            }
        };
        let entries: Vec<wgpu::BindGroupEntry> = bindings
            .iter()
            .map(|(b, buf)| wgpu::BindGroupEntry {
                binding: *b,
                resource: buf.as_entire_binding(),
            })
            .collect();
        let bind = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout,
            entries: &entries,
        });
        // Recorded, not submitted: a view's dispatches reach the device together (wgpu orders
        // the passes and their buffer accesses within the submission).
        let mut pending = self.pending.lock();
        let enc =
            pending.get_or_insert_with(|| self.device.create_command_encoder(&Default::default()));
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups(groups.0, groups.1, 1);
        }
        self.counters.dispatches.fetch_add(1, Ordering::Relaxed);
    }

    /// Runs `f` inside out-of-memory and validation error scopes; their errors, and a lost
    /// device, become [`RenderError::Device`].
    pub fn scoped<T>(
        &self,
        what: &str,
        f: impl FnOnce() -> Result<T, RenderError>,
    ) -> Result<T, RenderError> {
        self.check_alive()?;
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let validation = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let result = f();
        // Whatever the stage left recorded is submitted inside its error scopes.
        self.flush();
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
}
