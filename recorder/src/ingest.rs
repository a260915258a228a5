//! From a received payload to a message the writer can record: topic,
//! encoding, timestamps, validation. Cheap enough to run in the Zenoh
//! callback; rejected input carries a reason that names the topic.

use bytes::Bytes;
use donkit_schemas::image::{compressed_format, RawImageView};
use donkit_schemas::msg::{self, MessageKind, PayloadEncoding};
use donkit_schemas::topics::{self, StreamRole};
use thiserror::Error;

/// How a recorded message is encoded in MCAP.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum Encoding {
    /// A Foxglove protobuf type we know the schema of.
    Foxglove(MessageKind),
    /// JSON, schemaless.
    Json,
    /// Raw bytes; the string is the Zenoh encoding, used as MCAP message encoding.
    Raw(String),
    /// ROS 2 CDR, recorded as rosbag2 does (`cdr`, `ros2msg` schema).
    Ros2(std::sync::Arc<crate::ros2::Ros2Channel>),
}

/// A message ready for the writer.
#[derive(Debug, Clone)]
pub struct Incoming {
    /// MCAP topic.
    pub topic: String,
    /// Encoding.
    pub encoding: Encoding,
    /// The payload, untouched.
    pub payload: Bytes,
    /// Time received by the recorder, ns since the epoch.
    pub log_time_ns: u64,
    /// The message's own timestamp plus the stream's clock offset, ns.
    pub publish_time_ns: u64,
    /// Upstream sequence number (Zenoh attachment), if any.
    pub seq: Option<u64>,
    /// The upstream publisher (rmw_zenoh GID) the sequence number counts for.
    pub publisher: Option<[u8; 16]>,
    /// Latching key for static transforms and calibrations (`None` for others).
    pub latch_key: Option<String>,
    /// True for image messages (deduplicated in stills scenes).
    pub is_image: bool,
}

impl Incoming {
    /// Bytes this message holds in the queue.
    #[must_use]
    pub fn size(&self) -> u64 {
        self.payload.len() as u64 + self.topic.len() as u64 + 64
    }
}

/// Why a message was rejected.
#[derive(Debug, Error, Clone, PartialEq, Eq)]
pub enum Rejection {
    /// The key expression is not under the prefix or not concrete.
    #[error("key `{key}`: {reason}")]
    BadKey {
        /// The key expression.
        key: String,
        /// Why.
        reason: String,
    },
    /// The payload does not decode as its declared schema.
    #[error("topic {topic}: payload does not decode as {schema}: {reason}")]
    Undecodable {
        /// Topic.
        topic: String,
        /// The schema.
        schema: String,
        /// Decoder message.
        reason: String,
    },
    /// Decodes, but the content is inconsistent (size/step/length, K, format).
    #[error("topic {topic}: invalid {schema}: {reason}")]
    Invalid {
        /// Topic.
        topic: String,
        /// The schema.
        schema: String,
        /// What is wrong.
        reason: String,
    },
    /// Missing, malformed or implausible timestamp.
    #[error("topic {topic}: impossible timestamp: {reason}")]
    Timestamp {
        /// Topic.
        topic: String,
        /// What is wrong.
        reason: String,
    },
}

impl Rejection {
    /// A short label for counting (`undecodable`, `invalid`, `timestamp`, `bad_key`).
    #[must_use]
    pub fn label(&self) -> &'static str {
        match self {
            Self::BadKey { .. } => "bad_key",
            Self::Undecodable { .. } => "undecodable",
            Self::Invalid { .. } => "invalid",
            Self::Timestamp { .. } => "timestamp",
        }
    }
    /// The topic (or key) the rejection is about.
    #[must_use]
    pub fn topic(&self) -> &str {
        match self {
            Self::BadKey { key, .. } => key,
            Self::Undecodable { topic, .. } | Self::Invalid { topic, .. } | Self::Timestamp { topic, .. } => topic,
        }
    }
}

/// Settings the validation needs.
#[derive(Debug, Clone)]
pub struct IngestSettings {
    /// Key-expression prefix.
    pub prefix: String,
    /// Per-topic clock offsets, ns.
    pub clock_offset_ns: std::collections::BTreeMap<String, i64>,
    /// Largest accepted lead of a stamp over the receive time, ns.
    pub max_future_ns: u64,
}

fn ts_ns(topic: &str, ts: Option<&msg::Timestamp>, allow_zero: bool) -> Result<u64, Rejection> {
    let bad = |reason: &str| Rejection::Timestamp { topic: topic.to_owned(), reason: reason.to_owned() };
    let Some(ts) = ts else {
        return if allow_zero { Ok(0) } else { Err(bad("missing `timestamp`")) };
    };
    if ts.nsec() >= 1_000_000_000 {
        return Err(bad(&format!("nsec = {} is not below 1e9", ts.nsec())));
    }
    let ns = ts.total_nanos();
    if ns == 0 && !allow_zero {
        return Err(bad("`timestamp` is zero"));
    }
    Ok(ns)
}

/// publish_time of a message stamped `stamp` (0: none) on `topic`: the
/// stamp plus the topic's clock offset (for a `sensor_stamp`), or the receive time for messages
/// without a stamp of their own (raw bytes, JSON without `stamp_ns`);
/// refused when it lies too far ahead of the receive time.
fn publish_time(
    s: &IngestSettings,
    topic: &str,
    stamp: u64,
    is_static: bool,
    receive_ns: u64,
    sensor_stamp: bool,
) -> Result<u64, Rejection> {
    let offset = if sensor_stamp { s.clock_offset_ns.get(topic).copied().unwrap_or(0) } else { 0 };
    let publish_time_ns = if stamp == 0 && !is_static {
        receive_ns
    } else {
        stamp.checked_add_signed(offset).ok_or_else(|| Rejection::Timestamp {
            topic: topic.to_owned(),
            reason: format!("stamp {stamp} ns with clock offset {offset} ns is out of range"),
        })?
    };
    if publish_time_ns > receive_ns.saturating_add(s.max_future_ns) {
        return Err(Rejection::Timestamp {
            topic: topic.to_owned(),
            reason: format!(
                "{:.3} s ahead of the receive time (limit {} s)",
                std::time::Duration::from_nanos(publish_time_ns - receive_ns).as_secs_f64(),
                s.max_future_ns / 1_000_000_000
            ),
        });
    }
    Ok(publish_time_ns)
}

/// Validate one sample and make it recordable.
pub fn ingest(
    s: &IngestSettings,
    key: &str,
    zenoh_encoding: &str,
    payload: Bytes,
    attachment: Option<&[u8]>,
    receive_ns: u64,
) -> Result<Incoming, Rejection> {
    let topic = topics::topic_from_key(&s.prefix, key)
        .map_err(|e| Rejection::BadKey { key: key.to_owned(), reason: e.to_string() })?;
    let role = StreamRole::of_topic(&topic);
    let is_static = role == StreamRole::TfStatic;
    let undecodable = |schema: &str, e: &dyn std::fmt::Display| Rejection::Undecodable {
        topic: topic.clone(),
        schema: schema.to_owned(),
        reason: e.to_string(),
    };
    let invalid = |schema: &str, e: &dyn std::fmt::Display| Rejection::Invalid {
        topic: topic.clone(),
        schema: schema.to_owned(),
        reason: e.to_string(),
    };
    let mut latch_key = None;
    let mut is_image = false;
    let (encoding, stamp) = match PayloadEncoding::parse(zenoh_encoding) {
        PayloadEncoding::Protobuf { schema } => match MessageKind::from_schema_name(&schema) {
            Some(kind) => {
                let name = kind.schema_name();
                let stamp = match kind {
                    MessageKind::RawImage => {
                        let m: msg::RawImage =
                            prost::Message::decode(payload.clone()).map_err(|e| undecodable(name, &e))?;
                        RawImageView::new(&m).map_err(|e| invalid(name, &e))?;
                        is_image = true;
                        ts_ns(&topic, m.timestamp.as_ref(), false)?
                    }
                    MessageKind::CompressedImage => {
                        let m: msg::CompressedImage =
                            prost::Message::decode(payload.clone()).map_err(|e| undecodable(name, &e))?;
                        compressed_format(&m).map_err(|e| invalid(name, &e))?;
                        if m.data.is_empty() {
                            return Err(invalid(name, &"field `data` is empty"));
                        }
                        is_image = true;
                        ts_ns(&topic, m.timestamp.as_ref(), false)?
                    }
                    MessageKind::CameraCalibration => {
                        let m: msg::CameraCalibration =
                            prost::Message::decode(payload.clone()).map_err(|e| undecodable(name, &e))?;
                        if m.k.len() != 9 || m.width == 0 || m.height == 0 {
                            return Err(invalid(
                                name,
                                &format!("{}x{} with {} values in `K` (expected 9)", m.width, m.height, m.k.len()),
                            ));
                        }
                        latch_key = Some(topic.clone());
                        ts_ns(&topic, m.timestamp.as_ref(), false)?
                    }
                    MessageKind::FrameTransforms => {
                        let m: msg::FrameTransforms =
                            prost::Message::decode(payload.clone()).map_err(|e| undecodable(name, &e))?;
                        if m.transforms.is_empty() {
                            return Err(invalid(name, &"no transforms"));
                        }
                        let mut newest = 0;
                        for t in &m.transforms {
                            if t.parent_frame_id.is_empty() || t.child_frame_id.is_empty() {
                                return Err(invalid(name, &"a transform without parent or child frame id"));
                            }
                            newest = newest.max(ts_ns(&topic, t.timestamp.as_ref(), is_static)?);
                        }
                        if is_static {
                            let mut children: Vec<&str> =
                                m.transforms.iter().map(|t| t.child_frame_id.as_str()).collect();
                            children.sort_unstable();
                            latch_key = Some(format!("{topic}#{}", children.join(",")));
                        }
                        newest
                    }
                    MessageKind::FrameTransform => {
                        let m: msg::FrameTransform =
                            prost::Message::decode(payload.clone()).map_err(|e| undecodable(name, &e))?;
                        if is_static {
                            latch_key = Some(format!("{topic}#{}", m.child_frame_id));
                        }
                        ts_ns(&topic, m.timestamp.as_ref(), is_static)?
                    }
                    MessageKind::ImageAnnotations => {
                        let _: msg::ImageAnnotations =
                            prost::Message::decode(payload.clone()).map_err(|e| undecodable(name, &e))?;
                        0
                    }
                };
                (Encoding::Foxglove(kind), stamp)
            }
            None => (Encoding::Raw(zenoh_encoding.to_owned()), 0),
        },
        PayloadEncoding::Json => {
            let v: serde_json::Value = serde_json::from_slice(&payload).map_err(|e| undecodable("json", &e))?;
            let stamp = v.get("stamp_ns").and_then(serde_json::Value::as_u64).unwrap_or(0);
            (Encoding::Json, stamp)
        }
        PayloadEncoding::Other { encoding } => (Encoding::Raw(encoding), 0),
    };
    let publish_time_ns = publish_time(s, &topic, stamp, is_static, receive_ns, true)?;
    Ok(Incoming {
        topic,
        encoding,
        payload,
        log_time_ns: receive_ns,
        publish_time_ns,
        seq: attachment.and_then(msg::parse_seq_attachment),
        publisher: None,
        latch_key,
        is_image,
    })
}

/// Validate one ROS 2 sample (CDR) on `topic` (an MCAP topic, with its
/// leading `/`) and make it recordable. `attachment` is rmw_zenoh's (the
/// bridge sends none): its source timestamp becomes publish_time and its
/// sequence number is counted per publisher GID.
pub fn ingest_ros2(
    s: &IngestSettings,
    topic: &str,
    channel: &std::sync::Arc<crate::ros2::Ros2Channel>,
    payload: Bytes,
    attachment: Option<&[u8]>,
    receive_ns: u64,
) -> Result<Incoming, Rejection> {
    use donkit_schemas::ros2::{self, Ros2Type};
    let ty = channel.ty.as_str();
    let undecodable = |e: &dyn std::fmt::Display| Rejection::Undecodable {
        topic: topic.to_owned(),
        schema: ty.to_owned(),
        reason: e.to_string(),
    };
    let invalid = |e: &dyn std::fmt::Display| Rejection::Invalid {
        topic: topic.to_owned(),
        schema: ty.to_owned(),
        reason: e.to_string(),
    };
    let is_static = topic == topics::TF_STATIC;
    let mut latch_key = None;
    let mut is_image = false;
    let stamp = match Ros2Type::from_name(ty) {
        Some(Ros2Type::Image) => {
            let m = ros2::decode_image(&payload).map_err(|e| undecodable(&e))?;
            RawImageView::new(&m).map_err(|e| invalid(&e))?;
            is_image = true;
            ts_ns(topic, m.timestamp.as_ref(), false)?
        }
        Some(Ros2Type::CompressedImage) => {
            let m = ros2::decode_compressed_image(&payload).map_err(|e| undecodable(&e))?;
            compressed_format(&m).map_err(|e| invalid(&e))?;
            if m.data.is_empty() {
                return Err(invalid(&"field `data` is empty"));
            }
            is_image = true;
            ts_ns(topic, m.timestamp.as_ref(), false)?
        }
        Some(Ros2Type::CameraInfo) => {
            let m = ros2::decode_camera_info(&payload).map_err(|e| undecodable(&e))?;
            if m.width == 0 || m.height == 0 || !(m.k[0] > 0.0 && m.k[4] > 0.0) {
                return Err(invalid(&format!("{}x{} with K = {:?}", m.width, m.height, m.k)));
            }
            latch_key = Some(topic.to_owned());
            ts_ns(topic, m.timestamp.as_ref(), false)?
        }
        Some(Ros2Type::TfMessage) => {
            let m = ros2::decode_tf(&payload).map_err(|e| undecodable(&e))?;
            if m.transforms.is_empty() {
                return Err(invalid(&"no transforms"));
            }
            let mut newest = 0;
            for t in &m.transforms {
                if t.parent_frame_id.is_empty() || t.child_frame_id.is_empty() {
                    return Err(invalid(&"a transform without parent or child frame id"));
                }
                let q = t.rotation.unwrap_or_default();
                let n = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
                if !n.is_finite() || (n - 1.0).abs() > 1e-3 {
                    return Err(invalid(&format!(
                        "the rotation of `{}` → `{}` is not a unit quaternion (norm {n})",
                        t.parent_frame_id, t.child_frame_id
                    )));
                }
                newest = newest.max(ts_ns(topic, t.timestamp.as_ref(), is_static)?);
            }
            if is_static {
                let mut children: Vec<&str> = m.transforms.iter().map(|t| t.child_frame_id.as_str()).collect();
                children.sort_unstable();
                latch_key = Some(format!("{topic}#{}", children.join(",")));
            }
            newest
        }
        Some(Ros2Type::Transform) => {
            // A bare extrinsic (no header, no stamp): checked as a rigid transform.
            ros2::decode_transform(&payload).map_err(|e| undecodable(&e))?;
            0
        }
        Some(Ros2Type::Float32) => {
            ros2::decode_float32(&payload).map_err(|e| undecodable(&e))?;
            0
        }
        None => {
            // A type we carry no decoder for (its definition is known): the
            // encapsulation header at least must be CDR.
            if payload.len() < 4 || payload[0] != 0 || payload[1] > 0x0b {
                return Err(undecodable(&"no CDR encapsulation header"));
            }
            0
        }
    };
    let att = attachment.and_then(|a| ros2::rmw::Attachment::parse(a).ok());
    // publish_time: the source timestamp of the attachment (rosbag2's send
    // time), else the message's own stamp, else the receive time.
    // The per-topic clock offset corrects sensor stamps, not the middleware's send time.
    let sent = att.and_then(|a| u64::try_from(a.source_timestamp_ns).ok()).filter(|&t| t > 0);
    let publish_time_ns = match sent {
        Some(t) => publish_time(s, topic, t, is_static, receive_ns, false)?,
        None => publish_time(s, topic, stamp, is_static, receive_ns, true)?,
    };
    Ok(Incoming {
        topic: topic.to_owned(),
        encoding: Encoding::Ros2(std::sync::Arc::clone(channel)),
        payload,
        log_time_ns: receive_ns,
        publish_time_ns,
        seq: att.and_then(|a| u64::try_from(a.sequence).ok()),
        publisher: att.map(|a| a.gid),
        latch_key,
        is_image,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use donkit_schemas::msg::RawImage;

    fn settings() -> IngestSettings {
        IngestSettings {
            prefix: "cell".into(),
            clock_offset_ns: std::collections::BTreeMap::new(),
            max_future_ns: 60_000_000_000,
        }
    }
    const NOW: u64 = 1_765_000_000_000_000_000;

    fn image(len: usize, stamp: u64) -> Bytes {
        let m = RawImage {
            timestamp: Some(donkit_schemas::timestamp_from_ns(stamp)),
            width: 2,
            height: 2,
            step: 6,
            encoding: "rgb8".into(),
            data: vec![0; len].into(),
            frame_id: "c".into(),
        };
        msg::encode(&m).into()
    }

    #[test]
    fn good_image_is_accepted_with_its_stamp() {
        let enc = MessageKind::RawImage.zenoh_encoding();
        let m = ingest(&settings(), "cell/cam/color/image", &enc, image(12, NOW - 5), Some(&7u64.to_le_bytes()), NOW)
            .unwrap();
        assert_eq!(
            (m.topic.as_str(), m.publish_time_ns, m.log_time_ns, m.seq),
            ("/cam/color/image", NOW - 5, NOW, Some(7))
        );
        assert!(m.is_image);
    }

    #[test]
    fn bad_input_is_rejected_with_topic_and_reason() {
        let enc = MessageKind::RawImage.zenoh_encoding();
        let e = ingest(&settings(), "cell/cam/color/image", &enc, image(11, NOW), None, NOW).unwrap_err();
        assert_eq!(e.label(), "invalid");
        assert!(e.to_string().contains("/cam/color/image") && e.to_string().contains("data"), "{e}");
        let e =
            ingest(&settings(), "cell/cam/color/image", &enc, Bytes::from_static(&[0xff; 9]), None, NOW).unwrap_err();
        assert_eq!(e.label(), "undecodable");
        let e = ingest(&settings(), "cell/cam/color/image", &enc, image(12, NOW + 3_600_000_000_000), None, NOW)
            .unwrap_err();
        assert_eq!(e.label(), "timestamp");
        let e = ingest(&settings(), "cell/cam/color/image", &enc, image(12, 0), None, NOW).unwrap_err();
        assert_eq!(e.label(), "timestamp");
        let e = ingest(&settings(), "other/x", &enc, image(12, NOW), None, NOW).unwrap_err();
        assert_eq!(e.label(), "bad_key");
        let e = ingest(&settings(), "cell/j", "application/json", Bytes::from_static(b"{no"), None, NOW).unwrap_err();
        assert_eq!(e.label(), "undecodable");
    }

    #[test]
    fn other_encodings_pass_as_raw() {
        let m = ingest(&settings(), "cell/log", "text/plain", Bytes::from_static(b"hi"), None, NOW).unwrap();
        assert_eq!(m.encoding, Encoding::Raw("text/plain".into()));
        assert_eq!(m.publish_time_ns, NOW);
        let m =
            ingest(&settings(), "cell/x", "application/protobuf;my.Custom", Bytes::from_static(b"\x08\x01"), None, NOW)
                .unwrap();
        assert_eq!(m.encoding, Encoding::Raw("application/protobuf;my.Custom".into()));
    }

    #[test]
    fn static_transforms_latch_by_child_frames_and_may_have_zero_stamps() {
        let t = donkit_schemas::geom::Pose::IDENTITY.to_frame_transform("world", "base", 0);
        let mut t2 = t.clone();
        t2.timestamp = None;
        let p: Bytes = msg::encode(&msg::FrameTransforms { transforms: vec![t2] }).into();
        let enc = MessageKind::FrameTransforms.zenoh_encoding();
        let m = ingest(&settings(), "cell/tf_static", &enc, p.clone(), None, NOW).unwrap();
        assert_eq!(m.latch_key.as_deref(), Some("/tf_static#base"));
        assert_eq!(m.publish_time_ns, 0);
        assert!(ingest(&settings(), "cell/tf", &enc, p, None, NOW).is_err(), "dynamic tf needs a stamp");
    }

    #[test]
    fn clock_offsets_apply_per_topic() {
        let mut s = settings();
        s.clock_offset_ns.insert("/cam/color/image".into(), -1000);
        let enc = MessageKind::RawImage.zenoh_encoding();
        let m = ingest(&s, "cell/cam/color/image", &enc, image(12, NOW), None, NOW).unwrap();
        assert_eq!(m.publish_time_ns, NOW - 1000);
    }
}
