use std::path::Path;

use super::*;
use crate::scene::cameras::write_cameras_json;
use crate::scene::colmap::write_colmap_binary;
use crate::scene::language::write_language_features;
use crate::scene::ply::{write_ply, RawGaussians};
use crate::scene::test_util::{random_cameras, scene_tiny};

#[test]
fn opens_scene_tiny() {
    let Some(root) = scene_tiny() else { return };
    let s = SceneSource::open(&root).unwrap();
    assert_eq!(s.views.len(), 16);
    assert_eq!(s.feature_dim, 512);
    assert_eq!(s.report.camera_source, "cameras.json");
    assert!(s.report.skipped_without_features.is_empty());
    assert!(
        s.report
            .summary()
            .starts_with("16 views joined from cameras.json"),
        "{}",
        s.report.summary()
    );
    assert!(s.views.windows(2).all(|w| w[0].name < w[1].name));
    let mut level3_masks = 0;
    let mut visible = 0;
    for v in &s.views {
        let l = v.load(3).unwrap();
        let k = l.feature_rows.len();
        assert_eq!(l.features.len(), k * 512);
        assert_eq!(l.mask_ids.len(), (v.mask_width * v.mask_height) as usize);
        assert!(l.mask_ids.iter().all(|&i| i >= -1 && (i as i64) < k as i64));
        assert!(l.masks_visible <= k);
        level3_masks += k;
        visible += l.masks_visible;
    }
    // The testdata README: 252 level-3 masks in the tables, 243 visible in the maps.
    println!("scene_tiny level 3: {level3_masks} masks, {visible} visible");
    assert_eq!((level3_masks, visible), (252, 243));
    let files = s.input_files();
    assert_eq!(files.len(), 1 + 1 + 32);
    assert!(files.iter().any(|(p, b)| p == "point_cloud.ply" && *b > 0));
    assert!(files
        .iter()
        .any(|(p, _)| p == "language_features/frame_00001_s.npy"));
    assert!(s.load_gaussians(false).unwrap().len() > 20_000);
}

/// A scene with cameras named `cams`, features for `feats` (dim `dim`), masks at `1/div` of the
/// image resolution.
struct Fixture {
    dir: tempfile::TempDir,
}

impl Fixture {
    fn new(cams: &[&str], feats: &[&str], dim: usize, div: u32) -> Fixture {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        let raw = RawGaussians {
            positions: vec![[0.0; 3]; 2],
            log_scales: vec![[0.0; 3]; 2],
            rotations_wxyz: vec![[1.0, 0.0, 0.0, 0.0]; 2],
            opacity_logits: vec![0.0; 2],
            sh_degree: 0,
            sh: vec![0.0; 6],
        };
        write_ply(&root.join("point_cloud.ply"), &raw).unwrap();
        let mut cameras = random_cameras(cams.len(), 4);
        for (c, n) in cameras.iter_mut().zip(cams) {
            c.name = n.to_string();
            (c.width, c.height) = (64, 48);
            (c.cx, c.cy) = (32.0, 24.0);
        }
        write_cameras_json(&root.join("cameras.json"), &cameras).unwrap();
        let f = Fixture { dir };
        for n in feats {
            f.features(n, dim, 64 / div, 48 / div, 0);
        }
        f
    }

    fn root(&self) -> &Path {
        self.dir.path()
    }

    /// Writes a view's features: 3 masks at level 3 (rows 0..3), `bad_id` (if > 0) written
    /// into the map.
    fn features(&self, name: &str, dim: usize, w: u32, h: u32, bad_id: i32) {
        let (w, h) = (w as usize, h as usize);
        let mut seg = vec![-1; 4 * h * w];
        for i in 0..h * w {
            seg[3 * h * w + i] = (i % 4) as i32 - 1;
        }
        if bad_id > 0 {
            seg[3 * h * w] = bad_id;
        }
        let feats: Vec<f32> = (0..3 * dim).map(|i| i as f32).collect();
        write_language_features(
            &self.root().join("language_features"),
            name,
            &seg,
            h,
            w,
            &feats,
            dim,
        )
        .unwrap();
    }

    fn open_err(&self) -> String {
        SceneSource::open(self.root()).unwrap_err().to_string()
    }
}

#[test]
fn joins_and_loads() {
    let f = Fixture::new(&["b", "a"], &["a", "b"], 6, 1);
    let s = SceneSource::open(f.root()).unwrap();
    assert_eq!(s.report.joined, vec!["a", "b"]);
    assert_eq!(s.feature_dim, 6);
    let v = s.views[0].load(3).unwrap();
    assert_eq!(v.feature_rows, vec![0, 1, 2]);
    assert_eq!(v.masks_visible, 3);
    assert_eq!(v.camera, s.views[0].camera);
    assert_eq!(v.features.len(), 18);
    let e = s.views[0].load(4).unwrap_err().to_string();
    assert!(e.contains("level 4") && e.contains("a"), "{e}");
    assert_eq!(s.input_files().len(), 1 + 1 + 4);
}

#[test]
fn features_without_camera_is_error_listing_names() {
    let f = Fixture::new(&["a"], &["a", "zz", "yy"], 6, 1);
    let e = f.open_err();
    assert!(
        e.contains("without a camera") && e.contains("yy, zz"),
        "{e}"
    );
}

#[test]
fn camera_without_features_is_skipped_and_reported() {
    let f = Fixture::new(&["a", "b", "c"], &["b"], 6, 1);
    let s = SceneSource::open(f.root()).unwrap();
    assert_eq!(s.report.joined, vec!["b"]);
    assert_eq!(s.report.skipped_without_features, vec!["a", "c"]);
    let line = s.report.summary();
    assert_eq!(
        line,
        "1 view joined from cameras.json; 2 cameras without language features skipped: a, c"
    );
}

#[test]
fn mismatched_dim_is_error_naming_views() {
    let f = Fixture::new(&["a", "b", "c"], &["a", "b"], 6, 1);
    f.features("c", 5, 64, 48, 0);
    let e = f.open_err();
    assert!(e.contains("D=5 in c") && e.contains("D=6 in a, b"), "{e}");
}

#[test]
fn unpaired_files_are_error() {
    let f = Fixture::new(&["a", "b"], &["a", "b"], 6, 1);
    std::fs::remove_file(f.root().join("language_features/b_f.npy")).unwrap();
    let e = f.open_err();
    assert!(e.contains("_s.npy without _f.npy: b"), "{e}");
}

#[test]
fn mask_id_outside_table_fails_on_load() {
    let f = Fixture::new(&["a"], &[], 6, 1);
    f.features("a", 6, 64, 48, 3);
    let s = SceneSource::open(f.root()).unwrap();
    let e = s.views[0].load(3).unwrap_err().to_string();
    assert!(
        e.contains("a_s.npy") && e.contains("id 3") && e.contains("level 3"),
        "{e}"
    );
}

#[test]
fn duplicate_camera_names_are_error() {
    let f = Fixture::new(&["a", "a"], &["a"], 6, 1);
    let e = f.open_err();
    assert!(e.contains("cameras.json") && e.contains("duplicate"), "{e}");
}

#[test]
fn half_resolution_masks_scale_the_camera() {
    let f = Fixture::new(&["a"], &["a"], 6, 2);
    let s = SceneSource::open(f.root()).unwrap();
    assert!(s.report.warnings.is_empty(), "{:?}", s.report.warnings);
    let v = &s.views[0];
    assert_eq!((v.mask_width, v.mask_height), (32, 24));
    let l = v.load(3).unwrap();
    assert_eq!((l.camera.width, l.camera.height), (32, 24));
    assert!((l.camera.fx - v.camera.fx / 2.0).abs() < 1e-12);
    assert!((l.camera.cx - v.camera.cx / 2.0).abs() < 1e-12);
    assert_eq!(l.camera.rotation, v.camera.rotation);
}

#[test]
fn aspect_ratio_change_is_warned() {
    let f = Fixture::new(&["a"], &[], 6, 1);
    f.features("a", 6, 64, 40, 0);
    let s = SceneSource::open(f.root()).unwrap();
    assert_eq!(s.report.warnings.len(), 1, "{:?}", s.report.warnings);
    assert!(s.report.summary().ends_with("; 1 warning"));
}

#[test]
fn zero_views_is_error() {
    let f = Fixture::new(&["a"], &[], 6, 1);
    std::fs::create_dir_all(f.root().join("language_features")).unwrap();
    assert!(f.open_err().contains("no view"));
    std::fs::remove_dir(f.root().join("language_features")).unwrap();
    assert!(f.open_err().contains("language_features"));
}

#[test]
fn colmap_fallback_and_missing_cameras() {
    let f = Fixture::new(&["a"], &["a"], 6, 1);
    let cams = crate::scene::cameras::read_cameras_json(&f.root().join("cameras.json")).unwrap();
    std::fs::remove_file(f.root().join("cameras.json")).unwrap();
    assert!(f.open_err().contains("no cameras"));
    write_colmap_binary(&f.root().join("sparse/0"), &cams).unwrap();
    let s = SceneSource::open(f.root()).unwrap();
    assert_eq!(s.report.camera_source, "sparse/0 (COLMAP binary)");
    let names: Vec<String> = s.input_files().into_iter().map(|(p, _)| p).collect();
    assert!(
        names.contains(&"sparse/0/cameras.bin".to_string()),
        "{names:?}"
    );
    assert!(names.contains(&"sparse/0/images.bin".to_string()));
}
