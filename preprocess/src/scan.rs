//! Pass 1 over a scene: stream every message once, validate the images,
//! hash the frames, and build the frame table (where each frame is, its
//! depth partner and calibration), without keeping pixels.

pub use crate::calib::Calib;
use crate::depthstream::{DepthFacts, DepthStream};
use crate::error::InputError;
use crate::mcapread::{ChannelInfo, Msg};
use crate::msgs::{self, Codec};
use crate::recording::Recording;
use crate::scene::Scene;
use crate::settings::ShardSettings;
use crate::streams::SensorTopic;
use crate::tf::TransformBuffer;
use donkit_schemas::calib::Distortion;
use donkit_schemas::image::{compressed_format, frame_hash_compressed, frame_hash_raw, CompressedFormat, RawImageView};
use donkit_schemas::msg;
use donkit_schemas::topics::StreamRole;
use std::collections::{BTreeMap, HashMap};

/// Where a message is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Loc {
    /// Index of the file in the scene.
    pub file: usize,
    /// Chunk offset.
    pub chunk: u64,
    /// Ordinal in the chunk.
    pub ordinal: u32,
}

/// How the colour pixels are stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ColorStore {
    /// A raw image (encoded as PNG in the shard).
    Raw,
    /// Compressed bytes (passed through).
    Compressed(CompressedFormat),
}

/// A depth image (registered, or to be registered into the colour camera
/// by its stream, `crate::depthstream`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DepthRef {
    /// Its stream (index into [`ScanResult::depth_streams`]).
    pub stream: u16,
    /// Where.
    pub loc: Loc,
    /// How the message is encoded.
    pub codec: Codec,
    /// Unit.
    pub unit: donkit_schemas::image::DepthUnit,
    /// Size.
    pub width: u32,
    /// Size.
    pub height: u32,
}

/// One colour frame.
#[derive(Debug, Clone)]
pub struct FrameRec {
    /// Where the colour message is.
    pub loc: Loc,
    /// How the colour message is encoded.
    pub codec: Codec,
    /// Topic.
    pub topic: String,
    /// Camera name (first topic segment).
    pub camera: String,
    /// Optical frame id.
    pub frame_id: String,
    /// The message's own timestamp.
    pub stamp_ns: u64,
    /// log_time.
    pub log_time_ns: u64,
    /// Content hash (dataset.md).
    pub hash: [u8; 32],
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// Storage.
    pub store: ColorStore,
    /// Registered depth, if paired.
    pub depth: Option<DepthRef>,
    /// Calibration in force (index into the scene's calibrations of this camera).
    pub calib: Option<usize>,
    /// Stills: bin configuration from the trigger.
    pub config: Option<String>,
    /// Resolved camera pose (sequences), row-major 4×4 `world_from_camera`.
    pub world_from_camera: Option<[[f64; 4]; 4]>,
    /// Why the pose is missing, if it is.
    pub pose_error: Option<String>,
}

/// The frame table of a scene.
#[derive(Debug, Default)]
pub struct ScanResult {
    /// Unique frames in frame-index order.
    pub frames: Vec<FrameRec>,
    /// Exact duplicates removed within the scene.
    pub duplicates: u64,
    /// Calibrations per camera, in stamp order (deduplicated).
    pub calibs: HashMap<String, Vec<Calib>>,
    /// Colour frames without a depth partner (sequences).
    pub unpaired: u64,
    /// The depth streams, in topic order.
    pub depth_streams: Vec<DepthStream>,
    /// Notes for the user (depth too far from its colour, streams registered).
    pub notes: Vec<String>,
}

/// What the scan saw of one depth topic.
struct DepthTopic {
    file: usize,
    camera: String,
    frame_id: String,
    encoding: donkit_schemas::image::PixelEncoding,
    size: (u32, u32),
    first_stamp_ns: u64,
    messages: u64,
    valid: u64,
}

/// A calibration message, checked, appended unless it repeats the last
/// at a later stamp. One that arrives with an earlier stamp than the last
/// (a latched copy from before the scene, re-sent at its start, as the
/// recorder and `ros2 bag` do) is kept, so the earliest stamp of a
/// calibration survives [`settle_calibs`].
fn push_calib(list: &mut Vec<Calib>, c: &msg::CameraCalibration, stamp_ns: u64) -> Result<(), String> {
    if c.k.len() != 9 {
        return Err(format!("field `K`: {} values, expected 9", c.k.len()));
    }
    Distortion::parse(&c.distortion_model, &c.d).map_err(|e| e.to_string())?;
    let calib = Calib {
        stamp_ns,
        k: c.k[..9].try_into().expect("9 values"),
        d: c.d.clone(),
        model: c.distortion_model.clone(),
        width: c.width,
        height: c.height,
    };
    if !list.last().is_some_and(|l| l.stamp_ns <= stamp_ns && l.same_as(&calib)) {
        list.push(calib);
    }
    Ok(())
}

/// In stamp order, each calibration once from the first stamp it was seen at.
fn settle_calibs(list: &mut Vec<Calib>) {
    list.sort_by_key(|c| c.stamp_ns);
    list.dedup_by(|later, earlier| earlier.same_as(later));
}

/// How a depth image is found for a colour frame: by the colour image's
/// `frame_id` (registered depth shares it), or by camera (depth in the
/// depth sensor's own frame).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
enum PairKey {
    Frame(String),
    Camera(String),
}

fn image_dims(data: &[u8], fmt: CompressedFormat) -> Result<(u32, u32), image::ImageError> {
    let f = match fmt {
        CompressedFormat::Png => image::ImageFormat::Png,
        CompressedFormat::Jpeg => image::ImageFormat::Jpeg,
    };
    image::ImageReader::with_format(std::io::Cursor::new(data), f).into_dimensions()
}

/// Scan a scene. `tf` receives every transform (for pose resolution and
/// the depth→colour extrinsic).
pub fn scan(scene: &Scene, s: &ShardSettings, tf: &mut TransformBuffer) -> Result<ScanResult, InputError> {
    let mut frames: Vec<FrameRec> = Vec::new();
    // (depth topic, frame_id, stamp, where): paired once the streams are decided.
    let mut depth_msgs: Vec<(u16, String, u64, DepthRef)> = Vec::new();
    let mut calibs: HashMap<String, Vec<Calib>> = HashMap::new();
    let mut depth_calibs: HashMap<String, Vec<Calib>> = HashMap::new();
    let mut extrinsics: BTreeMap<String, (String, donkit_schemas::geom::Pose)> = BTreeMap::new();
    let mut units: BTreeMap<String, (String, f64)> = BTreeMap::new();
    let mut triggers: HashMap<String, Vec<(u64, String)>> = HashMap::new();
    let mut depth_topics: BTreeMap<String, DepthTopic> = BTreeMap::new();
    let mut topic_index: Vec<String> = Vec::new();
    for (fi, input) in scene.files.iter().enumerate() {
        let mut f = Recording::open(&input.path)?;
        let path = input.path.clone();
        f.for_each_message(|ch: &ChannelInfo, m: Msg| {
            let bad = |reason: String| InputError::BadMessage {
                path: path.clone(),
                topic: ch.topic.clone(),
                log_time_ns: m.log_time,
                reason,
            };
            let role = scene.streams.role(&ch.topic);
            let loc = Loc { file: fi, chunk: m.chunk_offset, ordinal: m.ordinal };
            let codec = Codec::of(ch);
            match &role {
                StreamRole::ColorImage { camera } => {
                    let (hash, width, height, store, frame_id, stamp) = match codec {
                        Some(c) if msgs::is_raw_image(c) => {
                            let img = msgs::raw_image(c, &m.data).map_err(|e| bad(e.to_string()))?;
                            let v = RawImageView::new(&img).map_err(|e| bad(e.to_string()))?;
                            let v = v.require_color().map_err(|e| bad(e.to_string()))?;
                            (frame_hash_raw(&v), v.width, v.height, ColorStore::Raw, img.frame_id.clone(), img.timestamp.as_ref().map(msg::Timestamp::total_nanos))
                        }
                        Some(c) if msgs::is_compressed_image(c) => {
                            let img = msgs::compressed_image(c, &m.data).map_err(|e| bad(e.to_string()))?;
                            let fmt = compressed_format(&img).map_err(|e| bad(e.to_string()))?;
                            let (w, h) = image_dims(&img.data, fmt).map_err(|e| bad(format!("undecodable {} image: {e}", fmt.extension())))?;
                            (frame_hash_compressed(&img.data), w, h, ColorStore::Compressed(fmt), img.frame_id.clone(), img.timestamp.as_ref().map(msg::Timestamp::total_nanos))
                        }
                        _ => {
                            return Err(bad(format!(
                                "unsupported image message: {} (expected protobuf foxglove.RawImage or foxglove.CompressedImage, cdr sensor_msgs/msg/Image or sensor_msgs/msg/CompressedImage, or ros1 sensor_msgs/Image or sensor_msgs/CompressedImage)",
                                msgs::describe(ch)
                            )))
                        }
                    };
                    let stamp_ns = stamp.filter(|&s| s > 0).unwrap_or(m.publish_time);
                    frames.push(FrameRec {
                        loc,
                        codec: codec.expect("matched above"),
                        topic: ch.topic.clone(),
                        camera: camera.clone(),
                        frame_id,
                        stamp_ns,
                        log_time_ns: m.log_time,
                        hash,
                        width,
                        height,
                        store,
                        depth: None,
                        calib: None,
                        config: None,
                        world_from_camera: None,
                        pose_error: None,
                    });
                }
                StreamRole::DepthImage { camera } => {
                    let Some(c) = codec.filter(|&c| msgs::is_raw_image(c)) else {
                        return Err(bad(format!(
                            "depth must be a raw image (protobuf foxglove.RawImage, cdr sensor_msgs/msg/Image or ros1 sensor_msgs/Image), found {}",
                            msgs::describe(ch)
                        )));
                    };
                    let img = msgs::raw_image(c, &m.data).map_err(|e| bad(e.to_string()))?;
                    let v = RawImageView::new(&img).map_err(|e| bad(e.to_string()))?;
                    let d = v.require_depth().map_err(|e| bad(e.to_string()))?;
                    let stamp = img.timestamp.as_ref().map_or(m.publish_time, msg::Timestamp::total_nanos);
                    let encoding = d.raw().encoding;
                    let seen = depth_topics.entry(ch.topic.clone()).or_insert_with(|| DepthTopic {
                        file: fi,
                        camera: camera.clone(),
                        frame_id: img.frame_id.clone(),
                        encoding,
                        size: (d.width(), d.height()),
                        first_stamp_ns: stamp,
                        messages: 0,
                        valid: 0,
                    });
                    if seen.encoding != encoding || seen.size != (d.width(), d.height()) {
                        return Err(bad(format!(
                            "depth image {}×{} {} after {}×{} {} on the same topic",
                            d.width(),
                            d.height(),
                            encoding.as_str(),
                            seen.size.0,
                            seen.size.1,
                            seen.encoding.as_str()
                        )));
                    }
                    seen.messages += 1;
                    if has_valid_depth(&d) {
                        seen.valid += 1;
                    }
                    let id = topic_index.iter().position(|t| *t == ch.topic).unwrap_or_else(|| {
                        topic_index.push(ch.topic.clone());
                        topic_index.len() - 1
                    });
                    let stream = u16::try_from(id).map_err(|_| bad("more than 65535 depth topics".into()))?;
                    depth_msgs.push((
                        stream,
                        img.frame_id.clone(),
                        stamp,
                        DepthRef { stream, loc, codec: c, unit: d.unit, width: d.width(), height: d.height() },
                    ));
                }
                StreamRole::ColorInfo { camera } | StreamRole::DepthInfo { camera } => {
                    if let Some(c) = codec.and_then(|c| msgs::calibration(c, &m.data)) {
                        let c = c.map_err(|e| bad(e.to_string()))?;
                        let stamp_ns = c.timestamp.as_ref().map_or(m.publish_time, msg::Timestamp::total_nanos);
                        let list = if matches!(role, StreamRole::ColorInfo { .. }) { &mut calibs } else { &mut depth_calibs };
                        push_calib(list.entry(camera.clone()).or_default(), &c, stamp_ns).map_err(bad)?;
                    }
                }
                StreamRole::Trigger { camera } => {
                    if let Ok(v) = serde_json::from_slice::<serde_json::Value>(&m.data) {
                        if let Some(c) = v.get("config") {
                            let c = c.as_str().map_or_else(|| c.to_string(), str::to_owned);
                            triggers.entry(camera.clone()).or_default().push((m.publish_time, c));
                        }
                    }
                }
                StreamRole::Tf | StreamRole::TfStatic => {
                    let is_static = role == StreamRole::TfStatic;
                    if let Some(t) = codec.and_then(|c| msgs::transforms(c, &m.data)) {
                        for x in &t.map_err(|e| bad(e.to_string()))? {
                            tf.add(x, is_static).map_err(|e| bad(e.to_string()))?;
                        }
                    }
                }
                StreamRole::Other => match scene.streams.sensor_topic(&ch.topic) {
                    Some(SensorTopic::DepthExtrinsic { camera }) => {
                        let Some(p) = codec.and_then(|c| msgs::extrinsic(c, &m.data)) else {
                            return Err(bad(format!(
                                "the depth→colour extrinsic must be geometry_msgs/Transform, found {}",
                                msgs::describe(ch)
                            )));
                        };
                        let p = p.map_err(|e| bad(e.to_string()))?;
                        extrinsics.entry(camera.clone()).or_insert((ch.topic.clone(), p));
                    }
                    Some(SensorTopic::DepthUnits { camera }) => {
                        let Some(v) = codec.and_then(|c| msgs::float32(c, &m.data)) else {
                            return Err(bad(format!(
                                "the depth unit must be std_msgs/Float32, found {}",
                                msgs::describe(ch)
                            )));
                        };
                        let v = v.map_err(|e| bad(e.to_string()))?;
                        if !(v.is_finite() && v > 0.0) {
                            return Err(bad(format!(
                                "depth unit {v} m per unit: the depth images cannot be read in metres (set the unit with --depth-unit-m)"
                            )));
                        }
                        let u = crate::depthstream::f32_decimal(v);
                        let first = units.entry(camera.clone()).or_insert((ch.topic.clone(), u));
                        if first.1 != u {
                            return Err(bad(format!("depth unit {u} m after {} m: it changes within the recording", first.1)));
                        }
                    }
                    None => {}
                },
            }
            Ok(())
        })?;
    }
    for (topic, t) in &depth_topics {
        if t.valid == 0 {
            return Err(InputError::BadMessage {
                path: scene.files[t.file].path.clone(),
                topic: topic.clone(),
                log_time_ns: 0,
                reason: format!(
                    "all {} depth images have no valid depth (every pixel 0, NaN or non-finite): is this the registered depth topic, in the unit its encoding says?",
                    t.messages
                ),
            });
        }
    }
    // Frame order: (publish time, log time, hash); exact duplicates removed.
    frames.sort_by_key(|a| (a.stamp_ns, a.log_time_ns, a.hash));
    let mut seen = std::collections::HashSet::new();
    let before = frames.len();
    frames.retain(|f| seen.insert(f.hash));
    let duplicates = (before - frames.len()) as u64;
    for list in calibs.values_mut().chain(depth_calibs.values_mut()) {
        settle_calibs(list);
    }
    for t in triggers.values_mut() {
        t.sort();
    }
    // The depth streams, decided once each.
    let mut depth_streams = Vec::with_capacity(topic_index.len());
    let mut notes = Vec::new();
    for topic in &topic_index {
        let t = &depth_topics[topic];
        let first_color = frames.iter().find(|f| f.camera == t.camera);
        let color_frame_id = first_color.map(|f| f.frame_id.as_str());
        let extrinsic_tf = color_frame_id.filter(|c| *c != t.frame_id).map(|c| {
            if tf.is_empty() {
                Err("the scene has no transforms".to_owned())
            } else {
                tf.between(c, &t.frame_id, t.first_stamp_ns, s.max_tf_gap_ns).map_err(|e| e.to_string())
            }
        });
        let facts = DepthFacts {
            topic,
            camera: &t.camera,
            frame_id: &t.frame_id,
            encoding: t.encoding,
            size: t.size,
            unregistered_by_name: scene.streams.unregistered_by_name(topic),
            depth_calib: depth_calibs.get(&t.camera).and_then(|l| l.first()),
            color_calib: calibs.get(&t.camera).and_then(|l| l.first()),
            color_frame_id,
            color_size: first_color.map(|f| (f.width, f.height)),
            extrinsic_topic: extrinsics.get(&t.camera).map(|(t, p)| (t.as_str(), *p)),
            extrinsic_tf,
            unit_topic: units.get(&t.camera).map(|(t, u)| (t.as_str(), *u)),
        };
        let d = DepthStream::decide(&facts, &s.depth).map_err(|reason| InputError::BadMessage {
            path: scene.files[t.file].path.clone(),
            topic: topic.clone(),
            log_time_ns: 0,
            reason,
        })?;
        if d.register {
            notes.push(format!("`{topic}` is registered into camera `{}`: {}", d.camera, d.reason));
        }
        depth_streams.push(d);
    }
    let mut depths: BTreeMap<PairKey, BTreeMap<u64, DepthRef>> = BTreeMap::new();
    for (stream, frame_id, stamp, r) in depth_msgs {
        let d = &depth_streams[usize::from(stream)];
        let key = if d.register { PairKey::Camera(d.camera.clone()) } else { PairKey::Frame(frame_id) };
        depths.entry(key).or_default().entry(stamp).or_insert(r);
    }
    let mut unpaired = 0;
    let mut nearest_missed: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for f in &mut frames {
        let keys = [PairKey::Frame(f.frame_id.clone()), PairKey::Camera(f.camera.clone())];
        let found = keys.iter().filter_map(|k| depths.get(k)).map(|m| nearest(m, f.stamp_ns)).find_map(|x| x);
        f.depth = found.filter(|(gap, _)| *gap <= s.depth_tolerance_ns).map(|(_, d)| d);
        if f.depth.is_none() {
            unpaired += 1;
            if let Some((gap, _)) = found {
                nearest_missed.entry(f.camera.clone()).or_default().push(gap);
            }
        }
        f.calib = calibs.get(&f.camera).and_then(|l| l.iter().rposition(|c| c.stamp_ns <= f.stamp_ns));
        f.config = triggers.get(&f.camera).and_then(|l| {
            let i = l.partition_point(|(s, _)| *s <= f.stamp_ns);
            i.checked_sub(1).map(|i| l[i].1.clone())
        });
        if f.depth.is_some_and(|d| depth_streams[usize::from(d.stream)].register) && f.calib.is_none() {
            return Err(InputError::BadMessage {
                path: scene.files[f.loc.file].path.clone(),
                topic: f.topic.clone(),
                log_time_ns: f.log_time_ns,
                reason: format!(
                    "its depth must be registered into camera `{}`, which has no calibration at {} ns",
                    f.camera, f.stamp_ns
                ),
            });
        }
    }
    for (camera, mut gaps) in nearest_missed {
        gaps.sort_unstable();
        notes.push(format!(
            "{} colour frames of camera `{camera}` have depth only farther than the depth tolerance ({} ms): the \
             median gap to the nearest depth image is {:.1} ms (--depth-tolerance-ms pairs them)",
            gaps.len(),
            ms(s.depth_tolerance_ns),
            ms(gaps[gaps.len() / 2])
        ));
    }
    Ok(ScanResult { frames, duplicates, calibs, unpaired, depth_streams, notes })
}

/// Nanoseconds as milliseconds, for notes.
#[allow(clippy::cast_precision_loss, reason = "a figure for the user, not a stamp")]
fn ms(ns: u64) -> f64 {
    ns as f64 / 1e6
}

/// The depth image nearest to `stamp_ns` (the earlier on a tie), with its gap.
fn nearest(m: &BTreeMap<u64, DepthRef>, stamp_ns: u64) -> Option<(u64, DepthRef)> {
    let after = m.range(stamp_ns..).next().map(|(s, d)| (s - stamp_ns, *d));
    let before = m.range(..stamp_ns).next_back().map(|(s, d)| (stamp_ns - s, *d));
    match (before, after) {
        (Some(b), Some(a)) => Some(if b.0 <= a.0 { b } else { a }),
        (b, a) => b.or(a),
    }
}

/// True if any pixel has a return (stops at the first).
fn has_valid_depth(d: &donkit_schemas::image::DepthView<'_>) -> bool {
    (0..d.height()).any(|v| (0..d.width()).any(|u| d.depth_m(u, v).is_some()))
}

/// Frames grouped by hash across scenes: hashes present in more than one scene.
#[must_use]
pub fn cross_scene_duplicates(scans: &[(String, &ScanResult)]) -> BTreeMap<String, Vec<String>> {
    let mut by_hash: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for (scene, s) in scans {
        for f in &s.frames {
            by_hash.entry(blake3::Hash::from(f.hash).to_hex().to_string()).or_default().push(scene.clone());
        }
    }
    by_hash.retain(|_, v| {
        v.dedup();
        v.len() > 1
    });
    by_hash
}

#[cfg(test)]
mod tests {
    use super::*;

    fn info(fx: f64) -> msg::CameraCalibration {
        msg::CameraCalibration {
            width: 64,
            height: 48,
            k: vec![fx, 0.0, 32.0, 0.0, fx, 24.0, 0.0, 0.0, 1.0],
            d: vec![0.0; 5],
            distortion_model: "plumb_bob".into(),
            ..Default::default()
        }
    }

    /// A latched copy of the last scene's calibration, re-sent at the start
    /// with its old (later) stamp, must not hide this scene's first one.
    #[test]
    fn a_latched_copy_with_a_later_stamp_keeps_the_earliest() {
        let mut list = Vec::new();
        for stamp_ns in [170, 5, 38, 71, 170, 200] {
            push_calib(&mut list, &info(100.0), stamp_ns).expect("valid");
        }
        settle_calibs(&mut list);
        assert_eq!(list.iter().map(|c| c.stamp_ns).collect::<Vec<_>>(), [5]);
    }

    #[test]
    fn a_change_is_kept_in_stamp_order() {
        let mut list = Vec::new();
        for (stamp_ns, fx) in [(50, 120.0), (0, 100.0), (10, 100.0), (50, 120.0), (60, 120.0), (70, 100.0)] {
            push_calib(&mut list, &info(fx), stamp_ns).expect("valid");
        }
        settle_calibs(&mut list);
        let got: Vec<_> = list.iter().map(|c| (c.stamp_ns, c.k[0])).collect();
        assert_eq!(got, [(0, 100.0), (50, 120.0), (70, 100.0)]);
        // In order, repeats are not kept: memory per change, not per frame.
        let mut list = Vec::new();
        for stamp_ns in 0..1000 {
            push_calib(&mut list, &info(100.0), stamp_ns).expect("valid");
        }
        assert_eq!(list.len(), 1);
    }
}
