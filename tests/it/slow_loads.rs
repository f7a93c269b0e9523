//! A slow field load (a big field, a slow shared store) blocks only the requests that need
//! that field: every blocking call of a handler runs off the async worker threads (issue 29,
//! item 3). The server's hidden `--field-load-delay-ms` makes each load on a query slow.

use std::time::{Duration, Instant};

use crate::nats::select;
use crate::server::{accepted_id, client, small_toy, tar_gz, upload, wait_status, Server};

const LOAD_DELAY_MS: u64 = 4000;

#[test]
fn health_and_a_resident_scenes_select_stay_fast_while_other_fields_load_slowly() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    small_toy(&t.join("toy"));
    let delay = LOAD_DELAY_MS.to_string();
    // A budget of one byte keeps only the field a request is using: every other scene's
    // next query loads its field again, slowly.
    let s = Server::start(
        &t.join("data"),
        &["--resident-budget", "1", "--field-load-delay-ms", &delay],
        &[],
    );
    let c = client();
    let ids: Vec<String> = (0..4)
        .map(|_| accepted_id(upload(&c, &s, tar_gz(&t.join("toy")), "?noise=20")))
        .collect();
    for id in &ids {
        wait_status(&c, &s, id, "ready");
    }
    // The first scene resident (loaded now if it is not), the others dropped.
    let (status, _) = select(&c, &s, &ids[0]);
    assert_eq!(status, 200);

    // Three slow loads at once: more than the async worker threads of a 2-core machine.
    let started = Instant::now();
    let loads: Vec<_> = ids[1..]
        .iter()
        .map(|id| {
            let (url, id) = (s.url(""), id.clone());
            std::thread::spawn(move || {
                let c = client();
                let r = c
                    .post(format!("{url}/scenes/{id}/select"))
                    .json(&serde_json::json!({"embedding": vec![1.0f32; 64], "mode": "multi"}))
                    .send()
                    .unwrap();
                (r.status().as_u16(), Instant::now())
            })
        })
        .collect();
    std::thread::sleep(Duration::from_millis(300));

    // Answered while the loads still sleep: neither waits for a worker thread they hold.
    let health = c.get(s.url("/healthz")).send().unwrap();
    assert_eq!(health.status().as_u16(), 200);
    let health_at = started.elapsed();
    let (status, _) = select(&c, &s, &ids[0]);
    assert_eq!(status, 200);
    let select_at = started.elapsed();
    let ready = c.get(s.url("/readyz")).send().unwrap();
    assert_eq!(ready.status().as_u16(), 200);
    let ready_at = started.elapsed();
    let slow = Duration::from_millis(LOAD_DELAY_MS);
    for (what, at) in [
        ("/healthz", health_at),
        ("the resident scene's select", select_at),
        ("/readyz", ready_at),
    ] {
        assert!(
            at < slow / 2,
            "{what} answered {at:?} after three {LOAD_DELAY_MS} ms loads began: it waited for them"
        );
    }
    for load in loads {
        let (status, done) = load.join().unwrap();
        assert_eq!(status, 200);
        // They really were slow (the knob took effect), so the checks above meant something.
        assert!(done.duration_since(started) >= slow - Duration::from_millis(300));
    }
}
