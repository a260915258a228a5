//! The dominant support plane of a scene (table or bin floor) by RANSAC
//! on back-projected depth in the world frame, and the object test: a point
//! is on an object when it lies more than a threshold above the plane, on
//! the side the cameras look from. No labels needed.

#![allow(
    clippy::cast_precision_loss,
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    clippy::cast_possible_wrap,
    clippy::cast_lossless,
    reason = "pixel strides and point counts convert to f64 for the geometry"
)]

use donkit_schemas::geom::{cross, dot, normalize, sub};
use donkit_views::rng::PairRng;

pub use donkit_format::manifest::{Plane, Support, Wall};
pub use donkit_format::settings::SupportSettings;

/// RANSAC over `points` (world frame): `iters` random triples, inliers
/// within `threshold_m`, then a least-squares refit on the inliers. The
/// normal is oriented towards `viewpoint` (e.g. the mean camera centre).
/// Deterministic for a given `rng`.
#[must_use]
pub fn ransac_plane(
    points: &[[f64; 3]],
    iters: u32,
    threshold_m: f64,
    viewpoint: [f64; 3],
    rng: &mut PairRng,
) -> Option<Plane> {
    if points.len() < 3 {
        return None;
    }
    let mut best: Option<([f64; 3], f64, usize)> = None;
    for _ in 0..iters {
        let i = rng.randint(0, points.len() as i64) as usize;
        let j = rng.randint(0, points.len() as i64) as usize;
        let k = rng.randint(0, points.len() as i64) as usize;
        let c = cross(sub(points[j], points[i]), sub(points[k], points[i]));
        if dot(c, c) < 1e-18 {
            continue;
        }
        let n = normalize(c);
        let d = -dot(n, points[i]);
        let count = points.iter().filter(|p| (dot(n, **p) + d).abs() <= threshold_m).count();
        if best.is_none_or(|b| count > b.2) {
            best = Some((n, d, count));
        }
    }
    let (n0, d0, _) = best?;
    // Least-squares refit on the inliers: normal = smallest eigenvector of the covariance.
    let inl: Vec<[f64; 3]> = points.iter().copied().filter(|p| (dot(n0, *p) + d0).abs() <= threshold_m).collect();
    let m = inl.len() as f64;
    let c = inl.iter().fold([0.0; 3], |a, p| [a[0] + p[0] / m, a[1] + p[1] / m, a[2] + p[2] / m]);
    let mut cov = [[0.0f64; 3]; 3];
    for p in &inl {
        let q = sub(*p, c);
        for r in 0..3 {
            for s in 0..3 {
                cov[r][s] += q[r] * q[s];
            }
        }
    }
    // Power iteration on (tr·I − cov) converges to the smallest eigenvector of cov.
    let tr = cov[0][0] + cov[1][1] + cov[2][2];
    let mut n = n0;
    for _ in 0..64 {
        let x = [
            (tr - cov[0][0]) * n[0] - cov[0][1] * n[1] - cov[0][2] * n[2],
            -cov[1][0] * n[0] + (tr - cov[1][1]) * n[1] - cov[1][2] * n[2],
            -cov[2][0] * n[0] - cov[2][1] * n[1] + (tr - cov[2][2]) * n[2],
        ];
        n = normalize(x);
    }
    let mut d = -dot(n, c);
    if dot(n, viewpoint) + d < 0.0 {
        n = [-n[0], -n[1], -n[2]];
        d = -d;
    }
    let inliers = points.iter().filter(|p| (dot(n, **p) + d).abs() <= threshold_m).count();
    Some(Plane { n, d, inliers })
}

/// Fit the support model to world points: RANSAC for the floor, then
/// repeatedly RANSAC for vertical planes (containing the floor normal) among
/// the points above it, kept as walls when their inliers run without gaps
/// for at least `wall_min_extent_m` and (nearly) all other points above the
/// floor lie on one side (a plane grazing a heap of objects has points on
/// both).
#[must_use]
pub fn fit_support(
    points: &[[f64; 3]],
    s: &SupportSettings,
    viewpoint: [f64; 3],
    rng: &mut PairRng,
) -> Option<Support> {
    let floor = ransac_plane(points, s.ransac_iters, s.plane_threshold_m, viewpoint, rng)?;
    let mut above: Vec<[f64; 3]> = points.iter().copied().filter(|p| floor.height(*p) > s.object_height_m).collect();
    let min_inliers = (points.len() / 100).max(30);
    let mut walls = Vec::new();
    // Each round takes the best vertical plane; short ones (object faces)
    // leave the working set without becoming walls.
    for _ in 0..4 * s.max_walls {
        if walls.len() >= s.max_walls || above.len() < min_inliers {
            break;
        }
        let mut best: Option<([f64; 3], f64, usize)> = None;
        for _ in 0..s.ransac_iters {
            let i = rng.randint(0, above.len() as i64) as usize;
            let j = rng.randint(0, above.len() as i64) as usize;
            let t = sub(above[j], above[i]);
            // Horizontal part of the direction between the two samples.
            let th = sub(t, scale(floor.n, dot(t, floor.n)));
            if dot(th, th) < 1e-4 {
                continue;
            }
            let n = normalize(cross(th, floor.n));
            let d = -dot(n, above[i]);
            let count = above.iter().filter(|p| (dot(n, **p) + d).abs() <= s.plane_threshold_m).count();
            if best.is_none_or(|b| count > b.2) {
                best = Some((n, d, count));
            }
        }
        let Some((n, d, count)) = best else { break };
        if count < min_inliers {
            break;
        }
        let axis = normalize(cross(floor.n, n));
        let mut along: Vec<f64> =
            above.iter().filter(|p| (dot(n, **p) + d).abs() <= s.plane_threshold_m).map(|p| dot(axis, *p)).collect();
        along.sort_by(f64::total_cmp);
        // The longest contiguous run: a wall has no gaps, a plane that
        // happens to graze several objects of a heap does.
        let (mut lo, mut hi, mut start) = (along[0], along[0], 0);
        for i in 1..=along.len() {
            if i == along.len() || along[i] - along[i - 1] > s.wall_max_gap_m {
                if along[i - 1] - along[start] > hi - lo {
                    (lo, hi) = (along[start], along[i - 1]);
                }
                start = i;
            }
        }
        // A wall bounds the heap: (nearly) everything above the floor is on one side of it.
        let (mut front, mut back) = (0usize, 0usize);
        for p in &above {
            let h = dot(n, *p) + d;
            if h > s.wall_band_m {
                front += 1;
            } else if h < -s.wall_band_m {
                back += 1;
            }
        }
        let bounds = front.min(back) as f64 <= 0.03 * (front + back) as f64;
        if hi - lo < s.wall_min_extent_m || !bounds {
            above.retain(|p| (dot(n, *p) + d).abs() > s.plane_threshold_m);
            continue;
        }
        above.retain(|p| (dot(n, *p) + d).abs() > s.wall_band_m);
        walls.push(Wall { n, d, axis, range_m: [lo, hi], inliers: count });
    }
    Some(Support { floor, walls, object_height_m: s.object_height_m, wall_band_m: s.wall_band_m })
}

fn scale(a: [f64; 3], k: f64) -> [f64; 3] {
    [a[0] * k, a[1] * k, a[2] * k]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_floor_under_clutter() {
        let mut rng = PairRng::from_key([3; 32]);
        let mut pts = Vec::new();
        // A tilted floor z = 0.02 + 0.01x, with 1 mm noise, and boxes on it.
        for i in 0..4000 {
            let (x, y) = ((i % 80) as f64 / 80.0 - 0.5, (i / 80) as f64 / 50.0 - 0.5);
            let noise = rng.uniform(-0.001, 0.001);
            pts.push([x, y, 0.02 + 0.01 * x + noise]);
        }
        for i in 0..1500 {
            let (x, y) = ((i % 30) as f64 / 100.0, (i / 30) as f64 / 100.0);
            pts.push([x, y, 0.08]);
        }
        let p = ransac_plane(&pts, 200, 0.004, [0.0, 0.0, 1.0], &mut rng).unwrap();
        assert!(p.n[2] > 0.99, "normal points up: {:?}", p.n);
        assert!(p.inliers >= 3900 && p.inliers < 4100, "{}", p.inliers);
        assert!(p.height([0.1, 0.1, 0.08]) > 0.05);
        assert!(p.height([0.0, 0.0, 0.02]).abs() < 0.002);
    }

    #[test]
    fn bin_walls_are_not_objects_but_boxes_are() {
        let mut rng = PairRng::from_key([5; 32]);
        let mut pts = Vec::new();
        // Floor 60 x 40 cm at z = 0.02, walls 12 cm high along its four sides, a box 8 cm high.
        for i in 0..60 {
            for j in 0..40 {
                pts.push([f64::from(i) / 100.0 - 0.3, f64::from(j) / 100.0 - 0.2, 0.02]);
            }
        }
        for i in 0..60 {
            for h in 1..12 {
                let z = 0.02 + f64::from(h) / 100.0;
                pts.push([f64::from(i) / 100.0 - 0.3, -0.2, z]);
                pts.push([f64::from(i) / 100.0 - 0.3, 0.2, z]);
            }
        }
        for j in 0..40 {
            for h in 1..12 {
                let z = 0.02 + f64::from(h) / 100.0;
                pts.push([-0.3, f64::from(j) / 100.0 - 0.2, z]);
                pts.push([0.3, f64::from(j) / 100.0 - 0.2, z]);
            }
        }
        for i in 0..10 {
            for j in 0..10 {
                pts.push([f64::from(i) / 100.0, f64::from(j) / 100.0, 0.10]);
            }
        }
        let s = SupportSettings::default();
        let sup = fit_support(&pts, &s, [0.0, 0.0, 1.0], &mut rng).unwrap();
        assert!(sup.floor.n[2] > 0.99);
        assert_eq!(sup.walls.len(), 4, "{:?}", sup.walls);
        assert!(sup.is_object([0.05, 0.05, 0.10]));
        assert!(!sup.is_object([0.0, -0.2, 0.1]), "wall");
        assert!(!sup.is_object([0.3, 0.0, 0.14]), "rim");
        assert!(!sup.is_object([0.0, 0.0, 0.025]), "floor");
    }
}
