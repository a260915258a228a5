//! Write one 1280x720 rendered frame as raw rgb (profiling aid).

fn main() {
    let mut s = donkit_sim::cell::CellSettings::default();
    s.wrist.intrinsics = donkit_schemas::calib::Intrinsics::new(1280, 720, 1229.0, 1229.0, 640.0, 360.0);
    let sim = donkit_sim::cell::SimScene::new(
        &s,
        &donkit_sim::cell::SceneSpec::sequence("t", donkit_sim::motion::PathKind::Orbit, 10, 1),
    );
    std::fs::write("/tmp/frame720.rgb", &sim.truth(3).frame.rgb).unwrap();
}
