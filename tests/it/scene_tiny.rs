//! A new user's run on `../shared/testdata/scene_tiny` (written by an independent tool): the CLI
//! distills it, and `select --embedding` returns the ground-truth objects. Outputs go to a temp
//! dir; the shared copy is only read.

use crate::common;

use std::process::Command;

fn lightsplat(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_lightsplat"))
        .args(args)
        .output()
        .expect("run lightsplat")
}

#[test]
fn distill_then_select_finds_the_right_objects() {
    let Some(scene) = common::scene_tiny() else {
        return;
    };
    let out = tempfile::tempdir().unwrap();
    let field = out.path().join("field");
    // The parameters of the testdata's cross-check (its Gaussians are sparser than a trained scene's).
    let o = lightsplat(&[
        "distill",
        scene.to_str().unwrap(),
        "--out",
        field.to_str().unwrap(),
        "--contrib",
        "0.04",
        "--noise",
        "50",
        "--iou",
        "0.35",
        "--feat",
        "0.8",
        "--json",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let c = &report["counts"];
    // Depend only on the rasterizer and thresholds: the independent implementation's numbers.
    assert_eq!(c["views"], 16);
    assert_eq!(c["masks_in_tables"], 252);
    assert_eq!(c["masks_visible"], 243);
    assert_eq!(c["masks_kept"], 202);
    // Clustering and assignment: within 3% of the independent implementation (117, 15 666).
    let near = |v: &serde_json::Value, want: f64| (v.as_f64().unwrap() - want).abs() <= 0.03 * want;
    assert!(near(&c["clusters"], 117.0), "{c}");
    assert!(near(&c["gaussians_assigned"], 15666.0), "{c}");

    let (_, objects) =
        lightsplat_core::npy::read_i32(&scene.join("gt/gaussian_object.npy")).unwrap();
    let queries: serde_json::Value =
        serde_json::from_slice(&std::fs::read(scene.join("gt/queries.json")).unwrap()).unwrap();
    let mut right = 0;
    let queries = queries.as_array().unwrap();
    for q in queries {
        let emb = out.path().join("q.json");
        std::fs::write(&emb, q["embedding"].to_string()).unwrap();
        let o = lightsplat(&[
            "select",
            field.to_str().unwrap(),
            "--embedding",
            emb.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let sel: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        let gt: Vec<i64> = q["gt_objects"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_i64().unwrap())
            .collect();
        let idx = sel["indices"].as_array().unwrap();
        assert_eq!(sel["count"].as_u64().unwrap() as usize, idx.len());
        let hits = idx
            .iter()
            .filter(|i| gt.contains(&(objects[i.as_u64().unwrap() as usize] as i64)))
            .count();
        if !idx.is_empty() && hits * 2 > idx.len() {
            right += 1;
        } else {
            eprintln!(
                "query {:?}: {hits}/{} selected Gaussians on its objects",
                q["text"],
                idx.len()
            );
        }
    }
    // Most queries select mostly their own objects (the rest pick a confusable neighbour).
    assert!(
        right * 10 >= queries.len() * 7,
        "{right}/{} queries right",
        queries.len()
    );

    // Indices format, and a dimension mismatch is a clear error.
    let emb = out.path().join("q.json");
    let o = lightsplat(&[
        "select",
        field.to_str().unwrap(),
        "--embedding",
        emb.to_str().unwrap(),
        "--format",
        "indices",
    ]);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.split_whitespace().all(|t| t.parse::<u32>().is_ok()));
    std::fs::write(&emb, "[1.0, 2.0, 3.0]").unwrap();
    let o = lightsplat(&[
        "select",
        field.to_str().unwrap(),
        "--embedding",
        emb.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("512") && err.contains('3'), "{err}");

    // Render a mask from a held-out camera, for the first query well visible there.
    let (qi, gt) = (0..queries.len())
        .map(|i| {
            (
                i,
                lightsplat_core::image::read_binary_png(
                    &scene.join(format!("gt/test_masks/test_001/{i:03}.png")),
                )
                .unwrap()
                .2,
            )
        })
        .find(|(_, m)| m.iter().filter(|&&b| b).count() > 300)
        .expect("a query visible in test_001");
    let q0 = out.path().join("q0.json");
    std::fs::write(&q0, queries[qi]["embedding"].to_string()).unwrap();
    let png = out.path().join("mask.png");
    let o = lightsplat(&[
        "render",
        field.to_str().unwrap(),
        scene.to_str().unwrap(),
        "--embedding",
        q0.to_str().unwrap(),
        "--camera",
        "test_001",
        "--cameras",
        scene.join("gt/test_cameras.json").to_str().unwrap(),
        "--threshold",
        "0.7",
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (w, h, mask) = lightsplat_core::image::read_binary_png(&png).unwrap();
    assert_eq!((w, h), (160, 120));
    let inter = mask.iter().zip(&gt).filter(|(a, b)| **a && **b).count();
    let union = mask.iter().zip(&gt).filter(|(a, b)| **a || **b).count();
    assert!(
        inter as f64 > 0.5 * union as f64,
        "query {qi}: IoU {inter}/{union}"
    );
}
