use super::*;
use crate::scene::test_util::{pose_diff, random_cameras, scene_tiny};

fn write_json(dir: &std::path::Path, file: &str, v: serde_json::Value) -> std::path::PathBuf {
    let p = dir.join(file);
    std::fs::write(&p, v.to_string()).unwrap();
    p
}

fn one(name: &str, fx: f64) -> serde_json::Value {
    serde_json::json!({
        "id": 0, "img_name": name, "width": 100, "height": 80,
        "position": [1.0, 2.0, 3.0],
        "rotation": [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]],
        "fx": fx, "fy": 90.0
    })
}

#[test]
fn converts_camera_to_world() {
    let dir = tempfile::tempdir().unwrap();
    let p = write_json(
        dir.path(),
        "cameras.json",
        serde_json::json!([one("images/a.jpg", 100.0)]),
    );
    let c = &read_cameras_json(&p).unwrap()[0];
    assert_eq!(c.name, "a");
    assert_eq!((c.cx, c.cy), (50.0, 40.0));
    assert_eq!(
        c.rotation,
        [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]
    );
    // The stored position is the camera centre.
    assert_eq!(c.centre(), [1.0, 2.0, 3.0]);
}

#[test]
fn round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("cameras.json");
    let cams = random_cameras(12, 5);
    write_cameras_json(&p, &cams).unwrap();
    let back = read_cameras_json(&p).unwrap();
    assert_eq!(back.len(), cams.len());
    for (a, b) in cams.iter().zip(&back) {
        assert_eq!((&a.name, a.width, a.height), (&b.name, b.width, b.height));
        // serde_json's default float parser may be off by one ulp.
        assert!((a.fx - b.fx).abs() < 1e-12 * a.fx && (a.fy - b.fy).abs() < 1e-12 * a.fy);
        assert!(pose_diff(a, b) < 1e-12);
    }
}

#[test]
fn writer_refuses_off_centre_principal_point() {
    let dir = tempfile::tempdir().unwrap();
    let mut cams = random_cameras(1, 1);
    cams[0].cx += 3.0;
    let e = write_cameras_json(&dir.path().join("c.json"), &cams)
        .unwrap_err()
        .to_string();
    assert!(e.contains("principal point"), "{e}");
}

#[test]
fn reads_scene_tiny() {
    let Some(root) = scene_tiny() else { return };
    let cams = read_cameras_json(&root.join("cameras.json")).unwrap();
    assert_eq!(cams.len(), 16);
    assert_eq!(cams[0].name, "frame_00001");
    let test = read_cameras_json(&root.join("gt/test_cameras.json")).unwrap();
    assert!(!test.is_empty());
}

fn expect_err(v: serde_json::Value, words: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let p = write_json(dir.path(), "bad_cams.json", v);
    let e = read_cameras_json(&p).unwrap_err().to_string();
    assert!(e.contains("bad_cams.json"), "{e}");
    for w in words {
        assert!(e.contains(w), "{e:?} lacks {w:?}");
    }
}

#[test]
fn zero_focal() {
    expect_err(
        serde_json::json!([one("a", 100.0), one("b", 0.0)]),
        &["focal", "\"b\""],
    );
}

#[test]
fn not_orthonormal() {
    let mut c = one("a", 100.0);
    c["rotation"][0][0] = serde_json::json!(1.01);
    expect_err(serde_json::json!([c]), &["orthonormal", "\"a\""]);
    let mut m = one("m", 100.0);
    m["rotation"][0][0] = serde_json::json!(-1.0); // a reflection
    expect_err(serde_json::json!([m]), &["orthonormal"]);
}

#[test]
fn duplicate_names() {
    expect_err(
        serde_json::json!([one("a.png", 1.0), one("a.jpg", 1.0)]),
        &["duplicate", "a"],
    );
}

#[test]
fn zero_width_and_bad_json() {
    let mut c = one("a", 100.0);
    c["width"] = serde_json::json!(0);
    expect_err(serde_json::json!([c]), &["size"]);
    let mut c = one("a", 100.0);
    c["width"] = serde_json::json!(-5);
    expect_err(serde_json::json!([c]), &["cameras.json"]);
    expect_err(serde_json::json!({"not": "a list"}), &["cameras.json"]);
    let mut c = one("a", 100.0);
    c.as_object_mut().unwrap().remove("fy");
    expect_err(serde_json::json!([c]), &["fy"]);
}
