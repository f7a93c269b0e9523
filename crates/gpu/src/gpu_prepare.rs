//! Preparing a view on the device (`shaders/{project,radix,scan,bin}.wgsl`): projection, a
//! stable radix sort by depth, tile counts scanned in depth order, the (tile, Gaussian) pairs,
//! a stable radix sort by tile, and the per-tile ranges — the GPU counterpart of
//! [`PreparedView::new`](lightsplat_core::render::cpu::PreparedView::new). Only the total pair count is read back
//! (to size the pair buffers). Views whose buffers would exceed one binding return `None`, and
//! the backend prepares them on the host in chunks instead.

use wgpu::util::DeviceExt;

use crate::gpu::{ChunkBuffers, GpuBackend, ViewBuffers};
use lightsplat_core::render::project::{TileGrid, ViewTransform};
use lightsplat_core::render::RenderError;
use lightsplat_core::scene::{Camera, Gaussians};

pub const PROJECT_WGSL: &str = include_str!("../shaders/project.wgsl");
pub const RADIX_WGSL: &str = include_str!("../shaders/radix.wgsl");
pub const SCAN_WGSL: &str = include_str!("../shaders/scan.wgsl");
pub const BIN_WGSL: &str = include_str!("../shaders/bin.wgsl");
pub const REDUCE_WGSL: &str = include_str!("../shaders/reduce.wgsl");

const RADIX_BLOCK: u32 = 4096;
const SCAN_BLOCK: u32 = 1024;

pub(crate) struct PreparePipelines {
    project: wgpu::ComputePipeline,
    radix_hist: wgpu::ComputePipeline,
    radix_scatter: wgpu::ComputePipeline,
    scan_block: wgpu::ComputePipeline,
    scan_add: wgpu::ComputePipeline,
    gather_counts: wgpu::ComputePipeline,
    emit_pairs: wgpu::ComputePipeline,
    tile_ranges: wgpu::ComputePipeline,
    split: wgpu::ComputePipeline,
    gather: wgpu::ComputePipeline,
    mark_heads: wgpu::ComputePipeline,
    sums: wgpu::ComputePipeline,
}

impl PreparePipelines {
    pub(crate) fn new(device: &wgpu::Device) -> Self {
        let module = |label: &str, src: &str| {
            device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(label),
                source: wgpu::ShaderSource::Wgsl(src.into()),
            })
        };
        let (project, radix, scan, bin, reduce) = (
            module("project.wgsl", PROJECT_WGSL),
            module("radix.wgsl", RADIX_WGSL),
            module("scan.wgsl", SCAN_WGSL),
            module("bin.wgsl", BIN_WGSL),
            module("reduce.wgsl", REDUCE_WGSL),
        );
        let pipe = |m: &wgpu::ShaderModule, entry: &str| {
            device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: None,
                module: m,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            })
        };
        PreparePipelines {
            project: pipe(&project, "project"),
            radix_hist: pipe(&radix, "radix_hist"),
            radix_scatter: pipe(&radix, "radix_scatter"),
            scan_block: pipe(&scan, "scan_block"),
            scan_add: pipe(&scan, "scan_add"),
            gather_counts: pipe(&bin, "gather_counts"),
            emit_pairs: pipe(&bin, "emit_pairs"),
            tile_ranges: pipe(&bin, "tile_ranges"),
            split: pipe(&reduce, "split"),
            gather: pipe(&reduce, "gather"),
            mark_heads: pipe(&reduce, "mark_heads"),
            sums: pipe(&reduce, "sums"),
        }
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct CameraUniform {
    r0: [f32; 4],
    r1: [f32; 4],
    r2: [f32; 4],
    t: [f32; 4],
    fx: f32,
    fy: f32,
    px: f32,
    py: f32,
    lim_x: f32,
    lim_y: f32,
    width: u32,
    height: u32,
    tiles_x: u32,
    tiles_y: u32,
    n: u32,
    use_subset: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GpuGaussian {
    p: [f32; 3],
    s: [f32; 3],
    q: [f32; 4],
    opacity: f32,
    _pad: f32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Quad {
    a: u32,
    b: u32,
    c: u32,
    d: u32,
}

impl GpuBackend {
    fn uniform(&self, bytes: &[u8]) -> wgpu::Buffer {
        self.device()
            .create_buffer_init(&wgpu::util::BufferInitDescriptor {
                label: Some("uniform"),
                contents: bytes,
                usage: wgpu::BufferUsages::UNIFORM,
            })
    }

    /// One dispatch of `pipeline` with `bindings` (binding number, buffer) of group 0.
    fn run(
        &self,
        pipeline: &wgpu::ComputePipeline,
        bindings: &[(u32, &wgpu::Buffer)],
        groups: (u32, u32),
    ) {
        let layout = pipeline.get_bind_group_layout(0);
        let entries: Vec<wgpu::BindGroupEntry> = bindings
            .iter()
            .map(|(b, buf)| wgpu::BindGroupEntry {
                binding: *b,
                resource: buf.as_entire_binding(),
            })
            .collect();
        let bind = self.device().create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &layout,
            entries: &entries,
        });
        let mut enc = self.device().create_command_encoder(&Default::default());
        {
            let mut pass = enc.begin_compute_pass(&Default::default());
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, &bind, &[]);
            pass.dispatch_workgroups(groups.0, groups.1, 1);
        }
        self.queue().submit([enc.finish()]);
    }

    /// In-place exclusive scan of `n` u32 in `data`.
    pub(crate) fn scan(&self, data: &wgpu::Buffer, n: u32) {
        if n == 0 {
            return;
        }
        let p = self.prep();
        let blocks = n.div_ceil(SCAN_BLOCK);
        let (gx, gy) = self.grid_2d(blocks);
        let totals = self.zeroed("scan totals", blocks as u64 * 4);
        let u = self.uniform(bytemuck::bytes_of(&Quad {
            a: n,
            b: blocks,
            c: gx,
            d: 0,
        }));
        self.run(&p.scan_block, &[(0, &u), (1, data), (2, &totals)], (gx, gy));
        if blocks > 1 {
            self.scan(&totals, blocks);
            self.run(&p.scan_add, &[(0, &u), (1, data), (2, &totals)], (gx, gy));
        }
    }

    /// Stable LSD radix sort of `n` (key, value) pairs on the low `bits` bits of the keys.
    /// Returns the buffers holding the result (the input pair or the scratch pair).
    fn radix_sort<'a>(
        &self,
        keys: [&'a wgpu::Buffer; 2],
        vals: [&'a wgpu::Buffer; 2],
        n: u32,
        bits: u32,
    ) -> (&'a wgpu::Buffer, &'a wgpu::Buffer) {
        let p = self.prep();
        let blocks = n.div_ceil(RADIX_BLOCK).max(1);
        let (gx, gy) = self.grid_2d(blocks);
        let hist = self.zeroed("radix histogram", 256 * blocks as u64 * 4);
        let mut cur = 0;
        for pass in 0..bits.div_ceil(8) {
            let u = self.uniform(bytemuck::bytes_of(&Quad {
                a: n,
                b: pass * 8,
                c: blocks,
                d: gx,
            }));
            let (ki, vi, ko, vo) = (keys[cur], vals[cur], keys[1 - cur], vals[1 - cur]);
            self.run(&p.radix_hist, &[(0, &u), (1, ki), (3, &hist)], (gx, gy));
            self.scan(&hist, 256 * blocks);
            self.run(
                &p.radix_scatter,
                &[(0, &u), (1, ki), (2, vi), (3, &hist), (4, ko), (5, vo)],
                (gx, gy),
            );
            cur = 1 - cur;
        }
        (keys[cur], vals[cur])
    }

    /// Prepares the view on the device, or `None` when it does not fit (then the host does).
    pub(crate) fn device_view(
        &self,
        gaussians: &Gaussians,
        camera: &Camera,
        subset: Option<&[bool]>,
    ) -> Result<Option<ViewBuffers>, RenderError> {
        let n = gaussians.len();
        let limit = self.max_binding();
        if n == 0 || n >= u32::MAX as usize / 2 || n as u64 * 48 > limit {
            return Ok(None);
        }
        let n32 = n as u32;
        let view = ViewTransform::new(camera);
        let grid: TileGrid = view.grid;
        let tiles = grid.tile_count() as u32;
        let r = view.rotation;
        let cam = CameraUniform {
            r0: [r[0][0] as f32, r[0][1] as f32, r[0][2] as f32, 0.0],
            r1: [r[1][0] as f32, r[1][1] as f32, r[1][2] as f32, 0.0],
            r2: [r[2][0] as f32, r[2][1] as f32, r[2][2] as f32, 0.0],
            t: [
                view.translation[0] as f32,
                view.translation[1] as f32,
                view.translation[2] as f32,
                0.0,
            ],
            fx: view.fx as f32,
            fy: view.fy as f32,
            px: view.px as f32,
            py: view.py as f32,
            lim_x: view.lim_x as f32,
            lim_y: view.lim_y as f32,
            width: grid.width,
            height: grid.height,
            tiles_x: grid.tiles_x,
            tiles_y: grid.tiles_y,
            n: n32,
            use_subset: subset.is_some() as u32,
        };
        let packed: Vec<GpuGaussian> = (0..n)
            .map(|i| GpuGaussian {
                p: gaussians.positions[i],
                s: gaussians.scales[i],
                q: gaussians.rotations[i],
                opacity: gaussians.opacities[i],
                _pad: 0.0,
            })
            .collect();
        let bits: Vec<u32> = match subset {
            Some(s) => {
                let mut b = vec![0u32; n.div_ceil(32)];
                for (i, &keep) in s.iter().enumerate() {
                    if keep {
                        b[i / 32] |= 1 << (i % 32);
                    }
                }
                b
            }
            None => vec![0],
        };
        let p = self.prep();
        let cam_u = self.uniform(bytemuck::bytes_of(&cam));
        let g_buf = self.storage("gaussians", bytemuck::cast_slice(&packed));
        let subset_buf = self.storage("subset", bytemuck::cast_slice(&bits));
        let kernels = self.zeroed("kernels", n as u64 * 32);
        let (d0, d1) = (
            self.zeroed("depth keys", n as u64 * 4),
            self.zeroed("depth keys 2", n as u64 * 4),
        );
        let (o0, o1) = (
            self.zeroed("order", n as u64 * 4),
            self.zeroed("order 2", n as u64 * 4),
        );
        let (depth, order) = ([&d0, &d1], [&o0, &o1]);
        let rects = self.zeroed("rects", n as u64 * 8);
        let counts = self.zeroed("tile counts", n as u64 * 4);
        let (gx, gy) = self.grid_2d(n32.div_ceil(256));
        self.run(
            &p.project,
            &[
                (0, &cam_u),
                (1, &g_buf),
                (2, &subset_buf),
                (3, &kernels),
                (4, depth[0]),
                (5, &rects),
                (6, &counts),
                (7, order[0]),
            ],
            (gx, gy),
        );
        // Front to back; equal depths keep index order (the sort is stable).
        let (_, sorted) = self.radix_sort(depth, order, n32, 32);
        // Tile counts in depth order (+ one zero), scanned: each splat's first pair.
        let offsets = self.zeroed("pair offsets", (n as u64 + 1) * 4);
        let bin_u = self.uniform(bytemuck::bytes_of(&Quad {
            a: n32,
            b: grid.tiles_x,
            c: tiles,
            d: gx,
        }));
        self.run(
            &p.gather_counts,
            &[(0, &bin_u), (1, sorted), (2, &counts), (4, &offsets)],
            (gx, gy),
        );
        self.scan(&offsets, n32 + 1);
        let total = u32::from_le_bytes(
            self.read_back_at(&offsets, n as u64 * 4, 4)?
                .try_into()
                .map_err(|_| RenderError::Device("reading the pair count".into()))?,
        );
        if total as u64 * 4 > limit || tiles as u64 * 256 * 4 > limit {
            return Ok(None);
        }
        let (t0, t1) = (
            self.zeroed("pair tiles", total as u64 * 4),
            self.zeroed("pair tiles 2", total as u64 * 4),
        );
        let (g0, g1) = (
            self.zeroed("pair gaussians", total as u64 * 4),
            self.zeroed("pair gaussians 2", total as u64 * 4),
        );
        let (pair_tiles, pair_gauss) = ([&t0, &t1], [&g0, &g1]);
        self.run(
            &p.emit_pairs,
            &[
                (0, &bin_u),
                (1, sorted),
                (2, &counts),
                (3, &rects),
                (4, &offsets),
                (5, pair_tiles[0]),
                (6, pair_gauss[0]),
            ],
            (gx, gy),
        );
        let tile_bits = 32 - tiles.leading_zeros();
        let (sorted_tiles, entries) = self.radix_sort(pair_tiles, pair_gauss, total, tile_bits);
        let tile_offsets = self.zeroed("tile offsets", (tiles as u64 + 1) * 4);
        // One invocation per pair and one past the end (it closes the last tiles' ranges).
        let (rx, ry) = self.grid_2d((total + 1).div_ceil(256));
        let ranges_u = self.uniform(bytemuck::bytes_of(&Quad {
            a: total,
            b: grid.tiles_x,
            c: tiles,
            d: rx,
        }));
        self.run(
            &p.tile_ranges,
            &[(0, &ranges_u), (5, sorted_tiles), (7, &tile_offsets)],
            (rx, ry),
        );
        // Keep only what blending needs; the entries buffer is whichever side the sort ended on.
        let entries = entries.clone();
        Ok(Some(ViewBuffers {
            grid,
            offsets: tile_offsets,
            kernels: Some(kernels),
            chunks: vec![ChunkBuffers {
                begin: 0,
                end: tiles as usize,
                entry_base: 0,
                kernels: None,
                entries,
                entry_count: total,
            }],
        }))
    }

    /// Reduces `n` raw (mask, Gaussian, w) records in `raw` to the compact per-(mask, Gaussian)
    /// sums on the device and reads back only those. `mask_bits` bounds the mask indices.
    pub(crate) fn reduce_pairs(
        &self,
        raw: &wgpu::Buffer,
        n: u32,
        mask_bits: u32,
    ) -> Result<Vec<(u64, f32)>, RenderError> {
        if n == 0 {
            return Ok(Vec::new());
        }
        let p = self.prep();
        let (gx, gy) = self.grid_2d(n.div_ceil(256));
        let u = self.uniform(bytemuck::bytes_of(&Quad {
            a: n,
            b: gx,
            c: 0,
            d: 0,
        }));
        let bytes = n as u64 * 4;
        let (k0, k1) = (
            self.zeroed("reduce keys", bytes),
            self.zeroed("reduce keys 2", bytes),
        );
        let (p0, p1) = (
            self.zeroed("reduce perm", bytes),
            self.zeroed("reduce perm 2", bytes),
        );
        let heads = self.zeroed("reduce heads", bytes + 4);
        self.run(&p.split, &[(0, &u), (1, raw), (2, &k0), (3, &p0)], (gx, gy));
        let (_, perm) = self.radix_sort([&k0, &k1], [&p0, &p1], n, 32);
        // The second sort's input keys go in the buffer the first sort did not end in.
        let (mk, mk2, perm_in, perm_out) = if std::ptr::eq(perm, &p0) {
            (&k0, &k1, &p0, &p1)
        } else {
            (&k1, &k0, &p1, &p0)
        };
        self.run(
            &p.gather,
            &[(0, &u), (1, raw), (2, mk), (3, perm_in)],
            (gx, gy),
        );
        let (_, perm) = self.radix_sort([mk, mk2], [perm_in, perm_out], n, mask_bits.max(1));
        self.run(
            &p.mark_heads,
            &[(0, &u), (1, raw), (3, perm), (4, &heads)],
            (gx, gy),
        );
        self.scan(&heads, n + 1);
        let count = u32::from_le_bytes(
            self.read_back_at(&heads, n as u64 * 4, 4)?
                .try_into()
                .map_err(|_| RenderError::Device("reading the compact count".into()))?,
        );
        let compact = self.zeroed("compact pairs", count as u64 * 12);
        self.run(
            &p.sums,
            &[(0, &u), (1, raw), (3, perm), (4, &heads), (5, &compact)],
            (gx, gy),
        );
        let out: Vec<u32> =
            bytemuck::pod_collect_to_vec(&self.read_back(&compact, count as u64 * 12)?);
        Ok(out
            .chunks_exact(3)
            .map(|t| (((t[0] as u64) << 32) | t[1] as u64, f32::from_bits(t[2])))
            .collect())
    }
}
