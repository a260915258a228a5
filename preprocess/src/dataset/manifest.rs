//! The end of a run: the wids index, folds.json and the manifest, written
//! last and atomically; and what the previous manifest lets a run reuse.

use super::partition::Draft;
use crate::error::PreprocessError;
use crate::plan::ScenePlan;
use crate::scanned::ScannedScene;
use crate::scene::Scene;
use crate::settings::{ShardSettings, DATASET_FORMAT_VERSION};
use donkit_format::index::{IndexEntry, ShardIndex};
use donkit_format::layout::{self, shard_name};
use donkit_format::manifest::{Manifest, OutputFile, SceneEntry, UnitRecord, FORMAT};
use donkit_schemas::meta::SceneKind;
use std::collections::{BTreeMap, HashSet};
use std::path::Path;

/// Write `bytes` to `dir/rel` via a temporary name; returns the manifest entry.
pub fn write_atomic(dir: &Path, rel: &str, bytes: &[u8]) -> Result<OutputFile, PreprocessError> {
    use std::io::Write as _;
    super::output::write_output_with(dir, rel, |w| w.write_all(bytes))
}

/// Fingerprint of a scene's outputs: format, settings, pairs per frame, inputs.
/// The revision of what the producer writes for given inputs and settings,
/// within one format version: bumped when the same inputs would give other
/// bytes (so that a re-run rebuilds instead of reusing the old outputs).
/// 1: the tables' back-facing test (2026-12-17). 2: matches placed with the
/// local plane fit's depth (2026-12-18).
pub const PRODUCER_REVISION: u32 = 2;

fn fingerprint(scene: &Scene, s: &ShardSettings, p: u32) -> String {
    let mut h = blake3::Hasher::new();
    h.update(format!("donkit-dataset v{DATASET_FORMAT_VERSION}").as_bytes());
    if PRODUCER_REVISION > 0 {
        h.update(format!(" r{PRODUCER_REVISION}").as_bytes());
    }
    h.update(&donkit_format::json::to_vec(s));
    h.update(&p.to_le_bytes());
    for f in &scene.files {
        h.update(f.rel.as_bytes());
        h.update(f.blake3.as_bytes());
    }
    h.finalize().to_hex().to_string()
}

/// Do the files still have the sizes and hashes the manifest lists?
pub fn verify_outputs(out: &Path, files: &[OutputFile]) -> bool {
    files.iter().all(|f| {
        let p = out.join(&f.path);
        std::fs::metadata(&p).is_ok_and(|m| m.len() == f.size)
            && donkit_format::read::hash_file(&p).is_ok_and(|(_, h)| h == f.blake3)
    })
}

/// The previous run's manifest, if there is one of this format version
/// (anything else is not reused).
pub fn read_manifest(out: &Path) -> Option<Manifest> {
    let b = std::fs::read(out.join(layout::MANIFEST)).ok()?;
    Manifest::from_json(&b).ok()
}

/// The scene entry before its units ran.
pub fn scene_header(sc: &ScannedScene, plan: &ScenePlan, s: &ShardSettings, p: u32) -> SceneEntry {
    let scene = &sc.scene;
    SceneEntry {
        id: scene.id.to_string(),
        kind: scene.kind,
        role: scene.record.role,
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

/// Index, folds and manifest from the draft and every unit's record.
pub fn finalize(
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
            let o = e.outputs.iter().find(|o| o.path == *rel).ok_or_else(|| PreprocessError::Settings {
                reason: format!("scene `{}`: shard {rel} has no output record (internal)", e.id),
            })?;
            shardlist.push(IndexEntry {
                url: rel.trim_start_matches("shards/").to_owned(),
                nsamples: draft.nsamples[si][n] as u64,
                filesize: o.size,
            });
        }
    }
    let index = ShardIndex::new(shardlist);
    let mut outputs: Vec<OutputFile> = entries.iter().flat_map(|e| e.outputs.clone()).collect();
    outputs.push(write_atomic(out, layout::SHARD_INDEX, &index.to_json())?);
    if let Some(doc) = &draft.folds {
        outputs.push(write_atomic(out, layout::FOLDS, &doc.to_json())?);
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
    let aug_sum = |f: fn(&donkit_format::manifest::AugCounts) -> u64| -> u64 {
        entries.iter().flat_map(|e| &e.units).filter_map(|u| u.geometric_aug.as_ref()).map(f).sum()
    };
    counts.insert("geometric_aug_pairs".to_owned(), aug_sum(|c| c.pairs));
    counts.insert("geometric_aug_kept".to_owned(), aug_sum(|c| c.kept));
    counts.insert("geometric_aug_dropped".to_owned(), aug_sum(|c| c.dropped));
    counts.insert("match_pairs".to_owned(), table_sum(false, |c| c.pairs));
    counts.insert("match_shortfall".to_owned(), table_sum(false, |c| c.shortfall));
    outputs.sort_by(|a, b| a.path.cmp(&b.path));
    let manifest = Manifest {
        format: FORMAT.into(),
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
        let now: HashSet<&str> = manifest.outputs.iter().map(|o| o.path.as_str()).collect();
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
    write_atomic(out, layout::MANIFEST, &m_json.to_json())?;
    Ok(manifest)
}

/// Per scene: were all its units reused?
pub fn reused_scenes(draft: &Draft, done: &[(usize, UnitRecord)], fresh: &HashSet<(usize, String)>) -> Vec<bool> {
    (0..draft.scenes.len())
        .map(|si| done.iter().filter(|(s, _)| *s == si).all(|(s, r)| !fresh.contains(&(*s, r.unit.clone()))))
        .collect()
}

/// Units that were written by this run (not reused).
pub fn fresh_units(
    previous: Option<&Manifest>,
    draft: &Draft,
    done: &[(usize, UnitRecord)],
) -> HashSet<(usize, String)> {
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
