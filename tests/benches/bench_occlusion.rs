//! The occlusion check of the geometric tables against the simulator's
//! exact visibility, on the demo's camera (640×480 at 5 Hz, 40-frame orbit
//! scenes), on exact and on noisy depth (σ = 0.004 · Z², as a D435-class
//! sensor), for the default tolerance and any others given: leaks (kept
//! object pixels that B does not see) as a share of the kept ones, recall
//! of the visible ones, and the error of the kept ones.
//!
//! With `--dataset DIR` (the demo's `out/demo/dataset`), it scores that
//! dataset's own match tables of the first N wrist scenes instead, with the
//! exact visibility and with the coarser criterion the table tests used
//! before (the depth at B's rounded pixel more than 1 cm off the point).
//!
//! `cargo bench -p donkit-tests --bench bench_occlusion -- [--scenes N] [--stride S] [--tol T0_M,K_PER_M]... [--dataset DIR]`

use donkit_format::settings::Tolerance;
use donkit_sim::cell::{default_scenes, CellSettings, SimScene};
use donkit_tests::occlusion::{measure, pairs, Figures};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).filter(|a| a != "--bench").collect();
    let (mut scenes, mut stride, mut tols) = (3usize, 4u32, vec![Tolerance::default()]);
    let mut dataset: Option<std::path::PathBuf> = None;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        let mut val = || it.next().unwrap_or_else(|| panic!("{a} needs a value")).clone();
        match a.as_str() {
            "--scenes" => scenes = val().parse().expect("--scenes N"),
            "--stride" => stride = val().parse().expect("--stride S"),
            "--tol" => {
                let v = val();
                let (t0, k) = v.split_once(',').expect("--tol T0_M,K_PER_M");
                tols.push(Tolerance { t0_m: t0.parse().expect("t0"), k_per_m: k.parse().expect("k") });
            }
            "--dataset" => dataset = Some(val().into()),
            other => panic!("unknown argument {other}"),
        }
    }
    let specs: Vec<_> =
        default_scenes(8, 40, 1).into_iter().filter(|s| s.id.as_str().starts_with("wrist-")).take(scenes).collect();
    if let Some(dir) = dataset {
        score_tables(&dir, &specs);
        return;
    }
    for noise in [0.0, 0.004] {
        let mut cell = CellSettings::default();
        cell.wrist.rate_hz = 5.0;
        cell.depth_noise_per_m = noise;
        for tol in &tols {
            let mut all = Figures::default();
            for spec in &specs {
                let sim = SimScene::new(&cell, spec);
                // Frames 0.4 s to 7.8 s apart, every ninth pair: the baselines of the tables' pairs.
                let ps: Vec<_> = pairs(40, 2, 39).into_iter().step_by(9).collect();
                all.add(&measure(&sim, &ps, stride, tol));
            }
            println!("depth noise {noise} Z² m, tolerance {} m + {} Z² m: {}", tol.t0_m, tol.k_per_m, all.line());
        }
    }
}

/// Score the match tables of `dir` for `specs` (the demo's cell: 5 Hz, exact depth).
fn score_tables(dir: &std::path::Path, specs: &[donkit_sim::cell::SceneSpec]) {
    use donkit_tests::truth::{score_row, tables, Score};
    let mut cell = CellSettings::default();
    cell.wrist.rate_hz = 5.0;
    let (mut sc, mut coarse) = (Score::default(), 0usize);
    for spec in specs {
        let sim = SimScene::new(&cell, spec);
        let t = tables(&dir.join(format!("matches/{}.npz", spec.id.as_str())));
        let (fa, fb, uva, uvb) = (t["frame_a"].to_f64(), t["frame_b"].to_f64(), t["uv_a"].to_f64(), t["uv_b"].to_f64());
        let k = t["uv_a"].shape[1];
        let truths: Vec<_> = (0..spec.frames).map(|i| sim.truth(i)).collect();
        for p in 0..fa.len() {
            let row = p * 2 * k..(p + 1) * 2 * k;
            score_row(&sim, fa[p] as u32, fb[p] as u32, &uva[row.clone()], &uvb[row.clone()], &mut sc, true);
            let (ta, tb) = (&truths[fa[p] as usize], &truths[fb[p] as usize]);
            let w = ta.frame.width as usize;
            for (a, b) in uva[row.clone()].chunks(2).zip(uvb[row].chunks(2)) {
                if b[0].is_nan() {
                    continue;
                }
                let pw = ta.frame.world_xyz[a[1] as usize * w + a[0] as usize];
                let pb = tb.world_from_camera.inverse().transform_point(pw);
                let [ub, vb] = tb.intrinsics.project(pb).unwrap();
                let j = (vb.round() as usize).min(tb.frame.height as usize - 1) * w + (ub.round() as usize).min(w - 1);
                coarse += usize::from((tb.frame.depth_m[j] - pb[2]).abs() > 0.01);
            }
        }
    }
    println!(
        "{}: {} keypoints of {} scenes; exact visibility: leaks {} = {:.3} %, median {:.3} px, p99 {:.3} px, off objects {}; 1-cm depth criterion: {} = {:.3} %",
        dir.display(),
        sc.n,
        specs.len(),
        sc.leaks,
        sc.leaks as f64 / sc.n as f64 * 100.0,
        sc.q(0.5),
        sc.q(0.99),
        sc.off_object,
        coarse,
        coarse as f64 / sc.n as f64 * 100.0
    );
}
