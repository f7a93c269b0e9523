//! The service core: scenes, their jobs and their resident fields. Knows no HTTP — the
//! transport (`api`) only parses requests and maps [`ServiceError`]s to statuses (in
//! `crate::error`, once).
//!
//! Locking: one map of scenes behind a read-write lock, held only for in-memory edits. Disk
//! writes of a scene's record happen outside it, serialized per scene, and always write the
//! record's latest state (so two updates can never land on disk in the wrong order).

mod edits;
mod jobs;
mod preprocess;
mod queries;
mod records;
mod residency;
mod uploads;
pub use edits::{EditSelection, ExportKind, ExportRequest, SelectionInput};
mod error;
mod rendering;
pub use rendering::splat_cache_path;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use parking_lot::{Mutex, RwLock};

use lightsplat_core::distill::{DistillError, DistillParams};
use lightsplat_core::field::Field;
use lightsplat_core::query::{self, TextEmbedder};
use lightsplat_core::render::Backend;
use lightsplat_core::scene::{FeatureEncoder, SceneError, SceneInputs, SceneSource};
use lightsplat_text::TextEncoder;

use crate::archive::ArchiveLimits;
use crate::backing::{Backing, BackingError, RecordSink, Revision};
use crate::jobs::LiveProgress;
use crate::metrics::Metrics;
pub use crate::resident::{RenderData, Resident};
use crate::store::{self, JobErrorCode, JobFailure, JobState, SceneRecord, Store};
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
        let identity = encoder.feature_encoder();
        NamedEncoder {
            name: name.unwrap_or_else(|| identity.name.clone()),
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
    /// Select the best clusters even when the query matches nothing (else its selection is
    /// empty, with `match: false`).
    pub always_select: bool,
}

/// A selection with what the answer says about its query.
pub struct Answer<T> {
    pub resident: Arc<Resident>,
    pub value: T,
    /// The encoder that made a text query.
    pub encoder: Option<FeatureEncoder>,
    pub warning: Option<String>,
    /// Whether a selection's query names anything in the scene; `None` for a segmentation.
    pub match_test: Option<lightsplat_core::query::MatchTest>,
}

/// A query: text (through the encoder) or an embedding.
#[derive(Debug, Clone)]
pub enum QueryInput {
    Text(String),
    Embedding(Vec<f32>),
}

impl QueryInput {
    /// The input as the query pipeline takes it.
    pub fn asked(&self) -> query::Asked<'_> {
        match self {
            QueryInput::Text(t) => query::Asked::Text(t),
            QueryInput::Embedding(e) => query::Asked::Embedding(e),
        }
    }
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
    /// The models uploads of photos are preprocessed with, or why there are none.
    preprocessor: RwLock<crate::preprocessing::PreprocessorSlot>,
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
        preprocess: crate::preprocessing::PreprocessMode,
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
            preprocessor: RwLock::new(Err("preprocessing is not configured on this server".into())),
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
}

#[cfg(test)]
mod tests;
