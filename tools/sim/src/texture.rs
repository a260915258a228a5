//! View-independent procedural textures: colour is a function of the
//! surface point in the object's own frame, so it is the same from every
//! viewpoint (what descriptor learning needs) and sharp at any distance.

/// Parameters of one object's texture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Texture {
    /// Two base colours, linear [0, 1].
    pub base: [[f32; 3]; 2],
    /// An accent colour for the pattern.
    pub accent: [f32; 3],
    /// Feature size of the noise, metres.
    pub scale_m: f32,
    /// Pattern kind (0: blobs, 1: stripes, 2: dots, 3: checker; the novel
    /// objects' 4: rings, 5: grid).
    pub pattern: u8,
    /// Hash seed of the noise lattice.
    pub seed: u32,
}

fn hash3(seed: u32, x: i32, y: i32, z: i32) -> f32 {
    // Integer mixing (a SplitMix64 finaliser over the packed lattice point).
    let mut h = u64::from(seed) ^ (x as u32 as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    h ^= (y as u32 as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f).rotate_left(21);
    h ^= (z as u32 as u64).wrapping_mul(0x1656_67b1_9e37_79f9).rotate_left(42);
    h = (h ^ (h >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    h = (h ^ (h >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    h ^= h >> 31;
    (h >> 40) as f32 / (1u64 << 24) as f32
}

fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

/// Trilinear value noise in [0, 1) with a smooth ramp between lattice points.
#[must_use]
pub fn value_noise(seed: u32, p: [f32; 3]) -> f32 {
    let f = [p[0].floor(), p[1].floor(), p[2].floor()];
    let i = [f[0] as i32, f[1] as i32, f[2] as i32];
    let t = [smooth(p[0] - f[0]), smooth(p[1] - f[1]), smooth(p[2] - f[2])];
    let mut acc = 0.0;
    for dz in 0..2 {
        for dy in 0..2 {
            for dx in 0..2 {
                let w = (if dx == 0 { 1.0 - t[0] } else { t[0] })
                    * (if dy == 0 { 1.0 - t[1] } else { t[1] })
                    * (if dz == 0 { 1.0 - t[2] } else { t[2] });
                acc += w * hash3(seed, i[0] + dx, i[1] + dy, i[2] + dz);
            }
        }
    }
    acc
}

fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
}

impl Texture {
    /// Albedo at a point in the object frame (metres).
    #[must_use]
    pub fn albedo(&self, p: [f64; 3]) -> [f32; 3] {
        let s = 1.0 / self.scale_m;
        let q = [p[0] as f32 * s, p[1] as f32 * s, p[2] as f32 * s];
        // Three octaves of noise for detail at several scales.
        let n = 0.55 * value_noise(self.seed, q)
            + 0.3 * value_noise(self.seed ^ 0x9e37, [q[0] * 2.7, q[1] * 2.7, q[2] * 2.7])
            + 0.15 * value_noise(self.seed ^ 0x7f4a, [q[0] * 7.3, q[1] * 7.3, q[2] * 7.3]);
        let mut c = mix(self.base[0], self.base[1], n);
        let pat = match self.pattern {
            0 => {
                ((value_noise(self.seed ^ 0x1234, [q[0] * 0.8, q[1] * 0.8, q[2] * 0.8]) - 0.62) * 12.0).clamp(0.0, 1.0)
            }
            1 => {
                let w = (q[0] + 0.6 * q[1] + 0.3 * q[2]) * 2.0;
                ((w - w.floor() - 0.7) * 10.0).clamp(0.0, 1.0)
            }
            2 => {
                let g = [q[0] * 1.5, q[1] * 1.5, q[2] * 1.5];
                let d = g.iter().map(|x| (x - x.round()).powi(2)).sum::<f32>().sqrt();
                ((0.3 - d) * 20.0).clamp(0.0, 1.0)
            }
            3 => {
                let k = (q[0] * 1.2).floor() as i32 + (q[1] * 1.2).floor() as i32 + (q[2] * 1.2).floor() as i32;
                if k.rem_euclid(2) == 0 {
                    0.8
                } else {
                    0.0
                }
            }
            4 => {
                // Concentric rings about the object's centre.
                let r = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt() * 1.3;
                ((r - r.floor() - 0.55) * 9.0).clamp(0.0, 1.0)
            }
            _ => {
                // A thin grid of lines along the object's x and y axes.
                let line = |x: f32| ((x * 0.9 - (x * 0.9).round()).abs() - 0.08) * -25.0;
                line(q[0]).max(line(q[1])).clamp(0.0, 1.0)
            }
        };
        c = mix(c, self.accent, pat);
        c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_continuous_and_bounded() {
        for i in 0..1000 {
            let p = [i as f32 * 0.013, i as f32 * 0.007, 0.5];
            let a = value_noise(7, p);
            let b = value_noise(7, [p[0] + 1e-4, p[1], p[2]]);
            assert!((0.0..1.0).contains(&a));
            assert!((a - b).abs() < 1e-2);
        }
    }
}
