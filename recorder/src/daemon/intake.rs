//! Intake: samples from the Zenoh callbacks are validated and queued for the
//! writer, or counted and logged as rejected or dropped.

use super::state::{now_ns, Item, Shared};
use crate::ingest::{ingest, ingest_ros2, Incoming};
use crate::logging::Verdict;
use crate::queue::Pushed;
use crate::ros2::Ros2Channel;
use bytes::Bytes;
use donkit_schemas::topics;
use std::sync::Arc;

impl Shared {
    pub(super) fn on_sample(&self, key: &str, encoding: &str, payload: Bytes, attachment: Option<&[u8]>) {
        let now = now_ns();
        let res = ingest(&self.ingest, key, encoding, payload, attachment, now);
        let topic = || topics::topic_from_key(&self.ingest.prefix, key).unwrap_or_else(|_| key.to_owned());
        self.accept(res, &topic, now);
    }

    pub(super) fn on_ros2_sample(
        &self,
        topic: &str,
        channel: &Arc<Ros2Channel>,
        payload: Bytes,
        attachment: Option<&[u8]>,
    ) {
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
pub(super) fn payload_bytes(z: zenoh::bytes::ZBytes) -> Bytes {
    if z.slices().count() == 1 {
        Bytes::from_owner(ZOwner(z))
    } else {
        Bytes::from(z.to_bytes().into_owned())
    }
}
