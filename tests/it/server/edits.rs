//! Edits and exports over HTTP against the CLI, and kept edits.

use super::*;

/// The PLY of `lightsplat edit` on cluster 0 of the scene's field and scene with `cli_ops`.
fn cli_edit(f: &ReadyToy, cli_ops: &[&str]) -> Vec<u8> {
    let field_dir = f.data.join("scenes").join(&f.id).join("field");
    let out = f.tmp.path().join("cli.ply");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_lightsplat"));
    cmd.arg("edit")
        .arg(&field_dir)
        .arg(&f.toy)
        .args(["--clusters", "0", "--out"])
        .arg(&out);
    for op in cli_ops {
        cmd.args(["--op", op]);
    }
    let st = cmd.status().unwrap();
    assert!(st.success());
    std::fs::read(&out).unwrap()
}

/// Keeps an edit of the scene: cluster 0 recoloured and moved. Its `Location` and record.
fn keep_edit(f: &ReadyToy) -> (String, Value) {
    let ReadyToy { s, c, id, .. } = f;
    let r = c
        .post(s.url(&format!("/scenes/{id}/edits")))
        .json(&json!({
            "selection": {"clusters": [0]},
            "ops": [{"op": "recolor", "color": "#ff00ff"}, {"op": "translate", "offset": [0.05, 0, 0]}],
            "store": true,
        }))
        .send()
        .unwrap();
    assert_eq!(r.status().as_u16(), 201);
    let location = r.headers()["location"].to_str().unwrap().to_string();
    (location, r.json().unwrap())
}

/// A 64-dimensional query embedding.
fn probe_embedding() -> Vec<f32> {
    (0..64).map(|i| ((i * 7 % 13) as f32) - 6.0).collect()
}

/// The RGB pixels of the PNG at `path` (a 200 `image/png`).
fn png_pixels(c: &Client, s: &Server, path: &str) -> Vec<[u8; 3]> {
    let r = c.get(s.url(path)).send().unwrap();
    assert_eq!(r.status().as_u16(), 200, "{path}");
    assert_eq!(r.headers()["content-type"], "image/png");
    let mut reader = png::Decoder::new(std::io::Cursor::new(r.bytes().unwrap().to_vec()))
        .read_info()
        .unwrap();
    assert_eq!(reader.info().color_type, png::ColorType::Rgb);
    let mut buf = vec![0u8; reader.output_buffer_size().unwrap()];
    let frame = reader.next_frame(&mut buf).unwrap();
    buf.truncate(frame.buffer_size());
    buf.chunks_exact(3)
        .map(|p| [p[0], p[1], p[2]])
        .collect::<Vec<_>>()
}

/// Nothing staged is left behind.
fn assert_nothing_staged(data: &Path) {
    assert!(
        entries(&data.join("staging")).is_empty(),
        "{:?}",
        entries(&data.join("staging"))
    );
}

/// The scene's PLY, as uploaded.
#[test]
fn the_scenes_ply_is_served_as_uploaded() {
    let f = ready_toy(&[], "?noise=20");
    let ReadyToy { s, c, id, n, .. } = &f;
    let original = std::fs::read(f.toy.join("point_cloud.ply")).unwrap();
    let r = c.get(s.url(&format!("/scenes/{id}/ply"))).send().unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert_eq!(r.headers()["content-type"], "application/octet-stream");
    assert_eq!(r.bytes().unwrap().to_vec(), original);
    assert_eq!(ply_vertex_count(&original), *n);
    f.s.stop();
}

/// An edit answered as a PLY equals `lightsplat edit` on the same field and scene, byte for
/// byte; removing drops the selected Gaussians, other operations keep them all.
#[test]
fn an_answered_edit_is_byte_for_byte_the_clis() {
    let f = ready_toy(&[], "?noise=20");
    let ReadyToy { s, c, id, n, .. } = &f;
    let n = *n;
    let cases = [
        (json!([{"op": "remove"}]), vec!["remove"]),
        (
            json!([{"op": "recolor", "color": "#3366ff"}, {"op": "rotate", "axis": [0, 0, 1], "degrees": 30}]),
            vec!["recolor=#3366ff", "rotate=0,0,1,30"],
        ),
    ];
    for (ops, cli_ops) in &cases {
        let r = c
            .post(s.url(&format!("/scenes/{id}/edits")))
            .json(&json!({"selection": {"clusters": [0]}, "ops": ops}))
            .send()
            .unwrap();
        assert_eq!(r.status().as_u16(), 200, "{ops}");
        assert_eq!(r.headers()["content-type"], "application/octet-stream");
        let selected = header_usize(&r, "x-lightsplat-selected");
        let written = header_usize(&r, "x-lightsplat-gaussians");
        assert!(selected > 0 && selected < n, "{selected} of {n}");
        let body = r.bytes().unwrap().to_vec();
        assert_eq!(ply_vertex_count(&body), written);
        assert_eq!(body, cli_edit(&f, cli_ops), "server vs CLI for {ops}");
        if cli_ops == &vec!["remove"] {
            assert_eq!(written, n - selected);
        } else {
            assert_eq!(written, n);
        }
    }
    assert_nothing_staged(&f.data);
    f.s.stop();
}

/// Bad edits: 400 or 422 naming what is wrong, nothing kept; an unknown scene's are 404.
#[test]
fn bad_edits_are_4xx_naming_what_is_wrong() {
    let f = ready_toy(&[], "?noise=20");
    let ReadyToy { s, c, id, .. } = &f;
    let bad = [
        (
            json!({"selection": {"clusters": [0]}, "ops": [{"op": "recolor", "color": "red"}]}),
            422,
            "invalid_edit",
            "colour",
        ),
        (
            json!({"selection": {"clusters": [0]}, "ops": [{"op": "melt"}]}),
            400,
            "bad_request",
            "melt",
        ),
        (
            json!({"selection": {"clusters": [0]}, "ops": []}),
            400,
            "bad_request",
            "ops",
        ),
        (
            json!({"selection": {"clusters": []}, "ops": [{"op": "remove"}]}),
            422,
            "invalid_edit",
            "no Gaussian",
        ),
        (
            json!({"selection": {"clusters": [60000]}, "ops": [{"op": "remove"}]}),
            422,
            "invalid_edit",
            "cluster 60000",
        ),
        (
            json!({"selection": {"indices": [0, 99999999]}, "ops": [{"op": "remove"}]}),
            422,
            "invalid_edit",
            "99999999",
        ),
        (
            json!({"selection": {"clusters": [0], "indices": [1]}, "ops": [{"op": "remove"}]}),
            400,
            "bad_request",
            "exactly one",
        ),
        (
            json!({"selection": {"clusters": [0], "dilate": -1}, "ops": [{"op": "remove"}]}),
            422,
            "invalid_edit",
            "dilation",
        ),
        (
            json!({"selection": {"clusters": [0]}, "ops": [{"op": "scale", "factor": 0}]}),
            422,
            "invalid_edit",
            "factor",
        ),
        (
            json!({"selection": {"embedding": [0.1, 0.2]}, "ops": [{"op": "remove"}]}),
            422,
            "dimension_mismatch",
            "64",
        ),
    ];
    for (body, want_status, want_code, want_text) in &bad {
        let (status, code, msg) = error_code(
            c.post(s.url(&format!("/scenes/{id}/edits")))
                .json(body)
                .send()
                .unwrap(),
        );
        assert_eq!(
            (status, code.as_str()),
            (*want_status, *want_code),
            "{body}: {msg}"
        );
        assert!(msg.contains(want_text), "{body}: {msg}");
    }
    let listed: Value = c
        .get(s.url(&format!("/scenes/{id}/edits")))
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(listed["edits"], json!([]), "nothing kept: {listed}");
    let (status, code, _) = error_code(
        c.post(s.url("/scenes/0123456789abcdef/edits"))
            .json(&json!({"selection": {"clusters": [0]}, "ops": [{"op": "remove"}]}))
            .send()
            .unwrap(),
    );
    assert_eq!((status, code.as_str()), (404, "not_found"));
    f.s.stop();
}

/// A kept edit (`store: true`) is a 201 at its own `Location`, listed under its scene,
/// answered by id, and serves its own PLY: every Gaussian, not the scene's bytes.
#[test]
fn a_kept_edit_is_listed_and_serves_its_own_ply() {
    let f = ready_toy(&[], "?noise=20");
    let ReadyToy { s, c, id, n, .. } = &f;
    let original = std::fs::read(f.toy.join("point_cloud.ply")).unwrap();
    let (location, edit) = keep_edit(&f);
    let eid = edit["id"].as_str().unwrap().to_string();
    assert_eq!(location, format!("/scenes/{id}/edits/{eid}"));
    assert_eq!(edit["gaussians"].as_u64().unwrap() as usize, *n);
    assert_eq!(edit["ops"].as_array().unwrap().len(), 2);
    let listed: Value = c
        .get(s.url(&format!("/scenes/{id}/edits")))
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(listed["edits"].as_array().unwrap().len(), 1);
    let got: Value = c.get(s.url(&location)).send().unwrap().json().unwrap();
    assert_eq!(got["id"], edit["id"]);
    let edit_ply = c
        .get(s.url(&format!("{location}/ply")))
        .send()
        .unwrap()
        .bytes()
        .unwrap()
        .to_vec();
    assert_eq!(ply_vertex_count(&edit_ply), *n);
    assert_ne!(edit_ply, original);
    assert_nothing_staged(&f.data);
    f.s.stop();
}

/// The kept edit renders differently from the scene, and only where cluster 0 was or went;
/// a render needs a known camera.
#[test]
fn a_kept_edit_renders_differently_only_where_its_cluster_was_or_went() {
    let f = ready_toy(&[], "?noise=20");
    let ReadyToy { s, c, id, .. } = &f;
    let (location, _) = keep_edit(&f);
    let before = png_pixels(c, s, &format!("/scenes/{id}/render?camera=frame_00002"));
    let after = png_pixels(c, s, &format!("{location}/render?camera=frame_00002"));
    assert_eq!(before.len(), after.len());
    let changed = before.iter().zip(&after).filter(|(a, b)| a != b).count();
    let total = before.len();
    assert!(
        changed > 0 && changed < total,
        "{changed} of {total} pixels changed"
    );
    let (status, code, _) = error_code(
        c.get(s.url(&format!("{location}/render?camera=nope")))
            .send()
            .unwrap(),
    );
    assert_eq!((status, code.as_str()), (400, "bad_request"));
    let (status, _, _) = error_code(
        c.get(s.url(&format!("/scenes/{id}/render")))
            .send()
            .unwrap(),
    );
    assert_eq!(status, 400);
    f.s.stop();
}

/// The kept edit answers queries like a scene: an embedding selects the same Gaussians as on
/// the scene (the edit kept them all, in order), as JSON or as a PLY of that many; segment
/// labels every Gaussian.
#[test]
fn a_kept_edit_answers_select_and_segment_like_its_scene() {
    let f = ready_toy(&[], "?noise=20");
    let ReadyToy { s, c, id, n, .. } = &f;
    let (location, _) = keep_edit(&f);
    let embedding = probe_embedding();
    let select = |path: &str| -> Value {
        c.post(s.url(path))
            .json(&json!({"embedding": embedding, "mode": "multi", "delta": 0.2}))
            .send()
            .unwrap()
            .json()
            .unwrap()
    };
    let on_scene = select(&format!("/scenes/{id}/select"));
    let on_edit = select(&format!("{location}/select"));
    assert_eq!(on_scene["indices"], on_edit["indices"]);
    assert!(on_edit["count"].as_u64().unwrap() > 0);
    let r = c
        .post(s.url(&format!("{location}/select")))
        .json(&json!({"embedding": embedding, "mode": "multi", "delta": 0.2, "format": "ply"}))
        .send()
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let count = header_usize(&r, "x-lightsplat-count");
    assert_eq!(count as u64, on_edit["count"].as_u64().unwrap());
    assert_eq!(ply_vertex_count(&r.bytes().unwrap()), count);
    let seg: Value = c
        .post(s.url(&format!("{location}/segment")))
        .json(&json!({"embeddings": [embedding]}))
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(seg["gaussians"].as_u64().unwrap() as usize, *n);
    f.s.stop();
}

/// Exports: labels add two properties to every Gaussian; colours keep the count; the
/// selection alone has what the selection picked. GET takes the same export in the query
/// string; a bad selection, none, or an unknown kind is a 400.
#[test]
fn exports_of_a_scene_and_a_kept_edit_by_post_and_get() {
    let f = ready_toy(&[], "?noise=20");
    let ReadyToy { s, c, id, n, .. } = &f;
    let n = *n;
    let (location, _) = keep_edit(&f);
    let embedding = probe_embedding();
    let export = |path: &str, body: Value| {
        let r = c.post(s.url(path)).json(&body).send().unwrap();
        assert_eq!(r.status().as_u16(), 200, "{path} {body}");
        r.bytes().unwrap().to_vec()
    };
    let labels = export(
        &format!("/scenes/{id}/export"),
        json!({"as": "labels", "embeddings": [embedding]}),
    );
    let head = String::from_utf8_lossy(&labels[..2000.min(labels.len())]).to_string();
    assert!(
        head.contains("property ushort cluster_id") && head.contains("property ushort label"),
        "{head}"
    );
    assert!(
        head.contains("\ncomment lightsplat label 0 embedding 0\n"),
        "the label is named in the header: {head}"
    );
    assert_eq!(ply_vertex_count(&labels), n);
    let colours = export(&format!("{location}/export"), json!({"as": "colors"}));
    assert_eq!(ply_vertex_count(&colours), n);
    let alone = export(
        &format!("/scenes/{id}/export"),
        json!({"as": "selection", "selection": {"clusters": [0]}}),
    );
    let r = c
        .get(s.url(&format!("/scenes/{id}/export?as=selection&clusters=0")))
        .send()
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert!(r.headers()["content-disposition"]
        .to_str()
        .unwrap()
        .contains("-selection.ply"));
    assert_eq!(r.bytes().unwrap().to_vec(), alone);
    let r = c
        .get(s.url(&format!("{location}/export?as=colors")))
        .send()
        .unwrap();
    assert_eq!(r.bytes().unwrap().to_vec(), colours);
    let (status, _, msg) = error_code(
        c.get(s.url(&format!("/scenes/{id}/export?as=selection&clusters=x")))
            .send()
            .unwrap(),
    );
    assert_eq!(status, 400, "{msg}");
    assert!(msg.contains("\"x\""), "{msg}");
    let (status, _, msg) = error_code(
        c.post(s.url(&format!("/scenes/{id}/export")))
            .json(&json!({"as": "selection"}))
            .send()
            .unwrap(),
    );
    assert_eq!(status, 400, "{msg}");
    let (status, _, _) = error_code(
        c.post(s.url(&format!("/scenes/{id}/export")))
            .json(&json!({"as": "mesh"}))
            .send()
            .unwrap(),
    );
    assert_eq!(status, 400);
    assert!(ply_vertex_count(&alone) > 0 && ply_vertex_count(&alone) < n);
    assert_nothing_staged(&f.data);
    f.s.stop();
}

/// A restart keeps the kept edit (listed, the same PLY); deleting it is a 204 and its routes
/// 404; a second kept edit goes with its scene.
#[test]
fn a_kept_edit_survives_a_restart_and_is_deleted_alone_or_with_its_scene() {
    let f = ready_toy(&[], "?noise=20");
    let (location, edit) = keep_edit(&f);
    let eid = edit["id"].as_str().unwrap().to_string();
    let edit_ply =
        f.c.get(f.s.url(&format!("{location}/ply")))
            .send()
            .unwrap()
            .bytes()
            .unwrap()
            .to_vec();
    let ReadyToy { s, c, id, data, .. } = f;
    s.stop();
    let s = Server::start(&data, &[], &[]);
    let listed: Value = c
        .get(s.url(&format!("/scenes/{id}/edits")))
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(listed["edits"][0]["id"].as_str(), Some(eid.as_str()));
    let again = c
        .get(s.url(&format!("{location}/ply")))
        .send()
        .unwrap()
        .bytes()
        .unwrap()
        .to_vec();
    assert_eq!(again, edit_ply);

    // Deleting the edit, then the scene with a second edit.
    assert_eq!(
        c.delete(s.url(&location)).send().unwrap().status().as_u16(),
        204
    );
    let (status, code, _) = error_code(c.get(s.url(&location)).send().unwrap());
    assert_eq!((status, code.as_str()), (404, "not_found"));
    let (status, _, _) = error_code(c.get(s.url(&format!("{location}/ply"))).send().unwrap());
    assert_eq!(status, 404);
    let r = c
        .post(s.url(&format!("/scenes/{id}/edits")))
        .json(&json!({"selection": {"clusters": [0]}, "ops": [{"op": "extract"}], "store": true}))
        .send()
        .unwrap();
    assert_eq!(r.status().as_u16(), 201);
    let second = r.headers()["location"].to_str().unwrap().to_string();
    assert_eq!(
        c.delete(s.url(&format!("/scenes/{id}")))
            .send()
            .unwrap()
            .status()
            .as_u16(),
        204
    );
    let (status, _, _) = error_code(c.get(s.url(&second)).send().unwrap());
    assert_eq!(status, 404);
    s.stop();
}
