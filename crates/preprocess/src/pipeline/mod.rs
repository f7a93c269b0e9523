//! A scene's photos → `language_features/`: every photo of `images/` through
//! [`image::preprocess_image`], written as LangSplat writes it (`<name>_s.npy` float32
//! `(4, H, W)`, `<name>_f.npy` float32 `(N, D)`), resumable (a photo whose two files are
//! already there and readable is skipped unless forced), with progress per photo.

mod image;
mod photos;
mod resolution;

use std::path::{Path, PathBuf};
use std::time::Instant;

use lightsplat_core::scene::language::{
    feature_paths, read_feature_encoder, read_header_info, write_feature_encoder,
    write_language_features, FeatureEncoder,
};
use lightsplat_core::scene::TowerIdentity;

pub use image::{embed_masks, preprocess_image, ImageFeatures, ImageTimings, LevelMask, CLIP_SIDE};
pub use photos::{list_photos, match_cameras, CameraMatch, Photo};
pub use resolution::{Resolution, DEFAULT_MAX_HEIGHT};

use crate::masks::{GeneratorParams, GeneratorProgress};
use crate::models::ClipImageTower;
use crate::resize::cv2_linear;
use crate::{PreprocessError, PromptSegmenter};

/// The largest photo read by default (before LangSplat's downscaling): 64 MP.
pub const DEFAULT_MAX_PIXELS: u64 = 64 << 20;

/// How a scene is preprocessed.
#[derive(Debug, Clone)]
pub struct PreprocessOptions {
    pub resolution: Resolution,
    pub generator: GeneratorParams,
    pub levels: LevelMask,
    /// Redo photos whose features are already there.
    pub force: bool,
    /// Photos over this many pixels are refused before decoding.
    pub max_pixels: u64,
}

impl Default for PreprocessOptions {
    fn default() -> Self {
        PreprocessOptions {
            resolution: Resolution::Auto,
            generator: GeneratorParams::default(),
            levels: [true; 4],
            force: false,
            max_pixels: DEFAULT_MAX_PIXELS,
        }
    }
}

/// What happened to one photo.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PhotoOutcome {
    Done,
    /// Its features were already there (resumed run).
    Skipped,
}

/// Told of each photo as it finishes, and asked whether to stop.
pub trait PreprocessProgress: Sync {
    /// The run starts on `total` photos.
    fn begin(&self, _total: usize) {}
    /// `done` of `total` photos are finished; `name` just was.
    fn photo(&self, done: usize, total: usize, name: &str, outcome: PhotoOutcome);
    /// Within a photo: the mask generator's crops and prompt batches.
    fn generator(&self, _name: &str, _progress: GeneratorProgress) {}
    fn canceled(&self) -> bool {
        false
    }
}

/// No progress, never canceled.
pub struct Silent;
impl PreprocessProgress for Silent {
    fn photo(&self, _: usize, _: usize, _: &str, _: PhotoOutcome) {}
}

/// What a preprocessing run did.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct PreprocessReport {
    pub photos: usize,
    pub processed: usize,
    pub skipped: Vec<String>,
    /// Masks written over the processed photos, per level (default, s, m, l).
    pub masks_per_level: [usize; 4],
    /// Seconds, summed over the processed photos.
    pub timings: ImageTimings,
    pub seconds: f64,
    pub out: PathBuf,
}

impl PreprocessReport {
    pub fn seconds_per_photo(&self) -> f64 {
        self.seconds / self.processed.max(1) as f64
    }
}

/// Whether `name`'s two files are in `dir` with readable headers of the right shapes.
pub fn already_done(dir: &Path, name: &str) -> bool {
    let (s, f) = feature_paths(dir, name);
    let shapes = read_header_info(&s)
        .ok()
        .zip(read_header_info(&f).ok())
        .map(|(s, f)| (s.shape, f.shape));
    matches!(shapes, Some((s, f)) if s.len() == 3 && s[0] == 4 && f.len() == 2)
}

/// The identity `encoder.json` records for features the image tower `clip` computed: the
/// CLIP's name and dimension, the matching text tower where one is known (`text`), and the
/// image tower itself.
pub fn feature_encoder(clip: &ClipImageTower, text: Option<&FeatureEncoder>) -> FeatureEncoder {
    let id = clip.identity();
    FeatureEncoder {
        name: text.map_or_else(|| id.name.clone(), |t| t.name.clone()),
        dim: id.dim,
        xxh3: text.and_then(|t| t.xxh3.clone()),
        image: Some(TowerIdentity {
            name: id.name.clone(),
            xxh3: Some(id.xxh3.clone()),
        }),
    }
}

/// The models of a run, and what `encoder.json` says of their features.
pub struct Towers<'a> {
    pub sam: &'a mut dyn PromptSegmenter,
    pub clip: &'a mut ClipImageTower,
    pub encoder: &'a FeatureEncoder,
}

/// Preprocesses `photos` into `out` (created if missing). `cameras` sizes are checked per
/// photo when given. An `out` whose `encoder.json` names another image tower is refused
/// unless `force` (its features and new ones would speak different spaces).
pub fn preprocess_photos(
    photos: &[Photo],
    out: &Path,
    towers: Towers<'_>,
    cameras: Option<&CameraMatch>,
    options: &PreprocessOptions,
    progress: &dyn PreprocessProgress,
) -> Result<PreprocessReport, PreprocessError> {
    let Towers { sam, clip, encoder } = towers;
    let started = Instant::now();
    std::fs::create_dir_all(out).map_err(|e| PreprocessError::io(out, e))?;
    if let Some(existing) = read_feature_encoder(out)? {
        let same = existing.image == encoder.image && existing.dim == encoder.dim;
        if !same && !options.force {
            return Err(PreprocessError::Invalid(format!(
                "{}: the features there were made by {} (dim {}), not by {} (dim {}): pass \
                 --force to redo them all, or --out another folder",
                out.join("encoder.json").display(),
                existing
                    .image
                    .as_ref()
                    .map_or(existing.name.as_str(), |i| i.name.as_str()),
                existing.dim,
                encoder
                    .image
                    .as_ref()
                    .map_or(encoder.name.as_str(), |i| i.name.as_str()),
                encoder.dim
            )));
        }
    }
    write_feature_encoder(out, encoder)?;
    let mut report = PreprocessReport {
        photos: photos.len(),
        out: out.to_path_buf(),
        ..Default::default()
    };
    progress.begin(photos.len());
    for (i, photo) in photos.iter().enumerate() {
        if progress.canceled() {
            return Err(PreprocessError::Cancelled);
        }
        if !options.force && already_done(out, &photo.name) {
            report.skipped.push(photo.name.clone());
            progress.photo(i + 1, photos.len(), &photo.name, PhotoOutcome::Skipped);
            continue;
        }
        let image = crate::image::load(&photo.path, options.max_pixels)?;
        if let Some(m) = cameras {
            m.check_size(photo, image.width, image.height)?;
        }
        let (w, h) = options.resolution.target(image.width, image.height);
        let image = if (w, h) == (image.width, image.height) {
            image
        } else {
            cv2_linear(&image, w, h)
        };
        let mut on_generator = |p: GeneratorProgress| progress.generator(&photo.name, p);
        let features = preprocess_image(
            &image,
            sam,
            clip,
            &options.generator,
            options.levels,
            &mut on_generator,
        )?;
        write_features(out, &photo.name, &features)?;
        report.processed += 1;
        for (total, n) in report
            .masks_per_level
            .iter_mut()
            .zip(features.masks_per_level)
        {
            *total += n;
        }
        report.timings.masks += features.timings.masks;
        report.timings.update += features.timings.update;
        report.timings.clip += features.timings.clip;
        progress.photo(i + 1, photos.len(), &photo.name, PhotoOutcome::Done);
    }
    report.seconds = started.elapsed().as_secs_f64();
    Ok(report)
}

/// Writes one photo's pair; `_s.npy` last, so a pair whose `_s` exists is complete — and each
/// through a temporary name, so a crash never leaves a truncated file a resumed run would take
/// for done.
fn write_features(out: &Path, name: &str, f: &ImageFeatures) -> Result<(), PreprocessError> {
    let tmp_name = format!(".{name}.partial");
    write_language_features(
        out,
        &tmp_name,
        &f.seg,
        f.height,
        f.width,
        &f.features,
        f.dim,
    )?;
    let (tmp_s, tmp_f) = feature_paths(out, &tmp_name);
    let (s, fpath) = feature_paths(out, name);
    std::fs::rename(&tmp_f, &fpath).map_err(|e| PreprocessError::io(&fpath, e))?;
    std::fs::rename(&tmp_s, &s).map_err(|e| PreprocessError::io(&s, e))?;
    Ok(())
}
