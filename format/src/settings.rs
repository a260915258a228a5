//! Every setting of `preprocess shard`. They all go into the manifest
//! (`settings`), and any change rebuilds what depends on it; readers find
//! here what the data was made with.

use donkit_schemas::meta::{SceneId, SceneKind, SceneRole};
use serde::{Deserialize, Serialize};
use std::collections::BTreeSet;
use std::path::PathBuf;

/// Settings that are out of range, naming the setting.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("setting `{setting}`: {reason}")]
pub struct SettingsError {
    /// The setting (its name in the manifest's `settings`).
    pub setting: &'static str,
    /// What is wrong.
    pub reason: String,
}

fn bad(setting: &'static str, reason: impl Into<String>) -> SettingsError {
    SettingsError { setting, reason: reason.into() }
}

/// Pairs per frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Pairs {
    /// `ceil(draws / training frames)`, capped by `max_pairs`.
    Auto,
    /// A fixed number.
    Fixed(u32),
}

/// Everything that shapes the outputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ShardSettings {
    /// Master seed.
    pub seed: u64,
    /// Pairs per frame.
    pub pairs: Pairs,
    /// Training draws of the method (250 epochs × 500 batches × 2 images).
    pub draws: u64,
    /// Cap of the automatic pairs per frame.
    pub max_pairs: u32,
    /// Correspondences per pair.
    pub correspondences: usize,
    /// View draws per pair before a shortfall is reported.
    pub view_tries: u32,
    /// Samples per shard.
    pub samples_per_shard: usize,
    /// Render the views into the shards (`v{p}a.png`, `v{p}b.png`).
    pub render_views: bool,
    /// PNG encoding of the rendered views.
    pub view_png: ViewPng,
    /// The augmentations.
    pub aug: AugSettings,
    /// Colour and depth pair when their stamps differ by at most this, ns.
    pub depth_tolerance_ns: u64,
    /// World frame of the poses (None = the single root of the tree).
    pub world_frame: Option<String>,
    /// Largest gap between the two transform samples around an image, ns.
    pub max_tf_gap_ns: u64,
    /// Number of folds (None = no folds.json).
    pub folds: Option<u32>,
    /// Geometric pairs, match tables and the support model.
    pub tables: TableSettings,
    /// Topics named by the user (omitted from the manifest when none are).
    #[serde(skip_serializing_if = "TopicSettings::is_empty")]
    pub topics: TopicSettings,
    /// A known camera–robot time offset per camera, ms: an image stamped t
    /// shows the robot's instant t − offset (`preprocess doctor` measures
    /// it). Omitted from the manifest when none is set.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub time_offset_ms: std::collections::BTreeMap<String, f64>,
    /// How depth is read: its unit and its registration into the colour
    /// camera (omitted from the manifest when at the defaults).
    #[serde(skip_serializing_if = "DepthSettings::is_default")]
    pub depth: DepthSettings,
    /// Scene ids, kinds and roles per input (`--scenes FILE`; omitted from
    /// the manifest when not given).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scene_map: Option<SceneMap>,
    /// The geometry check of sequence scenes before their tables are built
    /// (omitted from the manifest when at the defaults).
    #[serde(skip_serializing_if = "CheckSettings::is_default")]
    pub check: CheckSettings,
}

impl Default for ShardSettings {
    fn default() -> Self {
        Self {
            seed: 0,
            pairs: Pairs::Auto,
            draws: 250 * 500 * 2,
            max_pairs: 256,
            correspondences: 2048,
            view_tries: 3,
            samples_per_shard: 256,
            render_views: false,
            view_png: ViewPng::Fast,
            aug: AugSettings::default(),
            depth_tolerance_ns: 0,
            world_frame: None,
            max_tf_gap_ns: 50_000_000,
            folds: None,
            tables: TableSettings::default(),
            topics: TopicSettings::default(),
            time_offset_ms: std::collections::BTreeMap::new(),
            depth: DepthSettings::default(),
            scene_map: None,
            check: CheckSettings::default(),
        }
    }
}

impl ShardSettings {
    /// Pairs per frame for a dataset with `frames` unique frames in total.
    #[must_use]
    pub fn pairs_per_frame(&self, frames: u64) -> u32 {
        match self.pairs {
            Pairs::Fixed(p) => p.max(1),
            Pairs::Auto => {
                let train = match self.folds {
                    Some(k) if k >= 3 => frames * u64::from(k - 2) / u64::from(k),
                    _ => frames,
                }
                .max(1);
                u32::try_from(self.draws.div_ceil(train)).unwrap_or(u32::MAX).clamp(1, self.max_pairs.max(1))
            }
        }
    }

    /// Check ranges.
    pub fn validate(&self) -> Result<(), SettingsError> {
        if self.correspondences == 0 {
            return Err(bad("correspondences", "must be > 0"));
        }
        if self.samples_per_shard == 0 {
            return Err(bad("samples_per_shard", "must be > 0"));
        }
        if let Some(k) = self.folds {
            if k < 3 {
                return Err(bad(
                    "folds",
                    format!("--folds {k}: need at least 3 folds (test, validation and training)"),
                ));
            }
        }
        let a = &self.aug;
        if !(a.scale[0] > 0.0 && a.scale[0] <= a.scale[1]) {
            return Err(bad("aug.scale", "the range must be positive and ordered"));
        }
        if !(0.0..=1.0).contains(&a.distortion) {
            return Err(bad("aug.distortion", "must lie in [0, 1]"));
        }
        if a.jitter.iter().any(|&x| x < 0.0) || a.jitter[3] > 0.5 {
            return Err(bad("aug.jitter", "factors must be ≥ 0 and the hue range ≤ 0.5 (torchvision's limits)"));
        }
        let ratio_ok = a.crop_ratio[0] > 0.0 && a.crop_ratio[0] <= a.crop_ratio[1];
        let scale_ok = a.crop_scale[0] > 0.0 && a.crop_scale[0] <= a.crop_scale[1] && a.crop_scale[1] <= 1.0;
        if !ratio_ok {
            return Err(bad("aug.crop_ratio", "the range must be positive and ordered"));
        }
        if !scale_ok {
            return Err(bad("aug.crop_scale", "the range must be positive, ordered and at most 1"));
        }
        if a.p.iter().any(|p| !(0.0..=1.0).contains(p)) {
            return Err(bad("aug.p", "probabilities must lie in [0, 1]"));
        }
        if self.tables.augment.p.iter().any(|p| !(0.0..=1.0).contains(p)) {
            return Err(bad("tables.augment.p", "probabilities must lie in [0, 1]"));
        }
        for (camera, ms) in &self.time_offset_ms {
            if !(ms.is_finite() && ms.abs() <= 10_000.0) {
                return Err(bad(
                    "time_offset_ms",
                    format!("camera `{camera}`: {ms} ms is not a finite offset of at most 10 s"),
                ));
            }
        }
        for (field, flag, e) in [
            ("check.max_offset_error_px", "--max-offset-error-px", self.check.max_offset_error_px),
            ("check.max_hand_eye_error_px", "--max-hand-eye-error-px", self.check.max_hand_eye_error_px),
        ] {
            if !(e.is_finite() && e > 0.0) {
                return Err(bad(field, format!("{flag} {e}: must be a positive number of pixels")));
            }
        }
        if let Some(u) = self.depth.unit_m {
            if !(u.is_finite() && u > 0.0) {
                return Err(bad("depth.unit_m", format!("--depth-unit-m {u}: metres per depth unit must be > 0")));
            }
        }
        if let Some([h, w]) = a.size {
            if h == 0 || w == 0 {
                return Err(bad("aug.size", "the output size must be positive"));
            }
        }
        Ok(())
    }
}

/// Augmentation settings (the method's defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AugSettings {
    /// RandomAffine `degrees` range, degrees.
    pub degrees: [f64; 2],
    /// RandomAffine `translate` fractions (None = no translation).
    pub translate: Option<[f64; 2]>,
    /// RandomAffine `scale` range.
    pub scale: [f64; 2],
    /// RandomAffine `shear` (x0, x1, y0, y1) degrees (None = no shear).
    pub shear: Option<[f64; 4]>,
    /// RandomPerspective `distortion_scale`.
    pub distortion: f64,
    /// RandomResizedCrop `scale`.
    pub crop_scale: [f64; 2],
    /// RandomResizedCrop `ratio`.
    pub crop_ratio: [f64; 2],
    /// ColorJitter (brightness, contrast, saturation, hue).
    pub jitter: [f64; 4],
    /// Probability of each augmentation (affine, perspective, crop, jitter).
    pub p: [f64; 4],
    /// Output size `[H, W]` of the views (None = the input size).
    pub size: Option<[u32; 2]>,
    /// Augment both views (`#v = 2`); false keeps view 1 the original image.
    pub both_views: bool,
}

impl Default for AugSettings {
    fn default() -> Self {
        Self {
            degrees: [0.0, 359.0],
            translate: None,
            scale: [0.5, 1.0],
            shear: None,
            distortion: 0.4,
            crop_scale: [0.7, 1.0],
            crop_ratio: [3.0 / 4.0, 4.0 / 3.0],
            jitter: [0.2, 0.2, 0.2, 0.2],
            p: [1.0, 1.0, 1.0, 1.0],
            size: None,
            both_views: true,
        }
    }
}

impl AugSettings {
    /// The geometric baseline's settings: every augmentation with p = 0.5.
    #[must_use]
    pub fn baseline() -> Self {
        Self { p: [0.5; 4], ..Self::default() }
    }
}

/// How rendered views are PNG-encoded (a setting: CPU against disk).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ViewPng {
    /// fdeflate's fastest compression with the Sub filter (≈ 0.3 of the raw size).
    #[default]
    Fast,
    /// No compression (stored deflate blocks): ≈ 4× cheaper to encode, ≈ 3× larger.
    Stored,
}

/// Settings of the tables (all of them go into the manifest).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TableSettings {
    /// Depth agreement tolerance `t0 + k·Z²`.
    pub tolerance: Tolerance,
    /// Support plane and object test.
    pub support: SupportSettings,
    /// Geometric training pairs per scene (0: none).
    pub geometric_pairs: usize,
    /// Correspondences per geometric pair.
    pub geometric_correspondences: usize,
    /// Pairs of a match table.
    pub match_pairs: usize,
    /// Keypoints per pair of a match table.
    pub match_keypoints: usize,
    /// Keypoints of the fixed-base mode (invariance recordings).
    pub fixed_base_keypoints: usize,
    /// Position of A among the scene's usable frames in the fixed-base mode.
    pub fixed_base_frame: usize,
    /// A pair moves enough when its baseline is at least this (metres) …
    pub min_baseline_m: f64,
    /// … or its relative rotation at least this (degrees).
    pub min_rotation_deg: f64,
    /// A geometric pair needs this fraction of A's depth pixels visible in B.
    pub min_overlap: f64,
    /// Candidates drawn per wanted pair before giving up (shortfall).
    pub candidates_per_pair: usize,
    /// Candidates per batch (bounds the depth images in memory: 2 per candidate).
    pub batch: usize,
    /// The augmented form of the geometric pairs (`geometric_aug/<scene>.npz`).
    pub augment: GeometricAugSettings,
}

/// The augmented geometric pairs: the synthetic pairs' samplers
/// (`aug`), with their own probabilities and `#v` (augmentations.md: the
/// geometric baseline applies each augmentation with p = 0.5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GeometricAugSettings {
    /// Write `geometric_aug/<scene>.npz` beside every geometric table.
    pub enabled: bool,
    /// Probability of each augmentation (affine, perspective, crop, jitter).
    pub p: [f64; 4],
    /// Augment both views (`#v = 2`); false keeps view A the original frame.
    pub both_views: bool,
}

impl Default for GeometricAugSettings {
    fn default() -> Self {
        Self { enabled: true, p: [0.5; 4], both_views: true }
    }
}

impl GeometricAugSettings {
    /// The samplers' settings of the augmented geometric pairs: the
    /// synthetic pairs' `aug` with these probabilities and `#v`.
    #[must_use]
    pub fn sampler(&self, synthetic: &AugSettings) -> AugSettings {
        AugSettings { p: self.p, both_views: self.both_views, ..synthetic.clone() }
    }
}

impl Default for TableSettings {
    fn default() -> Self {
        Self {
            tolerance: Tolerance::default(),
            support: SupportSettings::default(),
            geometric_pairs: 1000,
            geometric_correspondences: 2048,
            match_pairs: 1000,
            match_keypoints: 200,
            fixed_base_keypoints: 1000,
            fixed_base_frame: 0,
            min_baseline_m: 0.03,
            min_rotation_deg: 5.0,
            min_overlap: 0.3,
            candidates_per_pair: 20,
            batch: 16,
            augment: GeometricAugSettings::default(),
        }
    }
}

/// The depth tolerance `tol(Z) = t0 + k·Z²` (structured-light error grows with Z²).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Tolerance {
    /// Constant part, metres.
    pub t0_m: f64,
    /// Quadratic coefficient, 1/metres.
    pub k_per_m: f64,
}

impl Default for Tolerance {
    fn default() -> Self {
        // Exact simulated depth quantised to millimetres needs a few mm; a
        // RealSense at 1 m is off by ~1 cm (set k accordingly).
        Self { t0_m: 0.004, k_per_m: 0.002 }
    }
}

impl Tolerance {
    /// The tolerance at depth `z_m`.
    #[inline]
    #[must_use]
    pub fn at(&self, z_m: f64) -> f64 {
        self.t0_m + self.k_per_m * z_m * z_m
    }
}

/// Settings of the support model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupportSettings {
    /// Object = more than this above the support plane (metres; thin
    /// objects such as gloves or labels need less).
    pub object_height_m: f64,
    /// RANSAC inlier distance of the support plane and walls, metres.
    pub plane_threshold_m: f64,
    /// RANSAC iterations.
    pub ransac_iters: u32,
    /// Frames of the scene sampled for the fit (evenly spaced).
    pub frames: usize,
    /// Pixel stride of the back-projected sample.
    pub stride_px: u32,
    /// A vertical plane is a wall when its inliers extend at least this far (metres).
    pub wall_min_extent_m: f64,
    /// Points this close to a wall are part of it (its thickness and rim), metres.
    pub wall_band_m: f64,
    /// A wall's inliers leave no gap longer than this along it, metres.
    pub wall_max_gap_m: f64,
    /// At most this many walls.
    pub max_walls: usize,
}

impl Default for SupportSettings {
    fn default() -> Self {
        Self {
            object_height_m: 0.01,
            plane_threshold_m: 0.005,
            ransac_iters: 400,
            frames: 16,
            stride_px: 8,
            wall_min_extent_m: 0.25,
            wall_band_m: 0.025,
            wall_max_gap_m: 0.03,
            max_walls: 8,
        }
    }
}

/// Whether depth is registered into the colour camera (sensors.md).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RegisterDepth {
    /// When the recording shows the depth is not in the colour camera's
    /// frame: a topic that says so (librealsense's `Depth_0`, realsense-ros'
    /// `depth/image_rect_raw`), a depth calibration of another size or
    /// intrinsics, or a depth→colour extrinsic that is not the identity
    /// (librealsense's `Color_0/tf/0`, or the transform tree between the
    /// two optical frames).
    #[default]
    Auto,
    /// Always, from the depth stream's own calibration and the extrinsic;
    /// a depth topic without its own calibration is an error.
    Always,
    /// Never: the depth is taken as registered (a size other than the
    /// colour's is an error).
    Never,
}

/// The geometry check of sequence scenes (`preprocess doctor`'s
/// measurement, made by `shard` before a scene's tables are built).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CheckSettings {
    /// Measure each sequence scene's camera–robot time offset and hand-eye
    /// error (`--no-geometry-check` turns it off).
    pub enabled: bool,
    /// Apply each scene's measured time offset to its pose lookups, over
    /// `time_offset_ms` (`--auto-time-offset`).
    pub auto_time_offset: bool,
    /// The image error, px, that a measured offset left unapplied may
    /// cause in a scene's geometric pairs and match tables; above it (by
    /// more than twice the estimate's uncertainty) `shard` refuses to build
    /// them (`--max-offset-error-px`; 1 px, the tables' p99 target).
    pub max_offset_error_px: f64,
    /// The same for the hand-eye calibration: the image error the measured
    /// correction says the recorded `flange → camera` causes
    /// (`--max-hand-eye-error-px`; 1 px).
    pub max_hand_eye_error_px: f64,
}

impl Default for CheckSettings {
    fn default() -> Self {
        Self { enabled: true, auto_time_offset: false, max_offset_error_px: 1.0, max_hand_eye_error_px: 1.0 }
    }
}

impl CheckSettings {
    /// True at the defaults (left out of the manifest, so older manifests
    /// and their fingerprints stay as they were).
    #[must_use]
    pub fn is_default(&self) -> bool {
        self == &Self::default()
    }
}

/// How depth is read.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DepthSettings {
    /// Registration into the colour camera.
    pub register: RegisterDepth,
    /// Metres per unit of `16UC1` and `mono16` depth, over what the
    /// recording says (librealsense's `Depth Units` option) and the
    /// default of 1 mm (`--depth-unit-m`).
    pub unit_m: Option<f64>,
}

impl DepthSettings {
    /// True at the defaults (left out of the manifest, so older manifests
    /// and their fingerprints stay as they were).
    #[must_use]
    pub fn is_default(&self) -> bool {
        self == &Self::default()
    }
}

/// Topics named by the user (one camera), for drivers whose names we do
/// not know.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TopicSettings {
    /// The colour image topic.
    pub color: Option<String>,
    /// The registered depth topic.
    pub depth: Option<String>,
    /// The colour calibration topic.
    pub camera_info: Option<String>,
    /// The camera's name in the dataset (default: the namespace of the colour topic).
    pub camera: Option<String>,
}

impl TopicSettings {
    /// True when nothing is named.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self == &Self::default()
    }
}

/// One entry of a scene map file.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneMapEntry {
    /// The input: a bag directory's name, or a file's path relative to its
    /// input (as the manifest lists it), or its name without `.mcap`.
    pub input: String,
    /// Scene id.
    pub id: Option<String>,
    /// `sequence` or `stills`.
    pub kind: Option<String>,
    /// `fold`, `invariance:<twist|zoom|tilt>`, `novel` or `holdout`.
    pub role: Option<String>,
}

/// A scene map: `[[scene]]` tables of [`SceneMapEntry`] in TOML.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneMap {
    /// The entries.
    #[serde(default, rename = "scene")]
    pub scenes: Vec<SceneMapEntry>,
    /// Where it was read from (for errors).
    #[serde(skip)]
    pub path: PathBuf,
}

impl SceneMap {
    /// Check the entries: inputs listed once, ids, kinds and roles valid.
    pub fn check(&self) -> Result<(), SettingsError> {
        let mut seen = BTreeSet::new();
        for e in &self.scenes {
            if !seen.insert(e.input.clone()) {
                return Err(bad("scene_map", format!("input `{}` is listed twice", e.input)));
            }
            if let Some(id) = &e.id {
                SceneId::parse(id).map_err(|err| bad("scene_map", format!("input `{}`: id: {err}", e.input)))?;
            }
            if let Some(k) = &e.kind {
                SceneKind::parse(k).ok_or_else(|| {
                    bad("scene_map", format!("input `{}`: kind `{k}` (expected sequence or stills)", e.input))
                })?;
            }
            if let Some(r) = &e.role {
                SceneRole::parse(r).ok_or_else(|| {
                    bad(
                        "scene_map",
                        format!(
                            "input `{}`: role `{r}` (expected fold, invariance:<twist|zoom|tilt>, novel or holdout)",
                            e.input
                        ),
                    )
                })?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_pairs_follow_the_method_budget() {
        let mut s = ShardSettings { folds: Some(8), ..ShardSettings::default() };
        // 8 scenes × 4400 wrist frames: 6/8 train → ceil(250000 / 26400) = 10.
        assert_eq!(s.pairs_per_frame(8 * 4400), 10);
        // 529 stills: hundreds, capped.
        s.folds = None;
        assert_eq!(s.pairs_per_frame(529), 256);
        s.max_pairs = 1000;
        assert_eq!(s.pairs_per_frame(529), 473);
        s.pairs = Pairs::Fixed(4);
        assert_eq!(s.pairs_per_frame(529), 4);
    }
}
