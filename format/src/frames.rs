//! `frames/<scene>.json`: every frame of a scene, its key, shard and source.

use crate::json::{from_slice, to_sorted_vec_pretty, JsonError};
use serde::{Deserialize, Serialize};

/// One row of a frame table.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FrameRow {
    /// Frame index (rows are in order from 0).
    pub frame_index: usize,
    /// Sample key.
    pub key: String,
    /// Shard path relative to the dataset root.
    pub shard: String,
    /// Frame hash, hex.
    pub hash: String,
    /// The image's own timestamp.
    pub stamp_ns: u64,
    /// Input file, relative.
    pub source_file: String,
    /// Log time of the image message.
    pub log_time_ns: u64,
}

/// A frame table.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FramesTable {
    /// Scene id.
    pub scene: String,
    /// Rows by frame index.
    pub frames: Vec<FrameRow>,
}

impl FramesTable {
    /// The file's bytes.
    #[must_use]
    pub fn to_json(&self) -> Vec<u8> {
        to_sorted_vec_pretty(self)
    }

    /// Parse the file.
    pub fn from_json(b: &[u8]) -> Result<Self, JsonError> {
        from_slice(b)
    }

    /// The row of frame `i`, if the table has it at its place.
    #[must_use]
    pub fn row(&self, i: usize) -> Option<&FrameRow> {
        self.frames.get(i).filter(|r| r.frame_index == i)
    }
}
