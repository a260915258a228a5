//! The match and geometric tables: dtypes, shapes, ranges, counts.

use super::problems::{Problem, Problems};

/// Tolerance of coordinates against their image bounds, px (float32 rounding).
pub(super) const RANGE_TOL_PX: f64 = 1e-3;
use donkit_format::npy::{parse_npz, Array, Dtype};
use std::collections::BTreeMap;

// ---------------------------------------------------------------------------
// Tables.

/// Which kind of table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TableKind {
    /// `matches/<scene>.npz`.
    Matches,
    /// `geometric/<scene>.npz`.
    Geometric,
}

fn want_array<'a>(
    file: &str,
    arrays: &'a BTreeMap<String, Array>,
    name: &str,
    dtype: Dtype,
    rank: usize,
    pr: &mut Problems,
) -> Option<&'a Array> {
    let Some(a) = arrays.get(name) else {
        pr.add(file, name, "missing");
        return None;
    };
    if a.dtype != dtype || a.shape.len() != rank {
        pr.add(file, name, format!("{} {:?}, expected {} of rank {rank}", a.dtype.descr(), a.shape, dtype.descr()));
        return None;
    }
    Some(a)
}

/// Check a match or geometric table; `dims[i]` is the (width, height) of
/// frame `i` of the scene (None when unknown).
#[must_use]
pub fn check_table(file: &str, bytes: &[u8], kind: TableKind, dims: &[Option<(u32, u32)>]) -> Vec<Problem> {
    let mut pr = Problems(Vec::new());
    let arrays: BTreeMap<String, Array> = match parse_npz(bytes) {
        Ok(v) => v.into_iter().collect(),
        Err(e) => {
            pr.add(file, "", e.to_string());
            return pr.0;
        }
    };
    if arrays.is_empty() {
        pr.add(file, "", "no arrays (not a stored .npz)");
        return pr.0;
    }
    let fa = want_array(file, &arrays, "frame_a", Dtype::I32, 1, &mut pr);
    let fb = want_array(file, &arrays, "frame_b", Dtype::I32, 1, &mut pr);
    let ua = want_array(file, &arrays, "uv_a", Dtype::F32, 3, &mut pr);
    let ub = want_array(file, &arrays, "uv_b", Dtype::F32, 3, &mut pr);
    let (Some(fa), Some(fb), Some(ua), Some(ub)) = (fa, fb, ua, ub) else { return pr.0 };
    let m = fa.shape[0];
    let k = ua.shape[1];
    let mut shapes_ok = true;
    let mut shape = |name: &str, a: &Array, want: &[usize], pr: &mut Problems| {
        if a.shape != want {
            pr.add(file, name, format!("shape {:?}, expected {want:?}", a.shape));
            shapes_ok = false;
        }
    };
    shape("frame_b", fb, &[m], &mut pr);
    shape("uv_a", ua, &[m, k, 2], &mut pr);
    shape("uv_b", ub, &[m, k, 2], &mut pr);
    let extra = match kind {
        TableKind::Matches => {
            let za = want_array(file, &arrays, "z_a", Dtype::F32, 2, &mut pr);
            let zb = want_array(file, &arrays, "z_b", Dtype::F32, 2, &mut pr);
            let valid = want_array(file, &arrays, "valid", Dtype::Bool, 2, &mut pr);
            let motion = want_array(file, &arrays, "motion", Dtype::F64, 2, &mut pr);
            let (Some(za), Some(zb), Some(valid), Some(motion)) = (za, zb, valid, motion) else { return pr.0 };
            shape("z_a", za, &[m, k], &mut pr);
            shape("z_b", zb, &[m, k], &mut pr);
            shape("valid", valid, &[m, k], &mut pr);
            shape("motion", motion, &[m, 3], &mut pr);
            Some((za, zb, valid, motion))
        }
        TableKind::Geometric => None,
    };
    let count = match kind {
        TableKind::Geometric => {
            let Some(c) = want_array(file, &arrays, "count", Dtype::I32, 1, &mut pr) else { return pr.0 };
            shape("count", c, &[m], &mut pr);
            Some(c)
        }
        TableKind::Matches => None,
    };
    if !shapes_ok {
        return pr.0;
    }
    let frames = |a: &Array| a.as_i32().unwrap_or_default().into_iter().map(i64::from).collect::<Vec<i64>>();
    let (fa, fb) = (frames(fa), frames(fb));
    let nframes = i64::try_from(dims.len()).unwrap_or(i64::MAX);
    for (name, f) in [("frame_a", &fa), ("frame_b", &fb)] {
        let bad: Vec<(usize, i64)> = f.iter().copied().enumerate().filter(|(_, x)| !(0..nframes).contains(x)).collect();
        if let Some((row, x)) = bad.first() {
            pr.add(
                file,
                name,
                format!("{} index(es) outside the scene's {nframes} frames (row {row}: {x})", bad.len()),
            );
        }
    }
    let (ua, ub) = (ua.to_f64(), ub.to_f64());
    let size_of = |f: i64| usize::try_from(f).ok().and_then(|i| dims.get(i).copied().flatten());
    let inside = |u: f64, v: f64, (w, h): (u32, u32)| {
        u >= -RANGE_TOL_PX
            && v >= -RANGE_TOL_PX
            && u <= f64::from(w) - 1.0 + RANGE_TOL_PX
            && v <= f64::from(h) - 1.0 + RANGE_TOL_PX
    };
    let mut bad: BTreeMap<String, (usize, usize, usize)> = BTreeMap::new();
    let mut note = |what: &str, row: usize, col: usize| {
        bad.entry(what.to_owned()).or_insert((row, col, 0)).2 += 1;
    };
    let counts: Option<Vec<i32>> = count.and_then(Array::as_i32);
    let (valid, za, zb, motion) = match &extra {
        Some((za, zb, v, mo)) => (Some(v.to_f64()), Some(za.to_f64()), Some(zb.to_f64()), Some(mo.to_f64())),
        None => (None, None, None, None),
    };
    for row in 0..m {
        let (sa, sb) = (size_of(fa[row]), size_of(fb[row]));
        let c = match &counts {
            Some(cs) => {
                let Some(c) = usize::try_from(cs[row]).ok().filter(|&c| c <= k) else {
                    note(&format!("count outside [0, {k}]"), row, 0);
                    continue;
                };
                c
            }
            None => k,
        };
        if let Some(mo) = &motion {
            if !mo[row * 3..row * 3 + 3].iter().all(|x| x.is_finite()) {
                note("motion not finite", row, 0);
            }
        }
        for j in 0..k {
            let i2 = (row * k + j) * 2;
            let (a, b) = ([ua[i2], ua[i2 + 1]], [ub[i2], ub[i2 + 1]]);
            if j >= c {
                if !(a.iter().chain(&b).all(|x| x.is_nan())) {
                    note("uv rows past count are not NaN", row, j);
                }
                continue;
            }
            let is_valid = valid.as_ref().is_none_or(|v| v[row * k + j] != 0.0);
            if kind == TableKind::Matches {
                // uv_a is a keypoint of A (integer pixel), or NaN where there is none.
                if !(a[0].is_nan() && a[1].is_nan()) {
                    if a[0].fract() != 0.0 || a[1].fract() != 0.0 {
                        note("uv_a not integer-valued", row, j);
                    }
                    if let Some(s) = sa {
                        if !inside(a[0], a[1], s) {
                            note("uv_a outside image A", row, j);
                        }
                    }
                } else if is_valid {
                    note("uv_a NaN where valid", row, j);
                }
                if !is_valid {
                    continue;
                }
                let (z1, z2) = (za.as_ref().expect("matches")[row * k + j], zb.as_ref().expect("matches")[row * k + j]);
                if !(z1.is_finite() && z1 > 0.0 && z2.is_finite() && z2 > 0.0) {
                    note("z_a/z_b not finite and positive where valid", row, j);
                }
            } else if !(a[0].is_finite() && a[1].is_finite()) {
                note("uv_a not finite within count", row, j);
            } else if let Some(s) = sa {
                if !inside(a[0], a[1], s) {
                    note("uv_a outside image A", row, j);
                }
            }
            if !(b[0].is_finite() && b[1].is_finite()) {
                note("uv_b not finite where valid", row, j);
            } else if let Some(s) = sb {
                if !inside(b[0], b[1], s) {
                    note("uv_b outside image B", row, j);
                }
            }
        }
    }
    for (what, (row, col, n)) in bad {
        let arr = if what.starts_with("uv_a") {
            "uv_a"
        } else if what.starts_with("uv_b") || what.starts_with("uv rows") {
            "uv_b"
        } else if what.starts_with('z') {
            "z_a"
        } else if what.starts_with("motion") {
            "motion"
        } else {
            "count"
        };
        pr.add(file, arr, format!("{what}: {n} entr(y/ies), first at row {row}, keypoint {col}"));
    }
    pr.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use donkit_format::npy::{to_npz, Array};

    fn geometric(uv_b_row0: [f32; 2], count0: i32) -> Vec<u8> {
        let fa = Array::i32(&[2], &[0, 1]);
        let fb = Array::i32(&[2], &[1, 2]);
        let nan = f32::NAN;
        let ua = Array::f32(&[2, 2, 2], &[1.0, 2.0, 3.5, 4.0, 5.0, 6.0, nan, nan]);
        let ub = Array::f32(&[2, 2, 2], &[uv_b_row0[0], uv_b_row0[1], 9.0, 7.0, 1.0, 1.0, nan, nan]);
        let count = Array::i32(&[2], &[count0, 1]);
        to_npz(&[("frame_a", &fa), ("frame_b", &fb), ("uv_a", &ua), ("uv_b", &ub), ("count", &count)])
    }

    #[test]
    fn geometric_table_checks_ranges_counts_and_frames() {
        let dims = vec![Some((10, 8)); 3];
        assert_eq!(check_table("g.npz", &geometric([2.0, 3.0], 2), TableKind::Geometric, &dims), []);
        // Outside B (height 8 → v ≤ 7).
        let p = check_table("g.npz", &geometric([2.0, 7.5], 2), TableKind::Geometric, &dims);
        assert_eq!(p.len(), 1, "{p:?}");
        assert_eq!(p[0].item, "uv_b");
        assert!(p[0].what.contains("outside image B"), "{}", p[0]);
        // Count 1 leaves a finite row past the count.
        let p = check_table("g.npz", &geometric([2.0, 3.0], 1), TableKind::Geometric, &dims);
        assert!(p.iter().any(|x| x.what.contains("past count")), "{p:?}");
        // Frame index 2 does not exist in a scene of 2 frames.
        let p = check_table("g.npz", &geometric([2.0, 3.0], 2), TableKind::Geometric, &dims[..2]);
        assert!(p.iter().any(|x| x.item == "frame_b" && x.what.contains("outside")), "{p:?}");
    }

    #[test]
    fn match_table_checks_dtypes_shapes_and_validity() {
        let m = 1;
        let fa = Array::i32(&[m], &[0]);
        let fb = Array::i32(&[m], &[1]);
        let ua = Array::f32(&[m, 2, 2], &[1.0, 2.0, 3.0, 4.0]);
        let ub = Array::f32(&[m, 2, 2], &[1.5, 2.5, f32::NAN, f32::NAN]);
        let za = Array::f32(&[m, 2], &[0.5, 0.6]);
        let zb = Array::f32(&[m, 2], &[0.5, f32::NAN]);
        let valid = Array::bool(&[m, 2], &[true, false]);
        let motion = Array::f64(&[m, 3], &[10.0, 2.0, 1.1]);
        let dims = vec![Some((10, 8)); 2];
        let ok = to_npz(&[
            ("frame_a", &fa),
            ("frame_b", &fb),
            ("uv_a", &ua),
            ("uv_b", &ub),
            ("z_a", &za),
            ("z_b", &zb),
            ("valid", &valid),
            ("motion", &motion),
        ]);
        assert_eq!(check_table("m.npz", &ok, TableKind::Matches, &dims), []);
        // valid stored as float: a dtype problem naming the array.
        let wrong = Array::f32(&[m, 2], &[1.0, 0.0]);
        let bad = to_npz(&[
            ("frame_a", &fa),
            ("frame_b", &fb),
            ("uv_a", &ua),
            ("uv_b", &ub),
            ("z_a", &za),
            ("z_b", &zb),
            ("valid", &wrong),
            ("motion", &motion),
        ]);
        let p = check_table("m.npz", &bad, TableKind::Matches, &dims);
        assert_eq!((p.len(), p[0].item.as_str()), (1, "valid"), "{p:?}");
        // Marking the second keypoint valid exposes its NaN match.
        let all = Array::bool(&[m, 2], &[true, true]);
        let bad = to_npz(&[
            ("frame_a", &fa),
            ("frame_b", &fb),
            ("uv_a", &ua),
            ("uv_b", &ub),
            ("z_a", &za),
            ("z_b", &zb),
            ("valid", &all),
            ("motion", &motion),
        ]);
        let p = check_table("m.npz", &bad, TableKind::Matches, &dims);
        assert!(p.iter().any(|x| x.what.contains("uv_b not finite")), "{p:?}");
    }
}
