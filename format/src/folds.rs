//! `folds.json`: the k-fold splits and the files each role needs.

use crate::json::{from_slice, to_sorted_vec_pretty, JsonError};
use serde::{Deserialize, Serialize};

/// How the folds were split.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SplitBy {
    /// Scenes with role `fold`.
    Scenes,
    /// Bin configurations of a stills-only dataset.
    Configs,
    /// Frames of a stills-only dataset without enough configurations.
    Frames,
}

/// A fold group of a stills-only dataset.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct StillsGroup {
    /// Its name in folds.json (`<scene>#g<g>`).
    pub name: String,
    /// Scene.
    pub scene: String,
    /// Configurations in the group (empty when split by frames).
    pub configs: Vec<String>,
    /// Frame indices.
    pub frames: Vec<usize>,
}

/// Files per role of a fold.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RoleFiles {
    /// Training.
    pub train: Vec<String>,
    /// Validation.
    pub val: Vec<String>,
    /// Test.
    pub test: Vec<String>,
}

impl RoleFiles {
    /// No files in any role.
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.train.is_empty() && self.val.is_empty() && self.test.is_empty()
    }

    /// The list of a role by name (`train`, `val`, `test`).
    #[must_use]
    pub fn role(&self, role: &str) -> Option<&[String]> {
        match role {
            "train" => Some(&self.train),
            "val" => Some(&self.val),
            "test" => Some(&self.test),
            _ => None,
        }
    }
}

/// One fold.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FoldEntry {
    /// Fold number.
    pub fold: u32,
    /// Training scenes (or groups).
    pub train: Vec<String>,
    /// Validation scenes.
    pub val: Vec<String>,
    /// Test scenes.
    pub test: Vec<String>,
    /// Shards per role.
    pub shards: RoleFiles,
    /// Match tables per role.
    pub matches: RoleFiles,
    /// Geometric pairs per role.
    pub geometric: RoleFiles,
    /// Augmented geometric pairs per role (format 3; omitted when there are none).
    #[serde(default, skip_serializing_if = "RoleFiles::is_empty")]
    pub geometric_aug: RoleFiles,
}

/// `folds.json`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FoldsDoc {
    /// K.
    pub k: u32,
    /// How the folds were split.
    pub split: SplitBy,
    /// The folds.
    pub folds: Vec<FoldEntry>,
    /// Stills groups (split by configs or frames).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub groups: Vec<StillsGroup>,
}

impl FoldsDoc {
    /// The file's bytes.
    #[must_use]
    pub fn to_json(&self) -> Vec<u8> {
        to_sorted_vec_pretty(self)
    }

    /// Parse the file.
    pub fn from_json(b: &[u8]) -> Result<Self, JsonError> {
        from_slice(b)
    }
}
