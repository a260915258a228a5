//! Geometric exactness against torchvision itself: the golden fixture
//! `tests/fixtures/torchvision_golden.json` was made by
//! `tests/python/make_torchvision_golden.py geometry` (torchvision 0.29.2,
//! float64) from view parameters sampled by our own sampler
//! (`preprocess aug-sample`, in `tests/fixtures/torchvision_views.json`):
//! coordinate channels warped through `F.affine`, `F.perspective` and
//! `F.resized_crop`. Our `view_from_orig` for the same parameters must agree
//! to 1e-3 px at 640×480 on every clean pixel, and our validity must agree
//! with torchvision's fill.

use donkit_preprocess::aug::{ViewGeometry, ViewParams};
use serde_json::Value;

fn fixture() -> Value {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/fixtures/torchvision_golden.json");
    serde_json::from_slice(&std::fs::read(path).expect("golden fixture")).expect("JSON")
}

#[test]
fn view_from_orig_and_validity_match_torchvision() {
    let g = fixture();
    assert_eq!(g["versions"]["torchvision"].as_str().map(|v| v.starts_with("0.29")), Some(true));
    let (mut checked, mut worst, mut fill_ok, mut edge_valid, mut edges) = (0, 0.0f64, 0, 0, 0);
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
                        panic!("case {}: ({u}, {v}) is clean in torchvision but invalid for us", case["index"])
                    });
                    let (gu, gv) = (s["orig_u"][i].as_f64().unwrap(), s["orig_v"][i].as_f64().unwrap());
                    let err = ((p[0] - 0.5 - gu).powi(2) + (p[1] - 0.5 - gv).powi(2)).sqrt();
                    assert!(err < tol, "case {} ({w}x{h}) pixel ({u}, {v}): {err} px", case["index"]);
                    worst = worst.max(err);
                    checked += 1;
                }
                "fill" => {
                    assert!(
                        ours.is_none(),
                        "case {}: ({u}, {v}) is fill in torchvision but valid for us",
                        case["index"]
                    );
                    fill_ok += 1;
                }
                "edge" => {
                    edges += 1;
                    edge_valid += usize::from(ours.is_some());
                }
                _ => {}
            }
        }
    }
    eprintln!("{checked} clean pixels, worst {worst:.2e} px; {fill_ok} fill pixels; {edge_valid}/{edges} edge pixels valid for us");
    assert!(checked > 2000 && fill_ok > 1000, "{checked} clean, {fill_ok} fill");
    // The 1-px band where a tap of an earlier stage touched fill (design-note
    // rule: the point's own taps only) is a small share of the edge pixels.
    assert!(edge_valid * 2 <= edges.max(1), "{edge_valid} of {edges} edge pixels valid for us");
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
        let mut img = donkit_preprocess::render::RgbF::from_rgb8(input.width(), input.height(), input.as_raw());
        donkit_preprocess::render::jitter(&mut img, &view.jitter);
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

/// The fast renderer (jitter per output pixel, contrast mean from the whole
/// original) against the literal order (jitter the original, then warp):
/// PSNR over the valid pixels.
#[test]
fn per_pixel_jitter_agrees_with_jitter_first() {
    use donkit_preprocess::render::{render_view, render_view_reference};
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/fixtures");
    let input = image::open(format!("{dir}/jitter_input.png")).unwrap().to_rgb8();
    let (w, h) = (input.width(), input.height());
    let views: Value =
        serde_json::from_slice(&std::fs::read(format!("{dir}/torchvision_views.json")).unwrap()).unwrap();
    for k in 0..6 {
        let mut view: ViewParams = serde_json::from_value(views[k]["view"].clone()).unwrap();
        // Re-target the sampled geometry to this image's size.
        view = donkit_preprocess::aug::sample_view(
            &mut donkit_preprocess::rng::PairRng::from_key([k as u8; 32]),
            &donkit_preprocess::aug::AugSettings::default(),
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
