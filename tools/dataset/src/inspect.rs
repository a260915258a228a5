//! Inspection of a dataset as training sees it: an MCAP file that Foxglove
//! opens without a plugin, and PNG contact sheets for reports, both drawn
//! from the dataset's own files (shards, tables, manifest) and nothing else.
//!
//! This module owns the choice of what to show and the MCAP side
//! ([`mcap`]); the pictures (dots, lines, tiling) live in [`draw`]. Per
//! selected frame and pair the MCAP holds, at one step of its timeline: the
//! original (`/<camera>/color/image`, the shard's `rgb.png`/`rgb.jpg` bytes
//! unchanged), the two views (`/inspect/view1/image`, `/inspect/view2/image`:
//! the shard's `v{p}a.png`/`v{p}b.png` when it has them, else rendered with
//! `donkit_preprocess::render` from `aug.json`, after checking that those
//! parameters give exactly the stored `vfo.npy`), the views side by side
//! (`/inspect/pair/image`), each with its correspondences from `corr.npy`
//! as `foxglove.ImageAnnotations` (`…/annotations`: points, and lines
//! linking a subsample on the side-by-side image). Geometric pairs and match
//! tables follow as frame A | frame B side by side
//! (`/inspect/geometric/…`, `/inspect/matches/…`).
//!
//! Coordinates: the dataset stores idx (pixel centre at integers); Foxglove
//! annotations put the origin at the top-left corner of the top-left pixel,
//! so every annotation point is the stored coordinate + 0.5.

#![allow(
    clippy::cast_precision_loss,
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    clippy::cast_possible_wrap,
    clippy::cast_lossless,
    reason = "drawing converts coordinates to pixel positions within the canvas"
)]

pub mod draw;
pub mod mcap;

use donkit_format::frames::FramesTable;
use donkit_format::manifest::{Manifest, SceneEntry};
use donkit_format::npy::{parse_npy, parse_npz, Array};
use donkit_format::sample::{aug_from_json, SampleMeta};
use donkit_format::tar::{split_member, TarReader};
use donkit_preprocess::aug::{ViewGeometry, ViewParams};
use draw::{Canvas, Rgb8};
use serde::Serialize;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// What to inspect and where to write it.
#[derive(Debug, Clone)]
pub struct InspectOptions {
    /// The dataset directory.
    pub dataset: PathBuf,
    /// Scene id (None: the first scene of the manifest).
    pub scene: Option<String>,
    /// Frame indices of the scene (empty: frame 0).
    pub frames: Vec<usize>,
    /// Pair indices per frame (empty: pair 0).
    pub pairs: Vec<usize>,
    /// Correspondences drawn per pair (the first rows of `corr.npy`, which
    /// are a uniform random sample of the pair's correspondences).
    pub points: usize,
    /// Of those, how many are linked by lines.
    pub lines: usize,
    /// Rows shown of each of the scene's geometric and match tables.
    pub table_rows: usize,
    /// MCAP output (None: none).
    pub mcap: Option<PathBuf>,
    /// Contact sheet output (None: none).
    pub sheet: Option<PathBuf>,
    /// Height of a picture in the contact sheet, px.
    pub tile_height: u32,
    /// Spacing of the steps of the MCAP timeline, ns.
    pub step_ns: u64,
}

impl Default for InspectOptions {
    fn default() -> Self {
        Self {
            dataset: PathBuf::new(),
            scene: None,
            frames: Vec::new(),
            pairs: Vec::new(),
            points: 200,
            lines: 40,
            table_rows: 2,
            mcap: None,
            sheet: None,
            tile_height: 200,
            step_ns: 1_000_000_000,
        }
    }
}

/// Inspection failed.
#[derive(Debug, Error)]
pub enum InspectError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// A dataset file is not what the format says.
    #[error("{file}: {item}: {reason} (run `verify` on the dataset)")]
    Dataset {
        /// The file, relative to the dataset.
        file: String,
        /// Member, array or field.
        item: String,
        /// What is wrong.
        reason: String,
    },
    /// The selection names something the dataset does not have.
    #[error("{what}")]
    Selection {
        /// What is not there (and what is).
        what: String,
    },
    /// Writing the MCAP failed.
    #[error("{path}: MCAP: {source}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The error.
        source: ::mcap::McapError,
    },
}

fn ds_err(file: &str, item: &str, reason: impl Into<String>) -> InspectError {
    InspectError::Dataset { file: file.to_owned(), item: item.to_owned(), reason: reason.into() }
}

/// One step of the timeline (one row of the contact sheet).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Step {
    /// `pair`, `geometric` or `matches`.
    pub kind: String,
    /// Sample key (pair) or keys of frames A and B (tables).
    pub keys: Vec<String>,
    /// Pair index (pair) or table row (tables).
    pub index: usize,
    /// log_time = publish_time of its messages, ns.
    pub time_ns: u64,
    /// Points drawn per image.
    pub points: usize,
    /// Lines drawn.
    pub lines: usize,
    /// The views came from the shard (true) or were rendered here (false); tables: true.
    pub stored_views: bool,
}

/// What [`inspect`] wrote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InspectSummary {
    /// The scene.
    pub scene: String,
    /// Every step in order.
    pub steps: Vec<Step>,
    /// Size of the contact sheet (width, height), when written.
    pub sheet_size: Option<(u32, u32)>,
    /// Messages written to the MCAP, when written.
    pub mcap_messages: u64,
}

/// The colour of correspondence `i` (the same in every picture and topic):
/// hues spaced by the golden ratio, full saturation.
#[must_use]
pub fn point_color(i: usize) -> [u8; 3] {
    let h = (i as f64 * 0.618_033_988_749_895).fract() * 6.0;
    let x = 1.0 - (h % 2.0 - 1.0).abs();
    let (r, g, b) = match h as u32 {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        3 => (0.0, x, 1.0),
        4 => (x, 0.0, 1.0),
        _ => (1.0, 0.0, x),
    };
    let c = |v: f64| (55.0 + 200.0 * v).round() as u8;
    [c(r), c(g), c(b)]
}

/// One image with its points (idx convention) for drawing and annotating.
#[derive(Debug, Clone)]
pub struct Shown {
    /// Picture.
    pub image: Rgb8,
    /// Encoded bytes for the MCAP (`png` or `jpeg`).
    pub encoded: Vec<u8>,
    /// `png` or `jpeg`.
    pub format: &'static str,
    /// Points, idx, with the index of their colour.
    pub points: Vec<(usize, [f64; 2])>,
}

fn decode(file: &str, item: &str, bytes: &[u8]) -> Result<Rgb8, InspectError> {
    let img = image::load_from_memory(bytes).map_err(|e| ds_err(file, item, format!("undecodable image: {e}")))?;
    let rgb = img.to_rgb8();
    Ok(Rgb8 { width: rgb.width(), height: rgb.height(), data: rgb.into_raw() })
}

/// The members of one sample that inspection reads.
#[derive(Default)]
struct Sample {
    members: BTreeMap<String, Vec<u8>>,
}

/// Stream the shards of `rows` and return, per wanted key, the members
/// whose suffix `keep` accepts (one member in memory at a time besides the
/// kept ones).
fn read_samples(
    root: &Path,
    wanted: &BTreeMap<String, String>,
    keep: &dyn Fn(&str) -> bool,
) -> Result<BTreeMap<String, Sample>, InspectError> {
    let mut by_shard: BTreeMap<&str, BTreeSet<&str>> = BTreeMap::new();
    for (key, shard) in wanted {
        by_shard.entry(shard.as_str()).or_default().insert(key.as_str());
    }
    let mut out: BTreeMap<String, Sample> = BTreeMap::new();
    for (shard, keys) in by_shard {
        let path = root.join(shard);
        let f = std::fs::File::open(&path).map_err(|source| InspectError::Io { path: path.clone(), source })?;
        // Samples are contiguous: stop at the first sample after the last wanted one.
        let mut remaining = keys.len();
        let mut current = String::new();
        for m in TarReader::new(std::io::BufReader::new(f)) {
            let m = m.map_err(|e| ds_err(shard, "", e.to_string()))?;
            let Some((key, suffix)) = split_member(&m.name) else { continue };
            if key != current {
                if remaining == 0 {
                    break;
                }
                key.clone_into(&mut current);
                if keys.contains(key) {
                    remaining -= 1;
                }
            }
            if keys.contains(key) && keep(suffix) {
                out.entry(key.to_owned()).or_default().members.insert(suffix.to_owned(), m.data);
            }
        }
        for k in keys {
            if !out.contains_key(k) {
                return Err(ds_err(shard, k, "sample not found in its shard"));
            }
        }
    }
    Ok(out)
}

fn frame_rows(root: &Path, scene: &SceneEntry) -> Result<Vec<(String, String)>, InspectError> {
    let rel = donkit_format::layout::frames_table(&scene.id);
    let path = root.join(&rel);
    let b = std::fs::read(&path).map_err(|source| InspectError::Io { path, source })?;
    let t = FramesTable::from_json(&b).map_err(|e| ds_err(&rel, "", e.to_string()))?;
    Ok(t.frames.into_iter().map(|r| (r.key, r.shard)).collect())
}

fn member<'a>(s: &'a Sample, file: &str, key: &str, suffix: &str) -> Result<&'a [u8], InspectError> {
    s.members.get(suffix).map(Vec::as_slice).ok_or_else(|| ds_err(file, &format!("{key}.{suffix}"), "missing"))
}

fn rgb_member<'a>(
    s: &'a Sample,
    file: &str,
    key: &str,
) -> Result<(&'a [u8], &'static str, &'static str), InspectError> {
    if let Some(b) = s.members.get("rgb.png") {
        return Ok((b, "png", "rgb.png"));
    }
    if let Some(b) = s.members.get("rgb.jpg") {
        return Ok((b, "jpeg", "rgb.jpg"));
    }
    Err(ds_err(file, &format!("{key}.rgb"), "missing"))
}

/// The pictures of one step, in the order they are drawn side by side.
struct StepPictures {
    step: Step,
    /// Topic prefix and picture for the separate images.
    singles: Vec<(String, String, Shown)>,
    /// Side-by-side topic prefix and the two pictures linked by lines.
    linked: (String, [usize; 2]),
    /// Sheet row: indices into `singles`.
    sheet: Vec<usize>,
    /// Line pairs: (colour index, idx point in linked[0], idx point in linked[1]).
    lines: Vec<(usize, [f64; 2], [f64; 2])>,
    frame_id: String,
}

/// Build the pair steps of one frame.
fn pair_steps(
    file: &str,
    key: &str,
    s: &Sample,
    pairs: &[usize],
    p_total: usize,
    opts: &InspectOptions,
) -> Result<Vec<StepPictures>, InspectError> {
    let meta = SampleMeta::from_json(member(s, file, key, "meta.json")?)
        .map_err(|e| ds_err(file, &format!("{key}.meta.json"), e.to_string()))?;
    let (rgb, format, _) = rgb_member(s, file, key)?;
    let orig = decode(file, &format!("{key}.rgb"), rgb)?;
    let (w, h) = (orig.width, orig.height);
    let corr_item = format!("{key}.corr.npy");
    let corr = parse_npy(member(s, file, key, "corr.npy")?).map_err(|e| ds_err(file, &corr_item, e.to_string()))?;
    if corr.shape.len() != 3 || corr.shape[0] != p_total || corr.shape[2] != 6 {
        return Err(ds_err(file, &corr_item, format!("shape {:?}, expected [{p_total}, N, 6]", corr.shape)));
    }
    let n = corr.shape[1];
    let corr = corr.to_f64();
    let vfo_item = format!("{key}.vfo.npy");
    let vfo = parse_npy(member(s, file, key, "vfo.npy")?).map_err(|e| ds_err(file, &vfo_item, e.to_string()))?;
    if vfo.shape != [p_total, 2, 3, 3] {
        return Err(ds_err(file, &vfo_item, format!("shape {:?}, expected [{p_total}, 2, 3, 3]", vfo.shape)));
    }
    let vfo = vfo.to_f64();
    let aug_item = format!("{key}.aug.json");
    let aug = aug_from_json(member(s, file, key, "aug.json")?).map_err(|e| ds_err(file, &aug_item, e.to_string()))?;
    let camera = meta.camera.clone();
    let frame_id = meta.frame_id.clone();
    let mut renderer = None;
    let mut out = Vec::new();
    for &p in pairs {
        let entry = aug.get(p).ok_or_else(|| ds_err(file, &aug_item, format!("no pair {p}")))?;
        let count = entry.count;
        let shown = count.min(n).min(opts.points);
        let rows: Vec<&[f64]> = (0..shown).map(|r| &corr[(p * n + r) * 6..(p * n + r) * 6 + 6]).collect();
        let mut views = Vec::new();
        let mut stored = true;
        for (j, (tag, vk)) in [("a", "view1"), ("b", "view2")].into_iter().enumerate() {
            let suffix = format!("v{p}{tag}.png");
            if let Some(b) = s.members.get(&suffix) {
                views.push((decode(file, &format!("{key}.{suffix}"), b)?, b.clone()));
                continue;
            }
            stored = false;
            let params: &ViewParams = if j == 0 { &entry.view1 } else { &entry.view2 };
            let g = ViewGeometry::new(params, w, h)
                .ok_or_else(|| ds_err(file, &aug_item, format!("pair {p} {vk}: degenerate geometry")))?;
            let want: Vec<f64> = g.view_from_orig_idx().iter().flatten().copied().collect();
            let stored_m = &vfo[(p * 2 + j) * 9..(p * 2 + j) * 9 + 9];
            let worst = want.iter().zip(stored_m).map(|(a, b)| (a - b).abs() / (1.0 + a.abs())).fold(0.0, f64::max);
            if worst > 1e-9 {
                return Err(ds_err(
                    file,
                    &vfo_item,
                    format!("pair {p} view {}: differs from the aug.json parameters by {worst:.3e}", j + 1),
                ));
            }
            // The pipeline's own renderer, so what is shown is what `--render-views` stores.
            let r = renderer.get_or_insert_with(|| donkit_preprocess::render::ViewRenderer::new(w, h, &orig.data));
            let px = r.render(&params.jitter, &g);
            let img = Rgb8 { width: g.output[0], height: g.output[1], data: px };
            let png = draw::png(&img, false);
            views.push((img, png));
        }
        let [(v1, b1), (v2, b2)]: [(Rgb8, Vec<u8>); 2] = views.try_into().expect("two views");
        let pts = |c: usize| rows.iter().enumerate().map(|(i, r)| (i, [r[c], r[c + 1]])).collect::<Vec<_>>();
        let singles = vec![
            (
                format!("/{camera}/color"),
                frame_id.clone(),
                Shown { image: orig.clone(), encoded: rgb.to_vec(), format, points: pts(4) },
            ),
            (
                "/inspect/view1".to_owned(),
                "inspect_view1".to_owned(),
                Shown { image: v1, encoded: b1, format: "png", points: pts(0) },
            ),
            (
                "/inspect/view2".to_owned(),
                "inspect_view2".to_owned(),
                Shown { image: v2, encoded: b2, format: "png", points: pts(2) },
            ),
        ];
        let lines: Vec<(usize, [f64; 2], [f64; 2])> =
            rows.iter().take(opts.lines).enumerate().map(|(i, r)| (i, [r[0], r[1]], [r[2], r[3]])).collect();
        out.push(StepPictures {
            step: Step {
                kind: "pair".into(),
                keys: vec![key.to_owned()],
                index: p,
                time_ns: 0,
                points: shown,
                lines: lines.len(),
                stored_views: stored,
            },
            singles,
            linked: ("/inspect/pair".into(), [1, 2]),
            sheet: vec![0, 1, 2],
            lines,
            frame_id: frame_id.clone(),
        });
    }
    Ok(out)
}

/// Rows of a table to show: (frame_a, frame_b, colour-indexed point pairs).
type TableRow = (usize, usize, Vec<(usize, [f64; 2], [f64; 2])>);

fn table_rows(
    file: &str,
    bytes: &[u8],
    geometric: bool,
    rows: usize,
    points: usize,
) -> Result<Vec<TableRow>, InspectError> {
    let arrays: BTreeMap<String, Array> =
        parse_npz(bytes).map_err(|e| ds_err(file, "", e.to_string()))?.into_iter().collect();
    let get = |name: &str| arrays.get(name).ok_or_else(|| ds_err(file, name, "missing"));
    let (fa, fb, ua, ub) = (get("frame_a")?, get("frame_b")?, get("uv_a")?, get("uv_b")?);
    if ua.shape.len() != 3 || ua.shape != ub.shape || fa.shape != [ua.shape[0]] || fb.shape != fa.shape {
        return Err(ds_err(file, "uv_a", format!("inconsistent shapes {:?} {:?} {:?}", fa.shape, ua.shape, ub.shape)));
    }
    let (m, k) = (ua.shape[0], ua.shape[1]);
    let (fa, fb, ua, ub) = (fa.to_f64(), fb.to_f64(), ua.to_f64(), ub.to_f64());
    let ok: Vec<bool> = if geometric {
        let c = get("count")?.to_f64();
        (0..m * k).map(|i| (i % k) < c.get(i / k).copied().unwrap_or(0.0) as usize).collect()
    } else {
        get("valid")?.to_f64().into_iter().map(|v| v != 0.0).collect()
    };
    if ok.len() != m * k {
        return Err(ds_err(file, if geometric { "count" } else { "valid" }, "shape does not match uv_a"));
    }
    let mut out = Vec::new();
    for r in 0..m.min(rows) {
        let pts: Vec<(usize, [f64; 2], [f64; 2])> = (0..k)
            .filter(|&j| ok[r * k + j])
            .take(points)
            .enumerate()
            .map(|(i, j)| {
                let q = (r * k + j) * 2;
                (i, [ua[q], ua[q + 1]], [ub[q], ub[q + 1]])
            })
            .collect();
        out.push((fa[r] as usize, fb[r] as usize, pts));
    }
    Ok(out)
}

/// Make the MCAP and/or the contact sheet.
pub fn inspect(opts: &InspectOptions) -> Result<InspectSummary, InspectError> {
    let root = &opts.dataset;
    let mpath = root.join(donkit_format::layout::MANIFEST);
    let mb = std::fs::read(&mpath).map_err(|source| InspectError::Io { path: mpath.clone(), source })?;
    let manifest = Manifest::from_json(&mb).map_err(|e| ds_err("manifest.json", "", e.to_string()))?;
    let scene = match &opts.scene {
        Some(id) => manifest.scenes.iter().find(|s| &s.id == id).ok_or_else(|| InspectError::Selection {
            what: format!(
                "no scene `{id}` in the dataset (scenes: {})",
                manifest.scenes.iter().map(|s| s.id.as_str()).collect::<Vec<_>>().join(", ")
            ),
        })?,
        None => manifest
            .scenes
            .first()
            .ok_or_else(|| InspectError::Selection { what: "the dataset has no scenes".into() })?,
    };
    let rows = frame_rows(root, scene)?;
    let p_total = manifest.pairs_per_frame as usize;
    let frames: BTreeSet<usize> =
        if opts.frames.is_empty() { [0].into() } else { opts.frames.iter().copied().collect() };
    let pairs: Vec<usize> = if opts.pairs.is_empty() { vec![0] } else { opts.pairs.clone() };
    if let Some(&f) = frames.iter().find(|&&f| f >= rows.len()) {
        return Err(InspectError::Selection {
            what: format!("scene `{}` has {} frames; no frame {f}", scene.id, rows.len()),
        });
    }
    if let Some(&p) = pairs.iter().find(|&&p| p >= p_total) {
        return Err(InspectError::Selection {
            what: format!("the dataset has {p_total} pairs per frame; no pair {p}"),
        });
    }
    // Pair steps, frame by frame (shards streamed once, only selected samples kept).
    let wanted: BTreeMap<String, String> = frames.iter().map(|&f| rows[f].clone()).collect();
    let want_pairs: BTreeSet<String> =
        pairs.iter().flat_map(|p| [format!("v{p}a.png"), format!("v{p}b.png")]).collect();
    let samples = read_samples(root, &wanted, &|s: &str| {
        matches!(s, "rgb.png" | "rgb.jpg" | "meta.json" | "corr.npy" | "vfo.npy" | "aug.json") || want_pairs.contains(s)
    })?;
    let mut steps: Vec<StepPictures> = Vec::new();
    for &f in &frames {
        let (key, shard) = &rows[f];
        steps.extend(pair_steps(shard, key, &samples[key], &pairs, p_total, opts)?);
    }
    drop(samples);
    // Table steps.
    let listed: BTreeSet<&str> = manifest.outputs.iter().map(|o| o.path.as_str()).collect();
    let mut table_sets = Vec::new();
    for (dir, geometric) in [("geometric", true), ("matches", false)] {
        let rel = format!("{dir}/{}.npz", scene.id);
        if !listed.contains(rel.as_str()) || opts.table_rows == 0 {
            continue;
        }
        let path = root.join(&rel);
        let b = std::fs::read(&path).map_err(|source| InspectError::Io { path, source })?;
        table_sets.push((dir, table_rows(&rel, &b, geometric, opts.table_rows, opts.points)?));
    }
    let needed: BTreeMap<String, String> = table_sets
        .iter()
        .flat_map(|(_, t)| t.iter().flat_map(|(a, b, _)| [*a, *b]))
        .map(|f| rows.get(f).cloned().ok_or_else(|| ds_err("frames", &f.to_string(), "table frame not in the scene")))
        .collect::<Result<_, _>>()?;
    let originals = read_samples(root, &needed, &|s: &str| matches!(s, "rgb.png" | "rgb.jpg" | "meta.json"))?;
    for (dir, t) in table_sets {
        for (r, (fa, fb, pts)) in t.into_iter().enumerate() {
            let mut singles = Vec::new();
            let mut frame_id = String::new();
            for (f, j) in [(fa, 0), (fb, 1)] {
                let (key, shard) = &rows[f];
                let s = &originals[key];
                let (bytes, format, _) = rgb_member(s, shard, key)?;
                if let Some(m) = s.members.get("meta.json") {
                    if let Ok(v) = SampleMeta::from_json(m) {
                        frame_id = v.frame_id;
                    }
                }
                let points = pts.iter().map(|(i, a, b)| (*i, if j == 0 { *a } else { *b })).collect();
                let image = decode(shard, key, bytes)?;
                let tag = if j == 0 { "a" } else { "b" };
                singles.push((
                    format!("/inspect/{dir}/{tag}"),
                    format!("inspect_{dir}_{tag}"),
                    Shown { image, encoded: bytes.to_vec(), format, points },
                ));
            }
            let lines: Vec<_> = pts.iter().take(opts.lines).copied().collect();
            steps.push(StepPictures {
                step: Step {
                    kind: dir.to_owned(),
                    keys: vec![rows[fa].0.clone(), rows[fb].0.clone()],
                    index: r,
                    time_ns: 0,
                    points: pts.len(),
                    lines: lines.len(),
                    stored_views: true,
                },
                singles,
                linked: (format!("/inspect/{dir}"), [0, 1]),
                sheet: vec![0, 1],
                lines,
                frame_id,
            });
        }
    }
    // Timeline: synthetic, from t = 1 s, one step every step_ns (the steps are
    // not sensor time: one frame has many pairs).
    let t0 = 1_000_000_000u64;
    for (i, s) in steps.iter_mut().enumerate() {
        s.step.time_ns = t0 + i as u64 * opts.step_ns;
    }
    let mut mcap_messages = 0;
    if let Some(path) = &opts.mcap {
        mcap_messages = mcap::write(path, &manifest, scene, &steps, opts, &mb)?;
    }
    let mut sheet_size = None;
    if let Some(path) = &opts.sheet {
        let sheet = sheet(&steps, opts.tile_height);
        sheet_size = Some((sheet.width, sheet.height));
        std::fs::write(path, draw::png(&sheet, true))
            .map_err(|source| InspectError::Io { path: path.clone(), source })?;
    }
    Ok(InspectSummary {
        scene: scene.id.clone(),
        steps: steps.into_iter().map(|s| s.step).collect(),
        sheet_size,
        mcap_messages,
    })
}

/// Gap between pictures of the contact sheet, px.
pub const SHEET_GAP: u32 = 4;

/// The contact sheet: one row per step, its pictures scaled to
/// `tile_height` side by side, dots on every picture, lines between the
/// linked pair.
fn sheet(steps: &[StepPictures], tile_height: u32) -> Rgb8 {
    let th = tile_height.max(8);
    let mut rows: Vec<Canvas> = Vec::new();
    for s in steps {
        let tiles: Vec<&Shown> = s.sheet.iter().map(|&i| &s.singles[i].2).collect();
        rows.push(draw::row(
            &tiles,
            th,
            SHEET_GAP,
            &s.lines,
            [s.linked.1[0], s.linked.1[1]]
                .map(|i| s.sheet.iter().position(|&x| x == i).expect("linked pictures are on the sheet row")),
        ));
    }
    draw::stack(&rows, SHEET_GAP)
}
