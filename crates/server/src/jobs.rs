//! The distillation job queue: bounded, FIFO, served by worker threads that run off the async
//! runtime. Progress and cancellation are checked between views; a job's error (or panic) is
//! recorded on its scene and never takes the server down. The queue knows nothing of what a job
//! does: workers hand each id to a [`JobRunner`] (the service).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use parking_lot::{Condvar, Mutex};

use lightsplat_core::distill::{Progress, Stage};

use crate::store::JobStage;

/// FIFO of scene ids. `capacity` bounds the jobs waiting (not the running ones).
pub struct JobQueue {
    waiting: Mutex<VecDeque<String>>,
    wake: Condvar,
    capacity: usize,
    closed: AtomicBool,
}

#[derive(Debug, PartialEq, Eq)]
pub struct QueueFull;

impl JobQueue {
    pub fn new(capacity: usize) -> Self {
        JobQueue {
            waiting: Mutex::new(VecDeque::new()),
            wake: Condvar::new(),
            capacity,
            closed: AtomicBool::new(false),
        }
    }

    fn lock(&self) -> parking_lot::MutexGuard<'_, VecDeque<String>> {
        self.waiting.lock()
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    pub fn len(&self) -> usize {
        self.lock().len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Queues a new job, or refuses when `capacity` jobs are already waiting.
    pub fn push(&self, id: String) -> Result<(), QueueFull> {
        let mut q = self.lock();
        if q.len() >= self.capacity {
            return Err(QueueFull);
        }
        q.push_back(id);
        self.wake.notify_one();
        Ok(())
    }

    /// Queues a job that was already acknowledged (requeued on start): never refused.
    pub fn push_acknowledged(&self, id: String) {
        self.lock().push_back(id);
        self.wake.notify_one();
    }

    /// Removes a waiting job; true if it was waiting.
    pub fn remove(&self, id: &str) -> bool {
        let mut q = self.lock();
        let before = q.len();
        q.retain(|x| x != id);
        before != q.len()
    }

    /// Blocks until a job is available; `None` once the queue is closed.
    pub fn pop(&self) -> Option<String> {
        let mut q = self.lock();
        loop {
            if self.closed.load(Ordering::SeqCst) {
                return None;
            }
            if let Some(id) = q.pop_front() {
                return Some(id);
            }
            self.wake.wait(&mut q);
        }
    }

    /// Wakes every worker and makes `pop` return `None` (waiting jobs stay on disk as queued).
    pub fn close(&self) {
        self.closed.store(true, Ordering::SeqCst);
        let _guard = self.lock();
        self.wake.notify_all();
    }
}

/// Live progress of one running job, read by `GET /scenes/{id}`.
#[derive(Debug, Clone, Default)]
pub struct LiveProgress {
    pub stage: JobStage,
    pub views_done: usize,
    pub views_total: usize,
}

/// The [`Progress`] a worker hands to `distill`: publishes views done and answers "stop?" when
/// the scene was canceled or deleted, or the server is shutting down.
pub struct JobProgress {
    /// The scene, for the log.
    pub id: String,
    pub live: Arc<Mutex<LiveProgress>>,
    pub cancel: Arc<AtomicBool>,
    pub shutdown: Arc<AtomicBool>,
    /// When the last progress line was logged.
    pub last_log: Mutex<std::time::Instant>,
}

/// Seconds between a running job's progress lines in the log.
const LOG_EVERY_S: f64 = 5.0;

impl JobProgress {
    pub fn new(
        id: &str,
        live: Arc<Mutex<LiveProgress>>,
        cancel: Arc<AtomicBool>,
        shutdown: Arc<AtomicBool>,
    ) -> Self {
        JobProgress {
            id: id.to_string(),
            live,
            cancel,
            shutdown,
            last_log: Mutex::new(std::time::Instant::now()),
        }
    }

    pub fn set_stage(&self, stage: JobStage) {
        let views = {
            let mut live = self.live.lock();
            live.stage = stage;
            (live.views_done, live.views_total)
        };
        tracing::info!(
            "scene {}: {} ({}/{} views)",
            self.id,
            serde_json::to_value(stage)
                .ok()
                .and_then(|v| v.as_str().map(str::to_string))
                .unwrap_or_default(),
            views.0,
            views.1
        );
    }
}

impl Progress for JobProgress {
    fn stage(&self, stage: Stage) {
        self.set_stage(match stage {
            Stage::Calibrate => JobStage::Calibrate,
            Stage::Inject => JobStage::Inject,
            Stage::Cluster => JobStage::Cluster,
        });
    }
    fn view_done(&self, done: usize, total: usize, _name: &str) {
        {
            let mut p = self.live.lock();
            p.views_done = done;
            p.views_total = total;
        }
        let mut last = self.last_log.lock();
        if done == total || last.elapsed().as_secs_f64() >= LOG_EVERY_S {
            *last = std::time::Instant::now();
            tracing::info!("scene {}: inject {done}/{total} views", self.id);
        }
    }
    fn canceled(&self) -> bool {
        self.cancel.load(Ordering::SeqCst) || self.shutdown.load(Ordering::SeqCst)
    }
}

/// A job a worker holds: the in-memory queue's id, or a JetStream message to acknowledge.
pub trait JobTicket: Send + Sync {
    /// The scene.
    fn id(&self) -> &str;
    /// How many times this job was handed out, this time included (1 the first time).
    fn delivery(&self) -> u32;
    /// Tells the queue the job is still being worked on (a shared queue hands out again a job
    /// whose worker went quiet).
    fn keep_alive(&self);
    /// The job is over, whatever its outcome: never hand it out again.
    fn done(self: Box<Self>);
    /// The job was interrupted (shutdown): hand it out again.
    fn retry(self: Box<Self>);
}

/// Where workers take jobs from.
pub trait JobSource: Send + Sync {
    /// Blocks until a job is available; `None` once closed.
    fn next_job(&self) -> Option<Box<dyn JobTicket>>;
}

/// A job taken from the in-memory queue: nothing to acknowledge (its record says where it
/// stands, and a restart queues it again if it did not finish).
pub struct LocalTicket(pub String);

impl JobTicket for LocalTicket {
    fn id(&self) -> &str {
        &self.0
    }
    fn delivery(&self) -> u32 {
        1
    }
    fn keep_alive(&self) {}
    fn done(self: Box<Self>) {}
    fn retry(self: Box<Self>) {}
}

impl JobSource for JobQueue {
    fn next_job(&self) -> Option<Box<dyn JobTicket>> {
        self.pop()
            .map(|id| Box::new(LocalTicket(id)) as Box<dyn JobTicket>)
    }
}

/// How a job ended for its queue.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JobEnd {
    /// Over (ready, failed, canceled, deleted): acknowledged.
    Done,
    /// Interrupted by shutdown: handed out again.
    Retry,
    /// Another worker holds the job now (it was handed out again while this one ran): this
    /// worker neither acknowledges nor returns it.
    Superseded,
}

/// What runs a job: the service. `run_job` records the job's outcome itself; `job_panicked` is
/// told when `run_job` panicked instead.
pub trait JobRunner {
    fn runner_name(&self) -> String;
    fn run_job(&self, ticket: &dyn JobTicket) -> JobEnd;
    fn job_panicked(&self, id: &str, message: String);
}

/// A worker: takes jobs until the source closes. Each job runs inside `catch_unwind`, so a
/// panic becomes the scene's error.
pub fn worker_loop(jobs: &dyn JobSource, runner: &(impl JobRunner + ?Sized), worker: usize) {
    tracing::info!("worker {worker} started (backend {})", runner.runner_name());
    while let Some(ticket) = jobs.next_job() {
        let id = ticket.id().to_string();
        let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            runner.run_job(ticket.as_ref())
        }));
        let end = outcome.unwrap_or_else(|panic| {
            let message = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            tracing::error!("job {id} panicked: {message}");
            runner.job_panicked(&id, message);
            JobEnd::Done
        });
        match end {
            JobEnd::Done => ticket.done(),
            JobEnd::Retry => ticket.retry(),
            JobEnd::Superseded => drop(ticket),
        }
    }
    tracing::info!("worker {worker} stopped");
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Recorder {
        ran: Mutex<Vec<String>>,
        panicked: Mutex<Vec<(String, String)>>,
    }

    impl JobRunner for Recorder {
        fn runner_name(&self) -> String {
            "test".into()
        }
        fn run_job(&self, ticket: &dyn JobTicket) -> JobEnd {
            let id = ticket.id();
            if id == "boom" {
                panic!("exploded on purpose");
            }
            self.ran.lock().push(id.to_string());
            JobEnd::Done
        }
        fn job_panicked(&self, id: &str, message: String) {
            self.panicked.lock().push((id.to_string(), message));
        }
    }

    #[test]
    fn a_panicking_job_is_reported_and_the_worker_goes_on() {
        let q = JobQueue::new(4);
        for id in ["a", "boom", "b"] {
            q.push(id.into()).unwrap();
        }
        let r = Recorder {
            ran: Mutex::new(Vec::new()),
            panicked: Mutex::new(Vec::new()),
        };
        std::thread::scope(|s| {
            s.spawn(|| worker_loop(&q, &r, 0));
            let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
            while r.ran.lock().len() + r.panicked.lock().len() < 3 {
                assert!(std::time::Instant::now() < deadline, "jobs did not run");
                std::thread::sleep(std::time::Duration::from_millis(5));
            }
            q.close();
        });
        assert_eq!(*r.ran.lock(), vec!["a".to_string(), "b".to_string()]);
        assert_eq!(
            *r.panicked.lock(),
            vec![("boom".to_string(), "exploded on purpose".to_string())]
        );
    }

    #[test]
    fn bounded_fifo_with_acknowledged_overflow_and_close() {
        let q = JobQueue::new(2);
        q.push("a".into()).unwrap();
        q.push("b".into()).unwrap();
        assert_eq!(q.push("c".into()), Err(QueueFull));
        q.push_acknowledged("d".into());
        assert_eq!(q.len(), 3);
        assert!(q.remove("b"));
        assert!(!q.remove("b"));
        assert_eq!(q.pop().as_deref(), Some("a"));
        assert_eq!(q.pop().as_deref(), Some("d"));
        let q = Arc::new(q);
        let q2 = q.clone();
        let waiter = std::thread::spawn(move || q2.pop());
        std::thread::sleep(std::time::Duration::from_millis(50));
        q.close();
        assert_eq!(waiter.join().unwrap(), None);
    }
}
