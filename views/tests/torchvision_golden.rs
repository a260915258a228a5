//! Geometric exactness against torchvision itself: the golden fixture
//! `tests/fixtures/torchvision_golden.json` was made by
//! `tests/python/make_torchvision_golden.py geometry` (torchvision 0.29.2,
//! float64) from view parameters sampled by our own sampler
//! (`preprocess aug-sample`, in `tests/fixtures/torchvision_views.json`):
//! coordinate channels warped through `F.affine`, `F.perspective` and
//! `F.resized_crop`. Our `view_from_orig` for the same parameters must agree
//! to 1e-3 px at 640×480 on every clean pixel, and our validity must agree
//! with torchvision's fill.

#![allow(
    clippy::cast_precision_loss,
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    clippy::cast_possible_wrap,
    reason = "the golden fixtures hold pixel coordinates and values as JSON numbers"
)]

use donkit_views::aug::{ViewGeometry, ViewParams};
use serde_json::Value;

fn fixture(name: &str) -> Value {
    let path = format!("{}/../tests/fixtures/{name}", env!("CARGO_MANIFEST_DIR"));
    serde_json::from_slice(&std::fs::read(path).expect("golden fixture")).expect("JSON")
}

/// What one golden file's samples showed.
struct Agreement {
    /// Clean pixels compared.
    checked: usize,
    /// Their worst distance, px.
    worst: f64,
    /// Fill pixels that are invalid for us too.
    fill_ok: usize,
    /// Edge pixels (a tap of some stage touched fill), and how many we call valid.
    edges: usize,
    edge_valid: usize,
}

/// Compare `view_from_orig` and the per-stage validity of every case of a
/// golden file with torchvision's warped coordinates and fill.
fn agree_with(name: &str) -> Agreement {
    let g = fixture(name);
    assert_eq!(g["versions"]["torchvision"].as_str().map(|v| v.starts_with("0.29")), Some(true));
    let mut a = Agreement { checked: 0, worst: 0.0, fill_ok: 0, edges: 0, edge_valid: 0 };
    for case in g["cases"].as_array().unwrap() {
        let (w, h) = (case["width"].as_u64().unwrap() as u32, case["height"].as_u64().unwrap() as u32);
        let view: ViewParams = serde_json::from_value(case["view"].clone()).unwrap();
        let geom = ViewGeometry::new(&view, w, h).unwrap();
        let tol = if w >= 640 { 1e-3 } else { 3e-3 };
        let s = &case["samples"];
        let n = s["u"].as_array().unwrap().len();
        for i in 0..n {
            let (u, v) = (s["u"][i].as_f64().unwrap(), s["v"][i].as_f64().unwrap());
            let ours = geom.backward_valid([u + 0.5, v + 0.5]);
            match s["status"][i].as_str().unwrap() {
                "valid" if !s["clamped"][i].as_bool().unwrap() => {
                    let p = ours.unwrap_or_else(|| {
                        panic!("{name} case {}: ({u}, {v}) is clean in torchvision but invalid for us", case["index"])
                    });
                    let (gu, gv) = (s["orig_u"][i].as_f64().unwrap(), s["orig_v"][i].as_f64().unwrap());
                    let err = ((p[0] - 0.5 - gu).powi(2) + (p[1] - 0.5 - gv).powi(2)).sqrt();
                    assert!(err < tol, "{name} case {} ({w}x{h}) pixel ({u}, {v}): {err} px", case["index"]);
                    a.worst = a.worst.max(err);
                    a.checked += 1;
                }
                "fill" => {
                    assert!(
                        ours.is_none(),
                        "{name} case {}: ({u}, {v}) is fill in torchvision but valid for us",
                        case["index"]
                    );
                    a.fill_ok += 1;
                }
                "edge" => {
                    a.edges += 1;
                    a.edge_valid += usize::from(ours.is_some());
                }
                _ => {}
            }
        }
    }
    eprintln!(
        "{name}: {} clean pixels, worst {:.2e} px; {} fill pixels; {}/{} edge pixels valid for us",
        a.checked, a.worst, a.fill_ok, a.edge_valid, a.edges
    );
    // The 1-px band where a tap of an earlier stage touched fill (design-note
    // rule: the point's own taps only) is a small share of the edge pixels.
    assert!(a.edge_valid * 2 <= a.edges.max(1), "{} of {} edge pixels valid for us", a.edge_valid, a.edges);
    a
}

#[test]
fn view_from_orig_and_validity_match_torchvision() {
    let a = agree_with("torchvision_golden.json");
    assert!(a.checked > 2000 && a.fill_ok > 1000, "{} clean, {} fill", a.checked, a.fill_ok);
}

/// The same for the views of the augmented geometric pairs
/// (`torchvision_golden_geoaug.json`, made by
/// `make_torchvision_golden.py geometry` from
/// `preprocess aug-sample --geometric --n 16 --seed 5` in
/// `torchvision_views_geoaug.json`): p = 0.5 per augmentation, so stages
/// are skipped in every combination, and the rule that keeps a carried
/// correspondence (valid at every stage) is torchvision's fill.
#[test]
fn augmented_geometric_views_match_torchvision() {
    let views: Vec<Value> = serde_json::from_value(fixture("torchvision_views_geoaug.json")).unwrap();
    let applied = |k: &str| views.iter().filter(|c| c["view"][k]["applied"] == true).count();
    let (affine, perspective, crop) = (applied("affine"), applied("perspective"), applied("crop"));
    assert!((3..=13).contains(&affine) && (3..=13).contains(&perspective) && (3..=13).contains(&crop));
    let a = agree_with("torchvision_golden_geoaug.json");
    assert!(a.checked > 2000 && a.fill_ok > 200, "{} clean, {} fill", a.checked, a.fill_ok);
}

/// Colour jitter against torchvision's `adjust_*` on float images: the
/// fixtures `tests/fixtures/jitter_tv_K.png` were made by
/// `make_torchvision_golden.py jitter --case K` (round quantisation) from
/// `jitter_input.png` and the jitter of case K of `torchvision_views.json`.
#[test]
fn jitter_matches_torchvision() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/fixtures");
    let input = image::open(format!("{dir}/jitter_input.png")).unwrap().to_rgb8();
    let views: Value =
        serde_json::from_slice(&std::fs::read(format!("{dir}/torchvision_views.json")).unwrap()).unwrap();
    for k in 0..6 {
        let view: ViewParams = serde_json::from_value(views[k]["view"].clone()).unwrap();
        assert!(view.jitter.applied);
        let mut img = donkit_views::render::RgbF::from_rgb8(input.width(), input.height(), input.as_raw());
        donkit_views::render::jitter(&mut img, &view.jitter);
        let ours = img.to_rgb8();
        let theirs = image::open(format!("{dir}/jitter_tv_{k}.png")).unwrap().to_rgb8().into_raw();
        let worst = ours.iter().zip(&theirs).map(|(a, b)| a.abs_diff(*b)).max().unwrap();
        let same = ours.iter().zip(&theirs).filter(|(a, b)| a == b).count();
        let exact = same as f64 / ours.len() as f64;
        assert!(
            worst <= 1 && exact > 0.99,
            "case {k} (order {:?}): worst {worst}, exact {exact:.4}",
            view.jitter.order
        );
    }
}

/// The fast renderer's colour kernels against torchvision's `adjust_*`: the
/// identity view of `jitter_input.png` through [`ViewRenderer`] (taps at
/// texel centres, so only the vectorised jitter and the contrast-mean
/// estimate are tested) agrees with `jitter_tv_K.png` to one grey level.
#[test]
fn fast_renderer_jitter_matches_torchvision() {
    use donkit_views::aug::{identity_view, AugSettings};
    use donkit_views::render::ViewRenderer;
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/fixtures");
    let input = image::open(format!("{dir}/jitter_input.png")).unwrap().to_rgb8();
    let (w, h) = (input.width(), input.height());
    let views: Value =
        serde_json::from_slice(&std::fs::read(format!("{dir}/torchvision_views.json")).unwrap()).unwrap();
    let renderer = ViewRenderer::new(w, h, input.as_raw());
    let g = ViewGeometry::new(&identity_view(&AugSettings::default(), w, h), w, h).unwrap();
    for k in 0..6 {
        let view: ViewParams = serde_json::from_value(views[k]["view"].clone()).unwrap();
        let ours = renderer.render(&view.jitter, &g);
        let theirs = image::open(format!("{dir}/jitter_tv_{k}.png")).unwrap().to_rgb8().into_raw();
        let worst = ours.iter().zip(&theirs).map(|(a, b)| a.abs_diff(*b)).max().unwrap();
        let exact = ours.iter().zip(&theirs).filter(|(a, b)| a == b).count() as f64 / ours.len() as f64;
        eprintln!("case {k} (order {:?}): worst {worst}, exact {exact:.4}", view.jitter.order);
        assert!(
            worst <= 1 && exact > 0.98,
            "case {k} (order {:?}): worst {worst}, exact {exact:.4}",
            view.jitter.order
        );
    }
}

/// The fast renderer (jitter per output pixel, contrast mean from the whole
/// original) against the literal order (jitter the original, then warp):
/// PSNR over the valid pixels.
#[test]
fn per_pixel_jitter_agrees_with_jitter_first() {
    use donkit_views::render::{render_view_fast as render_view, render_view_reference};
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/fixtures");
    let input = image::open(format!("{dir}/jitter_input.png")).unwrap().to_rgb8();
    let (w, h) = (input.width(), input.height());
    let views: Value =
        serde_json::from_slice(&std::fs::read(format!("{dir}/torchvision_views.json")).unwrap()).unwrap();
    for k in 0..6 {
        let mut view: ViewParams = serde_json::from_value(views[k]["view"].clone()).unwrap();
        // Re-target the sampled geometry to this image's size.
        view = donkit_views::aug::sample_view(
            &mut donkit_views::rng::PairRng::from_key([k as u8; 32]),
            &donkit_views::aug::AugSettings::default(),
            w,
            h,
        )
        .clone_with_jitter(&view.jitter);
        let g = ViewGeometry::new(&view, w, h).unwrap();
        let fast = render_view(w, h, input.as_raw(), &view.jitter, &g);
        let lit = render_view_reference(w, h, input.as_raw(), &view.jitter, &g);
        let (mut se, mut n) = (0.0f64, 0usize);
        for (a, b) in fast.chunks(3).zip(lit.chunks(3)) {
            if b != [0, 0, 0] || a != [0, 0, 0] {
                se += a.iter().zip(b).map(|(x, y)| (f64::from(*x) - f64::from(*y)).powi(2)).sum::<f64>();
                n += 3;
            }
        }
        let psnr = 10.0 * (255.0f64 * 255.0 / (se / n.max(1) as f64).max(1e-12)).log10();
        eprintln!("case {k}: fast vs literal jitter order {psnr:.1} dB");
        assert!(psnr > 30.0, "case {k}: {psnr:.1} dB");
    }
}

/// PSNR (dB) of `a` against `b` (rgb, f32 values in grey levels) over the pixels in `sel`.
fn psnr_where(a: &[f32], b: &[f32], sel: &[bool]) -> (f64, usize) {
    let (mut se, mut n) = (0.0f64, 0usize);
    for (i, _) in sel.iter().enumerate().filter(|(_, &s)| s) {
        for k in 0..3 {
            se += (f64::from(a[3 * i + k]) - f64::from(b[3 * i + k])).powi(2);
        }
        n += 3;
    }
    (10.0 * (255.0f64 * 255.0 / (se / n.max(1) as f64).max(1e-12)).log10(), n / 3)
}

/// `mask` shrunk by `r` pixels (a pixel stays if its (2r+1)² neighbourhood is in the mask).
fn erode(mask: &[bool], w: usize, h: usize, r: usize) -> Vec<bool> {
    let mut out = vec![false; mask.len()];
    for y in r..h.saturating_sub(r) {
        for x in r..w.saturating_sub(r) {
            out[y * w + x] = (y - r..=y + r).all(|yy| (x - r..=x + r).all(|xx| mask[yy * w + xx]));
        }
    }
    out
}

/// Separable Gaussian blur (σ in px, radius 3σ, zero outside) of an rgb f32 image.
fn blur(img: &[f32], w: usize, h: usize, sigma: f64) -> Vec<f32> {
    let r = (3.0 * sigma).ceil() as isize;
    let k: Vec<f32> = (-r..=r).map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp() as f32).collect();
    let sum: f32 = k.iter().sum();
    let k: Vec<f32> = k.iter().map(|x| x / sum).collect();
    let pass = |src: &[f32], dx: isize, dy: isize| {
        let mut dst = vec![0.0f32; src.len()];
        for y in 0..h as isize {
            for x in 0..w as isize {
                for (t, &kv) in k.iter().enumerate() {
                    let o = t as isize - r;
                    let (xx, yy) = (x + o * dx, y + o * dy);
                    if xx < 0 || yy < 0 || xx >= w as isize || yy >= h as isize {
                        continue;
                    }
                    for c in 0..3 {
                        dst[((y * w as isize + x) * 3) as usize + c] +=
                            kv * src[((yy * w as isize + xx) * 3) as usize + c];
                    }
                }
            }
        }
        dst
    };
    pass(&pass(img, 1, 0), 0, 1)
}

/// Full views against torchvision's own replay: `view_tv_K.png` were made by
/// `make_torchvision_golden.py views` (torchvision 0.29.2,
/// `transforms.v2.functional`: adjust_* in the stored order, then affine,
/// perspective, resized crop, bilinear, fill 0) from `view_input.png` (a
/// 160×120 box-downscaled frame of the simulated wrist camera) and the
/// parameters in `view_cases.json` (our sampler, `preprocess aug-sample`;
/// cases 6 and 7 shrink to 96×72). Compared in the interior of the valid
/// region (ours eroded by 1 px, and torchvision's mask exactly 1), the way
/// the design note judges a replay: PSNR, and PSNR after a σ = 1.5 px blur
/// of both (over that interior eroded by the blur radius). torchvision
/// resamples three times without a pyramid, so the two differ by its blur
/// and aliasing, not only by our renderer.
#[test]
fn rendered_views_match_torchvision_replay() {
    use donkit_views::render::{render_view_reference, ViewRenderer};
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/fixtures");
    let input = image::open(format!("{dir}/view_input.png")).unwrap().to_rgb8();
    let (w, h) = (input.width(), input.height());
    let cases: Value = serde_json::from_slice(&std::fs::read(format!("{dir}/view_cases.json")).unwrap()).unwrap();
    let renderer = ViewRenderer::new(w, h, input.as_raw());
    let f = |v: &[u8]| v.iter().map(|&x| f32::from(x)).collect::<Vec<f32>>();
    let mut worst = [f64::INFINITY; 4];
    for (k, case) in cases.as_array().unwrap().iter().enumerate() {
        let view: ViewParams = serde_json::from_value(case["view"].clone()).unwrap();
        let g = ViewGeometry::new(&view, w, h).unwrap();
        let [ow, oh] = g.output;
        let (ow, oh) = (ow as usize, oh as usize);
        let fast = f(&renderer.render(&view.jitter, &g));
        let lit = f(&render_view_reference(w, h, input.as_raw(), &view.jitter, &g));
        let tv_rgba = image::open(format!("{dir}/view_tv_{k}.png")).unwrap().to_rgba8();
        assert_eq!((tv_rgba.width() as usize, tv_rgba.height() as usize), (ow, oh), "case {k}");
        let tv: Vec<f32> = tv_rgba.pixels().flat_map(|p| [p[0], p[1], p[2]]).map(f32::from).collect();
        let ours_valid: Vec<bool> =
            (0..ow * oh).map(|i| g.backward_valid([(i % ow) as f64 + 0.5, (i / ow) as f64 + 0.5]).is_some()).collect();
        let interior: Vec<bool> =
            erode(&ours_valid, ow, oh, 1).iter().zip(tv_rgba.pixels()).map(|(&a, p)| a && p[3] == 255).collect();
        let (fast_tv, n) = psnr_where(&fast, &tv, &interior);
        let (lit_tv, _) = psnr_where(&lit, &tv, &interior);
        let (fast_lit, _) = psnr_where(&fast, &lit, &interior);
        let inner = erode(&interior, ow, oh, 5);
        let (fast_tv_blur, nb) = psnr_where(&blur(&fast, ow, oh, 1.5), &blur(&tv, ow, oh, 1.5), &inner);
        eprintln!(
            "case {k} ({ow}x{oh}, order {:?}): {n} interior px; fast vs torchvision {fast_tv:.1} dB ({fast_tv_blur:.1} dB \
             blurred, {nb} px), literal vs torchvision {lit_tv:.1} dB, fast vs literal {fast_lit:.1} dB",
            view.jitter.order
        );
        assert!(n > 500, "case {k}: only {n} interior pixels");
        // The design note's replay criteria, for our renderer and for the literal one.
        assert!(fast_tv >= 30.0 && fast_tv_blur >= 40.0, "case {k}: {fast_tv:.1} dB, {fast_tv_blur:.1} dB blurred");
        assert!(lit_tv >= 30.0, "case {k}: literal renderer {lit_tv:.1} dB");
        // Jitter after the warp costs little against jitter first.
        assert!(fast_lit >= 35.0, "case {k}: fast vs literal {fast_lit:.1} dB");
        for (wst, x) in worst.iter_mut().zip([fast_tv, fast_tv_blur, lit_tv, fast_lit]) {
            *wst = wst.min(x);
        }
    }
    eprintln!(
        "worst: fast vs tv {:.1} dB, blurred {:.1} dB; literal vs tv {:.1} dB; fast vs literal {:.1} dB",
        worst[0], worst[1], worst[2], worst[3]
    );
}
