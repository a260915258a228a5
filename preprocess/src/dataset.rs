//! `preprocess shard`: recordings → WebDataset shards with synthetic
//! correspondence pairs, frame tables, the wids index and the manifest
//! (written last, atomically). Deterministic for any thread count,
//! incremental per scene, bounded in-flight work.

use crate::aug::{sample_pair, Pair};
use crate::error::{InputError, PreprocessError};
use crate::geometric::Depth;
use crate::mcapread::McapFile;
use crate::npy::{Array, Dtype};
use crate::plan::{Plan, ScenePlan, UnitKind};
use crate::rng::PairRng;
use crate::scan::{scan, ColorStore, FrameRec, ScanResult};
use crate::scene::{discover, Scene, Warning};
use crate::settings::{ShardSettings, DATASET_FORMAT_VERSION};
use crate::tar;
use crate::tf::TransformBuffer;
use donkit_schemas::image::RawImageView;
use donkit_schemas::meta::SceneKind;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// How to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Recordings (files or directories).
    pub inputs: Vec<PathBuf>,
    /// Output directory.
    pub output: PathBuf,
    /// Settings.
    pub settings: ShardSettings,
    /// Show progress bars.
    pub progress: bool,
}

/// One output file as the manifest lists it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct OutputFile {
    /// Path relative to the output directory.
    pub path: String,
    /// Size in bytes.
    pub size: u64,
    /// blake3, hex.
    pub blake3: String,
}

/// One input file as the manifest lists it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct InputEntry {
    /// Portable name.
    pub file: String,
    /// Size.
    pub size: u64,
    /// blake3, hex.
    pub blake3: String,
    /// Scene id.
    pub scene: String,
}

/// Per-scene counts and outputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneEntry {
    /// Id.
    pub id: String,
    /// `sequence` or `stills`.
    pub kind: String,
    /// Role.
    pub role: String,
    /// Input files in part order.
    pub files: Vec<String>,
    /// Hash of everything the scene's outputs depend on.
    pub fingerprint: String,
    /// Unique frames.
    pub frames: u64,
    /// Exact duplicates removed within the scene.
    pub duplicates: u64,
    /// Pairs written.
    pub pairs: u64,
    /// Pairs with fewer correspondences than asked.
    pub shortfalls: u64,
    /// Frames without a resolvable pose, by reason.
    pub no_pose: BTreeMap<String, u64>,
    /// Colour frames without registered depth.
    pub no_depth: u64,
    /// Frames usable by the geometric tables (depth, pose, calibration).
    #[serde(default)]
    pub table_frames: u64,
    /// Frames left out of the tables, by reason (sequences).
    #[serde(default)]
    pub left_out: BTreeMap<String, u64>,
    /// Shards of the scene (relative paths).
    pub shards: Vec<String>,
    /// Every output of the scene.
    pub outputs: Vec<OutputFile>,
    /// The units of work of the scene and what each produced.
    #[serde(default)]
    pub units: Vec<UnitRecord>,
    /// Reused from the previous run.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub reused: bool,
}

/// What one unit of work produced (kept for reuse and for merging partitions).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnitRecord {
    /// `shard-NNNNNN`, `frames` or `tables`.
    pub unit: String,
    /// Its files.
    pub outputs: Vec<OutputFile>,
    /// Synthetic pairs written (shards).
    #[serde(default)]
    pub pairs: u64,
    /// Pairs with fewer correspondences than asked (shards).
    #[serde(default)]
    pub shortfalls: u64,
    /// What the geometric pairs run did (tables).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geometric: Option<crate::tables::TableCounts>,
    /// What the match table run did (tables).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub matches: Option<crate::tables::TableCounts>,
    /// The support model found for the match table.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub support: Option<crate::support::Support>,
}

/// The manifest (`manifest.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// `donkit-dataset`.
    pub format: String,
    /// Format version.
    pub format_version: u32,
    /// Tool and version.
    pub tool: String,
    /// The settings.
    pub settings: ShardSettings,
    /// The seed (also in the settings).
    pub seed: u64,
    /// Pairs per frame used.
    pub pairs_per_frame: u32,
    /// Inputs.
    pub inputs: Vec<InputEntry>,
    /// Scenes.
    pub scenes: Vec<SceneEntry>,
    /// Every output file except the manifest itself.
    pub outputs: Vec<OutputFile>,
    /// Totals.
    pub counts: BTreeMap<String, u64>,
    /// Frame hashes present in more than one scene (they leak across folds).
    pub cross_scene_duplicates: BTreeMap<String, Vec<String>>,
    /// Warnings.
    pub warnings: Vec<Warning>,
}

/// Write `bytes` to `dir/rel` via a temporary name; returns the manifest entry.
pub fn write_atomic(dir: &Path, rel: &str, bytes: &[u8]) -> Result<OutputFile, PreprocessError> {
    let path = dir.join(rel);
    let err = |source| PreprocessError::Output { path: path.clone(), source };
    if let Some(p) = path.parent() {
        std::fs::create_dir_all(p).map_err(err)?;
    }
    let tmp = PathBuf::from(format!("{}.tmp", path.display()));
    std::fs::write(&tmp, bytes).map_err(err)?;
    std::fs::rename(&tmp, &path).map_err(err)?;
    Ok(OutputFile { path: rel.to_owned(), size: bytes.len() as u64, blake3: blake3::hash(bytes).to_hex().to_string() })
}

fn hex(h: &[u8; 32]) -> String {
    blake3::Hash::from(*h).to_hex().to_string()
}

/// The sample key of frame `index` of `scene`.
#[must_use]
pub fn sample_key(scene: &str, index: usize) -> String {
    format!("{scene}-{index:06}")
}

/// Shard file name (relative) of shard `n` of `scene`.
#[must_use]
pub fn shard_name(scene: &str, n: usize) -> String {
    format!("shards/{scene}-{n:06}.tar")
}

#[derive(Serialize)]
struct PairJson<'a> {
    view1: &'a crate::aug::ViewParams,
    view2: &'a crate::aug::ViewParams,
    count: usize,
    tries: u32,
}

struct BuiltSample {
    members: Vec<(String, Vec<u8>)>,
    pairs: u64,
    shortfalls: u64,
}

struct FrameInput<'a> {
    scene: &'a str,
    index: usize,
    rec: &'a FrameRec,
    color: Vec<u8>,
    depth: Option<Vec<u8>>,
    calib: Option<&'a crate::scan::Calib>,
    source_file: &'a str,
}

fn build_sample(fi: &FrameInput<'_>, s: &ShardSettings, p: u32) -> Result<BuiltSample, String> {
    let rec = fi.rec;
    let key = sample_key(fi.scene, fi.index);
    let mut members = Vec::new();
    // Colour: compressed bytes pass through; raw pixels become PNG.
    let (rgb_name, rgb_bytes, pixels): (&str, Vec<u8>, Option<Vec<u8>>) = match rec.store {
        ColorStore::Raw => {
            let img = crate::msgs::raw_image(rec.codec, &fi.color)?;
            let v = RawImageView::new(&img).map_err(|e| e.to_string())?;
            let rgb = v.to_rgb8();
            ("rgb.png", crate::render::encode_view_png(v.width, v.height, &rgb), Some(rgb))
        }
        ColorStore::Compressed(fmt) => {
            let img = crate::msgs::compressed_image(rec.codec, &fi.color)?;
            let name = if fmt.extension() == "png" { "rgb.png" } else { "rgb.jpg" };
            let pixels = if s.render_views {
                let dynimg = image::load_from_memory(&img.data).map_err(|e| format!("undecodable image: {e}"))?;
                Some(dynimg.to_rgb8().into_raw())
            } else {
                None
            };
            (name, img.data.to_vec(), pixels)
        }
    };
    members.push((format!("{key}.{rgb_name}"), rgb_bytes));
    let mut depth_unit = None;
    if let Some(d) = &fi.depth {
        let codec = rec.depth.map_or(rec.codec, |d| d.codec);
        let img = crate::msgs::raw_image(codec, d)?;
        let dv = RawImageView::new(&img).and_then(RawImageView::require_depth).map_err(|e| e.to_string())?;
        if dv.width() != rec.width || dv.height() != rec.height {
            return Err(format!(
                "registered depth is {}x{} but the colour image is {}x{}",
                dv.width(),
                dv.height(),
                rec.width,
                rec.height
            ));
        }
        let dtype = match dv.unit {
            donkit_schemas::image::DepthUnit::Millimetres => Dtype::U16,
            donkit_schemas::image::DepthUnit::Metres => Dtype::F32,
        };
        depth_unit = Some(dv.unit.as_str());
        let a = Array::raw(dtype, &[rec.height as usize, rec.width as usize], dv.packed_native());
        members.push((format!("{key}.depth.npy"), a.to_npy()));
    }
    let meta = serde_json::json!({
        "scene": fi.scene,
        "frame_index": fi.index,
        "key": key,
        "hash": hex(&rec.hash),
        "stamp_ns": rec.stamp_ns,
        "source_file": fi.source_file,
        "log_time_ns": rec.log_time_ns,
        "topic": rec.topic,
        "camera": rec.camera,
        "frame_id": rec.frame_id,
        "width": rec.width,
        "height": rec.height,
        "K": fi.calib.map(|c| c.k.to_vec()),
        "D": fi.calib.map(|c| c.d.clone()),
        "world_from_camera": rec.world_from_camera.map(|m| m.iter().flatten().copied().collect::<Vec<f64>>()),
        "depth_unit": depth_unit,
        "config": rec.config,
    });
    members.push((format!("{key}.meta.json"), serde_json::to_vec(&meta).expect("JSON")));
    // Pairs.
    let n = s.correspondences;
    let mut corr = vec![f32::NAN; p as usize * n * 6];
    let mut vfo = Vec::with_capacity(p as usize * 18);
    let mut aug = Vec::with_capacity(p as usize);
    let mut shortfalls = 0;
    let mut rendered = Vec::new();
    // One renderer per frame (its level-of-detail atlas), shared by the P pairs.
    let renderer = if s.render_views {
        pixels.as_ref().map(|px| crate::render::ViewRenderer::new(rec.width, rec.height, px))
    } else {
        None
    };
    let mut view_buf = Vec::new();
    for i in 0..p {
        let mut rng = PairRng::new(s.seed, fi.scene, &rec.hash, i);
        let pair: Pair = sample_pair(&mut rng, &s.aug, rec.width, rec.height, n, s.view_tries);
        let count = pair.corr.rows.len();
        if count < n {
            shortfalls += 1;
        }
        for (j, r) in pair.corr.rows.iter().enumerate() {
            corr[(i as usize * n + j) * 6..(i as usize * n + j) * 6 + 6].copy_from_slice(r);
        }
        for g in [&pair.geom1, &pair.geom2] {
            vfo.extend(g.view_from_orig_idx().iter().flatten().copied());
        }
        aug.push(
            serde_json::to_value(PairJson { view1: &pair.view1, view2: &pair.view2, count, tries: pair.corr.tries })
                .expect("JSON"),
        );
        if let Some(r) = &renderer {
            for (tag, v, g) in [("a", &pair.view1, &pair.geom1), ("b", &pair.view2, &pair.geom2)] {
                // One warp of the composed matrix; the jitter (in float, with the
                // original's contrast mean) on each warped sample: docs/DATASET_FORMAT.md.
                r.render_into(&v.jitter, g, &mut view_buf);
                let png = crate::render::encode_view_png_with(g.output[0], g.output[1], &view_buf, s.view_png);
                rendered.push((format!("{key}.v{i}{tag}.png"), png));
            }
        }
    }
    members.push((format!("{key}.corr.npy"), Array::f32(&[p as usize, n, 6], &corr).to_npy()));
    members.push((format!("{key}.vfo.npy"), Array::f64(&[p as usize, 2, 3, 3], &vfo).to_npy()));
    members.push((format!("{key}.aug.json"), serde_json::to_vec(&aug).expect("JSON")));
    members.extend(rendered);
    Ok(BuiltSample { members, pairs: u64::from(p), shortfalls })
}

/// A tar being written, hashed as it goes.
struct ShardWriter {
    rel: String,
    tmp: PathBuf,
    path: PathBuf,
    w: std::io::BufWriter<std::fs::File>,
    hasher: blake3::Hasher,
    size: u64,
    samples: usize,
}

struct HashingWrite<'a>(&'a mut ShardWriter);

impl Write for HashingWrite<'_> {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.0.w.write(buf)?;
        self.0.hasher.update(&buf[..n]);
        self.0.size += n as u64;
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.0.w.flush()
    }
}

impl ShardWriter {
    fn create(out: &Path, rel: String) -> Result<Self, PreprocessError> {
        let path = out.join(&rel);
        let tmp = PathBuf::from(format!("{}.tmp", path.display()));
        let err = |source| PreprocessError::Output { path: path.clone(), source };
        std::fs::create_dir_all(path.parent().expect("shards/ parent")).map_err(err)?;
        let f = std::fs::File::create(&tmp).map_err(err)?;
        Ok(Self {
            rel,
            tmp,
            path,
            w: std::io::BufWriter::with_capacity(1 << 20, f),
            hasher: blake3::Hasher::new(),
            size: 0,
            samples: 0,
        })
    }

    fn append(&mut self, members: &[(String, Vec<u8>)]) -> Result<(), PreprocessError> {
        let path = self.path.clone();
        for (name, data) in members {
            tar::append(&mut HashingWrite(self), name, data).map_err(|e| PreprocessError::Output {
                path: path.clone(),
                source: std::io::Error::other(e.to_string()),
            })?;
        }
        self.samples += 1;
        Ok(())
    }

    fn finish(mut self) -> Result<(OutputFile, usize), PreprocessError> {
        let path = self.path.clone();
        let err = |source| PreprocessError::Output { path: path.clone(), source };
        tar::finish(&mut HashingWrite(&mut self)).map_err(|e| err(std::io::Error::other(e.to_string())))?;
        let f = self.w.into_inner().map_err(|e| err(e.into_error()))?;
        f.sync_all().map_err(err)?;
        drop(f);
        std::fs::rename(&self.tmp, &self.path).map_err(err)?;
        Ok((
            OutputFile { path: self.rel, size: self.size, blake3: self.hasher.finalize().to_hex().to_string() },
            self.samples,
        ))
    }
}

/// Fingerprint of a scene's outputs: format, settings, pairs per frame, inputs.
fn fingerprint(scene: &Scene, s: &ShardSettings, p: u32) -> String {
    let mut h = blake3::Hasher::new();
    h.update(format!("donkit-dataset v{DATASET_FORMAT_VERSION}").as_bytes());
    h.update(&serde_json::to_vec(s).expect("JSON"));
    h.update(&p.to_le_bytes());
    for f in &scene.files {
        h.update(f.rel.as_bytes());
        h.update(f.blake3.as_bytes());
    }
    h.finalize().to_hex().to_string()
}

fn verify_outputs(out: &Path, files: &[OutputFile]) -> bool {
    files.iter().all(|f| {
        let p = out.join(&f.path);
        std::fs::metadata(&p).is_ok_and(|m| m.len() == f.size)
            && crate::mcapread::hash_file(&p).is_ok_and(|(_, h)| h == f.blake3)
    })
}

fn progress(enabled: bool, len: u64, msg: &str) -> indicatif::ProgressBar {
    if !enabled {
        return indicatif::ProgressBar::hidden();
    }
    let pb = indicatif::ProgressBar::new(len);
    pb.set_style(
        indicatif::ProgressStyle::with_template("{msg:>12} [{bar:40}] {pos}/{len} {per_sec} eta {eta}")
            .expect("template")
            .progress_chars("=> "),
    );
    pb.set_message(msg.to_owned());
    pb
}

/// Resolve the poses of a sequence scene's frames through its transform
/// tree. A tree with several roots and no `world_frame` setting is an
/// error (geometry.md), naming the scene's first file.
fn resolve_poses(
    scene: &Scene,
    scan: &mut ScanResult,
    tf: &mut TransformBuffer,
    s: &ShardSettings,
) -> Result<BTreeMap<String, u64>, InputError> {
    let mut no_pose: BTreeMap<String, u64> = BTreeMap::new();
    if tf.is_empty() {
        if !scan.frames.is_empty() {
            no_pose.insert("no transforms in the scene".into(), scan.frames.len() as u64);
        }
        return Ok(no_pose);
    }
    let world = match tf.world(s.world_frame.as_deref()) {
        Ok(w) => w,
        Err(e) => {
            return Err(InputError::Scene {
                path: scene.files[0].path.clone(),
                reason: format!(
                    "scene `{}`: the world frame of its transform tree: {e} (choose one with the `world_frame` setting)",
                    scene.id
                ),
            });
        }
    };
    for f in &mut scan.frames {
        match tf.lookup(&world, &f.frame_id, f.stamp_ns, s.max_tf_gap_ns) {
            Ok(p) => f.world_from_camera = Some(p.to_matrix()),
            Err(e) => {
                let label = match &e {
                    crate::tf::PoseError::UnknownFrame { .. } => "frame not in the transform tree",
                    crate::tf::PoseError::NotConnected { .. } => "not connected to the world frame",
                    crate::tf::PoseError::Extrapolation { .. } => "would need extrapolation",
                    crate::tf::PoseError::Gap { .. } => "transform samples too far apart",
                    crate::tf::PoseError::SeveralRoots { .. } => "several roots",
                };
                *no_pose.entry(label.into()).or_default() += 1;
                f.pose_error = Some(e.to_string());
            }
        }
    }
    Ok(no_pose)
}

/// A scanned scene, ready to write.
pub struct ScannedScene {
    /// The scene.
    pub scene: Scene,
    /// Its frame table.
    pub scan: ScanResult,
    /// Its transforms.
    pub tf: TransformBuffer,
    /// Frames without a pose, by reason.
    pub no_pose: BTreeMap<String, u64>,
}

/// Discover and scan everything (pass 1).
pub fn scan_all(
    inputs: &[PathBuf],
    s: &ShardSettings,
    progress_on: bool,
) -> Result<(Vec<ScannedScene>, Vec<Warning>), PreprocessError> {
    let (scenes, warnings) = discover(inputs, &s.topics, s.scene_map.as_ref())?;
    let pb = progress(progress_on, scenes.len() as u64, "scanning");
    let scanned: Vec<Result<ScannedScene, InputError>> = scenes
        .into_par_iter()
        .map(|scene| {
            let mut tf = TransformBuffer::default();
            let mut sc = scan(&scene, s.depth_tolerance_ns, &mut tf)?;
            let no_pose = if scene.kind == SceneKind::Sequence {
                resolve_poses(&scene, &mut sc, &mut tf, s)?
            } else {
                BTreeMap::new()
            };
            pb.inc(1);
            Ok(ScannedScene { scene, scan: sc, tf, no_pose })
        })
        .collect();
    pb.finish_and_clear();
    let scanned = scanned.into_iter().collect::<Result<Vec<_>, _>>()?;
    Ok((scanned, warnings))
}

/// A share of the work for a batch scheduler: partition `index` of `count`
/// (unit `i` of the plan belongs to partition `i mod count`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Partition {
    /// This partition, 0-based.
    pub index: u32,
    /// Number of partitions.
    pub count: u32,
}

impl std::str::FromStr for Partition {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (i, n) = s.split_once('/').ok_or_else(|| format!("`{s}`: expected I/N, e.g. 0/4"))?;
        let index: u32 = i.trim().parse().map_err(|e| format!("`{s}`: partition index: {e}"))?;
        let count: u32 = n.trim().parse().map_err(|e| format!("`{s}`: partition count: {e}"))?;
        if count == 0 || index >= count {
            return Err(format!("`{s}`: need 0 <= I < N"));
        }
        Ok(Self { index, count })
    }
}

/// The file a partition leaves for `merge`.
#[must_use]
pub fn partition_file(p: Partition) -> String {
    format!("partitions/part-{:04}-of-{:04}.json", p.index, p.count)
}

/// Everything of a run except the units' results: the same on every partition.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Draft {
    settings: ShardSettings,
    pairs_per_frame: u32,
    inputs: Vec<InputEntry>,
    /// Scene entries without their units' results.
    scenes: Vec<SceneEntry>,
    /// Unit names per scene, in order.
    units: Vec<Vec<String>>,
    /// Samples per shard, per scene.
    nsamples: Vec<Vec<usize>>,
    cross_scene_duplicates: BTreeMap<String, Vec<String>>,
    warnings: Vec<Warning>,
    folds: Option<serde_json::Value>,
}

/// What a partition wrote (`partitions/part-IIII-of-NNNN.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct PartitionDoc {
    format: String,
    partition: Partition,
    draft: Draft,
    /// The units this partition owns, per scene: (scene index, record).
    done: Vec<(usize, UnitRecord)>,
}

/// The result of `run`: the manifest, or for a partition what it did.
#[derive(Debug, Clone)]
pub struct PartitionReport {
    /// Units of the plan.
    pub units_total: usize,
    /// Units this partition owned.
    pub units_owned: usize,
    /// Of those, reused from the previous run.
    pub units_reused: usize,
    /// Frames written by this partition.
    pub frames: u64,
}

fn fetch_messages(files: &mut [McapFile], locs: &[crate::scan::Loc]) -> Result<Vec<Vec<u8>>, PreprocessError> {
    let mut out: Vec<Option<Vec<u8>>> = vec![None; locs.len()];
    for (fi, file) in files.iter_mut().enumerate() {
        let (wanted, slots): (Vec<(u64, u32)>, Vec<usize>) =
            locs.iter().enumerate().filter(|(_, l)| l.file == fi).map(|(k, l)| ((l.chunk, l.ordinal), k)).unzip();
        if wanted.is_empty() {
            continue;
        }
        for (m, k) in file.fetch(&wanted)?.into_iter().zip(slots) {
            out[k] = Some(m.data);
        }
    }
    Ok(out.into_iter().map(|m| m.expect("fetched")).collect())
}

#[allow(clippy::too_many_arguments, reason = "one shard's context, passed once from `execute`")]
fn write_shard(
    out: &Path,
    sc: &ScannedScene,
    frames_of_shard: &[usize],
    n: usize,
    files: &mut [McapFile],
    s: &ShardSettings,
    p: u32,
    pb: &indicatif::ProgressBar,
) -> Result<UnitRecord, PreprocessError> {
    let scene = &sc.scene;
    let id = scene.id.as_str();
    let frames = &sc.scan.frames;
    let batch = (rayon::current_num_threads() * 4).max(8);
    let mut writer = ShardWriter::create(out, shard_name(id, n))?;
    let (mut pairs, mut shortfalls) = (0u64, 0u64);
    for chunk in frames_of_shard.chunks(batch) {
        // Colour and depth of this batch, each chunk of each file read once.
        let mut locs = Vec::new();
        for &i in chunk {
            locs.push(frames[i].loc);
            if let Some(d) = frames[i].depth {
                locs.push(d.loc);
            }
        }
        let mut msgs = fetch_messages(files, &locs)?.into_iter();
        let inputs: Vec<FrameInput<'_>> = chunk
            .iter()
            .map(|&i| {
                let rec = &frames[i];
                FrameInput {
                    scene: id,
                    index: i,
                    rec,
                    color: msgs.next().expect("colour"),
                    depth: rec.depth.map(|_| msgs.next().expect("depth")),
                    calib: rec.calib.and_then(|c| sc.scan.calibs.get(&rec.camera).map(|l| &l[c])),
                    source_file: &scene.files[rec.loc.file].rel,
                }
            })
            .collect();
        let built: Vec<Result<BuiltSample, String>> = inputs.par_iter().map(|fi| build_sample(fi, s, p)).collect();
        for (fi, b) in inputs.iter().zip(built) {
            let b = b.map_err(|reason| InputError::BadMessage {
                path: scene.files[fi.rec.loc.file].path.clone(),
                topic: fi.rec.topic.clone(),
                log_time_ns: fi.rec.log_time_ns,
                reason: format!("frame {}: {reason}", fi.index),
            })?;
            writer.append(&b.members)?;
            pairs += b.pairs;
            shortfalls += b.shortfalls;
            pb.inc(1);
        }
    }
    let (o, _) = writer.finish()?;
    Ok(UnitRecord {
        unit: UnitKind::Shard(n).name(),
        outputs: vec![o],
        pairs,
        shortfalls,
        geometric: None,
        matches: None,
        support: None,
    })
}

fn write_frames(out: &Path, sc: &ScannedScene, plan: &ScenePlan) -> Result<UnitRecord, PreprocessError> {
    let id = sc.scene.id.as_str();
    let rows: Vec<serde_json::Value> = sc
        .scan
        .frames
        .iter()
        .enumerate()
        .map(|(i, f)| {
            serde_json::json!({
                "frame_index": i,
                "key": sample_key(id, i),
                "shard": shard_name(id, plan.shard_of[i]),
                "hash": hex(&f.hash),
                "stamp_ns": f.stamp_ns,
                "source_file": sc.scene.files[f.loc.file].rel,
                "log_time_ns": f.log_time_ns,
            })
        })
        .collect();
    let table = serde_json::json!({ "scene": id, "frames": rows });
    let o = write_atomic(out, &format!("frames/{id}.json"), &serde_json::to_vec_pretty(&table).expect("JSON"))?;
    Ok(UnitRecord {
        unit: UnitKind::Frames.name(),
        outputs: vec![o],
        pairs: 0,
        shortfalls: 0,
        geometric: None,
        matches: None,
        support: None,
    })
}

/// The registered depth of a scene's usable frames, copied once in one
/// sequential pass into an uncompressed scratch file next to the outputs,
/// so that the tables' random access costs one read per image instead of
/// a chunk decompression (bounded memory for any scene length). Removed
/// when dropped.
struct DepthSpill {
    path: PathBuf,
    file: std::fs::File,
    /// Per usable frame, where its depth is.
    slots: Vec<SpillSlot>,
    /// The most recently loaded images (bounded: `SPILL_CACHE` images).
    cache: std::collections::HashMap<usize, std::sync::Arc<Depth>>,
    /// Their load order, oldest first.
    order: std::collections::VecDeque<usize>,
}

/// Depth images a scene's tables keep decoded (≈ 1.2 MB each at 640×480).
const SPILL_CACHE: usize = 64;

fn unit_bytes(u: donkit_schemas::image::DepthUnit) -> usize {
    match u {
        donkit_schemas::image::DepthUnit::Millimetres => 2,
        donkit_schemas::image::DepthUnit::Metres => 4,
    }
}

/// Where one depth image is in the scratch file.
#[derive(Debug, Clone, Copy)]
struct SpillSlot {
    offset: u64,
    len: usize,
    unit: donkit_schemas::image::DepthUnit,
    width: u32,
    height: u32,
}

impl Drop for DepthSpill {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

impl DepthSpill {
    fn build(out: &Path, sc: &ScannedScene, plan: &ScenePlan) -> Result<Self, PreprocessError> {
        use std::io::Write as _;
        let id = sc.scene.id.as_str();
        let path = out.join(format!(".spill-{id}-{}.depth.tmp", std::process::id()));
        let err = |source| PreprocessError::Output { path: path.clone(), source };
        let file =
            std::fs::OpenOptions::new().create(true).truncate(true).read(true).write(true).open(&path).map_err(err)?;
        let mut spill = Self {
            path: path.clone(),
            file,
            slots: Vec::with_capacity(plan.geo.len()),
            cache: std::collections::HashMap::new(),
            order: std::collections::VecDeque::new(),
        };
        let mut want: std::collections::HashMap<(usize, u64, u32), usize> = std::collections::HashMap::new();
        for (g, f) in plan.geo.iter().enumerate() {
            let d = sc.scan.frames[f.frame_index].depth.expect("usable frames have depth");
            want.insert((d.loc.file, d.loc.chunk, d.loc.ordinal), g);
        }
        let mut placed: Vec<Option<SpillSlot>> = vec![None; plan.geo.len()];
        let mut w = std::io::BufWriter::with_capacity(1 << 20, &spill.file);
        let mut offset = 0u64;
        for (fi, input) in sc.scene.files.iter().enumerate() {
            let mut f = McapFile::open(&input.path)?;
            f.for_each_message_where(&|c, o| want.contains_key(&(fi, c, o)), |ch, m| {
                let Some(&g) = want.get(&(fi, m.chunk_offset, m.ordinal)) else { return Ok(()) };
                let bad = |reason: String| InputError::BadMessage {
                    path: input.path.clone(),
                    topic: ch.topic.clone(),
                    log_time_ns: m.log_time,
                    reason: format!("depth of frame {}: {reason}", plan.geo[g].frame_index),
                };
                let codec = sc.scan.frames[plan.geo[g].frame_index].depth.expect("usable frames have depth").codec;
                let img = crate::msgs::raw_image(codec, &m.data).map_err(&bad)?;
                let v =
                    RawImageView::new(&img).and_then(RawImageView::require_depth).map_err(|e| bad(e.to_string()))?;
                let bytes = v.packed_native();
                w.write_all(&bytes).map_err(|e| bad(format!("writing the depth scratch file: {e}")))?;
                placed[g] =
                    Some(SpillSlot { offset, len: bytes.len(), unit: v.unit, width: v.width(), height: v.height() });
                offset += bytes.len() as u64;
                Ok(())
            })?;
        }
        w.flush().map_err(err)?;
        drop(w);
        for (g, p) in placed.into_iter().enumerate() {
            let f = &sc.scan.frames[plan.geo[g].frame_index];
            spill.slots.push(p.ok_or_else(|| {
                PreprocessError::Input(InputError::BadMessage {
                    path: sc.scene.files[f.loc.file].path.clone(),
                    topic: f.topic.clone(),
                    log_time_ns: f.log_time_ns,
                    reason: format!(
                        "frame {}: its registered depth message is gone on the second read",
                        plan.geo[g].frame_index
                    ),
                })
            })?);
        }
        Ok(spill)
    }

    fn read(&self, geo_pos: &[usize]) -> Result<Vec<Depth>, PreprocessError> {
        use std::os::unix::fs::FileExt as _;
        geo_pos
            .par_iter()
            .map(|&g| {
                let SpillSlot { offset: off, len, unit, width: w, height: h } = self.slots[g];
                let mut b = vec![0u8; len];
                self.file
                    .read_exact_at(&mut b, off)
                    .map_err(|source| PreprocessError::Output { path: self.path.clone(), source })?;
                let mut z_m = vec![0f32; len / unit_bytes(unit)];
                match unit {
                    donkit_schemas::image::DepthUnit::Millimetres => {
                        for (z, c) in z_m.iter_mut().zip(b.chunks_exact(2)) {
                            let mm = u16::from_le_bytes([c[0], c[1]]);
                            *z = if mm == 0 { f32::NAN } else { f32::from(mm) / 1000.0 };
                        }
                    }
                    donkit_schemas::image::DepthUnit::Metres => {
                        for (z, c) in z_m.iter_mut().zip(b.chunks_exact(4)) {
                            *z = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
                        }
                    }
                }
                Ok(Depth { width: w, height: h, z_m })
            })
            .collect()
    }

    /// The depth of usable frames `geo_pos`, through the bounded cache.
    fn load(&mut self, geo_pos: &[usize]) -> Result<Vec<std::sync::Arc<Depth>>, PreprocessError> {
        let mut missing: Vec<usize> = geo_pos.iter().copied().filter(|g| !self.cache.contains_key(g)).collect();
        missing.sort_unstable();
        missing.dedup();
        for (g, d) in missing.iter().zip(self.read(&missing)?) {
            self.cache.insert(*g, std::sync::Arc::new(d));
            self.order.push_back(*g);
        }
        let out = geo_pos.iter().map(|g| self.cache[g].clone()).collect();
        while self.order.len() > SPILL_CACHE.max(geo_pos.len()) {
            let old = self.order.pop_front().expect("non-empty");
            self.cache.remove(&old);
        }
        Ok(out)
    }
}

fn write_tables(
    out: &Path,
    sc: &ScannedScene,
    plan: &ScenePlan,
    s: &ShardSettings,
) -> Result<UnitRecord, PreprocessError> {
    let id = sc.scene.id.as_str();
    let mut spill = DepthSpill::build(out, sc, plan)?;
    let mut load = |geo_pos: &[usize]| spill.load(geo_pos);
    let t = &s.tables;
    let mut outputs = Vec::new();
    let mut geometric = None;
    if t.geometric_pairs > 0 {
        let g = crate::tables::geometric_pairs(s.seed, id, &plan.geo, &mut load, t)?;
        outputs.push(write_atomic(out, &format!("geometric/{id}.npz"), &g.to_npz())?);
        geometric = Some(g.counts);
    }
    let support = crate::tables::scene_support(s.seed, id, &plan.geo, &mut load, &t.support)?;
    let table = match &support {
        Some(sup) if plan.fixed_base => crate::tables::fixed_base_table(s.seed, id, &plan.geo, sup, &mut load, t)?,
        Some(sup) => crate::tables::match_table(s.seed, id, &plan.geo, sup, &mut load, t)?,
        None => crate::tables::MatchTable {
            k: if plan.fixed_base { t.fixed_base_keypoints } else { t.match_keypoints },
            fixed_base: plan.fixed_base,
            counts: crate::tables::TableCounts {
                shortfall: t.match_pairs as u64,
                ..crate::tables::TableCounts::default()
            },
            ..crate::tables::MatchTable::default()
        },
    };
    outputs.push(write_atomic(out, &format!("matches/{id}.npz"), &table.to_npz())?);
    Ok(UnitRecord {
        unit: UnitKind::Tables.name(),
        outputs,
        pairs: 0,
        shortfalls: 0,
        geometric,
        matches: Some(table.counts),
        support,
    })
}

fn read_manifest(out: &Path) -> Option<Manifest> {
    let b = std::fs::read(out.join("manifest.json")).ok()?;
    serde_json::from_slice(&b).ok()
}

/// The scene entry before its units ran.
fn scene_header(sc: &ScannedScene, plan: &ScenePlan, s: &ShardSettings, p: u32) -> SceneEntry {
    let scene = &sc.scene;
    SceneEntry {
        id: scene.id.to_string(),
        kind: scene.kind.as_str().to_owned(),
        role: scene.record.role.as_str().to_owned(),
        files: scene.files.iter().map(|f| f.rel.clone()).collect(),
        fingerprint: fingerprint(scene, s, p),
        frames: sc.scan.frames.len() as u64,
        duplicates: sc.scan.duplicates,
        pairs: 0,
        shortfalls: 0,
        no_pose: sc.no_pose.clone(),
        no_depth: if scene.kind == SceneKind::Sequence { sc.scan.unpaired } else { 0 },
        table_frames: plan.geo.len() as u64,
        left_out: plan.left_out.clone(),
        shards: (0..plan.shards.len()).map(|n| shard_name(scene.id.as_str(), n)).collect(),
        outputs: Vec::new(),
        units: Vec::new(),
        reused: false,
    }
}

fn make_draft(scanned: &[ScannedScene], plan: &Plan, s: &ShardSettings, p: u32, warnings: Vec<Warning>) -> Draft {
    let scan_refs: Vec<(String, &ScanResult)> = scanned.iter().map(|x| (x.scene.id.to_string(), &x.scan)).collect();
    Draft {
        settings: s.clone(),
        pairs_per_frame: p,
        inputs: scanned
            .iter()
            .flat_map(|x| {
                x.scene.files.iter().map(|f| InputEntry {
                    file: f.rel.clone(),
                    size: f.size,
                    blake3: f.blake3.clone(),
                    scene: x.scene.id.to_string(),
                })
            })
            .collect(),
        scenes: scanned.iter().zip(&plan.scenes).map(|(sc, sp)| scene_header(sc, sp, s, p)).collect(),
        units: plan.scenes.iter().map(|sp| sp.units.iter().map(|u| u.name()).collect()).collect(),
        nsamples: plan.scenes.iter().map(|sp| sp.shards.iter().map(Vec::len).collect()).collect(),
        cross_scene_duplicates: crate::scan::cross_scene_duplicates(&scan_refs),
        warnings,
        folds: s.folds.and_then(|k| crate::plan::folds_doc(plan, scanned, k, s.tables.geometric_pairs > 0)),
    }
}

/// Run the units of the plan that `owned` selects; reuse what the previous
/// manifest has for an unchanged scene when its files still verify.
#[allow(clippy::too_many_arguments, reason = "the run's context, passed once")]
fn execute(
    out: &Path,
    scanned: &[ScannedScene],
    plan: &Plan,
    draft: &Draft,
    s: &ShardSettings,
    previous: Option<&Manifest>,
    owned: &dyn Fn(usize) -> bool,
    progress_on: bool,
) -> Result<(Vec<(usize, UnitRecord)>, usize), PreprocessError> {
    let units = plan.units();
    let total_frames: u64 = units
        .iter()
        .enumerate()
        .filter(|(i, _)| owned(*i))
        .map(|(_, (sc, u))| match u {
            UnitKind::Shard(n) => plan.scenes[*sc].shards[*n].len() as u64,
            _ => 0,
        })
        .sum();
    let pb = progress(progress_on, total_frames, "writing");
    let mine: Vec<(usize, UnitKind)> = units.iter().enumerate().filter(|(i, _)| owned(*i)).map(|(_, u)| *u).collect();
    // One unit at a time per worker, `UNIT_WORKERS` workers: one unit's reads
    // and writes overlap another's compute (which runs on the rayon pool), and
    // at most that many units hold a batch in memory. Results go to their
    // unit's slot, so the order of the output does not depend on scheduling.
    let results: Vec<UnitSlot> = (0..mine.len()).map(|_| std::sync::Mutex::new(None)).collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let failed = std::sync::atomic::AtomicBool::new(false);
    let run_unit = |si: usize, unit: UnitKind| -> Result<(UnitRecord, bool), PreprocessError> {
        let sc = &scanned[si];
        let header = &draft.scenes[si];
        let name = unit.name();
        let prev = previous
            .and_then(|m| m.scenes.iter().find(|e| e.id == header.id && e.fingerprint == header.fingerprint))
            .and_then(|e| e.units.iter().find(|r| r.unit == name))
            .filter(|r| verify_outputs(out, &r.outputs));
        if let Some(r) = prev {
            if let UnitKind::Shard(n) = unit {
                pb.inc(plan.scenes[si].shards[n].len() as u64);
            }
            return Ok((r.clone(), true));
        }
        let sp = &plan.scenes[si];
        let rec = match unit {
            UnitKind::Shard(n) => {
                let mut files: Vec<McapFile> =
                    sc.scene.files.iter().map(|f| McapFile::open(&f.path)).collect::<Result<_, _>>()?;
                write_shard(out, sc, &sp.shards[n], n, &mut files, s, draft.pairs_per_frame, &pb)?
            }
            UnitKind::Frames => write_frames(out, sc, sp)?,
            UnitKind::Tables => write_tables(out, sc, sp, s)?,
        };
        Ok((rec, false))
    };
    let workers = UNIT_WORKERS.min(mine.len()).max(1);
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| loop {
                let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                if k >= mine.len() || failed.load(std::sync::atomic::Ordering::Relaxed) {
                    break;
                }
                let (si, unit) = mine[k];
                let r = run_unit(si, unit);
                if r.is_err() {
                    failed.store(true, std::sync::atomic::Ordering::Relaxed);
                }
                *results[k].lock().expect("unit slot") = Some(r);
            });
        }
    });
    pb.finish_and_clear();
    let mut done = Vec::with_capacity(mine.len());
    let mut reused = 0;
    for ((si, _), slot) in mine.iter().zip(results) {
        match slot.into_inner().expect("unit slot") {
            Some(Ok((rec, was_reused))) => {
                reused += usize::from(was_reused);
                done.push((*si, rec));
            }
            Some(Err(e)) => return Err(e),
            // Not started because an earlier unit failed; that error is returned above or below.
            None => {}
        }
    }
    if done.len() < mine.len() {
        return Err(PreprocessError::Settings { reason: "a unit failed without an error (internal)".into() });
    }
    Ok((done, reused))
}

/// What one unit's worker left: its record and whether it was reused, or its error.
type UnitSlot = std::sync::Mutex<Option<Result<(UnitRecord, bool), PreprocessError>>>;

/// Units in flight at once (see `execute`).
const UNIT_WORKERS: usize = 2;

/// Index, folds and manifest from the draft and every unit's record.
fn finalize(
    out: &Path,
    draft: &Draft,
    done: Vec<(usize, UnitRecord)>,
    reused: &[bool],
    previous: Option<&Manifest>,
) -> Result<Manifest, PreprocessError> {
    let s = &draft.settings;
    let mut by_scene: Vec<BTreeMap<String, UnitRecord>> = vec![BTreeMap::new(); draft.scenes.len()];
    for (si, r) in done {
        by_scene[si].insert(r.unit.clone(), r);
    }
    let mut entries = Vec::with_capacity(draft.scenes.len());
    for (si, header) in draft.scenes.iter().enumerate() {
        let mut e = header.clone();
        for name in &draft.units[si] {
            let r = by_scene[si].remove(name).ok_or_else(|| PreprocessError::Settings {
                reason: format!("scene `{}`: unit `{name}` was not produced by any partition", e.id),
            })?;
            e.pairs += r.pairs;
            e.shortfalls += r.shortfalls;
            e.outputs.extend(r.outputs.iter().cloned());
            e.units.push(r);
        }
        e.reused = reused.get(si).copied().unwrap_or(false);
        entries.push(e);
    }
    // wids-style index over every shard.
    let mut shardlist = Vec::new();
    for (si, e) in entries.iter().enumerate() {
        for (n, rel) in e.shards.iter().enumerate() {
            let o = e.outputs.iter().find(|o| o.path == *rel).expect("shard unit output");
            shardlist.push(serde_json::json!({
                "url": rel.trim_start_matches("shards/"),
                "nsamples": draft.nsamples[si][n],
                "filesize": o.size,
            }));
        }
    }
    let index = serde_json::json!({ "__kind__": "wids-shard-index-v1", "wids_version": 1, "shardlist": shardlist });
    let mut outputs: Vec<OutputFile> = entries.iter().flat_map(|e| e.outputs.clone()).collect();
    outputs.push(write_atomic(out, "shards/index.json", &serde_json::to_vec_pretty(&index).expect("JSON"))?);
    if let Some(doc) = &draft.folds {
        outputs.push(write_atomic(out, "folds.json", &serde_json::to_vec_pretty(doc).expect("JSON"))?);
    }
    let table_sum = |geometric: bool, f: fn(&crate::tables::TableCounts) -> u64| -> u64 {
        entries
            .iter()
            .flat_map(|e| &e.units)
            .filter_map(|u| if geometric { u.geometric.as_ref() } else { u.matches.as_ref() })
            .map(f)
            .sum()
    };
    let mut counts = BTreeMap::new();
    counts.insert("scenes".to_owned(), entries.len() as u64);
    counts.insert("frames".to_owned(), entries.iter().map(|e| e.frames).sum());
    counts.insert("duplicates_within_scenes".to_owned(), entries.iter().map(|e| e.duplicates).sum());
    counts.insert("duplicates_across_scenes".to_owned(), draft.cross_scene_duplicates.len() as u64);
    counts.insert("pairs".to_owned(), entries.iter().map(|e| e.pairs).sum());
    counts.insert("shortfalls".to_owned(), entries.iter().map(|e| e.shortfalls).sum());
    counts.insert("frames_without_pose".to_owned(), entries.iter().map(|e| e.no_pose.values().sum::<u64>()).sum());
    counts.insert("shards".to_owned(), entries.iter().map(|e| e.shards.len() as u64).sum());
    counts.insert("table_frames".to_owned(), entries.iter().map(|e| e.table_frames).sum());
    counts.insert("geometric_pairs".to_owned(), table_sum(true, |c| c.pairs));
    counts.insert("geometric_shortfall".to_owned(), table_sum(true, |c| c.shortfall));
    counts.insert("match_pairs".to_owned(), table_sum(false, |c| c.pairs));
    counts.insert("match_shortfall".to_owned(), table_sum(false, |c| c.shortfall));
    outputs.sort_by(|a, b| a.path.cmp(&b.path));
    let manifest = Manifest {
        format: "donkit-dataset".into(),
        format_version: DATASET_FORMAT_VERSION,
        tool: format!("donkit-preprocess {}", env!("CARGO_PKG_VERSION")),
        settings: s.clone(),
        seed: s.seed,
        pairs_per_frame: draft.pairs_per_frame,
        inputs: draft.inputs.clone(),
        scenes: entries,
        outputs,
        counts,
        cross_scene_duplicates: draft.cross_scene_duplicates.clone(),
        warnings: draft.warnings.clone(),
    };
    // Outputs of the previous run that this one no longer lists are removed.
    if let Some(prev) = previous {
        let now: std::collections::HashSet<&str> = manifest.outputs.iter().map(|o| o.path.as_str()).collect();
        for o in &prev.outputs {
            if !now.contains(o.path.as_str()) {
                let _ = std::fs::remove_file(out.join(&o.path));
            }
        }
    }
    let mut m_json = manifest.clone();
    for e in &mut m_json.scenes {
        e.reused = false;
    }
    write_atomic(out, "manifest.json", &serde_json::to_vec_pretty(&m_json).expect("JSON"))?;
    Ok(manifest)
}

fn prepare(opts: &RunOptions) -> Result<(Vec<ScannedScene>, Plan, Draft), PreprocessError> {
    let s = &opts.settings;
    s.validate().map_err(|reason| PreprocessError::Settings { reason })?;
    let out = &opts.output;
    std::fs::create_dir_all(out).map_err(|source| PreprocessError::Output { path: out.clone(), source })?;
    let (scanned, warnings) = scan_all(&opts.inputs, s, opts.progress)?;
    let total_frames: u64 = scanned.iter().map(|x| x.scan.frames.len() as u64).sum();
    // The plan (folds, calibrations, sizes) is checked before anything is written.
    let plan = crate::plan::make_plan(&scanned, s)?;
    let p = s.pairs_per_frame(total_frames);
    let draft = make_draft(&scanned, &plan, s, p, warnings);
    Ok((scanned, plan, draft))
}

fn reused_scenes(
    draft: &Draft,
    done: &[(usize, UnitRecord)],
    fresh: &std::collections::HashSet<(usize, String)>,
) -> Vec<bool> {
    (0..draft.scenes.len())
        .map(|si| done.iter().filter(|(s, _)| *s == si).all(|(s, r)| !fresh.contains(&(*s, r.unit.clone()))))
        .collect()
}

/// Run `preprocess shard` on one machine.
pub fn run(opts: &RunOptions) -> Result<Manifest, PreprocessError> {
    let (scanned, plan, draft) = prepare(opts)?;
    let out = &opts.output;
    let previous = read_manifest(out);
    let (done, _) = execute(out, &scanned, &plan, &draft, &opts.settings, previous.as_ref(), &|_| true, opts.progress)?;
    let fresh = fresh_units(out, previous.as_ref(), &draft, &done);
    let reused = reused_scenes(&draft, &done, &fresh);
    finalize(out, &draft, done, &reused, previous.as_ref())
}

/// Units that were written by this run (not reused).
fn fresh_units(
    out: &Path,
    previous: Option<&Manifest>,
    draft: &Draft,
    done: &[(usize, UnitRecord)],
) -> std::collections::HashSet<(usize, String)> {
    let _ = out;
    done.iter()
        .filter(|(si, r)| {
            let header = &draft.scenes[*si];
            !previous
                .and_then(|m| m.scenes.iter().find(|e| e.id == header.id && e.fingerprint == header.fingerprint))
                .is_some_and(|e| e.units.iter().any(|x| x == r))
        })
        .map(|(si, r)| (*si, r.unit.clone()))
        .collect()
}

/// Run partition `part` of `preprocess shard`: the units it owns, into the
/// shared output directory, plus `partitions/part-IIII-of-NNNN.json` for
/// `merge`. No index, folds or manifest: `merge` writes those.
pub fn run_partition(opts: &RunOptions, part: Partition) -> Result<PartitionReport, PreprocessError> {
    let (scanned, plan, draft) = prepare(opts)?;
    let out = &opts.output;
    let previous = read_manifest(out);
    let owned = |i: usize| i % part.count as usize == part.index as usize;
    let (done, reused) =
        execute(out, &scanned, &plan, &draft, &opts.settings, previous.as_ref(), &owned, opts.progress)?;
    let units_total = plan.units().len();
    let frames = done
        .iter()
        .filter(|(_, r)| r.unit.starts_with("shard-"))
        .map(|(si, r)| {
            let n: usize = r.unit["shard-".len()..].parse().expect("shard unit name");
            plan.scenes[*si].shards[n].len() as u64
        })
        .sum();
    let report = PartitionReport { units_total, units_owned: done.len(), units_reused: reused, frames };
    let doc = PartitionDoc { format: "donkit-partition".into(), partition: part, draft, done };
    write_atomic(out, &partition_file(part), &serde_json::to_vec_pretty(&doc).expect("JSON"))?;
    Ok(report)
}

/// Merge the partitions of a run in `out`: check that all N are there and
/// agree, then write the index, folds and manifest exactly as a single run
/// would, and remove the partition files.
pub fn merge(out: &Path) -> Result<Manifest, PreprocessError> {
    let dir = out.join("partitions");
    let err = |path: &Path, reason: String| PreprocessError::Merge { path: path.to_owned(), reason };
    let mut names: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map_err(|e| err(&dir, e.to_string()))?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    names.sort();
    if names.is_empty() {
        return Err(err(&dir, "no partition files (part-IIII-of-NNNN.json)".into()));
    }
    let mut docs = Vec::new();
    for p in &names {
        let b = std::fs::read(p).map_err(|e| err(p, e.to_string()))?;
        let d: PartitionDoc = serde_json::from_slice(&b).map_err(|e| err(p, format!("not a partition file: {e}")))?;
        docs.push((p.clone(), d));
    }
    let n = docs[0].1.partition.count;
    let mut seen = vec![false; n as usize];
    for (p, d) in &docs {
        if d.partition.count != n {
            return Err(err(p, format!("partition of {} but another file is of {n}", d.partition.count)));
        }
        if d.draft != docs[0].1.draft {
            return Err(err(p, format!("its plan differs from {} (other inputs or settings)", docs[0].0.display())));
        }
        seen[d.partition.index as usize] = true;
    }
    if let Some(missing) = seen.iter().position(|x| !x) {
        return Err(err(
            &dir,
            format!(
                "partition {missing} of {n} has not finished (no {})",
                partition_file(Partition { index: missing as u32, count: n })
            ),
        ));
    }
    let draft = docs[0].1.draft.clone();
    let done: Vec<(usize, UnitRecord)> = docs.into_iter().flat_map(|(_, d)| d.done).collect();
    let previous = read_manifest(out);
    let fresh = fresh_units(out, previous.as_ref(), &draft, &done);
    let reused = reused_scenes(&draft, &done, &fresh);
    let m = finalize(out, &draft, done, &reused, previous.as_ref())?;
    for p in &names {
        let _ = std::fs::remove_file(p);
    }
    let _ = std::fs::remove_dir(&dir);
    Ok(m)
}
