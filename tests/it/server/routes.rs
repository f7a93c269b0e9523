//! The routes beyond upload: the API key, unknown scenes, every documented route, text answers and their encoder, the viewer's pages, cameras, cluster ids and ranged PLYs.

use super::*;

const API_KEY: &str = "correct-horse-battery-staple";
const AUTH: &str = "Bearer correct-horse-battery-staple";

/// A server that wants the API key [`API_KEY`] (from a file, with its newline).
fn keyed_server(tmp: &Path) -> Server {
    let key_file = tmp.join("key");
    std::fs::write(&key_file, format!("{API_KEY}\n")).unwrap();
    Server::start(
        &tmp.join("data"),
        &["--api-key-file", key_file.to_str().unwrap()],
        &[],
    )
}

/// [`keyed_server`] with the 64-dimensional small toy scene uploaded with the key and
/// distilled; its id.
fn keyed_toy(tmp: &Path, c: &Client) -> (Server, String) {
    small_toy(&tmp.join("toy"));
    let s = keyed_server(tmp);
    let r = c
        .post(s.url("/scenes?noise=20"))
        .header("authorization", AUTH)
        .header("content-type", "application/gzip")
        .body(tar_gz(&tmp.join("toy")))
        .send()
        .unwrap();
    let id = accepted_id(r);
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let v: Value = c
            .get(s.url(&format!("/scenes/{id}")))
            .header("authorization", AUTH)
            .send()
            .unwrap()
            .json()
            .unwrap();
        if v["status"] == "ready" {
            break;
        }
        assert!(v["status"] != "failed" && Instant::now() < deadline, "{v}");
        std::thread::sleep(Duration::from_millis(100));
    }
    (s, id)
}

/// With an API key, health and readiness stay open; the API wants the key: none or a wrong
/// one is 401 (with `WWW-Authenticate: Bearer`), the right one is let in.
#[test]
fn the_api_key_guards_the_api_but_not_health() {
    let tmp = tempfile::tempdir().unwrap();
    let c = client();
    let s = keyed_server(tmp.path());
    assert_eq!(
        c.get(s.url("/healthz")).send().unwrap().status().as_u16(),
        200
    );
    assert_eq!(
        c.get(s.url("/readyz")).send().unwrap().status().as_u16(),
        200
    );
    let (status, code, _) = error_code(c.get(s.url("/scenes")).send().unwrap());
    assert_eq!((status, code.as_str()), (401, "unauthorized"));
    let r = c
        .get(s.url("/scenes"))
        .header("authorization", "Bearer wrong")
        .send()
        .unwrap();
    assert_eq!(r.status().as_u16(), 401);
    assert_eq!(r.headers()["www-authenticate"], "Bearer");
    assert_eq!(
        c.get(s.url("/scenes"))
            .header("authorization", AUTH)
            .send()
            .unwrap()
            .status()
            .as_u16(),
        200
    );
    s.stop();
}

/// An unknown scene id is a 404 `not_found`, and so is an id that tries to climb out.
#[test]
fn unknown_scenes_and_ids_with_paths_in_them_are_404() {
    let tmp = tempfile::tempdir().unwrap();
    let c = client();
    let s = keyed_server(tmp.path());
    let (status, code, _) = error_code(
        c.get(s.url("/scenes/0123456789abcdef"))
            .header("authorization", AUTH)
            .send()
            .unwrap(),
    );
    assert_eq!((status, code.as_str()), (404, "not_found"));
    let (status, code, _) = error_code(
        c.get(s.url("/scenes/..%2F..%2Fetc/select?q=x"))
            .header("authorization", AUTH)
            .send()
            .unwrap(),
    );
    assert_eq!(status, 404, "{code}");
    s.stop();
}

/// A 64-dimensional scene: text through the 512-d encoder and a 512-d embedding are 422
/// `dimension_mismatch` naming both sizes; `mode=top1` with a `delta` is a 400.
#[test]
fn a_64_dimensional_scene_refuses_512_dimensional_queries() {
    let tmp = tempfile::tempdir().unwrap();
    let c = client();
    let (s, id) = keyed_toy(tmp.path(), &c);
    let r = c
        .post(s.url(&format!("/scenes/{id}/select")))
        .header("authorization", AUTH)
        .json(&json!({"embedding": vec![0.1f32; 512]}))
        .send()
        .unwrap();
    let (status, code, msg) = error_code(r);
    assert_eq!(
        (status, code.as_str()),
        (422, "dimension_mismatch"),
        "{msg}"
    );
    assert!(msg.contains("512") && msg.contains("64"), "{msg}");
    let r = c
        .get(s.url(&format!("/scenes/{id}/select?q=chair")))
        .header("authorization", AUTH)
        .send()
        .unwrap();
    let (status, code, msg) = error_code(r);
    if code != "encoder_unavailable" || lightsplat_testkit::required("REQUIRE_ORT") {
        assert_eq!(
            (status, code.as_str()),
            (422, "dimension_mismatch"),
            "{msg}"
        );
        assert!(msg.contains("512") && msg.contains("64"), "{msg}");
    }
    let (status, code, _) = error_code(
        c.get(s.url(&format!("/scenes/{id}/select?q=chair&mode=top1&delta=0.1")))
            .header("authorization", AUTH)
            .send()
            .unwrap(),
    );
    assert_eq!((status, code.as_str()), (400, "bad_request"));
    s.stop();
}

/// Every operation in openapi.yaml (served by the server) reaches a handler: no 404
/// `no_route`, no 405; the edit routes with a kept edit.
#[test]
fn every_documented_operation_reaches_a_handler() {
    let tmp = tempfile::tempdir().unwrap();
    let c = client();
    let (s, id) = keyed_toy(tmp.path(), &c);
    let r = c
        .post(s.url(&format!("/scenes/{id}/edits")))
        .header("authorization", AUTH)
        .json(&json!({"selection": {"clusters": [0]}, "ops": [{"op": "remove"}], "store": true}))
        .send()
        .unwrap();
    assert_eq!(r.status().as_u16(), 201);
    let eid = r.json::<Value>().unwrap()["id"]
        .as_str()
        .unwrap()
        .to_string();
    let yaml = c
        .get(s.url("/openapi.yaml"))
        .header("authorization", AUTH)
        .send()
        .unwrap()
        .text()
        .unwrap();
    assert!(yaml.starts_with("openapi: 3.1"));
    let mut path = None;
    let mut checked = 0;
    for line in yaml.lines() {
        if line.starts_with("components:") {
            break;
        }
        if let Some(p) = line.strip_prefix("  /") {
            path = Some(
                format!("/{}", p.trim_end_matches(':'))
                    .replace("{id}", &id)
                    .replace("{eid}", &eid),
            );
        } else if let (Some(p), Some(m)) = (&path, line.strip_prefix("    ")) {
            let m = m.trim_end_matches(':');
            let method = match m {
                "get" => reqwest::Method::GET,
                "post" => reqwest::Method::POST,
                "delete" => continue, // would remove the scene; DELETE is exercised elsewhere
                _ => continue,
            };
            let r = c
                .request(method, s.url(p))
                .header("authorization", AUTH)
                .header("content-type", "application/json")
                .body("{}")
                .send()
                .unwrap();
            let status = r.status().as_u16();
            let (_, code, _) = error_code(r);
            assert!(
                status != 405 && code != "no_route",
                "{m} {p}: {status} {code}"
            );
            checked += 1;
        }
    }
    assert!(checked >= 22, "{checked} operations checked");
    s.stop();
}

/// Text answers name their encoder; the wrong space warns in JSON and a header, and
/// `strict=true` refuses with 422. Form uploads work, a POST with a query string is refused,
/// and `format=indices` is the CLI's text format.
#[test]
fn text_answers_carry_their_encoder_and_warnings_and_uploads_take_forms() {
    let tmp = tempfile::tempdir().unwrap();
    let foreign = tmp.path().join("foreign");
    write_toy_scene(
        &foreign,
        &ToySpec {
            gaussians_per_object: 500,
            views: 8,
            width: 96,
            height: 72,
            dim: 512,
            ..ToySpec::default()
        },
    )
    .unwrap();
    let c = client();
    // The foreign scene records no encoder: the test encoder answers it only when allowed
    // (the refusal: `the_test_encoder_refuses_a_scene_that_does_not_record_it`).
    let s = Server::start(
        &tmp.path().join("data"),
        &["--backend", "cpu", "--allow-test-encoder"],
        &[],
    );
    // A form upload, as curl -F scene=@foreign.tgz sends it.
    let form = reqwest::blocking::multipart::Form::new().part(
        "scene",
        reqwest::blocking::multipart::Part::bytes(tar_gz(&foreign)).file_name("foreign.tgz"),
    );
    let r = c
        .post(s.url("/scenes?noise=20"))
        .multipart(form)
        .send()
        .unwrap();
    let id = accepted_id(r);
    wait_status(&c, &s, &id, "ready");
    let ready: Value = c.get(s.url("/readyz")).send().unwrap().json().unwrap();
    if ready["text_encoder"]["available"] != true {
        lightsplat_testkit::skip_or_fail::<()>(
            "REQUIRE_ORT",
            "text select on the server",
            format_args!("the server has no text encoder: {ready}"),
        );
        return;
    }
    // Asked for its best clusters although nothing matches: the warning says why it is noise.
    let r = c
        .get(s.url(&format!("/scenes/{id}/select?q=chair&always_select=true")))
        .send()
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let header = r
        .headers()
        .get("x-lightsplat-warning")
        .map(|v| v.to_str().unwrap().to_string());
    assert_eq!(
        r.headers().get("x-lightsplat-encoder").unwrap(),
        "test-encoder"
    );
    let v: Value = r.json().unwrap();
    let warning = v["warning"].as_str().unwrap_or_default().to_string();
    assert!(warning.contains("probably not the CLIP"), "{v}");
    assert_eq!(header.as_deref(), Some(warning.as_str()));
    assert_eq!(v["encoder"]["name"], "test-encoder");
    let (status, code, _) = error_code(
        c.get(s.url(&format!(
            "/scenes/{id}/select?q=chair&strict=true&always_select=true"
        )))
        .send()
        .unwrap(),
    );
    assert_eq!((status, code.as_str()), (422, "encoder_mismatch"));
    let (status, code, _) = error_code(
        c.post(s.url(&format!("/scenes/{id}/segment")))
            .json(&json!({"classes": ["chair", "floor"], "strict": true}))
            .send()
            .unwrap(),
    );
    assert_eq!((status, code.as_str()), (422, "encoder_mismatch"));
    // An unknown model name is a 400 naming the ones there are.
    let (status, _, message) = error_code(
        c.get(s.url(&format!("/scenes/{id}/select?q=chair&model=nope")))
            .send()
            .unwrap(),
    );
    assert!(
        status == 400 && message.contains("test-encoder"),
        "{message}"
    );
    // POST routes refuse a query string instead of ignoring it.
    let (status, _, message) = error_code(
        c.post(s.url(&format!("/scenes/{id}/select?mode=multi")))
            .json(&json!({"text": "chair"}))
            .send()
            .unwrap(),
    );
    assert!(status == 400 && message.contains("JSON body"), "{message}");
    // format=indices: the CLI's whitespace-separated text.
    let r = c
        .get(s.url(&format!("/scenes/{id}/select?q=chair&format=indices")))
        .send()
        .unwrap();
    assert!(r.headers()["content-type"]
        .to_str()
        .unwrap()
        .starts_with("text/plain"));
    let count: usize = r.headers()["x-lightsplat-count"]
        .to_str()
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(r.text().unwrap().split_whitespace().count(), count);

    // A scene in the encoder's own space: no warning anywhere.
    let room = tmp.path().join("room");
    let o = Command::new(env!("CARGO_BIN_EXE_lightsplat"))
        .args(["-q", "synth"])
        .arg(&room)
        .args(["--seed", "3", "--no-images"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = upload(&c, &s, tar_gz(&room), "?noise=50");
    let id = r.json::<Value>().unwrap()["id"]
        .as_str()
        .unwrap()
        .to_string();
    wait_status(&c, &s, &id, "ready");
    let r = c
        .get(s.url(&format!("/scenes/{id}/select?q=sofa&strict=true")))
        .send()
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert!(r.headers().get("x-lightsplat-warning").is_none());
    let v: Value = r.json().unwrap();
    assert!(v["warning"].is_null(), "{v}");
    s.stop();
}

/// The bundled test encoder refuses a scene whose features do not record it (422, saying how
/// to get the real CLIP) and an embedding query is still answered; on a scene in its own
/// space, a query that names nothing answers an empty selection with `match: false` (every
/// format says so in `X-LightSplat-Match`) unless `always_select`, and a segmentation leaves
/// the clusters no class matches unlabelled unless `label_all`.
#[test]
fn the_test_encoder_refuses_a_scene_that_does_not_record_it() {
    let tmp = tempfile::tempdir().unwrap();
    let foreign = tmp.path().join("foreign");
    let spec = ToySpec {
        gaussians_per_object: 300,
        views: 6,
        width: 64,
        height: 48,
        dim: 512,
        ..ToySpec::default()
    };
    write_toy_scene(&foreign, &spec).unwrap();
    let c = client();
    let s = Server::start(&tmp.path().join("data"), &["--backend", "cpu"], &[]);
    let id = accepted_id(upload(&c, &s, tar_gz(&foreign), "?noise=20"));
    wait_status(&c, &s, &id, "ready");
    let ready: Value = c.get(s.url("/readyz")).send().unwrap().json().unwrap();
    if ready["text_encoder"]["available"] != true {
        lightsplat_testkit::skip_or_fail::<()>(
            "REQUIRE_ORT",
            "the test encoder's refusal",
            format_args!("the server has no text encoder: {ready}"),
        );
        return;
    }
    let (status, code, message) = error_code(
        c.get(s.url(&format!("/scenes/{id}/select?q=chair")))
            .send()
            .unwrap(),
    );
    assert_eq!(
        (status, code.as_str()),
        (422, "encoder_mismatch"),
        "{message}"
    );
    assert!(message.contains("fetch-clip.sh"), "{message}");
    let r = c
        .post(s.url(&format!("/scenes/{id}/select")))
        .json(&json!({"embedding": vec![0.01f32; 512]}))
        .send()
        .unwrap();
    assert_eq!(
        r.status().as_u16(),
        200,
        "an embedding is the caller's own numbers"
    );

    let room = tmp.path().join("room");
    let o = Command::new(env!("CARGO_BIN_EXE_lightsplat"))
        .args(["-q", "synth"])
        .arg(&room)
        .args(["--seed", "1", "--no-images"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let id = accepted_id(upload(&c, &s, tar_gz(&room), "?noise=50"));
    wait_status(&c, &s, &id, "ready");
    let select = |query: &str| {
        let r = c
            .get(s.url(&format!("/scenes/{id}/select?{query}")))
            .send()
            .unwrap();
        assert_eq!(r.status().as_u16(), 200);
        let matched = r.headers()["x-lightsplat-match"]
            .to_str()
            .unwrap()
            .to_string();
        let v: Value = r.json().unwrap();
        assert_eq!(v["match"].to_string(), matched, "{v}");
        v
    };
    let v = select("q=a%20purple%20elephant&mode=multi");
    assert_eq!(
        (v["match"].clone(), v["count"].clone()),
        (json!(false), json!(0)),
        "{v}"
    );
    assert!(v["match_score"].as_f64().unwrap() < 1.85, "{v}");
    let v = select("q=a%20purple%20elephant&mode=multi&always_select=true");
    assert!(
        v["match"] == false && v["count"].as_u64().unwrap() > 0,
        "{v}"
    );
    let v = select("q=sofa&mode=multi");
    assert!(
        v["match"] == true && v["count"].as_u64().unwrap() > 0,
        "{v}"
    );
    let r = c
        .get(s.url(&format!(
            "/scenes/{id}/select?q=a%20purple%20elephant&format=bitmask"
        )))
        .send()
        .unwrap();
    assert_eq!(r.headers()["x-lightsplat-match"], "false");
    assert!(r.bytes().unwrap().iter().all(|&b| b == 0));
    let unlabeled = |label_all: bool| {
        let v: Value = c
            .post(s.url(&format!("/scenes/{id}/segment")))
            .json(&json!({"classes": ["sofa", "table"], "label_all": label_all}))
            .send()
            .unwrap()
            .json()
            .unwrap();
        v["unlabeled"].as_u64().unwrap()
    };
    assert!(
        unlabeled(false) > unlabeled(true),
        "the room is not all sofa and table"
    );
    s.stop();
}

/// What the viewer reads from the demo scene, the tests sharing one `--demo` server: in a
/// module of their own, so that the test runner (which goes by name) runs them one after
/// another and the server outlives each.
mod viewer {
    use super::*;

    /// A `--demo` server (its scene `demo`, 60000 Gaussians seen by 24 cameras of 200×150,
    /// distilled at start) once the demo is ready; the tests that only read it share one.
    struct Demo {
        s: Server,
        c: Client,
        _tmp: tempfile::TempDir,
    }

    static DEMO: Shared<Demo> = Shared::new();

    fn demo_server() -> std::sync::Arc<Demo> {
        DEMO.get(|| {
            let tmp = tempfile::tempdir().unwrap();
            let c = client();
            let s = Server::start(&tmp.path().join("data"), &["--demo"], &[]);
            wait_status(&c, &s, "demo", "ready");
            Demo { s, c, _tmp: tmp }
        })
    }

    /// The viewer's pages: the app when it was built into the binary (its script immutable and
    /// gzipped on request), else how to build it; a missing asset is a 404.
    #[test]
    fn the_viewer_pages_and_their_assets_are_served() {
        let demo = demo_server();
        let Demo { s, c, .. } = &*demo;
        for path in ["/", "/scenes/demo/view"] {
            let r = c.get(s.url(path)).send().unwrap();
            assert_eq!(r.status().as_u16(), 200, "{path}");
            assert_eq!(r.headers()["content-type"], "text/html; charset=utf-8");
            assert_eq!(r.headers()["cache-control"], "no-cache");
            let page = r.text().unwrap();
            if let Some(at) = page.find("src=\"/assets/app-").map(|at| at + 5) {
                let end = page[at..].find(".js").expect("the script's name") + at + 3;
                let r = c.get(s.url(&page[at..end])).send().unwrap();
                assert_eq!(r.status().as_u16(), 200);
                assert_eq!(
                    r.headers()["content-type"],
                    "text/javascript; charset=utf-8"
                );
                assert_eq!(
                    r.headers()["cache-control"],
                    "public, max-age=31536000, immutable"
                );
                let plain = r.bytes().unwrap().len();
                assert!(plain > 100_000);
                let gz = c
                    .get(s.url(&page[at..end]))
                    .header("accept-encoding", "gzip")
                    .send()
                    .unwrap();
                assert_eq!(gz.headers()["content-encoding"], "gzip");
                let packed = gz.bytes().unwrap().len();
                assert!(packed < plain / 2, "gzip {packed} of {plain} bytes");
            } else {
                assert!(page.contains("npm run build"), "{page}");
            }
        }
        let r = c.get(s.url("/assets/app-missing.js")).send().unwrap();
        assert_eq!(r.status().as_u16(), 404);
    }

    /// Cameras: intrinsics, world-to-camera pose, and the centre −Rᵀt; an unknown scene's are 404.
    #[test]
    fn cameras_give_intrinsics_pose_and_centre() {
        let demo = demo_server();
        let Demo { s, c, .. } = &*demo;
        let v: Value = c
            .get(s.url("/scenes/demo/cameras"))
            .send()
            .unwrap()
            .json()
            .unwrap();
        let cams = v["cameras"].as_array().unwrap();
        assert_eq!(cams.len(), 24);
        for cam in cams {
            assert_eq!(
                (cam["width"].as_u64(), cam["height"].as_u64()),
                (Some(200), Some(150))
            );
            assert!(cam["fx"].as_f64().unwrap() > 0.0);
            let r: Vec<Vec<f64>> = serde_json::from_value(cam["rotation"].clone()).unwrap();
            let t: Vec<f64> = serde_json::from_value(cam["translation"].clone()).unwrap();
            let p: Vec<f64> = serde_json::from_value(cam["position"].clone()).unwrap();
            for i in 0..3 {
                let centre = -(r[0][i] * t[0] + r[1][i] * t[1] + r[2][i] * t[2]);
                assert!((centre - p[i]).abs() < 1e-9, "{cam}");
            }
        }
        let (status, code, _) = error_code(
            c.get(s.url("/scenes/0123456789abcdef/cameras"))
                .send()
                .unwrap(),
        );
        assert_eq!((status, code.as_str()), (404, "not_found"));
    }

    /// Cluster ids: one u16 per Gaussian; a query's selection is exactly its clusters' members,
    /// and `indices=false` answers the same without them.
    #[test]
    fn cluster_ids_are_one_u16_per_gaussian_and_a_selection_is_its_clusters_members() {
        let demo = demo_server();
        let Demo { s, c, .. } = &*demo;
        let r = c.get(s.url("/scenes/demo/cluster-ids")).send().unwrap();
        assert_eq!(r.headers()["content-type"], "application/octet-stream");
        assert_eq!(r.headers()["x-lightsplat-gaussians"], "60000");
        let clusters: usize = r.headers()["x-lightsplat-clusters"]
            .to_str()
            .unwrap()
            .parse()
            .unwrap();
        let bytes = r.bytes().unwrap();
        assert_eq!(bytes.len(), 2 * 60000);
        let ids: Vec<u16> = bytes
            .chunks(2)
            .map(|b| u16::from_le_bytes([b[0], b[1]]))
            .collect();
        assert!(ids
            .iter()
            .all(|&i| i == u16::MAX || (i as usize) < clusters));
        let full: Value = c
            .get(s.url("/scenes/demo/select?q=sofa&mode=multi"))
            .send()
            .unwrap()
            .json()
            .unwrap();
        let chosen: Vec<u16> = full["clusters"]
            .as_array()
            .unwrap()
            .iter()
            .map(|k| k["id"].as_u64().unwrap() as u16)
            .collect();
        let members: Vec<u64> = (0..ids.len() as u64)
            .filter(|&i| chosen.contains(&ids[i as usize]))
            .collect();
        let indices: Vec<u64> = serde_json::from_value(full["indices"].clone()).unwrap();
        assert_eq!(indices, members);
        let lean: Value = c
            .get(s.url("/scenes/demo/select?q=sofa&mode=multi&indices=false"))
            .send()
            .unwrap()
            .json()
            .unwrap();
        assert_eq!(lean["indices"], Value::Null);
        assert_eq!(lean["count"], full["count"]);
        assert_eq!(lean["clusters"], full["clusters"]);
    }

    /// The PLY, whole and by range.
    #[test]
    fn the_ply_is_served_whole_and_by_range() {
        let demo = demo_server();
        let Demo { s, c, .. } = &*demo;
        let whole = c.get(s.url("/scenes/demo/ply")).send().unwrap();
        assert_eq!(whole.headers()["accept-ranges"], "bytes");
        let len: usize = whole.headers()["content-length"]
            .to_str()
            .unwrap()
            .parse()
            .unwrap();
        let body = whole.bytes().unwrap();
        assert_eq!(body.len(), len);
        let part = c
            .get(s.url("/scenes/demo/ply"))
            .header("range", "bytes=0-3")
            .send()
            .unwrap();
        assert_eq!(part.status().as_u16(), 206);
        assert_eq!(
            part.headers()["content-range"].to_str().unwrap(),
            format!("bytes 0-3/{len}")
        );
        assert_eq!(&part.bytes().unwrap()[..], b"ply\n");
        let tail = c
            .get(s.url("/scenes/demo/ply"))
            .header("range", format!("bytes={}-", len - 10))
            .send()
            .unwrap();
        assert_eq!(&tail.bytes().unwrap()[..], &body[len - 10..]);
    }

    /// The compact .splat: 32 bytes per Gaussian in PLY order, the PLY's values quantized; kept
    /// after the first request (the same file again), and served by range.
    #[test]
    fn the_splat_is_the_plys_values_quantized_and_kept() {
        let demo = demo_server();
        let Demo { s, c, .. } = &*demo;
        let body = c
            .get(s.url("/scenes/demo/ply"))
            .send()
            .unwrap()
            .bytes()
            .unwrap();
        let tmp = tempfile::tempdir().unwrap();
        let ply_path = tmp.path().join("demo.ply");
        std::fs::write(&ply_path, &body).unwrap();
        let g = lightsplat_core::scene::ply::read_gaussians(&ply_path, true).unwrap();
        let r = c.get(s.url("/scenes/demo/splat")).send().unwrap();
        assert_eq!(r.status().as_u16(), 200);
        let modified = r.headers()["last-modified"].clone();
        let splat = r.bytes().unwrap();
        assert_eq!(splat.len(), 32 * g.len());
        let f = |b: &[u8], k: usize| {
            f32::from_le_bytes([b[4 * k], b[4 * k + 1], b[4 * k + 2], b[4 * k + 3]])
        };
        let nc = g.sh_coeffs();
        for (i, rec) in splat.chunks(32).enumerate() {
            assert_eq!(
                [f(rec, 0), f(rec, 1), f(rec, 2)],
                g.positions[i],
                "position {i}"
            );
            for k in 0..3 {
                let want = g.scales[i][k];
                assert!((f(rec, 3 + k) - want).abs() <= want * 1e-6, "scale {i}");
                let colour = (0.5 + 0.282_094_8 * g.sh[i * nc * 3 + k]).clamp(0.0, 1.0) * 255.0;
                assert!(
                    (rec[24 + k] as f32 - colour).abs() <= 0.51,
                    "colour {i}: {} vs {colour}",
                    rec[24 + k]
                );
            }
            assert!(
                (rec[27] as f32 - g.opacities[i] * 255.0).abs() <= 0.51,
                "alpha {i}"
            );
            let q = g.rotations[i];
            for k in 0..4 {
                let want = (q[k] * 128.0 + 128.0).clamp(0.0, 255.0);
                assert!((rec[28 + k] as f32 - want).abs() <= 0.51, "rotation {i}");
            }
        }
        // Kept after the first request (the same file again), and served by range.
        let again = c.get(s.url("/scenes/demo/splat")).send().unwrap();
        assert_eq!(again.headers()["last-modified"], modified);
        let part = c
            .get(s.url("/scenes/demo/splat"))
            .header("range", "bytes=32-63")
            .send()
            .unwrap();
        assert_eq!(part.status().as_u16(), 206);
        assert_eq!(&part.bytes().unwrap()[..], &splat[32..64]);
    }
}
