//! A scene's life over HTTP: upload, poll, select in every format, restarts, killed jobs, the refined method, a full queue, a failing distillation.

use super::*;

/// A server with a synthetic room (30000 Gaussians, 12 views of 120×90, in the test
/// encoder's space) uploaded as `?name=room&noise=50` and distilled, and the query the tests
/// ask: the class with the most Gaussians among the furniture (a small object in this
/// 12-view room is barely seen). The tests that only read it share one ([`ROOM`]); the ones
/// that change it (a second upload, a restart) make their own.
struct Room {
    s: Server,
    c: Client,
    id: String,
    /// The 202's `Location` and body.
    location: String,
    accepted: Value,
    /// The scene's status once ready.
    ready: Value,
    encoder: lightsplat_text::TextEncoder,
    queries: Vec<lightsplat_bench::eval::EvalQuery>,
    q: lightsplat_bench::eval::EvalQuery,
    truth: lightsplat_bench::eval::SceneTruth,
    scene: PathBuf,
    data: PathBuf,
    _tmp: tempfile::TempDir,
}

/// The [`Room`], or `None` (after a SKIP line) without the test encoder.
fn ready_room(test: &str) -> Option<Room> {
    let encoder = lightsplat_text::test_encoder_or_skip(test)?;
    let tmp = tempfile::tempdir().unwrap();
    let scene = tmp.path().join("room");
    let spec = SynthSpec {
        gaussians: 30_000,
        views: 12,
        width: 120,
        height: 90,
        images: false,
        ..SynthSpec::preset(SynthPreset::Tiny, 3)
    };
    synth::generate(&scene, &spec, &encoder, &|_, _, _| {}).unwrap();
    let queries = lightsplat_bench::eval::read_queries(&scene.join("gt/queries.json")).unwrap();
    let data = tmp.path().join("data");
    let c = client();
    let s = Server::start(&data, &[], &[]);
    let r = upload(&c, &s, tar_gz(&scene), "?name=room&noise=50");
    assert_eq!(r.status().as_u16(), 202);
    let location = r.headers()["location"].to_str().unwrap().to_string();
    let accepted: Value = r.json().unwrap();
    let id = accepted["id"].as_str().unwrap().to_string();
    let ready = wait_status(&c, &s, &id, "ready");
    let truth = lightsplat_bench::eval::read_truth(&scene).unwrap().unwrap();
    let gt_size = |q: &&lightsplat_bench::eval::EvalQuery| {
        truth
            .gaussian_object
            .iter()
            .filter(|&&o| o >= 0 && q.gt_objects.contains(&(o as u32)))
            .count()
    };
    let q = queries
        .iter()
        .filter(|q| q.text != "wall" && q.text != "floor")
        .max_by_key(|q| gt_size(q))
        .unwrap()
        .clone();
    Some(Room {
        s,
        c,
        id,
        location,
        accepted,
        ready,
        encoder,
        queries,
        q,
        truth,
        scene,
        data,
        _tmp: tmp,
    })
}

impl Room {
    /// The JSON answer of `select?q=<the query>&mode=multi&format=json`.
    fn select_json(&self) -> Value {
        let url = format!(
            "/scenes/{}/select?q={}&mode=multi&format=json",
            self.id, self.q.text
        );
        self.c.get(self.s.url(&url)).send().unwrap().json().unwrap()
    }
}

/// A zip of the same scene is accepted too; DELETE removes it (404, its directory gone), and
/// it stays deleted across a restart.
#[test]
fn a_zip_upload_is_accepted_and_delete_removes_it_for_good() {
    let Some(room) = ready_room("server zip and delete") else {
        return;
    };
    let Room {
        s,
        c,
        id,
        scene,
        data,
        ..
    } = room;
    let r = c
        .post(s.url("/scenes?noise=50"))
        .header("content-type", "application/zip")
        .body(zip_of(&scene))
        .send()
        .unwrap();
    let zip_id = accepted_id(r);
    let list: Value = c.get(s.url("/scenes")).send().unwrap().json().unwrap();
    assert_eq!(list["scenes"].as_array().unwrap().len(), 2);
    assert_eq!(
        c.delete(s.url(&format!("/scenes/{zip_id}")))
            .send()
            .unwrap()
            .status()
            .as_u16(),
        204
    );
    let (status, code, _) = error_code(c.get(s.url(&format!("/scenes/{zip_id}"))).send().unwrap());
    assert_eq!((status, code.as_str()), (404, "not_found"));
    assert!(!data.join("scenes").join(&zip_id).exists());

    s.stop();
    let s = Server::start(&data, &[], &[]);
    let again = c
        .get(s.url(&format!("/scenes/{id}")))
        .send()
        .unwrap()
        .status()
        .as_u16();
    assert_eq!(again, 200);
    let list: Value = c.get(s.url("/scenes")).send().unwrap().json().unwrap();
    assert_eq!(
        list["scenes"].as_array().unwrap().len(),
        1,
        "the deleted scene stays deleted"
    );
    s.stop();
}

/// Restart on the same data: the scene is still there and answers the same.
#[test]
fn a_restart_keeps_the_scene_answering_the_same() {
    let Some(room) = ready_room("server restart") else {
        return;
    };
    let json_sel = room.select_json();
    let Room {
        s, c, id, q, data, ..
    } = room;
    s.stop();
    let s = Server::start(&data, &[], &[]);
    let again: Value = c
        .get(s.url(&format!("/scenes/{id}/select?q={}&mode=multi", q.text)))
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(again["indices"], json_sel["indices"]);
    assert_eq!(again["clusters"], json_sel["clusters"]);
    s.stop();
}

#[test]
fn a_job_killed_or_stopped_mid_run_completes_after_restart() {
    let tmp = tempfile::tempdir().unwrap();
    small_toy(&tmp.path().join("toy"));
    let data = tmp.path().join("data");
    let c = client();
    // Each job waits 60 s before it starts: long enough to be killed while "running".
    let s = Server::start(&data, &[], &[("LIGHTSPLAT_JOB_DELAY_MS", "60000")]);
    let r = upload(&c, &s, tar_gz(&tmp.path().join("toy")), "?noise=20");
    let id = accepted_id(r);
    let running = wait_status(&c, &s, &id, "running");
    assert_eq!(running["attempts"], 1);
    s.kill();
    // SIGTERM while the job runs: the server exits promptly and leaves the job queued.
    let s = Server::start(&data, &[], &[("LIGHTSPLAT_JOB_DELAY_MS", "60000")]);
    let running = wait_status(&c, &s, &id, "running");
    assert_eq!(running["attempts"], 2);
    s.stop();
    let record: Value = serde_json::from_slice(
        &std::fs::read(data.join("scenes").join(&id).join("scene.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(record["status"], "queued", "{record}");
    let s = Server::start(&data, &[], &[]);
    let ready = wait_status(&c, &s, &id, "ready");
    assert_eq!(ready["attempts"], 3, "{ready}");
    let r = c
        .post(s.url(&format!("/scenes/{id}/select")))
        .json(&json!({"embedding": vec![1.0f32; 64]}))
        .send()
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    s.stop();
}

/// `method=refined` on upload: the job runs the refinements asked for and the status says which.
#[test]
fn an_upload_can_ask_for_the_refined_method() {
    let tmp = tempfile::tempdir().unwrap();
    small_toy(&tmp.path().join("toy"));
    let c = client();
    let s = Server::start(&tmp.path().join("data"), &[], &[]);
    let r = upload(
        &c,
        &s,
        tar_gz(&tmp.path().join("toy")),
        "?noise=20&method=refined&without=coverage",
    );
    let id = accepted_id(r);
    let ready = wait_status(&c, &s, &id, "ready");
    let refine = &ready["params"]["refine"];
    assert_eq!(refine["composite"], true, "{ready}");
    assert_eq!(refine["merge"], true, "{ready}");
    assert_eq!(refine["coverage"], false, "{ready}");
    assert_eq!(refine["covis"], false, "{ready}");
    assert!(ready["counts"]["clusters_before_merge"].is_u64(), "{ready}");
    s.stop();
}

#[test]
fn a_full_queue_answers_429_with_retry_after() {
    let tmp = tempfile::tempdir().unwrap();
    small_toy(&tmp.path().join("toy"));
    let body = tar_gz(&tmp.path().join("toy"));
    let data = tmp.path().join("data");
    let c = client();
    let s = Server::start(
        &data,
        &["--queue", "1", "--workers", "1"],
        &[("LIGHTSPLAT_JOB_DELAY_MS", "60000")],
    );
    let first = upload(&c, &s, body.clone(), "?noise=20");
    let first = accepted_id(first);
    wait_status(&c, &s, &first, "running");
    let second = upload(&c, &s, body.clone(), "?noise=20");
    assert_eq!(second.status().as_u16(), 202, "one job may wait");
    let r = upload(&c, &s, body, "?noise=20");
    assert_eq!(r.status().as_u16(), 429);
    assert_eq!(r.headers()["retry-after"], "5");
    let (_, code, _) = error_code(r);
    assert_eq!(code, "queue_full");
    // Deleting the running job cancels it; the waiting one starts.
    assert_eq!(
        c.delete(s.url(&format!("/scenes/{first}")))
            .send()
            .unwrap()
            .status()
            .as_u16(),
        204
    );
    s.stop();
}

#[test]
fn a_scene_that_fails_to_distill_says_why_in_the_uploads_own_paths() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let s = Server::start(&data, &[], &[]);
    let c = client();
    broken_toy(&tmp.path().join("toy"));
    let r = upload(&c, &s, tar_gz(&tmp.path().join("toy")), "?name=broken");
    let id = accepted_id(r);
    let v = wait_status(&c, &s, &id, "failed");
    let message = v["error"]["message"].as_str().unwrap();
    assert_eq!(v["error"]["code"], "invalid_scene", "{v}");
    assert!(
        message.starts_with("scene/language_features/frame_00001_s.npy: level 3 has mask id"),
        "{message}"
    );
    let root = data.display().to_string();
    assert!(
        !message.contains(&root),
        "the server's data path leaks: {message}"
    );
    s.stop();
}

/// The tests that only read the [`Room`], sharing one: in a module of their own, so that the
/// test runner (which goes by name) runs them one after another and the room outlives each.
mod room {
    use super::*;

    /// The [`Room`] the tests that only read it share (see [`Shared`]); `None` after a SKIP
    /// line without the test encoder.
    static ROOM: Shared<Option<Room>> = Shared::new();

    fn shared_room(test: &str) -> std::sync::Arc<Option<Room>> {
        ROOM.get(|| ready_room(test))
    }

    /// An upload is answered 202 with its `Location` and `queued`, then becomes ready under its
    /// name with its counts and resident bytes.
    #[test]
    fn an_upload_is_queued_then_ready_under_its_name() {
        let held = shared_room("server upload/select");
        let Some(room) = &*held else {
            return;
        };
        let Room {
            id,
            location,
            accepted: v,
            ready,
            ..
        } = room;
        assert_eq!(location, &format!("/scenes/{id}"));
        assert_eq!(v["status"], "queued");
        assert_eq!(ready["name"], "room");
        assert!(ready["counts"]["clusters"].as_u64().unwrap() > 5, "{ready}");
        assert!(ready["resident_bytes"].as_u64().unwrap() >= 60_000);
    }

    /// json, u32, bitmask: the same selection, and it hits the query's objects mostly.
    #[test]
    fn select_answers_alike_as_json_u32_and_bitmask_and_hits_its_objects() {
        let held = shared_room("server select formats");
        let Some(room) = &*held else {
            return;
        };
        let Room {
            s, c, id, q, truth, ..
        } = room;
        let sel_url = |fmt: &str| {
            s.url(&format!(
                "/scenes/{id}/select?q={}&mode=multi&format={fmt}",
                q.text
            ))
        };
        let json_sel: Value = c.get(sel_url("json")).send().unwrap().json().unwrap();
        let indices: Vec<u32> = json_sel["indices"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as u32)
            .collect();
        assert!(!indices.is_empty());
        assert_eq!(json_sel["count"].as_u64().unwrap() as usize, indices.len());
        let n = json_sel["gaussians"].as_u64().unwrap() as usize;
        assert_eq!(n, 30_000);
        let r = c.get(sel_url("u32")).send().unwrap();
        assert_eq!(r.headers()["content-type"], "application/octet-stream");
        assert_eq!(
            r.headers()["x-lightsplat-count"].to_str().unwrap(),
            indices.len().to_string()
        );
        let raw = r.bytes().unwrap();
        let from_u32: Vec<u32> = raw
            .chunks_exact(4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        assert_eq!(from_u32, indices);
        let bits = c.get(sel_url("bitmask")).send().unwrap().bytes().unwrap();
        assert_eq!(bits.len(), n.div_ceil(8));
        let from_bits: Vec<u32> = (0..n as u32)
            .filter(|&i| bits[i as usize / 8] & (1 << (i % 8)) != 0)
            .collect();
        assert_eq!(from_bits, indices);
        // The selection hits the query's objects mostly.
        let on = indices
            .iter()
            .filter(|&&i| {
                let o = truth.gaussian_object[i as usize];
                o >= 0 && q.gt_objects.contains(&(o as u32))
            })
            .count();
        assert!(
            on * 2 > indices.len(),
            "{}: {on} of {}",
            q.text,
            indices.len()
        );
    }

    /// `format=png` from a training camera: a real PNG of the camera's size; the overlay is RGB;
    /// an unknown camera is a 400 naming it.
    #[test]
    fn select_as_png_is_the_cameras_size_and_its_overlay_rgb() {
        let held = shared_room("server select png");
        let Some(room) = &*held else {
            return;
        };
        let Room { s, c, id, q, .. } = room;
        let r = c
            .get(s.url(&format!(
                "/scenes/{id}/select?q={}&format=png&camera=frame_00002",
                q.text
            )))
            .send()
            .unwrap();
        assert_eq!(r.status().as_u16(), 200);
        assert_eq!(r.headers()["content-type"], "image/png");
        let png = r.bytes().unwrap();
        let decoder = png::Decoder::new(std::io::Cursor::new(png.to_vec()));
        let reader = decoder.read_info().unwrap();
        assert_eq!((reader.info().width, reader.info().height), (120, 90));
        assert_eq!(reader.info().color_type, png::ColorType::Grayscale);
        let r = c
            .get(s.url(&format!(
                "/scenes/{id}/select?q={}&format=png&camera=frame_00002&overlay=true",
                q.text
            )))
            .send()
            .unwrap();
        let reader = png::Decoder::new(std::io::Cursor::new(r.bytes().unwrap().to_vec()))
            .read_info()
            .unwrap();
        assert_eq!(reader.info().color_type, png::ColorType::Rgb);
        let (status, code, msg) = error_code(
            c.get(s.url(&format!("/scenes/{id}/select?q=x&format=png&camera=nope")))
                .send()
                .unwrap(),
        );
        assert_eq!((status, code.as_str()), (400, "bad_request"), "{msg}");
        assert!(msg.contains("nope"), "{msg}");
    }

    /// POST with the embedding the encoder gives for the text, or with the text: the GET's answer.
    #[test]
    fn select_by_posted_embedding_or_text_answers_as_get() {
        let held = shared_room("server select post");
        let Some(room) = &*held else {
            return;
        };
        let json_sel = room.select_json();
        let Room { s, c, id, q, .. } = room;
        let post: Value = c
            .post(s.url(&format!("/scenes/{id}/select")))
            .json(&json!({"embedding": q.embedding, "mode": "multi"}))
            .send()
            .unwrap()
            .json()
            .unwrap();
        assert_eq!(post["indices"], json_sel["indices"]);
        let post_text: Value = c
            .post(s.url(&format!("/scenes/{id}/select")))
            .json(&json!({"text": q.text, "mode": "multi"}))
            .send()
            .unwrap()
            .json()
            .unwrap();
        assert_eq!(post_text["indices"], json_sel["indices"]);
    }

    /// segment: the JSON counts and the u16 labels agree.
    #[test]
    fn segment_counts_agree_with_its_u16_labels() {
        let held = shared_room("server segment");
        let Some(room) = &*held else {
            return;
        };
        let n = room.select_json()["gaussians"].as_u64().unwrap() as usize;
        let Room {
            s, c, id, queries, ..
        } = room;
        let classes: Vec<&str> = queries.iter().map(|q| q.text.as_str()).collect();
        let seg: Value = c
            .post(s.url(&format!("/scenes/{id}/segment")))
            .json(&json!({"classes": classes}))
            .send()
            .unwrap()
            .json()
            .unwrap();
        let labels = c
            .post(s.url(&format!("/scenes/{id}/segment")))
            .json(&json!({"classes": classes, "format": "u16"}))
            .send()
            .unwrap()
            .bytes()
            .unwrap();
        assert_eq!(labels.len(), 2 * n);
        let labels: Vec<u16> = labels
            .chunks_exact(2)
            .map(|b| u16::from_le_bytes([b[0], b[1]]))
            .collect();
        for (k, class) in seg["classes"].as_array().unwrap().iter().enumerate() {
            let count = labels.iter().filter(|&&l| l as usize == k).count();
            assert_eq!(class["gaussians"].as_u64().unwrap() as usize, count);
        }
        assert_eq!(
            seg["unlabeled"].as_u64().unwrap() as usize,
            labels.iter().filter(|&&l| l == u16::MAX).count()
        );
    }

    /// The field download is the file on disk.
    #[test]
    fn the_field_download_is_the_file_on_disk() {
        let held = shared_room("server field download");
        let Some(room) = &*held else {
            return;
        };
        let Room { s, c, id, data, .. } = room;
        let field = c
            .get(s.url(&format!("/scenes/{id}/field")))
            .send()
            .unwrap()
            .bytes()
            .unwrap();
        let on_disk =
            std::fs::read(data.join("scenes").join(id).join("field/field.safetensors")).unwrap();
        assert_eq!(field.to_vec(), on_disk);
    }

    /// negatives: ranked by LERF's relevancy, the same as the core's answer on the field on disk
    /// with the same encoder; GET and POST (a list) agree; without negatives, by cosine; bad
    /// lists are 400.
    #[test]
    fn negatives_rank_by_relevancy_as_the_core_does() {
        let held = shared_room("server negatives");
        let Some(room) = &*held else {
            return;
        };
        let json_sel = room.select_json();
        let Room {
            s,
            c,
            id,
            q,
            data,
            encoder,
            ..
        } = room;
        let (disk_field, _) =
            lightsplat_core::field::Field::load(&data.join("scenes").join(id).join("field"))
                .unwrap();
        let expected = common::canonical_relevant_selection(&disk_field, encoder, &q.text);
        let phrases = lightsplat_core::query::CANONICAL_NEGATIVES
            .map(String::from)
            .to_vec();
        let relevant: Value = c
            .get(s.url(&format!(
                "/scenes/{id}/select?q={}&mode=multi&negatives=canonical",
                q.text
            )))
            .send()
            .unwrap()
            .json()
            .unwrap();
        assert_eq!(relevant["negatives"], json!(phrases));
        assert_eq!(relevant["indices"], json!(expected.indices));
        let ids = |v: &Value| -> Vec<u64> {
            v["clusters"]
                .as_array()
                .unwrap()
                .iter()
                .map(|c| c["id"].as_u64().unwrap())
                .collect()
        };
        assert_eq!(
            ids(&relevant),
            expected
                .clusters
                .iter()
                .map(|c| c.id as u64)
                .collect::<Vec<_>>()
        );
        for cl in relevant["clusters"].as_array().unwrap() {
            let score = cl["score"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&score), "relevancy {score}");
        }
        let posted: Value = c
            .post(s.url(&format!("/scenes/{id}/select")))
            .json(&json!({"text": q.text, "mode": "multi", "negatives": phrases}))
            .send()
            .unwrap()
            .json()
            .unwrap();
        assert_eq!(posted["indices"], relevant["indices"]);
        assert_eq!(
            json_sel["negatives"],
            Value::Null,
            "without negatives: by cosine"
        );
        for bad in [
            "negatives=",
            "negatives=a,,b",
            &format!("negatives={}", "x".repeat(300)),
        ] {
            let (status, code, msg) = error_code(
                c.get(s.url(&format!("/scenes/{id}/select?q={}&{bad}", q.text)))
                    .send()
                    .unwrap(),
            );
            assert_eq!(
                (status, code.as_str()),
                (400, "bad_request"),
                "{bad}: {msg}"
            );
            assert!(msg.contains("negative"), "{msg}");
        }
    }

    /// /metrics counts the ready scene and the select queries.
    #[test]
    fn metrics_count_the_ready_scene_and_select_queries() {
        let held = shared_room("server metrics");
        let Some(room) = &*held else {
            return;
        };
        room.select_json();
        let Room { s, c, .. } = room;
        let metrics = c.get(s.url("/metrics")).send().unwrap().text().unwrap();
        assert!(
            metrics.contains("lightsplat_scenes{state=\"ready\"} 1"),
            "{metrics}"
        );
        assert!(
            metrics.contains("lightsplat_query_seconds_count{kind=\"select\"}"),
            "{metrics}"
        );
    }
}
