//! # lightsplat-bench
//!
//! Benchmark tooling, kept out of the engine crate: [`synth`] writes synthetic scenes that look
//! like LERF-OVS / ScanNet captures in the upstream on-disk formats, with ground truth (SAM-like
//! masks, CLIP-like features in a text encoder's space); [`eval`] scores a field by the protocols
//! the field reports (LERF-OVS 2D selection, 3D IoU over Gaussians, ScanNet-style semantic
//! segmentation, labelme frames); [`toy`] builds a clean constructed scene whose answer is known,
//! for the pipeline tests and scaling measurements. Depends on `lightsplat-core` and, for the
//! encoder's embedding space, `lightsplat-text`.

pub mod eval;
pub mod synth;
pub mod toy;
