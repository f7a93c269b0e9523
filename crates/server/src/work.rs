//! The one budget for whole-scene work: edits, exports, segmentations, renders, overlay PNGs and
//! `.splat` conversions each read or write a whole scene, seconds and hundreds of MB on a large
//! one. A few run at once ([`WORK_AT_ONCE`]), a few more wait ([`WORK_PENDING_MAX`]), the rest
//! are refused at once (429 `busy`, Retry-After).
//!
//! A place is held by the work itself, not by the request: it is given back when the work
//! returns on its blocking thread, so a client that hangs up (or a request timeout) cannot
//! free its place while the work goes on. Instead the work is called off: its [`Cancel`] is
//! raised when the request's future is dropped, and the work stops at its next checkpoint
//! and removes what it wrote.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use tokio::sync::{OwnedSemaphorePermit, Semaphore};

use lightsplat_core::cancel::Cancel;

use crate::error::ApiError;

/// How many whole-scene requests run at once.
pub const WORK_AT_ONCE: usize = 2;
/// How many may run or wait; beyond, a 429 `busy`.
pub const WORK_PENDING_MAX: usize = 16;
/// Retry-After of a `busy` answer.
pub const BUSY_RETRY_AFTER_S: u64 = 5;

/// Bounds the whole-scene work: `at_once` run, up to `max_pending` run or wait.
pub struct WorkGate {
    running: Arc<Semaphore>,
    pending: Arc<AtomicUsize>,
    max_pending: usize,
    at_once: usize,
}

/// A place among the whole-scene work, given back on drop.
pub struct WorkPermit {
    _permit: OwnedSemaphorePermit,
    _pending: PendingSlot,
}

struct PendingSlot(Arc<AtomicUsize>);

impl Drop for PendingSlot {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

/// Raises the work's cancel when the request's future is dropped before the work returned.
struct CancelOnDrop(Cancel);

impl Drop for CancelOnDrop {
    fn drop(&mut self) {
        self.0.cancel();
    }
}

impl WorkGate {
    pub fn new(at_once: usize, max_pending: usize) -> WorkGate {
        WorkGate {
            running: Arc::new(Semaphore::new(at_once)),
            pending: Default::default(),
            max_pending,
            at_once,
        }
    }

    /// Waits for a turn, or refuses at once when `max_pending` already run or wait.
    pub async fn enter(&self) -> Result<WorkPermit, ApiError> {
        let before = self.pending.fetch_add(1, Ordering::SeqCst);
        let slot = PendingSlot(self.pending.clone());
        if before >= self.max_pending {
            return Err(ApiError::Busy {
                waiting: before,
                retry_after_s: BUSY_RETRY_AFTER_S,
            });
        }
        let permit = self
            .running
            .clone()
            .acquire_owned()
            .await
            .map_err(|_| ApiError::ShuttingDown)?;
        Ok(WorkPermit {
            _permit: permit,
            _pending: slot,
        })
    }

    /// Runs `work` on a blocking thread under a place held until `work` returns. Dropping the
    /// returned future (the client hung up, the request timed out) raises the [`Cancel`]
    /// `work` is given; it still holds its place until it notices and returns.
    pub async fn run<T: Send + 'static>(
        &self,
        work: impl FnOnce(&Cancel) -> Result<T, ApiError> + Send + 'static,
    ) -> Result<T, ApiError> {
        let permit = self.enter().await?;
        let cancel = Cancel::new();
        let _call_off = CancelOnDrop(cancel.clone());
        tokio::task::spawn_blocking(move || {
            let _place = permit;
            work(&cancel)
        })
        .await
        .map_err(|e| ApiError::Internal(format!("request task failed: {e}")))?
    }

    /// Whole-scene work running now (for /metrics).
    pub fn running(&self) -> usize {
        self.at_once - self.running.available_permits()
    }

    /// Whole-scene requests running or waiting (for /metrics).
    pub fn pending(&self) -> usize {
        self.pending.load(Ordering::SeqCst)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    fn runtime() -> tokio::runtime::Runtime {
        tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .expect("runtime")
    }

    #[test]
    fn the_gate_runs_a_few_queues_some_and_refuses_the_rest() {
        runtime().block_on(async {
            let gate = Arc::new(WorkGate::new(2, 4));
            let a = gate.enter().await.expect("first runs");
            let _b = gate.enter().await.expect("second runs");
            // Two more wait (pending 3 and 4 of 4) ...
            let waiting: Vec<_> = (0..2)
                .map(|_| {
                    let g = gate.clone();
                    tokio::spawn(async move { g.enter().await.map(|_| ()) })
                })
                .collect();
            tokio::time::sleep(Duration::from_millis(50)).await;
            // ... and the fifth is refused at once, with a Retry-After.
            match gate.enter().await {
                Err(ApiError::Busy {
                    waiting,
                    retry_after_s,
                }) => {
                    assert_eq!(waiting, 4);
                    assert!(retry_after_s > 0);
                }
                Err(e) => panic!("expected busy, got {e}"),
                Ok(_) => panic!("expected busy, got a permit"),
            }
            // A finished request lets a waiting one run; the waiters complete.
            drop(a);
            for w in waiting {
                w.await.expect("task").expect("a waiting request runs");
            }
            assert!(gate.enter().await.is_ok(), "room again once they are done");
        });
    }

    /// The finding this module answers: an abandoned request gave its place back while its
    /// work went on, so any number of whole-scene jobs ran at once. Now the place is the
    /// work's until it returns, and the dropped request calls the work off.
    #[test]
    fn an_abandoned_request_keeps_its_place_until_the_work_stops_and_calls_it_off() {
        runtime().block_on(async {
            let gate = Arc::new(WorkGate::new(1, 4));
            let (saw_cancel_tx, saw_cancel_rx) = std::sync::mpsc::channel();
            let g = gate.clone();
            let request = tokio::spawn(async move {
                g.run(move |cancel| {
                    // Work with checkpoints: runs until called off (or 10 s).
                    for _ in 0..1000 {
                        if cancel.is_canceled() {
                            let _ = saw_cancel_tx.send(());
                            return Err(ApiError::Timeout("called off".into()));
                        }
                        std::thread::sleep(Duration::from_millis(10));
                    }
                    Ok(())
                })
                .await
            });
            tokio::time::sleep(Duration::from_millis(100)).await;
            assert_eq!(gate.running(), 1);
            // The client hangs up: its future is dropped.
            request.abort();
            let _ = request.await;
            // The work noticed at its next checkpoint ...
            tokio::task::spawn_blocking(move || {
                saw_cancel_rx
                    .recv_timeout(Duration::from_secs(5))
                    .expect("the work was called off")
            })
            .await
            .expect("join");
            // ... and only then gives its place back.
            let deadline = std::time::Instant::now() + Duration::from_secs(5);
            while gate.running() != 0 {
                assert!(
                    std::time::Instant::now() < deadline,
                    "place never given back"
                );
                tokio::time::sleep(Duration::from_millis(5)).await;
            }
            assert_eq!(gate.pending(), 0);
        });
    }

    #[test]
    fn while_abandoned_work_still_runs_its_place_is_not_free() {
        runtime().block_on(async {
            let gate = Arc::new(WorkGate::new(1, 1));
            let g = gate.clone();
            // Work without checkpoints, 300 ms.
            let request = tokio::spawn(async move {
                g.run(|_| {
                    std::thread::sleep(Duration::from_millis(300));
                    Ok(())
                })
                .await
            });
            tokio::time::sleep(Duration::from_millis(50)).await;
            request.abort();
            let _ = request.await;
            // The abandoned work still runs: a new request is refused (one place, no room
            // to wait), not run beside it.
            assert!(matches!(gate.enter().await, Err(ApiError::Busy { .. })));
            tokio::time::sleep(Duration::from_millis(400)).await;
            assert!(gate.enter().await.is_ok());
        });
    }
}
