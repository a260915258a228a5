//! Time one 640x480 render (a quick profile aid).

fn main() {
    let s = donkit_sim::cell::CellSettings::default();
    let sim = donkit_sim::cell::SimScene::new(
        &s,
        &donkit_sim::cell::SceneSpec::sequence("t", donkit_sim::motion::PathKind::Orbit, 10, 1),
    );
    let t = std::time::Instant::now();
    for i in 0..10 {
        let _ = sim.truth(i);
    }
    println!("{:.1} ms per frame", t.elapsed().as_secs_f64() * 100.0);
}
