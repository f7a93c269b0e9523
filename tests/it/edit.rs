//! Text-driven editing against the renderer: untouched Gaussians are byte-identical, `remove`
//! drops exactly the selection, `recolor` changes pixels only where the selection shows,
//! `scale` scales the selection about its centroid, `rotate` of a degree-3 object renders as
//! the unrotated object seen from the inversely rotated camera, and the PLYs read back.

use std::path::Path;

use crate::common;

use lightsplat_core::cancel::Cancel;
use lightsplat_core::edit::{self, Op, Plan};
use lightsplat_core::render::{Backend, CpuBackend};
use lightsplat_core::scene::ply::{read_gaussians, write_ply, PlyStream, RawGaussians};
use lightsplat_core::scene::{Camera, Gaussians};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Edits in these tests are never called off.
const NEVER: Cancel = Cancel::never();

/// A degree-3 scene: an object (a ball of Gaussians with random SH) at (0.5, 0, 4) and a wall
/// of others behind it; the first `object` Gaussians are the object.
fn scene(dir: &Path, object: usize, others: usize) -> (std::path::PathBuf, RawGaussians) {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let n = object + others;
    let mut raw = RawGaussians {
        sh_degree: 3,
        ..Default::default()
    };
    for i in 0..n {
        let p = if i < object {
            [
                0.5 + rng.random_range(-0.4..0.4f32),
                rng.random_range(-0.4..0.4f32),
                4.0 + rng.random_range(-0.4..0.4f32),
            ]
        } else {
            [
                rng.random_range(-2.0..2.0f32),
                rng.random_range(-1.5..1.5f32),
                7.0 + rng.random_range(-0.1..0.1f32),
            ]
        };
        raw.positions.push(p);
        raw.log_scales
            .push([0; 3].map(|_| rng.random_range(-3.8..-2.6f32)));
        raw.rotations_wxyz
            .push([0; 4].map(|_| rng.random_range(-1.0..1.0f32)));
        raw.opacity_logits.push(rng.random_range(0.0..3.0));
        for _ in 0..16 * 3 {
            raw.sh.push(rng.random_range(-0.6..0.6f32));
        }
    }
    let path = dir.join("scene.ply");
    write_ply(&path, &raw).unwrap();
    (path, raw)
}

fn camera(name: &str, rotation: [[f64; 3]; 3], translation: [f64; 3]) -> Camera {
    Camera {
        name: name.into(),
        width: 96,
        height: 72,
        fx: 90.0,
        fy: 90.0,
        cx: 48.0,
        cy: 36.0,
        rotation,
        translation,
    }
}

fn rot_y(deg: f64) -> [[f64; 3]; 3] {
    let (s, c) = deg.to_radians().sin_cos();
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}

fn mat_mul(a: [[f64; 3]; 3], b: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut m = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            m[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

fn cameras() -> Vec<Camera> {
    vec![
        camera("front", rot_y(0.0), [0.0, 0.0, 0.0]),
        camera("left", rot_y(12.0), [-0.6, 0.1, 0.3]),
        camera("right", rot_y(-10.0), [0.9, -0.1, 0.2]),
    ]
}

fn records(path: &Path, n: usize) -> Vec<Vec<u8>> {
    let bytes = std::fs::read(path).unwrap();
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .unwrap()
        + 11;
    let rs = (bytes.len() - end) / n;
    bytes[end..].chunks_exact(rs).map(<[u8]>::to_vec).collect()
}

fn plan(mask: &[bool], ops: &[Op], g: &Gaussians) -> Plan {
    Plan::new(mask, ops, Some(&g.positions)).unwrap()
}

#[test]
fn untouched_gaussians_are_byte_identical_and_remove_drops_exactly_the_selection() {
    let dir = tempfile::tempdir().unwrap();
    let (ply, _) = scene(dir.path(), 300, 500);
    let g = read_gaussians(&ply, true).unwrap();
    let mask: Vec<bool> = (0..g.len()).map(|i| i < 300 && i % 3 != 0).collect();
    let out = dir.path().join("recolored.ply");
    let p = plan(
        &mask,
        &[
            "recolor=#ff3030".parse().unwrap(),
            "scale=1.2".parse().unwrap(),
        ],
        &g,
    );
    let summary = edit::write_edited(&ply, &p, &out, &NEVER).unwrap();
    assert_eq!((summary.written, summary.edited), (800, 200));
    let (a, b) = (records(&ply, 800), records(&out, 800));
    for i in 0..800 {
        assert_eq!(a[i] == b[i], !mask[i], "Gaussian {i}");
    }
    // The header keeps every property in its order.
    let head = |p: &Path| {
        let t = std::fs::read(p).unwrap();
        let end = t.windows(10).position(|w| w == b"end_header").unwrap();
        String::from_utf8_lossy(&t[..end]).into_owned()
    };
    assert_eq!(head(&ply), head(&out));

    let removed = dir.path().join("removed.ply");
    let p = plan(&mask, &[Op::Remove {}], &g);
    edit::write_edited(&ply, &p, &removed, &NEVER).unwrap();
    let r = read_gaussians(&removed, true).unwrap();
    let kept: Vec<usize> = (0..800).filter(|&i| !mask[i]).collect();
    assert_eq!(r.len(), kept.len());
    for (j, &i) in kept.iter().enumerate() {
        assert_eq!(r.positions[j], g.positions[i]);
        assert_eq!(r.sh[j * 48..(j + 1) * 48], g.sh[i * 48..(i + 1) * 48]);
    }
    assert!(head(&removed).contains(&format!("element vertex {}", kept.len())));
}

#[test]
fn recolor_changes_pixels_only_where_the_selection_shows() {
    let dir = tempfile::tempdir().unwrap();
    let (ply, _) = scene(dir.path(), 300, 500);
    let g = read_gaussians(&ply, true).unwrap();
    let mask: Vec<bool> = (0..g.len()).map(|i| i < 300).collect();
    let out = dir.path().join("red.ply");
    edit::write_edited(
        &ply,
        &plan(&mask, &["recolor=#ff0000".parse().unwrap()], &g),
        &out,
        &NEVER,
    )
    .unwrap();
    let e = read_gaussians(&out, true).unwrap();
    let mut changed_total = 0;
    for cam in cameras() {
        let before = CpuBackend.rgb(&g, &cam, [0.0; 3]).unwrap();
        let after = CpuBackend.rgb(&e, &cam, [0.0; 3]).unwrap();
        let alpha = CpuBackend.alpha(&g, &cam, Some(&mask)).unwrap();
        for (p, (x, y)) in before.iter().zip(&after).enumerate() {
            let diff = (0..3).map(|c| (x[c] - y[c]).abs()).fold(0.0f32, f32::max);
            if diff > 1e-6 {
                changed_total += 1;
                assert!(
                    alpha[p] > 1e-3,
                    "{}: pixel {p} changed by {diff} where the selection's alpha is {}",
                    cam.name,
                    alpha[p]
                );
            }
        }
    }
    assert!(
        changed_total > 500,
        "the recolour shows ({changed_total} pixels)"
    );
}

#[test]
fn scale_multiplies_the_selections_extent_and_sizes_about_its_centroid() {
    let dir = tempfile::tempdir().unwrap();
    let (ply, _) = scene(dir.path(), 300, 100);
    let g = read_gaussians(&ply, true).unwrap();
    let mask: Vec<bool> = (0..g.len()).map(|i| i < 300).collect();
    let out = dir.path().join("big.ply");
    edit::write_edited(
        &ply,
        &plan(&mask, &["enlarge=1.5".parse().unwrap()], &g),
        &out,
        &NEVER,
    )
    .unwrap();
    let e = read_gaussians(&out, true).unwrap();
    let bbox = |g: &Gaussians| {
        let mut lo = [f32::MAX; 3];
        let mut hi = [f32::MIN; 3];
        for p in &g.positions[..300] {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        (lo, hi)
    };
    let ((lo0, hi0), (lo1, hi1)) = (bbox(&g), bbox(&e));
    let centroid: Vec<f64> = (0..3)
        .map(|k| g.positions[..300].iter().map(|p| p[k] as f64).sum::<f64>() / 300.0)
        .collect();
    for k in 0..3 {
        let size = |lo: [f32; 3], hi: [f32; 3]| (hi[k] - lo[k]) as f64;
        assert!(
            (size(lo1, hi1) / size(lo0, hi0) - 1.5).abs() < 1e-4,
            "axis {k}"
        );
        // About the centroid: each corner moves away from it by 1.5x.
        assert!(((lo1[k] as f64 - centroid[k]) / (lo0[k] as f64 - centroid[k]) - 1.5).abs() < 1e-3);
    }
    for i in 0..300 {
        for k in 0..3 {
            assert!((e.scales[i][k] / g.scales[i][k] - 1.5).abs() < 1e-4);
        }
    }
    // The rest is untouched.
    assert_eq!(e.positions[300..], g.positions[300..]);
}

#[test]
fn rotating_a_degree_3_object_renders_as_the_object_seen_from_the_inverse_camera() {
    let dir = tempfile::tempdir().unwrap();
    let (ply, _) = scene(dir.path(), 400, 0);
    let g = read_gaussians(&ply, true).unwrap();
    assert_eq!(g.sh_degree, 3);
    let mask = vec![true; g.len()];
    let axis: [f64; 3] = [0.3, 1.0, -0.2];
    let deg: f64 = 35.0;
    let out = dir.path().join("turned.ply");
    let op: Op = format!("rotate={},{},{},{deg}", axis[0], axis[1], axis[2])
        .parse()
        .unwrap();
    edit::write_edited(&ply, &plan(&mask, &[op], &g), &out, &NEVER).unwrap();
    let e = read_gaussians(&out, true).unwrap();
    // The rotation about the centroid c: X' = R (X - c) + c. Seen from camera (W, t), the
    // rotated object equals the original seen from (W R, W c - W R c + t).
    let c: Vec<f64> = (0..3)
        .map(|k| g.positions.iter().map(|p| p[k] as f64).sum::<f64>() / g.len() as f64)
        .collect();
    let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    let (s, co) = (deg / 2.0).to_radians().sin_cos();
    let q = [co, s * axis[0] / n, s * axis[1] / n, s * axis[2] / n];
    let r = lightsplat_core::math::unit_quaternion_matrix(q);
    let mut worst = 0.0f32;
    let mut lit = 0usize;
    for cam in cameras() {
        let w = cam.rotation;
        let wr = mat_mul(w, r);
        let apply = |m: [[f64; 3]; 3], v: &[f64]| -> [f64; 3] {
            [0, 1, 2].map(|i| m[i][0] * v[0] + m[i][1] * v[1] + m[i][2] * v[2])
        };
        let (wc, wrc) = (apply(w, &c), apply(wr, &c));
        let t = [0, 1, 2].map(|i| wc[i] - wrc[i] + cam.translation[i]);
        let inverse = camera("inverse", wr, t);
        let edited = CpuBackend.rgb(&e, &cam, [0.0; 3]).unwrap();
        let original = CpuBackend.rgb(&g, &inverse, [0.0; 3]).unwrap();
        for (a, b) in edited.iter().zip(&original) {
            if a.iter().any(|&v| v > 0.05) {
                lit += 1;
            }
            for k in 0..3 {
                worst = worst.max((a[k] - b[k]).abs());
            }
        }
    }
    assert!(lit > 1000, "the object is in view ({lit} lit pixels)");
    // f32 positions and quaternions after the rotation: only rounding differences.
    // Measured 3.9e-6; without rotating the SH bands it is 0.80.
    assert!(worst < 1e-3, "max colour difference {worst}");
}

/// The outputs read back in the project's reader and, where it is installed, Python's plyfile
/// (what SuperSplat-style tools build on), with the same count and properties.
#[test]
fn edited_and_labelled_plys_read_back() {
    let dir = tempfile::tempdir().unwrap();
    let (ply, _) = scene(dir.path(), 100, 100);
    let g = read_gaussians(&ply, true).unwrap();
    let ids: Vec<u16> = (0..200)
        .map(|i| if i < 100 { 3 } else { u16::MAX })
        .collect();
    let labels: Vec<u16> = (0..200).map(|i| (i % 2) as u16).collect();
    let labelled = dir.path().join("labelled.ply");
    let classes = vec!["chair".to_string(), "table\nlamp".to_string()];
    edit::write_labelled(&ply, &ids, &labels, &classes, &labelled, &NEVER).unwrap();
    let head = std::fs::read(&labelled).unwrap();
    let head = String::from_utf8_lossy(&head[..head.len().min(2048)]);
    assert!(
        head.contains("\ncomment lightsplat label 0 chair\n")
            && head.contains("\ncomment lightsplat label 1 table lamp\n"),
        "each label named on one header line: {head}"
    );
    let colours = dir.path().join("colours.ply");
    edit::write_segmentation_colours(&ply, &ids, &colours, &NEVER).unwrap();
    for p in [&labelled, &colours] {
        let back = read_gaussians(p, true).unwrap();
        assert_eq!(back.len(), 200);
        assert_eq!(back.positions, g.positions);
    }
    let c = read_gaussians(&colours, true).unwrap();
    let rgb = |i: usize| [0, 1, 2].map(|k| 0.5 + 0.282_094_79 * c.sh[i * 48 + k]);
    let (a, b) = (rgb(0), rgb(150));
    assert!((a[0] - edit::write::palette(3)[0]).abs() < 1e-5);
    assert!((b[0] - edit::write::UNGROUPED[0]).abs() < 1e-5);
    assert!(c.sh[3..48].iter().all(|&v| v == 0.0));

    // The edited, labelled, colour and selection PLYs through Python's plyfile (what 3DGS
    // tools read with): the same count and properties, in order, as the project's header.
    let removed = dir.path().join("removed.ply");
    let mask: Vec<bool> = (0..200).map(|i| i % 4 == 0).collect();
    edit::write_edited(&ply, &plan(&mask, &[Op::Remove {}], &g), &removed, &NEVER).unwrap();
    let alone = dir.path().join("alone.ply");
    edit::write_edited(&ply, &plan(&mask, &[Op::Extract {}], &g), &alone, &NEVER).unwrap();
    let Some(python) = common::python_with_plyfile() else {
        return;
    };
    for (p, n) in [
        (&labelled, 200),
        (&colours, 200),
        (&removed, 150),
        (&alone, 50),
    ] {
        let script = format!(
            "import plyfile\nv=plyfile.PlyData.read('{}')['vertex']\nprint(v.count)\nprint(' '.join(p.name for p in v.properties))\nprint(float(v['x'][0]), float(v['f_dc_0'][0]))",
            p.display()
        );
        let o = std::process::Command::new(&python)
            .args(["-c", &script])
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{}: {}",
            p.display(),
            String::from_utf8_lossy(&o.stderr)
        );
        let text = String::from_utf8_lossy(&o.stdout).into_owned();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], n.to_string(), "{}", p.display());
        let ours = PlyStream::open(p).unwrap();
        assert_eq!(ours.count(), n);
        let bytes = std::fs::read(p).unwrap();
        let end = bytes.windows(10).position(|w| w == b"end_header").unwrap();
        let ours_props: Vec<String> = String::from_utf8_lossy(&bytes[..end])
            .lines()
            .filter_map(|l| l.strip_prefix("property "))
            .map(|l| l.split_whitespace().last().unwrap_or("").to_string())
            .collect();
        assert_eq!(lines[1], ours_props.join(" "), "{}", p.display());
        let back = read_gaussians(p, true).unwrap();
        let vals: Vec<f32> = lines[2].split(' ').map(|v| v.parse().unwrap()).collect();
        assert_eq!(vals[0], back.positions[0][0], "{}", p.display());
        assert_eq!(vals[1], back.sh[0], "{}", p.display());
    }
    let script = format!(
        "import plyfile\nv=plyfile.PlyData.read('{}')['vertex']\nprint(int(v['cluster_id'][0]), int(v['label'][1]), int(v['cluster_id'][150]))",
        labelled.display()
    );
    let o = std::process::Command::new(&python)
        .args(["-c", &script])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        text.trim(),
        "3 1 65535",
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}
