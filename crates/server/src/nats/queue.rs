//! The job queue on JetStream: tickets for the jobs a worker takes, and the queue's true
//! count of live work.
//!
//! A work-queue stream drops a message once its consumer acknowledges it, but nats-server 2.9
//! can keep a message the consumer has already settled (an ack lost in a crash; fixed upstream
//! in nats-io/nats-server#5227): the stream still counts it while the consumer will never
//! deliver it again. The queue's waiting count is therefore read from the consumer (undelivered
//! plus awaiting an ack), and [`settle_stale`] removes such messages on start, after every
//! reconnect and on each orphan sweep.

use async_nats::jetstream::{self, context::ConsumerInfoErrorKind, stream};

use super::connection::{unavailable, wait_for, RECORD_TIMEOUT};
use crate::backing::BackingError;
use crate::jobs::JobTicket;

/// What the queue holds, as its workers' consumer sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct QueueView {
    /// Jobs not yet delivered or delivered and not yet acknowledged: live work.
    pub live: usize,
    /// Every stream message at or below this sequence is settled (0: none known to be).
    pub settled_through: u64,
}

/// The queue's view from consumer `consumer` of `stream`; before any worker made the consumer,
/// every message in the stream is live.
pub(super) async fn queue_view(
    mut stream: stream::Stream,
    consumer: &str,
) -> Result<QueueView, BackingError> {
    match stream.consumer_info(consumer).await {
        Ok(info) => Ok(QueueView {
            live: (info.num_pending as usize).saturating_add(info.num_ack_pending),
            // With nothing awaiting an ack, everything delivered is settled; otherwise only
            // what lies below the ack floor (a message handed back with a nak stays pending).
            settled_through: if info.num_ack_pending == 0 {
                info.delivered.stream_sequence
            } else {
                info.ack_floor.stream_sequence
            },
        }),
        Err(e) if e.kind() == ConsumerInfoErrorKind::NotFound => {
            let info = stream
                .info()
                .await
                .map_err(|e| unavailable("reading the queue", e))?;
            Ok(QueueView {
                live: info.state.messages as usize,
                settled_through: 0,
            })
        }
        Err(e) => Err(unavailable("reading the queue", e)),
    }
}

/// Most settled messages one pass removes (each is two requests).
const SETTLE_AT_MOST: u64 = 10_000;

/// Removes the messages the consumer has settled but the stream still holds; returns how many.
/// One by one, oldest first: a purge would be one request, but nats-server 2.9 resets the
/// consumer's redelivery state on a purge even when it removes nothing (a job whose worker
/// died was then never handed out again). Safe while workers run: the settled point only moves
/// up, and new jobs get higher sequences. Nothing is sent when nothing is stale (the usual
/// case: a work queue drops what its consumer acknowledges).
/// Each removal is added to `counted` as it happens (two passes may run at once: on connect
/// and on the first connected event).
pub(super) async fn settle_stale(
    stream: stream::Stream,
    consumer: &str,
    counted: &std::sync::atomic::AtomicU64,
) -> Result<u64, BackingError> {
    let view = queue_view(stream.clone(), consumer).await?;
    let mut removed = 0;
    let mut failed_at = None;
    while removed < SETTLE_AT_MOST {
        let state = stream
            .clone()
            .info()
            .await
            .map_err(|e| unavailable("reading the queue", e))?
            .state
            .clone();
        if state.messages == 0 || state.first_sequence > view.settled_through {
            break;
        }
        // Another process settling at the same time may have taken it first: read again, and
        // fail only when the same message will not go.
        match stream.delete_message(state.first_sequence).await {
            Ok(_) => {
                removed += 1;
                counted.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
            Err(_) if failed_at != Some(state.first_sequence) => {
                failed_at = Some(state.first_sequence);
            }
            Err(e) => return Err(unavailable("removing a settled job message", e)),
        }
    }
    if removed > 0 {
        tracing::warn!(
            "{removed} job message(s) the queue had already settled were still stored; removed"
        );
    }
    Ok(removed)
}

/// A job taken from the JetStream queue: acknowledged when over, handed back on shutdown,
/// kept alive by heartbeats while it runs.
pub(super) struct NatsTicket {
    pub(super) id: String,
    pub(super) delivery: u32,
    pub(super) message: jetstream::Message,
    pub(super) handle: tokio::runtime::Handle,
}

impl NatsTicket {
    pub(super) fn ack(&self, kind: jetstream::AckKind) {
        let message = self.message.clone();
        let sent = wait_for(&self.handle, "acknowledging", RECORD_TIMEOUT, async move {
            message
                .ack_with(kind)
                .await
                .map_err(|e| unavailable("acknowledging", e))
        });
        if let Err(e) = sent {
            tracing::warn!("job {}: acknowledgement not sent: {e}", self.id);
        }
    }
}

impl JobTicket for NatsTicket {
    fn id(&self) -> &str {
        &self.id
    }
    fn delivery(&self) -> u32 {
        self.delivery
    }
    fn keep_alive(&self) {
        self.ack(jetstream::AckKind::Progress);
    }
    fn done(self: Box<Self>) {
        self.ack(jetstream::AckKind::Ack);
    }
    fn retry(self: Box<Self>) {
        self.ack(jetstream::AckKind::Nak(None));
    }
}
