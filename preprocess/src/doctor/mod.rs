//! `preprocess doctor`: what a recording's geometry can be trusted with,
//! measured from the data alone before any table is built (issue 34). Per
//! sequence scene, from its depth, intrinsics and transforms: the time
//! offset between the camera's stamps and the robot's ([`offset`]).
//! Scenes where a quantity cannot be observed (stills, a camera that does
//! not move, one frame) say so and why, never a number.

pub mod motion;
pub mod offset;

use crate::dataset::spill::DepthSpill;
use crate::error::PreprocessError;
use crate::scanned::scan_all;
use crate::settings::ShardSettings;
use donkit_schemas::meta::SceneKind;
use offset::{estimate_offset, OffsetEstimate, OffsetFrame, OffsetSearch};
use std::path::{Path, PathBuf};

/// Frames of a scene the check uses at most (evenly spread; bounded memory).
pub const MAX_FRAMES: usize = 64;

/// What the check found for one scene.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneCheck {
    /// Scene id.
    pub scene: String,
    /// The camera–robot time offset, or why it cannot be measured.
    pub time_offset: Result<OffsetEstimate, String>,
}

/// Check every scene of `inputs`; scratch files go to `work` (removed).
pub fn check(
    inputs: &[PathBuf],
    s: &ShardSettings,
    work: &Path,
    search: &OffsetSearch,
) -> Result<Vec<SceneCheck>, PreprocessError> {
    s.validate()?;
    std::fs::create_dir_all(work).map_err(|source| PreprocessError::Output { path: work.to_owned(), source })?;
    let (mut scanned, _warnings) = scan_all(inputs, s, false)?;
    let plan = crate::plan::make_plan(&scanned, s)?;
    let mut out = Vec::with_capacity(scanned.len());
    for (sc, sp) in scanned.iter_mut().zip(&plan.scenes) {
        let scene = sc.scene.id.to_string();
        if sc.scene.kind != SceneKind::Sequence {
            out.push(SceneCheck { scene, time_offset: Err("a stills scene: no camera motion to measure".into()) });
            continue;
        }
        if sp.geo.len() < 2 {
            let why = format!("{} frame(s) with depth, pose and calibration: two are needed", sp.geo.len());
            out.push(SceneCheck { scene, time_offset: Err(why) });
            continue;
        }
        let mut spill = DepthSpill::build(work, sc, sp)?;
        let take = sp.geo.len().min(MAX_FRAMES);
        let picked: Vec<usize> = (0..take).map(|i| i * sp.geo.len() / take).collect();
        let depths = spill.load(&picked)?;
        let frames: Vec<OffsetFrame> = picked
            .iter()
            .zip(depths)
            .map(|(&g, depth)| {
                let f = &sp.geo[g];
                OffsetFrame { stamp_ns: sc.scan.frames[f.frame_index].stamp_ns, k: f.k.clone(), depth }
            })
            .collect();
        let frame_ids: Vec<String> =
            picked.iter().map(|&g| sc.scan.frames[sp.geo[g].frame_index].frame_id.clone()).collect();
        let world = sc.tf.world(s.world_frame.as_deref()).map_err(|e| PreprocessError::Settings {
            reason: format!("scene `{scene}`: the world frame of its transform tree: {e}"),
        })?;
        let gap = s.max_tf_gap_ns;
        let tf = &mut sc.tf;
        let mut pose_at = |i: usize, t: u64| tf.lookup(&world, &frame_ids[i], t, gap).ok();
        let time_offset = estimate_offset(&frames, &mut pose_at, search);
        out.push(SceneCheck { scene, time_offset });
    }
    Ok(out)
}
