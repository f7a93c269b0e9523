//! Waiting on NATS from synchronous code: deadlines, and what a lost connection means for a
//! request in flight (a read fails at once; a record write waits for its answer).

use std::future::Future;
use std::time::Duration;

use crate::backing::BackingError;

/// Deadline of a record operation (KV get, put, delete; stream info).
pub(super) const RECORD_TIMEOUT: Duration = Duration::from_secs(10);
/// How often a request in flight looks at the connection (it fails once that is down).
pub(super) const CONNECTION_POLL: Duration = Duration::from_millis(50);
/// Deadline of moving an input or a field (object store put or get).
pub(super) const BLOB_TIMEOUT: Duration = Duration::from_secs(600);
/// How long one pull of the job queue waits for a message before asking again.
pub(super) const PULL_EXPIRES: Duration = Duration::from_secs(2);

/// Runs `fut` on `runtime` and waits for it from this (synchronous) thread, at most
/// `deadline`; on one of the server's async threads, its runtime is told that the thread blocks.
pub(super) fn wait_for<T: Send + 'static>(
    runtime: &tokio::runtime::Handle,
    what: &str,
    deadline: Duration,
    fut: impl Future<Output = Result<T, BackingError>> + Send + 'static,
) -> Result<T, BackingError> {
    let (tx, rx) = std::sync::mpsc::channel();
    let task = runtime.spawn(async move {
        let _ = tx.send(fut.await);
    });
    let wait = || rx.recv_timeout(deadline);
    let on_async_thread = tokio::runtime::Handle::try_current()
        .is_ok_and(|h| h.runtime_flavor() == tokio::runtime::RuntimeFlavor::MultiThread);
    let got = if on_async_thread {
        tokio::task::block_in_place(wait)
    } else {
        wait()
    };
    got.unwrap_or_else(|_| {
        task.abort();
        Err(BackingError::Unavailable(format!(
            "{what}: no answer from NATS within {} s",
            deadline.as_secs()
        )))
    })
}

pub(super) fn unavailable(what: &str, e: impl std::fmt::Display) -> BackingError {
    BackingError::Unavailable(format!("{what}: {e}"))
}

/// Disconnected (NATS down or restarting): refused at once, before anything is sent, rather
/// than at the deadline; the client reconnects by itself.
fn refuse_while_disconnected(client: &async_nats::Client, what: &str) -> Result<(), BackingError> {
    match client.connection_state() {
        async_nats::connection::State::Connected => Ok(()),
        state => Err(BackingError::Unavailable(format!(
            "{what}: not connected to NATS ({state})"
        ))),
    }
}

/// Runs `fut` on `runtime` and waits for it, at most `deadline`. Refused at once while
/// disconnected (NATS down or restarting; the client reconnects by itself), and a request in
/// flight fails as soon as the client sees the connection drop, not at its deadline.
pub(super) fn block<T: Send + 'static>(
    client: &async_nats::Client,
    runtime: &tokio::runtime::Handle,
    what: &str,
    deadline: Duration,
    fut: impl Future<Output = Result<T, BackingError>> + Send + 'static,
) -> Result<T, BackingError> {
    refuse_while_disconnected(client, what)?;
    // A request in flight when the connection drops would wait for its deadline (10 s for
    // a record, minutes for an object): it fails as soon as the client knows instead.
    let client = client.clone();
    let lost = format!("{what}: the connection to NATS was lost");
    let guarded = async move {
        let dropped = async {
            loop {
                tokio::time::sleep(CONNECTION_POLL).await;
                let state = client.connection_state();
                if state != async_nats::connection::State::Connected {
                    return state;
                }
            }
        };
        tokio::select! {
            done = fut => done,
            state = dropped => Err(BackingError::Unavailable(format!("{lost} ({state})"))),
        }
    };
    wait_for(runtime, what, deadline, guarded)
}

/// [`block`] for a record write: refused at once while disconnected (nothing is sent, nothing
/// changes), but once sent it is not abandoned when the connection drops, since the client
/// resends it on reconnecting and the store may still apply it. It waits for the store's
/// answer until `deadline`; past that the outcome is unknown and is reported as such, never
/// as "unavailable".
pub(super) fn block_write<T: Send + 'static>(
    client: &async_nats::Client,
    runtime: &tokio::runtime::Handle,
    what: &str,
    deadline: Duration,
    fut: impl Future<Output = Result<T, BackingError>> + Send + 'static,
) -> Result<T, BackingError> {
    refuse_while_disconnected(client, what)?;
    let client = client.clone();
    let label = what.to_string();
    let watched = async move {
        let result = fut.await;
        match result {
            // Failed while the connection was down: sent or not, the store may apply it.
            Err(BackingError::Unavailable(m))
                if client.connection_state() != async_nats::connection::State::Connected =>
            {
                Err(BackingError::OutcomeUnknown(format!(
                    "{label}: the connection to NATS was lost before the store answered ({m}); \
                     the change may still be applied: read it again"
                )))
            }
            r => r,
        }
    };
    wait_for(runtime, what, deadline, watched).map_err(|e| match e {
        BackingError::Unavailable(m) => BackingError::OutcomeUnknown(format!(
            "{m}; the change may still be applied: read it again"
        )),
        e => e,
    })
}
