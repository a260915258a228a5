//! The error of an evaluation: the dataset's, the descriptor images',
//! the bins', the plots' errors, and what the evaluation itself checks.

use crate::data::DataError;
use crate::desc::DescError;
use crate::metrics::BinEdgesError;
use std::path::PathBuf;

/// Why an evaluation cannot run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// A dataset file.
    #[error(transparent)]
    Data(#[from] DataError),
    /// A descriptor image.
    #[error(transparent)]
    Desc(#[from] DescError),
    /// Bad bin edges.
    #[error(transparent)]
    Bins(#[from] BinEdgesError),
    /// A plot.
    #[error(transparent)]
    Plot(#[from] crate::plot::PlotError),
    /// A prediction file that does not fit its table.
    #[error("predictions {path}: {reason}")]
    Predictions {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A keypoint of a table that cannot be looked up in a descriptor image.
    #[error("{table}: pair {pair}, keypoint {keypoint}: {reason}")]
    Keypoint {
        /// The match table.
        table: PathBuf,
        /// Pair index m.
        pair: usize,
        /// Keypoint index k.
        keypoint: usize,
        /// What is wrong.
        reason: String,
    },
    /// Nothing to evaluate, or a fold / scene that does not exist.
    #[error("selection: {reason}")]
    Selection {
        /// What is wrong.
        reason: String,
    },
}
