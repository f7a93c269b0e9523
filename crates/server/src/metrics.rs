//! Prometheus text exposition: queue depth, scenes by state, job and query latency histograms,
//! resident bytes. A few atomics and fixed buckets; no registry needed.

use parking_lot::Mutex;
use std::fmt::Write;
use std::sync::atomic::{AtomicU64, Ordering};

/// Cumulative histogram with fixed upper bounds (seconds).
pub struct Histogram {
    bounds: &'static [f64],
    counts: Vec<AtomicU64>,
    /// Sum in microseconds (atomics have no f64 add).
    sum_us: AtomicU64,
    count: AtomicU64,
}

impl Histogram {
    pub fn new(bounds: &'static [f64]) -> Self {
        Histogram {
            bounds,
            counts: bounds.iter().map(|_| AtomicU64::new(0)).collect(),
            sum_us: AtomicU64::new(0),
            count: AtomicU64::new(0),
        }
    }

    pub fn observe(&self, seconds: f64) {
        for (b, c) in self.bounds.iter().zip(&self.counts) {
            if seconds <= *b {
                c.fetch_add(1, Ordering::Relaxed);
            }
        }
        self.sum_us
            .fetch_add((seconds.max(0.0) * 1e6) as u64, Ordering::Relaxed);
        self.count.fetch_add(1, Ordering::Relaxed);
    }

    fn render(&self, out: &mut String, name: &str, labels: &str) {
        let sep = if labels.is_empty() { "" } else { "," };
        for (b, c) in self.bounds.iter().zip(&self.counts) {
            let _ = writeln!(
                out,
                "{name}_bucket{{{labels}{sep}le=\"{b}\"}} {}",
                c.load(Ordering::Relaxed)
            );
        }
        let n = self.count.load(Ordering::Relaxed);
        let _ = writeln!(out, "{name}_bucket{{{labels}{sep}le=\"+Inf\"}} {n}");
        let brace = |s: &str| {
            if s.is_empty() {
                String::new()
            } else {
                format!("{{{s}}}")
            }
        };
        let _ = writeln!(
            out,
            "{name}_sum{} {}",
            brace(labels),
            self.sum_us.load(Ordering::Relaxed) as f64 / 1e6
        );
        let _ = writeln!(out, "{name}_count{} {n}", brace(labels));
    }
}

const QUERY_BOUNDS: &[f64] = &[
    0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 1.0, 5.0,
];
const JOB_BOUNDS: &[f64] = &[
    0.5, 1.0, 2.5, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0, 900.0, 3600.0,
];

pub struct Metrics {
    pub select: Histogram,
    pub segment: Histogram,
    pub job: Histogram,
    finished: Mutex<Vec<(&'static str, u64)>>,
    pub uploads_accepted: AtomicU64,
    pub uploads_refused: AtomicU64,
    /// Fields loaded into memory on a query (a shared store's scenes; those dropped for the
    /// resident budget and asked for again).
    pub field_loads: AtomicU64,
    pub field_load: Histogram,
    /// Fields dropped from memory for the resident budget.
    pub field_evictions: AtomicU64,
    /// A scene's or edit's geometry read for rendering (once per resident, shared by the
    /// requests that wait for it; again after an eviction).
    pub render_data_loads: AtomicU64,
    /// RGB renders made from a PLY's colours (each kept per camera afterwards).
    pub rgb_renders: AtomicU64,
    /// What the orphan sweeps removed from the shared store.
    pub orphan_objects: AtomicU64,
    pub orphan_bytes: AtomicU64,
    pub orphan_chunks: AtomicU64,
}

impl Default for Metrics {
    fn default() -> Self {
        Metrics {
            select: Histogram::new(QUERY_BOUNDS),
            segment: Histogram::new(QUERY_BOUNDS),
            job: Histogram::new(JOB_BOUNDS),
            finished: Mutex::new(Vec::new()),
            uploads_accepted: AtomicU64::new(0),
            uploads_refused: AtomicU64::new(0),
            field_loads: AtomicU64::new(0),
            field_load: Histogram::new(JOB_BOUNDS),
            field_evictions: AtomicU64::new(0),
            render_data_loads: AtomicU64::new(0),
            rgb_renders: AtomicU64::new(0),
            orphan_objects: AtomicU64::new(0),
            orphan_bytes: AtomicU64::new(0),
            orphan_chunks: AtomicU64::new(0),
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
        let mut f = self.finished.lock();
        match f.iter_mut().find(|(s, _)| *s == state) {
            Some((_, n)) => *n += 1,
            None => f.push((state, 1)),
        }
    }

    pub fn field_loaded(&self, seconds: f64) {
        self.field_loads.fetch_add(1, Ordering::Relaxed);
        self.field_load.observe(seconds);
    }

    pub fn field_evicted(&self) {
        self.field_evictions.fetch_add(1, Ordering::Relaxed);
    }

    /// Jobs that ended with `outcome` (ready, failed, canceled) since start.
    pub fn jobs_finished(&self, outcome: &str) -> u64 {
        self.finished
            .lock()
            .iter()
            .find(|(s, _)| *s == outcome)
            .map_or(0, |(_, n)| *n)
    }

    pub fn render(&self, snap: &Snapshot) -> String {
        let mut out = String::new();
        let gauge = |out: &mut String, name: &str, help: &str, v: f64| {
            let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} gauge\n{name} {v}");
        };
        gauge(
            &mut out,
            "lightsplat_queue_depth",
            "Jobs waiting for a worker.",
            snap.queue_depth as f64,
        );
        gauge(
            &mut out,
            "lightsplat_queue_capacity",
            "Most jobs that may wait.",
            snap.queue_capacity as f64,
        );
        let _ = writeln!(
            out,
            "# HELP lightsplat_scenes Scenes by job state.\n# TYPE lightsplat_scenes gauge"
        );
        for state in ["queued", "running", "ready", "failed", "canceled"] {
            let n = snap
                .scenes_by_state
                .iter()
                .find(|(s, _)| *s == state)
                .map(|x| x.1)
                .unwrap_or(0);
            let _ = writeln!(out, "lightsplat_scenes{{state=\"{state}\"}} {n}");
        }
        gauge(
            &mut out,
            "lightsplat_resident_bytes",
            "Bytes held in memory for queries, all scenes.",
            snap.resident_bytes as f64,
        );
        gauge(
            &mut out,
            "lightsplat_whole_scene_work_running",
            "Whole-scene requests (edits, exports, segment, renders, .splat) running now.",
            snap.work_running as f64,
        );
        gauge(
            &mut out,
            "lightsplat_whole_scene_work_pending",
            "Whole-scene requests running or waiting for a turn.",
            snap.work_pending as f64,
        );
        gauge(
            &mut out,
            "lightsplat_resident_gaussians",
            "Gaussians of the ready scenes.",
            snap.resident_gaussians as f64,
        );
        let _ = writeln!(out, "# HELP lightsplat_jobs_finished_total Jobs that ended, by outcome.\n# TYPE lightsplat_jobs_finished_total counter");
        for (state, n) in self.finished.lock().iter() {
            let _ = writeln!(
                out,
                "lightsplat_jobs_finished_total{{outcome=\"{state}\"}} {n}"
            );
        }
        let _ = writeln!(out, "# HELP lightsplat_uploads_total Scene uploads, by result.\n# TYPE lightsplat_uploads_total counter");
        let _ = writeln!(
            out,
            "lightsplat_uploads_total{{result=\"accepted\"}} {}",
            self.uploads_accepted.load(Ordering::Relaxed)
        );
        let _ = writeln!(
            out,
            "lightsplat_uploads_total{{result=\"refused\"}} {}",
            self.uploads_refused.load(Ordering::Relaxed)
        );
        let _ = writeln!(out, "# HELP lightsplat_field_loads_total Fields loaded into memory on a query (first use, or after being dropped for the resident budget).\n# TYPE lightsplat_field_loads_total counter\nlightsplat_field_loads_total {}", self.field_loads.load(Ordering::Relaxed));
        let _ = writeln!(out, "# HELP lightsplat_field_evictions_total Fields dropped from memory for the resident budget.\n# TYPE lightsplat_field_evictions_total counter\nlightsplat_field_evictions_total {}", self.field_evictions.load(Ordering::Relaxed));
        let _ = writeln!(out, "# HELP lightsplat_render_data_loads_total Scene or edit geometry read for rendering (once per resident scene, shared by concurrent requests).\n# TYPE lightsplat_render_data_loads_total counter\nlightsplat_render_data_loads_total {}", self.render_data_loads.load(Ordering::Relaxed));
        let _ = writeln!(out, "# HELP lightsplat_rgb_renders_total RGB renders made from a PLY's colours (kept per camera afterwards).\n# TYPE lightsplat_rgb_renders_total counter\nlightsplat_rgb_renders_total {}", self.rgb_renders.load(Ordering::Relaxed));
        let _ = writeln!(out, "# HELP lightsplat_orphans_removed_total What the orphan sweeps removed from the shared store: objects whose record is gone, chunks of uploads that never finished, job messages the queue had settled.\n# TYPE lightsplat_orphans_removed_total counter\nlightsplat_orphans_removed_total{{kind=\"object\"}} {}\nlightsplat_orphans_removed_total{{kind=\"chunk\"}} {}\nlightsplat_orphans_removed_total{{kind=\"job_message\"}} {}", self.orphan_objects.load(Ordering::Relaxed), self.orphan_chunks.load(Ordering::Relaxed), snap.stale_jobs_removed);
        let _ = writeln!(out, "# HELP lightsplat_orphan_bytes_removed_total Bytes of the orphan objects the sweeps removed.\n# TYPE lightsplat_orphan_bytes_removed_total counter\nlightsplat_orphan_bytes_removed_total {}", self.orphan_bytes.load(Ordering::Relaxed));
        let _ = writeln!(out, "# HELP lightsplat_field_load_seconds Time to load a field on a query (download included).\n# TYPE lightsplat_field_load_seconds histogram");
        self.field_load
            .render(&mut out, "lightsplat_field_load_seconds", "");
        let _ = writeln!(out, "# HELP lightsplat_job_seconds Distillation job wall time.\n# TYPE lightsplat_job_seconds histogram");
        self.job.render(&mut out, "lightsplat_job_seconds", "");
        let _ = writeln!(out, "# HELP lightsplat_query_seconds Query latency inside the server (encode + select + format).\n# TYPE lightsplat_query_seconds histogram");
        self.select
            .render(&mut out, "lightsplat_query_seconds", "kind=\"select\"");
        self.segment
            .render(&mut out, "lightsplat_query_seconds", "kind=\"segment\"");
        out
    }
}
