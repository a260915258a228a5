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
/// uncertainty) or not measurable (with why).
#[must_use]
pub fn to_json(checks: &[SceneCheck]) -> Value {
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
            json!({ "scene": c.scene, "time_offset": time_offset, "hand_eye": hand_eye, "caveat": c.caveat })
        })
        .collect();
    json!({ "scenes": scenes })
}

/// One line per scene and quantity.
#[must_use]
pub fn summary(checks: &[SceneCheck]) -> String {
    let mut out = String::new();
    for c in checks {
        let offset = match &c.time_offset {
            Ok(e) => format!(
                "time offset {:+.1} ± {:.1} ms (camera stamps after the robot's; {} pairs, {:.3} px/ms)",
                e.offset_ms, e.sigma_ms, e.pairs, e.sensitivity_px_per_ms
            ),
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
