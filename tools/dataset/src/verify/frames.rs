//! The frame tables (`frames/<scene>.json`) and the wids index
//! (`shards/index.json`).

use super::problems::Problems;
use donkit_format::frames::FramesTable;
use donkit_format::index::{ShardIndex, WIDS_KIND};
use donkit_format::layout::{sample_key, shard_name, SHARD_INDEX};
use donkit_format::manifest::{OutputFile, SceneEntry};
use std::collections::BTreeMap;

/// The frame table rows the checks need.
#[derive(Debug, Clone)]
pub struct FrameRow {
    /// Sample key.
    pub key: String,
    /// Its shard.
    pub shard: String,
    /// Its frame hash.
    pub hash: String,
}

/// Check a frame table against its scene entry; returns its rows (keyed
/// as the format says, whatever the file holds).
pub fn read_frames_table(rel: &str, bytes: &[u8], scene: &SceneEntry, sps: usize, pr: &mut Problems) -> Vec<FrameRow> {
    let t = match FramesTable::from_json(bytes) {
        Ok(t) => t,
        Err(e) => {
            pr.add(rel, "", format!("not a frame table: {e}"));
            return Vec::new();
        }
    };
    if t.scene != scene.id {
        pr.add(rel, "scene", format!("is `{}` but the file belongs to scene `{}`", t.scene, scene.id));
    }
    if t.frames.len() as u64 != scene.frames {
        pr.add(
            rel,
            "frames",
            format!("{} rows but the manifest says the scene has {} frames", t.frames.len(), scene.frames),
        );
    }
    let mut out = Vec::with_capacity(t.frames.len());
    for (i, r) in t.frames.into_iter().enumerate() {
        let item = format!("frames[{i}]");
        if r.frame_index != i {
            pr.add(rel, &item, format!("frame_index is {} (frames must be listed in order from 0)", r.frame_index));
        }
        let key = sample_key(&scene.id, i);
        if r.key != key {
            pr.add(rel, &item, format!("key `{}`, expected `{key}`", r.key));
        }
        let want = shard_name(&scene.id, i / sps.max(1));
        if r.shard != want {
            pr.add(rel, &item, format!("shard `{}`, expected `{want}` ({sps} samples per shard)", r.shard));
        }
        if r.hash.len() != 64 || !r.hash.bytes().all(|b| b.is_ascii_hexdigit()) {
            pr.add(rel, &item, format!("hash `{}` is not 64 hex digits", r.hash));
        }
        out.push(FrameRow { key, shard: r.shard, hash: r.hash });
    }
    out
}

/// Check the wids index against the manifest and the frame tables;
/// returns the samples it gives each shard.
pub fn check_index(
    bytes: &[u8],
    outputs: &BTreeMap<&str, &OutputFile>,
    per_shard: &BTreeMap<&str, u64>,
    pr: &mut Problems,
) -> BTreeMap<String, u64> {
    let file = SHARD_INDEX;
    let mut index_n = BTreeMap::new();
    let idx = match ShardIndex::from_json(bytes) {
        Ok(i) => i,
        Err(e) => {
            pr.add(file, "", format!("not a wids index: {e}"));
            return index_n;
        }
    };
    if idx.kind != WIDS_KIND || idx.wids_version != 1 {
        pr.add(file, "", "not a wids-shard-index-v1 with wids_version 1");
    }
    for (i, e) in idx.shardlist.iter().enumerate() {
        let rel = format!("shards/{}", e.url);
        let item = format!("shardlist[{i}] ({})", e.url);
        let Some(o) = outputs.get(rel.as_str()) else {
            pr.add(file, &item, "names a shard that is not in the manifest");
            continue;
        };
        if e.filesize != o.size {
            pr.add(file, &item, format!("filesize {}, the manifest says {}", e.filesize, o.size));
        }
        let want = per_shard.get(rel.as_str()).copied().unwrap_or(0);
        if e.nsamples != want {
            pr.add(file, &item, format!("nsamples {}, the frame table puts {want} samples in it", e.nsamples));
        }
        if index_n.insert(rel, e.nsamples).is_some() {
            pr.add(file, &item, "shard listed twice");
        }
    }
    for o in outputs.values().filter(|o| o.path.ends_with(".tar")) {
        if !index_n.contains_key(&o.path) {
            pr.add(file, "shardlist", format!("lacks `{}`", o.path));
        }
    }
    index_n
}
