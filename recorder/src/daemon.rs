//! The recorder: Zenoh subscriptions → validation → bounded queue → one
//! writer thread → scene files; control and status over Zenoh queryables.
//!
//! The jobs live in submodules: answering control requests and publishing
//! the status (`control`), taking samples from the Zenoh callbacks into the
//! queue (`intake`), the writer thread that turns the queue into scene files
//! (`writer_loop`) and ROS 2 discovery (`discovery`). The errors are in
//! `error`, the state the threads share in `state`; this root holds the
//! [`Recorder`]: the session setup and the scene control it offers.

mod access;
mod control;
mod discovery;
mod error;
mod intake;
mod state;
mod writer_loop;

pub use error::RecorderError;
pub use state::{now_ns, SceneRequest};

use self::control::{handle_control, status_loop};
use self::discovery::Ros2Runtime;
use self::intake::payload_bytes;
use self::state::{Control, Item, Shared};
use self::writer_loop::writer_loop;
use crate::config::{OverflowPolicy, RecorderConfig};
use crate::ingest::IngestSettings;
use crate::queue::{ByteQueue, Pushed};
use crate::recover;
use crate::status::Status;
use donkit_schemas::meta::SceneRecord;
use donkit_schemas::topics;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use zenoh::Wait;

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
        // After recovery, so that recovered files are uploaded too.
        let upload = if cfg.upload.enabled() {
            Some(crate::upload::Uploader::start(&cfg.output_dir, &cfg.upload)?)
        } else {
            None
        };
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
            upload,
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
        let mut zenoh_config = zenoh_config;
        let access_control = access::enable_counters(&mut zenoh_config).map_err(|reason| RecorderError::Zenoh {
            what: "admin space for the access-control counts".into(),
            reason,
        })?;
        let session = zenoh::open(zenoh_config).wait().map_err(|e| zerr("open session", e))?;
        shared.status().access_control = access_control;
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
            let own = session.clone();
            let publisher = session
                .declare_publisher(status_key.clone())
                .encoding("application/json")
                .wait()
                .map_err(|e| zerr(&format!("publisher {status_key}"), e))?;
            Some(
                std::thread::Builder::new()
                    .name("recorder-status".into())
                    .spawn(move || status_loop(&sh, &stop, &publisher, &own))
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
        // The last file is finished: give the uploads their drain time.
        if let Some(u) = &self.shared.upload {
            u.stop();
        }
        self.shared.count_denied(&self.session);
        let _ = self.session.close().wait();
        self.shared.snapshot()
    }
}
