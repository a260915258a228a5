//! The predicted locations of a table under each [`Source`]: read from
//! prediction files, found by the exact nearest-descriptor search in
//! descriptor images (files, or the patch baseline computed from the
//! frames), random pixels of B, or the ground truth; and the patch
//! baseline's descriptor images written out as a descriptor source.

use crate::baseline;
use crate::data::{self, DataError, FrameRow, FrameTable, MatchTable};
use crate::desc::{self, DescImage};
use crate::error::EvalError;
use crate::options::{EvalOptions, Source};
use crate::progress::Progress;
use crate::units::Unit;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;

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
    progress: &dyn Progress,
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
        progress.step(groups.len() as u64);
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

pub(crate) fn predictions(
    opts: &EvalOptions,
    unit: &Unit,
    t: &MatchTable,
    progress: &dyn Progress,
) -> Result<Vec<f32>, EvalError> {
    if !matches!(opts.source, Source::Descriptors(_) | Source::Patch(_)) {
        progress.step(1);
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
            predict_from_descriptors(opts, unit, t, &frames, progress)
        }
    }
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
