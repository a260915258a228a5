//! What the daemon's threads share: the scene requests of the control key,
//! the control messages and queue items the writer thread takes, and the
//! state behind every callback (settings, queue, status, log limits, the
//! live tap).

use super::error::RecorderError;
use crate::config::RecorderConfig;
use crate::ingest::{Incoming, IngestSettings};
use crate::queue::ByteQueue;
use crate::status::{QueueStatus, Status};
use donkit_schemas::meta::{SceneId, SceneKind, SceneRecord, SceneRole};
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};
use std::time::{SystemTime, UNIX_EPOCH};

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

    pub(super) fn record(&self) -> Result<SceneRecord, RecorderError> {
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

pub(super) enum Control {
    Start(SceneRecord),
    Stop,
    Flush(std::sync::mpsc::Sender<()>),
}

pub(super) enum Item {
    Msg(Incoming),
    Control(Control),
}

pub(super) struct Shared {
    pub(super) cfg: RecorderConfig,
    pub(super) queue: ByteQueue<Item>,
    pub(super) status: Mutex<Status>,
    pub(super) ingest: IngestSettings,
    /// Rejections, drops, gaps: a handful of lines per topic and reason.
    pub(super) log_limit: crate::logging::RateLimiter,
    /// The live view's tap, when it is on.
    pub(super) live: Option<Arc<crate::live::Tap>>,
    /// The upload thread, when `[upload]` is on.
    pub(super) upload: Option<crate::upload::Uploader>,
}

impl Shared {
    pub(super) fn status(&self) -> std::sync::MutexGuard<'_, Status> {
        self.status.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Read the access-control policy's drop counts into the status (when the policy is on).
    pub(super) fn count_denied(&self, session: &zenoh::Session) {
        if self.status().access_control {
            if let Some(denied) = super::access::denied(session) {
                self.status().access_denied = denied;
            }
        }
    }

    pub(super) fn snapshot(&self) -> Status {
        let mut s = self.status().clone();
        let (items, bytes, peak) = self.queue.depth();
        s.queue = QueueStatus { items, bytes, peak_bytes: peak, capacity_bytes: self.cfg.queue_bytes };
        s.live = self.live.as_ref().map(|t| t.status());
        s.upload = self.upload.as_ref().map(crate::upload::Uploader::status);
        s
    }
}

/// Nanoseconds since the Unix epoch, now.
#[must_use]
pub fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
}
