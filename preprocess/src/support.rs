//! The dominant support plane of a scene (table or bin floor) by RANSAC
//! on back-projected depth in the world frame, and the object test: a point
//! is on an object when it lies more than a threshold above the plane, on
//! the side the cameras look from. No labels needed.

use crate::rng::PairRng;
use donkit_schemas::geom::{cross, dot, normalize, sub};

/// A plane `n·x + d = 0` with unit normal `n` pointing towards the cameras.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    /// Unit normal.
    pub n: [f64; 3],
    /// Offset.
    pub d: f64,
    /// Inliers of the fit.
    pub inliers: usize,
}

impl Plane {
    /// Signed height of `p` above the plane (positive towards the cameras).
    #[inline]
    #[must_use]
    pub fn height(&self, p: [f64; 3]) -> f64 {
        dot(self.n, p) + self.d
    }
}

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
}
