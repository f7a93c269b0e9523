//! Text-query latency: one short query through the text encoder, uncached and cached, with
//! 2 intra-op threads; also the tokens-up-to-EOT feed against the padded-77 feed, and
//! throughput with several threads sharing one encoder.
//!
//! cargo run --release --example text_latency -- [MODEL.onnx] [runs] [query] [spin]
//!
//! `spin` turns on ONNX Runtime's intra-op spinning (off by default in lightsplat).
//!
//! MODEL (or `-`) defaults to LIGHTSPLAT_MODEL or the bundled test encoder. Needs ONNX Runtime
//! (scripts/setup/fetch-onnxruntime.sh or ORT_DYLIB_PATH).

use std::sync::Arc;
use std::time::Instant;

use lightsplat_text::{default_model_path, TextEncoder, TextEncoderOptions};

fn stats(us: Vec<f64>) -> (f64, f64) {
    lightsplat_core::stats::median_p99(&us)
}

fn time_us(runs: usize, mut f: impl FnMut()) -> Vec<f64> {
    (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e6
        })
        .collect()
}

fn main() -> anyhow::Result<()> {
    let a: Vec<String> = std::env::args().collect();
    let model = a
        .get(1)
        .filter(|s| !s.is_empty() && *s != "-")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(default_model_path);
    let runs: usize = a.get(2).map(|s| s.parse()).transpose()?.unwrap_or(200);
    let query = a.get(3).map(String::as_str).unwrap_or("a red coffee mug");

    let spin = a.get(4).is_some_and(|s| s == "spin");
    let opts = TextEncoderOptions {
        intra_threads: 2,
        intra_op_spinning: spin,
        ..Default::default()
    };
    let t = Instant::now();
    let enc = TextEncoder::with_options(&model, &opts)?;
    println!(
        "model {} ({:?}, dim {}), runtime {}, open {:.1} ms",
        model.display(),
        enc.sequence_length(),
        enc.dim(),
        enc.runtime_library().display(),
        t.elapsed().as_secs_f64() * 1e3
    );
    let ids = enc.tokenize(query);
    println!("query {query:?}: {} tokens", ids.len());

    for _ in 0..5 {
        enc.encode_uncached(query)?;
    }
    let (m, p) = stats(time_us(runs, || {
        enc.encode_uncached(query).unwrap();
    }));
    println!(
        "uncached            median {m:9.1} us   p99 {p:9.1} us   ({runs} runs, 2 threads{})",
        if spin { ", spinning" } else { "" }
    );

    let opts77 = TextEncoderOptions {
        pad_to_context: true,
        ..opts.clone()
    };
    let enc77 = TextEncoder::with_options(&model, &opts77)?;
    for _ in 0..5 {
        enc77.encode_uncached(query)?;
    }
    let (m77, p77) = stats(time_us(runs, || {
        enc77.encode_uncached(query).unwrap();
    }));
    println!(
        "uncached, padded 77 median {m77:9.1} us   p99 {p77:9.1} us   (x{:.1} the up-to-EOT feed)",
        m77 / m
    );

    enc.encode(query)?;
    let (mc, pc) = stats(time_us(runs.max(1000), || {
        enc.encode(query).unwrap();
    }));
    println!("cached              median {mc:9.1} us   p99 {pc:9.1} us");

    // Several threads sharing one encoder (runs are serialised on the session mutex).
    let enc = Arc::new(enc);
    for threads in [1usize, 2, 4] {
        let per = (runs / threads).max(1);
        let t = Instant::now();
        std::thread::scope(|s| {
            for w in 0..threads {
                let enc = enc.clone();
                s.spawn(move || {
                    for i in 0..per {
                        enc.encode_uncached(&format!("{query} {w} {i}")).unwrap();
                    }
                });
            }
        });
        let secs = t.elapsed().as_secs_f64();
        println!(
            "{threads} thread(s) sharing it: {:8.0} queries/s uncached",
            (per * threads) as f64 / secs
        );
    }
    Ok(())
}
