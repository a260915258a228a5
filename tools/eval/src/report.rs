//! The evaluation's figures: the [`Report`] (overall, per fold, per
//! scene, per motion bin; what `--json` writes), the [`Evaluation`] that
//! carries it with the raw errors, and the report as the method's text
//! table.

use crate::metrics::{self, Motion, Summary};
use crate::options::Role;
use crate::roles::Skipped;
use std::fmt::Write as _;

/// One evaluated pair.
#[derive(Debug, Clone, PartialEq)]
pub struct PairRecord {
    /// Index into [`Evaluation::scenes`].
    pub scene: usize,
    /// Pair index m in the scene's table.
    pub pair: usize,
    /// twist_deg, tilt_deg, zoom.
    pub motion: [f64; 3],
    /// Range of this pair's valid keypoints in [`Evaluation::errors_px`].
    pub errors: std::ops::Range<usize>,
}

/// Per-fold figures.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct FoldSummary {
    /// Fold number.
    pub fold: u32,
    /// The scenes evaluated for it.
    pub scenes: Vec<String>,
    /// Pairs.
    pub pairs: usize,
    /// Figures.
    pub summary: Summary,
}

/// Per-scene figures.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SceneSummary {
    /// Scene id.
    pub scene: String,
    /// Fold it was evaluated in, if any.
    pub fold: Option<u32>,
    /// The table file, relative to the dataset.
    pub table: String,
    /// Pairs.
    pub pairs: usize,
    /// Figures.
    pub summary: Summary,
}

/// Figures of one motion bin.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct BinSummary {
    /// Lower edge (inclusive).
    pub lo: f64,
    /// Upper edge (exclusive; inclusive for the last bin). JSON null = ∞.
    pub hi: f64,
    /// Pairs in the bin.
    pub pairs: usize,
    /// Figures.
    pub summary: Summary,
}

/// The bins of one motion.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct MotionSummary {
    /// Which motion (twist is binned by magnitude).
    pub motion: Motion,
    /// The bins.
    pub bins: Vec<BinSummary>,
    /// Pairs outside every bin (or with a NaN motion).
    pub outside_pairs: usize,
}

/// The evaluation's figures (what `--json` writes).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Report {
    /// What predicted.
    pub source: String,
    /// Which role of the folds, when folds were used.
    pub role: Option<Role>,
    /// The evaluation set, when one was selected.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub set: Option<String>,
    /// Scenes of the set that have no table to evaluate.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub skipped: Vec<Skipped>,
    /// Whether (u_b, v_b) were rounded to integer pixels.
    pub round_truth: bool,
    /// Pairs evaluated.
    pub pairs: usize,
    /// Figures over every valid keypoint.
    pub overall: Summary,
    /// PCK@1…100 over every valid keypoint.
    pub pck_curve: Vec<f64>,
    /// Per fold.
    pub folds: Vec<FoldSummary>,
    /// Per scene (and fold).
    pub scenes: Vec<SceneSummary>,
    /// Per motion bin.
    pub motion: Vec<MotionSummary>,
}

/// An evaluation: the report plus the raw errors the plots need.
#[derive(Debug, Clone, PartialEq)]
pub struct Evaluation {
    /// Figures.
    pub report: Report,
    /// Every valid keypoint's error, px, in table order.
    pub errors_px: Vec<f64>,
    /// Every pair.
    pub pairs: Vec<PairRecord>,
    /// (fold, scene) of each evaluated table.
    pub scenes: Vec<(Option<u32>, String)>,
}

fn fmt_opt(x: Option<f64>, width: usize, decimals: usize) -> String {
    match x {
        Some(v) => format!("{v:>width$.decimals$}"),
        None => format!("{:>width$}", "-"),
    }
}

fn table_row(out: &mut String, name: &str, pairs: usize, s: &Summary) {
    let _ = write!(
        out,
        "{name:<24} {pairs:>6} {:>8} {} {} {} {} {}",
        s.count,
        fmt_opt(s.mean_px, 7, 2),
        fmt_opt(s.median_px, 7, 2),
        fmt_opt(s.q75_px, 7, 2),
        fmt_opt(s.q90_px, 7, 2),
        fmt_opt(s.q95_px, 7, 2),
    );
    for k in metrics::PCK_THRESHOLDS_PX {
        let _ = write!(out, " {}", fmt_opt(s.pck_at(k), 6, 3));
    }
    let _ = writeln!(out, " {}", fmt_opt(s.auc, 6, 3));
}

fn edge(x: f64) -> String {
    if x.is_infinite() {
        "inf".into()
    } else {
        format!("{x}")
    }
}

impl Report {
    /// The method's table as text: overall, per fold, per scene, per motion bin.
    #[must_use]
    pub fn table(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(
            out,
            "source: {}{}{}",
            self.source,
            self.role.map_or(String::new(), |r| format!(", fold {} scenes", r.key())),
            if self.round_truth { ", (u_b, v_b) rounded to integer pixels" } else { "" }
        );
        if let Some(set) = &self.set {
            let _ = writeln!(out, "set: {set}");
        }
        for s in &self.skipped {
            let _ = writeln!(out, "not evaluated: {} ({})", s.scene, s.reason);
        }
        let _ = write!(
            out,
            "{:<24} {:>6} {:>8} {:>7} {:>7} {:>7} {:>7} {:>7}",
            "group", "pairs", "kpts", "mean", "median", "q75", "q90", "q95"
        );
        for k in metrics::PCK_THRESHOLDS_PX {
            let _ = write!(out, " {:>6}", format!("@{k}"));
        }
        let _ = writeln!(out, " {:>6}", "AUC");
        table_row(&mut out, "all", self.pairs, &self.overall);
        for f in &self.folds {
            table_row(&mut out, &format!("fold {}", f.fold), f.pairs, &f.summary);
        }
        for s in &self.scenes {
            let name = match s.fold {
                Some(f) => format!("  {} (fold {f})", s.scene),
                None => format!("  {}", s.scene),
            };
            table_row(&mut out, &name, s.pairs, &s.summary);
        }
        for m in &self.motion {
            for b in m.bins.iter().filter(|b| b.pairs > 0) {
                table_row(
                    &mut out,
                    &format!("{} [{}, {})", m.motion.name(), edge(b.lo), edge(b.hi)),
                    b.pairs,
                    &b.summary,
                );
            }
            if m.outside_pairs > 0 {
                let _ = writeln!(out, "{} outside the bins: {} pairs", m.motion.name(), m.outside_pairs);
            }
        }
        out
    }
}
