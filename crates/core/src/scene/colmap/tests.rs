use std::path::Path;

use super::*;
use crate::scene::cameras::read_cameras_json;
use crate::scene::test_util::{pose_diff, random_cameras, scene_tiny};

fn assert_same(a: &[Camera], b: &[Camera], tol: f64) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        assert_eq!((&x.name, x.width, x.height), (&y.name, y.width, y.height));
        for (p, q) in [(x.fx, y.fx), (x.fy, y.fy), (x.cx, y.cx), (x.cy, y.cy)] {
            assert!((p - q).abs() <= tol, "{p} vs {q}");
        }
        assert!(
            pose_diff(x, y) <= tol,
            "{} differs by {}",
            x.name,
            pose_diff(x, y)
        );
    }
}

#[test]
fn binary_and_text_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let mut cams = random_cameras(20, 11);
    cams[3].cx += 1.25; // COLMAP can store an off-centre principal point
    write_colmap_binary(&dir.path().join("bin"), &cams).unwrap();
    write_colmap_text(&dir.path().join("txt"), &cams).unwrap();
    let (b, wb) = read_colmap(&dir.path().join("bin")).unwrap();
    let (t, wt) = read_colmap(&dir.path().join("txt")).unwrap();
    assert!(wb.is_empty() && wt.is_empty());
    assert_same(&cams, &b, 1e-9);
    assert_same(&b, &t, 1e-9);
}

#[test]
fn binary_preferred_over_text() {
    let dir = tempfile::tempdir().unwrap();
    write_colmap_text(dir.path(), &random_cameras(2, 1)).unwrap();
    write_colmap_binary(dir.path(), &random_cameras(3, 2)).unwrap();
    assert!(find_colmap_files(dir.path()).unwrap().binary);
    assert_eq!(read_colmap(dir.path()).unwrap().0.len(), 3);
}

#[test]
fn quaternion_round_trip() {
    for c in random_cameras(50, 3) {
        let q = quaternion_from_rotation(&c.rotation);
        let r = rotation_from_quaternion(q).unwrap();
        let d = r
            .iter()
            .flatten()
            .zip(c.rotation.iter().flatten())
            .map(|(a, b)| (a - b).abs());
        assert!(d.fold(0.0, f64::max) < 1e-12);
    }
    // 180° turns exercise the non-trace branches.
    for r in [
        [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
        [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]],
        [[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 1.0]],
    ] {
        assert_eq!(
            rotation_from_quaternion(quaternion_from_rotation(&r)).unwrap(),
            r
        );
    }
    assert!(rotation_from_quaternion([0.0; 4]).is_none());
}

#[test]
fn scene_tiny_text_matches_cameras_json() {
    let Some(root) = scene_tiny() else { return };
    let (colmap, warnings) = read_colmap(&root.join("sparse/0")).unwrap();
    assert!(warnings.is_empty());
    let json = read_cameras_json(&root.join("cameras.json")).unwrap();
    assert_eq!(colmap.len(), json.len());
    for c in &colmap {
        let j = json.iter().find(|j| j.name == c.name).expect("same names");
        assert!(pose_diff(c, j) < 1e-6, "{}: {}", c.name, pose_diff(c, j));
        assert!((c.fx - j.fx).abs() < 1e-6 && (c.cx - j.cx).abs() < 1e-6);
    }
}

fn write(dir: &Path, cameras: &str, images: &str) {
    std::fs::write(dir.join("cameras.txt"), cameras).unwrap();
    std::fs::write(dir.join("images.txt"), images).unwrap();
}

const IMG: &str =
    "# c\n1 1 0 0 0 0 0 1 1 a.png\n\n2 1 0 0 0 0 0 1 1 sub dir/b c.jpg\n1 2 3 4 5 6\n";

#[test]
fn text_comments_blank_points_and_names_with_spaces() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), "# x\n\n1 SIMPLE_PINHOLE 10 8 20 5 4\n", IMG);
    let (cams, _) = read_colmap(dir.path()).unwrap();
    assert_eq!(
        cams.iter().map(|c| c.name.as_str()).collect::<Vec<_>>(),
        ["a", "b c"]
    );
    assert_eq!((cams[0].fx, cams[0].fy, cams[0].cx), (20.0, 20.0, 5.0));
}

#[test]
fn simple_radial_warns() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), "1 SIMPLE_RADIAL 10 8 20 5 4 0.01\n", IMG);
    let (_, w) = read_colmap(dir.path()).unwrap();
    assert_eq!(w.len(), 1);
    assert!(w[0].contains("SIMPLE_RADIAL"), "{w:?}");
}

fn text_err(cameras: &str, images: &str, words: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), cameras, images);
    let e = read_colmap(dir.path()).unwrap_err().to_string();
    for w in words {
        assert!(e.contains(w), "{e:?} lacks {w:?}");
    }
}

#[test]
fn text_errors() {
    text_err(
        "7 OPENCV 10 8 20 20 5 4 0 0 0 0\n",
        IMG,
        &["cameras.txt", "OPENCV", "camera 7"],
    );
    text_err(
        "1 PINHOLE 10 8 0 20 5 4\n",
        IMG,
        &["cameras.txt", "focal", "camera 1"],
    );
    text_err(
        "1 PINHOLE 10 8 20 5 4\n",
        IMG,
        &["cameras.txt", "PINHOLE with 3"],
    );
    text_err(
        "2 PINHOLE 10 8 20 20 5 4\n",
        IMG,
        &["images.txt", "unknown camera id 1"],
    );
    text_err(
        "1 PINHOLE 10 8 nan 20 5 4\n",
        IMG,
        &["cameras.txt", "non-finite"],
    );
    let dup = "1 1 0 0 0 0 0 1 1 a.png\n\n2 1 0 0 0 0 0 1 1 x/a.jpg\n";
    text_err(
        "1 PINHOLE 10 8 20 20 5 4\n",
        dup,
        &["images.txt", "duplicate", "a"],
    );
    let zero_q = "1 0 0 0 0 0 0 1 1 a.png\n\n";
    text_err(
        "1 PINHOLE 10 8 20 20 5 4\n",
        zero_q,
        &["images.txt", "quaternion"],
    );
    let short = "1 1 0 0 0 0 0 1 a.png\n";
    text_err(
        "1 PINHOLE 10 8 20 20 5 4\n",
        short,
        &["images.txt", "line 1"],
    );
    let bad_t = "1 1 0 0 0 0 inf 1 1 a.png\n";
    text_err(
        "1 PINHOLE 10 8 20 20 5 4\n",
        bad_t,
        &["images.txt", "non-finite"],
    );
}

#[test]
fn missing_model() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("cameras.bin"), b"").unwrap();
    let e = read_colmap(dir.path()).unwrap_err().to_string();
    assert!(e.contains("cameras.bin") && e.contains("images.txt"), "{e}");
}

#[test]
fn binary_truncated_and_corrupt() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write_colmap_binary(d, &random_cameras(4, 8)).unwrap();
    let images = std::fs::read(d.join("images.bin")).unwrap();
    let cameras = std::fs::read(d.join("cameras.bin")).unwrap();

    let check = |file: &str, bytes: &[u8], word: &str| {
        std::fs::write(d.join(file), bytes).unwrap();
        let e = read_colmap(d).unwrap_err().to_string();
        assert!(
            e.contains(file) && e.contains(word),
            "{e:?} lacks {file}/{word}"
        );
        std::fs::write(d.join("images.bin"), &images).unwrap();
        std::fs::write(d.join("cameras.bin"), &cameras).unwrap();
    };
    check("images.bin", &images[..images.len() - 3], "truncated");
    check("cameras.bin", &cameras[..cameras.len() - 1], "truncated");
    // A huge count must be refused without allocating.
    let mut huge = images.clone();
    huge[..8].copy_from_slice(&u64::MAX.to_le_bytes());
    check("images.bin", &huge, "truncated");
    // A huge n_points2D in the last image (its last 8 bytes).
    let mut pts = images.clone();
    let n = pts.len();
    pts[n - 8..].copy_from_slice(&(1u64 << 60).to_le_bytes());
    check("images.bin", &pts, "truncated");
    // A name without NUL terminator.
    let mut nonul = images.clone();
    nonul.truncate(n - 9);
    check("images.bin", &nonul, "NUL");
    let mut trailing = images.clone();
    trailing.push(0);
    check("images.bin", &trailing, "trailing");
    // Model 4 = OPENCV.
    let mut model = cameras.clone();
    model[12..16].copy_from_slice(&4i32.to_le_bytes());
    check("cameras.bin", &model, "OPENCV");
    std::fs::write(d.join("cameras.bin"), &cameras[..4]).unwrap();
    assert!(read_colmap(d)
        .unwrap_err()
        .to_string()
        .contains("truncated"));
}
