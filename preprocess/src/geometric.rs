//! Geometric correspondences between registered RGB-D frames
//! (geometry.md): back-project with depth and K, move through the world
//! frame, reject points behind B, on surfaces that face away from B (the
//! normal of A's local depth plane) or outside its image, test occlusion
//! against B's measured depth at the four bilinear taps with a
//! depth-dependent tolerance, and reject mixed pixels on depth
//! discontinuities in A with a local plane fit; a visible pixel's match is
//! placed with that plane's depth at the pixel (less noise than the sample).

#![allow(
    clippy::cast_precision_loss,
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    clippy::cast_possible_wrap,
    clippy::cast_lossless,
    reason = "pixel indices and coordinates convert within image bounds"
)]

use donkit_schemas::calib::Intrinsics;
use donkit_schemas::geom::Pose;

/// A registered depth image, row-major, as the camera published it: `16UC1`
/// millimetres (0 = no return) or `32FC1` metres (NaN or ≤ 0 = no
/// return). Millimetres stay u16 (half the memory of metres, no conversion
/// when the tables load them); [`Depth::at`] converts a sample as
/// `mm as f32 / 1000`.
#[derive(Debug, Clone, PartialEq)]
pub struct Depth {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// The samples.
    pub values: DepthValues,
    /// How far (colour pixels) its edges may lie from where the surfaces'
    /// silhouettes are: 0 for depth a sensor registered, about half a
    /// depth pixel for depth registered here (`crate::register`). The
    /// occlusion test looks this much further for a nearer surface.
    pub edge_margin_px: u32,
}

/// The samples of a [`Depth`].
#[derive(Debug, Clone, PartialEq)]
pub enum DepthValues {
    /// Millimetres, 0 = no return.
    Millimetres(Vec<u16>),
    /// Metres, NaN or ≤ 0 = no return.
    Metres(Vec<f32>),
}

impl Depth {
    /// A depth image of metres.
    #[must_use]
    pub fn metres(width: u32, height: u32, z_m: Vec<f32>) -> Self {
        Self { width, height, values: DepthValues::Metres(z_m), edge_margin_px: 0 }
    }

    /// A depth image of millimetres.
    #[must_use]
    pub fn millimetres(width: u32, height: u32, depth_mm: Vec<u16>) -> Self {
        Self { width, height, values: DepthValues::Millimetres(depth_mm), edge_margin_px: 0 }
    }

    /// Depth in metres at integer pixel (u, v), if it is a return.
    #[inline]
    #[must_use]
    pub fn at(&self, u: u32, v: u32) -> Option<f64> {
        let i = (v * self.width + u) as usize;
        match &self.values {
            DepthValues::Millimetres(mm) => {
                let mm = mm[i];
                // The f32 metres of the image, as a 32FC1 copy would hold them.
                (mm != 0).then(|| f64::from(f32::from(mm) / 1000.0))
            }
            DepthValues::Metres(z_m) => {
                let z = z_m[i];
                (z.is_finite() && z > 0.0).then_some(f64::from(z))
            }
        }
    }

    /// Every sample in metres (NaN where there is no return).
    #[must_use]
    pub fn to_metres(&self) -> Vec<f32> {
        match &self.values {
            DepthValues::Millimetres(mm) => {
                mm.iter().map(|&d| if d == 0 { f32::NAN } else { f32::from(d) / 1000.0 }).collect()
            }
            DepthValues::Metres(z_m) => z_m.clone(),
        }
    }

    /// Bytes the samples take.
    #[must_use]
    pub fn bytes(&self) -> usize {
        match &self.values {
            DepthValues::Millimetres(mm) => mm.len() * 2,
            DepthValues::Metres(z_m) => z_m.len() * 4,
        }
    }
}

/// One frame: intrinsics, pose and depth.
#[derive(Debug, Clone)]
pub struct View<'a> {
    /// Intrinsics (undistorted, idx convention).
    pub k: &'a Intrinsics,
    /// Pose of the optical frame.
    pub world_from_camera: Pose,
    /// Registered depth.
    pub depth: &'a Depth,
}

pub use donkit_format::settings::Tolerance;

/// The outcome of projecting one pixel of A into B.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Projection {
    /// Visible in B at (u, v) (idx) with predicted depth `z_b_m`.
    Visible {
        /// Column in B.
        u: f64,
        /// Row in B.
        v: f64,
        /// Depth in A.
        z_a_m: f64,
        /// Predicted depth in B.
        z_b_m: f64,
    },
    /// No depth in A at this pixel.
    NoDepth,
    /// On a depth discontinuity in A (mixed pixel).
    Discontinuity,
    /// Behind camera B.
    Behind,
    /// Outside B's image.
    OutOfView,
    /// Fewer than two valid depth taps in B.
    Unknown,
    /// Some valid tap in B disagrees: hidden by something else.
    Occluded,
    /// The surface at the pixel faces away from B (hidden by its own solid).
    BackFacing,
}

/// Does the 3×3 neighbourhood of (u, v) in `d` fit a plane within `tol`?
/// A slanted surface passes; a depth edge does not (a range test would
/// wrongly reject slanted surfaces).
#[must_use]
pub fn fits_plane(d: &Depth, u: u32, v: u32, tol: &Tolerance) -> bool {
    fitted_plane(d, u, v, tol).is_some()
}

/// The local plane `z = a·du + b·dv + c` of the 3×3 neighbourhood of
/// (u, v), as `[a, b, c]`, when it fits within `tol` (see [`fits_plane`]).
#[must_use]
pub fn fitted_plane(d: &Depth, u: u32, v: u32, tol: &Tolerance) -> Option<[f64; 3]> {
    let z0 = d.at(u, v)?;
    // Least squares z = a·du + b·dv + c over the valid neighbours.
    let (mut s_uu, mut s_vv, mut s_uv, mut s_u, mut s_v, mut s_z, mut s_uz, mut s_vz, mut n) =
        (0.0f64, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let mut pts = [(0.0f64, 0.0f64, 0.0f64); 9];
    let mut m = 0;
    for dv in -1i64..=1 {
        for du in -1i64..=1 {
            let (x, y) = (i64::from(u) + du, i64::from(v) + dv);
            if x < 0 || y < 0 || x >= i64::from(d.width) || y >= i64::from(d.height) {
                continue;
            }
            if let Some(z) = d.at(x as u32, y as u32) {
                let (fu, fv) = (du as f64, dv as f64);
                s_uu += fu * fu;
                s_vv += fv * fv;
                s_uv += fu * fv;
                s_u += fu;
                s_v += fv;
                s_z += z;
                s_uz += fu * z;
                s_vz += fv * z;
                n += 1.0;
                pts[m] = (fu, fv, z);
                m += 1;
            }
        }
    }
    if m < 6 {
        return None;
    }
    // Solve the 3×3 normal equations.
    let a = [[s_uu, s_uv, s_u], [s_uv, s_vv, s_v], [s_u, s_v, n]];
    let b = [s_uz, s_vz, s_z];
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d0 = det(&a);
    if d0.abs() < 1e-12 {
        return None;
    }
    let col = |i: usize| {
        let mut m = a;
        for r in 0..3 {
            m[r][i] = b[r];
        }
        det(&m) / d0
    };
    let (pa, pb, pc) = (col(0), col(1), col(2));
    let t = tol.at(z0);
    pts[..m].iter().all(|&(fu, fv, z)| (pa * fu + pb * fv + pc - z).abs() <= t).then_some([pa, pb, pc])
}

fn sub(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

/// The surface normal at (u, v) in A's frame from the local depth plane,
/// turned towards camera A (through the lens model: the plane's points one
/// pixel either side are back-projected along their own rays).
fn surface_normal(k: &Intrinsics, u: u32, v: u32, plane: [f64; 3], x: [f64; 3]) -> [f64; 3] {
    let [pa, pb, pc] = plane;
    let at = |du: f64, dv: f64| k.back_project(f64::from(u) + du, f64::from(v) + dv, pc + pa * du + pb * dv);
    let n = cross(sub(at(1.0, 0.0), at(-1.0, 0.0)), sub(at(0.0, 1.0), at(0.0, -1.0)));
    if dot(n, x) > 0.0 {
        [-n[0], -n[1], -n[2]]
    } else {
        n
    }
}

/// What B's measured depth says at the four bilinear taps of (ub, vb).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Taps {
    /// A valid tap disagrees with the predicted depth by more than the tolerance.
    Occluded,
    /// Fewer than two valid taps.
    Unknown,
    /// At least two valid taps, all within the tolerance.
    Agree,
}

/// The occlusion test of geometry.md at (ub, vb) in B (in B's image) for
/// the predicted depth `z_b_m`.
fn b_taps(b: &View<'_>, ub: f64, vb: f64, z_b_m: f64, tol: &Tolerance) -> Taps {
    let (x0, y0) = (ub.floor() as u32, vb.floor() as u32);
    let (x1, y1) = ((x0 + 1).min(b.k.width - 1), (y0 + 1).min(b.k.height - 1));
    let t = tol.at(z_b_m);
    let mut valid = 0;
    for (x, y) in [(x0, y0), (x1, y0), (x0, y1), (x1, y1)] {
        if let Some(zt) = b.depth.at(x, y) {
            valid += 1;
            if (zt - z_b_m).abs() > t {
                return Taps::Occluded;
            }
        }
    }
    // Registered depth's silhouettes are uncertain by its margin: a nearer
    // surface that close may cover the point.
    let m = b.depth.edge_margin_px;
    if m > 0 {
        let (xa, ya) = (x0.saturating_sub(m), y0.saturating_sub(m));
        let (xb, yb) = ((x1 + m).min(b.k.width - 1), (y1 + m).min(b.k.height - 1));
        for y in ya..=yb {
            for x in xa..=xb {
                if b.depth.at(x, y).is_some_and(|zt| zt < z_b_m - t) {
                    return Taps::Occluded;
                }
            }
        }
    }
    if valid < 2 {
        Taps::Unknown
    } else {
        Taps::Agree
    }
}

/// Project pixel (u, v) of A into B with every check of geometry.md.
#[must_use]
pub fn project(a: &View<'_>, b: &View<'_>, b_from_a: &Pose, u: u32, v: u32, tol: &Tolerance) -> Projection {
    let Some(z) = a.depth.at(u, v) else { return Projection::NoDepth };
    let Some(plane) = fitted_plane(a.depth, u, v, tol) else { return Projection::Discontinuity };
    let xa = a.k.back_project(f64::from(u), f64::from(v), z);
    let xb = b_from_a.transform_point(xa);
    if xb[2] <= 0.0 {
        return Projection::Behind;
    }
    // A surface that faces away from B is hidden from it by the rest of its
    // own solid, however close B's depth comes (near an edge, the adjacent
    // face is within the tolerance).
    let n_b = b_from_a.transform_vector(surface_normal(a.k, u, v, plane, xa));
    // NaN (a degenerate plane) is not facing either.
    let facing = -dot(n_b, xb);
    if facing.is_nan() || facing <= 0.0 {
        return Projection::BackFacing;
    }
    let Some([ub, vb]) = b.k.project(xb) else { return Projection::Behind };
    let (w, h) = (f64::from(b.k.width), f64::from(b.k.height));
    if !(ub >= 0.0 && ub <= w - 1.0 && vb >= 0.0 && vb <= h - 1.0) {
        return Projection::OutOfView;
    }
    match b_taps(b, ub, vb, xb[2], tol) {
        Taps::Occluded => return Projection::Occluded,
        Taps::Unknown => return Projection::Unknown,
        Taps::Agree => {}
    }
    // Where it lands: back-projected with the local plane's depth at the
    // pixel, whose fit over the 3×3 neighbourhood averages the sensor's
    // noise and quantisation (the visibility tests above keep the measured
    // depth: at object borders the fit is pulled by its neighbours).
    let xf = b_from_a.transform_point(a.k.back_project(f64::from(u), f64::from(v), plane[2]));
    match b.k.project(xf) {
        Some([uf, vf]) if uf >= 0.0 && uf <= w - 1.0 && vf >= 0.0 && vf <= h - 1.0 => {
            Projection::Visible { u: uf, v: vf, z_a_m: z, z_b_m: xf[2] }
        }
        _ => Projection::OutOfView,
    }
}

/// Where pixel (u, v) of A lands in B when [`project`] finds it visible:
/// B's column and row, A's measured depth and the predicted depth in B.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Visible {
    /// Column in B.
    pub u: f64,
    /// Row in B.
    pub v: f64,
    /// Depth in A.
    pub z_a_m: f64,
    /// Predicted depth in B.
    pub z_b_m: f64,
}

/// [`project`]'s answer when it is [`Projection::Visible`], None otherwise,
/// with the same values bit for bit. What the tables need: the checks are
/// pure, so they run cheapest first (the plane fit over the 3×3
/// neighbourhood, the dearest, only for a pixel that is in B's view and not
/// occluded), and which check fails first, which `project` reports, is
/// not computed.
#[must_use]
pub fn project_visible(
    a: &View<'_>,
    b: &View<'_>,
    b_from_a: &Pose,
    u: u32,
    v: u32,
    tol: &Tolerance,
) -> Option<Visible> {
    let z = a.depth.at(u, v)?;
    let xa = a.k.back_project(f64::from(u), f64::from(v), z);
    let xb = b_from_a.transform_point(xa);
    if xb[2] <= 0.0 {
        return None;
    }
    let [ub, vb] = b.k.project(xb)?;
    let (w, h) = (f64::from(b.k.width), f64::from(b.k.height));
    if !(ub >= 0.0 && ub <= w - 1.0 && vb >= 0.0 && vb <= h - 1.0) {
        return None;
    }
    if b_taps(b, ub, vb, xb[2], tol) != Taps::Agree {
        return None;
    }
    let plane = fitted_plane(a.depth, u, v, tol)?;
    let n_b = b_from_a.transform_vector(surface_normal(a.k, u, v, plane, xa));
    let facing = -dot(n_b, xb);
    if facing.is_nan() || facing <= 0.0 {
        return None;
    }
    let xf = b_from_a.transform_point(a.k.back_project(f64::from(u), f64::from(v), plane[2]));
    match b.k.project(xf) {
        Some([uf, vf]) if uf >= 0.0 && uf <= w - 1.0 && vf >= 0.0 && vf <= h - 1.0 => {
            Some(Visible { u: uf, v: vf, z_a_m: z, z_b_m: xf[2] })
        }
        _ => None,
    }
}

/// `b_from_a` of two camera poses in the world.
#[must_use]
pub fn b_from_a(a: &View<'_>, b: &View<'_>) -> Pose {
    b.world_from_camera.inverse() * a.world_from_camera
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The metres of a test image, to edit.
    fn z_m(d: &mut Depth) -> &mut Vec<f32> {
        match &mut d.values {
            DepthValues::Metres(z) => z,
            DepthValues::Millimetres(_) => unreachable!("test images are metres"),
        }
    }
    use donkit_schemas::geom::Quat;

    fn plane_depth(w: u32, h: u32, k: &Intrinsics, cam: &Pose, plane_z: f64) -> Depth {
        // Depth of the world plane z = plane_z seen by `cam`.
        let mut z_m = Vec::new();
        for v in 0..h {
            for u in 0..w {
                let d = cam.transform_vector(k.back_project(f64::from(u), f64::from(v), 1.0));
                let t = (plane_z - cam.translation[2]) / d[2];
                z_m.push(if t > 0.0 { t as f32 } else { f32::NAN });
            }
        }
        Depth::metres(w, h, z_m)
    }

    #[test]
    fn a_plane_seen_from_two_cameras_matches_exactly() {
        let k = Intrinsics::new(64, 48, 60.0, 60.0, 31.7, 23.4);
        let ca = Pose::look_at([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        let cb = Pose::look_at([0.2, 0.1, 0.9], [0.02, 0.0, 0.0], [0.0, 1.0, 0.0]);
        let (da, db) = (plane_depth(64, 48, &k, &ca, 0.0), plane_depth(64, 48, &k, &cb, 0.0));
        let (a, b) =
            (View { k: &k, world_from_camera: ca, depth: &da }, View { k: &k, world_from_camera: cb, depth: &db });
        let rel = b_from_a(&a, &b);
        let tol = Tolerance::default();
        let mut vis = 0;
        for v in 1..47 {
            for u in 1..63 {
                if let Projection::Visible { u: ub, v: vb, .. } = project(&a, &b, &rel, u, v, &tol) {
                    // Ground truth: intersect B's ray with the plane and compare the world points.
                    let pa = ca.transform_point(k.back_project(f64::from(u), f64::from(v), da.at(u, v).unwrap()));
                    let pb_dir = cb.transform_vector(k.back_project(ub, vb, 1.0));
                    let t = -cb.translation[2] / pb_dir[2];
                    let pb = [cb.translation[0] + t * pb_dir[0], cb.translation[1] + t * pb_dir[1], 0.0];
                    assert!((pa[0] - pb[0]).abs() < 1e-5 && (pa[1] - pb[1]).abs() < 1e-5);
                    vis += 1;
                }
            }
        }
        assert!(vis > 1500, "{vis}");
    }

    #[test]
    fn occlusion_behind_and_discontinuity() {
        let k = Intrinsics::new(32, 24, 30.0, 30.0, 15.5, 11.5);
        let ca = Pose::look_at([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        let da = plane_depth(32, 24, &k, &ca, 0.0);
        // B sees the same plane, but a box 30 cm in front covers its centre.
        let mut db = da.clone();
        for v in 8..16 {
            for u in 10..22 {
                z_m(&mut db)[(v * 32 + u) as usize] = 0.7;
            }
        }
        let (a, b) =
            (View { k: &k, world_from_camera: ca, depth: &da }, View { k: &k, world_from_camera: ca, depth: &db });
        let rel = b_from_a(&a, &b);
        let tol = Tolerance::default();
        assert_eq!(project(&a, &b, &rel, 16, 12, &tol), Projection::Occluded);
        assert!(matches!(project(&a, &b, &rel, 3, 3, &tol), Projection::Visible { .. }));
        // A camera above the plane looking up (optical axis = world +z): the plane is behind it.
        let away = View { k: &k, world_from_camera: Pose::new(Quat::IDENTITY, [0.0, 0.0, 1.5]), depth: &db };
        let rel2 = b_from_a(&a, &away);
        assert_eq!(project(&a, &away, &rel2, 16, 12, &tol), Projection::Behind);
        // A depth edge in A is a discontinuity; a slanted plane is not.
        let mut de = da.clone();
        for v in 0..24 {
            for u in 16..32 {
                z_m(&mut de)[(v * 32 + u) as usize] -= 0.2;
            }
        }
        let e = View { k: &k, world_from_camera: ca, depth: &de };
        assert_eq!(project(&e, &b, &b_from_a(&e, &b), 16, 12, &tol), Projection::Discontinuity);
        let cs = Pose::look_at([0.5, 0.0, 0.6], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        let ds = plane_depth(32, 24, &k, &cs, 0.0);
        assert!(fits_plane(&ds, 16, 12, &tol), "slanted plane is smooth");
        // Holes: fewer than two valid taps is unknown.
        let mut dh = da.clone();
        z_m(&mut dh).fill(f32::NAN);
        let h = View { k: &k, world_from_camera: ca, depth: &dh };
        assert_eq!(project(&a, &h, &b_from_a(&a, &h), 16, 12, &tol), Projection::Unknown);
    }

    #[test]
    fn a_surface_facing_away_from_b_is_hidden_even_where_depths_agree() {
        // A looks down on the plane z = 0; B looks up at it from below, at
        // grazing and steep angles: its depth of the plane agrees with every
        // projected point (as the adjacent face of a box does near an edge),
        // but it sees the plane's back.
        let k = Intrinsics::new(32, 24, 30.0, 30.0, 15.5, 11.5);
        let ca = Pose::look_at([0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        let da = plane_depth(32, 24, &k, &ca, 0.0);
        let a = View { k: &k, world_from_camera: ca, depth: &da };
        let tol = Tolerance::default();
        for eye in [[0.1, 0.0, -1.0], [0.8, 0.2, -0.15]] {
            let cb = Pose::look_at(eye, [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
            let db = plane_depth(32, 24, &k, &cb, 0.0);
            let b = View { k: &k, world_from_camera: cb, depth: &db };
            let rel = b_from_a(&a, &b);
            let mut hidden = 0;
            for v in 1..23 {
                for u in 1..31 {
                    let r = project(&a, &b, &rel, u, v, &tol);
                    assert!(!matches!(r, Projection::Visible { .. }), "{eye:?} ({u}, {v}): {r:?}");
                    hidden += usize::from(r == Projection::BackFacing);
                }
            }
            assert!(hidden > 600, "{eye:?}: {hidden}");
        }
        // The same plane from above stays visible (as everywhere in a_plane_seen_from_two_cameras_matches_exactly).
        let k2 = Intrinsics::new(64, 48, 60.0, 60.0, 31.7, 23.4);
        let da2 = plane_depth(64, 48, &k2, &ca, 0.0);
        let a2 = View { k: &k2, world_from_camera: ca, depth: &da2 };
        let cg = Pose::look_at([0.2, 0.1, 0.9], [0.02, 0.0, 0.0], [0.0, 1.0, 0.0]);
        let dg = plane_depth(64, 48, &k2, &cg, 0.0);
        let g = View { k: &k2, world_from_camera: cg, depth: &dg };
        let r = project(&a2, &g, &b_from_a(&a2, &g), 32, 24, &tol);
        assert!(matches!(r, Projection::Visible { .. }), "{r:?}");
    }

    #[test]
    fn project_visible_is_projects_visible_answer_for_every_pixel() {
        // A plane with a raised block and holes in A; B from several poses
        // (tilted, shifted, from below, behind), with an occluder and holes:
        // every outcome of `project` occurs, and `project_visible` agrees
        // with it at every pixel, bit for bit where visible.
        let k = Intrinsics::new(48, 36, 45.0, 45.0, 23.5, 17.5);
        let ca = Pose::look_at([0.05, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]);
        let mut da = plane_depth(48, 36, &k, &ca, 0.0);
        for v in 10..22 {
            for u in 14..30 {
                z_m(&mut da)[(v * 48 + u) as usize] -= 0.15;
            }
        }
        for i in (0..z_m(&mut da).len()).step_by(37) {
            z_m(&mut da)[i] = f32::NAN;
        }
        let a = View { k: &k, world_from_camera: ca, depth: &da };
        let tol = Tolerance::default();
        let mut seen = std::collections::BTreeSet::new();
        let eyes = [[0.2, 0.1, 0.9], [0.5, -0.2, 0.7], [0.1, 0.0, -1.0], [0.0, 0.6, 0.5], [-0.3, 0.0, 1.2]];
        for (e, eye) in eyes.into_iter().enumerate() {
            let cb = Pose::look_at(eye, [0.02, 0.0, 0.0], [0.0, 1.0, 0.0]);
            let mut db = plane_depth(48, 36, &k, &cb, 0.0);
            for v in 5..15 {
                for u in 30..44 {
                    z_m(&mut db)[(v * 48 + u) as usize] *= 0.6;
                }
            }
            for i in (0..z_m(&mut db).len()).step_by(29) {
                z_m(&mut db)[i] = f32::NAN;
            }
            let b = View { k: &k, world_from_camera: cb, depth: &db };
            let rel = b_from_a(&a, &b);
            for v in 0..36 {
                for u in 0..48 {
                    let full = project(&a, &b, &rel, u, v, &tol);
                    seen.insert(format!("{:?}", std::mem::discriminant(&full)));
                    let want = match full {
                        Projection::Visible { u, v, z_a_m, z_b_m } => Some(Visible { u, v, z_a_m, z_b_m }),
                        _ => None,
                    };
                    assert_eq!(project_visible(&a, &b, &rel, u, v, &tol), want, "pose {e} ({u}, {v}): {full:?}");
                }
            }
        }
        assert!(seen.len() >= 6, "outcomes covered: {seen:?}");
    }

    #[test]
    fn millimetres_read_as_their_f32_metres_for_every_value() {
        let d = Depth::millimetres(65536, 1, (0..=u16::MAX).collect());
        let m = d.to_metres();
        for mm in 0..=u16::MAX {
            let want = if mm == 0 { None } else { Some(f64::from(f32::from(mm) / 1000.0)) };
            assert_eq!(d.at(u32::from(mm), 0).map(f64::to_bits), want.map(f64::to_bits), "{mm} mm");
            let as_metres = Depth::metres(1, 1, vec![m[usize::from(mm)]]);
            assert_eq!(as_metres.at(0, 0).map(f64::to_bits), want.map(f64::to_bits), "{mm} mm as a 32FC1 copy");
        }
        assert_eq!(d.bytes(), 2 * 65536);
    }
}
