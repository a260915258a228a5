//! Depth registered into the colour camera (sensors.md, "Registering depth
//! into the colour camera"), for depth that a sensor records in its own
//! frame (librealsense's `Depth_0`, realsense-ros without alignment).
//!
//! The depth image is cut into cells, the squares between four
//! neighbouring pixel centres (and a ring of cells around the image, whose
//! outer corners have no depth). Within a cell, corners whose depths agree
//! within [`EDGE_TOLERANCE`] are one surface; each surface's part of the
//! cell is carried into the colour image and rasterised, its depth
//! interpolated (perspective-correct), the nearest surface kept where
//! several land:
//! - a cell on one surface is its two triangles: depth is interpolated
//!   within a surface and never across a depth edge;
//! - where a cell's edge leads from one surface to another, the surface
//!   reaches the edge's midpoint (marching squares), at its own corner's
//!   depth: a depth edge runs halfway between the centres of the pixels
//!   either side of it, and along a slanted or curved silhouette it cuts
//!   across cells instead of following the pixels' staircase. The far side
//!   keeps the occlusion shadow the colour camera sees and the depth camera
//!   cannot, and on the near side the nearer surface wins;
//! - in a cell with a corner without depth (the image's border, a hole in
//!   the depth), and where three or four surfaces meet (whose midpoints
//!   would leave the cell's middle to none), each corner with depth covers
//!   its quarter of the cell (at its own depth; interpolated where the
//!   corners with depth are one surface, side by side): each such pixel
//!   covers its whole footprint (x ± 0.5, y ± 0.5), as librealsense's
//!   `align` fills.
//!   So no colour pixel a footprint covers is left without depth when the
//!   colour camera has the longer focal length.
//!
//! The output has the colour camera's size and the input's sample type:
//! millimetres stay millimetres (the colour-frame depth rounded to the
//! nearest millimetre), metres stay metres.

#![allow(
    clippy::cast_precision_loss,
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    reason = "pixel indices and coordinates convert between integers and floats within image bounds"
)]

use crate::geometric::{Depth, DepthValues};
use donkit_schemas::calib::Intrinsics;
use donkit_schemas::geom::Pose;

/// Two neighbouring depths are one surface when they differ by at most
/// this fraction of the nearer (3 %: a surface at 70° to the view of a
/// 390 px lens changes by about 0.7 % a pixel; the edges of objects in a
/// bin by far more). Measured on the simulated heap
/// (`tests/registration_truth.rs`): 2 % left 0.84 % holes, 5 % 0.51 %.
pub const EDGE_TOLERANCE: f64 = 0.03;

/// How a depth image maps into the colour camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Registration {
    /// The depth camera (its own intrinsics and lens).
    pub depth: Intrinsics,
    /// The colour camera.
    pub color: Intrinsics,
    /// A depth-frame point p maps to the colour frame as `color_from_depth · p`.
    pub color_from_depth: Pose,
}

impl Registration {
    /// True when the depth is already in the colour camera (same size,
    /// intrinsics and lens, identity extrinsic): nothing to do.
    #[must_use]
    pub fn is_identity(&self) -> bool {
        let p = &self.color_from_depth;
        self.depth == self.color
            && p.translation.iter().all(|&t| t.abs() < 1e-9)
            && (p.rotation.w.abs() - 1.0).abs() < 1e-12
    }
}

/// How far (colour pixels) a registered image's edges may lie from the
/// true silhouettes: half a depth pixel seen in the colour camera, rounded
/// up (1 for a D435's 390 px depth lens against 613 px colour); 0 for the
/// identity, which changes nothing.
#[must_use]
pub fn edge_margin_px(r: &Registration) -> u32 {
    if r.is_identity() {
        return 0;
    }
    let ratio = (r.color.fx / r.depth.fx).max(r.color.fy / r.depth.fy);
    (0.5 * ratio).ceil().max(1.0) as u32
}

/// `depth` (of the depth camera's size) registered into the colour camera.
///
/// # Panics
/// If `depth` is not of the size of `r.depth`.
#[must_use]
pub fn register(depth: &Depth, r: &Registration) -> Depth {
    let (dw, dh) = (depth.width, depth.height);
    assert_eq!((dw, dh), (r.depth.width, r.depth.height), "the depth image has the depth camera's size");
    let (cw, ch) = (r.color.width as usize, r.color.height as usize);
    let mut best = vec![f64::INFINITY; cw * ch];
    // A point of the depth image (pixel coordinates, depth) in the colour
    // image: (colour pixel position, colour-frame depth).
    let place = |x: f64, y: f64, z: f64| -> Option<Vertex> {
        let p = r.color_from_depth.transform_point(r.depth.back_project(x, y, z));
        let uv = r.color.project(p)?;
        (p[2] > 0.0 && p[2].is_finite() && uv[0].is_finite() && uv[1].is_finite()).then_some((uv, p[2]))
    };
    // Per depth pixel: its depth and its centre in the colour image.
    let (w, h) = (dw as usize, dh as usize);
    let mut centres: Vec<Option<(f64, Option<Vertex>)>> = Vec::with_capacity(w * h);
    for v in 0..dh {
        for u in 0..dw {
            centres.push(depth.at(u, v).map(|z| (z, place(f64::from(u), f64::from(v), z))));
        }
    }
    let at = |u: i64, v: i64| -> Option<(f64, Option<Vertex>)> {
        let (u, v) = (usize::try_from(u).ok()?, usize::try_from(v).ok()?);
        if u < w && v < h {
            centres[v * w + u]
        } else {
            None
        }
    };
    let mut poly: Vec<Vertex> = Vec::with_capacity(10);
    // Every cell between four pixel centres, with a ring of cells around
    // the image (corners outside it have no depth).
    for cv in -1..i64::from(dh) {
        for cu in -1..i64::from(dw) {
            let pos = [(cu, cv), (cu + 1, cv), (cu + 1, cv + 1), (cu, cv + 1)];
            let corner = if cu >= 0 && cv >= 0 && cu + 1 < i64::from(dw) && cv + 1 < i64::from(dh) {
                let k = cv as usize * w + cu as usize;
                [centres[k], centres[k + 1], centres[k + w + 1], centres[k + w]]
            } else {
                pos.map(|(u, v)| at(u, v))
            };
            if corner.iter().all(Option::is_none) {
                continue;
            }
            let z = corner.map(|c| c.map(|(z, _)| z));
            // Most cells lie on one surface: its two triangles.
            if let [Some((z0, Some(a))), Some((z1, Some(b))), Some((z2, Some(c))), Some((z3, Some(d)))] = corner {
                let same = same_surface;
                if same(z0, z1) && same(z1, z2) && same(z2, z3) && same(z3, z0) && same(z0, z2) && same(z1, z3) {
                    raster(&[a, b, c], cw, ch, &mut best);
                    raster(&[a, c, d], cw, ch, &mut best);
                    continue;
                }
            }
            // Where three or four surfaces meet (whose midpoints would leave
            // the cell's middle to none), and beside a corner without depth
            // (the image's border, a hole in the depth) unless the others
            // are one surface side by side, each pixel covers its quarter of
            // the cell, its footprint's, as librealsense's `align` fills.
            let group = surfaces(&z);
            let kinds = group.iter().flatten().fold(0u8, |m, &l| m | 1 << l).count_ones();
            let missing = corner.iter().any(Option::is_none);
            let side_by_side = (0..4).filter(|&i| corner[i].is_none() != corner[(i + 1) % 4].is_none()).count() <= 2;
            if kinds > 2 || (missing && (kinds > 1 || !side_by_side)) {
                for i in 0..4 {
                    poly.clear();
                    if quarter(&pos, &corner, i, &place, &mut poly) {
                        fan(&poly, cw, ch, &mut best);
                    }
                }
                continue;
            }
            for g in 0..4u8 {
                poly.clear();
                if cell_polygon(&pos, &corner, group, g, &place, &mut poly) {
                    fan(&poly, cw, ch, &mut best);
                }
            }
        }
    }
    let values = match &depth.values {
        DepthValues::Millimetres(_) => DepthValues::Millimetres(
            best.iter()
                .map(|&z| if z.is_finite() { (z * 1000.0).round().clamp(0.0, 65535.0) as u16 } else { 0 })
                .collect(),
        ),
        DepthValues::Metres(_) => {
            DepthValues::Metres(best.iter().map(|&z| if z.is_finite() { z as f32 } else { f32::NAN }).collect())
        }
    };
    Depth { width: r.color.width, height: r.color.height, values, edge_margin_px: edge_margin_px(r) }
}

/// Two depths (m) on one surface: within [`EDGE_TOLERANCE`] of the nearer.
fn same_surface(a: f64, b: f64) -> bool {
    (a - b).abs() <= EDGE_TOLERANCE * a.min(b)
}

/// A point in the colour image: (pixel position, colour-frame depth).
type Vertex = ([f64; 2], f64);

/// The surfaces among a cell's four corners (in order around it): corners
/// whose depths agree within [`EDGE_TOLERANCE`] (directly or through
/// another corner) share a label; a corner without depth has none.
fn surfaces(z: &[Option<f64>; 4]) -> [Option<u8>; 4] {
    let mut label: [Option<u8>; 4] = std::array::from_fn(|i| z[i].map(|_| i as u8));
    // Each agreeing pair merges its two labels' corners whole, so one pass
    // over the six pairs joins chains.
    for i in 0..4 {
        for j in i + 1..4 {
            if let (Some(a), Some(b), Some(li), Some(lj)) = (z[i], z[j], label[i], label[j]) {
                if same_surface(a, b) && li != lj {
                    let (keep, gone) = (li.min(lj), li.max(lj));
                    for l in &mut label {
                        if *l == Some(gone) {
                            *l = Some(keep);
                        }
                    }
                }
            }
        }
    }
    label
}

/// The part of a cell that surface `g` covers, in the colour image: its
/// corners, and where an edge of the cell leads to another surface, the
/// edge's midpoint at the depth of the surface's corner (marching squares:
/// a depth edge runs halfway between the centres of the pixels either side
/// of it). Where the corners off the surface have no depth (a cell of one
/// surface, its corners side by side), the surface reaches the cell's
/// centre: each of its pixels covers its quarter of the cell. False when
/// `g` has no corner here or a point does not project into the colour
/// camera.
fn cell_polygon(
    pos: &[(i64, i64); 4],
    corner: &[Option<(f64, Option<Vertex>)>; 4],
    group: [Option<u8>; 4],
    g: u8,
    place: &impl Fn(f64, f64, f64) -> Option<Vertex>,
    poly: &mut Vec<Vertex>,
) -> bool {
    let on = |i: usize| group[i] == Some(g);
    let Some(start) = (0..4).find(|&i| on(i)) else { return false };
    let z_of = |i: usize| corner[i].map_or(f64::NAN, |(z, _)| z);
    let (mut z_sum, mut n) = (0.0, 0.0);
    for i in (0..4).filter(|&i| on(i)) {
        z_sum += z_of(i);
        n += 1.0;
    }
    // Where the cell's centre is (three corners and the centre make an L,
    // whose triangles fan out from the centre).
    let mut centre = None;
    for step in 0..4 {
        let (i, j) = ((start + step) % 4, (start + step + 1) % 4);
        if on(i) {
            match corner[i] {
                Some((_, Some(c))) => poly.push(c),
                _ => return false,
            }
        }
        if on(i) != on(j) {
            if on(j) && corner[i].is_none() {
                let c = (pos[0].0 as f64 + 0.5, pos[0].1 as f64 + 0.5);
                match place(c.0, c.1, z_sum / n) {
                    Some(m) => {
                        centre = Some(poly.len());
                        poly.push(m);
                    }
                    None => return false,
                }
            }
            // The midpoint at the depth of the end on this surface.
            let z = z_of(if on(i) { i } else { j });
            let (x, y) = (0.5 * (pos[i].0 + pos[j].0) as f64, 0.5 * (pos[i].1 + pos[j].1) as f64);
            match place(x, y, z) {
                Some(m) => poly.push(m),
                None => return false,
            }
        }
    }
    if let Some(k) = centre {
        poly.rotate_left(k);
    }
    true
}

/// A corner's quarter of its cell: the corner, the midpoints of the cell's
/// edges from it and the cell's centre, all at the corner's depth. False
/// when a point does not project into the colour camera.
fn quarter(
    pos: &[(i64, i64); 4],
    corner: &[Option<(f64, Option<Vertex>)>; 4],
    i: usize,
    place: &impl Fn(f64, f64, f64) -> Option<Vertex>,
    poly: &mut Vec<Vertex>,
) -> bool {
    let Some((z, Some(c))) = corner[i] else { return false };
    let (x, y) = (pos[i].0 as f64, pos[i].1 as f64);
    let (next, prev) = (pos[(i + 1) % 4], pos[(i + 3) % 4]);
    let (cx, cy) = (pos[0].0 as f64 + 0.5, pos[0].1 as f64 + 0.5);
    poly.push(c);
    for (px, py) in [
        (0.5 * (x + next.0 as f64), 0.5 * (y + next.1 as f64)),
        (cx, cy),
        (0.5 * (x + prev.0 as f64), 0.5 * (y + prev.1 as f64)),
    ] {
        match place(px, py, z) {
            Some(p) => poly.push(p),
            None => return false,
        }
    }
    true
}

/// Rasterise a polygon as a fan of triangles from its first vertex (which
/// sees every other vertex: the polygon is convex, or an L from its inner
/// corner).
fn fan(poly: &[Vertex], w: usize, h: usize, best: &mut [f64]) {
    for k in 1..poly.len().saturating_sub(1) {
        raster(&[poly[0], poly[k], poly[k + 1]], w, h, best);
    }
}

/// Rasterise one triangle (colour pixel positions and depths) into `best`.
fn raster(t: &[([f64; 2], f64); 3], w: usize, h: usize, best: &mut [f64]) {
    let [(q0, z0), (q1, z1), (q2, z2)] = *t;
    let area = (q1[0] - q0[0]) * (q2[1] - q0[1]) - (q1[1] - q0[1]) * (q2[0] - q0[0]);
    if area.abs() < 1e-12 {
        return;
    }
    let lo = [q0[0].min(q1[0]).min(q2[0]), q0[1].min(q1[1]).min(q2[1])];
    let hi = [q0[0].max(q1[0]).max(q2[0]), q0[1].max(q1[1]).max(q2[1])];
    let (u0, v0) = (lo[0].ceil().max(0.0), lo[1].ceil().max(0.0));
    let (u1, v1) = (hi[0].floor().min(w as f64 - 1.0), hi[1].floor().min(h as f64 - 1.0));
    if u0 > u1 || v0 > v1 || u1 - u0 > 64.0 || v1 - v0 > 64.0 {
        return;
    }
    for v in (v0 as usize)..=(v1 as usize) {
        for u in (u0 as usize)..=(u1 as usize) {
            let p = [u as f64, v as f64];
            let e = |a: [f64; 2], b: [f64; 2]| ((b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])) / area;
            let (l0, l1, l2) = (e(q1, q2), e(q2, q0), e(q0, q1));
            if l0 >= -1e-9 && l1 >= -1e-9 && l2 >= -1e-9 {
                let z = 1.0 / (l0 / z0 + l1 / z1 + l2 / z2);
                let b = &mut best[v * w + u];
                if z < *b {
                    *b = z;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use donkit_schemas::calib::Distortion;
    use donkit_schemas::geom::Quat;

    /// A scene of two planes in the depth camera's frame: a background at
    /// z = 1.0 m and a square at z = 0.35 m over |x|, |y| ≤ 0.06 m (a step
    /// whose occlusion shadow in the colour camera is about 2 px wide). The depth
    /// along a ray from `origin` in direction `d` (both in the depth frame).
    fn hit(origin: [f64; 3], d: [f64; 3]) -> [f64; 3] {
        let at = |z: f64| {
            let t = (z - origin[2]) / d[2];
            [origin[0] + t * d[0], origin[1] + t * d[1], z]
        };
        let fg = at(0.35);
        if fg[0].abs() <= 0.06 && fg[1].abs() <= 0.06 {
            fg
        } else {
            at(1.0)
        }
    }

    fn rig(distorted: bool) -> Registration {
        let depth = Intrinsics::new(48, 36, 39.0, 39.0, 23.5, 17.5);
        let mut color = Intrinsics::new(64, 48, 61.3, 61.3, 31.7, 23.9);
        if distorted {
            color = color.with_distortion(Distortion::PlumbBob([-0.12, 0.08, 6e-4, -4e-4, -0.02]));
        }
        // About 15 mm along x and a small rotation, as on a D435.
        let color_from_depth =
            Pose { rotation: Quat::from_axis_angle([0.2, 1.0, 0.1], 0.01), translation: [0.0147, 0.0002, 0.0003] };
        Registration { depth, color, color_from_depth }
    }

    fn depth_image(r: &Registration) -> Depth {
        let (w, h) = (r.depth.width, r.depth.height);
        let mut mm = Vec::new();
        for v in 0..h {
            for u in 0..w {
                let d = r.depth.back_project(f64::from(u), f64::from(v), 1.0);
                mm.push((hit([0.0; 3], d)[2] * 1000.0).round() as u16);
            }
        }
        Depth::millimetres(w, h, mm)
    }

    /// The colour camera's exact depth at each of its pixels, and whether
    /// the depth camera sees that point too (inside its image, not
    /// occluded); None outside the depth image's reach.
    fn truth(r: &Registration) -> Vec<Option<(f64, bool)>> {
        let depth_from_color = r.color_from_depth.inverse();
        let origin = depth_from_color.transform_point([0.0; 3]);
        let mut out = Vec::new();
        for v in 0..r.color.height {
            for u in 0..r.color.width {
                let pc = r.color.back_project(f64::from(u), f64::from(v), 1.0);
                let pd = depth_from_color.transform_point(pc);
                let d = [pd[0] - origin[0], pd[1] - origin[1], pd[2] - origin[2]];
                let x = hit(origin, d);
                // Seen by the depth camera too (inside its image)?
                let seen = r.depth.project(x).filter(|uv| {
                    uv[0] >= -0.5
                        && uv[1] >= -0.5
                        && uv[0] <= f64::from(r.depth.width) - 0.5
                        && uv[1] <= f64::from(r.depth.height) - 0.5
                });
                let unoccluded = (hit([0.0; 3], x)[2] - x[2]).abs() < 1e-9;
                out.push(seen.map(|_| (r.color_from_depth.transform_point(x)[2], unoccluded)));
            }
        }
        out
    }

    /// (median |dz|, holes where both cameras see the point, pixels of the
    /// occlusion shadow, pixels more than 2 cm off, pixels with truth).
    fn figures(distorted: bool) -> (f64, usize, usize, usize, usize) {
        let r = rig(distorted);
        let reg = register(&depth_image(&r), &r);
        let t = truth(&r);
        let (mut errs, mut holes, mut shadow, mut far, mut n) = (Vec::new(), 0, 0, 0, 0);
        for (i, tz) in t.iter().enumerate() {
            let Some((tz, both)) = *tz else { continue };
            n += 1;
            if !both {
                shadow += 1;
            }
            let (u, v) = ((i % 64) as u32, (i / 64) as u32);
            match reg.at(u, v) {
                Some(z) => {
                    errs.push((z - tz).abs());
                    if (z - tz).abs() > 0.02 {
                        far += 1;
                    }
                }
                None if both => holes += 1,
                None => {}
            }
        }
        errs.sort_by(f64::total_cmp);
        (errs[errs.len() / 2], holes, shadow, far, n)
    }

    #[test]
    fn a_step_registers_to_the_colour_cameras_truth() {
        for distorted in [false, true] {
            let (median, holes, shadow, far, n) = figures(distorted);
            println!(
                "distorted {distorted}: median |dz| {median:.5} m, {holes} holes beyond the {shadow} pixels of the \
                 occlusion shadow, {far} of {n} more than 2 cm off"
            );
            assert!(shadow > 20, "the scene has an occlusion shadow ({shadow} px)");
            // Millimetre samples: the median error is the rounding.
            assert!(median <= 0.0006, "distorted {distorted}: median {median}");
            // Holes where both cameras see the surface: a few along the
            // square's border (the depth image resolves its edge to a pixel).
            assert!((holes as f64) / (n as f64) <= 0.005, "distorted {distorted}: {holes} holes of {n}");
            // Pixels more than 2 cm off: along the square's border, which
            // the depth image resolves to half a depth pixel (the edge may
            // be anywhere between the centres either side of it).
            assert!(far <= shadow + 8, "distorted {distorted}: {far} of {n} more than 2 cm off");
        }
    }

    /// A depth edge at 45° to the pixel grid is registered as the straight
    /// line halfway between the depth pixels either side of it, not as
    /// their staircase (which squares around each centre would give).
    #[test]
    fn a_slanted_edge_registers_as_a_line_not_a_staircase() {
        // The colour camera at 1.5 times the depth camera's focal length, at
        // the same place: a colour pixel sees what the depth image sees at
        // u_d = (u - 29.5) / 1.5 + 19.5, whatever the depth.
        let depth = Intrinsics::new(40, 40, 40.0, 40.0, 19.5, 19.5);
        let color = Intrinsics::new(60, 60, 60.0, 60.0, 29.5, 29.5);
        let r = Registration { depth, color, color_from_depth: Pose::IDENTITY };
        // 0.5 m where u_d + v_d < 39.3, 1 m beyond: the depth pixels' centres
        // put the edge at u_d + v_d = 39.5 (halfway between 39 and 40).
        let near = |u: f64, v: f64| u + v < 39.3;
        let mm: Vec<u16> =
            (0..40 * 40).map(|i| if near(f64::from(i % 40), f64::from(i / 40)) { 500 } else { 1000 }).collect();
        let reg = register(&Depth::millimetres(40, 40, mm), &r);
        let (mut checked, mut staircase) = (0, 0);
        for v in 0..60u32 {
            for u in 0..60u32 {
                let to_depth = |x: u32| (f64::from(x) - 29.5) / 1.5 + 19.5;
                let (ud, vd) = (to_depth(u), to_depth(v));
                let side = ud + vd - 39.5;
                // Inside the depth pixels' centres (the image's border half pixel
                // takes its pixels' footprints).
                if side.abs() < 0.05 || ud.max(vd) > 39.0 || ud.min(vd) < 0.0 {
                    continue;
                }
                checked += 1;
                // Where a square around the nearest centre would put it.
                staircase += usize::from(near(ud.round(), vd.round()) != (side < 0.0));
                let want = if side < 0.0 { 0.5 } else { 1.0 };
                let got = reg.at(u, v).unwrap_or(f64::NAN);
                assert!((got - want).abs() < 1e-3, "colour pixel ({u}, {v}): {got} m, not {want}");
            }
        }
        assert!(checked > 3000 && staircase >= 15, "{checked} pixels checked, {staircase} off the staircase");
    }

    /// A depth pixel without depth leaves its footprint, and only that,
    /// without depth in the colour image.
    #[test]
    fn a_missing_depth_pixel_leaves_its_footprint_empty() {
        let depth = Intrinsics::new(40, 40, 40.0, 40.0, 19.5, 19.5);
        let color = Intrinsics::new(120, 120, 120.0, 120.0, 59.5, 59.5);
        // The colour camera at three times the depth camera's focal length.
        let r = Registration { depth, color, color_from_depth: Pose::IDENTITY };
        let mut mm = vec![800u16; 40 * 40];
        mm[15 * 40 + 20] = 0;
        let reg = register(&Depth::millimetres(40, 40, mm), &r);
        let mut empty = 0;
        for v in 0..120u32 {
            for u in 0..120u32 {
                let to_depth = |x: u32| (f64::from(x) - 59.5) / 3.0 + 19.5;
                let (du, dv) = ((to_depth(u) - 20.0).abs(), (to_depth(v) - 15.0).abs());
                if (du - 0.5).abs() < 0.05 || (dv - 0.5).abs() < 0.05 {
                    continue;
                }
                let inside = du < 0.5 && dv < 0.5;
                empty += usize::from(inside);
                assert_eq!(reg.at(u, v).is_none(), inside, "colour pixel ({u}, {v})");
            }
        }
        assert!(empty >= 4, "{empty} colour pixels inside the missing pixel's footprint");
    }

    /// Calibrations far from any real camera (a lens of a millionth of a
    /// pixel or of millions, the colour camera behind the depth, a wild
    /// lens model) and depths anywhere in range: the colour camera's size
    /// comes back, whatever is or is not filled.
    #[test]
    fn a_wild_calibration_never_panics() {
        let mut state = 0x2026_1224_u64;
        let mut next = move || {
            state = state.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
            (state >> 33) as u32
        };
        let mm: Vec<u16> = (0..24 * 18).map(|_| next() as u16).collect();
        let depth = Depth::millimetres(24, 18, mm);
        for f in [1e-6, 0.3, 30.0, 3e6] {
            for (t, angle) in [([0.0, 0.0, -5.0], 0.0), ([0.1, -0.2, 0.3], 3.0), ([1e6, 0.0, 0.0], 1.0)] {
                let r = Registration {
                    depth: Intrinsics::new(24, 18, 20.0, 20.0, 11.5, 8.5),
                    color: Intrinsics::new(32, 24, f, f, 15.5, 11.5)
                        .with_distortion(Distortion::PlumbBob([4.0, -9.0, 0.5, 0.5, 7.0])),
                    color_from_depth: Pose { rotation: Quat::from_axis_angle([0.3, 1.0, 0.2], angle), translation: t },
                };
                let reg = register(&depth, &r);
                assert_eq!((reg.width, reg.height), (32, 24), "lens {f}, extrinsic {t:?} {angle}");
            }
        }
    }

    /// Where three or four surfaces meet within one cell, no colour pixel
    /// is left without depth (the colour camera at the depth camera's
    /// place, so there is no occlusion shadow).
    #[test]
    fn surfaces_meeting_in_a_cell_leave_no_holes() {
        let depth = Intrinsics::new(40, 40, 40.0, 40.0, 19.5, 19.5);
        let color = Intrinsics::new(120, 120, 120.0, 120.0, 59.5, 59.5);
        let r = Registration { depth, color, color_from_depth: Pose::IDENTITY };
        for (sectors, z_m) in [(3, [0.5, 0.8, 1.2, 0.0]), (4, [0.5, 0.8, 1.2, 2.0])] {
            // Sectors of the plane around a point inside a cell, each at a depth.
            let mm: Vec<u16> = (0..40 * 40)
                .map(|i| {
                    let (x, y) = (f64::from(i % 40) - 20.4, f64::from(i / 40) - 15.6);
                    let turn = (y.atan2(x) / std::f64::consts::TAU).rem_euclid(1.0);
                    let k = ((turn * f64::from(sectors)) as usize).min(sectors as usize - 1);
                    (z_m[k] * 1000.0) as u16
                })
                .collect();
            let reg = register(&Depth::millimetres(40, 40, mm), &r);
            for v in 0..120u32 {
                for u in 0..120u32 {
                    assert!(reg.at(u, v).is_some(), "{sectors} surfaces: a hole at colour pixel ({u}, {v})");
                }
            }
        }
    }

    #[test]
    fn a_plane_leaves_no_holes_and_the_identity_changes_nothing() {
        let mut r = rig(true);
        let d = Depth::millimetres(48, 36, vec![800; 48 * 36]);
        let reg = register(&d, &r);
        let t = truth(&r);
        for (i, tz) in t.iter().enumerate() {
            // Inside the depth image's reach, every colour pixel has depth.
            if tz.is_some_and(|(_, both)| both) {
                assert!(reg.at((i % 64) as u32, (i / 64) as u32).is_some(), "hole at colour pixel {i}");
            }
        }
        r.color = r.depth.clone();
        r.color_from_depth = Pose::IDENTITY;
        assert!(r.is_identity());
        let img = depth_image(&r);
        assert_eq!(register(&img, &r), img, "registering into the same camera is the identity");
    }
}
