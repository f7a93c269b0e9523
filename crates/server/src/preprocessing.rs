//! Uploads of photos without language features: the SAM and CLIP models the server
//! preprocesses them with (`serve --sam`, `--clip-image`), and the upload's
//! `preprocess=auto|always|never`. The SAM is found at start (its `sam.json` read, so a server
//! without one says so at once); the sessions open at the first preprocess job, so servers
//! that never preprocess pay nothing for them.

use std::path::{Path, PathBuf};

use parking_lot::{Mutex, RwLock};
use serde::{Deserialize, Serialize};

use lightsplat_core::scene::SceneInputs;
use lightsplat_preprocess::models::Backend;
use lightsplat_preprocess::models::SamSpec;
use lightsplat_preprocess::pipeline::{PreprocessOptions, PreprocessProgress, Resolution};
use lightsplat_preprocess::scene::{preprocess_scene, ModelChoice, Models, SamChoice, SceneReport};
use lightsplat_preprocess::PreprocessError;

/// How a server preprocesses uploads without language features.
#[derive(Debug, Clone)]
#[cfg_attr(feature = "clap", derive(clap::Args))]
pub struct PreprocessConfig {
    /// SAM folder (sam.json, encoder, decoder) for uploads of photos without language
    /// features (default: LIGHTSPLAT_SAM, else the best one scripts/setup/fetch-sam.sh
    /// installed; with none, such uploads are refused).
    #[cfg_attr(feature = "clap", arg(long = "sam", value_name = "DIR"))]
    pub sam: Option<PathBuf>,
    /// CLIP image tower for those uploads (default: LIGHTSPLAT_IMAGE_MODEL, an installed CLIP's
    /// image.onnx, or the bundled test tower).
    #[cfg_attr(feature = "clap", arg(long = "clip-image", value_name = "FILE"))]
    pub clip_image: Option<PathBuf>,
    /// Where preprocessing runs: cpu, gpu (ONNX Runtime's CUDA execution provider) or auto.
    #[cfg_attr(
        feature = "clap",
        arg(
            long = "preprocess-backend",
            env = "LIGHTSPLAT_PREPROCESS_BACKEND",
            default_value = "auto"
        )
    )]
    pub backend: Backend,
    /// SAM's point prompts per side (LangSplat: 32; fewer is faster and coarser).
    #[cfg_attr(
        feature = "clap",
        arg(
            long = "preprocess-points-per-side",
            env = "LIGHTSPLAT_PREPROCESS_POINTS_PER_SIDE",
            default_value_t = 32
        )
    )]
    pub points_per_side: usize,
    /// Crop layers of SAM's generator (LangSplat: 1; 0 segments whole photos only, 5x fewer
    /// encoder runs).
    #[cfg_attr(
        feature = "clap",
        arg(
            long = "preprocess-crop-layers",
            env = "LIGHTSPLAT_PREPROCESS_CROP_LAYERS",
            default_value_t = 1
        )
    )]
    pub crop_layers: usize,
    /// Photo size: auto (LangSplat's: taller than 1080 → 1080 high), full, or a width.
    #[cfg_attr(
        feature = "clap",
        arg(
            long = "preprocess-resolution",
            env = "LIGHTSPLAT_PREPROCESS_RESOLUTION",
            default_value = "auto"
        )
    )]
    pub resolution: Resolution,
}

impl Default for PreprocessConfig {
    fn default() -> Self {
        PreprocessConfig {
            sam: None,
            clip_image: None,
            backend: Backend::Auto,
            points_per_side: 32,
            crop_layers: 1,
            resolution: Resolution::Auto,
        }
    }
}

/// An upload's `preprocess=`: whether its job computes the language features first.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PreprocessMode {
    /// Only when the upload has no `language_features/`.
    #[default]
    Auto,
    /// Always (the uploaded features, if any, are replaced).
    Always,
    /// Never: an upload without features is refused.
    Never,
}

impl PreprocessMode {
    pub fn is_auto(&self) -> bool {
        *self == PreprocessMode::Auto
    }
}

impl std::str::FromStr for PreprocessMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "auto" => Ok(PreprocessMode::Auto),
            "always" => Ok(PreprocessMode::Always),
            "never" => Ok(PreprocessMode::Never),
            other => Err(format!(
                "preprocess={other:?}: expected auto (only without language_features/), always \
                 or never"
            )),
        }
    }
}

/// The server's models for preprocessing, or why there are none.
pub type PreprocessorSlot = Result<std::sync::Arc<Preprocessor>, String>;

/// What /readyz says about preprocessing.
#[derive(Debug, Clone, Serialize)]
pub struct PreprocessStatus {
    pub sam: String,
    pub masks_per_prompt: usize,
    /// What `--preprocess-backend` asked for.
    pub backend: String,
    /// Where the sessions run once opened (`null` before the first preprocess job).
    pub execution_provider: Option<String>,
    pub clip_image: Option<String>,
    pub points_per_side: usize,
    pub crop_layers: usize,
}

/// The models, found at start and opened at the first job; one job preprocesses at a time
/// (the sessions are the memory).
pub struct Preprocessor {
    choice: ModelChoice,
    sam_spec: SamSpec,
    options: PreprocessOptions,
    models: Mutex<Option<Models>>,
    status: RwLock<PreprocessStatus>,
}

impl Preprocessor {
    /// Finds the SAM `config` names (reads its `sam.json`); the error says why uploads without
    /// features will be refused.
    pub fn open(config: &PreprocessConfig) -> Result<Preprocessor, PreprocessError> {
        let choice = ModelChoice {
            sam: match &config.sam {
                Some(dir) => SamChoice::Folder(dir.clone()),
                None => SamChoice::Default,
            },
            clip_image: config.clip_image.clone(),
            backend: config.backend,
        };
        let sam_spec = choice.sam_spec()?;
        let mut options = PreprocessOptions {
            resolution: config.resolution,
            ..Default::default()
        };
        options.generator.points_per_side = config.points_per_side.max(1);
        options.generator.crop_n_layers = config.crop_layers;
        let status = PreprocessStatus {
            sam: sam_spec.name.clone(),
            masks_per_prompt: sam_spec.masks_per_prompt,
            backend: config.backend.to_string(),
            execution_provider: None,
            clip_image: None,
            points_per_side: options.generator.points_per_side,
            crop_layers: options.generator.crop_n_layers,
        };
        Ok(Preprocessor {
            choice,
            sam_spec,
            options,
            models: Mutex::new(None),
            status: RwLock::new(status),
        })
    }

    pub fn status(&self) -> PreprocessStatus {
        self.status.read().clone()
    }

    /// The size photos are segmented at.
    pub fn resolution(&self) -> Resolution {
        self.options.resolution
    }

    /// The language features of the scene stored at `input` (its data folder's
    /// `language_features/`), photos already done skipped unless `force`.
    pub fn run(
        &self,
        input: &Path,
        force: bool,
        progress: &dyn PreprocessProgress,
    ) -> Result<SceneReport, PreprocessError> {
        let inputs = SceneInputs::discover(input)?;
        let options = PreprocessOptions {
            force,
            ..self.options.clone()
        };
        let mut slot = self.models.lock();
        if slot.is_none() {
            let models = Models::open_spec(self.sam_spec.clone(), &self.choice)?;
            tracing::info!("preprocessing: {}", models.summary());
            let mut status = self.status.write();
            status.execution_provider = Some(models.sam.execution_provider().to_string());
            status.clip_image = Some(models.clip.identity().name.clone());
            *slot = Some(models);
        }
        let Some(models) = slot.as_mut() else {
            return Err(PreprocessError::Invalid("the models did not open".into()));
        };
        preprocess_scene(&inputs, None, None, models, &options, progress)
    }
}
