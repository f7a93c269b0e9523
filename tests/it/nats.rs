//! The distributed mode end to end: a real `nats-server -js` on a free loopback port with a
//! temporary store, api replicas and workers as separate `lightsplat serve --nats` processes.
//! Skipped with a message when nats-server is not installed; `REQUIRE_NATS=1` (CI) makes that a
//! failure (scripts/setup/install-system-packages.sh test installs it).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use reqwest::blocking::Client;
use serde_json::{json, Value};

use crate::server::{accepted_id, client, small_toy, tar_gz, upload, wait_status, Server};

pub(crate) fn nats_server_or_skip(what: &str) -> Option<PathBuf> {
    let found = std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|d| d.join("nats-server"))
            .find(|p| p.is_file())
    });
    if found.is_none() {
        return lightsplat_testkit::skip_or_fail(
            "REQUIRE_NATS",
            what,
            "nats-server is not on PATH (scripts/setup/install-system-packages.sh test installs it; REQUIRE_NATS=1 makes this a failure)",
        );
    }
    found
}

/// A JetStream server on a fixed loopback port (kept across restarts) with its store in a
/// temporary directory.
pub(crate) struct Nats {
    bin: PathBuf,
    port: u16,
    store: PathBuf,
    child: Option<Child>,
}

impl Nats {
    pub(crate) fn start(bin: &Path, store: &Path) -> Nats {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map(|a| a.port())
            .expect("a free port");
        let mut n = Nats {
            bin: bin.to_path_buf(),
            port,
            store: store.to_path_buf(),
            child: None,
        };
        n.up();
        n
    }

    pub(crate) fn url(&self) -> String {
        format!("nats://127.0.0.1:{}", self.port)
    }

    pub(crate) fn up(&mut self) {
        let child = Command::new(&self.bin)
            .args([
                "-js",
                "-a",
                "127.0.0.1",
                "-p",
                &self.port.to_string(),
                "-sd",
            ])
            .arg(&self.store)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start nats-server");
        self.child = Some(child);
        let deadline = Instant::now() + Duration::from_secs(20);
        while std::net::TcpStream::connect(("127.0.0.1", self.port)).is_err() {
            assert!(Instant::now() < deadline, "nats-server did not listen");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// SIGTERM, and waits for it to exit (JetStream writes its state out first).
    pub(crate) fn stop(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = Command::new("kill")
                .args(["-TERM", &c.id().to_string()])
                .status();
            let _ = c.wait();
        }
    }

    /// kill -9 (JetStream's file store keeps what it acknowledged).
    pub(crate) fn down(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Drop for Nats {
    fn drop(&mut self) {
        self.down();
    }
}

pub(crate) fn api(data: &Path, nats: &Nats) -> Server {
    Server::start(data, &["--nats", &nats.url(), "--role", "api"], &[])
}

/// A worker whose jobs wait `delay_ms` before they start (time to kill one mid-job) and that
/// is presumed dead after 2 s without a heartbeat.
pub(crate) fn worker(data: &Path, nats: &Nats, delay_ms: u64) -> Server {
    Server::start(
        data,
        &["--nats", &nats.url(), "--role", "worker", "--ack-wait", "2"],
        &[("LIGHTSPLAT_JOB_DELAY_MS", &delay_ms.to_string())],
    )
}

/// The multi selection of one embedding on `target` (a scene, or `ID/edits/EID`).
pub(crate) fn select(c: &Client, s: &Server, target: &str) -> (u16, Vec<u8>) {
    let r = c
        .post(s.url(&format!("/scenes/{target}/select")))
        .json(&json!({"embedding": vec![1.0f32; 64], "mode": "multi"}))
        .send()
        .unwrap();
    (r.status().as_u16(), r.bytes().unwrap().to_vec())
}

fn status_code(c: &Client, s: &Server, id: &str) -> u16 {
    c.get(s.url(&format!("/scenes/{id}")))
        .send()
        .map(|r| r.status().as_u16())
        .unwrap_or(0)
}

/// Which worker holds a copy of scene `id`'s input (the one that took its job).
fn holder(workers: &[(&Path, usize)], id: &str) -> Option<usize> {
    workers
        .iter()
        .find(|(data, _)| data.join("scenes").join(id).join("input").is_dir())
        .map(|(_, i)| *i)
}

#[test]
fn two_apis_two_workers_share_one_queue_and_survive_kills_and_a_nats_restart() {
    let Some(bin) = nats_server_or_skip("the distributed mode") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    small_toy(&t.join("toy"));
    let archive = tar_gz(&t.join("toy"));
    let mut nats = Nats::start(&bin, &t.join("nats"));
    let c = client();

    let a = api(&t.join("a"), &nats);
    let b = api(&t.join("b"), &nats);
    let w1 = worker(&t.join("w1"), &nats, 3000);
    let w2 = worker(&t.join("w2"), &nats, 3000);
    // A worker answers health and metrics, not the API.
    assert_eq!(
        c.get(w1.url("/healthz")).send().unwrap().status().as_u16(),
        200
    );
    assert_eq!(
        c.get(w1.url("/scenes")).send().unwrap().status().as_u16(),
        404
    );

    // Upload through A; the job runs on one worker, and B sees the same record.
    let id = accepted_id(upload(&c, &a, archive.clone(), "?noise=20"));
    let running = wait_status(&c, &b, &id, "running");
    assert_eq!(running["attempts"], 1, "{running}");
    // kill -9 the worker that took it: the job is handed to the other after the ack wait.
    let deadline = Instant::now() + Duration::from_secs(20);
    let taken = loop {
        if let Some(w) = holder(&[(&t.join("w1"), 1), (&t.join("w2"), 2)], &id) {
            break w;
        }
        assert!(Instant::now() < deadline, "no worker took the job");
        std::thread::sleep(Duration::from_millis(50));
    };
    let survivor = if taken == 1 {
        w1.kill();
        w2
    } else {
        w2.kill();
        w1
    };
    let ready = wait_status(&c, &b, &id, "ready");
    assert_eq!(
        ready["attempts"], 2,
        "the second worker finished it: {ready}"
    );
    let ready_jobs = "lightsplat_jobs_finished_total{outcome=\"ready\"}";
    assert_eq!(
        metric(&c, &survivor, ready_jobs),
        1.0,
        "the survivor ran it"
    );
    // A worker keeps no copy of a scene once its job is over (its disk does not fill up).
    let other = if taken == 1 { "w2" } else { "w1" };
    wait_until("the worker to drop its copy", 10, || {
        !t.join(other).join("scenes").join(&id).exists()
    });

    // The same answers from both replicas (each loads the field from the store).
    let (sa, from_a) = select(&c, &a, &id);
    let (sb, from_b) = select(&c, &b, &id);
    assert_eq!((sa, sb), (200, 200), "{}", String::from_utf8_lossy(&from_a));
    assert!(!from_a.is_empty());
    assert_eq!(from_a, from_b);
    let field_a = c
        .get(a.url(&format!("/scenes/{id}/field")))
        .send()
        .unwrap()
        .bytes()
        .unwrap();
    let field_b = c
        .get(b.url(&format!("/scenes/{id}/field")))
        .send()
        .unwrap()
        .bytes()
        .unwrap();
    assert_eq!(field_a, field_b);

    // A kept edit made on A is B's too: status, list, selection; deleted on B, gone on A.
    let r = c
        .post(a.url(&format!("/scenes/{id}/edits")))
        .json(&json!({
            "selection": {"embedding": vec![1.0f32; 64], "mode": "multi"},
            "ops": [{"op": "remove"}],
            "store": true
        }))
        .send()
        .unwrap();
    assert_eq!(r.status().as_u16(), 201, "{:?}", r.text());
    let mut made: Value = r.json().unwrap();
    // The 201 also carries the query's warning (null here); the record is the rest.
    made.as_object_mut().unwrap().remove("warning");
    let eid = made["id"].as_str().unwrap().to_string();
    let on_b: Value = c
        .get(b.url(&format!("/scenes/{id}/edits/{eid}")))
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(on_b, made);
    let listed: Value = c
        .get(b.url(&format!("/scenes/{id}/edits")))
        .send()
        .unwrap()
        .json()
        .unwrap();
    assert_eq!(listed["edits"][0]["id"], made["id"], "{listed}");
    let edit_target = format!("{id}/edits/{eid}");
    let edit_select = |s: &Server| select(&c, s, &edit_target);
    let (sa, edit_a) = edit_select(&a);
    assert_eq!(sa, 200);
    assert_eq!(edit_select(&b), (200, edit_a));
    let r = c
        .delete(b.url(&format!("/scenes/{id}/edits/{eid}")))
        .send()
        .unwrap();
    assert_eq!(r.status().as_u16(), 204);
    let gone = c
        .get(a.url(&format!("/scenes/{id}/edits/{eid}")))
        .send()
        .unwrap();
    assert_eq!(gone.status().as_u16(), 404);
    assert_eq!(edit_select(&a).0, 404);

    // kill -9 an api replica: the other keeps serving and accepting.
    a.kill();
    assert_eq!(select(&c, &b, &id), (200, from_b.clone()));
    let second = accepted_id(upload(&c, &b, archive.clone(), "?noise=20"));
    wait_status(&c, &b, &second, "ready");

    // NATS down: writes are refused with 503, the resident scene is still answered.
    nats.down();
    let r = upload(&c, &b, archive.clone(), "?noise=20");
    assert_eq!(r.status().as_u16(), 503, "{:?}", r.text());
    assert_eq!(select(&c, &b, &id), (200, from_b.clone()));
    assert_eq!(status_code(&c, &b, &id), 200);
    // Not ready while the store is unreachable (issue 36, finding 6).
    let r = c.get(b.url("/readyz")).send().unwrap();
    assert_eq!(r.status().as_u16(), 503);
    assert!(r.headers().contains_key("retry-after"));
    let ready: Value = r.json().unwrap();
    assert_eq!(ready["error"]["code"], "store_unavailable", "{ready}");

    // NATS back (same store): every acknowledged scene is still there, for a replica that
    // starts now as for the ones that rode out the restart.
    nats.up();
    let c_replica = api(&t.join("c"), &nats);
    let listed: Value = c
        .get(c_replica.url("/scenes"))
        .send()
        .unwrap()
        .json()
        .unwrap();
    let ids: Vec<&str> = listed["scenes"]
        .as_array()
        .map(|a| a.iter().filter_map(|s| s["id"].as_str()).collect())
        .unwrap_or_default();
    assert!(
        ids.contains(&id.as_str()) && ids.contains(&second.as_str()),
        "{listed}"
    );
    assert_eq!(select(&c, &c_replica, &id), (200, from_b.clone()));
    // B writes again once NATS is back (it reconnects by itself).
    let deadline = Instant::now() + Duration::from_secs(30);
    let third = loop {
        let r = upload(&c, &b, archive.clone(), "?noise=20");
        if r.status().as_u16() == 202 {
            break accepted_id(r);
        }
        assert!(
            Instant::now() < deadline,
            "B still refuses writes: {:?}",
            r.text()
        );
        std::thread::sleep(Duration::from_millis(500));
    };
    wait_status(&c, &c_replica, &third, "ready");

    // DELETE on one replica: the other answers 404 within a bounded time.
    let r = c.delete(b.url(&format!("/scenes/{id}"))).send().unwrap();
    assert_eq!(r.status().as_u16(), 204);
    let deadline = Instant::now() + Duration::from_secs(10);
    while status_code(&c, &c_replica, &id) != 404 {
        assert!(
            Instant::now() < deadline,
            "replica C still serves the deleted scene"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(select(&c, &c_replica, &id).0, 404);
    // And its working copy goes soon after.
    while t.join("c").join("scenes").join(&id).exists() {
        assert!(
            Instant::now() < deadline,
            "C kept its copy of the deleted scene"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    drop(survivor);
}

/// A counter of a process's /metrics (0 when absent).
pub(crate) fn metric(c: &Client, s: &Server, line_start: &str) -> f64 {
    let text = c.get(s.url("/metrics")).send().unwrap().text().unwrap();
    text.lines()
        .find_map(|l| l.strip_prefix(line_start))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(0.0)
}

pub(crate) fn wait_until(what: &str, secs: u64, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(secs);
    while !done() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn cancel_and_delete_reach_the_worker_and_a_job_whose_workers_keep_dying_fails() {
    let Some(bin) = nats_server_or_skip("the distributed mode's cancel, delete and attempts")
    else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    small_toy(&t.join("toy"));
    let archive = tar_gz(&t.join("toy"));
    let nats = Nats::start(&bin, &t.join("nats"));
    let c = client();
    let a = api(&t.join("a"), &nats);
    let canceled = "lightsplat_jobs_finished_total{outcome=\"canceled\"}";

    // Cancel on the api while the job runs on a worker: the record says canceled at once, and
    // the worker stops without writing over it.
    let w = worker(&t.join("w"), &nats, 60_000);
    let id = accepted_id(upload(&c, &a, archive.clone(), "?noise=20"));
    wait_status(&c, &a, &id, "running");
    let r = c
        .post(a.url(&format!("/scenes/{id}/cancel")))
        .send()
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    wait_until("the worker to stop the job", 20, || {
        metric(&c, &w, canceled) >= 1.0
    });
    std::thread::sleep(Duration::from_millis(500));
    let v = wait_status(&c, &a, &id, "canceled");
    assert!(v["finished"].is_u64(), "{v}");

    // Delete while the job runs: the worker drops it and its working copy; the scene stays
    // gone.
    let id = accepted_id(upload(&c, &a, archive.clone(), "?noise=20"));
    wait_status(&c, &a, &id, "running");
    let r = c.delete(a.url(&format!("/scenes/{id}"))).send().unwrap();
    assert_eq!(r.status().as_u16(), 204);
    wait_until("the worker to drop the job", 20, || {
        metric(&c, &w, canceled) >= 2.0
    });
    wait_until("the worker's copy to go", 20, || {
        !t.join("w").join("scenes").join(&id).exists()
    });
    assert_eq!(status_code(&c, &a, &id), 404);
    w.kill();

    // A job whose workers die each time: with --max-attempts 2, the third worker that takes
    // it fails it instead of trying again.
    let dying = |name: &str| {
        Server::start(
            &t.join(name),
            &[
                "--nats",
                &nats.url(),
                "--role",
                "worker",
                "--ack-wait",
                "2",
                "--max-attempts",
                "2",
            ],
            &[("LIGHTSPLAT_JOB_DELAY_MS", "60000")],
        )
    };
    let id = accepted_id(upload(&c, &a, archive.clone(), "?noise=20"));
    for (attempt, name) in [(1, "d1"), (2, "d2")] {
        let w = dying(name);
        wait_until("the job to be taken again", 30, || {
            let v: Value = c
                .get(a.url(&format!("/scenes/{id}")))
                .send()
                .unwrap()
                .json()
                .unwrap();
            v["status"] == "running" && v["attempts"] == attempt
        });
        w.kill();
    }
    let w = dying("d3");
    let failed = wait_status(&c, &a, &id, "failed");
    let message = failed["error"]["message"].as_str().unwrap_or("");
    assert!(message.contains("started 2 times"), "{failed}");
    assert_eq!(failed["attempts"], 2);
    drop(w);
}

/// Issue 36, finding 3: a cancel answered 503 while NATS is down changes nothing, on the
/// replica that answered it or anywhere else; once NATS is back, the cancel goes through and
/// both replicas agree with the store.
#[test]
fn a_cancel_refused_with_503_changes_nothing() {
    let Some(bin) = nats_server_or_skip("a cancel during a NATS outage") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    small_toy(&t.join("toy"));
    let mut nats = Nats::start(&bin, &t.join("nats"));
    let c = client();
    let a = api(&t.join("a"), &nats);
    let b = api(&t.join("b"), &nats);
    let w = worker(&t.join("w"), &nats, 120_000);
    let id = accepted_id(upload(&c, &a, tar_gz(&t.join("toy")), "?noise=20"));
    wait_status(&c, &a, &id, "running");
    wait_status(&c, &b, &id, "running");

    nats.down();
    // Once A knows the connection is down (its /readyz says so), a cancel is refused before
    // anything is sent. (One sent in the instant before, and cut off, is a different answer:
    // 503 store_outcome_unknown, since the client resends it on reconnecting.)
    wait_until("A to see NATS down", 10, || {
        c.get(a.url("/readyz"))
            .send()
            .is_ok_and(|r| r.status().as_u16() == 503)
    });
    for _ in 0..2 {
        let r = c
            .post(a.url(&format!("/scenes/{id}/cancel")))
            .send()
            .unwrap();
        let status = r.status().as_u16();
        let v: Value = r.json().unwrap_or(Value::Null);
        assert_eq!(
            (status, &v["error"]["code"]),
            (503, &json!("store_unavailable")),
            "{v}"
        );
        // Not canceled here (the second try is a 503 again, not a 409 "is canceled").
        for s in [&a, &b] {
            let v: Value = c
                .get(s.url(&format!("/scenes/{id}")))
                .send()
                .unwrap()
                .json()
                .unwrap();
            assert_eq!(v["status"], "running", "{v}");
        }
    }

    nats.up();
    let mut last: String;
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        let answer = c
            .post(a.url(&format!("/scenes/{id}/cancel")))
            .send()
            .map(|r| (r.status().as_u16(), r.text().unwrap_or_default()));
        match answer {
            Ok((200, _)) => break,
            Ok((status, body)) => last = format!("{status} {body}"),
            Err(e) => last = e.to_string(),
        }
        assert!(
            Instant::now() < deadline,
            "the cancel did not go through in 60 s once NATS was back; the last answer: {last}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    for s in [&a, &b] {
        let v = wait_status(&c, s, &id, "canceled");
        assert!(v["finished"].is_u64(), "{v}");
    }
    drop(w);
}

/// A worker that waits `save_delay_ms` between committing its field and writing its record
/// ready: the window the fencing tests stall it in or cancel it in.
fn slow_saving_worker(data: &Path, nats: &Nats, save_delay_ms: u64) -> Server {
    Server::start(
        data,
        &["--nats", &nats.url(), "--role", "worker", "--ack-wait", "2"],
        &[("LIGHTSPLAT_JOB_SAVE_DELAY_MS", &save_delay_ms.to_string())],
    )
}

/// Waits until `worker_data`'s copy of scene `id` has its field written (the job is in its
/// save window), and a little more so that the commit to NATS is done.
fn wait_field_saved(worker_data: &Path, id: &str) {
    let meta = worker_data
        .join("scenes")
        .join(id)
        .join("field")
        .join("meta.json");
    wait_until("the worker to save the field", 60, || meta.is_file());
    std::thread::sleep(Duration::from_millis(800));
}

pub(crate) fn signal(s: &Server, sig: &str) {
    let ok = Command::new("kill")
        .args([sig, &s.pid().to_string()])
        .status()
        .is_ok_and(|st| st.success());
    assert!(ok, "kill {sig}");
}

/// Issue 36, finding 1: a worker stalled after committing its field loses the job to another
/// worker; when it wakes, its refused ready write removes its own attempt's field only, and
/// the ready scene's field (the winner's) loads on every replica, a new one included. (The
/// probe's failure needs the stalled worker to write before its watch tells it of attempt 2,
/// which this schedule rarely hits: the test passed on the code before the fencing too. What
/// makes it hold is by construction: one field object per attempt, and a ready write only
/// over the writer's own running attempt.)
#[test]
fn a_stalled_worker_that_lost_its_job_never_removes_the_winners_field() {
    let Some(bin) = nats_server_or_skip("fencing a stalled worker's field") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    small_toy(&t.join("toy"));
    let nats = Nats::start(&bin, &t.join("nats"));
    let c = client();
    let a = api(&t.join("a"), &nats);
    let stalled = slow_saving_worker(&t.join("w1"), &nats, 4_000);
    let id = accepted_id(upload(&c, &a, tar_gz(&t.join("toy")), "?noise=20"));
    wait_field_saved(&t.join("w1"), &id);
    signal(&stalled, "-STOP");
    // Its heartbeats stop: after --ack-wait the job goes to another worker (attempt 2).
    let winner = worker(&t.join("w2"), &nats, 0);
    let v = wait_status(&c, &a, &id, "ready");
    assert_eq!(v["attempts"], 2, "{v}");
    signal(&stalled, "-CONT");
    // The rest of its save window (at most 3.2 s: 0.8 s of it had passed), then it writes
    // (refused) and discards what it committed.
    std::thread::sleep(Duration::from_secs(6));
    let fresh = api(&t.join("fresh"), &nats);
    for s in [&a, &fresh] {
        let v = wait_status(&c, s, &id, "ready");
        assert_eq!(v["attempts"], 2, "{v}");
        let (status, body) = select(&c, s, &id);
        assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    }
    drop(winner);
}

/// Issue 36, finding 2: a cancel answered while the job is between its field commit and its
/// ready write stays: the worker's ready write is refused, on every replica the scene reads
/// `canceled`.
#[test]
fn an_answered_cancel_wins_over_the_workers_ready_write() {
    let Some(bin) = nats_server_or_skip("cancel against a job's ready write") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    small_toy(&t.join("toy"));
    let nats = Nats::start(&bin, &t.join("nats"));
    let c = client();
    let a = api(&t.join("a"), &nats);
    let b = api(&t.join("b"), &nats);
    let w = slow_saving_worker(&t.join("w"), &nats, 3_000);
    let id = accepted_id(upload(&c, &a, tar_gz(&t.join("toy")), "?noise=20"));
    wait_field_saved(&t.join("w"), &id);
    let r = c
        .post(b.url(&format!("/scenes/{id}/cancel")))
        .send()
        .unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let v: Value = r.json().unwrap();
    assert_eq!(v["status"], "canceled", "{v}");
    // The worker's save window ends; its ready write must not land.
    let ended = |outcome: &str| {
        metric(
            &c,
            &w,
            &format!("lightsplat_jobs_finished_total{{outcome=\"{outcome}\"}}"),
        )
    };
    wait_until("the worker to end the job", 30, || {
        ended("canceled") + ended("ready") >= 1.0
    });
    let fresh = api(&t.join("fresh"), &nats);
    for s in [&a, &b, &fresh] {
        let v: Value = c
            .get(s.url(&format!("/scenes/{id}")))
            .send()
            .unwrap()
            .json()
            .unwrap();
        assert_eq!(v["status"], "canceled", "{v}");
    }
}

/// Issue 36, finding 5: what no record needs (an object of a scene whose record is gone, the
/// chunks of an upload cut off before its object was named) is removed by an api replica's
/// sweep once old enough, counted in /metrics; a ready scene's objects stay.
#[test]
fn orphans_in_the_object_store_are_swept_and_counted() {
    let Some(bin) = nats_server_or_skip("the orphan sweeper") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    small_toy(&t.join("toy"));
    let nats = Nats::start(&bin, &t.join("nats"));
    let c = client();
    let no_sweep = ["--orphan-sweep-s", "0"];
    let a = Server::start(
        &t.join("a"),
        &[&["--nats", &nats.url(), "--role", "api"][..], &no_sweep].concat(),
        &[],
    );
    let _w = worker(&t.join("w"), &nats, 0);
    let live = accepted_id(upload(&c, &a, tar_gz(&t.join("toy")), "?noise=20"));
    wait_status(&c, &a, &live, "ready");

    // The orphans, written as a replica killed mid-upload leaves them.
    let rt = tokio::runtime::Runtime::new().unwrap();
    let url = nats.url();
    let orphan = "input/0123456789abcdef.tar";
    let chunks = "$O.lightsplat-scenes.C.orphanchunksofacutupload";
    let js = rt.block_on(async {
        let client = async_nats::connect(url.as_str()).await.unwrap();
        let js = async_nats::jetstream::new(client);
        let objects = js.get_object_store("lightsplat-scenes").await.unwrap();
        objects
            .put(
                orphan,
                &mut &b"an upload whose record was never written"[..],
            )
            .await
            .unwrap();
        for _ in 0..3 {
            js.publish(chunks, vec![7u8; 1000].into())
                .await
                .unwrap()
                .await
                .unwrap();
        }
        js
    });
    let exists = |name: &str| {
        rt.block_on(async {
            let objects = js.get_object_store("lightsplat-scenes").await.unwrap();
            // A deleted object keeps a tombstone: its info says deleted.
            objects.info(name).await.is_ok_and(|i| !i.deleted)
        })
    };
    let chunks_left = || {
        rt.block_on(async {
            let stream = js.get_stream("OBJ_lightsplat-scenes").await.unwrap();
            stream.get_last_raw_message_by_subject(chunks).await.is_ok()
        })
    };
    assert!(exists(orphan) && chunks_left());

    // A sweep with the default age leaves them (they are seconds old).
    let patient = api(&t.join("patient"), &nats);
    let objects_swept = "lightsplat_orphans_removed_total{kind=\"object\"}";
    std::thread::sleep(Duration::from_secs(2));
    assert_eq!(metric(&c, &patient, objects_swept), 0.0);
    assert!(exists(orphan) && chunks_left());

    // One that takes any age removes both, and nothing the ready scene needs.
    let sweeper = Server::start(
        &t.join("sweeper"),
        &[
            "--nats",
            &nats.url(),
            "--role",
            "api",
            "--orphan-sweep-s",
            "1",
            "--orphan-age-s",
            "0",
        ],
        &[],
    );
    wait_until("the sweep to remove the orphans", 30, || {
        metric(&c, &sweeper, objects_swept) >= 1.0
            && metric(
                &c,
                &sweeper,
                "lightsplat_orphans_removed_total{kind=\"chunk\"}",
            ) >= 3.0
    });
    assert!(!exists(orphan));
    assert!(!chunks_left());
    assert!(exists(&format!("input/{live}.tar")));
    let fresh = api(&t.join("fresh"), &nats);
    let (status, body) = select(&c, &fresh, &live);
    assert_eq!(status, 200, "{}", String::from_utf8_lossy(&body));
    drop((patient, sweeper));
}

/// The state nats-server 2.9 can leave after a crash (issue 36, finding 4; fixed upstream in
/// nats-io/nats-server#5227): job messages the workers' consumer has settled, 0 pending and 0
/// awaiting an ack, still stored by the jobs stream. A work-queue stream drops acknowledged
/// messages at once, so the state is made with a stream made here first, before any replica,
/// with limits retention (replicas use the stream they find): jobs published, taken and
/// acknowledged through the workers' consumer stay stored.
fn leave_settled_job_messages(rt: &tokio::runtime::Runtime, url: &str, ids: &[&str]) {
    use async_nats::jetstream::{consumer, stream};
    use futures_util::StreamExt;
    rt.block_on(async {
        let client = async_nats::connect(url).await.unwrap();
        let js = async_nats::jetstream::new(client);
        let jobs = js
            .get_or_create_stream(stream::Config {
                name: "lightsplat-jobs".into(),
                subjects: vec!["lightsplat.jobs".into()],
                retention: stream::RetentionPolicy::Limits,
                storage: stream::StorageType::File,
                ..Default::default()
            })
            .await
            .unwrap();
        for id in ids {
            js.publish("lightsplat.jobs", id.to_string().into())
                .await
                .unwrap()
                .await
                .unwrap();
        }
        let workers: consumer::PullConsumer = jobs
            .get_or_create_consumer(
                "lightsplat-workers",
                consumer::pull::Config {
                    durable_name: Some("lightsplat-workers".into()),
                    ack_policy: consumer::AckPolicy::Explicit,
                    ack_wait: Duration::from_secs(2),
                    max_deliver: -1,
                    ..Default::default()
                },
            )
            .await
            .unwrap();
        let mut taken = workers
            .fetch()
            .max_messages(ids.len())
            .messages()
            .await
            .unwrap();
        for _ in ids {
            let m = taken.next().await.unwrap().unwrap();
            m.double_ack().await.unwrap();
        }
        let info = jobs.consumer_info("lightsplat-workers").await.unwrap();
        assert_eq!((info.num_pending, info.num_ack_pending), (0, 0));
    });
}

fn stored_job_messages(rt: &tokio::runtime::Runtime, url: &str) -> u64 {
    rt.block_on(async {
        let client = async_nats::connect(url).await.unwrap();
        let js = async_nats::jetstream::new(client);
        let mut jobs = js.get_stream("lightsplat-jobs").await.unwrap();
        jobs.info().await.unwrap().state.messages
    })
}

fn queue_waiting(c: &Client, s: &Server) -> u64 {
    let v: Value = c.get(s.url("/readyz")).send().unwrap().json().unwrap();
    v["queue"]["waiting"].as_u64().unwrap_or(u64::MAX)
}

/// Issue 36, finding 4: the queue's waiting count is live work (the consumer's pending and
/// awaiting-ack messages), and messages the queue settled but kept are removed when a replica
/// starts and when it reconnects, counted in /metrics; a live job for a deleted scene counts
/// until the worker that takes it acknowledges it.
#[test]
fn settled_job_messages_are_not_counted_as_waiting_and_are_removed() {
    let Some(bin) = nats_server_or_skip("the job queue's reconciler") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let mut nats = Nats::start(&bin, &t.join("nats"));
    let c = client();
    let rt = tokio::runtime::Runtime::new().unwrap();
    let url = nats.url();
    leave_settled_job_messages(&rt, &url, &["gone-scene-1", "gone-scene-2"]);
    assert_eq!(stored_job_messages(&rt, &url), 2);

    // On start: not waiting, and removed.
    let no_sweep = ["--orphan-sweep-s", "0"];
    let a = Server::start(
        &t.join("a"),
        &[&["--nats", &url, "--role", "api"][..], &no_sweep].concat(),
        &[],
    );
    assert_eq!(queue_waiting(&c, &a), 0);
    assert_eq!(stored_job_messages(&rt, &url), 0);
    let removed = "lightsplat_orphans_removed_total{kind=\"job_message\"}";
    assert_eq!(metric(&c, &a, removed), 2.0);

    // After a NATS restart: the running replica settles them again when it reconnects.
    leave_settled_job_messages(&rt, &url, &["gone-scene-3"]);
    assert_eq!(queue_waiting(&c, &a), 0);
    // Stopped cleanly: a kill -9 can lose the consumer's last acks, and the jobs are live again.
    nats.stop();
    nats.up();
    wait_until("the reconnected replica to settle the queue", 30, || {
        metric(&c, &a, removed) >= 3.0
    });
    assert_eq!(stored_job_messages(&rt, &url), 0);

    // A live message whose scene is gone counts until a worker takes it, which acknowledges it.
    rt.block_on(async {
        let client = async_nats::connect(url.as_str()).await.unwrap();
        async_nats::jetstream::new(client)
            .publish("lightsplat.jobs", "gone-scene-4".into())
            .await
            .unwrap()
            .await
            .unwrap();
    });
    assert_eq!(queue_waiting(&c, &a), 1);
    let _w = worker(&t.join("w"), &nats, 0);
    wait_until(
        "the worker to acknowledge the job of a gone scene",
        30,
        || queue_waiting(&c, &a) == 0,
    );
}
