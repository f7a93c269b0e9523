//! The integration tests, in one binary (each test binary links every crate of the workspace,
//! so one binary instead of seven saves most of the link time): the rasterizer against the
//! independent conformance vectors, the pipeline on constructed scenes, the synthetic
//! generator, `scene_tiny` end to end, text queries through the CLI, the GPU backend against the
//! CPU reference, the server over HTTP (the real binary), and the web viewer in headless
//! Chromium against that server.

mod browser;
mod cli_text;
mod common;
mod diagnose;
mod edit;
mod gpu;
mod pipeline;
mod raster;
mod scene_tiny;
mod server;
mod synth;
mod thresholds;
