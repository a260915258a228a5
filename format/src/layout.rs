//! Where everything is in a dataset directory, and what the members of a
//! sample are called (dataset.md, docs/DATASET_FORMAT.md).

/// The manifest, written last.
pub const MANIFEST: &str = "manifest.json";
/// The wids shard index.
pub const SHARD_INDEX: &str = "shards/index.json";
/// The k-fold splits.
pub const FOLDS: &str = "folds.json";
/// Directories of the outputs.
pub const DIRS: [&str; 5] = ["shards/", "frames/", "geometric/", "geometric_aug/", "matches/"];

/// Member suffixes of a sample, in the order they are written (views last).
pub mod member {
    /// The frame, PNG (raw input, or PNG input).
    pub const RGB_PNG: &str = "rgb.png";
    /// The frame, JPEG input.
    pub const RGB_JPG: &str = "rgb.jpg";
    /// Registered depth.
    pub const DEPTH: &str = "depth.npy";
    /// Per-frame metadata.
    pub const META: &str = "meta.json";
    /// Correspondences (P, N, 6).
    pub const CORR: &str = "corr.npy";
    /// `view_from_orig` (P, 2, 3, 3).
    pub const VFO: &str = "vfo.npy";
    /// View parameters per pair.
    pub const AUG: &str = "aug.json";
    /// The members every sample has.
    pub const REQUIRED: [&str; 4] = [META, CORR, VFO, AUG];
}

/// The sample key of frame `index` of `scene`: `{scene}-{index:06}`.
#[must_use]
pub fn sample_key(scene: &str, index: usize) -> String {
    format!("{scene}-{index:06}")
}

/// The frame index in a sample key of `scene`, if it is one.
#[must_use]
pub fn key_index(scene: &str, key: &str) -> Option<usize> {
    let digits = key.strip_prefix(scene)?.strip_prefix('-')?;
    if digits.len() < 6 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// Member `suffix` of sample `key` (`<key>.<suffix>`).
#[must_use]
pub fn member_name(key: &str, suffix: &str) -> String {
    format!("{key}.{suffix}")
}

/// A rendered view member: `v{pair}a.png` or `v{pair}b.png`.
#[must_use]
pub fn view_member(pair: usize, second: bool) -> String {
    format!("v{pair}{}.png", if second { 'b' } else { 'a' })
}

/// Shard file (relative) of shard `n` of `scene`.
#[must_use]
pub fn shard_name(scene: &str, n: usize) -> String {
    format!("shards/{scene}-{n:06}.tar")
}

/// The frame table of `scene`.
#[must_use]
pub fn frames_table(scene: &str) -> String {
    format!("frames/{scene}.json")
}

/// The geometric training pairs of `scene`.
#[must_use]
pub fn geometric_table(scene: &str) -> String {
    format!("geometric/{scene}.npz")
}

/// The augmented geometric pairs of `scene` (pair for pair those of
/// [`geometric_table`]).
#[must_use]
pub fn geometric_aug_table(scene: &str) -> String {
    format!("geometric_aug/{scene}.npz")
}

/// The ground-truth match table of `scene`.
#[must_use]
pub fn match_table(scene: &str) -> String {
    format!("matches/{scene}.npz")
}

/// The temporary name a file is written under before it is renamed.
#[must_use]
pub fn temporary(path: &std::path::Path) -> std::path::PathBuf {
    let mut s = path.as_os_str().to_owned();
    s.push(".tmp");
    s.into()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names() {
        assert_eq!(sample_key("wrist-00", 7), "wrist-00-000007");
        assert_eq!(key_index("wrist-00", "wrist-00-000007"), Some(7));
        assert_eq!(key_index("wrist-00", "wrist-00-7"), None);
        assert_eq!(key_index("wrist", "wrist-00-000007"), None);
        assert_eq!(shard_name("s", 2), "shards/s-000002.tar");
        assert_eq!(view_member(3, true), "v3b.png");
        assert_eq!(geometric_aug_table("w"), "geometric_aug/w.npz");
        assert_eq!(temporary(std::path::Path::new("a/b.npz")), std::path::Path::new("a/b.npz.tmp"));
    }
}
