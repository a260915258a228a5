//! What [`inspect`](super::inspect) is asked (the options), what it
//! answers (the steps of the timeline, the summary) and how it fails.

use serde::Serialize;
use std::path::PathBuf;
use thiserror::Error;

/// What to inspect and where to write it.
#[derive(Debug, Clone)]
pub struct InspectOptions {
    /// The dataset directory.
    pub dataset: PathBuf,
    /// Scene id (None: the first scene of the manifest).
    pub scene: Option<String>,
    /// Frame indices of the scene (empty: frame 0).
    pub frames: Vec<usize>,
    /// Pair indices per frame (empty: pair 0).
    pub pairs: Vec<usize>,
    /// Correspondences drawn per pair (the first rows of `corr.npy`, which
    /// are a uniform random sample of the pair's correspondences).
    pub points: usize,
    /// Of those, how many are linked by lines.
    pub lines: usize,
    /// Rows shown of each of the scene's geometric and match tables.
    pub table_rows: usize,
    /// MCAP output (None: none).
    pub mcap: Option<PathBuf>,
    /// Contact sheet output (None: none).
    pub sheet: Option<PathBuf>,
    /// Height of a picture in the contact sheet, px.
    pub tile_height: u32,
    /// Spacing of the steps of the MCAP timeline, ns.
    pub step_ns: u64,
}

impl Default for InspectOptions {
    fn default() -> Self {
        Self {
            dataset: PathBuf::new(),
            scene: None,
            frames: Vec::new(),
            pairs: Vec::new(),
            points: 200,
            lines: 40,
            table_rows: 2,
            mcap: None,
            sheet: None,
            tile_height: 200,
            step_ns: 1_000_000_000,
        }
    }
}

/// Inspection failed.
#[derive(Debug, Error)]
pub enum InspectError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// A dataset file is not what the format says.
    #[error("{file}: {item}: {reason} (run `verify` on the dataset)")]
    Dataset {
        /// The file, relative to the dataset.
        file: String,
        /// Member, array or field.
        item: String,
        /// What is wrong.
        reason: String,
    },
    /// The selection names something the dataset does not have.
    #[error("{what}")]
    Selection {
        /// What is not there (and what is).
        what: String,
    },
    /// Writing the MCAP failed.
    #[error("{path}: MCAP: {source}")]
    Mcap {
        /// The file.
        path: PathBuf,
        /// The error.
        source: ::mcap::McapError,
    },
}

pub(super) fn ds_err(file: &str, item: &str, reason: impl Into<String>) -> InspectError {
    InspectError::Dataset { file: file.to_owned(), item: item.to_owned(), reason: reason.into() }
}

/// One step of the timeline (one row of the contact sheet).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Step {
    /// `pair`, `geometric` or `matches`.
    pub kind: String,
    /// Sample key (pair) or keys of frames A and B (tables).
    pub keys: Vec<String>,
    /// Pair index (pair) or table row (tables).
    pub index: usize,
    /// log_time = publish_time of its messages, ns.
    pub time_ns: u64,
    /// Points drawn per image.
    pub points: usize,
    /// Lines drawn.
    pub lines: usize,
    /// The views came from the shard (true) or were rendered here (false); tables: true.
    pub stored_views: bool,
}

/// What [`inspect`](super::inspect) wrote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InspectSummary {
    /// The scene.
    pub scene: String,
    /// Every step in order.
    pub steps: Vec<Step>,
    /// Size of the contact sheet (width, height), when written.
    pub sheet_size: Option<(u32, u32)>,
    /// Messages written to the MCAP, when written.
    pub mcap_messages: u64,
}
