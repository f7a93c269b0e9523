// The constants the WGSL kernels share with the host: the one place they are written. This
// file is `include!`d by the build script, which prepends `wgsl_prelude()` to every shader
// (so no `.wgsl` declares them itself) and validates the result, and by the library, which
// sizes its dispatches with the same values. A unit test checks the rasterization constants
// against the CPU reference's (`lightsplat_core::render::project`).
//
// Plain items only (no `crate::` paths, no attributes a build script would not accept).

/// Side of a square tile in pixels (one workgroup per tile).
pub const TILE: u32 = 16;
/// Pixels per tile: the raster workgroup size and the slots a tile owns.
pub const PIXELS_PER_TILE: u32 = TILE * TILE;
/// Invocations per workgroup of the 1D kernels (project, bin, radix, scan, reduce).
pub const WORKGROUP: u32 = 256;
/// Elements per radix-sort block: 16 rounds of one workgroup.
pub const RADIX_BLOCK: u32 = 4096;
/// Elements per scan block: four per invocation.
pub const SCAN_BLOCK: u32 = 1024;
/// Depth key of a culled splat (sorts after every visible one).
pub const NO_KEY: u32 = 0xffff_ffff;

/// Gaussians at or nearer than this view-space depth are culled.
pub const NEAR: f32 = 0.2;
/// Low-pass dilation of the 2D covariance diagonal.
pub const DILATION: f32 = 0.3;
/// Maximum alpha of one Gaussian.
pub const ALPHA_MAX: f32 = 0.99;
/// Alpha below this is skipped.
pub const ALPHA_MIN: f32 = 1.0 / 255.0;
/// Blending stops before transmittance would fall below this.
pub const T_MIN: f32 = 1e-4;
/// Log-space margin of the per-splat power cut-off below the exact alpha boundary.
pub const CUTOFF_MARGIN: f32 = 1e-3;

/// Modes of `raster.wgsl`.
pub const MODE_ALPHA: u32 = 0;
pub const MODE_COUNT: u32 = 1;
pub const MODE_WRITE: u32 = 2;

/// An f32 as a WGSL literal that parses back to the same value.
fn wgsl_f32(v: f32) -> String {
    let s = format!("{v:?}");
    if s.contains('.') || s.contains('e') {
        s
    } else {
        format!("{s}.0")
    }
}

/// The WGSL declarations of every constant above, prepended to each shader.
pub fn wgsl_prelude() -> String {
    let u = |name: &str, v: u32| format!("const {name}: u32 = {v}u;\n");
    let f = |name: &str, v: f32| format!("const {name}: f32 = {};\n", wgsl_f32(v));
    let mut out = String::from("// ---- generated from crates/gpu/src/constants.rs\n");
    out += &u("TILE", TILE);
    out += &f("TILE_F", TILE as f32);
    out += &u("PIXELS_PER_TILE", PIXELS_PER_TILE);
    out += &u("WORKGROUP", WORKGROUP);
    out += &u("RADIX_BLOCK", RADIX_BLOCK);
    out += &u("SCAN_BLOCK", SCAN_BLOCK);
    out += &u("NO_KEY", NO_KEY);
    out += &f("NEAR", NEAR);
    out += &f("DILATION", DILATION);
    out += &f("ALPHA_MAX", ALPHA_MAX);
    out += &f("ALPHA_MIN", ALPHA_MIN);
    out += &f("T_MIN", T_MIN);
    out += &f("CUTOFF_MARGIN", CUTOFF_MARGIN);
    out += &u("MODE_ALPHA", MODE_ALPHA);
    out += &u("MODE_COUNT", MODE_COUNT);
    out += &u("MODE_WRITE", MODE_WRITE);
    out += "// ---- end of generated constants\n\n";
    out
}

/// The shader files, composed in this order: (file name, entry points).
pub const SHADERS: &[(&str, &[&str])] = &[
    ("project.wgsl", &["project"]),
    ("radix.wgsl", &["radix_hist", "radix_scatter"]),
    ("scan.wgsl", &["scan_block", "scan_add"]),
    ("bin.wgsl", &["gather_counts", "emit_pairs", "tile_ranges"]),
    ("raster.wgsl", &["main"]),
    ("reduce.wgsl", &["split", "gather", "mark_heads", "sums"]),
];
