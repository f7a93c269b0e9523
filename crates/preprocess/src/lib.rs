//! # lightsplat-preprocess
//!
//! From a scene's training photos to LangSplat's language features
//! (`language_features/<image>_s.npy` and `_f.npy`), as LangSplat's `preprocess.py` makes them:
//! SAM's automatic mask generator (LangSplat's fork: default/s/m/l levels), LangSplat's
//! `masks_update` (mask NMS), then one CLIP image feature per mask from its zeroed, padded,
//! 224-pixel crop. The models run in ONNX Runtime; nothing here needs Python.
//!
//! The parts: `image` holds and loads photos, `resize` the resampling filters the references
//! use (PIL's bilinear for SAM's input, OpenCV's INTER_LINEAR for the crops, PyTorch's
//! bilinear interpolation for the masks), `segmenter` is what the mask generator asks of a
//! SAM-family model, `masks` the automatic mask generator, `levels` LangSplat's post-processing
//! and segmentation maps, `models` the ONNX sessions (SAM encoder/decoder, CLIP image tower),
//! `pipeline` a whole scene's images with progress and resumption, `scene` where a scene's
//! photos, cameras and features are and which models a run uses.

pub mod crops;
pub mod error;
pub mod image;
pub mod levels;
pub mod masks;
pub mod models;
pub mod pipeline;
pub mod resize;
pub mod scene;
pub mod segmenter;

pub use error::PreprocessError;
pub use image::RgbImage;
pub use segmenter::{LowResMasks, PromptSegmenter};
