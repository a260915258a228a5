//! `manifest.json`: what a run read, wrote and counted. Written last,
//! atomically; what it does not list does not exist.

use crate::json::JsonError;
use donkit_schemas::geom::dot;
use donkit_schemas::meta::{SceneKind, SceneRole};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The `format` of a dataset manifest.
pub const FORMAT: &str = "donkit-dataset";

/// Dataset format version: bumped on any change of layout, names, dtypes
/// or meaning of the outputs (dataset.md and docs/DATASET_FORMAT.md).
/// Readers refuse another version with an error that says which.
pub const FORMAT_VERSION: u32 = 3;

/// A manifest that cannot be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ManifestError {
    /// Not JSON of the manifest's shape.
    #[error("{0}")]
    Json(#[from] JsonError),
    /// Another kind of file.
    #[error("`format` is {found:?}, not \"donkit-dataset\": not a dataset manifest")]
    NotADataset {
        /// What the file says.
        found: String,
    },
    /// Written by a newer version of the format than this reader knows.
    #[error("dataset format version {found} is newer than this reader's {FORMAT_VERSION}: upgrade donkit to read it")]
    Newer {
        /// The version in the file.
        found: u32,
    },
    /// Written by an older version of the format.
    #[error(
        "dataset format version {found} is older than this reader's {FORMAT_VERSION}: run `preprocess shard` again"
    )]
    Older {
        /// The version in the file.
        found: u32,
    },
}

/// Something worth telling the user that does not stop the run.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Warning {
    /// The file.
    pub file: String,
    /// What.
    pub message: String,
}

/// What a table run did (for the manifest).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct TableCounts {
    /// Pairs written.
    pub pairs: u64,
    /// Candidates tried.
    pub candidates: u64,
    /// Candidates that did not move enough.
    pub too_little_motion: u64,
    /// Candidates with too little overlap or too few keypoints.
    pub too_little_overlap: u64,
    /// Candidates that repeated a pair already drawn (skipped).
    pub repeats: u64,
    /// Pairs missing from the wanted number.
    pub shortfall: u64,
}

/// What augmenting a scene's geometric pairs did (for the manifest).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct AugCounts {
    /// Pairs written (those of the geometric table).
    pub pairs: u64,
    /// Correspondences kept.
    pub kept: u64,
    /// Correspondences dropped: in fill or outside the crop of a view.
    pub dropped: u64,
    /// Pairs whose first views kept no correspondence and were drawn again.
    pub redrawn: u64,
    /// Pairs that kept none after every try (their geometric pair had some).
    pub empty: u64,
}

/// A plane `n·x + d = 0` with unit normal `n` pointing towards the cameras.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Plane {
    /// Unit normal.
    pub n: [f64; 3],
    /// Offset.
    pub d: f64,
    /// Inliers of the fit.
    pub inliers: usize,
}

impl Plane {
    /// Signed height of `p` above the plane (positive towards the cameras).
    #[inline]
    #[must_use]
    pub fn height(&self, p: [f64; 3]) -> f64 {
        dot(self.n, p) + self.d
    }
}

/// A large vertical structure standing on the support plane that bounds
/// everything above it (a bin wall): points within the band of its plane
/// are not objects, whatever their height.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Wall {
    /// Unit normal (horizontal).
    pub n: [f64; 3],
    /// Offset.
    pub d: f64,
    /// Horizontal direction along the wall.
    pub axis: [f64; 3],
    /// Extent along `axis` (metres): the longest run of its inliers without a gap.
    pub range_m: [f64; 2],
    /// Inliers.
    pub inliers: usize,
}

/// The support model of a scene: the dominant plane and the walls on it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Support {
    /// The dominant support plane (table or bin floor).
    pub floor: Plane,
    /// Vertical structures that are not objects.
    pub walls: Vec<Wall>,
    /// The object threshold, metres.
    pub object_height_m: f64,
    /// Wall band, metres.
    pub wall_band_m: f64,
}

impl Support {
    /// Is the world point `p` on an object (above the floor by the
    /// threshold and not part of a wall)?
    #[must_use]
    pub fn is_object(&self, p: [f64; 3]) -> bool {
        if self.floor.height(p) <= self.object_height_m {
            return false;
        }
        // A wall bounds the heap, so its whole line is excluded (past its
        // ends lies the outside of the bin).
        !self.walls.iter().any(|w| (dot(w.n, p) + w.d).abs() <= self.wall_band_m)
    }
}

/// One output file as the manifest lists it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct OutputFile {
    /// Path relative to the output directory.
    pub path: String,
    /// Size in bytes.
    pub size: u64,
    /// blake3, hex.
    pub blake3: String,
}

/// One input file as the manifest lists it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct InputEntry {
    /// Portable name.
    pub file: String,
    /// Size.
    pub size: u64,
    /// blake3, hex.
    pub blake3: String,
    /// Scene id.
    pub scene: String,
}

/// Per-scene counts and outputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SceneEntry {
    /// Id.
    pub id: String,
    /// `sequence` or `stills`.
    pub kind: SceneKind,
    /// `fold`, `invariance:<axis>`, `novel` or `holdout`.
    pub role: SceneRole,
    /// Input files in part order.
    pub files: Vec<String>,
    /// Hash of everything the scene's outputs depend on.
    pub fingerprint: String,
    /// Unique frames.
    pub frames: u64,
    /// Exact duplicates removed within the scene.
    pub duplicates: u64,
    /// Pairs written.
    pub pairs: u64,
    /// Pairs with fewer correspondences than asked.
    pub shortfalls: u64,
    /// Frames without a resolvable pose, by reason.
    pub no_pose: BTreeMap<String, u64>,
    /// Colour frames without registered depth.
    pub no_depth: u64,
    /// The depth streams the scene's depth was read from, where their unit
    /// came from the recording or a setting, or they were registered into
    /// the colour camera (omitted for depth in its encoding's unit and
    /// already registered).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub depth_streams: Vec<DepthStreamRecord>,
    /// What the geometry check measured and what was applied (sequence
    /// scenes, when the check ran).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geometry_check: Option<GeometryCheckRecord>,
    /// Frames usable by the geometric tables (depth, pose, calibration).
    #[serde(default)]
    pub table_frames: u64,
    /// Frames left out of the tables, by reason (sequences).
    #[serde(default)]
    pub left_out: BTreeMap<String, u64>,
    /// Shards of the scene (relative paths).
    pub shards: Vec<String>,
    /// Every output of the scene.
    pub outputs: Vec<OutputFile>,
    /// The units of work of the scene and what each produced.
    #[serde(default)]
    pub units: Vec<UnitRecord>,
    /// Reused from the previous run.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub reused: bool,
}

/// What one unit of work produced (kept for reuse and for merging partitions).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UnitRecord {
    /// `shard-NNNNNN`, `frames` or `tables`.
    pub unit: String,
    /// Its files.
    pub outputs: Vec<OutputFile>,
    /// Synthetic pairs written (shards).
    #[serde(default)]
    pub pairs: u64,
    /// Pairs with fewer correspondences than asked (shards).
    #[serde(default)]
    pub shortfalls: u64,
    /// What the geometric pairs run did (tables).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geometric: Option<TableCounts>,
    /// What augmenting the geometric pairs did (tables).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub geometric_aug: Option<AugCounts>,
    /// What the match table run did (tables).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub matches: Option<TableCounts>,
    /// The support model found for the match table.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub support: Option<Support>,
}

/// What the geometry check (`preprocess doctor`'s measurement) found for a
/// sequence scene, and the time offset its pose lookups used. Figures are
/// rounded to 1 µs, 1 µm and 0.0001°.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GeometryCheckRecord {
    /// The measured camera–robot time offset, ms (an image stamped t shows
    /// the robot's instant t − offset); absent when not measurable.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_offset_ms: Option<f64>,
    /// Its standard uncertainty, ms.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time_offset_sigma_ms: Option<f64>,
    /// How far the pairs' points move per ms of offset, px (median).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub offset_px_per_ms: Option<f64>,
    /// The offset the scene's pose lookups used, ms.
    pub applied_time_offset_ms: f64,
    /// Where it came from: `none`, `time_offset_ms` (the setting) or
    /// `measured` (`check.auto_time_offset`).
    pub applied_from: String,
    /// How far the offset left unapplied (measured minus applied)
    /// misplaces the tables' points: the 99th percentile over the checked
    /// frames' overlapping pairs, px.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub residual_error_px: Option<f64>,
    /// The hand-eye correction's size, mm, and its uncertainty.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hand_eye_mm: Option<[f64; 2]>,
    /// The hand-eye correction's angle, degrees, and its uncertainty.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hand_eye_deg: Option<[f64; 2]>,
    /// How far the recorded hand-eye calibration misplaces the tables'
    /// points against the measured correction, px (p99, as
    /// `residual_error_px`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hand_eye_error_px: Option<f64>,
    /// Why a quantity (`time_offset`, `hand_eye`) is not measurable.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub not_measurable: BTreeMap<String, String>,
    /// What the figures rest on, where the motion leaves something unchecked.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub caveat: Option<String>,
}

/// How one depth stream of a scene was read (sensors.md).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthStreamRecord {
    /// The depth topic.
    pub topic: String,
    /// Its camera (the colour camera it was paired with).
    pub camera: String,
    /// Its encoding (`16UC1`, `mono16`, `32FC1`).
    pub encoding: String,
    /// Metres per stored unit of the recording's samples (1 for `32FC1`).
    pub unit_m: f64,
    /// Where the unit came from: `encoding`, `setting`, or the topic it
    /// was read from (librealsense's `…/option/Depth Units/value`).
    pub unit_from: String,
    /// The depth was registered into the colour camera.
    pub registered: bool,
    /// Why it was (or was not) registered.
    pub registration: String,
    /// The depth camera's calibration: width, height, K (row-major), D and model.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub depth_camera: Option<DepthCameraRecord>,
    /// `color_from_depth`: translation (m) then rotation quaternion (x, y, z, w).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub color_from_depth: Option<[f64; 7]>,
    /// Where the extrinsic came from (a topic, or the transform tree's two frames).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub extrinsic_from: Option<String>,
}

/// A depth camera's calibration, as the manifest records it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthCameraRecord {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// K, row-major.
    pub k: [f64; 9],
    /// Distortion coefficients.
    pub d: Vec<f64>,
    /// Lens model as recorded.
    pub model: String,
}

/// The manifest (`manifest.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// `donkit-dataset`.
    pub format: String,
    /// Format version.
    pub format_version: u32,
    /// Tool and version.
    pub tool: String,
    /// The settings.
    pub settings: crate::settings::ShardSettings,
    /// The seed (also in the settings).
    pub seed: u64,
    /// Pairs per frame used.
    pub pairs_per_frame: u32,
    /// Inputs.
    pub inputs: Vec<InputEntry>,
    /// Scenes.
    pub scenes: Vec<SceneEntry>,
    /// Every output file except the manifest itself.
    pub outputs: Vec<OutputFile>,
    /// Totals.
    pub counts: BTreeMap<String, u64>,
    /// Frame hashes present in more than one scene (they leak across folds).
    pub cross_scene_duplicates: BTreeMap<String, Vec<String>>,
    /// Warnings.
    pub warnings: Vec<Warning>,
}

impl UnitRecord {
    /// A unit's record with its outputs and no counts.
    #[must_use]
    pub fn new(unit: String, outputs: Vec<OutputFile>) -> Self {
        Self {
            unit,
            outputs,
            pairs: 0,
            shortfalls: 0,
            geometric: None,
            geometric_aug: None,
            matches: None,
            support: None,
        }
    }
}

impl Manifest {
    /// Parse and check `manifest.json`: the format and its version are
    /// checked first, so a newer version's manifest gives that error and
    /// not a field error.
    pub fn from_json(b: &[u8]) -> Result<Self, ManifestError> {
        #[derive(Deserialize)]
        struct Probe {
            format: String,
            format_version: u32,
        }
        let p: Probe = crate::json::from_slice(b)?;
        if p.format != FORMAT {
            return Err(ManifestError::NotADataset { found: p.format });
        }
        match p.format_version {
            v if v > FORMAT_VERSION => return Err(ManifestError::Newer { found: v }),
            v if v < FORMAT_VERSION => return Err(ManifestError::Older { found: v }),
            _ => {}
        }
        Ok(crate::json::from_slice(b)?)
    }

    /// The manifest's bytes (pretty, fields in declaration order).
    #[must_use]
    pub fn to_json(&self) -> Vec<u8> {
        crate::json::to_vec_pretty(self)
    }

    /// A count by name (0 when absent).
    #[must_use]
    pub fn count(&self, name: &str) -> u64 {
        self.counts.get(name).copied().unwrap_or(0)
    }

    /// The scene entry of `id`.
    #[must_use]
    pub fn scene(&self, id: &str) -> Option<&SceneEntry> {
        self.scenes.iter().find(|e| e.id == id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn version_is_checked_before_the_fields() {
        let newer = br#"{"format": "donkit-dataset", "format_version": 4, "something": "else"}"#;
        assert_eq!(Manifest::from_json(newer).unwrap_err(), ManifestError::Newer { found: 4 });
        for old in [1, 2] {
            let doc = format!(r#"{{"format": "donkit-dataset", "format_version": {old}}}"#);
            let e = Manifest::from_json(doc.as_bytes()).unwrap_err();
            assert!(e.to_string().contains("older"), "{e}");
        }
        let e = Manifest::from_json(br#"{"format": "x", "format_version": 2}"#).unwrap_err();
        assert!(e.to_string().contains("not a dataset manifest"), "{e}");
        let e = Manifest::from_json(br#"{"format": "donkit-dataset", "format_version": 3}"#).unwrap_err();
        assert!(matches!(e, ManifestError::Json(JsonError { line: 1, .. })), "{e}");
    }
}
