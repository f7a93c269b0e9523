use std::io::Write;
use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;

fn random_raw(n: usize, deg: u8, seed: u64) -> RawGaussians {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let coeffs = (deg as usize + 1).pow(2);
    let mut v3 =
        |lo: f32, hi: f32| -> [f32; 3] { std::array::from_fn(|_| rng.random_range(lo..hi)) };
    let positions = (0..n).map(|_| v3(-5.0, 5.0)).collect();
    let log_scales = (0..n).map(|_| v3(-6.0, 1.0)).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 1);
    RawGaussians {
        positions,
        log_scales,
        rotations_wxyz: (0..n)
            .map(|_| std::array::from_fn(|_| rng.random_range(0.1..2.0)))
            .collect(),
        opacity_logits: (0..n).map(|_| rng.random_range(-8.0..8.0)).collect(),
        sh_degree: deg,
        sh: (0..n * coeffs * 3)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect(),
    }
}

fn check_round_trip(deg: u8) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("g.ply");
    let raw = random_raw(50, deg, 7 + deg as u64);
    write_ply(&path, &raw).unwrap();
    let g = read_gaussians(&path, true).unwrap();
    assert_eq!(g.len(), 50);
    assert_eq!(g.sh_degree, deg);
    assert_eq!(g.positions, raw.positions);
    assert_eq!(g.sh, raw.sh);
    for i in 0..50 {
        for a in 0..3 {
            let want = raw.log_scales[i][a].exp();
            assert!((g.scales[i][a] - want).abs() <= 1e-6 * want.max(1.0));
        }
        let o = 1.0 / (1.0 + (-raw.opacity_logits[i]).exp());
        assert!((g.opacities[i] - o).abs() < 1e-6);
        let q = raw.rotations_wxyz[i];
        let n = q.iter().map(|c| c * c).sum::<f32>().sqrt();
        for (got, want) in g.rotations[i].iter().zip(q) {
            assert!((got - want / n).abs() < 1e-6);
        }
    }
    let no_sh = read_gaussians(&path, false).unwrap();
    assert!(no_sh.sh.is_empty());
    assert_eq!(no_sh.sh_degree, deg);
    assert_eq!(no_sh.opacities, g.opacities);
}

#[test]
fn round_trip_degree_0() {
    check_round_trip(0);
}

#[test]
fn round_trip_degree_3() {
    check_round_trip(3);
}

#[test]
fn sh_layout_is_channel_major_on_disk() {
    // f_rest_{c*K + j-1} must land at sh[(j*3) + c].
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("g.ply");
    let mut props: Vec<(&str, String)> = base_props();
    let k = 3; // degree 1
    for i in 0..3 * k {
        props.push(("float", format!("f_rest_{i}")));
    }
    let row: Vec<f64> = props
        .iter()
        .map(|(_, n)| match n.strip_prefix("f_rest_") {
            Some(i) => 100.0 + i.parse::<f64>().unwrap(),
            None => base_value(n),
        })
        .collect();
    write_custom(&path, "binary_little_endian", &props, &[row], &[]);
    let g = read_gaussians(&path, true).unwrap();
    assert_eq!(g.sh_degree, 1);
    for j in 1..=k {
        for c in 0..3 {
            assert_eq!(g.sh[j * 3 + c], 100.0 + (c * k + j - 1) as f32);
        }
    }
}

#[test]
fn reads_scene_tiny() {
    let Some(p) = crate::scene::test_util::scene_tiny() else {
        return;
    };
    let path = find_point_cloud(&p).unwrap();
    let g = read_gaussians(&path, true).unwrap();
    assert!((20_000..35_000).contains(&g.len()), "{} Gaussians", g.len());
    assert_eq!(g.sh.len(), g.len() * g.sh_coeffs() * 3);
    assert!(g.positions.iter().flatten().all(|v| v.is_finite()));
    assert!(g.scales.iter().flatten().all(|v| v.is_finite() && *v > 0.0));
    assert!(g.opacities.iter().all(|o| (0.0..=1.0).contains(o)));
    for q in &g.rotations {
        let n: f32 = q.iter().map(|c| c * c).sum();
        assert!((n - 1.0).abs() < 1e-5);
    }
}

// ---- hand-written PLYs -------------------------------------------------------------------

fn base_props() -> Vec<(&'static str, String)> {
    [
        "x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
        "rot_0", "rot_1", "rot_2", "rot_3",
    ]
    .iter()
    .map(|n| ("float", n.to_string()))
    .collect()
}

fn base_value(name: &str) -> f64 {
    match name {
        "x" => 1.0,
        "y" => 2.0,
        "z" => 3.0,
        "f_dc_0" => 0.1,
        "f_dc_1" => 0.2,
        "f_dc_2" => 0.3,
        "opacity" => 0.0,
        "scale_0" | "scale_1" | "scale_2" => 0.0,
        "rot_0" => 2.0,
        "rot_1" | "rot_2" | "rot_3" => 0.0,
        _ => 42.0,
    }
}

/// Writes a PLY whose property list, types and values are chosen by the test.
fn write_custom(
    path: &Path,
    format: &str,
    props: &[(&str, String)],
    rows: &[Vec<f64>],
    trailing: &[u8],
) {
    let mut f = std::fs::File::create(path).unwrap();
    write!(
        f,
        "ply\nformat {format} 1.0\ncomment test\nelement vertex {}\n",
        rows.len()
    )
    .unwrap();
    for (t, n) in props {
        writeln!(f, "property {t} {n}").unwrap();
    }
    f.write_all(b"end_header\n").unwrap();
    for row in rows {
        for ((t, _), v) in props.iter().zip(row) {
            let b: Vec<u8> = match *t {
                "float" => (*v as f32).to_le_bytes().to_vec(),
                "double" => v.to_le_bytes().to_vec(),
                "uchar" => vec![*v as u8],
                "short" => (*v as i16).to_le_bytes().to_vec(),
                "int" => (*v as i32).to_le_bytes().to_vec(),
                _ => panic!("type {t}"),
            };
            f.write_all(&b).unwrap();
        }
    }
    f.write_all(trailing).unwrap();
}

fn simple(
    dir: &Path,
    file: &str,
    edit: impl Fn(&mut Vec<(&'static str, String)>, &mut Vec<f64>),
) -> PathBuf {
    let path = dir.join(file);
    let mut props = base_props();
    let mut row: Vec<f64> = props.iter().map(|(_, n)| base_value(n)).collect();
    edit(&mut props, &mut row);
    write_custom(
        &path,
        "binary_little_endian",
        &props,
        &[row.clone(), row],
        &[],
    );
    path
}

#[test]
fn shuffled_order_extra_properties_and_mixed_types() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.ply");
    let mut props = base_props();
    props.reverse();
    props.insert(3, ("uchar", "red".to_string()));
    props.push(("double", "confidence".to_string()));
    props.insert(0, ("float", "nx".to_string()));
    // Integer and double storage of used properties must convert too.
    props.iter_mut().find(|(_, n)| n == "x").unwrap().0 = "double";
    props.iter_mut().find(|(_, n)| n == "y").unwrap().0 = "short";
    let row: Vec<f64> = props.iter().map(|(_, n)| base_value(n)).collect();
    write_custom(
        &path,
        "binary_little_endian",
        &props,
        &[row.clone(), row],
        &[],
    );
    let g = read_gaussians(&path, true).unwrap();
    assert_eq!(g.len(), 2);
    assert_eq!(g.positions[1], [1.0, 2.0, 3.0]);
    assert_eq!(g.sh, vec![0.1f32, 0.2, 0.3, 0.1, 0.2, 0.3]);
    assert_eq!(g.opacities[0], 0.5);
    assert_eq!(g.scales[0], [1.0; 3]);
    assert_eq!(g.rotations[0], [1.0, 0.0, 0.0, 0.0]);
}

#[test]
fn other_elements_after_vertex_are_allowed() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("f.ply");
    let props = base_props();
    let row: Vec<f64> = props.iter().map(|(_, n)| base_value(n)).collect();
    // Body bytes of an element declared after the header's vertex element are not checked.
    let mut f = std::fs::File::create(&path).unwrap();
    write!(
        f,
        "ply\nformat binary_little_endian 1.0\nelement vertex 1\n"
    )
    .unwrap();
    for (t, n) in &props {
        writeln!(f, "property {t} {n}").unwrap();
    }
    write!(
        f,
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
    )
    .unwrap();
    for v in &row {
        f.write_all(&(*v as f32).to_le_bytes()).unwrap();
    }
    f.write_all(&[3, 0, 0, 0, 0, 1, 0, 0, 0, 2, 0, 0, 0])
        .unwrap();
    drop(f);
    assert_eq!(read_gaussians(&path, true).unwrap().len(), 1);
}

/// Asserts the error names the file and mentions `word`.
fn assert_err(path: &Path, word: &str) {
    let e = read_gaussians(path, true)
        .expect_err("should fail")
        .to_string();
    let file = path.file_name().unwrap().to_str().unwrap();
    assert!(e.contains(file), "{e:?} lacks {file}");
    assert!(e.to_lowercase().contains(word), "{e:?} lacks {word:?}");
}

#[test]
fn truncated_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.ply");
    write_ply(&path, &random_raw(10, 1, 3)).unwrap();
    let len = std::fs::metadata(&path).unwrap().len();
    let f = std::fs::OpenOptions::new().write(true).open(&path).unwrap();
    f.set_len(len - 5).unwrap();
    assert_err(&path, "truncated");
    let e = read_gaussians(&path, true).unwrap_err().to_string();
    assert!(e.contains("10 vertices"), "{e}");
}

#[test]
fn trailing_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("tb.ply");
    let props = base_props();
    let row: Vec<f64> = props.iter().map(|(_, n)| base_value(n)).collect();
    write_custom(&path, "binary_little_endian", &props, &[row], &[0u8; 3]);
    assert_err(&path, "trailing");
}

#[test]
fn wrong_magic() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.ply");
    std::fs::write(&path, b"plx\nformat binary_little_endian 1.0\nend_header\n").unwrap();
    assert_err(&path, "magic");
    let bin = dir.path().join("bin.ply");
    std::fs::write(&bin, [0u8, 159, 146, 150, 255, 0, 1]).unwrap();
    assert_err(&bin, "magic");
    let empty = dir.path().join("empty.ply");
    std::fs::write(&empty, b"").unwrap();
    assert_err(&empty, "magic");
}

#[test]
fn no_end_header() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("h.ply");
    std::fs::write(
        &path,
        b"ply\nformat binary_little_endian 1.0\nelement vertex 1\n",
    )
    .unwrap();
    assert_err(&path, "end_header");
}

#[test]
fn ascii_and_big_endian_rejected() {
    let dir = tempfile::tempdir().unwrap();
    for (fmt, file) in [("ascii", "a.ply"), ("binary_big_endian", "be.ply")] {
        let path = dir.path().join(file);
        let props = base_props();
        std::fs::write(
            &path,
            format!(
                "ply\nformat {fmt} 1.0\nelement vertex 0\n{}end_header\n",
                props
                    .iter()
                    .map(|(t, n)| format!("property {t} {n}\n"))
                    .collect::<String>()
            ),
        )
        .unwrap();
        assert_err(&path, fmt);
        assert_err(&path, "binary_little_endian");
    }
}

#[test]
fn missing_property() {
    let dir = tempfile::tempdir().unwrap();
    let path = simple(dir.path(), "mp.ply", |p, r| {
        let i = p.iter().position(|(_, n)| n == "scale_1").unwrap();
        p.remove(i);
        r.remove(i);
    });
    assert_err(&path, "missing");
    assert_err(&path, "scale_1");
}

#[test]
fn bad_f_rest_count() {
    let dir = tempfile::tempdir().unwrap();
    let path = simple(dir.path(), "fr.ply", |p, r| {
        for i in 0..5 {
            p.push(("float", format!("f_rest_{i}")));
            r.push(0.0);
        }
    });
    assert_err(&path, "f_rest");
}

#[test]
fn list_property_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("l.ply");
    std::fs::write(
        &path,
        "ply\nformat binary_little_endian 1.0\nelement vertex 0\nproperty float x\n\
         property list uchar int idx\nend_header\n",
    )
    .unwrap();
    assert_err(&path, "list");
}

#[test]
fn duplicate_property_rejected() {
    let dir = tempfile::tempdir().unwrap();
    let path = simple(dir.path(), "d.ply", |p, r| {
        p.push(("float", "x".into()));
        r.push(0.0);
    });
    assert_err(&path, "duplicate");
}

#[test]
fn nan_value() {
    let dir = tempfile::tempdir().unwrap();
    let path = simple(dir.path(), "nan.ply", |p, r| {
        let i = p.iter().position(|(_, n)| n == "opacity").unwrap();
        r[i] = f64::NAN;
    });
    assert_err(&path, "non-finite");
    assert_err(&path, "opacity");
    assert_err(&path, "vertex 0");
}

#[test]
fn exp_overflow() {
    let dir = tempfile::tempdir().unwrap();
    let path = simple(dir.path(), "big.ply", |p, r| {
        let i = p.iter().position(|(_, n)| n == "scale_2").unwrap();
        r[i] = 200.0;
    });
    assert_err(&path, "overflow");
}

#[test]
fn zero_quaternion() {
    let dir = tempfile::tempdir().unwrap();
    let path = simple(dir.path(), "q.ply", |p, r| {
        let i = p.iter().position(|(_, n)| n == "rot_0").unwrap();
        r[i] = 0.0;
    });
    assert_err(&path, "zero quaternion");
    assert_err(&path, "vertex 0");
}

#[test]
fn write_rejects_inconsistent_lengths() {
    let dir = tempfile::tempdir().unwrap();
    let mut raw = random_raw(3, 1, 1);
    raw.sh.pop();
    let e = write_ply(&dir.path().join("w.ply"), &raw)
        .unwrap_err()
        .to_string();
    assert!(e.contains("w.ply") && e.contains("SH"), "{e}");
}

#[test]
fn from_activated_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.ply");
    write_ply(&path, &random_raw(20, 2, 9)).unwrap();
    let g = read_gaussians(&path, true).unwrap();
    let path2 = dir.path().join("b.ply");
    write_ply(&path2, &RawGaussians::from_activated(&g)).unwrap();
    let g2 = read_gaussians(&path2, true).unwrap();
    for (a, b) in g.opacities.iter().zip(&g2.opacities) {
        assert!((a - b).abs() < 1e-5);
    }
    for (a, b) in g.scales.iter().flatten().zip(g2.scales.iter().flatten()) {
        assert!((a - b).abs() <= 1e-5 * a);
    }
    assert_eq!(g.sh, g2.sh);
}

#[test]
fn find_point_cloud_prefers_root_then_highest_iteration() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let e = find_point_cloud(root).unwrap_err().to_string();
    assert!(
        e.contains("point_cloud.ply") && e.contains("iteration_"),
        "{e}"
    );
    for n in [7000, 30000, 500] {
        let d = root.join(format!("point_cloud/iteration_{n}"));
        std::fs::create_dir_all(&d).unwrap();
        std::fs::write(d.join("point_cloud.ply"), b"").unwrap();
    }
    // Highest iteration without a file does not count.
    std::fs::create_dir_all(root.join("point_cloud/iteration_99999")).unwrap();
    std::fs::create_dir_all(root.join("point_cloud/iteration_x")).unwrap();
    assert_eq!(
        find_point_cloud(root).unwrap(),
        root.join("point_cloud/iteration_30000/point_cloud.ply")
    );
    std::fs::write(root.join("point_cloud.ply"), b"").unwrap();
    assert_eq!(
        find_point_cloud(root).unwrap(),
        root.join("point_cloud.ply")
    );
}
