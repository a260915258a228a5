//! What an evaluation is asked: where the predictions come from
//! ([`Source`]), which tables ([`Selection`], [`Role`]), and the options
//! that go with them ([`EvalOptions`]).

use crate::baseline;
use crate::metrics::MotionBins;
use crate::roles::EvalSet;
use std::path::{Path, PathBuf};

/// Where the predicted locations come from.
#[derive(Debug, Clone, PartialEq)]
pub enum Source {
    /// `DIR/[fold<f>/]<scene>.npy`, float32 (M, K, 2).
    Predictions(PathBuf),
    /// `DIR/[fold<f>/]<key>.npy`, H×W×D float16/float32.
    Descriptors(PathBuf),
    /// Patch descriptors from the RGB frames.
    Patch(baseline::PatchSettings),
    /// Uniformly random pixels of B (deterministic from the seed).
    Random {
        /// Seed.
        seed: u64,
    },
    /// The ground truth (u_b, v_b) itself: every error 0.
    Truth,
}

impl Source {
    /// Short description for tables and JSON.
    #[must_use]
    pub fn describe(&self) -> String {
        match self {
            Self::Predictions(d) => format!("predictions {}", d.display()),
            Self::Descriptors(d) => format!("descriptors {}", d.display()),
            Self::Patch(p) => format!("patch baseline r={} strides={:?} (D={})", p.radius, p.strides, p.dim()),
            Self::Random { seed } => format!("random pixels (seed {seed})"),
            Self::Truth => "ground truth".into(),
        }
    }
}

/// Which role of each fold is evaluated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// The fold's test scenes.
    Test,
    /// The fold's validation scenes.
    Val,
}

impl Role {
    /// The key in `folds.json`.
    #[must_use]
    pub fn key(self) -> &'static str {
        match self {
            Self::Test => "test",
            Self::Val => "val",
        }
    }
}

/// Which tables to evaluate.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Selection {
    /// The `role` scenes of the folds of `folds.json` (all folds, or those listed).
    Folds {
        /// Test or validation.
        role: Role,
        /// Only these folds (None = all).
        only: Option<Vec<u32>>,
    },
    /// These scenes' tables, outside any fold.
    Scenes(Vec<String>),
    /// The scenes of an evaluation set by their role in the manifest (the
    /// fold set: every fold's test scenes).
    Set(EvalSet),
    /// Folds if the dataset has `folds.json`, else every `matches/*.npz`.
    Auto,
}

/// Everything an evaluation needs.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalOptions {
    /// Dataset root.
    pub dataset: PathBuf,
    /// The tables.
    pub selection: Selection,
    /// The predictions.
    pub source: Source,
    /// Round (u_b, v_b) to integer pixels (ties to even, as numpy.round) for
    /// figures comparable with the method's.
    pub round_truth: bool,
    /// Motion bins.
    pub bins: MotionBins,
}

impl EvalOptions {
    /// Options with the defaults: automatic selection, no rounding, default bins.
    #[must_use]
    pub fn new(dataset: &Path, source: Source) -> Self {
        Self {
            dataset: dataset.to_owned(),
            selection: Selection::Auto,
            source,
            round_truth: false,
            bins: MotionBins::default(),
        }
    }
}
