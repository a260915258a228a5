//! 3×3 homographies on 2-D points (column vectors, row-major storage) and
//! the two pixel conventions: idx (pixel centre at integers: OpenCV,
//! `align_corners=True`) and cont (pixel i covers [i, i+1): torchvision,
//! Pillow). `cont = idx + 0.5`. All maths is done in cont; storage is idx.

/// A 3×3 matrix, row-major, acting on column vectors.
pub type Mat3 = [[f64; 3]; 3];

/// The identity.
pub const IDENTITY: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// `a · b`.
#[must_use]
pub fn mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, x) in row.iter_mut().enumerate() {
            *x = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    m
}

/// The inverse (adjugate / determinant); `None` if singular.
#[must_use]
pub fn inverse(m: &Mat3) -> Option<Mat3> {
    let c = |r0: usize, r1: usize, c0: usize, c1: usize| m[r0][c0] * m[r1][c1] - m[r0][c1] * m[r1][c0];
    let a00 = c(1, 2, 1, 2);
    let a01 = -c(0, 2, 1, 2);
    let a02 = c(0, 1, 1, 2);
    let a10 = -c(1, 2, 0, 2);
    let a11 = c(0, 2, 0, 2);
    let a12 = -c(0, 1, 0, 2);
    let a20 = c(1, 2, 0, 1);
    let a21 = -c(0, 2, 0, 1);
    let a22 = c(0, 1, 0, 1);
    let det = m[0][0] * a00 + m[0][1] * a10 + m[0][2] * a20;
    if det.abs() < 1e-300 || !det.is_finite() {
        return None;
    }
    let d = 1.0 / det;
    Some([[a00 * d, a01 * d, a02 * d], [a10 * d, a11 * d, a12 * d], [a20 * d, a21 * d, a22 * d]])
}

/// Apply to a point; `None` when the point maps to infinity or behind (w ≤ 0).
#[inline]
#[must_use]
pub fn apply(m: &Mat3, p: [f64; 2]) -> Option<[f64; 2]> {
    // An affine map (last row exactly [0, 0, 1]) of a finite point: `w` is
    // exactly 1 (0·x = ±0, ±0 + ±0 + 1 = 1) and x / 1 = x, so skipping the
    // divisions gives the same bits as the general path below.
    if m[2] == [0.0, 0.0, 1.0] && p[0].is_finite() && p[1].is_finite() {
        return Some([m[0][0] * p[0] + m[0][1] * p[1] + m[0][2], m[1][0] * p[0] + m[1][1] * p[1] + m[1][2]]);
    }
    let w = m[2][0] * p[0] + m[2][1] * p[1] + m[2][2];
    if w <= 1e-12 || !w.is_finite() {
        return None;
    }
    Some([(m[0][0] * p[0] + m[0][1] * p[1] + m[0][2]) / w, (m[1][0] * p[0] + m[1][1] * p[1] + m[1][2]) / w])
}

/// Scaled so that `m[2][2] = 1`.
#[must_use]
pub fn normalized(m: &Mat3) -> Mat3 {
    let s = m[2][2];
    let mut o = *m;
    for row in &mut o {
        for x in row.iter_mut() {
            *x /= s;
        }
    }
    o
}

/// Translation by (tx, ty).
#[must_use]
pub fn translation(tx: f64, ty: f64) -> Mat3 {
    [[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]]
}

/// A cont-convention map as an idx-convention map: `T(−0.5) · M · T(+0.5)`.
#[must_use]
pub fn cont_to_idx(m: &Mat3) -> Mat3 {
    normalized(&mul(&translation(-0.5, -0.5), &mul(m, &translation(0.5, 0.5))))
}

/// Solve the 8×8 linear system of a homography through 4 point pairs
/// (`from[i] → to[i]`), by Gaussian elimination with partial pivoting.
/// With exactly four pairs this equals torchvision's least-squares solution
/// in `_get_perspective_coeffs` (the system is square and, for a valid
/// quadrilateral, regular).
#[must_use]
pub fn homography_from_points(from: &[[f64; 2]; 4], to: &[[f64; 2]; 4]) -> Option<Mat3> {
    let mut a = [[0.0f64; 9]; 8];
    for i in 0..4 {
        let [x, y] = from[i];
        let [u, v] = to[i];
        a[2 * i] = [x, y, 1.0, 0.0, 0.0, 0.0, -u * x, -u * y, u];
        a[2 * i + 1] = [0.0, 0.0, 0.0, x, y, 1.0, -v * x, -v * y, v];
    }
    for col in 0..8 {
        let piv = (col..8).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[piv][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, piv);
        for r in 0..8 {
            if r != col {
                let f = a[r][col] / a[col][col];
                if f != 0.0 {
                    let pivot_row = a[col];
                    for (x, p) in a[r].iter_mut().zip(pivot_row).skip(col) {
                        *x -= f * p;
                    }
                }
            }
        }
    }
    let h: Vec<f64> = (0..8).map(|i| a[i][8] / a[i][i]).collect();
    Some([[h[0], h[1], h[2]], [h[3], h[4], h[5]], [h[6], h[7], 1.0]])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_roundtrip() {
        let m = [[1.2, 0.1, 3.0], [-0.2, 0.9, 1.0], [0.001, 0.002, 1.0]];
        let i = inverse(&m).unwrap();
        let p = [10.0, 20.0];
        let q = apply(&i, apply(&m, p).unwrap()).unwrap();
        assert!((q[0] - p[0]).abs() < 1e-9 && (q[1] - p[1]).abs() < 1e-9);
    }

    #[test]
    fn homography_through_points() {
        let from = [[0.0, 0.0], [99.0, 0.0], [99.0, 79.0], [0.0, 79.0]];
        let to = [[3.0, 5.0], [95.0, 1.0], [97.0, 77.0], [1.0, 70.0]];
        let h = homography_from_points(&from, &to).unwrap();
        for i in 0..4 {
            let q = apply(&h, from[i]).unwrap();
            assert!((q[0] - to[i][0]).abs() < 1e-9 && (q[1] - to[i][1]).abs() < 1e-9);
        }
    }

    #[test]
    fn idx_cont_conversion() {
        // A pure scale by 2 in cont maps idx pixel 0 (cont 0.5) to cont 1.0 = idx 0.5.
        let s = [[2.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 1.0]];
        let q = apply(&cont_to_idx(&s), [0.0, 0.0]).unwrap();
        assert!((q[0] - 0.5).abs() < 1e-12 && (q[1] - 0.5).abs() < 1e-12);
    }
}
