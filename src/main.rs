//! `lightsplat`: the command line. A thin shell: argument parsing and logging here, one module
//! per command under `cli/`, the work in the library crates.

mod cli;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "lightsplat",
    version,
    about = "Training-free open-vocabulary 3D Gaussian Splatting (LightSplat)"
)]
struct Cli {
    /// Only errors on stderr (no progress, no summaries).
    #[arg(short, long, global = true)]
    quiet: bool,
    /// Let the bundled test encoder (random weights) answer text queries on scenes whose
    /// features do not record it (real scenes): refused by default, every answer would be
    /// noise.
    #[arg(long, global = true)]
    allow_test_encoder: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Compute a scene's language features from its photos (SAM masks and CLIP image features
    /// per photo, as LangSplat's preprocess.py writes them into language_features/).
    Preprocess(cli::preprocess::PreprocessArgs),
    /// Distill a scene into a cluster-id field (field.safetensors + meta.json in --out).
    Distill(cli::distill::DistillArgs),
    /// Select the Gaussians a query (an embedding or a text) picks in a field: JSON, indices,
    /// u32 or a bitmask.
    Select(cli::query::SelectArgs),
    /// Label every Gaussian with the most similar of K classes (embeddings or names); writes a
    /// uint16 .npy (65535 = none).
    Segment(cli::query::SegmentArgs),
    /// Render from a scene's camera to PNG: a selection's mask (accumulated alpha, or
    /// thresholded), the RGB render with the selection tinted, or the plain RGB render.
    Render(cli::query::RenderArgs),
    /// Edit a selection (remove, extract, opacity, recolor, tint, translate, rotate, scale) →
    /// a PLY and its field.
    Edit(cli::edit::EditArgs),
    /// Write the scene as PLY with labels, in segmentation colors, or the selection alone (and
    /// its field).
    Export(cli::edit::ExportArgs),
    /// Build a small synthetic scene, distill it, answer a text query per class and score them.
    Demo(cli::synth::DemoArgs),
    /// Write a synthetic benchmark scene with ground truth (upstream formats + gt/).
    Synth(cli::synth::SynthArgs),
    /// Score a field against its scene's ground truth (LERF-OVS 2D protocol, 3D IoU, semseg).
    Eval(cli::eval::EvalArgs),
    /// Distill variants (the paper's Table 4 ablations, or the refinements), score each,
    /// compare.
    Ablate(cli::eval::AblateArgs),
    /// Measure distillation per stage and backend, plain rendering, memory, and select and
    /// text-query latency.
    Bench(cli::bench::BenchArgs),
    /// Encode a text with the ONNX text tower (prints JSON, or writes a float32 .npy).
    Embed(cli::query::EmbedArgs),
    /// Run the HTTP query server (scene upload, distillation job queue, text queries, viewer).
    Serve(cli::serve::ServeArgs),
}

fn main() {
    let cli = Cli::parse();
    let filter = if cli.quiet {
        "error"
    } else {
        "warn,lightsplat=info,lightsplat_core=info,lightsplat_gpu=info,lightsplat_text=info,lightsplat_server=info,lightsplat_bench=info"
    };
    let logs = tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| filter.into()),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()));
    // A server's log wants timestamps; a command's output does not.
    if matches!(cli.command, Command::Serve(_)) {
        logs.init();
    } else {
        logs.without_time().init();
    }
    let quiet = cli.quiet;
    cli::allow_test_encoder(cli.allow_test_encoder);
    let result = match cli.command {
        Command::Preprocess(a) => cli::preprocess::run(a, quiet),
        Command::Distill(a) => cli::distill::run(a, quiet),
        Command::Select(a) => cli::query::select(a, quiet),
        Command::Segment(a) => cli::query::segment(a, quiet),
        Command::Render(a) => cli::query::render(a, quiet),
        Command::Edit(a) => cli::edit::edit_scene(a, quiet),
        Command::Export(a) => cli::edit::export(a, quiet),
        Command::Demo(a) => cli::synth::demo(a),
        Command::Synth(a) => cli::synth::run(a, quiet),
        Command::Eval(a) => cli::eval::run(a, quiet),
        Command::Ablate(a) => cli::eval::ablate(a, quiet),
        Command::Bench(a) => cli::bench::run(a, quiet),
        Command::Embed(a) => cli::query::embed(a),
        Command::Serve(a) => cli::serve::run(a, cli.allow_test_encoder),
    };
    if let Err(e) = result {
        if let Some(no_match) = e.downcast_ref::<cli::NoMatch>() {
            eprintln!("{no_match}");
            std::process::exit(cli::NO_MATCH_EXIT);
        }
        eprintln!("error: {}", cli::error_message(&e));
        std::process::exit(1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;

    /// Every argument of every command says what it is (`--help` lists values and defaults).
    #[test]
    fn every_argument_has_help_text() {
        let cli = Cli::command();
        let mut missing = Vec::new();
        for cmd in cli.get_subcommands() {
            for arg in cmd.get_arguments() {
                let id = arg.get_id().as_str();
                if id == "help" || id == "version" {
                    continue;
                }
                if arg.get_help().is_none() && arg.get_long_help().is_none() {
                    missing.push(format!("{} {id}", cmd.get_name()));
                }
            }
        }
        assert!(missing.is_empty(), "arguments without help: {missing:?}");
        cli.debug_assert();
    }
}
