//! Every compute pipeline, compiled once per device from the composed shaders.

use lightsplat_core::render::RenderError;

use crate::context::GpuContext;
use crate::shaders;

pub struct Pipelines {
    pub project: wgpu::ComputePipeline,
    pub radix_hist: wgpu::ComputePipeline,
    pub radix_scatter: wgpu::ComputePipeline,
    pub scan_block: wgpu::ComputePipeline,
    pub scan_add: wgpu::ComputePipeline,
    pub gather_counts: wgpu::ComputePipeline,
    pub emit_pairs: wgpu::ComputePipeline,
    pub tile_ranges: wgpu::ComputePipeline,
    pub split: wgpu::ComputePipeline,
    pub gather: wgpu::ComputePipeline,
    pub mark_heads: wgpu::ComputePipeline,
    pub sums: wgpu::ComputePipeline,
    /// `raster.wgsl` `main`, on an explicit layout: its modes leave some bindings unused, which
    /// an inferred layout would drop.
    pub raster: wgpu::ComputePipeline,
    pub raster_layout: wgpu::BindGroupLayout,
}

impl Pipelines {
    pub fn new(ctx: &GpuContext) -> Result<Pipelines, RenderError> {
        let device = &ctx.device;
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = |label: &str, src: &str| {
            device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(label),
                source: wgpu::ShaderSource::Wgsl(src.into()),
            })
        };
        let (project, radix, scan, bin, reduce, raster) = (
            module("project.wgsl", shaders::PROJECT_WGSL),
            module("radix.wgsl", shaders::RADIX_WGSL),
            module("scan.wgsl", shaders::SCAN_WGSL),
            module("bin.wgsl", shaders::BIN_WGSL),
            module("reduce.wgsl", shaders::REDUCE_WGSL),
            module("raster.wgsl", shaders::RASTER_WGSL),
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
        let raster_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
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
            bind_group_layouts: &[Some(&raster_layout)],
            immediate_size: 0,
        });
        let raster_pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some("raster"),
            layout: Some(&pipeline_layout),
            module: &raster,
            entry_point: Some("main"),
            compilation_options: Default::default(),
            cache: None,
        });
        let pipelines = Pipelines {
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
            raster: raster_pipeline,
            raster_layout,
        };
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(RenderError::Device(format!("compiling the shaders: {e}")));
        }
        Ok(pipelines)
    }
}

/// A device with its pipelines: what every stage function runs on.
#[derive(Clone, Copy)]
pub struct Gpu<'a> {
    pub ctx: &'a GpuContext,
    pub pipes: &'a Pipelines,
}
