//! The sanity baseline that needs no network: a dense descriptor per pixel
//! made from the image itself, the RGB values of a (2r+1)×(2r+1) patch
//! around the pixel at one or more sampling strides, each scale normalised
//! to zero mean and unit standard deviation (borders clamp to the edge).

use super::desc::DescImage;
use rayon::prelude::*;

/// Settings of the patch descriptor.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct PatchSettings {
    /// Patch radius r: (2r+1)² samples per scale.
    pub radius: usize,
    /// Sampling strides, one scale each (1 = adjacent pixels).
    pub strides: Vec<usize>,
}

impl Default for PatchSettings {
    /// 5×5 patches at strides 1 and 2 (150 dimensions).
    fn default() -> Self {
        Self { radius: 2, strides: vec![1, 2] }
    }
}

impl PatchSettings {
    /// Descriptor dimension D.
    #[must_use]
    pub fn dim(&self) -> usize {
        (2 * self.radius + 1).pow(2) * 3 * self.strides.len()
    }
}

/// The patch descriptor image of `rgb`.
#[must_use]
pub fn patch_descriptors(rgb: &image::RgbImage, s: &PatchSettings) -> DescImage {
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let dim = s.dim();
    let per_scale = dim / s.strides.len().max(1);
    let raw = rgb.as_raw();
    let r = s.radius as isize;
    let mut data = vec![0.0f32; w * h * dim];
    data.par_chunks_mut(w * dim).enumerate().for_each(|(y, row)| {
        for x in 0..w {
            let out = &mut row[x * dim..(x + 1) * dim];
            for (si, &stride) in s.strides.iter().enumerate() {
                let seg = &mut out[si * per_scale..(si + 1) * per_scale];
                let mut n = 0;
                for dy in -r..=r {
                    let yy = (y as isize + dy * stride as isize).clamp(0, h as isize - 1) as usize;
                    for dx in -r..=r {
                        let xx = (x as isize + dx * stride as isize).clamp(0, w as isize - 1) as usize;
                        let p = (yy * w + xx) * 3;
                        for c in 0..3 {
                            seg[n] = f32::from(raw[p + c]) / 255.0;
                            n += 1;
                        }
                    }
                }
                let mean = seg.iter().sum::<f32>() / per_scale as f32;
                let var = seg.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / per_scale as f32;
                // A flat patch keeps small values instead of dividing by zero.
                let inv = 1.0 / (var.sqrt() + 1e-2);
                for v in seg.iter_mut() {
                    *v = (*v - mean) * inv;
                }
            }
        }
    });
    DescImage { width: w, height: h, dim, data }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn patches_are_normalised_and_find_a_shifted_image() {
        // A textured image and the same image shifted right by 3 px.
        let tex = |x: u32, y: u32| -> [u8; 3] {
            let v = (x * 37 + y * 91 + (x * y) % 13 * 17) % 256;
            [v as u8, (v * 3 % 256) as u8, ((x * 7 + y * 5) % 256) as u8]
        };
        let a = image::RgbImage::from_fn(40, 30, |x, y| image::Rgb(tex(x, y)));
        let b = image::RgbImage::from_fn(40, 30, |x, y| image::Rgb(tex(x.saturating_sub(3), y)));
        let s = PatchSettings::default();
        let (da, db) = (patch_descriptors(&a, &s), patch_descriptors(&b, &s));
        assert_eq!(da.dim, 150);
        // Each scale has zero mean.
        let seg = &da.at(10, 10)[..75];
        assert!(seg.iter().sum::<f32>().abs() < 1e-3);
        let q = da.at(20, 15).to_vec();
        let hit = super::super::desc::nearest(&db, &q)[0] as usize;
        assert_eq!((hit % 40, hit / 40), (23, 15));
    }
}
