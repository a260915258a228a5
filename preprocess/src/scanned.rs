//! Pass 1 of a run: every input found, grouped into scenes, scanned, and
//! the poses of sequence frames resolved through their transform trees.

use crate::error::{InputError, PreprocessError};
use crate::progress::progress;
use crate::scan::{scan, ScanResult};
use crate::scene::{discover, Scene, Warning};
use crate::settings::ShardSettings;
use crate::tf::TransformBuffer;
use donkit_schemas::meta::SceneKind;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Resolve the poses of a sequence scene's frames through its transform
/// tree. A tree with several roots and no `world_frame` setting is an
/// error (geometry.md), naming the scene's first file.
/// `offset_ms` (a measured offset) replaces the `time_offset_ms` setting
/// for every frame when given.
fn resolve_poses(
    scene: &Scene,
    scan: &mut ScanResult,
    tf: &mut TransformBuffer,
    s: &ShardSettings,
    offset_ms: Option<f64>,
) -> Result<BTreeMap<String, u64>, InputError> {
    let mut no_pose: BTreeMap<String, u64> = BTreeMap::new();
    if tf.is_empty() {
        if !scan.frames.is_empty() {
            no_pose.insert("no transforms in the scene".into(), scan.frames.len() as u64);
        }
        return Ok(no_pose);
    }
    let world = match tf.world(s.world_frame.as_deref()) {
        Ok(w) => w,
        Err(e) => {
            return Err(InputError::Scene {
                path: scene.files[0].path.clone(),
                reason: format!(
                    "scene `{}`: the world frame of its transform tree: {e} (choose one with the `world_frame` setting)",
                    scene.id
                ),
            });
        }
    };
    for f in &mut scan.frames {
        // A known camera clock offset: the image shows the robot's instant stamp − offset.
        f.world_from_camera = None;
        f.pose_error = None;
        let at_ns = match offset_ms.or_else(|| s.time_offset_ms.get(&f.camera).copied()) {
            #[allow(clippy::cast_possible_truncation, reason = "validated to at most 10 s")]
            Some(ms) => f.stamp_ns.saturating_add_signed(-((ms * 1e6).round() as i64)),
            None => f.stamp_ns,
        };
        match tf.lookup(&world, &f.frame_id, at_ns, s.max_tf_gap_ns) {
            Ok(p) => f.world_from_camera = Some(p.to_matrix()),
            Err(e) => {
                let label = match &e {
                    crate::tf::PoseError::UnknownFrame { .. } => "frame not in the transform tree",
                    crate::tf::PoseError::NotConnected { .. } => "not connected to the world frame",
                    crate::tf::PoseError::Extrapolation { .. } => "would need extrapolation",
                    crate::tf::PoseError::Gap { .. } => "transform samples too far apart",
                    crate::tf::PoseError::SeveralRoots { .. } => "several roots",
                };
                *no_pose.entry(label.into()).or_default() += 1;
                f.pose_error = Some(e.to_string());
            }
        }
    }
    Ok(no_pose)
}

/// Look a sequence scene's poses up again with every frame's stamp
/// corrected by `offset_ms` (a measured offset; None: the settings').
pub fn resolve_scene_poses(sc: &mut ScannedScene, s: &ShardSettings, offset_ms: Option<f64>) -> Result<(), InputError> {
    sc.no_pose = resolve_poses(&sc.scene, &mut sc.scan, &mut sc.tf, s, offset_ms)?;
    Ok(())
}

/// A scanned scene, ready to write.
pub struct ScannedScene {
    /// The scene.
    pub scene: Scene,
    /// Its frame table.
    pub scan: ScanResult,
    /// Its transforms.
    pub tf: TransformBuffer,
    /// Frames without a pose, by reason.
    pub no_pose: BTreeMap<String, u64>,
}

/// Discover and scan everything (pass 1).
pub fn scan_all(
    inputs: &[PathBuf],
    s: &ShardSettings,
    progress_on: bool,
) -> Result<(Vec<ScannedScene>, Vec<Warning>), PreprocessError> {
    let (scenes, warnings) = discover(inputs, &s.topics, s.scene_map.as_ref())?;
    let pb = progress(progress_on, scenes.len() as u64, "scanning");
    let scanned: Vec<Result<ScannedScene, InputError>> = scenes
        .into_par_iter()
        .map(|scene| {
            let mut tf = TransformBuffer::default();
            let mut sc = scan(&scene, s, &mut tf)?;
            let no_pose = if scene.kind == SceneKind::Sequence {
                resolve_poses(&scene, &mut sc, &mut tf, s, None)?
            } else {
                BTreeMap::new()
            };
            pb.inc(1);
            Ok(ScannedScene { scene, scan: sc, tf, no_pose })
        })
        .collect();
    pb.finish_and_clear();
    let scanned = scanned.into_iter().collect::<Result<Vec<_>, _>>()?;
    let mut warnings = warnings;
    for sc in &scanned {
        for note in &sc.scan.notes {
            warnings.push(Warning { file: sc.scene.files[0].rel.clone(), message: note.clone() });
        }
    }
    Ok((scanned, warnings))
}
