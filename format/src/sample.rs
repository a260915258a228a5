//! The JSON members of a sample: `<key>.meta.json` and `<key>.aug.json`.

use crate::json::{from_slice, to_sorted_vec, JsonError};
use crate::params::PairParams;
use serde::{Deserialize, Serialize};

/// `<key>.meta.json`: one frame, where it came from, its camera and pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleMeta {
    /// Scene id.
    pub scene: String,
    /// Frame index in the scene.
    pub frame_index: usize,
    /// Sample key.
    pub key: String,
    /// Frame hash, hex.
    pub hash: String,
    /// The image's own timestamp.
    pub stamp_ns: u64,
    /// Input file, relative.
    pub source_file: String,
    /// Log time of the image message.
    pub log_time_ns: u64,
    /// Topic of the image.
    pub topic: String,
    /// Camera name.
    pub camera: String,
    /// Optical frame id.
    pub frame_id: String,
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// K, 9 numbers row-major, idx principal point (None: no calibration).
    #[serde(rename = "K")]
    pub k: Option<Vec<f64>>,
    /// Distortion coefficients as recorded (OpenCV's order).
    #[serde(rename = "D")]
    pub d: Option<Vec<f64>>,
    /// 16 numbers, row-major 4×4 (None: no pose).
    pub world_from_camera: Option<Vec<f64>>,
    /// `mm`, `m`, or None without depth.
    pub depth_unit: Option<String>,
    /// The bin configuration of a still.
    pub config: Option<String>,
}

impl SampleMeta {
    /// The member's bytes (keys in bytewise order).
    #[must_use]
    pub fn to_json(&self) -> Vec<u8> {
        to_sorted_vec(self)
    }

    /// Parse the member.
    pub fn from_json(b: &[u8]) -> Result<Self, JsonError> {
        from_slice(b)
    }
}

/// `<key>.aug.json`: one entry per pair.
#[must_use]
pub fn aug_to_json(pairs: &[PairParams]) -> Vec<u8> {
    to_sorted_vec(&pairs)
}

/// Parse `<key>.aug.json`.
pub fn aug_from_json(b: &[u8]) -> Result<Vec<PairParams>, JsonError> {
    from_slice(b)
}
