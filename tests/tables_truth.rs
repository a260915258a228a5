//! The geometric tables `preprocess shard` writes, against the simulated
//! cell's exact ground truth: match tables agree with the true
//! correspondence (median ≤ 0.25 px, 99th percentile ≤ 1 px), occluded
//! points do not leak (≤ 0.1 % of kept keypoints hidden in B by the exact
//! ray cast, on exact and on noisy depth), keypoints lie on objects (≥ 99 %), the
//! fixed-base mode keeps A's keypoints and masks what B does not see, and
//! the camera poses resolved through the transform tree agree with the true
//! ones.

use donkit_preprocess::dataset::{run, scan_all, RunOptions};
use donkit_preprocess::settings::{Pairs, ShardSettings};
use donkit_schemas::geom::Pose;
use donkit_schemas::meta::{InvarianceAxis, SceneRole};
use donkit_sim::cell::{SceneSpec, SimScene};
use donkit_sim::mcap_out::{write_scene, McapOptions};
use donkit_sim::motion::PathKind;
use donkit_tests::truth::{score_row, tables, Score};

fn specs() -> Vec<SceneSpec> {
    let mut inv = SceneSpec::sequence("inv-twist", PathKind::Twist, 8, 5);
    inv.role = SceneRole::Invariance(InvarianceAxis::Twist);
    vec![SceneSpec::sequence("orbit", PathKind::Orbit, 12, 21), inv]
}

fn settings() -> ShardSettings {
    let mut s = ShardSettings {
        seed: 3,
        pairs: Pairs::Fixed(1),
        correspondences: 64,
        samples_per_shard: 64,
        ..ShardSettings::default()
    };
    s.tables.match_pairs = 80;
    s.tables.geometric_pairs = 30;
    s.tables.geometric_correspondences = 500;
    s.tables.fixed_base_keypoints = 300;
    s
}

#[test]
fn match_tables_and_geometric_pairs_agree_with_the_exact_truth() {
    let dir = tempfile::tempdir().unwrap();
    let (rec, out) = (dir.path().join("rec"), dir.path().join("out"));
    std::fs::create_dir_all(&rec).unwrap();
    let c = donkit_tests::cells::moving(donkit_tests::cells::qvga());
    let sims: Vec<SimScene> = specs().iter().map(|s| SimScene::new(&c, s)).collect();
    for sim in &sims {
        write_scene(sim, &rec.join(format!("{}.mcap", sim.spec.id)), McapOptions::default()).unwrap();
    }
    let s = settings();
    let m = run(&RunOptions { inputs: vec![rec.clone()], output: out.clone(), settings: s.clone(), progress: false })
        .unwrap();

    // Random pairs on the orbit.
    let orbit = &sims[0];
    let t = tables(&out.join("matches/orbit.npz"));
    let (fa, fb, uva, uvb) = (t["frame_a"].to_f64(), t["frame_b"].to_f64(), t["uv_a"].to_f64(), t["uv_b"].to_f64());
    assert_eq!(t["uv_a"].shape, [80, 200, 2]);
    assert_eq!(t["valid"].shape, [80, 200]);
    assert_eq!(t["motion"].shape, [80, 3]);
    let mut sc = Score { errs: Vec::new(), leaks: 0, off_object: 0, n: 0 };
    for p in 0..80 {
        assert_ne!(fa[p], fb[p]);
        score_row(
            orbit,
            fa[p] as u32,
            fb[p] as u32,
            &uva[p * 400..p * 400 + 400],
            &uvb[p * 400..p * 400 + 400],
            &mut sc,
            true,
        );
    }
    let (med, p99) = (sc.q(0.5), sc.q(0.99));
    let (leak, off) = (sc.leaks as f64 / sc.n as f64, sc.off_object as f64 / sc.n as f64);
    eprintln!(
        "matches: {} keypoints, median {med:.3} px, p99 {p99:.3} px, leak {:.3} %, off objects {:.3} %",
        sc.n,
        leak * 100.0,
        off * 100.0
    );
    assert_eq!(sc.n, 80 * 200);
    assert!(med <= 0.25 && p99 <= 1.0, "median {med}, p99 {p99}");
    assert!(leak <= 0.001, "leak {leak}");
    assert!(off <= 0.01, "keypoints off objects: {off}");
    // Motion: twist/tilt from the true poses, zoom ≈ the depth ratio.
    let motion = t["motion"].to_f64();
    let (za, zb) = (t["z_a"].to_f64(), t["z_b"].to_f64());
    for p in 0..80 {
        let (pa, pb) = (orbit.truth(fa[p] as u32).world_from_camera, orbit.truth(fb[p] as u32).world_from_camera);
        let (tw, ti) = donkit_preprocess::tables::twist_tilt_deg(&pa, &pb);
        assert!((motion[p * 3] - tw).abs() < 0.05 && (motion[p * 3 + 1] - ti).abs() < 0.05);
        let mut r: Vec<f64> = (0..200).map(|k| za[p * 200 + k] / zb[p * 200 + k]).collect();
        r.sort_by(f64::total_cmp);
        assert!((motion[p * 3 + 2] - 0.5 * (r[99] + r[100])).abs() < 1e-5);
    }

    // Geometric training pairs: every stored correspondence is right.
    let g = tables(&out.join("geometric/orbit.npz"));
    let count = g["count"].to_f64();
    let (ga, gb, gua, gub) = (g["frame_a"].to_f64(), g["frame_b"].to_f64(), g["uv_a"].to_f64(), g["uv_b"].to_f64());
    assert_eq!(g["uv_a"].shape, [30, 500, 2]);
    let mut gs = Score { errs: Vec::new(), leaks: 0, off_object: 0, n: 0 };
    for p in 0..30 {
        let n = count[p] as usize;
        assert!(n > 0 && n <= 500);
        let row = p * 1000;
        assert!(gua[row + 2 * n..row + 1000].iter().all(|x| x.is_nan()), "NaN past count");
        score_row(orbit, ga[p] as u32, gb[p] as u32, &gua[row..row + 2 * n], &gub[row..row + 2 * n], &mut gs, false);
    }
    let (gm, g99) = (gs.q(0.5), gs.q(0.99));
    eprintln!("geometric: {} correspondences, median {gm:.3} px, p99 {g99:.3} px, leak {} ", gs.n, gs.leaks);
    assert!(gm <= 0.25 && g99 <= 1.0 && (gs.leaks as f64) < 0.005 * gs.n as f64);

    // Augmented geometric pairs: pair for pair the geometric ones, each
    // correspondence carried through its own view. Mapped back through
    // both views they are the geometric rows they come from, their truth
    // error is the un-augmented one, and none lies in fill.
    augmented_pairs_agree_with_the_geometric_ones(orbit, &out, &g);

    // Fixed base: the same A keypoints for every B, masked where not visible.
    let inv = &sims[1];
    let f = tables(&out.join("matches/inv-twist.npz"));
    assert_eq!(f["uv_a"].shape, [7, 300, 2], "A = frame 0, B = the 7 others");
    let (fa, fb, uva, uvb) = (f["frame_a"].to_f64(), f["frame_b"].to_f64(), f["uv_a"].to_f64(), f["uv_b"].to_f64());
    let valid = f["valid"].to_f64();
    assert!(fa.iter().all(|&a| a == 0.0));
    assert_eq!(fb, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]);
    let mut fs = Score { errs: Vec::new(), leaks: 0, off_object: 0, n: 0 };
    for p in 0..7 {
        assert_eq!(&uva[p * 600..p * 600 + 600], &uva[..600], "same keypoints in every row");
        for k in 0..300 {
            assert_eq!(valid[p * 300 + k] == 1.0, !uvb[p * 600 + 2 * k].is_nan());
        }
        score_row(inv, 0, fb[p] as u32, &uva[p * 600..p * 600 + 600], &uvb[p * 600..p * 600 + 600], &mut fs, true);
    }
    let vis = valid.iter().filter(|&&v| v == 1.0).count();
    eprintln!("fixed base: {vis} of {} visible, median {:.3} px, off objects {}", 7 * 300, fs.q(0.5), fs.off_object);
    assert!(vis > 7 * 300 / 2 && fs.q(0.5) <= 0.25 && fs.q(0.99) <= 1.0);
    assert!((fs.off_object as f64) <= 0.01 * fs.n as f64);

    // The manifest lists the tables and says what they hold.
    let e = m.scenes.iter().find(|e| e.id == "orbit").unwrap();
    let u = e.units.iter().find(|u| u.unit == "tables").unwrap();
    assert_eq!(u.matches.as_ref().unwrap().pairs, 80);
    assert!(u.support.as_ref().unwrap().floor.n[2] > 0.99, "the support plane is the bin floor");
    assert!(
        m.outputs.iter().any(|o| o.path == "matches/orbit.npz")
            && m.outputs.iter().any(|o| o.path == "geometric/orbit.npz")
            && m.outputs.iter().any(|o| o.path == "geometric_aug/orbit.npz")
    );
    let ga = u.geometric_aug.as_ref().unwrap();
    assert_eq!((ga.pairs, ga.kept + ga.dropped), (30, count.iter().sum::<f64>() as u64));
}

/// The augmented geometric pairs of the orbit against its geometric pairs
/// `g` and the exact truth.
fn augmented_pairs_agree_with_the_geometric_ones(
    orbit: &SimScene,
    out: &std::path::Path,
    g: &std::collections::BTreeMap<String, donkit_format::npy::Array>,
) {
    use donkit_format::tables::AugmentedGeometricTable;
    use donkit_views::aug::ViewGeometry;
    use donkit_views::geom;
    use donkit_views::render::ViewRenderer;
    let a = AugmentedGeometricTable::from_npz(&std::fs::read(out.join("geometric_aug/orbit.npz")).unwrap()).unwrap();
    let (count, gua, gub) = (g["count"].to_f64(), g["uv_a"].to_f64(), g["uv_b"].to_f64());
    assert_eq!((a.pairs(), a.correspondences), (30, 500));
    assert_eq!(a.frame_a, g["frame_a"].to_f64().iter().map(|&f| f as i32).collect::<Vec<_>>());
    let (w, h) = (320u32, 240u32);
    // Fill is what the renderer leaves black in a white frame (no jitter).
    let white = ViewRenderer::new(w, h, &vec![255u8; (w * h * 3) as usize]);
    let (mut worst_back, mut nearest_fill, mut applied) = (0.0f64, 0usize, 0usize);
    let (mut aug, mut geo) = (
        Score { errs: Vec::new(), leaks: 0, off_object: 0, n: 0 },
        Score { errs: Vec::new(), leaks: 0, off_object: 0, n: 0 },
    );
    let (mut kept, mut had) = (0usize, 0usize);
    for (p, pp) in a.params.iter().enumerate() {
        let views = [&pp.view1, &pp.view2];
        applied += views.iter().filter(|v| v.affine.applied || v.perspective.applied || v.crop.applied).count();
        let gs: Vec<ViewGeometry> = views.iter().map(|v| ViewGeometry::new(v, w, h).unwrap()).collect();
        for (k, gm) in gs.iter().enumerate() {
            let stored = &a.vfo[p * 18 + k * 9..p * 18 + k * 9 + 9];
            assert!(gm.view_from_orig_idx().iter().flatten().zip(stored).all(|(x, y)| (x - y).abs() < 1e-12));
        }
        let inv: Vec<geom::Mat3> = gs.iter().map(|gm| geom::inverse(&gm.view_from_orig_idx()).unwrap()).collect();
        let masks: Vec<Vec<u8>> = gs
            .iter()
            .zip(views)
            .map(|(gm, v)| {
                let mut m = Vec::new();
                let no_jitter = donkit_format::params::Jitter { applied: false, ..v.jitter.clone() };
                white.render_into(&no_jitter, gm, &mut m);
                m
            })
            .collect();
        let n = a.count[p] as usize;
        assert_eq!(pp.count, n);
        (kept, had) = (kept + n, had + count[p] as usize);
        let (mut ua, mut ub, mut ga, mut gb) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for j in 0..n {
            let c = &a.corr[(p * 500 + j) * 4..(p * 500 + j) * 4 + 4];
            let r = a.row[p * 500 + j] as usize;
            assert!(r < count[p] as usize);
            let o = p * 1000 + 2 * r;
            let back_a = geom::apply(&inv[0], [f64::from(c[0]), f64::from(c[1])]).unwrap();
            let back_b = geom::apply(&inv[1], [f64::from(c[2]), f64::from(c[3])]).unwrap();
            for (back, want) in [(back_a, &gua[o..o + 2]), (back_b, &gub[o..o + 2])] {
                worst_back = worst_back.max((back[0] - want[0]).abs().max((back[1] - want[1]).abs()));
            }
            // Each end lies among rendered pixels: some of its four bilinear
            // taps is not fill (its nearest pixel can be, by under half a
            // pixel, across the border of the valid region).
            for (k, (u, v)) in [(c[0], c[1]), (c[2], c[3])].into_iter().enumerate() {
                let [ow, oh] = gs[k].output;
                let is_fill = |x: u32, y: u32| masks[k][((y * ow + x) * 3) as usize] == 0;
                let (x0, y0) = (u.floor() as u32, v.floor() as u32);
                let (x1, y1) = ((x0 + 1).min(ow - 1), (y0 + 1).min(oh - 1));
                assert!(
                    [(x0, y0), (x1, y0), (x0, y1), (x1, y1)].iter().any(|&(x, y)| !is_fill(x, y)),
                    "pair {p} row {j}: ({u}, {v}) in view {} is surrounded by fill",
                    k + 1
                );
                let (x, y) = ((u.round() as u32).min(ow - 1), (v.round() as u32).min(oh - 1));
                nearest_fill += usize::from(is_fill(x, y));
            }
            ua.extend([back_a[0].round(), back_a[1].round()]);
            ub.extend(back_b);
            ga.extend_from_slice(&gua[o..o + 2]);
            gb.extend_from_slice(&gub[o..o + 2]);
        }
        score_row(orbit, a.frame_a[p] as u32, a.frame_b[p] as u32, &ua, &ub, &mut aug, false);
        score_row(orbit, a.frame_a[p] as u32, a.frame_b[p] as u32, &ga, &gb, &mut geo, false);
    }
    let (ma, mg) = (aug.q(0.5), geo.q(0.5));
    eprintln!(
        "augmented geometric: {kept} of {had} correspondences kept, {applied} of 60 views warped; back through the views within {worst_back:.1e} px; truth median {ma:.4} px (un-augmented {mg:.4}); nearest pixel in fill for {nearest_fill} ends"
    );
    assert!(worst_back < 1e-3, "{worst_back}");
    assert!((ma - mg).abs() <= 0.05, "median {ma} against {mg}");
    assert!(nearest_fill * 100 <= kept, "{nearest_fill} of {} ends next to fill", 2 * kept);
    assert!(kept * 5 > had && kept < had, "{kept} of {had}");
    assert!((15..=58).contains(&applied), "{applied} of 60 views warped");
}

#[test]
fn camera_poses_through_the_transform_tree_agree_with_the_truth() {
    let dir = tempfile::tempdir().unwrap();
    let c = donkit_tests::cells::moving(donkit_tests::cells::qvga());
    let sim = SimScene::new(&c, &specs()[0]);
    write_scene(&sim, &dir.path().join("orbit.mcap"), McapOptions::default()).unwrap();
    let (scanned, _) = scan_all(&[dir.path().to_owned()], &settings(), false).unwrap();
    let frames = &scanned[0].scan.frames;
    assert_eq!(frames.len(), 12);
    let mut worst = (0.0f64, 0.0f64);
    for (i, f) in frames.iter().enumerate() {
        let got = Pose::from_matrix(&f.world_from_camera.expect("resolved"));
        let truth = sim.truth(i as u32).world_from_camera;
        let dt = (0..3).map(|k| (got.translation[k] - truth.translation[k]).powi(2)).sum::<f64>().sqrt();
        let dr = (got.rotation.conjugate() * truth.rotation).angle_rad();
        worst = (worst.0.max(dt), worst.1.max(dr));
    }
    eprintln!("worst pose error: {:.2e} m, {:.2e} rad", worst.0, worst.1);
    assert!(worst.0 < 1e-4 && worst.1 < 1e-4, "{worst:?}");
}

/// The occlusion check itself against exact visibility, on object pixels
/// of the orbit scene over wide and narrow baselines, on exact depth and on
/// noisy depth (σ = 0.004 · Z², a D435-class sensor): at most 0.1 % of the
/// kept pixels are hidden in B, the check keeps most visible ones, and the
/// kept ones lie within median 0.25 px and p99 1 px of the truth on both.
#[test]
fn the_occlusion_check_leaks_at_most_a_tenth_of_a_percent_on_exact_and_noisy_depth() {
    use donkit_format::settings::Tolerance;
    use donkit_tests::occlusion::{measure, pairs};
    let spec = SceneSpec::sequence("orbit", PathKind::Orbit, 24, 21);
    for (noise, min_recall, max_median, max_p99) in [(0.0, 0.8, 0.25, 1.0), (0.004, 0.7, 0.25, 1.0)] {
        let mut c = donkit_tests::cells::moving(donkit_tests::cells::qvga());
        c.depth_noise_per_m = noise;
        let sim = SimScene::new(&c, &spec);
        let ps: Vec<_> = pairs(24, 1, 23).into_iter().step_by(5).collect();
        let f = measure(&sim, &ps, 2, &Tolerance::default());
        eprintln!("depth noise {noise} Z² m: {}", f.line());
        assert!(f.pairs > 40 && f.visible > 100_000, "{}", f.line());
        assert!(f.leak_fraction() <= 0.001, "{}", f.line());
        assert!(f.recall() >= min_recall, "{}", f.line());
        assert!(f.quantile(0.5) <= max_median && f.quantile(0.99) <= max_p99, "{}", f.line());
    }
}

/// The tables `preprocess` writes from noisy depth keep leaks at the same
/// standard.
#[test]
fn match_tables_from_noisy_depth_keep_leaks_under_a_tenth_of_a_percent() {
    let dir = tempfile::tempdir().unwrap();
    let (rec, out) = (dir.path().join("rec"), dir.path().join("out"));
    std::fs::create_dir_all(&rec).unwrap();
    let mut c = donkit_tests::cells::moving(donkit_tests::cells::qvga());
    c.depth_noise_per_m = 0.004;
    let sim = SimScene::new(&c, &SceneSpec::sequence("orbit", PathKind::Orbit, 16, 21));
    write_scene(&sim, &rec.join("orbit.mcap"), McapOptions::default()).unwrap();
    let mut s = settings();
    s.tables.geometric_pairs = 0;
    run(&RunOptions { inputs: vec![rec.clone()], output: out.clone(), settings: s, progress: false }).unwrap();
    let t = tables(&out.join("matches/orbit.npz"));
    let (fa, fb, uva, uvb) = (t["frame_a"].to_f64(), t["frame_b"].to_f64(), t["uv_a"].to_f64(), t["uv_b"].to_f64());
    let mut sc = Score::default();
    for p in 0..fa.len() {
        let row = p * 400..p * 400 + 400;
        score_row(&sim, fa[p] as u32, fb[p] as u32, &uva[row.clone()], &uvb[row], &mut sc, true);
    }
    let leak = sc.leaks as f64 / sc.n as f64;
    eprintln!(
        "noisy matches: {} keypoints, median {:.3} px, p99 {:.3} px, leak {:.3} %",
        sc.n,
        sc.q(0.5),
        sc.q(0.99),
        leak * 100.0
    );
    assert_eq!(sc.n, 80 * 200);
    assert!(leak <= 0.001, "leak {leak}");
    assert!(sc.q(0.5) <= 0.25 && sc.q(0.99) <= 1.0, "median {}, p99 {}", sc.q(0.5), sc.q(0.99));
}
