//! Synthetic correspondences: torchvision-exact parameter sampling of
//! affine → perspective → resized crop (+ colour jitter), composed into one
//! `view_from_orig` homography per view, validity through every stage, and
//! rejection sampling of correspondences between two views.
//!
//! Everything follows `shared/design/augmentations.md`; maths in cont
//! (pixel i covers [i, i+1)), storage in idx (`idx = cont − 0.5`).

use crate::geom::{self, Mat3};
use crate::rng::{IntRange, PairRng};

pub use donkit_format::params::{Affine, Crop, Jitter, Perspective, ViewParams};
pub use donkit_format::settings::AugSettings;

/// Python's `round()` (half to even), as torchvision's `int(round(x))`.
#[must_use]
pub fn round_half_even(x: f64) -> f64 {
    let r = x.round();
    if (x - x.trunc()).abs() == 0.5 {
        2.0 * (x / 2.0).round()
    } else {
        r
    }
}

fn sample_jitter(rng: &mut PairRng, s: &AugSettings) -> Jitter {
    let applied = rng.unit() < s.p[3];
    if !applied {
        return Jitter::none();
    }
    let perm = rng.randperm(4);
    let order = [perm[0] as u8, perm[1] as u8, perm[2] as u8, perm[3] as u8];
    let f = |rng: &mut PairRng, x: f64| rng.uniform((1.0 - x).max(0.0), 1.0 + x);
    let brightness = f(rng, s.jitter[0]);
    let contrast = f(rng, s.jitter[1]);
    let saturation = f(rng, s.jitter[2]);
    let hue = rng.uniform(-s.jitter[3], s.jitter[3]);
    Jitter { applied, order, brightness, contrast, saturation, hue }
}

fn sample_affine(rng: &mut PairRng, s: &AugSettings, w: u32, h: u32) -> Affine {
    let applied = rng.unit() < s.p[0];
    if !applied {
        return Affine { applied, angle: 0.0, translate: [0, 0], scale: 1.0, shear: [0.0, 0.0] };
    }
    let angle = rng.uniform(s.degrees[0], s.degrees[1]);
    let translate = match s.translate {
        Some([fx, fy]) => {
            let mx = fx * f64::from(w);
            let my = fy * f64::from(h);
            let tx = round_half_even(rng.uniform(-mx, mx)) as i64;
            let ty = round_half_even(rng.uniform(-my, my)) as i64;
            [tx, ty]
        }
        None => [0, 0],
    };
    let scale = rng.uniform(s.scale[0], s.scale[1]);
    let shear = match s.shear {
        Some([x0, x1, y0, y1]) => [rng.uniform(x0, x1), rng.uniform(y0, y1)],
        None => [0.0, 0.0],
    };
    Affine { applied, angle, translate, scale, shear }
}

fn sample_perspective(rng: &mut PairRng, s: &AugSettings, w: u32, h: u32) -> Perspective {
    let (wi, hi) = (i64::from(w), i64::from(h));
    let startpoints = [[0, 0], [wi - 1, 0], [wi - 1, hi - 1], [0, hi - 1]];
    let applied = rng.unit() < s.p[1];
    if !applied {
        return Perspective { applied, startpoints, endpoints: startpoints };
    }
    let (hw, hh) = (wi / 2, hi / 2);
    let bw = (s.distortion * hw as f64) as i64 + 1;
    let bh = (s.distortion * hh as f64) as i64 + 1;
    let tl = [rng.randint(0, bw), rng.randint(0, bh)];
    let tr = [rng.randint(wi - bw, wi), rng.randint(0, bh)];
    let br = [rng.randint(wi - bw, wi), rng.randint(hi - bh, hi)];
    let bl = [rng.randint(0, bw), rng.randint(hi - bh, hi)];
    Perspective { applied, startpoints, endpoints: [tl, tr, br, bl] }
}

fn sample_crop(rng: &mut PairRng, s: &AugSettings, w: u32, h: u32, size: [u32; 2]) -> Crop {
    let (wi, hi) = (i64::from(w), i64::from(h));
    let applied = rng.unit() < s.p[2];
    if !applied {
        return Crop { applied, top: 0, left: 0, height: hi, width: wi, size };
    }
    let area = (wi * hi) as f64;
    let (lr0, lr1) = (s.crop_ratio[0].ln(), s.crop_ratio[1].ln());
    for _ in 0..10 {
        let target = area * rng.uniform(s.crop_scale[0], s.crop_scale[1]);
        let ratio = rng.uniform(lr0, lr1).exp();
        let cw = round_half_even((target * ratio).sqrt()) as i64;
        let ch = round_half_even((target / ratio).sqrt()) as i64;
        if 0 < cw && cw <= wi && 0 < ch && ch <= hi {
            let top = rng.randint(0, hi - ch + 1);
            let left = rng.randint(0, wi - cw + 1);
            return Crop { applied, top, left, height: ch, width: cw, size };
        }
    }
    // Fallback: the whole image with the ratio clamped, centred.
    let in_ratio = wi as f64 / hi as f64;
    let (cw, ch) = if in_ratio < s.crop_ratio[0] {
        (wi, round_half_even(wi as f64 / s.crop_ratio[0]) as i64)
    } else if in_ratio > s.crop_ratio[1] {
        (round_half_even(hi as f64 * s.crop_ratio[1]) as i64, hi)
    } else {
        (wi, hi)
    };
    Crop { applied, top: (hi - ch) / 2, left: (wi - cw) / 2, height: ch, width: cw, size }
}

/// Sample the parameters of one view of a `w`×`h` image. Draw order:
/// jitter (coin, permutation, b, c, s, h), affine (coin, angle, translate,
/// scale, shear), perspective (coin, TL, TR, BR, BL), crop (coin, tries).
pub fn sample_view(rng: &mut PairRng, s: &AugSettings, w: u32, h: u32) -> ViewParams {
    let size = s.size.unwrap_or([h, w]);
    let jitter = sample_jitter(rng, s);
    let affine = sample_affine(rng, s, w, h);
    let perspective = sample_perspective(rng, s, w, h);
    let crop = sample_crop(rng, s, w, h, size);
    ViewParams { jitter, affine, perspective, crop }
}

/// The identity view (for `both_views = false`), resized to the output size.
#[must_use]
pub fn identity_view(s: &AugSettings, w: u32, h: u32) -> ViewParams {
    let size = s.size.unwrap_or([h, w]);
    let (wi, hi) = (i64::from(w), i64::from(h));
    let sp = [[0, 0], [wi - 1, 0], [wi - 1, hi - 1], [0, hi - 1]];
    ViewParams {
        jitter: Jitter::none(),
        affine: Affine { applied: false, angle: 0.0, translate: [0, 0], scale: 1.0, shear: [0.0, 0.0] },
        perspective: Perspective { applied: false, startpoints: sp, endpoints: sp },
        crop: Crop { applied: false, top: 0, left: 0, height: hi, width: wi, size },
    }
}

/// The forward maps of one view, original → view, in cont.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewGeometry {
    /// Input size (W, H).
    pub input: [u32; 2],
    /// Output size (W, H).
    pub output: [u32; 2],
    /// A (original → after affine).
    pub affine: Mat3,
    /// P (after affine → after perspective).
    pub perspective: Mat3,
    /// C (after perspective → view).
    pub crop: Mat3,
    /// `C·P·A`, cont.
    pub view_from_orig: Mat3,
    /// Its inverse, cont.
    pub orig_from_view: Mat3,
    /// The crop window (left, top, width, height) in the perspective's output.
    pub crop_window: [f64; 4],
}

/// torchvision's rotation-scale-shear block `s·[[a, b], [c, d]]`.
fn rss(angle_deg: f64, scale: f64, shear_deg: [f64; 2]) -> [[f64; 2]; 2] {
    let rot = angle_deg.to_radians();
    let (sx, sy) = (shear_deg[0].to_radians(), shear_deg[1].to_radians());
    let a = (rot - sy).cos() / sy.cos();
    let b = -(rot - sy).cos() * sx.tan() / sy.cos() - rot.sin();
    let c = (rot - sy).sin() / sy.cos();
    let d = -(rot - sy).sin() * sx.tan() / sy.cos() + rot.cos();
    [[scale * a, scale * b], [scale * c, scale * d]]
}

impl ViewGeometry {
    /// The maps of `p` on a `w`×`h` input. `None` for a degenerate perspective.
    #[must_use]
    pub fn new(p: &ViewParams, w: u32, h: u32) -> Option<Self> {
        let (cx, cy) = (f64::from(w) / 2.0, f64::from(h) / 2.0);
        let affine = if p.affine.applied {
            let r = rss(p.affine.angle, p.affine.scale, p.affine.shear);
            let [tx, ty] = [p.affine.translate[0] as f64, p.affine.translate[1] as f64];
            // A(p) = R (p − c) + c + t
            [
                [r[0][0], r[0][1], cx + tx - r[0][0] * cx - r[0][1] * cy],
                [r[1][0], r[1][1], cy + ty - r[1][0] * cx - r[1][1] * cy],
                [0.0, 0.0, 1.0],
            ]
        } else {
            geom::IDENTITY
        };
        let perspective = if p.perspective.applied {
            let f = |q: [i64; 2]| [q[0] as f64, q[1] as f64];
            let start = p.perspective.startpoints.map(f);
            let end = p.perspective.endpoints.map(f);
            // Hm maps end → start (output → input), applied to cont coordinates.
            let hm = geom::homography_from_points(&end, &start)?;
            geom::inverse(&hm)?
        } else {
            geom::IDENTITY
        };
        let [oh, ow] = p.crop.size;
        let c = &p.crop;
        let (sx, sy) = (f64::from(ow) / c.width as f64, f64::from(oh) / c.height as f64);
        let crop = [[sx, 0.0, -(c.left as f64) * sx], [0.0, sy, -(c.top as f64) * sy], [0.0, 0.0, 1.0]];
        let view_from_orig = geom::normalized(&geom::mul(&crop, &geom::mul(&perspective, &affine)));
        let orig_from_view = geom::inverse(&view_from_orig)?;
        let crop_window = [c.left as f64, c.top as f64, c.width as f64, c.height as f64];
        Some(Self {
            input: [w, h],
            output: [ow, oh],
            affine,
            perspective,
            crop,
            view_from_orig,
            orig_from_view,
            crop_window,
        })
    }

    /// `view_from_orig` in the idx convention (what `vfo.npy` stores).
    #[must_use]
    pub fn view_from_orig_idx(&self) -> Mat3 {
        geom::cont_to_idx(&self.view_from_orig)
    }

    /// Forward through every stage with the validity of each (cont in, cont out):
    /// `None` if the point leaves the frame at any stage (it is fill in the view).
    #[inline]
    #[must_use]
    pub fn forward_valid(&self, p: [f64; 2]) -> Option<[f64; 2]> {
        let [w, h] = [f64::from(self.input[0]), f64::from(self.input[1])];
        let inside = |q: [f64; 2], w: f64, h: f64| q[0] >= 0.5 && q[0] <= w - 0.5 && q[1] >= 0.5 && q[1] <= h - 0.5;
        if !inside(p, w, h) {
            return None;
        }
        let a = geom::apply(&self.affine, p)?;
        if !inside(a, w, h) {
            return None;
        }
        let b = geom::apply(&self.perspective, a)?;
        // The crop stage reads only its window: the taps must be real pixels
        // of the window (torchvision crops, then interpolates with edge
        // clamping: outside the window the coordinate would be the edge's).
        let [l, t, cw, ch] = self.crop_window;
        if !(b[0] >= l + 0.5 && b[0] <= l + cw - 0.5 && b[1] >= t + 0.5 && b[1] <= t + ch - 0.5) {
            return None;
        }
        let c = geom::apply(&self.crop, b)?;
        let [ow, oh] = [f64::from(self.output[0]), f64::from(self.output[1])];
        inside(c, ow, oh).then_some(c)
    }

    /// The original point (cont) seen at view point `q` (cont), if that view
    /// pixel is valid (not fill).
    #[inline]
    #[must_use]
    pub fn backward_valid(&self, q: [f64; 2]) -> Option<[f64; 2]> {
        let p = geom::apply(&self.orig_from_view, q)?;
        // Re-check every stage forward: validity is defined by the stages.
        self.forward_valid(p).map(|_| p)
    }
}

/// Correspondences of one pair.
#[derive(Debug, Clone, PartialEq)]
pub struct PairCorr {
    /// `[u′, v′, u″, v″, u, v]` rows, idx.
    pub rows: Vec<[f32; 6]>,
    /// View tries that were needed (1 = the first views were good enough).
    pub tries: u32,
}

/// One sampled pair: parameters, geometry and correspondences.
#[derive(Debug, Clone)]
pub struct Pair {
    /// View 1 parameters.
    pub view1: ViewParams,
    /// View 2 parameters.
    pub view2: ViewParams,
    /// View 1 maps.
    pub geom1: ViewGeometry,
    /// View 2 maps.
    pub geom2: ViewGeometry,
    /// Correspondences.
    pub corr: PairCorr,
}

/// Candidate pixels evaluated together: their arithmetic is branch-free,
/// so the candidates' divisions and tests overlap instead of waiting on
/// one mispredicted branch after another. Four: one AVX2 register of f64.
/// Measured with `bench_pairs` ("correspondences only", the same machine,
/// alternating): 4 lanes +13 % over one candidate at a time in the dev
/// profile and as fast in release; 8 lanes +18 % in release but −35 % in
/// the dev profile (with its debug assertions; without them 8 lanes were
/// as fast as one).
const LANES: usize = 4;

/// Lanes of points and which of them are still valid.
type Xs = [f64; LANES];

/// [`geom::apply`] on every lane: `ok` falls where it would be `None`.
/// The same operations in the same order, so valid lanes get the same
/// bits (for an affine map `w` is exactly 1 and `x / 1 = x`, which is what
/// `apply`'s shortcut returns).
#[allow(clippy::inline_always, reason = "the lane loops must inline into the AVX2 entry point to be compiled for it")]
#[allow(clippy::needless_bitwise_bool, reason = "branch-free lane masks: `&&` would branch per lane")]
#[inline(always)]
fn apply_lanes(m: &Mat3, x: &Xs, y: &Xs, ok: &mut [bool; LANES]) -> (Xs, Xs) {
    let (mut ox, mut oy) = ([0.0; LANES], [0.0; LANES]);
    if m[2] == [0.0, 0.0, 1.0] {
        // `apply`'s affine shortcut: `w` would be exactly 1 for a finite
        // point (and NaN otherwise), so only the finiteness is tested and
        // the divisions by 1 are skipped — the same bits, 8 of the 14
        // divisions of a candidate fewer (affine and crop of both views).
        for i in 0..LANES {
            ok[i] &= x[i].is_finite() & y[i].is_finite();
            ox[i] = m[0][0] * x[i] + m[0][1] * y[i] + m[0][2];
            oy[i] = m[1][0] * x[i] + m[1][1] * y[i] + m[1][2];
        }
        return (ox, oy);
    }
    for i in 0..LANES {
        let w = m[2][0] * x[i] + m[2][1] * y[i] + m[2][2];
        // `apply` is `None` for `w <= 1e-12` or a non-finite `w`.
        ok[i] &= (w > 1e-12) & (w < f64::INFINITY);
        ox[i] = (m[0][0] * x[i] + m[0][1] * y[i] + m[0][2]) / w;
        oy[i] = (m[1][0] * x[i] + m[1][1] * y[i] + m[1][2]) / w;
    }
    (ox, oy)
}

/// `[lo + 0.5, hi − 0.5]` on both axes, per lane (false for NaN).
#[allow(clippy::inline_always, reason = "the lane loops must inline into the AVX2 entry point to be compiled for it")]
#[allow(clippy::needless_bitwise_bool, reason = "branch-free lane masks: `&&` would branch per lane")]
#[inline(always)]
fn inside_lanes(x: &Xs, y: &Xs, [l, t, w, h]: [f64; 4], ok: &mut [bool; LANES]) {
    for i in 0..LANES {
        ok[i] &= (x[i] >= l + 0.5) & (x[i] <= l + w - 0.5) & (y[i] >= t + 0.5) & (y[i] <= t + h - 0.5);
    }
}

impl ViewGeometry {
    /// [`forward_valid`](Self::forward_valid) on every lane.
    #[allow(
        clippy::inline_always,
        reason = "the lane loops must inline into the AVX2 entry point to be compiled for it"
    )]
    #[inline(always)]
    fn forward_lanes(&self, x: &Xs, y: &Xs, ok: &mut [bool; LANES]) -> (Xs, Xs) {
        let input = [0.0, 0.0, f64::from(self.input[0]), f64::from(self.input[1])];
        inside_lanes(x, y, input, ok);
        let (ax, ay) = apply_lanes(&self.affine, x, y, ok);
        inside_lanes(&ax, &ay, input, ok);
        let (bx, by) = apply_lanes(&self.perspective, &ax, &ay, ok);
        inside_lanes(&bx, &by, self.crop_window, ok);
        let (cx, cy) = apply_lanes(&self.crop, &bx, &by, ok);
        inside_lanes(&cx, &cy, [0.0, 0.0, f64::from(self.output[0]), f64::from(self.output[1])], ok);
        (cx, cy)
    }
}

/// For view-1 pixels `(u, v)`: whether each is a correspondence, the
/// original point `p` and its point in view 2 (cont), as
/// `g1.backward_valid` then `g2.forward_valid` would give them.
#[allow(clippy::inline_always, reason = "the lane loops must inline into the AVX2 entry point to be compiled for it")]
#[inline(always)]
fn correspondence_lanes(g1: &ViewGeometry, g2: &ViewGeometry, u: &Xs, v: &Xs) -> ([bool; LANES], [Xs; 4]) {
    let mut ok = [true; LANES];
    let (mut qx, mut qy) = ([0.0; LANES], [0.0; LANES]);
    for i in 0..LANES {
        (qx[i], qy[i]) = (u[i] + 0.5, v[i] + 0.5);
    }
    let (px, py) = apply_lanes(&g1.orig_from_view, &qx, &qy, &mut ok);
    g1.forward_lanes(&px, &py, &mut ok);
    let (q2x, q2y) = g2.forward_lanes(&px, &py, &mut ok);
    (ok, [px, py, q2x, q2y])
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn correspondence_lanes_avx2(g1: &ViewGeometry, g2: &ViewGeometry, u: &Xs, v: &Xs) -> ([bool; LANES], [Xs; 4]) {
    correspondence_lanes(g1, g2, u, v)
}

/// [`correspondence_lanes`] with AVX2 where the CPU has it (the same
/// operations, so the same bits: no fused multiply-adds).
fn correspondence_lanes_best(g1: &ViewGeometry, g2: &ViewGeometry, u: &Xs, v: &Xs) -> ([bool; LANES], [Xs; 4]) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        #[allow(unsafe_code, reason = "calls an AVX2 function after checking that the CPU has AVX2")]
        // SAFETY: `is_x86_feature_detected!("avx2")` just returned true.
        return unsafe { correspondence_lanes_avx2(g1, g2, u, v) };
    }
    correspondence_lanes(g1, g2, u, v)
}

/// Draw up to `n` distinct pixels of view 1 whose pre-image is valid in
/// view 1 and whose image is valid in view 2, by rejection.
///
/// Candidates are drawn in order, as one at a time would draw them, and
/// evaluated [`LANES`] at a time; a block never holds more candidates than
/// correspondences are still wanted, so no candidate is drawn that the
/// one-at-a-time loop would not draw, and the generator ends in the same
/// state.
fn sample_correspondences(rng: &mut PairRng, g1: &ViewGeometry, g2: &ViewGeometry, n: usize) -> Vec<[f32; 6]> {
    let [w1, h1] = g1.output;
    let total = u64::from(w1) * u64::from(h1);
    // Drawn pixels, as a bitset: distinct samples without hashing.
    let mut taken = vec![0u64; total.div_ceil(64) as usize];
    let mut rows = Vec::with_capacity(n);
    // Bounded: 40 candidates per wanted correspondence covers valid
    // fractions down to a few per cent.
    let budget = (n as u64 * 40).max(1000);
    let pixels = IntRange::new(0, total as i64);
    let mut drawn = 0u64;
    let (mut ks, mut u, mut v) = ([0u64; LANES], [0.0; LANES], [0.0; LANES]);
    while rows.len() < n && drawn < budget {
        let m = (LANES as u64).min(budget - drawn).min((n - rows.len()) as u64) as usize;
        for i in 0..LANES {
            // Lanes past `m` repeat pixel 0 and are not read.
            ks[i] = if i < m { rng.randint_in(&pixels) as u64 } else { 0 };
            (u[i], v[i]) = ((ks[i] % u64::from(w1)) as f64, (ks[i] / u64::from(w1)) as f64);
        }
        drawn += m as u64;
        let (ok, [px, py, q2x, q2y]) = correspondence_lanes_best(g1, g2, &u, &v);
        for i in 0..m {
            let (word, bit) = ((ks[i] / 64) as usize, 1u64 << (ks[i] % 64));
            if taken[word] & bit != 0 {
                continue;
            }
            taken[word] |= bit;
            if ok[i] {
                rows.push([
                    u[i] as f32,
                    v[i] as f32,
                    (q2x[i] - 0.5) as f32,
                    (q2y[i] - 0.5) as f32,
                    (px[i] - 0.5) as f32,
                    (py[i] - 0.5) as f32,
                ]);
            }
        }
    }
    rows
}

/// Sample a pair of views and `n` correspondences; up to `max_tries` view
/// draws when too few pixels are valid in both (the best attempt is kept).
pub fn sample_pair(rng: &mut PairRng, s: &AugSettings, w: u32, h: u32, n: usize, max_tries: u32) -> Pair {
    let mut best: Option<Pair> = None;
    for t in 1..=max_tries.max(1) {
        let view1 = if s.both_views { sample_view(rng, s, w, h) } else { identity_view(s, w, h) };
        let view2 = sample_view(rng, s, w, h);
        let (Some(geom1), Some(geom2)) = (ViewGeometry::new(&view1, w, h), ViewGeometry::new(&view2, w, h)) else {
            continue;
        };
        let rows = sample_correspondences(rng, &geom1, &geom2, n);
        let done = rows.len() == n;
        if best.as_ref().is_none_or(|b| rows.len() > b.corr.rows.len()) {
            best = Some(Pair { view1, view2, geom1, geom2, corr: PairCorr { rows, tries: t } });
        }
        if done {
            break;
        }
    }
    best.unwrap_or_else(|| {
        let v = identity_view(s, w, h);
        let g = ViewGeometry::new(&v, w, h).expect("the identity view is regular");
        Pair {
            view1: v.clone(),
            view2: v,
            geom1: g.clone(),
            geom2: g,
            corr: PairCorr { rows: Vec::new(), tries: max_tries },
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rng(k: u8) -> PairRng {
        PairRng::from_key([k; 32])
    }

    #[test]
    fn python_rounding() {
        assert_eq!(round_half_even(2.5), 2.0);
        assert_eq!(round_half_even(3.5), 4.0);
        assert_eq!(round_half_even(-2.5), -2.0);
        assert_eq!(round_half_even(2.4999), 2.0);
        assert_eq!(round_half_even(2.6), 3.0);
    }

    #[test]
    fn composed_matrix_equals_the_stages() {
        let s = AugSettings {
            translate: Some([0.1, 0.1]),
            shear: Some([-10.0, 10.0, -5.0, 5.0]),
            ..AugSettings::default()
        };
        for k in 0..20 {
            let v = sample_view(&mut rng(k), &s, 640, 480);
            let g = ViewGeometry::new(&v, 640, 480).unwrap();
            let p = [123.4, 321.0];
            let staged = geom::apply(&g.crop, geom::apply(&g.perspective, geom::apply(&g.affine, p).unwrap()).unwrap());
            let once = geom::apply(&g.view_from_orig, p);
            if let (Some(a), Some(b)) = (staged, once) {
                assert!((a[0] - b[0]).abs() < 1e-6 && (a[1] - b[1]).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn perspective_maps_start_points_to_end_points() {
        let s = AugSettings::default();
        let v = sample_view(&mut rng(3), &s, 640, 480);
        let g = ViewGeometry::new(&v, 640, 480).unwrap();
        for i in 0..4 {
            let sp = v.perspective.startpoints[i];
            let ep = v.perspective.endpoints[i];
            let q = geom::apply(&g.perspective, [sp[0] as f64, sp[1] as f64]).unwrap();
            assert!((q[0] - ep[0] as f64).abs() < 1e-6 && (q[1] - ep[1] as f64).abs() < 1e-6);
        }
    }

    #[test]
    fn affine_rotates_clockwise_on_screen_about_the_centre() {
        let mut v = identity_view(&AugSettings::default(), 100, 80);
        v.affine = Affine { applied: true, angle: 90.0, translate: [0, 0], scale: 1.0, shear: [0.0, 0.0] };
        let g = ViewGeometry::new(&v, 100, 80).unwrap();
        // The centre is fixed; a point right of it goes below it (y down).
        let c = geom::apply(&g.affine, [50.0, 40.0]).unwrap();
        assert!((c[0] - 50.0).abs() < 1e-9 && (c[1] - 40.0).abs() < 1e-9);
        let q = geom::apply(&g.affine, [60.0, 40.0]).unwrap();
        assert!((q[0] - 50.0).abs() < 1e-9 && (q[1] - 50.0).abs() < 1e-9, "{q:?}");
    }

    #[test]
    fn validity_is_per_stage() {
        // A point pushed out by the affine is invalid even if a later stage
        // would bring it back.
        let mut v = identity_view(&AugSettings::default(), 100, 100);
        v.affine = Affine { applied: true, angle: 0.0, translate: [60, 0], scale: 1.0, shear: [0.0, 0.0] };
        v.crop = Crop { applied: true, top: 0, left: 0, height: 100, width: 100, size: [100, 100] };
        let g = ViewGeometry::new(&v, 100, 100).unwrap();
        assert!(g.forward_valid([10.5, 50.5]).is_some());
        assert!(g.forward_valid([50.5, 50.5]).is_none(), "x = 110.5 after the affine");
    }

    /// The one-at-a-time rejection loop `sample_correspondences` batches.
    fn correspondences_one_at_a_time(
        rng: &mut PairRng,
        g1: &ViewGeometry,
        g2: &ViewGeometry,
        n: usize,
    ) -> Vec<[f32; 6]> {
        let [w1, h1] = g1.output;
        let total = u64::from(w1) * u64::from(h1);
        let mut taken = vec![0u64; total.div_ceil(64) as usize];
        let mut rows = Vec::with_capacity(n);
        for _ in 0..(n as u64 * 40).max(1000) {
            if rows.len() == n {
                break;
            }
            let k = rng.randint(0, total as i64) as u64;
            let (word, bit) = ((k / 64) as usize, 1u64 << (k % 64));
            if taken[word] & bit != 0 {
                continue;
            }
            taken[word] |= bit;
            let (u1, v1) = ((k % u64::from(w1)) as f64, (k / u64::from(w1)) as f64);
            let Some(p) = g1.backward_valid([u1 + 0.5, v1 + 0.5]) else { continue };
            let Some(q2) = g2.forward_valid(p) else { continue };
            rows.push([
                u1 as f32,
                v1 as f32,
                (q2[0] - 0.5) as f32,
                (q2[1] - 0.5) as f32,
                (p[0] - 0.5) as f32,
                (p[1] - 0.5) as f32,
            ]);
        }
        rows
    }

    #[test]
    fn batched_correspondences_are_the_one_at_a_time_ones_bit_for_bit() {
        // Default views, and views so distorted that most pairs fall short
        // (the budget runs out: every candidate is drawn).
        let wild = AugSettings {
            scale: [0.2, 3.0],
            shear: Some([-40.0, 40.0, -40.0, 40.0]),
            distortion: 0.95,
            ..AugSettings::default()
        };
        let half = AugSettings { p: [0.5; 4], ..AugSettings::default() };
        let mut shortfalls = 0;
        for (k, s) in [AugSettings::default(), wild, half].iter().enumerate() {
            for i in 0..150u32 {
                let mut r = PairRng::new(5, "lanes", &[k as u8; 32], i);
                let (v1, v2) = (sample_view(&mut r, s, 160, 120), sample_view(&mut r, s, 160, 120));
                let (Some(g1), Some(g2)) = (ViewGeometry::new(&v1, 160, 120), ViewGeometry::new(&v2, 160, 120)) else {
                    continue;
                };
                for n in [1, 7, 300, 5000] {
                    let (mut a, mut b) =
                        (PairRng::new(6, "lanes", &[k as u8; 32], i), PairRng::new(6, "lanes", &[k as u8; 32], i));
                    let batched = sample_correspondences(&mut a, &g1, &g2, n);
                    let single = correspondences_one_at_a_time(&mut b, &g1, &g2, n);
                    assert!(
                        batched.len() == single.len()
                            && batched
                                .iter()
                                .flatten()
                                .zip(single.iter().flatten())
                                .all(|(x, y)| x.to_bits() == y.to_bits()),
                        "settings {k}, pair {i}, n {n}"
                    );
                    assert_eq!(
                        a.unit().to_bits(),
                        b.unit().to_bits(),
                        "the generator ends where it would: {k} {i} {n}"
                    );
                    shortfalls += usize::from(single.len() < n);
                }
            }
        }
        assert!(shortfalls > 50, "the shortfall path is exercised ({shortfalls})");
    }

    #[test]
    fn correspondences_agree_with_the_matrices_and_lie_in_valid_pixels() {
        let s = AugSettings::default();
        let pair = sample_pair(&mut rng(9), &s, 320, 240, 2048, 4);
        assert_eq!(pair.corr.rows.len(), 2048);
        let (m1, m2) = (pair.geom1.view_from_orig_idx(), pair.geom2.view_from_orig_idx());
        let mut distinct = std::collections::HashSet::new();
        for r in &pair.corr.rows {
            assert_eq!(r[0].fract(), 0.0);
            assert!(distinct.insert((r[0] as u32, r[1] as u32)), "distinct view-1 pixels");
            let orig = [f64::from(r[4]), f64::from(r[5])];
            let a = geom::apply(&m1, orig).unwrap();
            let b = geom::apply(&m2, orig).unwrap();
            assert!((a[0] - f64::from(r[0])).abs() < 2e-3 && (a[1] - f64::from(r[1])).abs() < 2e-3);
            assert!((b[0] - f64::from(r[2])).abs() < 2e-3 && (b[1] - f64::from(r[3])).abs() < 2e-3);
            assert!(r[2] >= 0.0 && r[2] <= 319.0 && r[3] >= 0.0 && r[3] <= 239.0);
        }
    }

    #[test]
    fn crop_fallback_and_ranges() {
        let s = AugSettings::default();
        for k in 0..200 {
            let v = sample_view(&mut rng(k), &s, 640, 480);
            let c = &v.crop;
            assert!(c.width > 0 && c.width <= 640 && c.height > 0 && c.height <= 480);
            assert!(c.top >= 0 && c.top + c.height <= 480 && c.left >= 0 && c.left + c.width <= 640);
            let e = &v.perspective.endpoints;
            assert!(e[0][0] < 129 && e[1][0] >= 640 - 129 && e[2][1] >= 480 - 97 && e[3][1] < 480);
            assert!((0.0..359.0).contains(&v.affine.angle) && (0.5..1.0).contains(&v.affine.scale));
        }
    }

    fn chi2_uniform(xs: &[f64], lo: f64, hi: f64, bins: usize) -> f64 {
        let mut h = vec![0f64; bins];
        for &x in xs {
            assert!(x >= lo && x < hi, "{x} outside [{lo}, {hi})");
            h[(((x - lo) / (hi - lo)) * bins as f64) as usize] += 1.0;
        }
        let e = xs.len() as f64 / bins as f64;
        h.iter().map(|o| (o - e) * (o - e) / e).sum()
    }

    /// The parameter distributions follow the torchvision definitions
    /// (chi-square against uniform at p ≈ 0.001 critical values, plus range
    /// and moment checks for the integer draws).
    #[test]
    fn parameter_distributions() {
        let s = AugSettings::default();
        let n = 20_000;
        let mut r = rng(42);
        let views: Vec<ViewParams> = (0..n).map(|_| sample_view(&mut r, &s, 640, 480)).collect();
        let col = |f: &dyn Fn(&ViewParams) -> f64| views.iter().map(f).collect::<Vec<f64>>();
        // df = 9: 27.9 at p = 0.001.
        assert!(chi2_uniform(&col(&|v| v.affine.angle), 0.0, 359.0, 10) < 27.9);
        assert!(chi2_uniform(&col(&|v| v.affine.scale), 0.5, 1.0, 10) < 27.9);
        assert!(chi2_uniform(&col(&|v| v.jitter.brightness), 0.8, 1.2, 10) < 27.9);
        assert!(chi2_uniform(&col(&|v| v.jitter.contrast), 0.8, 1.2, 10) < 27.9);
        assert!(chi2_uniform(&col(&|v| v.jitter.saturation), 0.8, 1.2, 10) < 27.9);
        assert!(chi2_uniform(&col(&|v| v.jitter.hue), -0.2, 0.2, 10) < 27.9);
        // Perspective corners: randint(0, int(0.4·320) + 1) = 0..=128 uniform.
        let tlx = col(&|v| v.perspective.endpoints[0][0] as f64);
        assert!(chi2_uniform(&tlx, 0.0, 129.0, 3) < 13.8);
        assert_eq!(tlx.iter().copied().fold(f64::INFINITY, f64::min), 0.0);
        assert_eq!(tlx.iter().copied().fold(0.0, f64::max), 128.0);
        let brx = col(&|v| v.perspective.endpoints[2][0] as f64);
        assert_eq!(brx.iter().copied().fold(f64::INFINITY, f64::min), 640.0 - 129.0);
        assert_eq!(brx.iter().copied().fold(0.0, f64::max), 639.0);
        let bly = col(&|v| v.perspective.endpoints[3][1] as f64);
        assert_eq!(bly.iter().copied().fold(f64::INFINITY, f64::min), 480.0 - 97.0);
        // Jitter order: a uniform permutation of 4 (24 outcomes; df 23: 49.7).
        let mut perms: std::collections::HashMap<[u8; 4], f64> = std::collections::HashMap::new();
        for v in &views {
            *perms.entry(v.jitter.order).or_default() += 1.0;
        }
        assert_eq!(perms.len(), 24);
        let e = n as f64 / 24.0;
        assert!(perms.values().map(|o| (o - e) * (o - e) / e).sum::<f64>() < 49.7);
        // Resized crop: area fraction within [0.7, 1] and aspect within [3/4, 4/3]
        // up to the integer rounding; the first try succeeds most of the time on 4:3.
        for v in &views {
            let c = &v.crop;
            let area = (c.width * c.height) as f64 / (640.0 * 480.0);
            let ratio = c.width as f64 / c.height as f64;
            assert!((0.69..=1.0).contains(&area), "{area}");
            assert!((0.74..=1.34).contains(&ratio), "{ratio}");
        }
        // Positions: top uniform over 0..=H−h.
        let tops: Vec<f64> = views.iter().filter(|v| v.crop.height == 400).map(|v| v.crop.top as f64).collect();
        if tops.len() > 200 {
            assert!(chi2_uniform(&tops, 0.0, 81.0, 3) < 13.8);
        }
    }
}
