//! The service end to end on the local backing with toy scenes.

use super::*;
use lightsplat_bench::toy::{write_toy_scene, ToySpec};
use lightsplat_core::query::Selection;
use lightsplat_core::render::CpuBackend;
use std::time::Instant;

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
    fixture_on(delay, worker, resident_budget, |data| {
        crate::backing::LocalBacking::open(data, 4).unwrap()
    })
}

/// [`fixture_with_budget`] on the backing `backing` makes over the data directory.
fn fixture_on(
    delay: Duration,
    worker: bool,
    resident_budget: usize,
    backing: impl FnOnce(&Path) -> Arc<dyn Backing>,
) -> Fixture {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    let service = Service::open_on(
        ServiceConfig {
            data: data.clone(),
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
        backing(&data),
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
        f.service.metrics.jobs_finished("canceled") + f.service.metrics.jobs_finished("failed") > 0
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

/// What [`SpyBacking`] saw at one record write: the record written, and what a reader of the
/// service saw of that scene while it was being written.
struct SeenAtWrite {
    writing: SceneRecord,
    /// `Service::get` just before the write reached the disk (`None`: no such scene yet).
    seen_before: Option<SceneRecord>,
    /// The same just after it had (the write not yet returned).
    seen_after: Option<SceneRecord>,
    /// scene.json once the write had reached the disk.
    on_disk: SceneRecord,
}

/// The local backing, with every record write observed: what readers of the service could see
/// of the scene at that moment, before and after the write reached the disk.
struct SpyBacking {
    inner: Arc<crate::backing::LocalBacking>,
    service: std::sync::OnceLock<std::sync::Weak<Service>>,
    seen: Mutex<Vec<SeenAtWrite>>,
}

impl SpyBacking {
    fn reader_sees(&self, id: &str) -> Option<SceneRecord> {
        // `get` is what every reader goes through (the HTTP routes, the jobs' own checks).
        self.service.get()?.upgrade()?.get(id).ok()
    }

    fn observe(
        &self,
        record: &SceneRecord,
        write: impl FnOnce() -> Result<Revision, BackingError>,
    ) -> Result<Revision, BackingError> {
        let seen_before = self.reader_sees(&record.id);
        let revision = write()?;
        let seen_after = self.reader_sees(&record.id);
        let bytes = std::fs::read(self.inner.local().scene_dir(&record.id).join("scene.json"))?;
        let on_disk = serde_json::from_slice(&bytes).map_err(std::io::Error::other)?;
        self.seen.lock().push(SeenAtWrite {
            writing: record.clone(),
            seen_before,
            seen_after,
            on_disk,
        });
        Ok(revision)
    }
}

impl Backing for SpyBacking {
    fn describe(&self) -> String {
        format!("spy on {}", self.inner.describe())
    }
    fn shared(&self) -> bool {
        self.inner.shared()
    }
    fn local(&self) -> &Store {
        self.inner.local()
    }
    fn kind(&self) -> &'static str {
        self.inner.kind()
    }
    fn available(&self) -> bool {
        self.inner.available()
    }
    fn load_records(&self) -> Result<Vec<(SceneRecord, Revision)>, BackingError> {
        self.inner.load_records()
    }
    fn load_record(&self, id: &str) -> Result<Option<(SceneRecord, Revision)>, BackingError> {
        self.inner.load_record(id)
    }
    fn create_record(&self, record: &SceneRecord) -> Result<Revision, BackingError> {
        self.observe(record, || self.inner.create_record(record))
    }
    fn save_record(&self, record: &SceneRecord, read: Revision) -> Result<Revision, BackingError> {
        self.observe(record, || self.inner.save_record(record, read))
    }
    fn remove_scene(&self, id: &str) -> Result<(), BackingError> {
        self.inner.remove_scene(id)
    }
    fn forget_local(&self, id: &str) {
        self.inner.forget_local(id)
    }
    fn forget_local_field(&self, id: &str) {
        self.inner.forget_local_field(id)
    }
    fn job_over(&self, id: &str) {
        self.inner.job_over(id)
    }
    fn commit_input(&self, id: &str, staged: &Path) -> Result<(), BackingError> {
        self.inner.commit_input(id, staged)
    }
    fn fetch_input(&self, id: &str) -> Result<PathBuf, BackingError> {
        self.inner.fetch_input(id)
    }
    fn commit_field(&self, id: &str, attempt: u32) -> Result<(), BackingError> {
        self.inner.commit_field(id, attempt)
    }
    fn fetch_field(&self, id: &str, attempt: u32) -> Result<PathBuf, BackingError> {
        self.inner.fetch_field(id, attempt)
    }
    fn discard_field(&self, id: &str, attempt: u32) {
        self.inner.discard_field(id, attempt)
    }
    fn enqueue(&self, id: &str, acknowledged: bool) -> Result<(), BackingError> {
        self.inner.enqueue(id, acknowledged)
    }
    fn requeue_on_start(&self) -> bool {
        self.inner.requeue_on_start()
    }
    fn unqueue(&self, id: &str) -> bool {
        self.inner.unqueue(id)
    }
    fn waiting(&self) -> Result<usize, BackingError> {
        self.inner.waiting()
    }
    fn capacity(&self) -> usize {
        self.inner.capacity()
    }
    fn jobs(&self) -> &dyn crate::jobs::JobSource {
        self.inner.jobs()
    }
    fn close(&self) {
        self.inner.close()
    }
}

/// Every record write of a scene's life (created, started, ready; created, started,
/// canceled) reaches the disk while readers still see the record as it was, so whatever a
/// reader has seen is on disk already: checked at the moment of each write by a spy backing,
/// which would see the new record if `update` published it before saving it.
#[test]
fn a_record_change_is_on_disk_before_anyone_can_see_it() {
    let mut spy = None;
    let f = fixture_on(Duration::ZERO, false, 0, |data| {
        let backing = Arc::new(SpyBacking {
            inner: crate::backing::LocalBacking::open(data, 4).unwrap(),
            service: std::sync::OnceLock::new(),
            seen: Mutex::new(Vec::new()),
        });
        spy = Some(backing.clone());
        backing
    });
    let spy = spy.unwrap();
    let _ = spy.service.set(Arc::downgrade(&f.service));
    submit_toy(&f, "d");
    // No worker: start the job by hand and look at the disk at once.
    let started = f.service.start_job("d");
    assert!(matches!(started, StartJob::Started { .. }));
    assert_eq!(status(&f, "d"), "running");
    let disk = on_disk(&f, "d");
    assert_eq!(disk["status"], "running");
    assert_eq!(disk["attempts"], 1);
    assert_eq!(disk["stage"], "loading");
    f.service.cancel("d").unwrap();
    // A second scene's job run to its end.
    submit_toy(&f, "r");
    let end = f
        .service
        .run_job_to_its_end(&crate::jobs::LocalTicket("r".into()));
    assert_eq!(end, crate::jobs::JobEnd::Done);
    assert_eq!(status(&f, "r"), "ready");

    let name = |r: &Option<SceneRecord>| r.as_ref().map(|r| r.state.name());
    let seen = spy.seen.lock();
    let writes: Vec<_> = seen
        .iter()
        .map(|w| {
            assert_eq!(w.on_disk, w.writing, "scene.json is the record written");
            (
                w.writing.id.as_str(),
                name(&w.seen_before),
                w.writing.state.name(),
                name(&w.seen_after),
            )
        })
        .collect();
    // (scene, what readers saw before the write reached the disk, the record written, what
    // they saw once it had): never the new state before it is on disk.
    assert_eq!(
        writes,
        [
            ("d", None, "queued", None),
            ("d", Some("queued"), "running", Some("queued")),
            ("d", Some("running"), "canceled", Some("running")),
            ("r", None, "queued", None),
            ("r", Some("queued"), "running", Some("queued")),
            ("r", Some("running"), "ready", Some("running")),
        ]
    );
    assert_eq!(seen[1].seen_before.as_ref().unwrap().attempts, 0);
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
    assert_eq!(f.service.metrics.field_evictions.get(), 1);
    // Asked for again: loaded from the data directory, the same field; b goes instead.
    let again = f.service.resident("a").unwrap();
    assert_eq!(again.field.cluster_ids, first);
    assert!(resident_here("a") && !resident_here("b"));
    assert_eq!(f.service.metrics.field_loads.get(), 1);
    assert_eq!(f.service.metrics.field_evictions.get(), 2);
    // Still ready, whatever is resident.
    assert_eq!(status(&f, "b"), "ready");
    // Without a budget nothing is dropped.
    let g = fixture(Duration::ZERO, true);
    submit_toy(&g, "a");
    submit_toy(&g, "b");
    wait_for("both ready", || {
        status(&g, "a") == "ready" && status(&g, "b") == "ready"
    });
    assert_eq!(g.service.metrics.field_evictions.get(), 0);
}
