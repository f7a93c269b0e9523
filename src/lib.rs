//! LightSplat: training-free open-vocabulary 3D Gaussian Splatting.
//!
//! - [`scene`] reads what users have on disk (INRIA PLY, cameras, COLMAP, LangSplat features).
//! - [`render`] is the rasterizer that exposes per-pixel Gaussian contributions.
//! - [`distill`] is the paper's pipeline: injection, 3D-aware filtering, single-step clustering.
//! - [`field`] is the distilled result on disk; [`query`] selects, segments and renders from it.

pub mod distill;
pub mod eval;
pub mod field;
pub mod math;
pub mod query;
pub mod render;
pub mod scene;
pub mod server;
pub mod synth;
pub mod text;
pub mod toy;
pub mod util;
