//! The ONNX sessions of preprocessing: SAM's image encoder and prompt decoder ([`SamOnnx`],
//! described by a [`SamSpec`]) and CLIP's image tower ([`ClipImageTower`]), on ONNX Runtime's
//! CPU or CUDA provider ([`Backend`]). They share the process's one ONNX Runtime with the text
//! towers (`lightsplat-onnx`).
//!
//! The parts: `backend` picks the execution provider and builds sessions, `signature` checks a
//! model's inputs and outputs against its role, `sam_spec` reads `sam.json`, `sam` runs the SAM
//! pair (`sam_sessions` opens and checks its two sessions), `clip` the image tower (and picks
//! the default one).

mod backend;
mod clip;
mod sam;
mod sam_sessions;
mod sam_spec;
mod signature;
#[cfg(test)]
mod tests;

pub use backend::{Backend, CPU_PROVIDER, CUDA_PROVIDER};
pub use clip::{
    default_image_model, ClipImageTower, DefaultImageModel, ImageEncoderIdentity,
    BUNDLED_TEST_IMAGE_ENCODER, CLIP_IMAGE_SIDE,
};
pub use sam::SamOnnx;
pub use sam_spec::{SamInterface, SamSpec, SAM_PIXEL_MEAN, SAM_PIXEL_STD};
