//! Lens distortion against OpenCV: `tests/fixtures/opencv_distortion.json`
//! is made by `tests/python/make_distortion_fixtures.py` with
//! `cv2.projectPoints` and a converged `cv2.undistortPoints`, for
//! plumb_bob and rational_polynomial cameras from RealSense-like to
//! strongly distorted. Projection and undistortion agree within 1e-3 px.

use donkit_schemas::calib::{Distortion, Intrinsics};

#[test]
fn projection_and_undistortion_agree_with_opencv() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/opencv_distortion.json");
    let f: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).expect("fixture")).expect("JSON");
    let cams = f["cameras"].as_array().expect("cameras");
    assert_eq!(cams.len(), 4);
    let nums =
        |v: &serde_json::Value| -> Vec<f64> { v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect() };
    let rows = |v: &serde_json::Value| -> Vec<Vec<f64>> { v.as_array().unwrap().iter().map(nums).collect() };
    let mut worst = (0.0f64, 0.0f64);
    for c in cams {
        let k = nums(&c["K"]);
        let d = Distortion::parse(c["model"].as_str().unwrap(), &nums(&c["D"])).unwrap();
        assert!(!d.is_none());
        let cam = Intrinsics::new(
            u32::try_from(c["width"].as_u64().unwrap()).unwrap(),
            u32::try_from(c["height"].as_u64().unwrap()).unwrap(),
            k[0],
            k[4],
            k[2],
            k[5],
        )
        .with_distortion(d);
        let (pts, proj) = (rows(&c["points"]), rows(&c["projected"]));
        let mut wp = 0.0f64;
        for (p, want) in pts.iter().zip(&proj) {
            let got = cam.project([p[0], p[1], p[2]]).expect("in front, in the valid region");
            wp = wp.max((got[0] - want[0]).hypot(got[1] - want[1]));
        }
        let (px, und) = (rows(&c["pixels"]), rows(&c["undistorted"]));
        let mut wu = 0.0f64;
        for (p, want) in px.iter().zip(&und) {
            let got = cam.ray(p[0], p[1]).expect("converges where OpenCV converged");
            // In pixels at the focal length.
            wu = wu.max(((got[0] - want[0]) * cam.fx).hypot((got[1] - want[1]) * cam.fy));
        }
        eprintln!(
            "{}: {} points, worst projection {wp:.2e} px, worst undistortion {wu:.2e} px",
            c["name"].as_str().unwrap(),
            pts.len()
        );
        worst = (worst.0.max(wp), worst.1.max(wu));
    }
    assert!(worst.0 < 1e-3 && worst.1 < 1e-3, "{worst:?}");
}
