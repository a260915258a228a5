//! `geometric/<scene>.npz` and `matches/<scene>.npz`: the arrays, their
//! dtypes and shapes (geometry.md), one definition for writer and readers.

use crate::npy::{write_npz, Array, ArrayRef, Dtype, NpyError, Npz};
use crate::params::PairParams;
use crate::sample::{aug_from_json, aug_to_json};

/// `frame_a`, int32 (M,): the table's M.
fn pair_count(z: &Npz) -> Result<(&Array, usize), NpyError> {
    let frame_a = z.require("frame_a", Dtype::I32)?;
    let [m] = frame_a.shape[..] else {
        return Err(NpyError { offset: 0, reason: format!("`frame_a` has shape {:?}, want (M,)", frame_a.shape) });
    };
    Ok((frame_a, m))
}

/// Array `name`, float32 (M, N, `last`): its N.
fn slots<'a>(z: &'a Npz, name: &str, m: usize, last: usize, n_name: &str) -> Result<(&'a Array, usize), NpyError> {
    let a = z.require(name, Dtype::F32)?;
    match a.shape[..] {
        [mm, n, l] if mm == m && l == last => Ok((a, n)),
        _ => Err(NpyError {
            offset: 0,
            reason: format!("`{name}` has shape {:?}, want ({m}, {n_name}, {last})", a.shape),
        }),
    }
}

/// Geometric training pairs: M pairs × N correspondences.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GeometricTable {
    /// Correspondences per pair, N.
    pub correspondences: usize,
    /// Frame A per pair, (M,).
    pub frame_a: Vec<i32>,
    /// Frame B per pair, (M,).
    pub frame_b: Vec<i32>,
    /// (M, N, 2) idx pixels in A, NaN past `count`.
    pub uv_a: Vec<f32>,
    /// (M, N, 2) idx pixels in B, NaN past `count`.
    pub uv_b: Vec<f32>,
    /// Valid rows per pair, (M,).
    pub count: Vec<i32>,
}

impl GeometricTable {
    /// Pairs, M.
    #[must_use]
    pub fn pairs(&self) -> usize {
        self.frame_a.len()
    }

    /// The `.npz` bytes (arrays in dataset.md order).
    #[must_use]
    pub fn to_npz(&self) -> Vec<u8> {
        let mut out = Vec::new();
        self.write_npz(&mut out).expect("writing to a Vec does not fail");
        out
    }

    /// Stream the bytes of [`to_npz`](Self::to_npz) into `w`, without a
    /// copy of the arrays; returns the bytes written.
    pub fn write_npz<W: std::io::Write>(&self, w: &mut W) -> std::io::Result<u64> {
        let (m, n) = (self.pairs(), self.correspondences);
        write_npz(
            w,
            &[
                ("frame_a", ArrayRef::i32(&[m], &self.frame_a)),
                ("frame_b", ArrayRef::i32(&[m], &self.frame_b)),
                ("uv_a", ArrayRef::f32(&[m, n, 2], &self.uv_a)),
                ("uv_b", ArrayRef::f32(&[m, n, 2], &self.uv_b)),
                ("count", ArrayRef::i32(&[m], &self.count)),
            ],
        )
    }

    /// Parse `.npz` bytes: every array present with its dtype and shape.
    pub fn from_npz(b: &[u8]) -> Result<Self, NpyError> {
        let z = Npz::parse(b)?;
        let (frame_a, m) = pair_count(&z)?;
        let (uv_a, n) = slots(&z, "uv_a", m, 2, "N")?;
        let f32s = |name: &str| -> Result<Vec<f32>, NpyError> {
            Ok(z.require_shape(name, Dtype::F32, &[m, n, 2])?.as_f32().unwrap_or_default())
        };
        let i32s = |name: &str| -> Result<Vec<i32>, NpyError> {
            Ok(z.require_shape(name, Dtype::I32, &[m])?.as_i32().unwrap_or_default())
        };
        Ok(Self {
            correspondences: n,
            frame_a: frame_a.as_i32().unwrap_or_default(),
            frame_b: i32s("frame_b")?,
            uv_a: uv_a.as_f32().unwrap_or_default(),
            uv_b: f32s("uv_b")?,
            count: i32s("count")?,
        })
    }
}

/// The augmented form of a scene's geometric pairs
/// (`geometric_aug/<scene>.npz`): pair `m` is pair `m` of
/// `geometric/<scene>.npz`, its frame A seen through view 1 and its frame
/// B through view 2, replayed like a synthetic pair (`vfo`, `aug`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct AugmentedGeometricTable {
    /// Correspondence slots per pair, N (as in the geometric table).
    pub correspondences: usize,
    /// Frame A per pair, (M,).
    pub frame_a: Vec<i32>,
    /// Frame B per pair, (M,).
    pub frame_b: Vec<i32>,
    /// (M, N, 4) `u′, v′` in view 1 and `u″, v″` in view 2, idx pixels,
    /// NaN past `count`.
    pub corr: Vec<f32>,
    /// (M, N) the row of the geometric pair each correspondence comes
    /// from (increasing), −1 past `count`.
    pub row: Vec<i32>,
    /// (M, 2, 3, 3) `view_from_orig` of view 1 (of A) and view 2 (of B),
    /// idx convention, row-major.
    pub vfo: Vec<f64>,
    /// Valid rows per pair, (M,).
    pub count: Vec<i32>,
    /// Per pair the views' parameters (`aug.json`'s entries; `count`
    /// repeats the array's), stored as the JSON bytes in `aug` `|u1` (L,).
    pub params: Vec<PairParams>,
}

impl AugmentedGeometricTable {
    /// Pairs, M.
    #[must_use]
    pub fn pairs(&self) -> usize {
        self.frame_a.len()
    }

    /// The `.npz` bytes (arrays in DATASET_FORMAT.md order).
    #[must_use]
    pub fn to_npz(&self) -> Vec<u8> {
        let mut out = Vec::new();
        self.write_npz(&mut out).expect("writing to a Vec does not fail");
        out
    }

    /// Stream the bytes of [`to_npz`](Self::to_npz) into `w`, without a
    /// copy of the arrays; returns the bytes written.
    pub fn write_npz<W: std::io::Write>(&self, w: &mut W) -> std::io::Result<u64> {
        let (m, n) = (self.pairs(), self.correspondences);
        let aug = aug_to_json(&self.params);
        write_npz(
            w,
            &[
                ("frame_a", ArrayRef::i32(&[m], &self.frame_a)),
                ("frame_b", ArrayRef::i32(&[m], &self.frame_b)),
                ("corr", ArrayRef::f32(&[m, n, 4], &self.corr)),
                ("row", ArrayRef::i32(&[m, n], &self.row)),
                ("vfo", ArrayRef::f64(&[m, 2, 3, 3], &self.vfo)),
                ("count", ArrayRef::i32(&[m], &self.count)),
                ("aug", ArrayRef::raw(Dtype::U8, &[aug.len()], &aug)),
            ],
        )
    }

    /// Parse `.npz` bytes: every array present with its dtype and shape,
    /// and one `aug` entry per pair.
    pub fn from_npz(b: &[u8]) -> Result<Self, NpyError> {
        let z = Npz::parse(b)?;
        let (frame_a, m) = pair_count(&z)?;
        let (corr, n) = slots(&z, "corr", m, 4, "N")?;
        let i32s = |name: &str, shape: &[usize]| -> Result<Vec<i32>, NpyError> {
            Ok(z.require_shape(name, Dtype::I32, shape)?.as_i32().unwrap_or_default())
        };
        let aug = z.require("aug", Dtype::U8)?;
        if aug.shape.len() != 1 {
            return Err(NpyError { offset: 0, reason: format!("`aug` has shape {:?}, want (L,)", aug.shape) });
        }
        let params = aug_from_json(&aug.data)
            .map_err(|e| NpyError { offset: 0, reason: format!("`aug` is not aug.json's list of pairs: {e}") })?;
        if params.len() != m {
            return Err(NpyError { offset: 0, reason: format!("`aug` has {} pairs, want {m}", params.len()) });
        }
        Ok(Self {
            correspondences: n,
            frame_a: frame_a.as_i32().unwrap_or_default(),
            frame_b: i32s("frame_b", &[m])?,
            corr: corr.as_f32().unwrap_or_default(),
            row: i32s("row", &[m, n])?,
            vfo: z.require_shape("vfo", Dtype::F64, &[m, 2, 3, 3])?.as_f64().unwrap_or_default(),
            count: i32s("count", &[m])?,
            params,
        })
    }
}

/// A ground-truth match table: M pairs × K keypoints.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct MatchTable {
    /// Keypoints per pair, K.
    pub keypoints: usize,
    /// Frame index of A per pair, (M,).
    pub frame_a: Vec<i32>,
    /// Frame index of B per pair, (M,).
    pub frame_b: Vec<i32>,
    /// (M, K, 2) keypoints in A, idx convention (integer-valued).
    pub uv_a: Vec<f32>,
    /// (M, K, 2) matches in B, idx convention; NaN where not valid.
    pub uv_b: Vec<f32>,
    /// (M, K) depth in A, metres.
    pub z_a: Vec<f32>,
    /// (M, K) depth predicted in B, metres; NaN where not valid.
    pub z_b: Vec<f32>,
    /// (M, K) validity.
    pub valid: Vec<bool>,
    /// (M, 3) `twist_deg`, `tilt_deg`, `zoom`.
    pub motion: Vec<[f64; 3]>,
}

impl MatchTable {
    /// Pairs, M.
    #[must_use]
    pub fn pairs(&self) -> usize {
        self.frame_a.len()
    }

    /// The `.npz` bytes (arrays in dataset.md order).
    #[must_use]
    pub fn to_npz(&self) -> Vec<u8> {
        let mut out = Vec::new();
        self.write_npz(&mut out).expect("writing to a Vec does not fail");
        out
    }

    /// Stream the bytes of [`to_npz`](Self::to_npz) into `w`, without a
    /// copy of the arrays; returns the bytes written.
    pub fn write_npz<W: std::io::Write>(&self, w: &mut W) -> std::io::Result<u64> {
        let (m, k) = (self.pairs(), self.keypoints);
        let motion: Vec<f64> = self.motion.iter().flatten().copied().collect();
        write_npz(
            w,
            &[
                ("frame_a", ArrayRef::i32(&[m], &self.frame_a)),
                ("frame_b", ArrayRef::i32(&[m], &self.frame_b)),
                ("uv_a", ArrayRef::f32(&[m, k, 2], &self.uv_a)),
                ("uv_b", ArrayRef::f32(&[m, k, 2], &self.uv_b)),
                ("z_a", ArrayRef::f32(&[m, k], &self.z_a)),
                ("z_b", ArrayRef::f32(&[m, k], &self.z_b)),
                ("valid", ArrayRef::bool(&[m, k], &self.valid)),
                ("motion", ArrayRef::f64(&[m, 3], &motion)),
            ],
        )
    }

    /// Parse `.npz` bytes: every array present with its dtype and shape.
    pub fn from_npz(b: &[u8]) -> Result<Self, NpyError> {
        let z = Npz::parse(b)?;
        let (frame_a, m) = pair_count(&z)?;
        let (uv_a, k) = slots(&z, "uv_a", m, 2, "K")?;
        let get = |name: &str, dtype: Dtype, shape: &[usize]| z.require_shape(name, dtype, shape);
        let f32s = |a: &Array| a.as_f32().unwrap_or_default();
        let motion = get("motion", Dtype::F64, &[m, 3])?.as_f64().unwrap_or_default();
        Ok(Self {
            keypoints: k,
            frame_a: frame_a.as_i32().unwrap_or_default(),
            frame_b: get("frame_b", Dtype::I32, &[m])?.as_i32().unwrap_or_default(),
            uv_a: f32s(uv_a),
            uv_b: f32s(get("uv_b", Dtype::F32, &[m, k, 2])?),
            z_a: f32s(get("z_a", Dtype::F32, &[m, k])?),
            z_b: f32s(get("z_b", Dtype::F32, &[m, k])?),
            valid: get("valid", Dtype::Bool, &[m, k])?.as_bool().unwrap_or_default(),
            motion: motion.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::npy::to_npz;

    fn table() -> MatchTable {
        MatchTable {
            keypoints: 2,
            frame_a: vec![0, 2],
            frame_b: vec![1, 0],
            uv_a: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0],
            uv_b: vec![1.5, 2.5, 3.5, 4.5, 5.5, 6.5, 7.5, 8.5],
            z_a: vec![0.5; 4],
            z_b: vec![0.6; 4],
            valid: vec![true, false, true, true],
            motion: vec![[10.0, 5.0, 1.1], [-30.0, 12.0, 0.9]],
        }
    }

    #[test]
    fn tables_round_trip_and_bad_shapes_are_named() {
        let t = table();
        assert_eq!(MatchTable::from_npz(&t.to_npz()).unwrap(), t);
        let m = 2;
        let bad = to_npz(&[
            ("frame_a", &Array::i32(&[m], &t.frame_a)),
            ("frame_b", &Array::i32(&[m], &t.frame_b)),
            ("uv_a", &Array::f32(&[m, 2, 2], &t.uv_a)),
            ("uv_b", &Array::f32(&[m, 2, 2], &t.uv_b)),
            ("z_a", &Array::f32(&[m, 2], &t.z_a)),
            ("z_b", &Array::f32(&[m, 2], &t.z_b)),
            ("valid", &Array::bool(&[4], &t.valid)),
            ("motion", &Array::f64(&[m, 3], &[0.0; 6])),
        ]);
        let e = MatchTable::from_npz(&bad).unwrap_err().to_string();
        assert!(e.contains("`valid`"), "{e}");
        let g = GeometricTable {
            correspondences: 1,
            frame_a: vec![3],
            frame_b: vec![4],
            uv_a: vec![1.0, 2.0],
            uv_b: vec![f32::NAN, f32::NAN],
            count: vec![0],
        };
        let back = GeometricTable::from_npz(&g.to_npz()).unwrap();
        assert_eq!((back.frame_a, back.count, back.correspondences), (vec![3], vec![0], 1));
        assert!(back.uv_b[0].is_nan());
    }

    #[test]
    fn augmented_geometric_tables_round_trip_and_need_one_entry_per_pair() {
        let view = |angle| crate::params::ViewParams {
            jitter: crate::params::Jitter::none(),
            affine: crate::params::Affine { applied: true, angle, translate: [0, 0], scale: 0.7, shear: [0.0, 0.0] },
            perspective: crate::params::Perspective {
                applied: false,
                startpoints: [[0, 0], [9, 0], [9, 7], [0, 7]],
                endpoints: [[0, 0], [9, 0], [9, 7], [0, 7]],
            },
            crop: crate::params::Crop { applied: false, top: 0, left: 0, height: 8, width: 10, size: [8, 10] },
        };
        let t = AugmentedGeometricTable {
            correspondences: 2,
            frame_a: vec![0],
            frame_b: vec![5],
            corr: vec![1.0, 2.0, 3.5, 4.25, f32::NAN, f32::NAN, f32::NAN, f32::NAN],
            row: vec![1, -1],
            vfo: (0..18).map(f64::from).collect(),
            count: vec![1],
            params: vec![PairParams { view1: view(10.0), view2: view(200.0), count: 1, tries: 1 }],
        };
        let back = AugmentedGeometricTable::from_npz(&t.to_npz()).unwrap();
        assert_eq!((&back.params, &back.row, &back.vfo, back.correspondences), (&t.params, &t.row, &t.vfo, 2));
        assert_eq!(back.corr[..4], t.corr[..4]);
        assert!(back.corr[4].is_nan());
        let two = AugmentedGeometricTable {
            frame_a: vec![0, 1],
            frame_b: vec![5, 6],
            corr: [t.corr.clone(), t.corr.clone()].concat(),
            row: vec![1, -1, 0, -1],
            vfo: [t.vfo.clone(), t.vfo.clone()].concat(),
            count: vec![1, 1],
            ..t.clone()
        };
        let e = AugmentedGeometricTable::from_npz(&two.to_npz()).unwrap_err().to_string();
        assert!(e.contains("`aug` has 1 pairs, want 2"), "{e}");
    }
}
