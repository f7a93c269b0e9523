//! The job lifecycle: cancel, start (an attempt of a queued job), progress, the distillation
//! into the store and the outcome written only over the attempt's own running record.

use super::{
    client_message, internal, open_scene, JobError, Resident, Service, ServiceError, StartJob,
};
use crate::backing::BackingError;
use crate::jobs::{JobEnd, JobProgress, JobRunner, JobTicket, LiveProgress};
use crate::preprocessing::PreprocessMode;
use crate::store::{self, JobErrorCode, JobFailure, JobStage, JobState, SceneRecord};
use lightsplat_core::distill::{self, DistillParams};
use lightsplat_core::field::FieldMeta;
use parking_lot::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

impl Service {
    /// Cancels a scene's job: a queued job is canceled at once, a running one at its next
    /// view. The scene stays, `canceled`, until deleted. Canceling a job that is over is a
    /// conflict.
    pub fn cancel(&self, id: &str) -> Result<SceneRecord, ServiceError> {
        let was_waiting = {
            let map = self.scenes.read();
            let e = map
                .get(id)
                .ok_or_else(|| ServiceError::NotFound(format!("no scene {id:?}")))?;
            if e.record.state.is_final() {
                return Err(ServiceError::Conflict(format!(
                    "scene {id} is {}; only a queued or running job can be canceled",
                    e.record.state.name()
                )));
            }
            // A shared queue's worker may be on another machine: the record says canceled at
            // once, and that worker stops when it sees it. The job running here (if any) is
            // told only once the store took the record, so a 503 changes nothing.
            if !self.backing.shared() {
                e.cancel.store(true, Ordering::SeqCst);
            }
            self.backing.unqueue(id) || self.backing.shared()
        };
        if was_waiting {
            self.update(
                id,
                |r| {
                    r.state = JobState::Canceled;
                    r.finished = Some(store::now());
                },
                |e| e.cancel.store(true, Ordering::SeqCst),
            )
            .map_err(|e| match e {
                BackingError::Io(e) => internal("writing scene.json", e),
                e => ServiceError::from(e),
            })?;
            self.metrics.job_finished("canceled", None);
            tracing::info!("scene {id}: queued job canceled");
        } else {
            tracing::info!("scene {id}: cancel requested; the job stops at its next view");
        }
        self.get(id)
    }

    /// Records a job's final state if the scene still exists (a deleted scene stays deleted).
    /// From job attempt `attempt`: only while the record still says that attempt is running
    /// (`Ok(false)` otherwise: a cancel, or a later attempt, wins).
    pub(super) fn finish(
        &self,
        id: &str,
        attempt: Option<u32>,
        state: JobState,
        resident: Option<Arc<Resident>>,
    ) -> Result<bool, BackingError> {
        let is_final = state.is_final();
        let written = self.update_if(
            id,
            |r| {
                attempt
                    .is_none_or(|a| r.attempts == a && matches!(r.state, JobState::Running { .. }))
            },
            |r| {
                r.state = state;
                if is_final {
                    r.finished = Some(store::now());
                }
            },
            |e| {
                e.running_here = None;
                if resident.is_some() {
                    e.resident = resident;
                }
            },
        );
        match &written {
            Ok(_) | Err(BackingError::Conflict) => {}
            Err(err) => tracing::error!("scene {id}: could not write its record: {err}"),
        }
        written
    }

    /// Records a job's failure (from job attempt `attempt`, if it is still the running one).
    pub(super) fn fail_job(&self, id: &str, attempt: Option<u32>, mut error: JobFailure) {
        // The client sees paths inside its upload, not where this server keeps it.
        error.message = client_message(&self.store().input_dir(id), &error.message);
        let _ = self.finish(id, attempt, JobState::Failed { error }, None);
        self.metrics.job_finished("failed", None);
    }

    /// Marks the job started, unless its record says it is over or gone.
    pub(super) fn start_job(&self, id: &str) -> StartJob {
        for _ in 0..3 {
            let (state_final, attempts) = match self.scenes.read().get(id) {
                None => return StartJob::Skip,
                Some(e) => (e.record.state.is_final(), e.record.attempts),
            };
            if state_final {
                return StartJob::Skip; // canceled while waiting (a shared queue keeps its message)
            }
            if self.backing.shared() && attempts >= self.config.max_attempts {
                self.fail_job(
                    id,
                    None,
                    JobFailure::new(
                        JobErrorCode::Internal,
                        format!(
                            "the job was started {attempts} times and never finished (its workers stopped or died); not tried again"
                        ),
                    ),
                );
                return StartJob::Skip;
            }
            let mut started = None;
            let written = self.update(
                id,
                |r| {
                    r.attempts += 1;
                    r.started = Some(store::now());
                    r.state = JobState::Running {
                        stage: JobStage::Loading,
                        views_done: 0,
                        views_total: 0,
                    };
                },
                |e| {
                    *e.live.lock() = LiveProgress::default();
                    e.cancel.store(false, Ordering::SeqCst);
                    e.running_here = Some(e.record.attempts);
                    started = Some(StartJob::Started {
                        params: e.record.params,
                        cancel: e.cancel.clone(),
                        live: e.live.clone(),
                        attempt: e.record.attempts,
                        preprocess: e.record.preprocess,
                    });
                },
            );
            match written {
                Ok(true) => return started.unwrap_or(StartJob::Skip),
                Ok(false) => return StartJob::Skip,
                Err(BackingError::Conflict) => continue, // read again: canceled? deleted?
                Err(BackingError::Io(e)) => {
                    // The local disk: the record is published anyway (as every write).
                    tracing::error!("scene {id}: could not write its record: {e}");
                    return started.unwrap_or(StartJob::Skip);
                }
                Err(e) => {
                    tracing::warn!("scene {id}: cannot start the job now: {e}");
                    return StartJob::Retry;
                }
            }
        }
        StartJob::Retry
    }

    /// Writes a running job's progress into its record (shared backings: other processes read
    /// it there); a conflict means another process changed the record, and the job stops.
    pub(super) fn write_progress(&self, id: &str, live: &Mutex<LiveProgress>, cancel: &AtomicBool) {
        let now = live.lock().clone();
        let written = self.update(
            id,
            |r| {
                if let JobState::Running { .. } = r.state {
                    r.state = JobState::Running {
                        stage: now.stage,
                        views_done: now.views_done,
                        views_total: now.views_total,
                    };
                }
            },
            |_| {},
        );
        match written {
            Ok(_) => {}
            Err(BackingError::Conflict) => cancel.store(true, Ordering::SeqCst),
            Err(e) => tracing::warn!("scene {id}: progress not written: {e}"),
        }
    }

    /// Another worker holds this scene's job now (attempt `attempt` was handed out again).
    pub(super) fn superseded(&self, id: &str, attempt: u32) -> bool {
        self.scenes
            .read()
            .get(id)
            .is_some_and(|e| e.record.attempts != attempt)
    }

    pub(super) fn distill_into_store(
        &self,
        id: &str,
        attempt: u32,
        params: &DistillParams,
        preprocess: PreprocessMode,
        progress: &JobProgress,
    ) -> Result<Arc<Resident>, JobError> {
        let scene_failure = |e: &dyn std::fmt::Display| {
            JobError::Failed(JobFailure::new(JobErrorCode::InvalidScene, e.to_string()))
        };
        let input = self.backing.fetch_input(id).map_err(|e| match e {
            BackingError::Unavailable(m) => JobError::Unavailable(m),
            e => scene_failure(&format!("the scene's input: {e}")),
        })?;
        self.preprocess_input(id, &input, preprocess, progress)?;
        progress.set_stage(JobStage::Loading);
        let source = open_scene(&input).map_err(|e| scene_failure(&client_message(&input, &e)))?;
        let gaussians = source
            .load_gaussians(false)
            .map_err(|e| scene_failure(&client_message(&input, &e)))?;
        progress.live.lock().views_total = source.views.len();
        let (field, report) =
            distill::distill(&source, &gaussians, self.backend.as_ref(), params, progress)?;
        if distill::Progress::canceled(progress) {
            return Err(JobError::Stopped);
        }
        // An empty field would be "ready" and fail every query: a failed job that says why.
        distill::diagnose::require_clusters(&report)?;
        for w in &report.warnings {
            tracing::warn!("scene {id}: {w}");
        }
        progress.set_stage(JobStage::Saving);
        let storage = |e: &dyn std::fmt::Display| {
            JobError::Failed(JobFailure::new(
                JobErrorCode::Storage,
                format!("saving the field: {e}"),
            ))
        };
        let meta = FieldMeta::describe(&source, gaussians.len(), &field, report)
            .map_err(|e| storage(&e))?;
        field
            .save(&self.store().field_dir(id), &meta)
            .map_err(|e| storage(&e))?;
        self.backing
            .commit_field(id, attempt)
            .map_err(|e| match e {
                BackingError::Unavailable(m) => JobError::Unavailable(m),
                e => storage(&e),
            })?;
        std::thread::sleep(self.config.job_save_delay);
        Ok(Arc::new(Resident::new(field, meta)))
    }
}

impl Service {
    /// Runs one job to its end and records how it ended.
    pub(super) fn run_job_to_its_end(&self, ticket: &dyn JobTicket) -> JobEnd {
        let id = ticket.id();
        let started = Instant::now();
        // A shared queue's job can arrive before this process has seen its record.
        if self.backing.shared() && !self.contains(id) {
            match self.backing.load_record(id) {
                Ok(now @ Some(_)) => self.apply_remote(id, now),
                Ok(None) => {
                    tracing::info!("scene {id}: job dropped (the scene was deleted)");
                    return JobEnd::Done;
                }
                Err(e) => {
                    tracing::warn!("scene {id}: job handed back: {e}");
                    std::thread::sleep(Duration::from_secs(1));
                    return JobEnd::Retry;
                }
            }
        }
        let (params, cancel, live, attempt, preprocess) = match self.start_job(id) {
            StartJob::Started {
                params,
                cancel,
                live,
                attempt,
                preprocess,
            } => (params, cancel, live, attempt, preprocess),
            StartJob::Skip => return JobEnd::Done,
            StartJob::Retry => {
                std::thread::sleep(Duration::from_secs(1));
                return JobEnd::Retry;
            }
        };
        tracing::info!(
            "scene {id}: job started (attempt {attempt}, delivery {})",
            ticket.delivery()
        );
        let finished = AtomicBool::new(false);
        let outcome = std::thread::scope(|scope| {
            // Shared: the queue hears that the job is alive, other processes see its progress.
            if self.backing.shared() {
                let (finished, live, cancel) = (&finished, &live, &cancel);
                scope.spawn(move || {
                    let beat = self.config.heartbeat.max(Duration::from_millis(100));
                    let mut next = Instant::now() + beat;
                    while !finished.load(Ordering::SeqCst) {
                        if Instant::now() >= next {
                            ticket.keep_alive();
                            self.write_progress(id, live, cancel);
                            next = Instant::now() + beat;
                        }
                        std::thread::sleep(Duration::from_millis(50));
                    }
                });
            }
            let stop = || cancel.load(Ordering::SeqCst) || self.shutdown.load(Ordering::SeqCst);
            let delay_end = Instant::now() + self.config.job_delay;
            while Instant::now() < delay_end && !stop() {
                std::thread::sleep(Duration::from_millis(20));
            }
            let progress =
                JobProgress::new(id, live.clone(), cancel.clone(), self.shutdown.clone());
            let outcome = if stop() {
                Err(JobError::Stopped)
            } else {
                self.distill_into_store(id, attempt, &params, preprocess, &progress)
            };
            finished.store(true, Ordering::SeqCst);
            outcome
        });
        if self.superseded(id, attempt) {
            tracing::info!(
                "scene {id}: another worker took the job; this attempt ({attempt}) stops"
            );
            return JobEnd::Superseded;
        }
        let canceled = cancel.load(Ordering::SeqCst);
        let exists = self.contains(id);
        let shared = self.backing.shared();
        match outcome {
            Ok(resident) => {
                let state = JobState::Ready {
                    counts: resident.meta.distill.counts.clone(),
                    timings: resident.meta.distill.timings.clone(),
                    resident_bytes: resident.bytes(),
                    warnings: resident.meta.distill.warnings.clone(),
                    calibration: resident.meta.distill.calibration.clone().map(Box::new),
                };
                // Shared: the field is loaded by whoever queries it (from this process's copy
                // here), not kept by the worker.
                let keep = (!shared).then(|| resident.clone());
                match self.finish(id, Some(attempt), state, keep) {
                    Ok(true) => {
                        self.enforce_resident_budget(Some(&resident));
                        let s = started.elapsed().as_secs_f64();
                        self.metrics.job_finished("ready", Some(s));
                        tracing::info!("scene {id}: ready in {s:.2} s");
                    }
                    Ok(false) | Err(BackingError::Conflict) => {
                        // Deleted, canceled or taken meanwhile: the field goes again.
                        if shared {
                            self.backing.discard_field(id, attempt);
                        }
                        if self.superseded(id, attempt) {
                            return JobEnd::Superseded;
                        }
                        tracing::info!(
                            "scene {id}: finished after it was deleted or canceled; field dropped"
                        );
                        self.metrics.job_finished("canceled", None);
                    }
                    Err(_) if shared => return JobEnd::Retry,
                    Err(_) => {}
                }
            }
            Err(JobError::Unavailable(m)) => {
                tracing::warn!("scene {id}: the shared store is unavailable ({m}); the job is handed out again");
                return JobEnd::Retry;
            }
            // A deleted scene's job usually fails on its vanished files; either way it was
            // canceled, not failed.
            Err(_) if canceled && !exists => {
                tracing::info!("scene {id}: job stopped (scene deleted)");
                self.metrics.job_finished("canceled", None);
            }
            Err(JobError::Stopped) if canceled => {
                let _ = self.finish(id, Some(attempt), JobState::Canceled, None);
                tracing::info!("scene {id}: job canceled");
                self.metrics.job_finished("canceled", None);
            }
            Err(JobError::Stopped) => {
                // Shutting down: leave it queued so the next start (or another worker) runs it.
                let _ = self.finish(id, Some(attempt), JobState::Queued, None);
                tracing::info!("scene {id}: job interrupted by shutdown; stays queued");
                return JobEnd::Retry;
            }
            Err(JobError::Failed(error)) => {
                tracing::warn!("scene {id}: job failed: {}", error.message);
                self.fail_job(id, Some(attempt), error);
            }
        }
        JobEnd::Done
    }
}

impl JobRunner for Service {
    fn runner_name(&self) -> String {
        self.backend_name()
    }

    /// Runs one job to its end (called by a worker thread) and records how it ended.
    fn run_job(&self, ticket: &dyn JobTicket) -> JobEnd {
        let end = self.run_job_to_its_end(ticket);
        if end == JobEnd::Done {
            self.backing.job_over(ticket.id());
        }
        end
    }

    fn job_panicked(&self, id: &str, message: String) {
        self.fail_job(
            id,
            None,
            JobFailure::new(
                JobErrorCode::Internal,
                format!("internal error (panic in the job): {message}"),
            ),
        );
    }
}
