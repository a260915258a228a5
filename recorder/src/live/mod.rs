//! The live view: what the recorder records, shown in Foxglove while it
//! records, over the Foxglove WebSocket protocol.
//!
//! The recording never waits for it. The Zenoh callback hands each accepted
//! message to the [`Tap`] after queueing it for the writer: images are
//! thinned to the topic's rate there, and whatever passes goes into the live
//! path's own byte-bounded queue, which drops the live view's frames first
//! when it is full. One live thread empties it: it subsamples wide images
//! ([`thin`]), keeps the latest latched message (static transforms,
//! calibrations) for clients that subscribe later, and logs to the Foxglove
//! server, which holds a bounded, oldest-dropping backlog per client. In
//! front of the server a gate (`server`, `gate`) limits the clients: how many, how
//! fast they must take their bytes, how long the handshake may take and how
//! much they may send.
//!
//! [`settings`], [`thin`] and the tap are built always; the server and the
//! gate need the `live` cargo feature (foxglove's `websocket` and tokio's
//! network I/O).

pub mod settings;
pub mod thin;

#[cfg(feature = "live")]
mod gate;
#[cfg(feature = "live")]
pub mod server;
#[cfg(feature = "live")]
pub mod tls;

use crate::config::OverflowPolicy;
use crate::ingest::Incoming;
use crate::queue::{ByteQueue, Pushed};
use serde::Serialize;
use settings::LiveSettings;
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// Counters of the live path, shared by the tap, the live thread and the gate.
#[derive(Debug, Default)]
pub struct LiveCounters {
    /// Messages that passed the rate limit and went into the live queue.
    pub queued: AtomicU64,
    /// Images left out by the per-topic rate limit.
    pub skipped_rate: AtomicU64,
    /// Dropped because the live queue was full.
    pub dropped: AtomicU64,
    /// Logged to the server for at least one subscribed client.
    pub sent: AtomicU64,
    /// Taken from the queue while no client was subscribed to the topic.
    pub unwatched: AtomicU64,
    /// Messages of an encoding Foxglove cannot show (raw bytes).
    pub not_viewable: AtomicU64,
    /// Clients connected now.
    pub clients: AtomicU64,
    /// Connections accepted since start.
    pub connections: AtomicU64,
    /// Connections refused because `max_clients` were connected.
    pub refused: AtomicU64,
    /// Clients cut off (stalled, flooding, slow handshake).
    pub cut_off: AtomicU64,
    /// Clients refused for no token or a wrong one (HTTP 401 or 403).
    pub unauthorized: AtomicU64,
    /// Clients that did not complete a TLS handshake.
    pub tls_failed: AtomicU64,
}

/// The live view's part of the recorder's status.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct LiveStatus {
    /// The address clients connect to.
    pub addr: String,
    /// Clients connected now.
    pub clients: u64,
    /// Connections accepted since start.
    pub connections: u64,
    /// Connections refused (too many clients).
    pub refused: u64,
    /// Clients cut off.
    pub cut_off: u64,
    /// Clients refused for no token or a wrong one.
    pub unauthorized: u64,
    /// Clients that did not complete a TLS handshake.
    pub tls_failed: u64,
    /// Serves `wss://`.
    pub tls: bool,
    /// Clients must present a token.
    pub token: bool,
    /// Messages queued for the live view.
    pub queued: u64,
    /// Images left out by the rate limit.
    pub skipped_rate: u64,
    /// Messages dropped because the live queue was full.
    pub dropped: u64,
    /// Messages sent to subscribed clients.
    pub sent: u64,
    /// Bytes in the live queue now.
    pub queue_bytes: u64,
}

/// The recorder's side of the live view: the per-topic rate limit and the
/// live path's own queue.
pub struct Tap {
    settings: LiveSettings,
    queue: ByteQueue<Incoming>,
    /// Per image topic: receive time of the last image let through, ns.
    last_image_ns: Mutex<HashMap<String, u64>>,
    counters: std::sync::Arc<LiveCounters>,
    addr: Mutex<String>,
}

impl Tap {
    /// A tap with its own queue of `settings.queue_bytes` (plus 1 MiB for
    /// messages of at most 64 KiB, so transforms are not starved by images).
    #[must_use]
    pub fn new(settings: LiveSettings) -> Self {
        let queue = ByteQueue::new(settings.queue_bytes, 1 << 20, 64 << 10);
        Self {
            addr: Mutex::new(settings.addr.clone()),
            settings,
            queue,
            last_image_ns: Mutex::new(HashMap::new()),
            counters: std::sync::Arc::default(),
        }
    }

    /// The settings.
    #[must_use]
    pub fn settings(&self) -> &LiveSettings {
        &self.settings
    }

    /// The counters.
    #[must_use]
    pub fn counters(&self) -> &std::sync::Arc<LiveCounters> {
        &self.counters
    }

    /// Offer a message the recorder accepted, received at `now_ns`. Never blocks.
    pub fn offer(&self, m: &Incoming, now_ns: u64) {
        let plan = self.settings.plan(&m.topic);
        if !plan.enabled {
            return;
        }
        if m.is_image && plan.image_period_ns > 0 {
            let mut last = self.last_image_ns.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
            // A tenth of a period of slack, so that a 30 Hz camera at 5 Hz
            // gives every sixth frame rather than every seventh.
            let slack = plan.image_period_ns / 10;
            match last.get_mut(&m.topic) {
                Some(t) if now_ns.saturating_sub(*t) + slack < plan.image_period_ns => {
                    drop(last);
                    self.counters.skipped_rate.fetch_add(1, Ordering::Relaxed);
                    return;
                }
                Some(t) => *t = now_ns,
                None => {
                    last.insert(m.topic.clone(), now_ns);
                }
            }
        }
        match self.queue.push(m.clone(), m.size(), OverflowPolicy::Drop) {
            Pushed::Queued => self.counters.queued.fetch_add(1, Ordering::Relaxed),
            Pushed::Dropped => self.counters.dropped.fetch_add(1, Ordering::Relaxed),
            Pushed::Closed => 0,
        };
    }

    /// The live view's status now.
    #[must_use]
    pub fn status(&self) -> LiveStatus {
        let c = &self.counters;
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        LiveStatus {
            addr: self.addr.lock().unwrap_or_else(std::sync::PoisonError::into_inner).clone(),
            clients: get(&c.clients),
            connections: get(&c.connections),
            refused: get(&c.refused),
            cut_off: get(&c.cut_off),
            unauthorized: get(&c.unauthorized),
            tls_failed: get(&c.tls_failed),
            tls: self.settings.tls(),
            token: self.settings.token_file.is_some(),
            queued: get(&c.queued),
            skipped_rate: get(&c.skipped_rate),
            dropped: get(&c.dropped),
            sent: get(&c.sent),
            queue_bytes: self.queue.depth().1,
        }
    }

    /// Stop taking messages; the live thread ends once it has drained the queue.
    pub fn close(&self) {
        self.queue.close();
    }

    #[cfg_attr(not(feature = "live"), allow(dead_code, reason = "the live thread is built with the `live` feature"))]
    fn set_addr(&self, addr: String) {
        *self.addr.lock().unwrap_or_else(std::sync::PoisonError::into_inner) = addr;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ingest::Encoding;
    use donkit_schemas::msg::MessageKind;

    fn msg(topic: &str, is_image: bool, len: usize) -> Incoming {
        Incoming {
            topic: topic.into(),
            encoding: Encoding::Foxglove(MessageKind::RawImage),
            payload: vec![0; len].into(),
            log_time_ns: 0,
            publish_time_ns: 0,
            seq: None,
            publisher: None,
            latch_key: None,
            is_image,
        }
    }

    #[test]
    fn images_are_thinned_to_the_rate_and_the_queue_drops_its_own() {
        let tap = Tap::new(LiveSettings { queue_bytes: 1 << 20, ..LiveSettings::default() });
        // 30 Hz for one second at the default 5 Hz: every sixth frame.
        for i in 0..30u64 {
            tap.offer(&msg("/cam/color/image", true, 1000), i * 33_333_333);
        }
        let s = tap.status();
        assert_eq!((s.queued, s.skipped_rate), (5, 25));
        // Small messages are never rate-limited.
        for i in 0..100u64 {
            tap.offer(&msg("/tf", false, 100), i);
        }
        assert_eq!(tap.status().queued, 105);
        // Nobody takes from the queue: large frames are dropped once it is full.
        for i in 0..10u64 {
            tap.offer(&msg(&format!("/cam{i}/image"), true, 300_000), 0);
        }
        let s = tap.status();
        assert!(s.dropped >= 6 && s.queue_bytes <= (1 << 20) + (1 << 20), "{s:?}");
    }
}
