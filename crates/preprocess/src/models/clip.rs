//! CLIP's image tower in ONNX Runtime: CLIP-normalised 224x224 crops in, L2-normalised
//! embeddings out (LangSplat's `encode_image` followed by its division by the norm). Also which
//! tower to use when none is named, and the bundled test tower compiled into the binary.

use std::path::{Path, PathBuf};

use lightsplat_hash::{bytes_xxh3, file_xxh3};
use ort::session::Session;
use ort::value::Tensor;

use super::backend::{build_session, Backend, ModelSource};
use super::signature::{admits, mismatch, single_float, Side};
use crate::PreprocessError;

/// The side of CLIP's input crops (LangSplat's `Resize((224, 224))`).
pub const CLIP_IMAGE_SIDE: usize = 224;

/// Images per run: bounds a run's memory when a photo has hundreds of masks.
const EMBED_CHUNK: usize = 32;

/// The bundled test image tower (`models/test-image-encoder/model.onnx` of the source tree):
/// random weights, for tests and the demo. Like the text side's bundled encoder, this names
/// the model rather than locates it: [`ClipImageTower::open`] given exactly this path loads
/// the copy compiled into the binary.
pub const BUNDLED_TEST_IMAGE_ENCODER: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../models/test-image-encoder/model.onnx"
);

/// The bytes of [`BUNDLED_TEST_IMAGE_ENCODER`], compiled in (a self-contained ONNX file, so
/// ONNX Runtime builds a session from memory alone).
static BUNDLED_TEST_IMAGE_ENCODER_ONNX: &[u8] = include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../models/test-image-encoder/model.onnx"
));

/// The name the bundled tower's identity gets: what its file gets from the `encoder.json`
/// beside it, so features made with either copy carry one name (a unit test checks).
pub(super) const BUNDLED_TEST_IMAGE_ENCODER_NAME: &str = "lightsplat-test-image-encoder";

/// The CLIP that LangSplat's features speak, under the name `scripts/setup/fetch-clip.sh`
/// installs it (the same folder as `lightsplat_text::DEFAULT_CLIP`'s text tower, so that the
/// default image and text towers are one CLIP).
const DEFAULT_CLIP: &str = "ViT-B-16-laion2b_s34b_b88k";

/// Which image tower a command uses when none is named, and why.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DefaultImageModel {
    /// `LIGHTSPLAT_IMAGE_MODEL` names it.
    Environment,
    /// The real CLIP's image tower `scripts/setup/fetch-clip.sh` installed.
    InstalledClip,
    /// The bundled test tower: nothing better is installed.
    TestEncoder,
}

/// The default image tower and why: `LIGHTSPLAT_IMAGE_MODEL`, else
/// `<cache>/models/ViT-B-16-laion2b_s34b_b88k/image.onnx`, else the bundled test tower.
pub fn default_image_model() -> (PathBuf, DefaultImageModel) {
    if let Some(p) = std::env::var_os("LIGHTSPLAT_IMAGE_MODEL").filter(|p| !p.is_empty()) {
        return (PathBuf::from(p), DefaultImageModel::Environment);
    }
    let installed = lightsplat_onnx::cache_root()
        .join("models")
        .join(DEFAULT_CLIP)
        .join("image.onnx");
    if installed.is_file() {
        return (installed, DefaultImageModel::InstalledClip);
    }
    (
        PathBuf::from(BUNDLED_TEST_IMAGE_ENCODER),
        DefaultImageModel::TestEncoder,
    )
}

/// Which image tower made a scene's features, for its `encoder.json`: a name (`encoder.json`
/// beside the model, else its folder or file name), the xxh3-64 of the ONNX file, the dim.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImageEncoderIdentity {
    pub name: String,
    /// xxh3-64 of the model file, 16 hex digits.
    pub xxh3: String,
    pub dim: usize,
}

/// A CLIP image tower: one float32 `[B, 3, S, S]` input, a float32 `[B, D]` output.
pub struct ClipImageTower {
    session: Session,
    input: String,
    output: String,
    side: usize,
    single_batch: bool,
    identity: ImageEncoderIdentity,
    path: PathBuf,
    provider: &'static str,
}

impl std::fmt::Debug for ClipImageTower {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ClipImageTower")
            .field("model", &self.path)
            .field("identity", &self.identity)
            .field("provider", &self.provider)
            .finish_non_exhaustive()
    }
}

impl ClipImageTower {
    /// [`default_image_model`] on `backend`; says in the log which one and why.
    pub fn open_default(backend: Backend) -> Result<Self, PreprocessError> {
        let (path, why) = default_image_model();
        let tower = Self::open(&path, backend)?;
        match why {
            DefaultImageModel::Environment => tracing::info!(
                "image tower {} (LIGHTSPLAT_IMAGE_MODEL)",
                tower.identity.name
            ),
            DefaultImageModel::InstalledClip => tracing::info!(
                "image tower {} (installed by scripts/setup/fetch-clip.sh at {})",
                tower.identity.name,
                path.display()
            ),
            DefaultImageModel::TestEncoder => tracing::info!(
                "image tower: the bundled test tower (random weights: its features mean \
                 nothing; for real scenes run scripts/setup/fetch-clip.sh or set \
                 LIGHTSPLAT_IMAGE_MODEL)"
            ),
        }
        Ok(tower)
    }

    /// Opens `path` on `backend`; [`BUNDLED_TEST_IMAGE_ENCODER`] opens the compiled-in copy.
    pub fn open(path: &Path, backend: Backend) -> Result<Self, PreprocessError> {
        let source = if path == Path::new(BUNDLED_TEST_IMAGE_ENCODER) {
            ModelSource::Bundled(BUNDLED_TEST_IMAGE_ENCODER_ONNX)
        } else if path.is_file() {
            ModelSource::File(path)
        } else {
            return Err(mismatch(path, "CLIP image tower not found".into()));
        };
        let built = build_session(source, path, backend)?;
        let role = "a CLIP image tower";
        let (input, in_dims) = single_float(
            built.session.inputs(),
            Side::Input,
            4,
            "CLIP-normalised crops [B, 3, 224, 224]",
            path,
            role,
        )?;
        let side = match (in_dims[2], in_dims[3]) {
            (h, w) if h < 0 && w < 0 => CLIP_IMAGE_SIDE,
            (h, w) if h > 0 && h == w => h as usize,
            (h, w) if h < 0 || w < 0 => (h.max(w)) as usize,
            _ => 0,
        };
        if side == 0 || !admits(in_dims[1], 3) || !admits(in_dims[2], side) || in_dims[0] > 1 {
            return Err(mismatch(
                path,
                format!(
                    "as {role} its input `{input}` must be [B, 3, S, S] with a dynamic or 1 \
                     batch axis; it is {in_dims:?}"
                ),
            ));
        }
        let (output, out_dims) = single_float(
            built.session.outputs(),
            Side::Output,
            2,
            "the embeddings [B, D]",
            path,
            role,
        )?;
        let identity = identify(source)?;
        let mut tower = Self {
            session: built.session,
            input,
            output,
            side,
            single_batch: in_dims[0] == 1,
            identity,
            path: path.to_path_buf(),
            provider: built.provider,
        };
        tower.identity.dim = if out_dims[1] > 0 {
            out_dims[1] as usize
        } else {
            // The feature axis is symbolic: learn it from one run on a blank crop.
            let blank = vec![0f32; 3 * side * side];
            tower.run(&blank, 1)?.len()
        };
        Ok(tower)
    }

    /// The embedding dimension.
    pub fn dim(&self) -> usize {
        self.identity.dim
    }

    /// The side of the square crops it takes (224 for CLIP).
    pub fn side(&self) -> usize {
        self.side
    }

    pub fn identity(&self) -> &ImageEncoderIdentity {
        &self.identity
    }

    /// The path it was opened as ([`BUNDLED_TEST_IMAGE_ENCODER`] for the compiled-in copy).
    pub fn model_path(&self) -> &Path {
        &self.path
    }

    /// The provider it runs on (`CPUExecutionProvider` or `CUDAExecutionProvider`).
    pub fn execution_provider(&self) -> &'static str {
        self.provider
    }

    /// The L2-normalised embeddings `[batch, dim]` of `batch` CLIP-normalised crops
    /// `[batch, 3, side, side]` (row-major), run `EMBED_CHUNK` at a time.
    pub fn embed(&mut self, pixels: &[f32], batch: usize) -> Result<Vec<f32>, PreprocessError> {
        let per_image = 3 * self.side * self.side;
        if pixels.len() != batch * per_image {
            return Err(PreprocessError::Invalid(format!(
                "{batch} crops of 3x{s}x{s} are {} floats, got {}",
                batch * per_image,
                pixels.len(),
                s = self.side
            )));
        }
        let chunk = if self.single_batch { 1 } else { EMBED_CHUNK };
        let mut out = Vec::with_capacity(batch * self.dim());
        for images in pixels.chunks(chunk * per_image) {
            let rows = self.run(images, images.len() / per_image)?;
            if rows.len() != images.len() / per_image * self.dim() {
                return Err(self.run_err(format!(
                    "gave {} values for {} crops of dim {}",
                    rows.len(),
                    images.len() / per_image,
                    self.dim()
                )));
            }
            out.extend(rows);
        }
        Ok(out)
    }

    /// One run of `batch` crops: the output rows, L2-normalised.
    fn run(&mut self, pixels: &[f32], batch: usize) -> Result<Vec<f32>, PreprocessError> {
        let path = self.path.clone();
        let ort_err = |e: ort::Error| PreprocessError::Inference {
            model: path.display().to_string(),
            reason: e.to_string(),
        };
        let side = self.side;
        let tensor =
            Tensor::from_array(([batch, 3, side, side], pixels.to_vec())).map_err(ort_err)?;
        let outputs = self
            .session
            .run(ort::inputs![self.input.as_str() => tensor])
            .map_err(ort_err)?;
        let (shape, values) = outputs[self.output.as_str()]
            .try_extract_tensor::<f32>()
            .map_err(ort_err)?;
        let dim = match &shape[..] {
            &[b, d] if b == batch as i64 && d > 0 => d as usize,
            _ => {
                let reason = format!("{} has shape {shape} for {batch} crops", self.output);
                drop(outputs);
                return Err(self.run_err(reason));
            }
        };
        let mut rows = values.to_vec();
        rows.chunks_exact_mut(dim).for_each(l2_normalise);
        Ok(rows)
    }

    fn run_err(&self, reason: String) -> PreprocessError {
        PreprocessError::Inference {
            model: self.path.display().to_string(),
            reason,
        }
    }
}

/// `row / |row|` in place, the norm summed in f64; a zero row stays zero.
fn l2_normalise(row: &mut [f32]) {
    let norm = row
        .iter()
        .map(|&x| f64::from(x) * f64::from(x))
        .sum::<f64>()
        .sqrt();
    let inv = if norm > 0.0 { (1.0 / norm) as f32 } else { 0.0 };
    row.iter_mut().for_each(|x| *x *= inv);
}

/// The identity of the model from `source`, `dim` left for the caller.
fn identify(source: ModelSource<'_>) -> Result<ImageEncoderIdentity, PreprocessError> {
    let (name, xxh3) = match source {
        ModelSource::File(file) => (
            model_name(file),
            file_xxh3(file).map_err(|e| PreprocessError::io(file, e))?,
        ),
        ModelSource::Bundled(bytes) => (
            BUNDLED_TEST_IMAGE_ENCODER_NAME.to_string(),
            bytes_xxh3(bytes),
        ),
    };
    Ok(ImageEncoderIdentity { name, xxh3, dim: 0 })
}

/// `encoder.json` beside the model: its `image_tower.name` (fetch-clip.sh's folders, whose
/// `name` is the text tower's), else its `name`, else the folder (for `<name>/model.onnx` or
/// `<name>/image.onnx`) or the file stem.
pub(super) fn model_name(model: &Path) -> String {
    let sidecar = std::fs::read_to_string(model.with_file_name("encoder.json"))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok());
    if let Some(v) = sidecar {
        let named = v
            .get("image_tower")
            .and_then(|t| t.get("name"))
            .or_else(|| v.get("name"))
            .and_then(|n| n.as_str());
        if let Some(n) = named {
            return n.to_string();
        }
    }
    let stem = model
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("model");
    match model
        .parent()
        .and_then(|p| p.file_name())
        .and_then(|n| n.to_str())
    {
        Some(dir) if stem == "model" || stem == "image" => dir.to_string(),
        _ => stem.to_string(),
    }
}
