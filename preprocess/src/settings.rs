//! Settings of `preprocess shard` (all of them go into the manifest; any
//! change rebuilds what depends on it).

use crate::aug::AugSettings;
use serde::{Deserialize, Serialize};

/// Dataset format version: bumped on any change of layout, names, dtypes or
/// semantics of the outputs (dataset.md and docs/DATASET_FORMAT.md).
pub const DATASET_FORMAT_VERSION: u32 = 2;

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
    pub view_png: crate::render::ViewPng,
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
    pub tables: crate::tables::TableSettings,
    /// Topics named by the user (omitted from the manifest when none are).
    #[serde(skip_serializing_if = "crate::streams::TopicSettings::is_empty")]
    pub topics: crate::streams::TopicSettings,
    /// Scene ids, kinds and roles per input (`--scenes FILE`; omitted from
    /// the manifest when not given).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scene_map: Option<crate::scene::SceneMap>,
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
            view_png: crate::render::ViewPng::Fast,
            aug: AugSettings::default(),
            depth_tolerance_ns: 0,
            world_frame: None,
            max_tf_gap_ns: 50_000_000,
            folds: None,
            tables: crate::tables::TableSettings::default(),
            topics: crate::streams::TopicSettings::default(),
            scene_map: None,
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
                (self.draws.div_ceil(train) as u32).clamp(1, self.max_pairs.max(1))
            }
        }
    }

    /// Check ranges.
    pub fn validate(&self) -> Result<(), String> {
        if self.correspondences == 0 {
            return Err("correspondences must be > 0".into());
        }
        if self.samples_per_shard == 0 {
            return Err("samples_per_shard must be > 0".into());
        }
        if let Some(k) = self.folds {
            if k < 3 {
                return Err(format!("--folds {k}: need at least 3 folds (test, validation and training)"));
            }
        }
        let a = &self.aug;
        if !(a.scale[0] > 0.0 && a.scale[0] <= a.scale[1] && (0.0..=1.0).contains(&a.distortion)) {
            return Err("augmentation ranges are inconsistent".into());
        }
        if a.jitter.iter().any(|&x| x < 0.0) || a.jitter[3] > 0.5 {
            return Err("jitter factors must be ≥ 0 and the hue range ≤ 0.5 (torchvision's limits)".into());
        }
        let ratio_ok = a.crop_ratio[0] > 0.0 && a.crop_ratio[0] <= a.crop_ratio[1];
        let scale_ok = a.crop_scale[0] > 0.0 && a.crop_scale[0] <= a.crop_scale[1] && a.crop_scale[1] <= 1.0;
        if !(ratio_ok && scale_ok) {
            return Err("crop ratio and scale ranges must be ordered and positive (scale ≤ 1)".into());
        }
        if a.p.iter().any(|p| !(0.0..=1.0).contains(p)) {
            return Err("augmentation probabilities must lie in [0, 1]".into());
        }
        if let Some([h, w]) = a.size {
            if h == 0 || w == 0 {
                return Err("output size must be positive".into());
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
