//! The service core: scenes, their jobs and their resident fields. Knows no HTTP — the
//! transport (`api.rs`) only parses requests and maps [`ApiError`]s to statuses.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, OnceLock, RwLock};
use std::time::{Duration, Instant};

use crate::distill::{self, DistillError, DistillParams};
use crate::field::{Field, FieldMeta};
use crate::query::{self, SelectMode, Selection};
use crate::render::{Backend, CpuBackend};
use crate::scene::{Camera, Gaussians, SceneSource};
use crate::text::TextEncoder;

use super::archive::{self, ArchiveError, ArchiveLimits};
use super::error::ApiError;
use super::jobs::{JobProgress, JobQueue, LiveProgress};
use super::metrics::Metrics;
use super::store::{self, JobState, SceneRecord, Store};

#[derive(Debug, Clone)]
pub struct ServiceConfig {
    pub data: PathBuf,
    pub queue_capacity: usize,
    pub archive_limits: ArchiveLimits,
    /// Sleep before each job starts (testing the queue and crash recovery; 0 in production).
    pub job_delay: Duration,
}

/// What a ready scene keeps in memory: the u16 field and cluster table always; the Gaussians'
/// geometry and the cameras once a PNG was asked for.
pub struct Resident {
    pub field: Field,
    pub meta: FieldMeta,
    render: OnceLock<Result<Arc<RenderData>, String>>,
}

pub struct RenderData {
    pub gaussians: Gaussians,
    pub cameras: Vec<Camera>,
}

impl RenderData {
    fn bytes(&self) -> usize {
        let g = &self.gaussians;
        g.positions.len() * 12
            + g.scales.len() * 12
            + g.rotations.len() * 16
            + g.opacities.len() * 4
            + g.sh.len() * 4
    }
}

impl Resident {
    pub fn bytes(&self) -> usize {
        self.field.resident_bytes()
            + match self.render.get() {
                Some(Ok(r)) => r.bytes(),
                _ => 0,
            }
    }
}

struct Entry {
    record: SceneRecord,
    cancel: Arc<AtomicBool>,
    live: Arc<Mutex<LiveProgress>>,
    resident: Option<Arc<Resident>>,
}

/// A query: text (through the encoder) or an embedding.
#[derive(Debug, Clone)]
pub enum QueryInput {
    Text(String),
    Embedding(Vec<f32>),
}

pub struct Service {
    pub store: Store,
    pub queue: JobQueue,
    pub metrics: Metrics,
    scenes: RwLock<HashMap<String, Entry>>,
    encoder: Result<Arc<TextEncoder>, String>,
    pub shutdown: Arc<AtomicBool>,
    config: ServiceConfig,
    /// The rasterizer the workers distill with and PNGs are rendered by.
    backend: Arc<dyn Backend>,
}

fn internal(what: &str, e: impl std::fmt::Display) -> ApiError {
    ApiError::Internal(format!("{what}: {e}"))
}

impl Service {
    /// Opens the data directory: ready scenes are loaded into memory, jobs that were queued or
    /// running when the server stopped are queued again.
    pub fn open(
        config: ServiceConfig,
        encoder: Result<Arc<TextEncoder>, String>,
        backend: Arc<dyn Backend>,
    ) -> std::io::Result<Arc<Service>> {
        let store = Store::open(&config.data)?;
        let service = Arc::new(Service {
            queue: JobQueue::new(config.queue_capacity),
            metrics: Metrics::default(),
            scenes: RwLock::new(HashMap::new()),
            encoder,
            shutdown: Arc::new(AtomicBool::new(false)),
            store,
            config,
            backend,
        });
        let mut requeued = 0;
        for mut record in service.store.load_all() {
            let mut resident = None;
            match &record.state {
                JobState::Ready { .. } => match Field::load(&service.store.field_dir(&record.id)) {
                    Ok((field, meta)) => {
                        resident = Some(Arc::new(Resident {
                            field,
                            meta,
                            render: OnceLock::new(),
                        }))
                    }
                    Err(e) => {
                        tracing::error!("scene {}: its field does not load: {e}", record.id);
                        record.state = JobState::Failed {
                            error: format!("the distilled field does not load: {e}"),
                        };
                        service.store.save(&record)?;
                    }
                },
                JobState::Queued | JobState::Running { .. } => {
                    record.state = JobState::Queued;
                    record.updated = store::now();
                    service.store.save(&record)?;
                    service.queue.push_acknowledged(record.id.clone());
                    requeued += 1;
                }
                JobState::Failed { .. } | JobState::Canceled => {}
            }
            service.insert(record, resident);
        }
        let n = service.read().len();
        tracing::info!(
            "data directory {}: {n} scenes, {requeued} jobs requeued",
            service.store.root.display()
        );
        Ok(service)
    }

    fn read(&self) -> std::sync::RwLockReadGuard<'_, HashMap<String, Entry>> {
        self.scenes.read().unwrap_or_else(|p| p.into_inner())
    }
    fn write(&self) -> std::sync::RwLockWriteGuard<'_, HashMap<String, Entry>> {
        self.scenes.write().unwrap_or_else(|p| p.into_inner())
    }

    fn insert(&self, record: SceneRecord, resident: Option<Arc<Resident>>) {
        self.write().insert(
            record.id.clone(),
            Entry {
                record,
                cancel: Arc::new(AtomicBool::new(false)),
                live: Arc::new(Mutex::new(LiveProgress::default())),
                resident,
            },
        );
    }

    pub fn backend_name(&self) -> String {
        self.backend.name()
    }

    pub fn encoder(&self) -> Result<&Arc<TextEncoder>, ApiError> {
        self.encoder
            .as_ref()
            .map_err(|e| ApiError::EncoderUnavailable(e.clone()))
    }

    pub fn encoder_status(&self) -> Result<String, String> {
        self.encoder
            .as_ref()
            .map(|e| e.model_path().display().to_string())
            .map_err(|e| e.clone())
    }

    /// A fresh path in the staging area for an upload being received.
    pub fn upload_path(&self) -> PathBuf {
        self.store
            .staging_dir()
            .join(format!("{}.upload", store::new_id()))
    }

    fn queue_full(&self) -> ApiError {
        ApiError::QueueFull {
            capacity: self.queue.capacity(),
            retry_after_s: 5,
        }
    }

    /// Refuses early when no job could be queued.
    pub fn check_accepting(&self) -> Result<(), ApiError> {
        if self.shutdown.load(Ordering::SeqCst) {
            return Err(ApiError::ShuttingDown);
        }
        if self.queue.is_full() {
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
    ) -> Result<SceneRecord, ApiError> {
        let result = self.check_accepting().and_then(|_| {
            let id = store::new_id();
            let staging = self.store.staging_dir().join(&id);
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
    ) -> Result<SceneRecord, ApiError> {
        let dir = self.store.scene_dir(id);
        std::fs::create_dir_all(&dir).map_err(|e| internal("creating the scene directory", e))?;
        std::fs::rename(input, self.store.input_dir(id))
            .map_err(|e| internal("moving the staged scene", e))?;
        let now = store::now();
        let record = SceneRecord {
            id: id.to_string(),
            name,
            params,
            created: now,
            updated: now,
            attempts: 0,
            state: JobState::Queued,
        };
        if let Err(e) = self.store.save(&record) {
            let _ = self.store.remove(id);
            return Err(internal("writing scene.json", e));
        }
        self.insert(record.clone(), None);
        if acknowledged {
            self.queue.push_acknowledged(id.to_string());
        } else if self.queue.push(id.to_string()).is_err() {
            self.write().remove(id);
            let _ = self.store.remove(id);
            return Err(self.queue_full());
        }
        tracing::info!("scene {id} queued ({} waiting)", self.queue.len());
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
    ) -> Result<SceneRecord, ApiError> {
        let (entries, bytes) = archive::unpack(archive_path, staging, self.config.archive_limits)
            .map_err(|e| match e {
            ArchiveError::TooLarge(_) => ApiError::TooLarge(e.to_string()),
            ArchiveError::Io(_) => internal("unpacking", e),
            ArchiveError::UnknownFormat(_)
            | ArchiveError::UnsafeEntry { .. }
            | ArchiveError::TooManyEntries(_)
            | ArchiveError::Corrupt(_) => ApiError::BadArchive(e.to_string()),
        })?;
        let root = archive::scene_root(staging);
        let source = SceneSource::open(&root)
            .map_err(|e| ApiError::BadArchive(format!("the archive's scene is not usable: {e}")))?;
        let name = name.unwrap_or_else(|| {
            root.file_name()
                .and_then(|n| n.to_str())
                .filter(|_| root != staging)
                .unwrap_or(id)
                .to_string()
        });
        tracing::info!(
            "scene {id} ({name}): {entries} entries, {bytes} bytes unpacked; {}",
            source.report.summary()
        );
        self.register(id, &root, name, params, false)
    }

    /// A scene from a directory on this machine (the demo): moved into the store and queued.
    pub fn submit_directory(
        &self,
        id: &str,
        dir: &Path,
        name: String,
        params: DistillParams,
    ) -> Result<SceneRecord, ApiError> {
        SceneSource::open(dir).map_err(|e| ApiError::BadArchive(e.to_string()))?;
        self.register(id, dir, name, params, true)
    }

    /// The record with live progress.
    pub fn get(&self, id: &str) -> Result<SceneRecord, ApiError> {
        let map = self.read();
        let e = map
            .get(id)
            .ok_or_else(|| ApiError::NotFound(format!("no scene {id:?}")))?;
        let mut r = e.record.clone();
        if let JobState::Running { .. } = r.state {
            let live = e.live.lock().unwrap_or_else(|p| p.into_inner()).clone();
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
        self.read().contains_key(id)
    }

    pub fn list(&self) -> Vec<SceneRecord> {
        let ids: Vec<String> = self.read().keys().cloned().collect();
        let mut out: Vec<SceneRecord> = ids.iter().filter_map(|id| self.get(id).ok()).collect();
        out.sort_by(|a, b| (a.created, &a.id).cmp(&(b.created, &b.id)));
        out
    }

    /// Counts by state, resident bytes in all: for /metrics.
    pub fn census(&self) -> (HashMap<&'static str, usize>, usize, usize) {
        let map = self.read();
        let mut by_state = HashMap::new();
        let (mut bytes, mut gaussians) = (0, 0);
        for e in map.values() {
            *by_state.entry(e.record.state.name()).or_insert(0) += 1;
            if let Some(r) = &e.resident {
                bytes += r.bytes();
                gaussians += r.field.n_gaussians();
            }
        }
        (by_state, bytes, gaussians)
    }

    /// Deletes a scene; a running job is canceled at its next view.
    pub fn delete(&self, id: &str) -> Result<(), ApiError> {
        let entry = self
            .write()
            .remove(id)
            .ok_or_else(|| ApiError::NotFound(format!("no scene {id:?}")))?;
        entry.cancel.store(true, Ordering::SeqCst);
        self.queue.remove(id);
        self.store
            .remove(id)
            .map_err(|e| internal("removing the scene's files", e))?;
        tracing::info!("scene {id} deleted (was {})", entry.record.state.name());
        Ok(())
    }

    pub fn resident(&self, id: &str) -> Result<Arc<Resident>, ApiError> {
        let map = self.read();
        let e = map
            .get(id)
            .ok_or_else(|| ApiError::NotFound(format!("no scene {id:?}")))?;
        e.resident.clone().ok_or_else(|| ApiError::NotReady {
            id: id.to_string(),
            status: e.record.state.name().to_string(),
        })
    }

    pub fn field_path(&self, id: &str) -> Result<PathBuf, ApiError> {
        self.resident(id)?;
        Ok(self.store.field_dir(id).join("field.safetensors"))
    }

    /// The query embedding for a scene of dimension `dim`.
    pub fn embedding(&self, input: &QueryInput, dim: usize) -> Result<Vec<f32>, ApiError> {
        match input {
            QueryInput::Embedding(e) => Ok(e.clone()),
            QueryInput::Text(t) => {
                let encoder = self.encoder()?;
                encoder.check_dim(dim)?;
                Ok(encoder.encode(t)?)
            }
        }
    }

    pub fn select(
        &self,
        id: &str,
        input: &QueryInput,
        mode: SelectMode,
    ) -> Result<(Arc<Resident>, Selection), ApiError> {
        let resident = self.resident(id)?;
        let q = self.embedding(input, resident.field.dim)?;
        let selection = query::select(&resident.field, &q, mode)?;
        Ok((resident, selection))
    }

    /// Labels per Gaussian for `classes` (each a text or an embedding).
    pub fn segment(
        &self,
        id: &str,
        classes: &[QueryInput],
    ) -> Result<(Arc<Resident>, Vec<i32>), ApiError> {
        let resident = self.resident(id)?;
        if classes.is_empty() {
            return Err(ApiError::BadRequest("the class list is empty".into()));
        }
        let dim = resident.field.dim;
        let mut rows = Vec::with_capacity(classes.len() * dim);
        for (i, c) in classes.iter().enumerate() {
            let e = self.embedding(c, dim)?;
            if e.len() != dim {
                return Err(ApiError::DimensionMismatch(format!(
                    "class {i} has dimension {}, the scene's features have dimension {dim}",
                    e.len()
                )));
            }
            rows.extend(e);
        }
        let labels = query::segment(&resident.field, &rows, classes.len())?;
        Ok((resident, labels))
    }

    /// Geometry and cameras for rendering, loaded on first use.
    pub fn render_data(&self, id: &str, resident: &Resident) -> Result<Arc<RenderData>, ApiError> {
        let input = self.store.input_dir(id);
        resident
            .render
            .get_or_init(|| {
                let source = SceneSource::open(&input).map_err(|e| e.to_string())?;
                // Geometry only: the alpha mask needs no colour (the overlay loads SH per request).
                let gaussians = source.load_gaussians(false).map_err(|e| e.to_string())?;
                resident
                    .meta
                    .check_scene(&source.ply_path, gaussians.len())
                    .map_err(|e| e.to_string())?;
                let cameras = source.views.iter().map(|v| v.mask_camera()).collect();
                Ok(Arc::new(RenderData { gaussians, cameras }))
            })
            .clone()
            .map_err(|e| internal("loading the scene for rendering", e))
    }

    /// The selection's accumulated alpha from a training camera, as a grayscale PNG; with
    /// `overlay`, the RGB render with the selection tinted red.
    pub fn render_png(
        &self,
        id: &str,
        resident: &Resident,
        selection: &Selection,
        camera: &str,
        overlay: bool,
    ) -> Result<Vec<u8>, ApiError> {
        let data = self.render_data(id, resident)?;
        let cam = data
            .cameras
            .iter()
            .find(|c| c.name == camera)
            .ok_or_else(|| {
                let some: Vec<&str> = data
                    .cameras
                    .iter()
                    .take(5)
                    .map(|c| c.name.as_str())
                    .collect();
                ApiError::BadRequest(format!(
                    "no training camera {camera:?} in this scene ({} cameras, e.g. {})",
                    data.cameras.len(),
                    some.join(", ")
                ))
            })?;
        let alpha =
            query::render_selection(self.backend.as_ref(), &data.gaussians, cam, selection)?;
        let png = if overlay {
            let coloured = SceneSource::open(&self.store.input_dir(id))
                .and_then(|s| s.load_gaussians(true))
                .map_err(|e| internal("loading the scene's colours", e))?;
            let rgb = CpuBackend
                .rgb(&coloured, cam, [0.0; 3])
                .map_err(|e| internal("rendering", e))?;
            let tinted: Vec<[f32; 3]> = rgb
                .iter()
                .zip(&alpha)
                .map(|(c, &a)| {
                    let a = 0.6 * a.clamp(0.0, 1.0);
                    [c[0] * (1.0 - a) + a, c[1] * (1.0 - a), c[2] * (1.0 - a)]
                })
                .collect();
            crate::util::rgb_png_bytes(cam.width, cam.height, &tinted)
        } else {
            crate::util::gray_png_bytes(cam.width, cam.height, &alpha)
        };
        png.map_err(|e| internal("encoding the PNG", e))
    }

    /// Marks a job failed (also used for panics caught by the worker).
    pub fn fail_job(&self, id: &str, error: String) {
        self.finish(id, JobState::Failed { error }, None);
        self.metrics.job_finished("failed", None);
    }

    /// Records a job's final state if the scene still exists (a deleted scene stays deleted).
    fn finish(&self, id: &str, state: JobState, resident: Option<Arc<Resident>>) {
        let mut map = self.write();
        let Some(e) = map.get_mut(id) else { return };
        e.record.state = state;
        e.record.updated = store::now();
        if resident.is_some() {
            e.resident = resident;
        }
        if let Err(err) = self.store.save(&e.record) {
            tracing::error!("scene {id}: could not write scene.json: {err}");
        }
    }

    /// Runs one job to its end (called by a worker thread).
    pub fn run_job(&self, id: &str) {
        let started = Instant::now();
        let (params, cancel, live) = {
            let mut map = self.write();
            let Some(e) = map.get_mut(id) else {
                return; // deleted while waiting
            };
            e.record.attempts += 1;
            e.record.updated = store::now();
            e.record.state = JobState::Running {
                stage: "loading".into(),
                views_done: 0,
                views_total: 0,
            };
            *e.live.lock().unwrap_or_else(|p| p.into_inner()) = LiveProgress {
                stage: "loading".into(),
                ..LiveProgress::default()
            };
            if let Err(err) = self.store.save(&e.record) {
                tracing::error!("scene {id}: could not write scene.json: {err}");
            }
            (e.record.params, e.cancel.clone(), e.live.clone())
        };
        tracing::info!("scene {id}: job started");
        let stop = || cancel.load(Ordering::SeqCst) || self.shutdown.load(Ordering::SeqCst);
        let delay_end = Instant::now() + self.config.job_delay;
        while Instant::now() < delay_end && !stop() {
            std::thread::sleep(Duration::from_millis(20));
        }
        let progress = JobProgress {
            live: live.clone(),
            cancel: cancel.clone(),
            shutdown: self.shutdown.clone(),
        };
        let outcome = if stop() {
            Err(JobError::Stopped)
        } else {
            self.distill_into_store(id, &params, &progress)
        };
        match outcome {
            Ok(resident) => {
                let state = JobState::Ready {
                    counts: resident.meta.distill.counts.clone(),
                    timings: resident.meta.distill.timings.clone(),
                    resident_bytes: resident.bytes(),
                };
                self.finish(id, state, Some(resident));
                let s = started.elapsed().as_secs_f64();
                self.metrics.job_finished("ready", Some(s));
                tracing::info!("scene {id}: ready in {s:.2} s");
            }
            Err(JobError::Stopped) if cancel.load(Ordering::SeqCst) => {
                tracing::info!("scene {id}: job canceled");
                self.metrics.job_finished("canceled", None);
            }
            Err(JobError::Stopped) => {
                // Shutting down: leave it queued on disk so the next start runs it.
                self.finish(id, JobState::Queued, None);
                tracing::info!("scene {id}: job interrupted by shutdown; stays queued");
            }
            Err(JobError::Failed(error)) => {
                tracing::warn!("scene {id}: job failed: {error}");
                self.fail_job(id, error);
            }
        }
    }

    fn distill_into_store(
        &self,
        id: &str,
        params: &DistillParams,
        progress: &JobProgress,
    ) -> Result<Arc<Resident>, JobError> {
        let source = SceneSource::open(&self.store.input_dir(id))
            .map_err(|e| JobError::Failed(e.to_string()))?;
        let gaussians = source
            .load_gaussians(false)
            .map_err(|e| JobError::Failed(e.to_string()))?;
        {
            let mut p = progress.live.lock().unwrap_or_else(|p| p.into_inner());
            p.views_total = source.views.len();
        }
        let (field, report) =
            match distill::distill(&source, &gaussians, self.backend.as_ref(), params, progress) {
                Ok(x) => x,
                Err(DistillError::Canceled) => return Err(JobError::Stopped),
                Err(e) => return Err(JobError::Failed(e.to_string())),
            };
        if distill::Progress::canceled(progress) {
            return Err(JobError::Stopped);
        }
        progress
            .live
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .stage = "saving".into();
        let meta = FieldMeta::describe(&source, gaussians.len(), &field, report)
            .map_err(|e| JobError::Failed(e.to_string()))?;
        field
            .save(&self.store.field_dir(id), &meta)
            .map_err(|e| JobError::Failed(format!("saving the field: {e}")))?;
        Ok(Arc::new(Resident {
            field,
            meta,
            render: OnceLock::new(),
        }))
    }
}

enum JobError {
    /// Canceled (deleted) or interrupted by shutdown.
    Stopped,
    Failed(String),
}
