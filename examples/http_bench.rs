//! HTTP figures of a running query server, one client, request kinds side by side: cached
//! selects as JSON and as a bitmask, the selection's alpha mask PNG and its overlay PNG from a
//! training camera. Prints req/s and latency percentiles per kind. Not a test;
//! `scripts/bench/http-bench.sh` runs it against the current and a previous binary on one scene.
//!
//!   cargo run --release --example http_bench -- URL SCENE_ID [SECONDS_PER_KIND] [QUERY]

use std::time::{Duration, Instant};

fn percentile(values: &[f64], p: f64) -> f64 {
    lightsplat_core::stats::percentile(values, p).unwrap_or(f64::NAN)
}

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let (Some(base), Some(scene)) = (a.get(1), a.get(2)) else {
        anyhow::bail!("usage: http_bench URL SCENE_ID [SECONDS_PER_KIND] [QUERY]");
    };
    let seconds: f64 = a.get(3).map_or(Ok(5.0), |s| s.parse())?;
    let query = a.get(4).map_or("sofa", String::as_str);
    let client = reqwest::blocking::Client::new();
    let cameras: serde_json::Value = client
        .get(format!("{base}/scenes/{scene}/cameras"))
        .send()?
        .error_for_status()?
        .json()?;
    let camera = cameras["cameras"][0]["name"]
        .as_str()
        .or_else(|| cameras[0]["name"].as_str())
        .ok_or_else(|| anyhow::anyhow!("no camera in {cameras}"))?
        .to_string();
    let select = format!("{base}/scenes/{scene}/select?q={query}");
    let kinds = [
        ("select json", format!("{select}&format=json")),
        ("select bitmask", format!("{select}&format=bitmask")),
        ("mask png", format!("{select}&format=png&camera={camera}")),
        (
            "overlay png",
            format!("{select}&format=png&camera={camera}&overlay=true"),
        ),
    ];
    for (name, url) in &kinds {
        // One request first: the text is encoded and cached, the scene's lazy state built.
        let first = client.get(url).send()?;
        let status = first.status();
        let bytes = first.bytes()?.len();
        anyhow::ensure!(status.is_success(), "{name}: {status} from {url}");
        let deadline = Instant::now() + Duration::from_secs_f64(seconds);
        let started = Instant::now();
        let mut times = Vec::new();
        let mut errors = 0usize;
        while Instant::now() < deadline {
            let t = Instant::now();
            match client
                .get(url)
                .send()
                .and_then(|r| r.error_for_status())
                .and_then(|r| r.bytes())
            {
                Ok(_) => times.push(t.elapsed().as_secs_f64() * 1e3),
                Err(_) => errors += 1,
            }
        }
        let wall = started.elapsed().as_secs_f64();
        times.sort_by(f64::total_cmp);
        println!(
            "{name:<15} {:>8.1} req/s, p50 {:>8.3} ms, p99 {:>8.3} ms, {} requests, {errors} errors, {bytes} bytes",
            times.len() as f64 / wall,
            percentile(&times, 50.0),
            percentile(&times, 99.0),
            times.len()
        );
    }
    Ok(())
}
