//! Ray-cast colour, depth and exact per-pixel ground truth.
//!
//! Pixel (u, v) is sampled by the ray through its centre in the idx
//! convention: direction `R·[(u − cx)/fx, (v − cy)/fy, 1]` from the camera
//! centre, so the ray parameter of a hit is its depth Z along the optical axis.

use crate::scene::{Scene, ID_NONE};
use donkit_schemas::calib::Intrinsics;
use donkit_schemas::geom::Pose;
use rayon::prelude::*;

/// Depth in metres as `16UC1` millimetres (rounded; 0 = no return; > 65.535 m clamps to none).
#[must_use]
pub fn depth_mm(depth_m: &[f64]) -> Vec<u16> {
    depth_m
        .iter()
        .map(|&z| if z.is_finite() && z > 0.0 && z < 65.5 { (z * 1000.0).round() as u16 } else { 0 })
        .collect()
}

/// One rendered frame with its exact ground truth.
#[derive(Debug, Clone)]
pub struct RenderedFrame {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Packed rgb8, row-major.
    pub rgb: Vec<u8>,
    /// Exact Z along the optical axis, metres; NaN where the ray hits nothing.
    pub depth_m: Vec<f64>,
    /// Exact world point seen by each pixel centre; NaN where nothing is hit.
    pub world_xyz: Vec<[f64; 3]>,
    /// Solid id per pixel ([`ID_NONE`] where nothing is hit).
    pub object_id: Vec<u16>,
}

impl RenderedFrame {
    /// Depth as `16UC1` millimetres (rounded; 0 = no return; > 65.535 m clamps to none).
    #[must_use]
    pub fn depth_mm(&self) -> Vec<u16> {
        depth_mm(&self.depth_m)
    }
    /// Depth as `32FC1` metres (NaN = no return).
    #[must_use]
    pub fn depth_m32(&self) -> Vec<f32> {
        self.depth_m.iter().map(|&z| z as f32).collect()
    }
}

fn to_srgb8(c: f32) -> u8 {
    let c = c.clamp(0.0, 1.0);
    let s = if c <= 0.003_130_8 { 12.92 * c } else { 1.055 * c.powf(1.0 / 2.4) - 0.055 };
    (s * 255.0 + 0.5) as u8
}

/// One rendered row: colour, depth, world points, ids.
type Row = (Vec<u8>, Vec<f64>, Vec<[f64; 3]>, Vec<u16>);

/// Render a view of `scene` by a camera with pose `world_from_camera` (a
/// pinhole with the lens model of `k`: pixels are those of the raw image).
#[must_use]
pub fn render(scene: &Scene, k: &Intrinsics, world_from_camera: &Pose) -> RenderedFrame {
    let (w, h) = (k.width as usize, k.height as usize);
    let o = world_from_camera.translation;
    let rows: Vec<Row> = (0..h)
        .into_par_iter()
        .map(|v| {
            let mut rgb = Vec::with_capacity(w * 3);
            let mut depth = Vec::with_capacity(w);
            let mut xyz = Vec::with_capacity(w);
            let mut ids = Vec::with_capacity(w);
            for u in 0..w {
                // The ray through the raw pixel: undistorted by the lens model.
                let hit = k
                    .ray(u as f64, v as f64)
                    .and_then(|[x, y]| scene.cast(o, world_from_camera.transform_vector([x, y, 1.0])));
                if let Some(hit) = hit {
                    let c = scene.shade(&hit);
                    rgb.extend_from_slice(&[to_srgb8(c[0]), to_srgb8(c[1]), to_srgb8(c[2])]);
                    depth.push(hit.t);
                    xyz.push(hit.point);
                    ids.push(scene.solids[hit.solid].id);
                } else {
                    rgb.extend_from_slice(&[0, 0, 0]);
                    depth.push(f64::NAN);
                    xyz.push([f64::NAN; 3]);
                    ids.push(ID_NONE);
                }
            }
            (rgb, depth, xyz, ids)
        })
        .collect();
    let mut f = RenderedFrame {
        width: k.width,
        height: k.height,
        rgb: Vec::with_capacity(w * h * 3),
        depth_m: Vec::with_capacity(w * h),
        world_xyz: Vec::with_capacity(w * h),
        object_id: Vec::with_capacity(w * h),
    };
    for (rgb, d, x, i) in rows {
        f.rgb.extend(rgb);
        f.depth_m.extend(d);
        f.world_xyz.extend(x);
        f.object_id.extend(i);
    }
    f
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scene::SceneConfig;

    #[test]
    fn world_points_project_back_to_their_pixel_centres() {
        let scene = Scene::heap(&SceneConfig::default(), 4, 5);
        let k = Intrinsics::new(64, 48, 60.0, 61.0, 31.7, 23.2);
        let world_from_camera = Pose::look_at([0.25, -0.3, 0.55], [0.0, 0.0, 0.05], [0.0, 0.0, 1.0]);
        let f = render(&scene, &k, &world_from_camera);
        let camera_from_world = world_from_camera.inverse();
        let mut n = 0;
        for v in 0..48 {
            for u in 0..64 {
                let i = v * 64 + u;
                let p = f.world_xyz[i];
                if p[0].is_nan() {
                    continue;
                }
                let pc = camera_from_world.transform_point(p);
                assert!((pc[2] - f.depth_m[i]).abs() < 1e-9, "depth is Z along the axis");
                let uv = k.project(pc).unwrap();
                // A half-pixel shift (cont vs idx) would be off by 0.5 here.
                assert!((uv[0] - u as f64).abs() < 1e-6 && (uv[1] - v as f64).abs() < 1e-6, "{uv:?} vs ({u},{v})");
                n += 1;
            }
        }
        assert!(n > 64 * 48 / 2);
    }
}
