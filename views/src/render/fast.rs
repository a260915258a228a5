//! The fast view renderer: one warp of a frame by a view's composed
//! homography, trilinear over a box pyramid shared by all views of the frame,
//! per-stage validity solved per row, colour jitter per output pixel.
//!
//! Per output row the valid pixels form one interval (each stage's frame is
//! convex and a homography maps the row to a line), solved from the linear
//! inequalities of every stage and confirmed at its ends with the exact
//! per-pixel test of [`super::render_view_pyr`], so the fill is the same.
//! Inside the interval, in chunks of `CHUNK` pixels: the source point and
//! the level of detail are computed for the whole chunk (vectorised, in
//! several short loops: each keeps its values in registers, where one long
//! loop spilled them, 20 % of the render's time), the
//! 2×2 taps of both pyramid levels are fetched (packed 10-bit texels, one
//! `u32` each, from one padded atlas), then unpacked, interpolated with
//! float weights, blended between the levels, jittered in the sampled order
//! and rounded to rgb8 (vectorised again). The loops are compiled twice, for the baseline target and for
//! AVX2 (chosen at run time); both give the same bytes.
//!
//! Colour jitter after the warp instead of before it: every jitter operation
//! is a continuous, piecewise-linear function of a pixel's colour (a scale,
//! a blend, a hue rotation within a hexcone sector, each followed by a clamp)
//! and the contrast mean is the whole original's, so interpolating then
//! jittering equals jittering then interpolating except where the taps of
//! one output pixel straddle a clamp or a hue sector. The tests measure the
//! difference against the literal order ([`super::render_view_reference`]):
//! 37.7–49.7 dB on the replay fixtures, while both renderers stay within the
//! design note's replay criteria against torchvision itself.

#![allow(
    clippy::inline_always,
    reason = "the pixel loops must be inlined into the AVX2 entry point to be compiled for AVX2"
)]

use super::colour::{apply_op, gray, gray_sum};
use crate::aug::{Jitter, ViewGeometry};
use crate::geom::{self, Mat3};

/// Pixels per chunk of the inner pipeline.
const CHUNK: usize = 64;
/// Pyramid levels (the same as the reference's).
const LEVELS: usize = 6;
/// Texel value scale: a texel channel holds `4 × value` (10 bits), so the
/// box levels keep a quarter of a grey level.
const TEXEL_SCALE: u32 = 4;
/// Bits per channel in a packed texel.
const LANE: u32 = 10;
const LANE_MASK: u32 = (1 << LANE) - 1;
/// Texel units → [0, 1].
const TO_UNIT: f32 = 1.0 / (TEXEL_SCALE as f32 * 255.0);

#[inline]
fn pack(r: u32, g: u32, b: u32) -> u32 {
    r | (g << LANE) | (b << (2 * LANE))
}

/// `round(num / 2^shift)` with ties to even (unbiased box levels).
#[inline]
fn shr_round_even(num: u32, shift: u32) -> u32 {
    let (q, r, half) = (num >> shift, num & ((1 << shift) - 1), (1u32 << shift) >> 1);
    // Without branches (ties are data): up when past half, or at half and odd.
    // A shift of 0 has no remainder (r == half == 0) and never rounds up.
    let up = u32::from(r > half) | (u32::from(r == half) & q & 1);
    q + (up & u32::from(shift > 0))
}

/// One frame prepared for rendering any number of its views: the box
/// pyramid as packed 10-bit texels in one padded atlas, and what the
/// contrast means need. Build it once per frame and share it between the
/// frame's pairs ([`ViewRenderer::render`] takes `&self`); a worker that
/// goes from frame to frame keeps one and [`ViewRenderer::reset`]s it.
#[derive(Debug, Clone)]
pub struct ViewRenderer {
    width: u32,
    height: u32,
    /// Atlas row stride (texels): the width plus one replicated column.
    stride: usize,
    /// Twice the rows reserved for level 0: level `l` starts at row
    /// `2hp − 2hp / 2^l` (so that its offset is arithmetic, not a lookup)
    /// and has one replicated row and column past its edges.
    two_hp: u32,
    levels: usize,
    /// Packed texels (R | G << 10 | B << 20, each 4 × value).
    tex: Vec<u32>,
    /// Exact mean gray of the original (for contrast first in the order).
    gray_mean: f32,
    /// A coarse level in float planes (level 2, 4×4 box means), where the
    /// contrast mean after other operations is estimated.
    coarse: [Vec<f32>; 3],
    /// Box-sum buffers of the preparation, kept for [`ViewRenderer::reset`].
    sums: [Vec<[u32; 3]>; 2],
}

impl ViewRenderer {
    /// Prepare a `width`×`height` rgb8 frame (`3·width·height` bytes).
    #[must_use]
    pub fn new(width: u32, height: u32, rgb8: &[u8]) -> Self {
        let mut r = Self {
            width: 0,
            height: 0,
            stride: 0,
            two_hp: 0,
            levels: 0,
            tex: Vec::new(),
            gray_mean: 0.0,
            coarse: [Vec::new(), Vec::new(), Vec::new()],
            sums: [Vec::new(), Vec::new()],
        };
        r.reset(width, height, rgb8);
        r.sums = [Vec::new(), Vec::new()]; // kept only by a renderer that is reset
        r
    }

    /// `spare` reset onto the frame, or a new renderer when there is none:
    /// how a worker going from frame to frame keeps one renderer.
    #[must_use]
    pub fn reuse(spare: Option<Self>, width: u32, height: u32, rgb8: &[u8]) -> Self {
        match spare {
            Some(mut r) => {
                r.reset(width, height, rgb8);
                r
            }
            None => Self::new(width, height, rgb8),
        }
    }

    /// Prepare another frame in place, reusing this renderer's buffers (no
    /// new allocation, and so no page faults, for frames of the same size;
    /// the preparation's box sums, a quarter of the atlas, are kept for the
    /// next reset): the same state as [`ViewRenderer::new`] of that frame.
    pub fn reset(&mut self, width: u32, height: u32, rgb8: &[u8]) {
        match Kernel::best() {
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => {
                #[allow(unsafe_code, reason = "calls an AVX2 function after checking that the CPU has AVX2")]
                // SAFETY: `best()` returns Avx2 only where `is_x86_feature_detected!("avx2")`.
                unsafe {
                    self.reset_avx2(width, height, rgb8);
                }
            }
            _ => self.reset_with(width, height, rgb8),
        }
    }

    /// [`ViewRenderer::reset`]'s integer loops compiled for AVX2 (the same
    /// values: integer operations only, and the float planes from the
    /// same conversions).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn reset_avx2(&mut self, width: u32, height: u32, rgb8: &[u8]) {
        self.reset_with(width, height, rgb8);
    }

    #[inline(always)]
    fn reset_with(&mut self, width: u32, height: u32, rgb8: &[u8]) {
        assert!(width > 0 && height > 0, "empty frame");
        assert_eq!(rgb8.len(), width as usize * height as usize * 3, "rgb8 buffer of a {width}x{height} frame");
        // Level sizes, with the reference's edge replication for odd sizes.
        let mut sizes = vec![(width as usize, height as usize)];
        while sizes.len() < LEVELS {
            let (w, h) = *sizes.last().expect("non-empty");
            if w <= 1 && h <= 1 {
                break;
            }
            sizes.push((w.div_ceil(2).max(1), h.div_ceil(2).max(1)));
        }
        let levels = sizes.len();
        // Atlas: the levels stacked in one column of stride w0 + 1, level l
        // at row 2hp − 2hp/2^l. hp ≥ h0 + 64 and a multiple of 32 leaves
        // every level (ceil(h0/2^l) + 1 rows) its hp/2^l rows.
        let (w0, h0) = sizes[0];
        let stride = w0 + 1;
        let hp = (h0 + 64).div_ceil(32) * 32;
        let two_hp = u32::try_from(2 * hp).expect("frame height fits u32");
        assert!(
            2 * hp < 1 << 22 && (2 * hp * stride) < 1 << 31,
            "a {width}x{height} frame is too large for the renderer's atlas"
        );
        let tex = &mut self.tex;
        tex.clear();
        tex.resize(stride * 2 * hp, 0);
        // Level 0: the frame's bytes, with one replicated row and column.
        for yy in 0..=h0 {
            let src = &rgb8[yy.min(h0 - 1) * w0 * 3..][..w0 * 3];
            let row = &mut tex[yy * stride..][..=w0];
            for (t, p) in row.iter_mut().zip(src.chunks_exact(3)) {
                *t = pack(TEXEL_SCALE * u32::from(p[0]), TEXEL_SCALE * u32::from(p[1]), TEXEL_SCALE * u32::from(p[2]));
            }
            row[w0] = row[w0 - 1];
        }
        // Box sums level by level (level 1 straight from the bytes), each
        // written into the atlas as it is made; two buffers alternate.
        let [mut prev, mut next] = std::mem::take(&mut self.sums);
        let lc = 2.min(levels - 1);
        let den = 255.0 * f64::from(1u32 << (2 * lc));
        for plane in &mut self.coarse {
            plane.clear();
        }
        if lc == 0 {
            for p in rgb8.chunks_exact(3) {
                for (plane, &c) in self.coarse.iter_mut().zip(p) {
                    plane.push((f64::from(c) / den) as f32);
                }
            }
        }
        for l in 1..levels {
            let ((w, h), (nw, nh)) = (sizes[l - 1], sizes[l]);
            next.clear();
            next.resize(nw * nh, [0; 3]);
            for y in 0..nh {
                let (y0, y1) = ((2 * y).min(h - 1), (2 * y + 1).min(h - 1));
                let out = &mut next[y * nw..][..nw];
                if l == 1 {
                    let (r0, r1) = (&rgb8[y0 * w * 3..][..w * 3], &rgb8[y1 * w * 3..][..w * 3]);
                    // Whole 2×2 blocks (six bytes of each row), then an
                    // odd width's last column with itself.
                    let box4 = |o: &mut [u32; 3], (x0, x1): (usize, usize)| {
                        for k in 0..3 {
                            o[k] = u32::from(r0[x0 + k])
                                + u32::from(r0[x1 + k])
                                + u32::from(r1[x0 + k])
                                + u32::from(r1[x1 + k]);
                        }
                    };
                    let whole = w / 2;
                    for (x, o) in out[..whole].iter_mut().enumerate() {
                        box4(o, (6 * x, 6 * x + 3));
                    }
                    if let Some(o) = out.get_mut(whole) {
                        box4(o, (6 * whole, 6 * whole));
                    }
                } else {
                    let (r0, r1) = (&prev[y0 * w..][..w], &prev[y1 * w..][..w]);
                    for (x, o) in out.iter_mut().enumerate() {
                        let (x0, x1) = (2 * x, (2 * x + 1).min(w - 1));
                        let (a, b, c, d) = (r0[x0], r0[x1], r1[x0], r1[x1]);
                        *o = [a[0] + b[0] + c[0] + d[0], a[1] + b[1] + c[1] + d[1], a[2] + b[2] + c[2] + d[2]];
                    }
                }
            }
            let oy = 2 * hp - ((2 * hp) >> l);
            let shift = 2 * l as u32;
            let q = |c: u32| shr_round_even(TEXEL_SCALE * c, shift);
            for yy in 0..=nh {
                let src = &next[yy.min(nh - 1) * nw..][..nw];
                let row = &mut tex[(oy + yy) * stride..][..=nw];
                for (t, v) in row.iter_mut().zip(src) {
                    *t = pack(q(v[0]), q(v[1]), q(v[2]));
                }
                row[nw] = row[nw - 1];
            }
            if l == lc {
                for (k, plane) in self.coarse.iter_mut().enumerate() {
                    plane.extend(next.iter().map(|v| (f64::from(v[k]) / den) as f32));
                }
            }
            std::mem::swap(&mut prev, &mut next);
        }
        self.sums = [prev, next];
        let n = f64::from(width) * f64::from(height);
        // Channel sums in 48 byte lanes (16 pixels; lane j is channel j % 3).
        let mut lanes = [0u64; 48];
        for block in rgb8.chunks(48 * 4096) {
            let mut part = [0u32; 48];
            for px in block.chunks(48) {
                for (p, &b) in part.iter_mut().zip(px) {
                    *p += u32::from(b);
                }
            }
            for (l, p) in lanes.iter_mut().zip(part) {
                *l += u64::from(p);
            }
        }
        let mut chan = [0u64; 3];
        for (j, l) in lanes.iter().enumerate() {
            chan[j % 3] += l;
        }
        self.gray_mean = (f64::from(gray(chan[0] as f32, chan[1] as f32, chan[2] as f32)) / (255.0 * n)) as f32;
        (self.width, self.height, self.stride, self.two_hp, self.levels) = (width, height, stride, two_hp, levels);
    }

    /// Frame width.
    #[must_use]
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Frame height.
    #[must_use]
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The grayscale mean that `adjust_contrast` blends with in view `j`:
    /// the whole original after the operations that precede contrast in the
    /// order. Exact when contrast comes first; otherwise evaluated on the
    /// 4×4 box means (box filtering keeps the mean; only the clamps and the
    /// hue make the estimate differ, by far less than one grey level, which
    /// contrast then scales by |1 − factor| ≤ 0.2).
    #[must_use]
    pub fn contrast_mean(&self, j: &Jitter) -> f32 {
        self.contrast_mean_inline(j)
    }

    #[inline(always)]
    fn contrast_mean_inline(&self, j: &Jitter) -> f32 {
        let k = j.order.iter().position(|&o| o == 1).unwrap_or(4);
        if k == 0 {
            return self.gray_mean;
        }
        let [cr, cg, cb] = &self.coarse;
        let (mut r, mut g, mut b) = ([0.0f32; CHUNK], [0.0f32; CHUNK], [0.0f32; CHUNK]);
        let mut sum = 0.0f64;
        for start in (0..cr.len()).step_by(CHUNK) {
            let n = (cr.len() - start).min(CHUNK);
            r[..n].copy_from_slice(&cr[start..start + n]);
            g[..n].copy_from_slice(&cg[start..start + n]);
            b[..n].copy_from_slice(&cb[start..start + n]);
            for &op in &j.order[..k] {
                apply_op(op, j, 0.0, &mut r[..], &mut g[..], &mut b[..]);
            }
            sum += gray_sum(&r[..n], &g[..n], &b[..n]);
        }
        (sum / cr.len() as f64) as f32
    }

    /// Render one view (rgb8, `output` size of `g`): one warp by
    /// `g.orig_from_view`, trilinear where the view shrinks the image, fill 0
    /// wherever a stage leaves its frame, then the colour jitter `j` on the
    /// valid pixels in the sampled order.
    #[must_use]
    pub fn render(&self, j: &Jitter, g: &ViewGeometry) -> Vec<u8> {
        self.render_with(j, g, Kernel::best())
    }

    /// [`ViewRenderer::render`] with the pixel loops of a given instruction
    /// set (the output is the same byte for byte: every operation is an
    /// element-wise IEEE operation, no reduction is reordered, nothing is
    /// fused). A kernel the CPU lacks falls back to [`Kernel::Baseline`].
    #[must_use]
    pub fn render_with(&self, j: &Jitter, g: &ViewGeometry, kernel: Kernel) -> Vec<u8> {
        let mut out = Vec::new();
        self.render_into_with(j, g, kernel, &mut out);
        out
    }

    /// [`ViewRenderer::render`] into a buffer the caller keeps (cleared and
    /// resized to the view): one buffer per frame saves an allocation and
    /// its page faults per view.
    pub fn render_into(&self, j: &Jitter, g: &ViewGeometry, out: &mut Vec<u8>) {
        self.render_into_with(j, g, Kernel::best(), out);
    }

    /// [`ViewRenderer::render_into`] with the pixel loops of a given instruction set.
    pub fn render_into_with(&self, j: &Jitter, g: &ViewGeometry, kernel: Kernel, out: &mut Vec<u8>) {
        assert_eq!(g.input, [self.width, self.height], "view geometry of another frame size");
        let [ow, oh] = g.output;
        // Filled row by row by `rows` (zeros, then the row's valid pixels,
        // while the row is in L1), not zeroed here as a whole first.
        out.clear();
        out.reserve(ow as usize * oh as usize * 3);
        let rows = RowValidity::new(g);
        match kernel {
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 if kernel.available() => {
                #[allow(unsafe_code, reason = "calls an AVX2 function after checking that the CPU has AVX2")]
                // SAFETY: `available()` checked `is_x86_feature_detected!("avx2")`.
                unsafe {
                    self.rows_avx2(&rows, &g.orig_from_view, j, out);
                }
            }
            _ => self.rows(&rows, &g.orig_from_view, j, out),
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn rows_avx2(&self, rows: &RowValidity, m: &Mat3, j: &Jitter, out: &mut Vec<u8>) {
        self.rows(rows, m, j, out);
    }

    /// The contrast mean, then every valid span of every row, chunk by chunk.
    #[inline(always)]
    fn rows(&self, rows: &RowValidity, m: &Mat3, j: &Jitter, out: &mut Vec<u8>) {
        let mean = if j.applied { self.contrast_mean_inline(j) } else { 0.0 };
        let ow = rows.ow as usize;
        let mut scratch = Scratch::default();
        for v in 0..rows.oh {
            let start = out.len();
            out.resize(start + ow * 3, 0);
            let row = &mut out[start..];
            let Some((u0, u1)) = rows.span(v) else { continue };
            let mut u = u0;
            while u <= u1 {
                let n = ((u1 - u + 1) as usize).min(CHUNK);
                let one_level = self.chunk(m, u, v, n, &mut scratch);
                scratch.finish(n, one_level, j, mean, &mut row[u as usize * 3..(u as usize + n) * 3]);
                u += n as u32;
            }
        }
    }

    /// Source points, levels of detail and the bilinear taps
    /// of both levels for `n` pixels of row `v` from column `u0`; true when
    /// every pixel samples one level only (its blend weight is 0: the
    /// second level's taps are then neither computed nor gathered).
    #[inline(always)]
    fn chunk(&self, m: &Mat3, u0: u32, v: u32, n: usize, s: &mut Scratch) -> bool {
        let lanes = vector_lanes(n);
        let (x0, y) = (f64::from(u0) + 0.5, f64::from(v) + 0.5);
        // Homogeneous source coordinates at the chunk's first pixel (f64),
        // then per-pixel steps in f32 (at most CHUNK steps: no drift).
        let hx0 = (m[0][0] * x0 + m[0][1] * y + m[0][2]) as f32;
        let hy0 = (m[1][0] * x0 + m[1][1] * y + m[1][2]) as f32;
        let hw0 = (m[2][0] * x0 + m[2][1] * y + m[2][2]) as f32;
        let [m00, m01, m10, m11, m20, m21] = [m[0][0], m[0][1], m[1][0], m[1][1], m[2][0], m[2][1]].map(|x| x as f32);
        let lv_max = (self.levels - 1) as f32;
        let top = (self.levels - 1) as i32;
        let stride = self.stride as i32;
        let two_hp = self.two_hp as f32;
        // The pixels' lanes rounded up to whole registers (`vector_lanes`);
        // lanes past `n` compute unused values and are never gathered.
        for i in 0..lanes {
            let fi = i as i32 as f32;
            let (hx, hy, hw) = (hx0 + fi * m00, hy0 + fi * m10, hw0 + fi * m20);
            let inv = 1.0 / hw;
            s.p[0][i] = hx * inv;
            s.p[1][i] = hy * inv;
            s.inv[i] = inv;
        }
        for i in 0..lanes {
            let (p0, p1, inv) = (s.p[0][i], s.p[1][i], s.inv[i]);
            // Footprint from the analytic Jacobian of the homography.
            let dxu = (m00 - p0 * m20) * inv;
            let dyu = (m10 - p1 * m20) * inv;
            let dxv = (m01 - p0 * m21) * inv;
            let dyv = (m11 - p1 * m21) * inv;
            let su = dxu * dxu + dyu * dyu;
            let sv = dxv * dxv + dyv * dyv;
            let scale = (if su > sv { su } else { sv }).sqrt();
            // log2 by exponent and a linear mantissa (as the reference).
            let bits = scale.to_bits();
            let exp = ((bits >> 23) & 0xff) as i32 - 127;
            let mant = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000) - 1.0;
            let lv = exp as f32 + mant;
            let lv = if lv >= 0.0 { lv } else { 0.0 }; // NaN (unused lanes) too
            let lv = if lv > lv_max { lv_max } else { lv };
            // floor(lv) (a float → int cast would not vectorise).
            let la = floor_small(lv);
            s.t[i] = lv - la as f32;
            s.la[i] = la;
        }
        // The taps of each level, a loop per level (few live values each);
        // the second level only where the chunk blends levels at all.
        let one_level = s.t[..n.min(CHUNK)].iter().all(|&t| t == 0.0);
        for i in 0..lanes {
            let (ka, fxa, fya) = level_tap(s.p[0][i], s.p[1][i], s.la[i], stride, two_hp);
            s.k_a[i] = ka;
            s.f_a[0][i] = fxa;
            s.f_a[1][i] = fya;
        }
        if !one_level {
            for i in 0..lanes {
                let la = s.la[i];
                let lb = if la < top { la + 1 } else { top };
                let (kb, fxb, fyb) = level_tap(s.p[0][i], s.p[1][i], lb, stride, two_hp);
                s.k_b[i] = kb;
                s.f_b[0][i] = fxb;
                s.f_b[1][i] = fyb;
            }
        }
        // Gather the taps (scalar: the only non-vector part).
        let (tex, st) = (&self.tex[..], self.stride);
        // Two rows of two taps; the atlas is padded, so a short row cannot occur.
        let quad = |k: u32| {
            let top = &tex[k as usize..][..st + 2];
            [top[0], top[1], top[st], top[st + 1]]
        };
        let n = n.min(CHUNK);
        if one_level {
            for i in 0..n {
                let q = quad(s.k_a[i]);
                for (t, v) in s.taps_a.iter_mut().zip(q) {
                    t[i] = v;
                }
            }
        } else {
            for i in 0..n {
                let (qa, qb) = (quad(s.k_a[i]), quad(s.k_b[i]));
                for ((ta, tb), (va, vb)) in s.taps_a.iter_mut().zip(s.taps_b.iter_mut()).zip(qa.into_iter().zip(qb)) {
                    ta[i] = va;
                    tb[i] = vb;
                }
            }
        }
        one_level
    }
}

/// The lanes a chunk of `n` pixels computes: `n` rounded up to whole
/// AVX2 registers of f32 (8), at most [`CHUNK`]. A row's last chunk is
/// short (a 325-pixel span ends in 5 pixels); lanes past `n` are never
/// read, so computing fewer of them changes no byte.
#[inline(always)]
fn vector_lanes(n: usize) -> usize {
    n.next_multiple_of(8).min(CHUNK)
}

/// `round(x)` for 0 ≤ x < 2^22 by the float magic number (ties to even):
/// bit operations only, so it vectorises (a float → int cast does not).
#[inline(always)]
fn round_small(x: f32) -> i32 {
    // Wrapping: the unused lanes past a chunk's end may hold any value.
    (x + 8_388_608.0).to_bits().wrapping_sub(0x4b00_0000) as i32
}

/// `floor(x)` for 0 ≤ x < 2^22, vectorisable.
#[inline(always)]
fn floor_small(x: f32) -> i32 {
    let r = round_small(x);
    r.wrapping_sub(i32::from(r as f32 > x))
}

/// The top-left tap of level `l` for the cont point (p0, p1) of level 0:
/// its atlas index and the bilinear fractions. Coordinates clamp at 0; the
/// atlas' replicated column and row clamp the far edge (the point is valid,
/// so it lies at most half a pixel past the last texel centre).
#[inline(always)]
fn level_tap(p0: f32, p1: f32, l: i32, stride: i32, two_hp: f32) -> (u32, f32, f32) {
    let sc = f32::from_bits((127i32.wrapping_sub(l) as u32) << 23); // 2^-l
    let xs = p0 * sc - 0.5;
    let ys = p1 * sc - 0.5;
    let xs = if xs < 0.0 { 0.0 } else { xs };
    let ys = if ys < 0.0 { 0.0 } else { ys };
    let (x0, y0) = (floor_small(xs), floor_small(ys));
    // The level's first row, 2hp − 2hp·2^-l: exact in f32.
    let row0 = round_small(two_hp - two_hp * sc);
    let k = row0.wrapping_add(y0).wrapping_mul(stride).wrapping_add(x0) as u32;
    (k, xs - x0 as f32, ys - y0 as f32)
}

/// rgb8 quantisation of a [0, 1] value as the reference's
/// `(x.clamp(0, 1) * 255 + 0.5) as u8` (floor by rounding and a correction).
#[inline(always)]
fn to_u8(x: f32) -> u8 {
    let x = if x < 0.0 { 0.0 } else { x };
    let x = if x > 1.0 { 1.0 } else { x };
    floor_small(x * 255.0 + 0.5) as u8
}

/// The instruction set of the renderer's pixel loops.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// The target's baseline (SSE2 on x86-64).
    Baseline,
    /// AVX2 (x86-64 only, chosen at run time when the CPU has it).
    Avx2,
}

impl Kernel {
    /// The fastest kernel this CPU runs.
    #[must_use]
    pub fn best() -> Self {
        if Self::Avx2.available() {
            Self::Avx2
        } else {
            Self::Baseline
        }
    }

    /// Whether this CPU runs the kernel.
    #[must_use]
    pub fn available(self) -> bool {
        match self {
            Self::Baseline => true,
            #[cfg(target_arch = "x86_64")]
            Self::Avx2 => std::arch::is_x86_feature_detected!("avx2"),
            #[cfg(not(target_arch = "x86_64"))]
            Self::Avx2 => false,
        }
    }
}

/// Per-chunk working arrays.
#[derive(Clone)]
struct Scratch {
    t: [f32; CHUNK],
    k_a: [u32; CHUNK],
    k_b: [u32; CHUNK],
    /// Source points and the lower level, between the two loops of `chunk`.
    p: [[f32; CHUNK]; 2],
    inv: [f32; CHUNK],
    la: [i32; CHUNK],
    /// Bilinear fractions (x, y) of both levels.
    f_a: [[f32; CHUNK]; 2],
    f_b: [[f32; CHUNK]; 2],
    /// Taps top-left, top-right, bottom-left, bottom-right.
    taps_a: [[u32; CHUNK]; 4],
    taps_b: [[u32; CHUNK]; 4],
    r: [f32; CHUNK],
    g: [f32; CHUNK],
    b: [f32; CHUNK],
}

impl Default for Scratch {
    fn default() -> Self {
        Self {
            t: [0.0; CHUNK],
            k_a: [0; CHUNK],
            k_b: [0; CHUNK],
            p: [[0.0; CHUNK]; 2],
            inv: [0.0; CHUNK],
            la: [0; CHUNK],
            f_a: [[0.0; CHUNK]; 2],
            f_b: [[0.0; CHUNK]; 2],
            taps_a: [[0; CHUNK]; 4],
            taps_b: [[0; CHUNK]; 4],
            r: [0.0; CHUNK],
            g: [0.0; CHUNK],
            b: [0.0; CHUNK],
        }
    }
}

impl Scratch {
    /// Blend the two levels, jitter, round into `out` (`3n` bytes, rgb8).
    /// With `one_level` (every blend weight 0) the blend is the first
    /// level's value itself, bit for bit: `a + (a - a) · 0 = a`.
    #[inline(always)]
    fn finish(&mut self, n: usize, one_level: bool, j: &Jitter, mean: f32, out: &mut [u8]) {
        let lanes = vector_lanes(n);
        let (r, g, b) = (&mut self.r, &mut self.g, &mut self.b);
        let bil = |q: &[[u32; CHUNK]; 4], i: usize, sh: u32, fx: f32, fy: f32| {
            let c = |k: usize| ((q[k][i] >> sh) & LANE_MASK) as i32 as f32;
            let top = c(0) + (c(1) - c(0)) * fx;
            let bot = c(2) + (c(3) - c(2)) * fx;
            top + (bot - top) * fy
        };
        // Level a into the channels, then level b blended in (two loops:
        // fewer live values each).
        for i in 0..lanes {
            let (fx, fy) = (self.f_a[0][i], self.f_a[1][i]);
            r[i] = bil(&self.taps_a, i, 0, fx, fy);
            g[i] = bil(&self.taps_a, i, LANE, fx, fy);
            b[i] = bil(&self.taps_a, i, 2 * LANE, fx, fy);
        }
        if one_level {
            for i in 0..lanes {
                r[i] *= TO_UNIT;
                g[i] *= TO_UNIT;
                b[i] *= TO_UNIT;
            }
        } else {
            for i in 0..lanes {
                let (t, fx, fy) = (self.t[i], self.f_b[0][i], self.f_b[1][i]);
                for (c, sh) in [(&mut r[i], 0), (&mut g[i], LANE), (&mut b[i], 2 * LANE)] {
                    let (a, bb) = (*c, bil(&self.taps_b, i, sh, fx, fy));
                    *c = (a + (bb - a) * t) * TO_UNIT;
                }
            }
        }
        if j.applied {
            for &op in &j.order {
                apply_op(op, j, mean, &mut r[..lanes], &mut g[..lanes], &mut b[..lanes]);
            }
        }
        for (i, px) in out.chunks_exact_mut(3).enumerate().take(n) {
            px[0] = to_u8(r[i]);
            px[1] = to_u8(g[i]);
            px[2] = to_u8(b[i]);
        }
    }
}

/// The per-stage validity of a view's pixels, solved per row.
struct RowValidity {
    ow: u32,
    oh: u32,
    /// View (cont) → after perspective (the crop's input; affine).
    to_b: Mat3,
    /// View → after affine (the perspective's input).
    to_a: Mat3,
    /// View → original.
    to_p: Mat3,
    input: [f64; 2],
    window: [f64; 4],
}

impl RowValidity {
    fn new(g: &ViewGeometry) -> Self {
        let crop_inv = geom::inverse(&g.crop).expect("crop is invertible");
        let persp_inv = geom::inverse(&g.perspective).expect("perspective is invertible");
        Self {
            ow: g.output[0],
            oh: g.output[1],
            to_b: crop_inv,
            to_a: geom::mul(&persp_inv, &crop_inv),
            to_p: g.orig_from_view,
            input: [f64::from(g.input[0]), f64::from(g.input[1])],
            window: g.crop_window,
        }
    }

    /// The exact per-pixel test, operation for operation as in
    /// [`super::render_view_pyr`].
    fn valid(&self, u: u32, v: u32) -> bool {
        let (x, y) = (f64::from(u) + 0.5, f64::from(v) + 0.5);
        let at = |m: &Mat3| {
            (
                m[0][0] * x + m[0][1] * y + m[0][2],
                m[1][0] * x + m[1][1] * y + m[1][2],
                m[2][0] * x + m[2][1] * y + m[2][2],
            )
        };
        let [w, h] = self.input;
        let inside = |x: f64, y: f64| x >= 0.5 && x <= w - 0.5 && y >= 0.5 && y <= h - 0.5;
        let [cl, ct, cw, ch] = self.window;
        let in_window = |x: f64, y: f64| x >= cl + 0.5 && x <= cl + cw - 0.5 && y >= ct + 0.5 && y <= ct + ch - 0.5;
        let (bx, by, bw) = at(&self.to_b);
        if bw <= 1e-12 || !in_window(bx / bw, by / bw) {
            return false;
        }
        let (ax, ay, aw) = at(&self.to_a);
        if aw <= 1e-12 || !inside(ax / aw, ay / aw) {
            return false;
        }
        let (px, py, pw) = at(&self.to_p);
        pw > 1e-12 && inside(px / pw, py / pw)
    }

    /// The valid columns `u0..=u1` of row `v` (None if none): the interval
    /// allowed by every stage's linear inequalities, widened by a pixel and
    /// then trimmed with the exact test at both ends.
    fn span(&self, v: u32) -> Option<(u32, u32)> {
        let y = f64::from(v) + 0.5;
        // Constraints a + b·x ≥ 0 on the cont column x.
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        let mut limit = |a: f64, b: f64| {
            if b.abs() < 1e-15 {
                if a < 0.0 {
                    lo = f64::INFINITY;
                }
            } else if b > 0.0 {
                lo = lo.max(-a / b);
            } else {
                hi = hi.min(-a / b);
            }
        };
        let [w, h] = self.input;
        let [cl, ct, cw, ch] = self.window;
        for (m, [x0, x1, y0, y1]) in [
            (&self.to_b, [cl + 0.5, cl + cw - 0.5, ct + 0.5, ct + ch - 0.5]),
            (&self.to_a, [0.5, w - 0.5, 0.5, h - 0.5]),
            (&self.to_p, [0.5, w - 0.5, 0.5, h - 0.5]),
        ] {
            // Row of the homogeneous coordinates: c + d·x for X, Y and W.
            let row = |k: usize| (m[k][1] * y + m[k][2], m[k][0]);
            let ((xa, xb), (ya, yb), (wa, wb)) = (row(0), row(1), row(2));
            limit(wa, wb); // W > 0 (up to the tolerance below)
            limit(xa - x0 * wa, xb - x0 * wb);
            limit(x1 * wa - xa, x1 * wb - xb);
            limit(ya - y0 * wa, yb - y0 * wb);
            limit(y1 * wa - ya, y1 * wb - yb);
        }
        let last = f64::from(self.ow - 1);
        // Columns u with lo ≤ u + 0.5 ≤ hi, one pixel wider for rounding.
        let a = (lo - 0.5).ceil() - 1.0;
        let b = (hi - 0.5).floor() + 1.0;
        // (NaN bounds, from a degenerate row, also end here.)
        if a.is_nan() || b.is_nan() || a > b || b < 0.0 || a > last {
            return None;
        }
        let (mut u0, mut u1) = (a.max(0.0) as u32, b.min(last) as u32);
        while u0 <= u1 && !self.valid(u0, v) {
            u0 += 1;
        }
        while u1 >= u0 && !self.valid(u1, v) {
            if u1 == 0 {
                return None;
            }
            u1 -= 1;
        }
        (u0 <= u1).then_some((u0, u1))
    }
}

/// Render one view of a `width`×`height` rgb8 frame with the fast renderer
/// (prepares the frame each call; keep a [`ViewRenderer`] per frame to share
/// that work between its views).
#[must_use]
pub fn render_view_fast(width: u32, height: u32, orig_rgb8: &[u8], j: &Jitter, g: &ViewGeometry) -> Vec<u8> {
    ViewRenderer::new(width, height, orig_rgb8).render(j, g)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::aug::{identity_view, sample_view, AugSettings};
    use crate::render::{jitter, render_view_pyr, Pyramid, RgbF};
    use crate::rng::PairRng;

    /// A textured test frame: smooth colour ramps, sharp edges and fine detail.
    fn frame(w: u32, h: u32) -> Vec<u8> {
        (0..w * h)
            .flat_map(|i| {
                let (x, y) = (f64::from(i % w), f64::from(i / w));
                [
                    ((x * 0.21).sin() * 100.0 + 128.0) as u8,
                    ((y * 0.13).cos() * 100.0 + 120.0) as u8,
                    if ((i % w) / 7 + (i / w) / 5).is_multiple_of(2) { 200 } else { 40 },
                ]
            })
            .collect()
    }

    fn views(w: u32, h: u32, n: u8) -> Vec<(crate::aug::ViewParams, ViewGeometry)> {
        let settings = [
            AugSettings::default(),
            AugSettings {
                translate: Some([0.1, 0.1]),
                shear: Some([-10.0, 10.0, -5.0, 5.0]),
                ..AugSettings::default()
            },
            AugSettings { size: Some([h / 2 + 3, w / 2 + 5]), ..AugSettings::default() },
            AugSettings::baseline(),
        ];
        (0..n)
            .filter_map(|k| {
                let s = &settings[usize::from(k) % settings.len()];
                let v = sample_view(&mut PairRng::from_key([k; 32]), s, w, h);
                ViewGeometry::new(&v, w, h).map(|g| (v, g))
            })
            .collect()
    }

    fn psnr(a: &[u8], b: &[u8]) -> f64 {
        let se: f64 = a.iter().zip(b).map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2)).sum();
        10.0 * (255.0f64 * 255.0 / (se / a.len() as f64).max(1e-12)).log10()
    }

    /// Same fill as the per-pixel reference warp (the row spans are exact),
    /// the same colours up to the 10-bit texels, and the same bytes from
    /// every kernel.
    #[test]
    fn matches_the_per_pixel_warp_and_kernels_agree() {
        let (w, h) = (161u32, 119u32); // odd sizes: replicated pyramid edges
        let img = frame(w, h);
        let r = ViewRenderer::new(w, h, &img);
        let pyr = Pyramid::new(RgbF::from_rgb8(w, h, &img), 6);
        let mut worst = f64::INFINITY;
        for (v, g) in views(w, h, 40) {
            let fast = r.render(&v.jitter, &g);
            let slow = render_view_pyr(&pyr, &v.jitter, &g);
            let fill = |x: &[u8]| x.chunks_exact(3).map(|p| p == [0, 0, 0]).collect::<Vec<_>>();
            let (ff, fs) = (fill(&fast), fill(&slow));
            let differ = ff.iter().zip(&fs).filter(|(a, b)| a != b).count();
            // A valid pixel whose colour rounds to black is the only allowed difference.
            assert!(differ <= 2, "{differ} fill differences in view {v:?}");
            worst = worst.min(psnr(&fast, &slow));
            for k in [Kernel::Baseline, Kernel::Avx2] {
                if k.available() {
                    assert_eq!(r.render_with(&v.jitter, &g, k), fast, "{k:?} kernel differs");
                }
            }
        }
        assert!(worst > 55.0, "worst {worst:.1} dB against the float per-pixel warp");
    }

    /// The identity view reproduces the frame exactly (taps at texel centres).
    #[test]
    fn identity_view_is_the_frame() {
        let (w, h) = (64u32, 48u32);
        let img = frame(w, h);
        let v = identity_view(&AugSettings::default(), w, h);
        let g = ViewGeometry::new(&v, w, h).unwrap();
        assert_eq!(ViewRenderer::new(w, h, &img).render(&v.jitter, &g), img);
    }

    /// The contrast mean estimated on the 4×4 box means against the exact
    /// mean of the jittered original: within a fraction of a grey level on a
    /// camera-like frame, and harmless after contrast (which scales the error
    /// by |1 − factor| ≤ 0.2) even on hard synthetic edges. Measured: 0.39
    /// levels at worst on a 640×480 simulated wrist frame, 2.4 levels on the
    /// synthetic frame below (its hard-edged checker straddles many boxes).
    #[test]
    fn contrast_mean_estimate() {
        let fixture = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/fixtures/view_input.png");
        let photo = image::open(fixture).expect("view_input.png").to_rgb8();
        for (name, w, h, img, bound) in [
            ("synthetic", 160u32, 120u32, frame(160, 120), 0.5),
            ("view_input.png", photo.width(), photo.height(), photo.into_raw(), 0.15),
        ] {
            let r = ViewRenderer::new(w, h, &img);
            let mut worst = 0.0f64;
            for (v, _) in views(w, h, 24) {
                let mut j = v.jitter.clone();
                j.applied = true;
                let k = j.order.iter().position(|&o| o == 1).unwrap();
                // Exact: the literal jitter of the ops before contrast on the whole frame.
                let mut before = j.clone();
                before.contrast = 1.0;
                for &op in &j.order[k..] {
                    match op {
                        0 => before.brightness = 1.0,
                        2 => before.saturation = 1.0,
                        3 => before.hue = 0.0,
                        _ => {}
                    }
                }
                let mut full = RgbF::from_rgb8(w, h, &img);
                jitter(&mut full, &before);
                let exact = full
                    .data
                    .chunks_exact(3)
                    .map(|p| f64::from(0.2989 * p[0] + 0.587 * p[1] + 0.114 * p[2]))
                    .sum::<f64>()
                    / f64::from(w * h);
                let err = (f64::from(r.contrast_mean(&j)) - exact).abs() * 255.0;
                worst = worst.max(err * (1.0 - j.contrast).abs());
            }
            assert!(worst < bound, "{name}: contrast output off by {worst:.3} grey levels");
        }
    }

    /// Strong zoom-out does not alias: a 1-px checkerboard seen at a quarter
    /// of its size is mid-grey.
    #[test]
    fn zoom_out_is_antialiased() {
        let (w, h) = (128u32, 128u32);
        let img: Vec<u8> =
            (0..w * h).flat_map(|i| if (i % w + i / w) % 2 == 0 { [255u8; 3] } else { [0u8; 3] }).collect();
        let mut v = identity_view(&AugSettings::default(), w, h);
        v.crop.size = [32, 32];
        let g = ViewGeometry::new(&v, w, h).unwrap();
        let out = ViewRenderer::new(w, h, &img).render(&v.jitter, &g);
        let spread = out.iter().map(|&x| i32::from(x) - 128).map(i32::abs).max().unwrap();
        assert!(spread <= 2, "zoomed-out checkerboard not grey: {spread}");
    }

    /// Every level's texels are the reference's float box pyramid (odd
    /// edges replicated) in quarter grey levels, rounded with ties to even;
    /// each level's extra column and row replicate its last; the coarse
    /// planes are level 2 (or the last level) as means in [0, 1].
    #[test]
    fn the_atlas_holds_the_box_pyramid() {
        for (w, h) in [(161u32, 119u32), (160, 120), (1, 1), (2, 1), (1, 3), (3, 5), (37, 2), (7, 33)] {
            let img = frame(w, h);
            let r = ViewRenderer::new(w, h, &img);
            let pyr = Pyramid::new(RgbF::from_rgb8(w, h, &img), LEVELS);
            assert_eq!(r.levels, pyr.levels.len(), "{w}x{h}");
            let hp2 = r.two_hp as usize;
            let texel = |l: usize, x: usize, y: usize| {
                let t = r.tex[(hp2 - (hp2 >> l) + y) * r.stride + x];
                [t & LANE_MASK, (t >> LANE) & LANE_MASK, (t >> (2 * LANE)) & LANE_MASK]
            };
            for (l, level) in pyr.levels.iter().enumerate() {
                let (lw, lh) = (level.width as usize, level.height as usize);
                // The exact value is a multiple of 4^-l (the reference's
                // float error is far below half of that step).
                let step = f64::from(1u32 << (2 * l));
                for y in 0..=lh {
                    for x in 0..=lw {
                        let (sx, sy) = (x.min(lw - 1), y.min(lh - 1));
                        let got = texel(l, x, y);
                        for (c, &g) in got.iter().enumerate() {
                            let want = f64::from(level.data[(sy * lw + sx) * 3 + c]) * 255.0 * f64::from(TEXEL_SCALE);
                            let rounded = ((want * step).round() / step).round_ties_even();
                            assert!(
                                f64::from(g) == rounded,
                                "{w}x{h} level {l} texel ({x}, {y}) channel {c}: {g} against {want}"
                            );
                        }
                    }
                }
            }
            let lc = 2.min(r.levels - 1);
            let level = &pyr.levels[lc];
            for (c, plane) in r.coarse.iter().enumerate() {
                assert_eq!(plane.len(), (level.width * level.height) as usize, "{w}x{h}");
                for (i, &v) in plane.iter().enumerate() {
                    let want = level.data[i * 3 + c];
                    assert!((v - want).abs() <= 1e-5, "{w}x{h} coarse {c}[{i}]: {v} against {want}");
                }
            }
        }
    }

    /// A renderer reset onto frames of other sizes is the renderer `new`
    /// makes of each (odd sizes, single rows and columns, 1×1).
    #[test]
    fn reset_is_new() {
        let mut reused = ViewRenderer::new(3, 3, &[7u8; 27]);
        for (w, h) in [(161u32, 119u32), (1, 1), (2, 1), (1, 2), (3, 5), (37, 2), (7, 200), (162, 100)] {
            let img = frame(w, h);
            let a = ViewRenderer::new(w, h, &img);
            reused.reset(w, h, &img);
            assert_eq!(
                (a.width, a.height, a.stride, a.two_hp, a.levels),
                (reused.width, reused.height, reused.stride, reused.two_hp, reused.levels)
            );
            assert!(a.tex == reused.tex && a.coarse == reused.coarse, "{w}x{h}");
            assert_eq!(a.gray_mean.to_bits(), reused.gray_mean.to_bits());
        }
    }
}
