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
