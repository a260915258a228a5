//! The recorder: Zenoh subscriptions → validation → bounded queue → one
//! writer thread → scene files; control and status over Zenoh queryables.

use crate::config::{OverflowPolicy, RecorderConfig};
use crate::ingest::{ingest, ingest_ros2, Encoding, Incoming, IngestSettings};
use crate::logging::Verdict;
use crate::queue::{ByteQueue, Pushed};
use crate::recover;
use crate::ros2::{Ros2Channel, Ros2Style};
use crate::status::{QueueStatus, SceneStatus, Status};
use crate::writer::{next_part, FileOptions, SceneFile, WriteError};
use bytes::Bytes;
use donkit_schemas::image::{frame_hash_compressed, frame_hash_raw, RawImageView};
use donkit_schemas::meta::{SceneId, SceneKind, SceneRecord, SceneRole};
use donkit_schemas::msg::{self, MessageKind};
use donkit_schemas::topics;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use thiserror::Error;
use zenoh::Wait;

/// The recorder could not start or act.
#[derive(Debug, Error)]
pub enum RecorderError {
    /// Zenoh session or declaration failed.
    #[error("zenoh: {what}: {reason}")]
    Zenoh {
        /// What was being done.
        what: String,
        /// Zenoh's message.
        reason: String,
    },
    /// Recovering a file left by a crash failed.
    #[error("recovering {path}: {source}")]
    Recover {
        /// The file.
        path: std::path::PathBuf,
        /// The error.
        source: recover::RecoverError,
    },
    /// A bad scene request.
    #[error("scene request: {reason}")]
    BadRequest {
        /// What is wrong.
        reason: String,
    },
    /// The writer thread is gone.
    #[error("the writer thread stopped: {reason}")]
    WriterGone {
        /// Why.
        reason: String,
    },
    /// The live view is on in the settings, but this build has no server.
    #[error("the live view (`--live` / `[live] enabled`) needs a recorder built with the `live` feature: cargo install --path recorder --features live")]
    LiveUnavailable,
    /// The live view did not start.
    #[cfg(feature = "live")]
    #[error(transparent)]
    Live(#[from] crate::live::server::LiveError),
}

/// Start recording a scene.
#[derive(Debug, Clone, PartialEq, Eq, serde::Deserialize, serde::Serialize)]
pub struct SceneRequest {
    /// Scene id (sanitised to `[A-Za-z0-9_-]{1,64}` before it becomes a file name).
    pub id: String,
    /// `sequence` or `stills`.
    pub kind: SceneKind,
    /// `fold` (default), `invariance:<twist|zoom|tilt>`, `novel`, `holdout`.
    #[serde(default)]
    pub role: Option<String>,
    /// Extra keys for the scene record.
    #[serde(default)]
    pub extra: BTreeMap<String, String>,
}

impl SceneRequest {
    /// A request with role `fold` and no extra keys.
    #[must_use]
    pub fn new(id: &str, kind: SceneKind) -> Self {
        Self { id: id.to_owned(), kind, role: None, extra: BTreeMap::new() }
    }

    fn record(&self) -> Result<SceneRecord, RecorderError> {
        let id = SceneId::sanitize(&self.id).map_err(|e| RecorderError::BadRequest { reason: e.to_string() })?;
        let role = match &self.role {
            None => SceneRole::Fold,
            Some(r) => SceneRole::parse(r).ok_or_else(|| RecorderError::BadRequest {
                reason: format!("role `{r}` is not fold, invariance:<twist|zoom|tilt>, novel or holdout"),
            })?,
        };
        let mut rec = SceneRecord::new(id, self.kind);
        rec.role = role;
        rec.extra.clone_from(&self.extra);
        if rec.id.as_str() != self.id {
            rec.extra.insert("requested_id".into(), self.id.clone());
        }
        Ok(rec)
    }
}

enum Control {
    Start(SceneRecord),
    Stop,
    Flush(std::sync::mpsc::Sender<()>),
}

enum Item {
    Msg(Incoming),
    Control(Control),
}

struct Shared {
    cfg: RecorderConfig,
    queue: ByteQueue<Item>,
    status: Mutex<Status>,
    ingest: IngestSettings,
    /// Rejections, drops, gaps: a handful of lines per topic and reason.
    log_limit: crate::logging::RateLimiter,
    /// The live view's tap, when it is on.
    live: Option<Arc<crate::live::Tap>>,
}

impl Shared {
    fn status(&self) -> std::sync::MutexGuard<'_, Status> {
        self.status.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn snapshot(&self) -> Status {
        let mut s = self.status().clone();
        let (items, bytes, peak) = self.queue.depth();
        s.queue = QueueStatus { items, bytes, peak_bytes: peak, capacity_bytes: self.cfg.queue_bytes };
        s.live = self.live.as_ref().map(|t| t.status());
        s
    }

    fn on_sample(&self, key: &str, encoding: &str, payload: Bytes, attachment: Option<&[u8]>) {
        let now = now_ns();
        let res = ingest(&self.ingest, key, encoding, payload, attachment, now);
        let topic = || topics::topic_from_key(&self.ingest.prefix, key).unwrap_or_else(|_| key.to_owned());
        self.accept(res, &topic, now);
    }

    fn on_ros2_sample(&self, topic: &str, channel: &Arc<Ros2Channel>, payload: Bytes, attachment: Option<&[u8]>) {
        let now = now_ns();
        let res = ingest_ros2(&self.ingest, topic, channel, payload, attachment, now);
        self.accept(res, &|| topic.to_owned(), now);
    }

    /// Queue a validated message, or count and (rate-limited) log its rejection.
    fn accept(&self, res: Result<Incoming, crate::ingest::Rejection>, rejected_topic: &dyn Fn() -> String, now: u64) {
        match res {
            Ok(m) => {
                if let Some(tap) = &self.live {
                    tap.offer(&m, now);
                }
                let topic = m.topic.clone();
                let size = m.size();
                self.status().topic(&topic).received += 1;
                if self.queue.push(Item::Msg(m), size, self.cfg.overflow) == Pushed::Dropped {
                    self.status().topic(&topic).dropped += 1;
                    if let Verdict::Log { suppressed } = self.log_limit.check(&topic, "dropped", now) {
                        tracing::warn!(topic, bytes = size, suppressed, "queue full: message dropped");
                    }
                }
            }
            Err(rej) => {
                let topic = rejected_topic();
                {
                    let mut st = self.status();
                    let t = st.topic(&topic);
                    t.received += 1;
                    *t.rejected.entry(rej.label().to_owned()).or_default() += 1;
                }
                if let Verdict::Log { suppressed } = self.log_limit.check(&topic, rej.label(), now) {
                    tracing::warn!(topic, reason = %rej, suppressed, "message rejected");
                }
            }
        }
    }
}

/// A Zenoh payload that is one contiguous buffer, shared without a copy.
struct ZOwner(zenoh::bytes::ZBytes);

impl AsRef<[u8]> for ZOwner {
    fn as_ref(&self) -> &[u8] {
        self.0.slices().next().unwrap_or(&[])
    }
}

/// The payload as `Bytes`: zero-copy when Zenoh delivered one contiguous
/// buffer (the usual case for a sample from one peer), copied otherwise.
fn payload_bytes(z: zenoh::bytes::ZBytes) -> Bytes {
    if z.slices().count() == 1 {
        Bytes::from_owner(ZOwner(z))
    } else {
        Bytes::from(z.to_bytes().into_owned())
    }
}

/// Nanoseconds since the Unix epoch, now.
#[must_use]
pub fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}

/// A running recorder.
pub struct Recorder {
    shared: Arc<Shared>,
    session: zenoh::Session,
    subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    queryables: Vec<zenoh::query::Queryable<()>>,
    writer: Option<JoinHandle<()>>,
    status_thread: Option<JoinHandle<()>>,
    stop_status: Arc<AtomicBool>,
    ros2: Option<Ros2Runtime>,
    #[cfg(feature = "live")]
    live: Option<crate::live::server::LiveServer>,
}

impl Recorder {
    /// Recover unfinished files in the output directory, open the Zenoh
    /// session, subscribe, and start the writer.
    pub fn start(cfg: RecorderConfig, zenoh_config: zenoh::Config) -> Result<Self, RecorderError> {
        let mut status = Status { name: cfg.name.clone(), state: "idle".into(), ..Status::default() };
        for part in recover::unfinished_files(&cfg.output_dir) {
            let r = recover::recover(&part, cfg.compression.to_mcap())
                .map_err(|source| RecorderError::Recover { path: part.clone(), source })?;
            tracing::info!(file = %r.path.display(), messages = r.messages, tail = ?r.tail, "recovered a file left unfinished");
            status.recovered.push(r.path.display().to_string());
        }
        if cfg.live.enabled && !cfg!(feature = "live") {
            return Err(RecorderError::LiveUnavailable);
        }
        let live = cfg.live.enabled.then(|| Arc::new(crate::live::Tap::new(cfg.live.clone())));
        let shared = Arc::new(Shared {
            queue: ByteQueue::new(cfg.queue_bytes, cfg.small_reserve_bytes, cfg.small_message_bytes),
            status: Mutex::new(status),
            ingest: IngestSettings {
                prefix: cfg.prefix.clone(),
                clock_offset_ns: cfg.clock_offset_ns.clone(),
                max_future_ns: cfg.max_future_s.saturating_mul(1_000_000_000),
            },
            log_limit: crate::logging::RateLimiter::new(10_000_000_000),
            live,
            cfg,
        });
        #[cfg(feature = "live")]
        let live = match &shared.live {
            Some(tap) => {
                let weak = Arc::downgrade(&shared);
                let status: crate::live::server::StatusFn = Arc::new(move || {
                    weak.upgrade().and_then(|sh| serde_json::to_value(sh.snapshot()).ok()).unwrap_or_default()
                });
                Some(crate::live::server::LiveServer::start(Arc::clone(tap), &shared.cfg.name, status)?)
            }
            None => None,
        };
        let writer = {
            let sh = Arc::clone(&shared);
            std::thread::Builder::new()
                .name("recorder-writer".into())
                .spawn(move || writer_loop(&sh))
                .map_err(|e| RecorderError::WriterGone { reason: e.to_string() })?
        };
        let zerr = |what: &str, e: zenoh::Error| RecorderError::Zenoh { what: what.into(), reason: e.to_string() };
        let session = zenoh::open(zenoh_config).wait().map_err(|e| zerr("open session", e))?;
        let mut subscribers = Vec::new();
        for ke in shared.cfg.subscriptions() {
            let sh = Arc::clone(&shared);
            let sub = session
                .declare_subscriber(&ke)
                .callback(move |sample: zenoh::sample::Sample| {
                    let f = zenoh::sample::SampleFields::from(sample);
                    let att = f.attachment.as_ref().map(|a| a.to_bytes().into_owned());
                    let encoding = f.encoding.to_string();
                    sh.on_sample(f.key_expr.as_str(), &encoding, payload_bytes(f.payload), att.as_deref());
                })
                .wait()
                .map_err(|e| zerr(&format!("subscribe {ke}"), e))?;
            subscribers.push(sub);
        }
        let mut queryables = Vec::new();
        let control_key = topics::recorder_control_key(&shared.cfg.prefix, &shared.cfg.name);
        {
            let sh = Arc::clone(&shared);
            let q = session
                .declare_queryable(&control_key)
                .callback(move |query: zenoh::query::Query| {
                    let body = query.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
                    let reply = handle_control(&sh, &body);
                    let _ =
                        query.reply(query.key_expr().clone(), reply.to_string()).encoding("application/json").wait();
                })
                .wait()
                .map_err(|e| zerr(&format!("queryable {control_key}"), e))?;
            queryables.push(q);
        }
        let status_key = topics::recorder_status_key(&shared.cfg.prefix, &shared.cfg.name);
        {
            let sh = Arc::clone(&shared);
            let q = session
                .declare_queryable(&status_key)
                .callback(move |query: zenoh::query::Query| {
                    let s = serde_json::to_string(&sh.snapshot()).unwrap_or_default();
                    let _ = query.reply(query.key_expr().clone(), s).encoding("application/json").wait();
                })
                .wait()
                .map_err(|e| zerr(&format!("queryable {status_key}"), e))?;
            queryables.push(q);
        }
        let stop_status = Arc::new(AtomicBool::new(false));
        let status_thread = if shared.cfg.status_interval_ms > 0 {
            let sh = Arc::clone(&shared);
            let stop = Arc::clone(&stop_status);
            let publisher = session
                .declare_publisher(status_key.clone())
                .encoding("application/json")
                .wait()
                .map_err(|e| zerr(&format!("publisher {status_key}"), e))?;
            Some(
                std::thread::Builder::new()
                    .name("recorder-status".into())
                    .spawn(move || status_loop(&sh, &stop, &publisher))
                    .map_err(|e| RecorderError::WriterGone { reason: e.to_string() })?,
            )
        } else {
            None
        };
        let ros2 = if shared.cfg.ros2.source.is_empty() {
            None
        } else {
            Some(Ros2Runtime::start(&shared, &session).map_err(|e| zerr("ROS 2 discovery", e))?)
        };
        Ok(Self {
            shared,
            session,
            subscribers,
            queryables,
            writer: Some(writer),
            status_thread,
            stop_status,
            ros2,
            #[cfg(feature = "live")]
            live,
        })
    }

    /// Start recording a scene (finishing the current one, if any).
    pub fn start_scene(&self, req: &SceneRequest) -> Result<SceneRecord, RecorderError> {
        let rec = req.record()?;
        self.control(Control::Start(rec.clone()))?;
        Ok(rec)
    }

    /// Finish the current scene.
    pub fn stop_scene(&self) -> Result<(), RecorderError> {
        self.control(Control::Stop)
    }

    /// Wait until everything received so far has been written and flushed.
    pub fn flush(&self) -> Result<(), RecorderError> {
        let (tx, rx) = std::sync::mpsc::channel();
        self.control(Control::Flush(tx))?;
        rx.recv().map_err(|e| RecorderError::WriterGone { reason: e.to_string() })
    }

    fn control(&self, c: Control) -> Result<(), RecorderError> {
        match self.shared.queue.push(Item::Control(c), 0, OverflowPolicy::Block) {
            Pushed::Queued => Ok(()),
            _ => Err(RecorderError::WriterGone { reason: "queue closed".into() }),
        }
    }

    /// A snapshot of the status.
    #[must_use]
    pub fn status(&self) -> Status {
        self.shared.snapshot()
    }

    /// The address of the live view, when it is on (the bound port when the setting said 0).
    #[must_use]
    pub fn live_addr(&self) -> Option<std::net::SocketAddr> {
        #[cfg(feature = "live")]
        return self.live.as_ref().map(crate::live::server::LiveServer::local_addr);
        #[cfg(not(feature = "live"))]
        None
    }

    /// The Zenoh session (for tests and embedding).
    #[must_use]
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// Stop subscribing, write out everything queued, finish the open file
    /// and close the session.
    #[must_use]
    pub fn shutdown(mut self) -> Status {
        if let Some(r) = self.ros2.take() {
            r.stop();
        }
        for s in self.subscribers.drain(..) {
            let _ = s.undeclare().wait();
        }
        for q in self.queryables.drain(..) {
            let _ = q.undeclare().wait();
        }
        self.shared.queue.close();
        if let Some(w) = self.writer.take() {
            let _ = w.join();
        }
        self.stop_status.store(true, Ordering::SeqCst);
        if let Some(t) = self.status_thread.take() {
            let _ = t.join();
        }
        #[cfg(feature = "live")]
        if let Some(l) = self.live.take() {
            l.stop();
        }
        let _ = self.session.close().wait();
        self.shared.snapshot()
    }
}

fn handle_control(sh: &Shared, body: &[u8]) -> serde_json::Value {
    #[derive(serde::Deserialize)]
    #[serde(tag = "cmd", rename_all = "lowercase")]
    enum Cmd {
        Start(SceneRequest),
        Stop,
        Status,
    }
    let cmd: Cmd = match serde_json::from_slice(body) {
        Ok(c) => c,
        Err(e) => {
            return serde_json::json!({"ok": false, "error": format!("bad control request: {e}; expected {{\"cmd\": \"start\"|\"stop\"|\"status\", …}}")})
        }
    };
    let r = match cmd {
        Cmd::Start(req) => match req.record() {
            Ok(rec) => {
                let id = rec.id.to_string();
                sh.queue.push(Item::Control(Control::Start(rec)), 0, OverflowPolicy::Block);
                Ok(serde_json::json!({"ok": true, "scene": id}))
            }
            Err(e) => Err(e.to_string()),
        },
        Cmd::Stop => {
            sh.queue.push(Item::Control(Control::Stop), 0, OverflowPolicy::Block);
            Ok(serde_json::json!({"ok": true}))
        }
        Cmd::Status => Ok(serde_json::json!({"ok": true, "status": sh.snapshot()})),
    };
    r.unwrap_or_else(|e| serde_json::json!({"ok": false, "error": e}))
}

fn status_loop(sh: &Shared, stop: &AtomicBool, publisher: &zenoh::pubsub::Publisher<'_>) {
    let interval = Duration::from_millis(sh.cfg.status_interval_ms);
    let mut last = (Instant::now(), 0u64, 0u64);
    while !stop.load(Ordering::SeqCst) {
        std::thread::sleep(interval.min(Duration::from_millis(100)));
        if last.0.elapsed() < interval {
            continue;
        }
        let mut s = sh.snapshot();
        let (n, b) = (s.total(|t| t.recorded), s.total(|t| t.bytes));
        let dt = last.0.elapsed().as_secs_f64();
        #[allow(clippy::cast_precision_loss, reason = "rates for the status, not counts")]
        {
            s.messages_per_s = (n - last.1) as f64 / dt;
            s.mb_per_s = (b - last.2) as f64 / dt / 1e6;
        }
        {
            let mut st = sh.status();
            st.messages_per_s = s.messages_per_s;
            st.mb_per_s = s.mb_per_s;
        }
        last = (Instant::now(), n, b);
        if let Ok(j) = serde_json::to_string(&s) {
            let _ = publisher.put(j).wait();
        }
        tracing::debug!(recorded = n, mb_per_s = s.mb_per_s, queue_bytes = s.queue.bytes, "status");
    }
}

struct WriterState {
    file: Option<SceneFile>,
    latched: BTreeMap<String, Incoming>,
    seen_frames: HashMap<String, HashSet<[u8; 32]>>,
    last_stamp: HashMap<String, u64>,
    last_seq: HashMap<String, u64>,
    next_flush: Instant,
    next_sync: Instant,
}

fn library() -> String {
    format!("donkit-recorder {}", env!("CARGO_PKG_VERSION"))
}

fn file_options(cfg: &RecorderConfig) -> FileOptions {
    let codec = match cfg.compression {
        crate::config::Compression::Lz4 => crate::mcapw::Codec::Lz4 { acceleration: cfg.lz4_acceleration },
        crate::config::Compression::Zstd => crate::mcapw::Codec::Zstd { level: 1 },
        crate::config::Compression::None => crate::mcapw::Codec::None,
    };
    let profile = if cfg.ros2.source.is_empty() { "" } else { donkit_schemas::ros2::PROFILE_ROS2 };
    FileOptions { codec, chunk_size_bytes: cfg.chunk_size_bytes, threads: cfg.compression_threads, profile }
}

fn writer_loop(sh: &Shared) {
    let flush_every = Duration::from_millis(sh.cfg.flush_interval_ms);
    let sync_every = Duration::from_millis(sh.cfg.fsync_interval_ms.max(sh.cfg.flush_interval_ms));
    let mut st = WriterState {
        file: None,
        latched: BTreeMap::new(),
        seen_frames: HashMap::new(),
        last_stamp: HashMap::new(),
        last_seq: HashMap::new(),
        next_flush: Instant::now() + flush_every,
        next_sync: Instant::now() + sync_every,
    };
    loop {
        let deadline = st.next_flush.min(st.next_sync).min(Instant::now() + Duration::from_millis(100));
        match sh.queue.pop_until(deadline) {
            Some(Item::Msg(m)) => on_message(sh, &mut st, &m),
            Some(Item::Control(Control::Start(rec))) => {
                finish_file(sh, &mut st);
                open_file(sh, &mut st, rec);
            }
            Some(Item::Control(Control::Stop)) => finish_file(sh, &mut st),
            Some(Item::Control(Control::Flush(tx))) => {
                if let Some(f) = st.file.as_mut() {
                    if let Err(e) = f.flush() {
                        on_write_error(sh, &mut st, &e);
                    }
                }
                let _ = tx.send(());
            }
            None if sh.queue.is_drained() => {
                finish_file(sh, &mut st);
                return;
            }
            None => {}
        }
        let now = Instant::now();
        if now >= st.next_flush {
            st.next_flush = now + flush_every;
            if let Some(f) = st.file.as_mut() {
                if let Err(e) = f.flush() {
                    on_write_error(sh, &mut st, &e);
                }
            }
        }
        if now >= st.next_sync {
            st.next_sync = now + sync_every;
            if let Some(f) = st.file.as_mut() {
                if let Err(e) = f.sync() {
                    on_write_error(sh, &mut st, &e);
                }
            }
        }
    }
}

fn open_file(sh: &Shared, st: &mut WriterState, mut rec: SceneRecord) {
    rec.part = next_part(&sh.cfg.output_dir, rec.id.as_str());
    st.seen_frames.clear();
    match SceneFile::create(&sh.cfg.output_dir, &rec, file_options(&sh.cfg), &library()) {
        Ok(mut f) => {
            let now = now_ns();
            for m in st.latched.values() {
                if let Err(e) = f.write(m, now) {
                    on_write_error(sh, st, &e);
                    return;
                }
            }
            tracing::info!(scene = %rec.id, part = rec.part, file = %f.part_path().display(), "recording");
            let mut s = sh.status();
            s.state = "recording".into();
            s.scene = Some(SceneStatus {
                id: rec.id.to_string(),
                kind: rec.kind.as_str().into(),
                part: rec.part,
                file: f.part_path().display().to_string(),
                messages: 0,
            });
            st.file = Some(f);
        }
        Err(e) => on_write_error(sh, st, &e),
    }
}

fn finish_file(sh: &Shared, st: &mut WriterState) {
    let Some(f) = st.file.take() else { return };
    let mut info = BTreeMap::new();
    info.insert("tool".to_owned(), "donkit-recorder".to_owned());
    info.insert("version".to_owned(), env!("CARGO_PKG_VERSION").to_owned());
    info.insert("format_version".to_owned(), donkit_schemas::RECORDING_FORMAT_VERSION.to_string());
    info.insert("recorder".to_owned(), sh.cfg.name.clone());
    info.insert("end_time_ns".to_owned(), now_ns().to_string());
    info.insert("messages".to_owned(), f.messages.to_string());
    info.insert("settings".to_owned(), serde_json::to_string(&sh.cfg).unwrap_or_default());
    {
        let s = sh.status();
        let counts: BTreeMap<&String, _> = s.topics.iter().collect();
        info.insert("counts".to_owned(), serde_json::to_string(&counts).unwrap_or_default());
    }
    match f.finish(&info) {
        Ok(path) => {
            tracing::info!(file = %path.display(), "finished");
            let mut s = sh.status();
            s.files.push(path.display().to_string());
            s.scene = None;
            if s.state == "recording" {
                s.state = "idle".into();
            }
        }
        Err(e) => {
            tracing::error!(error = %e, "finishing the file failed; it stays as .part and is recovered at the next start");
            let mut s = sh.status();
            s.errors += 1;
            s.last_error = Some(e.to_string());
            s.state = "error".into();
            s.scene = None;
        }
    }
}

fn on_write_error(sh: &Shared, st: &mut WriterState, e: &WriteError) {
    let disk_full = e.is_disk_full();
    let kept = st.file.take().map(SceneFile::abandon);
    tracing::error!(
        error = %e,
        disk_full,
        kept = ?kept,
        "write failed: the scene is stopped; the file is kept up to its last complete chunk (recover it with `recorder recover`)"
    );
    let mut s = sh.status();
    s.errors += 1;
    s.last_error = Some(if disk_full { format!("disk full: {e}") } else { e.to_string() });
    s.state = "error".into();
    s.scene = None;
}

fn frame_hash(m: &Incoming) -> Option<[u8; 32]> {
    match &m.encoding {
        Encoding::Foxglove(MessageKind::RawImage) => {
            let img: msg::RawImage = prost::Message::decode(m.payload.clone()).ok()?;
            let v = RawImageView::new(&img).ok()?;
            Some(frame_hash_raw(&v))
        }
        Encoding::Foxglove(MessageKind::CompressedImage) => {
            let img: msg::CompressedImage = prost::Message::decode(m.payload.clone()).ok()?;
            Some(frame_hash_compressed(&img.data))
        }
        Encoding::Ros2(c) => match donkit_schemas::ros2::Ros2Type::from_name(&c.ty)? {
            donkit_schemas::ros2::Ros2Type::Image => {
                let img = donkit_schemas::ros2::decode_image(&m.payload).ok()?;
                Some(frame_hash_raw(&RawImageView::new(&img).ok()?))
            }
            donkit_schemas::ros2::Ros2Type::CompressedImage => {
                let img = donkit_schemas::ros2::decode_compressed_image(&m.payload).ok()?;
                Some(frame_hash_compressed(&img.data))
            }
            _ => None,
        },
        _ => None,
    }
}

fn on_message(sh: &Shared, st: &mut WriterState, m: &Incoming) {
    if let Some(seq) = m.seq {
        let stream = match &m.publisher {
            Some(gid) => gid.iter().fold(format!("{}#", m.topic), |mut k, b| {
                use std::fmt::Write as _;
                let _ = write!(k, "{b:02x}");
                k
            }),
            None => m.topic.clone(),
        };
        if let Some(prev) = st.last_seq.insert(stream, seq) {
            if seq > prev + 1 {
                sh.status().topic(&m.topic).upstream_missed += seq - prev - 1;
                if let Verdict::Log { suppressed } = sh.log_limit.check(&m.topic, "gap", m.log_time_ns) {
                    tracing::warn!(
                        topic = m.topic,
                        missed = seq - prev - 1,
                        suppressed,
                        "samples lost upstream (sequence gap)"
                    );
                }
            }
        }
    }
    if let Some(k) = &m.latch_key {
        st.latched.insert(k.clone(), m.clone());
    }
    let Some(file) = st.file.as_mut() else {
        sh.status().topic(&m.topic).idle += 1;
        return;
    };
    if m.is_image && sh.cfg.dedupe_stills && file.record.kind == SceneKind::Stills {
        if let Some(h) = frame_hash(m) {
            if !st.seen_frames.entry(m.topic.clone()).or_default().insert(h) {
                sh.status().topic(&m.topic).duplicates += 1;
                if let Verdict::Log { suppressed } = sh.log_limit.check(&m.topic, "duplicate", m.log_time_ns) {
                    tracing::info!(topic = m.topic, suppressed, "exact duplicate still skipped");
                }
                return;
            }
        }
    }
    if let Some(prev) = st.last_stamp.insert(m.topic.clone(), m.publish_time_ns) {
        if m.publish_time_ns < prev && m.latch_key.is_none() {
            sh.status().topic(&m.topic).backwards += 1;
            if let Verdict::Log { suppressed } = sh.log_limit.check(&m.topic, "backwards", m.log_time_ns) {
                tracing::warn!(
                    topic = m.topic,
                    from_ns = prev,
                    to_ns = m.publish_time_ns,
                    suppressed,
                    "timestamp went backwards"
                );
            }
        }
    }
    match file.write(m, m.log_time_ns) {
        Ok(()) => {
            let mut s = sh.status();
            let t = s.topic(&m.topic);
            t.recorded += 1;
            t.bytes += m.payload.len() as u64;
            if let Some(sc) = s.scene.as_mut() {
                sc.messages += 1;
            }
        }
        Err(e) => {
            sh.status().topic(&m.topic).write_failed += 1;
            on_write_error(sh, st, &e);
            return;
        }
    }
    let split_size = sh.cfg.split_size_bytes > 0 && file.payload_bytes >= sh.cfg.split_size_bytes;
    let split_time =
        sh.cfg.split_duration_s > 0 && file.opened.elapsed() >= Duration::from_secs(sh.cfg.split_duration_s);
    if split_size || split_time {
        let rec = file.record.clone();
        finish_file(sh, st);
        open_file(sh, st, rec);
    }
}

/// What discovery found: a publisher of a wanted topic.
enum Found {
    Rmw { source: usize, token: donkit_schemas::ros2::rmw::RmwToken },
    Bridge { source: usize, token: donkit_schemas::ros2::rmw::BridgeToken },
}

/// Declarations kept alive while recording.
enum Kept {
    Subscriber(zenoh_ext::AdvancedSubscriber<()>),
    Token(zenoh::liveliness::LivelinessToken),
}

/// ROS 2 discovery: liveliness subscribers feed a thread that declares the
/// data subscribers and the recorder's own subscriber tokens (declarations
/// are not made inside Zenoh callbacks).
struct Ros2Runtime {
    liveliness: Vec<zenoh::pubsub::Subscriber<()>>,
    thread: Option<JoinHandle<Vec<Kept>>>,
    tx: Option<std::sync::mpsc::Sender<Option<Found>>>,
}

impl Ros2Runtime {
    fn start(sh: &Arc<Shared>, session: &zenoh::Session) -> Result<Self, zenoh::Error> {
        use donkit_schemas::ros2::rmw::{BridgeToken, RmwToken, BRIDGE_PUBLISHERS_KEY};
        let (tx, rx) = std::sync::mpsc::channel::<Option<Found>>();
        let mut liveliness = Vec::new();
        for (i, src) in sh.cfg.ros2.source.iter().enumerate() {
            let tx = tx.clone();
            let sh2 = Arc::clone(sh);
            let key = match src.style {
                Ros2Style::RmwZenoh => donkit_schemas::ros2::rmw::rmw_tokens_key(src.domain),
                Ros2Style::Bridge => BRIDGE_PUBLISHERS_KEY.to_owned(),
            };
            let style = src.style;
            let sub = session
                .liveliness()
                .declare_subscriber(&key)
                .history(true)
                .callback(move |s: zenoh::sample::Sample| {
                    if s.kind() != zenoh::sample::SampleKind::Put {
                        return;
                    }
                    let k = s.key_expr().as_str();
                    let found = match style {
                        Ros2Style::RmwZenoh => match RmwToken::parse(k) {
                            Ok(Some(token)) => Some(Found::Rmw { source: i, token }),
                            Ok(None) => None,
                            Err(e) => {
                                sh2.log_token_problem(&e.to_string());
                                None
                            }
                        },
                        Ros2Style::Bridge => match BridgeToken::parse(k) {
                            Ok(token) => Some(Found::Bridge { source: i, token }),
                            Err(e) => {
                                sh2.log_token_problem(&e.to_string());
                                None
                            }
                        },
                    };
                    if let Some(f) = found {
                        let _ = tx.send(Some(f));
                    }
                })
                .wait()?;
            liveliness.push(sub);
        }
        let sh = Arc::clone(sh);
        let session = session.clone();
        let thread = std::thread::Builder::new()
            .name("ros2-discovery".into())
            .spawn(move || discovery_loop(&sh, &session, &rx))
            .map_err(|e| zenoh::Error::from(e.to_string()))?;
        Ok(Self { liveliness, thread: Some(thread), tx: Some(tx) })
    }

    fn stop(mut self) {
        for l in self.liveliness.drain(..) {
            let _ = l.undeclare().wait();
        }
        if let Some(tx) = self.tx.take() {
            let _ = tx.send(None);
        }
        if let Some(t) = self.thread.take() {
            if let Ok(kept) = t.join() {
                for k in kept {
                    match k {
                        Kept::Subscriber(s) => {
                            let _ = s.undeclare().wait();
                        }
                        Kept::Token(t) => {
                            let _ = t.undeclare().wait();
                        }
                    }
                }
            }
        }
    }
}

impl Shared {
    /// A liveliness token we cannot read (another middleware version, an
    /// entity we do not know): not about a topic we record, so only logged,
    /// at a bounded rate.
    fn log_token_problem(&self, reason: &str) {
        if let Verdict::Log { suppressed } = self.log_limit.check("(liveliness)", "bad_token", now_ns()) {
            tracing::warn!(reason, suppressed, "liveliness token passed over");
        }
    }

    /// A ROS 2 problem that is not a message: counted under the topic (or
    /// token) and logged at a bounded rate.
    fn note_ros2_problem(&self, topic: &str, label: &'static str, reason: &str) {
        {
            let mut st = self.status();
            *st.topic(topic).rejected.entry(label.to_owned()).or_default() += 1;
            if label == "no_definition" {
                st.not_recorded.insert(topic.to_owned(), reason.to_owned());
            } else {
                st.errors += 1;
                st.last_error = Some(format!("{topic}: {reason}"));
            }
        }
        if let Verdict::Log { suppressed } = self.log_limit.check(topic, label, now_ns()) {
            tracing::warn!(topic, reason, suppressed, "ROS 2 topic not recorded");
        }
    }
}

fn discovery_loop(
    sh: &Arc<Shared>,
    session: &zenoh::Session,
    rx: &std::sync::mpsc::Receiver<Option<Found>>,
) -> Vec<Kept> {
    use donkit_schemas::ros2::rmw::{subscriber_qos, EntityKind, RmwKey, RmwToken};
    use zenoh_ext::{AdvancedSubscriberBuilderExt as _, HistoryConfig};
    let defs = crate::ros2::Definitions::new(sh.cfg.ros2.msg_path.clone());
    let zid = session.zid().to_string();
    let mut kept = Vec::new();
    let mut seen = HashSet::new();
    let mut entity_id = 1u64;
    while let Ok(Some(found)) = rx.recv() {
        // (data key, ROS topic, type, hash, reliable, transient local, depth, rmw token to declare)
        let (key, topic, ty, hash, (reliable, transient, depth), token) = match found {
            Found::Rmw { source, token } => {
                let src = &sh.cfg.ros2.source[source];
                if token.kind != EntityKind::Publisher
                    || token.domain != src.domain
                    || !crate::ros2::wanted(&src.topics, &token.topic)
                {
                    continue;
                }
                let qos = crate::ros2::parse_rmw_qos(&token.qos);
                let key = RmwKey {
                    domain: token.domain,
                    topic: token.topic.clone(),
                    ty: token.ty.clone(),
                    hash: token.hash.clone(),
                }
                .to_key();
                let sub_token = RmwToken {
                    kind: EntityKind::Subscriber,
                    qos: subscriber_qos(qos.1, qos.2.max(1)),
                    ..token.clone()
                };
                (key, token.topic, token.ty, Some(token.hash), qos, Some(sub_token))
            }
            Found::Bridge { source, token } => {
                let src = &sh.cfg.ros2.source[source];
                let ns = src.namespace.trim_matches('/');
                let rest = if ns.is_empty() {
                    Some(token.key.as_str())
                } else {
                    token.key.strip_prefix(ns).and_then(|r| r.strip_prefix('/'))
                };
                let Some(rest) = rest else { continue };
                let topic = format!("/{rest}");
                if !crate::ros2::wanted(&src.topics, &topic) {
                    continue;
                }
                let qos = crate::ros2::parse_bridge_qos(&token.qos, &topic);
                let hash = donkit_schemas::ros2::msgdef::type_hash(&token.ty).map(str::to_owned);
                (token.key.clone(), topic, token.ty, hash, qos, None)
            }
        };
        if !seen.insert(key.clone()) {
            continue;
        }
        let definition = match defs.get(&ty) {
            Ok(d) => d,
            Err(reason) => {
                sh.note_ros2_problem(&topic, "no_definition", &reason.to_string());
                continue;
            }
        };
        let type_hash = hash
            .filter(|h| h.starts_with("RIHS01_"))
            .or_else(|| donkit_schemas::ros2::msgdef::type_hash(&ty).map(str::to_owned));
        let channel = Arc::new(Ros2Channel {
            ty: ty.clone(),
            definition: definition.to_string(),
            type_hash,
            qos_yaml: crate::ros2::qos_yaml(reliable, transient, depth),
        });
        let sh2 = Arc::clone(sh);
        let t2 = topic.clone();
        let sub = session
            .declare_subscriber(&key)
            .history(HistoryConfig::default().detect_late_publishers())
            .callback(move |sample: zenoh::sample::Sample| {
                let f = zenoh::sample::SampleFields::from(sample);
                let att = f.attachment.as_ref().map(|a| a.to_bytes().into_owned());
                sh2.on_ros2_sample(&t2, &channel, payload_bytes(f.payload), att.as_deref());
            })
            .wait();
        match sub {
            Ok(s) => kept.push(Kept::Subscriber(s)),
            Err(e) => {
                sh.note_ros2_problem(&topic, "subscribe", &e.to_string());
                continue;
            }
        }
        tracing::info!(topic, ty, key, "recording ROS 2 topic");
        if let Some(tok) = token {
            match session.liveliness().declare_token(tok.to_key(&zid, "donkit_recorder", entity_id)).wait() {
                Ok(t) => kept.push(Kept::Token(t)),
                Err(e) => sh.note_ros2_problem(&topic, "token", &e.to_string()),
            }
            entity_id += 1;
        }
    }
    kept
}
