//! Dataset verification (`verify DATASET`): checks a `preprocess shard`
//! output against its own manifest and the dataset contract
//! (`docs/DATASET_FORMAT.md`), reading every file through `donkit-format`.
//! One module per thing checked: [`manifest`] (its counts and entries),
//! [`frames`] (frame tables and the wids index), [`shard`] and [`sample`]
//! (every member of every sample), [`tables`] and [`folds`].
//!
//! What is checked: the manifest (parses; every listed file present with its
//! size and blake3; no `*.tmp` leftovers or unlisted files; counts add up),
//! the frame tables and the wids index (keys, shards, sample counts), every
//! sample of every shard (members, frame hash, `meta.json`, `depth.npy`,
//! `corr.npy`, `vfo.npy`, `aug.json`, rendered views), the match and
//! geometric tables when present, and the folds. Shards are read once, one
//! member at a time (hashed while parsed), in parallel over shards; the
//! problems come out in a fixed order for any thread count.

#![allow(
    clippy::case_sensitive_file_extension_comparisons,
    reason = "dataset file names are fixed by the format, lower-case"
)]

pub mod folds;
pub mod frames;
pub mod geoaug;
pub mod hashing;
pub mod manifest;
pub mod problems;
pub mod sample;
pub mod shard;
pub mod tables;

pub use hashing::{compare_hash, HashingReader};
pub use problems::{Checked, Problem, Problems, Report};
pub use tables::{check_table, TableKind};

use donkit_format::layout;
use donkit_format::manifest::{Manifest, OutputFile, SceneEntry};
use donkit_format::npy::parse_npz;
use donkit_schemas::meta::SceneKind;
use frames::FrameRow;
use rayon::prelude::*;
use sample::{SampleRules, ShardOutcome};
use shard::check_shard;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Verification could not start.
#[derive(Debug, Error)]
pub enum VerifyError {
    /// The dataset path is not a directory.
    #[error("{path}: not a dataset directory")]
    NotADirectory {
        /// The path.
        path: PathBuf,
    },
    /// The directory could not be listed.
    #[error("{path}: cannot list: {source}")]
    List {
        /// The directory.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
}

fn walk(dir: &Path, rel: &str, out: &mut Vec<String>) -> Result<(), VerifyError> {
    let entries = std::fs::read_dir(dir).map_err(|source| VerifyError::List { path: dir.to_owned(), source })?;
    let mut names: Vec<(String, bool)> = Vec::new();
    for e in entries {
        let e = e.map_err(|source| VerifyError::List { path: dir.to_owned(), source })?;
        let is_dir = e.file_type().is_ok_and(|t| t.is_dir());
        names.push((e.file_name().to_string_lossy().into_owned(), is_dir));
    }
    names.sort();
    for (name, is_dir) in names {
        let r = if rel.is_empty() { name.clone() } else { format!("{rel}/{name}") };
        if is_dir {
            walk(&dir.join(&name), &r, out)?;
        } else {
            out.push(r);
        }
    }
    Ok(())
}

/// Read a whole (non-shard) file and compare it with its manifest entry.
fn check_whole_file(root: &Path, o: &OutputFile, pr: &mut Problems, c: &mut Checked) -> Option<Vec<u8>> {
    match std::fs::read(root.join(&o.path)) {
        Ok(b) => {
            c.files += 1;
            c.bytes += b.len() as u64;
            compare_hash(&o.path, b.len() as u64, blake3::hash(&b).to_hex().as_str(), o, pr);
            Some(b)
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            pr.add(&o.path, "", "listed in the manifest but missing");
            None
        }
        Err(e) => {
            pr.add(&o.path, "", format!("cannot read: {e}"));
            None
        }
    }
}

/// Verify the dataset at `root`.
pub fn verify(root: &Path) -> Result<Report, VerifyError> {
    if !root.is_dir() {
        return Err(VerifyError::NotADirectory { path: root.to_owned() });
    }
    let mut pr = Problems(Vec::new());
    let mut checked = Checked::default();
    let report =
        |pr: Problems, checked: Checked| Report { dataset: root.display().to_string(), problems: pr.0, checked };
    let mut files = Vec::new();
    walk(root, "", &mut files)?;
    for f in files.iter().filter(|f| f.ends_with(".tmp")) {
        pr.add(f, "", "temporary file left over (an interrupted write)");
    }
    let bytes = match std::fs::read(root.join(layout::MANIFEST)) {
        Ok(b) => b,
        Err(e) => {
            pr.add("manifest.json", "", format!("cannot read: {e} (an unfinished or foreign directory)"));
            return Ok(report(pr, checked));
        }
    };
    let m = match Manifest::from_json(&bytes) {
        Ok(m) => m,
        Err(e) => {
            pr.add(layout::MANIFEST, "", format!("does not parse: {e}"));
            return Ok(report(pr, checked));
        }
    };
    checked.scenes = m.scenes.len() as u64;
    manifest::check_counts(&m, &mut pr);
    let outputs: BTreeMap<&str, &OutputFile> = m.outputs.iter().map(|o| (o.path.as_str(), o)).collect();
    if outputs.len() != m.outputs.len() {
        pr.add("manifest.json", "outputs", "a path is listed twice");
    }
    let listed: BTreeSet<&str> = outputs.keys().copied().collect();
    // Where a reader globs (shards/*.tar, frames/*.json, tables), an unlisted file is a hazard.
    for f in &files {
        let visible = f == layout::FOLDS || layout::DIRS.iter().any(|d| f.starts_with(d));
        if visible && !f.ends_with(".tmp") && !listed.contains(f.as_str()) {
            pr.add(f, "", "not listed in the manifest (readers must not see it)");
        }
    }
    // Small files: hashed whole.
    let mut small: BTreeMap<&str, Vec<u8>> = BTreeMap::new();
    for o in m.outputs.iter().filter(|o| !o.path.ends_with(".tar")) {
        if let Some(b) = check_whole_file(root, o, &mut pr, &mut checked) {
            small.insert(o.path.as_str(), b);
        }
    }
    // Frame tables.
    let sps = m.settings.samples_per_shard;
    let mut tables: BTreeMap<&str, Vec<FrameRow>> = BTreeMap::new();
    for s in &m.scenes {
        let rel = layout::frames_table(&s.id);
        let rows = if let Some(b) = small.get(rel.as_str()) {
            frames::read_frames_table(&rel, b, s, sps, &mut pr)
        } else {
            if !listed.contains(rel.as_str()) {
                pr.add(&rel, "", "frame table not listed in the manifest");
            }
            Vec::new()
        };
        tables.insert(s.id.as_str(), rows);
    }
    // The wids index.
    let shard_outputs: Vec<&OutputFile> = m.outputs.iter().filter(|o| o.path.ends_with(".tar")).collect();
    let per_shard: BTreeMap<&str, u64> = tables.values().flatten().fold(BTreeMap::new(), |mut acc, r| {
        *acc.entry(r.shard.as_str()).or_default() += 1;
        acc
    });
    let index_n = match small.get(layout::SHARD_INDEX) {
        None if !listed.contains(layout::SHARD_INDEX) => {
            pr.add(layout::SHARD_INDEX, "", "not listed in the manifest");
            BTreeMap::new()
        }
        None => BTreeMap::new(),
        Some(b) => frames::check_index(b, &outputs, &per_shard, &mut pr),
    };
    // Shards, in parallel.
    let mut jobs: Vec<(&SceneEntry, &str)> = Vec::new();
    for s in &m.scenes {
        for sh in &s.shards {
            jobs.push((s, sh.as_str()));
        }
    }
    for o in &shard_outputs {
        if !jobs.iter().any(|(_, rel)| *rel == o.path) {
            pr.add(&o.path, "", "listed in the manifest's outputs but a shard of no scene (not read)");
        }
    }
    let outcomes: Vec<ShardOutcome> = jobs
        .par_iter()
        .map(|(s, rel)| {
            let expected: Vec<&FrameRow> = tables[s.id.as_str()].iter().filter(|r| r.shard == *rel).collect();
            let rules = SampleRules {
                scene: &s.id,
                pairs: m.pairs_per_frame as usize,
                correspondences: m.settings.correspondences,
                render_views: m.settings.render_views,
            };
            if !listed.contains(rel) {
                let mut o = ShardOutcome::default();
                o.problems.push(Problem {
                    file: (*rel).to_owned(),
                    item: String::new(),
                    what: "shard of a scene not in the manifest's outputs".into(),
                });
                return o;
            }
            check_shard(root, outputs.get(rel).copied(), rel, &expected, &rules)
        })
        .collect();
    let mut dims: BTreeMap<&str, Vec<Option<(u32, u32)>>> =
        // Sized from the frame tables read (bounded by their files), not from a manifest count.
        m.scenes.iter().map(|s| (s.id.as_str(), vec![None; tables.get(s.id.as_str()).map_or(0, Vec::len)])).collect();
    let mut scene_shortfalls: BTreeMap<&str, (u64, bool)> = BTreeMap::new();
    for ((s, rel), o) in jobs.iter().zip(outcomes) {
        pr.0.extend(o.problems);
        if o.read {
            checked.files += 1;
            checked.shards += 1;
            checked.bytes += o.bytes;
        }
        checked.samples += o.samples;
        checked.pairs += o.pairs;
        checked.correspondences += o.correspondences;
        if let Some(&n) = index_n.get(*rel) {
            if o.read && o.samples != n {
                pr.add("shards/index.json", *rel, format!("nsamples {n}, the tar holds {} samples", o.samples));
            }
        }
        let e = scene_shortfalls.entry(s.id.as_str()).or_insert((0, true));
        e.0 += o.shortfalls;
        e.1 &= o.read;
        let d = dims.get_mut(s.id.as_str()).expect("scene");
        for (i, w, h) in o.dims {
            if let Some(slot) = d.get_mut(i) {
                *slot = Some((w, h));
            }
        }
    }
    for s in &m.scenes {
        if let Some(&(n, complete)) = scene_shortfalls.get(s.id.as_str()) {
            if complete && n != s.shortfalls {
                pr.add(
                    "manifest.json",
                    format!("scenes.{}", s.id),
                    format!("shortfalls {}, the shards hold {n}", s.shortfalls),
                );
            }
        }
    }
    // Tables.
    let mut table_rows: BTreeMap<&str, u64> = BTreeMap::new();
    for s in &m.scenes {
        for (dir, kind) in [("matches", TableKind::Matches), ("geometric", TableKind::Geometric)] {
            let rel =
                if kind == TableKind::Matches { layout::match_table(&s.id) } else { layout::geometric_table(&s.id) };
            match small.get(rel.as_str()) {
                Some(b) => {
                    checked.tables += 1;
                    pr.0.extend(check_table(&rel, b, kind, &dims[s.id.as_str()]));
                    let rows = parse_npz(b).ok().and_then(|v| {
                        v.into_iter().find(|(n, _)| n == "frame_a").and_then(|(_, a)| a.shape.first().copied())
                    });
                    let e = table_rows.entry(dir).or_default();
                    *e = e.saturating_add(rows.unwrap_or(0) as u64);
                }
                None if !listed.contains(rel.as_str()) && s.kind == SceneKind::Sequence => {
                    checked.skipped.push(format!("{rel}: not in the dataset"));
                }
                None => {}
            }
        }
    }
    // Augmented geometric pairs: against the geometric pairs they carry.
    let want_aug = m.settings.tables.geometric_pairs > 0 && m.settings.tables.augment.enabled;
    let mut aug_kept = 0u64;
    for s in &m.scenes {
        let rel = layout::geometric_aug_table(&s.id);
        match small.get(rel.as_str()) {
            Some(b) => {
                checked.tables += 1;
                let geo = small.get(layout::geometric_table(&s.id).as_str()).map(Vec::as_slice);
                let (problems, kept) = geoaug::check_augmented(&rel, b, geo, &dims[s.id.as_str()]);
                pr.0.extend(problems);
                aug_kept += kept;
            }
            None if want_aug
                && listed.contains(layout::geometric_table(&s.id).as_str())
                && !listed.contains(rel.as_str()) =>
            {
                pr.add(
                    &rel,
                    "",
                    "not in the manifest although the scene has geometric pairs and the settings augment them",
                );
            }
            None => {}
        }
    }
    if let Some(&n) = m.counts.get("geometric_aug_kept") {
        if n != aug_kept && pr.0.is_empty() {
            pr.add("manifest.json", "counts.geometric_aug_kept", format!("is {n}, the tables hold {aug_kept} rows"));
        }
    }
    for (dir, key) in [("geometric", "geometric_pairs"), ("matches", "match_pairs")] {
        if let (Some(&n), Some(&rows)) = (m.counts.get(key), table_rows.get(dir)) {
            if n != rows {
                pr.add("manifest.json", format!("counts.{key}"), format!("is {n}, the {dir} tables hold {rows} rows"));
            }
        }
    }
    // Folds.
    match (m.settings.folds, small.get(layout::FOLDS)) {
        (_, Some(b)) => folds::check_folds(b, &m, &listed, &mut pr, &mut checked),
        (Some(k), None) => {
            if !listed.contains("folds.json") {
                pr.add("folds.json", "", format!("not in the manifest although the settings ask for {k} folds"));
            }
        }
        (None, None) => checked.skipped.push("folds.json: the dataset has no folds".into()),
    }
    Ok(report(pr, checked))
}
