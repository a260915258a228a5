//! The time offset between a camera's stamps and the robot's transforms,
//! measured from the data. Each frame pair's motion is measured from its
//! depth alone (`super::motion`, ICP); the offset is the one that makes the
//! transforms' motion of the pairs, looked up at the stamps corrected by
//! it, agree best with the measured motions (the mean squared distance in
//! B's image between A's points carried by either). A common offset moves
//! both frames of a pair along the path, so it shows only where the
//! camera's velocity differs between the two frames: the pairs used are
//! those where it shows most. A grid over the searched range, a parabola
//! through the best and its neighbours, and a jackknife over groups of
//! pairs for the uncertainty.

#![allow(
    clippy::cast_precision_loss,
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    clippy::cast_possible_wrap,
    reason = "pixel indices, sample counts and millisecond grids convert between integers and floats within range"
)]

use super::motion::align;
use crate::geometric::Depth;
use donkit_schemas::calib::Intrinsics;
use donkit_schemas::geom::Pose;
use std::sync::Arc;

/// One frame the check uses.
#[derive(Debug, Clone)]
pub struct OffsetFrame {
    /// The image's stamp (the camera's clock), ns.
    pub stamp_ns: u64,
    /// Its intrinsics.
    pub k: Intrinsics,
    /// Its depth in the colour camera.
    pub depth: Arc<Depth>,
}

/// The measured offset.
#[derive(Debug, Clone, PartialEq)]
pub struct OffsetEstimate {
    /// Camera stamp minus the robot's time of the same instant, ms: the
    /// image stamped t shows the instant t − offset on the transforms' clock.
    pub offset_ms: f64,
    /// Its standard uncertainty, ms (jackknife over groups of pairs).
    pub sigma_ms: f64,
    /// The cost over the searched range: (offset ms, mean truncated cost).
    pub curve: Vec<(f64, f64)>,
    /// Frame pairs used.
    pub pairs: usize,
    /// Points per evaluation.
    pub points: usize,
    /// How far (px) the pairs' points move in B per ms of offset (median
    /// over the pairs used): below about 0.01 px/ms the offset is poorly observed.
    pub sensitivity_px_per_ms: f64,
}

/// The settings of the search.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OffsetSearch {
    /// Half the searched range, ms.
    pub range_ms: f64,
    /// The coarse grid's step, ms.
    pub step_ms: f64,
    /// Points sampled per frame.
    pub points_per_frame: usize,
    /// Pairs used at most.
    pub max_pairs: usize,
}

impl Default for OffsetSearch {
    fn default() -> Self {
        Self { range_ms: 150.0, step_ms: 2.0, points_per_frame: 1500, max_pairs: 48 }
    }
}

/// One pair: A's points (A's camera frame), the measured motion, and
/// where it puts the points in B (px).
#[derive(Debug, Clone)]
pub struct PairPoints {
    /// Frame A (index into the frames).
    pub a: usize,
    /// Frame B.
    pub b: usize,
    /// A's points, in A's camera frame.
    pub points: Vec<[f64; 3]>,
    /// Where the measured motion puts them in B, px.
    pub seen: Vec<[f64; 2]>,
    /// The measured motion, `b_from_a`.
    pub b_from_a: Pose,
}

/// The pairs of a scene with their measured motions.
#[derive(Debug, Clone)]
pub struct MeasuredPairs {
    /// The pairs, most sensitive to the offset first.
    pub pairs: Vec<PairPoints>,
    /// The median sensitivity of the pairs, px per ms.
    pub sensitivity_px_per_ms: f64,
}

/// The robot time of an image stamped `stamp_ns` under an offset of `offset_ms`.
pub(super) fn ns_at(stamp_ns: u64, offset_ms: f64) -> u64 {
    let t = stamp_ns as f64 - offset_ms * 1e6;
    t.max(0.0).round() as u64
}

/// Mean squared distance (px²) in B between A's points carried by the
/// transforms' motion at `offset_ms` and by the measured motion, over the
/// pairs `use_pair` selects.
fn cost(
    frames: &[OffsetFrame],
    pairs: &[PairPoints],
    use_pair: &dyn Fn(usize) -> bool,
    pose_at: &mut dyn FnMut(usize, u64) -> Option<Pose>,
    offset_ms: f64,
    stride: usize,
) -> f64 {
    let (mut sum, mut n) = (0.0, 0usize);
    for (i, p) in pairs.iter().enumerate() {
        if !use_pair(i) {
            continue;
        }
        let (Some(wa), Some(wb)) = (
            pose_at(p.a, ns_at(frames[p.a].stamp_ns, offset_ms)),
            pose_at(p.b, ns_at(frames[p.b].stamp_ns, offset_ms)),
        ) else {
            continue;
        };
        let tf = wb.inverse() * wa;
        let k = &frames[p.b].k;
        for (x, seen) in p.points.iter().zip(&p.seen).step_by(stride) {
            if let Some(uv) = k.project(tf.transform_point(*x)) {
                sum += (uv[0] - seen[0]).powi(2) + (uv[1] - seen[1]).powi(2);
                n += 1;
            }
        }
    }
    if n == 0 {
        f64::INFINITY
    } else {
        sum / n as f64
    }
}

/// The minimum of `f` over `[lo, hi]` on a grid of `step`, then a parabola
/// through the best and its neighbours.
fn minimise(f: &mut dyn FnMut(f64) -> f64, lo: f64, hi: f64, step: f64) -> (f64, Vec<(f64, f64)>) {
    let n = ((hi - lo) / step).round() as usize;
    let curve: Vec<(f64, f64)> = (0..=n).map(|i| lo + i as f64 * step).map(|x| (x, f(x))).collect();
    let best = (0..curve.len()).min_by(|&i, &j| curve[i].1.total_cmp(&curve[j].1)).unwrap_or(0);
    let x = if best > 0 && best + 1 < curve.len() {
        let (c0, c1, c2) = (curve[best - 1].1, curve[best].1, curve[best + 1].1);
        let den = c0 - 2.0 * c1 + c2;
        let shift = if den > 0.0 { 0.5 * (c0 - c2) / den } else { 0.0 };
        curve[best].0 + shift.clamp(-0.5, 0.5) * step
    } else {
        curve[best].0
    };
    (x, curve)
}

/// The frame pairs the checks use, each with its motion measured from the
/// depth (ICP from the transforms' motion), or why there are none.
pub fn measure_pairs(
    frames: &[OffsetFrame],
    pose_at: &mut dyn FnMut(usize, u64) -> Option<Pose>,
    search: &OffsetSearch,
) -> Result<MeasuredPairs, String> {
    if frames.len() < 2 {
        return Err(format!("{} frame(s) with depth and a pose: two are needed", frames.len()));
    }
    let r = search.range_ms;
    // A common offset moves both poses of a pair along the path: at a
    // constant velocity the pair's relative pose, all that the depth can
    // check, does not change. It is observed through the change of
    // velocity between the two frames, so the pairs that see it best are
    // those whose points move most in B when the offset changes, among
    // those that overlap.
    let samples: Vec<Vec<[f64; 3]>> = frames
        .iter()
        .map(|f| {
            let (w, h) = (f.k.width, f.k.height);
            let stride = (((f64::from(w) * f64::from(h)) / search.points_per_frame as f64).sqrt().max(1.0)) as u32;
            let mut points = Vec::new();
            let mut v = stride / 2;
            while v < h {
                let mut u = stride / 2;
                while u < w {
                    if let Some([z, _, _]) = super::motion::local_plane(&f.depth, u, v) {
                        points.push(f.k.back_project(f64::from(u), f64::from(v), z));
                    }
                    u += stride;
                }
                v += stride;
            }
            points
        })
        .collect();
    let d_ms = 10.0;
    let mut candidates: Vec<(f64, usize, usize)> = Vec::new();
    let mut moving = false;
    for a in 0..frames.len() {
        for b in a + 1..frames.len() {
            let at = |pose_at: &mut dyn FnMut(usize, u64) -> Option<Pose>, o: f64| {
                Some((pose_at(a, ns_at(frames[a].stamp_ns, o))?, pose_at(b, ns_at(frames[b].stamp_ns, o))?))
            };
            // The poses must exist over the whole range.
            let (Some(_), Some(_)) = (at(pose_at, -r), at(pose_at, r)) else { continue };
            let (Some((wa, wb)), Some((wa1, wb1)), Some((wa2, wb2))) =
                (at(pose_at, 0.0), at(pose_at, -d_ms), at(pose_at, d_ms))
            else {
                continue;
            };
            let rel = wb.inverse() * wa;
            moving |= rel.translation.iter().map(|t| t * t).sum::<f64>().sqrt() > 5e-4
                || 2.0 * rel.rotation.w.abs().min(1.0).acos() > 1e-3;
            let (r1, r2) = (wb1.inverse() * wa1, wb2.inverse() * wa2);
            let fb = &frames[b];
            let (mut seen, mut shift) = (0usize, 0.0);
            let pts = &samples[a];
            let step = (pts.len() / 200).max(1);
            for x in pts.iter().step_by(step) {
                let in_view = |p: [f64; 3]| {
                    fb.k.project(p).filter(|uv| {
                        p[2] > 0.0
                            && uv[0] >= 0.0
                            && uv[1] >= 0.0
                            && uv[0] < f64::from(fb.k.width)
                            && uv[1] < f64::from(fb.k.height)
                    })
                };
                if let (Some(_), Some(p1), Some(p2)) =
                    (in_view(rel.transform_point(*x)), in_view(r1.transform_point(*x)), in_view(r2.transform_point(*x)))
                {
                    seen += 1;
                    shift += ((p1[0] - p2[0]).powi(2) + (p1[1] - p2[1]).powi(2)).sqrt();
                }
            }
            let n = pts.iter().step_by(step).count().max(1);
            let turned = 2.0 * rel.rotation.w.abs().min(1.0).acos();
            if seen * 2 >= n && turned < 35f64.to_radians() {
                // Pixels moved per ms of offset, over the overlap.
                candidates.push((shift / seen as f64 / (2.0 * d_ms), a, b));
            }
        }
    }
    if !moving {
        return Err("the camera does not move between frames".into());
    }
    if candidates.is_empty() {
        return Err("no two frames overlap by 30 % with transforms over the searched range".into());
    }
    // The most sensitive first (then by index: deterministic).
    candidates.sort_by(|x, y| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
    candidates.truncate(search.max_pairs);
    let sensitivity_px_per_ms = candidates[candidates.len() / 2].0;
    // Each pair's motion measured from its depth, from the transforms'
    // motion at offset 0; pairs that do not align are left out.
    let mut pairs = Vec::with_capacity(candidates.len());
    for (_, a, b) in candidates {
        let (Some(wa), Some(wb)) = (pose_at(a, frames[a].stamp_ns), pose_at(b, frames[b].stamp_ns)) else { continue };
        let fb = &frames[b];
        let Some(m) = align(&samples[a], &fb.k, &fb.depth, wb.inverse() * wa) else { continue };
        if m.inliers * 10 < samples[a].len() * 3 || m.rms_m > 0.004 {
            continue;
        }
        let step = (samples[a].len() / 300).max(1);
        let mut points = Vec::new();
        let mut seen = Vec::new();
        for x in samples[a].iter().step_by(step) {
            if let Some(uv) = fb.k.project(m.b_from_a.transform_point(*x)) {
                points.push(*x);
                seen.push(uv);
            }
        }
        if !points.is_empty() {
            pairs.push(PairPoints { a, b, points, seen, b_from_a: m.b_from_a });
        }
    }
    if pairs.is_empty() {
        return Err("no frame pair's depth aligns (ICP) from the transforms' motion".into());
    }
    Ok(MeasuredPairs { pairs, sensitivity_px_per_ms })
}

/// How much of the search a call to [`estimate_offset`] makes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SearchPass {
    /// The whole range on the coarse grid (its cost curve kept), refined,
    /// with the jackknife's uncertainty.
    Full,
    /// Refined within two coarse steps of an offset already found (no curve,
    /// no uncertainty): the rounds that alternate with the hand-eye fit.
    /// Falls back to the whole range when the best lies at the window's edge.
    Near(f64),
}

/// Measure the offset from the measured pairs, or say why it cannot be
/// measured. `pose_at(i, t)` is `world_from_camera` of frame i's camera at
/// robot time t (None where the transforms do not reach).
pub fn estimate_offset(
    frames: &[OffsetFrame],
    measured: &MeasuredPairs,
    pose_at: &mut dyn FnMut(usize, u64) -> Option<Pose>,
    search: &OffsetSearch,
    pass: SearchPass,
) -> Result<OffsetEstimate, String> {
    let (pairs, sensitivity_px_per_ms) = (&measured.pairs, measured.sensitivity_px_per_ms);
    let r = search.range_ms;
    let all = |_: usize| true;
    let fine_step = (search.step_ms / 20.0).max(0.01);
    let points = pairs.iter().map(|p| p.points.len()).sum();
    let refine = |centre: f64,
                  half: f64,
                  use_pair: &dyn Fn(usize) -> bool,
                  pose_at: &mut dyn FnMut(usize, u64) -> Option<Pose>| {
        let (lo, hi) = ((centre - half).max(-r), (centre + half).min(r));
        let x = minimise(&mut |o| cost(frames, pairs, use_pair, pose_at, o, 1), lo, hi, fine_step).0;
        let at_edge = (x - lo).abs() < fine_step && lo > -r || (hi - x).abs() < fine_step && hi < r;
        (x, at_edge)
    };
    if let SearchPass::Near(prior) = pass {
        let (offset_ms, at_edge) = refine(prior, 2.0 * search.step_ms, &all, pose_at);
        if !at_edge {
            return Ok(OffsetEstimate {
                offset_ms,
                sigma_ms: f64::NAN,
                curve: Vec::new(),
                pairs: pairs.len(),
                points,
                sensitivity_px_per_ms,
            });
        }
    }
    // The coarse grid only finds the basin: every fourth point.
    let (coarse, curve) = minimise(&mut |o| cost(frames, pairs, &all, pose_at, o, 4), -r, r, search.step_ms);
    let (lo_c, hi_c) =
        curve.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &(_, c)| (lo.min(c), hi.max(c)));
    if (hi_c - lo_c).is_nan() || hi_c - lo_c <= 1e-6 {
        return Err(format!(
            "the consistency does not change over ±{r} ms (cost {lo_c:.5}…{hi_c:.5}): the camera moves too little"
        ));
    }
    let (offset_ms, _) = refine(coarse, 2.0 * search.step_ms, &all, pose_at);
    // Jackknife over five groups of pairs, each refined near the estimate.
    let groups = 5.min(pairs.len());
    let sigma_ms = if groups >= 2 {
        let est: Vec<f64> =
            (0..groups).map(|g| refine(offset_ms, search.step_ms, &|i| i % groups != g, pose_at).0).collect();
        let mean = est.iter().sum::<f64>() / groups as f64;
        let var = est.iter().map(|e| (e - mean) * (e - mean)).sum::<f64>() * (groups as f64 - 1.0) / groups as f64;
        var.sqrt().max(fine_step / 2.0)
    } else {
        search.step_ms
    };
    Ok(OffsetEstimate { offset_ms, sigma_ms, curve, pairs: pairs.len(), points, sensitivity_px_per_ms })
}
