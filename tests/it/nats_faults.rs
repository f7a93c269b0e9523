//! A seeded schedule of faults against the distributed mode (issue 36): one nats-server, two
//! api replicas, two workers; uploads, cancels and DELETEs on either replica between worker
//! kills and stalls, NATS kills and replica kills, with invariants checked after each step and
//! at the end. LIGHTSPLAT_FAULT_SEED (default 1) and LIGHTSPLAT_FAULT_STEPS (default 16) run
//! other or longer schedules by hand.

use std::collections::HashSet;
use std::path::PathBuf;
use std::time::Duration;

use rand::{Rng, SeedableRng};
use reqwest::blocking::Client;
use serde_json::Value;

use crate::nats::{api, metric, nats_server_or_skip, select, signal, wait_until, worker, Nats};
use crate::server::{accepted_id, client, small_toy, tar_gz, Server};

fn env_or(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn status_of(c: &Client, s: &Server, id: &str) -> (u16, String) {
    match c.get(s.url(&format!("/scenes/{id}"))).send() {
        Ok(r) => {
            let code = r.status().as_u16();
            let v: Value = r.json().unwrap_or(Value::Null);
            (code, v["status"].as_str().unwrap_or("").to_string())
        }
        Err(_) => (0, String::new()),
    }
}

struct Cluster {
    t: PathBuf,
    nats: Nats,
    apis: Vec<Server>,
    workers: Vec<Server>,
}

impl Cluster {
    fn api_dir(&self, i: usize) -> PathBuf {
        self.t.join(format!("api{i}"))
    }
    fn worker_dir(&self, i: usize) -> PathBuf {
        self.t.join(format!("worker{i}"))
    }
    fn restart_api(&mut self, i: usize) {
        let dir = self.api_dir(i);
        let fresh = api(&dir, &self.nats);
        std::mem::replace(&mut self.apis[i], fresh).kill();
    }
    fn restart_worker(&mut self, i: usize) {
        let dir = self.worker_dir(i);
        std::mem::replace(&mut self.workers[i], worker(&dir, &self.nats, 500)).kill();
    }
}

/// Every scene whose cancel was answered 200 (and that was not deleted since) reads
/// `canceled` on both replicas.
fn answered_cancels_stay(
    c: &Client,
    cl: &Cluster,
    canceled: &HashSet<String>,
    deleted: &HashSet<String>,
) {
    for id in canceled.difference(deleted) {
        for s in &cl.apis {
            wait_until(&format!("scene {id} to read canceled"), 20, || {
                status_of(c, s, id).1 == "canceled"
            });
        }
    }
}

#[test]
fn a_seeded_schedule_of_faults_keeps_every_promise() {
    let Some(bin) = nats_server_or_skip("the distributed mode under a schedule of faults") else {
        return;
    };
    let seed = env_or("LIGHTSPLAT_FAULT_SEED", 1);
    let steps = env_or("LIGHTSPLAT_FAULT_STEPS", 16);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path().to_path_buf();
    small_toy(&t.join("toy"));
    let archive = tar_gz(&t.join("toy"));
    let nats = Nats::start(&bin, &t.join("nats"));
    let apis = vec![api(&t.join("api0"), &nats), api(&t.join("api1"), &nats)];
    let workers = vec![
        worker(&t.join("worker0"), &nats, 500),
        worker(&t.join("worker1"), &nats, 500),
    ];
    let mut cl = Cluster {
        t: t.clone(),
        nats,
        apis,
        workers,
    };
    let c = client();
    let mut acked: Vec<String> = Vec::new();
    let mut canceled = HashSet::new();
    let mut deleted = HashSet::new();
    let mut log = Vec::new();
    for step in 0..steps {
        let r = rng.random_range(0..2usize);
        let live: Vec<String> = acked
            .iter()
            .filter(|id| !deleted.contains(*id))
            .cloned()
            .collect();
        let pick = |rng: &mut rand_chacha::ChaCha8Rng| {
            (!live.is_empty()).then(|| live[rng.random_range(0..live.len())].clone())
        };
        let what = rng.random_range(0..8u32);
        let did = match what {
            0 | 1 => {
                let resp = c
                    .post(cl.apis[r].url("/scenes?noise=20"))
                    .header("content-type", "application/gzip")
                    .body(archive.clone())
                    .send()
                    .unwrap();
                match resp.status().as_u16() {
                    202 => {
                        let id = accepted_id(resp);
                        acked.push(id.clone());
                        format!("upload on api{r}: 202 {id}")
                    }
                    503 => format!("upload on api{r}: 503 {}", resp.text().unwrap_or_default()),
                    other => panic!("upload on api{r}: {other} {:?}", resp.text()),
                }
            }
            2 | 3 => match pick(&mut rng) {
                None => "cancel: nothing to cancel".into(),
                Some(id) => {
                    let before = status_of(&c, &cl.apis[r], &id).1;
                    let resp = c
                        .post(cl.apis[r].url(&format!("/scenes/{id}/cancel")))
                        .send()
                        .unwrap();
                    let code = resp.status().as_u16();
                    let body = resp.text().unwrap_or_default();
                    let error_code = serde_json::from_str::<serde_json::Value>(&body)
                        .ok()
                        .and_then(|v| v["error"]["code"].as_str().map(String::from))
                        .unwrap_or_default();
                    match code {
                        200 => {
                            canceled.insert(id.clone());
                        }
                        503 if error_code == "store_outcome_unknown" => {
                            // Sent, then cut off: it may yet be applied (the replicas must
                            // still agree at the end).
                        }
                        503 => {
                            // A 503 changes nothing: this replica still says what it said.
                            let after = status_of(&c, &cl.apis[r], &id).1;
                            assert!(
                                after == before || after != "canceled",
                                "step {step}: a cancel answered 503 made {id} {after} (was {before})"
                            );
                        }
                        409 | 404 => {}
                        other => panic!("cancel on api{r}: {other} {body}"),
                    }
                    format!("cancel {id} on api{r}: {code}")
                }
            },
            4 => match pick(&mut rng) {
                None => "delete: nothing to delete".into(),
                Some(id) => {
                    let code = c
                        .delete(cl.apis[r].url(&format!("/scenes/{id}")))
                        .send()
                        .unwrap()
                        .status()
                        .as_u16();
                    assert!(matches!(code, 204 | 404 | 503), "delete {id}: {code}");
                    if code == 204 {
                        deleted.insert(id.clone());
                    }
                    format!("delete {id} on api{r}: {code}")
                }
            },
            5 => {
                if rng.random_bool(0.5) {
                    cl.restart_worker(r);
                    format!("kill -9 and restart worker{r}")
                } else {
                    signal(&cl.workers[r], "-STOP");
                    std::thread::sleep(Duration::from_secs(3));
                    signal(&cl.workers[r], "-CONT");
                    format!("stop worker{r} for 3 s")
                }
            }
            6 => {
                cl.nats.down();
                std::thread::sleep(Duration::from_millis(1500));
                cl.nats.up();
                "kill -9 nats-server, restart it 1.5 s later".into()
            }
            _ => {
                cl.restart_api(r);
                format!("kill -9 and restart api{r}")
            }
        };
        log.push(format!("step {step}: {did}"));
        answered_cancels_stay(&c, &cl, &canceled, &deleted);
    }
    let schedule = log.join("\n");

    // The end: every acknowledged upload reaches a final state, the same on both replicas.
    let finals = ["ready", "canceled", "failed"];
    for id in acked.iter().filter(|id| !deleted.contains(*id)) {
        for s in &cl.apis {
            wait_until(&format!("scene {id} to end\n{schedule}"), 180, || {
                finals.contains(&status_of(&c, s, id).1.as_str())
            });
        }
        let a = status_of(&c, &cl.apis[0], id);
        wait_until(
            &format!("the replicas to agree on {id}\n{schedule}"),
            20,
            || status_of(&c, &cl.apis[1], id) == a,
        );
        if canceled.contains(id) {
            assert_eq!(a.1, "canceled", "{id}\n{schedule}");
        }
    }
    for id in &deleted {
        for s in &cl.apis {
            wait_until(&format!("deleted {id} to be gone\n{schedule}"), 20, || {
                status_of(&c, s, id).0 == 404
            });
        }
    }
    // Ready means its field loads, on a replica that never saw it before.
    let fresh = api(&t.join("fresh"), &cl.nats);
    for id in acked.iter().filter(|id| !deleted.contains(*id)) {
        if status_of(&c, &fresh, id).1 == "ready" {
            let (code, body) = select(&c, &fresh, id);
            assert_eq!(
                code,
                200,
                "{id}: {}\n{schedule}",
                String::from_utf8_lossy(&body)
            );
        }
    }
    // The queue counts only live work: none is left.
    wait_until(&format!("no job to be waiting\n{schedule}"), 60, || {
        let v: Value = c
            .get(cl.apis[0].url("/readyz"))
            .send()
            .ok()
            .and_then(|r| r.json().ok())
            .unwrap_or(Value::Null);
        v["queue"]["waiting"] == 0
    });
    // No orphans once a sweep has run: every object belongs to a scene that is there.
    let sweeper = Server::start(
        &t.join("sweeper"),
        &[
            "--nats",
            &cl.nats.url(),
            "--role",
            "api",
            "--orphan-sweep-s",
            "1",
            "--orphan-age-s",
            "0",
        ],
        &[],
    );
    wait_until("a sweep", 30, || {
        c.get(sweeper.url("/metrics"))
            .send()
            .is_ok_and(|r| r.status().is_success())
    });
    std::thread::sleep(Duration::from_secs(3));
    let swept = metric(
        &c,
        &sweeper,
        "lightsplat_orphans_removed_total{kind=\"object\"}",
    );
    let kept: HashSet<&String> = acked.iter().filter(|id| !deleted.contains(*id)).collect();
    for name in object_names(&cl.nats.url()) {
        let owner = name
            .split('/')
            .nth(1)
            .unwrap_or("")
            .trim_end_matches(".tar")
            .to_string();
        assert!(
            kept.contains(&owner),
            "object {name} of no live scene (swept {swept})\n{schedule}"
        );
    }
    eprintln!("fault schedule (seed {seed}):\n{schedule}\nobjects swept at the end: {swept}");
}

/// The names of the scenes object store's objects (not deleted).
fn object_names(url: &str) -> Vec<String> {
    use futures_util::StreamExt;
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let client = async_nats::connect(url).await.unwrap();
        let js = async_nats::jetstream::new(client);
        let objects = js.get_object_store("lightsplat-scenes").await.unwrap();
        let mut list = objects.list().await.unwrap();
        let mut out = Vec::new();
        while let Some(info) = list.next().await {
            let info = info.unwrap();
            if !info.deleted {
                out.push(info.name);
            }
        }
        out
    })
}
