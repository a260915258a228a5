//! A small seeded, portable generator for the simulator (ChaCha8).

use donkit_schemas::fnv1a;
use rand_chacha::ChaCha8Rng;
use rand_core::{RngCore, SeedableRng};

/// Deterministic random numbers from a seed and a stream label.
pub struct SimRng(ChaCha8Rng);

impl SimRng {
    /// A generator for `(seed, label)`; different labels give independent streams.
    #[must_use]
    pub fn new(seed: u64, label: &str) -> Self {
        let mut key = [0u8; 32];
        let h = fnv1a(label.as_bytes()) ^ seed.rotate_left(17);
        key[..8].copy_from_slice(&seed.to_le_bytes());
        key[8..16].copy_from_slice(&h.to_le_bytes());
        key[16..24].copy_from_slice(&fnv1a(&[label.as_bytes(), b"#2"].concat()).to_le_bytes());
        Self(ChaCha8Rng::from_seed(key))
    }
    /// Uniform in [0, 1) with 53 bits.
    pub fn unit(&mut self) -> f64 {
        (self.0.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }
    /// Uniform in [a, b).
    pub fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.unit()
    }
    /// Uniform integer in [0, n).
    pub fn below(&mut self, n: u64) -> u64 {
        // Multiply-shift (Lemire) without rejection: the bias is below 2^-32
        // for the small n used here, which is irrelevant for scene layout.
        ((u128::from(self.0.next_u64()) * u128::from(n)) >> 64) as u64
    }
    /// A raw 64-bit value.
    pub fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }
}
