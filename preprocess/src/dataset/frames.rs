//! The frame table unit: `frames/<scene>.json`.

use super::output::write_atomic;
use crate::error::PreprocessError;
use crate::plan::{ScenePlan, UnitKind};
use crate::scanned::ScannedScene;
use donkit_format::frames::{FrameRow, FramesTable};
use donkit_format::layout::{frames_table, sample_key, shard_name};
use donkit_format::manifest::UnitRecord;
use std::path::Path;

/// Write the frame table of a scene.
pub fn write_frames(out: &Path, sc: &ScannedScene, plan: &ScenePlan) -> Result<UnitRecord, PreprocessError> {
    let id = sc.scene.id.as_str();
    let frames = sc
        .scan
        .frames
        .iter()
        .enumerate()
        .map(|(i, f)| FrameRow {
            frame_index: i,
            key: sample_key(id, i),
            shard: shard_name(id, plan.shard_of[i]),
            hash: blake3::Hash::from(f.hash).to_hex().to_string(),
            stamp_ns: f.stamp_ns,
            source_file: sc.scene.files[f.loc.file].rel.clone(),
            log_time_ns: f.log_time_ns,
        })
        .collect();
    let table = FramesTable { scene: id.to_owned(), frames };
    let o = write_atomic(out, &frames_table(id), &table.to_json())?;
    Ok(UnitRecord::new(UnitKind::Frames.name(), vec![o]))
}
