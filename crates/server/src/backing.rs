//! Where scenes are kept and how their jobs reach workers. The service core calls only this
//! trait and knows not whether it runs on one machine's data directory ([`LocalBacking`]) or
//! on a NATS JetStream server shared by many processes ([`crate::nats::NatsBacking`]).
//!
//! Either way every process keeps a working copy under its `--data` directory (the
//! [`Store`] layout): a job reads its input there and writes its field there; a shared backing
//! uploads what is committed and downloads what is missing.
//!
//! Records carry a revision: a writer says which revision it read, and a shared backing refuses
//! the write ([`BackingError::Conflict`]) when another process changed the record meanwhile (a
//! cancel, a delete, a second worker that took the job). The local backing has one writer and
//! never conflicts.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use crate::jobs::{JobQueue, JobSource};
use crate::store::{SceneRecord, Store};

/// A record's version in its backing (the NATS KV revision; a counter locally).
pub type Revision = u64;

#[derive(Debug, thiserror::Error)]
pub enum BackingError {
    /// The record changed since the writer read it: another process canceled or deleted the
    /// scene, or took its job.
    #[error("the scene's record changed meanwhile")]
    Conflict,
    /// The shared store cannot be reached now; the client may retry.
    #[error("the shared store is unavailable: {0}")]
    Unavailable(String),
    /// A write was sent, then the connection was lost before the store answered: it may be
    /// applied when the client reconnects (it resends what it had sent), or may not.
    #[error("the shared store did not answer a write: {0}")]
    OutcomeUnknown(String),
    /// The job queue holds as many waiting jobs as it may.
    #[error("the job queue is full")]
    QueueFull,
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

/// What one pass of [`Backing::sweep_orphans`] removed.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Swept {
    /// Objects whose scene (or kept edit) has no record.
    pub objects: usize,
    /// Their bytes.
    pub object_bytes: u64,
    /// Chunks of object uploads that never finished (no object names them).
    pub chunks: usize,
}

/// Told of record changes other processes made (shared backings only).
pub trait RecordSink: Send + Sync {
    /// `Some`: the record now reads so, at `revision`; `None`: the scene was deleted.
    fn record_changed(&self, id: &str, change: Option<(SceneRecord, Revision)>);
}

pub trait Backing: Send + Sync {
    /// For the log: where scenes are kept.
    fn describe(&self) -> String;
    /// Other processes share these records: progress is written while a job runs, a cancel
    /// is written at once, and fields are loaded on first use.
    fn shared(&self) -> bool {
        false
    }
    /// The local working copy (the data directory's layout).
    fn local(&self) -> &Store;
    /// For /readyz: `local` or `nats`.
    fn kind(&self) -> &'static str {
        "local"
    }
    /// Whether the store can be reached now (a shared one's connection is up).
    fn available(&self) -> bool {
        true
    }

    /// Every acknowledged record.
    fn load_records(&self) -> Result<Vec<(SceneRecord, Revision)>, BackingError>;
    /// One record as it is now (after a conflict, or for a job whose record this process has
    /// not seen yet).
    fn load_record(&self, id: &str) -> Result<Option<(SceneRecord, Revision)>, BackingError>;
    /// Writes a new scene's record; it is durable when this returns.
    fn create_record(&self, record: &SceneRecord) -> Result<Revision, BackingError>;
    /// Replaces the record read at `read`.
    fn save_record(&self, record: &SceneRecord, read: Revision) -> Result<Revision, BackingError>;
    /// Removes a scene everywhere: record, input, field, the local copies.
    fn remove_scene(&self, id: &str) -> Result<(), BackingError>;
    /// Drops this process's copies of a scene another process deleted.
    fn forget_local(&self, id: &str);
    /// Drops this process's copy of a scene's field that another process replaced (it is
    /// downloaded again on the next query).
    fn forget_local_field(&self, id: &str) {
        let _ = std::fs::remove_dir_all(self.local().field_dir(id));
    }
    /// A job this process ran is over: a process that does not serve queries (a worker) drops
    /// its working copy of the scene.
    fn job_over(&self, _id: &str) {}
    /// The job wrote language features into the scene's input (its preprocess stage): a shared
    /// store takes the input again, so a later attempt or another worker finds them. The local
    /// copy is the input already.
    fn commit_preprocessed_input(&self, _id: &str) -> Result<(), BackingError> {
        Ok(())
    }

    /// The checked upload staged at `staged` becomes scene `id`'s input (moved into the local
    /// copy; uploaded too when shared). Durable when this returns.
    fn commit_input(&self, id: &str, staged: &Path) -> Result<(), BackingError>;
    /// The scene's input directory, downloaded first if this process has no copy.
    fn fetch_input(&self, id: &str) -> Result<PathBuf, BackingError>;
    /// The field job attempt `attempt` wrote to the local copy's field directory is made
    /// durable, as that attempt's (a shared store keeps one object per attempt, so a stalled
    /// attempt can never overwrite or remove the one whose record says ready).
    fn commit_field(&self, id: &str, attempt: u32) -> Result<(), BackingError>;
    /// The scene's field directory, downloaded first if this process has no copy: the field of
    /// attempt `attempt`, the one the ready record names (its `attempts`).
    fn fetch_field(&self, id: &str, attempt: u32) -> Result<PathBuf, BackingError>;
    /// A committed field whose record could not be marked ready (the scene was deleted or
    /// canceled, or the job taken by another attempt meanwhile) is removed again: attempt
    /// `attempt`'s only.
    fn discard_field(&self, id: &str, attempt: u32);

    /// Removes from a shared store what no record needs and that is older than `min_age`:
    /// objects of scenes or edits whose record is gone, and the chunks of uploads cut off
    /// before their object was named (a killed replica, an outage mid-upload).
    fn sweep_orphans(&self, _min_age: Duration) -> Result<Swept, BackingError> {
        Ok(Swept::default())
    }

    /// A kept edit written into the local copy (`scenes/<scene>/edits/<eid>/`, its record
    /// `record` being `edit.json`) is shared with the other processes (shared backings).
    fn commit_edit(&self, _scene: &str, _eid: &str, _record: &[u8]) -> Result<(), BackingError> {
        Ok(())
    }
    /// The records (`edit.json`) of scene `scene`'s kept edits as the shared store has them;
    /// `None`: the backing is not shared (this process's edits are all there are).
    fn shared_edits(&self, _scene: &str) -> Result<Option<Vec<Vec<u8>>>, BackingError> {
        Ok(None)
    }
    /// Whether the shared store still has the kept edit, downloading it into the local copy
    /// when this process has none (`Ok(true)` for a backing that is not shared).
    fn fetch_edit(&self, _scene: &str, _eid: &str) -> Result<bool, BackingError> {
        Ok(true)
    }
    /// Removes a kept edit from the shared store.
    fn remove_edit(&self, _scene: &str, _eid: &str) -> Result<(), BackingError> {
        Ok(())
    }

    /// Queues scene `id`'s job. `acknowledged`: the scene was already acknowledged (never
    /// refused for a full queue).
    fn enqueue(&self, id: &str, acknowledged: bool) -> Result<(), BackingError>;
    /// Jobs found queued or running when the process starts are queued again (the local
    /// queue lives in memory; a shared queue keeps its jobs itself).
    fn requeue_on_start(&self) -> bool {
        !self.shared()
    }
    /// Removes a waiting job; true if it was waiting here (a shared queue answers false:
    /// the worker that takes it finds the record final and drops it).
    fn unqueue(&self, id: &str) -> bool;
    /// Jobs waiting for a worker (not counting running ones).
    fn waiting(&self) -> Result<usize, BackingError>;
    /// Job messages the queue had settled but still stored, removed since start (see
    /// `nats::queue`); a local queue has none.
    fn stale_jobs_removed(&self) -> u64 {
        0
    }
    fn capacity(&self) -> usize;
    /// Where workers take jobs from.
    fn jobs(&self) -> &dyn JobSource;
    /// Stops handing out jobs: workers' `next_job` returns `None`.
    fn close(&self);
    /// Starts telling `sink` of other processes' record changes (shared backings).
    fn watch(&self, _sink: std::sync::Weak<dyn RecordSink>) {}
}

/// One machine: records and scenes under the data directory, the queue in memory.
pub struct LocalBacking {
    store: Store,
    queue: JobQueue,
    revisions: std::sync::atomic::AtomicU64,
}

impl LocalBacking {
    pub fn open(data: &Path, queue_capacity: usize) -> std::io::Result<Arc<LocalBacking>> {
        Ok(Arc::new(LocalBacking {
            store: Store::open(data)?,
            queue: JobQueue::new(queue_capacity),
            revisions: std::sync::atomic::AtomicU64::new(1),
        }))
    }

    fn next_revision(&self) -> Revision {
        self.revisions
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    }
}

impl Backing for LocalBacking {
    fn describe(&self) -> String {
        format!("data directory {}", self.store.root.display())
    }
    fn local(&self) -> &Store {
        &self.store
    }
    fn load_records(&self) -> Result<Vec<(SceneRecord, Revision)>, BackingError> {
        Ok(self
            .store
            .load_all()
            .into_iter()
            .map(|r| (r, self.next_revision()))
            .collect())
    }
    fn load_record(&self, _id: &str) -> Result<Option<(SceneRecord, Revision)>, BackingError> {
        // The local records are this process's own: the in-memory map is the truth.
        Ok(None)
    }
    fn create_record(&self, record: &SceneRecord) -> Result<Revision, BackingError> {
        self.store.save(record)?;
        Ok(self.next_revision())
    }
    fn save_record(&self, record: &SceneRecord, _read: Revision) -> Result<Revision, BackingError> {
        self.store.save(record)?;
        Ok(self.next_revision())
    }
    fn remove_scene(&self, id: &str) -> Result<(), BackingError> {
        Ok(self.store.remove(id)?)
    }
    fn forget_local(&self, id: &str) {
        let _ = self.store.remove(id);
    }
    fn commit_input(&self, id: &str, staged: &Path) -> Result<(), BackingError> {
        let dir = self.store.scene_dir(id);
        // Durable before the 202: the new scene directory is fsynced into `scenes/` too.
        lightsplat_core::fs::create_dir_durable(&dir)?;
        lightsplat_core::fs::rename_durable(staged, &self.store.input_dir(id))?;
        Ok(())
    }
    fn fetch_input(&self, id: &str) -> Result<PathBuf, BackingError> {
        Ok(self.store.input_dir(id))
    }
    fn commit_field(&self, _id: &str, _attempt: u32) -> Result<(), BackingError> {
        Ok(()) // Field::save writes atomically into the data directory
    }
    fn fetch_field(&self, id: &str, _attempt: u32) -> Result<PathBuf, BackingError> {
        Ok(self.store.field_dir(id))
    }
    // One process runs a local store's jobs, one attempt at a time.
    fn discard_field(&self, id: &str, _attempt: u32) {
        let _ = std::fs::remove_dir_all(self.store.field_dir(id));
    }
    fn enqueue(&self, id: &str, acknowledged: bool) -> Result<(), BackingError> {
        if acknowledged {
            self.queue.push_acknowledged(id.to_string());
            Ok(())
        } else {
            self.queue
                .push(id.to_string())
                .map_err(|_| BackingError::QueueFull)
        }
    }
    fn unqueue(&self, id: &str) -> bool {
        self.queue.remove(id)
    }
    fn waiting(&self) -> Result<usize, BackingError> {
        Ok(self.queue.len())
    }
    fn capacity(&self) -> usize {
        self.queue.capacity()
    }
    fn jobs(&self) -> &dyn JobSource {
        &self.queue
    }
    fn close(&self) {
        self.queue.close()
    }
}
