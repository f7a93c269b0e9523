//! Rendering: the shared projection math, the CPU tile rasterizer, and the [`Backend`] trait
//! the GPU backend (crate `lightsplat-gpu`) implements too.

pub mod chunks;
pub mod contrib;
pub mod cpu;
mod lanes;
pub mod project;
mod reach;
pub mod sh;
#[cfg(target_arch = "x86_64")]
mod simd;

pub use contrib::{MaskContributions, ViewContributions};

use crate::scene::{Camera, Gaussians};

#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("mask map has {found} pixels but the camera {camera} is {width}x{height}")]
    MaskSize {
        camera: String,
        width: u32,
        height: u32,
        found: usize,
    },
    #[error("subset has {found} entries but the scene has {expected} Gaussians")]
    SubsetSize { expected: usize, found: usize },
    #[error("image size {width}x{height} of camera {camera} is empty or too large")]
    ImageSize {
        camera: String,
        width: u32,
        height: u32,
    },
    #[error("GPU backend: {0}")]
    Device(String),
}

/// What every rendering backend provides. The CPU implementation is the reference.
pub trait Backend: Send + Sync {
    fn name(&self) -> String;

    /// Fused injection for one view: rasterize and gather, per mask of `mask_ids` (local index per
    /// pixel, −1 background), the Gaussians blended there with w = α·T ≥ `threshold` and their
    /// summed weights.
    fn contributions(
        &self,
        gaussians: &Gaussians,
        camera: &Camera,
        mask_ids: &[i32],
        threshold: f32,
    ) -> Result<ViewContributions, RenderError>;

    /// Accumulated alpha (1 − T) per pixel, row-major, rendering only the Gaussians where
    /// `subset[i]` is true (all of them when `None`).
    fn alpha(
        &self,
        gaussians: &Gaussians,
        camera: &Camera,
        subset: Option<&[bool]>,
    ) -> Result<Vec<f32>, RenderError>;

    /// Colour image (SH up to degree 3) over `background`, row-major.
    fn rgb(
        &self,
        gaussians: &Gaussians,
        camera: &Camera,
        background: [f32; 3],
    ) -> Result<Vec<[f32; 3]>, RenderError>;

    /// What a device backend has asked of its device so far (`None` for the CPU).
    fn device_counters(&self) -> Option<DeviceCounters> {
        None
    }

    /// Binds `gaussians` for many views: what the backend prepares once per scene (the CPU's
    /// spatial chunks, the GPU's uploaded Gaussians) serves every view rendered through the
    /// result, which answers exactly as [`Backend::contributions`] and [`Backend::alpha`] do.
    /// The default prepares nothing and calls them.
    fn bind<'a>(
        &'a self,
        gaussians: &'a Gaussians,
    ) -> Result<Box<dyn BoundScene + 'a>, RenderError> {
        Ok(Box::new(PerView {
            backend: self,
            gaussians,
        }))
    }
}

/// Work a device backend has handed its device: command submissions, compute dispatches, bytes
/// written to the device (buffer contents and uniforms) and bytes read back. Benchmarks print
/// the difference over a run, per view.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DeviceCounters {
    pub submissions: u64,
    pub dispatches: u64,
    pub bytes_up: u64,
    pub bytes_down: u64,
}

impl DeviceCounters {
    /// The counts between `earlier` and `self`.
    pub fn since(&self, earlier: &DeviceCounters) -> DeviceCounters {
        DeviceCounters {
            submissions: self.submissions.saturating_sub(earlier.submissions),
            dispatches: self.dispatches.saturating_sub(earlier.dispatches),
            bytes_up: self.bytes_up.saturating_sub(earlier.bytes_up),
            bytes_down: self.bytes_down.saturating_sub(earlier.bytes_down),
        }
    }
}

/// A scene bound to a backend by [`Backend::bind`].
pub trait BoundScene: Send + Sync {
    /// [`Backend::contributions`] of the bound scene.
    fn contributions(
        &self,
        camera: &Camera,
        mask_ids: &[i32],
        threshold: f32,
    ) -> Result<ViewContributions, RenderError>;

    /// [`Backend::alpha`] of the bound scene.
    fn alpha(&self, camera: &Camera, subset: Option<&[bool]>) -> Result<Vec<f32>, RenderError>;

    /// How many views of `pixels` pixels each a caller should render at once (each on its own
    /// thread) to keep this backend busy: the CPU rasterizer has serial steps (the depth sort,
    /// the prefix sums) that a second small view fills; a device that serializes its work
    /// wants one.
    fn views_at_once(&self, _pixels: usize) -> usize {
        1
    }
}

/// The default binding: every view through the backend's own per-call methods.
struct PerView<'a, B: ?Sized> {
    backend: &'a B,
    gaussians: &'a Gaussians,
}

impl<B: Backend + ?Sized> BoundScene for PerView<'_, B> {
    fn contributions(
        &self,
        camera: &Camera,
        mask_ids: &[i32],
        threshold: f32,
    ) -> Result<ViewContributions, RenderError> {
        self.backend
            .contributions(self.gaussians, camera, mask_ids, threshold)
    }

    fn alpha(&self, camera: &Camera, subset: Option<&[bool]>) -> Result<Vec<f32>, RenderError> {
        self.backend.alpha(self.gaussians, camera, subset)
    }
}

/// The CPU backend's binding: the scene split into spatial chunks once, so each view projects
/// only the chunks that can reach it ([`chunks::ChunkedScene`]).
pub struct CpuScene<'a> {
    gaussians: &'a Gaussians,
    chunks: chunks::ChunkedScene,
    /// Views' buffers, handed back after each view so the next one reuses them.
    buffers: std::sync::Mutex<Vec<(cpu::PreparedView, cpu::ViewScratch)>>,
}

impl<'a> CpuScene<'a> {
    pub fn new(gaussians: &'a Gaussians) -> Self {
        CpuScene {
            gaussians,
            chunks: chunks::ChunkedScene::new(gaussians),
            buffers: std::sync::Mutex::new(Vec::new()),
        }
    }

    /// Runs `f` on the view prepared from the chunks ([`cpu::PreparedView::new`]'s, bit for
    /// bit), in buffers reused from earlier views.
    pub fn with_view<R>(
        &self,
        camera: &Camera,
        keep: Option<&(dyn Fn(usize) -> bool + Sync)>,
        f: impl FnOnce(&cpu::PreparedView) -> R,
    ) -> R {
        // A panic elsewhere leaves the buffers as good as any: take them back from the poison.
        let (mut view, mut scratch) = self
            .buffers
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .pop()
            .unwrap_or_else(|| (cpu::PreparedView::empty(), cpu::ViewScratch::default()));
        view.prepare_from_scene(&self.chunks, camera, keep, &mut scratch);
        let result = f(&view);
        self.buffers
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
            .push((view, scratch));
        result
    }
}

impl BoundScene for CpuScene<'_> {
    fn contributions(
        &self,
        camera: &Camera,
        mask_ids: &[i32],
        threshold: f32,
    ) -> Result<ViewContributions, RenderError> {
        check_mask_input(camera, mask_ids)?;
        Ok(self.with_view(camera, None, |prepared| {
            contrib::contributions(prepared, mask_ids, threshold)
        }))
    }

    fn alpha(&self, camera: &Camera, subset: Option<&[bool]>) -> Result<Vec<f32>, RenderError> {
        check_alpha_input(self.gaussians, camera, subset)?;
        Ok(with_keep(subset, |keep| {
            self.with_view(camera, keep, cpu::alpha_image)
        }))
    }
    /// Two views up to [`TWO_VIEWS_UP_TO_PIXELS`], one above: a large view keeps both cores busy
    /// on its own, and two of them at once only double the buffers.
    fn views_at_once(&self, pixels: usize) -> usize {
        if pixels <= TWO_VIEWS_UP_TO_PIXELS {
            2
        } else {
            1
        }
    }
}

/// The largest views the CPU renders two at a time during a distillation (the lerf preset's
/// 986×730 is below, the large preset's 1280×960 above). Measured: at 640×480 two at once are
/// faster; at 4000×3000 they were slower (9.0 s against 7.4 s) and doubled the peak RSS.
pub const TWO_VIEWS_UP_TO_PIXELS: usize = 1 << 20;

/// Largest image the renderer accepts (per side); larger sizes are almost certainly bad input.
pub const MAX_IMAGE_SIDE: u32 = 16384;

pub fn check_image(camera: &Camera) -> Result<(), RenderError> {
    if camera.width == 0
        || camera.height == 0
        || camera.width > MAX_IMAGE_SIDE
        || camera.height > MAX_IMAGE_SIDE
    {
        return Err(RenderError::ImageSize {
            camera: camera.name.clone(),
            width: camera.width,
            height: camera.height,
        });
    }
    Ok(())
}

/// The checks every backend's `contributions` makes: a sane image, one mask id per pixel.
pub fn check_mask_input(camera: &Camera, mask_ids: &[i32]) -> Result<(), RenderError> {
    check_image(camera)?;
    let pixels = camera.width as usize * camera.height as usize;
    if mask_ids.len() != pixels {
        return Err(RenderError::MaskSize {
            camera: camera.name.clone(),
            width: camera.width,
            height: camera.height,
            found: mask_ids.len(),
        });
    }
    Ok(())
}

/// Runs `f` with the Gaussian filter a `subset` of flags stands for (`None`: every Gaussian),
/// the form [`cpu::PreparedView`] takes it in.
pub fn with_keep<R>(
    subset: Option<&[bool]>,
    f: impl FnOnce(Option<&(dyn Fn(usize) -> bool + Sync)>) -> R,
) -> R {
    match subset {
        Some(s) => f(Some(&|i: usize| s[i])),
        None => f(None),
    }
}

/// The checks every backend's `alpha` makes: a sane image, one subset flag per Gaussian.
pub fn check_alpha_input(
    gaussians: &Gaussians,
    camera: &Camera,
    subset: Option<&[bool]>,
) -> Result<(), RenderError> {
    check_image(camera)?;
    match subset {
        Some(s) if s.len() != gaussians.len() => Err(RenderError::SubsetSize {
            expected: gaussians.len(),
            found: s.len(),
        }),
        _ => Ok(()),
    }
}

/// The reference backend: tile rasterizer on the CPU, parallel over tiles.
#[derive(Debug, Default, Clone, Copy)]
pub struct CpuBackend;

impl Backend for CpuBackend {
    fn name(&self) -> String {
        format!("cpu ({} threads)", rayon::current_num_threads())
    }

    fn contributions(
        &self,
        gaussians: &Gaussians,
        camera: &Camera,
        mask_ids: &[i32],
        threshold: f32,
    ) -> Result<ViewContributions, RenderError> {
        check_mask_input(camera, mask_ids)?;
        let prepared = cpu::PreparedView::new(gaussians, camera, None);
        Ok(contrib::contributions(&prepared, mask_ids, threshold))
    }

    fn alpha(
        &self,
        gaussians: &Gaussians,
        camera: &Camera,
        subset: Option<&[bool]>,
    ) -> Result<Vec<f32>, RenderError> {
        check_alpha_input(gaussians, camera, subset)?;
        let prepared = with_keep(subset, |keep| {
            cpu::PreparedView::new(gaussians, camera, keep)
        });
        Ok(cpu::alpha_image(&prepared))
    }

    fn rgb(
        &self,
        gaussians: &Gaussians,
        camera: &Camera,
        background: [f32; 3],
    ) -> Result<Vec<[f32; 3]>, RenderError> {
        check_image(camera)?;
        let prepared = cpu::PreparedView::new(gaussians, camera, None);
        let colours = sh::colours(gaussians, camera.centre());
        Ok(cpu::rgb_image(&prepared, &colours, background))
    }

    fn bind<'a>(
        &'a self,
        gaussians: &'a Gaussians,
    ) -> Result<Box<dyn BoundScene + 'a>, RenderError> {
        Ok(Box::new(CpuScene::new(gaussians)))
    }
}

/// Which rasterizer to use: `auto` takes a hardware GPU when there is one and otherwise the
/// CPU rasterizer (saying so in the log); `gpu` insists on an adapter (software ones such as
/// lavapipe included); `cpu` is the reference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum BackendChoice {
    #[default]
    Auto,
    Gpu,
    Cpu,
}

/// The `--backend` option (environment `LIGHTSPLAT_BACKEND`), the same on every command that
/// renders and on the server.
#[derive(Debug, Clone, Copy, Default)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct BackendOption {
    /// Rasterizer: auto (a hardware GPU if there is one, else the CPU), gpu (any adapter,
    /// lavapipe included), cpu (the reference).
    #[cfg_attr(
        feature = "clap",
        arg(
            long = "backend",
            env = "LIGHTSPLAT_BACKEND",
            value_name = "BACKEND",
            value_enum,
            default_value_t = BackendChoice::Auto
        )
    )]
    pub choice: BackendChoice,
}

impl std::str::FromStr for BackendChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(BackendChoice::Auto),
            "gpu" => Ok(BackendChoice::Gpu),
            "cpu" => Ok(BackendChoice::Cpu),
            o => Err(format!("unknown backend {o:?} (auto, gpu, cpu)")),
        }
    }
}
