//! Dense descriptor images (`.npy`, H×W×D, `<f2` or `<f4`, C order) and the
//! exact nearest-descriptor search of the evaluation protocol: for a query
//! descriptor, the pixel of B with the smallest L2 distance (the training
//! distance), ties to the lowest row-major index.
//!
//! The search is blocked: a matrix product gives `‖q‖² + ‖p‖² − 2 q·p` for a
//! block of queries against a tile of pixels, and every pixel whose value
//! lies within the product's rounding bound of the best so far is re-checked
//! with the distance summed in f64 from the f32 values. The answer is the
//! exhaustive argmin of that f64 distance, the same as [`nearest_naive`].

use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// Queries per block of the blocked search.
const QUERY_BLOCK: usize = 256;
/// Lanes of the vectorised scan over a tile row.
const LANES: usize = 16;
/// Pixels per tile of the blocked search.
const PIXEL_TILE: usize = 512;

/// A descriptor image that cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum DescError {
    /// The file cannot be read.
    #[error("descriptor image {path}: {cause}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        cause: std::io::Error,
    },
    /// The bytes are not a descriptor image.
    #[error("descriptor image {path}: {reason}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// A dense descriptor image: `dim` values per pixel, row-major pixels.
#[derive(Debug, Clone, PartialEq)]
pub struct DescImage {
    /// Width W, pixels.
    pub width: usize,
    /// Height H, pixels.
    pub height: usize,
    /// Descriptor dimension D.
    pub dim: usize,
    /// H·W·D values, C order (row, column, channel).
    pub data: Vec<f32>,
}

impl DescImage {
    /// The descriptor at column `x`, row `y`.
    #[must_use]
    pub fn at(&self, x: usize, y: usize) -> &[f32] {
        let i = (y * self.width + x) * self.dim;
        &self.data[i..i + self.dim]
    }

    /// Number of pixels.
    #[must_use]
    pub fn pixels(&self) -> usize {
        self.width * self.height
    }

    /// The image as `.npy` bytes (`<f4`, shape (H, W, D)).
    #[must_use]
    pub fn to_npy(&self) -> Vec<u8> {
        donkit_format::npy::Array::f32(&[self.height, self.width, self.dim], &self.data).to_npy()
    }
}

pub use donkit_format::npy::f16_to_f32;
use donkit_format::npy::{parse_npy, Dtype};

/// Parse descriptor-image bytes (`path` only names the source in errors).
pub fn parse_desc(b: &[u8], path: &Path) -> Result<DescImage, DescError> {
    let fail = |reason: String| DescError::Format { path: path.to_owned(), reason };
    let a = parse_npy(b).map_err(|e| fail(e.to_string()))?;
    let [height, width, dim] = a.shape[..] else {
        return Err(fail(format!("shape {:?}: a descriptor image is (H, W, D)", a.shape)));
    };
    if height == 0 || width == 0 || dim == 0 {
        return Err(fail(format!("shape {:?} is empty", a.shape)));
    }
    if !matches!(a.dtype, Dtype::F16 | Dtype::F32) {
        return Err(fail(format!("dtype {}: descriptor images are float16 (<f2) or float32 (<f4)", a.dtype.descr())));
    }
    let data = a.to_f32().unwrap_or_default();
    if let Some(i) = data.iter().position(|x| !x.is_finite()) {
        let p = i / dim;
        return Err(fail(format!("non-finite value at row {}, column {}, channel {}", p / width, p % width, i % dim)));
    }
    Ok(DescImage { width, height, dim, data })
}

/// Read a descriptor image file.
pub fn read_desc(path: &Path) -> Result<DescImage, DescError> {
    let b = std::fs::read(path).map_err(|cause| DescError::Io { path: path.to_owned(), cause })?;
    parse_desc(&b, path)
}

/// The squared L2 distance summed in f64.
#[must_use]
pub fn dist2_f64(a: &[f32], b: &[f32]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(&x, &y)| {
            let d = f64::from(x) - f64::from(y);
            d * d
        })
        .sum()
}

/// Reference search: every pixel, f64 distance, lowest index on ties.
/// `queries` holds n·D values; returns n row-major pixel indices.
#[must_use]
pub fn nearest_naive(img: &DescImage, queries: &[f32]) -> Vec<u32> {
    queries
        .chunks_exact(img.dim)
        .map(|q| {
            let mut best = (f64::INFINITY, 0u32);
            for (j, p) in img.data.chunks_exact(img.dim).enumerate() {
                let d = dist2_f64(q, p);
                if d < best.0 {
                    best = (d, j as u32);
                }
            }
            best.1
        })
        .collect()
}

/// `c (m×n) = a (m×k, row-major) · bᵀ` where `b` is n×k row-major.
#[allow(unsafe_code, reason = "matrixmultiply's sgemm takes raw pointers; the slice lengths are checked above it")]
fn gemm_abt(m: usize, k: usize, n: usize, a: &[f32], b: &[f32], c: &mut [f32]) {
    assert!(a.len() >= m * k && b.len() >= n * k && c.len() >= m * n, "gemm operand sizes");
    // SAFETY: A is m×k with strides (k, 1), B = bᵀ is k×n with strides (1, k),
    // C is m×n with strides (n, 1); all three fit in their slices (asserted),
    // C does not alias A or B (a &mut borrow), and β = 0 so C's contents are
    // not read.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            k as isize,
            1,
            b.as_ptr(),
            1,
            k as isize,
            0.0,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

/// Exact nearest pixel of `img` for each query (`queries` holds n·D values),
/// ties to the lowest row-major index; blocked and parallel (rayon). The
/// result does not depend on the thread count.
#[must_use]
pub fn nearest(img: &DescImage, queries: &[f32]) -> Vec<u32> {
    let d = img.dim;
    assert!(queries.len().is_multiple_of(d), "queries hold whole descriptors");
    let norms: Vec<f32> = img.data.par_chunks(d).map(|p| p.iter().map(|x| x * x).sum()).collect();
    let max_norm = norms.iter().copied().fold(0.0f32, f32::max);
    let mut out = vec![0u32; queries.len() / d];
    out.par_chunks_mut(QUERY_BLOCK)
        .zip(queries.par_chunks(QUERY_BLOCK * d))
        .for_each(|(o, q)| search_block(img, &norms, max_norm, q, o));
    out
}

#[allow(
    clippy::needless_bitwise_bool,
    reason = "the non-short-circuiting `|` reduction over a chunk vectorises (measured ~18 % faster than `||`/a sum)"
)]
fn search_block(img: &DescImage, norms: &[f32], max_norm: f32, q: &[f32], out: &mut [u32]) {
    let d = img.dim;
    let nq = out.len();
    let n = img.pixels();
    // Rounding bound of ‖q‖² + ‖p‖² − 2 q·p in f32 against the true value
    // (a dot product of length D errs by at most ≈ D·u·(‖q‖² + ‖p‖²)/2; the
    // norms and the two additions add a few u more): generous by 4×.
    let unit = f32::EPSILON / 2.0;
    let bound = 4.0 * (2.0 * d as f32 + 8.0) * unit;
    let qn: Vec<f32> = q.chunks_exact(d).map(|x| x.iter().map(|v| v * v).sum()).collect();
    let slack: Vec<f32> = qn.iter().map(|&a| 2.0 * bound * (a + max_norm)).collect();
    let mut best_approx = vec![f32::INFINITY; nq];
    let mut best_exact = vec![f64::INFINITY; nq];
    let mut best_idx = vec![0u32; nq];
    let mut c = vec![0.0f32; nq * PIXEL_TILE];
    let mut start = 0;
    while start < n {
        let t = PIXEL_TILE.min(n - start);
        let tile = &img.data[start * d..(start + t) * d];
        gemm_abt(nq, d, t, q, tile, &mut c);
        let tile_norms = &norms[start..start + t];
        for i in 0..nq {
            let row = &mut c[i * t..(i + 1) * t];
            let qi = &q[i * d..(i + 1) * d];
            // Pass 1 (vectorised, independent lanes): the approximate
            // distances in place, and their minimum.
            let mut lanes = [f32::INFINITY; LANES];
            for (rc, pc) in row.chunks_mut(LANES).zip(tile_norms.chunks(LANES)) {
                for ((v, &pn), m) in rc.iter_mut().zip(pc).zip(lanes.iter_mut()) {
                    *v = qn[i] + pn - 2.0 * *v;
                    *m = if *v < *m { *v } else { *m };
                }
            }
            // The true argmin lies within 2·bound of the smallest approximate
            // value seen so far (this tile included), so only those pixels
            // are re-checked exactly.
            let ba = lanes.iter().copied().fold(best_approx[i], f32::min);
            let threshold = ba + slack[i];
            let (mut be, mut bi) = (best_exact[i], best_idx[i]);
            for (ci, chunk) in row.chunks(LANES).enumerate() {
                if !chunk.iter().fold(false, |any, &v| any | (v <= threshold)) {
                    continue;
                }
                for (jj, &v) in chunk.iter().enumerate() {
                    let j = ci * LANES + jj;
                    if v <= threshold {
                        let idx = (start + j) as u32;
                        let exact = dist2_f64(qi, &tile[j * d..(j + 1) * d]);
                        if exact < be || (exact == be && idx < bi) {
                            (be, bi) = (exact, idx);
                        }
                    }
                }
            }
            (best_approx[i], best_exact[i], best_idx[i]) = (ba, be, bi);
        }
        start += t;
    }
    out.copy_from_slice(&best_idx);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg_image(w: usize, h: usize, d: usize, seed: u64) -> DescImage {
        let mut s = seed;
        let data = (0..w * h * d)
            .map(|_| {
                s = s.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1_442_695_040_888_963_407);
                ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect();
        DescImage { width: w, height: h, dim: d, data }
    }

    #[test]
    fn half_floats_convert_exactly() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x3555), 0.333_251_95); // nearest half to 1/3
        assert_eq!(f16_to_f32(0x7bff), 65504.0); // largest normal
        assert_eq!(f16_to_f32(0x0001), 2f32.powi(-24)); // smallest subnormal
        assert_eq!(f16_to_f32(0x0400), 2f32.powi(-14)); // smallest normal
        assert_eq!(f16_to_f32(0x8000).to_bits(), (-0.0f32).to_bits());
        assert_eq!(f16_to_f32(0x7c00), f32::INFINITY);
        assert!(f16_to_f32(0x7e00).is_nan());
    }

    #[test]
    fn float16_and_float32_files_parse() {
        // (H, W, D) = (1, 2, 2): [1, -2, 0.5, 65504] as <f2.
        let halves: [u16; 4] = [0x3c00, 0xc000, 0x3800, 0x7bff];
        let data: Vec<u8> = halves.iter().flat_map(|h| h.to_le_bytes()).collect();
        let mut header = "{'descr': '<f2', 'fortran_order': False, 'shape': (1, 2, 2), }".to_owned();
        header.push_str(&" ".repeat(64 - (10 + header.len() + 1) % 64));
        header.push('\n');
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&(header.len() as u16).to_le_bytes());
        b.extend_from_slice(header.as_bytes());
        b.extend_from_slice(&data);
        let img = parse_desc(&b, Path::new("x.npy")).unwrap();
        assert_eq!((img.height, img.width, img.dim), (1, 2, 2));
        assert_eq!(img.data, [1.0, -2.0, 0.5, 65504.0]);
        assert_eq!(img.at(1, 0), [0.5, 65504.0]);
        let f32img = DescImage { width: 2, height: 1, dim: 2, data: vec![1.0, 2.0, 3.0, 4.0] };
        assert_eq!(parse_desc(&f32img.to_npy(), Path::new("y.npy")).unwrap(), f32img);
        // Wrong rank, dtype and a NaN are errors naming the file.
        let two_d = donkit_format::npy::Array::f32(&[2, 2], &[0.0; 4]).to_npy();
        let e = parse_desc(&two_d, Path::new("bad.npy")).unwrap_err().to_string();
        assert!(e.contains("bad.npy") && e.contains("(H, W, D)"), "{e}");
        let f64img = donkit_format::npy::Array::f64(&[1, 1, 1], &[0.0]).to_npy();
        assert!(parse_desc(&f64img, Path::new("d.npy")).unwrap_err().to_string().contains("<f8"));
        let nan = DescImage { width: 1, height: 2, dim: 1, data: vec![0.0, f32::NAN] }.to_npy();
        assert!(parse_desc(&nan, Path::new("n.npy")).unwrap_err().to_string().contains("row 1, column 0"));
    }

    #[test]
    fn ties_go_to_the_lowest_row_major_index() {
        // 3×2 image, D = 2: pixels 1 and 4 hold the same descriptor as the query.
        let img = DescImage {
            width: 3,
            height: 2,
            dim: 2,
            data: vec![9.0, 9.0, 1.0, 2.0, 5.0, 5.0, 7.0, 0.0, 1.0, 2.0, -3.0, 4.0],
        };
        assert_eq!(nearest(&img, &[1.0, 2.0]), [1]);
        assert_eq!(nearest_naive(&img, &[1.0, 2.0]), [1]);
        // Equidistant from pixels 2 (5,5) and 3 (7,0)... and a far query.
        // (6, 2.5): to (5,5) 1 + 6.25 = 7.25; to (7,0) 1 + 6.25 = 7.25 → pixel 2.
        assert_eq!(nearest(&img, &[6.0, 2.5, 100.0, 100.0]), [2, 0]);
        // A constant image: every pixel ties → index 0.
        let flat = DescImage { width: 40, height: 30, dim: 3, data: vec![0.25; 40 * 30 * 3] };
        assert_eq!(nearest(&flat, &[1.0, 0.0, 0.0]), [0]);
    }

    #[test]
    fn blocked_search_equals_the_naive_one() {
        // More than one tile and one query block, D not a multiple of the kernel width.
        let img = lcg_image(53, 41, 13, 3);
        let mut queries = Vec::new();
        for k in 0..300usize {
            let p = (k * 97) % img.pixels();
            let mut q = img.at(p % 53, p / 53).to_vec();
            q[k % 13] += 0.01 * (k % 7) as f32; // near, not exact
            queries.extend(q);
        }
        // Exact duplicates in the image produce ties the blocked path must break the same way.
        let mut dup = img.clone();
        let src = dup.at(5, 5).to_vec();
        for &(x, y) in &[(50usize, 40usize), (0, 30)] {
            let i = (y * 53 + x) * 13;
            dup.data[i..i + 13].copy_from_slice(&src);
        }
        queries.extend(&src);
        let fast = nearest(&dup, &queries);
        assert_eq!(fast, nearest_naive(&dup, &queries));
        assert_eq!(*fast.last().unwrap(), 5 * 53 + 5);
        // Same answer on one thread.
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        assert_eq!(pool.install(|| nearest(&dup, &queries)), fast);
    }
}
