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
    measured_with(offset_ms, path, frames, rate_hz, 0.0)
}

/// The same with depth noise σ = `noise_per_m` · Z².
fn measured_with(
    offset_ms: i64,
    path: PathKind,
    frames: u32,
    rate_hz: f64,
    noise_per_m: f64,
) -> Result<(f64, f64, f64), String> {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    std::fs::create_dir_all(&rec).unwrap();
    let mut c = donkit_tests::cells::qvga();
    c.clock_offset_ns = offset_ms * 1_000_000;
    c.wrist.rate_hz = rate_hz;
    c.depth_noise_per_m = noise_per_m;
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
fn hand_eye(
    error: Option<donkit_schemas::geom::Pose>,
    noise_per_m: f64,
) -> donkit_preprocess::doctor::handeye::HandEyeEstimate {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    std::fs::create_dir_all(&rec).unwrap();
    let mut c = donkit_tests::cells::qvga();
    c.wrist.rate_hz = 10.0;
    c.hand_eye_error = error;
    c.depth_noise_per_m = noise_per_m;
    let sim = SimScene::new(&c, &SceneSpec::sequence("wrist", PathKind::Orbit, 90, 11));
    write_scene(&sim, &rec.join("wrist.mcap"), McapOptions::default()).unwrap();
    let checks = check(&[rec], &ShardSettings::default(), &dir.path().join("work"), &OffsetSearch::default()).unwrap();
    checks[0].hand_eye.clone().unwrap()
}

#[test]
fn a_hand_eye_error_is_measured_and_a_clean_calibration_is_clean() {
    let truth = donkit_sim::cell::hand_eye_error(2.0, 0.5);
    let e = hand_eye(Some(truth), 0.0);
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
    let clean = hand_eye(None, 0.0);
    println!(
        "clean: {:.2} ± {:.2} mm, {:.3} ± {:.3}°",
        clean.size_mm, clean.sigma_mm, clean.angle_deg, clean.sigma_deg
    );
    assert!(clean.size_mm < 0.5 && clean.angle_deg < 0.1, "clean: {clean:?}");
}

#[test]
fn with_depth_noise_sigma_0_004_z2_the_same_figures_hold() {
    for offset in [-40i32, 0, 30] {
        let (est, sigma, _) = measured_with(i64::from(offset), PathKind::Orbit, 90, 10.0, 0.004).unwrap();
        println!("noisy depth: injected {offset:+} ms: measured {est:+.2} ± {sigma:.2} ms");
        assert!((est - f64::from(offset)).abs() <= if offset == 0 { 1.0 } else { 2.0 }, "{offset}: {est}");
    }
    let truth = donkit_sim::cell::hand_eye_error(2.0, 0.5);
    let e = hand_eye(Some(truth), 0.004);
    println!(
        "noisy depth: hand-eye 2.0 mm / 0.5°: {:.2} ± {:.2} mm, {:.3} ± {:.3}°",
        e.size_mm, e.sigma_mm, e.angle_deg, e.sigma_deg
    );
    assert!((e.size_mm - 2.01).abs() <= 0.6 && (e.angle_deg - 0.5).abs() <= 0.15, "{e:?}");
    let c = hand_eye(None, 0.004);
    println!("noisy depth: clean {:.2} ± {:.2} mm, {:.3} ± {:.3}°", c.size_mm, c.sigma_mm, c.angle_deg, c.sigma_deg);
    assert!(c.size_mm < 0.5 && c.angle_deg < 0.1, "{c:?}");
}

#[test]
fn the_report_says_what_was_measured_and_draws_the_cost_curve() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    std::fs::create_dir_all(&rec).unwrap();
    let mut c = donkit_tests::cells::qvga();
    c.wrist.rate_hz = 10.0;
    c.clock_offset_ns = 20_000_000;
    let sim = SimScene::new(&c, &SceneSpec::sequence("wrist", PathKind::Orbit, 60, 4));
    write_scene(&sim, &rec.join("wrist.mcap"), McapOptions::default()).unwrap();
    let still = SimScene::new(&donkit_tests::cells::small(), &SceneSpec::stills("bin", 2, 2));
    write_scene(&still, &rec.join("bin.mcap"), McapOptions::default()).unwrap();
    let checks = check(&[rec], &ShardSettings::default(), &dir.path().join("work"), &OffsetSearch::default()).unwrap();
    let doc = donkit_preprocess::doctor::report::to_json(&checks);
    let by_id = |id: &str| doc["scenes"].as_array().unwrap().iter().find(|s| s["scene"] == id).unwrap().clone();
    let (wrist, bin) = (by_id("wrist"), by_id("bin"));
    assert!(bin["time_offset"]["not_measurable"].as_str().unwrap().contains("stills"), "{bin}");
    let est = wrist["time_offset"]["offset_ms"].as_f64().unwrap();
    assert!((est - 20.0).abs() <= 2.0, "{wrist}");
    assert_eq!(wrist["time_offset"]["curve"].as_array().unwrap().len(), 151, "±150 ms in 2 ms steps");
    let text = donkit_preprocess::doctor::report::summary(&checks);
    assert!(text.contains("wrist: time offset +") && text.contains("bin: time offset not measurable"), "{text}");
    let e = checks.iter().find(|c| c.scene == "wrist").unwrap().time_offset.as_ref().unwrap();
    let png = donkit_preprocess::doctor::report::curve_png(&e.curve, e.offset_ms);
    let img = image::load_from_memory(&png).unwrap().to_rgb8();
    assert_eq!(img.dimensions(), (640, 240));
    // The estimate's red line, at its place on the 600 px wide axis.
    let u = (20.0 + (e.offset_ms + 150.0) / 300.0 * 600.0).round() as u32;
    assert_eq!(img.get_pixel(u, 5).0, [220, 30, 30]);
}

#[test]
fn a_known_offset_applied_gives_the_clean_tables_back() {
    use donkit_preprocess::dataset::{run, RunOptions};
    use donkit_preprocess::settings::Pairs;
    use donkit_tests::truth::{score_row, tables, Score};
    let score = |sim: &SimScene, out: &std::path::Path| {
        let t = tables(&out.join("matches/orbit.npz"));
        let (fa, fb, uva, uvb) = (t["frame_a"].to_f64(), t["frame_b"].to_f64(), t["uv_a"].to_f64(), t["uv_b"].to_f64());
        let mut sc = Score { errs: Vec::new(), leaks: 0, off_object: 0, n: 0 };
        for p in 0..fa.len() {
            let r = p * 400..p * 400 + 400;
            score_row(sim, fa[p] as u32, fb[p] as u32, &uva[r.clone()], &uvb[r], &mut sc, true);
        }
        (sc.q(0.5), sc.q(0.99))
    };
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    std::fs::create_dir_all(&rec).unwrap();
    let mut c = donkit_tests::cells::moving(donkit_tests::cells::qvga());
    c.clock_offset_ns = 40_000_000;
    let sim = SimScene::new(&c, &SceneSpec::sequence("orbit", PathKind::Orbit, 12, 21));
    write_scene(&sim, &rec.join("orbit.mcap"), McapOptions::default()).unwrap();
    let mut s = ShardSettings { seed: 3, pairs: Pairs::Fixed(1), correspondences: 32, ..ShardSettings::default() };
    s.tables.match_pairs = 40;
    let go = |s: &ShardSettings, out: &std::path::Path| {
        run(&RunOptions { inputs: vec![rec.clone()], output: out.to_owned(), settings: s.clone(), progress: false })
            .unwrap();
    };
    let raw = dir.path().join("raw");
    go(&s, &raw);
    let (m0, p0) = score(&sim, &raw);
    s.time_offset_ms.insert("wrist_camera".into(), 40.0);
    let fixed = dir.path().join("fixed");
    go(&s, &fixed);
    let (m1, p1) = score(&sim, &fixed);
    println!("40 ms offset: tables median {m0:.3} px, p99 {p0:.3} px; with time_offset_ms 40: median {m1:.3} px, p99 {p1:.3} px");
    assert!(p0 > 1.0, "the offset shows in the tables: p99 {p0}");
    assert!(m1 <= 0.25 && p1 <= 1.0, "applied: median {m1}, p99 {p1}");
}
