//! Colour jitter on planar `f32` spans (one slice per channel), written so
//! that the compiler vectorises every loop: torchvision's `adjust_brightness`,
//! `adjust_contrast`, `adjust_saturation` and `adjust_hue` on float images,
//! each clamped to [0, 1], without branches, `floor` or `fmod` per pixel.
//!
//! Hue uses the hexcone form of HSV: a hue rotation keeps the maximum and
//! the minimum of (R, G, B) (V and S are unchanged) and moves the channels
//! along the hexagon, `c = max − chroma · clamp(min(k, 4 − k), 0, 1)` with
//! `k = (n + 6h) mod 6`, n = 5, 3, 1 for R, G, B. That is torchvision's
//! `_hsv2rgb(_rgb2hsv(x) + shift)` written without the division by V and
//! the sector switch; it agrees to float rounding (≤ 1 level in rgb8, the
//! golden tests check it against torchvision's own output).

#![allow(
    clippy::inline_always,
    reason = "the pixel loops must be inlined into the AVX2 entry point to be compiled for AVX2"
)]

use crate::aug::Jitter;

/// torchvision's grayscale weights.
const GRAY: [f32; 3] = [0.2989, 0.587, 0.114];

#[inline(always)]
fn clamp01(x: f32) -> f32 {
    // Plain compares (not `f32::clamp`) so that this is one max and one min.
    let y = if x < 0.0 { 0.0 } else { x };
    if y > 1.0 {
        1.0
    } else {
        y
    }
}

#[inline(always)]
fn max2(a: f32, b: f32) -> f32 {
    if a > b {
        a
    } else {
        b
    }
}

#[inline(always)]
fn min2(a: f32, b: f32) -> f32 {
    if a < b {
        a
    } else {
        b
    }
}

/// Gray value of one pixel (torchvision's `rgb_to_grayscale`).
#[inline(always)]
pub(crate) fn gray(r: f32, g: f32, b: f32) -> f32 {
    GRAY[0] * r + GRAY[1] * g + GRAY[2] * b
}

/// Apply jitter operation `op` (0 brightness, 1 contrast, 2 saturation,
/// 3 hue) of `j` to the pixels of three equally long channel slices.
/// `mean` is the grayscale mean that contrast blends with.
#[inline(always)]
pub(crate) fn apply_op(op: u8, j: &Jitter, mean: f32, r: &mut [f32], g: &mut [f32], b: &mut [f32]) {
    let n = r.len();
    let (g, b) = (&mut g[..n], &mut b[..n]);
    // A factor ≤ 1 keeps [0, 1] (a scale, or a convex blend of two values
    // in [0, 1]; the f32 rounding is monotonic, so it cannot step out):
    // the clamps are then identities and are skipped.
    match op {
        0 => {
            let f = j.brightness as f32;
            for c in [r, g, b] {
                if f <= 1.0 {
                    for x in c.iter_mut() {
                        *x *= f;
                    }
                } else {
                    for x in c.iter_mut() {
                        *x = min2(*x * f, 1.0);
                    }
                }
            }
        }
        1 => {
            let f = j.contrast as f32;
            let m = (1.0 - f) * mean;
            for c in [r, g, b] {
                if f <= 1.0 {
                    for x in c.iter_mut() {
                        *x = f * *x + m;
                    }
                } else {
                    for x in c.iter_mut() {
                        *x = clamp01(f * *x + m);
                    }
                }
            }
        }
        2 => {
            let f = j.saturation as f32;
            let f1 = 1.0 - f;
            if f <= 1.0 {
                for i in 0..n {
                    let gr = f1 * gray(r[i], g[i], b[i]);
                    r[i] = f * r[i] + gr;
                    g[i] = f * g[i] + gr;
                    b[i] = f * b[i] + gr;
                }
            } else {
                for i in 0..n {
                    let gr = f1 * gray(r[i], g[i], b[i]);
                    r[i] = clamp01(f * r[i] + gr);
                    g[i] = clamp01(f * g[i] + gr);
                    b[i] = clamp01(f * b[i] + gr);
                }
            }
        }
        3 => hue(j.hue as f32, r, g, b),
        _ => {}
    }
}

/// Rotate the hue of every pixel by `shift` (a fraction of a turn).
#[inline(always)]
fn hue(shift: f32, r: &mut [f32], g: &mut [f32], b: &mut [f32]) {
    let n = r.len();
    let (g, b) = (&mut g[..n], &mut b[..n]);
    let d6 = 6.0 * shift;
    for i in 0..n {
        let (rr, gg, bb) = (r[i], g[i], b[i]);
        let maxc = max2(max2(rr, gg), bb);
        let minc = min2(min2(rr, gg), bb);
        let chroma = maxc - minc;
        // torchvision: the sector of the maximum (r first, then g), the
        // signed distance to it over the chroma (1 for grays, whose chroma 0
        // makes every channel the maximum below).
        let crd = if chroma > 0.0 { chroma } else { 1.0 };
        let is_r = maxc == rr;
        let is_g = !is_r && maxc == gg;
        let num = if is_r {
            gg - bb
        } else if is_g {
            bb - rr
        } else {
            rr - gg
        };
        let off = if is_r {
            0.0
        } else if is_g {
            2.0
        } else {
            4.0
        };
        // 6h in [-1, 5] plus a shift of at most ±3 (|hue| ≤ 0.5, as
        // torchvision requires): one select each way wraps into [0, 6).
        let mut h6 = off + num / crd + d6;
        h6 = if h6 < 0.0 { h6 + 6.0 } else { h6 };
        h6 = if h6 >= 6.0 { h6 - 6.0 } else { h6 };
        let chan = |n: f32| {
            let k = n + h6;
            let k = if k >= 6.0 { k - 6.0 } else { k };
            maxc - chroma * clamp01(min2(k, 4.0 - k))
        };
        r[i] = chan(5.0);
        g[i] = chan(3.0);
        b[i] = chan(1.0);
    }
}

/// Sum of the gray values of three channel slices, in eight explicit lanes
/// (vectorises; the summation order is fixed, so every kernel gets the
/// same bits).
#[inline(always)]
pub(crate) fn gray_sum(r: &[f32], g: &[f32], b: &[f32]) -> f64 {
    let n = r.len();
    let (g, b) = (&g[..n], &b[..n]);
    let mut lanes = [0.0f32; 8];
    for (i, v) in r.iter().enumerate() {
        lanes[i % 8] += gray(*v, g[i], b[i]);
    }
    lanes.iter().map(|&x| f64::from(x)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// torchvision's `_rgb2hsv` → shift → `_hsv2rgb`: the reference renderer's literal formulas.
    fn hue_literal(c: [f32; 3], shift: f32) -> [f32; 3] {
        let (h, s, v) = crate::render::rgb2hsv(c[0], c[1], c[2]);
        let h = (h + shift).rem_euclid(1.0);
        let (r, g, b) = crate::render::hsv2rgb(h, s, v);
        [r, g, b]
    }

    #[test]
    fn hexcone_hue_equals_torchvision_formulas() {
        // Every 5th rgb8 colour cube point, shifts across the range and the wrap.
        let mut worst = 0.0f32;
        for &shift in &[-0.5f32, -0.2, -0.1337, -1e-3, 0.0, 0.05, 1.0 / 6.0, 0.2, 0.4999] {
            let (mut r, mut g, mut b) = (Vec::new(), Vec::new(), Vec::new());
            for ri in (0..=255).step_by(5) {
                for gi in (0..=255).step_by(5) {
                    for bi in (0..=255).step_by(5) {
                        r.push(ri as f32 / 255.0);
                        g.push(gi as f32 / 255.0);
                        b.push(bi as f32 / 255.0);
                    }
                }
            }
            let lit: Vec<[f32; 3]> = (0..r.len()).map(|i| hue_literal([r[i], g[i], b[i]], shift)).collect();
            hue(shift, &mut r, &mut g, &mut b);
            for (i, l) in lit.iter().enumerate() {
                worst = worst.max((r[i] - l[0]).abs()).max((g[i] - l[1]).abs()).max((b[i] - l[2]).abs());
            }
        }
        assert!(worst < 2e-6, "worst {worst}");
    }

    #[test]
    fn linear_ops_and_clamps() {
        let j =
            Jitter { applied: true, order: [0, 1, 2, 3], brightness: 1.5, contrast: 0.5, saturation: 0.0, hue: 0.0 };
        let (mut r, mut g, mut b) = (vec![0.8f32, 0.2], vec![0.4f32, 0.2], vec![0.1f32, 0.2]);
        apply_op(0, &j, 0.0, &mut r, &mut g, &mut b);
        assert_eq!(r[0], 1.0, "clamped");
        assert!((g[0] - 0.6).abs() < 1e-6);
        apply_op(1, &j, 0.5, &mut r, &mut g, &mut b);
        assert!((r[1] - (0.5 * 0.3 + 0.25)).abs() < 1e-6);
        // Saturation 0 gives the gray of the pixel in every channel.
        let gr = gray(r[0], g[0], b[0]);
        apply_op(2, &j, 0.0, &mut r, &mut g, &mut b);
        assert!((r[0] - gr).abs() < 1e-6 && (b[0] - gr).abs() < 1e-6);
        assert!((gray_sum(&[0.2, 0.6], &[0.2, 0.6], &[0.2, 0.6]) - 0.8 * 0.9999).abs() < 1e-6);
    }
}
