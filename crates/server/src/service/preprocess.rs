//! Scenes uploaded as photos: whether an upload needs preprocessing, what is checked before
//! its 202, and the job's preprocess stage (photos → `language_features/` inside the stored
//! input, progress per photo, canceled between photos).

use std::path::Path;
use std::sync::Arc;

use lightsplat_core::scene::SceneInputs;
use lightsplat_preprocess::pipeline::{
    list_photos, match_cameras, PhotoOutcome, PreprocessProgress,
};
use lightsplat_preprocess::PreprocessError;

use super::{client_message, scene_error, JobError, Service, ServiceError};
use crate::jobs::JobProgress;
use crate::preprocessing::{PreprocessMode, Preprocessor, PreprocessorSlot};
use crate::store::{JobErrorCode, JobFailure, JobStage};

/// Whether the folders hold a `language_features/` (the upload brought its features).
fn has_features(inputs: &SceneInputs) -> bool {
    inputs
        .language_features
        .as_ref()
        .is_some_and(|p| p.is_dir())
        || [&inputs.source, &inputs.model]
            .into_iter()
            .flatten()
            .any(|d| d.join("language_features").is_dir())
}

impl Service {
    /// Sets the models preprocessing jobs use (the server finds them at start; their sessions
    /// open at the first preprocess job).
    pub fn set_preprocessor(&self, preprocessor: PreprocessorSlot) {
        *self.preprocessor.write() = preprocessor;
    }

    /// What /readyz says: the models and where they run, or why uploads of photos are refused.
    pub fn preprocess_status(&self) -> Result<crate::preprocessing::PreprocessStatus, String> {
        self.preprocessor
            .read()
            .as_ref()
            .map(|p| p.status())
            .map_err(|e| e.clone())
    }

    fn preprocessor(&self) -> Result<Arc<Preprocessor>, ServiceError> {
        // Why not (it names server paths) is in the log and in /readyz for the key holder.
        self.preprocessor.read().clone().map_err(|_| {
            ServiceError::PreprocessUnavailable(
                "this upload has no language_features/ and this server has no SAM model to \
                 compute them (/readyz says why): start it with --sam DIR \
                 (scripts/setup/fetch-sam.sh installs one), or upload the scene with LangSplat's \
                 language_features/"
                    .into(),
            )
        })
    }

    /// Whether an upload's job must preprocess: `always`, or `auto` without features. `never`
    /// without features is refused here, naming what is missing.
    pub(super) fn needs_preprocessing(
        &self,
        inputs: &SceneInputs,
        mode: PreprocessMode,
    ) -> Result<bool, ServiceError> {
        Ok(match mode {
            PreprocessMode::Always => true,
            PreprocessMode::Auto => !has_features(inputs),
            PreprocessMode::Never => false,
        })
    }

    /// Before the 202 of an upload to preprocess: the server can, the point cloud's header is
    /// sound and not empty, the photos are there and readable, every camera has its photo,
    /// and no photo's mask maps would exceed `--max-view-pixels`. Returns a line for the log.
    pub(super) fn check_photos(
        &self,
        staging: &Path,
        inputs: &SceneInputs,
    ) -> Result<String, ServiceError> {
        let preprocessor = self.preprocessor()?;
        let unusable = |e: &dyn std::fmt::Display| {
            ServiceError::unusable_scene_message(client_message(staging, e))
        };
        let ply = inputs.point_cloud().map_err(|e| scene_error(staging, e))?;
        let gaussians =
            lightsplat_core::scene::ply::check_header(&ply).map_err(|e| scene_error(staging, e))?;
        if gaussians == 0 {
            return Err(unusable(&format!("{} holds no Gaussians", ply.display())));
        }
        let data = inputs.source.as_ref().or(inputs.model.as_ref());
        let images = data.map(|d| d.join("images")).ok_or_else(|| {
            unusable(
                &"no images/ folder: an upload without language_features/ must hold its photos",
            )
        })?;
        let photos = list_photos(&images).map_err(|e| unusable(&e))?;
        let cameras = inputs.cameras_only().map_err(|e| scene_error(staging, e))?;
        let Some(cameras) = cameras else {
            return Err(unusable(&"no cameras: no cameras.json and no sparse/0"));
        };
        let (cams, _) =
            lightsplat_core::scene::read_cameras(&cameras).map_err(|e| scene_error(staging, e))?;
        match_cameras(&photos, &cams).map_err(|e| unusable(&e))?;
        for photo in &photos {
            let (w, h) = image_dimensions(&photo.path).map_err(|e| unusable(&e))?;
            let (tw, th) = preprocessor.resolution().target(w, h);
            if (tw as u64) * (th as u64) > self.config.max_view_pixels {
                return Err(ServiceError::TooLarge(format!(
                    "photo {} is {w}x{h}, segmented at {tw}x{th} ({} pixels); this server takes \
                     at most {} pixels a view (--max-view-pixels)",
                    client_message(staging, &photo.path.display()),
                    tw as u64 * th as u64,
                    self.config.max_view_pixels
                )));
            }
        }
        Ok(format!(
            "{} photos, {} cameras, {gaussians} Gaussians",
            photos.len(),
            cams.len()
        ))
    }

    /// The job's preprocess stage, when its record asks for one and the features are not all
    /// there (a job resumed after a restart skips the photos already done).
    pub(super) fn preprocess_input(
        &self,
        id: &str,
        input: &Path,
        mode: PreprocessMode,
        progress: &JobProgress,
    ) -> Result<(), JobError> {
        let inputs = SceneInputs::discover(input).map_err(|e| {
            JobError::Failed(JobFailure::new(
                JobErrorCode::InvalidScene,
                client_message(input, &e),
            ))
        })?;
        let needed = match mode {
            PreprocessMode::Never => false,
            PreprocessMode::Always => true,
            PreprocessMode::Auto => !has_features(&inputs) || features_partial(input),
        };
        if !needed {
            return Ok(());
        }
        let preprocessor = self.preprocessor().map_err(|e| {
            JobError::Failed(JobFailure::new(
                JobErrorCode::PreprocessFailed,
                e.to_string(),
            ))
        })?;
        progress.set_stage(JobStage::Preprocess);
        // `always` replaces uploaded features, once: the marker says this attempt's photos are
        // its own, so a restarted job resumes instead of starting over.
        let marker = input.join(".lightsplat-preprocessed");
        let force = mode == PreprocessMode::Always && !marker.exists();
        let _ = std::fs::write(input.join(".lightsplat-preprocessing"), b"");
        let report = preprocessor
            .run(input, force, &PhotoProgress(progress))
            .map_err(|e| match e {
                PreprocessError::Cancelled => JobError::Stopped,
                e => JobError::Failed(JobFailure::new(
                    failure_code(&e),
                    format!("preprocessing: {}", client_message(input, &e)),
                )),
            })?;
        let _ = std::fs::write(&marker, b"");
        let _ = std::fs::remove_file(input.join(".lightsplat-preprocessing"));
        // Shared stores: the features go with the scene's input, so a later attempt (or
        // another worker) distills from them instead of preprocessing again.
        self.backing
            .commit_preprocessed_input(id)
            .map_err(|e| match e {
                crate::backing::BackingError::Unavailable(m) => JobError::Unavailable(m),
                e => JobError::Failed(JobFailure::new(
                    JobErrorCode::Storage,
                    format!("storing the preprocessed features: {e}"),
                )),
            })?;
        tracing::info!(
            "scene {id}: preprocessed {} photos ({} already done) in {:.1} s",
            report.run.processed,
            report.run.skipped.len(),
            report.run.seconds
        );
        Ok(())
    }
}

/// A preprocess stage that started and did not finish: resume it even if some features exist.
fn features_partial(input: &Path) -> bool {
    input.join(".lightsplat-preprocessing").exists()
}

/// Photos a client can fix are its scene's fault; models and runtimes the server's.
fn failure_code(e: &PreprocessError) -> JobErrorCode {
    match e {
        PreprocessError::Image { .. }
        | PreprocessError::TooLarge { .. }
        | PreprocessError::Invalid(_)
        | PreprocessError::Scene(_)
        | PreprocessError::Io { .. } => JobErrorCode::InvalidScene,
        _ => JobErrorCode::PreprocessFailed,
    }
}

/// A photo's size from its header, without decoding it.
fn image_dimensions(path: &Path) -> Result<(usize, usize), PreprocessError> {
    lightsplat_preprocess::image::dimensions(path)
}

/// Photos done → the record's `views_done`/`views_total`; the job's cancel → stop.
struct PhotoProgress<'a>(&'a JobProgress);

impl PreprocessProgress for PhotoProgress<'_> {
    fn begin(&self, total: usize) {
        let mut live = self.0.live.lock();
        live.views_done = 0;
        live.views_total = total;
    }
    fn photo(&self, done: usize, total: usize, name: &str, outcome: PhotoOutcome) {
        {
            let mut live = self.0.live.lock();
            live.views_done = done;
            live.views_total = total;
        }
        tracing::debug!(
            "scene {}: preprocessed {name} ({done}/{total}, {outcome:?})",
            self.0.id
        );
    }
    fn canceled(&self) -> bool {
        lightsplat_core::distill::Progress::canceled(self.0)
    }
}
