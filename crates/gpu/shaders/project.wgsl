// Projection of every Gaussian into a view, mirroring src/render/project.rs::project in f32:
// EWA with the 1.3x frustum clamp and 0.3 dilation, 3-sigma radius, gsplat's off-image culling,
// INRIA's truncated tile rectangle. Writes the raster kernel, a depth sort key (NO_KEY for
// culled splats, so they sort last), the tile rectangle and its tile count. Core WGSL only;
// 2D dispatch (index = x + y * 256 * workgroups_x).

struct Camera {
    r0: vec4<f32>, // rotation rows (world -> camera), w unused
    r1: vec4<f32>,
    r2: vec4<f32>,
    t: vec4<f32>,  // translation
    fx: f32,
    fy: f32,
    px: f32,       // principal point in pixel-index coordinates (cx - 0.5)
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

struct Gaussian {
    px: f32, py: f32, pz: f32,
    sx: f32, sy: f32, sz: f32,
    qw: f32, qx: f32, qy: f32, qz: f32,
    opacity: f32,
    _pad: f32,
}

struct Kernel {
    mx: f32, my: f32,
    ca: f32, cb: f32, cc: f32,
    opacity: f32,
    cutoff: f32,
    index: u32,
}


// ---------------------------------------------------------------- projection
@group(0) @binding(0) var<uniform> cam: Camera;
@group(0) @binding(1) var<storage, read> gaussians: array<Gaussian>;
@group(0) @binding(2) var<storage, read> subset: array<u32>;
@group(0) @binding(3) var<storage, read_write> kernels: array<Kernel>;
@group(0) @binding(4) var<storage, read_write> depth_keys: array<u32>;
@group(0) @binding(5) var<storage, read_write> rects: array<vec2<u32>>;
@group(0) @binding(6) var<storage, read_write> tile_counts: array<u32>;
@group(0) @binding(7) var<storage, read_write> order: array<u32>;

fn cull(i: u32) {
    depth_keys[i] = NO_KEY;
    tile_counts[i] = 0u;
}

@compute @workgroup_size(WORKGROUP)
fn project(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nw: vec3<u32>) {
    let i = gid.x + gid.y * nw.x * WORKGROUP;
    if (i >= cam.n) {
        return;
    }
    order[i] = i;
    if (cam.use_subset != 0u && (subset[i / 32u] & (1u << (i % 32u))) == 0u) {
        cull(i);
        return;
    }
    let g = gaussians[i];
    let p = vec3<f32>(g.px, g.py, g.pz);
    let t = vec3<f32>(dot(cam.r0.xyz, p) + cam.t.x, dot(cam.r1.xyz, p) + cam.t.y, dot(cam.r2.xyz, p) + cam.t.z);
    let z = t.z;
    if (!(z > NEAR)) {
        cull(i);
        return;
    }
    let mean_u = cam.fx * t.x / z + cam.px;
    let mean_v = cam.fy * t.y / z + cam.py;
    let tx = clamp(t.x / z, -cam.lim_x, cam.lim_x) * z;
    let ty = clamp(t.y / z, -cam.lim_y, cam.lim_y) * z;
    let j0 = vec3<f32>(cam.fx / z, 0.0, -cam.fx * tx / (z * z));
    let j1 = vec3<f32>(0.0, cam.fy / z, -cam.fy * ty / (z * z));
    // T = J W, W = rotation rows r0..r2: column c of W is (r0[c], r1[c], r2[c]).
    let w0 = vec3<f32>(cam.r0.x, cam.r1.x, cam.r2.x);
    let w1 = vec3<f32>(cam.r0.y, cam.r1.y, cam.r2.y);
    let w2 = vec3<f32>(cam.r0.z, cam.r1.z, cam.r2.z);
    let jw0 = vec3<f32>(dot(j0, w0), dot(j0, w1), dot(j0, w2));
    let jw1 = vec3<f32>(dot(j1, w0), dot(j1, w1), dot(j1, w2));
    // Sigma = R S S^T R^T from the unit quaternion (w, x, y, z).
    var q = vec4<f32>(g.qw, g.qx, g.qy, g.qz);
    q = q / max(length(q), 1e-30);
    let qw = q.x; let qx = q.y; let qy = q.z; let qz = q.w;
    let r_0 = vec3<f32>(1.0 - 2.0 * (qy * qy + qz * qz), 2.0 * (qx * qy - qw * qz), 2.0 * (qx * qz + qw * qy));
    let r_1 = vec3<f32>(2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qx * qx + qz * qz), 2.0 * (qy * qz - qw * qx));
    let r_2 = vec3<f32>(2.0 * (qx * qz - qw * qy), 2.0 * (qy * qz + qw * qx), 1.0 - 2.0 * (qx * qx + qy * qy));
    let s = vec3<f32>(g.sx, g.sy, g.sz);
    let m0 = r_0 * s;
    let m1 = r_1 * s;
    let m2 = r_2 * s;
    let s00 = dot(m0, m0); let s01 = dot(m0, m1); let s02 = dot(m0, m2);
    let s11 = dot(m1, m1); let s12 = dot(m1, m2); let s22 = dot(m2, m2);
    // ts = T Sigma (rows).
    let ts0 = vec3<f32>(
        jw0.x * s00 + jw0.y * s01 + jw0.z * s02,
        jw0.x * s01 + jw0.y * s11 + jw0.z * s12,
        jw0.x * s02 + jw0.y * s12 + jw0.z * s22);
    let ts1 = vec3<f32>(
        jw1.x * s00 + jw1.y * s01 + jw1.z * s02,
        jw1.x * s01 + jw1.y * s11 + jw1.z * s12,
        jw1.x * s02 + jw1.y * s12 + jw1.z * s22);
    let a = dot(ts0, jw0) + DILATION;
    let b = dot(ts0, jw1);
    let c = dot(ts1, jw1) + DILATION;
    let det = a * c - b * b;
    if (!(det > 0.0)) {
        cull(i);
        return;
    }
    let mid = 0.5 * (a + c);
    let root = sqrt(max(mid * mid - det, 0.1));
    let radius = ceil(3.0 * sqrt(max(mid + root, mid - root)));
    let w = f32(cam.width);
    let h = f32(cam.height);
    // NaN/Inf-safe: comparisons with NaN are false, so require the in-image conditions.
    if (!(radius < 1e30) || !(abs(mean_u) < 1e30) || !(abs(mean_v) < 1e30)) {
        cull(i);
        return;
    }
    let r = radius;
    if (mean_u + r <= 0.0 || mean_u - r >= w || mean_v + r <= 0.0 || mean_v - r >= h) {
        cull(i);
        return;
    }
    if (!(g.opacity > 0.0)) {
        cull(i);
        return;
    }
    // INRIA's getRect: truncation toward zero, then clamping.
    let x0 = u32(clamp(i32((mean_u - r) / TILE_F), 0, i32(cam.tiles_x)));
    let y0 = u32(clamp(i32((mean_v - r) / TILE_F), 0, i32(cam.tiles_y)));
    let x1 = u32(clamp(i32((mean_u + r + TILE_F - 1.0) / TILE_F), 0, i32(cam.tiles_x)));
    let y1 = u32(clamp(i32((mean_v + r + TILE_F - 1.0) / TILE_F), 0, i32(cam.tiles_y)));
    let count = (x1 - x0) * (y1 - y0);
    kernels[i] = Kernel(mean_u, mean_v, c / det, -b / det, a / det, g.opacity, log(ALPHA_MIN / g.opacity) - CUTOFF_MARGIN, i);
    rects[i] = vec2<u32>(x0 | (y0 << 16u), x1 | (y1 << 16u));
    tile_counts[i] = count;
    // Positive floats order like their bits; a splat on no tile sorts last.
    depth_keys[i] = select(NO_KEY, bitcast<u32>(z), count > 0u);
}

