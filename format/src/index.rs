//! `shards/index.json`: the wids shard index.

use crate::json::{from_slice, to_sorted_vec_pretty, JsonError};
use serde::{Deserialize, Serialize};

/// The `__kind__` of a wids index.
pub const WIDS_KIND: &str = "wids-shard-index-v1";

/// One shard of the index.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct IndexEntry {
    /// Shard file relative to `shards/`.
    pub url: String,
    /// Samples in it.
    pub nsamples: u64,
    /// Its size in bytes.
    pub filesize: u64,
}

/// The index.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ShardIndex {
    /// `wids-shard-index-v1`.
    #[serde(rename = "__kind__")]
    pub kind: String,
    /// 1.
    pub wids_version: u32,
    /// Every shard, scene by scene.
    pub shardlist: Vec<IndexEntry>,
}

impl ShardIndex {
    /// An index of `shardlist`.
    #[must_use]
    pub fn new(shardlist: Vec<IndexEntry>) -> Self {
        Self { kind: WIDS_KIND.into(), wids_version: 1, shardlist }
    }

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
