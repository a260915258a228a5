//! What is left after the check: how well the transforms' motion of the
//! frame pairs agrees with the depth, as recorded and after the measured
//! offset and hand-eye correction. For each of a pair's points (A's
//! camera frame), carried into B by the transforms' motion: the
//! reprojection error (px) against where the depth's measured motion puts
//! it, and the depth residual (m): its distance from B's measured surface
//! (the local plane at the pixel it lands on, along its normal) where B
//! sees it. And per frame: the depth's coverage and how fast the image
//! moves (the motion blur an exposure gives).

#![allow(
    clippy::cast_precision_loss,
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    reason = "pixel indices and sample counts convert between integers and floats within range"
)]

use super::offset::{ns_at, MeasuredPairs, OffsetFrame};
use donkit_schemas::geom::Pose;

/// Median and 90th percentile of the consistency left.
#[derive(Debug, Clone, PartialEq)]
pub struct Consistency {
    /// Reprojection error in B, px: (median, p90).
    pub reprojection_px: [f64; 2],
    /// Depth residual in B, m: (median, p90): the distance of the points
    /// carried into B from B's surface along its normal, where B sees them.
    pub depth_m: [f64; 2],
    /// Points compared.
    pub points: usize,
    /// The reprojection error's percentiles 0, 1, …, 100, px (the report's picture).
    pub reprojection_percentiles_px: Vec<f64>,
}

/// (median, p90) of `v` (sorted here); None when empty.
fn quantiles(v: &mut [f64]) -> Option<[f64; 2]> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let q = |p: f64| v[((v.len() - 1) as f64 * p).round() as usize];
    Some([q(0.5), q(0.9)])
}

/// The consistency of the pairs' transforms' motion (each frame's
/// `world_from_camera` from `pose_at` at its stamp corrected by
/// `offset_ms`, then by `correction` on the camera side) with the depth.
pub fn consistency(
    frames: &[OffsetFrame],
    measured: &MeasuredPairs,
    pose_at: &mut dyn FnMut(usize, u64) -> Option<Pose>,
    offset_ms: f64,
    correction: Pose,
) -> Option<Consistency> {
    let (mut px, mut dz) = (Vec::new(), Vec::new());
    for p in &measured.pairs {
        let (Some(wa), Some(wb)) = (
            pose_at(p.a, ns_at(frames[p.a].stamp_ns, offset_ms)),
            pose_at(p.b, ns_at(frames[p.b].stamp_ns, offset_ms)),
        ) else {
            continue;
        };
        let b_from_a = (wb * correction).inverse() * (wa * correction);
        let fb = &frames[p.b];
        for (x, seen) in p.points.iter().zip(&p.seen) {
            let q = b_from_a.transform_point(*x);
            let Some(uv) = fb.k.project(q) else { continue };
            px.push(((uv[0] - seen[0]).powi(2) + (uv[1] - seen[1]).powi(2)).sqrt());
            // Against B's surface where the point lands: the distance along
            // its normal, on a surface (not at an edge) that does not hide
            // the point (occluded points compare nothing).
            let (u, v) = (uv[0].round(), uv[1].round());
            if u >= 0.0 && v >= 0.0 && u < f64::from(fb.k.width) && v < f64::from(fb.k.height) {
                if let Some((s, n)) = super::motion::surface(&fb.k, &fb.depth, u as u32, v as u32) {
                    if s[2] >= q[2] - (0.02f64).max(0.03 * q[2]) {
                        dz.push((n[0] * (q[0] - s[0]) + n[1] * (q[1] - s[1]) + n[2] * (q[2] - s[2])).abs());
                    }
                }
            }
        }
    }
    let points = px.len();
    let reprojection_px = quantiles(&mut px)?;
    let reprojection_percentiles_px = (0..=100).map(|k| px[((px.len() - 1) * k) / 100]).collect();
    Some(Consistency { reprojection_px, depth_m: quantiles(&mut dz)?, points, reprojection_percentiles_px })
}

/// The frame's points (its camera frame) on a grid of about 16 × 16 of
/// its pixels, where it has depth.
fn depth_grid(f: &OffsetFrame) -> Vec<[f64; 3]> {
    let d = &f.depth;
    let step = (d.width.max(d.height) / 16).max(1);
    let mut pts = Vec::new();
    for v in (step / 2..d.height).step_by(step as usize) {
        for u in (step / 2..d.width).step_by(step as usize) {
            if let Some(z) = d.at(u, v) {
                pts.push(f.k.back_project(f64::from(u), f64::from(v), z));
            }
        }
    }
    pts
}

/// One checked frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameFigures {
    /// The image's stamp, ns.
    pub stamp_ns: u64,
    /// The fraction of its pixels with depth.
    pub depth_coverage: f64,
    /// How fast its points move in the image at its instant, px per ms
    /// (median over its sampled points, from the transforms' velocity
    /// over ±5 ms): an exposure of E ms blurs by about E times this.
    /// None where the transforms do not reach.
    pub image_speed_px_per_ms: Option<f64>,
}

/// The per-frame figures of the checked frames.
pub fn frame_figures(
    frames: &[OffsetFrame],
    pose_at: &mut dyn FnMut(usize, u64) -> Option<Pose>,
    offset_ms: f64,
) -> Vec<FrameFigures> {
    let d_ms = 5.0;
    frames
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let d = &f.depth;
            let (w, h) = (d.width, d.height);
            let mut with = 0usize;
            for v in 0..h {
                for u in 0..w {
                    with += usize::from(d.at(u, v).is_some());
                }
            }
            let depth_coverage = with as f64 / (f64::from(w) * f64::from(h)).max(1.0);
            let t = |o: f64| ns_at(f.stamp_ns, offset_ms + o);
            let image_speed_px_per_ms = match (pose_at(i, t(-d_ms)), pose_at(i, t(d_ms))) {
                (Some(w0), Some(w1)) => {
                    // The camera at −5 ms seeing the points of the camera at +5 ms.
                    let c0_from_c1 = w0.inverse() * w1;
                    let mut speeds = Vec::new();
                    for x in depth_grid(f) {
                        let (Some(a), Some(b)) = (f.k.project(x), f.k.project(c0_from_c1.transform_point(x))) else {
                            continue;
                        };
                        speeds.push(((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt() / (2.0 * d_ms));
                    }
                    quantiles(&mut speeds).map(|q| q[0])
                }
                _ => None,
            };
            FrameFigures { stamp_ns: f.stamp_ns, depth_coverage, image_speed_px_per_ms }
        })
        .collect()
}

/// How far the tables would misplace points if built with the stamps
/// corrected by `from.0` and the hand-eye correction `from.1` when the
/// truth is `to`: over every pair of the checked frames that overlaps by
/// 30 % (as the tables' pairs do), A's points (a grid of its depth)
/// carried into B by the transforms of either, the distance between the
/// two in B; the 99th percentile (the tables' p99 target), px. None when
/// no pair overlaps.
pub fn table_error_px(
    frames: &[OffsetFrame],
    pose_at: &mut dyn FnMut(usize, u64) -> Option<Pose>,
    from: (f64, Pose),
    to: (f64, Pose),
) -> Option<f64> {
    let grid: Vec<Vec<[f64; 3]>> = frames.iter().map(depth_grid).collect();
    let poses: Vec<Option<(Pose, Pose)>> = frames
        .iter()
        .enumerate()
        .map(|(i, f)| {
            Some((pose_at(i, ns_at(f.stamp_ns, from.0))? * from.1, pose_at(i, ns_at(f.stamp_ns, to.0))? * to.1))
        })
        .collect();
    let mut dist = Vec::new();
    for a in 0..frames.len() {
        for b in 0..frames.len() {
            let (Some((wa0, wa1)), Some((wb0, wb1)), true) = (poses[a], poses[b], a != b) else { continue };
            let (t0, t1) = (wb0.inverse() * wa0, wb1.inverse() * wa1);
            let k = &frames[b].k;
            let in_view = |q: [f64; 3]| {
                k.project(q).filter(|uv| {
                    q[2] > 0.0
                        && uv[0] >= 0.0
                        && uv[1] >= 0.0
                        && uv[0] < f64::from(k.width)
                        && uv[1] < f64::from(k.height)
                })
            };
            let mut here = Vec::new();
            for x in &grid[a] {
                if let (Some(p0), Some(p1)) = (in_view(t0.transform_point(*x)), k.project(t1.transform_point(*x))) {
                    here.push(((p0[0] - p1[0]).powi(2) + (p0[1] - p1[1]).powi(2)).sqrt());
                }
            }
            if here.len() * 10 >= grid[a].len() * 3 {
                dist.extend(here);
            }
        }
    }
    if dist.is_empty() {
        return None;
    }
    dist.sort_by(f64::total_cmp);
    Some(dist[((dist.len() - 1) as f64 * 0.99).round() as usize])
}
