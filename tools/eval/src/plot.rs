//! Small PNG charts drawn with the `image` crate alone: axes with "nice"
//! ticks, tick labels and titles in an embedded 5×7 bitmap font (no system
//! fonts), lines, markers and bars, and a legend. Pure integer pixel
//! operations, so the same chart gives the same bytes on every machine.

use image::{Rgb, RgbImage};
use std::path::{Path, PathBuf};

/// A chart that cannot be written.
#[derive(Debug, thiserror::Error)]
#[error("writing plot {path}: {cause}")]
pub struct PlotError {
    /// The PNG file.
    pub path: PathBuf,
    /// The encoder's error.
    pub cause: image::ImageError,
}

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Style {
    /// A polyline through the points.
    Line,
    /// A polyline with a square marker at each point.
    LineMarkers,
    /// Small dots.
    Points,
    /// Bars from y = 0, `width` in x units, centred on x.
    Bars {
        /// Bar width in data units.
        width: f64,
    },
}

/// One data series.
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    /// Legend text (empty = no legend entry).
    pub label: String,
    /// Colour.
    pub color: [u8; 3],
    /// Data points (x, y); non-finite points are skipped.
    pub points: Vec<(f64, f64)>,
    /// Drawing style.
    pub style: Style,
}

/// A chart.
#[derive(Debug, Clone, PartialEq)]
pub struct Chart {
    /// Title above the plot.
    pub title: String,
    /// X axis label.
    pub x_label: String,
    /// Y axis label.
    pub y_label: String,
    /// X range (min, max).
    pub x_range: (f64, f64),
    /// Y range (min, max).
    pub y_range: (f64, f64),
    /// The series, drawn in order.
    pub series: Vec<Series>,
    /// Put the legend in the bottom-right corner instead of the top-right.
    pub legend_bottom: bool,
}

/// Distinct colours for series (colour-blind-safe palette).
pub const PALETTE: [[u8; 3]; 8] = [
    [0, 114, 178],
    [213, 94, 0],
    [0, 158, 115],
    [204, 121, 167],
    [230, 159, 0],
    [86, 180, 233],
    [120, 120, 120],
    [240, 228, 66],
];

const GLYPH_W: i64 = 5;
const GLYPH_H: i64 = 7;
const SCALE: i64 = 2;
/// Horizontal advance of one character, px.
pub const CHAR_ADVANCE: i64 = (GLYPH_W + 1) * SCALE;

fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        'A' => [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        ' ' => [0; 7],
        '.' => [0, 0, 0, 0, 0, 0x0C, 0x0C],
        ',' => [0, 0, 0, 0, 0x0C, 0x04, 0x08],
        '-' => [0, 0, 0, 0x1F, 0, 0, 0],
        '+' => [0, 0x04, 0x04, 0x1F, 0x04, 0x04, 0],
        '@' => [0x0E, 0x11, 0x01, 0x0D, 0x15, 0x15, 0x0E],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        '/' => [0, 0x01, 0x02, 0x04, 0x08, 0x10, 0],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '[' => [0x0E, 0x08, 0x08, 0x08, 0x08, 0x08, 0x0E],
        ']' => [0x0E, 0x02, 0x02, 0x02, 0x02, 0x02, 0x0E],
        ':' => [0, 0x0C, 0x0C, 0, 0x0C, 0x0C, 0],
        '=' => [0, 0, 0x1F, 0, 0x1F, 0, 0],
        '|' => [0x04; 7],
        '_' => [0, 0, 0, 0, 0, 0, 0x1F],
        '<' => [0x02, 0x04, 0x08, 0x10, 0x08, 0x04, 0x02],
        '>' => [0x08, 0x04, 0x02, 0x01, 0x02, 0x04, 0x08],
        // Anything else: a hollow box, so a missing glyph is visible.
        _ => [0x1F, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1F],
    }
}

/// Set a pixel if it is inside the image.
fn put(img: &mut RgbImage, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && x < i64::from(img.width()) && y < i64::from(img.height()) {
        img.put_pixel(x as u32, y as u32, Rgb(c));
    }
}

/// Fill the rectangle `[x0, x1) × [y0, y1)`.
pub fn fill_rect(img: &mut RgbImage, x0: i64, y0: i64, x1: i64, y1: i64, c: [u8; 3]) {
    for y in y0..y1 {
        for x in x0..x1 {
            put(img, x, y, c);
        }
    }
}

/// Width of `s` drawn with [`draw_text`], px.
#[must_use]
pub fn text_width(s: &str) -> i64 {
    s.chars().count() as i64 * CHAR_ADVANCE
}

/// Draw `s` with its top-left corner at (x, y) in the embedded font.
pub fn draw_text(img: &mut RgbImage, x: i64, y: i64, s: &str, c: [u8; 3]) {
    for (i, ch) in s.chars().enumerate() {
        let g = glyph(ch);
        let ox = x + i as i64 * CHAR_ADVANCE;
        for (row, bits) in g.iter().enumerate() {
            for col in 0..GLYPH_W {
                if bits >> (GLYPH_W - 1 - col) & 1 == 1 {
                    let (px, py) = (ox + col * SCALE, y + row as i64 * SCALE);
                    fill_rect(img, px, py, px + SCALE, py + SCALE, c);
                }
            }
        }
    }
}

/// Draw `s` rotated by 90° (reading bottom to top) with its bottom-left at (x, y).
fn draw_text_vertical(img: &mut RgbImage, x: i64, y: i64, s: &str, c: [u8; 3]) {
    for (i, ch) in s.chars().enumerate() {
        let g = glyph(ch);
        let oy = y - i as i64 * CHAR_ADVANCE;
        for (row, bits) in g.iter().enumerate() {
            for col in 0..GLYPH_W {
                if bits >> (GLYPH_W - 1 - col) & 1 == 1 {
                    let (px, py) = (x + row as i64 * SCALE, oy - (col + 1) * SCALE);
                    fill_rect(img, px, py, px + SCALE, py + SCALE, c);
                }
            }
        }
    }
}

/// A 2-px line between two pixel positions.
pub fn draw_line(img: &mut RgbImage, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: [u8; 3]) {
    let steps = (x1 - x0).abs().max((y1 - y0).abs()).ceil().max(1.0) as i64;
    for s in 0..=steps {
        let t = s as f64 / steps as f64;
        let (x, y) = ((x0 + t * (x1 - x0)).round() as i64, (y0 + t * (y1 - y0)).round() as i64);
        fill_rect(img, x, y, x + 2, y + 2, c);
    }
}

/// Tick positions for `[lo, hi]`: multiples of 1, 2 or 5 × 10ⁿ, about five to ten of them.
#[must_use]
pub fn nice_ticks(lo: f64, hi: f64) -> (Vec<f64>, f64) {
    if !lo.is_finite() || !hi.is_finite() || hi <= lo {
        return (vec![lo], 1.0);
    }
    let raw = (hi - lo) / 6.0;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 5.0, 10.0].iter().map(|m| m * mag).find(|s| (hi - lo) / s <= 8.0).unwrap_or(10.0 * mag);
    let first = (lo / step).ceil() as i64;
    let last = (hi / step + 1e-9).floor() as i64;
    ((first..=last).map(|i| i as f64 * step).collect(), step)
}

/// A tick label with as many decimals as the step needs.
#[must_use]
pub fn tick_label(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 { 0 } else { (-step.log10().floor()) as usize };
    let s = format!("{v:.decimals$}");
    if s.starts_with('-') && s[1..].chars().all(|c| c == '0' || c == '.') {
        s[1..].to_owned()
    } else {
        s
    }
}

/// Render `chart` as a `width`×`height` image.
#[must_use]
pub fn render(chart: &Chart, width: u32, height: u32) -> RgbImage {
    let mut img = RgbImage::from_pixel(width, height, Rgb([255, 255, 255]));
    let (w, h) = (i64::from(width), i64::from(height));
    let (left, right, top, bottom) = (96i64, 24i64, 44i64, 64i64);
    let (px0, px1, py0, py1) = (left, w - right, top, h - bottom);
    let (xlo, xhi) = chart.x_range;
    let (ylo, yhi) = chart.y_range;
    let sx = |x: f64| px0 as f64 + (x - xlo) / (xhi - xlo) * (px1 - px0) as f64;
    let sy = |y: f64| py1 as f64 - (y - ylo) / (yhi - ylo) * (py1 - py0) as f64;
    let (ink, grid) = ([30, 30, 30], [225, 225, 225]);
    // Grid and ticks.
    let (xt, xstep) = nice_ticks(xlo, xhi);
    let (yt, ystep) = nice_ticks(ylo, yhi);
    for &t in &xt {
        let x = sx(t).round() as i64;
        fill_rect(&mut img, x, py0, x + 1, py1, grid);
        fill_rect(&mut img, x, py1, x + 1, py1 + 6, ink);
        let l = tick_label(t, xstep);
        draw_text(&mut img, x - text_width(&l) / 2, py1 + 10, &l, ink);
    }
    for &t in &yt {
        let y = sy(t).round() as i64;
        fill_rect(&mut img, px0, y, px1, y + 1, grid);
        fill_rect(&mut img, px0 - 6, y, px0, y + 1, ink);
        let l = tick_label(t, ystep);
        draw_text(&mut img, px0 - 10 - text_width(&l), y - GLYPH_H * SCALE / 2, &l, ink);
    }
    // Series, clipped to the plot area.
    let inside = |x: f64, y: f64| x.is_finite() && y.is_finite();
    let clip =
        |(x, y): (f64, f64)| (x.clamp(px0 as f64 - 1.0, px1 as f64 + 1.0), y.clamp(py0 as f64 - 1.0, py1 as f64 + 1.0));
    for s in &chart.series {
        let pts: Vec<(f64, f64)> = s.points.iter().filter(|p| inside(p.0, p.1)).map(|&(x, y)| (sx(x), sy(y))).collect();
        match s.style {
            Style::Line | Style::LineMarkers => {
                for p in pts.windows(2) {
                    draw_line(&mut img, clip(p[0]), clip(p[1]), s.color);
                }
                if s.style == Style::LineMarkers {
                    for &p in &pts {
                        let (x, y) = clip(p);
                        let (x, y) = (x.round() as i64, y.round() as i64);
                        fill_rect(&mut img, x - 3, y - 3, x + 4, y + 4, s.color);
                    }
                }
            }
            Style::Points => {
                for &(x, y) in &pts {
                    if x >= px0 as f64 && x <= px1 as f64 && y >= py0 as f64 && y <= py1 as f64 {
                        let (x, y) = (x.round() as i64, y.round() as i64);
                        fill_rect(&mut img, x - 1, y - 1, x + 2, y + 2, s.color);
                    }
                }
            }
            Style::Bars { width: bw } => {
                for &(x, y) in s.points.iter().filter(|p| inside(p.0, p.1)) {
                    let (a, b) = (sx(x - bw / 2.0).max(px0 as f64), sx(x + bw / 2.0).min(px1 as f64));
                    let top_y = sy(y).clamp(py0 as f64, py1 as f64);
                    let (a, b) = (a.round() as i64, b.round() as i64);
                    fill_rect(&mut img, a, top_y.round() as i64, b.max(a + 1), py1, s.color);
                }
            }
        }
    }
    // Axes, labels, title, legend.
    fill_rect(&mut img, px0, py1, px1 + 1, py1 + 2, ink);
    fill_rect(&mut img, px0 - 1, py0, px0 + 1, py1 + 2, ink);
    draw_text(&mut img, i64::midpoint(px0, px1) - text_width(&chart.x_label) / 2, h - 26, &chart.x_label, ink);
    let ylw = text_width(&chart.y_label);
    draw_text_vertical(&mut img, 8, i64::midpoint(py0, py1) + ylw / 2, &chart.y_label, ink);
    draw_text(&mut img, (w - text_width(&chart.title)) / 2, 12, &chart.title, ink);
    let labelled: Vec<&Series> = chart.series.iter().filter(|s| !s.label.is_empty()).collect();
    let lw = labelled.iter().map(|s| text_width(&s.label)).max().unwrap_or(0) + 34;
    let first_y = if chart.legend_bottom { py1 - 8 - 20 * labelled.len() as i64 } else { py0 + 8 };
    for (i, s) in labelled.iter().enumerate() {
        let (x, y) = (px1 - lw - 8, first_y + i as i64 * 20);
        fill_rect(&mut img, x - 4, y - 4, x + lw, y + 18, [255, 255, 255]);
        fill_rect(&mut img, x, y + 2, x + 20, y + 12, s.color);
        draw_text(&mut img, x + 28, y, &s.label, ink);
    }
    img
}

/// Encode `img` as PNG at `path` (parent directories created).
pub fn write_png(img: &RgbImage, path: &Path) -> Result<(), PlotError> {
    let err = |cause| PlotError { path: path.to_owned(), cause };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| err(image::ImageError::IoError(e)))?;
    }
    img.save_with_format(path, image::ImageFormat::Png).map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_nice_and_labels_have_the_needed_decimals() {
        let (t, s) = nice_ticks(0.0, 100.0);
        assert_eq!(s, 20.0);
        assert_eq!(t, [0.0, 20.0, 40.0, 60.0, 80.0, 100.0]);
        let (t, s) = nice_ticks(0.0, 1.0);
        assert_eq!((t.len(), s), (6, 0.2));
        assert_eq!(tick_label(0.4, 0.2), "0.4");
        assert_eq!(tick_label(-0.0, 0.5), "0.0");
        assert_eq!(tick_label(150.0, 50.0), "150");
    }

    #[test]
    fn text_is_drawn_from_the_embedded_font() {
        let mut img = RgbImage::from_pixel(40, 20, Rgb([255, 255, 255]));
        draw_text(&mut img, 0, 0, "1", [0, 0, 0]);
        // '1' has its stem in column 2: pixel (4..6, 2..4) is ink, (0, 0) is not.
        assert_eq!(img.get_pixel(4, 2).0, [0, 0, 0]);
        assert_eq!(img.get_pixel(0, 0).0, [255, 255, 255]);
        // The bottom bar of '1' spans columns 1..=3 → x 2..8 on row 6 → y 12..14.
        assert_eq!(img.get_pixel(2, 12).0, [0, 0, 0]);
        assert_eq!(img.get_pixel(8, 12).0, [255, 255, 255]);
        assert_eq!(text_width("ab"), 24);
    }

    #[test]
    fn charts_render_deterministically_with_their_series() {
        let chart = Chart {
            title: "PCK".into(),
            x_label: "K PX".into(),
            y_label: "PCK".into(),
            x_range: (0.0, 100.0),
            y_range: (0.0, 1.0),
            series: vec![Series {
                label: "ALL".into(),
                color: PALETTE[1],
                points: vec![(0.0, 0.0), (100.0, 1.0)],
                style: Style::Line,
            }],
            legend_bottom: false,
        };
        let a = render(&chart, 480, 320);
        assert_eq!(a, render(&chart, 480, 320));
        // The diagonal line passes through the middle of the plot area
        // (96..456 × 44..256 → centre (276, 150)).
        let hit = (-3i64..=3).any(|d| a.get_pixel(276, (150 + d) as u32).0 == PALETTE[1]);
        assert!(hit, "the series is drawn");
    }
}
