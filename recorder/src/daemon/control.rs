//! Scene control over Zenoh: answering the control queryable and publishing
//! the status periodically.

use super::state::{Control, Item, SceneRequest, Shared};
use crate::config::OverflowPolicy;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use zenoh::Wait;

pub(super) fn handle_control(sh: &Shared, body: &[u8]) -> serde_json::Value {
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

pub(super) fn status_loop(
    sh: &Shared,
    stop: &AtomicBool,
    publisher: &zenoh::pubsub::Publisher<'_>,
    session: &zenoh::Session,
) {
    let interval = Duration::from_millis(sh.cfg.status_interval_ms);
    let mut last = (Instant::now(), 0u64, 0u64);
    while !stop.load(Ordering::SeqCst) {
        std::thread::sleep(interval.min(Duration::from_millis(100)));
        if last.0.elapsed() < interval {
            continue;
        }
        sh.count_denied(session);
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
