//! Geometric correspondences against the simulator's exact ground truth:
//! depth as the camera delivers it (16UC1 millimetres), exact poses and K;
//! matches must agree with the true correspondence (median ≤ 0.25 px,
//! 99th percentile ≤ 1 px) and occluded points must not leak (< 0.5 %).

use donkit_preprocess::geometric::{b_from_a, project, Depth, Projection, Tolerance, View};
use donkit_schemas::calib::Intrinsics;
use donkit_sim::cell::{CellSettings, SceneSpec, SimScene};
use donkit_sim::motion::PathKind;

fn depth_mm(t: &donkit_sim::cell::FrameTruth) -> Depth {
    Depth::millimetres(t.frame.width, t.frame.height, t.frame.depth_mm())
}

struct Stats {
    visible: usize,
    median: f64,
    p99: f64,
    leak: f64,
    hidden: usize,
}

/// Project every second pixel of A with `a`/`b`/`rel` and score against the
/// exact truth of frames `ta`, `tb`.
fn score(
    ta: &donkit_sim::cell::FrameTruth,
    tb: &donkit_sim::cell::FrameTruth,
    a: &View<'_>,
    b: &View<'_>,
    rel: &donkit_schemas::geom::Pose,
) -> Stats {
    let (w, h) = (ta.frame.width as usize, ta.frame.height as usize);
    let b_from_world = tb.world_from_camera.inverse();
    let tol = Tolerance::default();
    let (mut errs, mut visible, mut leaks, mut hidden) = (Vec::new(), 0usize, 0usize, 0usize);
    for v in (2..h - 2).step_by(2) {
        for u in (2..w - 2).step_by(2) {
            let p = ta.frame.world_xyz[v * w + u];
            if p[0].is_nan() {
                continue;
            }
            let pb = b_from_world.transform_point(p);
            let Some([ub, vb]) = tb.intrinsics.project(pb) else { continue };
            if !((0.0..=(w - 1) as f64).contains(&ub) && (0.0..=(h - 1) as f64).contains(&vb)) {
                continue;
            }
            let j = (vb.round() as usize) * w + ub.round() as usize;
            let seen = (tb.frame.depth_m[j] - pb[2]).abs() < 0.01;
            hidden += usize::from(!seen);
            if let Projection::Visible { u: mu, v: mv, .. } = project(a, b, rel, u as u32, v as u32, &tol) {
                visible += 1;
                if seen {
                    errs.push(((mu - ub).powi(2) + (mv - vb).powi(2)).sqrt());
                } else {
                    leaks += 1;
                }
            }
        }
    }
    errs.sort_by(f64::total_cmp);
    let q = |f: f64| if errs.is_empty() { f64::INFINITY } else { errs[((errs.len() - 1) as f64 * f) as usize] };
    Stats { visible, median: q(0.5), p99: q(0.99), leak: leaks as f64 / visible.max(1) as f64, hidden }
}

fn frames() -> (donkit_sim::cell::FrameTruth, donkit_sim::cell::FrameTruth) {
    let mut s = CellSettings::default();
    s.wrist.intrinsics = Intrinsics::new(320, 240, 307.0, 308.0, 161.2, 119.1);
    s.wrist.rate_hz = 2.0;
    let sim = SimScene::new(&s, &SceneSpec::sequence("g", PathKind::Orbit, 12, 21));
    (sim.truth(2), sim.truth(6))
}

fn passes(s: &Stats) -> bool {
    s.visible > 3000 && s.median <= 0.25 && s.p99 <= 1.0 && s.leak < 0.005
}

/// The pitfalls of the original public implementation each fail the checks.
#[test]
fn a_hard_coded_k_a_wrong_depth_unit_or_a_wrong_direction_fails() {
    let (ta, tb) = frames();
    let (da, db) = (depth_mm(&ta), depth_mm(&tb));
    let a = View { k: &ta.intrinsics, world_from_camera: ta.world_from_camera, depth: &da };
    let b = View { k: &tb.intrinsics, world_from_camera: tb.world_from_camera, depth: &db };
    assert!(passes(&score(&ta, &tb, &a, &b, &b_from_a(&a, &b))));
    // A hard-coded K (the PrimeSense default) instead of the calibration.
    let hard = Intrinsics::new(320, 240, 525.0 / 2.0, 525.0 / 2.0, 159.5, 119.5);
    let (ah, bh) = (View { k: &hard, ..a.clone() }, View { k: &hard, ..b.clone() });
    let s = score(&ta, &tb, &ah, &bh, &b_from_a(&ah, &bh));
    assert!(!passes(&s), "hard-coded K: median {}", s.median);
    // Millimetres read as metres in one image.
    let db_wrong = Depth::metres(db.width, db.height, db.to_metres().iter().map(|z| z * 1000.0).collect());
    let bw = View { depth: &db_wrong, ..b.clone() };
    let s = score(&ta, &tb, &a, &bw, &b_from_a(&a, &bw));
    assert!(!passes(&s), "wrong unit: {} visible", s.visible);
    // The transform applied in the wrong direction.
    let s = score(&ta, &tb, &a, &b, &b_from_a(&a, &b).inverse());
    assert!(!passes(&s), "wrong direction: median {}", s.median);
}

#[test]
fn matches_agree_with_exact_ground_truth_and_occlusion_does_not_leak() {
    let (ta, tb) = frames();
    let (da, db) = (depth_mm(&ta), depth_mm(&tb));
    let a = View { k: &ta.intrinsics, world_from_camera: ta.world_from_camera, depth: &da };
    let b = View { k: &tb.intrinsics, world_from_camera: tb.world_from_camera, depth: &db };
    let s = score(&ta, &tb, &a, &b, &b_from_a(&a, &b));
    eprintln!(
        "{} visible, median {:.3} px, p99 {:.3} px, leak {:.3} %, {} truly hidden",
        s.visible,
        s.median,
        s.p99,
        s.leak * 100.0,
        s.hidden
    );
    assert!(s.visible > 3000 && s.hidden > 50, "the pair has overlap and occlusions");
    assert!(s.median <= 0.25 && s.p99 <= 1.0);
    assert!(s.leak < 0.005);
}
