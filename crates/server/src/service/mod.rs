//! The service core: scenes, their jobs and their resident fields. Knows no HTTP — the
//! transport (`api`) only parses requests and maps [`ServiceError`]s to statuses (in
//! `crate::error`, once).
//!
//! Locking: one map of scenes behind a read-write lock, held only for in-memory edits. Disk
//! writes of a scene's record happen outside it, serialized per scene, and always write the
//! record's latest state (so two updates can never land on disk in the wrong order).

mod edits;
pub use edits::{EditSelection, ExportKind, ExportRequest, SelectionInput};
mod error;
mod rendering;
pub use rendering::splat_cache_path;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use parking_lot::{Mutex, RwLock};

use lightsplat_core::distill::{self, DistillError, DistillParams};
use lightsplat_core::field::{Field, FieldMeta};
use lightsplat_core::query::{self, SelectMode, Selection};
use lightsplat_core::render::Backend;
use lightsplat_core::scene::{FeatureEncoder, SceneError, SceneInputs, SceneSource};
use lightsplat_text::TextEncoder;

use crate::archive::{self, ArchiveLimits};
use crate::backing::{Backing, BackingError, RecordSink, Revision};
use crate::jobs::{JobEnd, JobProgress, JobRunner, JobTicket, LiveProgress};
use crate::metrics::Metrics;
pub use crate::resident::{RenderData, Resident};
use crate::store::{self, JobErrorCode, JobFailure, JobStage, JobState, SceneRecord, Store};
pub use error::ServiceError;

#[derive(Debug, Clone)]
pub struct ServiceConfig {
    pub data: PathBuf,
    pub queue_capacity: usize,
    pub archive_limits: ArchiveLimits,
    /// Bytes all uploads in flight may stage together (bodies and what they unpack to).
    pub max_staging: u64,
    /// Sleep before each job starts (testing the queue and crash recovery; 0 in production).
    pub job_delay: Duration,
    /// Sleep between a job's field commit and its ready write (testing the fencing; 0).
    pub job_save_delay: Duration,
    /// Sleep in each field load on a query (testing that it blocks nothing else; 0).
    pub field_load_delay: Duration,
    /// Largest mask map (width × height) an uploaded view may have.
    pub max_view_pixels: u64,
    /// Most bytes the resident fields may hold together before the least recently used are
    /// dropped (reloaded from the store on their next query); 0: no limit (every ready scene
    /// stays resident, the embedded mode's default).
    pub resident_budget: usize,
    /// Shared backings: a job started this many times without finishing (its workers died)
    /// fails instead of being tried again.
    pub max_attempts: u32,
    /// Shared backings: how often a running job writes its progress and tells the queue it is
    /// alive.
    pub heartbeat: Duration,
    /// What a request may ask of the whole-scene routes.
    pub limits: RequestLimits,
}

/// Caps on what requests may make the server keep or compute (each a `serve` option).
#[derive(Debug, Clone, Copy)]
pub struct RequestLimits {
    /// Kept edits per scene (`--max-kept-edits`).
    pub max_kept_edits: usize,
    /// Bytes of PLY a scene's kept edits may hold together (`--max-kept-edit-bytes`).
    pub max_kept_edit_bytes: u64,
    /// Classes one segmentation or labelled export may name (`--max-classes`).
    pub max_classes: usize,
}

impl Default for RequestLimits {
    fn default() -> Self {
        RequestLimits {
            max_kept_edits: 32,
            max_kept_edit_bytes: 16 << 30,
            max_classes: 256,
        }
    }
}

struct Entry {
    record: SceneRecord,
    /// The record's revision in the backing (what a write says it read).
    revision: Revision,
    cancel: Arc<AtomicBool>,
    live: Arc<Mutex<LiveProgress>>,
    resident: Option<Arc<Resident>>,
    /// Serializes this scene's record writes (held while writing, never with the map lock).
    persist: Arc<Mutex<()>>,
    /// Serializes loading the field of a ready scene that is not resident.
    loading: Arc<Mutex<()>>,
    /// Guards the scene's directory: writes into it (a kept edit moved into place, a cached
    /// `.splat`) hold it shared and find `false` once the scene is deleted; a delete holds it
    /// exclusively, so nothing lands in a directory being removed.
    files: Arc<RwLock<bool>>,
    /// The attempt of this scene's job that runs in this process, if one does.
    running_here: Option<u32>,
}

/// A text encoder the server holds, under the name queries use (`model=NAME`).
pub struct NamedEncoder {
    pub name: String,
    pub encoder: Arc<TextEncoder>,
    /// The encoder as scenes record it.
    pub identity: FeatureEncoder,
}

impl NamedEncoder {
    pub fn new(name: Option<String>, encoder: Arc<TextEncoder>) -> Self {
        let id = encoder.identity();
        let identity = FeatureEncoder {
            name: id.name.clone(),
            dim: id.dim,
            xxh3: Some(id.xxh3.clone()),
        };
        NamedEncoder {
            name: name.unwrap_or_else(|| id.name.clone()),
            encoder,
            identity,
        }
    }
}

/// How a text query is checked against the scene (see [`query::encoder_warning`]).
#[derive(Debug, Clone, Default)]
pub struct TextOptions {
    /// The encoder to use by name; default: the one the scene records, else the first.
    pub model: Option<String>,
    /// Refuse (422) instead of warning.
    pub strict: bool,
}

/// A selection with what the answer says about its query.
pub struct Answer<T> {
    pub resident: Arc<Resident>,
    pub value: T,
    /// The encoder that made a text query.
    pub encoder: Option<FeatureEncoder>,
    pub warning: Option<String>,
}

/// A query: text (through the encoder) or an embedding.
#[derive(Debug, Clone)]
pub enum QueryInput {
    Text(String),
    Embedding(Vec<f32>),
}

pub struct Service {
    /// Where records, inputs and fields are kept, and the job queue.
    pub backing: Arc<dyn Backing>,
    /// Kept edits (derived scenes) of the ready scenes.
    pub edits: crate::edit_store::EditStore,
    pub metrics: Metrics,
    scenes: RwLock<HashMap<String, Entry>>,
    /// The text encoders, the first the default; or why there are none.
    encoders: Result<Vec<NamedEncoder>, String>,
    pub shutdown: Arc<AtomicBool>,
    /// What the uploads in flight hold of `config.max_staging`.
    pub staging: crate::archive::StagingBudget,
    pub(crate) config: ServiceConfig,
    /// The rasterizer the workers distill with and PNGs are rendered by.
    pub(crate) backend: Arc<dyn Backend>,
}

/// A stored scene: a merged folder, or a data and a model folder side by side.
pub(crate) fn open_scene(dir: &Path) -> Result<SceneSource, SceneError> {
    SceneSource::open_inputs(&SceneInputs::discover(dir)?)
}

/// A scene error as a client may see it: paths relative to the upload, not the server's own
/// (staging or data directory).
pub(crate) fn client_message(root: &Path, e: &dyn std::fmt::Display) -> String {
    let root = root.display().to_string();
    e.to_string()
        .replace(&format!("{root}/"), "")
        .replace(&root, "<upload>")
}

fn scene_error(root: &Path, e: SceneError) -> ServiceError {
    ServiceError::unusable_scene_message(client_message(root, &e))
}

pub(crate) fn internal(what: &str, e: impl std::fmt::Display) -> ServiceError {
    ServiceError::Internal(format!("{what}: {e}"))
}

/// How a job ended without a field.
enum JobError {
    /// Canceled, deleted, or interrupted by shutdown.
    Stopped,
    /// The shared store could not be reached: the job is handed out again later.
    Unavailable(String),
    Failed(JobFailure),
}

/// What [`Service::start_job`] found.
enum StartJob {
    Started {
        params: DistillParams,
        cancel: Arc<AtomicBool>,
        live: Arc<Mutex<LiveProgress>>,
        /// The record's attempt count with this start.
        attempt: u32,
    },
    /// Deleted, canceled or over: nothing to run.
    Skip,
    /// The store cannot be reached: hand the job out again later.
    Retry,
}

impl From<DistillError> for JobError {
    fn from(e: DistillError) -> Self {
        match e {
            DistillError::Canceled => JobError::Stopped,
            e => JobError::Failed(JobFailure::from(&e)),
        }
    }
}

impl Service {
    /// A service over the data directory `config.data` (the embedded mode).
    pub fn open(
        config: ServiceConfig,
        encoders: Result<Vec<NamedEncoder>, String>,
        backend: Arc<dyn Backend>,
    ) -> std::io::Result<Arc<Service>> {
        let backing = crate::backing::LocalBacking::open(&config.data, config.queue_capacity)?;
        Self::open_on(config, encoders, backend, backing).map_err(|e| match e {
            BackingError::Io(e) => e,
            e => std::io::Error::other(e.to_string()),
        })
    }

    /// Opens the backing's scenes: with a local backing, ready scenes are loaded into memory
    /// and jobs that were queued or running when the server stopped are queued again; with a
    /// shared one, the records are read (fields load on first use) and the shared queue keeps
    /// its own jobs.
    pub fn open_on(
        config: ServiceConfig,
        encoders: Result<Vec<NamedEncoder>, String>,
        backend: Arc<dyn Backend>,
        backing: Arc<dyn Backing>,
    ) -> Result<Arc<Service>, BackingError> {
        let service = Arc::new(Service {
            edits: crate::edit_store::EditStore::default(),
            metrics: Metrics::default(),
            scenes: RwLock::new(HashMap::new()),
            encoders: encoders.and_then(|e| {
                if e.is_empty() {
                    Err("no text encoder was given".into())
                } else {
                    Ok(e)
                }
            }),
            shutdown: Arc::new(AtomicBool::new(false)),
            staging: crate::archive::StagingBudget::new(config.max_staging),
            backing,
            config,
            backend,
        });
        let mut requeued = 0;
        let shared = service.backing.shared();
        for (mut record, mut revision) in service.backing.load_records()? {
            let mut resident = None;
            match &record.state {
                // Shared: loaded on the first query, from the store.
                JobState::Ready { .. } if shared => {}
                JobState::Ready { .. } => match Field::load(&service.store().field_dir(&record.id))
                {
                    Ok((field, meta)) => {
                        resident = Some(Arc::new(Resident::new(field, meta)));
                        service.edits.load(service.store(), &record.id);
                    }
                    Err(e) => {
                        tracing::error!("scene {}: its field does not load: {e}", record.id);
                        record.state = JobState::Failed {
                            error: JobFailure::new(
                                JobErrorCode::Storage,
                                format!("the distilled field does not load: {e}"),
                            ),
                        };
                        revision = service.backing.save_record(&record, revision)?;
                    }
                },
                JobState::Queued | JobState::Running { .. }
                    if service.backing.requeue_on_start() =>
                {
                    record.state = JobState::Queued;
                    record.updated = store::now();
                    revision = service.backing.save_record(&record, revision)?;
                    service.backing.enqueue(&record.id, true)?;
                    requeued += 1;
                }
                JobState::Queued | JobState::Running { .. } => {}
                JobState::Failed { .. } | JobState::Canceled => {}
            }
            service.insert(record, revision, resident);
        }
        let n = service.scenes.read().len();
        tracing::info!(
            "{}: {n} scenes, {requeued} jobs requeued",
            service.backing.describe()
        );
        let sink: Arc<dyn RecordSink> = service.clone();
        service.backing.watch(Arc::downgrade(&sink));
        Ok(service)
    }

    /// The local working copy of the scenes (the data directory).
    pub fn store(&self) -> &Store {
        self.backing.local()
    }

    fn insert(&self, record: SceneRecord, revision: Revision, resident: Option<Arc<Resident>>) {
        self.scenes.write().insert(
            record.id.clone(),
            Entry {
                record,
                revision,
                cancel: Arc::new(AtomicBool::new(false)),
                live: Arc::new(Mutex::new(LiveProgress::default())),
                resident,
                persist: Arc::new(Mutex::new(())),
                loading: Arc::new(Mutex::new(())),
                files: Arc::new(RwLock::new(true)),
                running_here: None,
            },
        );
    }

    /// Jobs waiting for a worker, and how many may wait.
    pub fn queue_depth(&self) -> (usize, usize) {
        (self.backing.waiting().unwrap_or(0), self.backing.capacity())
    }

    /// No worker takes another job (shutdown).
    pub fn close_queue(&self) {
        self.backing.close()
    }

    /// Changes a scene's record: the new record is written to disk first (outside the map
    /// lock, serialized per scene), then published in memory with `publish`'s other changes, so
    /// whatever a client has seen is already on disk. `false` when the scene no longer exists
    /// (nothing written). A failed write is returned; a local disk's failure is published
    /// anyway, an unavailable shared store's is not (memory never runs ahead of the store).
    ///
    /// With a shared backing, a write that another process's change beat (a cancel, a delete,
    /// a second worker) is refused: the record is read again and published, the scene's job
    /// is told to stop, and [`BackingError::Conflict`] is returned (nothing of `change` was
    /// written).
    fn update(
        &self,
        id: &str,
        change: impl FnOnce(&mut SceneRecord),
        publish: impl FnOnce(&mut Entry),
    ) -> Result<bool, BackingError> {
        self.update_if(id, |_| true, change, publish)
    }

    /// [`Service::update`] when `holds(record)` (under the scene's persist lock, on the record
    /// as it is now); `Ok(false)` and nothing written when it does not: a job attempt writes
    /// its outcome only over its own running record, never over a cancel, a delete or a later
    /// attempt.
    fn update_if(
        &self,
        id: &str,
        holds: impl FnOnce(&SceneRecord) -> bool,
        change: impl FnOnce(&mut SceneRecord),
        publish: impl FnOnce(&mut Entry),
    ) -> Result<bool, BackingError> {
        let Some(persist) = self.scenes.read().get(id).map(|e| e.persist.clone()) else {
            return Ok(false);
        };
        // Every record change goes through here holding this lock: nothing can change the
        // record between the copy and the publish.
        let _writing = persist.lock();
        let Some((mut record, read)) = self
            .scenes
            .read()
            .get(id)
            .map(|e| (e.record.clone(), e.revision))
        else {
            return Ok(false); // deleted meanwhile: its directory is gone, write nothing
        };
        if !holds(&record) {
            return Ok(false);
        }
        change(&mut record);
        record.updated = store::now();
        let saved = match self.backing.save_record(&record, read) {
            Err(BackingError::Conflict) => {
                let now = self.backing.load_record(id).ok().flatten();
                self.apply_remote(id, now);
                return Err(BackingError::Conflict);
            }
            // The shared store is down: nothing changed there, so nothing changes here (a
            // 503 changes nothing; the caller tries again or tells its client).
            Err(e @ BackingError::Unavailable(_)) => return Err(e),
            // The local disk failed: published anyway (the error is logged; the next write
            // carries the whole record again).
            Err(e) => Err(e),
            Ok(revision) => Ok(revision),
        };
        let mut map = self.scenes.write();
        let Some(e) = map.get_mut(id) else {
            return Ok(false);
        };
        e.record = record;
        if let Ok(revision) = saved {
            e.revision = revision;
        }
        publish(e);
        saved.map(|_| true)
    }

    /// Another process's view of a scene replaces this one's: a newer record is published (a
    /// final one, or one whose job another worker took, stops the job running here), a
    /// deleted scene is dropped with its local copies. Callers hold the scene's persist lock
    /// when it has an entry.
    fn apply_remote(&self, id: &str, now: Option<(SceneRecord, Revision)>) {
        match now {
            None => {
                let gone = self.scenes.write().remove(id);
                if let Some(entry) = gone {
                    entry.cancel.store(true, Ordering::SeqCst);
                    *entry.files.write() = false;
                    self.edits.remove_scene(id);
                    // No record write of this scene is in flight: callers hold its persist
                    // lock (which is not reentrant: it is not taken again here).
                    self.backing.forget_local(id);
                    tracing::info!("scene {id}: deleted elsewhere");
                }
            }
            Some((record, revision)) => {
                let mut map = self.scenes.write();
                match map.get_mut(id) {
                    Some(e) if e.revision >= revision => {} // this process's own write, or older
                    Some(e) => {
                        // Another worker took the job this process runs (it was handed out
                        // again): this one stops without writing.
                        let taken = e.running_here.is_some_and(|a| a != record.attempts);
                        if record.state.is_final() || taken {
                            e.cancel.store(true, Ordering::SeqCst);
                        }
                        // A field replaced by another process (re-distilled) is dropped, its
                        // working copy too, and loaded again on its next query.
                        let was_ready = matches!(e.record.state, JobState::Ready { .. });
                        if was_ready
                            && (!matches!(record.state, JobState::Ready { .. })
                                || e.record.finished != record.finished)
                        {
                            e.resident = None;
                            self.backing.forget_local_field(id);
                        }
                        e.record = record;
                        e.revision = revision;
                    }
                    None => {
                        drop(map);
                        self.insert(record, revision, None);
                    }
                }
            }
        }
    }

    pub fn backend_name(&self) -> String {
        self.backend.name()
    }

    /// The default text encoder (the first given).
    pub fn encoder(&self) -> Result<&Arc<TextEncoder>, ServiceError> {
        self.encoders()
            .and_then(|e| {
                e.first()
                    .ok_or_else(|| ServiceError::EncoderUnavailable("none".into()))
            })
            .map(|e| &e.encoder)
    }

    fn encoders(&self) -> Result<&[NamedEncoder], ServiceError> {
        self.encoders
            .as_deref()
            .map_err(|e| ServiceError::EncoderUnavailable(e.clone()))
    }

    /// (name, dimension) of every encoder, or why there are none: for /readyz.
    pub fn encoder_status(&self) -> Result<Vec<(String, usize)>, String> {
        self.encoders
            .as_ref()
            .map(|list| {
                list.iter()
                    .map(|e| (e.name.clone(), e.encoder.dim()))
                    .collect()
            })
            .map_err(|e| e.clone())
    }

    /// The encoder for a text query on `resident`: the one named, else the one the scene's
    /// features record (same content hash, else same name), else the default.
    fn encoder_for(
        &self,
        resident: &Resident,
        model: Option<&str>,
    ) -> Result<&NamedEncoder, ServiceError> {
        let list = self.encoders()?;
        if let Some(name) = model {
            return list.iter().find(|e| e.name == name).ok_or_else(|| {
                ServiceError::InvalidInput(format!(
                    "no text encoder named {name:?}; this server has {}",
                    list.iter()
                        .map(|e| e.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ))
            });
        }
        if let Some(scene) = &resident.meta.feature_encoder {
            let by_hash = scene
                .xxh3
                .as_ref()
                .and_then(|h| list.iter().find(|e| e.identity.xxh3.as_ref() == Some(h)));
            if let Some(e) = by_hash.or_else(|| list.iter().find(|e| e.identity.name == scene.name))
            {
                return Ok(e);
            }
        }
        Ok(&list[0])
    }

    /// A fresh path in the staging area for an upload being received.
    pub fn upload_path(&self) -> PathBuf {
        self.store()
            .staging_dir()
            .join(format!("{}.upload", store::new_id()))
    }

    fn queue_full(&self) -> ServiceError {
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
    ) -> Result<SceneRecord, ServiceError> {
        let result = self.check_accepting().and_then(|_| {
            let id = store::new_id();
            let staging = self.store().staging_dir().join(&id);
            std::fs::create_dir_all(&staging).map_err(|e| internal("staging", e))?;
            let r = self.stage_archive(upload, &staging, &id, name, params);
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
    fn register(
        &self,
        id: &str,
        input: &Path,
        name: String,
        params: DistillParams,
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
    fn stage_archive(
        &self,
        archive_path: &Path,
        staging: &Path,
        id: &str,
        name: Option<String>,
        params: DistillParams,
    ) -> Result<SceneRecord, ServiceError> {
        let (entries, bytes) = archive::unpack_within(
            archive_path,
            staging,
            self.config.archive_limits,
            Some(&self.staging),
        )?;
        // One merged scene folder, or a data folder and a model folder side by side.
        let inputs = SceneInputs::discover(staging).map_err(|e| scene_error(staging, e))?;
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
        let name = name.unwrap_or_else(|| {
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
        });
        tracing::info!(
            "scene {id} ({name}): {entries} entries, {bytes} bytes unpacked; {}; {}",
            source
                .layout
                .summary()
                .replace(&staging.display().to_string(), "<upload>"),
            source.report.summary()
        );
        self.register(id, staging, name, params, false)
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
        self.register(id, dir, name, params, true)
    }

    /// The record with live progress.
    pub fn get(&self, id: &str) -> Result<SceneRecord, ServiceError> {
        let map = self.scenes.read();
        let e = map
            .get(id)
            .ok_or_else(|| ServiceError::NotFound(format!("no scene {id:?}")))?;
        let mut r = e.record.clone();
        if let JobState::Running { .. } = r.state {
            let live = e.live.lock().clone();
            r.state = JobState::Running {
                stage: live.stage,
                views_done: live.views_done,
                views_total: live.views_total,
            };
        }
        if let (JobState::Ready { resident_bytes, .. }, Some(res)) = (&mut r.state, &e.resident) {
            *resident_bytes = res.bytes();
        }
        Ok(r)
    }

    pub fn contains(&self, id: &str) -> bool {
        self.scenes.read().contains_key(id)
    }

    pub fn list(&self) -> Vec<SceneRecord> {
        let ids: Vec<String> = self.scenes.read().keys().cloned().collect();
        let mut out: Vec<SceneRecord> = ids.iter().filter_map(|id| self.get(id).ok()).collect();
        out.sort_by(|a, b| (a.created, &a.id).cmp(&(b.created, &b.id)));
        out
    }

    /// Counts by state, resident bytes and Gaussians in all (scenes and kept edits): for
    /// /metrics.
    pub fn census(&self) -> (HashMap<&'static str, usize>, usize, usize) {
        let mut by_state = HashMap::new();
        for e in self.scenes.read().values() {
            *by_state.entry(e.record.state.name()).or_insert(0) += 1;
        }
        let (mut bytes, mut gaussians) = (0, 0);
        for r in self.residents() {
            bytes += r.bytes();
            gaussians += r.field.n_gaussians();
        }
        (by_state, bytes, gaussians)
    }

    /// Everything in memory that the resident budget counts: the ready scenes' fields and
    /// the kept edits' fields, each with its render data and caches.
    fn residents(&self) -> Vec<Arc<Resident>> {
        let mut out: Vec<Arc<Resident>> = self
            .scenes
            .read()
            .values()
            .filter_map(|e| e.resident.clone())
            .collect();
        out.extend(self.edits.entries().iter().filter_map(|e| e.loaded()));
        out
    }

    /// Scene `id`'s files lock: `true` while its directory is there.
    fn scene_files(&self, id: &str) -> Result<Arc<RwLock<bool>>, ServiceError> {
        self.scenes
            .read()
            .get(id)
            .map(|e| e.files.clone())
            .ok_or_else(|| ServiceError::NotFound(format!("no scene {id:?}")))
    }

    /// Runs `write`, a change to scene `id`'s directory (a kept edit moved into place, a
    /// cached file), unless the scene was deleted: a delete waits for it, and none starts
    /// once a delete began (404 then).
    pub(crate) fn in_scene_dir<T>(
        &self,
        id: &str,
        write: impl FnOnce() -> Result<T, ServiceError>,
    ) -> Result<T, ServiceError> {
        let files = self.scene_files(id)?;
        let alive = files.read();
        if !*alive {
            return Err(ServiceError::NotFound(format!("no scene {id:?}")));
        }
        write()
    }

    /// [`Service::in_scene_dir`] with the directory to itself: no write into it runs
    /// meanwhile (deleting a kept edit).
    pub(crate) fn in_scene_dir_exclusive<T>(
        &self,
        id: &str,
        change: impl FnOnce() -> Result<T, ServiceError>,
    ) -> Result<T, ServiceError> {
        let files = self.scene_files(id)?;
        let alive = files.write();
        if !*alive {
            return Err(ServiceError::NotFound(format!("no scene {id:?}")));
        }
        change()
    }

    /// Deletes a scene; a running job stops at its next view.
    pub fn delete(&self, id: &str) -> Result<(), ServiceError> {
        if !self.contains(id) {
            return Err(ServiceError::NotFound(format!("no scene {id:?}")));
        }
        // Gone from the shared store first: a store that cannot be reached refuses the delete
        // (503) and the scene stays as it was.
        if self.backing.shared() {
            self.backing.remove_scene(id)?;
        }
        let Some(entry) = self.scenes.write().remove(id) else {
            if self.backing.shared() {
                // This process's own watch saw the delete first and dropped the scene.
                tracing::info!("scene {id} deleted");
                return Ok(());
            }
            return Err(ServiceError::NotFound(format!("no scene {id:?}")));
        };
        entry.cancel.store(true, Ordering::SeqCst);
        // Writes into the scene's directory in flight finish first; none starts after.
        *entry.files.write() = false;
        self.edits.remove_scene(id);
        if self.backing.unqueue(id) {
            self.metrics.job_finished("canceled", None);
        }
        // Wait for a record write in flight, so it cannot land in the directory being removed.
        let _writing = entry.persist.lock();
        if self.backing.shared() {
            self.backing.forget_local(id);
        } else {
            self.backing.remove_scene(id).map_err(|e| match e {
                BackingError::Io(e) => internal("removing the scene's files", e),
                e => ServiceError::from(e),
            })?;
        }
        tracing::info!("scene {id} deleted (was {})", entry.record.state.name());
        Ok(())
    }

    /// Cancels a scene's job: a queued job is canceled at once, a running one at its next
    /// view. The scene stays, `canceled`, until deleted. Canceling a job that is over is a
    /// conflict.
    pub fn cancel(&self, id: &str) -> Result<SceneRecord, ServiceError> {
        let was_waiting = {
            let map = self.scenes.read();
            let e = map
                .get(id)
                .ok_or_else(|| ServiceError::NotFound(format!("no scene {id:?}")))?;
            if e.record.state.is_final() {
                return Err(ServiceError::Conflict(format!(
                    "scene {id} is {}; only a queued or running job can be canceled",
                    e.record.state.name()
                )));
            }
            // A shared queue's worker may be on another machine: the record says canceled at
            // once, and that worker stops when it sees it. The job running here (if any) is
            // told only once the store took the record, so a 503 changes nothing.
            if !self.backing.shared() {
                e.cancel.store(true, Ordering::SeqCst);
            }
            self.backing.unqueue(id) || self.backing.shared()
        };
        if was_waiting {
            self.update(
                id,
                |r| {
                    r.state = JobState::Canceled;
                    r.finished = Some(store::now());
                },
                |e| e.cancel.store(true, Ordering::SeqCst),
            )
            .map_err(|e| match e {
                BackingError::Io(e) => internal("writing scene.json", e),
                e => ServiceError::from(e),
            })?;
            self.metrics.job_finished("canceled", None);
            tracing::info!("scene {id}: queued job canceled");
        } else {
            tracing::info!("scene {id}: cancel requested; the job stops at its next view");
        }
        self.get(id)
    }

    /// A ready scene's field in memory: resident already, or loaded now from the backing (a
    /// shared store's scenes load on their first query, and come back after being dropped for
    /// the resident budget).
    pub fn resident(&self, id: &str) -> Result<Arc<Resident>, ServiceError> {
        let loading = {
            let map = self.scenes.read();
            let e = map
                .get(id)
                .ok_or_else(|| ServiceError::NotFound(format!("no scene {id:?}")))?;
            if let Some(r) = &e.resident {
                r.touch();
                return Ok(r.clone());
            }
            if !matches!(e.record.state, JobState::Ready { .. }) {
                return Err(ServiceError::NotReady {
                    id: id.to_string(),
                    status: e.record.state.name().to_string(),
                });
            }
            e.loading.clone()
        };
        // One load per scene at a time; the others wait for it and take its result.
        let _one = loading.lock();
        if let Some(r) = self.scenes.read().get(id).and_then(|e| e.resident.clone()) {
            return Ok(r);
        }
        let started = Instant::now();
        std::thread::sleep(self.config.field_load_delay);
        let dir = self.backing.fetch_field(id, self.ready_attempt(id))?;
        let (field, meta) = Field::load(&dir).map_err(|e| {
            internal(
                "loading the scene's field",
                client_message(self.store().root.as_path(), &e),
            )
        })?;
        let resident = Arc::new(Resident::new(field, meta));
        {
            let mut map = self.scenes.write();
            let e = map
                .get_mut(id)
                .ok_or_else(|| ServiceError::NotFound(format!("no scene {id:?}")))?;
            e.resident = Some(resident.clone());
        }
        self.metrics.field_loaded(started.elapsed().as_secs_f64());
        tracing::info!(
            "scene {id}: field loaded in {:.2} s ({} bytes)",
            started.elapsed().as_secs_f64(),
            resident.bytes()
        );
        self.enforce_resident_budget(Some(&resident));
        Ok(resident)
    }

    /// Drops the least recently used residents (scenes' and kept edits' fields, with their
    /// render data; never `keep`, the one a request is using) while together they hold more
    /// than the budget. Called whenever a resident grew: a field loaded, render data loaded,
    /// an RGB render kept.
    pub(crate) fn enforce_resident_budget(&self, keep: Option<&Arc<Resident>>) {
        let budget = self.config.resident_budget;
        if budget == 0 {
            return;
        }
        let kept = |r: &Arc<Resident>| keep.is_some_and(|k| Arc::ptr_eq(k, r));
        loop {
            let residents = self.residents();
            let total: usize = residents.iter().map(|r| r.bytes()).sum();
            if total <= budget {
                return;
            }
            let Some(victim) = residents
                .iter()
                .filter(|r| !kept(r))
                .min_by_key(|r| r.last_used())
                .cloned()
            else {
                return;
            };
            // Whichever scene or edit holds it lets it go.
            let mut dropped = None;
            for (id, e) in self.scenes.write().iter_mut() {
                if e.resident.as_ref().is_some_and(|r| Arc::ptr_eq(r, &victim)) {
                    e.resident = None;
                    dropped = Some(format!("scene {id}"));
                }
            }
            if dropped.is_none() {
                for e in self.edits.entries() {
                    if e.loaded().is_some_and(|r| Arc::ptr_eq(&r, &victim)) {
                        e.evict();
                        dropped = Some(format!("edit {}/{}", e.record.scene, e.record.id));
                    }
                }
            }
            let Some(what) = dropped else {
                return; // gone meanwhile (deleted): the next pass counts again
            };
            self.metrics.field_evicted();
            tracing::info!(
                "{what}: field dropped from memory ({} bytes; resident budget {budget} bytes)",
                victim.bytes()
            );
        }
    }

    pub fn field_path(&self, id: &str) -> Result<PathBuf, ServiceError> {
        self.resident(id)?;
        Ok(self
            .backing
            .fetch_field(id, self.ready_attempt(id))?
            .join("field.safetensors"))
    }

    /// Sweeps the shared store for orphans every `every` (the first time at once), removing
    /// those older than `age`, until shutdown.
    pub fn sweep_orphans_every(&self, every: Duration, age: Duration) {
        loop {
            match self.backing.sweep_orphans(age) {
                Ok(swept) => {
                    let m = &self.metrics;
                    m.orphan_objects
                        .fetch_add(swept.objects as u64, Ordering::Relaxed);
                    m.orphan_bytes
                        .fetch_add(swept.object_bytes, Ordering::Relaxed);
                    m.orphan_chunks
                        .fetch_add(swept.chunks as u64, Ordering::Relaxed);
                }
                Err(e) => tracing::warn!("orphan sweep not done: {e}"),
            }
            let next = Instant::now() + every;
            while Instant::now() < next {
                if self.shutdown.load(Ordering::SeqCst) {
                    return;
                }
                std::thread::sleep(Duration::from_millis(200));
            }
        }
    }

    /// The attempt whose field a ready record names: its `attempts` (a ready record's attempt
    /// is the one that wrote it ready, and it never starts another).
    fn ready_attempt(&self, id: &str) -> u32 {
        self.scenes.read().get(id).map_or(0, |e| e.record.attempts)
    }

    /// The query embedding for `resident`, and for text the encoder that made it.
    pub(crate) fn embedding(
        &self,
        resident: &Resident,
        input: &QueryInput,
        text: &TextOptions,
    ) -> Result<(Vec<f32>, Option<&NamedEncoder>), ServiceError> {
        match input {
            QueryInput::Embedding(e) => Ok((e.clone(), None)),
            QueryInput::Text(t) => {
                let named = self.encoder_for(resident, text.model.as_deref())?;
                named.encoder.check_dim(resident.field.dim)?;
                Ok((named.encoder.encode(t)?, Some(named)))
            }
        }
    }

    /// The warning a text query's answer carries, or under `strict` the refusal.
    pub(crate) fn check_text(
        resident: &Resident,
        encoder: Option<&NamedEncoder>,
        queries: &[f32],
        text: &TextOptions,
    ) -> Result<Option<String>, ServiceError> {
        let Some(encoder) = encoder else {
            return Ok(None);
        };
        let warning = query::encoder_warning(
            query::score_summary(&resident.field, queries)?,
            resident.meta.feature_encoder.as_ref(),
            &encoder.identity,
        );
        match warning {
            Some(w) if text.strict => Err(ServiceError::EncoderMismatch(w)),
            w => Ok(w),
        }
    }

    pub fn select(
        &self,
        id: &str,
        input: &QueryInput,
        mode: SelectMode,
        negatives: Option<&[String]>,
        text: &TextOptions,
    ) -> Result<Answer<Selection>, ServiceError> {
        self.select_in(self.resident(id)?, input, mode, negatives, text)
    }

    /// [`Service::select`] on a resident scene or edit; ranked by relevancy against
    /// `negatives` (phrases, encoded with the query's encoder) when given.
    pub fn select_in(
        &self,
        resident: Arc<Resident>,
        input: &QueryInput,
        mode: SelectMode,
        negatives: Option<&[String]>,
        text: &TextOptions,
    ) -> Result<Answer<Selection>, ServiceError> {
        if let Some(phrases) = negatives {
            query::check_negative_phrases(phrases)?;
        }
        let (q, encoder) = self.embedding(&resident, input, text)?;
        let index = resident.cluster_index();
        let selection = match negatives {
            Some(phrases) => {
                let named = self.encoder_for(&resident, text.model.as_deref())?;
                let dim = resident.field.dim;
                named.encoder.check_dim(dim)?;
                let embeddings = named.encoder.encode_batch(phrases)?;
                let negatives = query::Negatives::new(phrases.to_vec(), &embeddings, dim)?;
                query::select_relevant(&resident.field, Some(index), &q, mode, &negatives)?
            }
            None => query::select_indexed(&resident.field, index, &q, mode)?,
        };
        let warning = Self::check_text(&resident, encoder, &q, text)?;
        Ok(Answer {
            encoder: encoder.map(|e| e.identity.clone()),
            resident,
            value: selection,
            warning,
        })
    }

    /// Labels per Gaussian for `classes` (each a text or an embedding).
    pub fn segment(
        &self,
        id: &str,
        classes: &[QueryInput],
        text: &TextOptions,
    ) -> Result<Answer<Vec<i32>>, ServiceError> {
        self.segment_in(self.resident(id)?, classes, text)
    }

    /// [`Service::segment`] on a resident scene or edit.
    pub fn segment_in(
        &self,
        resident: Arc<Resident>,
        classes: &[QueryInput],
        text: &TextOptions,
    ) -> Result<Answer<Vec<i32>>, ServiceError> {
        if classes.is_empty() {
            return Err(ServiceError::InvalidInput("the class list is empty".into()));
        }
        let max = self.config.limits.max_classes;
        if classes.len() > max {
            return Err(ServiceError::TooLarge(format!(
                "{} classes; this server takes at most {max} per request (--max-classes)",
                classes.len()
            )));
        }
        let dim = resident.field.dim;
        let mut rows = Vec::with_capacity(classes.len() * dim);
        let mut text_encoder = None;
        for (i, c) in classes.iter().enumerate() {
            let (e, encoder) = self.embedding(&resident, c, text)?;
            if e.len() != dim {
                return Err(ServiceError::DimensionMismatch(format!(
                    "class {i} has dimension {}, the scene's features have dimension {dim}",
                    e.len()
                )));
            }
            text_encoder = text_encoder.or(encoder);
            rows.extend(e);
        }
        let labels = query::segment(&resident.field, &rows, classes.len())?;
        let warning = match text_encoder {
            Some(_) => Self::check_text(&resident, text_encoder, &rows, text)?,
            None => None,
        };
        Ok(Answer {
            encoder: text_encoder.map(|e| e.identity.clone()),
            resident,
            value: labels,
            warning,
        })
    }

    /// Records a job's final state if the scene still exists (a deleted scene stays deleted).
    /// From job attempt `attempt`: only while the record still says that attempt is running
    /// (`Ok(false)` otherwise: a cancel, or a later attempt, wins).
    fn finish(
        &self,
        id: &str,
        attempt: Option<u32>,
        state: JobState,
        resident: Option<Arc<Resident>>,
    ) -> Result<bool, BackingError> {
        let is_final = state.is_final();
        let written = self.update_if(
            id,
            |r| {
                attempt
                    .is_none_or(|a| r.attempts == a && matches!(r.state, JobState::Running { .. }))
            },
            |r| {
                r.state = state;
                if is_final {
                    r.finished = Some(store::now());
                }
            },
            |e| {
                e.running_here = None;
                if resident.is_some() {
                    e.resident = resident;
                }
            },
        );
        match &written {
            Ok(_) | Err(BackingError::Conflict) => {}
            Err(err) => tracing::error!("scene {id}: could not write its record: {err}"),
        }
        written
    }

    /// Records a job's failure (from job attempt `attempt`, if it is still the running one).
    fn fail_job(&self, id: &str, attempt: Option<u32>, mut error: JobFailure) {
        // The client sees paths inside its upload, not where this server keeps it.
        error.message = client_message(&self.store().input_dir(id), &error.message);
        let _ = self.finish(id, attempt, JobState::Failed { error }, None);
        self.metrics.job_finished("failed", None);
    }

    /// Marks the job started, unless its record says it is over or gone.
    fn start_job(&self, id: &str) -> StartJob {
        for _ in 0..3 {
            let (state_final, attempts) = match self.scenes.read().get(id) {
                None => return StartJob::Skip,
                Some(e) => (e.record.state.is_final(), e.record.attempts),
            };
            if state_final {
                return StartJob::Skip; // canceled while waiting (a shared queue keeps its message)
            }
            if self.backing.shared() && attempts >= self.config.max_attempts {
                self.fail_job(
                    id,
                    None,
                    JobFailure::new(
                        JobErrorCode::Internal,
                        format!(
                            "the job was started {attempts} times and never finished (its workers stopped or died); not tried again"
                        ),
                    ),
                );
                return StartJob::Skip;
            }
            let mut started = None;
            let written = self.update(
                id,
                |r| {
                    r.attempts += 1;
                    r.started = Some(store::now());
                    r.state = JobState::Running {
                        stage: JobStage::Loading,
                        views_done: 0,
                        views_total: 0,
                    };
                },
                |e| {
                    *e.live.lock() = LiveProgress::default();
                    e.cancel.store(false, Ordering::SeqCst);
                    e.running_here = Some(e.record.attempts);
                    started = Some(StartJob::Started {
                        params: e.record.params,
                        cancel: e.cancel.clone(),
                        live: e.live.clone(),
                        attempt: e.record.attempts,
                    });
                },
            );
            match written {
                Ok(true) => return started.unwrap_or(StartJob::Skip),
                Ok(false) => return StartJob::Skip,
                Err(BackingError::Conflict) => continue, // read again: canceled? deleted?
                Err(BackingError::Io(e)) => {
                    // The local disk: the record is published anyway (as every write).
                    tracing::error!("scene {id}: could not write its record: {e}");
                    return started.unwrap_or(StartJob::Skip);
                }
                Err(e) => {
                    tracing::warn!("scene {id}: cannot start the job now: {e}");
                    return StartJob::Retry;
                }
            }
        }
        StartJob::Retry
    }

    /// Writes a running job's progress into its record (shared backings: other processes read
    /// it there); a conflict means another process changed the record, and the job stops.
    fn write_progress(&self, id: &str, live: &Mutex<LiveProgress>, cancel: &AtomicBool) {
        let now = live.lock().clone();
        let written = self.update(
            id,
            |r| {
                if let JobState::Running { .. } = r.state {
                    r.state = JobState::Running {
                        stage: now.stage,
                        views_done: now.views_done,
                        views_total: now.views_total,
                    };
                }
            },
            |_| {},
        );
        match written {
            Ok(_) => {}
            Err(BackingError::Conflict) => cancel.store(true, Ordering::SeqCst),
            Err(e) => tracing::warn!("scene {id}: progress not written: {e}"),
        }
    }

    /// Another worker holds this scene's job now (attempt `attempt` was handed out again).
    fn superseded(&self, id: &str, attempt: u32) -> bool {
        self.scenes
            .read()
            .get(id)
            .is_some_and(|e| e.record.attempts != attempt)
    }

    fn distill_into_store(
        &self,
        id: &str,
        attempt: u32,
        params: &DistillParams,
        progress: &JobProgress,
    ) -> Result<Arc<Resident>, JobError> {
        let scene_failure = |e: &dyn std::fmt::Display| {
            JobError::Failed(JobFailure::new(JobErrorCode::InvalidScene, e.to_string()))
        };
        let input = self.backing.fetch_input(id).map_err(|e| match e {
            BackingError::Unavailable(m) => JobError::Unavailable(m),
            e => scene_failure(&format!("the scene's input: {e}")),
        })?;
        let source = open_scene(&input).map_err(|e| scene_failure(&client_message(&input, &e)))?;
        let gaussians = source
            .load_gaussians(false)
            .map_err(|e| scene_failure(&client_message(&input, &e)))?;
        progress.live.lock().views_total = source.views.len();
        let (field, report) =
            distill::distill(&source, &gaussians, self.backend.as_ref(), params, progress)?;
        if distill::Progress::canceled(progress) {
            return Err(JobError::Stopped);
        }
        // An empty field would be "ready" and fail every query: a failed job that says why.
        distill::diagnose::require_clusters(&report)?;
        for w in &report.warnings {
            tracing::warn!("scene {id}: {w}");
        }
        progress.set_stage(JobStage::Saving);
        let storage = |e: &dyn std::fmt::Display| {
            JobError::Failed(JobFailure::new(
                JobErrorCode::Storage,
                format!("saving the field: {e}"),
            ))
        };
        let meta = FieldMeta::describe(&source, gaussians.len(), &field, report)
            .map_err(|e| storage(&e))?;
        field
            .save(&self.store().field_dir(id), &meta)
            .map_err(|e| storage(&e))?;
        self.backing
            .commit_field(id, attempt)
            .map_err(|e| match e {
                BackingError::Unavailable(m) => JobError::Unavailable(m),
                e => storage(&e),
            })?;
        std::thread::sleep(self.config.job_save_delay);
        Ok(Arc::new(Resident::new(field, meta)))
    }
}

impl RecordSink for Service {
    fn record_changed(&self, id: &str, change: Option<(SceneRecord, Revision)>) {
        // Ordered with this process's own writes of the scene.
        let persist = self.scenes.read().get(id).map(|e| e.persist.clone());
        match persist {
            Some(p) => {
                let _writing = p.lock();
                self.apply_remote(id, change);
            }
            None => self.apply_remote(id, change),
        }
    }
}

impl Service {
    /// Runs one job to its end and records how it ended.
    fn run_job_to_its_end(&self, ticket: &dyn JobTicket) -> JobEnd {
        let id = ticket.id();
        let started = Instant::now();
        // A shared queue's job can arrive before this process has seen its record.
        if self.backing.shared() && !self.contains(id) {
            match self.backing.load_record(id) {
                Ok(now @ Some(_)) => self.apply_remote(id, now),
                Ok(None) => {
                    tracing::info!("scene {id}: job dropped (the scene was deleted)");
                    return JobEnd::Done;
                }
                Err(e) => {
                    tracing::warn!("scene {id}: job handed back: {e}");
                    std::thread::sleep(Duration::from_secs(1));
                    return JobEnd::Retry;
                }
            }
        }
        let (params, cancel, live, attempt) = match self.start_job(id) {
            StartJob::Started {
                params,
                cancel,
                live,
                attempt,
            } => (params, cancel, live, attempt),
            StartJob::Skip => return JobEnd::Done,
            StartJob::Retry => {
                std::thread::sleep(Duration::from_secs(1));
                return JobEnd::Retry;
            }
        };
        tracing::info!(
            "scene {id}: job started (attempt {attempt}, delivery {})",
            ticket.delivery()
        );
        let finished = AtomicBool::new(false);
        let outcome = std::thread::scope(|scope| {
            // Shared: the queue hears that the job is alive, other processes see its progress.
            if self.backing.shared() {
                let (finished, live, cancel) = (&finished, &live, &cancel);
                scope.spawn(move || {
                    let beat = self.config.heartbeat.max(Duration::from_millis(100));
                    let mut next = Instant::now() + beat;
                    while !finished.load(Ordering::SeqCst) {
                        if Instant::now() >= next {
                            ticket.keep_alive();
                            self.write_progress(id, live, cancel);
                            next = Instant::now() + beat;
                        }
                        std::thread::sleep(Duration::from_millis(50));
                    }
                });
            }
            let stop = || cancel.load(Ordering::SeqCst) || self.shutdown.load(Ordering::SeqCst);
            let delay_end = Instant::now() + self.config.job_delay;
            while Instant::now() < delay_end && !stop() {
                std::thread::sleep(Duration::from_millis(20));
            }
            let progress =
                JobProgress::new(id, live.clone(), cancel.clone(), self.shutdown.clone());
            let outcome = if stop() {
                Err(JobError::Stopped)
            } else {
                self.distill_into_store(id, attempt, &params, &progress)
            };
            finished.store(true, Ordering::SeqCst);
            outcome
        });
        if self.superseded(id, attempt) {
            tracing::info!(
                "scene {id}: another worker took the job; this attempt ({attempt}) stops"
            );
            return JobEnd::Superseded;
        }
        let canceled = cancel.load(Ordering::SeqCst);
        let exists = self.contains(id);
        let shared = self.backing.shared();
        match outcome {
            Ok(resident) => {
                let state = JobState::Ready {
                    counts: resident.meta.distill.counts.clone(),
                    timings: resident.meta.distill.timings.clone(),
                    resident_bytes: resident.bytes(),
                    warnings: resident.meta.distill.warnings.clone(),
                    calibration: resident.meta.distill.calibration.clone().map(Box::new),
                };
                // Shared: the field is loaded by whoever queries it (from this process's copy
                // here), not kept by the worker.
                let keep = (!shared).then(|| resident.clone());
                match self.finish(id, Some(attempt), state, keep) {
                    Ok(true) => {
                        self.enforce_resident_budget(Some(&resident));
                        let s = started.elapsed().as_secs_f64();
                        self.metrics.job_finished("ready", Some(s));
                        tracing::info!("scene {id}: ready in {s:.2} s");
                    }
                    Ok(false) | Err(BackingError::Conflict) => {
                        // Deleted, canceled or taken meanwhile: the field goes again.
                        if shared {
                            self.backing.discard_field(id, attempt);
                        }
                        if self.superseded(id, attempt) {
                            return JobEnd::Superseded;
                        }
                        tracing::info!(
                            "scene {id}: finished after it was deleted or canceled; field dropped"
                        );
                        self.metrics.job_finished("canceled", None);
                    }
                    Err(_) if shared => return JobEnd::Retry,
                    Err(_) => {}
                }
            }
            Err(JobError::Unavailable(m)) => {
                tracing::warn!("scene {id}: the shared store is unavailable ({m}); the job is handed out again");
                return JobEnd::Retry;
            }
            // A deleted scene's job usually fails on its vanished files; either way it was
            // canceled, not failed.
            Err(_) if canceled && !exists => {
                tracing::info!("scene {id}: job stopped (scene deleted)");
                self.metrics.job_finished("canceled", None);
            }
            Err(JobError::Stopped) if canceled => {
                let _ = self.finish(id, Some(attempt), JobState::Canceled, None);
                tracing::info!("scene {id}: job canceled");
                self.metrics.job_finished("canceled", None);
            }
            Err(JobError::Stopped) => {
                // Shutting down: leave it queued so the next start (or another worker) runs it.
                let _ = self.finish(id, Some(attempt), JobState::Queued, None);
                tracing::info!("scene {id}: job interrupted by shutdown; stays queued");
                return JobEnd::Retry;
            }
            Err(JobError::Failed(error)) => {
                tracing::warn!("scene {id}: job failed: {}", error.message);
                self.fail_job(id, Some(attempt), error);
            }
        }
        JobEnd::Done
    }
}

impl JobRunner for Service {
    fn runner_name(&self) -> String {
        self.backend_name()
    }

    /// Runs one job to its end (called by a worker thread) and records how it ended.
    fn run_job(&self, ticket: &dyn JobTicket) -> JobEnd {
        let end = self.run_job_to_its_end(ticket);
        if end == JobEnd::Done {
            self.backing.job_over(ticket.id());
        }
        end
    }

    fn job_panicked(&self, id: &str, message: String) {
        self.fail_job(
            id,
            None,
            JobFailure::new(
                JobErrorCode::Internal,
                format!("internal error (panic in the job): {message}"),
            ),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use lightsplat_bench::toy::{write_toy_scene, ToySpec};
    use lightsplat_core::render::CpuBackend;

    struct Fixture {
        _tmp: tempfile::TempDir,
        service: Arc<Service>,
        worker: Option<std::thread::JoinHandle<()>>,
    }

    impl Drop for Fixture {
        fn drop(&mut self) {
            self.service.shutdown.store(true, Ordering::SeqCst);
            self.service.close_queue();
            if let Some(w) = self.worker.take() {
                let _ = w.join();
            }
        }
    }

    /// A service over a temporary data directory with one worker; each job waits `delay`
    /// before it starts (so tests can act on a running job).
    fn fixture(delay: Duration, worker: bool) -> Fixture {
        fixture_with_budget(delay, worker, 0)
    }

    fn fixture_with_budget(delay: Duration, worker: bool, resident_budget: usize) -> Fixture {
        let tmp = tempfile::tempdir().unwrap();
        let service = Service::open(
            ServiceConfig {
                data: tmp.path().join("data"),
                queue_capacity: 4,
                max_view_pixels: 1 << 24,
                archive_limits: ArchiveLimits {
                    max_entries: 1000,
                    max_unpacked_bytes: 1 << 30,
                },
                max_staging: 4 << 30,
                job_delay: delay,
                job_save_delay: Duration::ZERO,
                field_load_delay: Duration::ZERO,
                resident_budget,
                max_attempts: 3,
                heartbeat: Duration::from_secs(5),
                limits: RequestLimits::default(),
            },
            Err("no encoder in this test".into()),
            Arc::new(CpuBackend),
        )
        .unwrap();
        let worker = worker.then(|| {
            let s = service.clone();
            std::thread::spawn(move || crate::jobs::worker_loop(s.backing.jobs(), s.as_ref(), 0))
        });
        Fixture {
            _tmp: tmp,
            service,
            worker,
        }
    }

    fn submit_toy(f: &Fixture, id: &str) {
        let dir = f.service.store().staging_dir().join(format!("toy-{id}"));
        let spec = ToySpec {
            gaussians_per_object: 300,
            views: 4,
            width: 64,
            height: 48,
            ..ToySpec::default()
        };
        write_toy_scene(&dir, &spec).unwrap();
        let params = DistillParams {
            noise: 10,
            ..DistillParams::default()
        };
        f.service
            .submit_directory(id, &dir, "toy".into(), params)
            .unwrap();
    }

    fn wait_for(what: &str, mut done: impl FnMut() -> bool) {
        let deadline = Instant::now() + Duration::from_secs(30);
        while !done() {
            assert!(Instant::now() < deadline, "timed out waiting for {what}");
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn status(f: &Fixture, id: &str) -> &'static str {
        f.service.get(id).map(|r| r.state.name()).unwrap_or("gone")
    }

    fn on_disk(f: &Fixture, id: &str) -> serde_json::Value {
        let bytes = std::fs::read(f.service.store().scene_dir(id).join("scene.json")).unwrap();
        serde_json::from_slice(&bytes).unwrap()
    }

    #[test]
    fn deleting_a_running_scene_counts_a_canceled_job_not_a_failed_one() {
        let f = fixture(Duration::from_millis(400), true);
        submit_toy(&f, "a");
        wait_for("running", || status(&f, "a") == "running");
        f.service.delete("a").unwrap();
        wait_for("the job to end", || {
            f.service.metrics.jobs_finished("canceled") + f.service.metrics.jobs_finished("failed")
                > 0
        });
        assert_eq!(f.service.metrics.jobs_finished("canceled"), 1);
        assert_eq!(f.service.metrics.jobs_finished("failed"), 0);
        assert!(!f.service.store().scene_dir("a").exists());
    }

    #[test]
    fn cancel_writes_canceled_for_a_queued_and_for_a_running_job() {
        let f = fixture(Duration::from_millis(400), true);
        submit_toy(&f, "run");
        submit_toy(&f, "wait");
        wait_for("running", || status(&f, "run") == "running");
        // The second job is still waiting behind the first: canceled at once.
        let r = f.service.cancel("wait").unwrap();
        assert_eq!(r.state, JobState::Canceled);
        assert_eq!(on_disk(&f, "wait")["status"], "canceled");
        assert!(on_disk(&f, "wait")["finished"].is_u64());
        // The running one stops at its next check.
        f.service.cancel("run").unwrap();
        wait_for("canceled", || status(&f, "run") == "canceled");
        assert_eq!(on_disk(&f, "run")["status"], "canceled");
        assert_eq!(f.service.metrics.jobs_finished("canceled"), 2);
        // Over is over.
        assert!(matches!(
            f.service.cancel("run"),
            Err(ServiceError::Conflict(_))
        ));
        assert!(matches!(
            f.service.cancel("nope"),
            Err(ServiceError::NotFound(_))
        ));
        // A canceled scene stays canceled across a restart and can be deleted.
        f.service.delete("run").unwrap();
    }

    #[test]
    fn a_failed_render_load_is_not_kept_and_the_next_request_succeeds() {
        let f = fixture(Duration::ZERO, true);
        submit_toy(&f, "r");
        wait_for("ready", || status(&f, "r") == "ready");
        let resident = f.service.resident("r").unwrap();
        let ply = f.service.store().input_dir("r").join("point_cloud.ply");
        let aside = ply.with_extension("aside");
        std::fs::rename(&ply, &aside).unwrap();
        assert!(matches!(
            f.service.render_data("r", &resident),
            Err(ServiceError::Internal(_))
        ));
        std::fs::rename(&aside, &ply).unwrap();
        let data = f.service.render_data("r", &resident).unwrap();
        assert_eq!(data.gaussians.len(), resident.field.n_gaussians());
    }

    /// Overlays from a camera seen before reuse its RGB render: with the PLY moved away, the
    /// second overlay (another selection) is still answered, and matches one rendered afresh.
    #[test]
    fn overlays_reuse_the_cameras_rgb_render_instead_of_reading_the_ply() {
        let f = fixture(Duration::ZERO, true);
        submit_toy(&f, "o");
        wait_for("ready", || status(&f, "o") == "ready");
        let resident = f.service.resident("o").unwrap();
        let camera = f.service.render_data("o", &resident).unwrap().cameras[0]
            .name
            .clone();
        let field = &resident.field;
        let pick = |c: usize| Selection {
            clusters: Vec::new(),
            indices: (0..field.n_gaussians() as u32)
                .filter(|&i| field.cluster_ids[i as usize] as usize == c)
                .collect(),
        };
        let first = f
            .service
            .render_png("o", &resident, &pick(0), &camera, true)
            .unwrap();
        let ply = f.service.store().input_dir("o").join("point_cloud.ply");
        let aside = ply.with_extension("aside");
        std::fs::rename(&ply, &aside).unwrap();
        let second = f
            .service
            .render_png("o", &resident, &pick(1), &camera, true)
            .unwrap();
        std::fs::rename(&aside, &ply).unwrap();
        assert_ne!(first, second, "two selections, two overlays");
        // The same as from a scene that never rendered: nothing stale in the kept render.
        let fresh = Arc::new(Resident::new(resident.field.clone(), resident.meta.clone()));
        let again = f
            .service
            .render_png("o", &fresh, &pick(1), &camera, true)
            .unwrap();
        assert_eq!(second, again);
        // Counted in the scene's resident bytes.
        let kept = resident.rgb_bytes();
        assert!(kept > 0);
        assert!(resident.bytes() >= resident.field.resident_bytes() + kept);
    }

    #[test]
    fn a_record_change_is_on_disk_before_anyone_can_see_it() {
        let f = fixture(Duration::ZERO, false);
        submit_toy(&f, "d");
        // No worker: start the job by hand and look at the disk at once.
        let started = f.service.start_job("d");
        assert!(matches!(started, StartJob::Started { .. }));
        assert_eq!(status(&f, "d"), "running");
        let disk = on_disk(&f, "d");
        assert_eq!(disk["status"], "running");
        assert_eq!(disk["attempts"], 1);
        assert_eq!(disk["stage"], "loading");
    }

    #[test]
    fn past_the_resident_budget_the_least_recently_queried_field_is_dropped_and_reloads() {
        // One byte: only the field used last stays in memory.
        let f = fixture_with_budget(Duration::ZERO, true, 1);
        let resident_here = |id: &str| {
            f.service
                .scenes
                .read()
                .get(id)
                .is_some_and(|e| e.resident.is_some())
        };
        submit_toy(&f, "a");
        wait_for("a ready", || status(&f, "a") == "ready");
        let first = f.service.resident("a").unwrap().field.cluster_ids.clone();
        submit_toy(&f, "b");
        wait_for("b ready", || status(&f, "b") == "ready");
        assert!(resident_here("b") && !resident_here("a"));
        assert_eq!(f.service.metrics.field_evictions.load(Ordering::Relaxed), 1);
        // Asked for again: loaded from the data directory, the same field; b goes instead.
        let again = f.service.resident("a").unwrap();
        assert_eq!(again.field.cluster_ids, first);
        assert!(resident_here("a") && !resident_here("b"));
        assert_eq!(f.service.metrics.field_loads.load(Ordering::Relaxed), 1);
        assert_eq!(f.service.metrics.field_evictions.load(Ordering::Relaxed), 2);
        // Still ready, whatever is resident.
        assert_eq!(status(&f, "b"), "ready");
        // Without a budget nothing is dropped.
        let g = fixture(Duration::ZERO, true);
        submit_toy(&g, "a");
        submit_toy(&g, "b");
        wait_for("both ready", || {
            status(&g, "a") == "ready" && status(&g, "b") == "ready"
        });
        assert_eq!(g.service.metrics.field_evictions.load(Ordering::Relaxed), 0);
    }
}
