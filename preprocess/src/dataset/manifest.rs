//! The end of a run: the wids index, folds.json and the manifest, written
//! last and atomically from the draft and every unit's record.

use super::draft::Draft;
use super::output::write_atomic;
use crate::error::PreprocessError;
use crate::settings::DATASET_FORMAT_VERSION;
use donkit_format::index::{IndexEntry, ShardIndex};
use donkit_format::layout;
use donkit_format::manifest::{Manifest, OutputFile, UnitRecord, FORMAT};
use std::collections::{BTreeMap, HashSet};
use std::path::Path;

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
