//! The manifest's own consistency: counts that add up, scenes and their
//! outputs, seed and format.

use super::problems::Problems;
use donkit_format::layout::shard_name;
use donkit_format::manifest::{Manifest, SceneEntry};
use std::collections::BTreeSet;

// ---------------------------------------------------------------------------
// The whole dataset.

/// Check the manifest's counts and scene entries.
pub fn check_counts(m: &Manifest, pr: &mut Problems) {
    let file = "manifest.json";
    // Saturating: counts of a damaged manifest must not overflow.
    let sum = |f: &dyn Fn(&SceneEntry) -> u64| m.scenes.iter().map(f).fold(0u64, u64::saturating_add);
    let shard_files =
        m.outputs.iter().filter(|o| o.path.starts_with("shards/") && o.path.ends_with(".tar")).count() as u64;
    let expect: [(&str, u64); 8] = [
        ("scenes", m.scenes.len() as u64),
        ("frames", sum(&|s| s.frames)),
        ("pairs", sum(&|s| s.pairs)),
        ("shards", sum(&|s| s.shards.len() as u64)),
        ("duplicates_within_scenes", sum(&|s| s.duplicates)),
        ("shortfalls", sum(&|s| s.shortfalls)),
        ("frames_without_pose", sum(&|s| s.no_pose.values().copied().fold(0u64, u64::saturating_add))),
        ("duplicates_across_scenes", m.cross_scene_duplicates.len() as u64),
    ];
    for (k, want) in expect {
        match m.counts.get(k) {
            Some(&v) if v != want => {
                pr.add(file, format!("counts.{k}"), format!("is {v}, the scenes add up to {want}"));
            }
            None => pr.add(file, format!("counts.{k}"), "missing"),
            _ => {}
        }
    }
    if m.counts.get("shards").is_some_and(|&v| v != shard_files) {
        pr.add(
            file,
            "counts.shards",
            format!("is {}, the manifest lists {shard_files} shard files", m.counts["shards"]),
        );
    }
    // `format` and `format_version` are checked by `Manifest::from_json`.
    if m.seed != m.settings.seed {
        pr.add(file, "seed", format!("is {}, the settings say {}", m.seed, m.settings.seed));
    }
    let sps = m.settings.samples_per_shard.max(1) as u64;
    let mut ids = BTreeSet::new();
    for s in &m.scenes {
        let item = format!("scenes.{}", s.id);
        if !ids.insert(s.id.as_str()) {
            pr.add(file, &item, "scene listed twice");
        }
        if Some(s.pairs) != s.frames.checked_mul(u64::from(m.pairs_per_frame)) {
            pr.add(
                file,
                &item,
                format!("{} pairs, {} frames × {} pairs per frame", s.pairs, s.frames, m.pairs_per_frame),
            );
        }
        // Compared one by one: a damaged frame count must not size anything.
        let want = s.frames.div_ceil(sps);
        if s.shards.len() as u64 != want {
            pr.add(
                file,
                &item,
                format!("{} shards, {} frames in shards of {sps} make {want}", s.shards.len(), s.frames),
            );
        } else if let Some((i, sh)) = s.shards.iter().enumerate().find(|(i, sh)| **sh != shard_name(&s.id, *i)) {
            pr.add(file, &item, format!("shard {i} is `{sh}`, expected `{}`", shard_name(&s.id, i)));
        }
        for sh in &s.shards {
            if !s.outputs.iter().any(|o| &o.path == sh) {
                pr.add(file, &item, format!("shard `{sh}` is not among the scene's outputs"));
            }
        }
        for o in &s.outputs {
            if !m.outputs.contains(o) {
                pr.add(
                    file,
                    &item,
                    format!("output `{}` differs from (or is missing in) the top-level outputs", o.path),
                );
            }
        }
    }
}
