//! The relative motion of a frame pair as its depth shows it: projective
//! point-to-plane ICP (each of A's points carried into B, paired with B's
//! surface at the pixel it lands on, the squared distance along B's normal
//! minimised), started from the transforms' motion. What the data says,
//! independent of the stamps and the hand-eye calibration, for the checks
//! to hold the transforms against.

#![allow(
    clippy::cast_precision_loss,
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    reason = "pixel indices convert between integers and floats within image bounds"
)]

use crate::geometric::Depth;
use donkit_schemas::calib::Intrinsics;
use donkit_schemas::geom::{Pose, Quat};

/// A measured motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measured {
    /// `b_from_a`.
    pub b_from_a: Pose,
    /// Points paired in the last iteration.
    pub inliers: usize,
    /// Their RMS distance along B's normals, m.
    pub rms_m: f64,
}

/// The local plane of the depth around (x, y): z ≈ c0 + c1 (u − x) + c2 (v − y)
/// by least squares over the 5×5 pixels on the same surface (within 2 %),
/// which averages the sensor's quantisation (1 mm steps on a slope bias
/// point-to-plane alignment along the motion). `None` at edges and holes.
#[must_use]
pub fn local_plane(d: &Depth, x: u32, y: u32) -> Option<[f64; 3]> {
    if x < 2 || y < 2 || x + 2 >= d.width || y + 2 >= d.height {
        return None;
    }
    let z = d.at(x, y)?;
    let (mut s, mut n) = ([0.0f64; 3], 0u32);
    let mut suu = 0.0;
    let mut svv = 0.0;
    let mut suv = 0.0;
    let (mut su, mut sv) = (0.0, 0.0);
    for dv in -2i32..=2 {
        for du in -2i32..=2 {
            let zn = d.at(x.checked_add_signed(du)?, y.checked_add_signed(dv)?)?;
            if (zn - z).abs() > 0.02 * z {
                return None;
            }
            let (fu, fv) = (f64::from(du), f64::from(dv));
            s[0] += zn;
            s[1] += zn * fu;
            s[2] += zn * fv;
            su += fu;
            sv += fv;
            suu += fu * fu;
            svv += fv * fv;
            suv += fu * fv;
            n += 1;
        }
    }
    // A full symmetric 5×5 window: the normal equations are diagonal.
    debug_assert!(su == 0.0 && sv == 0.0 && suv == 0.0);
    Some([s[0] / f64::from(n), s[1] / suu, s[2] / svv])
}

/// B's surface at pixel (x, y) from its local plane: its point and its
/// normal (toward the camera).
/// A point of B's surface and its unit normal (toward the camera).
pub(super) type Surface = ([f64; 3], [f64; 3]);

pub(super) fn surface(k: &Intrinsics, d: &Depth, x: u32, y: u32) -> Option<Surface> {
    let [z, dz_du, dz_dv] = local_plane(d, x, y)?;
    let (fx, fy) = (f64::from(x), f64::from(y));
    let q = k.back_project(fx, fy, z);
    let r = k.back_project(fx + 1.0, fy, z + dz_du);
    let l = k.back_project(fx - 1.0, fy, z - dz_du);
    let dn = k.back_project(fx, fy + 1.0, z + dz_dv);
    let up = k.back_project(fx, fy - 1.0, z - dz_dv);
    let a = [r[0] - l[0], r[1] - l[1], r[2] - l[2]];
    let b = [dn[0] - up[0], dn[1] - up[1], dn[2] - up[2]];
    let mut n = [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
    let len = (n[0] * n[0] + n[1] * n[1] + n[2] * n[2]).sqrt();
    if len.is_nan() || len <= 0.0 {
        return None;
    }
    if n[0] * q[0] + n[1] * q[1] + n[2] * q[2] > 0.0 {
        n = [-n[0], -n[1], -n[2]];
    }
    Some((q, [n[0] / len, n[1] / len, n[2] / len]))
}

/// Solve the 6×6 system `a x = b` (Gaussian elimination, partial pivoting).
pub(super) fn solve6(mut a: [[f64; 6]; 6], mut b: [f64; 6]) -> Option<[f64; 6]> {
    for c in 0..6 {
        let p = (c..6).max_by(|&i, &j| a[i][c].abs().total_cmp(&a[j][c].abs()))?;
        if a[p][c].abs() < 1e-12 {
            return None;
        }
        a.swap(c, p);
        b.swap(c, p);
        let pivot = a[c];
        for r in c + 1..6 {
            let f = a[r][c] / pivot[c];
            for (x, p) in a[r][c..].iter_mut().zip(&pivot[c..]) {
                *x -= f * p;
            }
            b[r] -= f * b[c];
        }
    }
    let mut x = [0.0; 6];
    for c in (0..6).rev() {
        let s: f64 = (c + 1..6).map(|k| a[c][k] * x[k]).sum();
        x[c] = (b[c] - s) / a[c][c];
    }
    Some(x)
}

/// Align A's points (`points_a`, in A's camera frame) to B's depth,
/// starting from `init` (`b_from_a`). `None` when too few points pair.
#[must_use]
pub fn align(points_a: &[[f64; 3]], kb: &Intrinsics, db: &Depth, init: Pose) -> Option<Measured> {
    let mut t = init;
    // Distances beyond which a pairing is an outlier, coarse to fine.
    let thresholds = [0.03, 0.03, 0.02, 0.015, 0.01, 0.01, 0.006, 0.006, 0.004, 0.004, 0.004, 0.004];
    let mut last = (0usize, 0.0f64);
    // B's surface at a pixel, computed once per pixel: the points land on
    // nearly the same pixels from one iteration to the next.
    let mut surfaces: std::collections::HashMap<u32, Option<Surface>> =
        std::collections::HashMap::with_capacity(points_a.len() * 2);
    for &thr in &thresholds {
        let mut h = [[0.0f64; 6]; 6];
        let mut g = [0.0f64; 6];
        let (mut n, mut ss) = (0usize, 0.0f64);
        for x in points_a {
            let p = t.transform_point(*x);
            if p[2] <= 0.0 {
                continue;
            }
            let Some(uv) = kb.project(p) else { continue };
            let (u, v) = (uv[0].round(), uv[1].round());
            if !(u >= 0.0 && v >= 0.0 && u < f64::from(kb.width) && v < f64::from(kb.height)) {
                continue;
            }
            let (u, v) = (u as u32, v as u32);
            let Some((q, nq)) = *surfaces.entry(v * kb.width + u).or_insert_with(|| surface(kb, db, u, v)) else {
                continue;
            };
            let r = nq[0] * (p[0] - q[0]) + nq[1] * (p[1] - q[1]) + nq[2] * (p[2] - q[2]);
            if r.abs() > thr {
                continue;
            }
            let c = [p[1] * nq[2] - p[2] * nq[1], p[2] * nq[0] - p[0] * nq[2], p[0] * nq[1] - p[1] * nq[0]];
            let j = [c[0], c[1], c[2], nq[0], nq[1], nq[2]];
            for a in 0..6 {
                g[a] -= j[a] * r;
                for b in 0..6 {
                    h[a][b] += j[a] * j[b];
                }
            }
            n += 1;
            ss += r * r;
        }
        if n < 50 {
            return None;
        }
        last = (n, (ss / n as f64).sqrt());
        let xi = solve6(h, g)?;
        let w = [xi[0], xi[1], xi[2]];
        let angle = (w[0] * w[0] + w[1] * w[1] + w[2] * w[2]).sqrt();
        let rot = if angle > 0.0 { Quat::from_axis_angle(w, angle) } else { Quat::IDENTITY };
        t = Pose::new(rot, [xi[3], xi[4], xi[5]]) * t;
    }
    Some(Measured { b_from_a: t, inliers: last.0, rms_m: last.1 })
}
