//! The simulated cell on Zenoh: publishes a [`SimScene`]'s messages with
//! the conventions of recording.md (protobuf payloads with
//! `application/protobuf;<schema>` encodings, congestion control *block*
//! for images, *drop* and a higher priority for the robot pose, sequence
//! numbers as attachments, static transforms re-published periodically so
//! a recorder that starts later still gets them), or as the cell's ROS 2
//! drivers do through rmw_zenoh or zenoh-bridge-ros2dds ([`CellPublisher::open_ros2`]).

use donkit_recorder::ros2::Ros2Style;
use donkit_schemas::msg::MessageKind;
use donkit_schemas::topics;
use donkit_sim::cell::{Payload, SimMessage, SimScene};
use std::collections::{BTreeMap, HashMap};
use std::time::{Duration, Instant};
use thiserror::Error;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::Wait;

/// Publishing failed.
#[derive(Debug, Error)]
#[error("zenoh: {what}: {reason}")]
pub struct PublishError {
    /// What was being done.
    pub what: String,
    /// Zenoh's message.
    pub reason: String,
}

fn zerr(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> PublishError {
    let what = what.into();
    move |e| PublishError { what, reason: e.to_string() }
}

/// Pacing and latching of a published scene.
#[derive(Debug, Clone, Copy)]
pub struct PublishOptions {
    /// Playback speed against the message stamps (1 = real time, 0 = as fast as possible).
    pub speed: f64,
    /// Re-publish the latest static transforms this often (wall time).
    pub latch_period: Duration,
    /// Wait this long for a subscriber before the first message of each topic.
    pub wait_for_subscriber: Duration,
    /// Stamp messages with the current wall clock (live cell) instead of the
    /// simulator's deterministic clock.
    pub live_clock: bool,
}

impl Default for PublishOptions {
    fn default() -> Self {
        Self {
            speed: 1.0,
            latch_period: Duration::from_secs(1),
            wait_for_subscriber: Duration::from_secs(5),
            live_clock: false,
        }
    }
}

/// What was published: per message (topic, publish stamp, blake3 of payload).
#[derive(Debug, Clone, Default)]
pub struct Published {
    /// Every message, in order.
    pub messages: Vec<(String, u64, [u8; 32])>,
    /// Messages per topic.
    pub per_topic: BTreeMap<String, u64>,
    /// Payload bytes.
    pub bytes: u64,
}

struct Stream {
    publisher: zenoh::pubsub::Publisher<'static>,
    seq: u64,
}

/// A ROS 2 topic as its driver publishes it.
struct Ros2Stream {
    publisher: Ros2Publisher,
    seq: i64,
    gid: [u8; 16],
    _token: zenoh::liveliness::LivelinessToken,
}

enum Ros2Publisher {
    Plain(zenoh::pubsub::Publisher<'static>),
    /// Transient local (`/tf_static`): a cache for late joiners.
    Cached(zenoh_ext::AdvancedPublisher<'static>),
}

/// A Zenoh publisher of simulated messages.
pub struct CellPublisher {
    session: zenoh::Session,
    prefix: String,
    streams: HashMap<String, Stream>,
    /// Publish as ROS 2 drivers do (rmw_zenoh or the bridge) instead of our conventions.
    ros2: Option<Ros2Style>,
    ros2_streams: HashMap<String, Ros2Stream>,
}

impl CellPublisher {
    /// Open a session.
    pub fn open(config: zenoh::Config, prefix: &str) -> Result<Self, PublishError> {
        let session = zenoh::open(config).wait().map_err(zerr("open session"))?;
        Ok(Self {
            session,
            prefix: prefix.to_owned(),
            streams: HashMap::new(),
            ros2: None,
            ros2_streams: HashMap::new(),
        })
    }

    /// Open a session that publishes the cameras and transforms as their
    /// ROS 2 drivers do through `style` (see [`crate::ros2cell`]); the bin
    /// camera's trigger stays in our conventions under `prefix`. Timestamping
    /// is enabled, as rmw_zenoh configures it (cached publishers need it).
    pub fn open_ros2(mut config: zenoh::Config, prefix: &str, style: Ros2Style) -> Result<Self, PublishError> {
        config.insert_json5("timestamping/enabled", "true").map_err(zerr("timestamping/enabled"))?;
        let mut p = Self::open(config, prefix)?;
        p.ros2 = Some(style);
        Ok(p)
    }

    fn ros2_stream(
        &mut self,
        style: Ros2Style,
        topic: &str,
        ty: donkit_schemas::ros2::Ros2Type,
        wait: Duration,
    ) -> Result<&mut Ros2Stream, PublishError> {
        use donkit_schemas::ros2::msgdef::type_hash;
        use donkit_schemas::ros2::rmw::{BridgeToken, EntityKind, RmwKey, RmwToken};
        use zenoh_ext::{AdvancedPublisherBuilderExt as _, CacheConfig};
        if !self.ros2_streams.contains_key(topic) {
            let hash = type_hash(ty.name()).unwrap_or("RIHS01_unknown").to_owned();
            let latched = topic == topics::TF_STATIC;
            let zid = self.session.zid().to_string();
            let (key, token) = match style {
                Ros2Style::RmwZenoh => {
                    let key =
                        RmwKey { domain: 0, topic: topic.to_owned(), ty: ty.name().to_owned(), hash: hash.clone() }
                            .to_key();
                    let node = if topic.starts_with("/tf") { "robot_state_publisher" } else { "camera" };
                    let qos = if latched { "1:1:1,1:,:,:,," } else { "1:2:1,10:,:,:,," };
                    let t = RmwToken {
                        kind: EntityKind::Publisher,
                        domain: 0,
                        topic: topic.to_owned(),
                        ty: ty.name().to_owned(),
                        hash,
                        qos: qos.to_owned(),
                    };
                    (key, t.to_key(&zid, node, self.ros2_streams.len() as u64 + 1))
                }
                Ros2Style::Bridge => {
                    let key = topic.trim_start_matches('/').to_owned();
                    let t = BridgeToken { key: key.clone(), ty: ty.name().to_owned(), qos: String::new() };
                    (key, t.to_key(&zid))
                }
            };
            let is_tf = topic == topics::TF;
            let publisher = if latched {
                let p = self
                    .session
                    .declare_publisher(key.clone())
                    .cache(CacheConfig::default().max_samples(1))
                    .publisher_detection()
                    .wait()
                    .map_err(zerr(format!("declare cached publisher {key}")))?;
                Ros2Publisher::Cached(p)
            } else {
                let p = self
                    .session
                    .declare_publisher(key.clone())
                    .congestion_control(if is_tf { CongestionControl::Drop } else { CongestionControl::Block })
                    .priority(if is_tf { Priority::InteractiveHigh } else { Priority::DataLow })
                    .wait()
                    .map_err(zerr(format!("declare publisher {key}")))?;
                Ros2Publisher::Plain(p)
            };
            let token =
                self.session.liveliness().declare_token(token).wait().map_err(zerr(format!("token of {topic}")))?;
            if let Ros2Publisher::Plain(p) = &publisher {
                let t0 = Instant::now();
                while t0.elapsed() < wait && !p.matching_status().wait().is_ok_and(|s| s.matching()) {
                    std::thread::sleep(Duration::from_millis(10));
                }
            }
            let gid = *blake3::hash(topic.as_bytes()).as_bytes();
            let gid: [u8; 16] = gid[..16].try_into().expect("16 bytes");
            self.ros2_streams.insert(topic.to_owned(), Ros2Stream { publisher, seq: 0, gid, _token: token });
        }
        Ok(self.ros2_streams.get_mut(topic).expect("inserted above"))
    }

    /// The session.
    #[must_use]
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    fn stream(&mut self, topic: &str, payload: Payload, wait: Duration) -> Result<&mut Stream, PublishError> {
        if !self.streams.contains_key(topic) {
            let key = topics::key_from_topic(&self.prefix, topic)
                .map_err(|e| PublishError { what: format!("topic {topic}"), reason: e.to_string() })?;
            let encoding = match payload {
                Payload::Protobuf(k) => k.zenoh_encoding(),
                Payload::Json => donkit_schemas::msg::ZENOH_JSON.to_owned(),
            };
            let is_tf = topic == topics::TF;
            let is_image = matches!(payload, Payload::Protobuf(MessageKind::RawImage | MessageKind::CompressedImage));
            let publisher = self
                .session
                .declare_publisher(key.clone())
                .encoding(encoding)
                .congestion_control(if is_tf { CongestionControl::Drop } else { CongestionControl::Block })
                .priority(if is_tf {
                    Priority::InteractiveHigh
                } else if is_image {
                    Priority::DataLow
                } else {
                    Priority::Data
                })
                .wait()
                .map_err(zerr(format!("declare publisher {key}")))?;
            let t0 = Instant::now();
            while t0.elapsed() < wait {
                if publisher.matching_status().wait().is_ok_and(|s| s.matching()) {
                    break;
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            self.streams.insert(topic.to_owned(), Stream { publisher, seq: 0 });
        }
        Ok(self.streams.get_mut(topic).expect("inserted above"))
    }

    /// Publish one message with its sequence number attached (in ROS 2
    /// mode: as its driver would, with rmw_zenoh's attachment).
    pub fn publish(&mut self, m: &SimMessage, wait: Duration) -> Result<(), PublishError> {
        if let Some(style) = self.ros2 {
            if let Some((topic, ty, cdr)) = crate::ros2cell::convert(m) {
                let s = self.ros2_stream(style, &topic, ty, wait)?;
                s.seq += 1;
                let att = (style == Ros2Style::RmwZenoh).then(|| {
                    donkit_schemas::ros2::rmw::Attachment {
                        sequence: s.seq,
                        source_timestamp_ns: i64::try_from(donkit_recorder::daemon::now_ns()).unwrap_or(i64::MAX),
                        gid: s.gid,
                    }
                    .to_bytes()
                });
                let put = match &s.publisher {
                    Ros2Publisher::Plain(p) => {
                        let b = p.put(cdr);
                        match att {
                            Some(a) => b.attachment(a).wait(),
                            None => b.wait(),
                        }
                    }
                    Ros2Publisher::Cached(p) => {
                        let b = p.put(cdr);
                        match att {
                            Some(a) => b.attachment(a).wait(),
                            None => b.wait(),
                        }
                    }
                };
                return put.map_err(zerr(format!("put {topic}")));
            }
        }
        let s = self.stream(&m.topic, m.payload, wait)?;
        let seq = s.seq;
        s.seq += 1;
        s.publisher
            .put(m.data.clone())
            .attachment(donkit_schemas::msg::seq_attachment(seq).to_vec())
            .wait()
            .map_err(zerr(format!("put {}", m.topic)))
    }

    /// Publish a whole scene, paced by its stamps.
    pub fn publish_scene(&mut self, sim: &SimScene, opts: PublishOptions) -> Result<Published, PublishError> {
        let mut out = Published::default();
        let t0 = Instant::now();
        let mut first_stamp = None;
        let mut last_static: Option<SimMessage> = None;
        let mut last_latch = Instant::now();
        let offset = if opts.live_clock {
            let now = donkit_recorder::daemon::now_ns();
            Some(i128::from(now.saturating_sub(sim.frame_stamp_ns(0))))
        } else {
            None
        };
        for mut m in sim.messages() {
            if let Some(off) = offset {
                m = restamp(&m, off);
            }
            let first = *first_stamp.get_or_insert(m.stamp_ns);
            if opts.speed > 0.0 {
                let due = Duration::from_nanos(m.stamp_ns.saturating_sub(first)).div_f64(opts.speed);
                if let Some(rest) = due.checked_sub(t0.elapsed()) {
                    std::thread::sleep(rest);
                }
            }
            if m.topic == topics::TF_STATIC {
                // ROS 2 drivers publish it once, through a cache for late joiners.
                last_static = self.ros2.is_none().then(|| m.clone());
            } else if last_latch.elapsed() >= opts.latch_period {
                if let Some(s) = &last_static {
                    self.publish(s, opts.wait_for_subscriber)?;
                    out.record(s);
                }
                last_latch = Instant::now();
            }
            self.publish(&m, opts.wait_for_subscriber)?;
            out.record(&m);
        }
        Ok(out)
    }

    /// Close the session.
    pub fn close(self) {
        drop(self.streams);
        drop(self.ros2_streams);
        let _ = self.session.close().wait();
    }
}

impl Published {
    fn record(&mut self, m: &SimMessage) {
        self.messages.push((m.topic.clone(), m.stamp_ns, *blake3::hash(&m.data).as_bytes()));
        *self.per_topic.entry(m.topic.clone()).or_default() += 1;
        self.bytes += m.data.len() as u64;
    }
}

/// Shift a message's timestamps by `offset_ns` (re-encoding it).
fn restamp(m: &SimMessage, offset_ns: i128) -> SimMessage {
    use donkit_schemas::msg::{self, CameraCalibration, CompressedImage, FrameTransforms, RawImage};
    let shift = |ts: &mut Option<msg::Timestamp>| {
        if let Some(t) = ts.as_mut() {
            let ns = u64::try_from((i128::from(t.total_nanos()) + offset_ns).max(0)).unwrap_or(u64::MAX);
            *t = donkit_schemas::timestamp_from_ns(ns);
        }
    };
    let stamp_ns = u64::try_from((i128::from(m.stamp_ns) + offset_ns).max(0)).unwrap_or(u64::MAX);
    let data = match m.payload {
        Payload::Protobuf(MessageKind::RawImage) => {
            let mut x: RawImage = prost::Message::decode(&m.data[..]).expect("simulator output decodes");
            shift(&mut x.timestamp);
            msg::encode(&x)
        }
        Payload::Protobuf(MessageKind::CompressedImage) => {
            let mut x: CompressedImage = prost::Message::decode(&m.data[..]).expect("simulator output decodes");
            shift(&mut x.timestamp);
            msg::encode(&x)
        }
        Payload::Protobuf(MessageKind::CameraCalibration) => {
            let mut x: CameraCalibration = prost::Message::decode(&m.data[..]).expect("simulator output decodes");
            shift(&mut x.timestamp);
            msg::encode(&x)
        }
        Payload::Protobuf(MessageKind::FrameTransforms) => {
            let mut x: FrameTransforms = prost::Message::decode(&m.data[..]).expect("simulator output decodes");
            x.transforms.iter_mut().for_each(|t| shift(&mut t.timestamp));
            msg::encode(&x)
        }
        Payload::Json => {
            let mut v: serde_json::Value = serde_json::from_slice(&m.data).expect("simulator JSON parses");
            v["stamp_ns"] = serde_json::json!(stamp_ns);
            v.to_string().into_bytes()
        }
        Payload::Protobuf(_) => m.data.clone(),
    };
    SimMessage { topic: m.topic.clone(), payload: m.payload, stamp_ns, data }
}
