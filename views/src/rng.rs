//! The portable generator of the augmentations: ChaCha12 keyed per pair by
//! blake3("donkit-aug-v1" ‖ seed ‖ scene ‖ frame hash ‖ pair index), so a frame's pairs do not
//! depend on which other frames exist, on thread scheduling or on how the
//! run was partitioned.
//!
//! Draw semantics (documented in the format doc, identical on every machine):
//! - `uniform(a, b)`: `a + (b − a)·u` with `u = (next_u64 >> 11)·2⁻⁵³` in [0, 1);
//! - `randint(lo, hi)`: half-open, unbiased (Lemire's multiply-shift with rejection);
//! - `randperm(n)`: Fisher–Yates from the last index down.

use rand_chacha::ChaCha12Rng;
use rand_core::{RngCore, SeedableRng};

/// The generator of one pair.
pub struct PairRng(ChaCha12Rng);

/// The half-open integer range `[lo, hi)` of [`PairRng::randint_in`], with
/// the rejection threshold of Lemire's method computed once.
#[derive(Debug, Clone, Copy)]
pub struct IntRange {
    lo: i64,
    /// `hi − lo`, or 0 for an empty range.
    n: u64,
    /// `2⁶⁴ mod n`: products whose low word is below it are rejected.
    threshold: u64,
}

impl IntRange {
    /// `[lo, hi)`; empty (every draw is `lo`) if `hi <= lo`.
    #[must_use]
    pub fn new(lo: i64, hi: i64) -> Self {
        if hi <= lo {
            return Self { lo, n: 0, threshold: 0 };
        }
        let n = hi.abs_diff(lo);
        Self { lo, n, threshold: n.wrapping_neg() % n }
    }
}

impl PairRng {
    /// The generator of pair `pair` of the frame with content hash `frame_hash` in `scene`.
    #[must_use]
    pub fn new(seed: u64, scene: &str, frame_hash: &[u8; 32], pair: u32) -> Self {
        Self::keyed(b"donkit-aug-v1", &[seed], scene, frame_hash, pair)
    }

    /// The generator of a *fresh* pair (the Python package's `fresh=True`):
    /// blake3("donkit-fresh-v1" ‖ seed ‖ epoch ‖ scene ‖ frame hash ‖ pair), so an
    /// epoch's draws depend on nothing but these, and differ from the stored
    /// pairs and from every other epoch's.
    #[must_use]
    pub fn fresh(seed: u64, epoch: u64, scene: &str, frame_hash: &[u8; 32], pair: u32) -> Self {
        Self::keyed(b"donkit-fresh-v1", &[seed, epoch], scene, frame_hash, pair)
    }

    /// blake3(tag ‖ words ‖ scene length ‖ scene ‖ frame hash ‖ pair), integers little-endian.
    fn keyed(tag: &[u8], words: &[u64], scene: &str, frame_hash: &[u8; 32], pair: u32) -> Self {
        let mut h = blake3::Hasher::new();
        h.update(tag);
        for w in words {
            h.update(&w.to_le_bytes());
        }
        h.update(&(scene.len() as u64).to_le_bytes());
        h.update(scene.as_bytes());
        h.update(frame_hash);
        h.update(&pair.to_le_bytes());
        Self(ChaCha12Rng::from_seed(*h.finalize().as_bytes()))
    }

    /// A generator from a raw 32-byte key (tests).
    #[must_use]
    pub fn from_key(key: [u8; 32]) -> Self {
        Self(ChaCha12Rng::from_seed(key))
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.0.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [a, b) (torch's `empty(1).uniform_(a, b)`).
    pub fn uniform(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.unit()
    }

    /// Uniform integer in [lo, hi) (torch's `randint(lo, hi)`); `lo` if the range is empty.
    pub fn randint(&mut self, lo: i64, hi: i64) -> i64 {
        self.randint_in(&IntRange::new(lo, hi))
    }

    /// [`randint`](Self::randint) over a range prepared once for many draws
    /// (the same draws: only the rejection threshold's division is hoisted).
    pub fn randint_in(&mut self, r: &IntRange) -> i64 {
        if r.n == 0 {
            return r.lo;
        }
        // Lemire: unbiased multiply-shift with rejection.
        loop {
            let m = u128::from(self.0.next_u64()) * u128::from(r.n);
            if (m as u64) >= r.threshold {
                return r.lo + (m >> 64) as i64;
            }
        }
    }

    /// A random permutation of 0..n (torch's `randperm(n)`).
    pub fn randperm(&mut self, n: usize) -> Vec<usize> {
        let mut v: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            let j = self.randint(0, i as i64 + 1) as usize;
            v.swap(i, j);
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keyed_by_frame_and_pair_only() {
        let h = [7u8; 32];
        let a: Vec<f64> = (0..4).map(|_| PairRng::new(1, "s", &h, 3).unit()).collect();
        assert!(a.windows(2).all(|w| (w[0] - w[1]).abs() < f64::EPSILON), "same key, same stream");
        assert_ne!(PairRng::new(1, "s", &h, 3).unit().to_bits(), PairRng::new(1, "s", &h, 4).unit().to_bits());
        assert_ne!(PairRng::new(1, "s", &h, 3).unit().to_bits(), PairRng::new(1, "t", &h, 3).unit().to_bits());
        assert_ne!(PairRng::new(2, "s", &h, 3).unit().to_bits(), PairRng::new(1, "s", &h, 3).unit().to_bits());
        let fresh = |epoch| PairRng::fresh(1, epoch, "s", &h, 3).unit().to_bits();
        assert_eq!(fresh(0), fresh(0));
        assert_ne!(fresh(0), fresh(1));
        assert_ne!(fresh(0), PairRng::new(1, "s", &h, 3).unit().to_bits(), "fresh draws are not the stored ones");
    }

    #[test]
    fn pinned_stream() {
        // Golden values: a change of generator or key derivation changes every
        // dataset and must bump the format version.
        let mut r = PairRng::new(0, "scene", &[0u8; 32], 0);
        let v = [r.randint(0, 1000), r.randint(0, 1000), r.randint(-5, 5)];
        assert_eq!(v, GOLDEN_RANDINT, "{v:?}");
    }

    const GOLDEN_RANDINT: [i64; 3] = [805, 485, 3];

    #[test]
    fn randint_is_uniform_and_half_open() {
        let mut r = PairRng::from_key([1; 32]);
        let mut counts = [0u32; 7];
        for _ in 0..70_000 {
            let x = r.randint(3, 10);
            assert!((3..10).contains(&x));
            counts[(x - 3) as usize] += 1;
        }
        for c in counts {
            assert!((9_500..10_500).contains(&c), "{counts:?}");
        }
        let mut p = r.randperm(4);
        p.sort_unstable();
        assert_eq!(p, vec![0, 1, 2, 3]);
    }
}
