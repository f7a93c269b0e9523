//! How a scene's record changes: written to the store first, then published in memory (a
//! refused write changes nothing), and other processes' changes applied in revision order.

use super::{Entry, Service};
use crate::backing::{BackingError, RecordSink, Revision};
use crate::store::{self, JobState, SceneRecord};
use std::sync::atomic::Ordering;

impl Service {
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
    pub(super) fn update(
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
    pub(super) fn update_if(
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
            // Sent, unanswered: if the store applies it, the watch brings it here as it brings
            // every other process's change; until then nothing is published.
            Err(e @ BackingError::OutcomeUnknown(_)) => return Err(e),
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
    pub(super) fn apply_remote(&self, id: &str, now: Option<(SceneRecord, Revision)>) {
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
