//! Uploads: an archive or a directory checked, staged and recorded, and its job queued.

use super::{client_message, internal, open_scene, scene_error, Service, ServiceError};
use crate::archive::{self};
use crate::backing::BackingError;
use crate::preprocessing::PreprocessMode;
use crate::store::{self, JobState, SceneRecord};
use lightsplat_core::distill::DistillParams;
use lightsplat_core::scene::{SceneInputs, SceneSource};
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;

impl Service {
    /// A fresh path in the staging area for an upload being received.
    pub fn upload_path(&self) -> PathBuf {
        self.store()
            .staging_dir()
            .join(format!("{}.upload", store::new_id()))
    }

    pub(super) fn queue_full(&self) -> ServiceError {
        ServiceError::QueueFull {
            capacity: self.backing.capacity(),
            retry_after_s: 5,
        }
    }

    /// Refuses early when no job could be queued.
    pub fn check_accepting(&self) -> Result<(), ServiceError> {
        if self.shutdown.load(Ordering::SeqCst) {
            return Err(ServiceError::ShuttingDown);
        }
        if self.backing.waiting()? >= self.backing.capacity() {
            return Err(self.queue_full());
        }
        Ok(())
    }

    /// Unpacks and checks an uploaded archive, stages it, records the scene and queues its
    /// job. Blocking (unpacking is disk work); the record is on disk before this returns.
    /// The upload file is removed either way.
    pub fn submit_archive(
        &self,
        upload: &Path,
        name: Option<String>,
        params: DistillParams,
        preprocess: PreprocessMode,
    ) -> Result<SceneRecord, ServiceError> {
        let result = self.check_accepting().and_then(|_| {
            let id = store::new_id();
            let staging = self.store().staging_dir().join(&id);
            std::fs::create_dir_all(&staging).map_err(|e| internal("staging", e))?;
            let r = self.stage_archive(upload, &staging, &id, name, params, preprocess);
            if staging.exists() {
                let _ = std::fs::remove_dir_all(&staging);
            }
            r
        });
        let _ = std::fs::remove_file(upload);
        result
    }

    /// Registers a scene whose input directory is already staged at `input` (moved into the
    /// store), and queues its job.
    pub(super) fn register(
        &self,
        id: &str,
        input: &Path,
        name: String,
        params: DistillParams,
        preprocess: PreprocessMode,
        acknowledged: bool,
    ) -> Result<SceneRecord, ServiceError> {
        self.backing.commit_input(id, input).map_err(|e| match e {
            BackingError::Io(e) => internal("storing the staged scene", e),
            e => ServiceError::from(e),
        })?;
        let now = store::now();
        let record = SceneRecord {
            id: id.to_string(),
            name,
            params,
            created: now,
            updated: now,
            started: None,
            finished: None,
            attempts: 0,
            preprocess,
            state: JobState::Queued,
        };
        let revision = match self.backing.create_record(&record) {
            Ok(r) => r,
            // Another replica registered this id first (the demo): its scene stays.
            Err(BackingError::Conflict) => {
                self.backing.forget_local(id);
                return Err(ServiceError::Conflict(format!("scene {id} exists already")));
            }
            Err(e) => {
                let _ = self.backing.remove_scene(id);
                return Err(match e {
                    BackingError::Io(e) => internal("writing the scene's record", e),
                    e => ServiceError::from(e),
                });
            }
        };
        self.insert(record.clone(), revision, None);
        if let Err(e) = self.backing.enqueue(id, acknowledged) {
            self.scenes.write().remove(id);
            let _ = self.backing.remove_scene(id);
            return Err(match e {
                BackingError::QueueFull => self.queue_full(),
                e => ServiceError::from(e),
            });
        }
        tracing::info!("scene {id} queued ({} waiting)", self.queue_depth().0);
        Ok(record)
    }

    /// Unpacks `archive` into `staging`, checks the scene, and registers it.
    pub(super) fn stage_archive(
        &self,
        archive_path: &Path,
        staging: &Path,
        id: &str,
        name: Option<String>,
        params: DistillParams,
        preprocess: PreprocessMode,
    ) -> Result<SceneRecord, ServiceError> {
        let (entries, bytes) = archive::unpack_within(
            archive_path,
            staging,
            self.config.archive_limits,
            Some(&self.staging),
        )?;
        // One merged scene folder, or a data folder and a model folder side by side.
        let inputs = SceneInputs::discover(staging).map_err(|e| scene_error(staging, e))?;
        if self.needs_preprocessing(&inputs, preprocess)? {
            let summary = self.check_photos(staging, &inputs)?;
            let name = name.unwrap_or_else(|| archive_name(&inputs, staging, id));
            tracing::info!(
                "scene {id} ({name}): {entries} entries, {bytes} bytes unpacked; {summary}; \
                 its job preprocesses the photos first"
            );
            return self.register(id, staging, name, params, preprocess, false);
        }
        let source = SceneSource::open_inputs(&inputs).map_err(|e| scene_error(staging, e))?;
        // The PLY's header and size too, before the 202: a truncated or foreign PLY is the
        // uploader's error now, not a failed job later; an empty one is no scene.
        let gaussians = lightsplat_core::scene::ply::check_header(&source.ply_path)
            .map_err(|e| scene_error(staging, e))?;
        // A job's memory grows with the mask maps' pixels (renders and their buffers), not
        // with the upload's bytes: a 3.6 MB archive of constant 4000×3000 maps would cost GBs.
        if let Some(v) = source
            .views
            .iter()
            .find(|v| (v.mask_width as u64) * (v.mask_height as u64) > self.config.max_view_pixels)
        {
            return Err(ServiceError::TooLarge(format!(
                "view {} has {}×{} mask maps ({} pixels); this server takes at most {} pixels a view (--max-view-pixels); downscale the masks (distillation renders at their resolution)",
                v.name,
                v.mask_width,
                v.mask_height,
                v.mask_width as u64 * v.mask_height as u64,
                self.config.max_view_pixels
            )));
        }
        if gaussians == 0 {
            return Err(ServiceError::unusable_scene_message(format!(
                "{} holds no Gaussians (element vertex 0)",
                client_message(staging, &source.ply_path.display())
            )));
        }
        // A name from the archive's folder: control characters replaced, length bounded (the
        // query's `name` was checked by the API).
        let name = name.unwrap_or_else(|| archive_name(&inputs, staging, id));
        tracing::info!(
            "scene {id} ({name}): {entries} entries, {bytes} bytes unpacked; {}; {}",
            source
                .layout
                .summary()
                .replace(&staging.display().to_string(), "<upload>"),
            source.report.summary()
        );
        self.register(id, staging, name, params, preprocess, false)
    }

    /// A scene from a directory on this machine (the demo): moved into the store and queued.
    pub fn submit_directory(
        &self,
        id: &str,
        dir: &Path,
        name: String,
        params: DistillParams,
    ) -> Result<SceneRecord, ServiceError> {
        open_scene(dir).map_err(|e| scene_error(dir, e))?;
        self.register(id, dir, name, params, PreprocessMode::Auto, true)
    }
}

/// A name from the archive's folder: control characters replaced, length bounded (the query's
/// `name` was checked by the API).
fn archive_name(inputs: &SceneInputs, staging: &Path, id: &str) -> String {
    inputs
        .source
        .as_deref()
        .filter(|d| *d != staging)
        .and_then(|d| d.file_name())
        .and_then(|n| n.to_str())
        .unwrap_or(id)
        .chars()
        .take(256)
        .map(|c| if c.is_control() { '?' } else { c })
        .collect()
}
