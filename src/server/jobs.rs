//! The distillation job queue: bounded, FIFO, served by worker threads that own the render
//! backend and run off the async runtime. Progress and cancellation are checked between views;
//! a job's error (or panic) is recorded on its scene and never takes the server down.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};

use crate::distill::{Progress, Stage};

use super::service::Service;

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

    fn lock(&self) -> std::sync::MutexGuard<'_, VecDeque<String>> {
        // A worker that panicked while holding the lock cannot have left the deque half-edited
        // (push/pop are single calls), so the poison flag is safe to ignore.
        self.waiting.lock().unwrap_or_else(|p| p.into_inner())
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

    pub fn is_full(&self) -> bool {
        self.len() >= self.capacity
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
            q = self.wake.wait(q).unwrap_or_else(|p| p.into_inner());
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
    pub stage: String,
    pub views_done: usize,
    pub views_total: usize,
}

/// The [`Progress`] a worker hands to `distill`: publishes views done and answers "stop?" when
/// the scene was deleted or the server is shutting down.
pub struct JobProgress {
    pub live: Arc<Mutex<LiveProgress>>,
    pub cancel: Arc<AtomicBool>,
    pub shutdown: Arc<AtomicBool>,
}

impl Progress for JobProgress {
    fn stage(&self, stage: Stage) {
        let mut p = self.live.lock().unwrap_or_else(|p| p.into_inner());
        p.stage = match stage {
            Stage::Inject => "inject",
            Stage::Cluster => "cluster",
        }
        .to_string();
    }
    fn view_done(&self, done: usize, total: usize, _name: &str) {
        let mut p = self.live.lock().unwrap_or_else(|p| p.into_inner());
        p.views_done = done;
        p.views_total = total;
    }
    fn canceled(&self) -> bool {
        self.cancel.load(Ordering::SeqCst) || self.shutdown.load(Ordering::SeqCst)
    }
}

/// A worker: takes jobs until the queue closes. Each job runs inside `catch_unwind`, so a
/// panic becomes the scene's error.
pub fn worker_loop(service: Arc<Service>, worker: usize) {
    tracing::info!(
        "worker {worker} started (backend {})",
        service.backend_name()
    );
    while let Some(id) = service.queue.pop() {
        let svc = service.clone();
        let job_id = id.clone();
        let outcome =
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(move || svc.run_job(&job_id)));
        if let Err(panic) = outcome {
            let message = panic
                .downcast_ref::<&str>()
                .map(|s| s.to_string())
                .or_else(|| panic.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".into());
            tracing::error!("job {id} panicked: {message}");
            service.fail_job(&id, format!("internal error (panic in the job): {message}"));
        }
    }
    tracing::info!("worker {worker} stopped");
}

#[cfg(test)]
mod tests {
    use super::*;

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
