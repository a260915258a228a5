//! The method's evaluation sets and its comparison table.
//!
//! A set is a group of scenes by their `role` in the manifest
//! (geometry.md, "k-fold splits"): the folds' test scenes, the novel-object
//! scenes, the held-out scenes, and each invariance recording. The
//! comparison puts several prediction sources side by side for each set in
//! the paper's layout: one row per figure (mean, median, q75/q90/q95,
//! PCK@3/5/10/25/50, AUC), one column per source; as Markdown and JSON.

pub use crate::roles::{EvalSet, Skipped, UnknownSet};

use super::metrics::{Summary, PCK_THRESHOLDS_PX};
use crate::data::DataError;
use crate::error::EvalError;
use crate::options::{EvalOptions, Selection, Source};
use crate::progress::Progress;
use crate::run::{evaluate, evaluate_with};
use std::fmt::Write as _;
use std::path::PathBuf;

/// A prediction source of a comparison, with its column name.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedSource {
    /// Column name.
    pub name: String,
    /// The source.
    pub source: Source,
}

/// A `--compare` entry that cannot be read.
#[derive(Debug, thiserror::Error)]
#[error(
    "--compare `{given}`: {reason} (entries: patch, truth, random[:SEED], desc:DIR, pred:DIR, each optionally NAME=…)"
)]
pub struct BadSource {
    /// What was given.
    pub given: String,
    /// What is wrong.
    pub reason: String,
}

impl NamedSource {
    /// A source under its default column name: `patch`, `truth`, `random`,
    /// or the last component of the directory.
    #[must_use]
    pub fn unnamed(source: Source) -> Self {
        let dir_name = |d: &std::path::Path| {
            d.file_name().and_then(|n| n.to_str()).map_or_else(|| d.display().to_string(), str::to_owned)
        };
        let name = match &source {
            Source::Patch(_) => "patch".to_owned(),
            Source::Truth => "truth".to_owned(),
            Source::Random { .. } => "random".to_owned(),
            Source::Descriptors(d) | Source::Predictions(d) => dir_name(d),
        };
        Self { name, source }
    }

    /// Parse `[NAME=]patch|truth|random[:SEED]|desc:DIR|pred:DIR`; `patch` uses `patch`.
    pub fn parse(s: &str, patch: &super::baseline::PatchSettings) -> Result<Self, BadSource> {
        let bad = |reason: &str| BadSource { given: s.to_owned(), reason: reason.to_owned() };
        let (name, spec) = match s.split_once('=') {
            Some((n, rest)) if !n.is_empty() && !n.contains(':') => (Some(n.to_owned()), rest),
            _ => (None, s),
        };
        let (kind, arg) = match spec.split_once(':') {
            Some((k, a)) => (k, Some(a)),
            None => (spec, None),
        };
        let source = match (kind, arg) {
            ("patch", None) => Source::Patch(patch.clone()),
            ("truth", None) => Source::Truth,
            ("random", None) => Source::Random { seed: 1 },
            ("random", Some(a)) => {
                Source::Random { seed: a.parse().map_err(|_| bad("the seed is not an unsigned integer"))? }
            }
            ("desc", Some(d)) if !d.is_empty() => Source::Descriptors(PathBuf::from(d)),
            ("pred", Some(d)) if !d.is_empty() => Source::Predictions(PathBuf::from(d)),
            ("desc" | "pred", _) => return Err(bad("needs a directory after the colon")),
            ("patch" | "truth", Some(_)) => return Err(bad("takes no argument")),
            _ => return Err(bad("unknown source")),
        };
        let unnamed = Self::unnamed(source);
        Ok(Self { name: name.unwrap_or(unnamed.name), source: unnamed.source })
    }
}

/// One column of a set's table.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Column {
    /// Column name.
    pub name: String,
    /// What predicted.
    pub source: String,
    /// Pairs evaluated.
    pub pairs: usize,
    /// Figures over every valid keypoint of the set.
    pub summary: Summary,
}

/// The table of one set.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SetTable {
    /// The set's name.
    pub set: String,
    /// The scenes evaluated, with their fold for the fold set.
    pub scenes: Vec<String>,
    /// Scenes of the set without a table.
    pub skipped: Vec<Skipped>,
    /// One column per source.
    pub columns: Vec<Column>,
}

/// Several prediction sources side by side, per set (what `--compare` writes).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Comparison {
    /// Whether (u_b, v_b) were rounded to integer pixels.
    pub round_truth: bool,
    /// One table per set.
    pub sets: Vec<SetTable>,
}

fn cell(x: Option<f64>, decimals: usize) -> String {
    x.map_or_else(|| "–".to_owned(), |v| format!("{v:.decimals$}"))
}

impl Comparison {
    /// The tables as Markdown: per set a heading, the scenes, and rows mean,
    /// median, q75, q90, q95 (px), PCK@3/5/10/25/50, AUC, pairs and keypoints.
    #[must_use]
    pub fn markdown(&self) -> String {
        let mut out = String::new();
        for t in &self.sets {
            let _ = writeln!(out, "### {}\n", t.set);
            let _ = write!(out, "Scenes: {}.", if t.scenes.is_empty() { "none".into() } else { t.scenes.join(", ") });
            for s in &t.skipped {
                let _ = write!(out, " Not evaluated: {} ({}).", s.scene, s.reason);
            }
            if self.round_truth {
                out.push_str(" (u_b, v_b) rounded to integer pixels.");
            }
            out.push_str("\n\n|");
            for c in &t.columns {
                let _ = write!(out, " | {}", c.name);
            }
            out.push_str(" |\n|---");
            for _ in &t.columns {
                out.push_str("|---:");
            }
            out.push_str("|\n");
            let mut row = |label: &str, f: &dyn Fn(&Column) -> String| {
                let _ = write!(out, "| {label}");
                for c in &t.columns {
                    let _ = write!(out, " | {}", f(c));
                }
                out.push_str(" |\n");
            };
            row("mean (px)", &|c| cell(c.summary.mean_px, 2));
            row("median (px)", &|c| cell(c.summary.median_px, 2));
            row("q75 (px)", &|c| cell(c.summary.q75_px, 2));
            row("q90 (px)", &|c| cell(c.summary.q90_px, 2));
            row("q95 (px)", &|c| cell(c.summary.q95_px, 2));
            for k in PCK_THRESHOLDS_PX {
                row(&format!("PCK@{k}"), &|c| cell(c.summary.pck_at(k), 3));
            }
            row("AUC", &|c| cell(c.summary.auc, 3));
            row("pairs", &|c| c.pairs.to_string());
            row("keypoints", &|c| c.summary.count.to_string());
            out.push('\n');
        }
        out
    }
}

/// The sets of `sets` that have at least one scene in the dataset at
/// `root` (the fold set: a `folds.json`), for `--set all` on a dataset
/// without, say, invariance recordings.
pub fn present(root: &std::path::Path, sets: &[EvalSet]) -> Result<Vec<EvalSet>, EvalError> {
    let ds = donkit_format::read::Dataset::open(root).map_err(DataError::from)?;
    let manifest = ds.manifest().map_err(DataError::from)?;
    let has_folds = ds.folds().map_err(DataError::from)?.is_some();
    Ok(sets
        .iter()
        .copied()
        .filter(|&set| match set {
            EvalSet::Folds => has_folds,
            _ => manifest.scenes.iter().any(|s| set.has(s.role)),
        })
        .collect())
}

/// Evaluate every source on every set: the comparison. `base` gives the
/// dataset, rounding and bins; for the fold set a `base`
/// selection of folds (`--fold`, `--val`) is kept, every other set selects
/// its scenes by role.
pub fn compare(base: &EvalOptions, sets: &[EvalSet], sources: &[NamedSource]) -> Result<Comparison, EvalError> {
    comparison(base, sets, sources, None)
}

/// [`compare`], reporting each evaluation's work to `progress` (one
/// [`start`](Progress::start) per set and source, see
/// [`evaluate_with`]).
pub fn compare_with(
    base: &EvalOptions,
    sets: &[EvalSet],
    sources: &[NamedSource],
    progress: &dyn Progress,
) -> Result<Comparison, EvalError> {
    comparison(base, sets, sources, Some(progress))
}

fn comparison(
    base: &EvalOptions,
    sets: &[EvalSet],
    sources: &[NamedSource],
    progress: Option<&dyn Progress>,
) -> Result<Comparison, EvalError> {
    let mut tables = Vec::new();
    for &set in sets {
        let mut table = SetTable { set: set.name(), scenes: Vec::new(), skipped: Vec::new(), columns: Vec::new() };
        for ns in sources {
            let mut opts = base.clone();
            opts.source = ns.source.clone();
            opts.selection = match (&base.selection, set) {
                (sel @ Selection::Folds { .. }, EvalSet::Folds) => sel.clone(),
                _ => Selection::Set(set),
            };
            let ev = match progress {
                Some(p) => evaluate_with(&opts, p)?,
                None => evaluate(&opts)?,
            };
            let r = ev.report;
            if table.columns.is_empty() {
                table.scenes = r
                    .scenes
                    .iter()
                    .map(|s| s.fold.map_or_else(|| s.scene.clone(), |f| format!("{} (fold {f})", s.scene)))
                    .collect();
                table.skipped = r.skipped;
            }
            table.columns.push(Column { name: ns.name.clone(), source: r.source, pairs: r.pairs, summary: r.overall });
        }
        tables.push(table);
    }
    Ok(Comparison { round_truth: base.round_truth, sets: tables })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sources_parse_with_names() {
        let p = super::super::baseline::PatchSettings { radius: 2, strides: vec![1, 2] };
        let s = |x: &str| NamedSource::parse(x, &p);
        assert_eq!(s("patch").unwrap(), NamedSource { name: "patch".into(), source: Source::Patch(p.clone()) });
        assert_eq!(s("random:9").unwrap().source, Source::Random { seed: 9 });
        assert_eq!(s("random").unwrap().source, Source::Random { seed: 1 });
        let d = s("synthetic=desc:/tmp/run/desc").unwrap();
        assert_eq!(d.name, "synthetic");
        assert_eq!(d.source, Source::Descriptors("/tmp/run/desc".into()));
        assert_eq!(s("pred:out/geo").unwrap().name, "geo");
        for bad in ["desc", "desc:", "truth:1", "random:x", "nope"] {
            let e = s(bad).unwrap_err().to_string();
            assert!(e.contains(&format!("`{bad}`")), "{e}");
        }
    }

    #[test]
    fn markdown_has_the_papers_rows_and_one_column_per_source() {
        let col = |name: &str, errs: &[f64]| Column {
            name: name.into(),
            source: name.into(),
            pairs: 1,
            summary: Summary::of(errs),
        };
        let c = Comparison {
            round_truth: false,
            sets: vec![SetTable {
                set: "novel".into(),
                scenes: vec!["novel-00".into()],
                skipped: vec![Skipped { scene: "x".into(), reason: "no registered depth".into() }],
                columns: vec![col("truth", &[0.0, 0.0]), col("patch", &[1.0, 4.0])],
            }],
        };
        let md = c.markdown();
        assert!(md.contains("### novel\n"), "{md}");
        assert!(md.contains("Not evaluated: x (no registered depth)."), "{md}");
        assert!(md.contains("| | truth | patch |\n|---|---:|---:|\n"), "{md}");
        assert!(md.contains("| mean (px) | 0.00 | 2.50 |\n"), "{md}");
        assert!(md.contains("| PCK@3 | 1.000 | 0.500 |\n"), "{md}");
        assert!(md.contains("| PCK@5 | 1.000 | 1.000 |\n"), "{md}");
        assert!(md.contains("| keypoints | 2 | 2 |\n"), "{md}");
        let rows: Vec<&str> =
            md.lines().filter(|l| l.starts_with("| ")).map(|l| l.split(" |").next().unwrap()).collect();
        assert_eq!(
            rows,
            [
                "|",
                "| mean (px)",
                "| median (px)",
                "| q75 (px)",
                "| q90 (px)",
                "| q95 (px)",
                "| PCK@3",
                "| PCK@5",
                "| PCK@10",
                "| PCK@25",
                "| PCK@50",
                "| AUC",
                "| pairs",
                "| keypoints"
            ]
        );
    }
}
