//! The edit, export and render routes under hostile or careless clients (issue 35): each test
//! one behaviour, against the real binary serving the demo scene. With LIGHTSPLAT_TEST_BIN set to
//! an older build, the ones marked "fails on 220f42e" fail (that is how they were checked).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use reqwest::blocking::Client;
use serde_json::{json, Value};

use crate::server::{client, error_code, Server};

/// A `serve --demo` with `args`, once the demo scene is ready.
struct Demo {
    _tmp: tempfile::TempDir,
    data: PathBuf,
    s: Server,
    c: Client,
}

impl Demo {
    fn start(args: &[&str]) -> Demo {
        let tmp = tempfile::tempdir().unwrap();
        let data = tmp.path().join("data");
        let mut all = vec!["--demo"];
        all.extend_from_slice(args);
        let s = Server::start(&data, &all, &[]);
        let c = client();
        crate::server::wait_status(&c, &s, "demo", "ready");
        Demo {
            _tmp: tmp,
            data,
            s,
            c,
        }
    }

    fn url(&self, path: &str) -> String {
        self.s.url(path)
    }

    fn post(&self, path: &str, body: &Value) -> reqwest::blocking::Response {
        self.c.post(self.url(path)).json(body).send().unwrap()
    }

    /// A kept edit of the demo scene: its id.
    fn kept_edit(&self, selection: Value) -> String {
        let r = self.post(
            "/scenes/demo/edits",
            &json!({"selection": selection, "ops": [{"op": "remove"}], "store": true}),
        );
        assert_eq!(r.status().as_u16(), 201);
        let v: Value = r.json().unwrap();
        v["id"].as_str().unwrap().to_string()
    }

    fn camera(&self) -> String {
        let v: Value = self
            .c
            .get(self.url("/scenes/demo/cameras"))
            .send()
            .unwrap()
            .json()
            .unwrap();
        v["cameras"][0]["name"].as_str().unwrap().to_string()
    }

    /// Metric `name`'s value, if the server reports it.
    fn metric_if_any(&self, name: &str) -> (Option<f64>, String) {
        let text = self
            .c
            .get(self.url("/metrics"))
            .send()
            .unwrap()
            .text()
            .unwrap();
        let value = text
            .lines()
            .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse().ok());
        (value, text)
    }

    fn metric(&self, name: &str) -> f64 {
        match self.metric_if_any(name) {
            (Some(v), _) => v,
            (None, text) => panic!("no metric {name} in\n{text}"),
        }
    }

    /// A metric an older build may not have (0 then).
    fn metric_or_zero(&self, name: &str) -> f64 {
        self.metric_if_any(name).0.unwrap_or(0.0)
    }

    fn staging(&self) -> Vec<PathBuf> {
        crate::common::files_under(&self.data.join("staging"))
    }

    /// Waits until no whole-scene work runs or waits.
    fn settle(&self) {
        let deadline = Instant::now() + Duration::from_secs(60);
        while self.metric("lightsplat_whole_scene_work_pending") > 0.0 {
            assert!(Instant::now() < deadline, "whole-scene work still running");
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

/// CPU seconds the process has used (user + system).
fn cpu_seconds(pid: u32) -> f64 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    let after_name = stat.rsplit_once(')').unwrap().1;
    let fields: Vec<&str> = after_name.split_whitespace().collect();
    let ticks: f64 = fields[11].parse::<f64>().unwrap() + fields[12].parse::<f64>().unwrap();
    ticks / 100.0 // USER_HZ, 100 on Linux
}

/// Waits until the process has used (almost) no CPU for a second: its work, cut short or
/// not, is over (at most a minute).
fn wait_idle(pid: u32) {
    let deadline = Instant::now() + Duration::from_secs(60);
    let mut last = cpu_seconds(pid);
    while Instant::now() < deadline {
        std::thread::sleep(Duration::from_secs(1));
        let now = cpu_seconds(pid);
        if now - last < 0.02 {
            return;
        }
        last = now;
    }
    panic!("the server was still busy after a minute");
}

/// The process's peak resident set (VmHWM), in MiB.
fn peak_rss_mib(pid: u32) -> f64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let kib: f64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("VmHWM");
    kib / 1024.0
}

/// Finding 1 (fails on 220f42e: every abandoned edit left its `staging/*.out.ply`).
#[test]
fn abandoned_whole_scene_requests_leave_nothing_in_staging() {
    let d = Demo::start(&[]);
    let impatient = Client::builder()
        .timeout(Duration::from_millis(200))
        .build()
        .unwrap();
    let indices: Vec<u32> = (0..30_000).map(|i| i * 2).collect();
    let body =
        json!({"selection": {"indices": indices, "dilate": 1e-30}, "ops": [{"op": "remove"}]});
    std::thread::scope(|sc| {
        for _ in 0..12 {
            sc.spawn(|| {
                // Read nothing of the answer: the client is gone after 200 ms at most.
                let _ = impatient
                    .post(d.url("/scenes/demo/edits"))
                    .json(&body)
                    .send();
            });
        }
    });
    // The work stops at its next checkpoint, or finishes: either way its file goes.
    wait_idle(d.s.pid());
    assert_eq!(d.staging(), Vec::<PathBuf>::new());
    let r = d.c.get(d.url("/healthz")).send().unwrap();
    assert_eq!(r.status().as_u16(), 200);
}

/// Finding 2 (fails on 220f42e: the record kept the 2 000 000 indices as given).
#[test]
fn an_index_selection_is_kept_as_a_count_and_a_bitmask() {
    let d = Demo::start(&[]);
    let body = json!({"selection": {"indices": vec![1u32; 2_000_000]}, "ops": [{"op": "remove"}], "store": true});
    let r = d.post("/scenes/demo/edits", &body);
    assert_eq!(r.status().as_u16(), 201);
    let created = r.text().unwrap();
    assert!(created.len() < 4096, "{} bytes", created.len());
    let v: Value = serde_json::from_str(&created).unwrap();
    assert_eq!(v["selection"], json!({"indices_count": 1}));
    assert_eq!(v["selected"], 1);
    let eid = v["id"].as_str().unwrap();
    let dir = d.data.join("scenes/demo/edits").join(eid);
    let record = std::fs::metadata(dir.join("edit.json")).unwrap().len();
    assert!(record < 4096, "edit.json is {record} bytes");
    // One bit per Gaussian of the scene (60 000).
    let bits = std::fs::read(dir.join("selection.bitmask")).unwrap();
    assert_eq!(bits.len(), 60_000 / 8);
    assert_eq!(bits[0], 0b10);
    assert!(bits[1..].iter().all(|&b| b == 0));
    let list =
        d.c.get(d.url("/scenes/demo/edits"))
            .send()
            .unwrap()
            .text()
            .unwrap();
    assert!(list.len() < 4096, "{} bytes", list.len());
}

/// Finding 3 (fails on 220f42e: 32 loads of the colours at once, no 429): concurrent overlay
/// PNGs of a new kept edit share one load of its render data, and past the whole-scene budget
/// they are told to come back.
#[test]
fn concurrent_overlay_pngs_of_a_new_edit_share_one_load() {
    let d = Demo::start(&[]);
    let eid = d.kept_edit(json!({"clusters": [1]}));
    let camera = d.camera();
    let before = peak_rss_mib(d.s.pid());
    let loads = d.metric_or_zero("lightsplat_render_data_loads_total");
    let url = d.url(&format!(
        "/scenes/demo/edits/{eid}/select?q=chair&format=png&overlay=true&camera={camera}"
    ));
    let statuses: Vec<(u16, String)> = std::thread::scope(|sc| {
        let handles: Vec<_> = (0..32)
            .map(|_| sc.spawn(|| error_code(d.c.get(&url).send().unwrap())))
            .collect();
        handles
            .into_iter()
            .map(|h| {
                let (status, code, _) = h.join().unwrap();
                (status, code)
            })
            .collect()
    });
    for (status, code) in &statuses {
        assert!(
            *status == 200 || (*status == 429 && code == "busy"),
            "{status} {code}"
        );
    }
    assert!(statuses.iter().any(|(s, _)| *s == 200), "{statuses:?}");
    // One load of the edit's colours and geometry is ~15 MiB; one each would be ~450 MiB.
    let grew = peak_rss_mib(d.s.pid()) - before;
    assert!(grew < 150.0, "peak RSS grew by {grew:.0} MiB");
    assert_eq!(d.metric("lightsplat_render_data_loads_total") - loads, 1.0);
    assert_eq!(d.metric("lightsplat_rgb_renders_total"), 1.0);
}

/// Finding 5 (fails on 220f42e: 201 with x = inf in the stored PLY).
#[test]
fn an_edit_whose_result_is_not_finite_is_refused_naming_the_operation() {
    let d = Demo::start(&[]);
    let far = json!({"op": "translate", "offset": [3e38, 0, 0]});
    let r = d.post(
        "/scenes/demo/edits",
        &json!({"selection": {"clusters": [1]}, "ops": [far, far], "store": true}),
    );
    let (status, code, msg) = error_code(r);
    assert_eq!((status, code.as_str()), (422, "invalid_edit"), "{msg}");
    assert!(msg.contains("operation 2 (translate)"), "{msg}");
    assert!(msg.contains("inf"), "{msg}");
    let r = d.post(
        "/scenes/demo/edits",
        &json!({"selection": {"clusters": [1]}, "ops": [{"op": "scale", "factor": 3e38}]}),
    );
    let (status, code, msg) = error_code(r);
    assert_eq!((status, code.as_str()), (422, "invalid_edit"), "{msg}");
    assert!(msg.contains("operation 1 (scale)"), "{msg}");
    assert!(!d.data.join("scenes/demo/edits").exists());
}

/// Findings 6 and 10 (fails on 220f42e: 500s "writing the PLY … No such file", an empty
/// `edits/` left behind): DELETE of an edit, then of the scene, racing reads and writes.
#[test]
fn delete_racing_reads_answers_404_and_leaves_nothing() {
    let d = &Demo::start(&[]);
    let camera = d.camera();
    let ok = |what: &str, (status, code, msg): (u16, String, String)| {
        assert!(
            matches!(status, 200 | 201 | 204 | 404) || (status == 429 && code == "busy"),
            "{what}: {status} {code} {msg}"
        );
    };
    for _ in 0..4 {
        let eid = d.kept_edit(json!({"clusters": [1]}));
        let base = format!("/scenes/demo/edits/{eid}");
        let reads = [
            format!("{base}/splat"),
            format!("{base}/render?camera={camera}"),
            format!("{base}/select?q=chair&format=png&camera={camera}"),
            format!("{base}/export?as=labels&classes=chair,table"),
        ];
        std::thread::scope(|sc| {
            let handles: Vec<_> = reads
                .iter()
                .map(|p| sc.spawn(move || (p, error_code(d.c.get(d.url(p)).send().unwrap()))))
                .collect();
            std::thread::sleep(Duration::from_millis(5));
            ok(
                "DELETE edit",
                error_code(d.c.delete(d.url(&base)).send().unwrap()),
            );
            for h in handles {
                let (p, answer) = h.join().unwrap();
                ok(p, answer);
            }
        });
        assert!(!d.data.join("scenes/demo/edits").join(&eid).exists());
    }
    // The scene itself, while kept edits are written and its files read.
    std::thread::scope(|sc| {
        let mut handles = Vec::new();
        for _ in 0..3 {
            handles.push(sc.spawn(|| {
                error_code(d.post(
                    "/scenes/demo/edits",
                    &json!({"selection": {"clusters": [2]}, "ops": [{"op": "remove"}], "store": true}),
                ))
            }));
        }
        for p in [
            "/scenes/demo/splat",
            "/scenes/demo/export?as=colours&classes=a,b",
        ] {
            handles.push(sc.spawn(move || error_code(d.c.get(d.url(p)).send().unwrap())));
        }
        std::thread::sleep(Duration::from_millis(5));
        ok(
            "DELETE scene",
            error_code(d.c.delete(d.url("/scenes/demo")).send().unwrap()),
        );
        for h in handles {
            ok("a read or write", h.join().unwrap());
        }
    });
    d.settle();
    assert!(!d.data.join("scenes/demo").exists());
    assert_eq!(d.staging(), Vec::<PathBuf>::new());
}

/// Finding 7 (fails on 220f42e: the 500s named `…/data/scenes/…/scene.ply`): every 5xx the
/// routes give on a kept edit whose PLY was damaged on disk, scanned for server paths.
#[test]
fn no_5xx_body_names_a_server_path() {
    let d = Demo::start(&[]);
    let eid = d.kept_edit(json!({"clusters": [1]}));
    let camera = d.camera();
    let ply = d
        .data
        .join("scenes/demo/edits")
        .join(&eid)
        .join("scene.ply");
    std::fs::File::options()
        .write(true)
        .open(&ply)
        .unwrap()
        .set_len(1000)
        .unwrap();
    let base = format!("/scenes/demo/edits/{eid}");
    let gets = [
        "splat".to_string(),
        format!("render?camera={camera}"),
        format!("select?q=chair&format=png&camera={camera}&overlay=true"),
        "export?as=labels&classes=chair".into(),
        "export?as=selection&q=chair".into(),
    ];
    let mut five = 0;
    for p in &gets {
        let r = d.c.get(d.url(&format!("{base}/{p}"))).send().unwrap();
        let status = r.status().as_u16();
        let body = r.text().unwrap();
        if status >= 500 {
            five += 1;
            let root = d.data.to_string_lossy().to_string();
            assert!(
                !body.contains(&root) && !body.contains("/scenes/demo/edits/"),
                "{p}: {body}"
            );
            assert!(body.contains("<server path>"), "{p}: {body}");
        }
    }
    assert!(five >= 3, "the damaged PLY gave only {five} 5xx answers");
}

/// Finding 8 (fails on 220f42e: any number of classes was encoded).
#[test]
fn segment_takes_at_most_max_classes() {
    let d = Demo::start(&[]);
    let classes: Vec<String> = (0..257).map(|i| format!("class {i}")).collect();
    let (status, code, msg) =
        error_code(d.post("/scenes/demo/segment", &json!({ "classes": classes })));
    assert_eq!((status, code.as_str()), (413, "too_large"), "{msg}");
    assert!(
        msg.contains("257") && msg.contains("--max-classes"),
        "{msg}"
    );
    let r = d.post(
        "/scenes/demo/segment",
        &json!({ "classes": &classes[..256] }),
    );
    assert_eq!(r.status().as_u16(), 200);
}

/// Finding 9 (fails on 220f42e: kept edits' render data was not counted nor evicted).
#[test]
fn kept_edits_render_data_counts_in_resident_bytes_and_obeys_the_budget() {
    let unbounded = Demo::start(&[]);
    let camera = unbounded.camera();
    let eid = unbounded.kept_edit(json!({"clusters": [1]}));
    let before = unbounded.metric("lightsplat_resident_bytes");
    let r = unbounded
        .c
        .get(unbounded.url(&format!("/scenes/demo/edits/{eid}/render?camera={camera}")))
        .send()
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let one_edit = unbounded.metric("lightsplat_resident_bytes") - before;
    // The edit's field and its render data (44 B of geometry per Gaussian at least).
    assert!(one_edit > 44.0 * 50_000.0, "{one_edit} bytes");
    drop(unbounded);

    // A budget of 1.5 edits: rendering three in turn keeps at most the newest and a half.
    let budget = (1.5 * one_edit) as u64;
    let d = Demo::start(&["--resident-budget", &budget.to_string()]);
    for cluster in [1, 2, 3] {
        let eid = d.kept_edit(json!({ "clusters": [cluster] }));
        let r =
            d.c.get(d.url(&format!("/scenes/demo/edits/{eid}/render?camera={camera}")))
                .send()
                .unwrap();
        assert_eq!(r.status().as_u16(), 200);
        let resident = d.metric("lightsplat_resident_bytes");
        assert!(resident <= budget as f64, "{resident} > budget {budget}");
    }
    assert!(d.metric("lightsplat_field_evictions_total") >= 2.0);
}

/// Finding 11 (fails on 220f42e: 200 with the defaults).
#[test]
fn export_refuses_the_numbers_select_and_edits_refuse() {
    let d = Demo::start(&[]);
    for (query, want_status, want_code) in [
        ("q=chair&mode=multi&delta=NaN", 400, "bad_request"),
        ("q=chair&mode=multi&delta=-1", 400, "bad_request"),
        ("q=chair&dilate=NaN", 422, "invalid_edit"),
        ("q=chair&dilate=inf", 422, "invalid_edit"),
    ] {
        let r =
            d.c.get(d.url(&format!("/scenes/demo/export?as=selection&{query}")))
                .send()
                .unwrap();
        let (status, code, msg) = error_code(r);
        assert_eq!(
            (status, code.as_str()),
            (want_status, want_code),
            "{query}: {msg}"
        );
    }
}

/// Finding 12 (fails on 220f42e: both accepted).
#[test]
fn unknown_fields_and_duplicate_keys_in_an_edit_are_refused() {
    let d = Demo::start(&[]);
    for body in [
        r#"{"selection":{"clusters":[1]},"ops":[{"op":"remove","factor":2}]}"#,
        r##"{"selection":{"clusters":[1]},"ops":[{"op":"extract","color":"#ffffff"}]}"##,
        r#"{"selection":{"clusters":[1],"clusters":[2]},"ops":[{"op":"remove"}]}"#,
        r#"{"selection":{"clusters":[1],"shape":"box"},"ops":[{"op":"remove"}]}"#,
    ] {
        let r =
            d.c.post(d.url("/scenes/demo/edits"))
                .header("content-type", "application/json")
                .body(body)
                .send()
                .unwrap();
        let (status, code, msg) = error_code(r);
        assert_eq!(
            (status, code.as_str()),
            (400, "bad_request"),
            "{body}: {msg}"
        );
    }
}

fn ranged(d: &Demo, path: &str, headers: &[(&str, String)]) -> reqwest::blocking::Response {
    let mut req = d.c.get(d.url(path));
    for (k, v) in headers {
        req = req.header(*k, v);
    }
    req.send().unwrap()
}

/// Finding 13 (fails on 220f42e: 416 and 206).
#[test]
fn ranges_follow_rfc_9110_for_long_suffixes_and_if_range() {
    let d = Demo::start(&[]);
    let whole = d.c.get(d.url("/scenes/demo/ply")).send().unwrap();
    let date = whole.headers()["last-modified"]
        .to_str()
        .unwrap()
        .to_string();
    let whole = whole.bytes().unwrap();
    let len = whole.len();
    // A suffix longer than the file is the whole file.
    let r = ranged(
        &d,
        "/scenes/demo/ply",
        &[("range", format!("bytes=-{}", len + 100))],
    );
    assert_eq!(r.status().as_u16(), 206);
    assert_eq!(
        r.headers()["content-range"],
        format!("bytes 0-{}/{len}", len - 1)
    );
    assert_eq!(r.bytes().unwrap(), whole);
    // An If-Range that is not the file's date: the whole file, 200.
    for if_range in [
        "garbage".to_string(),
        "Thu, 01 Jan 1970 00:00:00 GMT".into(),
    ] {
        let r = ranged(
            &d,
            "/scenes/demo/ply",
            &[
                ("range", "bytes=0-9".into()),
                ("if-range", if_range.clone()),
            ],
        );
        assert_eq!(r.status().as_u16(), 200, "If-Range: {if_range}");
        assert_eq!(r.bytes().unwrap().len(), len);
    }
    // The file's own date: the range.
    let r = ranged(
        &d,
        "/scenes/demo/ply",
        &[("range", "bytes=0-9".into()), ("if-range", date)],
    );
    assert_eq!(r.status().as_u16(), 206);
    assert_eq!(r.bytes().unwrap(), whole.slice(0..10));
}

/// Finding 14 (fails on 220f42e: 200 with every score 0).
#[test]
fn an_embedding_whose_norm_overflows_is_refused() {
    let d = Demo::start(&[]);
    let r = d.post(
        "/scenes/demo/select",
        &json!({"embedding": vec![1e38f32; 512]}),
    );
    let (status, code, msg) = error_code(r);
    assert_eq!(status, 400, "{code}: {msg}");
    assert!(msg.contains("overflow"), "{msg}");
}

/// Delivery 3: kept edits per scene and their bytes are capped, each naming its option.
#[test]
fn kept_edits_are_capped_in_number_and_bytes() {
    let d = Demo::start(&["--max-kept-edits", "2"]);
    let first = d.kept_edit(json!({"clusters": [1]}));
    d.kept_edit(json!({"clusters": [2]}));
    let third = json!({"selection": {"clusters": [3]}, "ops": [{"op": "remove"}], "store": true});
    let (status, code, msg) = error_code(d.post("/scenes/demo/edits", &third));
    assert_eq!((status, code.as_str()), (422, "too_many_edits"), "{msg}");
    assert!(msg.contains("--max-kept-edits"), "{msg}");
    // An answered (not kept) edit is not capped; a deleted one frees its place.
    let r = d.post(
        "/scenes/demo/edits",
        &json!({"selection": {"clusters": [3]}, "ops": [{"op": "remove"}]}),
    );
    assert_eq!(r.status().as_u16(), 200);
    let r =
        d.c.delete(d.url(&format!("/scenes/demo/edits/{first}")))
            .send()
            .unwrap();
    assert_eq!(r.status().as_u16(), 204);
    assert_eq!(d.post("/scenes/demo/edits", &third).status().as_u16(), 201);
    drop(d);

    let d = Demo::start(&["--max-kept-edit-bytes", "1000000"]);
    let (status, code, msg) = error_code(d.post("/scenes/demo/edits", &third));
    assert_eq!((status, code.as_str()), (413, "too_large"), "{msg}");
    assert!(msg.contains("--max-kept-edit-bytes"), "{msg}");
    assert!(!d.data.join("scenes/demo/edits").exists());
    assert_eq!(d.staging(), Vec::<PathBuf>::new());
}
