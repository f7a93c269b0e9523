//! Fields in memory: loaded on a query (one load per scene at a time), dropped past the
//! resident budget, and the orphan sweeps of a shared store.

use super::{client_message, internal, Resident, Service, ServiceError};
use crate::store::JobState;
use lightsplat_core::field::Field;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

impl Service {
    /// A ready scene's field in memory: resident already, or loaded now from the backing (a
    /// shared store's scenes load on their first query, and come back after being dropped for
    /// the resident budget).
    pub fn resident(&self, id: &str) -> Result<Arc<Resident>, ServiceError> {
        let loading = {
            let map = self.scenes.read();
            let e = map
                .get(id)
                .ok_or_else(|| ServiceError::NotFound(format!("no scene {id:?}")))?;
            if let Some(r) = &e.resident {
                r.touch();
                return Ok(r.clone());
            }
            if !matches!(e.record.state, JobState::Ready { .. }) {
                return Err(ServiceError::NotReady {
                    id: id.to_string(),
                    status: e.record.state.name().to_string(),
                });
            }
            e.loading.clone()
        };
        // One load per scene at a time; the others wait for it and take its result.
        let _one = loading.lock();
        if let Some(r) = self.scenes.read().get(id).and_then(|e| e.resident.clone()) {
            return Ok(r);
        }
        let started = Instant::now();
        std::thread::sleep(self.config.field_load_delay);
        let dir = self.backing.fetch_field(id, self.ready_attempt(id))?;
        let (field, meta) = Field::load(&dir).map_err(|e| {
            internal(
                "loading the scene's field",
                client_message(self.store().root.as_path(), &e),
            )
        })?;
        let resident = Arc::new(Resident::new(field, meta));
        {
            let mut map = self.scenes.write();
            let e = map
                .get_mut(id)
                .ok_or_else(|| ServiceError::NotFound(format!("no scene {id:?}")))?;
            e.resident = Some(resident.clone());
        }
        self.metrics.field_loaded(started.elapsed().as_secs_f64());
        tracing::info!(
            "scene {id}: field loaded in {:.2} s ({} bytes)",
            started.elapsed().as_secs_f64(),
            resident.bytes()
        );
        self.enforce_resident_budget(Some(&resident));
        Ok(resident)
    }

    /// Drops the least recently used residents (scenes' and kept edits' fields, with their
    /// render data; never `keep`, the one a request is using) while together they hold more
    /// than the budget. Called whenever a resident grew: a field loaded, render data loaded,
    /// an RGB render kept.
    ///
    /// Hand-written on purpose, unlike the embedding and RGB caches (the `lru` crate): the
    /// entries are the scene registry's and the edit store's, which keep their record and state
    /// when their resident goes; the recency is each resident's own `last_used` tick (touched by
    /// requests without a lock); a resident grows after it is loaded (render data, RGB renders,
    /// a cluster index); and the one a request is using is never the victim. A cache crate
    /// would be a second copy of that state to keep in step.
    pub(crate) fn enforce_resident_budget(&self, keep: Option<&Arc<Resident>>) {
        let budget = self.config.resident_budget;
        if budget == 0 {
            return;
        }
        let kept = |r: &Arc<Resident>| keep.is_some_and(|k| Arc::ptr_eq(k, r));
        loop {
            let residents = self.residents();
            let total: usize = residents.iter().map(|r| r.bytes()).sum();
            if total <= budget {
                return;
            }
            let Some(victim) = residents
                .iter()
                .filter(|r| !kept(r))
                .min_by_key(|r| r.last_used())
                .cloned()
            else {
                return;
            };
            // Whichever scene or edit holds it lets it go.
            let mut dropped = None;
            for (id, e) in self.scenes.write().iter_mut() {
                if e.resident.as_ref().is_some_and(|r| Arc::ptr_eq(r, &victim)) {
                    e.resident = None;
                    dropped = Some(format!("scene {id}"));
                }
            }
            if dropped.is_none() {
                for e in self.edits.entries() {
                    if e.loaded().is_some_and(|r| Arc::ptr_eq(&r, &victim)) {
                        e.evict();
                        dropped = Some(format!("edit {}/{}", e.record.scene, e.record.id));
                    }
                }
            }
            let Some(what) = dropped else {
                return; // gone meanwhile (deleted): the next pass counts again
            };
            self.metrics.field_evicted();
            tracing::info!(
                "{what}: field dropped from memory ({} bytes; resident budget {budget} bytes)",
                victim.bytes()
            );
        }
    }

    pub fn field_path(&self, id: &str) -> Result<PathBuf, ServiceError> {
        self.resident(id)?;
        Ok(self
            .backing
            .fetch_field(id, self.ready_attempt(id))?
            .join("field.safetensors"))
    }

    /// Sweeps the shared store for orphans every `every` (the first time at once), removing
    /// those older than `age`, until shutdown.
    pub fn sweep_orphans_every(&self, every: Duration, age: Duration) {
        loop {
            match self.backing.sweep_orphans(age) {
                Ok(swept) => {
                    let m = &self.metrics;
                    m.orphan_objects.inc_by(swept.objects as u64);
                    m.orphan_bytes.inc_by(swept.object_bytes);
                    m.orphan_chunks.inc_by(swept.chunks as u64);
                }
                Err(e) => tracing::warn!("orphan sweep not done: {e}"),
            }
            let next = Instant::now() + every;
            while Instant::now() < next {
                if self.shutdown.load(Ordering::SeqCst) {
                    return;
                }
                std::thread::sleep(Duration::from_millis(200));
            }
        }
    }

    /// The attempt whose field a ready record names: its `attempts` (a ready record's attempt
    /// is the one that wrote it ready, and it never starts another).
    pub(super) fn ready_attempt(&self, id: &str) -> u32 {
        self.scenes.read().get(id).map_or(0, |e| e.record.attempts)
    }
}
