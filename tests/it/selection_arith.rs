//! Selection arithmetic (issue 31 item 5) through the built binary: `edit`/`export --select`
//! and the convenience flags against a brute-force count on the toy scene, and the server's
//! edit and export bodies (an expression, its kept record, its refusals) on the demo scene.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::{json, Value};

use lightsplat_bench::toy::{write_toy_scene, ToySpec};
use lightsplat_core::cancel::Cancel;
use lightsplat_core::field::Field;
use lightsplat_core::scene::ply::PlyStream;

use crate::server::{client, error_code, wait_status, Server};

fn lightsplat(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_lightsplat"))
        .args(args)
        .output()
        .expect("run lightsplat")
}

fn positions(ply: &Path) -> Vec<[f32; 3]> {
    PlyStream::open(ply)
        .unwrap()
        .positions(&Cancel::never())
        .unwrap()
}

fn gaussians(ply: &Path) -> usize {
    PlyStream::open(ply).unwrap().count()
}

fn d2(p: &[f32; 3], q: &[f32; 3]) -> f32 {
    (0..3).map(|k| (p[k] - q[k]).powi(2)).sum()
}

/// The toy scene's box and sphere: about its middle, so they cut the clusters.
fn middle(pos: &[[f32; 3]]) -> ([f32; 3], [f32; 3]) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in pos {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let c = [0, 1, 2].map(|k| (lo[k] + hi[k]) / 2.0);
    let half = [0, 1, 2].map(|k| (hi[k] - lo[k]) / 4.0);
    (c, half)
}

#[test]
fn cli_expressions_and_flags_select_what_brute_force_counts() {
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("scene");
    let spec = ToySpec {
        gaussians_per_object: 400,
        views: 8,
        ..ToySpec::default()
    };
    write_toy_scene(&scene, &spec).unwrap();
    let field_dir = dir.path().join("field");
    let (s, f) = (scene.to_str().unwrap(), field_dir.to_str().unwrap());
    let o = lightsplat(&[
        "-q",
        "distill",
        s,
        "--out",
        f,
        "--noise",
        "20",
        "--backend",
        "cpu",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (field, _) = Field::load(&field_dir).unwrap();
    let pos = positions(&scene.join("point_cloud.ply"));
    let n = pos.len();
    let (c, half) = middle(&pos);
    let (min, max) = (
        [0, 1, 2].map(|k| c[k] - half[k]),
        [0, 1, 2].map(|k| c[k] + half[k]),
    );
    let r = half[0].min(half[1]).min(half[2]) * 1.5;
    let in_box: Vec<bool> = pos
        .iter()
        .map(|p| (0..3).all(|k| min[k] <= p[k] && p[k] <= max[k]))
        .collect();
    let in_sphere: Vec<bool> = pos.iter().map(|p| d2(p, &c) <= r * r).collect();
    let in_clusters: Vec<bool> = field
        .cluster_ids
        .iter()
        .map(|&id| id == 0 || id == 1)
        .collect();
    let edit = |name: &str, selection: &[&str]| -> (Output, PathBuf) {
        let out = dir.path().join(name);
        let mut args = vec!["-q", "edit", f, s];
        args.extend_from_slice(selection);
        args.extend(["--op", "remove", "--out", out.to_str().unwrap()]);
        (lightsplat(&args), out)
    };
    let removed = |selection: &[&str], name: &str| -> (usize, Vec<u8>) {
        let (o, out) = edit(name, selection);
        assert!(
            o.status.success(),
            "{selection:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        (n - gaussians(&out), std::fs::read(&out).unwrap())
    };
    // ({0, 1} − box) ∪ sphere.
    let expr = json!({"union": [
        {"difference": [{"clusters": [0, 1]}, {"box": {"min": min, "max": max}}]},
        {"sphere": {"centre": c, "radius": r}}
    ]});
    let want = (0..n)
        .filter(|&i| (in_clusters[i] && !in_box[i]) || in_sphere[i])
        .count();
    let (got, _) = removed(&["--select", &expr.to_string()], "a.ply");
    assert_eq!(got, want);
    assert!(want > 0 && want < n);
    // The same from a file.
    let file = dir.path().join("expr.json");
    std::fs::write(&file, expr.to_string()).unwrap();
    let at = format!("@{}", file.display());
    assert_eq!(removed(&["--select", &at], "b.ply").0, want);
    // The flags: clusters ∩ box ∩ sphere, the same as the expression; the box and sphere about
    // the clusters' own middle, so they cut them.
    let chosen: Vec<[f32; 3]> = (0..n).filter(|&i| in_clusters[i]).map(|i| pos[i]).collect();
    let (cc, ch) = middle(&chosen);
    let (cmin, cmax) = (
        [0, 1, 2].map(|k| cc[k] - ch[k]),
        [0, 1, 2].map(|k| cc[k] + ch[k] * 1.5),
    );
    let cr = ch[0].max(ch[1]).max(ch[2]) * 1.5;
    let b = format!(
        "{},{},{},{},{},{}",
        cmin[0], cmin[1], cmin[2], cmax[0], cmax[1], cmax[2]
    );
    let sp = format!("{},{},{},{}", cc[0], cc[1], cc[2], cr);
    let (flags, flag_bytes) = removed(
        &["--clusters", "0,1", "--box", &b, "--sphere", &sp],
        "c.ply",
    );
    let want_and = (0..n)
        .filter(|&i| {
            in_clusters[i]
                && (0..3).all(|k| cmin[k] <= pos[i][k] && pos[i][k] <= cmax[k])
                && d2(&pos[i], &cc) <= cr * cr
        })
        .count();
    assert_eq!(flags, want_and);
    assert!(want_and > 0 && want_and < chosen.len(), "{want_and}");
    let as_expr = json!({"intersection": [
        {"clusters": [0, 1]}, {"box": {"min": cmin, "max": cmax}}, {"sphere": {"centre": cc, "radius": cr}}
    ]});
    let (_, expr_bytes) = removed(&["--select", &as_expr.to_string()], "d.ply");
    assert_eq!(
        flag_bytes, expr_bytes,
        "--box/--sphere vs the same --select"
    );
    // The old flags are one leaf, as before: --clusters 0 is {"clusters": [0]}.
    let (_, old) = removed(&["--clusters", "0"], "e.ply");
    let (_, new) = removed(&["--select", r#"{"clusters": [0]}"#], "f.ply");
    assert_eq!(old, new);
    // Shrink: a selected Gaussian stays only with no unselected one within the radius. The
    // clusters' sphere, by the first radius that trims some and keeps some.
    let sel: Vec<bool> = (0..n).map(|i| d2(&pos[i], &cc) <= cr * cr).collect();
    let before = sel.iter().filter(|&&x| x).count();
    let (radius, want_shrunk) = [40.0f32, 20.0, 10.0, 5.0]
        .iter()
        .map(|k| {
            let rs = cr / k;
            let kept = (0..n)
                .filter(|&i| sel[i] && !(0..n).any(|j| !sel[j] && d2(&pos[i], &pos[j]) <= rs * rs))
                .count();
            (rs, kept)
        })
        .find(|&(_, kept)| kept > 0 && kept < before)
        .expect("a radius that trims the sphere");
    let (shrunk, _) = removed(&["--sphere", &sp, "--shrink", &radius.to_string()], "g.ply");
    assert_eq!(shrunk, want_shrunk);
    // Refusals: a clear message and a failing exit, nothing written.
    let deep = format!(
        "{}{{\"clusters\": [0]}}{}",
        "{\"union\": [".repeat(10_000),
        "]}".repeat(10_000)
    );
    for (selection, want) in [
        (
            vec![
                "--select",
                r#"{"box": {"min": [1, 1, 1], "max": [0, 0, 0]}}"#,
            ],
            "min must be ≤ max",
        ),
        (
            vec!["--select", r#"{"clusters": [0], "indices": [1]}"#],
            "exactly one",
        ),
        (vec!["--select", deep.as_str()], "deeper than 16"),
        (vec!["--sphere", "0,0,0,-1"], "sphere radius"),
        (vec!["--box", "0,0,0,1,1"], "6 comma-separated"),
        (vec!["--clusters", "0", "--shrink", "0"], "shrink radius"),
    ] {
        let (o, out) = edit("refused.ply", &selection);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains(want),
            "{selection:?}: {err}"
        );
        assert!(!out.exists());
    }
    // --select with a flag it would override is refused by the parser.
    let (o, _) = edit(
        "x.ply",
        &["--select", r#"{"clusters": [0]}"#, "--clusters", "1"],
    );
    assert!(!o.status.success());
}

struct Demo {
    _tmp: tempfile::TempDir,
    data: PathBuf,
    s: Server,
    c: reqwest::blocking::Client,
}

impl Demo {
    fn start() -> Demo {
        let tmp = tempfile::tempdir().unwrap();
        let data = tmp.path().join("data");
        let s = Server::start(&data, &["--demo"], &[]);
        let c = client();
        wait_status(&c, &s, "demo", "ready");
        Demo {
            _tmp: tmp,
            data,
            s,
            c,
        }
    }

    fn post(&self, path: &str, body: &str) -> reqwest::blocking::Response {
        self.c
            .post(self.s.url(path))
            .header("content-type", "application/json")
            .body(body.to_string())
            .send()
            .unwrap()
    }

    fn get(&self, path: &str) -> Vec<u8> {
        let r = self.c.get(self.s.url(path)).send().unwrap();
        assert_eq!(r.status().as_u16(), 200, "{path}");
        r.bytes().unwrap().to_vec()
    }
}

#[test]
fn the_server_takes_an_expression_keeps_it_and_refuses_hostile_ones() {
    let d = Demo::start();
    let tmp = tempfile::tempdir().unwrap();
    let ply = tmp.path().join("demo.ply");
    std::fs::write(&ply, d.get("/scenes/demo/ply")).unwrap();
    let pos = positions(&ply);
    let ids: Vec<u16> = d
        .get("/scenes/demo/cluster-ids")
        .chunks_exact(2)
        .map(|b| u16::from_le_bytes([b[0], b[1]]))
        .collect();
    let n = pos.len();
    assert_eq!(ids.len(), n);
    let (c, half) = middle(&pos);
    let (min, max) = (
        [0, 1, 2].map(|k| c[k] - half[k]),
        [0, 1, 2].map(|k| c[k] + half[k]),
    );
    let r = half[0].min(half[1]).min(half[2]);
    // (clusters 1 ∪ 2 ∪ indices) − (box ∩ sphere).
    let picked: Vec<u32> = (0..n as u32).step_by(97).collect();
    let expr = json!({"difference": [
        {"union": [{"clusters": [2, 1, 2]}, {"indices": picked}]},
        {"intersection": [{"box": {"min": min, "max": max}}, {"sphere": {"center": c, "radius": r}}]}
    ]});
    let want: Vec<bool> = (0..n)
        .map(|i| {
            let a = ids[i] == 1 || ids[i] == 2 || i % 97 == 0;
            let b = (0..3).all(|k| min[k] <= pos[i][k] && pos[i][k] <= max[k])
                && d2(&pos[i], &c) <= r * r;
            a && !b
        })
        .collect();
    let want_count = want.iter().filter(|&&x| x).count();
    assert!(want_count > 0 && want_count < n);
    // Export: the selection alone.
    let r_export = d.post(
        "/scenes/demo/export",
        &json!({"as": "selection", "selection": expr}).to_string(),
    );
    assert_eq!(r_export.status().as_u16(), 200);
    assert_eq!(
        r_export.headers()["x-lightsplat-gaussians"]
            .to_str()
            .unwrap(),
        want_count.to_string()
    );
    // A kept edit: its record keeps the expression (clusters sorted, indices as a count) and
    // its bitmask the Gaussians it selected.
    let r_edit = d.post(
        "/scenes/demo/edits",
        &json!({"selection": expr, "ops": [{"op": "remove"}], "store": true}).to_string(),
    );
    assert_eq!(r_edit.status().as_u16(), 201);
    let v: Value = r_edit.json().unwrap();
    assert_eq!(v["selected"], want_count);
    assert_eq!(v["gaussians"], n - want_count);
    let sel = &v["selection"]["difference"];
    assert_eq!(sel[0]["union"][0], json!({"clusters": [1, 2]}));
    assert_eq!(sel[0]["union"][1], json!({"indices_count": picked.len()}));
    let short = |v: f32| json!(v.to_string().parse::<f64>().unwrap());
    assert_eq!(sel[1]["intersection"][1]["sphere"]["radius"], short(r));
    let eid = v["id"].as_str().unwrap();
    let listed: Value =
        serde_json::from_slice(&d.get(&format!("/scenes/demo/edits/{eid}"))).unwrap();
    assert_eq!(listed["selection"], v["selection"]);
    let bits = std::fs::read(
        d.data
            .join("scenes/demo/edits")
            .join(eid)
            .join("selection.bitmask"),
    )
    .unwrap();
    let from_bits: Vec<bool> = (0..n).map(|i| bits[i / 8] >> (i % 8) & 1 == 1).collect();
    assert_eq!(from_bits, want);
    // The flat form is read as before (its record too).
    let flat = d.post(
        "/scenes/demo/edits",
        r#"{"selection": {"clusters": [3, 1], "dilate": 0.01}, "ops": [{"op": "remove"}], "store": true}"#,
    );
    assert_eq!(flat.status().as_u16(), 201);
    let v: Value = flat.json().unwrap();
    assert_eq!(v["selection"], json!({"clusters": [1, 3], "dilate": 0.01}));

    // Refusals: structure and bounds 400, numbers 422, whichever route.
    let deep = format!(
        "{}{{\"clusters\": [0]}}{}",
        "{\"grow\": {\"radius\": 0.1, \"of\": ".repeat(10_000),
        "}}".repeat(10_000)
    );
    let wide = format!(
        "{{\"union\": [{}{{\"clusters\": [0]}}]}}",
        "{\"clusters\": [0]},".repeat(200_000)
    );
    for (selection, status, code, text) in [
        (deep.as_str(), 400, "bad_request", "deeper than 16"),
        (wide.as_str(), 400, "bad_request", "more than 64 nodes"),
        (
            r#"{"difference": [{"clusters": [0]}]}"#,
            400,
            "bad_request",
            "two selections",
        ),
        (
            r#"{"union": [{"clusters": [0]}], "dilate": 0.1}"#,
            400,
            "bad_request",
            "dilate applies to a leaf",
        ),
        (r#"{"union": [{"text": " "}]}"#, 400, "bad_request", "empty"),
        (
            r#"{"sphere": {"centre": [0, 0, 0], "radius": 1}, "mode": "multi"}"#,
            400,
            "bad_request",
            "mode and delta",
        ),
        (
            r#"{"box": {"min": [1, 0, 0], "max": [0, 1, 1]}}"#,
            422,
            "invalid_edit",
            "min must be ≤ max",
        ),
        (
            r#"{"sphere": {"centre": [0, 0, 0], "radius": 0}}"#,
            422,
            "invalid_edit",
            "sphere radius",
        ),
        (
            r#"{"shrink": {"radius": -1, "of": {"clusters": [0]}}}"#,
            422,
            "invalid_edit",
            "shrink radius",
        ),
        (
            r#"{"grow": {"radius": 0, "of": {"clusters": [0]}}}"#,
            422,
            "invalid_edit",
            "dilation radius",
        ),
        (
            r#"{"grow": {"radius": 1e39, "of": {"clusters": [0]}}}"#,
            400,
            "bad_request",
            "out of range",
        ),
        (r#"{"union": []}"#, 422, "invalid_edit", "at least one"),
        (
            r#"{"intersection": [{"clusters": [0]}, {"clusters": [60000]}]}"#,
            422,
            "invalid_edit",
            "cluster 60000",
        ),
    ] {
        for body in [
            format!(r#"{{"selection": {selection}, "ops": [{{"op": "remove"}}]}}"#),
            format!(r#"{{"as": "selection", "selection": {selection}}}"#),
        ] {
            let route = if body.starts_with(r#"{"as""#) {
                "/scenes/demo/export"
            } else {
                "/scenes/demo/edits"
            };
            let (got_status, got_code, msg) = error_code(d.post(route, &body));
            assert_eq!(
                (got_status, got_code.as_str()),
                (status, code),
                "{route} {}: {msg}",
                &selection[..selection.len().min(80)]
            );
            assert!(msg.contains(text), "{route}: {msg}");
        }
    }
}
