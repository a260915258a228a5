//! The check's report: JSON, a human summary, and per scene a picture of
//! the offset's cost curve (PNG).

#![allow(
    clippy::cast_precision_loss,
    clippy::cast_possible_truncation,
    clippy::cast_sign_loss,
    reason = "plot coordinates within the picture"
)]

use super::SceneCheck;
use serde_json::{json, Value};
use std::fmt::Write as _;

/// The report as JSON: per scene, each quantity measured (with its
/// uncertainty) or not measurable (with why); per frame, with the camera's
/// exposure when known, the motion blur it gives (image speed × exposure).
#[must_use]
pub fn to_json(checks: &[SceneCheck], exposure_ms: Option<f64>) -> Value {
    let scenes: Vec<Value> = checks
        .iter()
        .map(|c| {
            let time_offset = match &c.time_offset {
                Ok(e) => json!({
                    "offset_ms": e.offset_ms,
                    "sigma_ms": e.sigma_ms,
                    "pairs": e.pairs,
                    "points": e.points,
                    "sensitivity_px_per_ms": e.sensitivity_px_per_ms,
                    "curve": e.curve.iter().map(|(x, y)| [*x, *y]).collect::<Vec<_>>(),
                }),
                Err(why) => json!({ "not_measurable": why }),
            };
            let hand_eye = match &c.hand_eye {
                Ok(h) => json!({
                    "translation_mm": h.translation_mm,
                    "rotation_deg": h.rotation_deg,
                    "size_mm": h.size_mm,
                    "angle_deg": h.angle_deg,
                    "sigma_mm": h.sigma_mm,
                    "sigma_deg": h.sigma_deg,
                    "pairs": h.pairs,
                }),
                Err(why) => json!({ "not_measurable": why }),
            };
            let left = |k: &Option<super::residual::Consistency>| {
                k.as_ref().map(|k| {
                    json!({
                        "reprojection_px": { "median": k.reprojection_px[0], "p90": k.reprojection_px[1] },
                        "depth_residual_m": { "median": k.depth_m[0], "p90": k.depth_m[1] },
                        "points": k.points,
                    })
                })
            };
            let frames: Vec<Value> = c
                .frames
                .iter()
                .map(|f| {
                    json!({
                        "stamp_ns": f.stamp_ns,
                        "depth_coverage": f.depth_coverage,
                        "image_speed_px_per_ms": f.image_speed_px_per_ms,
                        "motion_blur_px": exposure_ms.and_then(|e| f.image_speed_px_per_ms.map(|v| v * e)),
                    })
                })
                .collect();
            json!({
                "scene": c.scene,
                "time_offset": time_offset,
                "hand_eye": hand_eye,
                "caveat": c.caveat,
                "consistency_before": left(&c.before),
                "consistency_after": left(&c.after),
                "frames": frames,
            })
        })
        .collect();
    json!({ "scenes": scenes })
}

/// One line per scene and quantity (the motion blur at `exposure_ms`
/// when known, else at 10 ms).
#[must_use]
pub fn summary(checks: &[SceneCheck], exposure_ms: Option<f64>) -> String {
    let mut out = String::new();
    for c in checks {
        let offset = match &c.time_offset {
            Ok(e) => {
                let side = if e.offset_ms.abs() <= 2.0 * e.sigma_ms {
                    "no offset beyond the uncertainty"
                } else if e.offset_ms > 0.0 {
                    "the camera's stamps late against the robot's"
                } else {
                    "the camera's stamps early against the robot's"
                };
                format!(
                    "time offset {:+.1} ± {:.1} ms ({side}; {} pairs, {:.3} px/ms)",
                    e.offset_ms, e.sigma_ms, e.pairs, e.sensitivity_px_per_ms
                )
            }
            Err(why) => format!("time offset not measurable: {why}"),
        };
        let he = match &c.hand_eye {
            Ok(h) => format!(
                "hand-eye error {:.2} ± {:.2} mm, {:.3} ± {:.3}° ({} pairs)",
                h.size_mm, h.sigma_mm, h.angle_deg, h.sigma_deg, h.pairs
            ),
            Err(why) => format!("hand-eye error not measurable: {why}"),
        };
        let _ = writeln!(out, "{}: {offset}; {he}", c.scene);
        if let Some(why) = &c.caveat {
            let _ = writeln!(out, "  note: the offset is {why}");
        }
        if let (Some(b), Some(a)) = (&c.before, &c.after) {
            let _ = writeln!(
                out,
                "  consistency left: reprojection median {:.2} px, p90 {:.2} px (as recorded: {:.2}, {:.2}); depth \
                 residual median {:.1} mm, p90 {:.1} mm (as recorded: {:.1}, {:.1}); {} points",
                a.reprojection_px[0],
                a.reprojection_px[1],
                b.reprojection_px[0],
                b.reprojection_px[1],
                a.depth_m[0] * 1e3,
                a.depth_m[1] * 1e3,
                b.depth_m[0] * 1e3,
                b.depth_m[1] * 1e3,
                a.points
            );
        }
        if !c.frames.is_empty() {
            let mut cov: Vec<f64> = c.frames.iter().map(|f| f.depth_coverage).collect();
            cov.sort_by(f64::total_cmp);
            let fastest = c.frames.iter().filter_map(|f| f.image_speed_px_per_ms).fold(f64::NAN, f64::max);
            let speed = if fastest.is_nan() {
                "image speed not measurable (no transforms at the frames)".to_owned()
            } else {
                let (e, known) = exposure_ms.map_or((10.0, "a"), |e| (e, "the given"));
                format!(
                    "image speed up to {fastest:.2} px/ms (motion blur up to {:.1} px at {known} {e} ms exposure)",
                    fastest * e
                )
            };
            let _ = writeln!(
                out,
                "  {} frames checked: depth coverage {:.1} % (lowest {:.1} %); {speed}",
                c.frames.len(),
                100.0 * cov[cov.len() / 2],
                100.0 * cov[0]
            );
        }
    }
    out
}

/// The offset's cost curve as a PNG (640×240): the cost over the searched
/// range, the estimate marked in red, zero in grey.
#[must_use]
pub fn curve_png(curve: &[(f64, f64)], estimate_ms: f64) -> Vec<u8> {
    let (w, h) = (640u32, 240u32);
    let mut img = image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    let (pad_x, pad_y) = (20.0, 16.0);
    let (x0, x1) = (curve.first().map_or(-1.0, |c| c.0), curve.last().map_or(1.0, |c| c.0));
    let (lo, hi) = curve.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), c| (l.min(c.1), h.max(c.1)));
    let (lo, hi) = if hi > lo { (lo, hi) } else { (lo - 1.0, lo + 1.0) };
    let px = |x: f64| pad_x + (x - x0) / (x1 - x0).max(1e-9) * (f64::from(w) - 2.0 * pad_x);
    // sqrt scale: the basin and the walls both visible.
    let py = |y: f64| f64::from(h) - pad_y - ((y - lo) / (hi - lo)).sqrt() * (f64::from(h) - 2.0 * pad_y);
    let mut vline = |x: f64, c: image::Rgb<u8>| {
        let u = px(x).round() as u32;
        if u < w {
            for v in 0..h {
                img.put_pixel(u, v, c);
            }
        }
    };
    vline(0.0, image::Rgb([190, 190, 190]));
    vline(estimate_ms, image::Rgb([220, 30, 30]));
    for pair in curve.windows(2) {
        let (a, b) = ((px(pair[0].0), py(pair[0].1)), (px(pair[1].0), py(pair[1].1)));
        let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as u32).max(1);
        for s in 0..=steps {
            let t = f64::from(s) / f64::from(steps);
            let (u, v) = ((a.0 + t * (b.0 - a.0)).round(), (a.1 + t * (b.1 - a.1)).round());
            if u >= 0.0 && v >= 0.0 && (u as u32) < w && (v as u32) < h {
                img.put_pixel(u as u32, v as u32, image::Rgb([20, 60, 200]));
            }
        }
    }
    let mut out = Vec::new();
    let enc = image::codecs::png::PngEncoder::new(&mut out);
    image::ImageEncoder::write_image(enc, img.as_raw(), w, h, image::ExtendedColorType::Rgb8).expect("PNG into memory");
    out
}

/// The reprojection error left, as recorded (red) and after the measured
/// offset and hand-eye correction (green), as cumulative distributions
/// (640×240 PNG; x from 0 to the larger 99th percentile, a grey tick per
/// px, or per 0.1 px below 2 px; y the fraction of points).
#[must_use]
pub fn residual_png(before: &super::residual::Consistency, after: &super::residual::Consistency) -> Vec<u8> {
    let (w, h) = (640u32, 240u32);
    let mut img = image::RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    let (pad_x, pad_y) = (20.0, 16.0);
    let p99 = |k: &super::residual::Consistency| k.reprojection_percentiles_px.get(99).copied().unwrap_or(1.0);
    let x1 = p99(before).max(p99(after)).max(1e-6);
    let px = |x: f64| pad_x + (x / x1).min(1.0) * (f64::from(w) - 2.0 * pad_x);
    let py = |q: f64| f64::from(h) - pad_y - q * (f64::from(h) - 2.0 * pad_y);
    // The axes in grey: 0 and 100 % of the points, and a tick per pixel of
    // error (per 0.1 px below 2 px).
    let grey = image::Rgb([190, 190, 190]);
    for y in [py(0.0), py(1.0)] {
        for u in (pad_x as u32)..(w - pad_x as u32) {
            img.put_pixel(u, y.round() as u32, grey);
        }
    }
    let tick = if x1 < 2.0 { 0.1 } else { 1.0 };
    let mut x = 0.0;
    while x <= x1 + 1e-9 {
        let u = px(x).round() as u32;
        for v in (py(0.0).round() as u32)..(py(0.0).round() as u32 + 6).min(h) {
            img.put_pixel(u.min(w - 1), v, grey);
        }
        x += tick;
    }
    for (k, colour) in [(before, image::Rgb([220, 30, 30])), (after, image::Rgb([20, 150, 40]))] {
        let pts: Vec<(f64, f64)> =
            k.reprojection_percentiles_px.iter().enumerate().map(|(i, &x)| (px(x), py(i as f64 / 100.0))).collect();
        for pair in pts.windows(2) {
            let (a, b) = (pair[0], pair[1]);
            let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as u32).max(1);
            for s in 0..=steps {
                let t = f64::from(s) / f64::from(steps);
                let (u, v) = ((a.0 + t * (b.0 - a.0)).round(), (a.1 + t * (b.1 - a.1)).round());
                if u >= 0.0 && v >= 0.0 && (u as u32) < w && (v as u32) < h {
                    img.put_pixel(u as u32, v as u32, colour);
                }
            }
        }
    }
    let mut out = Vec::new();
    let enc = image::codecs::png::PngEncoder::new(&mut out);
    image::ImageEncoder::write_image(enc, img.as_raw(), w, h, image::ExtendedColorType::Rgb8).expect("PNG into memory");
    out
}
