//! The method's evaluation (geometry.md, "Metrics"): ground-truth match
//! tables of a dataset's fold scenes against predicted keypoint locations,
//! as the method's table (mean, median, q75/q90/q95, PCK@3/5/10/25/50, AUC)
//! overall, per fold, per scene and per camera-motion bin; as a terminal
//! table, JSON and PNG plots.
//!
//! Where predictions come from ([`Source`]):
//! - **Predicted locations** (the primary input): `PRED/<scene>.npy`, float32
//!   (M, K, 2) in the idx convention, aligned with `matches/<scene>.npz`
//!   (entries where `valid` is false are ignored, NaN allowed there). A
//!   per-fold model writes `PRED/fold<f>/<scene>.npy`, which wins over
//!   `PRED/<scene>.npy` when the scene is evaluated as part of fold f.
//! - **Descriptor images**: `DESC/<key>.npy` (or `DESC/fold<f>/<key>.npy`),
//!   H×W×D float16 or float32 per frame, `<key>` the sample key of
//!   `frames/<scene>.json`. The prediction of a keypoint is the pixel of B
//!   with the nearest descriptor to A's at (u_a, v_a), exactly
//!   ([`desc::nearest`]). Each A image is read once to collect the queries,
//!   then each B image once for all the pairs that have it as B, a few
//!   frames at a time (memory: about two images per thread plus the queries).
//! - The **patch baseline** ([`baseline`]): descriptors computed in memory
//!   from the shards' RGB frames, through the same path.
//! - **Random** pixels of B and the **ground truth** itself, as the two ends
//!   of the scale.

#![allow(
    clippy::cast_precision_loss,
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    clippy::cast_possible_wrap,
    clippy::cast_lossless,
    reason = "pixel coordinates and error statistics convert between f32/f64 and pixel indices within image bounds"
)]

pub mod baseline;
pub mod data;
pub mod desc;
pub mod metrics;
pub mod sets;

use crate::plot::{self, Chart, Series, Style, PALETTE};
use data::{DataError, FoldEntry, Folds, FrameRow, FrameTable, MatchTable};
use desc::{DescError, DescImage};
use metrics::{BinEdgesError, Motion, MotionBins, Summary};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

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
    Set(sets::EvalSet),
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
    /// A progress bar on stderr (B frames searched, or tables), with an estimate of the whole run's time once the
    /// first part is done.
    pub progress: bool,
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
            progress: false,
        }
    }
}

/// One table to evaluate.
#[derive(Debug, Clone, PartialEq, Eq)]
struct Unit {
    fold: Option<u32>,
    scene: String,
    table: PathBuf,
}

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
    pub skipped: Vec<sets::Skipped>,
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

/// The tables of a set of scenes by role (not the fold set), and the
/// scenes of the set without one.
fn set_units(ds: &Path, set: sets::EvalSet) -> Result<(Vec<Unit>, Vec<sets::Skipped>), EvalError> {
    let manifest = donkit_format::read::Dataset::open(ds).and_then(|d| d.manifest()).map_err(DataError::from)?;
    let mut scenes: Vec<_> = manifest.scenes.iter().filter(|s| set.has(s.role)).collect();
    scenes.sort_unstable_by(|a, b| a.id.as_bytes().cmp(b.id.as_bytes()));
    let (mut list, mut skipped) = (Vec::new(), Vec::new());
    for sc in scenes {
        let table = data::table_path(ds, None, "", &sc.id);
        if table.is_file() {
            list.push(Unit { fold: None, scene: sc.id.clone(), table });
        } else {
            let reason = if sc.table_frames == 0 {
                "no frame with registered depth, a pose and a calibration".to_owned()
            } else {
                format!("no match table {}", table.strip_prefix(ds).unwrap_or(&table).display())
            };
            skipped.push(sets::Skipped { scene: sc.id.clone(), reason });
        }
    }
    if list.is_empty() {
        let roles: Vec<String> = manifest.scenes.iter().map(|s| format!("{} ({})", s.id, s.role.as_str())).collect();
        return Err(EvalError::Selection {
            reason: format!(
                "the set `{}` has no scene with a match table in {} (scenes: {}{})",
                set.name(),
                ds.display(),
                roles.join(", "),
                if skipped.is_empty() {
                    String::new()
                } else {
                    format!("; {} of the set without a table", skipped.len())
                }
            ),
        });
    }
    Ok((list, skipped))
}

/// The tables to evaluate, the fold role they were taken from, and the scenes of a set without a table.
struct Units {
    list: Vec<Unit>,
    role: Option<Role>,
    skipped: Vec<sets::Skipped>,
}

fn units(opts: &EvalOptions) -> Result<Units, EvalError> {
    if let Selection::Set(set) = opts.selection {
        if set != sets::EvalSet::Folds {
            let (list, skipped) = set_units(&opts.dataset, set)?;
            return Ok(Units { list, role: None, skipped });
        }
    }
    let ds = &opts.dataset;
    let folds = data::read_folds(ds)?;
    let by_scene = |s: &str| Unit { fold: None, scene: s.to_owned(), table: data::table_path(ds, None, "", s) };
    let from_folds = |folds: &Folds, role: Role, only: Option<&Vec<u32>>| -> Result<Vec<Unit>, EvalError> {
        if let Some(only) = only {
            if let Some(f) = only.iter().find(|f| !folds.folds.iter().any(|e| e.fold == **f)) {
                return Err(EvalError::Selection { reason: format!("folds.json has no fold {f} (k = {})", folds.k) });
            }
        }
        let mut out = Vec::new();
        for e in folds.folds.iter().filter(|e| only.is_none_or(|o| o.contains(&e.fold))) {
            let scenes = match role {
                Role::Test => &e.test,
                Role::Val => &e.val,
            };
            for s in scenes {
                out.push(Unit {
                    fold: Some(e.fold),
                    scene: s.clone(),
                    table: data::table_path(ds, Some::<&FoldEntry>(e), role.key(), s),
                });
            }
        }
        Ok(out)
    };
    let (list, role) = match (&opts.selection, &folds) {
        (Selection::Folds { role, only }, Some(f)) => (from_folds(f, *role, only.as_ref())?, Some(*role)),
        (Selection::Folds { .. } | Selection::Set(_), None) => {
            return Err(EvalError::Selection {
                reason: format!("{} has no folds.json (run preprocess with --folds, or name scenes)", ds.display()),
            })
        }
        // The fold set is every fold's test scenes, as the default.
        (Selection::Auto | Selection::Set(_), Some(f)) => (from_folds(f, Role::Test, None)?, Some(Role::Test)),
        (Selection::Scenes(s), _) => (s.iter().map(|s| by_scene(s)).collect(), None),
        (Selection::Auto, None) => {
            let dir = ds.join("matches");
            let rd = std::fs::read_dir(&dir).map_err(|cause| DataError::Io { path: dir.clone(), cause })?;
            let mut names: Vec<String> = rd
                .filter_map(Result::ok)
                .filter_map(|e| e.file_name().to_str().and_then(|n| n.strip_suffix(".npz")).map(str::to_owned))
                .collect();
            names.sort_unstable_by(|a, b| a.as_bytes().cmp(b.as_bytes()));
            (names.iter().map(|s| by_scene(s)).collect(), None)
        }
    };
    if list.is_empty() {
        return Err(EvalError::Selection { reason: format!("no match tables selected in {}", ds.display()) });
    }
    Ok(Units { list, role, skipped: Vec::new() })
}

/// Deterministic 64-bit mixing (splitmix64's finaliser).
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

fn read_predictions(dir: &Path, unit: &Unit, t: &MatchTable) -> Result<Vec<f32>, EvalError> {
    let name = format!("{}.npy", unit.scene);
    let per_fold = unit.fold.map(|f| dir.join(format!("fold{f}")).join(&name));
    let path = per_fold.filter(|p| p.exists()).unwrap_or_else(|| dir.join(&name));
    let fail = |reason: String| EvalError::Predictions { path: path.clone(), reason };
    let b = std::fs::read(&path).map_err(|e| fail(e.to_string()))?;
    let a = donkit_format::npy::parse_npy(&b).map_err(|e| fail(e.reason))?;
    let want = [t.pairs(), t.keypoints, 2];
    if a.shape != want {
        return Err(fail(format!("shape {:?}; the table {} needs {want:?}", a.shape, unit.table.display())));
    }
    match a.dtype {
        donkit_format::npy::Dtype::F32 | donkit_format::npy::Dtype::F64 => {
            Ok(a.to_f64().into_iter().map(|x| x as f32).collect())
        }
        d => Err(fail(format!("dtype {}; predictions are float32", d.descr()))),
    }
}

/// The descriptor image of frame `row` for `unit` under `source`.
fn frame_desc(opts: &EvalOptions, unit: &Unit, row: &FrameRow) -> Result<DescImage, EvalError> {
    match &opts.source {
        Source::Descriptors(dir) => {
            let name = format!("{}.npy", row.key);
            let per_fold = unit.fold.map(|f| dir.join(format!("fold{f}")).join(&name));
            let path = per_fold.filter(|p| p.exists()).unwrap_or_else(|| dir.join(&name));
            Ok(desc::read_desc(&path)?)
        }
        Source::Patch(s) => Ok(baseline::patch_descriptors(&data::read_rgb(&opts.dataset, row)?, s)),
        _ => unreachable!("only descriptor sources have descriptor images"),
    }
}

/// A pair's query descriptors (K·D, zeros where not valid).
type PairQueries = (usize, Vec<f32>);
/// (pair m, keypoint k, row-major pixel of B, B's width).
type Hit = (usize, usize, u32, usize);

/// Predictions (M·K·2, NaN where not valid) from descriptor images.
fn predict_from_descriptors(
    opts: &EvalOptions,
    unit: &Unit,
    t: &MatchTable,
    frames: &FrameTable,
    bar: &Bar,
) -> Result<Vec<f32>, EvalError> {
    let k = t.keypoints;
    let group = |ids: &[i32]| {
        let mut g: BTreeMap<i32, Vec<usize>> = BTreeMap::new();
        for (m, &f) in ids.iter().enumerate() {
            g.entry(f).or_default().push(m);
        }
        g.into_iter().collect::<Vec<_>>()
    };
    let chunk = rayon::current_num_threads().max(1);
    // Pass 1: A's descriptors at the keypoints, per pair (each A read once).
    let mut queries: Vec<Option<Vec<f32>>> = vec![None; t.pairs()];
    let mut dim = None;
    for groups in group(&t.frame_a).chunks(chunk) {
        let got: Vec<Result<Vec<PairQueries>, EvalError>> = groups
            .par_iter()
            .map(|(fa, pairs)| {
                let img = frame_desc(opts, unit, frames.row(*fa, &opts.dataset)?)?;
                pairs
                    .iter()
                    .map(|&m| {
                        let mut q = vec![0.0f32; k * img.dim];
                        for kk in (0..k).filter(|&kk| t.valid[m * k + kk]) {
                            let (u, v) = (t.uv_a[(m * k + kk) * 2], t.uv_a[(m * k + kk) * 2 + 1]);
                            let (x, y) = (u.round(), v.round());
                            if !(x >= 0.0 && y >= 0.0 && (x as usize) < img.width && (y as usize) < img.height) {
                                return Err(EvalError::Keypoint {
                                    table: unit.table.clone(),
                                    pair: m,
                                    keypoint: kk,
                                    reason: format!(
                                        "(u_a, v_a) = ({u}, {v}) is outside frame {fa}'s {}×{} descriptor image",
                                        img.width, img.height
                                    ),
                                });
                            }
                            q[kk * img.dim..(kk + 1) * img.dim].copy_from_slice(img.at(x as usize, y as usize));
                        }
                        Ok((m, q))
                    })
                    .collect()
            })
            .collect();
        for g in got {
            for (m, q) in g? {
                let d = q.len() / k.max(1);
                if *dim.get_or_insert(d) != d {
                    return Err(EvalError::Keypoint {
                        table: unit.table.clone(),
                        pair: m,
                        keypoint: 0,
                        reason: format!(
                            "frame {}'s descriptors have D = {d}, others D = {}",
                            t.frame_a[m],
                            dim.unwrap_or(0)
                        ),
                    });
                }
                queries[m] = Some(q);
            }
        }
    }
    // Pass 2: search each B once for all its pairs.
    let mut pred = vec![f32::NAN; t.pairs() * k * 2];
    for groups in group(&t.frame_b).chunks(chunk) {
        let got: Vec<Result<Vec<Hit>, EvalError>> = groups
            .par_iter()
            .map(|(fb, pairs)| {
                let img = frame_desc(opts, unit, frames.row(*fb, &opts.dataset)?)?;
                let mut slots = Vec::new();
                let mut q = Vec::new();
                for &m in pairs {
                    let qm = queries[m].as_ref().expect("pass 1 filled every pair");
                    if qm.len() != k * img.dim {
                        return Err(EvalError::Keypoint {
                            table: unit.table.clone(),
                            pair: m,
                            keypoint: 0,
                            reason: format!(
                                "frame {fb}'s descriptors have D = {}, frame A's {}",
                                img.dim,
                                qm.len() / k
                            ),
                        });
                    }
                    for kk in (0..k).filter(|&kk| t.valid[m * k + kk]) {
                        slots.push((m, kk));
                        q.extend_from_slice(&qm[kk * img.dim..(kk + 1) * img.dim]);
                    }
                }
                let hits = desc::nearest(&img, &q);
                Ok(slots.into_iter().zip(hits).map(|((m, kk), h)| (m, kk, h, img.width)).collect())
            })
            .collect();
        bar.step(groups.len() as u64);
        for g in got {
            for (m, kk, h, w) in g? {
                let i = (m * k + kk) * 2;
                pred[i] = (h as usize % w) as f32;
                pred[i + 1] = (h as usize / w) as f32;
            }
        }
    }
    Ok(pred)
}

/// The progress of an evaluation: a bar of its work (see [`work_of`]) and,
/// once 2 % of it is done, an estimate of the whole run's time when that is
/// a minute or more.
struct Bar {
    pb: indicatif::ProgressBar,
    start: std::time::Instant,
    estimated: std::cell::Cell<bool>,
    what: &'static str,
}

impl Bar {
    fn new(enabled: bool, len: u64, what: &'static str) -> Self {
        Self {
            pb: if enabled { indicatif::ProgressBar::new(len) } else { indicatif::ProgressBar::hidden() },
            start: std::time::Instant::now(),
            estimated: std::cell::Cell::new(!enabled),
            what,
        }
    }

    fn step(&self, n: u64) {
        self.pb.inc(n);
        let (pos, len) = (self.pb.position(), self.pb.length().unwrap_or(0));
        let elapsed = self.start.elapsed().as_secs_f64();
        if self.estimated.get() || pos == 0 || pos * 50 < len || elapsed < 1.0 {
            return;
        }
        self.estimated.set(true);
        let total_s = elapsed * len as f64 / pos as f64;
        if total_s >= 60.0 {
            self.pb.suspend(|| {
                eprintln!(
                    "evaluate: {len} {} to go through, about {:.0} min in all (the first {pos} took {elapsed:.0} s)",
                    self.what,
                    total_s / 60.0
                );
            });
        }
    }
}

/// The work of one table, the unit of the progress bar: for descriptor
/// sources its distinct B frames (each searched once for all its pairs'
/// keypoints, the bulk of the time; reading the A frames' descriptors at
/// the keypoints first is a small part), otherwise the table itself.
fn work_of(source: &Source, t: &MatchTable) -> u64 {
    match source {
        Source::Descriptors(_) | Source::Patch(_) => {
            t.frame_b.iter().collect::<std::collections::BTreeSet<_>>().len() as u64
        }
        _ => 1,
    }
}

fn predictions(opts: &EvalOptions, unit: &Unit, t: &MatchTable, bar: &Bar) -> Result<Vec<f32>, EvalError> {
    if !matches!(opts.source, Source::Descriptors(_) | Source::Patch(_)) {
        bar.step(1);
    }
    match &opts.source {
        Source::Predictions(dir) => read_predictions(dir, unit, t),
        Source::Truth => Ok(t.uv_b.clone()),
        Source::Random { seed } => {
            let frames = FrameTable::read(&opts.dataset, &unit.scene)?;
            let mut sizes = BTreeMap::new();
            let k = t.keypoints;
            let base = seed ^ donkit_schemas::fnv1a(unit.scene.as_bytes());
            let mut pred = vec![0.0f32; t.pairs() * k * 2];
            for m in 0..t.pairs() {
                let fb = t.frame_b[m];
                let (w, h) = if let Some(&s) = sizes.get(&fb) {
                    s
                } else {
                    let s = data::read_size(&opts.dataset, frames.row(fb, &opts.dataset)?)?;
                    *sizes.entry(fb).or_insert(s)
                };
                for kk in 0..k {
                    let r = mix(base ^ mix(((m as u64) << 24) ^ kk as u64));
                    pred[(m * k + kk) * 2] = ((r & 0xffff_ffff) % u64::from(w)) as f32;
                    pred[(m * k + kk) * 2 + 1] = ((r >> 32) % u64::from(h)) as f32;
                }
            }
            Ok(pred)
        }
        Source::Descriptors(_) | Source::Patch(_) => {
            let frames = FrameTable::read(&opts.dataset, &unit.scene)?;
            predict_from_descriptors(opts, unit, t, &frames, bar)
        }
    }
}

/// Per-keypoint errors of `pred` against table `t` (valid entries, table order).
pub fn keypoint_errors(
    t: &MatchTable,
    pred: &[f32],
    round_truth: bool,
    path: &Path,
) -> Result<Vec<Vec<f64>>, EvalError> {
    let k = t.keypoints;
    (0..t.pairs())
        .map(|m| {
            (0..k)
                .filter(|&kk| t.valid[m * k + kk])
                .map(|kk| {
                    let i = (m * k + kk) * 2;
                    let (px, py) = (f64::from(pred[i]), f64::from(pred[i + 1]));
                    if !(px.is_finite() && py.is_finite()) {
                        return Err(EvalError::Predictions {
                            path: path.to_owned(),
                            reason: format!("pair {m}, keypoint {kk}: the prediction ({px}, {py}) is not finite"),
                        });
                    }
                    let (mut ub, mut vb) = (f64::from(t.uv_b[i]), f64::from(t.uv_b[i + 1]));
                    if round_truth {
                        (ub, vb) = (ub.round_ties_even(), vb.round_ties_even());
                    }
                    Ok((px - ub).hypot(py - vb))
                })
                .collect()
        })
        .collect()
}

/// Run the evaluation.
pub fn evaluate(opts: &EvalOptions) -> Result<Evaluation, EvalError> {
    opts.bins.validate()?;
    let Units { list, role, skipped } = units(opts)?;
    let bar = if opts.progress {
        let mut work = 0;
        for unit in &list {
            work += work_of(&opts.source, &data::read_table(&unit.table)?);
        }
        let what = if matches!(opts.source, Source::Descriptors(_) | Source::Patch(_)) { "B frames" } else { "tables" };
        Bar::new(true, work, what)
    } else {
        Bar::new(false, 0, "")
    };
    let mut errors_px = Vec::new();
    let mut pairs = Vec::new();
    let mut scenes = Vec::new();
    let mut scene_summaries = Vec::new();
    for (si, unit) in list.iter().enumerate() {
        let t = data::read_table(&unit.table)?;
        let pred = predictions(opts, unit, &t, &bar)?;
        let errs = keypoint_errors(&t, &pred, opts.round_truth, &unit.table)?;
        let start = errors_px.len();
        for (m, e) in errs.into_iter().enumerate() {
            let s = errors_px.len();
            errors_px.extend(e);
            pairs.push(PairRecord { scene: si, pair: m, motion: t.motion[m], errors: s..errors_px.len() });
        }
        scenes.push((unit.fold, unit.scene.clone()));
        let rel = unit.table.strip_prefix(&opts.dataset).unwrap_or(&unit.table);
        scene_summaries.push(SceneSummary {
            scene: unit.scene.clone(),
            fold: unit.fold,
            table: rel.to_string_lossy().into_owned(),
            pairs: t.pairs(),
            summary: Summary::of(&errors_px[start..]),
        });
    }
    bar.pb.finish_and_clear();
    let mut sorted = errors_px.clone();
    sorted.sort_unstable_by(f64::total_cmp);
    let mut fold_ids: Vec<u32> = scenes.iter().filter_map(|s| s.0).collect();
    fold_ids.dedup();
    let folds = fold_ids
        .iter()
        .map(|&f| {
            let idx: Vec<usize> = (0..scenes.len()).filter(|&i| scenes[i].0 == Some(f)).collect();
            let e: Vec<f64> = pairs
                .iter()
                .filter(|p| idx.contains(&p.scene))
                .flat_map(|p| errors_px[p.errors.clone()].to_vec())
                .collect();
            FoldSummary {
                fold: f,
                scenes: idx.iter().map(|&i| scenes[i].1.clone()).collect(),
                pairs: pairs.iter().filter(|p| idx.contains(&p.scene)).count(),
                summary: Summary::of(&e),
            }
        })
        .collect();
    let motion = Motion::ALL
        .iter()
        .map(|&mo| {
            let edges = opts.bins.edges(mo);
            let mut per_bin: Vec<(usize, Vec<f64>)> = vec![(0, Vec::new()); edges.len() - 1];
            let mut outside = 0;
            for p in &pairs {
                match opts.bins.bin_of(mo, mo.value(p.motion)) {
                    Some(b) => {
                        per_bin[b].0 += 1;
                        per_bin[b].1.extend_from_slice(&errors_px[p.errors.clone()]);
                    }
                    None => outside += 1,
                }
            }
            MotionSummary {
                motion: mo,
                bins: per_bin
                    .into_iter()
                    .enumerate()
                    .map(|(i, (n, e))| BinSummary {
                        lo: edges[i],
                        hi: edges[i + 1],
                        pairs: n,
                        summary: Summary::of(&e),
                    })
                    .collect(),
                outside_pairs: outside,
            }
        })
        .collect();
    let report = Report {
        source: opts.source.describe(),
        role,
        set: match opts.selection {
            Selection::Set(s) => Some(s.name()),
            _ => None,
        },
        skipped,
        round_truth: opts.round_truth,
        pairs: pairs.len(),
        overall: Summary::of_sorted(&sorted),
        pck_curve: metrics::pck_curve(&sorted, metrics::AUC_MAX_PX),
        folds,
        scenes: scene_summaries,
        motion,
    };
    Ok(Evaluation { report, errors_px, pairs, scenes })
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

/// The per-pair median error, px (NaN for a pair without valid keypoints).
fn pair_median(e: &[f64]) -> f64 {
    let mut s = e.to_vec();
    s.sort_unstable_by(f64::total_cmp);
    metrics::quantile_sorted(&s, 0.5)
}

/// Write the plots into `dir`: `pck.png` (PCK@1…100, overall and per fold),
/// `error_hist.png` (errors in 1-px bins up to 100 px), and
/// `error_vs_{twist,tilt,zoom}.png` (per-pair median error against the
/// motion, with the per-bin median). Returns the files written.
pub fn write_plots(ev: &Evaluation, dir: &Path) -> Result<Vec<PathBuf>, EvalError> {
    let (w, h) = (720, 480);
    let mut written = Vec::new();
    let mut save = |img: image::RgbImage, name: &str| -> Result<(), EvalError> {
        let p = dir.join(name);
        plot::write_png(&img, &p)?;
        written.push(p);
        Ok(())
    };
    // PCK curve.
    let curve = |c: &[f64]| c.iter().enumerate().map(|(i, &y)| ((i + 1) as f64, y)).collect::<Vec<_>>();
    let mut series = vec![Series {
        label: "ALL".into(),
        color: PALETTE[0],
        points: curve(&ev.report.pck_curve),
        style: Style::Line,
    }];
    if ev.report.folds.len() > 1 {
        for (i, f) in ev.report.folds.iter().enumerate() {
            let idx: Vec<usize> = (0..ev.scenes.len()).filter(|&s| ev.scenes[s].0 == Some(f.fold)).collect();
            let mut e: Vec<f64> = ev
                .pairs
                .iter()
                .filter(|p| idx.contains(&p.scene))
                .flat_map(|p| ev.errors_px[p.errors.clone()].to_vec())
                .collect();
            e.sort_unstable_by(f64::total_cmp);
            let c = metrics::pck_curve(&e, metrics::AUC_MAX_PX);
            series.push(Series {
                label: format!("FOLD {}", f.fold),
                color: PALETTE[1 + i % 7],
                points: curve(&c),
                style: Style::Line,
            });
        }
    }
    let auc = ev.report.overall.auc.map_or("-".into(), |a| format!("{a:.3}"));
    save(
        plot::render(
            &Chart {
                title: format!("PCK CURVE, AUC {auc}"),
                x_label: "THRESHOLD K PX".into(),
                y_label: "PCK@K".into(),
                x_range: (0.0, 100.0),
                y_range: (0.0, 1.0),
                series,
                legend_bottom: true,
            },
            w,
            h,
        ),
        "pck.png",
    )?;
    // Error histogram, 1-px bins.
    let n = ev.errors_px.len().max(1) as f64;
    let mut counts = [0usize; 100];
    let mut over = 0usize;
    for &e in &ev.errors_px {
        match e.floor() as usize {
            b if b < 100 => counts[b] += 1,
            _ => over += 1,
        }
    }
    let ymax = counts.iter().map(|&c| c as f64 / n).fold(0.0, f64::max).max(1e-3) * 1.1;
    save(
        plot::render(
            &Chart {
                title: format!("ERROR HISTOGRAM, {:.1}% AT 100 PX OR MORE", over as f64 / n * 100.0),
                x_label: "ERROR PX".into(),
                y_label: "FRACTION".into(),
                x_range: (0.0, 100.0),
                y_range: (0.0, ymax),
                series: vec![Series {
                    label: String::new(),
                    color: PALETTE[0],
                    points: counts.iter().enumerate().map(|(i, &c)| (i as f64 + 0.5, c as f64 / n)).collect(),
                    style: Style::Bars { width: 0.9 },
                }],
                legend_bottom: false,
            },
            w,
            h,
        ),
        "error_hist.png",
    )?;
    // Error against each motion.
    let medians: Vec<f64> = ev.pairs.iter().map(|p| pair_median(&ev.errors_px[p.errors.clone()])).collect();
    let mut finite_med: Vec<f64> = medians.iter().copied().filter(|x| x.is_finite()).collect();
    finite_med.sort_unstable_by(f64::total_cmp);
    let ytop = (metrics::quantile_sorted(&finite_med, 0.98) * 1.2).max(5.0);
    for (mi, m) in Motion::ALL.iter().enumerate() {
        let xs: Vec<f64> = ev.pairs.iter().map(|p| m.value(p.motion)).collect();
        let (lo, hi) = xs
            .iter()
            .filter(|x| x.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &x| (a.min(x), b.max(x)));
        let (lo, hi) = if lo.is_finite() && hi > lo { (lo, hi) } else { (lo.min(0.0), lo.max(0.0) + 1.0) };
        let pad = (hi - lo) * 0.05;
        let summary = &ev.report.motion[mi];
        let binned: Vec<(f64, f64)> = summary
            .bins
            .iter()
            .filter(|b| b.pairs > 0)
            .filter_map(|b| {
                let top = b.hi.min(hi);
                let bot = b.lo.max(lo);
                b.summary.median_px.map(|med| (f64::midpoint(bot, top), med))
            })
            .collect();
        save(
            plot::render(
                &Chart {
                    title: format!("MEDIAN ERROR PER PAIR VS {}", m.name().to_uppercase()),
                    x_label: m.label().into(),
                    y_label: "ERROR PX".into(),
                    x_range: (lo - pad, hi + pad),
                    y_range: (0.0, ytop),
                    series: vec![
                        Series {
                            label: "PAIR".into(),
                            color: PALETTE[5],
                            points: xs.iter().copied().zip(medians.iter().copied()).collect(),
                            style: Style::Points,
                        },
                        Series {
                            label: "BIN MEDIAN".into(),
                            color: PALETTE[1],
                            points: binned,
                            style: Style::LineMarkers,
                        },
                    ],
                    legend_bottom: false,
                },
                w,
                h,
            ),
            &format!("error_vs_{}.png", m.name()),
        )?;
    }
    Ok(written)
}

/// Write the patch-baseline descriptor images of every frame of `scene`
/// as `out/<key>.npy` (float32), for use as a [`Source::Descriptors`] directory.
pub fn write_patch_descriptors(
    dataset: &Path,
    scene: &str,
    settings: &baseline::PatchSettings,
    out: &Path,
) -> Result<usize, EvalError> {
    let frames = FrameTable::read(dataset, scene)?;
    std::fs::create_dir_all(out).map_err(|cause| DataError::Io { path: out.to_owned(), cause })?;
    let rows: Vec<&FrameRow> = frames.frames.iter().collect();
    rows.par_iter()
        .map(|row| {
            let d = baseline::patch_descriptors(&data::read_rgb(dataset, row)?, settings);
            let p = out.join(format!("{}.npy", row.key));
            std::fs::write(&p, d.to_npy()).map_err(|cause| EvalError::Data(DataError::Io { path: p, cause }))
        })
        .collect::<Result<Vec<()>, _>>()?;
    Ok(rows.len())
}

#[cfg(test)]
mod tests {
    use super::*;
    use data::MatchTable;

    /// A dataset with one scene of two 4×3 frames and a table of 2 pairs × 3 keypoints.
    fn tiny(dir: &Path) -> MatchTable {
        let t = MatchTable {
            frame_a: vec![0, 1],
            frame_b: vec![1, 0],
            keypoints: 3,
            uv_a: vec![0.0, 0.0, 1.0, 0.0, 3.0, 2.0, 0.0, 0.0, 1.0, 1.0, 2.0, 2.0],
            uv_b: vec![0.0, 0.0, 2.0, 0.0, 3.0, 2.0, 0.0, 0.0, 1.0, 1.0, 2.0, 2.0],
            z_a: vec![1.0; 6],
            z_b: vec![1.0; 6],
            valid: vec![true, true, false, true, true, true],
            motion: vec![[20.0, 3.0, 1.0], [-100.0, 25.0, 1.3]],
        };
        std::fs::create_dir_all(dir.join("matches")).unwrap();
        std::fs::create_dir_all(dir.join("frames")).unwrap();
        std::fs::write(dir.join("matches/s.npz"), t.to_npz()).unwrap();
        let row = |i: usize| donkit_format::frames::FrameRow {
            frame_index: i,
            key: format!("s-{i:06}"),
            shard: "shards/s-000000.tar".into(),
            hash: "0".repeat(64),
            stamp_ns: i as u64,
            source_file: "s.mcap".into(),
            log_time_ns: i as u64,
        };
        let frames = donkit_format::frames::FramesTable { scene: "s".into(), frames: vec![row(0), row(1)] };
        std::fs::write(dir.join("frames/s.json"), frames.to_json()).unwrap();
        t
    }

    /// The progress bar's work: each distinct B frame once for descriptor
    /// sources, one per table otherwise; and a run with the bar
    /// on gives the same figures as without.
    #[test]
    fn progress_counts_frames_and_changes_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let mut t = tiny(dir.path());
        t.frame_a = vec![0, 0, 1, 2];
        t.frame_b = vec![1, 1, 1, 0];
        let patch = Source::Patch(baseline::PatchSettings::default());
        assert_eq!(work_of(&patch, &t), 2);
        assert_eq!(work_of(&Source::Descriptors(dir.path().into()), &t), 2);
        assert_eq!(work_of(&Source::Truth, &t), 1);
        let t = tiny(dir.path());
        let mut opts = EvalOptions::new(dir.path(), Source::Truth);
        opts.selection = Selection::Scenes(vec!["s".into()]);
        let quiet = evaluate(&opts).unwrap();
        opts.progress = true;
        let shown = evaluate(&opts).unwrap();
        assert_eq!(quiet.errors_px, shown.errors_px);
        assert_eq!(shown.pairs.len(), t.pairs());
    }

    #[test]
    fn known_predictions_give_known_figures() {
        let dir = tempfile::tempdir().unwrap();
        let t = tiny(dir.path());
        // Errors of the 6 entries (5 valid): 3, 0, (not valid), 5, 0, 1.
        let mut pred = t.uv_b.clone();
        pred[0] = 3.0; // pair 0 kp 0: (3, 0) vs (0, 0) → 3
        pred[2 * 2] = f32::NAN; // pair 0 kp 2 is not valid: NaN is allowed there
        pred[6] = 3.0; // pair 1 kp 0: (3, 4) vs (0, 0) → 5
        pred[7] = 4.0;
        pred[10] = 2.0; // pair 1 kp 2: (2, 3) vs (2, 2) → 1
        pred[11] = 3.0;
        // pair 0 kp 1: prediction (2, 0) = truth → 0; pair 1 kp 1 → 0.
        let pdir = dir.path().join("pred");
        std::fs::create_dir_all(&pdir).unwrap();
        std::fs::write(pdir.join("s.npy"), donkit_format::npy::Array::f32(&[2, 3, 2], &pred).to_npy()).unwrap();
        let ev = evaluate(&EvalOptions::new(dir.path(), Source::Predictions(pdir.clone()))).unwrap();
        let s = &ev.report.overall;
        // Sorted errors 0, 0, 1, 3, 5.
        assert_eq!(s.count, 5);
        assert_eq!(s.mean_px, Some(1.8));
        assert_eq!(s.median_px, Some(1.0));
        assert_eq!(s.q75_px, Some(3.0));
        assert!((s.q90_px.unwrap() - 4.2).abs() < 1e-12); // h = 3.6 → 3 + 0.6·2
        assert_eq!(s.pck_at(3), Some(0.6));
        assert_eq!(s.pck_at(5), Some(0.8));
        assert_eq!(s.pck_at(10), Some(1.0));
        // AUC: PCK@1 = 2/5, PCK@2..3 = 3/5, PCK@4..5 = 4/5, PCK@6..100 = 1.
        let want = (0.4 + 2.0 * 0.6 + 2.0 * 0.8 + 95.0) / 100.0;
        assert!((s.auc.unwrap() - want).abs() < 1e-12);
        // Motion bins: pair 0 |twist| 20 → [15, 30); pair 1 |twist| 100 → [90, 135).
        let tw = &ev.report.motion[0];
        assert_eq!(tw.bins[1].pairs, 1);
        assert_eq!(tw.bins[1].summary.count, 2);
        assert_eq!(tw.bins[4].summary.mean_px, Some(2.0));
        // The table prints and names the figures.
        let table = ev.report.table();
        assert!(table.contains("all") && table.contains("1.80"), "{table}");
        // A prediction file of the wrong shape is an error naming it.
        std::fs::write(pdir.join("s.npy"), donkit_format::npy::Array::f32(&[2, 2, 2], &[0.0; 8]).to_npy()).unwrap();
        let e = evaluate(&EvalOptions::new(dir.path(), Source::Predictions(pdir))).unwrap_err().to_string();
        assert!(e.contains("s.npy") && e.contains("[2, 3, 2]"), "{e}");
    }

    #[test]
    fn rounding_the_truth_and_descriptor_predictions() {
        let dir = tempfile::tempdir().unwrap();
        let mut t = tiny(dir.path());
        t.uv_b[2] = 2.4; // pair 0 kp 1 → (2.4, 0)
        std::fs::write(dir.path().join("matches/s.npz"), t.to_npz()).unwrap();
        // Descriptor images: frame 0 and 1 with one-hot descriptors per pixel,
        // so the nearest pixel of a query is the pixel with the same one-hot index.
        let ddir = dir.path().join("desc");
        std::fs::create_dir_all(&ddir).unwrap();
        let (w, h) = (4usize, 3usize);
        for key in ["s-000000", "s-000001"] {
            let mut data = vec![0.0f32; w * h * w * h];
            for p in 0..w * h {
                data[p * w * h + p] = 1.0;
            }
            let img = DescImage { width: w, height: h, dim: w * h, data };
            std::fs::write(ddir.join(format!("{key}.npy")), img.to_npy()).unwrap();
        }
        let mut opts = EvalOptions::new(dir.path(), Source::Descriptors(ddir));
        let ev = evaluate(&opts).unwrap();
        // Predictions = uv_a; errors against uv_b: pair 0 kp 0: 0; kp 1: (1,0) vs (2.4,0) → 1.4; pair 1: 0, 0, 0.
        let mut e = ev.errors_px.clone();
        e.sort_unstable_by(f64::total_cmp);
        assert_eq!(e.len(), 5);
        assert!((e[4] - 1.4).abs() < 1e-6 && e[3] == 0.0, "{e:?}");
        opts.round_truth = true; // 2.4 → 2: error 1
        let ev = evaluate(&opts).unwrap();
        assert_eq!(ev.errors_px.iter().copied().fold(0.0, f64::max), 1.0);
    }

    #[test]
    fn folds_select_their_test_or_val_scenes() {
        let dir = tempfile::tempdir().unwrap();
        let t = tiny(dir.path());
        let fold = |fold: u32, val: Vec<String>, test: Vec<String>| donkit_format::folds::FoldEntry {
            fold,
            train: vec![],
            val,
            test,
            shards: donkit_format::folds::RoleFiles::default(),
            matches: donkit_format::folds::RoleFiles::default(),
            geometric: donkit_format::folds::RoleFiles::default(),
            geometric_aug: donkit_format::folds::RoleFiles::default(),
        };
        let folds = donkit_format::folds::FoldsDoc {
            k: 3,
            split: donkit_format::folds::SplitBy::Scenes,
            folds: vec![fold(0, vec!["s".into()], vec![]), fold(1, vec![], vec!["s".into()])],
            groups: vec![],
        };
        std::fs::write(dir.path().join("folds.json"), folds.to_json()).unwrap();
        let mut opts = EvalOptions::new(dir.path(), Source::Truth);
        let ev = evaluate(&opts).unwrap();
        assert_eq!(ev.report.folds.iter().map(|f| f.fold).collect::<Vec<_>>(), [1]);
        assert_eq!(ev.report.overall.median_px, Some(0.0));
        opts.selection = Selection::Folds { role: Role::Val, only: None };
        assert_eq!(evaluate(&opts).unwrap().report.folds[0].fold, 0);
        opts.selection = Selection::Folds { role: Role::Test, only: Some(vec![7]) };
        assert!(evaluate(&opts).unwrap_err().to_string().contains("no fold 7"));
        // A per-fold prediction file wins for its fold; other folds read the plain file.
        let pdir = dir.path().join("pred");
        std::fs::create_dir_all(pdir.join("fold1")).unwrap();
        let npy = |v: &[f32]| donkit_format::npy::Array::f32(&[2, 3, 2], v).to_npy();
        std::fs::write(pdir.join("s.npy"), npy(&t.uv_b)).unwrap();
        let shifted: Vec<f32> = t.uv_b.iter().enumerate().map(|(i, &x)| if i % 2 == 0 { x + 2.0 } else { x }).collect();
        std::fs::write(pdir.join("fold1/s.npy"), npy(&shifted)).unwrap();
        let mut o = EvalOptions::new(dir.path(), Source::Predictions(pdir));
        assert_eq!(evaluate(&o).unwrap().report.overall.mean_px, Some(2.0), "fold 1 reads fold1/s.npy");
        o.selection = Selection::Folds { role: Role::Val, only: None };
        assert_eq!(evaluate(&o).unwrap().report.overall.mean_px, Some(0.0), "fold 0 reads s.npy");
    }
}
