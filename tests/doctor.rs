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
