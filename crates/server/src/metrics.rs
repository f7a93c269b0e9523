//! `/metrics`: queue depth, scenes by state, job and query latency histograms, resident bytes,
//! what was loaded, dropped and swept. The `prometheus-client` crate's registry, counters,
//! gauges and histograms, written by its Prometheus text encoder (format 0.0.4, the
//! [`CONTENT_TYPE`] the route answers with; no `# EOF`, unlike its OpenMetrics one).
//!
//! Two habits of that crate shape the registrations below: it writes a counter's name with
//! `_total` appended (HELP, TYPE and samples alike), so counters are registered without it;
//! and it ends every HELP text with a full stop, so the texts here have none.

use std::sync::atomic::{AtomicU64, Ordering};

use parking_lot::Mutex;
use prometheus_client::encoding::prometheus_text;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::Histogram;
use prometheus_client::registry::Registry;

/// `text/plain; version=0.0.4; charset=utf-8`.
pub use prometheus_client::encoding::prometheus_text::CONTENT_TYPE;

/// One label, e.g. `[("state", "ready")]`.
type Label = [(&'static str, &'static str); 1];
/// A gauge of a count or a size.
type Level = Gauge<u64, AtomicU64>;

/// Upper bounds (seconds) of the query latency buckets.
const QUERY_BOUNDS: &[f64] = &[
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 1.0, 5.0,
];
/// Upper bounds (seconds) of the job and field-load buckets.
const JOB_BOUNDS: &[f64] = &[
    0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0, 900.0, 3600.0,
];
/// The job states `lightsplat_scenes` always lists (0 when no scene is in one).
const STATES: [&str; 5] = ["queued", "running", "ready", "failed", "canceled"];

fn query_histogram() -> Histogram {
    Histogram::new(QUERY_BOUNDS.iter().copied())
}

fn job_histogram() -> Histogram {
    Histogram::new(JOB_BOUNDS.iter().copied())
}

pub struct Metrics {
    registry: Registry,
    /// One scrape at a time: each sets the scrape-time values below from its own snapshot and
    /// encodes them before the next.
    scrape: Mutex<()>,
    pub select: Histogram,
    pub segment: Histogram,
    pub job: Histogram,
    finished: Family<Label, Counter>,
    pub uploads_accepted: Counter,
    pub uploads_refused: Counter,
    /// Fields loaded into memory on a query (a shared store's scenes; those dropped for the
    /// resident budget and asked for again).
    pub field_loads: Counter,
    pub field_load: Histogram,
    /// Fields dropped from memory for the resident budget.
    pub field_evictions: Counter,
    /// A scene's or edit's geometry read for rendering (once per resident, shared by the
    /// requests that wait for it; again after an eviction).
    pub render_data_loads: Counter,
    /// RGB renders made from a PLY's colours (each kept per camera afterwards).
    pub rgb_renders: Counter,
    /// What the orphan sweeps removed from the shared store.
    pub orphan_objects: Counter,
    pub orphan_bytes: Counter,
    pub orphan_chunks: Counter,
    // Set at scrape time from the [`Snapshot`].
    stale_jobs_removed: Counter,
    queue_depth: Level,
    queue_capacity: Level,
    scenes: Family<Label, Level>,
    resident_bytes: Level,
    resident_gaussians: Level,
    work_running: Level,
    work_pending: Level,
}

impl Default for Metrics {
    fn default() -> Self {
        let mut registry = Registry::default();
        // Registered in the order they are written out.
        let queue_depth = Level::default();
        registry.register(
            "lightsplat_queue_depth",
            "Jobs waiting for a worker",
            queue_depth.clone(),
        );
        let queue_capacity = Level::default();
        registry.register(
            "lightsplat_queue_capacity",
            "Most jobs that may wait",
            queue_capacity.clone(),
        );
        // Every state in `STATES`, set by each scrape.
        let scenes = Family::<Label, Level>::default();
        registry.register("lightsplat_scenes", "Scenes by job state", scenes.clone());
        let resident_bytes = Level::default();
        registry.register(
            "lightsplat_resident_bytes",
            "Bytes held in memory for queries, all scenes",
            resident_bytes.clone(),
        );
        let work_running = Level::default();
        registry.register(
            "lightsplat_whole_scene_work_running",
            "Whole-scene requests (edits, exports, segment, renders, .splat) running now",
            work_running.clone(),
        );
        let work_pending = Level::default();
        registry.register(
            "lightsplat_whole_scene_work_pending",
            "Whole-scene requests running or waiting for a turn",
            work_pending.clone(),
        );
        let resident_gaussians = Level::default();
        registry.register(
            "lightsplat_resident_gaussians",
            "Gaussians of the ready scenes",
            resident_gaussians.clone(),
        );
        // Only the outcomes that happened are listed.
        let finished = Family::<Label, Counter>::default();
        registry.register(
            "lightsplat_jobs_finished",
            "Jobs that ended, by outcome",
            finished.clone(),
        );
        let uploads = Family::<Label, Counter>::default();
        let uploads_accepted = uploads.get_or_create_owned(&[("result", "accepted")]);
        let uploads_refused = uploads.get_or_create_owned(&[("result", "refused")]);
        registry.register("lightsplat_uploads", "Scene uploads, by result", uploads);
        let field_loads = Counter::default();
        registry.register(
            "lightsplat_field_loads",
            "Fields loaded into memory on a query (first use, or after being dropped for the \
             resident budget)",
            field_loads.clone(),
        );
        let field_evictions = Counter::default();
        registry.register(
            "lightsplat_field_evictions",
            "Fields dropped from memory for the resident budget",
            field_evictions.clone(),
        );
        let render_data_loads = Counter::default();
        registry.register(
            "lightsplat_render_data_loads",
            "Scene or edit geometry read for rendering (once per resident scene, shared by \
             concurrent requests)",
            render_data_loads.clone(),
        );
        let rgb_renders = Counter::default();
        registry.register(
            "lightsplat_rgb_renders",
            "RGB renders made from a PLY's colours (kept per camera afterwards)",
            rgb_renders.clone(),
        );
        let orphans = Family::<Label, Counter>::default();
        let orphan_objects = orphans.get_or_create_owned(&[("kind", "object")]);
        let orphan_chunks = orphans.get_or_create_owned(&[("kind", "chunk")]);
        let stale_jobs_removed = orphans.get_or_create_owned(&[("kind", "job_message")]);
        registry.register(
            "lightsplat_orphans_removed",
            "What the orphan sweeps removed from the shared store: objects whose record is \
             gone, chunks of uploads that never finished, job messages the queue had settled",
            orphans,
        );
        let orphan_bytes = Counter::default();
        registry.register(
            "lightsplat_orphan_bytes_removed",
            "Bytes of the orphan objects the sweeps removed",
            orphan_bytes.clone(),
        );
        let field_load = job_histogram();
        registry.register(
            "lightsplat_field_load_seconds",
            "Time to load a field on a query (download included)",
            field_load.clone(),
        );
        let job = job_histogram();
        registry.register(
            "lightsplat_job_seconds",
            "Distillation job wall time",
            job.clone(),
        );
        let queries =
            Family::<Label, Histogram, fn() -> Histogram>::new_with_constructor(query_histogram);
        let select = queries.get_or_create_owned(&[("kind", "select")]);
        let segment = queries.get_or_create_owned(&[("kind", "segment")]);
        registry.register(
            "lightsplat_query_seconds",
            "Query latency inside the server (encode + select + format)",
            queries,
        );
        Metrics {
            registry,
            scrape: Mutex::new(()),
            select,
            segment,
            job,
            finished,
            uploads_accepted,
            uploads_refused,
            field_loads,
            field_load,
            field_evictions,
            render_data_loads,
            rgb_renders,
            orphan_objects,
            orphan_bytes,
            orphan_chunks,
            stale_jobs_removed,
            queue_depth,
            queue_capacity,
            scenes,
            resident_bytes,
            resident_gaussians,
            work_running,
            work_pending,
        }
    }
}

/// What the service reports at scrape time.
pub struct Snapshot<'a> {
    pub queue_depth: usize,
    pub queue_capacity: usize,
    pub scenes_by_state: &'a [(&'static str, usize)],
    pub resident_bytes: usize,
    pub resident_gaussians: usize,
    /// Whole-scene work running now, and running or waiting (the [`crate::work::WorkGate`]).
    pub work_running: usize,
    pub work_pending: usize,
    /// Settled job messages removed from the shared queue since start.
    pub stale_jobs_removed: u64,
}

impl Metrics {
    pub fn job_finished(&self, state: &'static str, seconds: Option<f64>) {
        if let Some(s) = seconds {
            self.job.observe(s);
        }
        self.finished.get_or_create(&[("outcome", state)]).inc();
    }

    pub fn field_loaded(&self, seconds: f64) {
        self.field_loads.inc();
        self.field_load.observe(seconds);
    }

    pub fn field_evicted(&self) {
        self.field_evictions.inc();
    }

    /// Jobs that ended with `outcome` (ready, failed, canceled) since start.
    pub fn jobs_finished(&self, outcome: &'static str) -> u64 {
        self.finished
            .get(&[("outcome", outcome)])
            .map_or(0, |c| c.get())
    }

    /// The exposition text: the counters and histograms as they stand, and `snap`'s values.
    pub fn render(&self, snap: &Snapshot) -> String {
        let _one = self.scrape.lock();
        let level = |g: &Level, v: usize| {
            g.set(v as u64);
        };
        level(&self.queue_depth, snap.queue_depth);
        level(&self.queue_capacity, snap.queue_capacity);
        for state in STATES {
            let n = snap
                .scenes_by_state
                .iter()
                .find(|(s, _)| *s == state)
                .map_or(0, |x| x.1);
            level(&self.scenes.get_or_create(&[("state", state)]), n);
        }
        level(&self.resident_bytes, snap.resident_bytes);
        level(&self.resident_gaussians, snap.resident_gaussians);
        level(&self.work_running, snap.work_running);
        level(&self.work_pending, snap.work_pending);
        // The backing's own count since start; a snapshot taken before a newer scrape's never
        // takes the counter back.
        self.stale_jobs_removed
            .inner()
            .fetch_max(snap.stale_jobs_removed, Ordering::Relaxed);
        let mut out = String::new();
        prometheus_text::encode(&mut out, &self.registry).expect("writing to a String");
        out
    }
}
