//! `geometric_aug/<scene>.npz` against its geometric table: the same
//! pairs, each row a geometric row carried through the stored views
//! (`vfo` equal to the views' parameters), valid at every stage of both
//! views, and NaN / −1 past `count`.

use super::problems::{Problem, Problems};
use donkit_format::tables::{AugmentedGeometricTable, GeometricTable};
use donkit_views::aug::ViewGeometry;
use std::collections::BTreeMap;

/// How far a stored view coordinate may be from `vfo` applied to its
/// geometric row (f32 storage of coordinates up to a few thousand px).
const CARRY_TOL_PX: f64 = 2e-3;

/// Check the augmented table `file` against the geometric table
/// `geometric` (its bytes, if present) of the same scene; `dims[i]` is the
/// (width, height) of frame `i` (None when unknown). Also returns the
/// table's kept rows (0 when it does not parse).
#[must_use]
pub fn check_augmented(
    file: &str,
    bytes: &[u8],
    geometric: Option<&[u8]>,
    dims: &[Option<(u32, u32)>],
) -> (Vec<Problem>, u64) {
    let mut pr = Problems(Vec::new());
    let a = match AugmentedGeometricTable::from_npz(bytes) {
        Ok(a) => a,
        Err(e) => {
            pr.add(file, "", e.to_string());
            return (pr.0, 0);
        }
    };
    let kept = a.count.iter().map(|&c| u64::try_from(c).unwrap_or(0)).sum::<u64>();
    let Some(g) = geometric.and_then(|b| GeometricTable::from_npz(b).ok()) else {
        pr.add(file, "", "no readable geometric table of the scene to check it against");
        return (pr.0, kept);
    };
    if a.frame_a != g.frame_a || a.frame_b != g.frame_b {
        pr.add(file, "frame_a", "the pairs are not those of the geometric table");
        return (pr.0, kept);
    }
    let n = a.correspondences;
    if n != g.correspondences {
        pr.add(file, "corr", format!("{n} slots per pair, the geometric table has {}", g.correspondences));
        return (pr.0, kept);
    }
    let mut bad: BTreeMap<&'static str, (usize, usize, usize)> = BTreeMap::new();
    let mut note = |what: &'static str, pair: usize, j: usize| {
        bad.entry(what).or_insert((pair, j, 0)).2 += 1;
    };
    let size = |f: i32| usize::try_from(f).ok().and_then(|i| dims.get(i).copied().flatten());
    for m in 0..a.pairs() {
        let (had, count) = (g.count[m], a.count[m]);
        let Some(count) = usize::try_from(count).ok().filter(|_| count <= had) else {
            note("count outside [0, the geometric pair's count]", m, 0);
            continue;
        };
        if a.params[m].count != count {
            note("aug entry's count differs from `count`", m, 0);
        }
        // The views, from their parameters, on frames of known size.
        let views = match (size(a.frame_a[m]), size(a.frame_b[m])) {
            (Some((wa, ha)), Some((wb, hb))) => {
                let (g1, g2) =
                    (ViewGeometry::new(&a.params[m].view1, wa, ha), ViewGeometry::new(&a.params[m].view2, wb, hb));
                let (Some(g1), Some(g2)) = (g1, g2) else {
                    note("views not invertible", m, 0);
                    continue;
                };
                Some((g1, g2))
            }
            _ => None,
        };
        if let Some((g1, g2)) = &views {
            let want = [g1.view_from_orig_idx(), g2.view_from_orig_idx()];
            let stored = &a.vfo[m * 18..m * 18 + 18];
            if want.iter().flatten().flatten().zip(stored).any(|(x, y)| (x - y).abs() > 1e-9 * x.abs().max(1.0)) {
                note("vfo differs from the views' parameters", m, 0);
            }
        }
        let mut last = -1i32;
        for j in 0..n {
            let (c, r) = (&a.corr[(m * n + j) * 4..(m * n + j) * 4 + 4], a.row[m * n + j]);
            if j >= count {
                if !(c.iter().all(|x| x.is_nan()) && r == -1) {
                    note("rows past count are not NaN / -1", m, j);
                }
                continue;
            }
            if r <= last || r >= had {
                note("row not increasing within the geometric pair's count", m, j);
                continue;
            }
            last = r;
            let Some((g1, g2)) = &views else { continue };
            let o = (m * n + r as usize) * 2;
            let cont = |uv: &[f32]| [f64::from(uv[0]) + 0.5, f64::from(uv[1]) + 0.5];
            let (qa, qb) = (g1.forward_valid(cont(&g.uv_a[o..o + 2])), g2.forward_valid(cont(&g.uv_b[o..o + 2])));
            let (Some(qa), Some(qb)) = (qa, qb) else {
                note("correspondence in fill or outside a crop", m, j);
                continue;
            };
            let off =
                |q: [f64; 2], u: f32, v: f32| (q[0] - 0.5 - f64::from(u)).abs().max((q[1] - 0.5 - f64::from(v)).abs());
            if off(qa, c[0], c[1]).max(off(qb, c[2], c[3])) > CARRY_TOL_PX {
                note("corr is not its geometric row carried through the views", m, j);
            }
        }
    }
    for (what, (m, j, k)) in bad {
        pr.add(file, "corr", format!("{what}: {k} entr(y/ies), first at pair {m}, row {j}"));
    }
    (pr.0, kept)
}

#[cfg(test)]
mod tests {
    use super::*;
    use donkit_format::settings::{AugSettings, GeometricAugSettings};

    fn tables() -> (GeometricTable, AugmentedGeometricTable) {
        let n = 50;
        let (mut uv_a, mut uv_b) = (Vec::new(), Vec::new());
        for j in 0..50u16 {
            let (u, v) = (2.0 + f32::from(j % 10) * 5.0, 2.0 + f32::from(j / 10) * 7.0);
            uv_a.extend([u, v]);
            uv_b.extend([u + 0.4, v + 0.3]);
        }
        let g = GeometricTable { correspondences: n, frame_a: vec![0], frame_b: vec![1], uv_a, uv_b, count: vec![50] };
        let s = GeometricAugSettings::default().sampler(&AugSettings::default());
        let (a, _) = donkit_views::geoaug::augment_table(4, "s", &g, &|_| [64, 48], &s, 3);
        (g, a)
    }

    #[test]
    fn a_written_table_passes_and_damage_is_named() {
        let (g, a) = tables();
        let dims = [Some((64, 48)), Some((64, 48))];
        let gb = g.to_npz();
        assert!(check_augmented("t.npz", &a.to_npz(), Some(&gb), &dims).0.is_empty());
        // A moved correspondence.
        let mut moved = a.clone();
        moved.corr[0] += 0.5;
        let p = check_augmented("t.npz", &moved.to_npz(), Some(&gb), &dims).0;
        assert!(p.iter().any(|p| p.what.contains("not its geometric row carried")), "{p:?}");
        // Views that do not match the stored matrices.
        let mut other = a.clone();
        other.params[0].view1.affine.angle += 1.0;
        other.params[0].view1.affine.applied = true;
        let p = check_augmented("t.npz", &other.to_npz(), Some(&gb), &dims).0;
        assert!(p.iter().any(|p| p.what.contains("vfo differs")), "{p:?}");
        // Rows out of order, and another table's pairs.
        let mut rows = a.clone();
        rows.row.swap(0, 1);
        let p = check_augmented("t.npz", &rows.to_npz(), Some(&gb), &dims).0;
        assert!(p.iter().any(|p| p.what.contains("row not increasing")), "{p:?}");
        let mut frames = a;
        frames.frame_b = vec![0];
        assert!(!check_augmented("t.npz", &frames.to_npz(), Some(&gb), &dims).0.is_empty());
    }
}
