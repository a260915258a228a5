//! The plan of a run, computed from the scan alone and identical on every
//! machine: which frames go to which shard, which frames can enter the
//! geometric tables, the units of work (one per shard, per frame table,
//! and one per scene for its geometric pairs and match table) and which
//! partition owns each, and
//! the folds with every file each role needs.
//!
//! Because the plan depends only on the inputs and the settings, `--partition
//! I/N` runs can each execute their share of the units and a `merge` gets
//! the same bytes as a single run.

use crate::error::{InputError, PreprocessError};
use crate::folds::{make_folds, Fold};
use crate::scanned::ScannedScene;
use crate::settings::ShardSettings;
use crate::tables::GeoFrame;
use donkit_format::folds::{FoldEntry, FoldsDoc, RoleFiles};
use donkit_format::layout::{geometric_aug_table, geometric_table, match_table, shard_name};
use donkit_schemas::geom::Pose;
use donkit_schemas::meta::{SceneKind, SceneRole};
use std::collections::BTreeMap;

/// One unit of work.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UnitKind {
    /// Shard number n of the scene.
    Shard(usize),
    /// `frames/<scene>.json`.
    Frames,
    /// `geometric/<scene>.npz` and `matches/<scene>.npz` (one pass over the scene's depth).
    Tables,
}

impl UnitKind {
    /// Its name in the manifest.
    #[must_use]
    pub fn name(self) -> String {
        match self {
            Self::Shard(n) => format!("shard-{n:06}"),
            Self::Frames => "frames".into(),
            Self::Tables => "tables".into(),
        }
    }
}

/// The plan of one scene.
#[derive(Debug, Clone)]
pub struct ScenePlan {
    /// Frame indices per shard, in sample order.
    pub shards: Vec<Vec<usize>>,
    /// Shard of each frame.
    pub shard_of: Vec<usize>,
    /// Frames usable by the geometric tables (depth, pose and calibration).
    pub geo: Vec<GeoFrame>,
    /// Frames left out of the tables, by reason.
    pub left_out: BTreeMap<String, u64>,
    /// Tables are made (a sequence with at least two usable frames).
    pub tables: bool,
    /// Fixed-base match table (invariance recordings).
    pub fixed_base: bool,
    /// Units of the scene in order.
    pub units: Vec<UnitKind>,
}

pub use donkit_format::folds::{SplitBy, StillsGroup};

/// The whole plan.
#[derive(Debug, Clone)]
pub struct Plan {
    /// Per scene, in scan order.
    pub scenes: Vec<ScenePlan>,
    /// Folds (with `--folds`).
    pub folds: Option<Vec<Fold>>,
    /// How they were split.
    pub split: SplitBy,
    /// Stills groups (split by configs or frames).
    pub groups: Vec<StillsGroup>,
}

impl Plan {
    /// Every unit (scene index, unit) in global order; unit `i` belongs to partition `i mod N`.
    #[must_use]
    pub fn units(&self) -> Vec<(usize, UnitKind)> {
        self.scenes.iter().enumerate().flat_map(|(i, p)| p.units.iter().map(move |u| (i, *u))).collect()
    }
}

fn usable_frames(sc: &ScannedScene) -> Result<(Vec<GeoFrame>, BTreeMap<String, u64>), PreprocessError> {
    let mut geo = Vec::new();
    let mut left: BTreeMap<String, u64> = BTreeMap::new();
    for (i, f) in sc.scan.frames.iter().enumerate() {
        let reason = if f.depth.is_none() {
            Some("no registered depth")
        } else if f.world_from_camera.is_none() {
            Some("no camera pose")
        } else if f.calib.is_none() {
            Some("no calibration at or before the image stamp")
        } else {
            None
        };
        if let Some(r) = reason {
            *left.entry(r.into()).or_default() += 1;
            continue;
        }
        let cal = &sc.scan.calibs[&f.camera][f.calib.expect("checked")];
        let file = &sc.scene.files[f.loc.file];
        let bad = |reason: String| {
            PreprocessError::Input(InputError::BadMessage {
                path: file.path.clone(),
                topic: f.topic.clone(),
                log_time_ns: f.log_time_ns,
                reason: format!("frame {i} (stamp {} ns): {reason}", f.stamp_ns),
            })
        };
        let k = cal.intrinsics().map_err(|e| bad(format!("calibration of camera `{}`: {e}", f.camera)))?;
        if k.width != f.width || k.height != f.height {
            return Err(bad(format!(
                "calibration of camera `{}` is for {}x{} images but the image is {}x{}",
                f.camera, k.width, k.height, f.width, f.height
            )));
        }
        let d = f.depth.expect("checked");
        // Depth the scan registers comes out in the colour camera's size.
        let registered = sc.scan.depth_streams[usize::from(d.stream)].register;
        if !registered && (d.width != f.width || d.height != f.height) {
            return Err(bad(format!(
                "registered depth is {}x{} but the colour image is {}x{}",
                d.width, d.height, f.width, f.height
            )));
        }
        let m = f.world_from_camera.expect("checked");
        geo.push(GeoFrame { frame_index: i, k, world_from_camera: Pose::from_matrix(&m) });
    }
    Ok((geo, left))
}

fn chunk_groups(groups: &[Vec<usize>], per_shard: usize, frames: usize) -> (Vec<Vec<usize>>, Vec<usize>) {
    let mut shards = Vec::new();
    let mut shard_of = vec![0; frames];
    for g in groups {
        for c in g.chunks(per_shard) {
            for &f in c {
                shard_of[f] = shards.len();
            }
            shards.push(c.to_vec());
        }
    }
    (shards, shard_of)
}

/// Groups of a stills-only dataset: by configuration (config i → group i
/// mod K, bytewise order), or by frame rank when there are fewer
/// configurations than folds.
fn stills_groups(scene: &ScannedScene, k: u32) -> (SplitBy, Vec<StillsGroup>) {
    let id = scene.scene.id.as_str();
    let frames = &scene.scan.frames;
    let mut configs: Vec<String> = frames.iter().filter_map(|f| f.config.clone()).collect();
    configs.sort_unstable_by(|a, b| a.as_bytes().cmp(b.as_bytes()));
    configs.dedup();
    let all_configured = frames.iter().all(|f| f.config.is_some());
    let k = k as usize;
    let mut groups: Vec<StillsGroup> = (0..k)
        .map(|g| StillsGroup {
            name: format!("{id}#g{g}"),
            scene: id.to_owned(),
            configs: Vec::new(),
            frames: Vec::new(),
        })
        .collect();
    if all_configured && configs.len() >= k {
        for (i, c) in configs.iter().enumerate() {
            groups[i % k].configs.push(c.clone());
        }
        for (fi, f) in frames.iter().enumerate() {
            let c = f.config.as_ref().expect("all configured");
            let i = configs.binary_search_by(|x| x.as_bytes().cmp(c.as_bytes())).expect("listed");
            groups[i % k].frames.push(fi);
        }
        (SplitBy::Configs, groups)
    } else {
        for fi in 0..frames.len() {
            groups[fi % k].frames.push(fi);
        }
        (SplitBy::Frames, groups)
    }
}

/// Make the plan. Fails (before anything is written) on bad folds or bad
/// calibrations and sizes of frames that would enter the tables.
pub fn make_plan(scanned: &[ScannedScene], s: &ShardSettings) -> Result<Plan, PreprocessError> {
    let fold_scenes: Vec<&ScannedScene> = scanned.iter().filter(|x| x.scene.record.role == SceneRole::Fold).collect();
    let mut split = SplitBy::Scenes;
    let mut groups = Vec::new();
    let folds = match s.folds {
        None => None,
        Some(k) => {
            let ids: Vec<String> = fold_scenes.iter().map(|x| x.scene.id.to_string()).collect();
            let stills_only = fold_scenes.len() == 1 && fold_scenes[0].scene.kind == SceneKind::Stills;
            if ids.len() < k as usize && stills_only && k >= 3 {
                let (by, g) = stills_groups(fold_scenes[0], k);
                if g.iter().any(|x| x.frames.is_empty()) {
                    return Err(PreprocessError::Settings {
                        reason: format!(
                            "--folds {k}: the stills scene `{}` has only {} frame(s); need at least {k}",
                            ids[0],
                            fold_scenes[0].scan.frames.len()
                        ),
                    });
                }
                split = by;
                let names: Vec<String> = g.iter().map(|x| x.name.clone()).collect();
                groups = g;
                Some(make_folds(&names, k).map_err(|e| PreprocessError::Settings { reason: e.to_string() })?)
            } else {
                Some(make_folds(&ids, k).map_err(|e| PreprocessError::Settings { reason: e.to_string() })?)
            }
        }
    };
    let mut scenes = Vec::new();
    for sc in scanned {
        let n = sc.scan.frames.len();
        let id = sc.scene.id.as_str();
        let mine: Vec<Vec<usize>> = groups.iter().filter(|g| g.scene == id).map(|g| g.frames.clone()).collect();
        let (shards, shard_of) = if mine.is_empty() {
            chunk_groups(&[(0..n).collect()], s.samples_per_shard, n)
        } else {
            chunk_groups(&mine, s.samples_per_shard, n)
        };
        let (geo, left_out) =
            if sc.scene.kind == SceneKind::Sequence { usable_frames(sc)? } else { (Vec::new(), BTreeMap::new()) };
        let tables = sc.scene.kind == SceneKind::Sequence && geo.len() >= 2;
        let fixed_base = matches!(sc.scene.record.role, SceneRole::Invariance(_));
        let mut units: Vec<UnitKind> = (0..shards.len()).map(UnitKind::Shard).collect();
        units.push(UnitKind::Frames);
        if tables {
            units.push(UnitKind::Tables);
        }
        scenes.push(ScenePlan { shards, shard_of, geo, left_out, tables, fixed_base, units });
    }
    Ok(Plan { scenes, folds, split, groups })
}

/// `folds.json`: per fold the ids of each role and the shard and table
/// files each role needs.
#[must_use]
pub fn folds_doc(plan: &Plan, scanned: &[ScannedScene], k: u32, s: &ShardSettings) -> Option<FoldsDoc> {
    let folds = plan.folds.as_ref()?;
    let geometric = s.tables.geometric_pairs > 0;
    let augmented = geometric && s.tables.augment.enabled;
    // Item (scene id, or stills group name) → its shards and tables.
    let mut files: BTreeMap<String, [Vec<String>; 4]> = BTreeMap::new();
    for (sc, p) in scanned.iter().zip(&plan.scenes) {
        let id = sc.scene.id.to_string();
        let (mut tables, mut geo, mut aug) = (Vec::new(), Vec::new(), Vec::new());
        if p.units.contains(&UnitKind::Tables) {
            tables.push(match_table(&id));
            if geometric {
                geo.push(geometric_table(&id));
            }
            if augmented {
                aug.push(geometric_aug_table(&id));
            }
        }
        let mine: Vec<&crate::plan::StillsGroup> = plan.groups.iter().filter(|g| g.scene == id).collect();
        if mine.is_empty() {
            let shards = (0..p.shards.len()).map(|n| shard_name(&id, n)).collect();
            files.insert(id, [shards, tables, geo, aug]);
        } else {
            for g in mine {
                let mut shards: Vec<usize> = g.frames.iter().map(|&f| p.shard_of[f]).collect();
                shards.dedup();
                let shards = shards.into_iter().map(|n| shard_name(&id, n)).collect();
                files.insert(g.name.clone(), [shards, Vec::new(), Vec::new(), Vec::new()]);
            }
        }
    }
    let of = |ids: &[String], which: usize| -> Vec<String> {
        ids.iter().flat_map(|i| files.get(i).map(|f| f[which].clone()).unwrap_or_default()).collect()
    };
    let roles = |f: &Fold, which: usize| RoleFiles {
        train: of(&f.train, which),
        val: of(&f.val, which),
        test: of(&f.test, which),
    };
    let folds = folds
        .iter()
        .map(|f| FoldEntry {
            fold: f.fold,
            train: f.train.clone(),
            val: f.val.clone(),
            test: f.test.clone(),
            shards: roles(f, 0),
            matches: roles(f, 1),
            geometric: roles(f, 2),
            geometric_aug: roles(f, 3),
        })
        .collect();
    Some(FoldsDoc { k, split: plan.split, folds, groups: plan.groups.clone() })
}
