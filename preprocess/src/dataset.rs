//! `preprocess shard`: recordings → WebDataset shards with synthetic
//! correspondence pairs, frame tables, the wids index and the manifest
//! (written last, atomically). Deterministic for any thread count,
//! incremental per scene, bounded in-flight work.

use crate::aug::{sample_pair, Pair};
use crate::error::{InputError, PreprocessError};
use crate::mcapread::McapFile;
use crate::npy::{Array, Dtype};
use crate::rng::PairRng;
use crate::scan::{scan, ColorStore, FrameRec, ScanResult};
use crate::scene::{discover, Scene, Warning};
use crate::settings::{ShardSettings, DATASET_FORMAT_VERSION};
use crate::tar;
use crate::tf::TransformBuffer;
use donkit_schemas::image::RawImageView;
use donkit_schemas::meta::SceneKind;
use donkit_schemas::msg::{self, MessageKind};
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
    /// Shards of the scene (relative paths).
    pub shards: Vec<String>,
    /// Every output of the scene.
    pub outputs: Vec<OutputFile>,
    /// Reused from the previous run.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub reused: bool,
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

fn png_rgb8(w: u32, h: u32, rgb: &[u8]) -> Vec<u8> {
    use image::ImageEncoder;
    let mut out = Vec::new();
    image::codecs::png::PngEncoder::new_with_quality(
        &mut out,
        image::codecs::png::CompressionType::Fast,
        image::codecs::png::FilterType::Sub,
    )
    .write_image(rgb, w, h, image::ExtendedColorType::Rgb8)
    .expect("PNG encoding into memory of a consistent buffer");
    out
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
            let img: msg::RawImage = msg::decode(MessageKind::RawImage, &fi.color).map_err(|e| e.to_string())?;
            let v = RawImageView::new(&img).map_err(|e| e.to_string())?;
            let rgb = v.to_rgb8();
            ("rgb.png", png_rgb8(v.width, v.height, &rgb), Some(rgb))
        }
        ColorStore::Compressed(fmt) => {
            let img: msg::CompressedImage =
                msg::decode(MessageKind::CompressedImage, &fi.color).map_err(|e| e.to_string())?;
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
        let img: msg::RawImage = msg::decode(MessageKind::RawImage, d).map_err(|e| e.to_string())?;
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
    // The original's pyramid, shared by the views without jitter (built on first use).
    let mut pyramid = None;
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
        if s.render_views {
            if let Some(px) = &pixels {
                for (tag, v, g) in [("a", &pair.view1, &pair.geom1), ("b", &pair.view2, &pair.geom2)] {
                    // Jitter first, on the original (the design note's order), then one warp.
                    let img = if v.jitter.applied {
                        crate::render::render_view_reference(rec.width, rec.height, px, &v.jitter, g)
                    } else {
                        let pyr = pyramid.get_or_insert_with(|| {
                            crate::render::Pyramid::new(crate::render::RgbF::from_rgb8(rec.width, rec.height, px), 6)
                        });
                        crate::render::render_view_pyr(pyr, &v.jitter, g)
                    };
                    rendered.push((format!("{key}.v{i}{tag}.png"), png_rgb8(g.output[0], g.output[1], &img)));
                }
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

/// Resolve the poses of a sequence scene's frames through its transform tree.
fn resolve_poses(scan: &mut ScanResult, tf: &mut TransformBuffer, s: &ShardSettings) -> BTreeMap<String, u64> {
    let mut no_pose: BTreeMap<String, u64> = BTreeMap::new();
    if tf.is_empty() {
        if !scan.frames.is_empty() {
            no_pose.insert("no transforms in the scene".into(), scan.frames.len() as u64);
        }
        return no_pose;
    }
    let world = match tf.world(s.world_frame.as_deref()) {
        Ok(w) => w,
        Err(e) => {
            no_pose.insert(e.to_string(), scan.frames.len() as u64);
            for f in &mut scan.frames {
                f.pose_error = Some(e.to_string());
            }
            return no_pose;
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
    no_pose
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
    let (scenes, warnings) = discover(inputs)?;
    let pb = progress(progress_on, scenes.len() as u64, "scanning");
    let scanned: Vec<Result<ScannedScene, InputError>> = scenes
        .into_par_iter()
        .map(|scene| {
            let mut tf = TransformBuffer::default();
            let mut sc = scan(&scene, s.depth_tolerance_ns, &mut tf)?;
            let no_pose =
                if scene.kind == SceneKind::Sequence { resolve_poses(&mut sc, &mut tf, s) } else { BTreeMap::new() };
            pb.inc(1);
            Ok(ScannedScene { scene, scan: sc, tf, no_pose })
        })
        .collect();
    pb.finish_and_clear();
    let scanned = scanned.into_iter().collect::<Result<Vec<_>, _>>()?;
    Ok((scanned, warnings))
}

fn write_scene(
    out: &Path,
    sc: &ScannedScene,
    s: &ShardSettings,
    p: u32,
    pb: &indicatif::ProgressBar,
) -> Result<SceneEntry, PreprocessError> {
    let scene = &sc.scene;
    let id = scene.id.as_str();
    let frames = &sc.scan.frames;
    let mut files: Vec<McapFile> = scene.files.iter().map(|f| McapFile::open(&f.path)).collect::<Result<_, _>>()?;
    let mut outputs = Vec::new();
    let mut shards = Vec::new();
    let (mut pairs, mut shortfalls) = (0u64, 0u64);
    let mut frame_rows = Vec::with_capacity(frames.len());
    let batch = (rayon::current_num_threads() * 4).max(8);
    let mut writer: Option<ShardWriter> = None;
    for (b0, chunk) in frames.chunks(batch).enumerate().map(|(i, c)| (i * batch, c)) {
        // Fetch this batch's messages, file by file (each chunk read once).
        let mut color: Vec<Option<Vec<u8>>> = vec![None; chunk.len()];
        let mut depth: Vec<Option<Vec<u8>>> = vec![None; chunk.len()];
        for (fi, file) in files.iter_mut().enumerate() {
            let mut wanted = Vec::new();
            let mut slots = Vec::new();
            for (k, f) in chunk.iter().enumerate() {
                if f.loc.file == fi {
                    wanted.push((f.loc.chunk, f.loc.ordinal));
                    slots.push((k, false));
                }
                if let Some(d) = f.depth.filter(|d| d.loc.file == fi) {
                    wanted.push((d.loc.chunk, d.loc.ordinal));
                    slots.push((k, true));
                }
            }
            if wanted.is_empty() {
                continue;
            }
            for (m, (k, is_depth)) in file.fetch(&wanted)?.into_iter().zip(slots) {
                if is_depth {
                    depth[k] = Some(m.data);
                } else {
                    color[k] = Some(m.data);
                }
            }
        }
        let inputs: Vec<FrameInput<'_>> = chunk
            .iter()
            .enumerate()
            .map(|(k, rec)| FrameInput {
                scene: id,
                index: b0 + k,
                rec,
                color: color[k].take().expect("fetched"),
                depth: depth[k].take(),
                calib: rec.calib.and_then(|c| sc.scan.calibs.get(&rec.camera).map(|l| &l[c])),
                source_file: &scene.files[rec.loc.file].rel,
            })
            .collect();
        let built: Vec<Result<BuiltSample, String>> = inputs.par_iter().map(|fi| build_sample(fi, s, p)).collect();
        for (fi, b) in inputs.iter().zip(built) {
            let b = b.map_err(|reason| InputError::BadMessage {
                path: scene.files[fi.rec.loc.file].path.clone(),
                topic: fi.rec.topic.clone(),
                log_time_ns: fi.rec.log_time_ns,
                reason,
            })?;
            let shard_no = fi.index / s.samples_per_shard;
            if fi.index % s.samples_per_shard == 0 {
                if let Some(w) = writer.take() {
                    let (o, _) = w.finish()?;
                    outputs.push(o);
                }
                let rel = shard_name(id, shard_no);
                shards.push(rel.clone());
                writer = Some(ShardWriter::create(out, rel)?);
            }
            writer.as_mut().expect("open shard").append(&b.members)?;
            pairs += b.pairs;
            shortfalls += b.shortfalls;
            frame_rows.push(serde_json::json!({
                "frame_index": fi.index,
                "key": sample_key(id, fi.index),
                "shard": shard_name(id, shard_no),
                "hash": hex(&fi.rec.hash),
                "stamp_ns": fi.rec.stamp_ns,
                "source_file": fi.source_file,
                "log_time_ns": fi.rec.log_time_ns,
            }));
            pb.inc(1);
        }
    }
    if let Some(w) = writer.take() {
        let (o, _) = w.finish()?;
        outputs.push(o);
    }
    let table = serde_json::json!({ "scene": id, "frames": frame_rows });
    outputs.push(write_atomic(out, &format!("frames/{id}.json"), &serde_json::to_vec_pretty(&table).expect("JSON"))?);
    Ok(SceneEntry {
        id: id.to_owned(),
        kind: scene.kind.as_str().to_owned(),
        role: scene.record.role.as_str().to_owned(),
        files: scene.files.iter().map(|f| f.rel.clone()).collect(),
        fingerprint: fingerprint(scene, s, p),
        frames: frames.len() as u64,
        duplicates: sc.scan.duplicates,
        pairs,
        shortfalls,
        no_pose: sc.no_pose.clone(),
        no_depth: if scene.kind == SceneKind::Sequence { sc.scan.unpaired } else { 0 },
        shards,
        outputs,
        reused: false,
    })
}

fn read_manifest(out: &Path) -> Option<Manifest> {
    let b = std::fs::read(out.join("manifest.json")).ok()?;
    serde_json::from_slice(&b).ok()
}

/// Run `preprocess shard`.
pub fn run(opts: &RunOptions) -> Result<Manifest, PreprocessError> {
    let s = &opts.settings;
    s.validate().map_err(|reason| PreprocessError::Settings { reason })?;
    let out = &opts.output;
    std::fs::create_dir_all(out).map_err(|source| PreprocessError::Output { path: out.clone(), source })?;
    let (scanned, warnings) = scan_all(&opts.inputs, s, opts.progress)?;
    let total_frames: u64 = scanned.iter().map(|x| x.scan.frames.len() as u64).sum();
    // Folds are checked before anything is written.
    let fold_ids: Vec<String> = scanned
        .iter()
        .filter(|x| x.scene.record.role == donkit_schemas::meta::SceneRole::Fold)
        .map(|x| x.scene.id.to_string())
        .collect();
    let folds = match s.folds {
        Some(k) => Some(crate::folds::make_folds(&fold_ids, k).map_err(|e| PreprocessError::Settings {
            reason: if fold_ids.len() == 1 && scanned.iter().any(|x| x.scene.kind == SceneKind::Stills) {
                format!("{e}; splitting a single stills scene by bin configuration is not implemented yet")
            } else {
                e.to_string()
            },
        })?),
        None => None,
    };
    let p = s.pairs_per_frame(total_frames);
    let previous = read_manifest(out);
    let pb = progress(opts.progress, total_frames, "writing");
    let mut entries = Vec::new();
    for sc in &scanned {
        let fp = fingerprint(&sc.scene, s, p);
        let reuse = previous
            .as_ref()
            .and_then(|m| m.scenes.iter().find(|e| e.id == sc.scene.id.as_str() && e.fingerprint == fp))
            .filter(|e| verify_outputs(out, &e.outputs))
            .cloned();
        match reuse {
            Some(mut e) => {
                e.reused = true;
                pb.inc(e.frames);
                entries.push(e);
            }
            None => entries.push(write_scene(out, sc, s, p, &pb)?),
        }
    }
    pb.finish_and_clear();
    // wids-style index over every shard.
    let mut shardlist = Vec::new();
    for e in &entries {
        for o in e.outputs.iter().filter(|o| o.path.starts_with("shards/")) {
            let n = e.shards.iter().position(|x| *x == o.path).map_or(0, |i| {
                let full = e.frames as usize;
                (full - i * s.samples_per_shard).min(s.samples_per_shard)
            });
            shardlist.push(serde_json::json!({
                "url": o.path.trim_start_matches("shards/"),
                "nsamples": n,
                "filesize": o.size,
            }));
        }
    }
    let index = serde_json::json!({ "__kind__": "wids-shard-index-v1", "wids_version": 1, "shardlist": shardlist });
    let mut outputs: Vec<OutputFile> = entries.iter().flat_map(|e| e.outputs.clone()).collect();
    outputs.push(write_atomic(out, "shards/index.json", &serde_json::to_vec_pretty(&index).expect("JSON"))?);
    if let (Some(folds), Some(k)) = (&folds, s.folds) {
        let shards_of = |ids: &[String]| -> Vec<String> {
            entries.iter().filter(|e| ids.contains(&e.id)).flat_map(|e| e.shards.clone()).collect()
        };
        let list: Vec<serde_json::Value> = folds
            .iter()
            .map(|f| {
                serde_json::json!({
                    "fold": f.fold,
                    "train": f.train,
                    "val": f.val,
                    "test": f.test,
                    "shards": { "train": shards_of(&f.train), "val": shards_of(&f.val), "test": shards_of(&f.test) },
                })
            })
            .collect();
        let doc = serde_json::json!({ "k": k, "folds": list });
        outputs.push(write_atomic(out, "folds.json", &serde_json::to_vec_pretty(&doc).expect("JSON"))?);
    }
    let scan_refs: Vec<(String, &ScanResult)> = scanned.iter().map(|x| (x.scene.id.to_string(), &x.scan)).collect();
    let cross = crate::scan::cross_scene_duplicates(&scan_refs);
    let mut counts = BTreeMap::new();
    counts.insert("scenes".to_owned(), entries.len() as u64);
    counts.insert("frames".to_owned(), total_frames);
    counts.insert("duplicates_within_scenes".to_owned(), entries.iter().map(|e| e.duplicates).sum());
    counts.insert("duplicates_across_scenes".to_owned(), cross.len() as u64);
    counts.insert("pairs".to_owned(), entries.iter().map(|e| e.pairs).sum());
    counts.insert("shortfalls".to_owned(), entries.iter().map(|e| e.shortfalls).sum());
    counts.insert("frames_without_pose".to_owned(), entries.iter().map(|e| e.no_pose.values().sum::<u64>()).sum());
    counts.insert("shards".to_owned(), entries.iter().map(|e| e.shards.len() as u64).sum());
    let inputs = scanned
        .iter()
        .flat_map(|x| {
            x.scene.files.iter().map(|f| InputEntry {
                file: f.rel.clone(),
                size: f.size,
                blake3: f.blake3.clone(),
                scene: x.scene.id.to_string(),
            })
        })
        .collect();
    outputs.sort_by(|a, b| a.path.cmp(&b.path));
    let manifest = Manifest {
        format: "donkit-dataset".into(),
        format_version: DATASET_FORMAT_VERSION,
        tool: format!("donkit-preprocess {}", env!("CARGO_PKG_VERSION")),
        settings: s.clone(),
        seed: s.seed,
        pairs_per_frame: p,
        inputs,
        scenes: entries,
        outputs,
        counts,
        cross_scene_duplicates: cross,
        warnings,
    };
    // Outputs of the previous run that this one no longer lists are removed.
    if let Some(prev) = &previous {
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
