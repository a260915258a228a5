//! The live thread and the Foxglove WebSocket server behind the gate
//! (feature `live`).

use super::{gate, thin, Tap};
use crate::ingest::{Encoding, Incoming};
use bytes::Bytes;
use foxglove::websocket::{ChannelView, Client, ServerListener};
use foxglove::{
    ChannelId, Context, PartialMetadata, RawChannel, Schema, SinkId, WebSocketServer, WebSocketServerHandle,
};
use std::collections::{BTreeMap, HashMap};
use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use thiserror::Error;

/// The live view could not start.
#[derive(Debug, Error)]
pub enum LiveError {
    /// The live address cannot be listened on.
    #[error("live view: cannot listen on {addr}: {source}")]
    Bind {
        /// The address.
        addr: String,
        /// The OS error.
        source: std::io::Error,
    },
    /// The TLS files or the token file cannot be used.
    #[error(transparent)]
    Tls(#[from] super::tls::TlsError),
    /// Another part would not start.
    #[error("live view: {what}: {reason}")]
    Start {
        /// What was being started.
        what: &'static str,
        /// Why it failed.
        reason: String,
    },
}

/// The recorder's status as JSON, asked for on every status tick.
pub type StatusFn = Arc<dyn Fn() -> serde_json::Value + Send + Sync>;

/// JSON schema of the status channel (the top level of [`crate::status::Status`]).
const STATUS_SCHEMA: &str = r#"{"type":"object","title":"donkit.RecorderStatus","properties":{
"name":{"type":"string"},"state":{"type":"string","enum":["idle","recording","error"]},
"scene":{"type":["object","null"]},"topics":{"type":"object"},"queue":{"type":"object"},
"files":{"type":"array","items":{"type":"string"}},"recovered":{"type":"array","items":{"type":"string"}},
"last_error":{"type":["string","null"]},"errors":{"type":"integer"},"messages_per_s":{"type":"number"},
"mb_per_s":{"type":"number"},"live":{"type":"object"},"access_control":{"type":"boolean"},
"access_denied":{"type":"object"}}}"#;

/// A running live view.
pub struct LiveServer {
    tap: Arc<Tap>,
    addr: SocketAddr,
    runtime: Option<tokio::runtime::Runtime>,
    server: Option<WebSocketServerHandle>,
    thread: Option<JoinHandle<()>>,
}

/// Asks the live thread to send the latched messages of a channel to a
/// client that just subscribed to it (transforms and calibrations published
/// once, long before the client came).
struct Resend(SyncSender<(ChannelId, SinkId)>);

impl ServerListener for Resend {
    fn on_subscribe(&self, client: Client, channel: ChannelView) {
        if let Some(sink) = client.sink_id() {
            // A full request queue only means a flood of subscriptions: the
            // client gets the next latched messages as they come.
            if let Err(TrySendError::Full(_)) = self.0.try_send((channel.id(), sink)) {
                tracing::debug!("live view: resend queue full");
            }
        }
    }
}

impl LiveServer {
    /// Start the Foxglove server on a loopback port of its own, the gate on
    /// the live address, and the live thread that empties `tap`.
    pub fn start(tap: Arc<Tap>, recorder_name: &str, status: StatusFn) -> Result<Self, LiveError> {
        let settings = tap.settings().clone();
        let addr = settings.socket_addr().map_err(|reason| LiveError::Start { what: "address", reason })?;
        let tls = match (&settings.tls_cert, &settings.tls_key) {
            (Some(cert), Some(key)) => Some(super::tls::server_config(cert, key)?),
            _ => None,
        };
        let token = settings.token_file.as_deref().map(super::tls::read_token).transpose()?;
        if !addr.ip().is_loopback() && (tls.is_none() || token.is_none()) {
            // Only with `insecure`: `LiveSettings::validate` refuses it otherwise.
            tracing::warn!(
                %addr,
                tls = tls.is_some(),
                token = token.is_some(),
                "live view serves beyond loopback without TLS and a token (--insecure-live): anyone who reaches \
                 the address can watch the cell"
            );
        }
        let start = |what, e: &dyn std::fmt::Display| LiveError::Start { what, reason: e.to_string() };
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .thread_name("recorder-live-io")
            .enable_all()
            .build()
            .map_err(|e| start("runtime", &e))?;
        let ctx = Context::new();
        let (resend_tx, resend_rx) = std::sync::mpsc::sync_channel(1024);
        let server = runtime
            .block_on(
                WebSocketServer::new()
                    .name(format!("donkit recorder {recorder_name}"))
                    .bind("127.0.0.1", 0)
                    .message_backlog_size(settings.client_backlog)
                    .listener(Arc::new(Resend(resend_tx)))
                    .context(&ctx)
                    .start(),
            )
            .map_err(|e| start("foxglove server", &e))?;
        let upstream = SocketAddr::from(([127, 0, 0, 1], server.port()));
        let public = runtime
            .block_on(tokio::net::TcpListener::bind(addr))
            .map_err(|source| LiveError::Bind { addr: settings.addr.clone(), source })?;
        let local = public.local_addr().map_err(|source| LiveError::Bind { addr: settings.addr.clone(), source })?;
        tap.set_addr(local.to_string());
        let counters = Arc::clone(tap.counters());
        let scheme = if tls.is_some() { "wss" } else { "ws" };
        let query = if token.is_some() { "/?token=…" } else { "" };
        let guard = gate::Guard::new(&settings, tls, token);
        let max_clients = settings.max_clients;
        runtime.spawn(async move { gate::serve(public, upstream, max_clients, guard, counters).await });
        let thread = {
            let tap = Arc::clone(&tap);
            let name = recorder_name.to_owned();
            std::thread::Builder::new()
                .name("recorder-live".into())
                .spawn(move || live_loop(&tap, &ctx, &name, &status, &resend_rx))
                .map_err(|e| start("live thread", &e))?
        };
        tracing::info!(addr = %local, "live view: open {scheme}://{local}{query} in Foxglove (Open connection → Foxglove WebSocket)");
        Ok(Self { tap, addr: local, runtime: Some(runtime), server: Some(server), thread: Some(thread) })
    }

    /// The address clients connect to (the bound port when the setting said 0).
    #[must_use]
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Stop: the live thread drains its queue, the clients are closed.
    pub fn stop(mut self) {
        self.shutdown();
    }

    fn shutdown(&mut self) {
        self.tap.close();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        if let Some(s) = self.server.take() {
            s.stop().wait_blocking();
        }
        if let Some(rt) = self.runtime.take() {
            rt.shutdown_timeout(Duration::from_secs(1));
        }
    }
}

impl Drop for LiveServer {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The latest message of each latch key of one channel, as sent (thinned), with its log time.
type Latched = (Arc<RawChannel>, BTreeMap<String, (Bytes, u64)>);

/// The channels of the live view, made on first use, and their latched messages.
struct Channels<'a> {
    ctx: &'a Arc<Context>,
    by_topic: HashMap<(String, Encoding), Option<Arc<RawChannel>>>,
    latched: HashMap<ChannelId, Latched>,
}

impl Channels<'_> {
    fn get(&mut self, m: &Incoming) -> Option<Arc<RawChannel>> {
        let key = (m.topic.clone(), m.encoding.clone());
        if let Some(c) = self.by_topic.get(&key) {
            return c.clone();
        }
        let builder = self.ctx.channel_builder(m.topic.clone());
        let built = match &m.encoding {
            Encoding::Foxglove(kind) => {
                let s = kind.schema();
                builder.message_encoding("protobuf").schema(Schema::new(s.name, s.encoding, s.data)).build_raw()
            }
            Encoding::Ros2(c) => builder
                .message_encoding(donkit_schemas::ros2::MCAP_CDR)
                .schema(Schema::new(
                    c.ty.clone(),
                    donkit_schemas::ros2::SCHEMA_ROS2MSG,
                    c.definition.clone().into_bytes(),
                ))
                .build_raw(),
            Encoding::Json => builder.message_encoding("json").build_raw(),
            Encoding::Raw(_) => {
                self.by_topic.insert(key, None);
                return None;
            }
        };
        let ch = match built {
            Ok(ch) => Some(ch),
            Err(e) => {
                tracing::warn!(topic = m.topic, error = %e, "live view: channel not advertised");
                None
            }
        };
        self.by_topic.insert(key, ch.clone());
        ch
    }
}

fn live_loop(tap: &Tap, ctx: &Arc<Context>, name: &str, status: &StatusFn, resend: &Receiver<(ChannelId, SinkId)>) {
    let settings = tap.settings();
    let counters = tap.counters();
    let status_channel = ctx
        .channel_builder(format!("/@recorder/{name}/status"))
        .message_encoding("json")
        .schema(Schema::new("donkit.RecorderStatus", "jsonschema", STATUS_SCHEMA.as_bytes()))
        .build_raw()
        .map_err(|e| tracing::warn!(error = %e, "live view: no status channel"))
        .ok();
    let mut channels = Channels { ctx, by_topic: HashMap::new(), latched: HashMap::new() };
    let interval = Duration::from_millis(settings.status_interval_ms);
    let mut next_status = Instant::now();
    loop {
        while let Ok((channel, sink)) = resend.try_recv() {
            if let Some((ch, msgs)) = channels.latched.get(&channel) {
                for (data, log_time_ns) in msgs.values() {
                    ch.log_with_meta_to_sink(data, PartialMetadata::with_log_time(*log_time_ns), Some(sink));
                }
            }
        }
        // Wake at least every 50 ms for resend requests.
        let deadline = next_status.min(Instant::now() + Duration::from_millis(50));
        match tap.queue.pop_until(deadline) {
            Some(m) => send(&m, &mut channels, tap),
            None if tap.queue.is_drained() => break,
            None => {}
        }
        if Instant::now() >= next_status {
            if let Some(ch) = status_channel.as_ref().filter(|c| c.has_sinks()) {
                if let Ok(json) = serde_json::to_vec(&status()) {
                    ch.log(&json);
                    counters.sent.fetch_add(1, Ordering::Relaxed);
                }
            }
            next_status = Instant::now() + interval;
        }
    }
}

fn send(m: &Incoming, channels: &mut Channels<'_>, tap: &Tap) {
    let counters = tap.counters();
    let Some(ch) = channels.get(m) else {
        counters.not_viewable.fetch_add(1, Ordering::Relaxed);
        return;
    };
    let watched = ch.has_sinks();
    if !watched && m.latch_key.is_none() {
        counters.unwatched.fetch_add(1, Ordering::Relaxed);
        return;
    }
    let settings = tap.settings();
    let max_width = if thin::is_calibration(&m.encoding) {
        settings.calibration_max_width(&m.topic)
    } else {
        settings.plan(&m.topic).max_width
    };
    let data = thin::thin(&m.encoding, &m.payload, max_width).map_or_else(|| m.payload.clone(), Bytes::from);
    if let Some(key) = &m.latch_key {
        let entry = channels.latched.entry(ch.id()).or_insert_with(|| (Arc::clone(&ch), BTreeMap::new()));
        entry.1.insert(key.clone(), (data.clone(), m.log_time_ns));
    }
    if watched {
        ch.log_with_meta(&data, PartialMetadata::with_log_time(m.log_time_ns));
        counters.sent.fetch_add(1, Ordering::Relaxed);
    } else {
        counters.unwatched.fetch_add(1, Ordering::Relaxed);
    }
}
