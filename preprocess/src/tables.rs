//! Per-scene tables of registered RGB-D sequences (geometry.md): geometric
//! training pairs (`geometric/<scene>.npz`), ground-truth match tables on
//! object pixels (`matches/<scene>.npz`, random pairs or the fixed-base
//! mode of the invariance recordings), and the support model that tells
//! object pixels without labels.
//!
//! Work is streamed in fixed batches of candidate pairs: each batch loads
//! only the depth images it needs through a caller's loader (bounded
//! memory for any scene length), computes its candidates in parallel, and
//! accepts them in candidate order, so the output does not depend on the
//! thread count. Every random draw comes from a generator keyed by
//! (seed, scene, purpose, candidate), never from scheduling.

#![allow(
    clippy::cast_precision_loss,
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    clippy::cast_possible_wrap,
    clippy::cast_lossless,
    reason = "pixel indices, frame indices (< 2^31) and coordinates convert within image and scene bounds"
)]

use crate::geometric::{b_from_a, fits_plane, project_visible, Depth, Tolerance, View, Visible};
use crate::support::{fit_support, Support, SupportSettings};
use donkit_schemas::calib::Intrinsics;
use donkit_schemas::geom::{dot, Pose};
use donkit_views::rng::PairRng;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::sync::Arc;

pub use donkit_format::manifest::TableCounts;
pub use donkit_format::settings::TableSettings;

/// Loads the depth of usable frames (by position in the frame list), in
/// the order asked; the caller decides where depth comes from (a scratch
/// file, memory, a test).
pub type DepthLoader<'a, E> = dyn FnMut(&[usize]) -> Result<Vec<Arc<Depth>>, E> + 'a;

/// A frame that can take part in the tables: its id, K and pose.
#[derive(Debug, Clone)]
pub struct GeoFrame {
    /// Frame index in the scene (the id in the shards).
    pub frame_index: usize,
    /// Intrinsics of its camera at its stamp.
    pub k: Intrinsics,
    /// Its camera pose at its stamp.
    pub world_from_camera: Pose,
}

/// Relative camera motion of a pair as the invariance study bins it:
/// (`twist_deg`, `tilt_deg`); `zoom` needs the keypoints.
#[must_use]
pub fn twist_tilt_deg(world_from_a: &Pose, world_from_b: &Pose) -> (f64, f64) {
    // R = R_aᵀ R_b as a quaternion.
    let q = world_from_a.rotation.conjugate() * world_from_b.rotation;
    let mut twist = 2.0 * q.z.atan2(q.w).to_degrees();
    while twist <= -180.0 {
        twist += 360.0;
    }
    while twist > 180.0 {
        twist -= 360.0;
    }
    let za = world_from_a.rotation.rotate([0.0, 0.0, 1.0]);
    let zb = world_from_b.rotation.rotate([0.0, 0.0, 1.0]);
    let tilt = dot(za, zb).clamp(-1.0, 1.0).acos().to_degrees();
    (twist, tilt)
}

fn moves_enough(a: &Pose, b: &Pose, s: &TableSettings) -> bool {
    let t =
        [a.translation[0] - b.translation[0], a.translation[1] - b.translation[1], a.translation[2] - b.translation[2]];
    let baseline = dot(t, t).sqrt();
    let rot = (a.rotation.conjugate() * b.rotation).angle_rad().to_degrees();
    baseline >= s.min_baseline_m || rot >= s.min_rotation_deg
}

fn key(seed: u64, scene: &str, purpose: &str, n: u64) -> PairRng {
    let mut h = blake3::Hasher::new();
    h.update(b"donkit-tables-v1");
    h.update(&seed.to_le_bytes());
    h.update(&(scene.len() as u64).to_le_bytes());
    h.update(scene.as_bytes());
    h.update(&(purpose.len() as u64).to_le_bytes());
    h.update(purpose.as_bytes());
    h.update(&n.to_le_bytes());
    PairRng::from_key(*h.finalize().as_bytes())
}

/// Draw pixels of a `w`×`h` image uniformly without replacement until
/// `want` pass `accept` (or the budget of draws runs out): a uniform random
/// subset of the accepted pixels.
fn sample_pixels(
    rng: &mut PairRng,
    w: u32,
    h: u32,
    want: usize,
    mut accept: impl FnMut(u32, u32) -> bool,
) -> Vec<(u32, u32)> {
    let n = u64::from(w) * u64::from(h);
    let mut seen = vec![0u64; n.div_ceil(64) as usize];
    let mut out = Vec::with_capacity(want);
    let (mut drawn, budget) = (0u64, 4 * n);
    let mut tries = 0u64;
    while out.len() < want && drawn < n && tries < budget {
        tries += 1;
        let i = rng.randint(0, n as i64) as u64;
        let (word, bit) = ((i / 64) as usize, i % 64);
        if seen[word] >> bit & 1 == 1 {
            continue;
        }
        seen[word] |= 1 << bit;
        drawn += 1;
        let (u, v) = ((i % u64::from(w)) as u32, (i / u64::from(w)) as u32);
        if accept(u, v) {
            out.push((u, v));
        }
    }
    out
}

/// Back-projected world points of up to `s.frames` evenly spaced frames,
/// every `stride_px`-th pixel, for the support fit.
fn support_points(frames: &[GeoFrame], depths: &[Arc<Depth>], stride: u32) -> Vec<[f64; 3]> {
    let mut pts = Vec::new();
    for (f, d) in frames.iter().zip(depths) {
        for v in (0..d.height).step_by(stride as usize) {
            for u in (0..d.width).step_by(stride as usize) {
                if let Some(z) = d.at(u, v) {
                    pts.push(f.world_from_camera.transform_point(f.k.back_project(f64::from(u), f64::from(v), z)));
                }
            }
        }
    }
    pts
}

/// Fit the scene's support model from a sample of its frames.
pub fn scene_support<E>(
    seed: u64,
    scene: &str,
    frames: &[GeoFrame],
    load: &mut DepthLoader<'_, E>,
    s: &SupportSettings,
) -> Result<Option<Support>, E> {
    if frames.is_empty() {
        return Ok(None);
    }
    let m = s.frames.clamp(1, frames.len());
    let pick: Vec<usize> = (0..m).map(|i| i * frames.len() / m).collect();
    let depths = load(&pick)?;
    let chosen: Vec<GeoFrame> = pick.iter().map(|&i| frames[i].clone()).collect();
    let pts = support_points(&chosen, &depths, s.stride_px.max(1));
    let c = chosen.iter().fold([0.0; 3], |a, f| {
        let t = f.world_from_camera.translation;
        [a[0] + t[0] / m as f64, a[1] + t[1] / m as f64, a[2] + t[2] / m as f64]
    });
    Ok(fit_support(&pts, s, c, &mut key(seed, scene, "support", 0)))
}

pub use donkit_format::tables::{GeometricTable, MatchTable};

/// A table and what making it did (for the manifest).
#[derive(Debug, Clone, Default)]
pub struct TableRun<T> {
    /// The table.
    pub table: T,
    /// What the run did.
    pub counts: TableCounts,
}

/// One accepted candidate: its rows.
struct Rows {
    a: usize,
    b: usize,
    uv_a: Vec<[f32; 2]>,
    uv_b: Vec<[f32; 2]>,
    z_a: Vec<f32>,
    z_b: Vec<f32>,
}

enum Outcome {
    Accepted(Rows),
    Motion,
    Overlap,
}

/// Load the depth of the frames a batch needs (each once).
fn load_batch<E>(
    need: impl Iterator<Item = usize>,
    load: &mut DepthLoader<'_, E>,
) -> Result<BTreeMap<usize, Arc<Depth>>, E> {
    let mut want: Vec<usize> = need.collect();
    want.sort_unstable();
    want.dedup();
    let depths = load(&want)?;
    Ok(want.into_iter().zip(depths).collect())
}

/// Fraction of A's depth pixels on a coarse grid that are visible in B.
fn overlap(a: &View<'_>, b: &View<'_>, rel: &Pose, tol: &Tolerance) -> f64 {
    let (w, h) = (a.depth.width, a.depth.height);
    let (mut with_depth, mut visible) = (0u32, 0u32);
    for gy in 0..15 {
        for gx in 0..20 {
            let (u, v) = ((2 * gx + 1) * w / 40, (2 * gy + 1) * h / 30);
            if a.depth.at(u, v).is_none() {
                continue;
            }
            with_depth += 1;
            if project_visible(a, b, rel, u, v, tol).is_some() {
                visible += 1;
            }
        }
    }
    if with_depth == 0 {
        0.0
    } else {
        f64::from(visible) / f64::from(with_depth)
    }
}

/// Run candidates in fixed batches until `want` are accepted.
fn run_candidates<E: Send>(
    want: usize,
    s: &TableSettings,
    mut draw: impl FnMut(u64) -> (usize, usize, PairRng),
    frames: &[GeoFrame],
    load: &mut DepthLoader<'_, E>,
    work: &(dyn Fn(&View<'_>, &View<'_>, &mut PairRng) -> Option<Rows> + Sync),
) -> Result<(Vec<Rows>, TableCounts), E> {
    let mut counts = TableCounts::default();
    // Distinct ordered pairs only: never more than n·(n − 1).
    let want = want.min(frames.len() * frames.len().saturating_sub(1));
    let mut out = Vec::with_capacity(want);
    let budget = (want * s.candidates_per_pair.max(1)) as u64;
    let mut c = 0u64;
    let batch = s.batch.max(1) as u64;
    let mut tried = std::collections::HashSet::new();
    while out.len() < want && c < budget && frames.len() >= 2 {
        let n = batch.min(budget - c);
        let mut cands: Vec<(usize, usize, PairRng)> = Vec::with_capacity(n as usize);
        for x in c..c + n {
            let cand = draw(x);
            if tried.insert((cand.0, cand.1)) {
                cands.push(cand);
            } else {
                counts.repeats += 1;
            }
        }
        c += n;
        let moving: Vec<bool> = cands
            .iter()
            .map(|(a, b, _)| moves_enough(&frames[*a].world_from_camera, &frames[*b].world_from_camera, s))
            .collect();
        let depths =
            load_batch(cands.iter().zip(&moving).filter(|(_, m)| **m).flat_map(|((a, b, _), _)| [*a, *b]), load)?;
        let outcomes: Vec<Outcome> = cands
            .into_par_iter()
            .zip(moving)
            .map(|((a, b, mut rng), m)| {
                if !m {
                    return Outcome::Motion;
                }
                let va = View { k: &frames[a].k, world_from_camera: frames[a].world_from_camera, depth: &depths[&a] };
                let vb = View { k: &frames[b].k, world_from_camera: frames[b].world_from_camera, depth: &depths[&b] };
                match work(&va, &vb, &mut rng) {
                    Some(mut r) => {
                        r.a = a;
                        r.b = b;
                        Outcome::Accepted(r)
                    }
                    None => Outcome::Overlap,
                }
            })
            .collect();
        for o in outcomes {
            counts.candidates += 1;
            match o {
                Outcome::Accepted(r) if out.len() < want => out.push(r),
                Outcome::Accepted(_) => {}
                Outcome::Motion => counts.too_little_motion += 1,
                Outcome::Overlap => counts.too_little_overlap += 1,
            }
        }
    }
    counts.pairs = out.len() as u64;
    counts.shortfall = (want - out.len()) as u64;
    counts.candidates += counts.repeats;
    Ok((out, counts))
}

fn draw_pair<'a>(
    n: usize,
    seed: u64,
    scene: &'a str,
    purpose: &str,
) -> impl FnMut(u64) -> (usize, usize, PairRng) + 'a {
    let purpose = purpose.to_owned();
    move |c| {
        let mut rng = key(seed, scene, &purpose, c);
        let a = rng.randint(0, n as i64) as usize;
        let mut b = rng.randint(0, n as i64 - 1) as usize;
        if b >= a {
            b += 1;
        }
        (a, b, rng)
    }
}

/// Geometric training pairs of a scene: pairs with enough motion and
/// overlap, `geometric_correspondences` per pair sampled uniformly among
/// A's pixels that pass every check.
pub fn geometric_pairs<E: Send>(
    seed: u64,
    scene: &str,
    frames: &[GeoFrame],
    load: &mut DepthLoader<'_, E>,
    s: &TableSettings,
) -> Result<TableRun<GeometricTable>, E> {
    let n = s.geometric_correspondences;
    let tol = s.tolerance;
    let work = |a: &View<'_>, b: &View<'_>, rng: &mut PairRng| -> Option<Rows> {
        let rel = b_from_a(a, b);
        if overlap(a, b, &rel, &tol) < s.min_overlap {
            return None;
        }
        let mut uv_b = Vec::with_capacity(n);
        let picked = sample_pixels(rng, a.depth.width, a.depth.height, n, |u, v| {
            if let Some(Visible { u: ub, v: vb, .. }) = project_visible(a, b, &rel, u, v, &tol) {
                uv_b.push([ub as f32, vb as f32]);
                true
            } else {
                false
            }
        });
        Some(Rows {
            a: 0,
            b: 0,
            uv_a: picked.iter().map(|&(u, v)| [u as f32, v as f32]).collect(),
            uv_b,
            z_a: Vec::new(),
            z_b: Vec::new(),
        })
    };
    let (rows, counts) =
        run_candidates(s.geometric_pairs, s, draw_pair(frames.len(), seed, scene, "geometric"), frames, load, &work)?;
    let mut t = GeometricTable { correspondences: n, ..GeometricTable::default() };
    for r in rows {
        t.frame_a.push(frames[r.a].frame_index as i32);
        t.frame_b.push(frames[r.b].frame_index as i32);
        t.count.push(r.uv_a.len() as i32);
        for j in 0..n {
            let (pa, pb) = r.uv_a.get(j).zip(r.uv_b.get(j)).map_or(([f32::NAN; 2], [f32::NAN; 2]), |(a, b)| (*a, *b));
            t.uv_a.extend(pa);
            t.uv_b.extend(pb);
        }
    }
    Ok(TableRun { table: t, counts })
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

fn push_pair(t: &mut MatchTable, fa: &GeoFrame, fb: &GeoFrame, r: &Rows, valid: &[bool]) {
    t.frame_a.push(fa.frame_index as i32);
    t.frame_b.push(fb.frame_index as i32);
    for (j, &ok) in valid.iter().enumerate().take(t.keypoints) {
        t.uv_a.extend(r.uv_a[j]);
        t.uv_b.extend(r.uv_b[j]);
        t.z_a.push(r.z_a[j]);
        t.z_b.push(r.z_b[j]);
        t.valid.push(ok);
    }
    let (twist, tilt) = twist_tilt_deg(&fa.world_from_camera, &fb.world_from_camera);
    let zoom =
        median((0..t.keypoints).filter(|&j| valid[j]).map(|j| f64::from(r.z_a[j]) / f64::from(r.z_b[j])).collect());
    t.motion.push([twist, tilt, zoom]);
}

/// The match table of a scene: `match_pairs` pairs (A ≠ B, enough motion),
/// `match_keypoints` keypoints each, uniformly among A's object pixels
/// visible in B.
pub fn match_table<E: Send>(
    seed: u64,
    scene: &str,
    frames: &[GeoFrame],
    support: &Support,
    load: &mut DepthLoader<'_, E>,
    s: &TableSettings,
) -> Result<TableRun<MatchTable>, E> {
    let k = s.match_keypoints;
    let tol = s.tolerance;
    let work = |a: &View<'_>, b: &View<'_>, rng: &mut PairRng| -> Option<Rows> {
        let rel = b_from_a(a, b);
        let (mut uv_b, mut z_a, mut z_b) = (Vec::with_capacity(k), Vec::with_capacity(k), Vec::with_capacity(k));
        let picked = sample_pixels(rng, a.depth.width, a.depth.height, k, |u, v| {
            let Some(z) = a.depth.at(u, v) else { return false };
            let p = a.world_from_camera.transform_point(a.k.back_project(f64::from(u), f64::from(v), z));
            if !support.is_object(p) {
                return false;
            }
            if let Some(Visible { u: ub, v: vb, z_a_m, z_b_m }) = project_visible(a, b, &rel, u, v, &tol) {
                uv_b.push([ub as f32, vb as f32]);
                z_a.push(z_a_m as f32);
                z_b.push(z_b_m as f32);
                true
            } else {
                false
            }
        });
        (picked.len() == k).then(|| Rows {
            a: 0,
            b: 0,
            uv_a: picked.iter().map(|&(u, v)| [u as f32, v as f32]).collect(),
            uv_b,
            z_a,
            z_b,
        })
    };
    let (rows, counts) =
        run_candidates(s.match_pairs, s, draw_pair(frames.len(), seed, scene, "matches"), frames, load, &work)?;
    let mut t = MatchTable { keypoints: k, ..MatchTable::default() };
    let valid = vec![true; k];
    for r in &rows {
        push_pair(&mut t, &frames[r.a], &frames[r.b], r, &valid);
    }
    Ok(TableRun { table: t, counts })
}

/// The fixed-base table of an invariance recording: A = usable frame
/// `fixed_base_frame`, B = every other usable frame in order, the same
/// `fixed_base_keypoints` object keypoints of A for every B, with `valid`
/// false where a keypoint is not visible in that B.
pub fn fixed_base_table<E: Send>(
    seed: u64,
    scene: &str,
    frames: &[GeoFrame],
    support: &Support,
    load: &mut DepthLoader<'_, E>,
    s: &TableSettings,
) -> Result<TableRun<MatchTable>, E> {
    let k = s.fixed_base_keypoints;
    let mut t = MatchTable { keypoints: k, ..MatchTable::default() };
    let mut counts = TableCounts::default();
    let ai = s.fixed_base_frame;
    if ai >= frames.len() {
        counts.shortfall = frames.len().saturating_sub(1) as u64;
        return Ok(TableRun { table: t, counts });
    }
    let da = load(&[ai])?.pop().expect("one depth image");
    let fa = &frames[ai];
    let va = View { k: &fa.k, world_from_camera: fa.world_from_camera, depth: &da };
    let mut rng = key(seed, scene, "fixed-base", 0);
    let keypoints = sample_pixels(&mut rng, da.width, da.height, k, |u, v| {
        let Some(z) = da.at(u, v) else { return false };
        let p = fa.world_from_camera.transform_point(fa.k.back_project(f64::from(u), f64::from(v), z));
        support.is_object(p) && fits_plane(&da, u, v, &s.tolerance)
    });
    if keypoints.len() < k {
        // Not enough object pixels in A: an empty table, reported.
        counts.shortfall = frames.len().saturating_sub(1) as u64;
        return Ok(TableRun { table: t, counts });
    }
    let others: Vec<usize> = (0..frames.len()).filter(|&i| i != ai).collect();
    for chunk in others.chunks(s.batch.max(1)) {
        let depths = load_batch(chunk.iter().copied(), load)?;
        let rows: Vec<(Rows, Vec<bool>)> = chunk
            .par_iter()
            .map(|&bi| {
                let fb = &frames[bi];
                let vb = View { k: &fb.k, world_from_camera: fb.world_from_camera, depth: &depths[&bi] };
                let rel = b_from_a(&va, &vb);
                let mut r = Rows { a: ai, b: bi, uv_a: Vec::new(), uv_b: Vec::new(), z_a: Vec::new(), z_b: Vec::new() };
                let mut valid = Vec::with_capacity(k);
                for &(u, v) in &keypoints {
                    r.uv_a.push([u as f32, v as f32]);
                    r.z_a.push(da.at(u, v).map_or(f32::NAN, |z| z as f32));
                    if let Some(Visible { u: ub, v: vb, z_b_m, .. }) =
                        project_visible(&va, &vb, &rel, u, v, &s.tolerance)
                    {
                        r.uv_b.push([ub as f32, vb as f32]);
                        r.z_b.push(z_b_m as f32);
                        valid.push(true);
                    } else {
                        r.uv_b.push([f32::NAN; 2]);
                        r.z_b.push(f32::NAN);
                        valid.push(false);
                    }
                }
                (r, valid)
            })
            .collect();
        for (r, valid) in rows {
            counts.candidates += 1;
            push_pair(&mut t, fa, &frames[r.b], &r, &valid);
        }
    }
    counts.pairs = t.frame_a.len() as u64;
    Ok(TableRun { table: t, counts })
}

#[cfg(test)]
mod tests {
    use super::*;
    use donkit_schemas::geom::Quat;

    #[test]
    fn twist_and_tilt_follow_the_definitions() {
        let a = Pose::look_at([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        // B = A rotated 30° about its own optical axis: twist 30, tilt 0.
        let b = Pose::new(a.rotation * Quat::from_axis_angle([0.0, 0.0, 1.0], 30f64.to_radians()), a.translation);
        let (tw, ti) = twist_tilt_deg(&a, &b);
        assert!((tw - 30.0).abs() < 1e-9 && ti.abs() < 1e-6, "{tw} {ti}");
        let (tw, _) = twist_tilt_deg(&b, &a);
        assert!((tw + 30.0).abs() < 1e-9);
        // B tilted 20° about its x axis: tilt 20, twist 0.
        let c = Pose::new(a.rotation * Quat::from_axis_angle([1.0, 0.0, 0.0], 20f64.to_radians()), a.translation);
        let (tw, ti) = twist_tilt_deg(&a, &c);
        assert!(tw.abs() < 1e-9 && (ti - 20.0).abs() < 1e-9, "{tw} {ti}");
        // 190° of twist wraps to −170.
        let d = Pose::new(a.rotation * Quat::from_axis_angle([0.0, 0.0, 1.0], 190f64.to_radians()), a.translation);
        assert!((twist_tilt_deg(&a, &d).0 + 170.0).abs() < 1e-9);
    }

    #[test]
    fn pixel_sampling_is_uniform_without_replacement() {
        let mut rng = PairRng::from_key([9; 32]);
        // Accept the left half: 200 distinct pixels, all in the left half, spread over it.
        let p = sample_pixels(&mut rng, 40, 30, 200, |u, _| u < 20);
        assert_eq!(p.len(), 200);
        let set: std::collections::HashSet<_> = p.iter().collect();
        assert_eq!(set.len(), 200);
        assert!(p.iter().all(|&(u, _)| u < 20));
        let mean_u = p.iter().map(|&(u, _)| f64::from(u)).sum::<f64>() / 200.0;
        assert!((mean_u - 9.5).abs() < 1.2, "{mean_u}");
        // Fewer acceptable pixels than wanted: all of them, then stop.
        let q = sample_pixels(&mut rng, 40, 30, 200, |u, v| u == 3 && v < 10);
        assert_eq!(q.len(), 10);
    }

    #[test]
    fn median_of_even_and_odd() {
        assert!((median(vec![3.0, 1.0, 2.0]) - 2.0).abs() < 1e-12);
        assert!((median(vec![4.0, 1.0, 2.0, 3.0]) - 2.5).abs() < 1e-12);
        assert!(median(Vec::new()).is_nan());
    }
}
