//! # lightsplat-core
//!
//! The engine of LightSplat (training-free open-vocabulary 3D Gaussian Splatting, CVPR 2026),
//! with no GPU, web, ONNX or archive dependency: a library user compiles only this.
//! [`scene`] reads what users have on disk (INRIA PLY, 3DGS `cameras.json`, COLMAP,
//! LangSplat features); [`render`] is the CPU reference rasterizer that exposes per-pixel
//! Gaussian contributions, and the [`render::Backend`] trait the GPU backend implements;
//! [`distill`] is the paper's pipeline (fused injection, 3D-aware filtering, single-step
//! clustering) under the hyperparameters of [`params`]; [`field`] is the distilled result on disk
//! (`field.safetensors` + `meta.json`); [`query`] selects, segments and renders from it; [`edit`]
//! applies text-driven edits and writes PLYs any splat viewer opens. [`npy`],
//! [`image`], [`fs`] and [`stats`] are the one reader/writer per format and the shared helpers.
//! The `clap` feature derives command-line arguments for the types the CLI shares with the HTTP
//! API.

pub mod cancel;
pub mod distill;
pub mod edit;
pub mod field;
pub mod fs;
pub mod image;
pub mod math;
pub mod npy;
pub mod params;
pub mod query;
pub mod render;
pub mod scene;
pub mod stats;
