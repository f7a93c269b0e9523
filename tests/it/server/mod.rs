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

mod durability;
mod edits;
mod hostile_clients;
mod lifecycle;
mod photos;
mod routes;
mod uploads;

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
    pub(crate) fn spawn(mut cmd: Command) -> Server {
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

/// A fixture the tests running at the same time share: made by the first test that asks
/// while no other test holds it, dropped (its server killed, its directory removed) when the
/// last holder is done, so nothing outlives the tests and a test run alone makes its own. For
/// an expensive setup (a distillation) that several tests only read.
pub(crate) struct Shared<T>(std::sync::Mutex<std::sync::Weak<T>>);

impl<T> Shared<T> {
    pub(crate) const fn new() -> Self {
        Shared(std::sync::Mutex::new(std::sync::Weak::new()))
    }

    /// The fixture held now, or a new one from `make` (tests asking meanwhile wait for it).
    pub(crate) fn get(&self, make: impl FnOnce() -> T) -> std::sync::Arc<T> {
        let mut held = self.0.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(fixture) = held.upgrade() {
            return fixture;
        }
        let fixture = std::sync::Arc::new(make());
        *held = std::sync::Arc::downgrade(&fixture);
        fixture
    }
}

/// A server on a fresh data directory (started with `args`) with the small toy scene
/// uploaded (`query`, e.g. `?noise=20`) and distilled: where most route tests start.
pub(crate) struct ReadyToy {
    // Declared first, dropped first: the server is gone before its directory is.
    pub(crate) s: Server,
    pub(crate) c: Client,
    /// The scene's id.
    pub(crate) id: String,
    /// Its Gaussians.
    pub(crate) n: usize,
    /// The uploaded scene's folder.
    pub(crate) toy: PathBuf,
    /// The server's data directory.
    pub(crate) data: PathBuf,
    pub(crate) tmp: tempfile::TempDir,
}

pub(crate) fn ready_toy(args: &[&str], query: &str) -> ReadyToy {
    let tmp = tempfile::tempdir().unwrap();
    let toy = tmp.path().join("toy");
    small_toy(&toy);
    let data = tmp.path().join("data");
    let c = client();
    let s = Server::start(&data, args, &[]);
    let id = accepted_id(upload(&c, &s, tar_gz(&toy), query));
    let status = wait_status(&c, &s, &id, "ready");
    let n = status["counts"]["gaussians"].as_u64().unwrap() as usize;
    ReadyToy {
        s,
        c,
        id,
        n,
        toy,
        data,
        tmp,
    }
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

/// A socket that opens a request head and never finishes it (slowloris).
fn unfinished_head(addr: &str) -> std::net::TcpStream {
    let mut sock = std::net::TcpStream::connect(addr).unwrap();
    write!(sock, "GET /healthz HTTP/1.1\r\nHost: {addr}\r\nX-Slow: ").unwrap();
    sock.flush().unwrap();
    sock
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
