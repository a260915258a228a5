//! Geometric correspondences against the simulator's exact ground truth:
//! depth as the camera delivers it (16UC1 millimetres), exact poses and K;
//! matches must agree with the true correspondence (median ≤ 0.25 px,
//! 99th percentile ≤ 1 px) and occluded points must not leak (< 0.5 %).

use donkit_preprocess::geometric::{b_from_a, project, Depth, Projection, Tolerance, View};
use donkit_schemas::calib::Intrinsics;
use donkit_sim::cell::{CellSettings, SceneSpec, SimScene};
use donkit_sim::motion::PathKind;

fn depth_mm(t: &donkit_sim::cell::FrameTruth) -> Depth {
    let mm = t.frame.depth_mm();
    Depth {
        width: t.frame.width,
        height: t.frame.height,
        z_m: mm.iter().map(|&d| if d == 0 { f32::NAN } else { f32::from(d) / 1000.0 }).collect(),
    }
}

#[test]
fn matches_agree_with_exact_ground_truth_and_occlusion_does_not_leak() {
    let mut s = CellSettings::default();
    s.wrist.intrinsics = Intrinsics::new(320, 240, 307.0, 308.0, 161.2, 119.1);
    s.wrist.rate_hz = 2.0;
    let sim = SimScene::new(&s, &SceneSpec::sequence("g", PathKind::Orbit, 12, 21));
    let (ta, tb) = (sim.truth(2), sim.truth(6));
    let (da, db) = (depth_mm(&ta), depth_mm(&tb));
    let a = View { k: &ta.intrinsics, world_from_camera: ta.world_from_camera, depth: &da };
    let b = View { k: &tb.intrinsics, world_from_camera: tb.world_from_camera, depth: &db };
    let rel = b_from_a(&a, &b);
    let b_from_world = tb.world_from_camera.inverse();
    let tol = Tolerance::default();
    let (mut errs, mut visible, mut leaks, mut truly_hidden) = (Vec::new(), 0usize, 0usize, 0usize);
    for v in (2..238).step_by(2) {
        for u in (2..318).step_by(2) {
            let i = (v * 320 + u) as usize;
            let p = ta.frame.world_xyz[i];
            if p[0].is_nan() {
                continue;
            }
            // The exact projection of A's surface point into B, and whether B
            // really sees that point there (B's exact surface at the nearest pixel).
            let pb = b_from_world.transform_point(p);
            let Some([ub, vb]) = tb.intrinsics.project(pb) else { continue };
            if !((0.0..=319.0).contains(&ub) && (0.0..=239.0).contains(&vb)) {
                continue;
            }
            let j = (vb.round() as usize) * 320 + ub.round() as usize;
            let seen = (tb.frame.depth_m[j] - pb[2]).abs() < 0.01;
            if !seen {
                truly_hidden += 1;
            }
            if let Projection::Visible { u: mu, v: mv, .. } = project(&a, &b, &rel, u, v, &tol) {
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
    let q = |f: f64| errs[((errs.len() - 1) as f64 * f) as usize];
    let leak = leaks as f64 / visible.max(1) as f64;
    eprintln!(
        "{visible} visible, median {:.3} px, p99 {:.3} px, {leaks} leaks ({:.3} %), {truly_hidden} truly hidden",
        q(0.5),
        q(0.99),
        leak * 100.0
    );
    assert!(visible > 3000 && truly_hidden > 50, "the pair has overlap and occlusions");
    assert!(q(0.5) <= 0.25 && q(0.99) <= 1.0);
    assert!(leak < 0.005);
}
