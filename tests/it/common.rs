#![allow(dead_code)]
//! Helpers shared by the integration tests.

use std::path::PathBuf;

use lightsplat_core::scene::{Camera, Gaussians};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// The shared test data (`../shared/testdata`), or `None` after a SKIP line; a failure under
/// `REQUIRE_TESTDATA=1` (CI).
pub fn shared_testdata() -> Option<PathBuf> {
    lightsplat_testkit::shared_testdata("shared-data test")
}

/// `scene_tiny` of the shared test data, or `None` after a SKIP line (a failure under
/// `REQUIRE_TESTDATA=1`).
pub fn scene_tiny() -> Option<PathBuf> {
    lightsplat_testkit::scene_tiny("scene_tiny test")
}

/// A camera from cameras.json-style camera-to-world rows and centre.
pub fn camera_c2w(
    name: &str,
    w: u32,
    h: u32,
    fx: f64,
    fy: f64,
    rot_c2w: [[f64; 3]; 3],
    pos: [f64; 3],
) -> Camera {
    let mut r = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            r[i][j] = rot_c2w[j][i];
        }
    }
    let t = [
        -(r[0][0] * pos[0] + r[0][1] * pos[1] + r[0][2] * pos[2]),
        -(r[1][0] * pos[0] + r[1][1] * pos[1] + r[1][2] * pos[2]),
        -(r[2][0] * pos[0] + r[2][1] * pos[1] + r[2][2] * pos[2]),
    ];
    Camera {
        name: name.into(),
        width: w,
        height: h,
        fx,
        fy,
        cx: w as f64 / 2.0,
        cy: h as f64 / 2.0,
        rotation: r,
        translation: t,
    }
}

pub fn identity_camera(w: u32, h: u32, f: f64) -> Camera {
    camera_c2w(
        "view",
        w,
        h,
        f,
        f,
        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        [0.0; 3],
    )
}

/// One Gaussian as a PLY stores it: position, log-scales, wxyz quaternion, opacity logit.
pub type RawGaussian = ([f32; 3], [f32; 3], [f32; 4], f32);

/// Gaussians from PLY-style (pre-activation) values.
pub fn gaussians_raw(items: &[RawGaussian]) -> Gaussians {
    let mut g = Gaussians::default();
    for &(p, log_s, q, logit) in items {
        g.positions.push(p);
        g.scales.push(log_s.map(f32::exp));
        let n = (q.iter().map(|v| v * v).sum::<f32>()).sqrt();
        g.rotations.push(q.map(|v| v / n));
        g.opacities.push(1.0 / (1.0 + (-logit).exp()));
    }
    g
}

/// Every file under `dir`, recursively (no order guaranteed).
pub fn files_under(dir: &std::path::Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push(p);
            }
        }
    }
    out
}

/// Random Gaussians in front of the default camera (PLY-style values).
pub fn random_scene(rng: &mut ChaCha8Rng, n: usize) -> Gaussians {
    let items: Vec<_> = (0..n)
        .map(|_| {
            let p = [
                rng.random_range(-2.0..2.0),
                rng.random_range(-1.5..1.5),
                rng.random_range(-1.0..6.0),
            ];
            let s = [
                rng.random_range(-4.0..-1.0),
                rng.random_range(-4.0..-1.0),
                rng.random_range(-4.0..-1.0),
            ];
            let q = [
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0f32),
            ];
            (p, s, q, rng.random_range(-3.0..5.0))
        })
        .collect();
    gaussians_raw(&items)
}

/// A 77x53 camera with a random small rotation and offset.
pub fn random_camera(rng: &mut ChaCha8Rng) -> Camera {
    let a: f64 = rng.random_range(-0.3..0.3);
    let rot = [
        [a.cos(), 0.0, a.sin()],
        [0.0, 1.0, 0.0],
        [-a.sin(), 0.0, a.cos()],
    ];
    let pos = [
        rng.random_range(-0.3..0.3),
        rng.random_range(-0.3..0.3),
        rng.random_range(-1.0..0.0),
    ];
    camera_c2w("r", 77, 53, 60.0, 55.0, rot, pos)
}

/// A Python that imports plyfile: `LIGHTSPLAT_TEST_PYTHON`, the venv `scripts/setup/fetch-plyfile.sh`
/// makes (under `LIGHTSPLAT_CACHE`, default ~/.cache/lightsplat), or `python3`. None (after a
/// SKIP line) when there is none; with `REQUIRE_PLYFILE` set that is a failure.
pub fn python_with_plyfile() -> Option<PathBuf> {
    let cache = std::env::var_os("LIGHTSPLAT_CACHE")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache/lightsplat")));
    let candidates: Vec<PathBuf> = std::env::var_os("LIGHTSPLAT_TEST_PYTHON")
        .map(PathBuf::from)
        .into_iter()
        .chain(cache.map(|c| c.join("plyfile-venv/bin/python")))
        .chain([PathBuf::from("python3")])
        .collect();
    for p in &candidates {
        let ok = std::process::Command::new(p)
            .args(["-c", "import plyfile"])
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false);
        if ok {
            return Some(p.clone());
        }
    }
    lightsplat_testkit::skip_or_fail(
        "REQUIRE_PLYFILE",
        "the PLY check with plyfile",
        format_args!("no Python with plyfile was found (tried {candidates:?}; scripts/setup/fetch-plyfile.sh makes one); checked with the project's reader only"),
    )
}

/// What `select --text TEXT --mode multi --negatives canonical` (and the API's
/// `negatives=canonical`) must answer on `field`: the core's relevancy selection at the
/// default δ, with `encoder` embedding the query and LERF's canonical negatives.
pub fn canonical_relevant_selection(
    field: &lightsplat_core::field::Field,
    encoder: &lightsplat_text::TextEncoder,
    text: &str,
) -> lightsplat_core::query::Selection {
    use lightsplat_core::query::{self, Negatives, SelectMode, CANONICAL_NEGATIVES};
    let phrases = CANONICAL_NEGATIVES.map(String::from).to_vec();
    let embeddings = encoder.encode_batch(&phrases).unwrap();
    let negatives = Negatives::new(phrases, &embeddings, field.dim).unwrap();
    let mode = SelectMode::Multi {
        delta: query::DEFAULT_MULTI_DELTA,
    };
    query::select_relevant(
        field,
        None,
        &encoder.encode(text).unwrap(),
        mode,
        &negatives,
    )
    .unwrap()
}
