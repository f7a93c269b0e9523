//! `lightsplat bench`: distillation per stage on each backend side by side, plain renders of
//! every view, memory, select latency, and text-query latency.

use std::path::{Path, PathBuf};

use anyhow::{bail, Result};
use clap::Args;

use lightsplat_bench::synth::{self, SynthPreset, SynthSpec};
use lightsplat_core::distill::{self, DistillOverrides};
use lightsplat_core::query::{self, SelectMode};
use lightsplat_core::render::{Backend, BackendChoice, CpuBackend, DeviceCounters};
use lightsplat_core::scene::Camera;
use lightsplat_core::stats::{median, median_p99, peak_rss_bytes};

use super::{open_encoder, Meter, SceneArgs};

#[derive(Args)]
pub struct BenchArgs {
    /// The scene to measure (default: a synthetic `tiny` scene written to a temp dir).
    #[command(flatten)]
    pub scene: SceneArgs,
    /// Distillations per backend (the figures are medians).
    #[arg(long, default_value_t = 3)]
    pub runs: usize,
    /// ONNX text tower for the text-query latency lines (default: LIGHTSPLAT_MODEL, an
    /// installed CLIP, or the bundled test encoder).
    #[arg(long, value_name = "FILE", alias = "model")]
    pub encoder: Option<PathBuf>,
    /// The short query whose encoding latency is measured.
    #[arg(long, default_value = "a red coffee mug")]
    pub query: String,
    /// Encodings per latency figure.
    #[arg(long, default_value_t = 200)]
    pub text_runs: usize,
    /// Only measure text-query latency (no scene, no distillation).
    #[arg(long)]
    pub text_only: bool,
    /// Backends to measure side by side, comma-separated: cpu, gpu, auto.
    #[arg(long, value_delimiter = ',', value_enum, default_value = "cpu")]
    pub backend: Vec<BackendChoice>,
    #[command(flatten)]
    pub params: DistillOverrides,
}

/// The median of some timings (0 for none).
fn median_of(v: &[f64]) -> f64 {
    median(v).unwrap_or(0.0)
}

/// Median and p99 (nearest rank) of `runs` timings of `f`, in ms.
fn latency_ms(runs: usize, mut f: impl FnMut() -> Result<()>) -> Result<(f64, f64)> {
    let mut times = Vec::with_capacity(runs);
    for _ in 0..runs.max(1) {
        let t = std::time::Instant::now();
        f()?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok(median_p99(&times))
}

/// Latency of one short text query through the encoder: uncached (the tokenizer and the ONNX
/// session every time), uncached fed padded to 77 tokens (what a fixed-length export costs),
/// and cached (a repeated query).
fn bench_text(model: Option<&Path>, query: &str, runs: usize) -> Result<()> {
    use lightsplat_text::{TextEncoder, TextEncoderOptions};
    let path = match model {
        Some(p) => p.to_path_buf(),
        None => lightsplat_text::default_model_path(),
    };
    let encoder = TextEncoder::open(&path)?;
    let padded = TextEncoder::with_options(
        &path,
        &TextEncoderOptions {
            pad_to_context: true,
            ..TextEncoderOptions::default()
        },
    )?;
    let tokens = encoder.tokenize(query).len();
    // Warm-up: the first runs allocate ONNX Runtime's arenas.
    for _ in 0..5 {
        encoder.encode_uncached(query)?;
        padded.encode_uncached(query)?;
    }
    let (um, up) = latency_ms(runs, || {
        std::hint::black_box(encoder.encode_uncached(query)?);
        Ok(())
    })?;
    let (pm, pp) = latency_ms(runs, || {
        std::hint::black_box(padded.encode_uncached(query)?);
        Ok(())
    })?;
    encoder.encode(query)?;
    let (cm, cp) = latency_ms(runs.max(1000), || {
        std::hint::black_box(encoder.encode(query)?);
        Ok(())
    })?;
    println!(
        "text query {query:?} ({tokens} tokens), {} (dim {}, {}), {} intra-op threads, {runs} runs:",
        path.display(),
        encoder.dim(),
        match encoder.sequence_length() {
            lightsplat_text::SequenceLength::Variable => "variable length".to_string(),
            lightsplat_text::SequenceLength::Fixed(n) => format!("fixed length {n}"),
        },
        TextEncoderOptions::default().intra_threads
    );
    println!("  uncached, ids up to EOT    median {um:>8.4} ms, p99 {up:>8.4} ms");
    println!(
        "  uncached, padded to 77     median {pm:>8.4} ms, p99 {pp:>8.4} ms  ({:.1}x the EOT feed)",
        pm / um.max(1e-9)
    );
    println!("  cached                     median {cm:>8.4} ms, p99 {cp:>8.4} ms");
    Ok(())
}

pub fn run(a: BenchArgs, quiet: bool) -> Result<()> {
    if a.text_only {
        return bench_text(a.encoder.as_deref(), &a.query, a.text_runs);
    }
    let given = a.scene.given();
    let mut scene_args = a.scene.clone();
    let scene = match given {
        true => scene_args
            .truth_root()
            .unwrap_or_else(|_| PathBuf::from("(files)")),
        false => {
            let dir = std::env::temp_dir().join(format!("lightsplat-bench-{}", std::process::id()));
            let encoder = open_encoder(None)?;
            let spec = SynthSpec {
                images: false,
                dim: encoder.dim(),
                ..SynthSpec::preset(SynthPreset::Tiny, 0)
            };
            synth::generate(&dir, &spec, &encoder, &|_, _, _| {})?;
            eprintln!(
                "no scene given: measuring a synthetic tiny scene at {}",
                dir.display()
            );
            scene_args.scene = Some(dir.clone());
            dir
        }
    };
    let source = scene_args.open(quiet)?;
    let plain_g = source.load_gaussians(true)?;
    let gaussians = source.load_gaussians(false)?;
    let params = a.params.resolve().map_err(anyhow::Error::msg)?;
    // The plain render needs only the cameras, not the mask maps.
    let cameras: Vec<Camera> = source.views.iter().map(|v| v.mask_camera()).collect();
    struct Row {
        name: String,
        total: f64,
        render_inject: f64,
        filter: f64,
        cluster: f64,
        plain_alpha: f64,
        plain_rgb: Option<f64>,
        peak_rss: f64,
        clusters: usize,
        /// Device work per view of the last run (device backends): distillation, plain render.
        device: Option<(DeviceCounters, DeviceCounters)>,
    }
    let mut rows: Vec<Row> = Vec::new();
    let mut last = None;
    for &choice in &a.backend {
        let backend = lightsplat_gpu::open_backend(choice)?;
        let (mut total, mut render_inject, mut filter, mut cluster, mut plain_a, mut plain_rgb) =
            (vec![], vec![], vec![], vec![], vec![], vec![]);
        let mut device = None;
        for run in 0..a.runs.max(1) {
            let progress = Meter::new(source.views.len(), "views", quiet);
            let before = backend.device_counters();
            let (field, report) =
                distill::distill(&source, &gaussians, backend.as_ref(), &params, &progress)?;
            progress.finish();
            let after_distill = backend.device_counters();
            // Plain renders of every view: the alpha of all Gaussians on this backend, and (CPU
            // only; the GPU backend renders colour on the CPU) the RGB image.
            // Bound once, as the distillation binds it (the binding's cost counted here too).
            let t = std::time::Instant::now();
            let bound = backend.bind(&gaussians)?;
            for camera in &cameras {
                std::hint::black_box(bound.alpha(camera, None)?);
            }
            drop(bound);
            plain_a.push(t.elapsed().as_secs_f64());
            if let (Some(b), Some(d), Some(p)) = (before, after_distill, backend.device_counters())
            {
                device = Some((d.since(&b), p.since(&d)));
            }
            if choice == BackendChoice::Cpu {
                let t = std::time::Instant::now();
                for camera in &cameras {
                    std::hint::black_box(CpuBackend.rgb(&plain_g, camera, [0.0; 3])?);
                }
                plain_rgb.push(t.elapsed().as_secs_f64());
            }
            total.push(report.timings.total);
            render_inject.push(report.timings.render_inject);
            filter.push(report.timings.filter);
            cluster.push(report.timings.cluster);
            if !quiet {
                eprintln!(
                    "{} run {}: distill {:.3}s, plain alpha render {:.3}s",
                    backend.name(),
                    run + 1,
                    report.timings.total,
                    plain_a[run]
                );
            }
            last = Some((field, report));
        }
        let clusters = last.as_ref().map(|(f, _)| f.n_clusters()).unwrap_or(0);
        rows.push(Row {
            name: backend.name(),
            total: median_of(&total),
            render_inject: median_of(&render_inject),
            filter: median_of(&filter),
            cluster: median_of(&cluster),
            plain_alpha: median_of(&plain_a),
            plain_rgb: (!plain_rgb.is_empty()).then(|| median_of(&plain_rgb)),
            peak_rss: peak_rss_bytes().unwrap_or(0) as f64 / 1048576.0,
            clusters,
            device,
        });
    }
    let Some((field, report)) = last else {
        bail!("no run")
    };
    // Select latency over random unit queries of the scene's dimension.
    let mut rng_state = 0x9E3779B97F4A7C15u64;
    let mut next = || {
        rng_state ^= rng_state << 13;
        rng_state ^= rng_state >> 7;
        rng_state ^= rng_state << 17;
        (rng_state >> 40) as f32 / (1u64 << 24) as f32 - 0.5
    };
    // Both ways, on the same queries: the scan (`lightsplat select`, one query) and the
    // cluster index the server builds once per scene (its build time printed apart).
    let mut times = Vec::new();
    let mut indexed_times = Vec::new();
    let started = std::time::Instant::now();
    let index = query::ClusterIndex::build(&field);
    let index_ms = started.elapsed().as_secs_f64() * 1e3;
    if field.cluster_sizes.iter().any(|&s| s > 0) {
        for _ in 0..2000 {
            let q: Vec<f32> = (0..field.dim).map(|_| next()).collect();
            let t = std::time::Instant::now();
            std::hint::black_box(query::select(&field, &q, SelectMode::Top1)?);
            times.push(t.elapsed().as_secs_f64() * 1e3);
            let t = std::time::Instant::now();
            std::hint::black_box(query::select_indexed(&field, &index, &q, SelectMode::Top1)?);
            indexed_times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    let (select_median, select_p99) = median_p99(&times);
    let (indexed_median, indexed_p99) = median_p99(&indexed_times);
    let c = &report.counts;
    println!(
        "scene: {} ({} Gaussians, {} views at {}x{}); medians over {} runs",
        scene.display(),
        c.gaussians,
        c.views,
        cameras[0].width,
        cameras[0].height,
        a.runs.max(1)
    );
    type Cell = fn(&Row) -> String;
    let table: [(&str, Cell); 11] = [
        ("backend", |r| r.name.chars().take(29).collect()),
        ("distill total, s", |r| format!("{:.3}", r.total)),
        ("  render+inject, s", |r| format!("{:.3}", r.render_inject)),
        ("  filter+assign, s", |r| format!("{:.3}", r.filter)),
        ("  cluster, s", |r| format!("{:.3}", r.cluster)),
        ("plain alpha render, all views, s", |r| {
            format!("{:.3}", r.plain_alpha)
        }),
        ("ratio distill / plain alpha", |r| {
            format!("{:.2}", r.total / r.plain_alpha.max(1e-9))
        }),
        ("plain RGB render, all views, s", |r| {
            r.plain_rgb.map(|v| format!("{v:.3}")).unwrap_or("-".into())
        }),
        ("ratio distill / plain RGB", |r| {
            r.plain_rgb
                .map(|v| format!("{:.2}", r.total / v.max(1e-9)))
                .unwrap_or("-".into())
        }),
        ("clusters", |r| r.clusters.to_string()),
        ("peak RSS so far, MiB", |r| format!("{:.1}", r.peak_rss)),
    ];
    for (label, cell) in table {
        let cells: String = rows.iter().map(|r| format!("{:>30}", cell(r))).collect();
        println!("  {label:<32}{cells}");
    }
    // What a device backend handed its device, per view (the last run; the binding's upload
    // counted in the distillation's share).
    if rows.iter().any(|r| r.device.is_some()) {
        let views = cameras.len().max(1) as f64;
        type DeviceCell = fn(&DeviceCounters) -> f64;
        let device_rows: [(&str, DeviceCell); 4] = [
            ("submissions", |c| c.submissions as f64),
            ("dispatches", |c| c.dispatches as f64),
            ("MiB uploaded", |c| c.bytes_up as f64 / 1048576.0),
            ("MiB read back", |c| c.bytes_down as f64 / 1048576.0),
        ];
        for (which, pick) in [("distill", 0usize), ("plain alpha", 1)] {
            for (what, value) in device_rows {
                let cells: String = rows
                    .iter()
                    .map(|r| match r.device {
                        Some(d) => {
                            let c = if pick == 0 { d.0 } else { d.1 };
                            format!("{:>30.3}", value(&c) / views)
                        }
                        None => format!("{:>30}", "-"),
                    })
                    .collect();
                println!("  {:<32}{cells}", format!("{which}: {what}/view"));
            }
        }
    }
    println!(
        "  resident field         {:>9.3} bytes per Gaussian ({} bytes, {} clusters)",
        field.resident_bytes() as f64 / c.gaussians.max(1) as f64,
        field.resident_bytes(),
        field.n_clusters()
    );
    println!(
        "  select latency         median {:.4} ms, p99 {:.4} ms over {} queries",
        select_median,
        select_p99,
        times.len()
    );
    println!(
        "  select, cluster index  median {:.4} ms, p99 {:.4} ms (the server's way; index built in {:.2} ms, {} bytes)",
        indexed_median,
        indexed_p99,
        index_ms,
        index.bytes()
    );
    bench_text(a.encoder.as_deref(), &a.query, a.text_runs)
}
