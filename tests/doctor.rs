//! `preprocess doctor` against the simulated cell's known faults: a camera
//! clock offset injected into the wrist scenes is measured from the data
//! alone (depth, intrinsics and `/tf`).

use donkit_preprocess::doctor::check;
use donkit_preprocess::doctor::offset::OffsetSearch;
use donkit_preprocess::settings::ShardSettings;
use donkit_sim::cell::{SceneSpec, SimScene};
use donkit_sim::mcap_out::{write_scene, McapOptions};
use donkit_sim::motion::PathKind;

/// The offset measured on an orbit recorded with `offset_ms` (ms).
fn measured(offset_ms: i64, path: PathKind, frames: u32, rate_hz: f64) -> Result<(f64, f64, f64), String> {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    std::fs::create_dir_all(&rec).unwrap();
    let mut c = donkit_tests::cells::qvga();
    c.clock_offset_ns = offset_ms * 1_000_000;
    c.wrist.rate_hz = rate_hz;
    let sim = SimScene::new(&c, &SceneSpec::sequence("wrist", path, frames, 11));
    write_scene(&sim, &rec.join("wrist.mcap"), McapOptions::default()).unwrap();
    let checks = check(&[rec], &ShardSettings::default(), &dir.path().join("work"), &OffsetSearch::default()).unwrap();
    checks[0].time_offset.as_ref().map(|e| (e.offset_ms, e.sigma_ms, e.sensitivity_px_per_ms)).map_err(Clone::clone)
}

#[test]
fn injected_clock_offsets_are_measured_within_two_milliseconds() {
    // A 10 Hz wrist camera on the orbit (the frame period's quarter, 25 ms,
    // is looser than 2 ms: 2 ms holds).
    let mut worst: f64 = 0.0;
    for offset in (-60..=60).step_by(10) {
        let (est, sigma, sens) = measured(offset, PathKind::Orbit, 90, 10.0).unwrap();
        println!("injected {offset:+} ms: measured {est:+.2} ± {sigma:.2} ms ({sens:.4} px/ms)");
        let tol = if offset == 0 { 1.0 } else { 2.0 };
        assert!((est - offset as f64).abs() <= tol, "injected {offset} ms, measured {est} ms");
        worst = worst.max((est - offset as f64).abs());
    }
    println!("worst error {worst:.2} ms");
}

#[test]
fn a_camera_that_does_not_move_or_a_stills_scene_is_not_measurable() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    std::fs::create_dir_all(&rec).unwrap();
    let c = donkit_tests::cells::small();
    let sim = SimScene::new(&c, &SceneSpec::stills("bin", 3, 2));
    write_scene(&sim, &rec.join("bin.mcap"), McapOptions::default()).unwrap();
    let checks = check(&[rec], &ShardSettings::default(), &dir.path().join("work"), &OffsetSearch::default()).unwrap();
    let why = checks[0].time_offset.as_ref().unwrap_err();
    assert!(why.contains("stills"), "{why}");
}

/// The hand-eye error measured on an orbit recorded with `error` on its calibration.
fn hand_eye(error: Option<donkit_schemas::geom::Pose>) -> donkit_preprocess::doctor::handeye::HandEyeEstimate {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    std::fs::create_dir_all(&rec).unwrap();
    let mut c = donkit_tests::cells::qvga();
    c.wrist.rate_hz = 10.0;
    c.hand_eye_error = error;
    let sim = SimScene::new(&c, &SceneSpec::sequence("wrist", PathKind::Orbit, 90, 11));
    write_scene(&sim, &rec.join("wrist.mcap"), McapOptions::default()).unwrap();
    let checks = check(&[rec], &ShardSettings::default(), &dir.path().join("work"), &OffsetSearch::default()).unwrap();
    checks[0].hand_eye.clone().unwrap()
}

#[test]
fn a_hand_eye_error_is_measured_and_a_clean_calibration_is_clean() {
    use donkit_schemas::geom::{Pose, Quat};
    let truth = Pose::new(Quat::from_axis_angle([0.2, 1.0, 0.3], 0.5f64.to_radians()), [0.0012, -0.0014, 0.0008]);
    let e = hand_eye(Some(truth));
    let t_mm = truth.translation.map(|t| t * 1e3);
    let size = t_mm.iter().map(|x| x * x).sum::<f64>().sqrt();
    let cos = (0..3).map(|k| e.translation_mm[k] * t_mm[k]).sum::<f64>() / (size * e.size_mm);
    println!(
        "injected 2.0 mm / 0.5°: measured {:.2} ± {:.2} mm, {:.3} ± {:.3}°, direction off {:.1}°, {:?} mm {:?}°",
        e.size_mm,
        e.sigma_mm,
        e.angle_deg,
        e.sigma_deg,
        cos.acos().to_degrees(),
        e.translation_mm,
        e.rotation_deg
    );
    assert!((e.size_mm - size).abs() <= 0.3 * size, "size {} mm, truth {size} mm", e.size_mm);
    assert!(cos.acos().to_degrees() <= 20.0, "direction {}° off", cos.acos().to_degrees());
    assert!((e.angle_deg - 0.5).abs() <= 0.15, "angle {}°", e.angle_deg);
    let clean = hand_eye(None);
    println!(
        "clean: {:.2} ± {:.2} mm, {:.3} ± {:.3}°",
        clean.size_mm, clean.sigma_mm, clean.angle_deg, clean.sigma_deg
    );
    assert!(clean.size_mm < 0.5 && clean.angle_deg < 0.1, "clean: {clean:?}");
}
