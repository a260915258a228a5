//! Depth registered into the colour camera (sensors.md, "Registering depth
//! into the colour camera"), for depth that a sensor records in its own
//! frame (librealsense's `Depth_0`, realsense-ros without alignment).
//!
//! Two passes, the nearest surface kept in each:
//! 1. **Surfaces**: the depth image as a mesh of triangles between
//!    neighbouring pixel centres that lie on one surface (within
//!    [`EDGE_TOLERANCE`] of each other), each vertex back-projected
//!    (undistorting with the depth camera's lens), moved by
//!    `color_from_depth` and projected (distorting with the colour
//!    camera's lens), rasterised with its depth interpolated. Depth is
//!    interpolated within a surface and never across a depth edge.
//! 2. **Borders**: what the mesh leaves (the half depth pixel beyond a
//!    surface's last centres, at its edges and the image's) is filled as
//!    librealsense's `align` fills everything: each depth pixel's footprint
//!    (its four corners, each at the mean depth of the pixels sharing it on
//!    its surface) carried into the colour image, every colour pixel whose
//!    centre lies inside it taking the pixel's own depth. So no colour
//!    pixel a footprint covers is left without depth when the colour camera
//!    has the longer focal length, and the far side of an edge keeps the
//!    occlusion shadow the colour camera sees and the depth camera cannot.
//!    A footprint also replaces a mesh's depth that is farther by more than
//!    [`EDGE_TOLERANCE`]: where the colour camera sees a background beside
//!    a foreground, the foreground's last half depth pixel lies over the
//!    background's mesh, and the nearest surface is kept.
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
    let z_at = |u: i64, v: i64| -> Option<f64> {
        let (u, v) = (u32::try_from(u).ok()?, u32::try_from(v).ok()?);
        (u < dw && v < dh).then(|| depth.at(u, v)).flatten()
    };
    let whole = mesh_pass(depth, r, cw, ch, &mut best);
    let mut fill = vec![f64::INFINITY; cw * ch];
    // A pixel whose four cells the mesh drew whole has its footprint inside
    // them: only the others (at edges, holes and the image's border) fill.
    let (mw, mh) = (i64::from(dw) - 1, i64::from(dh) - 1);
    let interior = |u: i64, v: i64| {
        u >= 1 && v >= 1 && u < mw && v < mh && {
            let at = |cu: i64, cv: i64| whole[(cv * mw + cu) as usize];
            at(u - 1, v - 1) && at(u, v - 1) && at(u - 1, v) && at(u, v)
        }
    };
    for v in 0..i64::from(dh) {
        for u in 0..i64::from(dw) {
            if interior(u, v) {
                continue;
            }
            let Some(z) = z_at(u, v) else { continue };
            // The colour-frame depth of the pixel's own point: what is written.
            let centre = r.color_from_depth.transform_point(r.depth.back_project(u as f64, v as f64, z));
            if !(centre[2] > 0.0 && centre[2].is_finite()) {
                continue;
            }
            // The four corners (u ± 0.5, v ± 0.5), each at the mean depth of
            // the pixels that share it on this surface.
            let mut quad = [[0.0f64; 2]; 4];
            let mut ok = true;
            for (k, (du, dv)) in [(-1i64, -1i64), (1, -1), (1, 1), (-1, 1)].into_iter().enumerate() {
                let (mut sum, mut n) = (0.0, 0u32);
                for (a, b) in [(0, 0), (du, 0), (0, dv), (du, dv)] {
                    if let Some(zn) = z_at(u + a, v + b) {
                        if (zn - z).abs() <= EDGE_TOLERANCE * zn.min(z) {
                            sum += zn;
                            n += 1;
                        }
                    }
                }
                let zc = sum / f64::from(n);
                let (cu, cv) = (u as f64 + 0.5 * du as f64, v as f64 + 0.5 * dv as f64);
                let p = r.color_from_depth.transform_point(r.depth.back_project(cu, cv, zc));
                match r.color.project(p) {
                    Some(uv) if uv[0].is_finite() && uv[1].is_finite() => quad[k] = uv,
                    _ => ok = false,
                }
            }
            if ok {
                splat(&quad, centre[2], cw, ch, &mut fill);
            }
        }
    }
    // The footprints fill what the surfaces' mesh leaves: the borders of
    // surfaces (half a depth pixel beyond their last centres) and the image's.
    // A footprint also wins where the mesh drew a farther surface: the
    // half depth pixel a foreground reaches beyond its last centres lies
    // over the background's mesh wherever the colour camera sees that
    // background, and the nearest surface is kept. On one surface (within
    // EDGE_TOLERANCE) the mesh's interpolated depth stays.
    for (b, f) in best.iter_mut().zip(&fill) {
        if f.is_finite() && *b > *f * (1.0 + EDGE_TOLERANCE) {
            *b = *f;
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

/// The surfaces of the depth image as a mesh of triangles between
/// neighbouring pixel centres on one surface (within [`EDGE_TOLERANCE`] of
/// each other), rasterised into the colour image with their depth
/// interpolated (perspective-correct: 1/z linear in the image), the nearest
/// kept: depth within a surface is interpolated, never across an edge.
///
/// Returns, per cell between four pixel centres (`(dw - 1) × (dh - 1)`),
/// whether both its triangles were drawn.
fn mesh_pass(depth: &Depth, r: &Registration, w: usize, h: usize, best: &mut [f64]) -> Vec<bool> {
    let (dw, dh) = (depth.width as usize, depth.height as usize);
    // Per depth pixel: (colour pixel position, colour-frame depth).
    let mut vert: Vec<Option<([f64; 2], f64)>> = Vec::with_capacity(dw * dh);
    for v in 0..dh {
        for u in 0..dw {
            vert.push(depth.at(u as u32, v as u32).and_then(|z| {
                let p = r.color_from_depth.transform_point(r.depth.back_project(u as f64, v as f64, z));
                let uv = r.color.project(p)?;
                (p[2] > 0.0 && uv[0].is_finite() && uv[1].is_finite()).then_some((uv, p[2]))
            }));
        }
    }
    let same = |a: f64, b: f64| (a - b).abs() <= EDGE_TOLERANCE * a.min(b);
    let (cw, ch) = (dw.saturating_sub(1), dh.saturating_sub(1));
    let mut whole = vec![false; cw * ch];
    for v in 0..ch {
        for u in 0..cw {
            let (a, b, c, d) =
                (vert[v * dw + u], vert[v * dw + u + 1], vert[(v + 1) * dw + u], vert[(v + 1) * dw + u + 1]);
            let mut drawn = 0;
            for tri in [[a, b, d], [a, d, c]] {
                let [Some(p0), Some(p1), Some(p2)] = tri else { continue };
                if same(p0.1, p1.1) && same(p1.1, p2.1) && same(p0.1, p2.1) {
                    raster(&[p0, p1, p2], w, h, best);
                    drawn += 1;
                }
            }
            whole[v * cw + u] = drawn == 2;
        }
    }
    whole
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

/// Write `z` into every pixel of the `w`×`h` image whose centre lies in the
/// quadrilateral `q` (corners in order), keeping the nearest.
fn splat(q: &[[f64; 2]; 4], z: f64, w: usize, h: usize, best: &mut [f64]) {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for c in q {
        for i in 0..2 {
            lo[i] = lo[i].min(c[i]);
            hi[i] = hi[i].max(c[i]);
        }
    }
    let u0 = lo[0].ceil().max(0.0);
    let v0 = lo[1].ceil().max(0.0);
    let u1 = hi[0].floor().min(w as f64 - 1.0);
    let v1 = hi[1].floor().min(h as f64 - 1.0);
    if u0 > u1 || v0 > v1 {
        return;
    }
    // A footprint is a pixel of the depth image: at most a few colour
    // pixels across; a larger one comes from a corner behind the camera or
    // a lens model far outside its range, and is skipped.
    if u1 - u0 > 64.0 || v1 - v0 > 64.0 {
        return;
    }
    let cross = |a: [f64; 2], b: [f64; 2], p: [f64; 2]| (b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]);
    for v in (v0 as usize)..=(v1 as usize) {
        for u in (u0 as usize)..=(u1 as usize) {
            let p = [u as f64, v as f64];
            // Inside (or on the edge of) the quadrilateral, whichever its winding.
            let s: [f64; 4] = std::array::from_fn(|k| cross(q[k], q[(k + 1) % 4], p));
            let inside = s.iter().all(|&x| x >= -1e-9) || s.iter().all(|&x| x <= 1e-9);
            if inside {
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
            // Pixels more than 2 cm off: the border pass paints the 2 px
            // occlusion shadow beside the square with the square's depth
            // (the footprint of its last pixels reaches half a depth pixel
            // past their centres, where the edge may be anywhere).
            assert!(far <= shadow + 8, "distorted {distorted}: {far} of {n} more than 2 cm off");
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
