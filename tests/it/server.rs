//! The query server end to end: the real binary on an ephemeral port with a temporary data
//! directory, driven over HTTP with reqwest.

use crate::common;

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use reqwest::blocking::Client;
use serde_json::{json, Value};

use lightsplat_bench::synth::{self, SynthPreset, SynthSpec};
use lightsplat_bench::toy::{write_toy_scene, ToySpec};

pub(crate) struct Server {
    child: Child,
    pub(crate) base: String,
}

impl Server {
    pub(crate) fn start(data: &Path, args: &[&str], env: &[(&str, &str)]) -> Server {
        // LIGHTSPLAT_TEST_BIN: another build of the server (an older release), to check that a
        // regression test fails without its fix.
        let bin = std::env::var_os("LIGHTSPLAT_TEST_BIN")
            .filter(|b| !b.is_empty())
            .unwrap_or_else(|| env!("CARGO_BIN_EXE_lightsplat").into());
        let mut cmd = Command::new(bin);
        cmd.args(["serve", "--addr", "127.0.0.1:0", "--data"])
            .arg(data)
            .args(args);
        for (k, v) in env {
            cmd.env(k, v);
        }
        Server::spawn(cmd)
    }

    /// Runs `cmd` (a `serve` command line, possibly under a wrapper such as strace) and waits
    /// for the address it prints.
    fn spawn(mut cmd: Command) -> Server {
        // LIGHTSPLAT_TEST_LOG (e.g. info): the servers' log filter when chasing a failure.
        let log = std::env::var("LIGHTSPLAT_TEST_LOG").unwrap_or_else(|_| "warn".into());
        cmd.env("RUST_LOG", log)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit());
        let mut child = cmd.spawn().expect("start lightsplat serve");
        let stdout = child.stdout.take().expect("stdout");
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if let Some(addr) = line.strip_prefix("listening on ") {
                    let _ = tx.send(addr.to_string());
                }
            }
        });
        let base = rx
            .recv_timeout(Duration::from_secs(120))
            .expect("the server printed its address");
        Server { child, base }
    }

    /// The server's process id (for its memory figures in /proc).
    pub(crate) fn pid(&self) -> u32 {
        self.child.id()
    }

    pub(crate) fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    /// SIGTERM, then wait (graceful shutdown).
    pub(crate) fn stop(mut self) {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let deadline = Instant::now() + Duration::from_secs(30);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        panic!("the server did not stop within 30 s of SIGTERM");
    }

    /// kill -9.
    pub(crate) fn kill(mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

pub(crate) fn client() -> Client {
    Client::builder()
        .timeout(Duration::from_secs(120))
        .build()
        .expect("http client")
}

/// tar.gz of `dir` with its files under a top folder `scene/`.
pub(crate) fn tar_gz(dir: &Path) -> Vec<u8> {
    let gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    let mut b = tar::Builder::new(gz);
    b.append_dir_all("scene", dir).unwrap();
    b.into_inner().unwrap().finish().unwrap()
}

fn zip_of(dir: &Path) -> Vec<u8> {
    let mut w = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default();
    for p in common::files_under(dir) {
        let rel = p.strip_prefix(dir).unwrap().to_str().unwrap().to_string();
        w.start_file(rel, opts).unwrap();
        w.write_all(&std::fs::read(&p).unwrap()).unwrap();
    }
    w.finish().unwrap().into_inner()
}

pub(crate) fn small_toy(dir: &Path) {
    let spec = ToySpec {
        gaussians_per_object: 600,
        views: 8,
        width: 96,
        height: 72,
        ..ToySpec::default()
    };
    write_toy_scene(dir, &spec).unwrap();
}

/// A toy scene whose upload is accepted but whose distillation fails: one view's mask ids
/// break the LangSplat level ranges (level 0's first pixel takes an id far above the rest).
pub(crate) fn broken_toy(dir: &Path) {
    small_toy(dir);
    let mut seg: Vec<PathBuf> = std::fs::read_dir(dir.join("language_features"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.to_string_lossy().ends_with("_s.npy"))
        .collect();
    seg.sort();
    let path = &seg[0];
    let mut bytes = std::fs::read(path).unwrap();
    // .npy v1: magic (6), version (2), header length (u16 LE), header; then the f32 data.
    assert_eq!(&bytes[..6], b"\x93NUMPY");
    let header = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    let data = 10 + header;
    bytes[data..data + 4].copy_from_slice(&5000.0f32.to_le_bytes());
    std::fs::write(path, bytes).unwrap();
}

/// A raw upload that promises `length` bytes of gzip, sends `sent` of them (a gzip magic and
/// zeros), and leaves the socket open: an upload stalled mid-body.
fn stalled_upload(addr: &str, length: usize, sent: usize) -> std::net::TcpStream {
    let mut sock = std::net::TcpStream::connect(addr).unwrap();
    write!(
        sock,
        "POST /scenes HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/gzip\r\nContent-Length: {length}\r\n\r\n"
    )
    .unwrap();
    let mut body = vec![0u8; sent.max(2)];
    body[0] = 0x1f;
    body[1] = 0x8b;
    sock.write_all(&body).unwrap();
    sock.flush().unwrap();
    sock
}

pub(crate) fn upload(
    c: &Client,
    s: &Server,
    body: Vec<u8>,
    query: &str,
) -> reqwest::blocking::Response {
    c.post(s.url(&format!("/scenes{query}")))
        .header("content-type", "application/gzip")
        .body(body)
        .send()
        .unwrap()
}

/// The id of an upload answered 202 (any other status fails the test with the answer).
pub(crate) fn accepted_id(r: reqwest::blocking::Response) -> String {
    let status = r.status().as_u16();
    assert_eq!(status, 202, "upload not accepted: {:?}", r.text());
    r.json::<Value>().unwrap()["id"]
        .as_str()
        .unwrap()
        .to_string()
}

/// Uploads `archive`, waits until its scene is ready, and downloads its field.
fn distilled_field(c: &Client, s: &Server, archive: Vec<u8>, query: &str) -> Vec<u8> {
    let r = upload(c, s, archive, query);
    let id = accepted_id(r);
    wait_status(c, s, &id, "ready");
    c.get(s.url(&format!("/scenes/{id}/field")))
        .send()
        .unwrap()
        .bytes()
        .unwrap()
        .to_vec()
}

pub(crate) fn wait_status(c: &Client, s: &Server, id: &str, want: &str) -> Value {
    let deadline = Instant::now() + Duration::from_secs(300);
    loop {
        let v: Value = c
            .get(s.url(&format!("/scenes/{id}")))
            .send()
            .unwrap()
            .json()
            .unwrap();
        let status = v["status"].as_str().unwrap_or("").to_string();
        if status == want {
            return v;
        }
        assert!(
            !(status == "failed" && want != "failed"),
            "scene {id} failed: {v}"
        );
        assert!(Instant::now() < deadline, "scene {id} still {status}: {v}");
        std::thread::sleep(Duration::from_millis(100));
    }
}

pub(crate) fn error_code(r: reqwest::blocking::Response) -> (u16, String, String) {
    let status = r.status().as_u16();
    let v: Value = r.json().unwrap_or(Value::Null);
    (
        status,
        v["error"]["code"].as_str().unwrap_or("").to_string(),
        v["error"]["message"].as_str().unwrap_or("").to_string(),
    )
}

fn entries(dir: &Path) -> Vec<PathBuf> {
    std::fs::read_dir(dir)
        .map(|d| d.flatten().map(|e| e.path()).collect())
        .unwrap_or_default()
}

#[test]
fn upload_poll_select_every_format_and_survive_a_restart() {
    let Some(encoder) = lightsplat_text::test_encoder_or_skip("server upload/select") else {
        return;
    };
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
    let v: Value = r.json().unwrap();
    let id = v["id"].as_str().unwrap().to_string();
    assert_eq!(location, format!("/scenes/{id}"));
    assert_eq!(v["status"], "queued");
    let ready = wait_status(&c, &s, &id, "ready");
    assert_eq!(ready["name"], "room");
    assert!(ready["counts"]["clusters"].as_u64().unwrap() > 5, "{ready}");
    assert!(ready["resident_bytes"].as_u64().unwrap() >= 60_000);

    // json, u32, bitmask: the same selection. The query: the class with the most Gaussians
    // among the furniture (a small object in this 12-view room is barely seen).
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
        .unwrap();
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

    // png from a training camera: a real PNG of the camera's size; the overlay is RGB.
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

    // POST with the embedding the encoder gives for the text: the same answer.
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

    // segment: json counts and u16 labels agree.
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

    // The field download is the file on disk.
    let field = c
        .get(s.url(&format!("/scenes/{id}/field")))
        .send()
        .unwrap()
        .bytes()
        .unwrap();
    let on_disk = std::fs::read(
        data.join("scenes")
            .join(&id)
            .join("field/field.safetensors"),
    )
    .unwrap();
    assert_eq!(field.to_vec(), on_disk);

    // negatives: ranked by LERF's relevancy, the same as the core's answer on the field on
    // disk with the same encoder; GET and POST (a list) agree; bad lists are 400.
    let (disk_field, _) =
        lightsplat_core::field::Field::load(&data.join("scenes").join(&id).join("field")).unwrap();
    let expected = common::canonical_relevant_selection(&disk_field, &encoder, &q.text);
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

    // A zip of the same scene is accepted too; DELETE removes it.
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

    let metrics = c.get(s.url("/metrics")).send().unwrap().text().unwrap();
    assert!(
        metrics.contains("lightsplat_scenes{state=\"ready\"} 1"),
        "{metrics}"
    );
    assert!(
        metrics.contains("lightsplat_query_seconds_count{kind=\"select\"}"),
        "{metrics}"
    );

    // Restart on the same data: the scene is still there and answers the same.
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
    let list: Value = c.get(s.url("/scenes")).send().unwrap().json().unwrap();
    assert_eq!(
        list["scenes"].as_array().unwrap().len(),
        1,
        "the deleted scene stays deleted"
    );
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

/// A tar with one entry whose raw name is `name` (the tar crate's builder refuses `..`).
fn raw_tar(name: &str, kind: tar::EntryType, data: &[u8]) -> Vec<u8> {
    let mut b = tar::Builder::new(Vec::new());
    let mut h = tar::Header::new_gnu();
    h.as_old_mut().name[..name.len()].copy_from_slice(name.as_bytes());
    h.set_entry_type(kind);
    h.set_size(data.len() as u64);
    h.set_mode(0o644);
    h.set_cksum();
    b.append(&h, data).unwrap();
    b.into_inner().unwrap()
}

#[test]
fn bad_uploads_get_4xx_and_the_server_stays_healthy() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let c = client();
    let s = Server::start(
        &data,
        &["--max-unpacked", "3000000", "--max-upload", "2000000"],
        &[],
    );
    let mut bomb = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
    bomb.write_all(&raw_tar(
        "scene/big.npy",
        tar::EntryType::Regular,
        &vec![0u8; 8 << 20],
    ))
    .unwrap();
    let bomb = bomb.finish().unwrap();
    assert!(bomb.len() < 100_000);
    let missing = {
        let mut b = tar::Builder::new(Vec::new());
        let mut h = tar::Header::new_gnu();
        h.set_size(5);
        h.set_mode(0o644);
        h.set_cksum();
        b.append_data(&mut h, "scene/README.txt", &b"hello"[..])
            .unwrap();
        b.into_inner().unwrap()
    };
    let cases: Vec<(&str, Vec<u8>, &str, u16, &str)> = vec![
        (
            "traversal",
            raw_tar("../../evil.txt", tar::EntryType::Regular, b"x"),
            "application/x-tar",
            400,
            "bad_archive",
        ),
        (
            "absolute",
            raw_tar("/tmp/evil.txt", tar::EntryType::Regular, b"x"),
            "application/x-tar",
            400,
            "bad_archive",
        ),
        (
            "symlink",
            raw_tar("scene/link", tar::EntryType::Symlink, b""),
            "application/x-tar",
            400,
            "bad_archive",
        ),
        (
            "device",
            raw_tar("scene/dev", tar::EntryType::Char, b""),
            "application/x-tar",
            400,
            "bad_archive",
        ),
        ("bomb", bomb, "application/gzip", 413, "too_large"),
        (
            "missing files",
            missing,
            "application/x-tar",
            400,
            "bad_archive",
        ),
        (
            "garbage",
            b"this is not an archive at all".to_vec(),
            "application/octet-stream",
            400,
            "bad_archive",
        ),
        ("empty", Vec::new(), "application/gzip", 400, "bad_archive"),
        (
            "too large",
            vec![0u8; 2_500_000],
            "application/gzip",
            413,
            "too_large",
        ),
        (
            "wrong type",
            b"{}".to_vec(),
            "application/json",
            415,
            "unsupported_media_type",
        ),
    ];
    for (what, body, ct, want_status, want_code) in cases {
        let r = c
            .post(s.url("/scenes"))
            .header("content-type", ct)
            .body(body)
            .send()
            .unwrap();
        let (status, code, msg) = error_code(r);
        assert_eq!(
            (status, code.as_str()),
            (want_status, want_code),
            "{what}: {msg}"
        );
        assert!(!msg.is_empty(), "{what}");
        // Messages name the upload's files, never the server's own directories.
        let data_dir = tmp.path().display().to_string();
        assert!(
            !msg.contains(&data_dir) && !msg.contains("staging"),
            "{what}: {msg}"
        );
        let h = c.get(s.url("/healthz")).send().unwrap();
        assert_eq!(h.status().as_u16(), 200, "after {what}");
    }
    let (status, code, msg) = error_code(
        c.post(s.url("/scenes?noise=-3"))
            .body(vec![1])
            .send()
            .unwrap(),
    );
    assert_eq!((status, code.as_str()), (400, "bad_request"), "{msg}");
    let (status, code, msg) = error_code(
        c.post(s.url("/scenes?bogus=1"))
            .body(vec![1])
            .send()
            .unwrap(),
    );
    assert_eq!((status, code.as_str()), (400, "bad_request"), "{msg}");
    for (query, names) in [
        ("method=fast", "fast"),
        ("method=refined&without=speed", "speed"),
        ("without=merge", "method=refined"),
    ] {
        let (status, code, msg) = error_code(
            c.post(s.url(&format!("/scenes?{query}")))
                .body(vec![1])
                .send()
                .unwrap(),
        );
        assert_eq!(
            (status, code.as_str()),
            (400, "bad_request"),
            "{query}: {msg}"
        );
        assert!(msg.contains(names), "{query}: {msg}");
    }
    assert!(
        entries(&data.join("scenes")).is_empty(),
        "nothing was registered"
    );
    assert!(
        entries(&data.join("staging")).is_empty(),
        "staging cleaned up"
    );
    assert!(!tmp.path().join("evil.txt").exists() && !Path::new("/tmp/evil.txt").exists());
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
fn api_key_unknown_scene_dimension_mismatch_and_every_documented_route() {
    let tmp = tempfile::tempdir().unwrap();
    small_toy(&tmp.path().join("toy"));
    let key_file = tmp.path().join("key");
    std::fs::write(&key_file, "correct-horse-battery-staple\n").unwrap();
    let data = tmp.path().join("data");
    let c = client();
    let s = Server::start(&data, &["--api-key-file", key_file.to_str().unwrap()], &[]);
    let auth = "Bearer correct-horse-battery-staple";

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
            .header("authorization", auth)
            .send()
            .unwrap()
            .status()
            .as_u16(),
        200
    );

    let (status, code, _) = error_code(
        c.get(s.url("/scenes/0123456789abcdef"))
            .header("authorization", auth)
            .send()
            .unwrap(),
    );
    assert_eq!((status, code.as_str()), (404, "not_found"));
    let (status, code, _) = error_code(
        c.get(s.url("/scenes/..%2F..%2Fetc/select?q=x"))
            .header("authorization", auth)
            .send()
            .unwrap(),
    );
    assert_eq!(status, 404, "{code}");

    // A 64-dimensional scene: text through the 512-d encoder and a 512-d embedding are 422.
    let r = c
        .post(s.url("/scenes?noise=20"))
        .header("authorization", auth)
        .header("content-type", "application/gzip")
        .body(tar_gz(&tmp.path().join("toy")))
        .send()
        .unwrap();
    let id = accepted_id(r);
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let v: Value = c
            .get(s.url(&format!("/scenes/{id}")))
            .header("authorization", auth)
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
    let r = c
        .post(s.url(&format!("/scenes/{id}/select")))
        .header("authorization", auth)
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
        .header("authorization", auth)
        .send()
        .unwrap();
    let (status, code, msg) = error_code(r);
    if code != "encoder_unavailable" || std::env::var_os("REQUIRE_ORT").is_some() {
        assert_eq!(
            (status, code.as_str()),
            (422, "dimension_mismatch"),
            "{msg}"
        );
        assert!(msg.contains("512") && msg.contains("64"), "{msg}");
    }
    let (status, code, _) = error_code(
        c.get(s.url(&format!("/scenes/{id}/select?q=chair&mode=top1&delta=0.1")))
            .header("authorization", auth)
            .send()
            .unwrap(),
    );
    assert_eq!((status, code.as_str()), (400, "bad_request"));

    // Every operation in openapi.yaml reaches a handler (no 404 no_route, no 405), the edit
    // routes with a kept edit.
    let r = c
        .post(s.url(&format!("/scenes/{id}/edits")))
        .header("authorization", auth)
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
        .header("authorization", auth)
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
                .header("authorization", auth)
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

/// LangSplat's two folders, as the upstream tools write them (a data folder with sparse/0 and
/// language_features/, a model folder with cameras.json and point_cloud/iteration_N/ for two
/// iterations): distilled with `-s/-m` on the command line and uploaded as an archive of the
/// two folders, they give the same field, byte for byte; the highest iteration is taken.
#[test]
fn two_folder_layout_gives_the_same_field_from_the_cli_and_an_upload() {
    let tmp = tempfile::tempdir().unwrap();
    let synth_dir = tmp.path().join("synth");
    let encoder = match lightsplat_text::test_encoder_or_skip("two-folder layout") {
        Some(e) => e,
        None => return,
    };
    let spec = SynthSpec {
        images: false,
        dim: encoder.dim(),
        ..SynthSpec::preset(SynthPreset::Tiny, 6)
    };
    synth::generate(&synth_dir, &spec, &encoder, &|_, _, _| {}).unwrap();
    let room = tmp.path().join("room");
    let (data, model) = (room.join("room"), room.join("room-output"));
    let mv = |from: &str, to: &Path| {
        std::fs::create_dir_all(to.parent().unwrap()).unwrap();
        std::fs::rename(synth_dir.join(from), to).unwrap();
    };
    mv("sparse", &data.join("sparse"));
    mv("language_features", &data.join("language_features"));
    mv("gt", &data.join("gt"));
    mv("cameras.json", &model.join("cameras.json"));
    mv(
        "point_cloud.ply",
        &model.join("point_cloud/iteration_30000/point_cloud.ply"),
    );
    // An earlier iteration with other Gaussians: must not be the one taken.
    let early = tmp.path().join("early");
    small_toy(&early);
    std::fs::create_dir_all(model.join("point_cloud/iteration_7000")).unwrap();
    std::fs::rename(
        early.join("point_cloud.ply"),
        model.join("point_cloud/iteration_7000/point_cloud.ply"),
    )
    .unwrap();

    let field = tmp.path().join("field");
    let o = Command::new(env!("CARGO_BIN_EXE_lightsplat"))
        .args(["distill", "-s"])
        .arg(&data)
        .arg("-m")
        .arg(&model)
        .args(["--noise", "50", "--backend", "cpu", "--out"])
        .arg(&field)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains("iteration 30000, the highest of 7000, 30000") && err.contains("cameras.json"),
        "{err}"
    );
    let meta: Value =
        serde_json::from_slice(&std::fs::read(field.join("meta.json")).unwrap()).unwrap();
    assert_eq!(meta["scene"]["ply_iteration"], 30000, "{meta}");
    assert_eq!(
        meta["scene"]["ply"],
        "point_cloud/iteration_30000/point_cloud.ply"
    );
    assert_eq!(meta["scene"]["camera_source"], "cameras.json");

    // Either folder alone: told which one is missing.
    for (dir, want) in [(&data, "-m MODEL"), (&model, "-s DATA")] {
        let o = Command::new(env!("CARGO_BIN_EXE_lightsplat"))
            .arg("distill")
            .arg(dir)
            .args(["--out"])
            .arg(tmp.path().join("nope"))
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            !o.status.success() && err.contains(want),
            "{}: {err}",
            dir.display()
        );
    }

    // The same two folders uploaded as one archive.
    let data_dir = tmp.path().join("data");
    let c = client();
    let s = Server::start(&data_dir, &["--backend", "cpu"], &[]);
    let gz = {
        let gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
        let mut b = tar::Builder::new(gz);
        b.append_dir_all("upload", &room).unwrap();
        b.into_inner().unwrap().finish().unwrap()
    };
    let served = distilled_field(&c, &s, gz, "?noise=50");
    let local = std::fs::read(field.join("field.safetensors")).unwrap();
    assert!(served == local, "the fields differ");

    // scripts/pack-scene.sh packs only what is needed of the two folders; the same field again.
    let packed = tmp.path().join("packed.tar.gz");
    let script = lightsplat_testkit::workspace_root().join("scripts/pack-scene.sh");
    let o = Command::new("bash")
        .arg(&script)
        .arg(&data)
        .arg(&model)
        .arg(&packed)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let served = distilled_field(&c, &s, std::fs::read(&packed).unwrap(), "?noise=50");
    assert!(served == local, "the packed upload's field differs");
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
    let s = Server::start(&tmp.path().join("data"), &["--backend", "cpu"], &[]);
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
        assert!(
            std::env::var_os("REQUIRE_ORT").is_none(),
            "REQUIRE_ORT is set but the server has no text encoder: {ready}"
        );
        eprintln!("SKIP: text encoder unavailable: {ready}");
        return;
    }
    let r = c
        .get(s.url(&format!("/scenes/{id}/select?q=chair")))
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
        c.get(s.url(&format!("/scenes/{id}/select?q=chair&strict=true")))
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

/// The vertex count in a binary PLY's header.
fn ply_vertex_count(bytes: &[u8]) -> usize {
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .expect("a PLY header");
    let header = String::from_utf8_lossy(&bytes[..end]);
    header
        .lines()
        .find_map(|l| l.strip_prefix("element vertex "))
        .and_then(|n| n.trim().parse().ok())
        .expect("element vertex N")
}

fn header_usize(r: &reqwest::blocking::Response, name: &str) -> usize {
    r.headers()[name].to_str().unwrap().parse().unwrap()
}

/// Edits and exports over HTTP: the answered PLY is byte for byte the CLI's for the same
/// selection and operations; a kept edit renders, answers select/segment/export, survives a
/// restart and is deleted with its scene; bad edits get 400/422 naming what is wrong.
#[test]
fn edits_and_exports_over_http_match_the_cli_and_kept_edits_persist() {
    let tmp = tempfile::tempdir().unwrap();
    let toy = tmp.path().join("toy");
    small_toy(&toy);
    let data = tmp.path().join("data");
    let c = client();
    let s = Server::start(&data, &[], &[]);
    let r = upload(&c, &s, tar_gz(&toy), "?noise=20");
    let id = accepted_id(r);
    let status = wait_status(&c, &s, &id, "ready");
    let n = status["counts"]["gaussians"].as_u64().unwrap() as usize;
    let original = std::fs::read(toy.join("point_cloud.ply")).unwrap();

    // The scene's PLY, as uploaded.
    let r = c.get(s.url(&format!("/scenes/{id}/ply"))).send().unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert_eq!(r.headers()["content-type"], "application/octet-stream");
    assert_eq!(r.bytes().unwrap().to_vec(), original);
    assert_eq!(ply_vertex_count(&original), n);

    // An edit answered as a PLY equals `lightsplat edit` on the same field and scene.
    let field_dir = data.join("scenes").join(&id).join("field");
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
        let out = tmp.path().join("cli.ply");
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_lightsplat"));
        cmd.arg("edit")
            .arg(&field_dir)
            .arg("--scene")
            .arg(&toy)
            .args(["--clusters", "0", "--out"])
            .arg(&out);
        for op in cli_ops {
            cmd.args(["--op", op]);
        }
        let st = cmd.status().unwrap();
        assert!(st.success());
        assert_eq!(
            body,
            std::fs::read(&out).unwrap(),
            "server vs CLI for {ops}"
        );
        if cli_ops == &vec!["remove"] {
            assert_eq!(written, n - selected);
        } else {
            assert_eq!(written, n);
        }
    }

    // Bad edits: named, 4xx, nothing kept.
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
    let (status, code, _) = error_code(
        c.post(s.url("/scenes/0123456789abcdef/edits"))
            .json(&json!({"selection": {"clusters": [0]}, "ops": [{"op": "remove"}]}))
            .send()
            .unwrap(),
    );
    assert_eq!((status, code.as_str()), (404, "not_found"));

    // A kept edit: recolor cluster 0 and move it.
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
    let edit: Value = r.json().unwrap();
    let eid = edit["id"].as_str().unwrap().to_string();
    assert_eq!(location, format!("/scenes/{id}/edits/{eid}"));
    assert_eq!(edit["gaussians"].as_u64().unwrap() as usize, n);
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
    assert_eq!(ply_vertex_count(&edit_ply), n);
    assert_ne!(edit_ply, original);

    // The edit renders differently from the scene, and only where cluster 0 was or went.
    let png = |path: &str| {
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
    };
    let before = png(&format!("/scenes/{id}/render?camera=frame_00002"));
    let after = png(&format!("{location}/render?camera=frame_00002"));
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

    // The edit answers queries like a scene: an embedding selects the same Gaussians as on
    // the scene (the edit kept them all, in order).
    let embedding: Vec<f32> = (0..64).map(|i| ((i * 7 % 13) as f32) - 6.0).collect();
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
    assert_eq!(seg["gaussians"].as_u64().unwrap() as usize, n);

    // Exports: labels add two properties to every Gaussian; colours keep the count;
    // the selection alone has what the selection picked.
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
    assert_eq!(ply_vertex_count(&labels), n);
    let colours = export(&format!("{location}/export"), json!({"as": "colors"}));
    assert_eq!(ply_vertex_count(&colours), n);
    let alone = export(
        &format!("/scenes/{id}/export"),
        json!({"as": "selection", "selection": {"clusters": [0]}}),
    );
    // GET takes the same export in the query string.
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
        .get(s.url(&format!("{location}/export?as=colours")))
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

    // Nothing staged is left behind.
    assert!(
        entries(&data.join("staging")).is_empty(),
        "{:?}",
        entries(&data.join("staging"))
    );

    // A restart keeps the edit.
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

#[test]
fn viewer_pages_cameras_cluster_ids_and_ranged_ply() {
    let tmp = tempfile::tempdir().unwrap();
    let s = Server::start(&tmp.path().join("data"), &["--demo"], &[]);
    let c = client();
    wait_status(&c, &s, "demo", "ready");

    // The pages: the app when it was built into the binary, else how to build it.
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

    // Cameras: intrinsics, world-to-camera pose, and the centre −Rᵀt.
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

    // Cluster ids: one u16 per Gaussian; a query's selection is exactly its clusters' members.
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

    // The PLY, whole and by range.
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

    // The compact .splat: 32 bytes per Gaussian in PLY order, the PLY's values quantized.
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
    s.stop();
}

#[test]
fn archive_metadata_bombs_are_refused_without_allocating_them() {
    let tmp = tempfile::tempdir().unwrap();
    let s = Server::start(&tmp.path().join("data"), &["--max-entries", "1000"], &[]);
    let c = client();
    // A GNU long-name entry declaring 1 GiB, 1 KiB of it present, gzipped to ~1 KB.
    let mut h = tar::Header::new_gnu();
    h.as_old_mut().name[..13].copy_from_slice(b"././@LongLink");
    h.set_entry_type(tar::EntryType::GNULongName);
    h.set_size(1 << 30);
    h.set_cksum();
    let mut t = h.as_bytes().to_vec();
    t.extend_from_slice(&[b'a'; 1024]);
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    gz.write_all(&t).unwrap();
    let r = upload(&c, &s, gz.finish().unwrap(), "");
    let (status, code, message) = error_code(r);
    assert_eq!((status, code.as_str()), (400, "bad_archive"), "{message}");
    assert!(message.contains("declares 1073741824 bytes"), "{message}");

    // A zip whose directory record claims 60 000 entries: refused before it is parsed.
    let mut w = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    w.start_file("scene/a.txt", zip::write::SimpleFileOptions::default())
        .unwrap();
    w.write_all(b"hello").unwrap();
    let mut z = w.finish().unwrap().into_inner();
    let at = z.len() - 22;
    z[at + 8..at + 10].copy_from_slice(&60000u16.to_le_bytes());
    z[at + 10..at + 12].copy_from_slice(&60000u16.to_le_bytes());
    let r = c
        .post(s.url("/scenes"))
        .header("content-type", "application/zip")
        .body(z)
        .send()
        .unwrap();
    let (status, code, message) = error_code(r);
    assert_eq!((status, code.as_str()), (400, "bad_archive"), "{message}");
    assert!(message.contains("more than 1000 entries"), "{message}");
    // Nothing was left in staging.
    assert!(entries(&tmp.path().join("data/staging")).is_empty());
    s.stop();
}

#[test]
fn an_upload_stopped_by_the_request_timeout_leaves_nothing_in_staging() {
    use std::io::Read;
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let s = Server::start(&data, &["--request-timeout", "2"], &[]);
    let addr = s.base.trim_start_matches("http://").to_string();
    // Promise 10 MB, send 1 MB of a gzip stream, then stall.
    let mut sock = stalled_upload(&addr, 10_000_000, 1 << 20);
    let staging = data.join("staging");
    let deadline = Instant::now() + Duration::from_secs(10);
    while entries(&staging).is_empty() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(!entries(&staging).is_empty(), "the upload was never staged");
    // The timeout answers (408) and the partial file goes with it.
    sock.set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let mut answer = [0u8; 64];
    let n = sock.read(&mut answer).unwrap_or(0);
    let head = String::from_utf8_lossy(&answer[..n]).to_string();
    assert!(head.starts_with("HTTP/1.1 408"), "{head:?}");
    let deadline = Instant::now() + Duration::from_secs(5);
    while !entries(&staging).is_empty() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(
        entries(&staging).is_empty(),
        "left behind: {:?}",
        entries(&staging)
    );
    drop(sock);
    s.stop();
}

#[test]
fn bearer_scheme_is_case_insensitive_and_scene_names_are_bounded_printable_text() {
    let tmp = tempfile::tempdir().unwrap();
    let key_file = tmp.path().join("key");
    std::fs::write(&key_file, "k3y-for-the-scheme-test\n").unwrap();
    let s = Server::start(
        &tmp.path().join("data"),
        &["--api-key-file", key_file.to_str().unwrap()],
        &[],
    );
    let c = client();
    for scheme in ["Bearer", "bearer", "BEARER", "BeArEr"] {
        let r = c
            .get(s.url("/scenes"))
            .header("authorization", format!("{scheme} k3y-for-the-scheme-test"))
            .send()
            .unwrap();
        assert_eq!(r.status().as_u16(), 200, "{scheme}");
    }
    for wrong in [
        "Basic k3y-for-the-scheme-test",
        "Bearerk3y-for-the-scheme-test",
        "k3y-for-the-scheme-test",
    ] {
        let r = c
            .get(s.url("/scenes"))
            .header("authorization", wrong)
            .send()
            .unwrap();
        assert_eq!(r.status().as_u16(), 401, "{wrong}");
    }
    let auth = "bearer k3y-for-the-scheme-test";
    small_toy(&tmp.path().join("toy"));
    let body = tar_gz(&tmp.path().join("toy"));
    for (name, why) in [
        ("room%0Aforged%20log%20line", "control character"),
        (&"n".repeat(300)[..], "longer than 256"),
    ] {
        let r = c
            .post(s.url(&format!("/scenes?name={name}")))
            .header("authorization", auth)
            .header("content-type", "application/gzip")
            .body(body.clone())
            .send()
            .unwrap();
        let (status, code, message) = error_code(r);
        assert_eq!((status, code.as_str()), (400, "bad_request"), "{message}");
        assert!(message.contains(why), "{message}");
    }
    let r = c
        .post(s.url("/scenes?name=a%20room%20%C3%A9t%C3%A9"))
        .header("authorization", auth)
        .header("content-type", "application/gzip")
        .body(body)
        .send()
        .unwrap();
    assert_eq!(r.status().as_u16(), 202);
    assert_eq!(r.json::<Value>().unwrap()["name"], "a room été");
    s.stop();
}

#[test]
fn a_broken_or_empty_ply_is_refused_at_upload_not_failed_later() {
    let tmp = tempfile::tempdir().unwrap();
    let s = Server::start(&tmp.path().join("data"), &[], &[]);
    let c = client();
    let good = tmp.path().join("good");
    small_toy(&good);
    let ply = std::fs::read(good.join("point_cloud.ply")).unwrap();
    let header_end = ply.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let header = String::from_utf8_lossy(&ply[..header_end]).to_string();
    let count_line = header
        .lines()
        .find(|l| l.starts_with("element vertex"))
        .unwrap()
        .to_string();
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("truncated", ply[..ply.len() - 100].to_vec(), "truncated"),
        (
            "ascii",
            header.replace("binary_little_endian", "ascii").into_bytes(),
            "only binary_little_endian",
        ),
        (
            "empty",
            header.replace(&count_line, "element vertex 0").into_bytes(),
            "holds no Gaussians",
        ),
        (
            "huge count",
            [
                header
                    .replace(&count_line, "element vertex 4000000000")
                    .as_bytes(),
                &ply[header_end..],
            ]
            .concat(),
            "truncated",
        ),
    ];
    for (what, bytes, words) in cases {
        let dir = tmp.path().join(what.replace(' ', "-"));
        small_toy(&dir);
        std::fs::write(dir.join("point_cloud.ply"), bytes).unwrap();
        let (status, code, message) = error_code(upload(&c, &s, tar_gz(&dir), ""));
        assert_eq!(
            (status, code.as_str()),
            (400, "bad_archive"),
            "{what}: {message}"
        );
        assert!(message.contains(words), "{what}: {message}");
        assert!(
            !message.contains(&tmp.path().display().to_string()),
            "{message}"
        );
    }
    let v: Value = c.get(s.url("/scenes")).send().unwrap().json().unwrap();
    assert_eq!(v["scenes"].as_array().unwrap().len(), 0, "{v}");
    s.stop();
}

/// A socket that opens a request head and never finishes it (slowloris).
fn unfinished_head(addr: &str) -> std::net::TcpStream {
    let mut sock = std::net::TcpStream::connect(addr).unwrap();
    write!(sock, "GET /healthz HTTP/1.1\r\nHost: {addr}\r\nX-Slow: ").unwrap();
    sock.flush().unwrap();
    sock
}

#[test]
fn slow_headers_are_closed_and_cannot_starve_the_health_check() {
    use std::io::Read;
    let tmp = tempfile::tempdir().unwrap();
    let s = Server::start(
        &tmp.path().join("data"),
        &["--header-timeout", "1", "--max-connections", "8"],
        &[],
    );
    let addr = s.base.trim_start_matches("http://").to_string();
    // Twice the connection cap of unfinished heads.
    let mut slow: Vec<_> = (0..16).map(|_| unfinished_head(&addr)).collect();
    // The health check still answers: the heads time out after 1 s and free their slots.
    let started = Instant::now();
    let r = client().get(s.url("/healthz")).send().unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert!(
        started.elapsed() < Duration::from_secs(10),
        "/healthz took {:?}",
        started.elapsed()
    );
    // Every slow socket was closed by the server (end of stream or a reset), none answered 200.
    for sock in &mut slow {
        sock.set_read_timeout(Some(Duration::from_secs(10)))
            .unwrap();
        let mut buf = [0u8; 256];
        let n = sock.read(&mut buf).unwrap_or(0);
        let head = String::from_utf8_lossy(&buf[..n]).to_string();
        assert!(!head.contains(" 200 "), "a slow head was served: {head:?}");
        if n > 0 {
            // hyper may say 408 before closing; after it the stream must end.
            let rest = sock.read(&mut buf).unwrap_or(0);
            assert_eq!(rest, 0, "the connection stayed open after {head:?}");
        }
    }
    // An idle keep-alive connection is closed too, 1 s after its response.
    let mut idle = std::net::TcpStream::connect(&addr).unwrap();
    write!(idle, "GET /healthz HTTP/1.1\r\nHost: {addr}\r\n\r\n").unwrap();
    idle.set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let mut buf = [0u8; 1024];
    let n = idle.read(&mut buf).unwrap();
    assert!(String::from_utf8_lossy(&buf[..n]).starts_with("HTTP/1.1 200"));
    let started = Instant::now();
    let rest = idle.read(&mut buf).unwrap_or(0);
    assert_eq!(rest, 0);
    assert!(
        started.elapsed() < Duration::from_secs(5),
        "idle connection held {:?}",
        started.elapsed()
    );
    s.stop();
}

#[test]
fn sigterm_with_a_slow_client_exits_within_the_shutdown_grace() {
    let tmp = tempfile::tempdir().unwrap();
    let mut s = Server::start(
        &tmp.path().join("data"),
        &["--shutdown-grace", "1", "--header-timeout", "60"],
        &[],
    );
    let addr = s.base.trim_start_matches("http://").to_string();
    // An upload whose body trickles in: a request in flight that would never end by itself.
    let mut sock = stalled_upload(&addr, 10_000_000, 2);
    std::thread::sleep(Duration::from_millis(300));
    let started = Instant::now();
    let _ = Command::new("kill")
        .args(["-TERM", &s.child.id().to_string()])
        .status();
    let deadline = Instant::now() + Duration::from_secs(15);
    let mut exited = false;
    while Instant::now() < deadline {
        if let Ok(Some(_)) = s.child.try_wait() {
            exited = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
        // Keep the client alive and slow.
        let _ = sock.write_all(&[0]);
    }
    assert!(
        exited,
        "still running 15 s after SIGTERM with a slow client"
    );
    assert!(
        started.elapsed() < Duration::from_secs(6),
        "exited {:?} after SIGTERM (grace 1 s)",
        started.elapsed()
    );
    // Nothing of the unfinished upload is left in staging.
    assert!(entries(&tmp.path().join("data/staging")).is_empty());
}

#[test]
fn readyz_hides_the_model_path_without_the_key_and_a_refused_upload_gets_a_json_401_and_close() {
    use std::io::Read;
    let tmp = tempfile::tempdir().unwrap();
    let key_file = tmp.path().join("key");
    std::fs::write(&key_file, "k3y-for-the-readyz-test\n").unwrap();
    let model = tmp.path().join("secret-models/missing.onnx");
    let s = Server::start(
        &tmp.path().join("data"),
        &[
            "--api-key-file",
            key_file.to_str().unwrap(),
            "--model",
            model.to_str().unwrap(),
        ],
        &[],
    );
    let c = client();
    let open: Value = c.get(s.url("/readyz")).send().unwrap().json().unwrap();
    assert_eq!(open["text_encoder"]["available"], false, "{open}");
    let shown = open["text_encoder"]["error"].as_str().unwrap();
    assert!(
        !shown.contains("secret-models") && !shown.contains(".onnx"),
        "{open}"
    );
    let keyed: Value = c
        .get(s.url("/readyz"))
        .bearer_auth("k3y-for-the-readyz-test")
        .send()
        .unwrap()
        .json()
        .unwrap();
    let detail = keyed["text_encoder"]["error"].as_str().unwrap();
    assert!(detail.contains("missing.onnx"), "{keyed}");

    // An upload without the key: a JSON 401, and the connection is closed after it (its body
    // was not read, so the connection cannot carry another request).
    let addr = s.base.trim_start_matches("http://").to_string();
    let mut sock = std::net::TcpStream::connect(&addr).unwrap();
    write!(
        sock,
        "POST /scenes HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/gzip\r\nContent-Length: 4096\r\n\r\n"
    )
    .unwrap();
    sock.write_all(&[0u8; 4096]).unwrap();
    sock.flush().unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(10)))
        .unwrap();
    let mut answer = Vec::new();
    let mut buf = [0u8; 4096];
    loop {
        match sock.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => answer.extend_from_slice(&buf[..n]),
            Err(e) => panic!(
                "reading the answer: {e} after {:?}",
                String::from_utf8_lossy(&answer)
            ),
        }
    }
    let text = String::from_utf8_lossy(&answer).to_string();
    assert!(text.starts_with("HTTP/1.1 401"), "{text:?}");
    assert!(text.contains("\"unauthorized\""), "{text:?}");
    assert!(
        text.to_ascii_lowercase().contains("connection: close"),
        "{text:?}"
    );
    s.stop();
}

/// Bytes of every file under `dir`.
fn tree_bytes(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .map(|d| {
            d.flatten()
                .map(|e| match e.file_type() {
                    Ok(t) if t.is_dir() => tree_bytes(&e.path()),
                    _ => e.metadata().map(|m| m.len()).unwrap_or(0),
                })
                .sum()
        })
        .unwrap_or(0)
}

#[test]
fn concurrent_uploads_share_one_staging_budget() {
    let tmp = tempfile::tempdir().unwrap();
    let scene = tmp.path().join("toy");
    small_toy(&scene);
    let body = tar_gz(&scene);
    // Room for the toy alone (its body and what it unpacks to) and 256 KiB more.
    let limit = body.len() as u64 + tree_bytes(&scene) + (256 << 10);
    let data = tmp.path().join("data");
    let s = Server::start(&data, &["--max-staging", &limit.to_string()], &[]);
    let addr = s.base.trim_start_matches("http://").to_string();
    // Upload A stalls holding 1 MiB of body.
    let stalled = stalled_upload(&addr, 10_000_000, 1 << 20);
    let staging = data.join("staging");
    let deadline = Instant::now() + Duration::from_secs(10);
    while tree_bytes(&staging) < (1 << 20) && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(tree_bytes(&staging) >= 1 << 20, "upload A was never staged");
    // Upload B fits alone but not beside A: 429 staging_full with Retry-After, nothing recorded.
    let c = client();
    let send = || upload(&c, &s, body.clone(), "?name=b&noise=20");
    let r = send();
    assert_eq!(r.status().as_u16(), 429);
    assert!(r.headers().get("retry-after").is_some());
    let v: Value = r.json().unwrap();
    assert_eq!(v["error"]["code"], "staging_full", "{v}");
    assert!(
        v["error"]["message"]
            .as_str()
            .unwrap()
            .contains("--max-staging"),
        "{v}"
    );
    let list: Value = c.get(s.url("/scenes")).send().unwrap().json().unwrap();
    assert_eq!(list["scenes"].as_array().map(Vec::len), Some(0), "{list}");
    // A goes away; its bytes are given back and B is accepted.
    drop(stalled);
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut last = 0;
    while Instant::now() < deadline {
        let r = send();
        last = r.status().as_u16();
        if last == 202 {
            break;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    assert_eq!(last, 202, "B was not accepted once A was gone");
    s.stop();
}

/// Sends `head` (a whole request without a body) on a fresh connection and returns the status
/// and the JSON body of the answer.
fn raw_request(addr: &str, head: &[u8]) -> (u16, Value) {
    use std::io::Read;
    let mut sock = std::net::TcpStream::connect(addr).unwrap();
    sock.write_all(head).unwrap();
    sock.set_read_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    let mut answer = Vec::new();
    let _ = sock.read_to_end(&mut answer);
    let text = String::from_utf8_lossy(&answer).to_string();
    let status = text
        .split(' ')
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(0);
    let body = text.split("\r\n\r\n").nth(1).unwrap_or("");
    (
        status,
        serde_json::from_str(body).unwrap_or_else(|_| json!({"not json": body})),
    )
}

/// The answers the frameworks give themselves (an id that is not UTF-8, a body past the JSON
/// limit, a long URI, many or large headers, the request timeout) are JSON errors too.
#[test]
fn framework_errors_are_json_with_their_status() {
    let tmp = tempfile::tempdir().unwrap();
    let s = Server::start(&tmp.path().join("data"), &["--request-timeout", "1"], &[]);
    let addr = s.base.trim_start_matches("http://").to_string();
    let c = client();

    let r = c.get(s.url("/scenes/%FF/select?q=a")).send().unwrap();
    let (status, code, message) = error_code(r);
    assert_eq!((status, code.as_str()), (400, "bad_request"), "{message}");
    assert!(message.contains("UTF-8"), "{message}");

    // Past the JSON body limit: 413 in JSON, not axum's text.
    let body = vec![b' '; lightsplat_server::api::MAX_JSON_BODY + 1];
    let r = c
        .post(s.url("/scenes/abc/select"))
        .header("content-type", "application/json")
        .body(body)
        .send()
        .unwrap();
    let (status, code, _) = error_code(r);
    assert_eq!((status, code.as_str()), (413, "too_large"));

    let long = format!(
        "GET /scenes?{} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n",
        "a".repeat(lightsplat_server::envelope::MAX_URI_BYTES + 1)
    );
    let (status, v) = raw_request(&addr, long.as_bytes());
    assert_eq!(
        (status, &v["error"]["code"]),
        (414, &json!("uri_too_long")),
        "{v}"
    );

    let many: String = (0..150).map(|i| format!("X-H{i}: 1\r\n")).collect();
    let head = format!("GET /healthz HTTP/1.1\r\nHost: x\r\n{many}Connection: close\r\n\r\n");
    let (status, v) = raw_request(&addr, head.as_bytes());
    assert_eq!(
        (status, &v["error"]["code"]),
        (431, &json!("headers_too_large")),
        "{v}"
    );

    let big = "b".repeat(lightsplat_server::envelope::MAX_HEADER_BYTES + 1);
    let head =
        format!("GET /healthz HTTP/1.1\r\nHost: x\r\nX-Big: {big}\r\nConnection: close\r\n\r\n");
    let (status, v) = raw_request(&addr, head.as_bytes());
    assert_eq!(
        (status, &v["error"]["code"]),
        (431, &json!("headers_too_large")),
        "{v}"
    );

    // A body that stops arriving runs into --request-timeout: 408 in JSON.
    let mut sock = stalled_upload(&addr, 1 << 20, 1000);
    sock.set_read_timeout(Some(Duration::from_secs(30)))
        .unwrap();
    let mut answer = String::new();
    {
        use std::io::Read;
        let _ = sock.read_to_string(&mut answer);
    }
    assert!(answer.starts_with("HTTP/1.1 408"), "{answer}");
    assert!(answer.contains("\"code\":\"timeout\""), "{answer}");

    // Still healthy.
    assert_eq!(
        c.get(s.url("/healthz")).send().unwrap().status().as_u16(),
        200
    );
    s.stop();
}

/// A small synthetic scene at `dir` (views of 64×48, no images), for tests about the server
/// rather than the distillation.
fn small_scene(
    dir: &Path,
    encoder: &lightsplat_text::TextEncoder,
    gaussians: usize,
    views: usize,
    seed: u64,
) -> PathBuf {
    let spec = SynthSpec {
        gaussians,
        views,
        width: 64,
        height: 48,
        images: false,
        ..SynthSpec::preset(SynthPreset::Tiny, seed)
    };
    synth::generate(dir, &spec, encoder, &|_, _, _| {}).unwrap();
    dir.to_path_buf()
}

/// `s` with every regex metacharacter escaped (for `pgrep -f`'s extended regex).
fn regex_escape(s: &str) -> String {
    s.chars()
        .flat_map(|c| {
            let special = "\\.^$|?*+()[]{}".contains(c);
            special.then_some('\\').into_iter().chain([c])
        })
        .collect()
}

/// The lines of an `strace -f -y` log, with helpers to find a call's first line.
struct Trace(Vec<String>);

impl Trace {
    /// The first line at or after `from` that contains every one of `needles`.
    fn find(&self, from: usize, needles: &[&str]) -> Option<usize> {
        (from..self.0.len()).find(|&i| needles.iter().all(|n| self.0[i].contains(n)))
    }

    fn must(&self, from: usize, needles: &[&str], what: &str) -> usize {
        self.find(from, needles).unwrap_or_else(|| {
            panic!(
                "{what}: no {needles:?} after line {from} in the trace:\n{}",
                self.0
                    .iter()
                    .filter(|l| !l.contains("<socket:") && !l.contains("<pipe:"))
                    .take(200)
                    .cloned()
                    .collect::<Vec<_>>()
                    .join("\n")
            )
        })
    }
}

/// README's claim that an acknowledged scene survives a power cut, checked on the system calls
/// the server makes (`strace`): before the 202 the unpacked files are flushed (syncfs), the
/// staged folder renamed into the scene and both directories fsynced, the new scene directory
/// fsynced into `scenes/`, and scene.json fsynced before its rename; after the job, the field's
/// files are fsynced before they are renamed, its folder fsynced into the scene, and only then
/// is the record marked ready.
#[test]
fn an_acknowledged_scene_reaches_the_disk_before_its_202() {
    let strace = Command::new("strace").arg("-V").output();
    if !strace.is_ok_and(|o| o.status.success()) {
        lightsplat_testkit::skip_or_fail::<()>(
            "REQUIRE_STRACE",
            "durability trace",
            "strace is not installed (scripts/setup.sh installs it)",
        );
        return;
    }
    let Some(encoder) = lightsplat_text::test_encoder_or_skip("durability trace") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let scene = small_scene(&tmp.path().join("room"), &encoder, 5_000, 4, 5);
    let data = tmp.path().join("data");
    let log = tmp.path().join("strace.log");
    let mut traced = Command::new("strace");
    traced
        .args(["-f", "-y", "-s", "40", "-o"])
        .arg(&log)
        .args([
            "-e",
            "trace=fsync,fdatasync,syncfs,rename,renameat,renameat2,mkdir,mkdirat,write,writev,sendto,sendmsg",
            env!("CARGO_BIN_EXE_lightsplat"),
            "serve",
            "--addr",
            "127.0.0.1:0",
            "--data",
        ])
        .arg(&data);
    let s = Server::spawn(traced);
    let c = client();
    let id = accepted_id(upload(&c, &s, tar_gz(&scene), "?noise=5"));
    wait_status(&c, &s, &id, "ready");
    // strace's own SIGKILL does not reach the traced server, and a signal to strace can leave
    // it running untraced (holding the test runner's output pipe open): signal the server
    // alone (its command line starts with the binary; strace's with `strace`), wait until it
    // is gone, and only then stop strace.
    let server_line = format!(
        "^{} serve --addr 127.0.0.1:0 --data {}$",
        regex_escape(env!("CARGO_BIN_EXE_lightsplat")),
        regex_escape(data.to_str().unwrap())
    );
    let alive = || {
        Command::new("pgrep")
            .arg("-f")
            .arg(&server_line)
            .output()
            .is_ok_and(|o| o.status.success())
    };
    assert!(alive(), "the traced server is running");
    let _ = Command::new("pkill")
        .args(["-TERM", "-f", &server_line])
        .status();
    let deadline = Instant::now() + Duration::from_secs(30);
    while alive() && Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    let stopped = !alive();
    if !stopped {
        let _ = Command::new("pkill")
            .args(["-KILL", "-f", &server_line])
            .status();
    }
    drop(s);
    assert!(
        stopped,
        "the traced server did not stop within 30 s of SIGTERM"
    );

    let text = std::fs::read_to_string(&log).unwrap();
    let t = Trace(text.lines().map(str::to_string).collect());
    let d = data.to_str().unwrap();
    let staging = format!("{d}/staging/{id}");
    let scene_dir = format!("{d}/scenes/{id}");
    let scenes_fd = format!("<{d}/scenes>");
    let scene_fd = format!("<{scene_dir}>");
    let accepted = t.must(0, &["HTTP/1.1 202"], "the 202");

    let flushed = t.must(
        0,
        &["syncfs(", &format!("<{staging}>")],
        "unpacked files flushed",
    );
    let moved = t.must(
        flushed,
        &[
            "rename",
            &format!("\"{staging}\""),
            &format!("\"{scene_dir}/input\""),
        ],
        "staged folder moved into the scene",
    );
    let input_synced = t.must(moved, &["fsync(", &scene_fd], "scene directory fsynced");
    let made_synced = t.must(
        0,
        &["fsync(", &scenes_fd],
        "scene directory fsynced into scenes/",
    );
    let record_tmp = t.must(
        moved,
        &["fsync(", &format!("{scene_dir}/.scene.json.tmp")],
        "record fsynced",
    );
    let record = t.must(
        record_tmp,
        &["rename", &format!("\"{scene_dir}/scene.json\"")],
        "record renamed",
    );
    let record_synced = t.must(record, &["fsync(", &scene_fd], "record's directory fsynced");
    for (line, what) in [
        (flushed, "syncfs"),
        (moved, "rename of the staged folder"),
        (input_synced, "fsync of the scene directory"),
        (made_synced, "fsync of scenes/"),
        (record_synced, "fsync after scene.json"),
    ] {
        assert!(
            line < accepted,
            "{what} (line {line}) after the 202 (line {accepted})"
        );
    }

    // The field: each file fsynced before its rename, the folder fsynced into the scene, and
    // the ready record written after both files.
    let field = format!("{scene_dir}/field");
    let made = t.must(
        accepted,
        &["mkdir", &format!("\"{field}\"")],
        "field folder made",
    );
    t.must(
        made,
        &["fsync(", &scene_fd],
        "field folder fsynced into the scene",
    );
    let mut last = made;
    for file in ["field.safetensors", "meta.json"] {
        let synced = t.must(made, &["fsync(", &format!("{field}/.{file}.tmp")], file);
        let renamed = t.must(synced, &["rename", &format!("\"{field}/{file}\"")], file);
        t.must(renamed, &["fsync(", &format!("<{field}>")], file);
        last = last.max(renamed);
    }
    t.must(
        last,
        &["rename", &format!("\"{scene_dir}/scene.json\"")],
        "ready record after the field",
    );
}

/// A job's memory follows its views' mask pixels, not the upload's bytes (a few MB of constant
/// 4000×3000 maps compress to nothing): views past --max-view-pixels are refused at upload.
#[test]
fn views_past_the_pixel_budget_are_refused_at_upload() {
    let Some(encoder) = lightsplat_text::test_encoder_or_skip("view pixel budget") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let scene = small_scene(&tmp.path().join("room"), &encoder, 2_000, 2, 6);
    let s = Server::start(
        &tmp.path().join("data"),
        &["--max-view-pixels", "3071"],
        &[],
    );
    let c = client();
    let (status, code, message) = error_code(upload(&c, &s, tar_gz(&scene), ""));
    assert_eq!((status, code.as_str()), (413, "too_large"), "{message}");
    assert!(
        message.contains("64×48") && message.contains("--max-view-pixels"),
        "{message}"
    );
    // Nothing staged or stored.
    assert!(entries(&tmp.path().join("data/scenes")).is_empty());
    s.stop();
    // At the budget: accepted.
    let s = Server::start(
        &tmp.path().join("data"),
        &["--max-view-pixels", "3072"],
        &[],
    );
    accepted_id(upload(&c, &s, tar_gz(&scene), ""));
    s.stop();
}
