//! The method's evaluation sets and its comparison table.
//!
//! A set is a group of scenes by their `role` in the manifest
//! (geometry.md, "k-fold splits"): the folds' test scenes, the novel-object
//! scenes, the held-out scenes, and each invariance recording. The
//! comparison puts several prediction sources side by side for each set in
//! the paper's layout: one row per figure (mean, median, q75/q90/q95,
//! PCK@3/5/10/25/50, AUC), one column per source; as Markdown and JSON.

use super::metrics::{Summary, PCK_THRESHOLDS_PX};
use super::Source;
use donkit_schemas::meta::{InvarianceAxis, SceneRole};
use std::fmt::Write as _;
use std::path::PathBuf;

/// One evaluation set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EvalSet {
    /// The test scenes of every fold of `folds.json`.
    Folds,
    /// Scenes of role `novel` (objects never trained on).
    Novel,
    /// Scenes of role `holdout`.
    Holdout,
    /// Scenes of role `invariance:<axis>`, every axis when `None`.
    Invariance(Option<InvarianceAxis>),
}

/// A set name that is not one of the sets.
#[derive(Debug, thiserror::Error)]
#[error("unknown evaluation set `{given}`: the sets are folds, novel, holdout, invariance, invariance:twist, invariance:zoom, invariance:tilt and all")]
pub struct UnknownSet {
    /// What was given.
    pub given: String,
}

impl EvalSet {
    /// Parse a set name; `all` gives every set, invariance split by axis.
    pub fn parse_list(s: &str) -> Result<Vec<Self>, UnknownSet> {
        Ok(match s {
            "folds" => vec![Self::Folds],
            "novel" => vec![Self::Novel],
            "holdout" => vec![Self::Holdout],
            "invariance" => vec![Self::Invariance(None)],
            "invariance:twist" | "invariance:zoom" | "invariance:tilt" => match SceneRole::parse(s) {
                Some(SceneRole::Invariance(a)) => vec![Self::Invariance(Some(a))],
                _ => unreachable!("the three invariance roles parse"),
            },
            "all" => {
                let mut v = vec![Self::Folds, Self::Novel, Self::Holdout];
                v.extend(
                    [InvarianceAxis::Twist, InvarianceAxis::Zoom, InvarianceAxis::Tilt]
                        .map(|a| Self::Invariance(Some(a))),
                );
                v
            }
            _ => return Err(UnknownSet { given: s.to_owned() }),
        })
    }

    /// The set's name (what [`EvalSet::parse_list`] reads).
    #[must_use]
    pub fn name(self) -> String {
        match self {
            Self::Folds => "folds".into(),
            Self::Novel => "novel".into(),
            Self::Holdout => "holdout".into(),
            Self::Invariance(None) => "invariance".into(),
            Self::Invariance(Some(a)) => SceneRole::Invariance(a).as_str().into(),
        }
    }

    /// Whether a scene of `role` belongs to this set.
    #[must_use]
    pub fn has(self, role: SceneRole) -> bool {
        match (self, role) {
            (Self::Folds, SceneRole::Fold) | (Self::Novel, SceneRole::Novel) | (Self::Holdout, SceneRole::Holdout) => {
                true
            }
            (Self::Invariance(want), SceneRole::Invariance(a)) => want.is_none_or(|w| w == a),
            _ => false,
        }
    }
}

/// A scene of a set that has no table to evaluate.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Skipped {
    /// Scene id.
    pub scene: String,
    /// Why it has no table.
    pub reason: String,
}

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
pub fn present(root: &std::path::Path, sets: &[EvalSet]) -> Result<Vec<EvalSet>, super::EvalError> {
    let ds = donkit_format::read::Dataset::open(root).map_err(super::DataError::from)?;
    let manifest = ds.manifest().map_err(super::DataError::from)?;
    let has_folds = ds.folds().map_err(super::DataError::from)?.is_some();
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
/// dataset, rounding, bins and progress; for the fold set a `base`
/// selection of folds (`--fold`, `--val`) is kept, every other set selects
/// its scenes by role.
pub fn compare(
    base: &super::EvalOptions,
    sets: &[EvalSet],
    sources: &[NamedSource],
) -> Result<Comparison, super::EvalError> {
    let mut tables = Vec::new();
    for &set in sets {
        let mut table = SetTable { set: set.name(), scenes: Vec::new(), skipped: Vec::new(), columns: Vec::new() };
        for ns in sources {
            let mut opts = base.clone();
            opts.source = ns.source.clone();
            opts.selection = match (&base.selection, set) {
                (sel @ super::Selection::Folds { .. }, EvalSet::Folds) => sel.clone(),
                _ => super::Selection::Set(set),
            };
            let ev = super::evaluate(&opts)?;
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
    fn set_names_round_trip_and_all_splits_invariance() {
        for n in ["folds", "novel", "holdout", "invariance", "invariance:twist", "invariance:zoom", "invariance:tilt"] {
            let v = EvalSet::parse_list(n).unwrap();
            assert_eq!(v.len(), 1);
            assert_eq!(v[0].name(), n);
        }
        let all: Vec<String> = EvalSet::parse_list("all").unwrap().into_iter().map(EvalSet::name).collect();
        assert_eq!(all, ["folds", "novel", "holdout", "invariance:twist", "invariance:zoom", "invariance:tilt"]);
        let e = EvalSet::parse_list("test").unwrap_err().to_string();
        assert!(e.contains("`test`") && e.contains("novel"), "{e}");
    }

    #[test]
    fn sets_select_roles() {
        use SceneRole as R;
        assert!(EvalSet::Folds.has(R::Fold) && !EvalSet::Folds.has(R::Novel));
        assert!(EvalSet::Novel.has(R::Novel) && !EvalSet::Novel.has(R::Holdout));
        assert!(EvalSet::Holdout.has(R::Holdout) && !EvalSet::Holdout.has(R::Fold));
        let tw = R::Invariance(InvarianceAxis::Twist);
        assert!(EvalSet::Invariance(None).has(tw) && EvalSet::Invariance(Some(InvarianceAxis::Twist)).has(tw));
        assert!(!EvalSet::Invariance(Some(InvarianceAxis::Zoom)).has(tw) && !EvalSet::Invariance(None).has(R::Fold));
    }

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
