//! Load check of the query server: concurrent clients sending select requests for a while,
//! cached (one repeated text) and uncached (every text unique, so tokenizer and encoder run).
//! Prints requests/s and latency percentiles. Not a test; `scripts/bench/load-check.sh` runs it
//! against a fresh `serve --demo`.
//!
//!   cargo run --release --example serve_load -- URL SCENE_ID [CLIENTS] [SECONDS] [QUERY]

use std::time::{Duration, Instant};

fn percentile(values: &[f64], p: f64) -> f64 {
    lightsplat_core::stats::percentile(values, p).unwrap_or(f64::NAN)
}

fn run(base: &str, scene: &str, clients: usize, seconds: f64, query: &str, unique: bool) {
    let deadline = Instant::now() + Duration::from_secs_f64(seconds);
    let started = Instant::now();
    let results: Vec<(Vec<f64>, usize)> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..clients)
            .map(|c| {
                s.spawn(move || {
                    let client = reqwest::blocking::Client::new();
                    let (mut times, mut errors, mut i) = (Vec::new(), 0usize, 0usize);
                    while Instant::now() < deadline {
                        let text = if unique {
                            format!("{query} {c} {i}")
                        } else {
                            query.to_string()
                        };
                        i += 1;
                        let url = format!("{base}/scenes/{scene}/select?mode=multi&q={text}");
                        let t = Instant::now();
                        match client
                            .get(&url)
                            .send()
                            .and_then(|r| r.error_for_status())
                            .and_then(|r| r.bytes())
                        {
                            Ok(_) => times.push(t.elapsed().as_secs_f64() * 1e3),
                            Err(_) => errors += 1,
                        }
                    }
                    (times, errors)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let wall = started.elapsed().as_secs_f64();
    let mut all: Vec<f64> = results.iter().flat_map(|r| r.0.iter().copied()).collect();
    let errors: usize = results.iter().map(|r| r.1).sum();
    all.sort_by(f64::total_cmp);
    println!(
        "{:<9} {clients:>3} clients: {:>8.1} req/s, p50 {:>7.3} ms, p99 {:>7.3} ms, {} requests, {errors} errors",
        if unique { "uncached" } else { "cached" },
        all.len() as f64 / wall,
        percentile(&all, 50.0),
        percentile(&all, 99.0),
        all.len()
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 3 {
        eprintln!("usage: serve_load URL SCENE_ID [CLIENTS] [SECONDS] [QUERY]");
        std::process::exit(2);
    }
    let (base, scene) = (args[1].trim_end_matches('/'), args[2].as_str());
    let clients: usize = args.get(3).and_then(|a| a.parse().ok()).unwrap_or(8);
    let seconds: f64 = args.get(4).and_then(|a| a.parse().ok()).unwrap_or(10.0);
    let query = args.get(5).map(String::as_str).unwrap_or("sofa");
    // Warm-up (and the first encoding of the cached text).
    run(base, scene, 1, 1.0, query, false);
    println!("-- measured:");
    for c in [1, clients] {
        run(base, scene, c, seconds, query, false);
        run(base, scene, c, seconds, query, true);
    }
}
