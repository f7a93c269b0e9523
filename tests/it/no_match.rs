//! "No match" and the none class through the CLI, on a synthetic room in the test encoder's
//! own space (its features record the encoder, so the encoder answers it): a nonsense query is
//! answered "no match" (exit 3, `match: false`, nothing selected) unless `--always-select`;
//! `segment` into two of its classes leaves the rest of the room unlabelled.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn lightsplat(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lightsplat"))
        .args(args)
        .output()
        .expect("run lightsplat")
}

/// A synthetic room (seed 2) distilled with the refined method, or `None` (after a SKIP line)
/// without ONNX Runtime.
fn room(dir: &Path) -> Option<(PathBuf, PathBuf)> {
    let (scene, field) = (dir.join("room"), dir.join("room-field"));
    let probe = lightsplat(&["embed", "x"]);
    if !probe.status.success() {
        return lightsplat_testkit::skip_or_fail(
            "REQUIRE_ORT",
            "no match through the CLI",
            format_args!("{}", String::from_utf8_lossy(&probe.stderr)),
        );
    }
    let o = lightsplat(&["-q", "synth", scene.to_str()?, "--seed", "2", "--no-images"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = lightsplat(&[
        "-q",
        "distill",
        scene.to_str()?,
        "--out",
        field.to_str()?,
        "--noise",
        "50",
        "--method",
        "refined",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    Some((scene, field))
}

fn json(o: &Output) -> serde_json::Value {
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| {
        panic!(
            "{e}: {} / {}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        )
    })
}

#[test]
fn a_query_that_names_nothing_says_so_and_a_class_query_matches() {
    let dir = tempfile::tempdir().unwrap();
    let Some((scene, field)) = room(dir.path()) else {
        return;
    };
    let f = field.to_str().unwrap();
    let o = lightsplat(&[
        "select",
        f,
        "--text",
        "a purple elephant",
        "--mode",
        "multi",
    ]);
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert_eq!(o.status.code(), Some(3), "{err}");
    assert!(err.contains("no match: \"a purple elephant\""), "{err}");
    assert!(
        !err.contains("probably not the CLIP"),
        "no match is not blamed on the encoder: {err}"
    );
    let v = json(&o);
    assert_eq!(v["match"], false, "{v}");
    assert_eq!(v["count"], 0, "{v}");
    assert!(v["clusters"].as_array().unwrap().is_empty(), "{v}");
    let ratio = v["match_score"].as_f64().unwrap();
    assert!(
        ratio < f64::from(lightsplat_core::query::NO_MATCH_RATIO),
        "{v}"
    );
    assert!(v["best_score"].as_f64().is_some(), "{v}");

    // --always-select: the best guess, still said not to match.
    let o = lightsplat(&[
        "select",
        f,
        "--text",
        "a purple elephant",
        "--mode",
        "multi",
        "--always-select",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v = json(&o);
    assert_eq!(v["match"], false);
    assert!(v["count"].as_u64().unwrap() > 0, "{v}");

    // The room's own classes: most match (the rates over the benchmark are in docs/cli.md).
    let queries = lightsplat_bench::eval::read_queries(&scene.join("gt/queries.json")).unwrap();
    let mut matched = Vec::new();
    for q in &queries {
        let o = lightsplat(&["-q", "select", f, "--text", &q.text, "--mode", "multi"]);
        let v = json(&o);
        assert_eq!(
            o.status.code(),
            Some(if v["match"] == true { 0 } else { 3 })
        );
        if v["match"] == true {
            assert!(v["count"].as_u64().unwrap() > 0, "{}: {v}", q.text);
            matched.push(q.text.clone());
        }
    }
    assert!(
        matched.len() * 10 >= queries.len() * 6,
        "only {matched:?} of {} class queries match",
        queries.len()
    );

    // A render of a query that matches nothing is an empty mask, and says so.
    let png = dir.path().join("elephant.png");
    let o = lightsplat(&[
        "render",
        f,
        scene.to_str().unwrap(),
        "--text",
        "a purple elephant",
        "--camera",
        "frame_00001",
        "--scale",
        "0.25",
        "--out",
        png.to_str().unwrap(),
    ]);
    assert_eq!(
        o.status.code(),
        Some(3),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(png.exists());
}

/// The share of `labels` (u16 per Gaussian) that are set, and of those, the share on objects
/// of the classes `names` (index = label).
fn label_quality(labels: &[u16], object_class: &[Option<String>], names: &[&str]) -> (f64, f64) {
    let set: Vec<usize> = (0..labels.len())
        .filter(|&i| labels[i] != u16::MAX)
        .collect();
    let right = set
        .iter()
        .filter(|&&i| object_class[i].as_deref() == Some(names[labels[i] as usize]))
        .count();
    (
        set.len() as f64 / labels.len() as f64,
        right as f64 / set.len().max(1) as f64,
    )
}

#[test]
fn segmenting_into_two_classes_labels_those_objects_and_not_the_room() {
    let dir = tempfile::tempdir().unwrap();
    let Some((scene, field)) = room(dir.path()) else {
        return;
    };
    let truth = lightsplat_bench::eval::read_truth(&scene).unwrap().unwrap();
    let objects: serde_json::Value =
        serde_json::from_slice(&std::fs::read(scene.join("gt/objects.json")).unwrap()).unwrap();
    let class_of: Vec<String> = objects["objects"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| o["class"].as_str().unwrap().to_string())
        .collect();
    let object_class: Vec<Option<String>> = truth
        .gaussian_object
        .iter()
        .map(|&o| usize::try_from(o).ok().map(|o| class_of[o].clone()))
        .collect();
    // The two classes of the room that match best as queries (on this small room the one
    // chair is seen too little to stand out: the test wants two classes that are there).
    let queries = lightsplat_bench::eval::read_queries(&scene.join("gt/queries.json")).unwrap();
    let mut scored: Vec<(f64, String)> = queries
        .iter()
        .map(|q| {
            let o = lightsplat(&["-q", "select", field.to_str().unwrap(), "--text", &q.text]);
            (
                json(&o)["match_score"].as_f64().unwrap_or(0.0),
                q.text.clone(),
            )
        })
        .collect();
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    let names = [scored[0].1.as_str(), scored[1].1.as_str()];
    let list = format!("{},{}", names[0], names[1]);
    let segment = |extra: &[&str]| {
        let out = dir.path().join(format!("labels{}.npy", extra.len()));
        let mut args = vec![
            "-q",
            "segment",
            field.to_str().unwrap(),
            "--classes",
            &list,
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend(extra);
        let o = lightsplat(&args);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        // A version-1 .npy: magic (6) + version (2) + header length (2) + header, then the
        // little-endian u16 labels.
        let bytes = std::fs::read(&out).unwrap();
        let header = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
        assert!(String::from_utf8_lossy(&bytes[10..10 + header]).contains("'<u2'"));
        bytes[10 + header..]
            .chunks_exact(2)
            .map(|b| u16::from_le_bytes([b[0], b[1]]))
            .collect::<Vec<u16>>()
    };
    let judged = segment(&[]);
    let all = segment(&["--label-all"]);
    let (share_judged, precision_judged) = label_quality(&judged, &object_class, &names);
    let (share_all, precision_all) = label_quality(&all, &object_class, &names);
    eprintln!(
        "{list}: labelled {:.1} % at precision {precision_judged:.2}; with --label-all \
         {:.1} % at {precision_all:.2}",
        100.0 * share_judged,
        100.0 * share_all
    );
    assert!(
        share_judged < share_all / 2.0,
        "the room is not all chairs and tables"
    );
    assert!(
        precision_judged > precision_all + 0.2 && precision_judged >= 0.6,
        "what is labelled is mostly chairs and tables: {precision_judged:.2} (all: {precision_all:.2})"
    );
    // A kept label is the plain one.
    for (j, a) in judged.iter().zip(&all) {
        assert!(*j == u16::MAX || j == a);
    }

    // The labelled PLY names its labels, in its header and in its field's meta.json.
    let out = dir.path().join("labelled.ply");
    let o = lightsplat(&[
        "-q",
        "export",
        field.to_str().unwrap(),
        scene.to_str().unwrap(),
        "--as",
        "labels",
        "--classes",
        &list,
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let bytes = std::fs::read(&out).unwrap();
    let head = String::from_utf8_lossy(&bytes[..4096.min(bytes.len())]).to_string();
    for (k, name) in names.iter().enumerate() {
        assert!(
            head.contains(&format!("\ncomment lightsplat label {k} {name}\n")),
            "{head}"
        );
    }
    let meta: serde_json::Value = serde_json::from_slice(
        &std::fs::read(dir.path().join("labelled.field/meta.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(meta["label_classes"], serde_json::json!(names), "{meta}");
}
