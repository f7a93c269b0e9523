//! The integration tests, in one binary (each test binary links every crate of the workspace,
//! so one binary instead of seven saves most of the link time): the rasterizer against the
//! independent conformance vectors, the pipeline on constructed scenes, the synthetic
//! generator, `scene_tiny` end to end, text queries through the CLI, the GPU backend against the
//! CPU reference, the server over HTTP (the real binary), and the web viewer in headless
//! Chromium against that server, and the replay of the committed fuzz corpus through the fuzz
//! targets' checks.

mod browser;
mod cli_grammar;
mod cli_text;
mod common;
mod copied_binary;
mod corpus_replay;
mod diagnose;
mod edit;
// The bodies of the cargo-fuzz targets, shared with fuzz/fuzz_targets/*.rs (corpus_replay).
#[path = "../../fuzz/checks.rs"]
mod fuzz_checks;
mod gpu;
mod hostile_edits;
mod nats;
mod nats_faults;
mod no_match;
mod pipeline;
mod preprocess;
mod raster;
mod scene_tiny;
mod selection_arith;
mod server;
mod slow_loads;
mod synth;
mod thresholds;
