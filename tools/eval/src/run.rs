//! The run: the selected tables, their predictions and per-keypoint
//! errors, and the figures of the [`Report`] over them (overall, per fold,
//! per scene, per motion bin).

use crate::data::{self, MatchTable};
use crate::error::EvalError;
use crate::metrics::{self, Motion, Summary};
use crate::options::{EvalOptions, Selection, Source};
use crate::predict::predictions;
use crate::progress::{work_of, NoProgress, Progress};
use crate::report::{BinSummary, Evaluation, FoldSummary, MotionSummary, PairRecord, Report, SceneSummary};
use crate::units::{units, Units};
use std::path::Path;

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
    run(opts, None)
}

/// Run the evaluation, reporting its work to `progress` (see [`Progress`]).
pub fn evaluate_with(opts: &EvalOptions, progress: &dyn Progress) -> Result<Evaluation, EvalError> {
    run(opts, Some(progress))
}

/// The evaluation; the work is counted (each table read once more) only
/// when there is a `progress` to report it to.
fn run(opts: &EvalOptions, progress: Option<&dyn Progress>) -> Result<Evaluation, EvalError> {
    opts.bins.validate()?;
    let Units { list, role, skipped } = units(opts)?;
    let progress = if let Some(progress) = progress {
        let mut work = 0;
        for unit in &list {
            work += work_of(&opts.source, &data::read_table(&unit.table)?);
        }
        let what = if matches!(opts.source, Source::Descriptors(_) | Source::Patch(_)) { "B frames" } else { "tables" };
        progress.start(work, what);
        progress
    } else {
        &NoProgress
    };
    let mut errors_px = Vec::new();
    let mut pairs = Vec::new();
    let mut scenes = Vec::new();
    let mut scene_summaries = Vec::new();
    for (si, unit) in list.iter().enumerate() {
        let t = data::read_table(&unit.table)?;
        let pred = predictions(opts, unit, &t, progress)?;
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
    progress.finish();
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::baseline;
    use crate::desc::DescImage;
    use crate::options::Role;
    use std::sync::atomic::{AtomicU64, Ordering};
    use std::sync::Mutex;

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

    /// What a run reports: every start's length and kind, the sum of the
    /// steps, and the number of finishes.
    #[derive(Default)]
    struct Recorder {
        starts: Mutex<Vec<(u64, &'static str)>>,
        steps: AtomicU64,
        finishes: AtomicU64,
    }

    impl Progress for Recorder {
        fn start(&self, len: u64, what: &'static str) {
            self.starts.lock().unwrap().push((len, what));
        }

        fn step(&self, n: u64) {
            self.steps.fetch_add(n, Ordering::Relaxed);
        }

        fn finish(&self) {
            self.finishes.fetch_add(1, Ordering::Relaxed);
        }
    }

    impl Recorder {
        /// (starts, sum of the steps, finishes).
        fn seen(&self) -> (Vec<(u64, &'static str)>, u64, u64) {
            let starts = self.starts.lock().unwrap().clone();
            (starts, self.steps.load(Ordering::Relaxed), self.finishes.load(Ordering::Relaxed))
        }
    }

    /// The progress's work: each distinct B frame once for descriptor
    /// sources, one per table otherwise; the steps add up to it; and a run
    /// reporting its progress gives the same figures as without.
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
        let seen = Recorder::default();
        let shown = evaluate_with(&opts, &seen).unwrap();
        assert_eq!(quiet.errors_px, shown.errors_px);
        assert_eq!(shown.pairs.len(), t.pairs());
        assert_eq!(seen.seen(), (vec![(1, "tables")], 1, 1));
        // Descriptor images (one-hot per pixel): the table's 2 distinct B frames.
        let ddir = dir.path().join("desc");
        std::fs::create_dir_all(&ddir).unwrap();
        for key in ["s-000000", "s-000001"] {
            let mut data = vec![0.0f32; 12 * 12];
            for p in 0..12 {
                data[p * 12 + p] = 1.0;
            }
            let img = DescImage { width: 4, height: 3, dim: 12, data };
            std::fs::write(ddir.join(format!("{key}.npy")), img.to_npy()).unwrap();
        }
        opts.source = Source::Descriptors(ddir);
        let quiet = evaluate(&opts).unwrap();
        let seen = Recorder::default();
        let shown = evaluate_with(&opts, &seen).unwrap();
        assert_eq!(quiet.errors_px, shown.errors_px);
        assert_eq!(seen.seen(), (vec![(2, "B frames")], 2, 1));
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
