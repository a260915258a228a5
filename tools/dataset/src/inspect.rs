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
//! `donkit_views::render` from `aug.json`, after checking that those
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

pub mod draw;
pub mod mcap;
pub mod options;
mod steps;

pub use draw::{point_color, Shown};
pub use options::{InspectError, InspectOptions, InspectSummary, Step};

use donkit_format::manifest::Manifest;
use donkit_format::sample::SampleMeta;
use draw::{Canvas, Rgb8};
use options::ds_err;
use std::collections::{BTreeMap, BTreeSet};
use steps::{decode, frame_rows, pair_steps, read_samples, rgb_member, table_rows, StepPictures};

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
