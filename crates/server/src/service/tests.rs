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
