//! Projection of 3D Gaussians into a view: the INRIA / gsplat forward conventions
//! (docs/design.md, "Rasterization"), shared by every backend (the GPU shaders mirror this
//! file line by line).
//!
//! Computed in f64 so that the CPU path is a reference, then stored as f32 for the per-pixel loop.

use crate::scene::{Camera, Gaussians};

/// Side of a square tile in pixels.
pub const TILE: u32 = 16;
/// Gaussians with view-space depth at or below this are culled (INRIA's near plane).
pub const NEAR_PLANE: f64 = 0.2;
/// Low-pass dilation added to the 2D covariance diagonal (anti-aliasing, INRIA/gsplat).
pub const DILATION: f64 = 0.3;
/// Off-screen clamp of x/z and y/z, as a multiple of tan(fov/2).
pub const FRUSTUM_CLAMP: f64 = 1.3;
/// Maximum alpha of a single Gaussian.
pub const ALPHA_MAX: f32 = 0.99;
/// Contributions with alpha below this are skipped.
pub const ALPHA_MIN: f32 = 1.0 / 255.0;
/// Blending stops before transmittance would fall below this.
pub const T_MIN: f32 = 1e-4;
/// Margin (in log space) below the exact α ≥ 1/255 boundary of a splat's power cut-off: far
/// splats are rejected before `exp()`, and the exact test still decides near the boundary.
pub const CUTOFF_MARGIN: f64 = 1e-3;

/// What the per-pixel loop needs of a splat, packed in 32 bytes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Kernel {
    /// Pixel-index coordinates of the projected centre (pixel centres are integers).
    pub mean: [f32; 2],
    /// Inverse 2D covariance (a, b, c): power = -½(a·dx² + c·dy²) − b·dx·dy.
    pub conic: [f32; 3],
    pub opacity: f32,
    /// Below this power, alpha is certainly under 1/255: `ln(1/(255·o))` less a safety margin,
    /// so the exact test still decides every case near the boundary.
    pub power_cutoff: f32,
    /// Index of the Gaussian in the scene.
    pub index: u32,
}

impl Kernel {
    /// A kernel that blends nowhere (zero opacity, at the origin), for filling buffers.
    pub const EMPTY: Kernel = Kernel {
        mean: [0.0; 2],
        conic: [0.0; 3],
        opacity: 0.0,
        power_cutoff: 0.0,
        index: 0,
    };

    /// Alpha of this splat at a pixel centre, or `None` where it is skipped (power > 0 or
    /// alpha < 1/255). The exact expression every backend uses.
    #[inline(always)]
    pub fn alpha_at(&self, px: f32, py: f32) -> Option<f32> {
        let power = self.power_at(px, py);
        // Most splats of a tile are far from a given pixel: reject them without the exp().
        if !self.may_blend(power) {
            return None;
        }
        self.alpha_of(power)
    }

    /// The Gaussian's exponent at a pixel centre: −½(a·dx² + c·dy²) − b·dx·dy, evaluated in this
    /// order (the CPU rasterizer relies on every caller rounding alike).
    #[inline(always)]
    pub fn power_at(&self, px: f32, py: f32) -> f32 {
        let dx = self.mean[0] - px;
        let dy = self.mean[1] - py;
        -0.5 * (self.conic[0] * dx * dx + self.conic[2] * dy * dy) - self.conic[1] * dx * dy
    }

    /// Whether `power` passes the cheap tests (not positive, not below the cut-off); a NaN
    /// passes, as it always did, and the alpha decides.
    #[inline(always)]
    pub fn may_blend(&self, power: f32) -> bool {
        !(power > 0.0 || power < self.power_cutoff)
    }

    /// Alpha for a `power` that passed [`Kernel::may_blend`], or `None` below 1/255.
    #[inline(always)]
    pub fn alpha_of(&self, power: f32) -> Option<f32> {
        let alpha = (self.opacity * power.exp()).min(ALPHA_MAX);
        if alpha < ALPHA_MIN {
            None
        } else {
            Some(alpha)
        }
    }
}

/// One Gaussian as seen by a view.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Splat {
    pub kernel: Kernel,
    /// View-space z (the sort key).
    pub depth: f32,
    /// 3σ radius in pixels, > 0.
    pub radius: u32,
    /// Tile rectangle, half-open: x in [min[0], max[0]), y in [min[1], max[1]).
    pub tile_min: [u32; 2],
    pub tile_max: [u32; 2],
}

impl Splat {
    pub fn index(&self) -> u32 {
        self.kernel.index
    }
    pub fn tile_count(&self) -> u32 {
        self.tile_max[0].saturating_sub(self.tile_min[0])
            * self.tile_max[1].saturating_sub(self.tile_min[1])
    }
}

/// Grid of tiles covering an image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TileGrid {
    pub width: u32,
    pub height: u32,
    pub tiles_x: u32,
    pub tiles_y: u32,
}

impl TileGrid {
    pub fn new(width: u32, height: u32) -> Self {
        TileGrid {
            width,
            height,
            tiles_x: width.div_ceil(TILE),
            tiles_y: height.div_ceil(TILE),
        }
    }
    pub fn tile_count(&self) -> usize {
        self.tiles_x as usize * self.tiles_y as usize
    }
}

/// World-to-camera transform and intrinsics in the form the projection needs.
#[derive(Debug, Clone, Copy)]
pub struct ViewTransform {
    pub rotation: [[f64; 3]; 3],
    pub translation: [f64; 3],
    pub fx: f64,
    pub fy: f64,
    /// Pixel-index principal point: cx − 0.5 (COLMAP convention → integer pixel centres).
    pub px: f64,
    pub py: f64,
    pub lim_x: f64,
    pub lim_y: f64,
    pub grid: TileGrid,
    /// z² · ‖J W‖²₂ is at most this for every Gaussian (see [`certainly_off_screen`]).
    pub jw_bound: f64,
}

impl ViewTransform {
    pub fn new(camera: &Camera) -> Self {
        let tan_fovx = camera.width as f64 / (2.0 * camera.fx);
        let tan_fovy = camera.height as f64 / (2.0 * camera.fy);
        let (lim_x, lim_y) = (FRUSTUM_CLAMP * tan_fovx, FRUSTUM_CLAMP * tan_fovy);
        // ‖J‖²_F ≤ (fx²(1 + lim_x²) + fy²(1 + lim_y²)) / z², since |tx/z| ≤ lim_x and
        // |ty/z| ≤ lim_y; ‖W‖²₂ = λmax(WᵀW) ≤ the largest absolute row sum of WᵀW.
        let w = &camera.rotation;
        let w_norm2 = (0..3)
            .map(|i| {
                (0..3)
                    .map(|j| (0..3).map(|k| w[k][i] * w[k][j]).sum::<f64>().abs())
                    .sum::<f64>()
            })
            .fold(0.0f64, f64::max);
        let fx2 = camera.fx * camera.fx;
        let fy2 = camera.fy * camera.fy;
        let jw_bound =
            (fx2 * (1.0 + lim_x * lim_x) + fy2 * (1.0 + lim_y * lim_y)) * w_norm2 * (1.0 + 1e-9);
        ViewTransform {
            jw_bound,
            rotation: camera.rotation,
            translation: camera.translation,
            fx: camera.fx,
            fy: camera.fy,
            px: camera.cx - 0.5,
            py: camera.cy - 0.5,
            lim_x,
            lim_y,
            grid: TileGrid::new(camera.width, camera.height),
        }
    }

    #[inline]
    pub fn world_to_camera(&self, p: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        let t = &self.translation;
        [
            r[0][0] * p[0] + r[0][1] * p[1] + r[0][2] * p[2] + t[0],
            r[1][0] * p[0] + r[1][1] * p[1] + r[1][2] * p[2] + t[1],
            r[2][0] * p[0] + r[2][1] * p[1] + r[2][2] * p[2] + t[2],
        ]
    }
}

/// 3D covariance Σ = R S Sᵀ Rᵀ from activated scale and a unit (w, x, y, z) quaternion, as the
/// symmetric upper triangle (xx, xy, xz, yy, yz, zz).
pub fn covariance_3d(scale: [f32; 3], rotation: [f32; 4]) -> [f64; 6] {
    let r = crate::math::unit_quaternion_matrix(rotation.map(f64::from));
    let s = scale.map(f64::from);
    // M = R S; Σ = M Mᵀ.
    let m = [
        [r[0][0] * s[0], r[0][1] * s[1], r[0][2] * s[2]],
        [r[1][0] * s[0], r[1][1] * s[1], r[1][2] * s[2]],
        [r[2][0] * s[0], r[2][1] * s[1], r[2][2] * s[2]],
    ];
    let dot = |a: &[f64; 3], b: &[f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    [
        dot(&m[0], &m[0]),
        dot(&m[0], &m[1]),
        dot(&m[0], &m[2]),
        dot(&m[1], &m[1]),
        dot(&m[1], &m[2]),
        dot(&m[2], &m[2]),
    ]
}

/// Projects Gaussian `index` into the view; `None` when it is culled (behind the near plane,
/// degenerate covariance, zero opacity, or its 3σ square entirely outside the image). A splat may still touch no tile (`tile_count() == 0`,
/// off-screen): the binning stage drops those.
pub fn project(g: &Gaussians, index: usize, view: &ViewTransform) -> Option<Splat> {
    project_gaussian(
        GaussianRef {
            position: g.positions[index],
            scale: g.scales[index],
            rotation: g.rotations[index],
            opacity: g.opacities[index],
        },
        index as u32,
        view,
    )
}

/// What [`project`] reads of one Gaussian.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GaussianRef {
    pub position: [f32; 3],
    pub scale: [f32; 3],
    pub rotation: [f32; 4],
    pub opacity: f32,
}

/// [`project`] of a Gaussian given by value; `index` is its index in the scene (the splat's
/// [`Kernel::index`]).
#[inline]
pub fn project_gaussian(g: GaussianRef, index: u32, view: &ViewTransform) -> Option<Splat> {
    project_with(g, index, view, true, power_cutoff)
}

/// The power cut-off of a splat of this opacity (see [`Kernel::power_cutoff`]).
#[inline]
pub fn power_cutoff(opacity: f32) -> f32 {
    ((ALPHA_MIN as f64 / opacity as f64).ln() - CUTOFF_MARGIN) as f32
}

/// [`project_gaussian`] for callers that have already rejected the Gaussians
/// [`certainly_off_screen`] would (a conservative test: skipping it changes no result) and that
/// keep each Gaussian's [`power_cutoff`] at hand.
#[inline]
pub fn project_prefiltered(
    g: GaussianRef,
    index: u32,
    view: &ViewTransform,
    cutoff: f32,
) -> Option<Splat> {
    project_with(g, index, view, false, |_| cutoff)
}

#[inline(always)]
fn project_with(
    g: GaussianRef,
    index: u32,
    view: &ViewTransform,
    bound_test: bool,
    cutoff: impl FnOnce(f32) -> f32,
) -> Option<Splat> {
    let p = g.position.map(f64::from);
    let t = view.world_to_camera(p);
    let z = t[2];
    // NaN-safe: a NaN depth is culled too.
    if !(z > NEAR_PLANE) {
        return None;
    }
    // Culled at the end anyway; tested first because it costs nothing.
    let opacity = g.opacity;
    if !(opacity > 0.0) {
        return None;
    }
    let mean_u = view.fx * t[0] / z + view.px;
    let mean_v = view.fy * t[1] / z + view.py;

    // Most Gaussians in front of the camera are off-screen: reject those whose radius cannot
    // reach the image before the Jacobian, the 3D covariance, the eigenvalues and the `ln`.
    if bound_test {
        let jw_norm2 = view.jw_bound / (z * z);
        if certainly_off_screen(jw_norm2, g.scale, g.rotation, mean_u, mean_v, view) {
            return None;
        }
    }

    // EWA: the Jacobian is evaluated at a point clamped to 1.3× the frustum so that far
    // off-screen Gaussians do not blow up.
    let tx = (t[0] / z).clamp(-view.lim_x, view.lim_x) * z;
    let ty = (t[1] / z).clamp(-view.lim_y, view.lim_y) * z;
    let j = [
        [view.fx / z, 0.0, -view.fx * tx / (z * z)],
        [0.0, view.fy / z, -view.fy * ty / (z * z)],
    ];
    let w = &view.rotation;
    // T = J W (2×3).
    let mut jw = [[0.0f64; 3]; 2];
    for (row, jrow) in jw.iter_mut().zip(j.iter()) {
        for (c, out) in row.iter_mut().enumerate() {
            *out = jrow[0] * w[0][c] + jrow[1] * w[1][c] + jrow[2] * w[2][c];
        }
    }
    let s = covariance_3d(g.scale, g.rotation);
    let sigma = [[s[0], s[1], s[2]], [s[1], s[3], s[4]], [s[2], s[4], s[5]]];
    // cov2d = T Σ Tᵀ.
    let mut ts = [[0.0f64; 3]; 2];
    for (row, trow) in ts.iter_mut().zip(jw.iter()) {
        for (c, out) in row.iter_mut().enumerate() {
            *out = trow[0] * sigma[0][c] + trow[1] * sigma[1][c] + trow[2] * sigma[2][c];
        }
    }
    let dot = |a: &[f64; 3], b: &[f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let a = dot(&ts[0], &jw[0]) + DILATION;
    let b = dot(&ts[0], &jw[1]);
    let c = dot(&ts[1], &jw[1]) + DILATION;

    let det = a * c - b * b;
    if !(det > 0.0) {
        return None;
    }
    let conic = [c / det, -b / det, a / det];
    let mid = 0.5 * (a + c);
    let lambda1 = mid + (mid * mid - det).max(0.1).sqrt();
    let lambda2 = mid - (mid * mid - det).max(0.1).sqrt();
    let radius = crate::math::ceil(3.0 * lambda1.max(lambda2).sqrt());
    if !radius.is_finite() || !mean_u.is_finite() || !mean_v.is_finite() {
        return None;
    }

    let grid = view.grid;
    let r = radius;
    // Entirely outside the image (gsplat's test): culled.
    if mean_u + r <= 0.0
        || mean_u - r >= grid.width as f64
        || mean_v + r <= 0.0
        || mean_v - r >= grid.height as f64
    {
        return None;
    }
    let tile = TILE as f64;
    // Integer truncation (toward zero) then clamping, exactly as INRIA's getRect.
    let clamp = |v: f64, hi: u32| -> u32 { (v as i64).clamp(0, hi as i64) as u32 };
    let tile_min = [
        clamp((mean_u - r) / tile, grid.tiles_x),
        clamp((mean_v - r) / tile, grid.tiles_y),
    ];
    let tile_max = [
        clamp((mean_u + r + tile - 1.0) / tile, grid.tiles_x),
        clamp((mean_v + r + tile - 1.0) / tile, grid.tiles_y),
    ];
    Some(Splat {
        kernel: Kernel {
            mean: [mean_u as f32, mean_v as f32],
            conic: conic.map(|x| x as f32),
            opacity,
            power_cutoff: cutoff(opacity),
            index,
        },
        depth: z as f32,
        radius: radius as u32,
        tile_min,
        tile_max,
    })
}

/// Whether the exact test of [`project`] (`mean ± radius` outside the image) would cull this
/// Gaussian, decided from an upper bound of its radius. Never true where that test keeps it:
///
/// λ₁ = mid + √max(mid² − det, 0.1) ≤ a + c + √0.1 for the 2D covariance (a, b; b, c) (a, c > 0), and
/// a + c − 2·DILATION = ‖T R S‖²_F ≤ ‖T‖²_F · ‖R‖²₂ · max(s)², T = J W, with
/// ‖T‖²_F ≤ ‖J‖²_F · ‖W‖²₂ ≤ `jw_norm2` (from [`ViewTransform::jw_bound`]) and
/// ‖R(q)‖₂ ≤ |q|² + |1 − |q|²| for the matrix [`crate::math::unit_quaternion_matrix`] builds
/// (R(q) = |q|²·rotation + (1 − |q|²)·I).
/// The bound carries a relative slack of 1e-6 (f64 rounding of either side is ~1e-15) and one
/// pixel for the `ceil`; as `x + r ≤ x + r'` for r ≤ r' in floating point too, the comparisons
/// below imply the exact ones. A NaN or infinite bound compares false: the exact path decides.
#[inline]
fn certainly_off_screen(
    jw_norm2: f64,
    scale: [f32; 3],
    rotation: [f32; 4],
    mean_u: f64,
    mean_v: f64,
    view: &ViewTransform,
) -> bool {
    let rho = radius_factor(scale, rotation);
    let r = radius_bound(jw_norm2 * (rho * rho));
    let grid = view.grid;
    mean_u + r <= 0.0
        || mean_u - r >= grid.width as f64
        || mean_v + r <= 0.0
        || mean_v - r >= grid.height as f64
}

/// ‖R(q)‖₂ · max|s| for a Gaussian's rotation and scale: its 3D covariance's largest axis is at
/// most this (see [`certainly_off_screen`]). NaN or infinite where the inputs are.
#[inline]
pub fn radius_factor(scale: [f32; 3], rotation: [f32; 4]) -> f64 {
    let s_max = scale
        .iter()
        .map(|&v| (v as f64).abs())
        .fold(0.0f64, f64::max);
    let q2: f64 = rotation.iter().map(|&v| (v as f64) * (v as f64)).sum();
    (q2 + (1.0 - q2).abs()) * s_max
}

/// An upper bound of the pixel radius [`project`] gives a Gaussian, from `t2_rho2` ≥
/// ‖J W‖²₂ · [`radius_factor`]² (slack as described at [`certainly_off_screen`]).
#[inline]
pub fn radius_bound(t2_rho2: f64) -> f64 {
    let trace = t2_rho2 * (1.0 + 1e-6) + 2.0 * DILATION;
    let lambda = trace + 0.1f64.sqrt() + 1e-6;
    3.0 * lambda.sqrt() * (1.0 + 1e-6) + 1.0
}
