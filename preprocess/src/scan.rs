//! Pass 1 over a scene: stream every message once, validate the images,
//! hash the frames, and build the frame table (where each frame is, its
//! depth partner and calibration), without keeping pixels.

use crate::error::InputError;
use crate::mcapread::{ChannelInfo, Msg};
use crate::msgs::{self, Codec};
use crate::recording::Recording;
use crate::scene::Scene;
use crate::tf::TransformBuffer;
use donkit_schemas::calib::{Distortion, Intrinsics};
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

/// A registered depth image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DepthRef {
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

/// A calibration of a camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Calib {
    /// Stamp of the calibration message.
    pub stamp_ns: u64,
    /// K (row-major) and size.
    pub k: [f64; 9],
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// Lens model name (`plumb_bob`, `rational_polynomial`).
    pub model: String,
    /// Image size.
    pub width: u32,
    /// Image size.
    pub height: u32,
}

impl Calib {
    /// Pinhole intrinsics with the lens model, or why not.
    pub fn intrinsics(&self) -> Result<Intrinsics, donkit_schemas::calib::CalibError> {
        Intrinsics::from_calibration(&msg::CameraCalibration {
            width: self.width,
            height: self.height,
            k: self.k.to_vec(),
            d: self.d.clone(),
            distortion_model: self.model.clone(),
            ..Default::default()
        })
    }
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
}

fn image_dims(data: &[u8], fmt: CompressedFormat) -> Result<(u32, u32), image::ImageError> {
    let f = match fmt {
        CompressedFormat::Png => image::ImageFormat::Png,
        CompressedFormat::Jpeg => image::ImageFormat::Jpeg,
    };
    image::ImageReader::with_format(std::io::Cursor::new(data), f).into_dimensions()
}

/// Scan a scene. `tf` receives every transform (for pose resolution).
pub fn scan(scene: &Scene, depth_tolerance_ns: u64, tf: &mut TransformBuffer) -> Result<ScanResult, InputError> {
    let mut frames: Vec<FrameRec> = Vec::new();
    let mut depths: HashMap<(String, u64), DepthRef> = HashMap::new();
    let mut calibs: HashMap<String, Vec<Calib>> = HashMap::new();
    let mut triggers: HashMap<String, Vec<(u64, String)>> = HashMap::new();
    // Per depth topic: (file, messages, messages with any valid depth).
    let mut depth_seen: BTreeMap<String, (usize, u64, u64)> = BTreeMap::new();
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
                StreamRole::DepthImage { .. } => {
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
                    let seen = depth_seen.entry(ch.topic.clone()).or_insert((fi, 0, 0));
                    seen.1 += 1;
                    if has_valid_depth(&d) {
                        seen.2 += 1;
                    }
                    depths.insert(
                        (img.frame_id.clone(), stamp),
                        DepthRef { loc, codec: c, unit: d.unit, width: d.width(), height: d.height() },
                    );
                }
                StreamRole::ColorInfo { camera } => {
                    if let Some(c) = codec.and_then(|c| msgs::calibration(c, &m.data)) {
                        let c = c.map_err(|e| bad(e.to_string()))?;
                        if c.k.len() != 9 {
                            return Err(bad(format!("field `K`: {} values, expected 9", c.k.len())));
                        }
                        Distortion::parse(&c.distortion_model, &c.d).map_err(|e| bad(e.to_string()))?;
                        let stamp_ns = c.timestamp.as_ref().map_or(m.publish_time, msg::Timestamp::total_nanos);
                        let k: [f64; 9] = c.k[..9].try_into().expect("9 values");
                        let list = calibs.entry(camera.clone()).or_default();
                        let same = list.last().is_some_and(|l| {
                            l.k == k && l.d == c.d && l.model == c.distortion_model && l.width == c.width && l.height == c.height
                        });
                        if !same {
                            list.push(Calib { stamp_ns, k, d: c.d.clone(), model: c.distortion_model.clone(), width: c.width, height: c.height });
                        }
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
                StreamRole::DepthInfo { .. } | StreamRole::Other => {}
            }
            Ok(())
        })?;
    }
    for (topic, (fi, n, valid)) in &depth_seen {
        if *valid == 0 {
            return Err(InputError::BadMessage {
                path: scene.files[*fi].path.clone(),
                topic: topic.clone(),
                log_time_ns: 0,
                reason: format!(
                    "all {n} depth images have no valid depth (every pixel 0, NaN or non-finite): is this the registered depth topic, in the unit its encoding says?"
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
    for list in calibs.values_mut() {
        list.sort_by_key(|c| c.stamp_ns);
    }
    for t in triggers.values_mut() {
        t.sort();
    }
    let mut unpaired = 0;
    for f in &mut frames {
        f.depth = lookup_depth(&depths, &f.frame_id, f.stamp_ns, depth_tolerance_ns);
        if f.depth.is_none() {
            unpaired += 1;
        }
        f.calib = calibs.get(&f.camera).and_then(|l| l.iter().rposition(|c| c.stamp_ns <= f.stamp_ns));
        f.config = triggers.get(&f.camera).and_then(|l| {
            let i = l.partition_point(|(s, _)| *s <= f.stamp_ns);
            i.checked_sub(1).map(|i| l[i].1.clone())
        });
    }
    Ok(ScanResult { frames, duplicates, calibs, unpaired })
}

/// True if any pixel has a return (stops at the first).
fn has_valid_depth(d: &donkit_schemas::image::DepthView<'_>) -> bool {
    (0..d.height()).any(|v| (0..d.width()).any(|u| d.depth_m(u, v).is_some()))
}

fn lookup_depth(depths: &HashMap<(String, u64), DepthRef>, frame_id: &str, stamp: u64, tol: u64) -> Option<DepthRef> {
    if let Some(d) = depths.get(&(frame_id.to_owned(), stamp)) {
        return Some(*d);
    }
    if tol == 0 {
        return None;
    }
    depths
        .iter()
        .filter(|((fid, s), _)| fid == frame_id && s.abs_diff(stamp) <= tol)
        .min_by_key(|((_, s), _)| s.abs_diff(stamp))
        .map(|(_, d)| *d)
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
