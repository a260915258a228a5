//! Augmented geometric pairs (augmentations.md: the geometric baseline
//! trains on the same augmentations as the synthetic pairs, each applied
//! with p = 0.5): every pair of `geometric/<scene>.npz` gets views of its
//! frame A (view 1) and frame B (view 2), drawn with the synthetic pairs'
//! samplers ([`sample_view`]) from the pair's own generator. Each
//! correspondence is carried through `view_from_orig` of its own view and
//! kept only where it is valid at every stage of both views (the synthetic
//! pairs' per-stage validity, [`ViewGeometry::forward_valid`]), so none lies
//! in fill or outside a crop.
//!
//! The pairs are drawn per pair index, in parallel, and collected in
//! order: the table does not depend on the thread count.

use crate::aug::{identity_view, sample_view, AugSettings, ViewGeometry, ViewParams};
use crate::rng::PairRng;
use donkit_format::manifest::AugCounts;
use donkit_format::params::PairParams;
use donkit_format::tables::{AugmentedGeometricTable, GeometricTable};
use rayon::prelude::*;

/// The generator of augmented geometric pair `pair` of `scene`: the stored
/// pairs (`epoch` None) or the fresh draws of a training epoch.
#[must_use]
pub fn pair_rng(seed: u64, scene: &str, pair: usize, epoch: Option<u64>) -> PairRng {
    let mut h = blake3::Hasher::new();
    h.update(if epoch.is_some() { b"donkit-geometric-aug-fresh-v1" } else { b"donkit-geometric-aug-v1" });
    h.update(&seed.to_le_bytes());
    h.update(&epoch.unwrap_or(0).to_le_bytes());
    h.update(&(scene.len() as u64).to_le_bytes());
    h.update(scene.as_bytes());
    h.update(&(pair as u64).to_le_bytes());
    PairRng::from_key(*h.finalize().as_bytes())
}

/// One augmented geometric pair.
#[derive(Debug, Clone)]
pub struct AugmentedPair {
    /// View 1, of frame A.
    pub view1: ViewParams,
    /// View 2, of frame B.
    pub view2: ViewParams,
    /// View 1's maps.
    pub geom1: ViewGeometry,
    /// View 2's maps.
    pub geom2: ViewGeometry,
    /// `[u′, v′, u″, v″]` per kept correspondence, idx.
    pub corr: Vec<[f32; 4]>,
    /// The row of the geometric pair each one comes from.
    pub row: Vec<i32>,
    /// View draws it took (≥ 1).
    pub tries: u32,
}

/// Carry the correspondences `uv_a[j] ↔ uv_b[j]` (idx) through both views;
/// keep those valid at every stage of both.
#[must_use]
pub fn carry(g1: &ViewGeometry, g2: &ViewGeometry, uv_a: &[[f32; 2]], uv_b: &[[f32; 2]]) -> (Vec<[f32; 4]>, Vec<i32>) {
    let cont = |p: [f32; 2]| [f64::from(p[0]) + 0.5, f64::from(p[1]) + 0.5];
    let (mut corr, mut row) = (Vec::new(), Vec::new());
    for (j, (&a, &b)) in uv_a.iter().zip(uv_b).enumerate() {
        let (Some(qa), Some(qb)) = (g1.forward_valid(cont(a)), g2.forward_valid(cont(b))) else { continue };
        corr.push([(qa[0] - 0.5) as f32, (qa[1] - 0.5) as f32, (qb[0] - 0.5) as f32, (qb[1] - 0.5) as f32]);
        row.push(j as i32);
    }
    (corr, row)
}

/// Draw the views of one geometric pair (A of `size_a` = `[W, H]`, B of
/// `size_b`) and carry its correspondences. Views are drawn again, up to
/// `max_tries` times, only while none survives (redrawing for more would
/// bias the draws towards mild views); the attempt that kept most stays.
pub fn augment_pair(
    rng: &mut PairRng,
    s: &AugSettings,
    size_a: [u32; 2],
    size_b: [u32; 2],
    uv_a: &[[f32; 2]],
    uv_b: &[[f32; 2]],
    max_tries: u32,
) -> AugmentedPair {
    let ([wa, ha], [wb, hb]) = (size_a, size_b);
    let mut best: Option<AugmentedPair> = None;
    for tries in 1..=max_tries.max(1) {
        let view1 = if s.both_views { sample_view(rng, s, wa, ha) } else { identity_view(s, wa, ha) };
        let view2 = sample_view(rng, s, wb, hb);
        let (Some(geom1), Some(geom2)) = (ViewGeometry::new(&view1, wa, ha), ViewGeometry::new(&view2, wb, hb)) else {
            continue;
        };
        let (corr, row) = carry(&geom1, &geom2, uv_a, uv_b);
        let done = !corr.is_empty() || uv_a.is_empty();
        if best.as_ref().is_none_or(|b| corr.len() > b.corr.len()) {
            best = Some(AugmentedPair { view1, view2, geom1, geom2, corr, row, tries });
        }
        if done {
            break;
        }
    }
    best.unwrap_or_else(|| {
        // Every draw was degenerate: the identity views keep every row.
        let (view1, view2) = (identity_view(s, wa, ha), identity_view(s, wb, hb));
        let geom1 = ViewGeometry::new(&view1, wa, ha).expect("the identity view is regular");
        let geom2 = ViewGeometry::new(&view2, wb, hb).expect("the identity view is regular");
        let (corr, row) = carry(&geom1, &geom2, uv_a, uv_b);
        AugmentedPair { view1, view2, geom1, geom2, corr, row, tries: max_tries.max(1) }
    })
}

/// The rows `0..count` of pair `m` of a geometric table, as idx points in A and B.
#[must_use]
pub fn pair_rows(t: &GeometricTable, m: usize) -> (Vec<[f32; 2]>, Vec<[f32; 2]>) {
    let n = t.correspondences;
    let count = usize::try_from(t.count[m]).unwrap_or(0).min(n);
    let at = |uv: &[f32], j: usize| [uv[(m * n + j) * 2], uv[(m * n + j) * 2 + 1]];
    ((0..count).map(|j| at(&t.uv_a, j)).collect(), (0..count).map(|j| at(&t.uv_b, j)).collect())
}

/// Augment every pair of `table` (scene `scene`): `frame_size` gives a
/// frame's `[W, H]` by its index, `s` is the samplers' settings
/// ([`donkit_format::settings::GeometricAugSettings::sampler`]).
pub fn augment_table(
    seed: u64,
    scene: &str,
    table: &GeometricTable,
    frame_size: &(dyn Fn(i32) -> [u32; 2] + Sync),
    s: &AugSettings,
    max_tries: u32,
) -> (AugmentedGeometricTable, AugCounts) {
    let n = table.correspondences;
    let pairs: Vec<AugmentedPair> = (0..table.pairs())
        .into_par_iter()
        .map(|m| {
            let (uv_a, uv_b) = pair_rows(table, m);
            let mut rng = pair_rng(seed, scene, m, None);
            let (a, b) = (frame_size(table.frame_a[m]), frame_size(table.frame_b[m]));
            augment_pair(&mut rng, s, a, b, &uv_a, &uv_b, max_tries)
        })
        .collect();
    let m = pairs.len();
    let mut out = AugmentedGeometricTable {
        correspondences: n,
        frame_a: table.frame_a.clone(),
        frame_b: table.frame_b.clone(),
        corr: vec![f32::NAN; m * n * 4],
        row: vec![-1; m * n],
        vfo: Vec::with_capacity(m * 18),
        count: Vec::with_capacity(m),
        params: Vec::with_capacity(m),
    };
    let mut counts = AugCounts { pairs: m as u64, ..AugCounts::default() };
    for (i, p) in pairs.into_iter().enumerate() {
        let had = usize::try_from(table.count[i]).unwrap_or(0).min(n);
        for (j, (c, r)) in p.corr.iter().zip(&p.row).enumerate() {
            out.corr[(i * n + j) * 4..(i * n + j) * 4 + 4].copy_from_slice(c);
            out.row[i * n + j] = *r;
        }
        for g in [&p.geom1, &p.geom2] {
            out.vfo.extend(g.view_from_orig_idx().iter().flatten());
        }
        let kept = p.corr.len();
        out.count.push(kept as i32);
        counts.kept += kept as u64;
        counts.dropped += (had - kept) as u64;
        counts.redrawn += u64::from(p.tries > 1);
        counts.empty += u64::from(kept == 0 && had > 0);
        out.params.push(PairParams { view1: p.view1, view2: p.view2, count: kept, tries: p.tries });
    }
    (out, counts)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geom;

    fn table() -> GeometricTable {
        // Two pairs on 64×48 frames: a grid of rows off the border (a point
        // on it is valid, but f32 rounding can move its round trip outside),
        // B shifted by a sub-pixel offset.
        let n = 300;
        let (mut uv_a, mut uv_b) = (vec![f32::NAN; 2 * n * 2], vec![f32::NAN; 2 * n * 2]);
        let mut count = Vec::new();
        for m in 0..2 {
            let c = if m == 0 { n } else { 120 };
            for j in 0..c {
                let (u, v) = ((1 + j % 20 * 3) as f32, (1 + j / 20 * 3) as f32);
                let o = (m * n + j) * 2;
                uv_a[o..o + 2].copy_from_slice(&[u, v]);
                uv_b[o..o + 2].copy_from_slice(&[u + 0.37, v + 0.81]);
            }
            count.push(c as i32);
        }
        GeometricTable { correspondences: n, frame_a: vec![0, 2], frame_b: vec![1, 3], uv_a, uv_b, count }
    }

    #[test]
    fn carried_rows_map_back_to_their_geometric_rows_and_are_valid_in_both_views() {
        let t = table();
        let s = donkit_format::settings::GeometricAugSettings::default().sampler(&AugSettings::default());
        let (a, counts) = augment_table(11, "w", &t, &|_| [64, 48], &s, 3);
        assert_eq!(counts.pairs, 2);
        assert_eq!(counts.kept + counts.dropped, 420);
        let n = t.correspondences;
        for m in 0..2 {
            let p = &a.params[m];
            let g1 = ViewGeometry::new(&p.view1, 64, 48).unwrap();
            let g2 = ViewGeometry::new(&p.view2, 64, 48).unwrap();
            assert_eq!(a.vfo[m * 18..m * 18 + 9], g1.view_from_orig_idx().concat()[..]);
            let (inv1, inv2) =
                (geom::inverse(&g1.view_from_orig_idx()).unwrap(), geom::inverse(&g2.view_from_orig_idx()).unwrap());
            let count = a.count[m] as usize;
            assert_eq!(p.count, count);
            let mut last = -1;
            for j in 0..n {
                let c = &a.corr[(m * n + j) * 4..(m * n + j) * 4 + 4];
                let r = a.row[m * n + j];
                if j >= count {
                    assert!(c.iter().all(|x| x.is_nan()) && r == -1);
                    continue;
                }
                assert!(r > last, "rows increase");
                last = r;
                let o = (m * n + r as usize) * 2;
                let back_a = geom::apply(&inv1, [f64::from(c[0]), f64::from(c[1])]).unwrap();
                let back_b = geom::apply(&inv2, [f64::from(c[2]), f64::from(c[3])]).unwrap();
                assert!(
                    (back_a[0] - f64::from(t.uv_a[o])).abs() < 1e-3
                        && (back_a[1] - f64::from(t.uv_a[o + 1])).abs() < 1e-3
                );
                assert!(
                    (back_b[0] - f64::from(t.uv_b[o])).abs() < 1e-3
                        && (back_b[1] - f64::from(t.uv_b[o + 1])).abs() < 1e-3
                );
                assert!(g1.backward_valid([f64::from(c[0]) + 0.5, f64::from(c[1]) + 0.5]).is_some());
                assert!(g2.backward_valid([f64::from(c[2]) + 0.5, f64::from(c[3]) + 0.5]).is_some());
            }
        }
        // The same inputs give the same table; another seed another one.
        assert!(augment_table(11, "w", &t, &|_| [64, 48], &s, 3).0.to_npz() == a.to_npz());
        assert_ne!(augment_table(12, "w", &t, &|_| [64, 48], &s, 3).0.params, a.params);
    }

    /// The bytes of a written table pin the draws (sampler, generator,
    /// validity) and the file layout: a change must bump the format.
    #[test]
    fn golden_bytes() {
        let s = donkit_format::settings::GeometricAugSettings::default().sampler(&AugSettings::default());
        let (a, c) = augment_table(7, "golden", &table(), &|_| [64, 48], &s, 3);
        let hash = blake3::hash(&a.to_npz());
        assert_eq!((c.kept, c.dropped, c.redrawn), GOLDEN_COUNTS, "{hash}");
        assert_eq!(hash.to_hex().as_str(), GOLDEN, "{c:?}");
    }

    const GOLDEN_COUNTS: (u64, u64, u64) = (386, 34, 0);
    const GOLDEN: &str = "61a29050c45bee140a5254cc9fdc1bc90fd77ada6e450fa1e5eba83c3441b273";

    #[test]
    fn each_augmentation_applies_with_its_probability() {
        let t = table();
        let s = donkit_format::settings::GeometricAugSettings::default().sampler(&AugSettings::default());
        let (mut applied, mut views) = ([0u32; 4], 0u32);
        for pair in 0..400 {
            let (uv_a, uv_b) = pair_rows(&t, 0);
            let p = augment_pair(&mut pair_rng(3, "w", pair, None), &s, [64, 48], [64, 48], &uv_a, &uv_b, 1);
            for v in [&p.view1, &p.view2] {
                views += 1;
                for (k, on) in
                    [v.affine.applied, v.perspective.applied, v.crop.applied, v.jitter.applied].iter().enumerate()
                {
                    applied[k] += u32::from(*on);
                }
            }
        }
        // 800 Bernoulli(0.5) draws: within 5 standard deviations (±71).
        for a in applied {
            assert!((i64::from(a) - i64::from(views / 2)).abs() < 71, "{applied:?} of {views}");
        }
        // One view only (#v = 1): view 1 stays the frame.
        let one = AugSettings { both_views: false, ..s.clone() };
        let (uv_a, uv_b) = pair_rows(&t, 1);
        let p = augment_pair(&mut pair_rng(3, "w", 0, None), &one, [64, 48], [64, 48], &uv_a, &uv_b, 1);
        assert_eq!(p.view1, identity_view(&one, 64, 48));
        assert!(p.corr.iter().zip(&p.row).all(|(c, &r)| {
            let o = (t.correspondences + r as usize) * 2;
            (c[0] - t.uv_a[o]).abs() < 1e-4 && (c[1] - t.uv_a[o + 1]).abs() < 1e-4
        }));
    }

    #[test]
    fn fresh_generators_differ_by_epoch_and_from_the_stored_ones() {
        let draw = |rng: &mut PairRng| rng.unit();
        let stored = draw(&mut pair_rng(1, "w", 5, None));
        assert_eq!(stored, draw(&mut pair_rng(1, "w", 5, None)));
        let e0 = draw(&mut pair_rng(1, "w", 5, Some(0)));
        assert_ne!(stored, e0);
        assert_ne!(e0, draw(&mut pair_rng(1, "w", 5, Some(1))));
        assert_ne!(stored, draw(&mut pair_rng(1, "w", 6, None)));
    }
}
