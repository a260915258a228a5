//! The draft of a run: everything of it but the units' results, the same
//! on every partition. Made once from the scan and the plan, with each
//! scene's entry (and its fingerprint of format, settings and inputs).

use crate::plan::{Plan, ScenePlan};
use crate::scan::ScanResult;
use crate::scanned::ScannedScene;
use crate::scene::{Scene, Warning};
use crate::settings::{ShardSettings, DATASET_FORMAT_VERSION};
use donkit_format::folds::FoldsDoc;
use donkit_format::layout::shard_name;
use donkit_format::manifest::{InputEntry, SceneEntry};
use donkit_schemas::meta::SceneKind;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// Everything of a run except the units' results: the same on every partition.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Draft {
    /// The settings.
    pub settings: ShardSettings,
    /// Pairs per frame.
    pub pairs_per_frame: u32,
    /// Inputs.
    pub inputs: Vec<InputEntry>,
    /// Scene entries without their units' results.
    pub scenes: Vec<SceneEntry>,
    /// Unit names per scene, in order.
    pub units: Vec<Vec<String>>,
    /// Samples per shard, per scene.
    pub nsamples: Vec<Vec<usize>>,
    /// Frame hashes in more than one scene.
    pub cross_scene_duplicates: BTreeMap<String, Vec<String>>,
    /// Warnings.
    pub warnings: Vec<Warning>,
    /// folds.json, with `--folds`.
    pub folds: Option<FoldsDoc>,
}

/// The draft of a run from its scan and plan.
pub fn make_draft(scanned: &[ScannedScene], plan: &Plan, s: &ShardSettings, p: u32, warnings: Vec<Warning>) -> Draft {
    let scan_refs: Vec<(String, &ScanResult)> = scanned.iter().map(|x| (x.scene.id.to_string(), &x.scan)).collect();
    Draft {
        settings: s.clone(),
        pairs_per_frame: p,
        inputs: scanned
            .iter()
            .flat_map(|x| {
                x.scene.files.iter().map(|f| InputEntry {
                    file: f.rel.clone(),
                    size: f.size,
                    blake3: f.blake3.clone(),
                    scene: x.scene.id.to_string(),
                })
            })
            .collect(),
        scenes: scanned.iter().zip(&plan.scenes).map(|(sc, sp)| scene_header(sc, sp, s, p)).collect(),
        units: plan.scenes.iter().map(|sp| sp.units.iter().map(|u| u.name()).collect()).collect(),
        nsamples: plan.scenes.iter().map(|sp| sp.shards.iter().map(Vec::len).collect()).collect(),
        cross_scene_duplicates: crate::scan::cross_scene_duplicates(&scan_refs),
        warnings,
        folds: s.folds.and_then(|k| crate::plan::folds_doc(plan, scanned, k, s)),
    }
}

/// Fingerprint of a scene's outputs: format, settings, pairs per frame, inputs.
/// The revision of what the producer writes for given inputs and settings,
/// within one format version: bumped when the same inputs would give other
/// bytes (so that a re-run rebuilds instead of reusing the old outputs).
/// 1: the tables' back-facing test (2026-12-17). 2: matches placed with the
/// local plane fit's depth (2026-12-18). 3: registered depth keeps a
/// foreground's footprint over a farther surface's mesh (2026-12-23).
/// 4: registered depth's edges run halfway between the depth pixels either
/// side (marching squares, 2026-12-24).
pub const PRODUCER_REVISION: u32 = 4;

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
        depth_streams: sc.scan.depth_streams.iter().filter_map(crate::depthstream::DepthStream::record).collect(),
        geometry_check: None,
        table_frames: plan.geo.len() as u64,
        left_out: plan.left_out.clone(),
        shards: (0..plan.shards.len()).map(|n| shard_name(scene.id.as_str(), n)).collect(),
        outputs: Vec::new(),
        units: Vec::new(),
        reused: false,
    }
}
