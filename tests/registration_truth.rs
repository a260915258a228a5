//! Depth registration (`preprocess::register`) against the simulated cell's
//! exact truth: a RealSense-like wrist rig whose depth sensor is a camera of
//! its own (a wider lens at a lower resolution, about 15 mm beside the
//! colour camera and slightly rotated, as on a D435) sees the heap; its
//! depth, registered into the colour camera, is held to the colour camera's
//! exact depth. Figures: the median |z − z_true| over colour pixels where
//! both exist, holes beyond those the truth's occlusion shadow explains
//! (colour pixels whose surface the depth camera cannot see), and pixels
//! more than 2 cm off (issue 33's target, ≤ 0.5 %, is for the D435-like
//! camera of `tests/realsense_registration.rs`; this rig's depth pixels are
//! twice as coarse).

use donkit_preprocess::geometric::Depth;
use donkit_preprocess::register::{register, Registration};
use donkit_schemas::calib::{Distortion, Intrinsics};
use donkit_schemas::geom::{Pose, Quat};
use donkit_sim::cell::{FrameTruth, SceneSpec, SimScene};
use donkit_sim::motion::PathKind;
use donkit_sim::render::render;
use donkit_tests::truth::visible_exactly;

/// (median |dz| m, holes beyond the shadow, shadow pixels, pixels > 2 cm off, pixels compared).
fn figures(distorted: bool, frames: u32) -> (f64, usize, usize, usize, usize) {
    let mut cell = donkit_tests::cells::moving(donkit_tests::cells::qvga());
    if distorted {
        cell.wrist.intrinsics =
            cell.wrist.intrinsics.with_distortion(Distortion::PlumbBob([-0.11, 0.07, 8e-4, -6e-4, -0.02]));
    }
    let sim = SimScene::new(&cell, &SceneSpec::sequence("reg", PathKind::Orbit, frames, 3));
    // The depth camera: 212x120 with a 90° lens (a quarter of the D435's
    // 848x480 depth stream), 14.7 mm along x and 0.6° off the colour camera.
    let mut depth_k = Intrinsics::new(212, 120, 106.0, 106.0, 105.7, 59.8);
    if distorted {
        depth_k = depth_k.with_distortion(Distortion::PlumbBob([0.02, -0.01, 0.0, 0.0, 0.0]));
    }
    let color_from_depth =
        Pose { rotation: Quat::from_axis_angle([0.3, 1.0, -0.2], 0.0105), translation: [0.0147, 0.0001, 0.0003] };
    let rig = Registration { depth: depth_k.clone(), color: cell.wrist.intrinsics.clone(), color_from_depth };
    let (mut errs, mut holes, mut shadow, mut far, mut n) = (Vec::new(), 0, 0, 0, 0);
    for i in 0..frames {
        let t = sim.truth(i);
        let world_from_depth = t.world_from_camera * color_from_depth;
        let d = render(&sim.scene, &depth_k, &world_from_depth);
        let reg = register(&Depth::millimetres(d.width, d.height, d.depth_mm()), &rig);
        let depth_cam = FrameTruth {
            stamp_ns: t.stamp_ns,
            world_from_camera: world_from_depth,
            intrinsics: depth_k.clone(),
            config: None,
            frame: d,
        };
        let w = t.frame.width as usize;
        for (k, &tz) in t.frame.depth_m.iter().enumerate() {
            if !tz.is_finite() {
                continue;
            }
            let seen = visible_exactly(&sim, &depth_cam, t.frame.world_xyz[k]);
            let (u, v) = ((k % w) as u32, (k / w) as u32);
            match reg.at(u, v) {
                Some(z) => {
                    n += 1;
                    errs.push((z - tz).abs());
                    if (z - tz).abs() > 0.02 {
                        far += 1;
                    }
                }
                None if seen => holes += 1,
                None => shadow += 1,
            }
        }
    }
    errs.sort_by(f64::total_cmp);
    (errs[errs.len() / 2], holes, shadow, far, n)
}

#[test]
fn registered_depth_matches_the_colour_cameras_truth() {
    for distorted in [false, true] {
        let (median, holes, shadow, far, n) = figures(distorted, 3);
        let (hole_pct, far_pct) = (100.0 * holes as f64 / n as f64, 100.0 * far as f64 / n as f64);
        println!(
            "distorted {distorted}: {n} colour pixels with depth, median |z - z_true| {:.2} mm, {holes} holes \
             beyond the {shadow} of the occlusion shadow ({hole_pct:.3} %), {far} more than 2 cm off ({far_pct:.3} %)",
            median * 1e3
        );
        // Guards a little above the figures measured (0.29 mm, 0.47 %
        // holes, 0.89 % more than 2 cm off; with square footprints at every
        // edge, 0.60 % and 1.2 %). The pixels more than 2 cm off lie along
        // the silhouettes, where a depth pixel (2.9 colour pixels wide here,
        // against 1.45 on the D435-like camera of
        // tests/realsense_registration.rs, whose target is 0.5 %) cannot say
        // which surface a colour pixel sees.
        assert!(median <= 0.0005, "distorted {distorted}: median {median} m");
        assert!(hole_pct <= 0.7, "distorted {distorted}: {holes} holes beyond the shadow of {n}");
        assert!(far_pct <= 1.1, "distorted {distorted}: {far} of {n} more than 2 cm off");
    }
}
