//! Rendering a view: colour jitter on the original (float [0, 1], in the
//! sampled order, exactly as torchvision's `adjust_*`), then one warp by the
//! composed matrix with bilinear sampling, trilinear over a box pyramid
//! where the view shrinks the image (antialiasing), and fill 0 wherever the
//! per-stage validity fails.
//!
//! Two renderers: [`ViewRenderer`] (module `fast`, what the pipeline uses:
//! one prepared pyramid per frame, vectorised loops, jitter per output
//! pixel) and [`render_view_reference`] (the literal order of the design
//! note, float throughout, slow), which the tests hold the fast one to.

mod colour;
mod fast;

pub use fast::{render_view_fast, Kernel, ViewRenderer};

use crate::aug::{Jitter, ViewGeometry};

pub use donkit_format::settings::ViewPng;

/// PNG of a rendered view (rgb8): fdeflate's Huffman-only compression with
/// the Sub filter, the same settings and bytes as the frames' own `rgb.png`
/// ([`crate::png::encode_rgb8_sub`]: the `png` crate's `Fast` mode). One
/// function so that the pipeline and `bench-pairs` encode alike.
#[must_use]
pub fn encode_view_png(width: u32, height: u32, rgb8: &[u8]) -> Vec<u8> {
    encode_view_png_with(width, height, rgb8, ViewPng::Fast)
}

/// PNG of a rendered view with the chosen encoding.
#[must_use]
pub fn encode_view_png_with(width: u32, height: u32, rgb8: &[u8], how: ViewPng) -> Vec<u8> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder;
    match how {
        ViewPng::Fast => {
            let mut out = Vec::new();
            crate::png::encode_rgb8_sub(width, height, rgb8, &mut out);
            out
        }
        ViewPng::Stored => {
            // Room for the whole file up front (the bytes plus block
            // headers), so the encoder's output does not grow by copies.
            let mut out = Vec::with_capacity(rgb8.len() + rgb8.len() / 1024 * 8 + height as usize + 1024);
            PngEncoder::new_with_quality(&mut out, CompressionType::Uncompressed, FilterType::NoFilter)
                .write_image(rgb8, width, height, image::ExtendedColorType::Rgb8)
                .expect("PNG encoding into memory of a consistent buffer");
            out
        }
    }
}

/// A float RGB image, channels interleaved, values in [0, 1].
#[derive(Debug, Clone, PartialEq)]
pub struct RgbF {
    /// Width.
    pub width: u32,
    /// Height.
    pub height: u32,
    /// `width * height * 3` values.
    pub data: Vec<f32>,
}

impl RgbF {
    /// From packed rgb8.
    #[must_use]
    pub fn from_rgb8(width: u32, height: u32, rgb: &[u8]) -> Self {
        Self { width, height, data: rgb.iter().map(|&b| f32::from(b) / 255.0).collect() }
    }

    /// To packed rgb8 (round to nearest).
    #[must_use]
    pub fn to_rgb8(&self) -> Vec<u8> {
        self.data.iter().map(|&x| (x.clamp(0.0, 1.0) * 255.0 + 0.5) as u8).collect()
    }

    /// Half size by 2×2 box filter (odd edges replicate).
    #[must_use]
    pub fn half(&self) -> Self {
        let (w, h) = (self.width.div_ceil(2).max(1), self.height.div_ceil(2).max(1));
        let mut data = vec![0.0f32; (w * h * 3) as usize];
        let at = |x: u32, y: u32, c: usize| {
            let (x, y) = (x.min(self.width - 1), y.min(self.height - 1));
            self.data[(y as usize * self.width as usize + x as usize) * 3 + c]
        };
        for y in 0..h {
            for x in 0..w {
                for c in 0..3 {
                    data[(y as usize * w as usize + x as usize) * 3 + c] = 0.25
                        * (at(2 * x, 2 * y, c)
                            + at(2 * x + 1, 2 * y, c)
                            + at(2 * x, 2 * y + 1, c)
                            + at(2 * x + 1, 2 * y + 1, c));
                }
            }
        }
        Self { width: w, height: h, data }
    }

    /// Bilinear sample at cont point `p` (pixel centres at +0.5), clamped at the border.
    #[inline]
    #[must_use]
    pub fn bilinear(&self, p: [f64; 2]) -> [f32; 3] {
        let x = (p[0] - 0.5).clamp(0.0, f64::from(self.width - 1));
        let y = (p[1] - 0.5).clamp(0.0, f64::from(self.height - 1));
        // Non-negative after the clamp: truncation is floor.
        let (x0, y0) = (x as u32, y as u32);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = ((x - f64::from(x0)) as f32, (y - f64::from(y0)) as f32);
        let w = self.width as usize;
        let px = |x: u32, y: u32| (y as usize * w + x as usize) * 3;
        let (a, b, c, d) = (px(x0, y0), px(x1, y0), px(x0, y1), px(x1, y1));
        let mut out = [0.0f32; 3];
        for (k, o) in out.iter_mut().enumerate() {
            let top = self.data[a + k] + (self.data[b + k] - self.data[a + k]) * fx;
            let bot = self.data[c + k] + (self.data[d + k] - self.data[c + k]) * fx;
            *o = top + (bot - top) * fy;
        }
        out
    }
}

fn gray(r: f32, g: f32, b: f32) -> f32 {
    0.2989 * r + 0.587 * g + 0.114 * b
}

pub(crate) fn rgb2hsv(r: f32, g: f32, b: f32) -> (f32, f32, f32) {
    // torchvision `_rgb2hsv`.
    let maxc = r.max(g).max(b);
    let minc = r.min(g).min(b);
    let eqc = maxc == minc;
    let cr = maxc - minc;
    let s = cr / if eqc { 1.0 } else { maxc };
    let crd = if eqc { 1.0 } else { cr };
    let (rc, gc, bc) = ((maxc - r) / crd, (maxc - g) / crd, (maxc - b) / crd);
    let hr = if maxc == r { bc - gc } else { 0.0 };
    let hg = if maxc == g && maxc != r { 2.0 + rc - bc } else { 0.0 };
    let hb = if maxc != g && maxc != r { 4.0 + gc - rc } else { 0.0 };
    let h = (hr + hg + hb) / 6.0 + 1.0;
    let h = h - h.floor();
    (h, s, maxc)
}

pub(crate) fn hsv2rgb(h: f32, s: f32, v: f32) -> (f32, f32, f32) {
    // torchvision `_hsv2rgb`.
    let i = (h * 6.0).floor();
    let f = h * 6.0 - i;
    let i = (i as i32).rem_euclid(6);
    let p = (v * (1.0 - s)).clamp(0.0, 1.0);
    let q = (v * (1.0 - s * f)).clamp(0.0, 1.0);
    let t = (v * (1.0 - s * (1.0 - f))).clamp(0.0, 1.0);
    match i {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    }
}

/// Apply colour jitter in place, in the sampled order (torchvision's
/// `adjust_brightness`, `adjust_contrast`, `adjust_saturation`,
/// `adjust_hue` on float images, each clamped to [0, 1]).
pub fn jitter(img: &mut RgbF, j: &Jitter) {
    if !j.applied {
        return;
    }
    for &op in &j.order {
        match op {
            0 => {
                let f = j.brightness as f32;
                img.data.iter_mut().for_each(|x| *x = (*x * f).clamp(0.0, 1.0));
            }
            1 => {
                let f = j.contrast as f32;
                let n = (img.width * img.height) as f64;
                let mean =
                    (img.data.chunks_exact(3).map(|p| f64::from(gray(p[0], p[1], p[2]))).sum::<f64>() / n) as f32;
                img.data.iter_mut().for_each(|x| *x = (f * *x + (1.0 - f) * mean).clamp(0.0, 1.0));
            }
            2 => {
                let f = j.saturation as f32;
                for p in img.data.chunks_exact_mut(3) {
                    let g = gray(p[0], p[1], p[2]);
                    for x in p.iter_mut() {
                        *x = (f * *x + (1.0 - f) * g).clamp(0.0, 1.0);
                    }
                }
            }
            _ => {
                let f = j.hue as f32;
                for p in img.data.chunks_exact_mut(3) {
                    let (h, s, v) = rgb2hsv(p[0], p[1], p[2]);
                    let h = h + f;
                    let h = h - h.floor();
                    let (r, g, b) = hsv2rgb(h, s, v);
                    p[0] = r;
                    p[1] = g;
                    p[2] = b;
                }
            }
        }
    }
}

/// A box pyramid of an image (level 0 = the image).
pub struct Pyramid {
    /// Level 0 is the image; each next level is half the size.
    pub levels: Vec<RgbF>,
}

impl Pyramid {
    /// Build down to 1 pixel or `max_levels`.
    #[must_use]
    pub fn new(img: RgbF, max_levels: usize) -> Self {
        let mut levels = vec![img];
        while levels.len() < max_levels {
            let last = levels.last().expect("non-empty");
            if last.width <= 1 && last.height <= 1 {
                break;
            }
            let h = last.half();
            levels.push(h);
        }
        Self { levels }
    }

    /// Trilinear sample at cont point `p` of level 0 with footprint `scale`
    /// (original pixels per output pixel).
    #[must_use]
    pub fn sample(&self, p: [f64; 2], scale: f64) -> [f32; 3] {
        if scale <= 1.0 || self.levels.len() == 1 {
            return self.levels[0].bilinear(p);
        }
        // log2 by exponent and a linear mantissa: exact at powers of two,
        // monotonic in between (all a level-of-detail blend needs).
        let sf = scale as f32;
        let bits = sf.to_bits();
        let exp = ((bits >> 23) & 0xff) as i32 - 127;
        let mant = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000) - 1.0;
        let lv = f64::from((exp as f32 + mant).min((self.levels.len() - 1) as f32));
        let l0 = lv.floor() as usize;
        let l1 = (l0 + 1).min(self.levels.len() - 1);
        let t = (lv - l0 as f64) as f32;
        let at = |l: usize| {
            let f = f64::from(1u32 << l);
            self.levels[l].bilinear([p[0] / f, p[1] / f])
        };
        let (a, b) = (at(l0), at(l1));
        [a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t, a[2] + (b[2] - a[2]) * t]
    }
}

/// The per-pixel part of colour jitter, in the sampled order, given the
/// contrast mean.
#[inline]
fn jitter_pixel(c: [f32; 3], j: &Jitter, mean: f32) -> [f32; 3] {
    jitter_ops(c, &j.order, j, mean)
}

#[inline]
fn jitter_ops(mut c: [f32; 3], ops: &[u8], j: &Jitter, mean: f32) -> [f32; 3] {
    for &op in ops {
        match op {
            0 => {
                let f = j.brightness as f32;
                c = c.map(|x| (x * f).clamp(0.0, 1.0));
            }
            1 => {
                let f = j.contrast as f32;
                c = c.map(|x| (f * x + (1.0 - f) * mean).clamp(0.0, 1.0));
            }
            2 => {
                let f = j.saturation as f32;
                let g = gray(c[0], c[1], c[2]);
                c = c.map(|x| (f * x + (1.0 - f) * g).clamp(0.0, 1.0));
            }
            3 => {
                let (h, s, v) = rgb2hsv(c[0], c[1], c[2]);
                let h = h + j.hue as f32;
                let (r, g, b) = hsv2rgb(h - h.floor(), s, v);
                c = [r, g, b];
            }
            _ => {}
        }
    }
    c
}

/// The grayscale mean that `adjust_contrast` blends with: the mean over the
/// whole original after the operations that precede contrast in the order,
/// evaluated on pyramid level 2 (box filtering keeps the mean; only clamping
/// and hue make it differ, by far less than one grey level).
#[must_use]
pub fn contrast_mean(pyr: &Pyramid, j: &Jitter) -> f32 {
    let k = j.order.iter().position(|&o| o == 1).unwrap_or(4);
    let before = &j.order[..k];
    let lvl = &pyr.levels[2.min(pyr.levels.len() - 1)];
    let mut sum = 0.0f64;
    for p in lvl.data.chunks_exact(3) {
        let c = jitter_ops([p[0], p[1], p[2]], before, j, 0.0);
        sum += f64::from(gray(c[0], c[1], c[2]));
    }
    (sum / (lvl.data.len() / 3).max(1) as f64) as f32
}

/// One linear-fractional map evaluated incrementally along a row.
struct RowMap {
    m: crate::geom::Mat3,
}

impl RowMap {
    #[inline]
    fn at(&self, x: f64, y: f64) -> (f64, f64, f64) {
        let m = &self.m;
        (m[0][0] * x + m[0][1] * y + m[0][2], m[1][0] * x + m[1][1] * y + m[1][2], m[2][0] * x + m[2][1] * y + m[2][2])
    }
}

/// Render one view as rgb8 from the frame's pyramid (shared by all pairs of
/// the frame): one warp by the composed matrix, trilinear where the view
/// shrinks the image, fill 0 wherever a stage leaves its frame, colour
/// jitter per output pixel in the sampled order (contrast mean from the
/// whole original).
#[must_use]
pub fn render_view_pyr(pyr: &Pyramid, j: &Jitter, g: &ViewGeometry) -> Vec<u8> {
    let [ow, oh] = g.output;
    let [w, h] = [f64::from(g.input[0]), f64::from(g.input[1])];
    let mean = if j.applied { contrast_mean(pyr, j) } else { 0.0 };
    let crop_inv = crate::geom::inverse(&g.crop).expect("crop is invertible");
    let persp_inv = crate::geom::inverse(&g.perspective).expect("perspective is invertible");
    let to_b = RowMap { m: crop_inv };
    let to_a = RowMap { m: crate::geom::mul(&persp_inv, &crop_inv) };
    let to_p = RowMap { m: g.orig_from_view };
    let inside = |x: f64, y: f64| x >= 0.5 && x <= w - 0.5 && y >= 0.5 && y <= h - 0.5;
    let [cl, ct, cw, ch] = g.crop_window;
    let in_window = |x: f64, y: f64| x >= cl + 0.5 && x <= cl + cw - 0.5 && y >= ct + 0.5 && y <= ct + ch - 0.5;
    let mut out = vec![0u8; (ow * oh * 3) as usize];
    let m = &g.orig_from_view;
    for v in 0..oh {
        let y = f64::from(v) + 0.5;
        for u in 0..ow {
            let x = f64::from(u) + 0.5;
            let (bx, by, bw) = to_b.at(x, y);
            if bw <= 1e-12 || !in_window(bx / bw, by / bw) {
                continue;
            }
            let (ax, ay, aw) = to_a.at(x, y);
            if aw <= 1e-12 || !inside(ax / aw, ay / aw) {
                continue;
            }
            let (px, py, pw) = to_p.at(x, y);
            if pw <= 1e-12 {
                continue;
            }
            let (p0, p1) = (px / pw, py / pw);
            if !inside(p0, p1) {
                continue;
            }
            // Footprint from the analytic Jacobian of the homography.
            let inv = 1.0 / pw;
            let dxu = (m[0][0] - p0 * m[2][0]) * inv;
            let dyu = (m[1][0] - p1 * m[2][0]) * inv;
            let dxv = (m[0][1] - p0 * m[2][1]) * inv;
            let dyv = (m[1][1] - p1 * m[2][1]) * inv;
            let scale = (dxu * dxu + dyu * dyu).max(dxv * dxv + dyv * dyv).sqrt();
            let mut c = pyr.sample([p0, p1], scale);
            if j.applied {
                c = jitter_pixel(c, j, mean);
            }
            let o = ((v * ow + u) * 3) as usize;
            for k in 0..3 {
                out[o + k] = (c[k].clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
            }
        }
    }
    out
}

/// Render one view of `orig` (rgb8) as rgb8 (builds the pyramid; use
/// [`render_view_pyr`] to share it between the views of a frame).
#[must_use]
pub fn render_view(width: u32, height: u32, orig_rgb8: &[u8], j: &Jitter, g: &ViewGeometry) -> Vec<u8> {
    let pyr = Pyramid::new(RgbF::from_rgb8(width, height, orig_rgb8), 6);
    render_view_pyr(&pyr, j, g)
}

/// Jitter applied to the whole original first, then the same warp: the
/// literal order of the design note, kept as the reference that the fast
/// path is tested against.
#[must_use]
pub fn render_view_reference(width: u32, height: u32, orig_rgb8: &[u8], j: &Jitter, g: &ViewGeometry) -> Vec<u8> {
    let mut img = RgbF::from_rgb8(width, height, orig_rgb8);
    jitter(&mut img, j);
    let pyr = Pyramid::new(img, 6);
    let none = Jitter { applied: false, ..j.clone() };
    render_view_pyr(&pyr, &none, g)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hsv_roundtrip_and_hue_shift() {
        for &(r, g, b) in &[(0.2f32, 0.5f32, 0.9f32), (0.9, 0.1, 0.1), (0.3, 0.3, 0.3), (0.0, 1.0, 0.5)] {
            let (h, s, v) = rgb2hsv(r, g, b);
            let (r2, g2, b2) = hsv2rgb(h, s, v);
            assert!((r - r2).abs() < 1e-5 && (g - g2).abs() < 1e-5 && (b - b2).abs() < 1e-5);
        }
        // Red shifted by 1/3 becomes green.
        let (h, s, v) = rgb2hsv(1.0, 0.0, 0.0);
        let (r, g, b) = hsv2rgb((h + 1.0 / 3.0) % 1.0, s, v);
        assert!(r.abs() < 1e-5 && (g - 1.0).abs() < 1e-5 && b.abs() < 1e-5);
    }

    #[test]
    fn jitter_ops() {
        let mut img = RgbF { width: 2, height: 1, data: vec![0.5, 0.5, 0.5, 1.0, 0.0, 0.0] };
        let j =
            Jitter { applied: true, order: [0, 1, 2, 3], brightness: 1.2, contrast: 1.0, saturation: 1.0, hue: 0.0 };
        jitter(&mut img, &j);
        assert!((img.data[0] - 0.6).abs() < 1e-6 && (img.data[3] - 1.0).abs() < 1e-6, "clamped");
        let mut img = RgbF { width: 2, height: 1, data: vec![0.2, 0.2, 0.2, 0.6, 0.6, 0.6] };
        let j =
            Jitter { applied: true, order: [1, 0, 2, 3], brightness: 1.0, contrast: 0.5, saturation: 1.0, hue: 0.0 };
        jitter(&mut img, &j);
        // Mean gray 0.4 (weights sum to 0.9999): 0.5*0.2 + 0.5*0.39996.
        assert!((img.data[0] - 0.29998).abs() < 1e-4, "{:?}", img.data);
    }

    #[test]
    fn pyramid_blurs_when_shrinking() {
        // A fine checkerboard averaged at scale 4 is mid-gray; bilinear alone aliases.
        let (w, h) = (64u32, 64u32);
        let data: Vec<f32> = (0..w * h)
            .flat_map(|i| {
                let v = if (i % w + i / w) % 2 == 0 { 1.0 } else { 0.0 };
                [v, v, v]
            })
            .collect();
        let pyr = Pyramid::new(RgbF { width: w, height: h, data }, 6);
        let c = pyr.sample([32.0, 32.0], 4.0);
        assert!((c[0] - 0.5).abs() < 0.05, "{c:?}");
    }
}
