//! The distributed mode's [`Backing`]: one NATS JetStream server holds what every api replica
//! and worker shares.
//!
//! ```text
//! KV      <prefix>-records    scene id -> SceneRecord (JSON); revisions make writes conditional
//! KV      <prefix>-edits      <id>.<eid> -> a kept edit's edit.json
//! objects <prefix>-scenes     input/<id>.tar   the checked upload, as a tar of its directory
//!                             field/<id>/<attempt>.tar   field.safetensors + meta.json of
//!                                 the job attempt that wrote the record ready
//!                             edit/<id>/<eid>.tar   a kept edit's directory
//! stream  <prefix>-jobs       work queue on <prefix>.jobs: one message per acknowledged scene,
//!                             taken by the durable pull consumer <prefix>-workers with explicit
//!                             acks (a job whose worker stops sending heartbeats for the ack wait
//!                             is handed to another); see [`queue`] for its count of live work
//! ```
//!
//! Every process keeps a working copy under its `--data` directory: uploads are checked and
//! staged there, jobs read inputs and write fields there, and queries load fields from there,
//! downloading what is missing. Other processes' record changes arrive through a KV watch.
//!
//! async-nats is asynchronous and the service core is not: the backing runs its own small
//! runtime and its synchronous methods wait for it (off the server's async threads through
//! `block_in_place`), each with a deadline after which the store counts as unavailable.

use std::future::Future;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Weak};
use std::time::Duration;

use async_nats::jetstream::{self, consumer::pull, kv, object_store, stream};
use futures_util::StreamExt;

use crate::archive::ArchiveLimits;
use crate::backing::{Backing, BackingError, RecordSink, Revision, Swept};
use crate::jobs::{JobSource, JobTicket};
use crate::store::{SceneRecord, Store};

mod connection;
mod names;
mod queue;

use connection::{unavailable, BLOB_TIMEOUT, PULL_EXPIRES, RECORD_TIMEOUT};
use names::{edit_object, field_object, input_object, legacy_field_object, object_owner};

/// What [`NatsBacking::connect`] needs.
#[derive(Debug, Clone)]
pub struct NatsConfig {
    pub url: String,
    /// Prefix of the stream, bucket and subject names.
    pub prefix: String,
    /// This process's working copy (the `--data` directory).
    pub cache: PathBuf,
    /// Most jobs waiting for a worker before uploads get 429.
    pub queue_capacity: usize,
    /// A running job without a heartbeat for this long is handed to another worker.
    pub ack_wait: Duration,
    /// This process takes jobs (the worker and all roles): it binds the queue's consumer.
    pub takes_jobs: bool,
    /// This process answers queries (the api and all roles): it keeps its working copies of
    /// the scenes; a worker drops a scene's copy once its job is over.
    pub serves_queries: bool,
    /// Limits for unpacking downloaded tars (they are this deployment's own, but a shared
    /// store is read as carefully as an upload).
    pub archive_limits: ArchiveLimits,
}

pub struct NatsBacking {
    store: Store,
    runtime: tokio::runtime::Runtime,
    records: kv::Store,
    edits: kv::Store,
    objects: object_store::ObjectStore,
    jobs_stream: stream::Stream,
    consumer: Option<jetstream::consumer::PullConsumer>,
    /// The workers' durable consumer's name (api replicas read its counts without binding it).
    consumer_name: String,
    /// Job messages [`queue::settle_stale`] removed since start.
    stale_jobs_removed: Arc<AtomicU64>,
    js: jetstream::Context,
    /// `--bucket-prefix`: names the buckets and streams.
    prefix: String,
    client: async_nats::Client,
    subject: String,
    capacity: usize,
    serves_queries: bool,
    limits: ArchiveLimits,
    closed: Arc<AtomicBool>,
    describe: String,
}

impl NatsBacking {
    /// Connects, and creates the stream, buckets and consumer when they do not exist yet (every
    /// process may: the first creates them, the others find them).
    pub fn connect(config: &NatsConfig) -> Result<Arc<NatsBacking>, BackingError> {
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .thread_name("lightsplat-nats")
            .enable_all()
            .build()?;
        let prefix = config.prefix.clone();
        if prefix.is_empty()
            || !prefix
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
        {
            return Err(BackingError::Io(std::io::Error::other(format!(
                "--bucket-prefix {prefix:?}: use letters, digits, '-' and '_' only"
            ))));
        }
        let url = config.url.clone();
        let takes_jobs = config.takes_jobs;
        let ack_wait = config.ack_wait;
        let consumer_name = format!("{prefix}-workers");
        // Reconnects are told to a task that settles the queue (below), once it exists.
        let (reconnected, mut reconnects) = tokio::sync::mpsc::unbounded_channel::<()>();
        let (client, js, records, edits, objects, jobs_stream, consumer) =
            runtime.block_on(async move {
                let client = async_nats::ConnectOptions::new()
                    .event_callback(move |event| {
                        let reconnected = reconnected.clone();
                        async move {
                            if matches!(event, async_nats::Event::Connected) {
                                let _ = reconnected.send(());
                            }
                        }
                    })
                    .name(format!("lightsplat {}", std::process::id()))
                    .connection_timeout(Duration::from_secs(5))
                    // Reconnects forever: NATS restarts are ridden out, writes meanwhile get 503.
                    .max_reconnects(None)
                    // Every 0.5 s at most (the client's default backs off to 4 s): a replica is
                    // writable again within half a second of NATS being back.
                    .reconnect_delay_callback(|attempts| {
                        Duration::from_millis((attempts.saturating_sub(1) as u64 * 100).min(500))
                    })
                    .connect(url.as_str())
                    .await
                    .map_err(|e| unavailable("connecting", e))?;
                let js = jetstream::new(client.clone());
                // The KV buckets' streams made by hand, as async-nats' create_key_value would:
                // that call first reads the account info, whose 2.10 fields 2.9 lacks.
                let open_kv = |bucket: String, description: &'static str| {
                    let js = js.clone();
                    async move {
                        js.get_or_create_stream(stream::Config {
                            name: format!("KV_{bucket}"),
                            description: Some(description.into()),
                            subjects: vec![format!("$KV.{bucket}.>")],
                            max_messages_per_subject: 1,
                            storage: stream::StorageType::File,
                            allow_rollup: true,
                            deny_delete: true,
                            allow_direct: true,
                            discard: stream::DiscardPolicy::New,
                            ..Default::default()
                        })
                        .await
                        .map_err(|e| unavailable(&format!("creating the bucket {bucket}"), e))?;
                        js.get_key_value(bucket.clone())
                            .await
                            .map_err(|e| unavailable(&format!("opening the bucket {bucket}"), e))
                    }
                };
                let records =
                    open_kv(format!("{prefix}-records"), "LightSplat scene records").await?;
                let edits = open_kv(format!("{prefix}-edits"), "LightSplat kept edits").await?;
                let objects = match js.get_object_store(format!("{prefix}-scenes")).await {
                    Ok(o) => o,
                    Err(_) => js
                        .create_object_store(object_store::Config {
                            bucket: format!("{prefix}-scenes"),
                            description: Some("LightSplat scene inputs and fields".into()),
                            storage: stream::StorageType::File,
                            ..Default::default()
                        })
                        .await
                        .map_err(|e| unavailable("creating the scenes object store", e))?,
                };
                let jobs_stream = js
                    .get_or_create_stream(stream::Config {
                        name: format!("{prefix}-jobs"),
                        subjects: vec![format!("{prefix}.jobs")],
                        retention: stream::RetentionPolicy::WorkQueue,
                        storage: stream::StorageType::File,
                        ..Default::default()
                    })
                    .await
                    .map_err(|e| unavailable("creating the job stream", e))?;
                let consumer = if takes_jobs {
                    let name = format!("{prefix}-workers");
                    Some(
                        jobs_stream
                            .get_or_create_consumer(
                                &name,
                                pull::Config {
                                    durable_name: Some(name.clone()),
                                    ack_policy: jetstream::consumer::AckPolicy::Explicit,
                                    ack_wait,
                                    // Attempts are counted in the record (--max-attempts): the
                                    // queue itself never gives up on a job.
                                    max_deliver: -1,
                                    ..Default::default()
                                },
                            )
                            .await
                            .map_err(|e| unavailable("creating the workers' consumer", e))?,
                    )
                } else {
                    None
                };
                Ok::<_, BackingError>((client, js, records, edits, objects, jobs_stream, consumer))
            })?;
        let stale_jobs_removed = Arc::new(AtomicU64::new(0));
        {
            // After a NATS restart its stream may hold jobs the consumer settled before it.
            let stream = jobs_stream.clone();
            let consumer = consumer_name.clone();
            let removed = stale_jobs_removed.clone();
            runtime.spawn(async move {
                while reconnects.recv().await.is_some() {
                    if let Err(e) = queue::settle_stale(stream.clone(), &consumer, &removed).await {
                        tracing::warn!("queue not settled after reconnecting: {e}");
                    }
                }
            });
        }
        let backing = Arc::new(NatsBacking {
            store: Store::open(&config.cache)?,
            runtime,
            records,
            edits,
            objects,
            jobs_stream,
            consumer,
            consumer_name,
            stale_jobs_removed,
            js,
            client,
            prefix: config.prefix.clone(),
            subject: format!("{}.jobs", config.prefix),
            capacity: config.queue_capacity,
            serves_queries: config.serves_queries,
            limits: config.archive_limits,
            closed: Arc::new(AtomicBool::new(false)),
            describe: format!(
                "NATS {} (prefix {}, working copy {})",
                config.url,
                config.prefix,
                config.cache.display()
            ),
        });
        // On start, too: this process may be the first since the crash that left them.
        if let Err(e) = backing.settle_stale_jobs() {
            tracing::warn!("queue not settled on start: {e}");
        }
        Ok(backing)
    }

    /// Runs `fut` on the backing's runtime and waits for it, at most `deadline`.
    /// Runs `fut` on the backing's runtime and waits for it, at most `deadline` (see
    /// [`connection::block`]).
    fn block<T: Send + 'static>(
        &self,
        what: &str,
        deadline: Duration,
        fut: impl Future<Output = Result<T, BackingError>> + Send + 'static,
    ) -> Result<T, BackingError> {
        connection::block(&self.client, self.runtime.handle(), what, deadline, fut)
    }

    /// A record write (see [`connection::block_write`]).
    fn block_write<T: Send + 'static>(
        &self,
        what: &str,
        deadline: Duration,
        fut: impl Future<Output = Result<T, BackingError>> + Send + 'static,
    ) -> Result<T, BackingError> {
        connection::block_write(&self.client, self.runtime.handle(), what, deadline, fut)
    }

    /// Uploads directory `dir` as a tar to object `name`.
    fn put_dir(&self, name: String, dir: &Path) -> Result<(), BackingError> {
        let tar_path = self
            .store
            .staging_dir()
            .join(format!("{}.tar", crate::store::new_id()));
        let packed = (|| -> std::io::Result<()> {
            let file = std::fs::File::create(&tar_path)?;
            let mut builder = tar::Builder::new(std::io::BufWriter::new(file));
            builder.follow_symlinks(false);
            builder.append_dir_all(".", dir)?;
            builder
                .into_inner()?
                .into_inner()
                .map_err(|e| e.into_error())?;
            Ok(())
        })();
        let result = packed.map_err(BackingError::Io).and_then(|_| {
            let objects = self.objects.clone();
            let path = tar_path.clone();
            let what = format!("uploading {name}");
            self.block(&what.clone(), BLOB_TIMEOUT, async move {
                let mut file = tokio::fs::File::open(&path).await?;
                objects
                    .put(name.as_str(), &mut file)
                    .await
                    .map_err(|e| unavailable(&what, e))?;
                Ok(())
            })
        });
        let _ = std::fs::remove_file(&tar_path);
        result
    }

    /// Downloads object `name` (a tar) and unpacks it into `dest`, which must not exist yet;
    /// `Ok(false)` when there is no such object.
    fn get_dir(&self, name: String, dest: &Path) -> Result<bool, BackingError> {
        let tar_path = self
            .store
            .staging_dir()
            .join(format!("{}.tar", crate::store::new_id()));
        let objects = self.objects.clone();
        let path = tar_path.clone();
        let what = format!("downloading {name}");
        let found = self.block(&what.clone(), BLOB_TIMEOUT, async move {
            let mut object = match objects.get(name.as_str()).await {
                Ok(o) => o,
                Err(e) if e.kind() == object_store::GetErrorKind::NotFound => return Ok(false),
                Err(e) => return Err(unavailable(&what, e)),
            };
            let mut file = tokio::fs::File::create(&path).await?;
            tokio::io::copy(&mut object, &mut file)
                .await
                .map_err(|e| unavailable(&what, e))?;
            tokio::io::AsyncWriteExt::flush(&mut file).await?;
            Ok(true)
        });
        let result = found.and_then(|found| {
            if !found {
                return Ok(false);
            }
            // Unpacked beside `dest`, then renamed: a reader never sees half a directory.
            let tmp = self
                .store
                .staging_dir()
                .join(format!("{}.unpack", crate::store::new_id()));
            std::fs::create_dir_all(&tmp)?;
            let unpacked = crate::archive::unpack_within(&tar_path, &tmp, self.limits, None)
                .map_err(|e| BackingError::Io(std::io::Error::other(e.to_string())))
                .and_then(|_| {
                    if let Some(parent) = dest.parent() {
                        std::fs::create_dir_all(parent)?;
                    }
                    match std::fs::rename(&tmp, dest) {
                        Ok(()) => Ok(()),
                        // Another request downloaded it meanwhile.
                        Err(_) if dest.is_dir() => Ok(()),
                        Err(e) => Err(e.into()),
                    }
                });
            let _ = std::fs::remove_dir_all(&tmp);
            unpacked.map(|_| true)
        });
        let _ = std::fs::remove_file(&tar_path);
        result
    }

    /// `dir` when this process has it (`present`), else object `name` downloaded into it.
    fn local_or_downloaded(
        &self,
        name: String,
        dir: PathBuf,
        present: bool,
        what: &str,
    ) -> Result<PathBuf, BackingError> {
        if present || self.get_dir(name.clone(), &dir)? {
            return Ok(dir);
        }
        Err(BackingError::Io(std::io::Error::new(
            std::io::ErrorKind::NotFound,
            format!("the store has no {what} ({name})"),
        )))
    }

    fn decode(entry_value: &[u8], id: &str) -> Option<SceneRecord> {
        // A key names a directory of the working copy: only ids this server makes (hex,
        // `demo`) are taken, whatever else a client of the NATS server may have written.
        if !crate::store::valid_id(id) {
            tracing::warn!("NATS record key {id:?} is not a scene id; skipped");
            return None;
        }
        match serde_json::from_slice::<SceneRecord>(entry_value) {
            Ok(r) if r.id == id => Some(r),
            Ok(r) => {
                tracing::warn!("NATS record {id} holds scene {}; skipped", r.id);
                None
            }
            Err(e) => {
                tracing::warn!("NATS record {id} is unreadable ({e}); skipped");
                None
            }
        }
    }

    /// The revision-checked write: `read` 0 creates.
    fn write(
        &self,
        record: &SceneRecord,
        read: Option<Revision>,
    ) -> Result<Revision, BackingError> {
        let bytes = serde_json::to_vec(record).map_err(std::io::Error::other)?;
        let records = self.records.clone();
        let id = record.id.clone();
        self.block_write("writing a record", RECORD_TIMEOUT, async move {
            let written = match read {
                None => records.create(&id, bytes.into()).await.map_err(|e| {
                    if e.kind() == kv::CreateErrorKind::AlreadyExists {
                        BackingError::Conflict
                    } else {
                        unavailable("creating the record", e)
                    }
                }),
                Some(revision) => records
                    .update(&id, bytes.into(), revision)
                    .await
                    .map_err(|e| {
                        if e.kind() == kv::UpdateErrorKind::WrongLastRevision {
                            BackingError::Conflict
                        } else {
                            unavailable("writing the record", e)
                        }
                    }),
            };
            written
        })
    }
}

impl Backing for NatsBacking {
    fn describe(&self) -> String {
        self.describe.clone()
    }
    fn shared(&self) -> bool {
        true
    }
    fn local(&self) -> &Store {
        &self.store
    }
    fn kind(&self) -> &'static str {
        "nats"
    }
    fn available(&self) -> bool {
        self.client.connection_state() == async_nats::connection::State::Connected
    }

    fn load_records(&self) -> Result<Vec<(SceneRecord, Revision)>, BackingError> {
        let records = self.records.clone();
        let mut out = self.block("reading the records", BLOB_TIMEOUT, async move {
            let mut out = Vec::new();
            for key in keys_with_prefix(&records, "").await? {
                let entry = records
                    .entry(key.as_str())
                    .await
                    .map_err(|e| unavailable("reading a record", e))?;
                if let Some(e) = entry.filter(|e| e.operation == kv::Operation::Put) {
                    if let Some(r) = NatsBacking::decode(&e.value, &key) {
                        out.push((r, e.revision));
                    }
                }
            }
            Ok(out)
        })?;
        out.sort_by(|(a, _), (b, _)| (a.created, &a.id).cmp(&(b.created, &b.id)));
        Ok(out)
    }

    fn load_record(&self, id: &str) -> Result<Option<(SceneRecord, Revision)>, BackingError> {
        let records = self.records.clone();
        let key = id.to_string();
        self.block("reading a record", RECORD_TIMEOUT, async move {
            let entry = records
                .entry(key.as_str())
                .await
                .map_err(|e| unavailable("reading a record", e))?;
            Ok(entry
                .filter(|e| e.operation == kv::Operation::Put)
                .and_then(|e| NatsBacking::decode(&e.value, &key).map(|r| (r, e.revision))))
        })
    }

    fn create_record(&self, record: &SceneRecord) -> Result<Revision, BackingError> {
        self.write(record, None)
    }

    fn save_record(&self, record: &SceneRecord, read: Revision) -> Result<Revision, BackingError> {
        self.write(record, Some(read))
    }

    fn remove_scene(&self, id: &str) -> Result<(), BackingError> {
        let records = self.records.clone();
        let key = id.to_string();
        let attempts = self.block("deleting the scene", RECORD_TIMEOUT, async move {
            // Its attempts name its fields. An attempt that starts after this read writes its
            // record over nothing (the delete below comes first or fails it) and removes its
            // own field when its ready write is refused.
            let attempts = records
                .get(key.as_str())
                .await
                .ok()
                .flatten()
                .and_then(|v| NatsBacking::decode(&v, &key))
                .map_or(0, |r| r.attempts);
            // The record first: once it is gone, no replica serves the scene and a worker's
            // revision-checked write fails.
            records
                .delete(key.as_str())
                .await
                .map_err(|e| unavailable("deleting the record", e))?;
            Ok(attempts)
        })?;
        // The scene is gone now, whatever follows (so the answer is a 204, not a 503 for a
        // change that was made): its objects go on a best effort, and what an outage leaves
        // is the orphan sweeper's.
        let edits = self.edits.clone();
        let objects = self.objects.clone();
        let key = id.to_string();
        let cleaned = self.block("deleting the scene's objects", RECORD_TIMEOUT, async move {
            let mut names = vec![input_object(&key), legacy_field_object(&key)];
            names.extend((1..=attempts).map(|a| field_object(&key, a)));
            for eid in edit_keys(&edits, &key).await? {
                let _ = edits.delete(format!("{key}.{eid}")).await;
                names.push(edit_object(&key, &eid));
            }
            for name in names {
                if let Err(e) = objects.delete(name.as_str()).await {
                    if e.kind() != object_store::DeleteErrorKind::NotFound {
                        tracing::warn!("scene {key}: {name} not deleted from NATS: {e}");
                    }
                }
            }
            Ok(())
        });
        if let Err(e) = cleaned {
            tracing::warn!("scene {id}: objects left for the orphan sweeper: {e}");
        }
        self.forget_local(id);
        Ok(())
    }

    fn forget_local(&self, id: &str) {
        if let Err(e) = self.store.remove(id) {
            tracing::warn!("scene {id}: local copy not removed: {e}");
        }
    }

    fn job_over(&self, id: &str) {
        if !self.serves_queries {
            self.forget_local(id);
        }
    }

    fn commit_input(&self, id: &str, staged: &Path) -> Result<(), BackingError> {
        self.put_dir(input_object(id), staged)?;
        // The local copy, for this process's renders (and a worker here).
        let dir = self.store.scene_dir(id);
        std::fs::create_dir_all(&dir)?;
        std::fs::rename(staged, self.store.input_dir(id))?;
        Ok(())
    }

    fn commit_preprocessed_input(&self, id: &str) -> Result<(), BackingError> {
        self.put_dir(input_object(id), &self.store.input_dir(id))
    }

    fn fetch_input(&self, id: &str) -> Result<PathBuf, BackingError> {
        let dir = self.store.input_dir(id);
        let present = dir.is_dir();
        self.local_or_downloaded(input_object(id), dir, present, "input")
    }

    fn commit_field(&self, id: &str, attempt: u32) -> Result<(), BackingError> {
        self.put_dir(field_object(id, attempt), &self.store.field_dir(id))
    }

    fn fetch_field(&self, id: &str, attempt: u32) -> Result<PathBuf, BackingError> {
        let dir = self.store.field_dir(id);
        if dir.join("meta.json").is_file()
            || self.get_dir(field_object(id, attempt), &dir)?
            // A scene made ready before fields were kept per attempt.
            || self.get_dir(legacy_field_object(id), &dir)?
        {
            return Ok(dir);
        }
        Err(BackingError::Io(std::io::Error::new(
            std::io::ErrorKind::NotFound,
            format!("the store has no field ({})", field_object(id, attempt)),
        )))
    }

    fn discard_field(&self, id: &str, attempt: u32) {
        let objects = self.objects.clone();
        let name = field_object(id, attempt);
        let _ = self.block("deleting a field", RECORD_TIMEOUT, async move {
            let _ = objects.delete(name.as_str()).await;
            Ok(())
        });
        let _ = std::fs::remove_dir_all(self.store.field_dir(id));
    }

    fn sweep_orphans(&self, min_age: Duration) -> Result<Swept, BackingError> {
        // Job messages settled but kept (no age needed: the consumer's word is final).
        if let Err(e) = self.settle_stale_jobs() {
            tracing::warn!("queue not settled: {e}");
        }
        let objects = self.objects.clone();
        let records = self.records.clone();
        let edits = self.edits.clone();
        let js = self.js.clone();
        let bucket = format!("{}-scenes", self.prefix);
        self.block("sweeping orphans", BLOB_TIMEOUT, async move {
            let now = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs() as i64);
            let old_enough = |unix_s: i64| now - unix_s >= min_age.as_secs() as i64;
            let mut swept = Swept::default();
            let mut live_chunks = std::collections::HashSet::new();
            let mut listed = objects
                .list()
                .await
                .map_err(|e| unavailable("listing the objects", e))?;
            let mut infos = Vec::new();
            while let Some(info) = listed.next().await {
                infos.push(info.map_err(|e| unavailable("listing the objects", e))?);
            }
            for info in infos {
                if info.deleted {
                    continue;
                }
                live_chunks.insert(info.nuid.clone());
                let Some((scene, edit)) = object_owner(&info.name) else {
                    continue; // not a name this server writes: not ours to remove
                };
                // An edit's object needs its scene's record and its own.
                let scene_there = records
                    .get(scene.as_str())
                    .await
                    .map_err(|e| unavailable("reading a record", e))?
                    .is_some();
                let has_record = match &edit {
                    None => scene_there,
                    Some(eid) => {
                        scene_there
                            && edits
                                .get(format!("{scene}.{eid}"))
                                .await
                                .map_err(|e| unavailable("reading a record", e))?
                                .is_some()
                    }
                };
                let modified = info.modified.map_or(now, |m| m.unix_timestamp());
                if has_record || !old_enough(modified) {
                    continue;
                }
                match objects.delete(info.name.as_str()).await {
                    Ok(()) => {
                        tracing::info!("orphan object {} removed ({} bytes)", info.name, info.size);
                        swept.objects += 1;
                        swept.object_bytes += info.size as u64;
                    }
                    Err(e) => tracing::warn!("orphan object {} not removed: {e}", info.name),
                }
            }
            // Chunks no object names: an upload that never finished. Their last chunk's time
            // says whether the upload may still be going on.
            let stream = js
                .get_stream(format!("OBJ_{bucket}"))
                .await
                .map_err(|e| unavailable("opening the object stream", e))?;
            let chunk_prefix = format!("$O.{bucket}.C.");
            let mut subjects = stream
                .info_with_subjects(format!("{chunk_prefix}>"))
                .await
                .map_err(|e| unavailable("listing the chunks", e))?;
            let mut orphans = Vec::new();
            while let Some(subject) = subjects.next().await {
                let (subject, count) = subject.map_err(|e| unavailable("listing the chunks", e))?;
                let nuid = subject.strip_prefix(&chunk_prefix).unwrap_or_default();
                if !live_chunks.contains(nuid) {
                    orphans.push((subject, count));
                }
            }
            for (subject, count) in orphans {
                let last = stream.get_last_raw_message_by_subject(&subject).await;
                let Ok(last) = last else { continue };
                if !old_enough(last.time.unix_timestamp()) {
                    continue;
                }
                match stream.purge().filter(subject.clone()).await {
                    Ok(_) => {
                        tracing::info!("orphan upload's chunks {subject} removed ({count} chunks)");
                        swept.chunks += count;
                    }
                    Err(e) => tracing::warn!("orphan chunks {subject} not removed: {e}"),
                }
            }
            Ok(swept)
        })
    }

    fn commit_edit(&self, scene: &str, eid: &str, record: &[u8]) -> Result<(), BackingError> {
        let dir = self.store.scene_dir(scene).join("edits").join(eid);
        self.put_dir(edit_object(scene, eid), &dir)?;
        let edits = self.edits.clone();
        let key = format!("{scene}.{eid}");
        let value = record.to_vec();
        self.block("recording the edit", RECORD_TIMEOUT, async move {
            edits
                .put(key.as_str(), value.into())
                .await
                .map_err(|e| unavailable("recording the edit", e))?;
            Ok(())
        })
    }

    fn shared_edits(&self, scene: &str) -> Result<Option<Vec<Vec<u8>>>, BackingError> {
        let edits = self.edits.clone();
        let scene = scene.to_string();
        self.block("listing the edits", RECORD_TIMEOUT, async move {
            let mut out = Vec::new();
            for eid in edit_keys(&edits, &scene).await? {
                if let Some(v) = edits
                    .get(format!("{scene}.{eid}"))
                    .await
                    .map_err(|e| unavailable("reading an edit", e))?
                {
                    out.push(v.to_vec());
                }
            }
            Ok(Some(out))
        })
    }

    fn fetch_edit(&self, scene: &str, eid: &str) -> Result<bool, BackingError> {
        let edits = self.edits.clone();
        let key = format!("{scene}.{eid}");
        let exists = self.block("reading an edit", RECORD_TIMEOUT, async move {
            Ok(edits
                .get(key)
                .await
                .map_err(|e| unavailable("reading an edit", e))?
                .is_some())
        })?;
        let dir = self.store.scene_dir(scene).join("edits").join(eid);
        if !exists {
            let _ = std::fs::remove_dir_all(&dir);
            return Ok(false);
        }
        if dir.join("edit.json").is_file() {
            return Ok(true);
        }
        self.get_dir(edit_object(scene, eid), &dir)
    }

    fn remove_edit(&self, scene: &str, eid: &str) -> Result<(), BackingError> {
        let edits = self.edits.clone();
        let objects = self.objects.clone();
        let key = format!("{scene}.{eid}");
        let name = edit_object(scene, eid);
        self.block("deleting the edit", RECORD_TIMEOUT, async move {
            edits
                .delete(key)
                .await
                .map_err(|e| unavailable("deleting the edit", e))?;
            let _ = objects.delete(name.as_str()).await;
            Ok(())
        })
    }

    fn enqueue(&self, id: &str, acknowledged: bool) -> Result<(), BackingError> {
        if !acknowledged && self.waiting()? >= self.capacity {
            return Err(BackingError::QueueFull);
        }
        let js = self.js.clone();
        let subject = self.subject.clone();
        let payload = id.to_string();
        self.block("queueing the job", RECORD_TIMEOUT, async move {
            // Published and stored (the ack) before the upload is acknowledged.
            js.publish(subject, payload.into())
                .await
                .map_err(|e| unavailable("queueing the job", e))?
                .await
                .map_err(|e| unavailable("queueing the job", e))?;
            Ok(())
        })
    }

    fn unqueue(&self, _id: &str) -> bool {
        false
    }

    fn waiting(&self) -> Result<usize, BackingError> {
        let stream = self.jobs_stream.clone();
        let consumer = self.consumer_name.clone();
        self.block("reading the queue", Duration::from_secs(2), async move {
            // Waiting and running: the consumer's count, not the stream's (see `queue`).
            Ok(queue::queue_view(stream, &consumer).await?.live)
        })
    }

    fn stale_jobs_removed(&self) -> u64 {
        self.stale_jobs_removed.load(Ordering::Relaxed)
    }

    fn capacity(&self) -> usize {
        self.capacity
    }

    fn jobs(&self) -> &dyn JobSource {
        self
    }

    fn close(&self) {
        self.closed.store(true, Ordering::SeqCst);
    }

    fn watch(&self, sink: Weak<dyn RecordSink>) {
        let records = self.records.clone();
        let closed = self.closed.clone();
        self.runtime.spawn(async move {
            // Rewatched after an error or the end of the stream (a NATS restart): the history
            // of every key comes again, and revisions make repeats harmless.
            while !closed.load(Ordering::SeqCst) {
                match records.watch_with_history(">").await {
                    Ok(mut watch) => {
                        while let Some(entry) = watch.next().await {
                            let Some(sink) = sink.upgrade() else { return };
                            match entry {
                                Ok(e) => {
                                    let change = match e.operation {
                                        kv::Operation::Put => NatsBacking::decode(&e.value, &e.key)
                                            .map(|r| (r, e.revision)),
                                        kv::Operation::Delete | kv::Operation::Purge => None,
                                    };
                                    if e.operation == kv::Operation::Put && change.is_none() {
                                        continue;
                                    }
                                    let key = e.key.clone();
                                    // The sink takes locks and touches the disk.
                                    let _ = tokio::task::spawn_blocking(move || {
                                        sink.record_changed(&key, change)
                                    })
                                    .await;
                                }
                                Err(e) => {
                                    tracing::warn!("NATS record watch: {e}; watching again");
                                    break;
                                }
                            }
                        }
                    }
                    Err(e) => tracing::warn!("NATS record watch not started: {e}; retrying"),
                }
                tokio::time::sleep(Duration::from_secs(1)).await;
            }
        });
    }
}

/// The keys of `bucket` that start with `prefix`, without it.
async fn keys_with_prefix(bucket: &kv::Store, prefix: &str) -> Result<Vec<String>, BackingError> {
    let mut keys = bucket
        .keys()
        .await
        .map_err(|e| unavailable("listing keys", e))?;
    let mut out = Vec::new();
    while let Some(key) = keys.next().await {
        let key = key.map_err(|e| unavailable("listing keys", e))?;
        if let Some(rest) = key.strip_prefix(prefix) {
            out.push(rest.to_string());
        }
    }
    Ok(out)
}

/// The ids of scene `scene`'s kept edits in the edits bucket.
async fn edit_keys(edits: &kv::Store, scene: &str) -> Result<Vec<String>, BackingError> {
    keys_with_prefix(edits, &format!("{scene}.")).await
}

impl NatsBacking {
    /// [`queue::settle_stale`] from a synchronous caller.
    pub(super) fn settle_stale_jobs(&self) -> Result<u64, BackingError> {
        let stream = self.jobs_stream.clone();
        let consumer = self.consumer_name.clone();
        let counted = self.stale_jobs_removed.clone();
        self.block("settling the queue", RECORD_TIMEOUT, async move {
            queue::settle_stale(stream, &consumer, &counted).await
        })
    }
}

impl JobSource for NatsBacking {
    fn next_job(&self) -> Option<Box<dyn JobTicket>> {
        let consumer = self.consumer.clone()?;
        while !self.closed.load(Ordering::SeqCst) {
            let consumer = consumer.clone();
            let fetched = self.block("taking a job", PULL_EXPIRES * 3, async move {
                let mut batch = consumer
                    .fetch()
                    .max_messages(1)
                    .expires(PULL_EXPIRES)
                    .messages()
                    .await
                    .map_err(|e| unavailable("taking a job", e))?;
                match batch.next().await {
                    Some(Ok(m)) => Ok(Some(m)),
                    Some(Err(e)) => Err(unavailable("taking a job", e)),
                    None => Ok(None),
                }
            });
            match fetched {
                Ok(Some(message)) => {
                    let delivery = message
                        .info()
                        .map(|i| i.delivered.clamp(1, u32::MAX as i64) as u32)
                        .unwrap_or(1);
                    let id = String::from_utf8_lossy(&message.payload).into_owned();
                    if !crate::store::valid_id(&id) {
                        tracing::warn!("job message {id:?} names no scene; dropped");
                        queue::NatsTicket {
                            id,
                            delivery,
                            message,
                            handle: self.runtime.handle().clone(),
                        }
                        .ack(jetstream::AckKind::Term);
                        continue;
                    }
                    return Some(Box::new(queue::NatsTicket {
                        id,
                        delivery,
                        message,
                        handle: self.runtime.handle().clone(),
                    }));
                }
                Ok(None) => {}
                Err(e) => {
                    tracing::warn!("{e}; trying again");
                    std::thread::sleep(Duration::from_secs(1));
                }
            }
        }
        None
    }
}
