//! The tables unit: `geometric/<scene>.npz` (and its augmented form
//! `geometric_aug/<scene>.npz`) and `matches/<scene>.npz` from one pass
//! over the scene's depth. Each table is streamed to its file (no copy of
//! its arrays as bytes, nor of the whole `.npz`).

use super::output::write_output_with;
use super::spill::DepthSpill;
use crate::error::PreprocessError;
use crate::plan::{ScenePlan, UnitKind};
use crate::scanned::ScannedScene;
use crate::settings::ShardSettings;
use crate::tables::{MatchTable, TableCounts, TableRun};
use donkit_format::layout::{geometric_aug_table, geometric_table, match_table};
use donkit_format::manifest::UnitRecord;
use std::collections::BTreeMap;
use std::path::Path;

/// Write the geometric pairs and the match table of a scene, its depth
/// read from its shards under `out` (`from_shards`: this run's, complete)
/// or from the recordings.
pub fn write_tables(
    out: &Path,
    sc: &ScannedScene,
    plan: &ScenePlan,
    s: &ShardSettings,
    from_shards: bool,
) -> Result<UnitRecord, PreprocessError> {
    let id = sc.scene.id.as_str();
    let mut spill =
        if from_shards { DepthSpill::from_shards(out, sc, plan)? } else { DepthSpill::build(out, sc, plan)? };
    let mut load = |geo_pos: &[usize]| spill.load(geo_pos);
    let t = &s.tables;
    let mut outputs = Vec::new();
    let (mut geometric, mut geometric_aug) = (None, None);
    if t.geometric_pairs > 0 {
        let g = crate::tables::geometric_pairs(s.seed, id, &plan.geo, &mut load, t)?;
        outputs.push(write_output_with(out, &geometric_table(id), |w| g.table.write_npz(w).map(drop))?);
        geometric = Some(g.counts);
        if t.augment.enabled {
            // Every frame of the table is one of the plan's table frames.
            let sizes: BTreeMap<i32, [u32; 2]> = plan
                .geo
                .iter()
                .filter_map(|f| Some((i32::try_from(f.frame_index).ok()?, [f.k.width, f.k.height])))
                .collect();
            let size = |f: i32| sizes.get(&f).copied().expect("a table frame is a plan frame");
            let sampler = t.augment.sampler(&s.aug);
            let (a, counts) = donkit_views::geoaug::augment_table(s.seed, id, &g.table, &size, &sampler, s.view_tries);
            outputs.push(write_output_with(out, &geometric_aug_table(id), |w| a.write_npz(w).map(drop))?);
            geometric_aug = Some(counts);
        }
    }
    let support = crate::tables::scene_support(s.seed, id, &plan.geo, &mut load, &t.support)?;
    let table = match &support {
        Some(sup) if plan.fixed_base => crate::tables::fixed_base_table(s.seed, id, &plan.geo, sup, &mut load, t)?,
        Some(sup) => crate::tables::match_table(s.seed, id, &plan.geo, sup, &mut load, t)?,
        None => TableRun {
            table: MatchTable {
                keypoints: if plan.fixed_base { t.fixed_base_keypoints } else { t.match_keypoints },
                ..MatchTable::default()
            },
            counts: TableCounts { shortfall: t.match_pairs as u64, ..TableCounts::default() },
        },
    };
    outputs.push(write_output_with(out, &match_table(id), |w| table.table.write_npz(w).map(drop))?);
    Ok(UnitRecord {
        geometric,
        geometric_aug,
        matches: Some(table.counts),
        support,
        ..UnitRecord::new(UnitKind::Tables.name(), outputs)
    })
}
