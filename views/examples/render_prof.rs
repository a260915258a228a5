//! Profile aid: render 40 jittered views at 640x480 as the pipeline does.

use donkit_views::aug::{sample_pair, AugSettings};
use donkit_views::render::render_view_reference;
use donkit_views::rng::PairRng;
fn main() {
    let img: Vec<u8> = (0..640u64 * 480 * 3).map(|i| ((i * 7919) % 251) as u8).collect();
    let t = std::time::Instant::now();
    for i in 0..40 {
        let mut r = PairRng::new(1, "x", &[0; 32], i);
        let p = sample_pair(&mut r, &AugSettings::default(), 640, 480, 2048, 3);
        std::hint::black_box(render_view_reference(640, 480, &img, &p.view1.jitter, &p.geom1));
    }
    println!("{:.2} ms per view", t.elapsed().as_secs_f64() * 1e3 / 40.0);
}
