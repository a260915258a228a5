//! `preprocess doctor` against the simulated cell's known faults: a camera
//! clock offset injected into the wrist scenes is measured from the data
//! alone (depth, intrinsics and `/tf`).

use donkit_preprocess::doctor::check;
use donkit_preprocess::doctor::offset::OffsetSearch;
use donkit_preprocess::settings::ShardSettings;
use donkit_sim::cell::{SceneSpec, SimScene};
use donkit_sim::mcap_out::{write_scene, McapOptions};
use donkit_sim::motion::PathKind;

/// `spec` of the cell `c` written as `<rec>/<name>.mcap` in a fresh
/// directory: (the directory, `rec`, the scene).
fn recorded(
    c: &donkit_sim::cell::CellSettings,
    spec: &SceneSpec,
    name: &str,
) -> (tempfile::TempDir, std::path::PathBuf, SimScene) {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    std::fs::create_dir_all(&rec).unwrap();
    let sim = SimScene::new(c, spec);
    write_scene(&sim, &rec.join(format!("{name}.mcap")), McapOptions::default()).unwrap();
    (dir, rec, sim)
}

/// Small shard settings whose match tables have `match_pairs` pairs.
fn table_settings(match_pairs: usize) -> ShardSettings {
    let mut s = ShardSettings {
        seed: 3,
        pairs: donkit_preprocess::settings::Pairs::Fixed(1),
        correspondences: 32,
        ..ShardSettings::default()
    };
    s.tables.match_pairs = match_pairs;
    s
}

/// `preprocess shard` of the recordings under `rec` into `out`.
fn shard(
    rec: &std::path::Path,
    s: &ShardSettings,
    out: &std::path::Path,
) -> Result<donkit_format::manifest::Manifest, donkit_preprocess::error::PreprocessError> {
    donkit_preprocess::dataset::run(&donkit_preprocess::dataset::RunOptions {
        inputs: vec![rec.to_owned()],
        output: out.to_owned(),
        settings: s.clone(),
        progress: false,
    })
}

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
    let mut c = donkit_tests::cells::qvga();
    c.clock_offset_ns = offset_ms * 1_000_000;
    c.wrist.rate_hz = rate_hz;
    c.depth_noise_per_m = noise_per_m;
    let (dir, rec, _) = recorded(&c, &SceneSpec::sequence("wrist", path, frames, 11), "wrist");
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
    let c = donkit_tests::cells::small();
    let (dir, rec, _) = recorded(&c, &SceneSpec::stills("bin", 3, 2), "bin");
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
    let mut c = donkit_tests::cells::qvga();
    c.wrist.rate_hz = 10.0;
    c.clock_offset_ns = 20_000_000;
    let (dir, rec, _) = recorded(&c, &SceneSpec::sequence("wrist", PathKind::Orbit, 60, 4), "wrist");
    let still = SimScene::new(&donkit_tests::cells::small(), &SceneSpec::stills("bin", 2, 2));
    write_scene(&still, &rec.join("bin.mcap"), McapOptions::default()).unwrap();
    let checks = check(&[rec], &ShardSettings::default(), &dir.path().join("work"), &OffsetSearch::default()).unwrap();
    let doc = donkit_preprocess::doctor::report::to_json(&checks, None);
    let by_id = |id: &str| doc["scenes"].as_array().unwrap().iter().find(|s| s["scene"] == id).unwrap().clone();
    let (wrist, bin) = (by_id("wrist"), by_id("bin"));
    assert!(bin["time_offset"]["not_measurable"].as_str().unwrap().contains("stills"), "{bin}");
    let est = wrist["time_offset"]["offset_ms"].as_f64().unwrap();
    assert!((est - 20.0).abs() <= 2.0, "{wrist}");
    assert_eq!(wrist["time_offset"]["curve"].as_array().unwrap().len(), 151, "±150 ms in 2 ms steps");
    let text = donkit_preprocess::doctor::report::summary(&checks, None);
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
fn shard_refuses_a_50_ms_offset_and_accepts_it_measured_or_set() {
    use donkit_preprocess::error::PreprocessError;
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
    let mut c = donkit_tests::cells::moving(donkit_tests::cells::qvga());
    c.clock_offset_ns = 50_000_000;
    let (dir, rec, sim) = recorded(&c, &SceneSpec::sequence("orbit", PathKind::Orbit, 12, 21), "orbit");
    let mut s = table_settings(40);
    let go = |s: &ShardSettings, out: &std::path::Path| shard(&rec, s, out);
    // Refused: an error naming the scene, the estimate and the settings, and no dataset.
    let refused = dir.path().join("refused");
    let err = go(&s, &refused).unwrap_err();
    let text = err.to_string();
    println!("{text}");
    let PreprocessError::GeometryCheck(r) = &err else { panic!("{err:?}") };
    assert_eq!(r.scene, "orbit");
    assert!((r.measured_ms - 50.0).abs() <= 2.0 && r.error_px > 1.0, "{err:?}");
    for part in [
        "scene `orbit`",
        "orbit.mcap",
        "--auto-time-offset",
        "--time-offset-ms wrist_camera=",
        "--no-geometry-check",
        // This short orbit cannot check the hand-eye calibration: said.
        "note: the offset was measured taking the recorded hand-eye calibration as exact",
    ] {
        assert!(text.contains(part), "`{part}` in: {text}");
    }
    assert!(!refused.join("manifest.json").exists() && !refused.join("shards").exists(), "nothing written");
    // Not checked, the tables show the offset.
    let mut unchecked = s.clone();
    unchecked.check.enabled = false;
    let raw = dir.path().join("raw");
    let m = go(&unchecked, &raw).unwrap();
    assert_eq!(m.scenes[0].geometry_check, None, "not checked, nothing recorded");
    let (m0, p0) = score(&sim, &raw);
    // Accepted with the estimate applied, then with it set by hand.
    let mut auto = s.clone();
    auto.check.auto_time_offset = true;
    let measured = dir.path().join("measured");
    let m = go(&auto, &measured).unwrap();
    let g = m.scenes[0].geometry_check.clone().unwrap();
    let est = g.time_offset_ms.unwrap();
    assert!((est - 50.0).abs() <= 2.0, "{g:?}");
    assert_eq!((g.applied_time_offset_ms, g.applied_from.as_str()), (est, "measured"));
    assert!(g.residual_error_px.unwrap() < 0.01, "{g:?}");
    let (m1, p1) = score(&sim, &measured);
    s.time_offset_ms.insert("wrist_camera".into(), 50.0);
    let set = dir.path().join("set");
    let m = go(&s, &set).unwrap();
    let g = m.scenes[0].geometry_check.clone().unwrap();
    assert_eq!((g.applied_time_offset_ms, g.applied_from.as_str()), (50.0, "time_offset_ms"));
    let (m2, p2) = score(&sim, &set);
    println!(
        "50 ms offset: tables unchecked median {m0:.3} px, p99 {p0:.3} px; measured {est:+.2} ms applied: median \
         {m1:.3} px, p99 {p1:.3} px; time_offset_ms 50: median {m2:.3} px, p99 {p2:.3} px"
    );
    assert!(p0 > 1.0, "the offset shows in the tables: p99 {p0}");
    assert!(m1 <= 0.25 && p1 <= 1.0, "measured and applied: median {m1}, p99 {p1}");
    assert!(m2 <= 0.25 && p2 <= 1.0, "set: median {m2}, p99 {p2}");
}

#[test]
fn motion_blur_and_depth_coverage_are_given_per_frame() {
    // A 20 ms exposure on the orbit, with the camera's clock 30 ms late:
    // each frame's blur (its image speed from the transforms, at the
    // measured offset, times the exposure) against the simulated camera's
    // own (how far its points move in the image over the exposure).
    let mut c = donkit_tests::cells::qvga();
    c.wrist.rate_hz = 10.0;
    c.clock_offset_ns = 30_000_000;
    c.exposure_ms = 20.0;
    let (dir, rec, sim) = recorded(&c, &SceneSpec::sequence("wrist", PathKind::Orbit, 40, 11), "wrist");
    let checks = check(&[rec], &ShardSettings::default(), &dir.path().join("work"), &OffsetSearch::default()).unwrap();
    let frames = &checks[0].frames;
    assert!(frames.len() >= 39, "every frame with a pose: {}", frames.len());
    let index_of =
        |stamp_ns: u64| (0..40u32).find(|&i| sim.camera_stamp_ns(sim.frame_stamp_ns(i)) == stamp_ns).unwrap();
    let truth_blur = |i: u32| {
        let t = sim.truth(i);
        let (a, b) = (sim.world_from_camera_at(t.stamp_ns, -0.01), sim.world_from_camera_at(t.stamp_ns, 0.01));
        let k = &t.intrinsics;
        let mut d: Vec<f64> = Vec::new();
        for (x, z) in t.frame.world_xyz.iter().zip(&t.frame.depth_m).step_by(97) {
            if !z.is_finite() {
                continue;
            }
            let (Some(p), Some(q)) =
                (k.project(a.inverse().transform_point(*x)), k.project(b.inverse().transform_point(*x)))
            else {
                continue;
            };
            d.push(((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt());
        }
        d.sort_by(f64::total_cmp);
        d[d.len() / 2]
    };
    let mut worst: f64 = 0.0;
    let mut without = 0;
    for f in frames {
        let i = index_of(f.stamp_ns);
        // At the path's ends the transforms may not reach ±5 ms around the instant.
        let Some(speed) = f.image_speed_px_per_ms else {
            without += 1;
            continue;
        };
        let blur = speed * 20.0;
        let truth = truth_blur(i);
        let t = sim.truth(i);
        let coverage = t.frame.depth_m.iter().filter(|z| z.is_finite()).count() as f64 / t.frame.depth_m.len() as f64;
        assert!(
            (f.depth_coverage - coverage).abs() < 0.01,
            "frame {i}: coverage {} against {coverage}",
            f.depth_coverage
        );
        worst = worst.max((blur - truth).abs() / truth.max(0.5));
        assert!((blur - truth).abs() <= 0.15 * truth.max(0.5), "frame {i}: blur {blur:.2} px against {truth:.2} px");
    }
    assert!(without <= 2, "{without} frames without an image speed");
    let fastest = frames.iter().filter_map(|f| f.image_speed_px_per_ms).fold(0.0, f64::max) * 20.0;
    println!("20 ms exposure: blur up to {fastest:.2} px, each frame within {:.1} % of the truth", 100.0 * worst);
    let text = donkit_preprocess::doctor::report::summary(&checks, Some(20.0));
    assert!(text.contains("motion blur up to") && text.contains("depth coverage"), "{text}");
    let doc = donkit_preprocess::doctor::report::to_json(&checks, Some(20.0));
    let blurs: Vec<f64> =
        doc["scenes"][0]["frames"].as_array().unwrap().iter().filter_map(|f| f["motion_blur_px"].as_f64()).collect();
    assert!(blurs.len() + 2 >= frames.len() && blurs.iter().all(|&b| b > 0.0), "{doc}");
}

#[test]
fn shard_refuses_a_broken_hand_eye_calibration() {
    use donkit_preprocess::error::PreprocessError;
    let mut c = donkit_tests::cells::qvga();
    c.wrist.rate_hz = 10.0;
    c.hand_eye_error = Some(donkit_sim::cell::hand_eye_error(2.0, 0.5));
    let (dir, rec, _) = recorded(&c, &SceneSpec::sequence("wrist", PathKind::Orbit, 90, 11), "wrist");
    let mut s = table_settings(20);
    s.tables.geometric_pairs = 20;
    let go = |s: &ShardSettings, out: &std::path::Path| shard(&rec, s, out);
    let refused = dir.path().join("refused");
    let err = go(&s, &refused).unwrap_err();
    let text = err.to_string();
    println!("{text}");
    let PreprocessError::GeometryCheckHandEye(r) = &err else { panic!("{err:?}") };
    assert_eq!(r.scene, "wrist");
    assert!((r.mm - 2.0).abs() <= 0.6 && (r.deg - 0.5).abs() <= 0.1 && r.error_px > 1.0, "{err:?}");
    for part in ["scene `wrist`", "wrist.mcap", "--max-hand-eye-error-px", "--no-geometry-check"] {
        assert!(text.contains(part), "`{part}` in: {text}");
    }
    assert!(!refused.join("manifest.json").exists(), "nothing written");
    // Accepted above a raised limit, with the error recorded.
    s.check.max_hand_eye_error_px = 1000.0;
    let m = go(&s, &dir.path().join("accepted")).unwrap();
    let g = m.scenes[0].geometry_check.clone().unwrap();
    assert!(g.hand_eye_error_px.unwrap() > 1.0 && g.hand_eye_mm.unwrap()[0] > 1.4, "{g:?}");
}

#[test]
fn offsets_on_the_demos_own_wrist_scene_are_measured() {
    // `donkit-demo`'s cell and its first wrist scene (640×480 at 5 Hz, 40
    // frames of the orbit); the full sweep over every wrist scene and
    // offset is `cargo bench -p donkit-tests --bench doctor_demo`.
    let spec = donkit_sim::cell::default_scenes(8, 40, 12).into_iter().find(|s| s.id.as_str() == "wrist-00").unwrap();
    for offset_ms in [-60i64, 0, 60] {
        let mut c = donkit_sim::cell::CellSettings::default();
        c.wrist.rate_hz = 5.0;
        c.clock_offset_ns = offset_ms * 1_000_000;
        let (dir, rec, _) = recorded(&c, &spec, "wrist-00");
        let checks =
            check(&[rec], &ShardSettings::default(), &dir.path().join("work"), &OffsetSearch::default()).unwrap();
        let e = checks[0].time_offset.as_ref().unwrap();
        println!("demo wrist-00, injected {offset_ms:+} ms: measured {:+.2} ± {:.2} ms", e.offset_ms, e.sigma_ms);
        let tol = if offset_ms == 0 { 1.0 } else { 2.0 };
        assert!((e.offset_ms - offset_ms as f64).abs() <= tol, "injected {offset_ms} ms, measured {e:?}");
    }
}
