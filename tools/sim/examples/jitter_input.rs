//! Write the colour-jitter fixture input: a 96x72 rendered frame as PNG.

fn main() {
    let mut s = donkit_sim::cell::CellSettings::default();
    s.wrist.intrinsics = donkit_schemas::calib::Intrinsics::new(96, 72, 92.0, 92.0, 47.5, 35.5);
    let sim = donkit_sim::cell::SimScene::new(
        &s,
        &donkit_sim::cell::SceneSpec::sequence("j", donkit_sim::motion::PathKind::Orbit, 10, 3),
    );
    let f = sim.truth(2).frame;
    let out = std::env::args().nth(1).unwrap_or_else(|| "tests/fixtures/jitter_input.png".into());
    std::fs::write(out, donkit_sim::cell::encode_png_rgb8(f.width, f.height, &f.rgb)).unwrap();
}
